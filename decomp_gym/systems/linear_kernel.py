"""Linear dynamics ``f(x, u) = A x + B u`` with a compiled twin, so that linear systems take the fused kernels."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numba import njit

__all__ = ["LinearDynamics", "linear_rates"]


@njit(cache=True, error_model="numpy")
def linear_rates(xt, ut, p, out):
    """State derivatives ``A x + B u``, state-major: column ``i`` of ``out`` is ``f(xt[:, i], ut[:, i])``.

    Parameters
    ----------
    xt : ndarray of float64, shape (n, N)
    ut : ndarray of float64, shape (m, N)
    p : ndarray of float64, shape (n * n + n * m,)
        ``A`` then ``B``, each row-major.
    out : ndarray of float64, shape (n, N)
        Written with the derivatives; returned.
    """
    n, m = xt.shape[0], ut.shape[0]
    for i in range(n):
        for r in range(xt.shape[1]):
            total = 0.0
            for j in range(n):
                total += p[i * n + j] * xt[j, r]
            for j in range(m):
                total += p[n * n + i * m + j] * ut[j, r]
            out[i, r] = total
    return out


@dataclass(frozen=True, eq=False)
class LinearDynamics:
    """``f(x, u) = A x + B u`` on batches (complex-safe), with :func:`linear_rates` as its compiled twin.

    Parameters
    ----------
    A : array, shape (n, n)
    B : array, shape (n, m)

    Examples
    --------
    >>> f = LinearDynamics([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0]])
    >>> f(np.array([1.0, 2.0]), np.array([3.0])).tolist()
    [2.0, 3.0]
    """

    A: np.ndarray
    B: np.ndarray
    params: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        A = np.array(self.A, dtype=float)
        B = np.array(self.B, dtype=float)
        if A.ndim != 2 or A.shape[0] != A.shape[1] or B.ndim != 2 or B.shape[0] != A.shape[0]:
            raise ValueError(f"A must be (n, n) and B (n, m), got {A.shape} and {B.shape}")
        for name, value in (("A", A), ("B", B)):
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        params = np.concatenate([A.ravel(), B.ravel()])
        params.setflags(write=False)
        object.__setattr__(self, "params", params)

    def __call__(self, x, u) -> np.ndarray:
        """``A x + B u`` for batches ``x (..., n)`` and ``u (..., m)``."""
        return np.asarray(x) @ self.A.T + np.asarray(u) @ self.B.T

    def compiled(self) -> tuple[str, np.ndarray]:
        """``("linear", params)``: the compiled kernel's name and ``[A.ravel(), B.ravel()]``."""
        return "linear", np.array(self.params)
