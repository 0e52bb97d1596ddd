"""Compiled (numba) interpolation stencils of the semi-Lagrangian solver, matrix-free.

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

__all__ = ["corners", "interpolate", "stencils"]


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
