"""Compiled (numba) multilinear interpolation on a regular grid: stencils, and values read without storing them.

:class:`~.grid.Grid` reads tables through these loops. A node of a decomposition often has a small grid
(a few hundred nodes), where one numpy call per interpolation costs more than its arithmetic; these
loops do all the interpolations of an improvement in one call.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["interpolate_t", "stencils_t"]


@njit(inline="always")
def _stencil(x_t, i, lower, inv_spacing, last, strides, index, weight, col):
    """Write the multilinear stencil of point ``x_t[:, i]`` into column ``col`` of ``index`` and ``weight``.

    Corner ``c`` has bit ``k`` set for the upper node along state ``k``; its weight is the product
    over the states, in order, of ``frac`` or ``1 - frac`` in the weights' dtype.
    """
    index[0, col] = 0
    weight[0, col] = 1
    size = 1
    for k in range(x_t.shape[0]):
        t = (x_t[k, i] - lower[k]) * inv_spacing[k]
        if t != t:
            raise ValueError("interpolation at a NaN state")
        t = min(max(t, 0.0), float(last[k]))
        i0 = min(np.int64(t), last[k] - 1)
        frac = weight.dtype.type(t - i0)
        rest = weight.dtype.type(1) - frac  # in the weights' dtype, as numpy computes 1 - frac
        base = i0 * strides[k]
        for j in range(size):
            index[size + j, col] = index[j, col] + base + strides[k]
            index[j, col] += base
            weight[size + j, col] = weight[j, col] * frac
            weight[j, col] *= rest
        size *= 2


@njit(cache=True, error_model="numpy")
def stencils_t(x_t, lower, inv_spacing, last, strides, index, weight):
    """Multilinear stencils of the points ``x_t (d, N)`` into ``index`` and ``weight`` (both ``(2**d, N)``).

    Parameters
    ----------
    x_t : ndarray of float64, shape (d, N)
        Points, one row per grid state.
    lower, inv_spacing : ndarray of float64, shape (d,)
        The grid's lower corner and ``1 / spacing``; points outside the box are clamped to it.
    last : ndarray of int64, shape (d,)
        ``num_points - 1``.
    strides : ndarray of int64, shape (d,)
        Flat-index strides of the grid.
    index : ndarray of int32 or int64, shape (2**d, N)
        Written with the corners' flat node indices.
    weight : ndarray of float32 or float64, shape (2**d, N)
        Written with their weights.

    Raises
    ------
    ValueError
        If a point has a NaN coordinate (it has no cell).
    """
    for i in range(x_t.shape[1]):
        _stencil(x_t, i, lower, inv_spacing, last, strides, index, weight, i)


@njit(cache=True, error_model="numpy")
def interpolate_t(x_t, lower, inv_spacing, last, strides, table, out):
    """Multilinear interpolation of ``table (G,)`` at the points ``x_t (d, N)`` into ``out (N,)``.

    The stencils are those of :func:`stencils_t` with weights in the table's dtype; the corners are
    summed in order. Arguments as for :func:`stencils_t`; returns ``out``.
    """
    corners = 1 << x_t.shape[0]
    index = np.empty((corners, 1), dtype=np.int64)
    weight = np.empty((corners, 1), dtype=table.dtype)
    for i in range(x_t.shape[1]):
        _stencil(x_t, i, lower, inv_spacing, last, strides, index, weight, 0)
        total = table[index[0, 0]] * weight[0, 0]
        for c in range(1, corners):
            total += table[index[c, 0]] * weight[c, 0]
        out[i] = total
    return out
