"""From a system to a verified policy: the stages of :mod:`decomp_gym.workflow` run in order, each one's result
written to the design's folder as it finishes, so that an interrupted run keeps them and a resumed one skips them."""

from __future__ import annotations

import os
import pickle
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from ..parallel import check_backend, map_blocks
from ..systems import get_system
from ..systems.problem import ControlProblem
from ..tree import parse_tree
from .budget import BudgetStage, check_budget, dp_settings, machine_slowdown
from .candidates import CandidateStage, find_candidates
from .choose import Choice, choose
from .config import DesignConfig
from .report import write_report
from .screen import ScreenStage, screen, screen_seconds
from .solve import SolveGuard, SolveStage, plan_solves, run_solves
from .store import DesignFolder, design_fingerprint
from .summary import summarise
from .verify import Verification, simulator_of, verification_seconds, verification_starts, verify_policy

__all__ = ["DesignInterrupted", "DesignResult", "design"]

_LQR = "joint LQR"


@dataclass(frozen=True)
class DesignResult:
    """What :func:`design` wrote and chose.

    Attributes
    ----------
    folder : pathlib.Path
        The design's folder (``design.json``, ``policy.npz``, ``report.md``, ``policies/``, ``figures/``).
    document : dict
        The content of ``design.json``.
    """

    folder: Path
    document: dict

    @property
    def complete(self) -> bool:
        """Whether every stage finished."""
        return bool(self.document.get("complete"))

    @property
    def chosen(self) -> dict | None:
        """The chosen candidate's row of ``candidates`` (``None`` before the choice)."""
        return self.document.get("chosen")

    @property
    def verified(self) -> bool:
        """Whether the chosen policy reaches the joint LQR's success (within the margin)."""
        return bool((self.document.get("stages", {}).get("choose") or {}).get("verified"))

    @property
    def policy_path(self) -> Path:
        """``policy.npz``: the chosen policy."""
        return self.folder / "policy.npz"


class DesignInterrupted(KeyboardInterrupt):
    """:func:`design` stopped by Ctrl-C or SIGTERM; ``result`` holds what was finished (and is on disk)."""

    def __init__(self, result: DesignResult) -> None:
        super().__init__(f"design interrupted; finished stages kept in {result.folder}")
        self.result = result


def design(
    system: ControlProblem | str,
    out: str | os.PathLike,
    config: DesignConfig | None = None,
    *,
    resume: bool = False,
    progress: Callable[[str], None] | None = None,
    **options,
) -> DesignResult:
    """Find, solve and verify a decomposition of ``system`` within a compute budget (docs/design.md).

    Stages: candidates (exhaustive search, or GA runs and an NSGA-II front), budget (drop what would not fit),
    screen (``err_cl``, to order), solve (the best few, local processes or Ray tasks), verify (every policy and
    the references from the same seeded starts, in MuJoCo or on the analytic model), choose (success, then cost,
    then the smaller tree) and report.

    Parameters
    ----------
    system : ControlProblem or str
        The system, a registered name, or ``"module:attribute"``.
    out : path-like
        The design's folder; made if missing. It must not hold a design already unless ``resume``.
    config : DesignConfig, optional
        The settings; by default ``DesignConfig.from_options(**options)``.
    resume : bool
        Continue the design in ``out``: finished stages, solves and verifications are kept, the rest is run.
        The system and the settings (but for workers, backend and address) must be the ones it was made with.
    progress : callable, optional
        Called with a line of text per stage, solve and verification.
    **options
        Fields of :class:`DesignConfig` (``budget=``, ``starts=``, ...), when ``config`` is not given.

    Returns
    -------
    DesignResult

    Raises
    ------
    DesignInterrupted
        On Ctrl-C or SIGTERM (raised as ``KeyboardInterrupt``); every finished stage and policy is on disk.
    ValueError
        On bad settings, a folder that holds another design, a resume that does not match, or an env that cannot
        be made (before any work).
    OSError
        When the folder cannot be written (before any work).
    """
    if config is None:
        config = DesignConfig.from_options(**options)
    elif options:
        raise TypeError("pass either config or design options, not both")
    if isinstance(system, str):
        system = get_system(system)
    if not isinstance(system, ControlProblem):
        raise TypeError(f"design needs a ControlProblem or a system name, got {type(system).__name__}")
    check_backend(config.backend, config.address)
    settings = dp_settings(system, config.solver)  # bad solver settings fail here, before any work
    settings.check(system)
    folder = DesignFolder(out)
    say = progress or (lambda line: None)
    if resume:
        recorded = folder.read()
        _check_resume(recorded, system, config, folder)
    else:
        if folder.has_design():
            raise ValueError(
                f"{str(folder.root)!r} holds a design already; resume it (--resume) or name another folder"
            )
        recorded = {}
    folder.check_writable()
    simulator = simulator_of(system, config.simulator)
    run = _Run(system, config, folder, simulator, recorded, say)
    try:
        run.all_stages()
    except KeyboardInterrupt:
        run.write(interrupted=True)
        raise DesignInterrupted(DesignResult(folder.root, run.document)) from None
    return DesignResult(folder.root, run.document)


