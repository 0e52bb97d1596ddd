"""Regenerate the paper's results as a Markdown report with figures (``decomp-gym reproduce``).

:func:`reproduce` writes ``DIR/report.md`` and PNGs next to it (matplotlib, Agg), one section at a time:

1. Fig. 2: the decomposition counts ``N(n, m)`` (exact integers, :func:`decomp_gym.combinatorics.count`).
2. Certified optima: the exhaustive search (cart-pole and biped always; the manipulator and the
   quadcopter in the full run only, a few minutes and about 20 minutes on two cores).
3. Table II: every search method, several runs per system (:func:`decomp_gym.agents.experiment.run_experiment`),
   beside the certified optima and the paper's figures.
4. Tables III-V: the best decomposition per method and robot, and the paper's trees scored by our estimator.
5. Policy compute times: DP (:func:`decomp_gym.synthesis.solve`) for the GA decompositions of the biped and
   the manipulator, beside the paper's 7.35 s / 14.94 s / 9534 s.
6. Closed loop (:mod:`decomp_gym.closedloop`): the manipulator's decentralised policy against the MCTS one
   (joints 1-2 / 3-4 coupled), and the quadcopter heuristic against the joint LQR.
7. Fig. 3 (:mod:`~decomp_gym.report.biped`): the biped's optimal (joint) DP policy beside the paper's heuristic,
   GA, MCTS and random trees, trajectories and basins, with each tree's err_lqr and true value error.

Before the first section the numba kernels are compiled (or loaded from numba's cache) on tiny problems
(:func:`decomp_gym.warmup.warm_up`), and the time that took is reported apart in the preamble, so that every
timed row of the report times its work and not the first-use compile.

``report.md`` is rewritten atomically after every section, so an interrupted run keeps the finished ones;
a section that raises is reported in the file with its error and the run goes on. Progress goes to stderr.
``quick=True`` uses short budgets and coarse grids (minutes on two cores); every such number is labelled.
"""

from __future__ import annotations

import os
import platform
import shutil
import sys
import time
import traceback
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

from ..io import UnsavedResult, write_text_atomic
from .biped import section_biped_loop
from .paper import PAPER_DP_SECONDS, PAPER_TABLE_II, PAPER_TREES, QUICK_SECONDS
from .sections import (
    _mode,
    section_counts,
    section_dp,
    section_manipulator_loop,
    section_optima,
    section_quadcopter_loop,
    section_search,
    section_trees,
)

__all__ = ["PAPER_TREES", "PAPER_TABLE_II", "PAPER_DP_SECONDS", "Config", "Context", "Report", "reproduce"]


# ---- configuration ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class Config:
    """What :func:`reproduce` runs.

    Attributes
    ----------
    out : Path
        Output folder (``report.md`` and the PNGs).
    quick : bool
        Short budgets, coarse grids.
    seed : int
        First seed of every random choice.
    systems : tuple of str
        Systems of the search sections.
    methods : tuple of str or None
        Search methods (default: every registered one of ga, mcts, random, nsga2).
    runs : int
        Runs per system and method.
    seconds : dict
        Search budget per system and run.
    workers : int or None
        Processes for the searches and the exhaustive search (default: all cores).
    dp, closed_loop, exhaustive : bool
        Whether to run those sections.
    progress : bool
        Progress messages on stderr.
    biped_optimal : Path or None
        A solved joint biped policy (``decomp-gym solve biped joint``) for Fig. 3, instead of solving it here
        (hours on the paper's grid); the section's other policies are solved on its grid.
    """

    out: Path
    quick: bool = False
    seed: int = 0
    systems: tuple[str, ...] = ("cartpole", "biped", "manipulator", "quadcopter")
    methods: tuple[str, ...] | None = None
    runs: int = 5
    seconds: Mapping[str, float] = field(default_factory=dict)
    workers: int | None = None
    dp: bool = True
    closed_loop: bool = True
    exhaustive: bool = True
    progress: bool = True
    biped_optimal: Path | None = None

    @classmethod
    def make(
        cls,
        out: str | os.PathLike,
        quick: bool = False,
        *,
        seed: int = 0,
        systems: Sequence[str] | None = None,
        methods: Sequence[str] | None = None,
        runs: int | None = None,
        seconds: float | None = None,
        workers: int | None = None,
        dp: bool = True,
        closed_loop: bool = True,
        exhaustive: bool = True,
        progress: bool = True,
        biped_optimal: str | os.PathLike | None = None,
    ) -> Config:
        """Defaults for the quick or the full run, with overrides; unknown systems/methods raise ``ValueError``."""
        from decomp_gym.agents import METHODS
        from decomp_gym.agents.experiment import DEFAULT_SECONDS, PAPER_SECONDS
        from decomp_gym.systems import available_systems

        systems = tuple(systems) if systems else cls.systems
        for s in systems:
            if s not in available_systems():
                raise ValueError(f"unknown system {s!r}; known: {available_systems()}")
        if methods:
            for m in methods:
                if m not in METHODS:
                    raise ValueError(f"unknown search method {m!r}; known: {sorted(METHODS)}")
        if runs is not None and runs < 1:
            raise ValueError(f"runs must be a positive integer, got {runs}")
        if seconds is not None and not seconds > 0:
            raise ValueError(f"seconds must be positive, got {seconds}")
        if seconds is not None:
            budget = {s: float(seconds) for s in systems}
        elif quick:
            budget = {s: QUICK_SECONDS.get(s, 3.0) for s in systems}
        else:
            budget = {s: PAPER_SECONDS.get(s, DEFAULT_SECONDS) for s in systems}
        return cls(
            Path(out),
            quick,
            seed,
            systems,
            tuple(methods) if methods else None,
            runs or (2 if quick else 5),
            budget,
            workers,
            dp,
            closed_loop,
            exhaustive,
            progress,
            None if biped_optimal is None else Path(biped_optimal),
        )

    def search_methods(self) -> tuple[str, ...]:
        """The methods to run: the given ones, or every registered one of ga, mcts, random, nsga2."""
        from decomp_gym.agents import METHODS

        if self.methods:
            return self.methods
        return tuple(m for m in ("ga", "mcts", "random", "nsga2") if m in METHODS)


