"""Exhaustive search: score every decomposition and certify the optimum (and the Pareto set).

The enumeration is split into tasks, one per (input partition, tree shape); worker processes score
their tasks with their own :class:`~decomp_gym.estimate.Evaluator` and send back only the best ``K``
trees, the Pareto set over ``(F_err, F_comp)`` and counts, so memory stays small whatever ``N(n, m)``.

The blocks run on a local process pool or, one Ray task each, on a cluster (:mod:`decomp_gym.parallel`).
The result is built from the set of finished blocks alone, so it is the same on every backend. A
search can be split into ``k`` shards for a batch scheduler and put back together by :func:`merge`,
and a result file (:func:`to_file`, :func:`load`) holds its finished blocks, so an interrupted run
resumes where it stopped.
"""

from __future__ import annotations

import contextlib
import hashlib
import heapq
import math
import os
import re
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np
from threadpoolctl import threadpool_limits

from . import combinatorics
from ._echo import echo, echo_path
from ._memory import check_memory
from ._validate import check_int, check_number, is_int
from ._workers import available_cores, pool_size
from .datafiles import read_json_file
from .estimate import Estimate, Evaluator, Shape, reference
from .estimate.scored import ScoredTree
from .fileformat import check_format, format_tag, json_number, read_number
from .parallel import check_backend, map_blocks
from .pareto import front_superset, pareto_front
from .systems.problem import ControlProblem

__all__ = [
    "FILE_FORMAT",
    "LEGACY_FORMATS",
    "ExhaustiveResult",
    "exhaustive",
    "fingerprint",
    "from_file",
    "load",
    "merge",
    "pareto_front",
    "plan",
    "shard_indices",
    "task_masks",
    "to_file",
    "LARGE_SEARCH",
    "TREES_PER_SECOND",
    "task_bytes",
    "worker_count",
]

