"""The paper's experiment (table II): every method, several independent runs per system, in parallel.

:func:`run_experiment` runs ``runs`` seeds of each (system, method) pair as independent processes
(``concurrent.futures.ProcessPoolExecutor``, ``max_workers = os.cpu_count()`` unless told; each worker
pins BLAS to one thread with threadpoolctl), then records per system and method, as mean ± std over the
runs:

- ``err_lqr`` and ``F`` of the best tree (for NSGA-II, the front's tree of lowest ``F``);
- the unique decompositions evaluated;
- the time to the best (the first point of the best-so-far curve at the run's final best ``F``);
- where the certified optimum ``F_opt`` is known: the regret ``F_best / F_opt`` and the share of runs
  with ``F_best <= F_opt * (1 + 1e-9)``.

Optima come from a mapping ``{system: F_opt}``, a JSON file holding one (values may also be objects
with a ``"fitness"`` key), or ``"exhaustive"``, which asks :mod:`decomp_gym.exhaustive_search` for them.

Output (:meth:`ExperimentResult.save`): ``experiment.json`` (the table and every run, curves included),
``table.md`` (the Markdown table), ``curves.png`` (best ``F`` against time per method, log y) and one
result file per run under ``runs/``.

Ctrl-C: the running searches stop and keep what they found, runs not started are dropped, and the
table is built from what finished (``interrupted`` is set). With ``backend="ray"`` every run is one
Ray task (retried if its node dies); on Ctrl-C the runs in flight are cancelled.
"""

from __future__ import annotations

import contextlib
import math
import multiprocessing
import os
import signal
import warnings
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, wait
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from decomp_gym._validate import check_int, check_number
from decomp_gym._workers import pool_size, worker_pool
from decomp_gym.datafiles import read_json_file
from decomp_gym.estimate.display import EXACT, FLOOR_NOTE
from decomp_gym.fileformat import format_tag, json_value
from decomp_gym.io import UnsavedResult, write_json_atomic, write_text_atomic
from decomp_gym.parallel import check_backend, map_blocks
from decomp_gym.plots import save_figure
from decomp_gym.systems import available_systems, get_system

from .common import best_fitness
from .result import Budget, ScoredTree, SearchResult

__all__ = [
    "PAPER_SECONDS",
    "DEFAULT_SECONDS",
    "ExperimentResult",
    "MethodStats",
    "RunSpec",
    "load_optima",
    "paper_seconds",
    "plot_curves",
    "curves_figure",
    "CURVE_STYLES",
    "run_experiment",
    "run_one",
    "time_to_best",
    "HIT_TOLERANCE",
]

PAPER_SECONDS: dict[str, float] = {"biped": 300.0, "manipulator": 600.0, "manipulator4": 600.0, "quadcopter": 1200.0}
"""The paper's time budget per system (docs/spec.md section 5)."""

DEFAULT_SECONDS = 10.0
"""Time budget of a system the paper did not run (cart-pole, 2- and 3-link manipulators)."""

HIT_TOLERANCE = 1e-9


def paper_seconds(system: str, scale: float = 1.0) -> float:
    """``scale`` times the paper's budget for ``system`` (``DEFAULT_SECONDS`` times ``scale`` for others)."""
    return scale * PAPER_SECONDS.get(system, DEFAULT_SECONDS)


@dataclass(frozen=True)
class RunSpec:
    """One independent run: a method on a system with a seed and a budget."""

    system: str
    method: str
    seed: int
    seconds: float | None = None
    evals: int | None = None
    options: dict = field(default_factory=dict)

    @property
    def name(self) -> str:
        """File stem of the run's result, e.g. ``biped-ga-seed0``."""
        return f"{self.system}-{self.method}-seed{self.seed}"


