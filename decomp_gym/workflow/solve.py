"""Stage 4, solve: plan which candidates to solve (the screen's order, as many as the time left holds on the
workers, each policy then verified) and solve them as local processes or Ray tasks (:func:`~decomp_gym.solve_batch`),
each policy written as soon as it is done. As each planned solve's turn comes it is projected again at the pace the
run's solves have kept (:class:`SolveGuard`), so that a time model that was optimistic for this machine or these
nodes does not carry the run past its budget."""

from __future__ import annotations

import heapq
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from ..solve_batch import solve_batch
from ..systems.problem import ControlProblem
from ..tree import InputTree
from .records import Record

__all__ = [
    "HEURISTIC_FILE",
    "SolveGuard",
    "SolveJob",
    "SolveStage",
    "Solved",
    "candidate_file",
    "plan_solves",
    "run_solves",
]


@dataclass(frozen=True)
class SolveJob(Record):
    """One planned solve.

    Attributes
    ----------
    label : str
        ``"candidate 3"`` or ``"heuristic"``.
    index : int or None
        The candidate's number (``None`` for the heuristic).
    projected_seconds : float
        DP seconds by the time model, with a core to itself.
    file : str
        The policy file, relative to the design's folder.
    """

    label: str
    index: int | None
    projected_seconds: float
    file: str


@dataclass(frozen=True)
class Solved(Record):
    """A finished solve.

    Attributes
    ----------
    label : str
    seconds : float
        The solve's own seconds (its nodes' times).
    converged : int
        Nodes that converged.
    nodes : int
        Nodes of the tree.
    params : int
        Policy table entries.
    """

    label: str
    seconds: float
    converged: int
    nodes: int
    params: int


@dataclass(frozen=True)
class SolveStage(Record):
    """The plan of the solves, what was left out and why, and the solves done so far.

    Attributes
    ----------
    jobs : tuple of SolveJob
        In the screen's order (the heuristic reference first when it is solved).
    left_out : tuple of (int, str)
        Candidates that fit the budget alone but were not solved, with the reason.
    heuristic : str or None
        What became of the system's heuristic reference when it was not solved.
    solved : tuple of Solved
        The finished solves; the stage is done when every job is among them.
    """

    jobs: tuple[SolveJob, ...]
    left_out: tuple[tuple[int, str], ...]
    heuristic: str | None
    solved: tuple[Solved, ...] = ()

    @property
    def done(self) -> bool:
        """Whether every planned solve has finished."""
        return {j.label for j in self.jobs} <= {s.label for s in self.solved}

    def result(self, label: str) -> Solved | None:
        """The finished solve of ``label``, if any."""
        return next((s for s in self.solved if s.label == label), None)

    def with_solved(self, solved: Solved) -> SolveStage:
        """A copy with ``solved`` recorded (replacing an earlier record of the same label)."""
        rest = tuple(s for s in self.solved if s.label != solved.label)
        return SolveStage(self.jobs, self.left_out, self.heuristic, rest + (solved,))

    def with_earlier(self, earlier: SolveStage) -> SolveStage:
        """A copy that keeps ``earlier``'s finished solves of the jobs planned here (a plan made again)."""
        labels = {j.label for j in self.jobs}
        return SolveStage(
            self.jobs, self.left_out, self.heuristic, tuple(s for s in earlier.solved if s.label in labels)
        )

    def without(self, job: SolveJob, reason: str) -> SolveStage:
        """A copy with ``job`` taken out of the plan, left out for ``reason`` (the heuristic: not solved)."""
        jobs = tuple(j for j in self.jobs if j.label != job.label)
        if job.index is None:
            return SolveStage(jobs, self.left_out, f"not solved: {reason}", self.solved)
        return SolveStage(jobs, self.left_out + ((job.index, reason),), self.heuristic, self.solved)


def candidate_file(index: int) -> str:
    """The policy file of candidate ``index``, relative to the design's folder."""
    return f"policies/candidate_{index:03d}.npz"


HEURISTIC_FILE = "policies/heuristic.npz"
"""The heuristic reference's policy file, relative to the design's folder."""


