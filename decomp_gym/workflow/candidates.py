"""Stage 1, candidates: the certified best and Pareto set of an exhaustive search when it fits a share of the
budget, otherwise the best of several GA runs and an NSGA-II front; deduplicated by key, exact ties kept."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

from .. import combinatorics
from .._validate import check_field, field_number
from ..estimate.scored import ScoredTree
from ..exhaustive_search import TREES_PER_SECOND, exhaustive
from ..parallel import map_blocks
from ..systems.problem import ControlProblem
from ..tree import InputTree
from .config import DesignConfig

__all__ = ["Candidate", "CandidateStage", "find_candidates", "exhaustive_seconds"]


@dataclass(frozen=True)
class Candidate:
    """A decomposition that may become the design: its LQR figures, where it came from and its size.

    Attributes
    ----------
    index : int
        Its number in the run (policy files are named by it).
    scored : ScoredTree
        The tree with ``err_lqr``, ``F_comp``, ``F_err`` and ``F``.
    sources : tuple of str
        The searches that found it (``"exhaustive top"``, ``"pareto"``, ``"ga seed 0"``, ``"nsga2"``).
    params : int
        Policy table entries on the system's grid (docs/spec.md section 2.6).
    pareto : bool
        Whether it is on the Pareto set of ``(F_err, F_comp)`` the stage found.
    """

    index: int
    scored: ScoredTree
    sources: tuple[str, ...]
    params: int
    pareto: bool

    @property
    def tree(self) -> InputTree:
        """The decomposition."""
        return self.scored.tree

    @property
    def notation(self) -> str:
        """The tree in the paper's notation."""
        return self.scored.notation

    def to_dict(self) -> dict:
        """JSON form: the scored tree's fields plus ``index``, ``sources``, ``params`` and ``pareto``."""
        return {
            "index": self.index,
            **self.scored.as_dict(),
            "sources": list(self.sources),
            "params": self.params,
            "pareto": self.pareto,
        }

    @classmethod
    def from_dict(cls, data: dict, system: ControlProblem) -> Candidate:
        """Inverse of :meth:`to_dict`; every field is checked."""
        data = check_field("a candidate", data, dict)
        sources = check_field("sources", data.get("sources"), list)
        return cls(
            check_field("index", data.get("index"), int),
            ScoredTree.from_dict(data, system),
            tuple(check_field("a source", s, str) for s in sources),
            check_field("params", data.get("params"), int),
            check_field("pareto", data.get("pareto"), bool),
        )


@dataclass(frozen=True)
class CandidateStage:
    """What stage 1 found.

    Attributes
    ----------
    method : str
        ``"exhaustive"`` or ``"ga+nsga2"``.
    projected_exhaustive : float
        Wall seconds the exhaustive search was projected to take (at the exhaustive search's trees per second per
        core, times the machine's load factor).
    seconds : float
        Wall seconds the stage took.
    certified : bool
        Whether the exhaustive search covered every tree, so that its best is certified.
    candidates : tuple of Candidate
        Best first by ``F``, numbered in that order.
    """

    method: str
    projected_exhaustive: float
    seconds: float
    certified: bool
    candidates: tuple[Candidate, ...]

    def to_dict(self) -> dict:
        """JSON form."""
        return {
            "method": self.method,
            "projected_exhaustive": self.projected_exhaustive,
            "seconds": self.seconds,
            "certified": self.certified,
            "candidates": [c.to_dict() for c in self.candidates],
        }

    @classmethod
    def from_dict(cls, data: dict, system: ControlProblem) -> CandidateStage:
        """Inverse of :meth:`to_dict`."""
        data = check_field("the candidates stage", data, dict)
        return cls(
            check_field("method", data.get("method"), str),
            field_number("projected_exhaustive", data.get("projected_exhaustive")),
            field_number("seconds", data.get("seconds")),
            check_field("certified", data.get("certified"), bool),
            tuple(Candidate.from_dict(c, system) for c in check_field("candidates", data.get("candidates"), list)),
        )


def exhaustive_seconds(system: ControlProblem, workers: int) -> float:
    """Projected wall seconds of an exhaustive search of ``system`` on ``workers`` cores."""
    return combinatorics.count(system.n, system.m) / TREES_PER_SECOND / max(1, workers)


