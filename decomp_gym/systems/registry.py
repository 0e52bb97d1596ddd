"""Look up a :class:`ControlProblem` by name, or by ``module:attribute``; register a user's own system."""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Callable
from functools import partial

from .._validate import OptionError
from .biped_model import biped
from .cartpole_model import cartpole
from .manipulator_model import manipulator
from .problem import ControlProblem
from .quadcopter_model import quadcopter

__all__ = ["SYSTEMS", "available_systems", "get_system", "register_system"]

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


def register_system(name: str, factory: Callable[..., ControlProblem], *, replace: bool = False) -> None:
    """Make a system known by ``name`` to :func:`get_system` (and so to every CLI command).

    Parameters
    ----------
    name : str
        The name, without ``":"`` (that marks a ``module:attribute`` reference).
    factory : callable or ControlProblem
        Called with the options of :func:`get_system` (none by default) to build the problem; a
        ``ControlProblem`` itself stands for the factory that returns it.
    replace : bool
        Allow replacing a system registered before under the same name.

    Raises
    ------
    ValueError
        On an empty name, a name with ``":"``, a factory that is not callable, or a name already taken
        (without ``replace``).
    """
    if not isinstance(name, str) or not name or ":" in name:
        raise ValueError(f"a system name must be a non-empty string without ':', got {name!r}")
    if isinstance(factory, ControlProblem):
        problem = factory
        factory = lambda: problem  # noqa: E731
    if not callable(factory):
        raise ValueError(
            f"factory of system {name!r} must be callable or a ControlProblem, got {type(factory).__name__}"
        )
    if name in SYSTEMS and not replace:
        raise ValueError(f"system {name!r} is registered already; pass replace=True to replace it")
    SYSTEMS[name] = factory


def _import_reference(reference: str) -> Callable[..., ControlProblem]:
    """The factory that ``"module:attribute"`` names (a ControlProblem or a callable returning one)."""
    module_name, _, attribute = reference.partition(":")
    if not module_name or not attribute:
        raise ValueError(f"a system reference must look like module:attribute, got {reference!r}")
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if exc.name is None or not module_name.startswith(exc.name):
            raise  # the module exists but an import inside it failed: show that traceback
        raise ValueError(
            f"cannot import module {module_name!r} of system {reference!r} (is it on PYTHONPATH?)"
        ) from None
    value = module
    for part in attribute.split("."):
        try:
            value = getattr(value, part)
        except AttributeError:
            raise ValueError(f"module {module_name!r} has no attribute {attribute!r} (system {reference!r})") from None
    if isinstance(value, ControlProblem):
        return lambda: value
    if not callable(value):
        raise ValueError(
            f"{reference!r} must be a ControlProblem or a factory returning one, got {type(value).__name__}"
        )
    return value


def get_system(name: str, **kwargs) -> ControlProblem:
    """Build the control problem registered as ``name``, or the one that ``"module:attribute"`` names.

    Parameters
    ----------
    name : str
        One of :func:`available_systems`, or ``"module:attribute"`` (as ``uvicorn app:app``): a
        ``ControlProblem``, or a factory returning one, importable from ``sys.path``.
    **kwargs
        Options of the factory, e.g. ``n_links`` for ``"manipulator"``.

    Returns
    -------
    ControlProblem

    Raises
    ------
    ValueError
        If ``name`` is unknown (the message lists the known names), cannot be imported, or names
        something that is not a system.
    TypeError
        If an option is not accepted by that system.
    """
    if isinstance(name, str) and ":" in name and name not in SYSTEMS:
        factory = _import_reference(name)
    else:
        try:
            factory = SYSTEMS[name]
        except (KeyError, TypeError):
            raise ValueError(f"unknown system {name!r}; known: {available_systems()} (or module:attribute)") from None
    allowed = _options(factory)
    unknown = sorted(set(kwargs) - set(allowed))
    if unknown:
        raise OptionError(f"system {name!r} does not accept options {unknown}; it accepts {allowed}")
    problem = factory(**kwargs)
    if not isinstance(problem, ControlProblem):
        raise ValueError(f"system {name!r} must build a ControlProblem, got {type(problem).__name__}")
    return problem
