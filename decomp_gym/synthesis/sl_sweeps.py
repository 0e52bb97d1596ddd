"""Compiled (numba) policy evaluation of the semi-Lagrangian solver: ``V = c + P V`` swept to a tolerance.

``P`` is stored as stencils (:mod:`~.sl_stencils`): one row of ``C`` corner indices and discounted
weights per grid node. :func:`evaluate` sweeps the whole grid (Gauss-Seidel of alternating direction,
or Jacobi); :func:`evaluate_blocks` sweeps contiguous blocks of rows at once, one per thread
(:func:`sweep_block`).
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["evaluate", "evaluate_blocks", "sweep_block"]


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
