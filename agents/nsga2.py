"""NSGA-II over decompositions through pymoo (docs/spec.md section 5): a Pareto front over ``(F_err, F_comp)``.

pymoo's :class:`~pymoo.algorithms.moo.nsga2.NSGA2` (non-dominated sorting, crowding distance, binary
tournament) runs with our operators plugged in:

- sampling: :func:`~decomp_gym.combinatorics.sample_uniform` (:class:`UniformTreeSampling`);
- mutation: one :func:`~decomp_gym.moves.mutate` per offspring, the paper's probabilities
  (:class:`TreeMutation`); a draw that leaves the tree unchanged is re-drawn up to ``mutation_retries`` times;
- crossover: none, as in the paper (:class:`CopyCrossover` copies its one parent into a new individual;
  pymoo's own ``NoCrossover`` hands back the parent objects, so the in-place mutation would change the
  parents too and every offspring would be a duplicate);
- duplicates: eliminated by the ``(C, S)`` key (:class:`KeyDuplicateElimination`);
- objectives: ``F_err`` and ``F_comp`` of the shared Evaluator, one batched call per generation
  (:class:`DecompositionProblem`, ``elementwise=False``).

Individuals hold an :class:`~decomp_gym.tree.InputTree` in a one-element object array. Every operator
draws from the ``random_state`` pymoo passes, which is the run's ``numpy.random.default_rng(seed)``.
When the run's Pareto front has not changed for ``stall_generations`` generations, pymoo restarts from a
fresh uniform population (the front and the cache persist), as the GA does.
The budget is checked between generations; under an evaluation budget the last generation's trees
that do not fit are given the objectives of an unstable tree, ``(1, 1)``, and not scored.

The result's ``best`` is the **non-dominated set over every tree scored during the run** (not only
pymoo's last population), sorted by ``F_err``; the best-by-``F`` tree lies on it, since ``F`` is the
product of the two objectives.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from pymoo.algorithms.moo.nsga2 import NSGA2
from pymoo.core.crossover import Crossover
from pymoo.core.duplicate import DuplicateElimination
from pymoo.core.mutation import Mutation
from pymoo.core.population import Population
from pymoo.core.problem import Problem
from pymoo.core.sampling import Sampling
from pymoo.core.termination import NoTermination

from decomp_gym._validate import check_int
from decomp_gym.combinatorics import sample_uniform
from decomp_gym.estimate import Evaluator
from decomp_gym.moves import mutate
from decomp_gym.systems.problem import ControlProblem
from decomp_gym.tree import InputTree

from .common import Progress, SearchRun, make_settings
from .result import Budget, SearchResult

__all__ = [
    "CopyCrossover",
    "DecompositionProblem",
    "KeyDuplicateElimination",
    "NSGA2Settings",
    "TreeMutation",
    "UniformTreeSampling",
    "nsga2_search",
]


@dataclass(frozen=True)
class NSGA2Settings:
    """Settings of :func:`nsga2_search`.

    Attributes
    ----------
    population : int
        pymoo's ``pop_size`` (200, the GA's population).
    offspring : int or None
        Offspring per generation; ``None`` means ``population``.
    mutation_retries : int
        Re-draws of a mutation that left the tree unchanged.
    stall_generations : int
        Generations without a change of the run's Pareto front after which pymoo restarts from a fresh
        uniform population (the front and the cache are kept), as the GA does; a converged NSGA-II would
        otherwise only re-visit scored trees.
    """

    population: int = 200
    offspring: int | None = None
    mutation_retries: int = 10
    stall_generations: int = 20

    def __post_init__(self) -> None:
        for name in ("population", "offspring"):
            value = getattr(self, name)
            if value is None and name == "offspring":
                continue
            check_int(f"NSGA2Settings.{name}", value, minimum=2)
        check_int("NSGA2Settings.stall_generations", self.stall_generations, minimum=1)
        check_int("NSGA2Settings.mutation_retries", self.mutation_retries, minimum=0)


def _column(trees: list[InputTree]) -> np.ndarray:
    out = np.empty((len(trees), 1), dtype=object)
    for i, tree in enumerate(trees):
        out[i, 0] = tree
    return out


class UniformTreeSampling(Sampling):
    """pymoo sampling: uniform decompositions of an ``n``-state, ``m``-input system."""

    def __init__(self, n: int, m: int) -> None:
        super().__init__()
        self.n, self.m = n, m

    def _do(self, problem, n_samples, *args, random_state=None, **kwargs):
        return _column(sample_uniform(self.n, self.m, n_samples, random_state))


class CopyCrossover(Crossover):
    """pymoo crossover that crosses nothing: one parent, one offspring, a fresh individual holding the same tree."""

    def __init__(self) -> None:
        super().__init__(n_parents=1, n_offsprings=1, prob=0.0)

    def do(self, problem, pop, parents=None, *args, random_state=None, **kwargs):
        matings = [pop[mating] for mating in parents] if parents is not None else pop
        return Population.new("X", _column([mating[0].X[0] for mating in matings]))


class TreeMutation(Mutation):
    """pymoo mutation: one :func:`~decomp_gym.moves.mutate` per individual (always applied)."""

    def __init__(self, retries: int = 10) -> None:
        super().__init__(prob=1.0)
        self.retries = retries

    def _do(self, problem, X, *args, random_state=None, **kwargs):
        children = []
        for parent in X[:, 0]:
            child = mutate(parent, random_state)
            for _ in range(self.retries):
                if child is not parent and child != parent:
                    break
                child = mutate(parent, random_state)
            children.append(child)
        return _column(children)


class KeyDuplicateElimination(DuplicateElimination):
    """pymoo duplicate elimination by the ``(C, S)`` key of the individual's tree."""

    def _do(self, pop, other, is_duplicate):
        seen = set() if other is None else {ind.X[0].key() for ind in other}
        for i, ind in enumerate(pop):
            key = ind.X[0].key()
            if key in seen:
                is_duplicate[i] = True
            else:
                seen.add(key)
        return is_duplicate


