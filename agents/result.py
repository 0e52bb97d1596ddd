"""The common contract of every search: a budget in, a frozen :class:`SearchResult` out, saved atomically."""

from __future__ import annotations

import math
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from decomp_gym._echo import echo, echo_path, excerpt
from decomp_gym._validate import check_field, check_int, field_number
from decomp_gym.datafiles import FileContentError, read_json_file
from decomp_gym.estimate import Evaluator
from decomp_gym.estimate.scored import ScoredTree
from decomp_gym.fileformat import check_format, format_tag, read_number
from decomp_gym.io import write_json_atomic
from decomp_gym.systems import UnregisteredSystemError, registered_system
from decomp_gym.tree import HasNames, Names

__all__ = [
    "FORMAT",
    "Budget",
    "BudgetClock",
    "CurvePoint",
    "ScoredTree",
    "SearchResult",
]  # ScoredTree: estimate.scored's

#: The format tag of a search result file.
FORMAT = format_tag("search_result", 1)


@dataclass(frozen=True)
class Budget:
    """When a search stops: after ``seconds`` of wall-clock time and/or ``evals`` unique evaluations.

    At least one limit must be set. Tests use ``evals`` so that runs are deterministic.
    """

    seconds: float | None = None
    evals: int | None = None

    def __post_init__(self) -> None:
        if self.seconds is None and self.evals is None:
            raise ValueError("a budget needs seconds and/or evals")
        if self.seconds is not None and not (self.seconds > 0):
            raise ValueError(f"budget seconds must be positive, got {self.seconds}")
        if self.evals is not None:
            check_int("budget evals", self.evals, minimum=1, integral_float=True)


@dataclass
class BudgetClock:
    """Tracks a :class:`Budget` against a unique-evaluation count.

    ``evaluator`` is anything with a ``unique`` count: an :class:`Evaluator`, or a
    :class:`~decomp_gym.agents.common.SearchRun` (which counts the trees its search looked at).
    """

    budget: Budget
    evaluator: Evaluator | Any
    start_time: float = field(default_factory=time.perf_counter)
    start_unique: int = -1

    def __post_init__(self) -> None:
        if self.start_unique < 0:
            self.start_unique = self.evaluator.unique

    @property
    def elapsed(self) -> float:
        """Seconds since the search started."""
        return time.perf_counter() - self.start_time

    @property
    def used(self) -> int:
        """Unique evaluations made by this search."""
        return self.evaluator.unique - self.start_unique

    @property
    def remaining_evals(self) -> float:
        """Unique evaluations left (``inf`` without an evaluation limit)."""
        return math.inf if self.budget.evals is None else self.budget.evals - self.used

    def spent(self) -> bool:
        """Whether either limit is reached."""
        if self.budget.evals is not None and self.used >= self.budget.evals:
            return True
        return self.budget.seconds is not None and self.elapsed >= self.budget.seconds


def _curve_best(value) -> float:
    # A curve's best fitness is inf until a stable tree is found; the file holds it as a number or "inf".
    if isinstance(value, float) and math.isinf(value) and value > 0:
        return math.inf
    return read_number("curve best_fitness", value, allowed=("inf",))


@dataclass(frozen=True)
class CurvePoint:
    """One point of the best-so-far curve."""

    seconds: float
    evals: int
    best_fitness: float


