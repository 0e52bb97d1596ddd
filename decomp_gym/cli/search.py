"""The ``search`` and ``experiment`` sub-commands of ``decomp-gym``.

``decomp-gym search SYSTEM --method ga|random|nsga2|mcts [--seconds S] [--evals N] [--seed K] [--out FILE] [--json] [--top K]``
    Runs one search and prints its best decompositions in the paper's notation with ``F``, ``err_lqr``
    and ``F_comp`` (NSGA-II: its Pareto front, sorted by ``F_err``). Without ``--seconds`` and
    ``--evals`` the budget is 10% of the paper's (biped 30 s, manipulator 60 s, quadcopter 120 s;
    other systems 1 s). With both, the search stops at whichever comes first. ``--json`` prints
    ``{"method", "system", "seed", "seconds", "unique", "interrupted", "best": [{"tree", "tree_json",
    "err_lqr", "f_comp", "f_err", "fitness"}, ...]}``; ``--out`` writes the whole result (every kept tree, the
    best-so-far curve and the settings), atomically, loadable with ``SearchResult.load``. A progress
    bar goes to stderr (progress lines when it is not a terminal; ``--no-progress`` hides it); a time
    budget over 10 minutes needs ``--yes``. Ctrl-C stops the search, saves and prints what it found,
    and exits with 130.

``decomp-gym experiment [--systems ...] [--methods ...] [--runs 5] [--seconds S ...] [--evals N] [--scale F] [--optima FILE|exhaustive] [--out DIR] [--workers N] [--backend local|ray] [--address ADDR]``
    The paper's table II (see :mod:`decomp_gym.agents.experiment`): prints the Markdown table and
    writes ``experiment.json``, ``table.md``, ``curves.png`` and ``runs/*.json`` into ``DIR``.

User errors raise ``ValueError``/``TypeError`` (one line and exit status 2 through ``cli.main``).
"""

from __future__ import annotations

import argparse
import sys

from .._workers import pool_size
from .common import (
    add_backend_arguments,
    add_run_arguments,
    add_workers_arguments,
    add_yes_argument,
    confirm_long,
    json_text,
    load_system,
    output_path,
    save_or_fallback,
    tree_table,
    unsaved_to_fallback,
    workers_used,
)
from .common import option as _option
from .common import options as _options
from .common import positive_float as _positive_float
from .common import positive_int as _positive_int
from .common import seed as _seed

__all__ = [
    "OTHER_DEFAULT_SECONDS",
    "SEARCH_DEFAULT_SCALE",
    "add_experiment_parser",
    "add_search_parser",
    "cmd_experiment",
    "cmd_search",
    "default_search_seconds",
]

SEARCH_DEFAULT_SCALE = 0.1
"""Share of the paper's budget a search gets when no budget is given."""

OTHER_DEFAULT_SECONDS = 1.0
"""Default ``search`` budget for systems the paper did not run (10% of the experiment's 10 s)."""


def default_search_seconds(system: str) -> float:
    """The ``search`` command's default budget: 10% of the paper's (1 s for other systems)."""
    from decomp_gym.agents.experiment import PAPER_SECONDS

    return SEARCH_DEFAULT_SCALE * PAPER_SECONDS[system] if system in PAPER_SECONDS else OTHER_DEFAULT_SECONDS


