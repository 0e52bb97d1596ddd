"""Stage 3, screen: ``err_cl`` (docs/spec.md section 7) over the shortlist, which orders the candidates for the
solve and never drops one: the decomposition's LQR gains flown on the nonlinear model with clipped inputs."""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..closedloop import sample_states
from ..estimate.closed_loop import STATUSES, closed_loop_estimates
from ..systems.problem import ControlProblem
from .candidates import Candidate
from .records import Record

__all__ = ["SCREEN_STEPS_PER_SECOND", "Screened", "ScreenStage", "screen", "screen_seconds"]

#: Closed-loop steps a second of the screen's batched linear-gain runs (compiled kernels where a system has one).
SCREEN_STEPS_PER_SECOND = 2e6


@dataclass(frozen=True)
class Screened(Record):
    """One candidate's screen: ``err_cl`` and its closed-loop figures, or ``inf`` with a status.

    Attributes
    ----------
    index : int
        The candidate's number.
    err_cl : float
    status : str
        ``"ok"``, ``"charged"`` or ``"no gain"`` (:data:`~decomp_gym.estimate.closed_loop.STATUSES`).
    success_rate, left_limits : float
    """

    index: int
    err_cl: float
    status: str
    success_rate: float
    left_limits: float

    def __post_init__(self) -> None:
        if self.status not in STATUSES:
            raise ValueError(f"status must be one of {list(STATUSES)}, got {self.status!r}")


@dataclass(frozen=True)
class ScreenStage(Record):
    """The screen's figures per shortlisted candidate and the order it gives.

    Attributes
    ----------
    starts : int
        Seeded starts of every run.
    seconds : float
        Wall seconds the stage took.
    screened : tuple of Screened
    order : tuple of int
        Candidate numbers, best first: status, then ``err_cl``, then ``F`` (the candidates' own order).
    """

    starts: int
    seconds: float
    screened: tuple[Screened, ...]
    order: tuple[int, ...]

    def of(self, index: int) -> Screened | None:
        """The screen of candidate ``index`` (``None`` if it was not shortlisted)."""
        return next((s for s in self.screened if s.index == index), None)


def screen_seconds(system: ControlProblem, trees: int, starts: int, seconds: float) -> float:
    """Projected seconds of the screen of ``trees`` trees (the joint LQR beside them)."""
    return (trees + 1) * starts * (seconds / system.dt) / SCREEN_STEPS_PER_SECOND


def screen(
    system: ControlProblem, shortlist: Sequence[Candidate], starts: int, seed: int, seconds: float
) -> ScreenStage:
    """``err_cl`` of every shortlisted candidate from ``starts`` starts drawn from the stream ``(seed, 1)``."""
    t0 = time.perf_counter()
    X0 = sample_states(system, starts, np.random.default_rng([seed, 1]), "state_bounds")
    estimates = (
        closed_loop_estimates(system, [c.tree for c in shortlist], starts=X0, seconds=seconds) if shortlist else []
    )
    screened = tuple(
        Screened(c.index, e.err_cl, e.status, e.success_rate, e.left_limits) for c, e in zip(shortlist, estimates)
    )
    rank = {c.index: position for position, c in enumerate(shortlist)}
    order = tuple(s.index for s in sorted(screened, key=lambda s: (STATUSES.index(s.status), s.err_cl, rank[s.index])))
    return ScreenStage(starts, time.perf_counter() - t0, screened, order)
