"""One classic Runge-Kutta step of a system's dynamics, the input held over the step."""

from __future__ import annotations

from typing import Callable

import numpy as np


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
    """
    mask = None if free is None or np.all(free) else np.asarray(free, dtype=float)

    def deriv(state: np.ndarray) -> np.ndarray:
        k = f(state, u)
        return k * mask if mask is not None else k

    half = 0.5 * dt
    k1 = deriv(x)
    k2 = deriv(x + half * k1)
    k3 = deriv(x + half * k2)
    k4 = deriv(x + dt * k3)
    out = x + (dt / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)
    if limits is not None:
        limits = np.asarray(limits)
        np.clip(out, limits[:, 0], limits[:, 1], out=out)
    return out
