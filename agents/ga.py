"""The genetic algorithm of the paper (docs/spec.md section 5): mutation only, elitism, restarts on stall.

One generation:

1. the ``elite`` best distinct trees of the population (by ``F``, ties by key) carry over;
2. the rest of the next population are children: each a parent chosen by tournament selection
   (``tournament`` trees drawn uniformly with replacement from the population, the fittest wins)
   changed by one mutation (:func:`decomp_gym.moves.mutate`, the paper's probabilities); a draw that
   leaves the parent unchanged (the drawn operator had no valid move) is re-drawn, up to
   ``mutation_retries`` times;
3. the children are scored as one batch through the shared Evaluator.

The initial population is ``population`` uniform samples. The population **stalls** when its best ``F``
has not improved for ``stall_generations`` generations in a row; the GA then restarts from a fresh
uniform population. The fitness cache persists across restarts, so no tree is scored twice, and the
search runs until the budget is spent.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from decomp_gym._validate import check_int
from decomp_gym.combinatorics import sample_uniform
from decomp_gym.estimate import Evaluator
from decomp_gym.moves import mutate
from decomp_gym.systems.problem import ControlProblem
from decomp_gym.tree import InputTree

from .common import Progress, SearchRun, make_settings
from .result import Budget, SearchResult

__all__ = ["GASettings", "ga_search"]


@dataclass(frozen=True)
class GASettings:
    """Settings of :func:`ga_search`; the defaults are the paper's where it gives them.

    Attributes
    ----------
    population : int
        Population size (paper: 200).
    elite_fraction : float
        Share of the population carried over unchanged (paper: 0.2).
    tournament : int
        Tournament size of parent selection (not in the paper; 4 did better than 2 and as well as 8 on the
        biped and the 3-link manipulator at a few thousand evaluations).
    stall_generations : int
        Generations without improvement of the population's best ``F`` that trigger a restart (not in
        the paper; 20 did better than 5 and 10 there).
    mutation_retries : int
        Re-draws of a mutation that left the parent unchanged.
    """

    population: int = 200
    elite_fraction: float = 0.2
    tournament: int = 4
    stall_generations: int = 20
    mutation_retries: int = 10

    def __post_init__(self) -> None:
        for name in ("population", "tournament", "stall_generations"):
            value = getattr(self, name)
            check_int(f"GASettings.{name}", value, minimum=1)
        if self.population < 2:
            raise ValueError(f"GASettings.population must be at least 2, got {self.population}")
        check_int("GASettings.mutation_retries", self.mutation_retries, minimum=0)
        if not 0 <= self.elite_fraction < 1:
            raise ValueError(f"GASettings.elite_fraction must be in [0, 1), got {self.elite_fraction!r}")

    @property
    def elite(self) -> int:
        """Number of elite trees carried over."""
        return int(round(self.elite_fraction * self.population))


class _GA:
    """The GA's state between generations."""

    def __init__(self, run: SearchRun, cfg: GASettings) -> None:
        self.run, self.cfg = run, cfg
        self.n, self.m = run.system.n, run.system.m
        self.trees: list[InputTree] = []
        self.fitness = np.empty(0)
        self.keys: list[bytes] = []
        self.best = np.inf
        self.stalled = 0
        self.restarts = -1
        self.generations = 0

    def step(self) -> None:
        if not self.trees:
            self._start()
        else:
            self._generation()

    def _set(self, trees: list[InputTree], fitness: list[float]) -> None:
        self.trees = trees[: len(fitness)]
        self.keys = [t.key() for t in self.trees]
        self.fitness = np.array(fitness, dtype=float)

    def _start(self) -> None:
        self.restarts += 1
        trees = sample_uniform(self.n, self.m, self.cfg.population, self.run.rng)
        self._set(trees, [e.fitness for e in self.run.evaluate(trees)])
        self.best = float(self.fitness.min()) if self.trees else np.inf
        self.stalled = 0

    def _elite(self) -> list[int]:
        order = sorted(range(len(self.trees)), key=lambda i: (self.fitness[i], self.keys[i]))
        chosen, seen = [], set()
        for i in order:
            if len(chosen) >= self.cfg.elite:
                break
            if self.keys[i] not in seen:
                seen.add(self.keys[i])
                chosen.append(i)
        return chosen

    def _child(self, parent: InputTree) -> InputTree:
        child = mutate(parent, self.run.rng)
        for _ in range(self.cfg.mutation_retries):
            if child is not parent and child != parent:
                break
            child = mutate(parent, self.run.rng)
        return child

    def _generation(self) -> None:
        rng, size = self.run.rng, len(self.trees)
        elite = self._elite()
        count = self.cfg.population - len(elite)
        draws = rng.integers(0, size, size=(count, self.cfg.tournament))
        # The fittest entrant wins; ties go to the first drawn.
        winners = draws[np.arange(count), np.argmin(self.fitness[draws], axis=1)]
        children = [self._child(self.trees[i]) for i in winners.tolist()]
        estimates = self.run.evaluate(children)
        trees = [self.trees[i] for i in elite] + children
        self._set(trees, [float(self.fitness[i]) for i in elite] + [e.fitness for e in estimates])
        self.generations += 1
        best = float(self.fitness.min())
        if best < self.best:
            self.best, self.stalled = best, 0
        else:
            self.stalled += 1
            if self.stalled >= self.cfg.stall_generations:
                self.trees = []  # restart at the next step


def ga_search(
    target: ControlProblem | Evaluator,
    budget: Budget,
    seed: int = 0,
    *,
    top: int = 10,
    progress: Progress | None = None,
    settings: GASettings | None = None,
    **options,
) -> SearchResult:
    """Search decompositions with the paper's GA until ``budget`` is spent.

    Parameters
    ----------
    target : ControlProblem or Evaluator
        The system, or an Evaluator whose cache to share.
    budget : Budget
        Wall-clock seconds and/or unique evaluations (checked between generations; under an evaluation
        budget the last generation is cut to fit exactly).
    seed : int
        Seed of ``numpy.random.default_rng``; the same seed and evaluation budget give the same result.
    top : int
        How many best trees the result lists.
    progress : callable, optional
        Progress hook (see :mod:`decomp_gym.agents.common`).
    settings : GASettings, optional
        Base settings; ``options`` override its fields.
    **options
        Fields of :class:`GASettings`; an unknown one raises ``TypeError``.

    Returns
    -------
    SearchResult
        ``method="ga"``; ``settings`` also records the number of generations and restarts.
    """
    cfg = make_settings(GASettings, settings, options)
    run = SearchRun(target, budget, method="ga", seed=seed, settings=asdict(cfg), top=top, progress=progress)
    ga = _GA(run, cfg)
    run.loop(ga.step)
    run.settings.update(generations=ga.generations, restarts=max(ga.restarts, 0))
    return run.result()
