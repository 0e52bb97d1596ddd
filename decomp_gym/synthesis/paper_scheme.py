"""Modified policy iteration for one node of an input-tree (SPEC section 4).

The node ``v`` has inputs ``U_v`` and the subsystem states ``X^_v``. Its subproblem:

- a regular grid over ``limits`` restricted to ``X^_v`` with ``num_points`` per state;
- states outside ``X^_v`` are held at the goal (their derivative is zeroed in every RK4 stage);
- inputs outside ``v``'s subtree are 0 (not ``u0``); the descendants' inputs are read from their
  solved tables at the same grid nodes (a descendant's table over ``X^_child`` is indexed by the
  projection of this grid's node onto ``X^_child``);
- one step is classic RK4 of length ``dt``, input held, the new state clipped to ``limits``;
- the stage cost is ``c dt`` with ``c = (x-x_d)' Q (x-x_d) + (u-u0)' R (u-u0)`` over ``X^_v`` (``Q``
  restricted) and over the subtree's inputs (``R`` restricted). The deviation is taken from ``u0``
  for every subtree input, own or descendant: this is the cost the LQR estimate of SPEC section 2
  uses, and it makes the cost zero at the goal with the nominal input, so the goal node's value 0 is
  consistent. Inputs outside the subtree carry no cost (they are constant 0, and costing them would
  only add a constant that breaks ``V(goal) = 0``);
- the value at the next state is the multilinear interpolation of the value table; discount ``gamma``;
- the grid node nearest the goal has value 0 and action ``u0``.

Memory
------
With ``G`` grid nodes, ``d = |X^_v|``, ``K = 2**d`` corners, ``k = |U_v|``, ``m`` inputs and ``w`` the
bytes of the sweep dtype (8 or 4), a node keeps about ``G * (K * (4 + w) + 8 * (d + m + 3k + 4))``
bytes: the stencil matrix of the current policy (``K`` int32 indices and weights per node), the grid,
the inputs, the policy (old and new) and the value. For the cart-pole's full joint grid (31^4 nodes,
``K = 16``) that is about 0.3 GB; for the biped heuristic's 6-D node (13.3M nodes, ``K = 64``) about
12 GB. The policy improvement and the stencil construction work on chunks of grid nodes sized so
that one chunk's arrays stay below ``Settings.chunk_bytes`` (64 MiB by default; the estimate per
sample is conservative, measured peaks are lower); a system's dynamics may allocate a few more
temporaries of that order inside ``f``. Nothing else scales with ``G * prod num_action_samples[U_v]``.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from ..systems.problem import ControlProblem
from ..tree import Node
from .dynamics import rk4_step
from .grid import Grid
from .settings import Settings
from .paper_sweeps import make_sweeps

__all__ = ["NodeRun", "NodeRunBase", "NodeSolution", "Subproblem", "descendant_inputs", "solve_node"]


@dataclass(frozen=True, eq=False)
class NodeSolution:
    """The solved tables of one node.

    Attributes
    ----------
    inputs : tuple of int
        ``U_v``, sorted; column ``j`` of ``policy`` is input ``inputs[j]``.
    grid : Grid
        The grid over ``X^_v`` (``grid.dims``).
    policy : ndarray, shape (G, k)
        One table per input of the node, in physical units, within ``lims``.
    value : ndarray, shape (G,)
        The value of the subsystem's policy at each grid node.
    iterations : int
        Policy iterations run.
    sweeps : int
        Bellman sweeps run, over all evaluations.
    converged : bool
        Whether the node met its convergence rule before ``max_iter`` (paper scheme: the
        policy-change rule; semi-Lagrangian: a stable policy and an evaluation within ``value_tol``).
    seconds : float
        Wall time of the node's solve.
    policy_change : float
        The last improvement's largest input change, as a fraction of the input's range.
    value_residual : float
        The last evaluation's last sweep change: relative to ``max|V|`` (semi-Lagrangian), absolute
        (paper scheme). NaN when unknown (files written before these were recorded).
    improvements : float
        Semi-Lagrangian: the improvements' work in whole-grid searches (grid nodes searched over every
        improvement, divided by the grid size): ``iterations`` without ``lazy_search``, fewer with it. NaN for the
        paper scheme and files written before it was recorded.
    """

    inputs: tuple[int, ...]
    grid: Grid
    policy: np.ndarray
    value: np.ndarray
    iterations: int
    sweeps: int
    converged: bool
    seconds: float
    policy_change: float = float("nan")
    value_residual: float = float("nan")
    improvements: float = float("nan")

    @property
    def states(self) -> tuple[int, ...]:
        """``X^_v``: the states the node's tables are defined over."""
        return self.grid.dims

    def actions(self, x: np.ndarray) -> np.ndarray:
        """The node's inputs at full states ``x (..., n)`` by multilinear interpolation (not clipped)."""
        x = np.asarray(x, dtype=float)
        return self.grid.interpolate(self.policy, x[..., list(self.grid.dims)])


