"""Modified policy iteration for one node of an input-tree (docs/spec.md section 4).

The node ``v`` has inputs ``U_v`` and the subsystem states ``X^_v``. Its subproblem:

- a regular grid over ``limits`` restricted to ``X^_v`` with ``num_points`` per state;
- states outside ``X^_v`` are held at the goal (their derivative is zeroed in every RK4 stage);
- inputs outside ``v``'s subtree are 0 (not ``u0``); the descendants' inputs are read from their
  solved tables at the same grid nodes (a descendant's table over ``X^_child`` is indexed by the
  projection of this grid's node onto ``X^_child``);
- one step is classic RK4 of length ``dt``, input held, the new state clipped to ``limits``;
- the stage cost is ``c dt`` with ``c = (x-x_d)' Q (x-x_d) + (u-u0)' R (u-u0)`` over ``X^_v`` (``Q``
  restricted) and over the subtree's inputs (``R`` restricted). The deviation is taken from ``u0``
  for every subtree input, own or descendant: this is the cost the LQR estimate of docs/spec.md section 2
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
from typing import TYPE_CHECKING

import numpy as np

from ..systems.problem import ControlProblem
from ..tree import Node
from .dynamics import check_finite_step, rk4_step
from .grid import Grid
from .node import NodeRunBase, NodeSolution, descendant_inputs, solved_descendants
from .paper_sweeps import make_sweeps

if TYPE_CHECKING:  # the settings call these modules' runs, so they are named for the annotations only
    from .settings import Settings

__all__ = ["NodeRun", "Subproblem", "solve_lockstep", "solve_node"]


def _bytes_per_sample(n: int, m: int, d: int, dtype_bytes: int) -> int:
    """Working bytes of one sample state in the improvement: RK4 stages, inputs, stencils, f's temporaries."""
    corners = 2**d
    return 8 * (16 * n + 3 * m + 4 * n * n + 8) + corners * (4 + dtype_bytes) * 3


def _chunks(total: int, rows: int):
    for start in range(0, total, rows):
        yield slice(start, min(total, start + rows))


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
        check_finite_step(self.system, x, u, out)
        return out[:, self.dims].reshape(b, S, len(self.dims))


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
        self.max_tol = settings.solver.u_max_tol * span
        self.mean_tol = settings.solver.u_mean_tol * span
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
        self.sweeps = make_sweeps(index, weight, cost, settings.array_backend, settings.device, copy=False)
        self.value = np.zeros(G, dtype=dtype)
        self.policy_change = float("nan")
        self.last_searched = float("nan")  # the semi-Lagrangian run's figure; the paper scheme has no lazy search
        self._new_policy: np.ndarray | None = None
        self.seconds = time.perf_counter() - start

    def evaluate(self) -> None:
        """Policy evaluation, then start an iteration's improvement."""
        start = time.perf_counter()
        self.value, sweeps = self.sweeps.run(
            self.value, self.settings.solver.max_policy_iter, self.settings.solver.gtol
        )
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
        self.converged = self.stable >= self.settings.solver.stable_iterations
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
            check_finite_step(self.system, x, u, nxt)
            self.seconds += time.perf_counter() - start
            self.improve(rows, actions, nxt)
        return self.end_iteration(callback)

    def solution(self) -> NodeSolution:
        """The tables; the value is re-evaluated for the final policy."""
        start = time.perf_counter()
        self.value, sweeps = self.sweeps.run(
            self.value, self.settings.solver.max_policy_iter, self.settings.solver.gtol
        )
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


def solve_lockstep(system: ControlProblem, order, settings: Settings, streams, done: dict, report) -> None:
    """Run every node whose descendants are solved together, one iteration at a time, sharing one RK4 call
    per improvement (``solve(batch_nodes=True)`` of the paper scheme).

    Parameters
    ----------
    system : ControlProblem
    order : sequence of Node
        The tree's solve order (child-first).
    settings : Settings
    streams : dict
        ``id(node)`` -> the node's random generator.
    done : dict
        ``id(node)`` -> :class:`NodeSolution`; filled as nodes finish.
    report : callable
        ``report(node, iteration, stable, finished, solution=None, run=None)``.
    """
    active: list[tuple[Node, NodeRun]] = []
    started: set[int] = set()
    while len(done) < len(order):
        for node in order:
            if id(node) not in started and all(id(c) in done for c in node.children):
                started.add(id(node))
                descendants = solved_descendants(node, done)
                active.append((node, NodeRun(system, node, descendants, settings, streams[id(node)])))
        for _, run in active:
            run.evaluate()
        pieces = [(run, rows) for _, run in active for rows in run.chunks()]
        for batch in _pack(pieces, settings.chunk_bytes):
            _step_batch(system, batch)
        still: list[tuple[Node, NodeRun]] = []
        for node, run in active:
            if run.end_iteration(lambda it, st, node=node, run=run: report(node, it, st, False, run=run)):
                done[id(node)] = sol = run.solution()
                report(node, run.iteration, run.stable, True, sol)
            else:
                still.append((node, run))
        active = still


def _pack(pieces, budget: int):
    """Group consecutive (run, rows) pieces into batches of at most ``budget`` working bytes."""
    batch, used = [], 0
    for run, rows in pieces:
        size = (rows.stop - rows.start) * run.samples * run.bytes_per_sample
        if batch and used + size > budget:
            yield batch
            batch, used = [], 0
        batch.append((run, rows))
        used += size
    if batch:
        yield batch


def _step_batch(system: ControlProblem, batch) -> None:
    """Draw the actions of every piece, take one RK4 step for all of them, and let each node improve."""
    counts = [(rows.stop - rows.start) * run.samples for run, rows in batch]
    total = sum(counts)
    # the pieces side by side in the state-major layout of Subproblem.batch
    xt, ut = np.empty((system.n, total)), np.empty((system.m, total))
    free = np.empty((system.n, total), dtype=bool) if len(batch) > 1 else batch[0][0].sub.free
    drawn = []
    offset = 0
    for (run, rows), count in zip(batch, counts):
        actions = run.draw(rows)
        cols = slice(offset, offset + count)
        run.sub.batch(rows, actions, out=(xt[:, cols], ut[:, cols]))
        if len(batch) > 1:
            free[:, cols] = run.sub.free[:, None]
        drawn.append((run, rows, actions, cols))
        offset += count
    start = time.perf_counter()
    nxt = rk4_step(system.f, xt.T, ut.T, system.dt, system.limits, free.T)
    check_finite_step(system, xt.T, ut.T, nxt)
    elapsed = time.perf_counter() - start
    for (run, rows, actions, cols), count in zip(drawn, counts):
        run.seconds += elapsed * count / total
        run.improve(rows, actions, nxt[cols])