def _check_resume(recorded: dict, system: ControlProblem, config: DesignConfig, folder: DesignFolder) -> None:
    if recorded.get("system") != system.name or recorded.get("fingerprint") != design_fingerprint(system):
        raise ValueError(
            f"{str(folder.root)!r} holds a design of system {recorded.get('system')!r} as it was defined then; "
            f"it cannot be resumed for {system.name!r} as defined now"
        )
    try:
        before = DesignConfig.from_options(**recorded.get("config", {}))
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{folder.state_path} has unreadable settings ({exc})") from None
    changed = before.differences(config)
    if changed:
        raise ValueError(
            f"{str(folder.root)!r} was designed with other settings ({', '.join(changed)}); resume it with the same "
            "ones, or start a new design in another folder"
        )


class _Run:
    """One run of the stages over a design folder (state in :attr:`document`)."""

    def __init__(self, system, config: DesignConfig, folder: DesignFolder, simulator: str, recorded: dict, say):
        self.system, self.config, self.folder, self.simulator, self.say = system, config, folder, simulator, say
        self.stages: dict = dict(recorded.get("stages", {}))
        self.elapsed_before = float(recorded.get("elapsed", 0.0))
        self.start = time.perf_counter()
        self.workers = config.workers or os.cpu_count() or 1
        self.lanes = self.workers if _picklable(system) else 1
        self.settings = dp_settings(system, config.solver)
        self.document: dict = {}
        self.complete = False

    # ---- bookkeeping -----------------------------------------------------------------------------

    def elapsed(self) -> float:
        return self.elapsed_before + time.perf_counter() - self.start

    def left(self) -> float:
        return self.config.budget - self.elapsed()

    def write(self, interrupted: bool = False) -> None:
        self.document = self.folder.write(
            {
                "system": self.system.name,
                "fingerprint": design_fingerprint(self.system),
                "config": self.config.to_dict(),
                "simulator": self.simulator,
                "env_id": self.system.env_id if self.simulator == "mujoco" else None,
                "solver_settings": self.settings.to_dict(),
                "complete": self.complete,
                "interrupted": interrupted,
                "elapsed": self.elapsed(),
                "stages": self.stages,
                **summarise(self.system, self.stages),
            }
        )

    def store(self, name: str, record) -> None:
        self.stages[name] = record.to_dict()
        self.write()

    # ---- the stages ------------------------------------------------------------------------------

    def all_stages(self) -> None:
        cands = self.candidates()
        budget = self.budget(cands)
        scr = self.screen(cands, budget)
        solve = self.solve(cands, budget, scr)
        flown = self.verify(cands, solve)
        choice = self.choose(cands, solve, flown)
        self.finish(cands, choice, flown)

    def candidates(self) -> CandidateStage:
        if "candidates" in self.stages:
            stage = CandidateStage.from_dict(self.stages["candidates"], self.system)
            self.say(f"candidates: {len(stage.candidates)} from the run resumed")
            return stage
        stage = find_candidates(self.system, self.config, self.lanes, machine_slowdown(self.lanes), self.say)
        if not stage.candidates:
            raise ValueError(f"no stable decomposition of {self.system.name} was found to design with")
        self.store("candidates", stage)
        return stage

    def _verify_one(self) -> float:
        return verification_seconds(self.system, self.simulator, self.config.starts, self.config.seconds)

    def budget(self, cands: CandidateStage) -> BudgetStage:
        if "budget" in self.stages:
            return BudgetStage.from_dict(self.stages["budget"])
        slowdown = machine_slowdown(self.lanes)
        screening = screen_seconds(self.system, len(cands.candidates), self.config.screen_starts, self.config.seconds)
        # the joint LQR and the heuristic are flown too, and one candidate at least
        flying = -(-3 // self.lanes) * self._verify_one() * slowdown
        allowance = self.left() - screening * slowdown - flying
        if allowance <= 0:
            raise ValueError(
                f"the budget of {self.config.budget:,.0f} s leaves nothing to solve with: {self.elapsed():,.0f} s are "
                f"spent, and the screen and flying the references are projected at {(screening * slowdown + flying):,.0f} s "
                f"wall (load x{slowdown:.2g}); raise --budget and resume (--resume), or verify from fewer --starts"
            )
        stage = check_budget(self.system, cands.candidates, self.settings, allowance, slowdown, self.config.max_params)
        kept = stage.kept()
        self.say(
            f"budget: {len(kept)} of {len(cands.candidates)} candidate(s) fit {allowance:,.0f} s "
            f"(load x{slowdown:.2g}); dropped: {len(cands.candidates) - len(kept)}"
        )
        for fit in stage.fits:
            if not fit.kept:
                self.say(f"  dropped candidate {fit.index}: {fit.reason}")
        self.store("budget", stage)
        return stage

    def screen(self, cands: CandidateStage, budget: BudgetStage) -> ScreenStage:
        if "screen" in self.stages:
            return ScreenStage.from_dict(self.stages["screen"])
        kept = set(budget.kept())
        shortlist = [c for c in cands.candidates if c.index in kept]
        if not shortlist:
            cheapest = min(budget.fits, key=lambda f: f.projected_seconds)
            raise ValueError(
                f"no candidate fits the budget of {self.config.budget:,.0f} s (the cheapest, candidate "
                f"{cheapest.index}: {cheapest.reason}); raise --budget or coarsen the grid (--num-points)"
            )
        self.say(f"screen: err_cl of {len(shortlist)} candidate(s) from {self.config.screen_starts} starts")
        stage = screen(self.system, shortlist, self.config.screen_starts, self.config.seed, self.config.seconds)
        self.say(f"screen: done in {stage.seconds:.1f} s; order {list(stage.order)}")
        self.store("screen", stage)
        return stage

    def _heuristic_tree(self):
        return None if self.system.heuristic is None else parse_tree(self.system.heuristic, self.system)

    def solve(self, cands: CandidateStage, budget: BudgetStage, scr: ScreenStage) -> SolveStage:
        from ..synthesis.time_model import projected_dp_seconds

        recorded = SolveStage.from_dict(self.stages["solve"]) if "solve" in self.stages else None
        if recorded is not None and any(job.index is not None for job in recorded.jobs):
            stage = recorded
        else:  # planned afresh, also when a resumed run's every candidate was refused for time before
            heuristic = self._heuristic_tree()
            stage = plan_solves(
                scr.order,
                {f.index: f.projected_seconds for f in budget.fits},
                None if heuristic is None else projected_dp_seconds(self.system, heuristic, self.settings),
                allowance=self.left() - self._verify_one() * budget.slowdown,  # the joint LQR's flight
                slowdown=budget.slowdown,
                lanes=self.lanes,
                verify_seconds=self._verify_one() * budget.slowdown,
                max_solves=self.config.max_solves,
                heuristic_share=self.config.heuristic_share,
            )
            if recorded is not None:
                stage = stage.with_earlier(recorded)
            if not any(job.index is not None for job in stage.jobs):
                self._nothing_to_solve(budget, scr)
            self.say(f"solve: planned {', '.join(j.label for j in stage.jobs)}")
            if stage.heuristic:
                self.say(f"  heuristic reference {stage.heuristic}")
            self.store("solve", stage)
        trees = {f"candidate {c.index}": c.tree for c in cands.candidates}
        heuristic = self._heuristic_tree()
        if heuristic is not None:
            trees["heuristic"] = heuristic
        flight = self._verify_one() * budget.slowdown
        guard = SolveGuard(
            self.left,
            slowdown=budget.slowdown,
            lanes=self.lanes,
            verify_seconds=flight,
            reserve=flight,  # the joint LQR's flight
            finished=[(job, done) for job in stage.jobs if (done := stage.result(job.label)) is not None],
        )
        stage = run_solves(
            self.system,
            stage,
            trees,
            options=dict(self.config.solver),
            seed=self.config.seed,
            backend=self.config.backend,
            address=self.config.address,
            workers=self.lanes if self.config.backend == "local" else self.config.workers,
            save=lambda job, policy: self.folder.save_policy(job.file, policy),
            record=lambda s: self.store("solve", s),
            say=self.say,
            guard=guard,
        )
        if not any(job.index is not None for job in stage.jobs):
            self._nothing_to_solve(budget, scr)
        return stage

    def _nothing_to_solve(self, budget: BudgetStage, scr: ScreenStage) -> None:
        first = scr.order[0]
        raise ValueError(
            f"no candidate can be solved and flown in the {max(self.left(), 0):,.0f} s left of the budget (the "
            f"screen's first, candidate {first}, is projected at "
            f"{budget.of(first).projected_seconds * budget.slowdown:,.0f} s wall); raise --budget and resume"
        )

    def verify(self, cands: CandidateStage, solve: SolveStage) -> dict[str, Verification]:
        flown = {
            label: Verification.from_dict(v) for label, v in (self.stages.get("verify") or {}).get("flown", {}).items()
        }
        files = {job.label: str(self.folder.path(job.file)) for job in solve.jobs}
        labels = [_LQR] + [j.label for j in solve.jobs]
        todo = [label for label in labels if label not in flown]
        for label in labels:
            if label in flown:
                self.say(f"verify: {label} was flown before (resumed), skipped")
        starts = verification_starts(self.system, self.config.starts, self.config.seed)
        where = f"in {self.system.env_id} (MuJoCo)" if self.simulator == "mujoco" else "on the analytic model"
        if todo:
            self.say(f"verify: {len(todo)} policy(ies) from {len(starts)} seeded starts {where}")
        jobs = [(self.system, label, files.get(label), self.simulator, starts, self.config.seconds) for label in todo]
        for position, result in map_blocks(_verify_job, jobs, workers=self.lanes, ahead=1):
            flown[todo[position]] = result
            self.stages["verify"] = {"starts": len(starts), "flown": {k: v.to_dict() for k, v in flown.items()}}
            self.write()
            self.say(
                f"verify {len(flown)}/{len(labels)}: {result.label}: {result.success_rate:.0%} success, mean cost "
                f"{result.mean_cost:.4g}, {result.left_limits:.0%} left the limits ({result.seconds:.1f} s)"
            )
        self.stages["verify"] = {"starts": len(starts), "flown": {k: v.to_dict() for k, v in flown.items()}}
        return flown

    def choose(self, cands: CandidateStage, solve: SolveStage, flown: dict[str, Verification]) -> Choice:
        params = {f"candidate {c.index}": c.params for c in cands.candidates}
        candidates = {label: v for label, v in flown.items() if label.startswith("candidate ")}
        choice = choose(candidates, params, flown[_LQR], self.config.margin)
        self.store("choose", choice)
        return choice

    def finish(self, cands: CandidateStage, choice: Choice, flown: dict[str, Verification]) -> None:
        job = next(j for j in SolveStage.from_dict(self.stages["solve"]).jobs if j.label == choice.label)
        self.folder.copy(job.file, "policy.npz")
        self.say(f"choose: {choice.label}: {choice.reason}")
        self.write()
        write_report(self.system, self.folder, self.document, self.simulator, self.say)
        self.complete = True
        self.write()


def _picklable(system: ControlProblem) -> bool:
    try:
        pickle.dumps(system)
    except Exception:  # noqa: BLE001 - any pickling failure means: work in this process
        return False
    return True


def _verify_job(job) -> Verification:
    """One verification in a worker: ``(system, label, policy file or None for the joint LQR, simulator, starts,
    seconds)``."""
    from threadpoolctl import threadpool_limits

    from ..closedloop import lqr_policy
    from ..synthesis import DecomposedPolicy

    system, label, path, simulator, starts, seconds = job
    policy = lqr_policy(system) if path is None else DecomposedPolicy.load(path, system)
    with threadpool_limits(1):
        return verify_policy(policy, label, system, simulator, starts, seconds)
