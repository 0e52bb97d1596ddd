"""Compiled (numba) loops of the semi-Lagrangian solver: interpolation stencils and policy evaluation.

Two interpolations on a regular grid, both matrix-free (a point's corners are found from its
coordinates, never looked up in a stored matrix):

- multilinear: the ``2**d`` corners of the enclosing cell;
- simplex (Kuhn triangulation, Munos & Moore): the ``d + 1`` corners of the simplex of the cell
  that holds the point. Sorting the fractional coordinates ``t_(1) >= ... >= t_(d)`` gives the
  corners ``base``, ``base + e_(1)``, ``base + e_(1) + e_(2)``, ... with weights ``1 - t_(1)``,
  ``t_(1) - t_(2)``, ..., ``t_(d)``: exact for affine functions, non-negative, summing to 1.

Stencils are row-major (one row of ``C`` corners per point), the layout the Gauss-Seidel sweeps read.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["corners", "evaluate", "evaluate_blocks", "interpolate", "stencils", "sweep_block"]


def corners(d: int, simplex: bool) -> int:
    """Corners per point: ``d + 1`` for the simplex interpolation, ``2**d`` for the multilinear one."""
    return d + 1 if simplex else 2**d


@njit(inline="always")
def _cell(x_t, i, lower, inv_spacing, last, frac, base_index):
    """Cell coordinates of point ``x_t[:, i]``: fractions into ``frac``; returns the base node's flat index.

    A NaN coordinate is read as the lower bound (callers check for NaN: :func:`_nan_column`)."""
    base = 0
    for k in range(x_t.shape[0]):
        t = (x_t[k, i] - lower[k]) * inv_spacing[k]
        t = min(max(t, 0.0), float(last[k])) if t == t else 0.0
        i0 = min(np.int64(t), last[k] - 1)
        frac[k] = t - i0
        base += i0 * base_index[k]
    return base


@njit(inline="always")
def _nan_column(x_t, i):
    """Whether point ``x_t[:, i]`` has a NaN coordinate."""
    for k in range(x_t.shape[0]):
        if x_t[k, i] != x_t[k, i]:
            return True
    return False


@njit(inline="always")
def _simplex_row(x_t, i, lower, inv_spacing, last, strides, frac, order, index, weight, row):
    d = x_t.shape[0]
    base = _cell(x_t, i, lower, inv_spacing, last, frac, strides)
    # insertion sort of the states by decreasing fraction (d is small)
    for k in range(d):
        order[k] = k
    for k in range(1, d):
        j = k
        while j > 0 and frac[order[j - 1]] < frac[order[j]]:
            order[j - 1], order[j] = order[j], order[j - 1]
            j -= 1
    index[row, 0] = base
    previous = 1.0
    for k in range(d):
        t = frac[order[k]]
        weight[row, k] = previous - t
        previous = t
        base += strides[order[k]]
        index[row, k + 1] = base
    weight[row, d] = previous


@njit(inline="always")
def _multilinear_row(x_t, i, lower, inv_spacing, last, strides, frac, index, weight, row):
    d = x_t.shape[0]
    base = _cell(x_t, i, lower, inv_spacing, last, frac, strides)
    index[row, 0] = base
    weight[row, 0] = 1.0
    size = 1
    for k in range(d):
        t = frac[k]
        for j in range(size):
            index[row, size + j] = index[row, j] + strides[k]
            weight[row, size + j] = weight[row, j] * t
            weight[row, j] *= 1.0 - t
        size *= 2


@njit(inline="always")
def _row(x_t, i, lower, inv_spacing, last, strides, simplex, frac, order, index, weight):
    """The stencil of point ``x_t[:, i]`` into row 0 of ``index`` and ``weight``."""
    if simplex:
        _simplex_row(x_t, i, lower, inv_spacing, last, strides, frac, order, index, weight, 0)
    else:
        _multilinear_row(x_t, i, lower, inv_spacing, last, strides, frac, index, weight, 0)


@njit(cache=True, error_model="numpy")
def stencils(x_t, lower, inv_spacing, last, strides, simplex, scale, index, weight):
    """Interpolation stencils of the points ``x_t (d, N)`` into ``index`` and ``weight`` (both ``(N, C)``).

    Parameters
    ----------
    x_t : ndarray of float64, shape (d, N)
        Points, one row per grid state; points outside the box are clamped to it.
    lower, inv_spacing : ndarray of float64, shape (d,)
        The grid's lower corner and ``1 / spacing``.
    last : ndarray of int64, shape (d,)
        ``num_points - 1``.
    strides : ndarray of int64, shape (d,)
        Flat-index strides of the grid (C order).
    simplex : bool
        Kuhn-simplex (``C = d + 1``) or multilinear (``C = 2**d``) corners.
    scale : ndarray of float64, shape (N,)
        Each row's weights are multiplied by this (the discount of the step).
    index : ndarray of int32 or int64, shape (N, C)
    weight : ndarray of float32 or float64, shape (N, C)

    Raises
    ------
    ValueError
        If a point has a NaN coordinate.
    """
    d = x_t.shape[0]
    frac = np.empty(d)
    order = np.empty(d, dtype=np.int64)
    C = index.shape[1]
    row_i = np.empty((1, C), dtype=np.int64)
    row_w = np.empty((1, C))
    for i in range(x_t.shape[1]):
        if _nan_column(x_t, i):
            raise ValueError("interpolation at a NaN state")
        _row(x_t, i, lower, inv_spacing, last, strides, simplex, frac, order, row_i, row_w)
        for c in range(C):
            index[i, c] = row_i[0, c]
            weight[i, c] = row_w[0, c] * scale[i]


@njit(cache=True, error_model="numpy")
def interpolate(x_t, lower, inv_spacing, last, strides, simplex, table, out):
    """Interpolation of ``table (G,)`` at the points ``x_t (d, N)`` into ``out (N,)``; returns ``out``.

    Arguments as for :func:`stencils`; nothing is stored.
    """
    d = x_t.shape[0]
    frac = np.empty(d)
    order = np.empty(d, dtype=np.int64)
    C = d + 1 if simplex else 1 << d
    row_i = np.empty((1, C), dtype=np.int64)
    row_w = np.empty((1, C))
    for i in range(x_t.shape[1]):
        if _nan_column(x_t, i):
            raise ValueError("interpolation at a NaN state")
        _row(x_t, i, lower, inv_spacing, last, strides, simplex, frac, order, row_i, row_w)
        total = 0.0
        for c in range(C):
            total += row_w[0, c] * table[row_i[0, c]]
        out[i] = total
    return out


@njit(cache=True, error_model="numpy")
def evaluate(index, weight, cost, value, rtol, max_sweeps, gauss_seidel):
    """Policy evaluation ``V = c + P V`` (``P`` the discounted stencils) to a relative tolerance.

    Gauss-Seidel updates ``value`` in place, alternating the sweep direction (forward, then
    backward), so that values travel across the grid both ways within two sweeps; Jacobi computes
    each sweep from the previous one. Both solve each row for its own node (a step that stays in
    its cell, or is held at the box, weighs its own node: ``V_i = (c_i + sum_{j != i} P_ij V_j) /
    (1 - P_ii)``), and both stop after the first sweep whose largest change is below ``rtol * max|V|``.

    Parameters
    ----------
    index : ndarray of int, shape (G, C)
    weight : ndarray, shape (G, C)
        Corner weights times the step's discount (a goal row is all zero).
    cost : ndarray, shape (G,)
    value : ndarray, shape (G,)
        Start value, overwritten with the result.
    rtol : float
    max_sweeps : int
    gauss_seidel : bool

    Returns
    -------
    sweeps : int
        Sweeps done.
    change : float
        The last sweep's largest change relative to ``max|V|`` (NaN if the value is not finite).
    """
    G, C = index.shape
    other = np.empty_like(value) if not gauss_seidel else value
    change = np.inf
    for sweep in range(1, max_sweeps + 1):
        largest = 0.0
        scale = 0.0
        finite = True
        forward = (sweep % 2 == 1) or not gauss_seidel
        for step in range(G):
            i = step if forward else G - 1 - step
            total = cost[i]
            diagonal = 0.0
            for c in range(C):
                j = index[i, c]
                if j == i:
                    diagonal += weight[i, c]
                else:
                    total += weight[i, c] * value[j]
            if diagonal != 0.0:
                total /= 1.0 - diagonal
            diff = abs(total - value[i])
            if diff > largest:
                largest = diff
            elif diff != diff:
                finite = False
            if abs(total) > scale:
                scale = abs(total)
            other[i] = total
        if not gauss_seidel:
            value[:] = other
        if not finite:
            return sweep, np.nan
        change = largest / scale if scale > 0 else 0.0
        if change < rtol:
            return sweep, change
    return max_sweeps, change


@njit(cache=True, error_model="numpy", nogil=True)
def sweep_block(index, weight, cost, value, previous, start, stop, forward, gauss_seidel):
    """One sweep of ``V = c + P V`` over the rows ``start:stop``, in place in ``value``.

    A row reads the rows of its own block from ``value`` (Gauss-Seidel: those already swept this sweep are
    new) and every other row from ``previous``, the value before the sweep; with ``gauss_seidel`` False it
    reads only ``previous`` (Jacobi). So blocks swept at once, each by its own thread, write disjoint rows and
    read nothing another block writes: the result depends on the blocks, not on the threads or their order.
    Each row is solved for its own node, as in :func:`evaluate`.

    Returns
    -------
    largest : float
        The largest change of a row's value.
    scale : float
        The largest ``|V|`` of the block after the sweep.
    finite : bool
        False if a row's value is NaN.
    """
    largest = 0.0
    scale = 0.0
    finite = True
    own_start = start if gauss_seidel else stop
    for step in range(stop - start):
        i = start + step if forward else stop - 1 - step
        total = cost[i]
        diagonal = 0.0
        for c in range(index.shape[1]):
            j = index[i, c]
            if j == i:
                diagonal += weight[i, c]
            elif own_start <= j < stop:
                total += weight[i, c] * value[j]
            else:
                total += weight[i, c] * previous[j]
        if diagonal != 0.0:
            total /= 1.0 - diagonal
        diff = abs(total - value[i])
        if diff > largest:
            largest = diff
        elif diff != diff:
            finite = False
        if abs(total) > scale:
            scale = abs(total)
        value[i] = total
    return largest, scale, finite


def evaluate_blocks(index, weight, cost, value, rtol, max_sweeps, gauss_seidel, blocks, threads):
    """:func:`evaluate` with the grid's rows cut into ``blocks`` contiguous blocks, swept at once by ``threads``
    threads (:func:`sweep_block`: a block reads the others' values from before the sweep).

    Gauss-Seidel alternates the direction of every block's sweep, as :func:`evaluate` does. With one block it
    is :func:`evaluate`'s sweep, value for value; Jacobi is the same for any number of blocks. More blocks let
    more threads work, and carry a value across a block's edge one sweep late, so the sweeps count may
    grow a little; the result depends on ``blocks``, never on ``threads``.

    Returns
    -------
    sweeps : int
    change : float
        As :func:`evaluate`'s.
    """
    G = index.shape[0]
    edges = np.linspace(0, G, blocks + 1).round().astype(np.int64)
    previous = np.empty_like(value)
    pool = None
    if threads > 1 and blocks > 1:
        from concurrent.futures import ThreadPoolExecutor

        pool = ThreadPoolExecutor(min(threads, blocks))
    change = np.inf
    try:
        for sweep in range(1, max_sweeps + 1):
            np.copyto(previous, value)
            forward = (sweep % 2 == 1) or not gauss_seidel

            def run(b, forward=forward):
                return sweep_block(index, weight, cost, value, previous, edges[b], edges[b + 1], forward, gauss_seidel)

            parts = list(pool.map(run, range(blocks))) if pool is not None else [run(b) for b in range(blocks)]
            largest = max(p[0] for p in parts)
            scale = max(p[1] for p in parts)
            if not all(p[2] for p in parts):
                return sweep, np.nan
            change = largest / scale if scale > 0 else 0.0
            if change < rtol:
                return sweep, change
        return max_sweeps, change
    finally:
        if pool is not None:
            pool.shutdown()