@dataclass(frozen=True)
class SearchResult:
    """What a search returns and writes (a file tagged :data:`FORMAT`; files written before the tag load too).

    Attributes
    ----------
    method, system : str
    seed : int
    seconds : float
        Wall-clock time used.
    unique : int
        Unique decompositions evaluated by this search.
    best : tuple of ScoredTree
        Best first (for NSGA-II: the Pareto front sorted by ``F_err``).
    curve : tuple of CurvePoint
        The best-so-far fitness against time and evaluations.
    settings : dict
        The method's settings and the budget.
    interrupted : bool
        Whether Ctrl-C stopped the search before its budget was spent.
    """

    method: str
    system: str
    seed: int
    seconds: float
    unique: int
    best: tuple[ScoredTree, ...]
    curve: tuple[CurvePoint, ...]
    settings: dict
    interrupted: bool = False

    def summary(self) -> dict:
        """The CLI's ``--json`` object (no curve)."""
        return {
            "method": self.method,
            "system": self.system,
            "seed": self.seed,
            "seconds": self.seconds,
            "unique": self.unique,
            "interrupted": self.interrupted,
            "best": [b.as_dict() for b in self.best],
        }

    def as_dict(self) -> dict:
        """Everything, the curve included: what ``save`` writes."""
        out = {**FORMAT, **self.summary()}
        if self.best:  # the names the trees are written with, so that load() needs no registry
            out["state_names"] = list(self.best[0].names.state_names)
            out["input_names"] = list(self.best[0].names.input_names)
        out["curve"] = [asdict(p) for p in self.curve]
        out["settings"] = self.settings
        return out

    def save(self, path: str | os.PathLike) -> Path:
        """Write JSON atomically (temp file in the same folder, then rename)."""
        return write_json_atomic(path, self.as_dict())

    @classmethod
    def load(cls, path: str | os.PathLike, names: HasNames | None = None) -> SearchResult:
        """Read a file written by :meth:`save`.

        Parameters
        ----------
        path : path-like
        names : ControlProblem or Names, optional
            The system's names, to read the trees with. By default the names the file holds; a file of an
            earlier version holds none, and its ``system`` is then looked up among the registered systems
            (never imported as ``module:attribute``: files are data).

        Raises
        ------
        FileNotFoundError
            If the file is missing.
        ValueError
            If it is truncated, corrupted, not UTF-8 JSON or not a search result, or (a file without names)
            names a system that is not registered.
        """
        path = Path(path)
        try:
            data = read_json_file(path, "search result")
        except FileContentError as exc:
            raise ValueError(f"{echo_path(path)} is not a valid search result file ({exc.problem})") from None
        try:
            data = check_field("the file's content", data, dict)
            check_format(data, "search_result", (1,), "the file")
            curve = check_field("curve", data["curve"], list)
            best = check_field("best", data["best"], list)
            if names is None and best:
                names = _file_names(data, path)
            return cls(
                method=check_field("method", data["method"], str),
                system=check_field("system", data["system"], str),
                seed=check_field("seed", data["seed"], int),
                seconds=field_number("seconds", data["seconds"]),
                unique=check_field("unique", data["unique"], int),
                best=tuple(ScoredTree.from_dict(b, names) for b in best),
                curve=tuple(
                    CurvePoint(
                        field_number("curve seconds", p["seconds"]),
                        check_field("curve evals", p["evals"], int),
                        _curve_best(p["best_fitness"]),
                    )
                    for p in (check_field("a curve point", q, dict) for q in curve)
                ),
                settings=check_field("settings", data["settings"], dict),
                interrupted=check_field("interrupted", data.get("interrupted", False), bool),
            )
        except KeyError as exc:
            raise ValueError(
                f"{echo_path(path)} is not a valid search result file (missing field {echo(exc.args[0])})"
            ) from None
        except UnregisteredSystemError:
            raise
        except (RecursionError, TypeError, ValueError) as exc:
            reason = "nested too deeply" if isinstance(exc, RecursionError) else excerpt(f"{type(exc).__name__}: {exc}")
            raise ValueError(f"{echo_path(path)} is not a valid search result file ({reason})") from None


def _file_names(data: dict, path: Path) -> Names:
    """The names a search result file's trees are written with: its own, else its registered system's."""
    if "state_names" in data or "input_names" in data:
        states = check_field("state_names", data.get("state_names"), list)
        inputs = check_field("input_names", data.get("input_names"), list)
        return Names(
            tuple(check_field("a state name", s, str) for s in states),
            tuple(check_field("an input name", u, str) for u in inputs),
        )
    return registered_system(
        data["system"],
        f"{echo_path(path)} (a file of an earlier version, without state and input names)",
        "pass names= (the ControlProblem) to SearchResult.load",
    )
