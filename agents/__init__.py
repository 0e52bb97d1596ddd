"""Searches over decompositions (installed as ``decomp_gym.agents``).

Every search has the signature of :class:`~decomp_gym.agents.common.SearchFunction` and returns a
:class:`~decomp_gym.agents.result.SearchResult`. :data:`METHODS` maps the CLI's ``--method`` names to
them; a new method registers itself here (``METHODS["mcts"] = mcts_search``).
"""

from __future__ import annotations

from collections.abc import Callable

from .common import (
    ParetoArchive,
    Progress,
    ProgressInfo,
    SearchFunction,
    SearchRun,
    best_fitness,
    make_settings,
    tqdm_progress,
)
from .ga import GASettings, ga_search
from .nsga2 import NSGA2Settings, nsga2_search
from .random_sampling import RandomSettings, random_search
from .result import Budget, BudgetClock, CurvePoint, ScoredTree, SearchResult, write_json_atomic

METHODS: dict[str, Callable[..., SearchResult]] = {
    "ga": ga_search,
    "random": random_search,
    "nsga2": nsga2_search,
}
"""Search functions by name (the CLI's ``--method``)."""

try:  # MCTS lives in its own module; register it when present.
    from .mcts import mcts_search
except ModuleNotFoundError as exc:
    if exc.name != f"{__name__}.mcts":
        raise
else:
    METHODS["mcts"] = mcts_search


def get_method(name: str) -> Callable[..., SearchResult]:
    """The search registered as ``name``.

    Raises
    ------
    ValueError
        If ``name`` is not in :data:`METHODS` (the message lists the known names).
    """
    try:
        return METHODS[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown search method {name!r}; known: {sorted(METHODS)}") from None


def search(
    target,
    method: str = "ga",
    *,
    seconds: float | None = None,
    evals: int | None = None,
    seed: int = 0,
    top: int = 10,
    progress: Progress | None = None,
    **options,
) -> SearchResult:
    """Run the search method called ``method`` on a system under a time and/or evaluation budget.

    Parameters
    ----------
    target : ControlProblem, Evaluator or str
        The system (a name for :func:`~decomp_gym.systems.get_system` is looked up), or an Evaluator to
        share its fitness cache.
    method : str
        One of :data:`METHODS`: ``"ga"``, ``"random"``, ``"nsga2"``, ``"mcts"``.
    seconds, evals : float or int, optional
        The :class:`Budget`: wall-clock seconds and/or unique evaluations (at least one).
    seed : int
        Seed of the search's ``numpy.random.Generator``.
    top : int
        How many of the best trees the result keeps.
    progress : callable, optional
        Called with a :class:`ProgressInfo` as the search goes.
    **options
        Fields of the method's settings dataclass, e.g. ``population=100`` for the GA.

    Returns
    -------
    SearchResult

    Raises
    ------
    ValueError
        For an unknown method or system, or a budget with neither limit.
    """
    if isinstance(target, str):
        from decomp_gym.systems import get_system

        target = get_system(target)
    return get_method(method)(target, Budget(seconds=seconds, evals=evals), seed, top=top, progress=progress, **options)


__all__ = [
    "METHODS",
    "Budget",
    "BudgetClock",
    "CurvePoint",
    "GASettings",
    "NSGA2Settings",
    "ParetoArchive",
    "Progress",
    "ProgressInfo",
    "RandomSettings",
    "ScoredTree",
    "SearchFunction",
    "SearchResult",
    "SearchRun",
    "best_fitness",
    "ga_search",
    "get_method",
    "make_settings",
    "nsga2_search",
    "random_search",
    "search",
    "tqdm_progress",
    "write_json_atomic",
]
