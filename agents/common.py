"""Pieces every search shares: one run's bookkeeping, progress, Ctrl-C handling and settings.

A search function has the signature of :data:`SearchFunction`::

    search(target, budget, seed=0, *, top=10, progress=None, settings=None, **options) -> SearchResult

where ``target`` is a :class:`~decomp_gym.systems.ControlProblem` or an
:class:`~decomp_gym.estimate.Evaluator` (pass an Evaluator to share its fitness cache), ``budget`` a
:class:`~decomp_gym.agents.result.Budget`, and ``options`` the fields of the method's frozen settings
dataclass (unknown ones raise ``TypeError``, see :func:`make_settings`).

API
---
:class:`SearchRun`
    The mutable state of one search. Build it, drive it with :meth:`SearchRun.loop`, and finish with
    :meth:`SearchRun.result`::

        run = SearchRun(target, budget, method="ga", seed=seed, settings=asdict(cfg), top=top, progress=progress)
        def step() -> bool | None:          # one generation / batch / rollout
            trees = propose(run.rng)
            estimates = run.evaluate(trees)  # len(estimates) <= len(trees): a prefix, see below
            ...
        run.loop(step)                       # until the budget is spent, step() returns False, or Ctrl-C
        return run.result()

    - ``run.rng``: ``numpy.random.default_rng(seed)``; draw every random choice from it.
    - ``run.evaluate(trees)``: scores a batch through the shared Evaluator (one batched call), updates the
      best trees, the best-so-far curve and the progress hook. Under an evaluation budget it scores only
      the longest prefix of ``trees`` whose new (not yet seen by this run) trees fit in what is left, and
      returns the estimates of that prefix. Pair them with ``zip(trees, estimates)``.
    - ``run.unique``: distinct trees this run has scored (cache hits from an Evaluator shared with earlier
      searches count once, as the search did look at them). The evaluation budget counts the same thing,
      so a search gives the same result whatever the shared cache held before.
    - ``run.spent()``: the budget is used up, or every decomposition of the system has been seen
      (``run.exhausted``; ``run.space_size`` is ``N(n, m)``). ``run.remaining_evals`` (``inf`` without an
      evaluation limit) and ``run.admit(trees)`` (how many leading trees fit) help plan a batch.
    - ``run.best_fitness``, ``run.best`` (list of ``(tree, estimate)``, best first, at most ``top``).
    - ``run.loop(step)`` catches ``KeyboardInterrupt`` and sets ``run.interrupted``; it also stops after
      ``idle_limit`` (1000) steps in a row that found no new tree (``run.idle_stop``), so a search stuck in
      seen trees cannot spin forever under an evaluation-only budget.
    - ``run.result(best=None)`` builds the frozen :class:`SearchResult`; ``best`` overrides the trees
      listed (NSGA-II passes its Pareto front), otherwise the ``top`` best by fitness.
    - ``SearchRun(..., pareto=True)`` also keeps ``run.pareto``, a :class:`ParetoArchive` of everything scored.

:class:`ProgressInfo`, :data:`Progress`
    The progress hook: a callable receiving a ``ProgressInfo`` (elapsed s, unique evaluations, best F,
    fraction of the budget used) after every batch, at most every ``SearchRun.progress_interval`` s and
    once at the end (``done=True``). A hook may raise ``KeyboardInterrupt`` to stop the search as Ctrl-C
    does (the experiment runner stops its workers that way).
:func:`tqdm_progress`
    A context manager yielding a ``Progress`` hook that draws a tqdm bar on stderr (what the CLI uses).
:func:`make_settings`
    Builds a frozen settings dataclass from ``settings=`` and keyword ``options``, rejecting unknown ones.
:func:`as_evaluator`
    A ``ControlProblem`` or ``Evaluator`` in, an ``Evaluator`` out.
:func:`best_fitness`
    The lowest ``F`` among a result's trees (for NSGA-II, over its front).
:class:`ParetoArchive`
    Incremental non-dominated set over ``(F_err, F_comp)``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any, Protocol, TypeVar

import numpy as np

from decomp_gym._validate import OptionError, check_int
from decomp_gym.combinatorics import count
from decomp_gym.estimate import Estimate, Evaluator
from decomp_gym.pareto import pareto_front
from decomp_gym.systems.problem import ControlProblem
from decomp_gym.tree import InputTree

from .result import Budget, BudgetClock, CurvePoint, ScoredTree, SearchResult

__all__ = [
    "ParetoArchive",
    "Progress",
    "ProgressInfo",
    "SearchFunction",
    "SearchRun",
    "as_evaluator",
    "best_fitness",
    "in_memory_logger",
    "make_settings",
    "tqdm_progress",
]


@dataclass(frozen=True)
class ProgressInfo:
    """What the progress hook is told.

    Attributes
    ----------
    elapsed : float
        Seconds since the search started.
    evals : int
        Unique decompositions scored so far.
    best_fitness : float
        Best ``F`` so far (``inf`` before the first evaluation).
    fraction : float
        Share of the budget used, in [0, 1] (the larger of the time and evaluation shares).
    done : bool
        Whether this is the final call.
    """

    elapsed: float
    evals: int
    best_fitness: float
    fraction: float
    done: bool = False


Progress = Callable[[ProgressInfo], None]
"""A progress hook."""


class SearchFunction(Protocol):
    """The signature every search in :data:`decomp_gym.agents.METHODS` has."""

    def __call__(
        self,
        target: ControlProblem | Evaluator,
        budget: Budget,
        seed: int = 0,
        *,
        top: int = 10,
        progress: Progress | None = None,
        settings: Any = None,
        **options: Any,
    ) -> SearchResult: ...


_S = TypeVar("_S")


def make_settings(cls: type[_S], settings: _S | None, options: dict) -> _S:
    """Build a frozen settings dataclass ``cls`` from a base ``settings`` and keyword overrides.

    Raises
    ------
    TypeError
        If ``settings`` is not a ``cls``, or an option is not a field of ``cls`` (the message lists them).
    """
    if settings is not None and not isinstance(settings, cls):
        raise TypeError(f"settings must be a {cls.__name__}, got {type(settings).__name__}")
    known = [f.name for f in dataclasses.fields(cls)]  # type: ignore[arg-type]
    unknown = sorted(set(options) - set(known))
    if unknown:
        raise OptionError(f"{cls.__name__} has no option(s) {unknown}; known options: {known}")
    base = settings if settings is not None else cls()
    return dataclasses.replace(base, **options) if options else base  # type: ignore[type-var]


def as_evaluator(target: ControlProblem | Evaluator) -> Evaluator:
    """The Evaluator to score with: ``target`` itself, or a fresh one for a ``ControlProblem``."""
    if isinstance(target, Evaluator):
        return target
    if isinstance(target, ControlProblem):
        return Evaluator(target)
    raise TypeError(f"a search needs a ControlProblem or an Evaluator, got {type(target).__name__}")


def best_fitness(result: SearchResult) -> float:
    """The lowest ``F`` among a result's trees (for NSGA-II, over its front); ``inf`` when it has none."""
    return min((b.fitness for b in result.best), default=math.inf)


