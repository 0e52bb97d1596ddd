"""The fused semi-Lagrangian backup: RK4 over ``h``, discounted cost, interpolation and the input search in one pass.

For systems whose dynamics have a compiled twin (:func:`~decomp_gym.systems.rates_kernel.kernel_of`),
:func:`backup` does per block of :data:`BLOCK` grid nodes what :class:`~.semi_lagrangian.SemiLagrangianRun`
does in numpy over chunks: the one-step values of the current action, the coordinate search over each
own input (``levels`` values over ``lims``, then ``refinements`` rounds of a halving offset, an action
kept only where it improves by more than ``margin``), and the stencil, cost and discount of the chosen
action. Nothing per candidate is stored. The loop is serial, because numba's OpenMP layer (``prange``) makes a later
``fork`` (``solve(workers=...)``) abort; it releases the GIL instead (``nogil``), so that the semi-Lagrangian
settings' ``threads`` Python threads run independent chunks at once.
The numbers are those of the numpy path up to round-off (a step cut at the box is cut only for the
nodes that leave; with ``boundary="exit"`` such a step ends in the exit value, its stencil weights 0).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..systems.rates_kernel import rates
from .sl_stencils import _nan_column, _row

__all__ = ["BLOCK", "COORDINATE", "GRID", "LOCAL", "SEARCHES", "STORE", "backup"]

BLOCK = 64

STORE, COORDINATE, GRID, LOCAL = 0, 1, 2, 3
"""What :func:`backup` does before it stores: nothing (the current action's backup), the coordinate search, the
search over every combination of the inputs' levels followed by the coordinate refinements, or the refinements
alone around the current action (starting a level spacing away)."""

SEARCHES = {"coordinate": COORDINATE, "grid": GRID, "local": LOCAL}


@njit(error_model="numpy")
def _transition(
    kind, params, x, u, st, k1, k2, k3, k4, dims, inv_spacing, lo, hi, goal_x, Qv, Rs, sub_inputs, u0, step, nxt, out
):
    """The backup of every column of ``x`` with inputs ``u``: next states into ``nxt (d, nb)``, and into
    ``out (3, nb)`` the cost, the discount and ``h``. ``st`` holds ``x`` in the rows outside ``dims``."""
    dt, h_max, courant, log_gamma, exit_step = step[0], step[1], step[2], step[3], step[4] != 0.0
    absorb, exit_value, discounted = step[5] != 0.0, step[6], step[7] != 0.0
    rate = log_gamma / dt
    d, nb = nxt.shape
    rates(kind, params, x, u, k1)
    for r in range(nb):
        speed = 0.0
        for a in range(d):
            s = abs(k1[dims[a], r]) * inv_spacing[a]
            if s > speed:
                speed = s
        h = courant / speed if speed > 0.0 else h_max
        out[2, r] = min(max(h, dt), h_max)
    for a in range(d):
        i = dims[a]
        for r in range(nb):
            st[i, r] = (0.5 * out[2, r]) * k1[i, r] + x[i, r]
    rates(kind, params, st, u, k2)
    for a in range(d):
        i = dims[a]
        for r in range(nb):
            st[i, r] = (0.5 * out[2, r]) * k2[i, r] + x[i, r]
    rates(kind, params, st, u, k3)
    for a in range(d):
        i = dims[a]
        for r in range(nb):
            st[i, r] = out[2, r] * k3[i, r] + x[i, r]
    rates(kind, params, st, u, k4)
    for a in range(d):
        i = dims[a]
        for r in range(nb):
            st[i, r] = x[i, r]  # the rows of dims back to the grid node, for the next call
            nxt[a, r] = (((k1[i, r] + 2.0 * k2[i, r]) + 2.0 * k3[i, r]) + k4[i, r]) * (out[2, r] / 6.0) + x[i, r]
    for r in range(nb):
        h = out[2, r]
        leaves = False
        for a in range(d):
            if nxt[a, r] > hi[a] or nxt[a, r] < lo[a]:
                leaves = True
        if exit_step and leaves:
            share = 1.0
            for a in range(d):
                start, end = x[dims[a], r], nxt[a, r]
                if end > hi[a]:
                    share = min(share, (hi[a] - start) / (end - start))
                elif end < lo[a]:
                    share = min(share, (lo[a] - start) / (end - start))
            if share < 1.0:
                share = max(share, min(1.0, dt / h))
                for a in range(d):
                    start = x[dims[a], r]
                    nxt[a, r] = start + share * (nxt[a, r] - start)
                h *= share
        c0, c1 = 0.0, 0.0
        for a in range(d):
            nxt[a, r] = min(max(nxt[a, r], lo[a]), hi[a])
        for a in range(d):
            e0 = x[dims[a], r] - goal_x[dims[a]]
            e1 = nxt[a, r] - goal_x[dims[a]]
            for b in range(d):
                q = Qv[a, b]
                if q != 0.0:
                    c0 += e0 * q * (x[dims[b], r] - goal_x[dims[b]])
                    c1 += e1 * q * (nxt[b, r] - goal_x[dims[b]])
        cu = 0.0
        for a in range(sub_inputs.shape[0]):
            e = u[sub_inputs[a], r] - u0[sub_inputs[a]]
            for b in range(sub_inputs.shape[0]):
                q = Rs[a, b]
                if q != 0.0:
                    cu += e * q * (u[sub_inputs[b], r] - u0[sub_inputs[b]])
        out[1, r] = math.exp(h * rate)
        if discounted:  # int_0^h gamma**(t/dt) c dt: the trapezoid on the discounted state cost, the input's exactly
            held = math.expm1(h * rate) / rate if rate < 0.0 else h
            out[0, r] = 0.5 * h * (c0 + out[1, r] * c1) + held * cu
        else:
            out[0, r] = h * (0.5 * (c0 + c1) + cu)
        if absorb and leaves:  # an absorbing exit: no next value to read
            out[0, r] += out[1, r] * exit_value
            out[1, r] = 0.0
        out[2, r] = h


@njit(error_model="numpy")
def _q_values(
    kind, params, x, u, st, k1, k2, k3, k4, dims, grid, lo, hi, goal_x, Qv, Rs, sub_inputs, u0, step, value, work, q
):
    """One-step values ``c + gamma**(h/dt) V(x')`` of every column into ``q``."""
    lower, inv_spacing, last, strides, simplex = grid
    nxt, out, frac, order, row_i, row_w = work
    _transition(
        kind,
        params,
        x,
        u,
        st,
        k1,
        k2,
        k3,
        k4,
        dims,
        inv_spacing,
        lo,
        hi,
        goal_x,
        Qv,
        Rs,
        sub_inputs,
        u0,
        step,
        nxt,
        out,
    )
    for r in range(q.shape[0]):
        if _nan_column(nxt, r):
            q[r] = np.nan
            continue
        _row(nxt, r, lower, inv_spacing, last, strides, simplex, frac, order, row_i, row_w)
        total = 0.0
        for c in range(row_i.shape[1]):
            total += row_w[0, c] * value[row_i[0, c]]
        q[r] = out[0, r] + out[1, r] * total


@njit(cache=True, error_model="numpy", nogil=True)
def backup(
    kind,
    params,
    points_t,
    base_t,
    policy,
    value,
    lower,
    inv_spacing,
    last,
    strides,
    simplex,
    dims,
    own,
    sub_inputs,
    goal_x,
    u0,
    Qv,
    Rs,
    lo,
    hi,
    ulo,
    uhi,
    step,
    search,
    levels,
    refinements,
    margin,
    goal_row,
    index,
    weight,
    cost,
    bad,
):  # pragma: no cover - compiled
    """Improve (``search``) and store the backups of a chunk of ``b`` grid nodes.

    Parameters
    ----------
    kind, params
        The compiled dynamics (:func:`~decomp_gym.systems.rates_kernel.kernel_of`).
    points_t : ndarray, shape (d, b)
        The chunk's grid nodes, over the node's states ``dims``.
    base_t : ndarray, shape (m, b)
        The full input at each node with the descendants' actions (other inputs 0).
    policy : ndarray, shape (b, k)
        The own inputs ``own``; overwritten with the improved ones when ``search``.
    value : ndarray, shape (G,)
        The value table the one-step values read.
    lower, inv_spacing, last, strides, simplex
        The node's grid, as for :func:`~.sl_stencils.stencils`.
    dims, own, sub_inputs : ndarray of int64
        The node's states, own inputs and subtree inputs.
    goal_x, u0 : ndarray, shapes (n,), (m,)
    Qv, Rs : ndarray
        The state cost over ``dims`` and the input cost over ``sub_inputs``.
    lo, hi : ndarray, shape (d,)
        ``limits`` over ``dims``.
    ulo, uhi : ndarray, shape (k,)
        ``lims`` of the own inputs.
    step : ndarray, shape (8,)
        ``dt, h_max, courant, log(gamma), exit_step``, then ``boundary == "exit"``, the exit value
        (:func:`~.semi_lagrangian.exit_value`) and ``cost_quadrature == "discounted"``, as floats.
    search : int
        :data:`STORE` (store the backups of ``policy``), :data:`COORDINATE`, :data:`GRID` or :data:`LOCAL`.
    levels, refinements : int
    margin : float
        An action replaces the current one only where its value is lower by more than this.
    goal_row : int
        The chunk's row of the goal node (its action is ``u0``, its stencil and cost zero), or -1.
    index, weight : ndarray, shape (b, C)
        The stencils of the chosen actions, the weights times the discount.
    cost : ndarray, shape (b,)
    bad : ndarray of bool, shape (b,)
        Set where the chosen action's next state is not finite (its stencil is then meaningless).
    """
    d, b = points_t.shape
    n, m, k = goal_x.shape[0], u0.shape[0], own.shape[0]
    C = index.shape[1]
    grid = (lower, inv_spacing, last, strides, simplex)
    for block in range((b + BLOCK - 1) // BLOCK):
        r0 = block * BLOCK
        nb = min(BLOCK, b - r0)
        x, st = np.empty((n, nb)), np.empty((n, nb))
        k1, k2, k3, k4 = np.empty((n, nb)), np.empty((n, nb)), np.empty((n, nb)), np.empty((n, nb))
        u = np.empty((m, nb))
        work = (
            np.empty((d, nb)),
            np.empty((3, nb)),
            np.empty(d),
            np.empty(d, dtype=np.int64),
            np.empty((1, C), dtype=np.int64),
            np.empty((1, C)),
        )
        q, q_cur, q_best, u_best, u_cur = np.empty(nb), np.empty(nb), np.empty(nb), np.empty(nb), np.empty(nb)
        u_combo = np.empty((k, nb))
        for i in range(n):
            for r in range(nb):
                x[i, r] = goal_x[i]
        for a in range(d):
            for r in range(nb):
                x[dims[a], r] = points_t[a, r0 + r]
        st[:, :] = x
        for j in range(m):
            for r in range(nb):
                u[j, r] = base_t[j, r0 + r]
        for c in range(k):
            for r in range(nb):
                u[own[c], r] = policy[r0 + r, c]
        if search != STORE:
            _q_values(
                kind, params, x, u, st, k1, k2, k3, k4, dims, grid, lo, hi, goal_x, Qv, Rs, sub_inputs, u0, step,
                value, work, q_cur,
            )  # fmt: skip
            if search == GRID:
                # every combination of the own inputs' levels (a mixed-radix count), then refinements input by input
                for r in range(nb):
                    q_best[r] = np.inf
                for combo in range(levels**k):
                    rest = combo
                    for c in range(k):
                        level = rest % levels
                        rest //= levels
                        spacing = (uhi[c] - ulo[c]) / (levels - 1)
                        level_value = uhi[c] if level == levels - 1 else ulo[c] + level * spacing
                        for r in range(nb):
                            u[own[c], r] = level_value
                    _q_values(
                        kind, params, x, u, st, k1, k2, k3, k4, dims, grid, lo, hi, goal_x, Qv, Rs, sub_inputs, u0,
                        step, value, work, q,
                    )  # fmt: skip
                    for r in range(nb):
                        if q[r] < q_best[r]:
                            q_best[r] = q[r]
                            for c in range(k):
                                u_combo[c, r] = u[own[c], r]
                for r in range(nb):
                    better = q_best[r] < q_cur[r] - margin
                    for c in range(k):
                        u[own[c], r] = u_combo[c, r] if better else policy[r0 + r, c]
                    if better:
                        q_cur[r] = q_best[r]
            for c in range(k):
                j = own[c]
                for r in range(nb):
                    u_cur[r] = u[j, r]
                spacing = (uhi[c] - ulo[c]) / (levels - 1)
                if search == COORDINATE:
                    for r in range(nb):
                        q_best[r] = np.inf
                    for level in range(levels):
                        level_value = uhi[c] if level == levels - 1 else ulo[c] + level * spacing
                        for r in range(nb):
                            u[j, r] = level_value
                        _q_values(
                            kind, params, x, u, st, k1, k2, k3, k4, dims, grid, lo, hi, goal_x, Qv, Rs, sub_inputs,
                            u0, step, value, work, q,
                        )  # fmt: skip
                        _keep_best(q, q_best, u_best, u, j)
                    _take(q_best, u_best, q_cur, u_cur, margin)
                # a local search starts a round wider: around the current action, up to a level spacing each way
                offset = spacing if search == LOCAL else spacing / 2
                for _ in range(refinements + 1 if search == LOCAL else refinements):
                    for r in range(nb):
                        q_best[r] = np.inf
                    for side in range(2):
                        for r in range(nb):
                            u[j, r] = max(u_cur[r] - offset, ulo[c]) if side == 0 else min(u_cur[r] + offset, uhi[c])
                        _q_values(
                            kind, params, x, u, st, k1, k2, k3, k4, dims, grid, lo, hi, goal_x, Qv, Rs, sub_inputs,
                            u0, step, value, work, q,
                        )  # fmt: skip
                        _keep_best(q, q_best, u_best, u, j)
                    _take(q_best, u_best, q_cur, u_cur, margin)
                    offset /= 2
                for r in range(nb):
                    u[j, r] = u_cur[r]
            if r0 <= goal_row < r0 + nb:
                for c in range(k):
                    u[own[c], goal_row - r0] = u0[own[c]]
            for c in range(k):
                for r in range(nb):
                    policy[r0 + r, c] = u[own[c], r]
        nxt, out, frac, order, row_i, row_w = work
        _transition(
            kind, params, x, u, st, k1, k2, k3, k4, dims, inv_spacing, lo, hi, goal_x, Qv, Rs, sub_inputs, u0, step,
            nxt, out,
        )  # fmt: skip
        for r in range(nb):
            bad[r0 + r] = _nan_column(nxt, r) or out[0, r] != out[0, r]
            _row(nxt, r, lower, inv_spacing, last, strides, simplex, frac, order, row_i, row_w)
            if r0 + r == goal_row:
                for c in range(C):
                    index[r0 + r, c] = row_i[0, c]
                    weight[r0 + r, c] = 0.0
                cost[r0 + r] = 0.0
            else:
                for c in range(C):
                    index[r0 + r, c] = row_i[0, c]
                    weight[r0 + r, c] = row_w[0, c] * out[1, r]
                cost[r0 + r] = out[0, r]


@njit(inline="always")
def _keep_best(q, q_best, u_best, u, j):
    """Keep, per column, the candidate of input ``j`` in ``u`` whose one-step value ``q`` is the lowest so far."""
    for r in range(q.shape[0]):
        if q[r] < q_best[r]:
            q_best[r] = q[r]
            u_best[r] = u[j, r]


@njit(inline="always")
def _take(q_best, u_best, q_cur, u_cur, margin):
    """Keep the best candidate where it beats the current action by more than ``margin``."""
    for r in range(q_best.shape[0]):
        if q_best[r] < q_cur[r] - margin:
            u_cur[r] = u_best[r]
            q_cur[r] = q_best[r]
