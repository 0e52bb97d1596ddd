"""The common contract of every search: a budget in, a frozen :class:`SearchResult` out, saved atomically."""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from decomp_gym.estimate import Estimate, Evaluator
from decomp_gym.io import write_json_atomic
from decomp_gym.tree import InputTree

__all__ = ["Budget", "BudgetClock", "CurvePoint", "ScoredTree", "SearchResult"]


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
        if self.evals is not None and (int(self.evals) != self.evals or self.evals < 1):
            raise ValueError(f"budget evals must be a positive integer, got {self.evals}")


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


@dataclass(frozen=True)
class ScoredTree:
    """A tree in the paper's notation with its figures."""

    tree: str
    tree_json: list
    err_lqr: float
    f_comp: float
    fitness: float

    @classmethod
    def of(cls, tree: InputTree, estimate: Estimate, names) -> ScoredTree:
        """Build from a tree, its :class:`Estimate` and the system's names."""
        return cls(tree.notation(names), tree.to_json(names), estimate.err_lqr, estimate.f_comp, estimate.fitness)

    def as_dict(self) -> dict:
        """JSON form; ``err_lqr`` is ``"inf"`` when unstable."""
        out = asdict(self)
        out["err_lqr"] = "inf" if math.isinf(self.err_lqr) else self.err_lqr
        return out

    @classmethod
    def from_dict(cls, data: dict) -> ScoredTree:
        """Inverse of :meth:`as_dict`; every field's type is checked (``ValueError`` names the first wrong one)."""
        data = _typed(data, dict, "a best entry")
        err = data["err_lqr"]
        return cls(
            _typed(data["tree"], str, "tree"),
            _typed(data["tree_json"], list, "tree_json"),
            math.inf if err == "inf" else _number(err, "err_lqr"),
            _number(data["f_comp"], "f_comp"),
            _number(data["fitness"], "fitness"),
        )


def _typed(value, kind: type, name: str):
    """``value`` if it is a ``kind`` (a bool is not an int), else ``ValueError`` naming the field."""
    if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
        raise ValueError(f"{name} must be {kind.__name__}, got {value!r:.60}")
    return value


def _number(value, name: str) -> float:
    """A finite JSON number (int or float, not a bool or a string)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value!r:.60}")
    return float(value)


def _curve_best(value) -> float:
    # A curve's best fitness is inf until a stable tree is found; the file holds it as a number or "inf".
    if value == "inf" or (isinstance(value, float) and math.isinf(value) and value > 0):
        return math.inf
    return _number(value, "curve best_fitness")


@dataclass(frozen=True)
class CurvePoint:
    """One point of the best-so-far curve."""

    seconds: float
    evals: int
    best_fitness: float


@dataclass(frozen=True)
class SearchResult:
    """What a search returns and writes.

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
        out = self.summary()
        out["curve"] = [asdict(p) for p in self.curve]
        out["settings"] = self.settings
        return out

    def save(self, path: str | os.PathLike) -> Path:
        """Write JSON atomically (temp file in the same folder, then rename)."""
        return write_json_atomic(path, self.as_dict())

    @classmethod
    def load(cls, path: str | os.PathLike) -> SearchResult:
        """Read a file written by :meth:`save`.

        Raises
        ------
        FileNotFoundError
            If the file is missing.
        ValueError
            If it is truncated, corrupted or not a search result.
        """
        path = Path(path)
        if not path.exists():
            raise FileNotFoundError(f"no search result at {path}")
        try:
            data = _typed(json.loads(path.read_text(encoding="utf-8")), dict, "the file's content")
            curve = _typed(data["curve"], list, "curve")
            return cls(
                method=_typed(data["method"], str, "method"),
                system=_typed(data["system"], str, "system"),
                seed=_typed(data["seed"], int, "seed"),
                seconds=_number(data["seconds"], "seconds"),
                unique=_typed(data["unique"], int, "unique"),
                best=tuple(ScoredTree.from_dict(b) for b in _typed(data["best"], list, "best")),
                curve=tuple(
                    CurvePoint(
                        _number(p["seconds"], "curve seconds"),
                        _typed(p["evals"], int, "curve evals"),
                        _curve_best(p["best_fitness"]),
                    )
                    for p in (_typed(q, dict, "a curve point") for q in curve)
                ),
                settings=_typed(data["settings"], dict, "settings"),
                interrupted=_typed(data.get("interrupted", False), bool, "interrupted"),
            )
        except KeyError as exc:
            raise ValueError(f"{path} is not a valid search result file (missing field {exc.args[0]!r})") from None
        except (json.JSONDecodeError, UnicodeDecodeError, RecursionError, TypeError, ValueError) as exc:
            reason = "nested too deeply" if isinstance(exc, RecursionError) else f"{type(exc).__name__}: {exc}"
            raise ValueError(f"{path} is not a valid search result file ({reason})") from None
