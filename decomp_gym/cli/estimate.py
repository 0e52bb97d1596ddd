"""The ``count``, ``estimate`` and ``exhaustive`` sub-commands of ``decomp-gym``."""

from __future__ import annotations

import argparse
import math
import sys

from .. import combinatorics
from .._workers import available_cores, pool_size
from .common import (
    CliError,
    add_backend_arguments,
    add_workers_arguments,
    add_yes_argument,
    confirm_long,
    duration,
    json_text,
    load_system,
    output_path,
    print_exhaustive,
    read_tree,
    read_tree_lines,
    save_or_fallback,
    shard,
    workers_used,
)

__all__ = ["count_seconds", "add_estimate_parsers", "LONG_RUN_TREES"]


def count_seconds(n: int, m: int) -> float:
    """Projected seconds of ``count n m``: the ``m**3 / 6`` big-integer powers of the sum (each about
    ``(n + m) log2 m`` bits long) and the decimal conversion of its ``n log10 m`` digits, quadratic in
    Python before 3.12 (fitted on this project's machine: 3 s for 300,000 digits, 30 s for ``count 10 300``)."""
    bits = (n + m) * math.log2(max(m, 2))
    digits = n * math.log10(max(m, 2))
    return 2e-7 * m**3 / 6 * max(1.0, bits / 64) + 3e-11 * digits**2


def _cmd_count(args: argparse.Namespace) -> int:
    digits = max(args.n, 0) * math.log10(max(args.m, 2))
    confirm_long(count_seconds(args.n, args.m), f"N({args.n}, {args.m}) has about {digits:,.0f} digits", args.yes)
    value = combinatorics.count(args.n, args.m)
    limit = sys.get_int_max_str_digits()
    sys.set_int_max_str_digits(0)  # Python prints at most 4,300 digits unless told
    try:
        print(value)
    finally:
        sys.set_int_max_str_digits(limit)
    return 0


def _estimate_object(system, tree, estimate) -> dict:
    return {**estimate.as_dict(), "tree": tree.notation(system)}


def _print_estimate(system, tree, estimate, as_json: bool) -> None:
    from ..estimate.display import err_text

    if as_json:
        print(json_text(_estimate_object(system, tree, estimate)))
        return
    err = err_text(estimate.err_lqr, estimate.floor, 6, long=True)
    print(f"{tree.notation(system)}\n  err_lqr = {err}   F_comp = {estimate.f_comp:.6g}   F = {estimate.fitness:.6g}")


def _cmd_estimate(args: argparse.Namespace) -> int:
    from ..estimate import Evaluator

    system = load_system(args.system)
    evaluator = Evaluator(system)
    if args.batch is not None:
        if args.tree is not None:
            raise CliError("give either TREE or --batch FILE, not both")
        trees = read_tree_lines(system, args.batch, "batch file")
        for tree, estimate in zip(trees, evaluator.evaluate(trees)):
            _print_estimate(system, tree, estimate, args.json)
        return 0
    if args.tree is None:
        raise CliError("give a TREE (JSON, a JSON file or paper notation) or --batch FILE.jsonl")
    tree = read_tree(system, args.tree)
    _print_estimate(system, tree, evaluator(tree), args.json)
    return 0


LONG_RUN_TREES = 10**7
"""``exhaustive`` says how long it will take above this many trees."""


def _checkpoint(out, system):
    """The periodic save of a partial result (a resumable file): a failed write warns once and the run goes on."""
    if out is None:
        return None
    from .. import exhaustive_search as ex
    from ..io import write_json_atomic

    warned = []

    def save(result) -> None:
        try:
            write_json_atomic(out, ex.to_file(result))
        except OSError as exc:
            if not warned:
                warned.append(exc)
                print(
                    f"decomp-gym: warning: cannot write the checkpoint {out} ({exc.strerror or exc}); the run goes on",
                    file=sys.stderr,
                )

    return save


