"""One classic Runge-Kutta step of a system's dynamics, the input held over the step."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

__all__ = ["rk4_step"]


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
