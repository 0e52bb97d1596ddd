"""Closed loop in a Gymnasium env handed in (an env or an env factory); it knows only Gymnasium's API."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .._memory import check_memory
from ..costs import terminal_charge
from ..systems.problem import ControlProblem
from .analytic import Trajectory, _system_of
from .policies import SECONDS, Policy, goal_tolerance

__all__ = ["describe_env", "rollout"]


def rollout(
    policy: Policy,
    env,
    x0,
    system: ControlProblem | None = None,
    *,
    seconds: float = SECONDS,
    tolerance=None,
) -> Trajectory:
    """Run ``policy`` in a Gymnasium env from the state ``x0``.

    Parameters
    ----------
    policy : callable
        ``policy(x (n,)) -> u (m,)`` in physical units.
    env : gymnasium.Env or callable
        The env, or a factory returning one (the env is then closed afterwards). It must accept
        ``reset(options={"state": x0})`` and expose its control period as ``env.unwrapped.dt``.
    x0 : array, shape (n,)
    system : ControlProblem, optional
        For costs and tolerances; defaults to ``policy.system``.
    seconds : float
        Stop after this much simulated time, or earlier on ``terminated``/``truncated``.
    tolerance : dict or array, optional
        Goal tolerance overrides.

    Returns
    -------
    Trajectory
        Its ``cost`` is the discounted cost recomputed from the states and actions, plus, for a run the
        env terminated, the charge for the steps left up to ``seconds``
        (:func:`decomp_gym.costs.terminal_charge` over the env's ``region`` when it has one, else ``limits``).
    """
    system = _system_of(policy, system)
    if not (math.isfinite(seconds) and seconds > 0):
        raise ValueError(f"seconds must be a finite positive number, got {seconds}")
    made = not hasattr(env, "step")
    if made:
        env = env()
    try:
        h = float(env.unwrapped.dt)
        region = getattr(env.unwrapped, "region", None)
        steps = int(round(seconds / h))
        check_memory(
            steps * 8 * (system.n + system.m) * 2, f"a rollout of {steps:,} steps", "simulate fewer seconds (--seconds)"
        )
        obs, _ = env.reset(options={"state": np.asarray(x0, dtype=float)})
        states = [np.asarray(obs, dtype=float)]
        actions = []
        terminated = False
        lims = system.lims
        for _ in range(steps):
            u = np.clip(np.asarray(policy(states[-1]), dtype=float).reshape(system.m), lims[:, 0], lims[:, 1])
            obs, _, term, trunc, _ = env.step(u)
            actions.append(u)
            states.append(np.asarray(obs, dtype=float))
            if term:
                terminated = True
                break
            if trunc:
                break
    finally:
        if made:
            env.close()
    X = np.array(states)
    U = np.array(actions).reshape(-1, system.m)
    times = np.arange(len(X)) * h
    discount = system.gamma ** (times[:-1] / system.dt)
    cost = float(np.sum(discount * system.stage_cost(X[:-1], U)) * h) if len(U) else 0.0
    charge = float(terminal_charge(system, h, len(U), steps, region)) if terminated else 0.0
    tol = goal_tolerance(system, tolerance)
    success = (not terminated) and bool(np.all(np.abs(X[-1] - system.goal) <= tol))
    return Trajectory(times, X, U, cost + charge, success, terminated, charge)


def describe_env(env: Any) -> str:
    """A short description of an env for messages: its id and control period."""
    spec = getattr(env, "spec", None)
    name = getattr(spec, "id", None) or type(getattr(env, "unwrapped", env)).__name__
    return f"{name} (dt={getattr(env.unwrapped, 'dt', '?')})"
