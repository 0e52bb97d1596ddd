"""Exhaustive search: score every decomposition and certify the optimum (and the Pareto set).

The enumeration is split into tasks, one per (input partition, tree shape); worker processes score
their tasks with their own :class:`~decomp_gym.estimate.Evaluator` and send back only the best ``K``
trees, the Pareto set over ``(F_err, F_comp)`` and counts, so memory stays small whatever ``N(n, m)``.
"""

from __future__ import annotations

import heapq
import math
import os
import time
import itertools
import warnings
from concurrent.futures import FIRST_COMPLETED, wait
from dataclasses import dataclass
from typing import Callable

import numpy as np
from threadpoolctl import threadpool_limits

from . import combinatorics
from ._memory import check_memory
from ._workers import stop_pool, worker_pool
from .estimate import Estimate, Evaluator, Shape, reference
from .systems.problem import ControlProblem
from .tree import InputTree

Candidate = tuple[float, float, float, float, tuple, tuple, tuple]
# (fitness, f_err, f_comp, err_lqr, groups, parents, labels)


@dataclass(frozen=True)
class RankedTree:
    """One tree of an exhaustive result, with its figures."""

    tree: InputTree
    estimate: Estimate

    def as_dict(self, names) -> dict:
        """JSON object ``{"tree": notation, "tree_json": ..., "err_lqr", "f_comp", "f_err", "fitness"}``."""
        return {"tree": self.tree.notation(names), "tree_json": self.tree.to_json(names), **self.estimate.as_dict()}


@dataclass(frozen=True)
class ExhaustiveResult:
    """The outcome of :func:`exhaustive`.

    Attributes
    ----------
    system : str
    count : int
        Trees covered: scored, or pruned because they provably cannot enter ``top`` or ``pareto``.
    scored : int
        Trees whose LQR estimate was computed.
    total : int
        ``N(n, m)``; ``count == total`` when the search completed.
    seconds : float
    top : tuple of RankedTree
        The best trees by fitness, best first; ``top[0]`` is the certified optimum when complete.
    pareto : tuple of RankedTree
        The non-dominated set over ``(F_err, F_comp)``, sorted by ``F_err``.
    unstable : int
        Scored trees whose decomposed closed loop is unstable.
    """

    system: str
    count: int
    scored: int
    total: int
    seconds: float
    top: tuple[RankedTree, ...]
    pareto: tuple[RankedTree, ...]
    unstable: int

    @property
    def complete(self) -> bool:
        """Whether every decomposition was scored, so that ``top[0]`` is certified."""
        return self.count == self.total

    @property
    def optimum(self) -> RankedTree:
        """The best tree found (certified when :attr:`complete`)."""
        return self.top[0]

    def as_dict(self, names) -> dict:
        """The CLI's ``--json`` object."""
        return {
            "system": self.system,
            "count": self.count,
            "scored": self.scored,
            "total": self.total,
            "complete": self.complete,
            "seconds": self.seconds,
            "unstable": self.unstable,
            "top": [t.as_dict(names) for t in self.top],
            "pareto": [t.as_dict(names) for t in self.pareto],
        }


def _tasks(n: int, m: int) -> list[tuple[int, tuple, tuple, int]]:
    """Units of work ``(r, groups, parents, trees)``, largest first for load balance."""
    out = []
    for r in range(2, m + 1):
        shapes = combinatorics.tree_shapes(r)
        for groups in combinatorics.set_partitions(m, r):
            for parents in shapes:
                k = len(combinatorics.leaf_groups(parents))
                out.append((r, groups, parents, combinatorics.state_assignments(n, r, k)))
    out.sort(key=lambda t: -t[3])
    return out


