"""The scalable DP solver: semi-Lagrangian backups, evaluation to a tolerance, deterministic improvement.

It approximates the same continuous-time discounted problem as docs/spec.md section 4's scheme (a Markov
chain approximation in the sense of Kushner & Dupuis, with the interpolation of Munos & Moore), on
the same grids and subproblems (states outside ``X^_v`` held at the goal, inputs outside the subtree
0, the descendants' inputs read from their tables at the grid node, the grid node nearest the goal
fixed at value 0 and action ``u0``):

- **Backup.** From grid node ``x`` with input ``u`` the state advances by one RK4 step of length
  ``h(x, u) = courant * min_i spacing_i / |f_i(x, u)|`` (over the node's states), clipped to
  ``[dt, h_max]``: about one cell, where the paper's step of ``dt`` moves a fraction of a percent of
  one. The input is held over the step and the new state is clipped to ``limits`` (``boundary="clip"``),
  or a step that leaves ``limits`` ends in an absorbing exit of value :func:`exit_value`
  (``boundary="exit"``). The stage cost
  is the discounted integral over the step, ``int_0^h gamma**(t/dt) c dt``: by the trapezoid rule on the
  discounted state cost, ``h (c_x(x) + g c_x(x')) / 2``, plus the held input's cost exactly,
  ``c_u(u) (1 - g) / lambda`` (``g = gamma ** (h / dt)``, ``lambda = -ln(gamma) / dt``), so it is second order
  in ``h``; ``cost_quadrature="trapezoid"`` drops the discount inside the step (``h (c_x(x) + c_x(x')) / 2 + h
  c_u(u)``, first order: the value runs high by about ``lambda h / 2`` of itself). The value at ``x'`` is
  discounted by ``g``: the continuous rate ``lambda`` is unchanged, so is the problem.
- **Evaluation.** ``V = c + P V`` with the stencils of the current policy stored (``C`` corners per
  node), swept by Gauss-Seidel in place with alternating direction (or Jacobi) until a sweep
  changes no value by ``value_tol * max|V|`` (with ``early_value_tol``, a looser tolerance while the last
  improvement still moved the policy by more than ``policy_tol``: :meth:`SemiLagrangianRun.tolerance`); with ``evaluation_blocks`` (by default ``threads``) over 1,
  in that many blocks at once, each reading the others' values from before the sweep.
- **Improvement.** Input by input over the node's inputs, the others held: ``levels`` values evenly
  spaced over ``lims``, then ``refinements`` rounds that try the best value plus and minus an offset
  that halves each round (starting at half the level spacing), clipped to ``lims``. A node's action
  changes only where the one-step value improves by more than ``search_margin * max|V|``. With
  ``improvement="random"``, ``prod num_action_samples[U_v]`` uniform draws from the node's stream
  replace the search (the fallback, and the benchmark's baseline).
- **Lazy search** (``lazy_search``). After an improvement over every node, the next ones search only the
  nodes near a change (an action that moved, or a value that moved by more than the margin within
  ``ceil(courant)`` cells); once such a partial improvement is stable, a full one decides.
- **Convergence.** The node stops when an improvement over every node moves no input by more than
  ``policy_tol`` of its range (then ``converged`` is set if the evaluation met its tolerance), or after
  ``max_iter``.
- **Interpolation.** Matrix-free (corners computed from coordinates): Kuhn-simplex (``d + 1``
  corners) for nodes of ``simplex_from`` states or more, multilinear (``2**d``) below
  (``interpolation`` forces either).

Memory
------
A node of ``G`` grid nodes with ``C`` corners, ``k`` inputs and a ``w``-byte dtype holds
``G * (C * (i + w) + 2 w + 8 k)`` bytes (``i`` = 4, or 8 for grids over 2**31 nodes: the stencils,
cost, value and policy) plus the working chunks (about ``(1 + threads) * chunk_bytes``); ``lazy_search`` adds
``G * (w + 11)`` (the value before an evaluation, the nodes to search, their indices), and an evaluation in
blocks (``evaluation_blocks``, or ``threads``, over 1) ``G * w`` (the value before a sweep). It is estimated before
the node starts and refused (:class:`InsufficientMemory`) when over ``max_memory`` or, by default,
the memory available.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

import numpy as np
from scipy import ndimage

from .._memory import InsufficientMemory, available_bytes, format_bytes
from ..systems.problem import ControlProblem
from ..systems.rates_kernel import kernel_of
from ..tree import Node
from . import sl_backup, sl_stencils, sl_sweeps
from .dynamics import check_finite_step
from .grid import Grid
from .node import NodeRunBase, NodeSolution, descendant_inputs

if TYPE_CHECKING:  # the settings call these modules' runs, so they are named for the annotations only
    from .settings import Settings

__all__ = [
    "InsufficientMemory",
    "SemiLagrangianRun",
    "check_memory",
    "exit_value",
    "node_memory",
]

_CHUNKS_PER_THREAD = 4


def _simplex(settings: Settings, d: int) -> bool:
    sl = settings.solver
    if sl.interpolation == "auto":
        return d >= sl.simplex_from
    return sl.interpolation == "simplex"


def node_memory(G: int, d: int, k: int, settings: Settings) -> int:
    """Bytes a semi-Lagrangian node of ``G`` grid nodes over ``d`` states with ``k`` inputs needs."""
    C = sl_stencils.corners(d, _simplex(settings, d))
    w = np.dtype(settings.dtype).itemsize
    i = 4 if G * C < 2**31 else 8
    lazy = w + 11 if settings.solver.lazy_search else 0
    blocks = w if _evaluation_blocks(settings) > 1 else 0
    return int(G) * (C * (i + w) + 2 * w + 8 * k + lazy + blocks) + (1 + settings.solver.threads) * settings.chunk_bytes


def _evaluation_blocks(settings: Settings) -> int:
    """The blocks the numpy backend's evaluation sweeps at once: ``evaluation_blocks``, else ``threads``."""
    sl = settings.solver
    return sl.evaluation_blocks if sl.evaluation_blocks is not None else sl.threads


