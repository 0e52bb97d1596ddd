"""Linear state feedback on the nonlinear model, for many gains and starts at once: one RK4 over a batch.

Every run applies ``u = clip(u0 - K (x - x_d), lims)`` with its own gain ``K`` (one per tree of a
shortlist, say) and integrates ``ControlProblem.f`` with classic RK4, the input held over each step.
The stage cost ``c(x, u) h`` is summed with the discount ``gamma^(t / dt)``, exactly as
:func:`~decomp_gym.closedloop.analytic.simulate` sums it; a run is *stopped* when its next state is
not finite or leaves ``stop_box``, and then keeps its last state and its cost so far.

Two implementations of the same loop:

- a fused numba kernel, used when the system's dynamics expose a compiled kernel (``dynamics.compiled()``
  returning ``("arm", params)``, ``("quadcopter", params)`` or ``("biped", params)``): policy, cost,
  RK4 stages and checks run per block of :data:`BLOCK` samples, state-major, with no Python in the time loop;
- batched numpy on ``system.f`` otherwise (any :class:`~decomp_gym.systems.ControlProblem`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from ..systems.arm_kernel import arm_block, arm_workspace
from ..systems.biped_kernel import biped_rates
from ..systems.problem import ControlProblem
from ..systems.quadcopter_kernel import quadcopter_rates
from ..systems.rates_kernel import KERNELS as _ALL_KERNELS
from ..systems.rates_kernel import kernel_of

__all__ = ["BLOCK", "KERNELS", "LinearRuns", "compiled_rates", "run_linear"]

BLOCK = 64
#: The compiled kernels the fused runner knows, by the name ``dynamics.compiled()`` returns (the ids of
#: :data:`decomp_gym.systems.rates_kernel.KERNELS`; the linear kernel is the DP's only).
KERNELS = {name: kind for name, kind in _ALL_KERNELS.items() if name in ("arm", "quadcopter", "biped")}


@dataclass(frozen=True, eq=False)
class LinearRuns:
    """Runs of :func:`run_linear`, one row per gain and one column per start.

    Attributes
    ----------
    costs : ndarray, shape (T, S)
        Discounted cost until the end of the horizon, or until the run stopped.
    left : ndarray of bool, shape (T, S)
        The run's state left ``limits`` at some step (before it stopped).
    stopped : ndarray of int, shape (T, S)
        The step at which the run stopped (its next state was not finite or left ``stop_box``);
        ``steps`` for a run that lasted the horizon.
    final_states : ndarray, shape (T, S, n)
    steps : int
    weight : float
        ``sum_k h gamma^(k h / dt)`` over the horizon: the discounted time of a whole run.
    """

    costs: np.ndarray
    left: np.ndarray
    stopped: np.ndarray
    final_states: np.ndarray
    steps: int
    weight: float

    @property
    def completed(self) -> np.ndarray:
        """Runs that lasted the whole horizon."""
        return self.stopped >= self.steps


def compiled_rates(system: ControlProblem) -> tuple[int, np.ndarray] | None:
    """``(kernel id, params)`` when ``system.dynamics`` has a compiled kernel the fused runner knows."""
    kernel = kernel_of(system.dynamics)
    return kernel if kernel is not None and kernel[0] in KERNELS.values() else None


def run_linear(
    system: ControlProblem,
    gains,
    starts,
    *,
    seconds: float,
    dt: float | None = None,
    stop_box: np.ndarray | None = None,
    compiled: bool = True,
) -> LinearRuns:
    """Run every gain from every start on the nonlinear model (module docstring).

    Parameters
    ----------
    system : ControlProblem
    gains : array, shape (T, m, n)
    starts : array, shape (S, n)
        Initial states, shared by every gain.
    seconds : float
        Horizon.
    dt : float, optional
        RK4 step and control period; the system's ``dt`` by default.
    stop_box : array, shape (n, 2), optional
        Runs stop when they leave it (and when a state is not finite); unbounded by default.
    compiled : bool
        Use the fused kernel where the system has one (False forces the numpy path).
    """
    K = np.ascontiguousarray(gains, dtype=np.float64)
    X0 = np.atleast_2d(np.asarray(starts, dtype=np.float64))
    n, m = system.n, system.m
    if K.ndim != 3 or K.shape[1:] != (m, n):
        raise ValueError(f"gains must have shape (T, {m}, {n}) for {system.name}, got {K.shape}")
    if X0.ndim != 2 or X0.shape[1] != n:
        raise ValueError(f"starts must have shape (S, {n}) for {system.name}, got {np.shape(starts)}")
    h = system.dt if dt is None else float(dt)
    if not h > 0 or not seconds > 0:
        raise ValueError(f"seconds and dt must be positive, got seconds={seconds}, dt={dt}")
    steps = int(round(seconds / h))
    decay = system.gamma ** (h / system.dt)
    weight = float(h * np.sum(decay ** np.arange(steps)))
    box = (
        np.column_stack([np.full(n, -np.inf), np.full(n, np.inf)])
        if stop_box is None
        else np.asarray(stop_box, dtype=float)
    )
    if box.shape != (n, 2):
        raise ValueError(f"stop_box must have shape ({n}, 2), got {box.shape}")
    T, S = len(K), len(X0)
    which = np.repeat(np.arange(T), S)
    x0 = np.tile(X0, (T, 1))
    kernel = compiled_rates(system) if compiled else None
    if kernel is None:
        out = _numpy_runs(system, K, which, x0, h, decay, steps, box)
    else:
        out = _compiled_runs(system, kernel, K, which, x0, h, decay, steps, box)
    cost, left, stop, final = out
    return LinearRuns(cost.reshape(T, S), left.reshape(T, S), stop.reshape(T, S), final.reshape(T, S, n), steps, weight)


def _compiled_runs(system, kernel, K, which, x0, h, decay, steps, box):
    kind, params = kernel
    B = len(x0)
    pad = (-B) % BLOCK
    x0t = np.ascontiguousarray(np.concatenate([x0, np.tile(system.goal, (pad, 1))]).T)
    which = np.concatenate([which, np.zeros(pad, dtype=which.dtype)]).astype(np.int64)
    total = B + pad
    cost, left = np.empty(total), np.empty(total, dtype=np.bool_)
    stop, final = np.empty(total, dtype=np.int64), np.empty((system.n, total))
    # fresh writable copies: numba compiles read-only arrays (the system's frozen ones) separately
    f64 = lambda a: np.array(a, dtype=np.float64, order="C")  # noqa: E731
    _linear_runs(
        kind,
        f64(params),
        x0t,
        f64(K),
        which,
        f64(system.goal),
        f64(system.u0),
        f64(system.lims[:, 0]),
        f64(system.lims[:, 1]),
        f64(system.limits[:, 0]),
        f64(system.limits[:, 1]),
        f64(box[:, 0]),
        f64(box[:, 1]),
        f64(system.Q),
        f64(system.R),
        h,
        decay,
        steps,
        cost,
        left,
        stop,
        final,
    )
    return cost[:B], left[:B], stop[:B], final.T[:B]


def _numpy_runs(system, K, which, x0, h, decay, steps, box):
    from ..synthesis.dynamics import rk4_step

    B, n = x0.shape
    x = x0.copy()
    gain = K[which]
    lo_u, hi_u = system.lims[:, 0], system.lims[:, 1]
    lo, hi = system.limits[:, 0], system.limits[:, 1]
    cost = np.zeros(B)
    left = np.zeros(B, dtype=bool)
    stop = np.full(B, steps, dtype=np.int64)
    alive = np.ones(B, dtype=bool)
    w = h
    for k in range(steps):
        idx = np.flatnonzero(alive)
        if idx.size == 0:
            break
        xs = x[idx]
        u = np.clip(system.u0 - np.einsum("bji,bi->bj", gain[idx], xs - system.goal), lo_u, hi_u)
        cost[idx] += w * system.stage_cost(xs, u)
        w *= decay
        nxt = rk4_step(system.f, xs, u, h)
        with np.errstate(invalid="ignore"):
            out = ~np.all((nxt >= box[:, 0]) & (nxt <= box[:, 1]), axis=-1)
            left[idx[~out]] |= ~np.all((nxt[~out] >= lo) & (nxt[~out] <= hi), axis=-1)
        stop[idx[out]] = k + 1
        alive[idx[out]] = False
        x[idx[~out]] = nxt[~out]
    return cost, left, stop, x


# ---- the fused kernel ------------------------------------------------------------------------------


@njit(inline="always")
def _rates(kind, params, arm, work, L, xt, ut, out):
    if kind == 0:
        H, w, g = arm
        arm_block(xt, ut, H, w, g, out, work, L)
    elif kind == 1:
        quadcopter_rates(xt, ut, params, out)
    else:
        biped_rates(xt, ut, params, out)


@njit(cache=True, error_model="numpy")
def _linear_runs(
    kind,
    params,
    x0t,
    gains,
    which,
    goal,
    u0,
    ulo,
    uhi,
    lo,
    hi,
    slo,
    shi,
    Q,
    R,
    h,
    decay,
    steps,
    cost,
    left,
    stop,
    final,
):  # pragma: no cover - compiled
    """The loop of :func:`run_linear` over blocks of ``BLOCK`` samples (``x0t`` state-major, padded)."""
    n, B = x0t.shape
    m = u0.shape[0]
    x, st, e = np.empty((n, BLOCK)), np.empty((n, BLOCK)), np.empty((n, BLOCK))
    u, du, c = np.empty((m, BLOCK)), np.empty((m, BLOCK)), np.empty(BLOCK)
    G = np.empty((m, n, BLOCK))
    k1, k2, k3, k4 = np.empty((n, BLOCK)), np.empty((n, BLOCK)), np.empty((n, BLOCK)), np.empty((n, BLOCK))
    alive = np.empty(BLOCK, dtype=np.bool_)
    inside, kept = np.empty(BLOCK, dtype=np.bool_), np.empty(BLOCK, dtype=np.bool_)
    if kind == 0:  # the arm's constants, sliced once
        arm = (params[: m * m].reshape((m, m)), params[m * m : m * m + m], params[m * m + m])
    else:
        arm = (np.zeros((m, m)), np.zeros(m), 0.0)
    work, L = arm_workspace(m)
    half, sixth = 0.5 * h, h / 6.0
    for start in range(0, B, BLOCK):
        for r in range(BLOCK):
            for i in range(n):
                x[i, r] = x0t[i, start + r]
            for j in range(m):
                for i in range(n):
                    G[j, i, r] = gains[which[start + r], j, i]
            alive[r] = True
            stop[start + r] = steps
            left[start + r] = False
            cost[start + r] = 0.0
        live = BLOCK
        w = h
        for k in range(steps):
            for i in range(n):
                for r in range(BLOCK):
                    e[i, r] = x[i, r] - goal[i]
            c[:] = 0.0
            for i in range(n):
                for j in range(n):
                    q = Q[i, j]
                    if q != 0.0:
                        for r in range(BLOCK):
                            c[r] += q * e[i, r] * e[j, r]
            for j in range(m):
                du[j, :] = 0.0
                for i in range(n):
                    for r in range(BLOCK):
                        du[j, r] -= G[j, i, r] * e[i, r]
                for r in range(BLOCK):
                    v = min(max(u0[j] + du[j, r], ulo[j]), uhi[j])
                    u[j, r] = v
                    du[j, r] = v - u0[j]
            for j in range(m):
                for l in range(m):  # noqa: E741
                    q = R[j, l]
                    if q != 0.0:
                        for r in range(BLOCK):
                            c[r] += q * du[j, r] * du[l, r]
            for r in range(BLOCK):
                if alive[r]:
                    cost[start + r] += w * c[r]
            w *= decay
            _rates(kind, params, arm, work, L, x, u, k1)
            for i in range(n):
                for r in range(BLOCK):
                    st[i, r] = x[i, r] + half * k1[i, r]
            _rates(kind, params, arm, work, L, st, u, k2)
            for i in range(n):
                for r in range(BLOCK):
                    st[i, r] = x[i, r] + half * k2[i, r]
            _rates(kind, params, arm, work, L, st, u, k3)
            for i in range(n):
                for r in range(BLOCK):
                    st[i, r] = x[i, r] + h * k3[i, r]
            _rates(kind, params, arm, work, L, st, u, k4)
            # x + (h / 6) (k1 + 2 (k2 + k3) + k4), the order of operations of synthesis.dynamics.rk4_step
            for i in range(n):
                for r in range(BLOCK):
                    st[i, r] = x[i, r] + (((k2[i, r] + k3[i, r]) * 2.0 + k1[i, r]) + k4[i, r]) * sixth
            # the checks run along the samples (vectorised); NaN fails every comparison
            inside[:] = True
            kept[:] = True
            for i in range(n):
                for r in range(BLOCK):
                    v = st[i, r]
                    inside[r] &= (v >= lo[i]) & (v <= hi[i])
                    kept[r] &= (v >= slo[i]) & (v <= shi[i])
            for r in range(BLOCK):
                if alive[r] and not kept[r]:
                    alive[r] = False
                    stop[start + r] = k + 1
                    live -= 1
                elif alive[r] and not inside[r]:
                    left[start + r] = True
            for i in range(n):
                for r in range(BLOCK):
                    if alive[r]:
                        x[i, r] = st[i, r]
            if live == 0:
                break
        for r in range(BLOCK):
            for i in range(n):
                final[i, start + r] = x[i, r]