class ParetoArchive:
    """The non-dominated set over ``(F_err, F_comp)`` of every tree added; both objectives minimised.

    Trees with equal objectives are all kept (neither dominates the other).
    """

    def __init__(self) -> None:
        self._items: list[tuple[float, float, bytes, InputTree, Estimate]] = []
        self.changes = 0  # how many times add() changed the front

    def __len__(self) -> int:
        return len(self._items)

    def add(self, trees: Iterable[InputTree], estimates: Iterable[Estimate]) -> None:
        """Merge a batch into the archive."""
        have = {item[2] for item in self._items}
        merged = list(self._items)
        for tree, est in zip(trees, estimates):
            key = tree.key()
            if key not in have:
                have.add(key)
                merged.append((est.f_err, est.f_comp, key, tree, est))
        if len(merged) == len(self._items):
            return
        # sorted by key first, so that ties keep a fixed order (pareto_front sorts stably)
        front = pareto_front(sorted(merged, key=lambda it: it[2]), rtol=0, keep_ties=True)
        if [it[2] for it in front] != [it[2] for it in self._items]:
            self.changes += 1
        self._items = front

    def front(self) -> list[tuple[InputTree, Estimate]]:
        """The archive, sorted by ``F_err`` (then ``F_comp``, then key)."""
        return [(item[3], item[4]) for item in self._items]