def exit_value(
    system: ControlProblem, dims: Sequence[int], inputs: Sequence[int], h_max: float, quadrature: str = "discounted"
) -> float:
    """The value of leaving ``limits`` under ``boundary="exit"``, for a node over the states ``dims`` whose
    subtree has the inputs ``inputs``.

    ``c_max`` is the largest stage cost rate on the node's box, ``max (x - x_d)' Q (x - x_d) + max (u - u0)' R
    (u - u0)`` over the corners of ``limits[dims]`` and of ``lims[inputs]`` (both forms are convex, so their
    maxima are at corners), held for ever in steps of ``h_max``; with ``g = gamma ** (h_max / dt)`` the value is
    ``c_max * h_max * (1 + g) / (2 (1 - g))`` for the ``"discounted"`` cost quadrature and
    ``c_max * h_max / (1 - g)`` for ``"trapezoid"`` (the bound of a step's cost, over the discount of a step).
    Both grow with the step, so no backup of a step ``h <= h_max`` leads to more: leaving is never cheaper than
    staying. At ``h_max = dt`` the trapezoid's is ``c_max * dt / (1 - gamma)``.
    """
    dims, inputs = list(dims), list(inputs)

    def corner_max(center: np.ndarray, box: np.ndarray, weight: np.ndarray) -> float:
        if not len(center):
            return 0.0
        lo, hi = box[:, 0] - center, box[:, 1] - center
        if np.count_nonzero(weight - np.diag(np.diag(weight))) == 0:  # diagonal: axis by axis
            return float(np.sum(np.diag(weight) * np.maximum(lo**2, hi**2)))
        corners = np.array(np.meshgrid(*zip(lo, hi), indexing="ij")).reshape(len(center), -1)
        return float(np.max(np.einsum("in,ij,jn->n", corners, weight, corners)))

    c_max = corner_max(system.goal[dims], system.limits[dims], system.Q[np.ix_(dims, dims)]) + corner_max(
        system.u0[inputs], system.lims[inputs], system.R[np.ix_(inputs, inputs)]
    )
    g = np.exp((h_max / system.dt) * np.log(system.gamma))
    scale = 0.5 * (1.0 + g) if quadrature == "discounted" else 1.0
    return c_max * h_max * scale / -np.expm1((h_max / system.dt) * np.log(system.gamma))