class DecompositionProblem(Problem):
    """pymoo problem: minimise ``(F_err, F_comp)``; each generation is one batch of the run's Evaluator."""

    def __init__(self, run: SearchRun) -> None:
        super().__init__(n_var=1, n_obj=2, elementwise=False)
        self.run = run

    def _evaluate(self, X, out, *args, **kwargs):
        trees = list(X[:, 0])
        F = np.ones((len(trees), 2))
        for i, est in enumerate(self.run.evaluate(trees)):
            F[i] = (est.f_err, est.f_comp)
        out["F"] = F


class _Runner:
    """pymoo's NSGA-II driven one generation per step, restarted when the run's front stalls."""

    def __init__(self, run: SearchRun, cfg: NSGA2Settings, seed: int) -> None:
        self.run, self.cfg, self.seed = run, cfg, seed
        self.problem = DecompositionProblem(run)
        self.algorithm: NSGA2 | None = None
        self.changes = -1
        self.stalled = 0
        self.restarts = -1
        self.generations = 0

    def _start(self) -> NSGA2:
        cfg = self.cfg
        algorithm = NSGA2(
            pop_size=cfg.population,
            n_offsprings=cfg.offspring,
            sampling=UniformTreeSampling(self.run.system.n, self.run.system.m),
            crossover=CopyCrossover(),
            mutation=TreeMutation(cfg.mutation_retries),
            eliminate_duplicates=KeyDuplicateElimination(),
        )
        algorithm.setup(self.problem, termination=NoTermination(), seed=self.seed, verbose=False)
        algorithm.random_state = self.run.rng  # every draw from the run's generator
        self.algorithm, self.stalled = algorithm, 0
        self.restarts += 1
        return algorithm

    def step(self) -> None:
        algorithm = self.algorithm
        if algorithm is None or not algorithm.has_next():  # has_next is False when pymoo made no new offspring
            algorithm = self._start()
        algorithm.next()
        self.generations += 1
        pareto = self.run.pareto
        assert pareto is not None
        if pareto.changes != self.changes:
            self.changes, self.stalled = pareto.changes, 0
        else:
            self.stalled += 1
            if self.stalled >= self.cfg.stall_generations:
                self.algorithm = None


def nsga2_search(
    target: ControlProblem | Evaluator,
    budget: Budget,
    seed: int = 0,
    *,
    top: int = 10,
    progress: Progress | None = None,
    settings: NSGA2Settings | None = None,
    **options,
) -> SearchResult:
    """Search the Pareto front of ``(F_err, F_comp)`` with pymoo's NSGA-II until ``budget`` is spent.

    Parameters
    ----------
    target : ControlProblem or Evaluator
        The system, or an Evaluator whose cache to share.
    budget : Budget
        Wall-clock seconds and/or unique evaluations, checked between generations.
    seed : int
        Seed of ``numpy.random.default_rng``, which pymoo's operators draw from.
    top : int
        Size of the best-by-``F`` list the run tracks (the result lists the whole front instead).
    progress : callable, optional
        Progress hook (see :mod:`decomp_gym.agents.common`).
    settings : NSGA2Settings, optional
        Base settings; ``options`` override its fields.
    **options
        Fields of :class:`NSGA2Settings`; an unknown one raises ``TypeError``.

    Returns
    -------
    SearchResult
        ``method="nsga2"``; ``best`` is the non-dominated set over every tree scored, sorted by ``F_err``;
        the curve tracks the best ``F``; ``settings`` also records generations and restarts.
    """
    cfg = make_settings(NSGA2Settings, settings, options)
    run = SearchRun(
        target, budget, method="nsga2", seed=seed, settings=asdict(cfg), top=top, progress=progress, pareto=True
    )
    runner = _Runner(run, cfg, seed)
    run.loop(runner.step)
    run.settings.update(generations=runner.generations, restarts=max(runner.restarts, 0))
    assert run.pareto is not None
    return run.result(best=run.pareto.front())
