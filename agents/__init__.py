"""Searches over decompositions (installed as ``decomp_gym.agents``).

Every search has the signature of :class:`~decomp_gym.agents.common.SearchFunction` and returns a
:class:`~decomp_gym.agents.result.SearchResult`. :data:`METHODS` maps the CLI's ``--method`` names to
them; a new method registers itself here (``METHODS["mcts"] = mcts_search``).
"""

from __future__ import annotations

from typing import Callable

from .common import ParetoArchive, Progress, ProgressInfo, SearchFunction, SearchRun, best_fitness, make_settings, tqdm_progress
from .ga import GASettings, ga_search
from .nsga2 import NSGA2Settings, nsga2_search
from .random_search import RandomSettings, random_search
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
    "tqdm_progress",
    "write_json_atomic",
]