def check_memory(
    system: ControlProblem, nodes: Sequence[Node], settings: Settings, available: int | None = None
) -> None:
    """Refuse, before any node starts, a solve whose largest node would not fit.

    Parameters
    ----------
    system : ControlProblem
    nodes : sequence of Node
    settings : Settings
        Its ``max_memory`` is the budget; ``None`` takes ``available`` (by default
        :func:`~decomp_gym._memory.available_bytes`; memory that cannot be read lets the solve run).
    available : int, optional

    Raises
    ------
    InsufficientMemory
        Naming the first node over budget, the bytes it needs and has, and the settings to change.
    """
    have = (
        settings.max_memory
        if settings.max_memory is not None
        else (available_bytes() if available is None else available)
    )
    if have is None:
        return
    budget = "max_memory" if settings.max_memory is not None else "the available memory"
    for node in nodes:
        G = int(np.prod(settings.node_points(node.subtree_states), dtype=np.int64))
        need = node_memory(G, len(node.subtree_states), len(node.inputs), settings)
        if need > have:
            raise InsufficientMemory(
                f"node {_label(system, node)} ({G} grid points) needs {format_bytes(need)} ({need} bytes), but "
                f"{budget} is {format_bytes(have)} ({have} bytes); lower num_points (--num-points) or raise max_memory (--max-memory)"
            )


def _table(name: str, table, shape: tuple[int, ...]) -> np.ndarray:
    """``table`` as a float array of ``shape``, finite everywhere, or ``ValueError`` naming it."""
    table = np.asarray(table, dtype=float)
    if table.shape != shape:
        raise ValueError(f"a start {name} needs shape {shape} (one row per grid node), got {table.shape}")
    if not np.all(np.isfinite(table)):
        raise ValueError(f"a start {name} must be finite everywhere")
    return table


def _label(system: ControlProblem, node: Node) -> str:
    inputs = ", ".join(system.input_names[j] for j in node.inputs)
    states = ", ".join(system.state_names[i] for i in node.subtree_states)
    return f"pi_{{{inputs}}}({states})"