def pareto_front(points: list[tuple[float, float, object]], rtol: float = 1e-9) -> list[tuple[float, float, object]]:
    """Non-dominated points of ``(f_err, f_comp, payload)`` (both minimised), sorted by ``f_err``.

    ``f_err`` values within ``rtol`` of each other count as equal, so that two trees whose errors
    differ only by round-off do not both appear; of such a group only the cheapest is kept.
    """
    ordered = sorted(points, key=lambda p: (p[0], p[1]))
    front: list[tuple[float, float, object]] = []
    best_comp = math.inf
    i = 0
    while i < len(ordered):
        j = i + 1
        while j < len(ordered) and ordered[j][0] <= ordered[i][0] * (1 + rtol) + 1e-300:
            j += 1
        cheapest = min(ordered[i:j], key=lambda p: p[1])
        if cheapest[1] < best_comp:
            front.append(cheapest)
            best_comp = cheapest[1]
        i = j
    return front


LARGE_SEARCH = 10**10
"""More trees than this and :func:`exhaustive` warns (days of work on a workstation)."""

TREES_PER_SECOND = 50_000
"""A worker's throughput for time estimates (measured: 50-100k trees/s per core on pruned searches)."""


def task_bytes(n: int, m: int) -> int:
    """Bytes a worker holds for the largest task of ``N(n, m)``: ``r**n`` state labelings and their masks and scores."""
    return max(r**n * (2 * n + 8 * r + 49) for r in range(2, m + 1)) if m >= 2 else 0


_WORKER: dict = {}


def _init_worker(system: ControlProblem) -> None:
    _WORKER["evaluator"] = Evaluator(system)
    _WORKER["limits"] = threadpool_limits(1)


def task_masks(task, n: int) -> tuple[Shape, np.ndarray, np.ndarray]:
    """The trees of one task: its :class:`Shape`, the state labels (T, n) and own-state bitmasks (T, r)."""
    r, groups, parents, _ = task
    labels_all = combinatorics._all_labels(n, r)
    valid = np.ones(len(labels_all), dtype=bool)
    for leaf in combinatorics.leaf_groups(parents):
        valid &= (labels_all == leaf).any(axis=1)
    labels = labels_all[valid]
    weights = np.int64(1) << np.arange(n, dtype=np.int64)
    return Shape.of(groups, parents), labels, np.stack([(labels == g) @ weights for g in range(r)], axis=1)


def _score_task(task, top_k: int, bound: float = math.inf, exact_comp: float = math.inf, prune: bool = True, chunk: int = 8192):
    """Score one (partition, shape) task.

    With ``prune``, a tree is scored only if it could still matter: its fitness lower bound
    ``floor * F_comp`` (``floor = 1 - exp(-eps)``, the least ``F_err`` of any tree) is below the
    ``top_k``-th best fitness known (``bound``), or its ``F_comp`` is below that of the cheapest tree
    known to sit on the floor (``exact_comp``), which dominates every costlier tree. Candidates are
    scored cheapest first so the bounds tighten as the task runs. Pruning never changes the result.

    Returns
    -------
    tuple
        ``(trees, scored, unstable, best, front)``.
    """
    evaluator: Evaluator = _WORKER["evaluator"]
    r, groups, parents, _ = task
    shape, labels, masks_all = task_masks(task, evaluator.system.n)
    floor = -math.expm1(-evaluator.ref.eps)
    if prune:
        comp_all = evaluator.f_comp_block(shape, masks_all)
        order = np.argsort(comp_all, kind="stable")
    else:
        comp_all = np.zeros(len(labels))
        order = np.arange(len(labels))
    best: list = []
    front: list[Candidate] = []
    scored = unstable = 0
    position = 0
    while position < len(order):
        idx = order[position : position + chunk]
        position += len(idx)
        if prune:
            kth = best[0].cand[0] if len(best) == top_k else math.inf
            limit = min(bound, kth)
            comp = comp_all[idx]
            keep = (comp * floor <= limit) | (comp < exact_comp)
            if not keep.any():
                break  # sorted by F_comp: every later tree is pruned too
            idx = idx[keep]
        block = labels[idx]
        fitness, f_err, f_comp, err = evaluator.evaluate_block(shape, masks_all[idx])
        scored += len(idx)
        stable = np.isfinite(err)
        unstable += int((~stable).sum())

        def candidate(i: int) -> Candidate:
            return (float(fitness[i]), float(f_err[i]), float(f_comp[i]), float(err[i]), groups, parents, tuple(block[i].tolist()))

        pick = np.argsort(fitness, kind="stable")[:top_k]
        for i in pick.tolist():
            cand = candidate(i)
            if len(best) < top_k:
                heapq.heappush(best, _NegKey(cand))
            elif cand[0] < best[0].cand[0]:
                heapq.heapreplace(best, _NegKey(cand))
        on_floor = stable & (f_err <= floor * (1 + 1e-12))
        if on_floor.any():
            exact_comp = min(exact_comp, float(f_comp[on_floor].min()))
        stable_idx = np.flatnonzero(stable)
        chunk_front = _front_indices(f_err[stable_idx], f_comp[stable_idx])
        points = [(float(f_err[i]), float(f_comp[i]), candidate(i)) for i in stable_idx[chunk_front].tolist()]
        front = [p[2] for p in pareto_front([(c[1], c[2], c) for c in front] + points)]
    return len(labels), scored, unstable, [b.cand for b in best], front


