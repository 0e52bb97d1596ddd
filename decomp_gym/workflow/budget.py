"""Stage 2, budget: drop the candidates whose DP would not fit what is left of the budget (the fitted time model,
scaled by the machine's load), whose largest node would not fit the memory available, or whose policy would
have more entries than ``max_params``; say which were dropped and why."""

from __future__ import annotations

import os
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from .._memory import available_bytes, format_bytes
from ..synthesis import Settings
from ..synthesis.time_model import projected_dp_bytes, projected_dp_seconds
from ..systems.problem import ControlProblem
from ..tree import InputTree
from .candidates import Candidate
from .records import Record

__all__ = [
    "BudgetStage",
    "Fit",
    "check_budget",
    "competing_processes",
    "dp_settings",
    "machine_slowdown",
    "tree_cost",
]


def dp_settings(system: ControlProblem, solver: dict, **changes) -> Settings:
    """The settings every solve of the run uses: the system's defaults and ``solver_defaults``, then ``solver``,
    then ``changes`` (the one place the run builds :class:`~decomp_gym.synthesis.Settings`)."""
    return Settings.for_system(system, **{**solver, **changes})


def machine_slowdown(lanes: int = 0) -> float:
    """How much slower than a free core a process of the run works now: the processes that will share the cores
    (those competing now, :func:`competing_processes`, plus the run's own ``lanes`` workers) per core, at least 1."""
    competing = competing_processes()
    if competing is None:
        try:
            competing = os.getloadavg()[0]
        except OSError:  # pragma: no cover - platforms without a load average
            return 1.0
    return max(1.0, (competing + lanes) / (os.cpu_count() or 1))


def competing_processes(samples: int = 5, interval: float = 0.1, proc: str = "/proc") -> float | None:
    """The threads of other processes that are runnable, at this process's priority or a higher one, on average
    over ``samples`` looks ``interval`` seconds apart; ``None`` where there is no ``proc`` folder (Linux's
    process table, ``/proc/PID/task/TID/stat``) to read.

    The load average would also count background work at a lower priority (``nice``), which yields its cores
    to the run, so a machine busy only with such work would look loaded and the budget would drop trees that fit.
    """
    root = Path(proc)
    if not root.is_dir():
        return None
    own, own_nice = os.getpid(), os.nice(0)
    counts = []
    for k in range(max(1, samples)):
        if k:
            time.sleep(interval)
        counts.append(_runnable_at_or_above(root, own, own_nice))
    return sum(counts) / len(counts)


def _runnable_at_or_above(root: Path, own: int, own_nice: int) -> int:
    """Runnable threads (state ``R``) of processes other than ``own`` whose nice value is at most ``own_nice``."""
    count = 0
    for task in root.glob("[0-9]*/task/[0-9]*/stat"):
        if task.parts[-4] == str(own):
            continue
        try:
            fields = task.read_text().rsplit(")", 1)[1].split()
        except (OSError, IndexError):  # the thread ended while it was read
            continue
        # after the command: state is field 3 of stat(5), nice field 19
        if len(fields) > 16 and fields[0] == "R" and int(fields[16]) <= own_nice:
            count += 1
    return count


@dataclass(frozen=True)
class Fit(Record):
    """One candidate against the budget.

    Attributes
    ----------
    index : int
    projected_seconds : float
        DP seconds by the time model, with a core to itself.
    memory_bytes : int
        Bytes of its largest node.
    kept : bool
    reason : str or None
        Why it was dropped.
    """

    index: int
    projected_seconds: float
    memory_bytes: int
    kept: bool
    reason: str | None = None


@dataclass(frozen=True)
class BudgetStage(Record):
    """The budget's verdict on every candidate.

    Attributes
    ----------
    slowdown : float
        The machine's load factor the wall projections were scaled by.
    allowance : float
        Wall seconds that were left for solving when the stage ran (the budget less the time spent and the
        time projected for the screen and the verification).
    fits : tuple of Fit
    """

    slowdown: float
    allowance: float
    fits: tuple[Fit, ...]

    def kept(self) -> list[int]:
        """The numbers of the candidates that fit."""
        return [f.index for f in self.fits if f.kept]

    def of(self, index: int) -> Fit:
        """The row of candidate ``index``."""
        return next(f for f in self.fits if f.index == index)


def tree_cost(system: ControlProblem, tree: InputTree, settings: Settings) -> tuple[float, int]:
    """``(projected DP seconds, bytes of the largest node)`` of ``tree`` at ``settings``."""
    return projected_dp_seconds(system, tree, settings), projected_dp_bytes(system, tree, settings)


def check_budget(
    system: ControlProblem,
    candidates: Sequence[Candidate],
    settings: Settings,
    allowance: float,
    slowdown: float,
    max_params: int | None,
    memory: int | None = None,
) -> BudgetStage:
    """Stage 2 (module docstring): every candidate against ``allowance`` wall seconds (its projection times
    ``slowdown``), ``memory`` bytes (by default the memory available, or ``settings.max_memory``) and ``max_params``."""
    if memory is None:
        memory = settings.max_memory if settings.max_memory is not None else available_bytes()
    fits = []
    for c in candidates:
        seconds, need = tree_cost(system, c.tree, settings)
        reason = None
        if max_params is not None and c.params > max_params:
            reason = f"{c.params:,} policy parameters, over max_params {max_params:,}"
        elif memory is not None and need > memory:
            reason = f"its largest node needs {format_bytes(need)}, over the {format_bytes(memory)} available"
        elif seconds * slowdown > allowance:
            reason = (
                f"projected DP {seconds * slowdown:,.0f} s wall ({seconds:,.0f} s on a free core x {slowdown:.2g} "
                f"load), over the {max(allowance, 0):,.0f} s left"
            )
        fits.append(Fit(c.index, seconds, need, reason is None, reason))
    return BudgetStage(slowdown, allowance, tuple(fits))
