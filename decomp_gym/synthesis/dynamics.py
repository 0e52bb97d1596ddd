"""One classic Runge-Kutta step of a system's dynamics, the input held over the step (in numpy on any ``f``, or
compiled where the dynamics have a compiled twin), and the DP's check that a step is finite."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numba import njit

from ..systems.rates_kernel import kernel_of, rates

__all__ = ["check_finite_step", "rk4_step", "rk4_step_compiled"]


def rk4_step(
    f: Callable[[np.ndarray, np.ndarray], np.ndarray],
    x: np.ndarray,
    u: np.ndarray,
    dt: float,
    limits: np.ndarray | None = None,
    free: np.ndarray | None = None,
) -> np.ndarray:
    """Advance ``x`` by one RK4 step of length ``dt`` with ``u`` held constant.

    Parameters
    ----------
    f : callable
        ``f(x, u) -> dx/dt`` on batches.
    x : array, shape (..., n)
        States.
    u : array, shape (..., m)
        Inputs, broadcastable against ``x``'s batch shape.
    dt : float
        Step length.
    limits : array, shape (n, 2), optional
        When given, the new state is clipped to this box (no angle wrapping), as in the DP.
    free : array of bool, shape (n,) or (..., n), optional
        States that move; the others are held (their derivative is zeroed in every stage). This is how
        a node's subproblem holds the states outside ``X^_v`` at the goal. Per-row masks let one call
        serve several nodes' subproblems.

    Returns
    -------
    ndarray, shape (..., n)
        In ``x``'s memory layout: a state-major batch (``x.T`` C-contiguous, as
        :meth:`~decomp_gym.synthesis.paper_scheme.Subproblem.batch` builds it) stays state-major,
        and so does every intermediate stage that ``f`` sees.
    """
    mask = None if free is None or np.all(free) else np.asarray(free, dtype=float)
    half = 0.5 * dt
    k1 = f(x, u)
    stage = _buffer(x, k1)
    k2 = _own(f(_stage(x, half, k1, mask, stage), u), stage)
    k3 = _own(f(_stage(x, half, k2, mask, stage), u), stage)
    # k2 + k3 now, so that the last stage can reuse the stage buffer
    total = np.add(k2, k3)
    k4 = f(_stage(x, dt, k3, mask, stage), u)
    # x + (dt / 6) (k1 + 2 (k2 + k3) + k4), in that order of operations, with the held states'
    # derivatives zeroed: the mask (0 or 1) applied once to the sum gives the same numbers as
    # applied to every k
    total *= 2.0
    total += k1
    total += k4
    if mask is not None:
        total *= mask
    total *= dt / 6.0
    total += x
    if limits is not None:
        limits = np.asarray(limits)
        np.maximum(total, limits[:, 0], out=total)
        np.minimum(total, limits[:, 1], out=total)
    return total


def rk4_step_compiled(
    system, x: np.ndarray, u: np.ndarray, dt: float, limits: np.ndarray | None = None, free: np.ndarray | None = None
) -> np.ndarray | None:
    """:func:`rk4_step` of ``system.f`` in one compiled call, or ``None`` when its dynamics have no compiled twin
    (:func:`~decomp_gym.systems.rates_kernel.kernel_of`).

    For batches ``x (N, n)``, ``u (N, m)`` (or ``(m,)``) of real states and inputs of ``system``, ``free`` of shape
    ``(n,)`` or None; other shapes raise ``ValueError`` (the kernel reads them unchecked). The
    operations are :func:`rk4_step`'s, in its order, on the same compiled rates its ``f`` reaches, so the two agree
    to round-off; what it saves is the numpy calls of every stage, which dominate a step of a few rows (the DDP
    estimate's forward passes: one step of a handful of starts at a time).
    """
    kernel = kernel_of(system.dynamics)
    if kernel is None or np.iscomplexobj(x) or np.iscomplexobj(u) or (free is not None and np.ndim(free) != 1):
        return None
    x, u = np.asarray(x, dtype=np.float64), np.asarray(u, dtype=np.float64)
    n, m = system.n, system.m
    if x.ndim != 2 or x.shape[1] != n or u.shape[-1:] != (m,) or u.ndim > 2 or (u.ndim == 2 and len(u) != len(x)):
        raise ValueError(f"x and u must have shapes (N, {n}) and (N, {m}) or ({m},), got {x.shape} and {u.shape}")
    if (free is not None and np.shape(free) != (n,)) or (limits is not None and np.shape(limits) != (n, 2)):
        raise ValueError(f"free and limits must have shapes ({n},) and ({n}, 2)")
    kind, params = kernel
    xt = np.ascontiguousarray(x.T)
    ut = np.ascontiguousarray(np.broadcast_to(u, (len(x), m)).T)
    mask = np.ones(n) if free is None else np.asarray(free, dtype=np.float64)
    box = np.zeros((n, 2)) if limits is None else np.ascontiguousarray(limits, dtype=np.float64)
    out = np.empty_like(xt)
    _rk4_kernel(kind, params, xt, ut, float(dt), mask, box[:, 0].copy(), box[:, 1].copy(), limits is not None, out)
    return out.T


@njit(cache=True, error_model="numpy")
def _rk4_kernel(kind, params, xt, ut, dt, mask, lo, hi, clip, out):  # pragma: no cover - compiled
    """:func:`rk4_step` on state-major ``xt (n, N)``, ``ut (m, N)``: the same stages in the same order."""
    n, N = xt.shape
    k1, k2, k3, k4 = np.empty((n, N)), np.empty((n, N)), np.empty((n, N)), np.empty((n, N))
    stage = np.empty((n, N))
    half = 0.5 * dt
    rates(kind, params, xt, ut, k1)
    for i in range(n):
        for r in range(N):
            stage[i, r] = k1[i, r] * mask[i] * half + xt[i, r]
    rates(kind, params, stage, ut, k2)
    for i in range(n):
        for r in range(N):
            stage[i, r] = k2[i, r] * mask[i] * half + xt[i, r]
    rates(kind, params, stage, ut, k3)
    for i in range(n):
        for r in range(N):
            stage[i, r] = k3[i, r] * mask[i] * dt + xt[i, r]
    rates(kind, params, stage, ut, k4)
    sixth = dt / 6.0
    for i in range(n):
        for r in range(N):
            v = ((((k2[i, r] + k3[i, r]) * 2.0 + k1[i, r]) + k4[i, r]) * mask[i]) * sixth + xt[i, r]
            if clip:  # as np.maximum then np.minimum: a NaN stays NaN
                if v < lo[i]:
                    v = lo[i]
                elif v > hi[i]:
                    v = hi[i]
            out[i, r] = v


def check_finite_step(system, x: np.ndarray, u: np.ndarray, nxt: np.ndarray) -> None:
    """Raise ``ValueError`` naming the system and the first ``(x, u)`` whose step ``nxt`` is not finite.

    The DP reads its tables at the next states, so a step that is NaN or infinite (dynamics that are not
    finite somewhere in ``limits`` x ``lims``) has no value: the solve stops there, rather than
    interpolating at a NaN state or storing a NaN value.

    Parameters
    ----------
    system : ControlProblem
    x : array, shape (N, n)
    u : array, shape (N, m)
    nxt : array, shape (N, k)
        The step's result per sample (any of its states).
    """
    finite = np.isfinite(nxt).all(axis=1)
    if finite.all():
        return
    i = int(np.flatnonzero(~finite)[0])
    state = ", ".join(f"{name}={value:.4g}" for name, value in zip(system.state_names, np.real(x[i])))
    action = ", ".join(f"{name}={value:.4g}" for name, value in zip(system.input_names, np.real(u[i])))
    raise ValueError(
        f"dynamics of system {system.name!r} give a step that is not finite from {state} with {action} "
        f"({int((~finite).sum())} of {len(finite)} steps of this batch): the DP needs f finite over limits and lims"
    )


def _own(k: np.ndarray, state: np.ndarray) -> np.ndarray:
    """``k``, copied if it shares memory with ``state``: f may hand back a view of its input, and the
    next stage overwrites that buffer."""
    return k.copy() if np.may_share_memory(k, state) else k


def _stage(x: np.ndarray, scale: float, k: np.ndarray, mask: np.ndarray | None, out: np.ndarray) -> np.ndarray:
    """``x + scale * (k * mask)`` into ``out``, without temporaries."""
    if mask is None:
        np.multiply(k, scale, out=out)
    else:
        np.multiply(k, mask, out=out)
        out *= scale
    out += x
    return out


def _buffer(x: np.ndarray, k: np.ndarray) -> np.ndarray:
    """A buffer for the stages: ``x``'s memory layout when the shapes agree, so a state-major batch
    (``x.T`` contiguous) stays contiguous through every operation."""
    shape = np.broadcast_shapes(np.shape(x), np.shape(k))
    dtype = np.result_type(x, k, float)
    if np.shape(x) == shape:
        return np.empty_like(x, dtype=dtype)
    return np.empty(shape, dtype=dtype)
