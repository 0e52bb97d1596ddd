"""Many closed-loop runs in Gymnasium envs at once: one env per start, stepped in lockstep.

:func:`rollout` runs one start and calls the policy once per step on one state. A decomposed policy's
table look-up costs about as much on a batch of a hundred states as on one, so :func:`rollouts` makes one env
per start (from a factory), steps them side by side and calls the policy once per step on every run still
going. Each env is the one :func:`rollout` would use, so each run is the same run, state for state.
"""

from __future__ import annotations

import math

import numpy as np

from .._memory import check_memory
from .._validate import check_int
from ..costs import terminal_charge
from ..systems.problem import ControlProblem
from .analytic import BatchRollout, _system_of
from .policies import SECONDS, Policy, goal_tolerance

__all__ = ["rollouts"]


def rollouts(
    policy: Policy,
    env_factory,
    x0,
    system: ControlProblem | None = None,
    *,
    seconds: float = SECONDS,
    tolerance=None,
    batch: int = 128,
) -> BatchRollout:
    """Run ``policy`` from every start of ``x0`` in envs made by ``env_factory``, in lockstep.

    Parameters
    ----------
    policy : callable
        ``policy(X (B, n)) -> U (B, m)`` on a batch of states, in physical units (a
        :class:`~decomp_gym.synthesis.DecomposedPolicy` or :class:`LinearPolicy` is).
    env_factory : callable
        Returns a fresh Gymnasium env as :func:`rollout` takes it (``reset(options={"state": x})``,
        ``env.unwrapped.dt``); one is made per start of a batch and closed after it.
    x0 : array, shape (N, n)
        The starts.
    system : ControlProblem, optional
        For costs and tolerances; defaults to ``policy.system``.
    seconds : float
        Stop after this much simulated time, or earlier on ``terminated``/``truncated``.
    tolerance : dict or array, optional
        Goal tolerance overrides.
    batch : int
        Envs alive at once at most.

    Returns
    -------
    BatchRollout
        Final states only (``record`` is off); ``costs`` as :func:`rollout` computes them (the terminal charge
        included), ``terminated`` for runs the env stopped for leaving its region, ``left_limits`` the same.
    """
    system = _system_of(policy, system)
    if not (math.isfinite(seconds) and seconds > 0):
        raise ValueError(f"seconds must be a finite positive number, got {seconds}")
    X0 = np.atleast_2d(np.asarray(x0, dtype=float))
    if X0.ndim != 2 or X0.shape[1] != system.n:
        raise ValueError(f"starts must have shape (N, {system.n}), got {np.shape(x0)}")
    batch = check_int("batch", batch, minimum=1, integral_float=True)
    N = len(X0)
    costs, charges = np.zeros(N), np.zeros(N)
    terminated = np.zeros(N, dtype=bool)
    final = X0.copy()
    steps = 0
    for start in range(0, N, int(batch)):
        rows = np.arange(start, min(N, start + int(batch)))
        envs = [env_factory() for _ in rows]
        try:
            h, steps, region, paid = _lockstep(policy, envs, X0[rows], system, seconds, costs, terminated, final, rows)
        finally:
            for env in envs:
                env.close()
        charges[rows] = np.where(terminated[rows], terminal_charge(system, h, paid, steps, region), 0.0)
    costs += charges
    tol = goal_tolerance(system, tolerance)
    success = ~terminated & np.all(np.abs(final - system.goal) <= tol, axis=-1)
    empty = np.zeros((N, 0, system.m))
    times = np.arange(steps + 1) * (seconds / max(steps, 1))
    return BatchRollout(times, final[:, None, :], empty, costs, success, terminated, final, charges, terminated.copy())


def _lockstep(policy, envs, X0, system, seconds, costs, terminated, final, rows):
    """Step ``envs`` side by side from ``X0``; writes each run's cost, termination and last state into the arrays
    at ``rows``. Returns the control period, the step count, the envs' region (``None`` if they have none) and
    the steps each run paid for."""
    unwrapped = envs[0].unwrapped
    h = float(unwrapped.dt)
    region = getattr(unwrapped, "region", None)
    steps = int(round(seconds / h))
    check_memory(len(envs) * 8 * (system.n + system.m) * 4, f"{len(envs)} runs side by side", "run fewer starts")
    states = np.array([np.asarray(env.reset(options={"state": x})[0], dtype=float) for env, x in zip(envs, X0)])
    alive = np.ones(len(envs), dtype=bool)
    paid = np.full(len(envs), steps, dtype=np.int64)
    lims = system.lims
    for k in range(steps):
        idx = np.flatnonzero(alive)
        if idx.size == 0:
            break
        x = states[idx]
        u = np.clip(np.asarray(policy(x), dtype=float).reshape(len(idx), system.m), lims[:, 0], lims[:, 1])
        costs[rows[idx]] += system.gamma ** (k * h / system.dt) * system.stage_cost(x, u) * h
        for i, action in zip(idx, u):
            obs, _, term, trunc, _ = envs[i].step(action)
            states[i] = np.asarray(obs, dtype=float)
            if term or trunc:
                alive[i] = False
                paid[i] = k + 1
                terminated[rows[i]] = bool(term)
    final[rows] = states
    return h, steps, region, paid