_Candidate = tuple[float, float, float, float, tuple, tuple, tuple]
# (fitness, f_err, f_comp, err_lqr, groups, parents, labels)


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
    top : tuple of ScoredTree
        The best trees by fitness, best first; ``top[0]`` is the certified optimum when complete.
    pareto : tuple of ScoredTree
        The non-dominated set over ``(F_err, F_comp)``, sorted by ``F_err``.
    unstable : int
        Scored trees whose decomposed closed loop is unstable.
    shard : (i, k) or None
        The shard searched; ``None`` for the whole search. ``total`` and ``complete`` refer to it.
    fingerprint : str
        :func:`fingerprint` of the system searched.
    top_k : int
        The ``top`` asked for.
    num_blocks : int
        Blocks in the search (or shard).
    blocks : mapping
        Per finished block index, ``(trees, scored, unstable, best, front)``: what the tables are
        built from, and what a resume or a merge needs.
    """

    system: str
    count: int
    scored: int
    total: int
    seconds: float
    top: tuple[ScoredTree, ...]
    pareto: tuple[ScoredTree, ...]
    unstable: int
    shard: tuple[int, int] | None = None
    fingerprint: str = ""
    top_k: int = 0
    num_blocks: int = 0
    blocks: Mapping[int, tuple] = field(default_factory=dict, repr=False, compare=False)

    @property
    def complete(self) -> bool:
        """Whether every decomposition was scored, so that ``top[0]`` is certified."""
        return self.count == self.total

    @property
    def optimum(self) -> ScoredTree:
        """The best tree found (certified when :attr:`complete`)."""
        return self.top[0]

    def as_dict(self) -> dict:
        """The CLI's ``--json`` object."""
        return {
            "system": self.system,
            "count": self.count,
            "scored": self.scored,
            "total": self.total,
            "complete": self.complete,
            "seconds": self.seconds,
            "unstable": self.unstable,
            "shard": None if self.shard is None else f"{self.shard[0]}/{self.shard[1]}",
            "blocks_done": len(self.blocks),
            "num_blocks": self.num_blocks,
            "top": [t.as_dict() for t in self.top],
            "pareto": [t.as_dict() for t in self.pareto],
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


LARGE_SEARCH = 10**10
"""The default ``max_trees`` of :func:`exhaustive`: a larger search (days of work on a workstation, e.g.
``N(12, 5)`` = 2.9e11 trees) is refused unless asked for with a larger ``max_trees`` or ``None``."""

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


def _score_task(
    task, top_k: int, bound: float = math.inf, exact_comp: float = math.inf, prune: bool = True, chunk: int = 8192
):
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
    front: list[_Candidate] = []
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

        def candidate(i: int, fitness=fitness, f_err=f_err, f_comp=f_comp, err=err, block=block) -> _Candidate:
            return (
                float(fitness[i]),
                float(f_err[i]),
                float(f_comp[i]),
                float(err[i]),
                groups,
                parents,
                tuple(block[i].tolist()),
            )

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
        chunk_front = front_superset(f_err[stable_idx], f_comp[stable_idx])
        points = [(float(f_err[i]), float(f_comp[i]), candidate(i)) for i in stable_idx[chunk_front].tolist()]
        front = [p[2] for p in pareto_front([(c[1], c[2], c) for c in front] + points)]
    return len(labels), scored, unstable, [b.cand for b in best], front


class _NegKey:
    """Max-heap wrapper on fitness, so the heap root is the worst of the kept best."""

    __slots__ = ("cand",)

    def __init__(self, cand: _Candidate) -> None:
        self.cand = cand

    def __lt__(self, other: _NegKey) -> bool:
        return self.cand[0] > other.cand[0]


_Block = tuple[int, int, int, list, list]
# One block's outcome: (trees, scored, unstable, best candidates, Pareto candidates).


def plan(system: ControlProblem) -> list[tuple[int, tuple, tuple, int]]:
    """The blocks of an exhaustive search of ``system``, in search order; a block's index is its identity.

    Many small groups come first: their trees are cheap, so good pruning bounds arrive early.
    """
    return sorted(_tasks(system.n, system.m), key=lambda t: (-t[0], -sum(p < 0 for p in t[2])))


def shard_indices(tasks: Sequence, shard: tuple[int, int]) -> list[int]:
    """The block indices of shard ``i`` of ``k`` (1-based): a deterministic split balanced in trees.

    Blocks go, largest first, to the shard with the fewest trees so far (ties to the lowest shard),
    so the ``k`` shards are disjoint, cover every block, and carry about ``1/k`` of the trees each.

    Raises
    ------
    ValueError
        If ``shard`` is not ``(i, k)`` with ``1 <= i <= k``.
    """
    i, k = _check_shard(shard)
    load = [0] * k
    owner = {}
    for index in sorted(range(len(tasks)), key=lambda j: (-tasks[j][3], j)):
        s = min(range(k), key=lambda j: (load[j], j))
        owner[index] = s
        load[s] += tasks[index][3]
    return [j for j in range(len(tasks)) if owner[j] == i - 1]


def _check_shard(shard) -> tuple[int, int]:
    try:
        i, k = (int(v) for v in shard)
    except (TypeError, ValueError):
        raise ValueError(f"shard must be a pair (i, k) of integers, got {shard!r}") from None
    if not (k >= 1 and 1 <= i <= k) or (i, k) != tuple(shard):
        raise ValueError(f"shard must be (i, k) with 1 <= i <= k, got {shard!r}")
    return i, k


def fingerprint(system: ControlProblem) -> str:
    """A hash of everything that decides an exhaustive result: the system's definition and the block plan.

    Parts of one search (shards, checkpoints) carry it, so results of different systems, settings or
    versions of the enumeration are never merged. The dynamics enter through the system's name.
    """
    digest = hashlib.sha256()
    digest.update(repr((_FINGERPRINT_FORMAT, system.name, system.state_names, system.input_names)).encode())
    for name in (
        "goal",
        "u0",
        "Q",
        "R",
        "gamma",
        "dt",
        "state_bounds",
        "limits",
        "lims",
        "num_points",
        "num_action_samples",
        "max_iter",
        "max_policy_iter",
    ):
        digest.update(name.encode())
        digest.update(np.ascontiguousarray(getattr(system, name), dtype=np.float64).tobytes())
    digest.update(repr([(t[1], t[2]) for t in plan(system)]).encode())
    return digest.hexdigest()[:32]


def exhaustive(
    system: ControlProblem,
    top: int = 10,
    workers: int | None = None,
    prune: bool = True,
    progress: Callable[[int, int], None] | None = None,
    checkpoint: Callable[[ExhaustiveResult], None] | None = None,
    checkpoint_seconds: float = 30.0,
    *,
    backend: str = "local",
    address: str | None = None,
    shard: tuple[int, int] | None = None,
    resume: ExhaustiveResult | None = None,
    max_trees: int | None = LARGE_SEARCH,
    oversubscribe: bool = False,
) -> ExhaustiveResult:
    """Search every decomposition of ``system``; return the certified best ``top`` and the Pareto set.

    Parameters
    ----------
    system : ControlProblem
    top : int
        How many of the best trees to keep.
    workers : int, optional
        Worker processes; all cores by default, 1 runs in this process. Never more than the blocks to score, nor
        than the available cores unless ``oversubscribe`` (:func:`worker_count`). With ``backend="ray"``, the
        CPUs of a Ray started for the run (a cluster's own CPUs decide otherwise).
    prune : bool
        Skip trees that provably cannot enter the best ``top`` or the Pareto set (see
        :func:`_score_task`); the result is the same, only ``scored`` is smaller.
    progress : callable, optional
        ``progress(done, total)`` after each finished block.
    checkpoint : callable, optional
        Called with the partial result every ``checkpoint_seconds`` (for atomic saves).
    backend : {"local", "ray"}
        A local process pool, or one Ray task per block (see :mod:`decomp_gym.parallel`).
    address : str, optional
        The Ray cluster's address; default ``RAY_ADDRESS``, else a local Ray started for the run.
    shard : (i, k), optional
        Score only shard ``i`` of ``k`` of the blocks (:func:`shard_indices`); :func:`merge` the
        ``k`` results for the whole search.
    resume : ExhaustiveResult, optional
        An earlier partial result of the same search (same system, ``top`` and ``shard``): its
        finished blocks are kept and not scored again.
    max_trees : int or None
        Refuse a search (this shard's share, less the resumed blocks) of more trees than this; default
        :data:`LARGE_SEARCH` (1e10 trees, about 55 core-hours at :data:`TREES_PER_SECOND`). ``None`` runs
        any size.
    oversubscribe : bool
        Allow more local workers than available cores.

    Returns
    -------
    ExhaustiveResult
        On Ctrl-C the partial result so far (``complete`` is False); nothing found is lost. The top
        trees and the Pareto set are a function of the finished blocks alone, so they are the same
        whatever the backend, the number of workers, the order in which blocks finish, or the split
        into shards and resumed runs.

    Raises
    ------
    BackendError
        If ``backend="ray"`` and Ray is not installed, the address does not answer, or a block is
        lost on the cluster after its retries; ``checkpoint`` has then been called with the
        finished blocks, so that a resumed run scores only the rest.
    """
    if not isinstance(system, ControlProblem):
        raise TypeError(f"exhaustive needs a ControlProblem, got {type(system).__name__}")
    top = check_int("top", top, minimum=1, integral_float=True)
    if workers is not None:
        check_int("workers", workers, minimum=1, rule="a positive integer (or None for all cores)")
    check_backend(backend, address)
    total = combinatorics.count(system.n, system.m)
    cores = workers or available_cores()
    if backend == "local":
        workers = cores = worker_count(system, workers, shard=shard, resume=resume, oversubscribe=oversubscribe)
        check_memory(
            cores * task_bytes(system.n, system.m),
            f"exhaustive search of {system.name} (n={system.n}, m={system.m}; {cores} worker(s) holding a task's label "
            "arrays)",
            "use fewer workers, or a system with fewer states and inputs",
        )
    if max_trees is not None and (not is_int(max_trees) or max_trees < 1):
        raise ValueError(f"max_trees must be a positive integer or None, got {max_trees!r}")
    tasks = plan(system)
    wanted = list(range(len(tasks))) if shard is None else shard_indices(tasks, shard)
    todo_trees = sum(tasks[i][3] for i in wanted if resume is None or i not in resume.blocks)
    if max_trees is not None and todo_trees > max_trees:
        raise ValueError(
            f"exhaustive search of {system.name} would score {todo_trees:.3g} of its {total:.3g} trees, more than "
            f"max_trees={max_trees:.3g} (about {todo_trees / TREES_PER_SECOND / cores / 3600:.3g} hours on {cores} "
            "worker(s)); pass max_trees=None (or a larger number) to run it, or split it with shard=(i, k)"
        )
    shard = None if shard is None else _check_shard(shard)
    ident = fingerprint(system)
    blocks: dict[int, _Block] = {}
    if resume is not None:
        _check_same_search(resume, ident, top, shard, "resume")
        blocks.update(resume.blocks)
    meta = _Meta(system, ident, top, shard, sum(tasks[i][3] for i in wanted), len(wanted))
    todo = [i for i in wanted if i not in blocks]
    floor = -math.expm1(-reference(system).eps)
    running = {"best": [], "exact": math.inf, "count": sum(b[0] for b in blocks.values())}
    for block in blocks.values():
        _tighten(running, block, top, floor)
    start = time.perf_counter()
    earlier = resume.seconds if resume is not None else 0.0
    last_checkpoint = [start]

    def snapshot() -> ExhaustiveResult:
        return _result(meta, blocks, earlier + time.perf_counter() - start)

    def bounds(_task) -> tuple:
        kth = running["best"][-1][0] if len(running["best"]) == top else math.inf
        return top, kth, running["exact"], prune

    if not todo:
        return snapshot()
    jobs = map_blocks(
        _score_task,
        [tasks[i] for i in todo],
        args=bounds,
        backend=backend,
        address=address,
        workers=workers,
        initializer=_init_worker,
        initargs=(system,),
        oversubscribe=oversubscribe,
    )
    try:
        with contextlib.closing(jobs):
            for position, block in jobs:
                blocks[todo[position]] = block
                running["count"] += block[0]
                _tighten(running, block, top, floor)
                if progress:
                    progress(running["count"], meta.total)
                if checkpoint and time.perf_counter() - last_checkpoint[0] > checkpoint_seconds:
                    checkpoint(snapshot())
                    last_checkpoint[0] = time.perf_counter()
    except KeyboardInterrupt:
        pass
    except Exception:
        if checkpoint and blocks:
            checkpoint(snapshot())  # what finished is kept for a resume
        raise
    return snapshot()


def worker_count(
    system: ControlProblem,
    workers: int | None = None,
    *,
    shard: tuple[int, int] | None = None,
    resume: ExhaustiveResult | None = None,
    oversubscribe: bool = False,
) -> int:
    """The local worker processes :func:`exhaustive` starts: ``workers`` (all available cores by default), never
    more than the blocks left to score (a block is one job), nor than the available cores unless ``oversubscribe``."""
    tasks = plan(system)
    wanted = range(len(tasks)) if shard is None else shard_indices(tasks, shard)
    todo = sum(1 for i in wanted if resume is None or i not in resume.blocks)
    return pool_size(workers, todo, oversubscribe=oversubscribe)


def _tighten(running: dict, block: _Block, top: int, floor: float) -> None:
    """Fold one block into the pruning bounds: the ``top``-th best fitness and the cheapest exact tree."""
    running["best"] = sorted(running["best"] + list(block[3]), key=_rank)[:top]
    exact = [c[2] for c in block[4] if c[1] <= floor * (1 + 1e-12)]
    running["exact"] = min([running["exact"], *exact])


def _check_same_search(part: ExhaustiveResult, ident: str, top: int, shard, what: str) -> None:
    if part.fingerprint != ident:
        raise ValueError(
            f"cannot {what}: the part is of another system or settings ({part.system}, fingerprint {part.fingerprint} != {ident})"
        )
    if part.top_k != top:
        raise ValueError(f"cannot {what}: the part kept the best {part.top_k} trees, this search keeps {top}")
    if part.shard != shard:
        raise ValueError(
            f"cannot {what}: the part is shard {_shard_text(part.shard)}, this search is shard {_shard_text(shard)}"
        )


def _shard_text(shard) -> str:
    return "none (the whole search)" if shard is None else f"{shard[0]}/{shard[1]}"


def _rank(cand: _Candidate) -> tuple:
    # Ties in F (exact decompositions at the floor with equal F_comp) break by structure, deterministically.
    return (cand[0], cand[4], cand[5], cand[6])


@dataclass(frozen=True)
class _Meta:
    system: ControlProblem
    fingerprint: str
    top: int
    shard: tuple[int, int] | None
    total: int
    num_blocks: int


def _result(meta: _Meta, blocks: Mapping[int, _Block], seconds: float) -> ExhaustiveResult:
    """The result held by ``blocks``: a function of the set of finished blocks, not of their order."""
    n, m = meta.system.n, meta.system.m
    order = sorted(blocks)
    best = sorted((c for i in order for c in blocks[i][3]), key=_rank)[: meta.top]
    front = [p[2] for p in pareto_front([(c[1], c[2], c) for i in order for c in blocks[i][4]])]
    eps = reference(meta.system).eps

    def ranked(cand: _Candidate) -> ScoredTree:
        fitness, f_err, f_comp, err, groups, parents, labels = cand
        tree = combinatorics.build_tree(n, m, groups, parents, labels)
        return ScoredTree.of(tree, Estimate(err, f_comp, f_err, fitness, floor=eps), meta.system)

    return ExhaustiveResult(
        system=meta.system.name,
        count=sum(blocks[i][0] for i in order),
        scored=sum(blocks[i][1] for i in order),
        total=meta.total,
        seconds=seconds,
        top=tuple(ranked(c) for c in best),
        pareto=tuple(ranked(c) for c in front),
        unstable=sum(blocks[i][2] for i in order),
        shard=meta.shard,
        fingerprint=meta.fingerprint,
        top_k=meta.top,
        num_blocks=meta.num_blocks,
        blocks=MappingProxyType({i: blocks[i] for i in order}),
    )


def merge(parts: Sequence[ExhaustiveResult], system: ControlProblem) -> ExhaustiveResult:
    """Combine the ``k`` shards of one search (see ``exhaustive(shard=...)``) into the whole result.

    The top trees and the Pareto set equal those of one unsharded run.

    Raises
    ------
    ValueError
        If the parts are of different systems or settings (``top``, ``k``), a shard is missing or
        given twice, a part is not a shard of ``system``, or a part is incomplete.
    """
    if not parts:
        raise ValueError("merge needs at least one part")
    ident = fingerprint(system)
    k = None
    seen: dict[int, int] = {}
    for number, part in enumerate(parts, 1):
        if part.fingerprint != ident:
            raise ValueError(
                f"part {number} is of another system or settings than {system.name!r} (fingerprint {part.fingerprint} != {ident})"
            )
        if part.top_k != parts[0].top_k:
            raise ValueError(f"part {number} kept the best {part.top_k} trees, part 1 kept {parts[0].top_k}")
        shard = part.shard or (1, 1)
        if k is not None and shard[1] != k:
            raise ValueError(f"part {number} is shard {shard[0]}/{shard[1]}, but part 1 is of {k} shards")
        k = shard[1]
        if shard[0] in seen:
            raise ValueError(f"shard {shard[0]}/{k} is given twice (parts {seen[shard[0]]} and {number})")
        seen[shard[0]] = number
        if not part.complete:
            raise ValueError(
                f"part {number} (shard {shard[0]}/{k}) is incomplete: {part.count:,} of {part.total:,} trees; finish it with --resume"
            )
    missing = sorted(set(range(1, k + 1)) - set(seen))
    if missing:
        raise ValueError(f"shards {', '.join(f'{i}/{k}' for i in missing)} are missing")
    blocks: dict[int, _Block] = {}
    for part in parts:
        blocks.update(part.blocks)
    tasks = plan(system)
    meta = _Meta(system, ident, parts[0].top_k, None, sum(t[3] for t in tasks), len(tasks))
    if len(blocks) != len(tasks):
        raise ValueError(f"the parts hold {len(blocks)} of the search's {len(tasks)} blocks")
    return _result(meta, blocks, sum(part.seconds for part in parts))


FILE_FORMAT = format_tag("exhaustive", 1)
"""The format tag of an exhaustive result file (a checkpoint, a shard or a whole search)."""

#: The tag files carried before the one tag convention; it also salts :func:`fingerprint`, so that the
#: fingerprints (and the resumes they allow) stay those of the files already written.
_FINGERPRINT_FORMAT = "decomp_gym.exhaustive/1"

#: The ``"format"`` strings of exhaustive result files written before the one tag convention, and their versions.
LEGACY_FORMATS = {_FINGERPRINT_FORMAT: 1}


def _encode(cand: _Candidate) -> list:
    fitness, f_err, f_comp, err, groups, parents, labels = cand
    return [
        json_number(fitness),
        json_number(f_err),
        json_number(f_comp),
        json_number(err),
        [list(g) for g in groups],
        list(parents),
        list(labels),
    ]


def _estimate_figure(value, name: str, *, infinite: bool = False) -> float:
    """A candidate's figure: a finite number (``>= 0`` but for ``err``), or ``"inf"`` where ``infinite``."""
    number = read_number(name, value, allowed=("inf",) if infinite else ())
    if not infinite and number < 0:
        raise ValueError(f"{name} must be >= 0, got {value!r}")
    return number


def _decode(item, task, n: int) -> _Candidate:
    """One candidate of the block of ``task``: its figures, and a labelling of ``n`` states that is a tree of the
    block's (partition, shape), so that nothing out of range reaches :func:`combinatorics.build_tree`."""
    if not isinstance(item, list) or len(item) != 7:
        raise ValueError(f"a candidate must be a list of 7 fields, got {echo(item)}")
    fitness, f_err, f_comp, err, groups, parents, labels = item
    r, task_groups, task_parents, _ = task
    if groups != [list(g) for g in task_groups] or parents != list(task_parents):
        raise ValueError(
            f"a candidate's groups and parents {echo(groups)}, {echo(parents)} are not those of its block "
            f"({[list(g) for g in task_groups]}, {list(task_parents)})"
        )
    if (
        not isinstance(labels, list)
        or len(labels) != n
        or not all(is_int(v) and 0 <= v < r for v in labels)
        or not set(combinatorics.leaf_groups(task_parents)) <= set(labels)
    ):
        raise ValueError(
            f"a candidate's labels must give each of the {n} states a group 0..{r - 1}, every leaf group owning one, "
            f"got {echo(labels)}"
        )
    return (
        _estimate_figure(fitness, "fitness"),
        _estimate_figure(f_err, "f_err"),
        _estimate_figure(f_comp, "f_comp"),
        _estimate_figure(err, "err", infinite=True),
        task_groups,
        task_parents,
        tuple(int(v) for v in labels),
    )


def _decode_block(raw, task, n: int, top: int) -> _Block:
    """A block ``[trees, scored, unstable, top, pareto]`` of ``task``, every field checked."""
    if not isinstance(raw, list) or len(raw) != 5:
        raise ValueError(f"a block must be a list [trees, scored, unstable, top, pareto], got {echo(raw)}")
    trees, scored, unstable, best, front = raw
    if not is_int(trees) or trees != task[3]:
        raise ValueError(f"the block covers {echo(trees)} trees, the search's block has {task[3]}")
    if not is_int(scored) or not 0 <= scored <= trees or not is_int(unstable) or not 0 <= unstable <= scored:
        raise ValueError(
            f"scored and unstable must be integers with 0 <= unstable <= scored <= {trees}, got "
            f"{echo(scored)} and {echo(unstable)}"
        )
    if not isinstance(best, list) or not isinstance(front, list) or len(best) > top:
        raise ValueError(f"top and pareto must be lists of candidates, top of at most {top}")
    return trees, scored, unstable, [_decode(c, task, n) for c in best], [_decode(c, task, n) for c in front]


def to_file(result: ExhaustiveResult) -> dict:
    """The JSON object of an exhaustive result file: ``result.as_dict()`` plus what a resume or merge needs.

    Floats are written exactly (shortest repr); non-finite ones as strings (``"inf"``).
    """
    blocks = {
        str(i): [b[0], b[1], b[2], [_encode(c) for c in b[3]], [_encode(c) for c in b[4]]]
        for i, b in result.blocks.items()
    }
    extra = {
        **FILE_FORMAT,
        "fingerprint": result.fingerprint,
        "top_k": result.top_k,
        "num_blocks": result.num_blocks,
    }
    return {
        **result.as_dict(),
        **extra,
        "shard": None if result.shard is None else list(result.shard),
        "blocks": blocks,
    }


def from_file(data: Mapping, system: ControlProblem, where: str = "the file") -> ExhaustiveResult:
    """An :class:`ExhaustiveResult` from :func:`to_file`'s object; the tables are rebuilt from its blocks.

    Raises
    ------
    ValueError
        If ``data`` is not such an object, or is of another system or version of the search.
    """
    if not isinstance(data, Mapping) or "format" not in data:
        raise ValueError(f'{where} is not an exhaustive result file (no "format": "{FILE_FORMAT["format"]}")')
    check_format(data, "exhaustive", (1,), where, legacy=LEGACY_FORMATS)
    if data.get("fingerprint") != fingerprint(system):
        raise ValueError(
            f"{where} is of another system or settings than {echo(system.name)} (its system: {echo(data.get('system'))})"
        )
    missing = [key for key in ("shard", "blocks", "top_k", "seconds") if key not in data]
    if missing:
        raise ValueError(f"{where} is a damaged exhaustive result file: it lacks the field(s) {missing}")
    damaged = f"{where} is a damaged exhaustive result file:"
    if not isinstance(data["blocks"], Mapping):
        raise ValueError(f'{damaged} "blocks" must map block numbers to blocks, got {type(data["blocks"]).__name__}')
    top, seconds = data["top_k"], data["seconds"]
    if not is_int(top) or top < 1:
        raise ValueError(f'{damaged} "top_k" must be a positive integer, got {echo(top)}')
    check_number(f'{damaged} "seconds"', seconds, minimum=0)
    try:
        shard = None if data["shard"] is None else _check_shard(tuple(data["shard"]))
    except (TypeError, ValueError):
        raise ValueError(
            f'{damaged} "shard" must be null or [i, k] with 1 <= i <= k, got {echo(data["shard"])}'
        ) from None
    tasks = plan(system)
    wanted = range(len(tasks)) if shard is None else shard_indices(tasks, shard)
    blocks = {}
    for i, b in data["blocks"].items():
        if not isinstance(i, str) or not re.fullmatch(r"0|[1-9][0-9]{0,8}", i) or int(i) >= len(tasks):
            raise ValueError(f"{damaged} block number {echo(i)} must be an integer 0..{len(tasks) - 1}")
        try:
            blocks[int(i)] = _decode_block(b, tasks[int(i)], system.n, top)
        except ValueError as exc:
            raise ValueError(f"{damaged} block {i}: {exc}") from None
    seconds, top = float(seconds), int(top)
    stray = sorted(set(blocks) - set(wanted))
    if stray:
        raise ValueError(f"{where} holds blocks {stray[:5]} that are not in shard {_shard_text(shard)}")
    meta = _Meta(system, data["fingerprint"], top, shard, sum(tasks[i][3] for i in wanted), len(wanted))
    return _result(meta, blocks, seconds)


def load(path: str | os.PathLike, system: ControlProblem) -> ExhaustiveResult:
    """Read an exhaustive result file (see :func:`to_file`) of ``system``.

    Raises
    ------
    FileNotFoundError
        If there is no file at ``path``.
    ValueError
        If it is not valid JSON or not an exhaustive result file of ``system``.
    """
    data = read_json_file(path, "exhaustive result file")
    return from_file(data, system, echo_path(path))
