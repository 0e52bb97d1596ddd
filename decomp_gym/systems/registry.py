"""Look up a :class:`ControlProblem` by name."""

from __future__ import annotations

import inspect
from functools import partial
from typing import Callable

from .biped import biped
from .cartpole import cartpole
from .manipulator import manipulator
from .problem import ControlProblem
from .quadcopter import quadcopter

#: Registered factories, by name. ``"manipulator"`` is the 4-link arm and accepts ``n_links``.
SYSTEMS: dict[str, Callable[..., ControlProblem]] = {
    "biped": biped,
    "manipulator": manipulator,
    "manipulator2": partial(manipulator, n_links=2),
    "manipulator3": partial(manipulator, n_links=3),
    "manipulator4": partial(manipulator, n_links=4),
    "quadcopter": quadcopter,
    "cartpole": cartpole,
}


def available_systems() -> list[str]:
    """Names accepted by :func:`get_system`, in registry order."""
    return list(SYSTEMS)


def _options(factory: Callable[..., ControlProblem]) -> list[str]:
    fixed = factory.keywords if isinstance(factory, partial) else {}
    params = inspect.signature(factory.func if isinstance(factory, partial) else factory).parameters
    return [k for k in params if k not in fixed]


def get_system(name: str, **kwargs) -> ControlProblem:
    """Build the control problem registered as ``name``.

    Parameters
    ----------
    name : str
        One of :func:`available_systems`.
    **kwargs
        Options of the factory, e.g. ``n_links`` for ``"manipulator"``.

    Raises
    ------
    ValueError
        If ``name`` is unknown (the message lists the known names).
    TypeError
        If an option is not accepted by that system.
    """
    try:
        factory = SYSTEMS[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown system {name!r}; known: {available_systems()}") from None
    allowed = _options(factory)
    unknown = sorted(set(kwargs) - set(allowed))
    if unknown:
        raise TypeError(f"system {name!r} does not accept options {unknown}; it accepts {allowed}")
    return factory(**kwargs)
