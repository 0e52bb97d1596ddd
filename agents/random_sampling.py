"""Random sampling (docs/spec.md section 5): uniform decompositions, in batches, until the budget is spent."""

from __future__ import annotations

from dataclasses import asdict, dataclass

from decomp_gym._validate import check_int
from decomp_gym.combinatorics import sample_uniform
from decomp_gym.estimate import Evaluator
from decomp_gym.systems.problem import ControlProblem

from .common import Progress, SearchRun, make_settings
from .result import Budget, SearchResult

__all__ = ["RandomSettings", "random_search"]


@dataclass(frozen=True)
class RandomSettings:
    """Settings of :func:`random_search`.

    Attributes
    ----------
    batch : int
        Trees drawn (with :func:`~decomp_gym.combinatorics.sample_uniform`) and scored per batch; the time
        budget is checked between batches.
    """

    batch: int = 200

    def __post_init__(self) -> None:
        check_int("RandomSettings.batch", self.batch, minimum=1)


def random_search(
    target: ControlProblem | Evaluator,
    budget: Budget,
    seed: int = 0,
    *,
    top: int = 10,
    progress: Progress | None = None,
    settings: RandomSettings | None = None,
    **options,
) -> SearchResult:
    """Score uniform samples until ``budget`` is spent.

    Parameters
    ----------
    target : ControlProblem or Evaluator
        The system, or an Evaluator whose cache to share.
    budget : Budget
        Wall-clock seconds and/or unique evaluations (the last batch is cut to fit an evaluation budget).
    seed : int
        Seed of ``numpy.random.default_rng``.
    top : int
        How many best trees the result lists.
    progress : callable, optional
        Progress hook (see :mod:`decomp_gym.agents.common`).
    settings : RandomSettings, optional
        Base settings; ``options`` override its fields.
    **options
        Fields of :class:`RandomSettings`; an unknown one raises ``TypeError``.

    Returns
    -------
    SearchResult
        ``method="random"``.
    """
    cfg = make_settings(RandomSettings, settings, options)
    run = SearchRun(target, budget, method="random", seed=seed, settings=asdict(cfg), top=top, progress=progress)
    n, m = run.system.n, run.system.m

    def step() -> None:
        run.evaluate(sample_uniform(n, m, cfg.batch, run.rng))

    run.loop(step)
    return run.result()
