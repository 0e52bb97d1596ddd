"""The analytic closed loop: batched RK4 on ``ControlProblem.f``, and the records of runs.

:func:`simulate` runs the analytic model ``ControlProblem.f`` with RK4 on a batch of initial states at
once (the same step as the DP, without its clipping), which makes basins cheap and shows the DP against
the model it was solved on; :func:`~decomp_gym.closedloop.rollout` runs the same policies in an env and
keeps the same records and cost rules.

Cost
----
Both recompute the discounted cost from the recorded states and actions: with control period ``h``
and ``t_k = k h``, ``cost = sum_k gamma^(t_k / dt) c(x_k, u_k) h``, where ``dt`` and ``gamma`` are the
system's. With ``h = dt`` this is the DP's own objective, and the discounted sum of an env's
``info["cost"]``.

A run that stops early because it left the allowed box (or its state stopped being finite) after ``k+1``
of ``N`` steps is charged, on top, the discounted cost of sitting at the worst state of the box for the
``N - k - 1`` steps it did not run (:func:`decomp_gym.costs.terminal_charge`; ``charge`` holds it). A run
that stays pays at most that over the same steps, so leaving never looks cheaper than staying.

Success
-------
A run succeeds when it is not terminated (it stayed inside ``limits``) and its final state is within
the goal tolerance, ``|x_T - x_d| <= tol`` for every state. Each system carries its
tolerances (``ControlProblem.goal_tolerances``); :func:`goal_tolerance` resolves them and takes overrides.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .._memory import check_memory
from ..costs import terminal_charge
from ..systems.problem import ControlProblem
from .policies import SECONDS, LinearPolicy, Policy, goal_tolerance

__all__ = ["BatchRollout", "Trajectory", "simulate", "simulate_one"]


# ---- results ---------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Trajectory:
    """One closed-loop run.

    Attributes
    ----------
    times : ndarray, shape (T+1,)
    states : ndarray, shape (T+1, n)
    actions : ndarray, shape (T, m)
        The (clipped) inputs applied over each step.
    cost : float
        Discounted cost, including ``charge`` (see the module docstring).
    success : bool
    terminated : bool
        The run left ``limits`` (the env said so, or the analytic state did) and stopped early.
    charge : float
        The part of ``cost`` charged for the steps a terminated run did not run (0 otherwise).
    """

    times: np.ndarray
    states: np.ndarray
    actions: np.ndarray
    cost: float
    success: bool
    terminated: bool
    charge: float = 0.0

    @property
    def final_state(self) -> np.ndarray:
        """The last state."""
        return self.states[-1]

    @property
    def seconds_simulated(self) -> float:
        """Simulated time."""
        return float(self.times[-1] - self.times[0])

    def to_dict(self) -> dict:
        """``success``, ``cost``, ``final_state``, ``seconds_simulated``, ``terminated``, ``charge`` (JSON-ready)."""
        return {
            "success": bool(self.success),
            "cost": float(self.cost),
            "final_state": [float(v) for v in self.final_state],
            "seconds_simulated": self.seconds_simulated,
            "terminated": bool(self.terminated),
            "charge": float(self.charge),
        }


@dataclass(frozen=True, eq=False)
class BatchRollout:
    """Analytic runs from many initial states (:func:`simulate`).

    Attributes
    ----------
    times : ndarray, shape (T+1,)
    states : ndarray, shape (B, T+1, n), or ``(B, 1, n)`` (the final states) when not recorded
    actions : ndarray, shape (B, T, m), or ``(B, 0, m)`` when not recorded
    costs : ndarray, shape (B,)
        Discounted costs, including ``charges``.
    success : ndarray of bool, shape (B,)
    terminated : ndarray of bool, shape (B,)
    final_states : ndarray, shape (B, n)
        The state when each run ended (its last state inside the limits, for a terminated run).
    charges : ndarray, shape (B,)
        The part of ``costs`` charged for the steps terminated runs did not run.
    left_limits : ndarray of bool, shape (B,)
        Whether the run was outside ``limits`` at some step (with ``stop_outside_limits=False`` too).
    """

    times: np.ndarray
    states: np.ndarray
    actions: np.ndarray
    costs: np.ndarray
    success: np.ndarray
    terminated: np.ndarray
    final_states: np.ndarray
    charges: np.ndarray | None = None
    left_limits: np.ndarray | None = None

    def trajectory(self, i: int) -> Trajectory:
        """Run ``i`` as a :class:`Trajectory` (needs recorded states)."""
        if self.states.shape[1] != len(self.times):
            raise ValueError("this batch did not record trajectories; simulate with record=True")
        charge = 0.0 if self.charges is None else float(self.charges[i])
        cost, success, terminated = float(self.costs[i]), bool(self.success[i]), bool(self.terminated[i])
        return Trajectory(self.times, self.states[i], self.actions[i], cost, success, terminated, charge)


# ---- simulators ------------------------------------------------------------------------------------


def _system_of(policy: Policy, system: ControlProblem | None) -> ControlProblem:
    if system is not None:
        return system
    found = getattr(policy, "system", None)
    if isinstance(found, ControlProblem):
        return found
    raise ValueError("pass system=...: the policy does not carry its ControlProblem")


def simulate(
    policy: Policy,
    x0,
    system: ControlProblem | None = None,
    *,
    seconds: float = SECONDS,
    dt: float | None = None,
    tolerance=None,
    stop_outside_limits: bool = True,
    record: bool = True,
) -> BatchRollout:
    """Analytic closed loop: RK4 on ``system.f``, the input held over each control period.

    Parameters
    ----------
    policy : callable
        ``policy(x (B, n)) -> u (B, m)``; inputs are clipped to ``lims`` here as well.
    x0 : array, shape (n,) or (B, n)
        Initial states.
    system : ControlProblem, optional
        Defaults to ``policy.system`` (a :class:`~decomp_gym.synthesis.DecomposedPolicy` has one).
    seconds : float
        Simulated time.
    dt : float, optional
        Control period and RK4 step; the system's ``dt`` by default.
    tolerance : dict or array, optional
        Goal tolerance overrides (:func:`goal_tolerance`).
    stop_outside_limits : bool
        Freeze a run (terminated, not a success) once it leaves ``limits``, as the envs do. With
        False the runs continue outside (useful for costs of diverging policies).
    record : bool
        Keep whole trajectories; with False only final states (less memory for basins).
    """
    system = _system_of(policy, system)
    x = np.array(x0, dtype=float)
    x = np.atleast_2d(x)
    if x.shape[-1] != system.n:
        raise ValueError(
            f"initial states must have {system.n} entries (states of {system.name}), got shape {np.shape(x0)}"
        )
    bad = np.flatnonzero(~np.all(np.isfinite(x), axis=-1))
    if bad.size:
        raise ValueError(f"initial states must be finite; state {int(bad[0])} is {x[bad[0]].tolist()}")
    h = system.dt if dt is None else float(dt)
    if not (math.isfinite(h) and h > 0):
        raise ValueError(f"dt must be a finite positive number, got {dt}")
    if not (math.isfinite(seconds) and seconds > 0):
        raise ValueError(f"seconds must be a finite positive number, got {seconds}")
    steps = int(round(seconds / h))
    per_step = len(x) * (system.n + system.m) * 8 if record else 0
    check_memory(
        per_step * (steps + 1) + 8 * len(x) * system.n * 4,
        f"simulating {len(x):,} run(s) of {steps:,} steps",
        "simulate fewer seconds (--seconds) or states",
    )
    tol = goal_tolerance(system, tolerance)
    lo, hi = system.limits[:, 0], system.limits[:, 1]
    lims = system.lims
    if not record:
        fast = _fused(policy, x, system, seconds, h, stop_outside_limits)
        if fast is not None:
            costs, terminated, final, paid, left = fast
            charges = np.where(terminated, terminal_charge(system, h, paid, steps), 0.0)
            costs = costs + charges
            success = ~terminated & np.all(np.abs(final - system.goal) <= tol, axis=-1)
            empty = np.zeros((len(x), 0, system.m))
            return BatchRollout(
                np.arange(steps + 1) * h, final[:, None, :], empty, costs, success, terminated, final, charges, left
            )
    B = len(x)
    alive = np.ones(B, dtype=bool)
    terminated = np.zeros(B, dtype=bool)
    left = np.zeros(B, dtype=bool)
    paid = np.full(B, steps)
    costs = np.zeros(B)
    states = np.empty((B, steps + 1 if record else 1, system.n))
    actions = np.zeros((B, steps if record else 0, system.m))
    states[:, 0] = x
    final = x.copy()
    decay = system.gamma ** (h / system.dt)
    weight = h
    from ..synthesis.dynamics import rk4_step

    for k in range(steps):
        idx = np.flatnonzero(alive)
        if idx.size == 0:
            if record:
                states[:, k + 1 :] = states[:, k : k + 1]
            break
        xs = x[idx]
        u = np.clip(np.asarray(policy(xs), dtype=float).reshape(len(idx), system.m), lims[:, 0], lims[:, 1])
        costs[idx] += weight * system.stage_cost(xs, u)
        weight *= decay
        nxt = rk4_step(system.f, xs, u, h)
        x[idx] = nxt
        if record:
            actions[idx, k] = u
            states[:, k + 1] = states[:, k]
            states[idx, k + 1] = nxt
        outside = ~np.all((nxt >= lo) & (nxt <= hi), axis=-1)  # also True for a non-finite state
        left[idx[outside]] = True
        bad = outside if stop_outside_limits else ~np.all(np.isfinite(nxt), axis=-1)
        if np.any(bad):
            terminated[idx[bad]] = True
            alive[idx[bad]] = False
            final[idx[bad]] = xs[bad]
            paid[idx[bad]] = k + 1
    final[alive] = x[alive]
    charges = np.where(terminated, terminal_charge(system, h, paid, steps), 0.0)
    costs += charges
    success = ~terminated & np.all(np.abs(final - system.goal) <= tol, axis=-1)
    times = np.arange(steps + 1) * h
    kept = states if record else final[:, None, :]
    return BatchRollout(times, kept, actions, costs, success, terminated, final, charges, left)


def _fused(policy, x, system, seconds, h, stop_outside_limits):
    """The same runs by :func:`~decomp_gym.closedloop.linear.run_linear`'s compiled kernel, for a
    :class:`LinearPolicy` at the system's goal, ``u0`` and ``lims`` on dynamics that have one; else ``None``.

    Returns ``(costs, terminated, final states, paid steps, left)``, the costs not yet charged."""
    from .linear import compiled_rates, run_linear

    if not isinstance(policy, LinearPolicy) or compiled_rates(system) is None:
        return None
    if not all(
        np.array_equal(a, b)
        for a, b in ((policy.goal, system.goal), (policy.u0, system.u0), (policy.lims, system.lims))
    ):
        return None
    runs = run_linear(
        system, policy.K[None], x, seconds=seconds, dt=h, stop_box=system.limits if stop_outside_limits else None
    )
    stopped = ~runs.completed[0]  # its next state left stop_box or was not finite: outside limits either way
    return runs.costs[0], stopped, runs.final_states[0], runs.stopped[0], runs.left[0] | stopped


def simulate_one(policy: Policy, x0, system: ControlProblem | None = None, **kwargs) -> Trajectory:
    """:func:`simulate` from one initial state, as a :class:`Trajectory`."""
    x0 = np.asarray(x0, dtype=float)
    if x0.ndim != 1:
        raise ValueError(f"simulate_one takes one initial state of shape (n,), got shape {x0.shape}")
    return simulate(policy, x0[None], system, record=True, **kwargs).trajectory(0)