# ---- the report ------------------------------------------------------------------------------------


@dataclass
class Report:
    """``report.md``: a title, a preamble and sections, rewritten atomically on every :meth:`add`."""

    path: Path
    title: str
    preamble: str
    sections: list[tuple[str, str]] = field(default_factory=list)

    def add(self, title: str, body: str) -> None:
        """Append a section and rewrite the file."""
        self.sections.append((title, body.rstrip() + "\n"))
        self.write()

    def text(self) -> str:
        """The whole Markdown document."""
        parts = [f"# {self.title}\n", self.preamble.rstrip() + "\n"]
        if self.sections:
            parts.append("## Contents\n\n" + "\n".join(f"{k}. {t}" for k, (t, _) in enumerate(self.sections, 1)) + "\n")
        parts += [f"## {t}\n\n{b}" for t, b in self.sections]
        return "\n".join(parts)

    def write(self) -> Path:
        """Write the file atomically."""
        return write_text_atomic(self.path, self.text())


@dataclass
class Context:
    """State shared by the sections: the config, the report folder, and results of earlier sections."""

    config: Config
    say: Callable[[str], None]
    optima: dict[str, dict] = field(default_factory=dict)
    experiment: object | None = None
    policies: dict[str, object] = field(default_factory=dict)
    interrupted: bool = False
    """Set by a section whose long call caught Ctrl-C itself and returned partial results."""

    @property
    def out(self) -> Path:
        """The report folder."""
        return self.config.out


# ---- driver ----------------------------------------------------------------------------------------


def _failure(exc: BaseException) -> str:
    tb = "".join(traceback.format_exception(type(exc), exc, exc.__traceback__))
    return f"**This section failed:** `{type(exc).__name__}: {exc}`\n\n<details><summary>traceback</summary>\n\n```\n{tb.rstrip()}\n```\n\n</details>\n"


def _sections(config: Config) -> list[tuple[str, Callable[[Context], str]]]:
    out: list[tuple[str, Callable[[Context], str]]] = [("Fig. 2: the number of decompositions", section_counts)]
    if config.exhaustive:
        out.append(("Certified optima (exhaustive search)", section_optima))
    out.append(("Table II: search summary", section_search))
    out.append(("Tables III-V: the best decompositions", section_trees))
    if config.dp:
        out.append(("Policy compute times", section_dp))
    if config.closed_loop:
        if any(s.startswith("manipulator") for s in config.systems):
            out.append(("Closed loop: the manipulator", section_manipulator_loop))
        if "quadcopter" in config.systems:
            out.append(("Closed loop: the quadcopter", section_quadcopter_loop))
        if "biped" in config.systems:
            out.append(("Fig. 3: the biped's optimal policy and the paper's trees", section_biped_loop))
    return out