class SearchRun:
    """Bookkeeping of one search: budget, best trees, best-so-far curve, progress and Ctrl-C.

    Parameters
    ----------
    target : ControlProblem or Evaluator
        What to score with; an Evaluator shares its cache.
    budget : Budget
        Wall-clock seconds and/or unique evaluations.
    method : str
        The method's name, recorded in the result.
    seed : int
        Seeds ``self.rng = numpy.random.default_rng(seed)``.
    settings : dict
        JSON-ready settings recorded in the result (the budget and ``top`` are added).
    top : int
        How many best trees the result lists.
    progress : Progress, optional
        The progress hook.
    pareto : bool
        Also keep a :class:`ParetoArchive` of every tree scored, as ``self.pareto``.
    """

    progress_interval: float = 0.1

    def __init__(
        self,
        target: ControlProblem | Evaluator,
        budget: Budget,
        *,
        method: str,
        seed: int,
        settings: dict | None = None,
        top: int = 10,
        progress: Progress | None = None,
        pareto: bool = False,
    ) -> None:
        if not isinstance(budget, Budget):
            raise TypeError(f"budget must be a Budget, got {type(budget).__name__}")
        check_int("seed", seed, minimum=0)
        check_int("top", top, minimum=1)
        if progress is not None and not callable(progress):
            raise TypeError(f"progress must be callable, got {type(progress).__name__}")
        self.evaluator = as_evaluator(target)
        self.system = self.evaluator.system
        self.budget = budget
        self.method = str(method)
        self.seed = int(seed)
        self.top = int(top)
        self.settings = dict(settings or {})
        self.progress = progress
        self.rng = np.random.default_rng(self.seed)
        self.interrupted = False
        self.idle_stop = False
        self.pareto: ParetoArchive | None = ParetoArchive() if pareto else None
        self.space_size = count(self.system.n, self.system.m)
        self._seen: set[bytes] = set()
        self._top: list[tuple[float, bytes, InputTree, Estimate]] = []
        self._curve: list[CurvePoint] = []
        self._last_progress = -math.inf
        self.clock = BudgetClock(budget, self)  # counts self.unique

    # -- state --

    @property
    def unique(self) -> int:
        """Distinct trees scored by this run."""
        return len(self._seen)

    @property
    def elapsed(self) -> float:
        """Seconds since the run started."""
        return self.clock.elapsed

    @property
    def remaining_evals(self) -> float:
        """Unique evaluations left (``inf`` without an evaluation limit)."""
        return self.clock.remaining_evals

    @property
    def exhausted(self) -> bool:
        """Whether every decomposition of the system has been scored."""
        return self.unique >= self.space_size

    def spent(self) -> bool:
        """Whether the budget is used up or the search space is exhausted."""
        return self.clock.spent() or self.exhausted

    @property
    def best_fitness(self) -> float:
        """The best ``F`` so far (``inf`` before any evaluation)."""
        return self._top[0][0] if self._top else math.inf

    @property
    def best(self) -> list[tuple[InputTree, Estimate]]:
        """The ``top`` best distinct trees so far, best first (ties by key)."""
        return [(t, e) for _, _, t, e in self._top]

    def fraction(self) -> float:
        """Share of the budget used, in [0, 1]."""
        parts = [0.0]
        if self.budget.seconds is not None:
            parts.append(self.elapsed / self.budget.seconds)
        if self.budget.evals is not None:
            parts.append(self.unique / self.budget.evals)
        parts.append(self.unique / self.space_size)
        return min(1.0, max(parts))

    # -- scoring --

    def admit(self, trees: Sequence[InputTree]) -> int:
        """How many leading ``trees`` fit in the evaluation budget (new trees counted once)."""
        left = self.remaining_evals
        if math.isinf(left):
            return len(trees)
        fresh: set[bytes] = set()
        for pos, tree in enumerate(trees):
            key = tree.key()
            if key not in self._seen and key not in fresh:
                if len(fresh) >= left:
                    return pos
                fresh.add(key)
        return len(trees)

    def evaluate(self, trees: Sequence[InputTree]) -> list[Estimate]:
        """Score a batch; returns the estimates of its longest prefix that fits the budget.

        Updates the best trees, the curve, the Pareto archive (if kept) and the progress hook.
        """
        trees = list(trees)
        trees = trees[: self.admit(trees)]
        if not trees:
            return []
        estimates = self.evaluator.evaluate(trees)
        self._observe(trees, estimates)
        return estimates

    def _observe(self, trees: list[InputTree], estimates: list[Estimate]) -> None:
        before = self.best_fitness
        cutoff = self._top[-1][0] if len(self._top) >= self.top else math.inf
        listed = {k for _, k, _, _ in self._top}
        fresh = []
        for tree, est in zip(trees, estimates):
            key = tree.key()
            self._seen.add(key)
            if est.fitness <= cutoff and key not in listed:
                listed.add(key)
                fresh.append((est.fitness, key, tree, est))
        if fresh:
            self._top = sorted(self._top + fresh, key=lambda it: (it[0], it[1]))[: self.top]
        if self.pareto is not None:
            self.pareto.add(trees, estimates)
        if self.best_fitness < before or not self._curve:
            self._curve.append(CurvePoint(self.elapsed, self.unique, self.best_fitness))
        self._report(done=False)

    def _report(self, done: bool) -> None:
        if self.progress is None:
            return
        now = time.perf_counter()
        if done or now - self._last_progress >= self.progress_interval:
            self._last_progress = now
            info = ProgressInfo(self.elapsed, self.unique, self.best_fitness, 1.0 if done else self.fraction(), done)
            if not done:
                self.progress(info)  # may raise KeyboardInterrupt to stop the search
                return
            try:
                self.progress(info)
            except KeyboardInterrupt:
                self.interrupted = True

    # -- driving --

    def loop(self, step: Callable[[], bool | None], idle_limit: int | None = 1000) -> None:
        """Call ``step()`` until the budget is spent or it returns ``False``; Ctrl-C sets ``interrupted``.

        A guard against searches that no longer find new trees under an evaluation-only budget: after
        ``idle_limit`` steps in a row that score no new tree the loop stops and ``self.idle_stop`` is set
        (recorded in the result's settings as ``"idle_stop": true``).
        """
        idle = 0
        try:
            while not self.spent():
                before = self.unique
                if step() is False:
                    break
                idle = 0 if self.unique > before else idle + 1
                if idle_limit is not None and idle >= idle_limit:
                    self.idle_stop = True
                    break
        except KeyboardInterrupt:
            self.interrupted = True

    def result(self, best: Sequence[tuple[InputTree, Estimate]] | None = None) -> SearchResult:
        """The frozen result: ``best`` (default: the ``top`` best by fitness), the curve, the settings."""
        seconds = self.elapsed
        curve = list(self._curve)
        if self._top and (not curve or curve[-1].evals != self.unique):
            curve.append(CurvePoint(seconds, self.unique, self.best_fitness))
        chosen = self.best if best is None else list(best)
        settings = dict(self.settings)
        settings["budget"] = {"seconds": self.budget.seconds, "evals": self.budget.evals}
        settings["top"] = self.top
        if self.idle_stop:
            settings["idle_stop"] = True
        self._report(done=True)
        return SearchResult(
            method=self.method,
            system=self.system.name,
            seed=self.seed,
            seconds=seconds,
            unique=self.unique,
            best=tuple(ScoredTree.of(t, e, self.system) for t, e in chosen),
            curve=tuple(curve),
            settings=settings,
            interrupted=self.interrupted,
        )


@contextlib.contextmanager
def tqdm_progress(desc: str = "search", disable: bool | None = None) -> Iterator[Progress]:
    """A progress hook drawing a tqdm bar on stderr; ``disable=None`` hides it when stderr is not a TTY."""
    from decomp_gym.progress import progress_bar

    enabled = None if disable is None else not disable
    with progress_bar(
        1000,
        desc,
        "‰",
        enabled,
        leave=True,
        bar_format="{desc}: {percentage:3.0f}%|{bar}| {elapsed}<{remaining}{postfix}",
    ) as bar:

        def hook(info: ProgressInfo) -> None:
            target = int(round(1000 * info.fraction))
            if target > bar.n:
                bar.update_to(target)
            best = f"{info.best_fitness:.4g}" if math.isfinite(info.best_fitness) else "-"
            bar.set_postfix_str(f"unique={info.evals} best F={best}", refresh=False)

        yield hook


def in_memory_logger():
    """An SB3 logger that keeps its records in memory and writes nothing: SB3's default logger makes an empty
    ``SB3-<date>`` folder in the temporary directory on every ``learn``, even with ``verbose=0``."""
    from stable_baselines3.common.logger import Logger

    return Logger(folder=None, output_formats=[])