def run_one(spec: RunSpec, out_dir: str | os.PathLike | None = None, progress=None) -> SearchResult:
    """Run one search with BLAS on one thread; save its result under ``out_dir/runs/`` if given.

    Ctrl-C stops the search, which returns what it found (``interrupted=True``). ``progress`` is the
    search's progress hook.
    """
    from threadpoolctl import threadpool_limits

    from . import get_method

    search = get_method(spec.method)
    system = get_system(spec.system)
    with threadpool_limits(1):
        result = search(
            system, Budget(seconds=spec.seconds, evals=spec.evals), seed=spec.seed, progress=progress, **spec.options
        )
    if out_dir is not None:
        _checkpoint(result, Path(out_dir) / "runs" / f"{spec.name}.json")
    return result


def _checkpoint(result: SearchResult, path: Path) -> None:
    """Save one finished run as it finishes; a failed write warns and the run is kept (the final save retries)."""
    try:
        result.save(path)
    except OSError as exc:
        warnings.warn(f"could not write {path} ({exc.strerror or exc}); the run is kept in memory", stacklevel=2)


_STOP = None  # a worker's multiprocessing.Event: set by the parent on Ctrl-C


def _worker_init(stop) -> None:
    # Idle workers ignore Ctrl-C (so the pool survives it); a running search re-enables it.
    global _STOP
    _STOP = stop
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)


def _stop_hook(info) -> None:
    if not info.done and _STOP is not None and _STOP.is_set():
        raise KeyboardInterrupt  # caught by the search loop, which keeps its result


def _worker_run(spec: RunSpec, out_dir: str | None) -> SearchResult | None:
    if _STOP is not None and _STOP.is_set():
        return None  # queued before Ctrl-C, started after it
    signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        return run_one(spec, out_dir, progress=_stop_hook)
    finally:
        signal.signal(signal.SIGINT, signal.SIG_IGN)


def time_to_best(result: SearchResult) -> float:
    """Seconds until the run first reached its final best ``F`` (``nan`` without a curve)."""
    if not result.curve:
        return math.nan
    final = result.curve[-1].best_fitness
    return next(p.seconds for p in result.curve if p.best_fitness <= final)


def _best_tree(result: SearchResult) -> ScoredTree | None:
    return min(result.best, key=lambda b: b.fitness, default=None)


def _is_hit(f_best: float, f_opt: float) -> bool:
    return f_best <= f_opt * (1 + HIT_TOLERANCE)


def _mean_std(values: Sequence[float]) -> tuple[float, float]:
    arr = np.asarray(values, dtype=float)
    if not arr.size:
        return (math.nan, math.nan)
    return (float(arr.mean()), float(arr.std(ddof=1)) if arr.size > 1 else 0.0)


@dataclass(frozen=True)
class MethodStats:
    """One row of the table: a method on a system over its runs, each figure as ``(mean, std)``.

    ``regret`` and ``hit_share`` are ``None`` when the system's optimum is not known. A run whose best
    tree is unstable has ``err_lqr = inf``, and so has the mean. ``exact_runs`` counts the runs whose best
    tree's ``err_lqr`` lies within the numerical floor (exact up to round-off, docs/spec.md section 2);
    where that is every run, the table shows ``err_lqr`` as an exact 0.
    """

    system: str
    method: str
    runs: int
    err_lqr: tuple[float, float]
    fitness: tuple[float, float]
    unique: tuple[float, float]
    time_to_best: tuple[float, float]
    regret: tuple[float, float] | None = None
    hit_share: float | None = None
    interrupted: int = 0
    exact_runs: int = 0

    @property
    def exact(self) -> bool:
        """Whether every run's best tree is exact up to round-off (and there is a run)."""
        return 0 < self.runs == self.exact_runs

    @classmethod
    def of(cls, system: str, method: str, results: Sequence[SearchResult], f_opt: float | None) -> MethodStats:
        """Aggregate the runs of one (system, method) pair."""
        bests = [_best_tree(r) for r in results]
        err = [b.err_lqr if b is not None else math.inf for b in bests]
        fit = [best_fitness(r) for r in results]
        regret = hit = None
        if f_opt is not None and results:
            regret = _mean_std([f / f_opt for f in fit])
            hit = sum(_is_hit(f, f_opt) for f in fit) / len(fit)
        return cls(
            system,
            method,
            len(results),
            _mean_std(err),
            _mean_std(fit),
            _mean_std([r.unique for r in results]),
            _mean_std([time_to_best(r) for r in results]),
            regret,
            hit,
            sum(r.interrupted for r in results),
            sum(b is not None and b.estimate.exact for b in bests),
        )

    def as_dict(self) -> dict:
        """JSON-ready (non-finite numbers as strings)."""
        return json_value(asdict(self))