def _cmd_exhaustive(args: argparse.Namespace) -> int:
    from .. import exhaustive_search as ex
    from ..io import write_json_atomic
    from ..progress import progress_bar

    out = None if args.out is None else output_path(args.out)
    system = load_system(args.system)
    if args.top < 1:
        raise CliError(f"--top must be >= 1, got {args.top}")
    if args.resume and out is None:
        raise CliError("--resume continues the run saved in --out; give --out FILE")
    tasks = ex.plan(system)
    wanted = range(len(tasks)) if args.shard is None else ex.shard_indices(tasks, args.shard)
    total = sum(tasks[i][3] for i in wanted)
    existed = out is not None and out.is_file()
    resume = ex.load(out, system) if args.resume and existed else None
    todo = sum(tasks[i][3] for i in wanted if resume is None or i not in resume.blocks)
    blocks = sum(1 for i in wanted if resume is None or i not in resume.blocks)
    if args.engine == "local":
        cores = pool_size(args.workers, blocks, oversubscribe=args.oversubscribe)
    else:
        cores = args.workers or available_cores()
    projected = todo / ex.TREES_PER_SECOND / cores
    if args.engine == "local":  # a cluster's size is not known here
        confirm_long(
            projected,
            f"exhaustive search of {system.name}: {todo:,} trees on {cores} core(s)",
            args.yes,
            " (or split it with --shard i/k, or run it on a cluster with --backend ray)",
        )
        cores = workers_used(args, blocks, "blocks")
    if todo > LONG_RUN_TREES and not args.quiet:
        print(
            f"decomp-gym: {todo:,} trees, about {duration(projected)} on {cores} core(s); "
            "Ctrl-C or SIGTERM keeps the best so far",
            file=sys.stderr,
        )
    with progress_bar(total, f"exhaustive {system.name}", unit="tree", enabled=not args.quiet) as bar:
        result = ex.exhaustive(
            system,
            top=args.top,
            workers=cores if args.engine == "local" else args.workers,
            oversubscribe=args.oversubscribe,
            progress=lambda done, _: bar.update_to(done),
            checkpoint=_checkpoint(out, system),
            backend=args.engine,
            address=args.address,
            shard=args.shard,
            resume=resume,
            max_trees=None,  # the size was confirmed above
        )
    if out is not None:
        save_or_fallback(
            out, lambda path: write_json_atomic(path, ex.to_file(result)), "exhaustive result", replaced=existed
        )
    print_exhaustive(system, result, args.json)
    return 0 if result.complete else 130


def add_estimate_parsers(sub) -> None:
    """Add ``count``, ``estimate`` and ``exhaustive`` to the sub-command action ``sub``."""
    p = sub.add_parser(
        "count",
        help="print N(n, m), the number of decompositions",
        description="Print N(n, m) exactly.\n\nexample: decomp-gym count 10 4",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("n", type=int, help="number of states")
    p.add_argument("m", type=int, help="number of inputs")
    add_yes_argument(p, "the count")
    p.set_defaults(handler=_cmd_count)

    p = sub.add_parser(
        "estimate",
        help="score a decomposition: err_lqr, F_comp and F",
        description="Score a decomposition with the LQR value-error estimate.\n\nexamples:\n"
        "  decomp-gym estimate biped '[pi_{tau_r}(theta, dtheta), pi_{tau_l}(l_r), pi_{F_r}(l_r, dz, pi_{tau_l}), pi_{F_l}(alpha_r, dx)]' --json\n"
        "  decomp-gym estimate quadcopter tree.json\n  decomp-gym estimate biped --batch trees.jsonl --json",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("system", help="biped, manipulator, quadcopter, cartpole, ...")
    p.add_argument("tree", nargs="?", help="JSON text, a JSON file, or paper notation")
    p.add_argument("--batch", metavar="FILE.jsonl", help="score one tree per line, printing one result per line")
    p.add_argument("--json", action="store_true", help="print JSON objects")
    p.set_defaults(handler=_cmd_estimate)

    p = sub.add_parser(
        "exhaustive",
        help="score every decomposition and certify the optimum",
        description="Score every decomposition across all cores, or on a Ray cluster; print the best and the Pareto set size.\n"
        "Ctrl-C stops and keeps what was found; --resume continues it. --shard i/k scores a deterministic 1/k of the\n"
        "blocks (e.g. one Slurm array task each); `decomp-gym merge` combines the k parts.\n\nexamples:\n"
        "  decomp-gym exhaustive biped --top 5 --out biped_exhaustive.json\n"
        "  decomp-gym exhaustive quadcopter --backend ray --address head:6379 --out quad.json --resume\n"
        "  decomp-gym exhaustive quadcopter --shard 3/8 --out part_3.json",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("system")
    p.add_argument("--top", type=int, default=10, help="how many best trees to keep (default 10)")
    p.add_argument("--out", help="write the result JSON here (atomically, also during the run: a checkpoint)")
    add_workers_arguments(p, "blocks")
    add_backend_arguments(p, "blocks")
    p.add_argument("--shard", type=shard, default=None, metavar="I/K", help="score only shard I of K of the blocks")
    p.add_argument(
        "--resume", action="store_true", help="keep the finished blocks saved in --out and score only the rest"
    )
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_yes_argument(p, "a search")
    p.set_defaults(handler=_cmd_exhaustive)