def add_search_parser(sub) -> argparse.ArgumentParser:
    """Add ``search`` to the sub-command action ``sub``; returns its parser."""
    p = sub.add_parser(
        "search",
        help="search decompositions with GA, random sampling, NSGA-II or MCTS",
        description=(
            "decomp-gym search SYSTEM --method ga|random|nsga2|mcts [--seconds S] [--evals N] [--seed K] [--out FILE] [--json] [--top K]\n"
            "Runs one search and prints its best decompositions in the paper's notation with F, err_lqr\n"
            "and F_comp (NSGA-II: its Pareto front, sorted by F_err). Without --seconds and\n"
            "--evals the budget is 10% of the paper's (biped 30 s, manipulator 60 s, quadcopter 120 s;\n"
            "other systems 1 s). With both, the search stops at whichever comes first. --json prints\n"
            '{"method", "system", "seed", "seconds", "unique", "interrupted", "best": [{"tree", "tree_json",\n'
            '"err_lqr", "f_comp", "f_err", "fitness"}, ...]}; --out writes the whole result (every kept tree, the\n'
            "best-so-far curve and the settings), atomically, loadable with SearchResult.load. A progress\n"
            "bar goes to stderr (progress lines when it is not a terminal; --no-progress hides it); a time\n"
            "budget over 10 minutes needs --yes. Ctrl-C stops the search, saves and prints what it found,\n"
            "and exits with 130."
        )
        + "\n\nexamples:\n  decomp-gym search biped --method ga --seconds 30\n  decomp-gym search cartpole --method nsga2 --evals 40 --seed 1 --json",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_run_arguments(p, "system")
    p.add_argument("--method", default="ga", help="search method: ga, random, nsga2 or mcts (default ga)")
    p.add_argument("--seconds", type=_positive_float, default=None, help="wall-clock budget in seconds")
    p.add_argument(
        "--evals", type=_positive_int, default=None, help="budget of unique evaluations (deterministic with --seed)"
    )
    add_run_arguments(
        p,
        *("seed", "out", "json", "top", "option", "no-progress"),
        out={"help": "write the result (with the best-so-far curve) as JSON"},
        top={"help": "how many trees to print (default 5; NSGA-II: the whole front)"},
        option={"help": "a method setting, e.g. -o population=100 (repeatable)"},
    )
    add_yes_argument(p, "a search")
    p.set_defaults(handler=cmd_search)
    return p


def cmd_search(args: argparse.Namespace) -> int:
    """Handler of ``search``."""
    from decomp_gym.agents import get_method, tqdm_progress
    from decomp_gym.agents.result import Budget

    out = None if args.out is None else output_path(args.out)
    system = load_system(args.system)
    search = get_method(args.method)
    seconds = args.seconds
    if seconds is None and args.evals is None:
        seconds = default_search_seconds(args.system)
    budget = Budget(seconds=seconds, evals=args.evals)
    if seconds is not None:  # an evaluation budget alone has no time to project
        confirm_long(seconds, f"a {args.method} search of {system.name} for {seconds:g} s", args.yes)
    shown = args.top if args.top is not None else (None if args.method == "nsga2" else 5)
    keep = max(10, shown or 0)
    with tqdm_progress(desc=f"{args.method} {args.system}", disable=bool(args.no_progress)) as hook:
        result = search(system, budget, seed=args.seed, top=keep, progress=hook, **_options(args.option))
    if out is not None:
        save_or_fallback(out, result.save, "search result")
    best = list(result.best if shown is None else result.best[:shown])
    if args.json:
        summary = result.summary()
        summary["best"] = [b.as_dict() for b in best]
        print(json_text(summary, indent=1))
    else:
        print(_table(result, best))
    if result.interrupted:
        print(
            f"decomp-gym: search interrupted; kept what it found{' in ' + str(args.out) if args.out else ''}",
            file=sys.stderr,
        )
        return 130
    return 0


def _table(result, best) -> str:
    head = f"{result.method} on {result.system}, seed {result.seed}: {result.unique:,} unique decompositions in {result.seconds:.1f} s"
    if result.interrupted:
        head += " (interrupted)"
    title = (
        "Pareto front over (F_err, F_comp), sorted by F_err:" if result.method == "nsga2" else "best decompositions:"
    )
    return "\n".join([head, title, *tree_table(best)])


def add_experiment_parser(sub) -> argparse.ArgumentParser:
    """Add ``experiment`` to the sub-command action ``sub``; returns its parser."""
    p = sub.add_parser(
        "experiment",
        help="the paper's table II: every method, several runs per system, in parallel",
        description=(
            "decomp-gym experiment [--systems ...] [--methods ...] [--runs 5] [--seconds S ...] [--evals N] [--scale F] [--optima FILE|exhaustive] [--out DIR] [--workers N] [--backend local|ray] [--address ADDR]\n"
            "The paper's table II (see decomp_gym.agents.experiment): prints the Markdown table and\n"
            "writes experiment.json, table.md, curves.png and runs/*.json into DIR."
        )
        + "\n\nexample:\n  decomp-gym experiment --systems biped --methods ga random --runs 5 --scale 0.1 --optima optima.json",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--systems",
        nargs="+",
        default=["biped", "manipulator", "quadcopter"],
        help="systems (default: the paper's three)",
    )
    p.add_argument("--methods", nargs="+", default=None, help="methods (default: ga mcts random nsga2)")
    p.add_argument("--runs", type=_positive_int, default=5, help="runs (seeds) per system and method (default 5)")
    p.add_argument(
        "--seconds",
        type=_positive_float,
        nargs="+",
        default=None,
        help="time budget: one for all systems or one per system (default: the paper's, times --scale)",
    )
    p.add_argument(
        "--scale", type=_positive_float, default=1.0, help="factor on the paper's default budgets (default 1)"
    )
    p.add_argument("--evals", type=_positive_int, default=None, help="budget of unique evaluations per run")
    p.add_argument("--seed0", type=_seed, default=0, help="first seed (default 0)")
    p.add_argument(
        "--optima", default=None, metavar="FILE", help='JSON {"biped": F_opt, ...} of certified optima, or "exhaustive"'
    )
    p.add_argument(
        "--out", default="experiment_results", metavar="DIR", help="output folder (default experiment_results)"
    )
    add_workers_arguments(p, "runs")
    add_backend_arguments(p, "runs")
    p.add_argument(
        "--option",
        "-o",
        type=_experiment_option,
        action="append",
        metavar="METHOD.KEY=VALUE",
        help="a method setting, e.g. -o ga.population=100 (repeatable)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    add_yes_argument(p, "the runs")
    p.set_defaults(handler=cmd_experiment)
    return p


def _experiment_option(text: str) -> tuple[str, str, object]:
    key, value = _option(text)
    method, dot, name = key.partition(".")
    if not dot or not method or not name:
        raise argparse.ArgumentTypeError(f"expected METHOD.KEY=VALUE, got {text!r}")
    return method, name, value


def cmd_experiment(args: argparse.Namespace) -> int:
    """Handler of ``experiment``."""
    from decomp_gym.agents.experiment import paper_seconds, run_experiment

    from ..progress import progress_bar

    out = output_path(args.out, "dir")
    existed = (out / "experiment.json").is_file()
    methods = args.methods if args.methods is not None else ["ga", "mcts", "random", "nsga2"]
    seconds = args.seconds
    if seconds is None and args.evals is None:
        seconds = {s: paper_seconds(s, args.scale) for s in args.systems}
    options: dict[str, dict] = {}
    for method, name, value in args.option or []:
        options.setdefault(method, {})[name] = value
    total = len(args.systems) * len(methods) * args.runs
    if args.engine == "local" and seconds is not None:  # an evaluation budget alone has no time to project
        per_run = list(seconds.values()) if isinstance(seconds, dict) else seconds * (len(args.systems) // len(seconds))
        workers = pool_size(args.workers, total, oversubscribe=args.oversubscribe)
        projected = sum(per_run[: len(args.systems)]) * len(methods) * args.runs / workers
        confirm_long(projected, f"the experiment's {total} runs on {workers} core(s)", args.yes, " (or lower --scale)")
    workers = workers_used(args, total, "runs") if args.engine == "local" else args.workers
    with progress_bar(total, "experiment runs", "run", not args.no_progress, leave=True, unit_scale=False) as bar:
        experiment = unsaved_to_fallback(
            out,
            "experiment",
            run_experiment,
            args.systems,
            methods,
            args.runs,
            seconds,
            args.evals,
            seed0=args.seed0,
            optima=args.optima,
            out=args.out,
            workers=workers,
            options=options,
            on_run=lambda spec, result: bar.update(1),
            backend=args.engine,
            address=args.address,
            oversubscribe=args.oversubscribe,
        )
    if existed:
        print(f"decomp-gym: replaced {out / 'experiment.json'}", file=sys.stderr)
    print(experiment.markdown(), end="")
    print(f"wrote {args.out}/experiment.json, table.md, curves.png", file=sys.stderr)
    if experiment.interrupted:
        print("decomp-gym: experiment interrupted; the table holds the runs that finished", file=sys.stderr)
        return 130
    return 0