def _front_indices(f_err: np.ndarray, f_comp: np.ndarray) -> np.ndarray:
    """Indices of a superset of the non-dominated points (exact filtering follows in :func:`pareto_front`)."""
    if not len(f_err):
        return np.zeros(0, dtype=np.intp)
    order = np.lexsort((f_comp, f_err))
    running = np.minimum.accumulate(f_comp[order])
    keep = np.ones(len(order), dtype=bool)
    keep[1:] = f_comp[order][1:] < running[:-1] * (1 + 1e-9)
    return order[keep]


class _NegKey:
    """Max-heap wrapper on fitness, so the heap root is the worst of the kept best."""

    __slots__ = ("cand",)

    def __init__(self, cand: Candidate) -> None:
        self.cand = cand

    def __lt__(self, other: "_NegKey") -> bool:
        return self.cand[0] > other.cand[0]


def exhaustive(
    system: ControlProblem,
    top: int = 10,
    workers: int | None = None,
    prune: bool = True,
    progress: Callable[[int, int], None] | None = None,
    checkpoint: Callable[["ExhaustiveResult"], None] | None = None,
    checkpoint_seconds: float = 30.0,
) -> ExhaustiveResult:
    """Search every decomposition of ``system``; return the certified best ``top`` and the Pareto set.

    Parameters
    ----------
    system : ControlProblem
    top : int
        How many of the best trees to keep.
    workers : int, optional
        Worker processes; all cores by default, 1 runs in this process.
    prune : bool
        Skip trees that provably cannot enter the best ``top`` or the Pareto set (see
        :func:`_score_task`); the result is the same, only ``scored`` is smaller.
    progress : callable, optional
        ``progress(done, total)`` after each finished task.
    checkpoint : callable, optional
        Called with the partial result every ``checkpoint_seconds`` (for atomic saves).

    Returns
    -------
    ExhaustiveResult
        On Ctrl-C the partial result so far (``complete`` is False); nothing found is lost.
    """
    if not isinstance(system, ControlProblem):
        raise TypeError(f"exhaustive needs a ControlProblem, got {type(system).__name__}")
    if int(top) != top or top < 1:
        raise ValueError(f"top must be a positive integer, got {top}")
    if workers is None:
        workers = os.cpu_count() or 1
    if isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 1:
        raise ValueError(f"workers must be a positive integer (or None for all cores), got {workers!r}")
    total = combinatorics.count(system.n, system.m)
    check_memory(
        workers * task_bytes(system.n, system.m),
        f"exhaustive search of {system.name} (n={system.n}, m={system.m}; {workers} worker(s) holding a task's label "
        "arrays)",
        "use fewer workers, or a system with fewer states and inputs",
    )
    if total > LARGE_SEARCH:
        warnings.warn(
            f"exhaustive search of {system.name} scores up to {total:.3g} trees (about "
            f"{total / TREES_PER_SECOND / workers / 3600:.3g} hours on {workers} worker(s)); "
            "Ctrl-C keeps the best so far",
            stacklevel=2,
        )
    # Many small groups first: their trees are cheap, so good bounds arrive early.
    tasks = sorted(_tasks(system.n, system.m), key=lambda t: (-t[0], -sum(p < 0 for p in t[2])))
    state = {"count": 0, "scored": 0, "unstable": 0, "best": [], "front": []}
    floor = -math.expm1(-reference(system).eps)
    start = time.perf_counter()
    last_checkpoint = [start]

    def absorb(result) -> None:
        count, scored, unstable, best, front = result
        state["count"] += count
        state["scored"] += scored
        state["unstable"] += unstable
        state["best"] = sorted(state["best"] + best, key=_rank)[:top]
        state["front"] = [p[2] for p in pareto_front([(c[1], c[2], c) for c in state["front"] + front])]
        if progress:
            progress(state["count"], total)
        if checkpoint and time.perf_counter() - last_checkpoint[0] > checkpoint_seconds:
            checkpoint(snapshot())
            last_checkpoint[0] = time.perf_counter()

    def bounds() -> tuple[float, float]:
        kth = state["best"][-1][0] if len(state["best"]) == top else math.inf
        exact = [c[2] for c in state["front"] if c[1] <= floor * (1 + 1e-12)]
        return kth, min(exact, default=math.inf)

    def snapshot() -> ExhaustiveResult:
        return _result(system, state, total, time.perf_counter() - start)

    try:
        if workers == 1:
            _init_worker(system)
            for task in tasks:
                absorb(_score_task(task, top, *bounds(), prune=prune))
        else:
            with worker_pool(workers, _init_worker, (system,)) as pool:
                pending = set()
                queue = iter(tasks)
                try:
                    # Submit lazily, a few tasks per worker, so each task starts with the freshest bounds.
                    for task in itertools.islice(queue, 2 * workers):
                        pending.add(pool.submit(_score_task, task, top, *bounds(), prune=prune))
                    while pending:
                        done, pending = wait(pending, return_when=FIRST_COMPLETED)
                        for future in done:
                            absorb(future.result())
                            nxt = next(queue, None)
                            if nxt is not None:
                                pending.add(pool.submit(_score_task, nxt, top, *bounds(), prune=prune))
                except KeyboardInterrupt:
                    stop_pool(pool)  # running tasks' partial counts are dropped; the snapshot stays exact
                    raise
    except KeyboardInterrupt:
        pass
    return snapshot()


def _rank(cand: Candidate) -> tuple:
    # Ties in F (exact decompositions at the floor with equal F_comp) break by structure, deterministically.
    return (cand[0], cand[4], cand[5], cand[6])


def _result(system: ControlProblem, state: dict, total: int, seconds: float) -> ExhaustiveResult:
    n, m = system.n, system.m

    def ranked(cand: Candidate) -> RankedTree:
        fitness, f_err, f_comp, err, groups, parents, labels = cand
        tree = combinatorics.build_tree(n, m, groups, parents, labels)
        return RankedTree(tree, Estimate(err, f_comp, f_err, fitness))

    return ExhaustiveResult(
        system=system.name,
        count=state["count"],
        scored=state["scored"],
        total=total,
        seconds=seconds,
        top=tuple(ranked(c) for c in sorted(state["best"], key=_rank)),
        pareto=tuple(ranked(c) for c in state["front"]),
        unstable=state["unstable"],
    )
