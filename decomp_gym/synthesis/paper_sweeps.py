"""Bellman sweeps of a fixed policy: ``V <- c + P V`` with a sparse stencil matrix ``P``.

For a fixed policy the next state of every grid node is fixed, so the interpolation stencils are
computed once per policy; ``P`` has one row per grid node with the ``2**d`` corner weights of that
node's next state, times ``gamma``. The goal node's row and cost are zero, so its value stays 0.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["NumpySweeps", "make_sweeps", "sweep_until"]


@njit(cache=True, error_model="numpy")
def sweep_until(indptr, indices, data, cost, value, max_sweeps, gtol):
    """Bellman sweeps ``V <- c + P V`` of a CSR matrix ``P`` until ``max|dV| < gtol``.

    Each row is summed as scipy's ``csr_matvec`` sums it: from the cost, corner by corner, in the
    dtype of the arrays.

    Parameters
    ----------
    indptr, indices, data : ndarray
        ``P`` in CSR form.
    cost : ndarray, shape (G,)
        Same dtype as ``data`` and ``value``.
    value : ndarray, shape (G,)
        Start value; not modified.
    max_sweeps : int
        At most this many sweeps.
    gtol : float
        Stop after the first sweep that changes no entry by ``gtol`` or more; a negative value
        runs every sweep. A NaN change never counts as converged.

    Returns
    -------
    value : ndarray, shape (G,)
    sweeps : int
        Sweeps done.
    """
    G = cost.size
    old = value.copy()
    new = np.empty_like(old)
    for sweep in range(1, max_sweeps + 1):
        change = 0.0
        finite = True
        for i in range(G):
            total = cost[i]
            for jj in range(indptr[i], indptr[i + 1]):
                total += data[jj] * old[indices[jj]]
            new[i] = total
            step = abs(total - old[i])
            if step > change:
                change = step
            elif step != step:
                finite = False
        old, new = new, old
        if gtol >= 0 and finite and change < gtol:
            return old, sweep
    return old, max_sweeps


class NumpySweeps:
    """Policy evaluation on the CPU: a compiled loop over the CSR rows (:func:`sweep_until`).

    Parameters
    ----------
    index : ndarray of int32 or int64, shape (G, K)
        Corner node indices of each node's next state.
    weight : ndarray, shape (G, K)
        Corner weights times ``gamma``, zero on the goal row; float32 or float64.
    cost : ndarray, shape (G,)
        Stage cost ``c dt`` of the policy, zero at the goal; same dtype as ``weight``.
    copy : bool
        Copy the arrays (default). With False the operator takes them over and :meth:`set_rows`
        writes into them, which saves their memory.
    """

    def __init__(self, index: np.ndarray, weight: np.ndarray, cost: np.ndarray, copy: bool = True) -> None:
        G, K = index.shape
        self.size = G
        self.dtype = weight.dtype
        itype = np.int32 if G * K < 2**31 else np.int64
        self.indptr = np.arange(0, G * K + 1, K, dtype=itype)
        self.indices = np.array(index, dtype=itype, copy=copy or None).reshape(-1)
        self.data = np.array(weight, copy=copy or None).reshape(-1)
        self.cost = np.array(cost, dtype=self.dtype, copy=copy or None)

    def set_rows(self, rows: np.ndarray, index: np.ndarray, weight: np.ndarray, cost: np.ndarray) -> None:
        """Replace the stencils and costs of grid nodes ``rows`` (a policy change there)."""
        K = self.indptr[1]
        self.indices.reshape(-1, K)[rows] = index
        self.data.reshape(-1, K)[rows] = weight
        self.cost[rows] = cost

    def apply(self, value: np.ndarray) -> np.ndarray:
        """One sweep: ``c + P V``."""
        return self.run(value, 1, None)[0]

    def run(self, value: np.ndarray, max_sweeps: int, gtol: float | None) -> tuple[np.ndarray, int]:
        """Sweep until ``max|dV| < gtol`` or ``max_sweeps`` sweeps, in one compiled loop.

        Returns
        -------
        value : ndarray, shape (G,)
        sweeps : int
            Sweeps done.
        """
        value = np.ascontiguousarray(value, dtype=self.dtype)
        return sweep_until(
            self.indptr,
            self.indices,
            self.data,
            self.cost,
            value,
            int(max_sweeps),
            -1.0 if gtol is None else float(gtol),
        )


def make_sweeps(
    index: np.ndarray,
    weight: np.ndarray,
    cost: np.ndarray,
    backend: str = "numpy",
    device: str = "cpu",
    copy: bool = True,
):
    """The sweep operator of ``backend`` (``"numpy"`` or ``"torch"``), with the interface of :class:`NumpySweeps`."""
    if backend == "numpy":
        return NumpySweeps(index, weight, cost, copy=copy)
    if backend == "torch":
        from .torch_backend import TorchSweeps

        return TorchSweeps(index, weight, cost, device=device)
    raise ValueError(f"backend must be 'numpy' or 'torch', got {backend!r}")
