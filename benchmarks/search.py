"""Search benchmark: GA, random sampling and NSGA-II on the paper's robots at a share of its budgets.

For each system and method, ``--seeds`` independent runs (in parallel, one per core) with
``--scale`` times the paper's time budget (default 10%: biped 30 s, manipulator 60 s, quadcopter
120 s). Prints, next to the paper's table II:

- the unique decompositions evaluated (mean over runs), the paper's figure for its full budget, and
  the ratio of ours to the paper's pro rata (``paper * scale``): a throughput ratio;
- the best ``F`` (mean), and, given ``--optima FILE`` (``{"biped": F_opt, ...}``), the share of runs
  that reach the certified optimum (``F <= F_opt * (1 + 1e-9)``).

The full benchmark takes over 15 minutes (3 systems x 3 methods x 5 seeds, 30-120 s each, on 2 cores);
shrink it for a check, e.g.::

    python benchmarks/search.py --systems biped --seeds 2 --seconds 10

Writes the experiment's files (``experiment.json``, ``table.md``, ``curves.png``) to ``--out``.
"""

from __future__ import annotations

import argparse
import sys
import time

from decomp_gym.agents.experiment import paper_seconds, run_experiment

PAPER_UNIQUE = {
    "ga": {"biped": 33785, "manipulator": 60135, "quadcopter": 169408},
    "mcts": {"biped": 21588, "manipulator": 19993, "quadcopter": 38306},
    "random": {"biped": 29625, "manipulator": 40295, "quadcopter": 75176},
}
"""Table II of the paper: unique decompositions found in 300 / 600 / 1200 s."""


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--systems", nargs="+", default=["biped", "manipulator", "quadcopter"])
    parser.add_argument("--methods", nargs="+", default=["ga", "random", "nsga2"])
    parser.add_argument("--seeds", type=int, default=5, help="runs per system and method (default 5)")
    parser.add_argument("--scale", type=float, default=0.1, help="share of the paper's budgets (default 0.1)")
    parser.add_argument(
        "--seconds",
        type=float,
        nargs="+",
        default=None,
        help="explicit budgets (one, or one per system); overrides --scale",
    )
    parser.add_argument("--optima", default=None, help='JSON {"biped": F_opt, ...} of certified optima')
    parser.add_argument("--out", default="benchmark_search", help="output folder (default benchmark_search)")
    parser.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
    args = parser.parse_args(argv)

    if args.seconds is not None:
        seconds = args.seconds
        scale = {
            s: (args.seconds[0] if len(args.seconds) == 1 else args.seconds[i]) / paper_seconds(s)
            for i, s in enumerate(args.systems)
        }
    else:
        seconds = {s: paper_seconds(s, args.scale) for s in args.systems}
        scale = {s: args.scale for s in args.systems}
    total = len(args.systems) * len(args.methods) * args.seeds
    print(f"{total} runs on {args.workers or 'all'} workers; budgets {seconds} s", file=sys.stderr)
    start = time.perf_counter()
    experiment = run_experiment(
        args.systems, args.methods, args.seeds, seconds, seed0=0, optima=args.optima, out=args.out, workers=args.workers
    )
    wall = time.perf_counter() - start

    print(f"search benchmark: {args.seeds} seeds, {wall:.0f} s wall clock")
    print(
        "| system | method | budget (s) | unique (ours) | paper (full budget) | ours / paper pro rata | best F (mean) | time to best (s) | hit optimum |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for row in experiment.rows:
        paper = PAPER_UNIQUE.get(row.method, {}).get(row.system)
        budget = experiment.settings["seconds"][row.system]
        ratio = f"{row.unique[0] / (paper * scale[row.system]):.2f}" if paper else "-"
        hit = "-" if row.hit_share is None else f"{row.hit_share:.0%} ({round(row.hit_share * row.runs)}/{row.runs})"
        paper_text = f"{paper:,}" if paper else "-"
        print(
            f"| {row.system} | {row.method} | {budget:g} | {row.unique[0]:,.0f} ± {row.unique[1]:,.0f} | {paper_text} | {ratio} | {row.fitness[0]:.4g} | {row.time_to_best[0]:.3g} | {hit} |"
        )
    print(f"\nfiles in {args.out}/ (experiment.json, table.md, curves.png)")
    return 130 if experiment.interrupted else 0


if __name__ == "__main__":
    sys.exit(main())