def plan_solves(
    order: Sequence[int],
    projected: dict[int, float],
    heuristic_seconds: float | None,
    *,
    allowance: float,
    slowdown: float,
    lanes: int,
    verify_seconds: float,
    max_solves: int,
    heuristic_share: float,
) -> SolveStage:
    """The solves that fit ``allowance`` wall seconds, in ``order``.

    The solves run ``lanes`` at a time (each planned on the lane that frees first, so the plan's length is the
    busiest lane's projected seconds times ``slowdown``); every solved policy is then flown, ``verify_seconds``
    each, ``lanes`` at a time. A candidate is planned when the plan, with it, still fits; the walk goes on past
    one that does not (a cheaper one may), up to ``max_solves``. The heuristic reference (``heuristic_seconds``,
    ``None`` when the system has none) is planned first when it takes at most ``heuristic_share`` of the
    allowance.
    """
    lanes = max(1, int(lanes))
    loads = [0.0] * lanes
    jobs: list[SolveJob] = []
    left_out: list[tuple[int, str]] = []
    note = None

    def fits(seconds: float) -> bool:
        trial = sorted(loads)
        trial[0] += seconds
        policies = len(jobs) + 1
        return max(trial) * slowdown + -(-policies // lanes) * verify_seconds <= allowance

    def take(seconds: float) -> None:
        heapq.heapify(loads)
        heapq.heapreplace(loads, loads[0] + seconds)

    if heuristic_seconds is not None:
        share = heuristic_seconds * slowdown / max(allowance, 1e-9)
        if share <= heuristic_share and fits(heuristic_seconds):
            take(heuristic_seconds)
            jobs.append(SolveJob("heuristic", None, heuristic_seconds, HEURISTIC_FILE))
        else:
            note = (
                f"not solved: its DP is projected at {heuristic_seconds * slowdown:,.0f} s wall, "
                f"{share:.0%} of the {max(allowance, 0):,.0f} s left (at most {heuristic_share:.0%})"
            )
    solved = 0
    for index in order:
        seconds = projected[index]
        if solved >= max_solves:
            left_out.append((index, f"max_solves ({max_solves}) reached"))
        elif fits(seconds):
            take(seconds)
            jobs.append(SolveJob(f"candidate {index}", index, seconds, candidate_file(index)))
            solved += 1
        else:
            left_out.append((index, "does not fit the time left beside the solves before it"))
    return SolveStage(tuple(jobs), tuple(left_out), note)


class SolveGuard:
    """Decides, as each planned solve's turn comes, whether it still fits the budget at the pace of this run.

    The plan projects every solve by the time model times the machine's load (``slowdown``). Once solves finish,
    their measured seconds over their projected ones is the pace that holds for this machine and these nodes
    (at least the elapsed over projected seconds of each solve still running). Both ratios start from the plan's
    ``slowdown`` as if ``prior_seconds`` of projected solving had kept it, so that a solve of a second, whose
    fixed costs the model leaves out (a worker's first solve compiles the kernels, tens of seconds), cannot move
    the pace of solves of an hour. A solve is started only when, at that pace, it and the solves running end,
    and every policy solved by then is flown (``verify_seconds`` each, ``lanes`` at a time, after ``reserve``
    seconds for the references), within the seconds ``left()`` of the run.

    Parameters
    ----------
    left : callable
        Wall seconds left of the run's budget, now.
    slowdown : float
        The pace before any solve has finished.
    lanes : int
        Solves (and flights) that run at once.
    verify_seconds : float
        Wall seconds of flying one policy.
    reserve : float
        Wall seconds kept for flying the references.
    finished : sequence of (SolveJob, Solved)
        Solves finished before (a resumed run), which set the pace too.
    prior_seconds : float
        The weight of the plan's pace, in projected seconds.
    clock : callable
        Monotonic seconds (``time.perf_counter``).
    """

    def __init__(
        self,
        left: Callable[[], float],
        *,
        slowdown: float,
        lanes: int,
        verify_seconds: float,
        reserve: float,
        finished: Sequence[tuple[SolveJob, Solved]] = (),
        prior_seconds: float = 120.0,
        clock: Callable[[], float] = time.perf_counter,
    ) -> None:
        self.left, self.slowdown, self.lanes, self.prior = left, slowdown, max(1, int(lanes)), prior_seconds
        self.verify_seconds, self.reserve, self.clock = verify_seconds, reserve, clock
        self.projected = sum(job.projected_seconds for job, _ in finished)
        self.measured = sum(done.seconds for _, done in finished)
        self.done = len(finished)
        self.running: dict[str, tuple[float, float]] = {}

    def pace(self) -> float:
        """Measured over projected DP seconds so far, at least each running solve's elapsed over projected
        seconds, both drawn to ``slowdown`` by ``prior_seconds``."""
        pace = self._ratio(self.measured, self.projected)
        now = self.clock()
        for started, projected in self.running.values():
            pace = max(pace, self._ratio(now - started, projected))
        return pace

    def _ratio(self, measured: float, projected: float) -> float:
        return (measured + self.slowdown * self.prior) / max(projected + self.prior, 1e-12)

    def refusal(self, job: SolveJob) -> str | None:
        """Why ``job`` cannot start now (``None`` when it can; it is then counted as running)."""
        pace, now = self.pace(), self.clock()
        ends = [job.projected_seconds * pace] + [
            started + projected * pace - now for started, projected in self.running.values()
        ]
        policies = self.done + len(self.running) + 1
        needed = max(ends) + self.reserve + math.ceil(policies / self.lanes) * self.verify_seconds
        left = self.left()
        if needed > left:
            return (
                f"re-projected at {job.projected_seconds * pace:,.0f} s wall at this run's pace ({pace:.2f}x the "
                f"time model's {job.projected_seconds:,.0f} s), which with the solves running and flying "
                f"{policies} policies needs {needed:,.0f} s of the {max(left, 0):,.0f} s left"
            )
        self.running[job.label] = (now, job.projected_seconds)
        return None

    def finish(self, job: SolveJob, seconds: float) -> None:
        """Count ``job``'s measured ``seconds`` in the pace."""
        self.running.pop(job.label, None)
        self.projected += job.projected_seconds
        self.measured += seconds
        self.done += 1


def run_solves(
    system: ControlProblem,
    stage: SolveStage,
    trees: dict[str, InputTree],
    *,
    options: dict,
    seed: int,
    backend: str,
    address: str | None,
    workers: int,
    save: Callable[[SolveJob, object], None],
    record: Callable[[SolveStage], None],
    say: Callable[[str], None],
    guard: SolveGuard | None = None,
) -> SolveStage:
    """Solve the jobs of ``stage`` not yet solved, all with ``options`` and ``seed``; ``save(job, policy)`` writes
    each policy as it finishes, then ``record(stage)`` the stage with it. A job the ``guard`` refuses when its turn
    comes is taken out of the plan and left out with the guard's reason. Returns the stage with the new solves.

    Raises
    ------
    KeyboardInterrupt
        When interrupted; the policies saved by then are kept by ``save``.
    """
    todo = [j for j in stage.jobs if stage.result(j.label) is None]
    for job in stage.jobs:
        if stage.result(job.label) is not None:
            say(f"solve: {job.label} was solved before (resumed), skipped")
    if not todo:
        return stage
    state = {"stage": stage}
    refused: set[int] = set()

    def admit(position: int) -> bool:
        job = todo[position]
        reason = None if guard is None else guard.refusal(job)
        if reason is not None:
            refused.add(position)
            state["stage"] = state["stage"].without(job, reason)
            record(state["stage"])
            say(f"solve: {job.label} not started: {reason}")
        return reason is None

    def finished(position: int, policy) -> None:
        job = todo[position]
        if guard is not None:
            guard.finish(job, policy.seconds)
        save(job, policy)
        nodes = policy.summary()
        solved = Solved(
            job.label, policy.seconds, sum(bool(n["converged"]) for n in nodes), len(nodes), policy.num_parameters
        )
        state["stage"] = state["stage"].with_solved(solved)
        record(state["stage"])
        done = len(state["stage"].solved)
        say(
            f"solve {done}/{len(state['stage'].jobs)}: {job.label} in {policy.seconds:.1f} s "
            f"(projected {job.projected_seconds:.1f} s), {solved.converged}/{solved.nodes} nodes converged"
        )

    say(f"solve: {len(todo)} tree(s) on {'Ray' if backend == 'ray' else f'{workers} local process(es)'}")
    policies = solve_batch(
        system,
        [trees[j.label] for j in todo],
        seed=seed,
        backend=backend,
        address=address,
        workers=workers,
        on_policy=finished,
        admit=admit,
        **options,
    )
    if any(p is None for i, p in enumerate(policies) if i not in refused):
        raise KeyboardInterrupt
    return state["stage"]
