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
    """The threads of other processes that are runnable and would share the cores with this one as equals or
    ahead of it, on average over ``samples`` looks ``interval`` seconds apart; ``None`` where there is no ``proc``
    folder (Linux's process table, ``/proc/PID/task/TID/stat``) to read.

    A thread competes when its priority is this process's or a higher one. With Linux's autogroups
    (``/proc/sys/kernel/sched_autogroup_enabled``), the scheduler first shares the cores between autogroups, by each
    group's own nice value (``/proc/PID/autogroup``), and only within a group by the threads' nice values: so a
    thread of another autogroup is compared by its group's nice value, one of this group by its own. The load
    average would count every runnable thread, so a machine busy only with background work at a lower priority,
    which yields its cores, would look loaded and the budget would drop trees that fit.
    """
    root = Path(proc)
    if not root.is_dir():
        return None
    autogroups = _autogroups(root)
    own = _Priority.of(root, os.getpid(), os.nice(0), autogroups)
    counts = []
    for k in range(max(1, samples)):
        if k:
            time.sleep(interval)
        counts.append(_competitors(root, own, autogroups))
    return sum(counts) / len(counts)


@dataclass(frozen=True)
class _Priority:
    """A process's scheduling priority as the competition reads it: its nice value, and its autogroup
    (name and nice value) where autogroups are on."""

    pid: int
    nice: int
    group: str | None
    group_nice: int

    @classmethod
    def of(cls, root: Path, pid: int, nice: int, autogroups: bool) -> _Priority:
        group, group_nice = None, 0
        if autogroups:
            try:
                name, _, value = (root / str(pid) / "autogroup").read_text().split()
                group, group_nice = name, int(value)
            except (OSError, ValueError):
                pass
        return cls(pid, nice, group, group_nice)

    def yields_to(self, other: _Priority) -> bool:
        """Whether ``other``'s runnable thread takes a share of the cores at least this process's."""
        if self.group is not None and other.group is not None and other.group != self.group:
            return other.group_nice <= self.group_nice
        return other.nice <= self.nice


def _autogroups(root: Path) -> bool:
    try:
        return (root / "sys" / "kernel" / "sched_autogroup_enabled").read_text().strip() == "1"
    except OSError:
        return False


def _competitors(root: Path, own: _Priority, autogroups: bool) -> int:
    """Runnable threads (state ``R``) of processes other than ``own`` that ``own`` yields to."""
    count = 0
    for task in root.glob("[0-9]*/task/[0-9]*/stat"):
        pid = int(task.parts[-4])
        if pid == own.pid:
            continue
        try:
            fields = task.read_text().rsplit(")", 1)[1].split()
        except (OSError, IndexError):  # the thread ended while it was read
            continue
        # after the command: state is field 3 of stat(5), nice field 19
        if (
            len(fields) > 16
            and fields[0] == "R"
            and own.yields_to(_Priority.of(root, pid, int(fields[16]), autogroups))
        ):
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