def _preamble(config: Config) -> str:
    when = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
    return (
        f"Regenerated results of Khadke & Geyer, *Search Methods for Policy Decompositions*, by `decomp-gym reproduce`.\n\n"
        f"- mode: {_mode(config)}\n- seed: {config.seed}\n- systems: {', '.join(config.systems)}\n"
        f"- machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, {when}\n"
    )


def _warm_up(config: Config, say: Callable[[str], None]) -> str:
    """Compile the kernels before any section times anything; the preamble's line on it."""
    from ..warmup import warm_up

    say("compiling the numba kernels (or loading them from numba's cache) before anything is timed")
    try:
        warm = warm_up(config.systems, seed=config.seed)
    except Exception as exc:  # noqa: BLE001 - the sections still run, their first timed rows then compile
        say(f"warm-up failed: {type(exc).__name__}: {exc}")
        return f"- kernel warm-up **failed** (`{type(exc).__name__}: {exc}`): the first timed row of each kind includes the compile\n"
    say(f"kernels ready: {warm}")
    return f"- numba kernels compiled or loaded before any timing, so no time below includes them: {warm}\n"


def _save_copy(report: Report, source: Path, folder) -> Path:
    """The report and whatever figures of ``source`` still exist, written into ``folder``."""
    folder = Path(folder)
    if source.is_dir() and folder.resolve() != source.resolve():
        shutil.copytree(source, folder, dirs_exist_ok=True)
    return write_text_atomic(folder / "report.md", report.text())


def reproduce(config: Config) -> Path:
    """Run every section of ``config`` and write ``config.out / "report.md"`` (see the module docstring).

    Returns
    -------
    pathlib.Path
        The report. On ``KeyboardInterrupt`` the finished sections are kept, the report says so,
        and the interrupt is raised again.

    Raises
    ------
    decomp_gym.io.UnsavedResult
        If ``report.md`` could not be written (the run goes on regardless, and the last write is
        retried at the end): its ``save(folder)`` writes the report and the figures that exist there.
    """
    config.out.mkdir(parents=True, exist_ok=True)

    def say(message: str) -> None:
        if config.progress:
            print(f"[reproduce {time.strftime('%H:%M:%S')}] {message}", file=sys.stderr, flush=True)

    report = Report(config.out / "report.md", "decomp_gym: the paper's results, regenerated", _preamble(config))
    unsaved: list[OSError] = []  # the last failed write of report.md, until one succeeds

    def write(section: tuple[str, str] | None = None) -> None:
        try:
            report.add(*section) if section else report.write()
        except OSError as exc:  # the run goes on; the report stays in memory
            if not unsaved:
                say(f"cannot write {report.path} ({exc.strerror or exc}); the report is kept in memory")
            unsaved[:] = [exc]
        else:
            unsaved.clear()

    def saved_or_raise() -> None:
        if unsaved:
            raise UnsavedResult(unsaved[0], lambda folder: _save_copy(report, config.out, folder), report)

    write()
    ctx = Context(config, say)
    start = time.perf_counter()
    try:
        report.preamble += _warm_up(config, say)
    except KeyboardInterrupt:
        report.preamble += "- **interrupted** (Ctrl-C) while compiling the kernels; no section was run\n"
        write()
        saved_or_raise()
        raise
    write()
    for title, fn in _sections(config):
        say(f"section: {title}")
        t0 = time.perf_counter()
        try:
            body = fn(ctx)
        except KeyboardInterrupt:
            write((title, "**Interrupted** (Ctrl-C) during this section; the sections above are complete."))
            saved_or_raise()
            raise
        except Exception as exc:  # noqa: BLE001 - a failing section is reported, not fatal
            say(f"section {title!r} failed: {type(exc).__name__}: {exc}")
            body = _failure(exc)
        write((title, body + f"\n<sub>section time: {time.perf_counter() - t0:.1f} s</sub>\n"))
        say(f"wrote {report.path} ({title}, {time.perf_counter() - t0:.1f} s)")
        if ctx.interrupted:
            report.preamble += "- **interrupted** (Ctrl-C): the sections below the last one were not run\n"
            write()
            saved_or_raise()
            raise KeyboardInterrupt
    report.preamble += f"- total time: {time.perf_counter() - start:.0f} s\n"
    write()
    saved_or_raise()
    return report.path
