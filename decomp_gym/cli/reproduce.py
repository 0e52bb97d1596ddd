"""The ``reproduce`` sub-command of ``decomp-gym``: the paper's results as a Markdown report.

``decomp-gym reproduce [--quick] [--out DIR] [--seed K]``
    Regenerates Fig. 2 (the decomposition counts), the certified optima, table II (every search method,
    several runs per system), tables III-V (the best decompositions, with the paper's trees scored by our
    estimator), the DP policy compute times and the closed-loop figures into DIR/report.md with PNGs
    (see :mod:`decomp_gym.report`). ``--quick`` uses short budgets and coarse grids (under 10 minutes on
    two cores); the full run uses the paper's budgets (300/600/1200 s, 5 runs) and certifies the
    manipulator's optimum too (hours). report.md is rewritten after every section, so Ctrl-C keeps the
    finished ones (exit status 130); a failing section is reported in the file.

User errors raise ``ValueError`` (one line and exit status 2 through ``cli.main``).
"""

from __future__ import annotations

import argparse
import os
import sys

from .common import add_yes_argument, confirm_long, output_path, unsaved_to_fallback
from .common import positive_float as _positive_float
from .common import positive_int as _positive_int
from .common import seed as _seed

__all__ = ["add_reproduce_parser", "cmd_reproduce"]


def add_reproduce_parser(sub) -> argparse.ArgumentParser:
    """Add ``reproduce`` to the sub-command action ``sub``; returns its parser."""
    p = sub.add_parser(
        "reproduce",
        help="regenerate the paper's figures and tables into a Markdown report",
        description=(
            "decomp-gym reproduce [--quick] [--out DIR] [--seed K]\n"
            "Regenerates Fig. 2 (the decomposition counts), the certified optima, table II (every search method,\n"
            "several runs per system), tables III-V (the best decompositions, with the paper's trees scored by our\n"
            "estimator), the DP policy compute times and the closed-loop figures into DIR/report.md with PNGs\n"
            "(see decomp_gym.report). --quick uses short budgets and coarse grids (under 10 minutes on\n"
            "two cores); the full run uses the paper's budgets (300/600/1200 s, 5 runs) and certifies the\n"
            "manipulator's optimum too (hours). report.md is rewritten after every section, so Ctrl-C keeps the\n"
            "finished ones (exit status 130); a failing section is reported in the file."
        )
        + "\n\nexamples:\n  decomp-gym reproduce --quick --out repro_quick\n  decomp-gym reproduce --out repro_full --seed 1",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--quick", action="store_true", help="short budgets and coarse grids (minutes, not hours)")
    p.add_argument(
        "--out", default="reproduce_results", metavar="DIR", help="output folder (default reproduce_results)"
    )
    p.add_argument("--seed", type=_seed, default=0, help="first seed of every random choice (default 0)")
    p.add_argument("--quiet", action="store_true", help="no progress messages on stderr")
    add_yes_argument(p, "the full run (not --quick)")
    g = p.add_argument_group("partial runs (smaller reports, e.g. for tests)")
    g.add_argument(
        "--systems",
        nargs="+",
        default=None,
        help="systems of the search sections (default: cartpole biped manipulator quadcopter)",
    )
    g.add_argument("--methods", nargs="+", default=None, help="search methods (default: ga mcts random nsga2)")
    g.add_argument(
        "--runs", type=_positive_int, default=None, help="runs per system and method (default 2 with --quick, else 5)"
    )
    g.add_argument(
        "--seconds",
        type=_positive_float,
        default=None,
        help="search budget per run, all systems (default: by mode and system)",
    )
    g.add_argument(
        "--workers", type=_positive_int, default=None, help="processes for the searches (default: all cores)"
    )
    g.add_argument("--skip-exhaustive", action="store_true", help="no exhaustive search (no certified optima)")
    g.add_argument("--skip-dp", action="store_true", help="no policy compute times")
    g.add_argument("--skip-closedloop", action="store_true", help="no closed-loop figures")
    g.add_argument(
        "--biped-optimal",
        metavar="FILE",
        default=None,
        help="a solved joint biped policy ('decomp-gym solve biped joint') for Fig. 3, instead of solving it "
        "(hours on the paper's grid)",
    )
    p.set_defaults(handler=cmd_reproduce)
    return p


def cmd_reproduce(args: argparse.Namespace) -> int:
    """Handler of ``reproduce``."""
    from ..report import Config, reproduce

    out = output_path(args.out, "dir")
    existed = (out / "report.md").is_file()
    config = Config.make(
        args.out,
        args.quick,
        seed=args.seed,
        systems=args.systems,
        methods=args.methods,
        runs=args.runs,
        seconds=args.seconds,
        workers=args.workers,
        dp=not args.skip_dp,
        closed_loop=not args.skip_closedloop,
        exhaustive=not args.skip_exhaustive,
        progress=not args.quiet,
        biped_optimal=args.biped_optimal,
    )
    if not config.quick:  # --quick is minutes by design
        workers = config.workers or os.cpu_count() or 1
        runs = sum(config.seconds.values()) * config.runs * len(config.search_methods())
        what = f"the full reproduce's searches alone, on {workers} core(s)"
        confirm_long(runs / workers, what, args.yes, " (or --quick)")
    try:
        path = unsaved_to_fallback(out, "report", reproduce, config)
    except KeyboardInterrupt:
        print(f"decomp-gym: interrupted; the finished sections are in {config.out / 'report.md'}", file=sys.stderr)
        return 130
    if existed:
        print(f"decomp-gym: replaced {path}", file=sys.stderr)
    print(path)
    return 0