def _bytes_per_sample(n: int, m: int, d: int, dtype_bytes: int) -> int:
    """Working bytes of one sample state in the improvement: RK4 stages, inputs, stencils, f's temporaries."""
    corners = 2**d
    return 8 * (16 * n + 3 * m + 4 * n * n + 8) + corners * (4 + dtype_bytes) * 3


def _chunks(total: int, rows: int):
    for start in range(0, total, rows):
        yield slice(start, min(total, start + rows))


def descendant_inputs(node: Node, descendants: Sequence[NodeSolution]) -> list[int]:
    """The inputs of ``node``'s strict descendants, sorted; checks that ``descendants`` solve exactly those.

    Raises
    ------
    ValueError
        If the solved tables cover other inputs than the descendants' (a missing or extra solution).
    """
    below = sorted(set(node.subtree_inputs) - set(node.inputs))
    covered = sorted(j for sol in descendants for j in sol.inputs)
    if covered != below:
        raise ValueError(
            f"node with inputs {list(node.inputs)} needs solved tables for its descendants' inputs {below}, "
            f"got {covered}"
        )
    return below


class Subproblem:
    """Node ``v``'s subsystem on its grid: next states and stage costs of candidate actions.

    Parameters
    ----------
    system : ControlProblem
    node : Node
    descendants : sequence of NodeSolution
        Solutions of every strict descendant of ``node``.
    settings : Settings
    """

    def __init__(
        self, system: ControlProblem, node: Node, descendants: Sequence[NodeSolution], settings: Settings
    ) -> None:
        self.system = system
        self.node = node
        self.grid = Grid.for_states(system.limits, np.array(settings.num_points), node.subtree_states)
        self.dims = list(self.grid.dims)
        self.own = list(node.inputs)
        below = descendant_inputs(node, descendants)
        G, n, m = self.grid.size, system.n, system.m
        self.points = self.grid.points()
        self.free = np.zeros(n, dtype=bool)
        self.free[self.dims] = True
        self.base_input = np.zeros((G, m))
        for sol in descendants:
            self.base_input[:, list(sol.inputs)] = sol.policy[self.grid.project(sol.grid.dims)]
        self.goal_index = self.grid.nearest(system.goal[self.dims])
        dt = system.dt
        dx = self.points - system.goal[self.dims]
        Qv = system.Q[np.ix_(self.dims, self.dims)]
        cost = dt * np.einsum("gi,ij,gj->g", dx, Qv, dx)
        R, u0 = system.R, system.u0
        if below:
            du_d = self.base_input[:, below] - u0[below]
            cost = cost + dt * np.einsum("gi,ij,gj->g", du_d, R[np.ix_(below, below)], du_d)
            self.cross = 2 * dt * du_d @ R[np.ix_(below, self.own)]
        else:
            self.cross = np.zeros((G, len(self.own)))
        self.fixed_cost = cost
        self.R_own = dt * R[np.ix_(self.own, self.own)]
        self.u0_own = u0[self.own]

    def stage_cost(self, rows: slice, actions: np.ndarray) -> np.ndarray:
        """``c dt`` at grid nodes ``rows`` for own actions of shape ``(b, S, k)``; returns ``(b, S)``."""
        du = actions - self.u0_own
        quad = np.einsum("bsi,ij,bsj->bs", du, self.R_own, du)
        return self.fixed_cost[rows, None] + quad + np.einsum("bsi,bi->bs", du, self.cross[rows])

    def batch(
        self, rows: slice, actions: np.ndarray, out: tuple[np.ndarray, np.ndarray] | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Full states and inputs ``(b*S, n)``, ``(b*S, m)`` at grid nodes ``rows`` with own actions ``(b, S, k)``.

        Both are state-major in memory (their transposes are C-contiguous): every numpy operation of
        the RK4 step then runs along the samples, and a system's ``f`` reads each state contiguously.
        ``out``, a pair of ``(n, b*S)`` and ``(m, b*S)`` arrays, receives the transposes instead of new
        arrays (a scheduler joins several nodes' batches this way).
        """
        b, S, k = actions.shape
        system = self.system
        xt, ut = out if out is not None else (np.empty((system.n, b * S)), np.empty((system.m, b * S)))
        xt[...] = system.goal[:, None]
        xt[self.dims] = np.repeat(self.points[rows].T, S, axis=1)
        ut[...] = np.repeat(self.base_input[rows].T, S, axis=1)
        ut[self.own] = actions.reshape(b * S, k).T
        return xt.T, ut.T

    def next_states(self, rows: slice, actions: np.ndarray) -> np.ndarray:
        """One clipped RK4 step from grid nodes ``rows`` with own actions ``(b, S, k)``; returns ``(b, S, d)``."""
        b, S, _ = actions.shape
        x, u = self.batch(rows, actions)
        out = rk4_step(self.system.f, x, u, self.system.dt, self.system.limits, self.free)
        return out[:, self.dims].reshape(b, S, len(self.dims))


class NodeRunBase:
    """What the node runs of both solvers share: their checked arguments, the counters of the iteration and the
    :class:`NodeSolution` they end with.

    :class:`NodeRun` (SPEC section 4's scheme) and :class:`~.semi_lagrangian.SemiLagrangianRun` (the default
    solver) call it first; each then builds its own grid, tables and stencils.

    Parameters
    ----------
    system : ControlProblem
    node : Node
    settings : Settings
        Checked against ``system`` (:meth:`Settings.check`).
    rng : numpy.random.Generator
        The node's own stream.
    """

    def __init__(self, system: ControlProblem, node: Node, settings: Settings, rng: np.random.Generator) -> None:
        settings.check(system)
        self.system, self.node, self.settings, self.rng = system, node, settings, rng
        self.iteration = 0
        self.stable = 0
        self.total_sweeps = 0
        self.converged = False
        self.done = False

    def _solution(self, value_residual: float, improvements: float = float("nan")) -> NodeSolution:
        """The :class:`NodeSolution` of the run's ``grid``, ``policy`` and ``value`` and of its counters."""
        return NodeSolution(
            inputs=tuple(self.node.inputs),
            grid=self.grid,
            policy=self.policy,
            value=np.asarray(self.value, dtype=np.float64),
            iterations=self.iteration,
            sweeps=self.total_sweeps,
            converged=self.converged,
            seconds=self.seconds,
            policy_change=float(self.policy_change),
            value_residual=float(value_residual),
            improvements=float(improvements),
        )


class NodeRun(NodeRunBase):
    """The policy iteration of one node, step by step, so that a scheduler can run several nodes at once.

    One iteration is :meth:`evaluate`, then for each chunk of :meth:`chunks`: :meth:`draw`, the RK4
    step of :meth:`Subproblem.batch` (possibly batched with other nodes' chunks), :meth:`improve`;
    then :meth:`end_iteration`. :func:`solve_node` runs it alone.

    Parameters
    ----------
    system, node, descendants, settings
        As for :func:`solve_node`.
    rng : numpy.random.Generator
        This node's own stream: the initial policy and every action sample, drawn in grid order, so
        the result does not depend on the chunk size or on which nodes run alongside.
    """

    def __init__(
        self,
        system: ControlProblem,
        node: Node,
        descendants: Sequence[NodeSolution],
        settings: Settings,
        rng: np.random.Generator,
    ) -> None:
        start = time.perf_counter()
        super().__init__(system, node, settings, rng)
        self.sub = sub = Subproblem(system, node, descendants, settings)
        self.grid = grid = sub.grid
        G, d, k = grid.size, grid.ndim, len(sub.own)
        self.dtype = dtype = np.dtype(settings.dtype)
        self.lo, self.hi = system.lims[sub.own, 0], system.lims[sub.own, 1]
        self.span = span = self.hi - self.lo
        self.max_tol = settings.u_max_tol * span
        self.mean_tol = settings.u_mean_tol * span
        self.samples = int(np.prod([settings.num_action_samples[j] for j in sub.own]))
        self.bytes_per_sample = _bytes_per_sample(system.n, system.m, d, dtype.itemsize)
        self.rows_per_chunk = max(1, settings.chunk_bytes // (self.samples * self.bytes_per_sample))
        self.goal = sub.goal_index
        self.gamma = dtype.type(system.gamma)

        self.policy = rng.uniform(self.lo, self.hi, size=(G, k))
        self.policy[self.goal] = sub.u0_own
        corners = 2**d
        index = np.empty((G, corners), dtype=np.int32 if G < 2**31 else np.int64)
        weight = np.empty((G, corners), dtype=dtype)
        cost = np.empty(G, dtype=dtype)
        for rows in _chunks(G, max(1, settings.chunk_bytes // self.bytes_per_sample)):
            acts = self.policy[rows, None, :]
            idx_t, w_t = grid.weights_t(sub.next_states(rows, acts)[:, 0].T, dtype)
            index[rows], weight[rows] = idx_t.T, w_t.T
            cost[rows] = sub.stage_cost(rows, acts)[:, 0]
        weight *= self.gamma
        weight[self.goal] = 0
        cost[self.goal] = 0
        # the stencil matrix of the current policy; improve() rewrites the rows whose action changed
        self.sweeps = make_sweeps(index, weight, cost, settings.backend, settings.device, copy=False)
        self.value = np.zeros(G, dtype=dtype)
        self.policy_change = float("nan")
        self.last_searched = float("nan")  # the semi-Lagrangian run's figure; the paper scheme has no lazy search
        self._new_policy: np.ndarray | None = None
        self.seconds = time.perf_counter() - start

    def evaluate(self) -> None:
        """Policy evaluation, then start an iteration's improvement."""
        start = time.perf_counter()
        self.value, sweeps = self.sweeps.run(self.value, self.settings.max_policy_iter, self.settings.gtol)
        self.total_sweeps += sweeps
        self._new_policy = self.policy.copy()
        self.seconds += time.perf_counter() - start

    def chunks(self) -> list[slice]:
        """Row chunks of the improvement, each within ``chunk_bytes``."""
        return list(_chunks(self.grid.size, self.rows_per_chunk))

    def draw(self, rows: slice) -> np.ndarray:
        """Fresh uniform actions ``(b, S, k)`` for the grid nodes ``rows``."""
        size = (rows.stop - rows.start, self.samples, len(self.sub.own))
        # the numbers of rng.uniform(lo, hi, size), bit for bit, without its broadcasting overhead
        return self.lo + self.span * self.rng.random(size)

    def improve(self, rows: slice, actions: np.ndarray, next_full: np.ndarray) -> None:
        """Keep, at each node of ``rows``, the best sampled action if its one-step value beats ``V``.

        ``next_full`` holds the RK4 next states of :meth:`Subproblem.batch` ``(b*S, n)``.
        """
        start = time.perf_counter()
        sub, grid = self.sub, self.grid
        b, S, _ = actions.shape
        c = sub.stage_cost(rows, actions)
        states = np.asarray(next_full).T[sub.dims]  # (d, b*S)
        value = self.value
        q = c + self.gamma * grid.interpolate_t(value, states).reshape(b, S)
        best = np.argmin(q, axis=1)
        better = q[np.arange(b), best] < value[rows]
        if rows.start <= self.goal < rows.stop:
            better[self.goal - rows.start] = False
        hit = np.flatnonzero(better)
        if hit.size:
            sel = best[hit]
            flat = hit * S + sel
            where = rows.start + hit
            self._new_policy[where] = actions[hit, sel]
            idx, w = grid.weights_t(states[:, flat], self.dtype)
            self.sweeps.set_rows(where, idx.T, w.T * self.gamma, c[hit, sel])
        self.seconds += time.perf_counter() - start

    def end_iteration(self, callback: Callable[[int, int], None] | None = None) -> bool:
        """Apply the policy-change rule; returns whether the node is done (converged or ``max_iter``)."""
        du = self._new_policy - self.policy
        self.policy_change = float(np.max(np.abs(du).max(axis=0) / self.span))
        self.policy, self._new_policy = self._new_policy, None
        self.iteration += 1
        G = self.grid.size
        small = np.all(np.abs(du).max(axis=0) < self.max_tol) and np.all(
            np.sqrt((du * du).sum(axis=0)) / G < self.mean_tol
        )
        self.stable = self.stable + 1 if small else 0
        self.converged = self.stable >= self.settings.stable_iterations
        self.done = self.converged or self.iteration >= self.settings.max_iter
        if callback is not None:
            callback(self.iteration, self.stable)
        return self.done

    def iterate(self, callback: Callable[[int, int], None] | None = None) -> bool:
        """One whole iteration of this node alone; returns :attr:`done`."""
        self.evaluate()
        for rows in self.chunks():
            actions = self.draw(rows)
            start = time.perf_counter()
            x, u = self.sub.batch(rows, actions)
            nxt = rk4_step(self.system.f, x, u, self.system.dt, self.system.limits, self.sub.free)
            self.seconds += time.perf_counter() - start
            self.improve(rows, actions, nxt)
        return self.end_iteration(callback)

    def solution(self) -> NodeSolution:
        """The tables; the value is re-evaluated for the final policy."""
        start = time.perf_counter()
        self.value, sweeps = self.sweeps.run(self.value, self.settings.max_policy_iter, self.settings.gtol)
        self.total_sweeps += sweeps
        # the change one more sweep would make (computed aside: the tables stay the scheme's)
        residual = float(np.max(np.abs(self.sweeps.run(self.value, 1, None)[0] - self.value)))
        self.seconds += time.perf_counter() - start
        return self._solution(residual)


def solve_node(
    system: ControlProblem,
    node: Node,
    descendants: Sequence[NodeSolution],
    settings: Settings,
    rng: np.random.Generator,
    callback: Callable[[int, int], None] | None = None,
) -> NodeSolution:
    """Modified policy iteration for one node.

    Repeats up to ``max_iter`` times: evaluate the policy (at most ``max_policy_iter`` sweeps, stopping
    once ``max|dV| < gtol``); draw ``prod num_action_samples[U_v]`` fresh uniform actions per grid node
    within ``lims`` and keep any whose one-step value beats ``V``. Stops after ``stable_iterations``
    consecutive iterations whose policy change is within tolerance (see :class:`Settings`).

    Parameters
    ----------
    system : ControlProblem
    node : Node
        The node to solve; its descendants must be solved already.
    descendants : sequence of NodeSolution
        The solutions of all of ``node``'s strict descendants.
    settings : Settings
    rng : numpy.random.Generator
        Source of the initial policy (uniform within ``lims``) and of every action sample.
    callback : callable, optional
        ``callback(iteration, stable_count)`` after every policy iteration; it may raise (for example
        ``KeyboardInterrupt``) to stop.

    Returns
    -------
    NodeSolution
        The tables, with the value re-evaluated for the final policy.
    """
    run = NodeRun(system, node, descendants, settings, rng)
    while not run.iterate(callback):
        pass
    return run.solution()
