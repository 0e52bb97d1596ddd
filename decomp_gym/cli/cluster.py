"""The ``merge`` and ``solve-batch`` sub-commands of ``decomp-gym``: work spread over a cluster or a scheduler.

``decomp-gym merge PART.json ... --out ALL.json [--system SYSTEM]``
    Combine the ``k`` shards of an exhaustive search (``exhaustive --shard i/k --out part_i.json``) into
    the one-run result: the same certified top trees and Pareto set. The system is the registered one
    the parts name, or ``--system`` (which may be ``module:attribute``): a file never causes an import.
``decomp-gym solve-batch SYSTEM TREES.txt --out DIR [--backend local|ray] [--address ADDR]``
    The DP policies of several decompositions (one per line of ``TREES.txt``), one job per tree,
    saved as ``DIR/tree_NNN.npz`` with ``DIR/summary.json``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .._echo import echo, echo_path
from .._workers import pool_size
from ..fileformat import format_tag
from .common import (
    add_backend_arguments,
    add_workers_arguments,
    confirm_dp,
    json_text,
    load_system,
    output_path,
    print_exhaustive,
    read_tree_lines,
    save_or_fallback,
    seed,
    workers_used,
)
from .synthesis import add_dp_arguments, solve_options

__all__ = ["add_merge_parser", "add_solve_batch_parser", "cmd_merge", "cmd_solve_batch"]

_FORMATTER = argparse.RawDescriptionHelpFormatter


def add_merge_parser(sub) -> argparse.ArgumentParser:
    """Add ``merge PARTS... --out FILE`` to the sub-command action ``sub``."""
    p = sub.add_parser(
        "merge",
        help="combine the shards of an exhaustive search into one result",
        description="Combine the k parts of `decomp-gym exhaustive SYSTEM --shard i/k --out part_i.json` into the result\n"
        "of one run. Refuses parts of different systems or settings, and missing, repeated or unfinished shards.\n"
        "The system is the registered one the parts name, or --system (which may be module:attribute): a part file\n"
        "never causes an import.\n\n"
        "example:\n  decomp-gym merge part_*.json --out quadcopter.json",
        formatter_class=_FORMATTER,
    )
    p.add_argument("parts", nargs="+", metavar="PART.json", help="the shards' result files")
    p.add_argument(
        "--system",
        default=None,
        help="the parts' system: a registered name, or module:attribute (imported). By default the registered "
        "system the parts name; a part file never causes an import",
    )
    p.add_argument("--out", required=True, help="the merged result file (written atomically)")
    p.add_argument("--json", action="store_true", help="print the merged result as JSON")
    p.set_defaults(handler=cmd_merge)
    return p


def cmd_merge(args: argparse.Namespace) -> int:
    """Handler of ``merge``."""
    from .. import exhaustive_search as ex
    from ..datafiles import read_json_file
    from ..io import write_json_atomic
    from ..systems import registered_system

    out = output_path(args.out)
    parts = []
    for path in args.parts:
        parts.append((path, read_json_file(path, "part file")))
    if args.system is not None:
        system = load_system(args.system)
    else:
        names = [data.get("system") if isinstance(data, dict) else None for _, data in parts]
        if any(name != names[0] for name in names):
            raise ValueError(f"the parts are of different systems: {echo(sorted(set(map(str, names))))}")
        system = registered_system(
            names[0],
            f"part file {echo_path(parts[0][0])}",
            "pass --system SYSTEM (a registered name, or module:attribute to import)",
        )
    merged = ex.merge([ex.from_file(data, system, echo_path(path)) for path, data in parts], system)
    save_or_fallback(out, lambda path: write_json_atomic(path, ex.to_file(merged)), "merged result")
    print_exhaustive(system, merged, args.json)
    return 0


def add_solve_batch_parser(sub) -> argparse.ArgumentParser:
    """Add ``solve-batch SYSTEM TREES --out DIR`` to the sub-command action ``sub``."""
    p = sub.add_parser(
        "solve-batch",
        help="compute several decompositions' DP policies, one job per tree (local or Ray)",
        description="Solve every decomposition in TREES (one per line: JSON or the paper's notation; blank lines skipped)\n"
        "by dynamic programming, one job per tree, on local processes or a Ray cluster. Each policy equals\n"
        "`decomp-gym solve` of that tree with the same seed and settings. Writes DIR/tree_NNN.npz as each finishes\n"
        "and DIR/summary.json at the end; Ctrl-C keeps the finished ones.\n\n"
        "example:\n  decomp-gym solve-batch biped shortlist.txt --out policies --backend ray --address head:6379",
        formatter_class=_FORMATTER,
    )
    p.add_argument("system")
    p.add_argument("trees", metavar="TREES", help="file with one decomposition per line")
    p.add_argument("--out", required=True, metavar="DIR", help="folder for the policy files and summary.json")
    p.add_argument("--seed", type=seed, default=0, help="random seed of every solve (default: 0)")
    add_dp_arguments(p)
    add_workers_arguments(p, "trees")
    add_backend_arguments(p, "solves")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(handler=cmd_solve_batch, array_backend=None, device=None)  # the sweeps run on numpy
    return p


def cmd_solve_batch(args: argparse.Namespace) -> int:
    """Handler of ``solve-batch``."""
    from ..io import write_json_atomic
    from ..solve_batch import solve_batch

    out = output_path(args.out, "dir")
    system = load_system(args.system)
    path = Path(args.trees)
    trees = read_tree_lines(system, path, "trees file")
    if not trees:
        raise ValueError(f"{path} holds no decomposition")
    options = solve_options(args, system)
    workers = args.workers
    if args.engine == "local":
        workers = pool_size(args.workers, len(trees), oversubscribe=args.oversubscribe)
        confirm_dp(args, system, trees, options, workers=workers)
        workers = workers_used(args, len(trees), "trees")
    written: set[int] = set()  # the policies saved in out as they finished
    unsaved: list[OSError] = []

    def name(index: int) -> str:
        return f"tree_{index + 1:03d}.npz"

    def save(index: int, policy) -> None:
        try:
            policy.save(out / name(index))
        except OSError as exc:  # kept in memory; written with the summary, or to the fallback folder
            if not unsaved:
                print(f"decomp-gym: warning: cannot write {out / name(index)} ({exc.strerror or exc})", file=sys.stderr)
            unsaved.append(exc)
            return
        written.add(index)
        print(f"  {index + 1}/{len(trees)} {policy.seconds:.2f} s -> {out / name(index)}", file=sys.stderr)

    policies = solve_batch(
        system,
        trees,
        seed=args.seed,
        backend=args.engine,
        address=args.address,
        workers=workers,
        oversubscribe=args.oversubscribe,
        on_policy=save,
        **options,
    )

    def summary_in(folder: Path) -> dict:
        rows = [
            {
                "index": i + 1,
                "tree": tree.notation(system),
                "policy": str(folder / name(i)),
                "seconds": policy.seconds,
                "parameters": policy.num_parameters,
            }
            for i, (tree, policy) in enumerate(zip(trees, policies))
            if policy is not None
        ]
        return {
            **format_tag("solve_batch_summary", 1),
            "system": system.name,
            "seed": args.seed,
            "backend": args.engine,
            "trees": len(trees),
            "solved": len(rows),
            "policies": rows,
        }

    def write_all(folder: Path) -> None:  # what is not in folder yet, then the summary
        folder.mkdir(parents=True, exist_ok=True)
        for i, policy in enumerate(policies):
            if policy is not None and not (folder == out and i in written):
                policy.save(folder / name(i))
        write_json_atomic(folder / "summary.json", summary_in(folder))

    existed = (out / "summary.json").is_file()
    folder = save_or_fallback(out, write_all, "policies", replaced=existed and out / "summary.json")
    summary = summary_in(folder)
    rows = summary["policies"]
    if args.json:
        print(json_text(summary))
    else:
        for row in rows:
            print(f"{row['index']:3d}. {row['seconds']:8.2f} s  {row['parameters']:>10,} parameters  {row['tree']}")
    if len(rows) < len(trees):
        print(
            f"decomp-gym: interrupted; {len(rows)} of {len(trees)} policies solved and saved in {out}", file=sys.stderr
        )
        return 130
    return 0