class SemiLagrangianRun(NodeRunBase):
    """The semi-Lagrangian policy iteration of one node, with the interface of :class:`~.paper_scheme.NodeRun`.

    Parameters
    ----------
    system : ControlProblem
    node : Node
        The node to solve; its descendants must be solved.
    descendants : sequence of NodeSolution
        The solutions of every strict descendant of ``node``.
    settings : Settings
    rng : numpy.random.Generator
        Used only by ``improvement="random"``.
    policy : ndarray, shape (G, k), optional
        The policy to start from, one row per grid node (clipped to ``lims``; the goal node keeps ``u0``); by
        default ``u0`` everywhere. An evaluation of a given policy (:mod:`~.policy_evaluation`) starts here.
    value : ndarray, shape (G,), optional
        The value the first evaluation starts from (by default 0).

    Raises
    ------
    InsufficientMemory
        If the node's estimate (:func:`node_memory`) exceeds ``max_memory`` or the memory available.
    ValueError
        If ``policy`` or ``value`` does not have one finite row per grid node.
    """

    def __init__(
        self,
        system: ControlProblem,
        node: Node,
        descendants: Sequence[NodeSolution],
        settings: Settings,
        rng: np.random.Generator,
        policy: np.ndarray | None = None,
        value: np.ndarray | None = None,
    ) -> None:
        start = time.perf_counter()
        super().__init__(system, node, settings, rng)
        self.grid = grid = Grid.for_node(system.limits, settings, node.subtree_states)
        self.dims = dims = list(grid.dims)
        self.own = own = list(node.inputs)
        descendant_inputs(node, descendants)
        G, d, k = grid.size, grid.ndim, len(own)
        self.simplex = _simplex(settings, d)
        check_memory(system, [node], settings)
        self.dtype = dtype = np.dtype(settings.dtype)
        # a descendant's table is read at the projection of each node when the grids share their axes, else interpolated
        self.descendants = [
            (
                sol,
                [dims.index(i) for i in sol.grid.dims],
                bool(np.array_equal(sol.grid.num_points, grid.num_points[[dims.index(i) for i in sol.grid.dims]])),
            )
            for sol in descendants
        ]
        self.subtree_inputs = sorted(node.subtree_inputs)
        self.Qv = system.Q[np.ix_(dims, dims)]
        self.Rs = system.R[np.ix_(self.subtree_inputs, self.subtree_inputs)]
        self.lo, self.hi = system.lims[own, 0], system.lims[own, 1]
        self.span = self.hi - self.lo
        self.u_start = np.clip(system.u0[own], self.lo, self.hi)
        self.log_gamma = float(np.log(system.gamma))
        self.goal = grid.nearest(system.goal[dims])
        sl = settings.solver
        self.exit = sl.boundary == "exit"
        self.exit_value = (
            exit_value(system, dims, self.subtree_inputs, sl.h_max, sl.cost_quadrature) if self.exit else 0.0
        )
        self.samples = int(np.prod([settings.num_action_samples[j] for j in own]))
        width = self.samples if sl.improvement == "random" else max(sl.levels, 2)
        n, m = system.n, system.m
        self.C = C = sl_stencils.corners(d, self.simplex)
        # the fused compiled backup where the dynamics have a compiled twin (the random draws stay in numpy)
        fused = sl.fused and sl.improvement != "random"
        self.kernel = kernel_of(system.dynamics) if fused else None
        if self.kernel is not None:
            self.rows_per_chunk = max(sl_backup.BLOCK, settings.chunk_bytes // (8 * (d + 2 * m + 2 * k) + 16 * C))
        else:
            per_sample = 8 * (20 * n + 4 * m + 4 * n * n + 16) + 16 * C
            self.rows_per_chunk = max(1, settings.chunk_bytes // (width * per_sample))
        itype = np.int32 if G * C < 2**31 else np.int64
        self.index = np.empty((G, C), dtype=itype)
        self.weight = np.empty((G, C), dtype=dtype)
        self.cost = np.empty(G, dtype=dtype)
        self.value = np.zeros(G, dtype=dtype) if value is None else _table("value", value, (G,)).astype(dtype)
        self.policy = np.empty((G, k))
        self.policy[:] = self.u_start if policy is None else np.clip(_table("policy", policy, (G, k)), self.lo, self.hi)
        self.policy[self.goal] = system.u0[own]
        if value is not None:
            self.value[self.goal] = 0
        for rows in self.chunks():
            if self.kernel is not None:
                self._backup(rows, mode=sl_backup.STORE)
            else:
                self._store(rows, *self._chunk(rows))
        self.policy_change = np.inf
        self.value_residual = np.inf
        self.last_tolerance = np.inf
        # lazy search: the next improvement searches every node while this is set; `moved` marks the nodes whose
        # action the last improvement changed; `searched` counts the nodes searched, over all improvements
        self.search_all = True
        self.moved = np.zeros(G, dtype=bool) if sl.lazy_search else None
        # local search: each node's largest input move (a fraction of the range) in its last search; inf: none yet
        self.last_move = np.full(G, np.inf, dtype=np.float32) if sl.local_search else None
        self.local_searched = 0
        self.searched = 0
        self.last_searched = float("nan")
        self._count_lock = threading.Lock()
        self.seconds = time.perf_counter() - start

    @property
    def sl(self):
        """The semi-Lagrangian solver's own settings (``settings.solver``)."""
        return self.settings.solver

    # ---- the subproblem ----------------------------------------------------------------------------

    def chunks(self, nodes: np.ndarray | None = None) -> list[slice] | list[np.ndarray]:
        """Row chunks of the improvement, each within ``chunk_bytes``: slices of the grid, or pieces of the sorted
        flat indices ``nodes``. With ``threads`` over 1 (and the fused kernel), there are at least
        ``_CHUNKS_PER_THREAD * threads`` chunks of at least :data:`~.sl_backup.BLOCK` rows, so that the threads
        stay busy to the end."""
        total = self.grid.size if nodes is None else len(nodes)
        b = self.rows_per_chunk
        if self.sl.threads > 1 and self.kernel is not None:
            b = min(b, max(sl_backup.BLOCK, -(-total // (_CHUNKS_PER_THREAD * self.sl.threads))))
        if nodes is not None:
            return [nodes[s : s + b] for s in range(0, total, b)]
        return [slice(s, min(total, s + b)) for s in range(0, total, b)]

    def _goal_row(self, rows: slice | np.ndarray) -> int:
        """The position of the goal node among ``rows`` (a slice or sorted flat indices), or -1."""
        if isinstance(rows, slice):
            return self.goal - rows.start if rows.start <= self.goal < rows.stop else -1
        at = int(np.searchsorted(rows, self.goal))
        return at if at < len(rows) and rows[at] == self.goal else -1

    def _chunk(self, rows: slice | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Grid coordinates ``(b, d)`` and the full input with the descendants' tables ``(b, m)`` of ``rows``."""
        grid = self.grid
        flat = np.arange(rows.start, rows.stop, dtype=np.int64) if isinstance(rows, slice) else rows
        sub = (flat[:, None] // grid.strides) % grid.num_points
        points = grid.lower + sub * grid.spacing
        base = np.zeros((flat.size, self.system.m))
        for sol, pos, same in self.descendants:
            if same:
                base[:, list(sol.inputs)] = sol.policy[sub[:, pos] @ sol.grid.strides]
            else:
                lims = self.system.lims[list(sol.inputs)]
                base[:, list(sol.inputs)] = np.clip(
                    sol.grid.interpolate(sol.policy, points[:, pos]), lims[:, 0], lims[:, 1]
                )
        return points, base

    def transition(
        self, points: np.ndarray, base: np.ndarray, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One semi-Lagrangian backup from grid nodes ``points (b, d)`` with own actions ``(b, S, k)``.

        Returns
        -------
        next : ndarray, shape (d, b*S)
            The node's states after the step (clipped to ``limits``).
        cost : ndarray, shape (b*S,)
            The stage cost integrated over the step; with ``boundary="exit"``, on a step that leaves
            ``limits``, plus the discounted exit value.
        discount : ndarray, shape (b*S,)
            ``gamma ** (h / dt)``; 0 on a step that exits.
        """
        system, s, dims = self.system, self.sl, self.dims
        b, S, k = actions.shape
        N = b * S
        n = system.n
        x = np.empty((n, N))
        x[...] = system.goal[:, None]
        x[self.dims] = np.repeat(points.T, S, axis=1)
        u = np.repeat(base.T, S, axis=1)
        u[self.own] = actions.reshape(N, k).T
        X, U = x.T, u.T
        # only the node's states move: the stages update those rows, the others stay at the goal
        start = x[dims]
        rate = np.asarray(system.f(X, U)).T[dims]
        speed = np.max(np.abs(rate) * (1.0 / self.grid.spacing)[:, None], axis=0)
        with np.errstate(divide="ignore"):
            h = np.clip(s.courant / speed, system.dt, s.h_max)
        stage = x.copy()
        total = rate.copy()
        for scale, weight in ((0.5, 2.0), (0.5, 2.0), (1.0, 1.0)):
            np.multiply(scale * h, rate, out=rate)
            rate += start
            stage[dims] = rate
            rate = np.asarray(system.f(stage.T, U)).T[dims]
            total += weight * rate
        total *= h / 6.0
        total += start
        check_finite_step(system, X, U, total.T)
        lo, hi = system.limits[self.dims, 0][:, None], system.limits[self.dims, 1][:, None]
        end = total
        leaves = np.any((end < lo) | (end > hi), axis=0)
        if s.exit_step and np.any(leaves):
            # a step that leaves the box ends where it leaves (no less than dt), the chord shortened
            with np.errstate(divide="ignore", invalid="ignore"):
                room = np.where(
                    end > hi, (hi - start) / (end - start), np.where(end < lo, (lo - start) / (end - start), 1.0)
                )
            share = np.clip(np.min(room, axis=0), np.minimum(1.0, system.dt / h), 1.0)
            end = start + share * (end - start)
            h = h * share
        nxt = np.clip(end, lo, hi)
        goal = system.goal[self.dims][:, None]
        d0, d1 = x[self.dims] - goal, nxt - goal
        du = u[self.subtree_inputs] - system.u0[self.subtree_inputs][:, None]
        c0, c1 = np.einsum("in,ij,jn->n", d0, self.Qv, d0), np.einsum("in,ij,jn->n", d1, self.Qv, d1)
        cu = np.einsum("in,ij,jn->n", du, self.Rs, du)
        rate = self.log_gamma / system.dt
        discount = np.exp(h * rate)
        if s.cost_quadrature == "discounted":
            # int_0^h gamma**(t/dt) c dt: the trapezoid on the discounted state cost, the held input's exactly
            held = np.expm1(h * rate) / rate if rate < 0 else h
            cost = 0.5 * h * (c0 + discount * c1) + held * cu
        else:
            cost = h * (0.5 * (c0 + c1) + cu)
        if self.exit:
            cost = np.where(leaves, cost + discount * self.exit_value, cost)
            discount = np.where(leaves, 0.0, discount)
        return nxt, cost, discount

    def q_values(self, points: np.ndarray, base: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """One-step values ``c + gamma**(h/dt) V(x')`` of own actions ``(b, S, k)``; returns ``(b, S)``."""
        nxt, cost, disc = self.transition(points, base, actions)
        out = np.empty(nxt.shape[1])
        sl_stencils.interpolate(np.ascontiguousarray(nxt), *self._grid_args(), self.value, out)
        return (cost + disc * out).reshape(actions.shape[:2])

    def _grid_args(self) -> tuple:
        """The interpolation kernels' grid arguments: lower corner, inverse spacing, last index, strides, simplex."""
        grid = self.grid
        return grid.lower, 1.0 / grid.spacing, grid.num_points - 1, grid.strides, self.simplex

    def _backup(self, rows: slice | np.ndarray, mode: int, margin: float = 0.0) -> None:
        """The fused compiled backup of ``rows`` (a slice, or sorted flat indices): improve the policy there by the
        search ``mode`` (:data:`~.sl_backup.STORE`: none; a candidate must beat the current action by ``margin``),
        then store its stencils and costs (:func:`~.sl_backup.backup`)."""
        system, s = self.system, self.sl
        points, base = self._chunk(rows)
        kind, params = self.kernel
        dims = np.asarray(self.dims, dtype=np.int64)
        step = np.array(
            [
                system.dt,
                s.h_max,
                s.courant,
                self.log_gamma,
                float(s.exit_step),
                float(self.exit),
                self.exit_value,
                float(s.cost_quadrature == "discounted"),
            ]
        )
        goal_row = self._goal_row(rows)
        sliced = isinstance(rows, slice)
        # an index array gathers copies, written back below; a slice writes in place
        policy, index, weight, cost = (table[rows] for table in (self.policy, self.index, self.weight, self.cost))
        bad = np.zeros(len(cost), dtype=bool)
        sl_backup.backup(
            kind,
            params,
            np.ascontiguousarray(points.T),
            np.ascontiguousarray(base.T),
            policy,
            self.value,
            *self._grid_args(),
            dims,
            np.asarray(self.own, dtype=np.int64),
            np.asarray(self.subtree_inputs, dtype=np.int64),
            np.ascontiguousarray(system.goal, dtype=np.float64),
            np.ascontiguousarray(system.u0, dtype=np.float64),
            np.ascontiguousarray(self.Qv),
            np.ascontiguousarray(self.Rs),
            np.ascontiguousarray(system.limits[dims, 0]),
            np.ascontiguousarray(system.limits[dims, 1]),
            np.ascontiguousarray(self.lo, dtype=np.float64),
            np.ascontiguousarray(self.hi, dtype=np.float64),
            step,
            mode,
            s.levels,
            s.refinements,
            margin,
            goal_row,
            index,
            weight,
            cost,
            bad,
        )
        if not sliced:
            self.policy[rows], self.index[rows], self.weight[rows], self.cost[rows] = policy, index, weight, cost
        if bad.any():
            state = points[int(np.argmax(bad))]
            raise FloatingPointError(
                f"node {_label(system, self.node)}: a backup from grid node {state.tolist()} is not finite; "
                "check the system's dynamics and costs"
            )

    def _store(self, rows: slice | np.ndarray, points: np.ndarray, base: np.ndarray) -> None:
        """Write the stencils and costs of the current policy at ``rows`` (a slice, or sorted flat indices)."""
        nxt, cost, disc = self.transition(points, base, self.policy[rows][:, None, :])
        index, weight = self.index[rows], self.weight[rows]
        sl_stencils.stencils(np.ascontiguousarray(nxt), *self._grid_args(), disc, index, weight)
        if not isinstance(rows, slice):
            self.index[rows], self.weight[rows] = index, weight
        self.cost[rows] = cost
        if self._goal_row(rows) >= 0:
            self.weight[self.goal] = 0
            self.cost[self.goal] = 0

    # ---- policy iteration --------------------------------------------------------------------------

    def tolerance(self) -> float:
        """The next evaluation's tolerance: ``value_tol``, loosened while the policy still moves.

        With ``early_value_tol`` set, and while the improvements search every grid node, it is ``value_tol *
        change / policy_tol`` for the last improvement's largest input change (as a fraction of the range; before
        any improvement, unbounded), clipped to ``[value_tol, early_value_tol]``: an evaluation that the next
        improvement will overturn need not be exact. Once the lazy search narrows (the last improvement searched
        part of the grid), or an improvement moves no input by more than ``policy_tol``, the tolerance is
        ``value_tol`` again: the lazy search picks its nodes by how much their values moved, and loose values
        would move everywhere.
        """
        s = self.sl
        if s.early_value_tol is None or s.early_value_tol <= s.value_tol:
            return s.value_tol
        if self.moved is not None and self.last_searched < 1.0:
            return s.value_tol
        return float(min(s.early_value_tol, max(s.value_tol, s.value_tol * self.policy_change / s.policy_tol)))

    def evaluate(self, tolerance: float | None = None) -> None:
        """Evaluate the current policy to ``tolerance`` (by default :meth:`tolerance`), warm-started from the last
        value."""
        start = time.perf_counter()
        s = self.sl
        tol = self.tolerance() if tolerance is None else float(tolerance)
        self.last_tolerance = tol
        if self.settings.array_backend == "torch":
            from .torch_backend import evaluate_to_tolerance

            self.value, sweeps, change = evaluate_to_tolerance(
                self.index, self.weight, self.cost, self.value, tol, s.max_sweeps, self.settings.device
            )
        else:
            arguments = (self.index, self.weight, self.cost, self.value, tol, s.max_sweeps)
            gauss_seidel = s.evaluation == "gauss_seidel"
            blocks = _evaluation_blocks(self.settings)
            if blocks > 1:
                sweeps, change = sl_sweeps.evaluate_blocks(*arguments, gauss_seidel, blocks, s.threads)
            else:
                sweeps, change = sl_sweeps.evaluate(*arguments, gauss_seidel)
        if not np.isfinite(change):
            raise FloatingPointError(
                f"the value of node {_label(self.system, self.node)} is not finite; "
                "check the system's dynamics and costs"
            )
        self.total_sweeps += int(sweeps)
        self.value_residual = float(change)
        self.seconds += time.perf_counter() - start

    def improve(self, rows: slice | np.ndarray) -> float:
        """Improve the policy at ``rows`` (a slice, or sorted flat indices) and store its stencils; returns the
        largest change relative to the range (and marks the nodes that moved, for the lazy search)."""
        start = time.perf_counter()
        change = self._improve(rows, self._margin())
        self.seconds += time.perf_counter() - start
        return change

    def _improve(self, rows: slice | np.ndarray, margin: float, mode: int | None = None) -> float:
        """:meth:`improve`, with the margin given and untimed (threads run it at once); ``mode`` is the search
        (:data:`~.sl_backup.COORDINATE`, :data:`~.sl_backup.GRID` or :data:`~.sl_backup.LOCAL`; by default the
        ``improvement`` setting's)."""
        s = self.sl
        mode = sl_backup.SEARCHES.get(s.improvement, sl_backup.COORDINATE) if mode is None else mode
        if self.kernel is not None:
            old = self.policy[rows].copy()
            self._backup(rows, mode=mode, margin=margin)
            return self._moves(rows, old)
        points, base = self._chunk(rows)
        old = self.policy[rows].copy()
        cur = old.copy()
        q_cur = self.q_values(points, base, cur[:, None, :])[:, 0]
        b, k = cur.shape

        def take(candidates: np.ndarray) -> None:
            q = self.q_values(points, base, candidates)
            best = np.argmin(q, axis=1)
            q_best = q[np.arange(b), best]
            better = q_best < q_cur - margin
            cur[better] = candidates[better, best[better]]
            q_cur[better] = q_best[better]

        if s.improvement == "random":
            take(self.lo + self.span * self.rng.random((b, self.samples, k)))
        else:
            if mode == sl_backup.GRID:
                levels = np.meshgrid(*[np.linspace(self.lo[j], self.hi[j], s.levels) for j in range(k)], indexing="ij")
                take(np.broadcast_to(np.stack([v.reshape(-1) for v in levels], axis=-1), (b, s.levels**k, k)).copy())
            for j in range(k):
                spacing = self.span[j] / (s.levels - 1)
                if mode == sl_backup.COORDINATE:
                    cand = np.repeat(cur[:, None, :], s.levels, axis=1)
                    cand[:, :, j] = np.linspace(self.lo[j], self.hi[j], s.levels)
                    take(cand)
                offset = spacing if mode == sl_backup.LOCAL else spacing / 2
                for _ in range(s.refinements + 1 if mode == sl_backup.LOCAL else s.refinements):
                    cand = np.repeat(cur[:, None, :], 2, axis=1)
                    cand[:, 0, j] = np.maximum(cur[:, j] - offset, self.lo[j])
                    cand[:, 1, j] = np.minimum(cur[:, j] + offset, self.hi[j])
                    take(cand)
                    offset /= 2
        goal_row = self._goal_row(rows)
        if goal_row >= 0:
            cur[goal_row] = self.system.u0[self.own]
        self.policy[rows] = cur
        self._store(rows, points, base)
        return self._moves(rows, old)

    def _margin(self) -> float:
        """How much lower a candidate's one-step value must be to replace the current action: ``search_margin * max|V|``."""
        return self.sl.search_margin * float(np.max(np.abs(self.value)))

    def _moves(self, rows: slice | np.ndarray, old: np.ndarray) -> float:
        """The largest input change at ``rows`` from ``old``, relative to the range; marks the nodes that moved."""
        with self._count_lock:
            self.searched += len(old)
        if not len(old):
            return 0.0
        change = np.max(np.abs(self.policy[rows] - old) / self.span, axis=1)
        if self.moved is not None:
            self.moved[rows] = change > 0
        if self.last_move is not None:
            self.last_move[rows] = change
        return float(np.max(change))

    def _near_changes(self, before: np.ndarray) -> np.ndarray | None:
        """The lazy search's nodes (sorted flat indices) after an evaluation from ``before``; None for every node.

        A node is searched if its action moved in the last improvement or a node within ``ceil(courant)`` cells
        along every state moved its value by more than the improvement margin: a step moves about ``courant`` cells
        along its fastest state, so the corners its one-step value reads lie that close. Over half the grid, every
        node is searched."""
        grid = self.grid
        margin = self._margin()
        changed = np.abs(self.value - before) > margin
        changed |= self.moved
        reach = 2 * int(np.ceil(self.sl.courant)) + 1
        near = ndimage.maximum_filter(changed.reshape(grid.shape).view(np.uint8), size=reach, mode="constant")
        nodes = np.flatnonzero(near.reshape(-1))
        return None if len(nodes) > grid.size // 2 else nodes

    def _improve_chunks(self, chunks: list) -> float:
        """:meth:`improve` every ``(rows, mode)`` chunk, over ``threads`` threads where the fused kernel runs (the
        chunks are independent: each writes its own rows and reads the value table); returns the largest change."""
        start = time.perf_counter()
        margin = self._margin()
        threads = min(self.sl.threads, len(chunks))
        if threads <= 1 or self.kernel is None:
            changes = [self._improve(rows, margin, mode) for rows, mode in chunks]
        else:
            from concurrent.futures import ThreadPoolExecutor

            with ThreadPoolExecutor(threads) as pool:
                changes = list(pool.map(lambda piece: self._improve(piece[0], margin, piece[1]), chunks))
        self.seconds += time.perf_counter() - start
        return max(changes, default=0.0)

    def _plan(self, nodes: np.ndarray | None) -> tuple[list, bool]:
        """The chunks of the next improvement over ``nodes`` (sorted flat indices; None: every node), each with its
        search, and whether any is local: with ``local_search``, outside a deciding full search, the nodes whose
        last search moved no input by a level spacing or more search around their action only."""
        s = self.sl
        if self.last_move is None or self.search_all or s.improvement == "random":
            return [(rows, None) for rows in self.chunks(nodes)], False
        targets = np.arange(self.grid.size) if nodes is None else nodes
        near = self.last_move[targets] < 1.0 / (s.levels - 1)
        if not near.any():
            return [(rows, None) for rows in self.chunks(nodes)], False
        self.local_searched += int(near.sum())
        local = [(rows, sl_backup.LOCAL) for rows in self.chunks(targets[near])]
        return local + [(rows, None) for rows in self.chunks(targets[~near])], True

    def iterate(self, callback: Callable[[int, int], None] | None = None) -> bool:
        """Evaluate, then improve every chunk (with ``lazy_search``, those near a change; with ``local_search``,
        around their action the nodes whose last search moved them little); returns whether the node is done."""
        s = self.sl
        lazy = self.moved is not None and not self.search_all
        before = self.value.copy() if lazy else None
        self.evaluate()
        nodes = self._near_changes(before) if lazy else None
        if self.moved is not None:
            self.moved[:] = False
        chunks, local = self._plan(nodes)
        searched = self.searched
        self.policy_change = self._improve_chunks(chunks)
        self.last_searched = (self.searched - searched) / self.grid.size
        self.iteration += 1
        still = self.policy_change <= s.policy_tol
        # a stable partial or local improvement only schedules a full one; a full one after an evaluation to
        # value_tol decides
        full = nodes is None and not local
        exact = self.last_tolerance <= s.value_tol
        self.stable = self.stable + 1 if still and full and exact else 0
        self.search_all = still and not full
        self.done = self.stable > 0 or self.iteration >= self.settings.max_iter
        if callback is not None:
            callback(self.iteration, self.stable)
        return self.done

    def solution(self) -> NodeSolution:
        """The tables, with the value evaluated for the final policy to ``value_tol``."""
        self.evaluate(self.sl.value_tol)
        self.converged = self.stable > 0 and self.value_residual < self.sl.value_tol
        return self._solution(self.value_residual, self.searched / self.grid.size)