def _search_job(job):
    """One search run in a worker: ``(system, method, seconds, seed, top)`` -> its best trees (a Pareto front for
    NSGA-II) as ScoredTrees."""
    from threadpoolctl import threadpool_limits

    from ..agents import Budget, get_method

    system, method, seconds, seed, top = job
    with threadpool_limits(1):
        result = get_method(method)(system, Budget(seconds=seconds), seed, top=top)
    return result.best


def find_candidates(
    system: ControlProblem, config: DesignConfig, workers: int, slowdown: float, say: Callable[[str], None]
) -> CandidateStage:
    """Stage 1 (module docstring): the exhaustive search when projected (times ``slowdown``, the machine's load
    factor) within ``exhaustive_share`` of the budget, else ``ga_seeds`` GA runs and one NSGA-II run side by side
    on ``workers`` processes within ``search_seconds``.

    ``KeyboardInterrupt`` passes through (the stage is then not done and is run again on resume).
    """
    start = time.perf_counter()
    projected = exhaustive_seconds(system, workers) * slowdown
    found: dict[InputTree, tuple[ScoredTree, list[str]]] = {}
    pareto: set[InputTree] = set()

    def add(items, source: str, on_front: bool = False) -> None:
        for item in items:
            if not item.estimate.stable:
                continue
            entry = found.setdefault(item.tree, (item, []))
            if source not in entry[1]:
                entry[1].append(source)
            if on_front:
                pareto.add(item.tree)

    if projected <= config.exhaustive_share * config.budget:
        total = combinatorics.count(system.n, system.m)
        say(f"candidates: exhaustive search of {total:,} trees (projected {projected:.0f} s wall on {workers} core(s))")
        result = exhaustive(system, top=config.top, workers=workers, progress=_block_progress(say))
        if not result.complete:  # Ctrl-C inside the search: its partial result is not a certified stage
            raise KeyboardInterrupt
        add(result.top, "exhaustive top")
        add(result.pareto, "pareto", on_front=True)
        method, certified = "exhaustive", True
    else:
        runs = [("ga", config.seed + i) for i in range(config.ga_seeds)] + [("nsga2", config.seed)]
        lanes = min(workers, len(runs))
        seconds = config.search_seconds() * lanes / len(runs)
        say(
            f"candidates: the exhaustive search would take {projected:.0f} s, over {config.exhaustive_share:.0%} of "
            f"the budget; {config.ga_seeds} GA run(s) and one NSGA-II run of {seconds:.0f} s each on {lanes} "
            "process(es)"
        )
        jobs = [(system, method, seconds, seed, config.top) for method, seed in runs]
        for index, best in map_blocks(_search_job, jobs, workers=_lanes(system, lanes), ahead=1):
            method, seed = runs[index]
            name = "nsga2" if method == "nsga2" else f"ga seed {seed}"
            add(best, name, on_front=method == "nsga2")
            say(f"  {name}: {len(best)} tree(s)")
        method, certified = "ga+nsga2", False
    ranked = sorted(found.values(), key=lambda e: (e[0].fitness, e[0].notation))
    candidates = tuple(
        Candidate(i, item, tuple(sources), int(item.tree.num_policy_parameters(system.num_points)), item.tree in pareto)
        for i, (item, sources) in enumerate(ranked)
    )
    seconds = time.perf_counter() - start
    say(f"candidates: {len(candidates)} distinct tree(s) in {seconds:.1f} s")
    return CandidateStage(method, projected, seconds, certified, candidates)


def _lanes(system: ControlProblem, lanes: int) -> int:
    """``lanes`` processes, or 1 (this process) when the system cannot be sent to a worker (a lambda's dynamics)."""
    import pickle

    try:
        pickle.dumps(system)
    except Exception:  # noqa: BLE001 - any pickling failure means: run here
        return 1
    return lanes


def _block_progress(say: Callable[[str], None], every: float = 10.0):
    """An exhaustive-search progress hook that reports the trees covered at most every ``every`` seconds."""
    last = [time.perf_counter()]

    def report(done: int, total: int) -> None:
        now = time.perf_counter()
        if now - last[0] >= every or done == total:
            last[0] = now
            say(f"  exhaustive: {done:,}/{total:,} trees")

    return report
