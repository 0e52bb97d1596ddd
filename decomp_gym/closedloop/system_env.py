"""The env a system's closed loop runs in: its registered control env at the DP's control period, or none.

Every closed-loop path (rollout, basin, render, the reports, the closed-loop true error, design's verify, the
benchmarks) makes its env through :func:`env_factory`, so that all of them fly the same env:
``gymnasium.make(system.env_id, **system.env_kwargs)``, whose ``env_kwargs`` pin the control period the
policies are designed for (docs/spec.md section 6). Where there is no such env, or the caller asks for it, the
closed loop runs the analytic model instead (:func:`~decomp_gym.closedloop.simulate`).

The package's env ids are registered with Gymnasium when :mod:`decomp_gym` is imported, which Python does before
this module, so this module reaches the MuJoCo envs through ``gymnasium.make`` alone and the core never imports
:mod:`decomp_gym.envs`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import gymnasium

from ..systems.problem import ControlProblem

__all__ = ["env_factory"]


def env_factory(
    system: ControlProblem,
    *,
    analytic: bool = False,
    overrides: Mapping[str, Any] | None = None,
    instead: str | None = "pass analytic=True to run the analytic model",
) -> Callable[[], gymnasium.Env] | None:
    """The factory of the env that ``system``'s closed loop runs in, or ``None`` for the analytic model.

    The factory makes ``gymnasium.make(system.env_id, **system.env_kwargs, **overrides)``: the system's registered
    control env at the control period its policies are designed for. One env is made and closed here, before the
    factory is returned, so that a missing or broken MuJoCo is found at once, never mid-run, and never silently
    replaced by the analytic model.

    Parameters
    ----------
    system : ControlProblem
        The system; ``system.env_id`` names its env (``None``: it has none).
    analytic : bool
        Run the analytic model even where the system names an env.
    overrides : mapping, optional
        Keyword arguments of ``gymnasium.make`` over ``system.env_kwargs`` (``render_mode``, ``width``, ...).
    instead : str or None
        How to go on without MuJoCo, for the error's message (``"pass --analytic"``); ``None`` where there is
        no way (rendering).

    Returns
    -------
    callable or None
        A function of no arguments returning a fresh env, or ``None`` when ``analytic`` is true or the system
        names no env: the closed loop then runs the analytic model.

    Raises
    ------
    TypeError
        When ``system`` is not a ``ControlProblem`` or ``overrides`` not a mapping with string keys.
    ValueError
        When the env cannot be made (MuJoCo missing or broken, or an argument the env refuses), in one line
        naming the failure, the package to install and ``instead``.
    """
    if not isinstance(system, ControlProblem):
        raise TypeError(f"system must be a ControlProblem, got {type(system).__name__}")
    if overrides is None:
        overrides = {}
    if not isinstance(overrides, Mapping) or not all(isinstance(key, str) for key in overrides):
        raise TypeError(f"overrides must be a mapping of keyword names to values, got {overrides!r}")
    if analytic or system.env_id is None:
        return None
    env_id, kwargs = system.env_id, {**system.env_kwargs, **overrides}

    def make() -> gymnasium.Env:
        return gymnasium.make(env_id, **kwargs)

    try:
        make().close()
    except Exception as exc:  # noqa: BLE001 - any failure to make the env is reported as such, in one line
        why = " ".join(str(exc).split())  # one line, whatever the library wrote
        way = "" if instead is None else f" or {instead}"
        raise ValueError(
            f"cannot make {system.name}'s env {env_id} ({type(exc).__name__}: {why}); if MuJoCo is missing or "
            f'broken, install it (pip install "mujoco>=3.1", a core dependency of decomp_gym){way}'
        ) from None
    return make