def _fmt(pair: tuple[float, float] | None, digits: int = 4) -> str:
    if pair is None:
        return "-"
    mean, std = pair
    if not math.isfinite(mean):
        return str(mean)
    return f"{mean:.{digits}g} ± {std:.2g}"


@dataclass(frozen=True)
class ExperimentResult:
    """The table, every run, and the settings of an experiment."""

    rows: tuple[MethodStats, ...]
    runs: tuple[tuple[RunSpec, SearchResult], ...]
    optima: dict
    settings: dict
    interrupted: bool = False

    def markdown(self) -> str:
        """Table II as Markdown."""
        lines = [
            "| system | method | runs | err_lqr | F | unique | time to best (s) | regret F/F_opt | hit share |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for row in self.rows:
            hit = "-" if row.hit_share is None else f"{row.hit_share:.0%}"
            unique = f"{row.unique[0]:,.0f} ± {row.unique[1]:,.0f}" if row.runs else "-"
            err = EXACT if row.exact else _fmt(row.err_lqr)
            lines.append(
                f"| {row.system} | {row.method} | {row.runs} | {err} | {_fmt(row.fitness)} | {unique} | {_fmt(row.time_to_best, 3)} | {_fmt(row.regret)} | {hit} |"
            )
        note = f"\n{FLOOR_NOTE}\n" if any(row.exact for row in self.rows) else ""
        return "\n".join(lines) + "\n" + note

    def as_dict(self) -> dict:
        """What ``experiment.json`` holds (tagged ``decomp_gym.experiment``, version 1)."""
        return {
            **format_tag("experiment", 1),
            "settings": self.settings,
            "optima": self.optima,
            "interrupted": self.interrupted,
            "table": [row.as_dict() for row in self.rows],
            "runs": [dict(run=asdict(spec), result=result.as_dict()) for spec, result in self.runs],
        }

    def save(self, out_dir: str | os.PathLike) -> Path:
        """Write ``experiment.json``, ``table.md``, ``curves.png`` and ``runs/*.json`` into ``out_dir``; returns the JSON path."""
        out = Path(out_dir)
        for spec, result in self.runs:
            result.save(out / "runs" / f"{spec.name}.json")
        path = write_json_atomic(out / "experiment.json", self.as_dict())
        write_text_atomic(out / "table.md", self.markdown())
        plot_curves(self, out / "curves.png")
        return path


#: Line styles and markers of the methods in :func:`curves_figure`, so that curves on top of each other stay apart.
CURVE_STYLES = (("-", "o"), ("--", "s"), ("-.", "^"), (":", "D"), ((0, (5, 1, 1, 1)), "v"), ((0, (1, 3)), "P"))


def curves_figure(experiment: ExperimentResult):
    """Best ``F`` against time, one panel per system, one colour, line style and marker per method (log y).

    The certified optimum ``F_opt`` is a broad grey band beneath the curves, so that a method that
    sits on it stays visible, and earlier methods are drawn wider, so that curves that coincide show
    side by side; the markers are the points where a run improved, and each curve runs on to the end
    of its run.

    Returns
    -------
    matplotlib.figure.Figure
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    systems = list(dict.fromkeys(spec.system for spec, _ in experiment.runs)) or ["-"]
    methods = list(dict.fromkeys(spec.method for spec, _ in experiment.runs))
    styles = {m: (f"C{i % 10}", *CURVE_STYLES[i % len(CURVE_STYLES)]) for i, m in enumerate(methods)}
    # earlier methods drawn wider, so that where curves coincide (every method on the optimum) each shows as a band
    widths = {m: 1.0 + 0.6 * (len(methods) - 1 - i) for i, m in enumerate(methods)}
    fig, axes = plt.subplots(1, len(systems), figsize=(5 * len(systems), 4), squeeze=False)
    for ax, system in zip(axes[0], systems):
        labelled = set()
        for spec, result in experiment.runs:
            if spec.system != system or not result.curve:
                continue
            xs = [p.seconds for p in result.curve] + [max(result.seconds, result.curve[-1].seconds)]
            ys = [max(p.best_fitness, 1e-300) for p in result.curve]
            ys.append(ys[-1])  # the best so far holds to the end of the run
            label = None if spec.method in labelled else spec.method
            labelled.add(spec.method)
            colour, line, marker = styles[spec.method]
            ax.step(
                xs,
                ys,
                where="post",
                color=colour,
                ls=line,
                marker=marker,
                markevery=list(range(len(xs) - 1)),
                ms=4,
                mfc="none",
                alpha=0.85,
                lw=widths[spec.method],
                label=label,
            )
        if system in experiment.optima:
            ax.axhline(experiment.optima[system], color="0.55", lw=5, alpha=0.45, zorder=1, label="F_opt")
        ax.set_yscale("log")
        ax.set_xlabel("time (s)")
        ax.set_ylabel("best F")
        ax.set_title(system)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def plot_curves(experiment: ExperimentResult, path: str | os.PathLike) -> Path:
    """Write :func:`curves_figure` to the PNG ``path`` (atomically) and return the path."""
    import matplotlib.pyplot as plt

    fig = curves_figure(experiment)
    try:
        return save_figure(fig, path, dpi=120)
    finally:
        plt.close(fig)


def load_optima(source: Mapping | str | os.PathLike | None, systems: Sequence[str] = ()) -> dict[str, float]:
    """Certified optima ``{system: F_opt}`` from a mapping, a JSON file, or ``"exhaustive"``.

    Raises
    ------
    FileNotFoundError
        If the file is missing.
    ValueError
        If it is not a JSON object, a registered system's value is not a number in (0, 1] (or an
        object with such a ``"fitness"``), or ``"exhaustive"`` is asked for without
        :mod:`decomp_gym.exhaustive_search`. Entries for names that are not registered systems are ignored.
    """
    if source is None:
        return {}
    if isinstance(source, str) and source == "exhaustive":
        try:
            from decomp_gym.exhaustive_search import exhaustive
        except ImportError:
            raise ValueError("optima='exhaustive' needs decomp_gym.exhaustive_search, which is not installed") from None
        out = {}
        for s in systems:
            result = exhaustive(get_system(s), top=1)
            if not result.complete:
                raise ValueError(f"the exhaustive search of {s!r} did not complete; its optimum is not certified")
            out[s] = float(result.optimum.estimate.fitness)
        return out
    if isinstance(source, (str, os.PathLike)):
        path = Path(source)
        if path.is_dir():
            raise ValueError(f"optima {path} is a folder; pass a JSON file {{\"biped\": F_opt, ...}} or 'exhaustive'")
        data = read_json_file(path, "optima file")
        where = str(path)
    else:
        data, where = source, "optima"
    if not isinstance(data, Mapping):
        raise ValueError(f"{where} must map system names to F_opt, got {type(data).__name__}")
    out = {}
    known = available_systems()
    for name, value in data.items():
        if name not in known:
            continue  # other entries (e.g. a "biped_tree" next to "biped") are ignored
        if isinstance(value, Mapping):
            value = value.get("fitness")
        out[str(name)] = check_number(
            f"{where}: the optimum of {name!r}",
            value,
            minimum=0,
            open_minimum=True,
            maximum=1,
            rule="a number in (0, 1]",
        )
    return out


def _resolve_seconds(seconds, systems: Sequence[str], evals: int | None) -> dict[str, float | None]:
    if seconds is None:
        return {s: (None if evals is not None else paper_seconds(s)) for s in systems}
    if isinstance(seconds, Mapping):
        missing = [s for s in systems if s not in seconds]
        if missing:
            raise ValueError(f"no time budget for systems {missing}")
        return {s: float(seconds[s]) for s in systems}
    if isinstance(seconds, (int, float)):
        return {s: float(seconds) for s in systems}
    values = list(seconds)
    if len(values) == 1:
        return {s: float(values[0]) for s in systems}
    if len(values) != len(systems):
        raise ValueError(f"give one time budget or one per system ({len(systems)}), got {len(values)}")
    return {s: float(v) for s, v in zip(systems, values)}


def run_experiment(
    systems: Sequence[str] = ("biped", "manipulator", "quadcopter"),
    methods: Sequence[str] = ("ga", "mcts", "random", "nsga2"),
    runs: int = 5,
    seconds: float | Sequence[float] | Mapping[str, float] | None = None,
    evals: int | None = None,
    *,
    seed0: int = 0,
    optima: Mapping | str | os.PathLike | None = None,
    out: str | os.PathLike | None = None,
    workers: int | None = None,
    options: Mapping[str, dict] | None = None,
    on_run: Callable[[RunSpec, SearchResult], None] | None = None,
    backend: str = "local",
    address: str | None = None,
    oversubscribe: bool = False,
) -> ExperimentResult:
    """Run every method ``runs`` times on every system and tabulate (see the module docstring).

    Parameters
    ----------
    systems, methods : sequence of str
        Registered system names and :data:`~decomp_gym.agents.METHODS` names; unknown methods are
        rejected (``"mcts"`` is skipped silently only when no MCTS is registered and it came by default).
    runs : int
        Runs (seeds ``seed0 .. seed0 + runs - 1``) per system and method.
    seconds : float, sequence or mapping, optional
        Time budget: one for all systems, one per system, or by name. Default: the paper's
        (:data:`PAPER_SECONDS`; :data:`DEFAULT_SECONDS` for other systems), unless ``evals`` is given.
    evals : int, optional
        Unique-evaluation budget per run (with ``seconds``, whichever comes first).
    seed0 : int
        First seed.
    optima : mapping, path or "exhaustive", optional
        Certified optima, see :func:`load_optima`.
    out : path, optional
        Folder for the output files (none are written without it).
    workers : int, optional
        Processes; default all available cores; 1 runs in this process. Never more than the runs, nor than the
        available cores unless ``oversubscribe`` (time-budgeted searches that share a core each get less search).
    options : mapping, optional
        Per-method search options, e.g. ``{"ga": {"population": 100}}``.
    on_run : callable, optional
        Called with each finished run (a progress hook).
    backend : {"local", "ray"}
        A local process pool, or one Ray task per run (see :mod:`decomp_gym.parallel`); with the
        same seeds and an ``evals`` budget, both give the same runs.
    address : str, optional
        The Ray cluster's address; default ``RAY_ADDRESS``, else a local Ray started for the run.
    oversubscribe : bool
        Allow more local processes than available cores.

    Raises
    ------
    BackendError
        If ``backend="ray"`` and Ray is not installed or the address does not answer.
    decomp_gym.io.UnsavedResult
        If the runs finished but the files could not be written into ``out``: its ``save(folder)`` writes
        them elsewhere and its ``result`` is the :class:`ExperimentResult`. A run's own file that cannot be
        written as it finishes only warns.

    Returns
    -------
    ExperimentResult
    """
    from . import METHODS

    systems = list(systems)
    methods = list(methods)
    if not systems or not methods:
        raise ValueError("an experiment needs at least one system and one method")
    for s in systems:
        if s not in available_systems():
            raise ValueError(f"unknown system {s!r}; known: {available_systems()}")
    if methods == ["ga", "mcts", "random", "nsga2"] and "mcts" not in METHODS:
        methods.remove("mcts")
    for m in methods:
        if m not in METHODS:
            raise ValueError(f"unknown search method {m!r}; known: {sorted(METHODS)}")
    check_int("runs", runs, minimum=1)
    if workers is not None:
        check_int("workers", workers, minimum=1)
    check_backend(backend, address)
    options = {k: dict(v) for k, v in (options or {}).items()}
    unknown = sorted(set(options) - set(methods))
    if unknown:
        raise ValueError(f"options given for methods {unknown} that are not run")
    budgets = _resolve_seconds(seconds, systems, evals)
    for b in budgets.values():
        Budget(seconds=b, evals=evals)  # validates
    optimum = load_optima(optima, systems)
    specs = [
        RunSpec(s, m, seed0 + k, budgets[s], evals, options.get(m, {}))
        for s in systems
        for m in methods
        for k in range(runs)
    ]
    out_dir = None if out is None else str(out)
    if backend == "ray":
        done, interrupted = _execute_ray(specs, out_dir, workers, address, on_run)
    else:
        workers = pool_size(workers, len(specs), oversubscribe=oversubscribe)
        done, interrupted = _execute(specs, out_dir, workers, on_run)
    finished = [(specs[i], result) for i, result in sorted(done, key=lambda pair: pair[0])]
    rows = []
    for s in systems:
        for m in methods:
            results = [r for spec, r in finished if spec.system == s and spec.method == m]
            rows.append(MethodStats.of(s, m, results, optimum.get(s)))
    settings = {
        "systems": systems,
        "methods": methods,
        "runs": runs,
        "seed0": seed0,
        "seconds": budgets,
        "evals": evals,
        "options": options,
        "workers": workers or os.cpu_count(),
        "backend": backend,
    }
    experiment = ExperimentResult(
        tuple(rows),
        tuple(finished),
        {s: optimum[s] for s in systems if s in optimum},
        settings,
        interrupted or any(r.interrupted for _, r in finished),
    )
    if out_dir is not None:
        try:
            experiment.save(out_dir)
        except OSError as exc:  # the runs are done: let the caller save them elsewhere
            raise UnsavedResult(exc, experiment.save, experiment) from exc
    return experiment


def _execute(
    specs: list[RunSpec], out_dir: str | None, workers: int, on_run
) -> tuple[list[tuple[int, SearchResult]], bool]:
    """Run ``specs``; returns ``(index, result)`` pairs in completion order and whether Ctrl-C came."""
    done: list[tuple[int, SearchResult]] = []

    def record(index: int, result: SearchResult) -> None:
        done.append((index, result))
        if on_run is not None:
            on_run(specs[index], result)

    if workers == 1:
        try:
            for index, spec in enumerate(specs):
                result = run_one(spec, out_dir)
                record(index, result)
                if result.interrupted:
                    return done, True
        except KeyboardInterrupt:
            return done, True
        return done, False
    interrupted = False
    stop = multiprocessing.Event()
    pool = worker_pool(workers, _worker_init, (stop,))
    futures: dict[Future, int] = {pool.submit(_worker_run, spec, out_dir): i for i, spec in enumerate(specs)}
    pending = set(futures)

    def collect(fut: Future) -> None:
        result = fut.result()
        if result is not None:
            record(futures[fut], result)

    try:
        while pending:
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in finished:
                collect(fut)
    except KeyboardInterrupt:
        # Running searches stop (the same Ctrl-C, or the stop event) and return what they found;
        # queued ones are dropped.
        interrupted = True
        stop.set()
        for fut in pending:
            fut.cancel()
        for fut in pending:
            if not fut.cancelled():
                try:
                    collect(fut)
                except (Exception, KeyboardInterrupt):  # noqa: BLE001 - a run that died keeps no result
                    pass
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
    return done, interrupted


def _execute_ray(
    specs: list[RunSpec], out_dir: str | None, workers: int | None, address: str | None, on_run
) -> tuple[list[tuple[int, SearchResult]], bool]:
    """Run ``specs`` as Ray tasks; this process saves each finished run (the cluster's disks may be others)."""
    done: list[tuple[int, SearchResult]] = []
    jobs = map_blocks(run_one, specs, backend="ray", address=address, workers=workers, retries=3)
    try:
        with contextlib.closing(jobs):
            for index, result in jobs:
                if out_dir is not None:
                    _checkpoint(result, Path(out_dir) / "runs" / f"{specs[index].name}.json")
                done.append((index, result))
                if on_run is not None:
                    on_run(specs[index], result)
    except KeyboardInterrupt:
        return done, True  # the runs in flight are cancelled; what finished is kept
    return done, False
