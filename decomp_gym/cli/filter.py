"""The ``filter`` and ``pick`` sub-commands of ``decomp-gym``.

``decomp-gym filter SYSTEM --from FILE [--top K] --estimate closed-loop|ddp [--starts N] [--seconds T] [--seed K] ...``
    Re-ranks a shortlist by a second-stage estimate (docs/spec.md section 7) that sees ``lims`` and the
    nonlinear model: ``err_cl`` (closed-loop LQR: 64 starts x 4 s) or ``err_ddp`` (box-constrained DDP: 16
    starts x 4 s, at most 50 iLQR iterations per problem; where the DDP step is under 4 ms, so that a 4 s
    horizon takes more than 1,000 steps, as on the manipulator and the biped, 4 starts x 2 s and 10
    iterations). The settings used and a projection go to stderr first; work projected beyond 10 minutes
    needs ``--yes``, and a progress bar follows it on stderr. FILE is a
    result of ``search``, ``exhaustive`` (its top list) or ``filter``, or a JSON-lines file of trees
    (one per line, as ``estimate --batch`` reads); ``--top K`` keeps its first K trees. Prints
    ``err_lqr``, the new estimate, the success rate and the rank change per tree; ``--json`` prints
    ``{"system", "estimate", "settings", "trees": [{"tree", "err_lqr", "estimate", "success_rate", "rank", ...}]}``
    sorted by the new rank. ``--out`` writes that object with the best tree's JSON under ``"tree"``,
    so ``solve`` and ``show`` accept the file as that tree, and ``filter`` and ``pick`` read it back.

``decomp-gym pick SYSTEM --front FILE (--max-params N | --max-dp-seconds S | --max-node-states D) [--json]``
    The lowest-error tree of a Pareto front (``exhaustive``'s Pareto set, an NSGA-II ``search``
    result) or any result file above that fits the budget, with the runner-up and why
    (:func:`decomp_gym.estimate.pick`).

User errors (a file of another system, an empty front, an impossible budget) print one line and exit 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .._echo import echo, echo_path, excerpt
from ..fileformat import check_format, read_number
from .common import (
    CliError,
    add_run_arguments,
    add_yes_argument,
    confirm_long,
    duration,
    json_text,
    load_system,
    output_path,
    positive_float,
    positive_int,
    read_text_file,
    read_tree,
    read_tree_lines,
    save_or_fallback,
)
from .common import number_text as _num

__all__ = ["add_filter_parser", "add_filter_parsers", "add_pick_parser", "cmd_filter", "cmd_pick", "read_shortlist"]

_FORMATTER = argparse.RawDescriptionHelpFormatter


def read_shortlist(system, path: str, *, front: bool = False) -> tuple[list, list | None]:
    """Trees of a result file or a JSON-lines file, in the file's order, and the file's own second-stage
    estimates (a ``filter`` result's) or ``None``.

    With ``front``, an ``exhaustive`` result gives its Pareto set instead of its top list.

    Raises
    ------
    FileNotFoundError, ValueError
        A missing file, a file of another system, a file with no trees, a line that is not a tree.
    """
    from ..datafiles import parse_json

    file = Path(path)
    text = read_text_file(file, "result file")
    shown = echo_path(file)
    # A result file is one JSON object; anything else is read as JSON lines of trees.
    data = parse_json(text, f"the result file {shown}") if text.lstrip().startswith("{") else None
    if isinstance(data, dict):
        _check_shortlist_format(data, f"the result file {shown}")
        if "system" in data and data["system"] != system.name:
            raise ValueError(f"{shown} is a result for system {echo(data['system'])}, not {echo(system.name)}")
        key = next(
            (
                k
                for k in (("pareto", "top") if front else ("top", "pareto")) + ("trees", "best")
                if isinstance(data.get(k), list)
            ),
            None,
        )
        if key is None:
            raise ValueError(
                f"{shown} is not a result of search, exhaustive or filter (no 'best', 'top', 'pareto' or 'trees' list)"
            )
        entries = data[key]
        if not entries:
            raise ValueError(f"{shown} holds no trees (its '{key}' list is empty)")
        trees = []
        for i, entry in enumerate(entries):
            try:
                trees.append(
                    read_tree(system, json.dumps(entry["tree_json"]) if "tree_json" in entry else entry["tree"])
                )
            except KeyError:
                raise ValueError(
                    f"{shown}: entry {i} of '{key}' names no tree (no 'tree_json' or 'tree' field)"
                ) from None
            except (TypeError, ValueError, RecursionError) as exc:
                raise ValueError(f"{shown}: entry {i} of '{key}' is not a tree: {excerpt(str(exc))}") from None
        if key != "trees":
            return trees, None
        estimates = []
        for i, entry in enumerate(entries):
            try:
                estimates.append(read_number("estimate", entry.get("estimate"), allowed=("inf", "nan")))
            except ValueError:
                raise ValueError(
                    f"{shown}: entry {i} of 'trees' has estimate {echo(entry.get('estimate'))}; it must be a finite "
                    f'number or the string "inf" or "nan" (the tree {excerpt(trees[i].notation(system))})'
                ) from None
        return trees, estimates
    trees = read_tree_lines(system, file, "result file")
    if not trees:
        raise ValueError(f"{shown} holds no trees")
    return trees, None


#: The result files a shortlist is read from, by format tag, and the versions read.
_SHORTLIST_FORMATS = {"search_result": (1,), "exhaustive": (1,), "filter_result": (1,)}


def _check_shortlist_format(data: dict, where: str) -> None:
    """Refuse a tagged file that is no search, exhaustive or filter result, or of a version not read."""
    from ..exhaustive_search import LEGACY_FORMATS

    tag = data.get("format")
    if tag is None or (isinstance(tag, str) and tag in LEGACY_FORMATS):
        return
    kind = tag[len("decomp_gym.") :] if isinstance(tag, str) and tag.startswith("decomp_gym.") else None
    if kind not in _SHORTLIST_FORMATS:
        kinds = ", ".join(f"decomp_gym.{k}" for k in _SHORTLIST_FORMATS)
        raise ValueError(
            f"{where} is not a result of search, exhaustive or filter (its format is {echo(tag)}; read: {kinds})"
        )
    check_format(data, kind, _SHORTLIST_FORMATS[kind], where)


# ---- filter ----------------------------------------------------------------------------------------


def cmd_filter(args: argparse.Namespace) -> int:
    """Handler of ``filter``."""
    from ..estimate.filter import rerank
    from ..io import write_json_atomic
    from ..progress import progress_bar

    out = None if args.out is None else output_path(args.out)
    system = load_system(args.system)
    trees, _ = read_shortlist(system, args.source)
    trees = trees[: args.top] if args.top else trees
    options = {"seed": args.seed}
    for key in ("starts", "seconds", "max_iter"):
        if getattr(args, key) is not None:
            options[key] = getattr(args, key)
    if args.estimate == "closed-loop" and "max_iter" in options:
        raise CliError("--max-iter sets the DDP's iLQR iterations; it needs --estimate ddp")
    projected, used = _projection(system, trees, args.estimate, options)
    confirm_long(
        projected, f"{args.estimate} estimate of {len(trees)} trees on {system.name} ({used})", args.yes, _FEWER
    )
    print(f"decomp-gym: {args.estimate} estimate: {used}; about {duration(projected)}", file=sys.stderr)
    unit, total = ("problem", 1 + sum(len(t.nodes) + 1 for t in trees)) if args.estimate == "ddp" else ("gain", 0)
    with progress_bar(
        total or None, f"filter {system.name}", unit, enabled=not args.no_progress, unit_scale=False
    ) as bar:
        result = rerank(
            system, trees, args.estimate, progress=lambda done, count: _advance(bar, done, count), **options
        )
    data = result.as_dict(system)
    if out is not None:
        save_or_fallback(out, lambda path: write_json_atomic(path, data), "filter result")
    if args.json:
        print(
            json_text(
                {
                    "system": data["system"],
                    "estimate": data["estimate"],
                    "settings": data["settings"],
                    "trees": data["trees"],
                }
            )
        )
        return 0
    from ..estimate import reference
    from ..estimate.display import EXACT, FLOOR_NOTE, is_exact

    floor = reference(system).eps
    name = "err_cl" if args.estimate == "closed-loop" else "err_ddp"
    print(f"{system.name}: {len(trees)} trees re-ranked by {name} ({args.estimate}; {used})")
    print(f"{'rank':>4} {'was':>4} {'change':>6}  {'err_lqr':>10} {name:>10} {'success':>8}  decomposition")
    for t in result.trees:
        change = t.rank_lqr - t.rank
        note = f"   [{t.status}: {t.reason}]" if t.reason else ""
        print(
            f"{t.rank:>4} {t.rank_lqr:>4} {change:>+6}  {EXACT if is_exact(t.err_lqr, floor) else _num(t.err_lqr):>10} {_num(t.estimate):>10}"
            f" {t.success_rate:>8.0%}  {t.tree.notation(system)}{note}"
        )
    if any(is_exact(t.err_lqr, floor) for t in result.trees):
        print(FLOOR_NOTE)
    dropped = max(t.details.get("dropped_starts", 0) for t in result.trees)
    if dropped:
        print(f"{dropped} start(s) left out of every tree's means: the joint DDP diverges or ends outside limits there")
    if out is not None:
        print(f"wrote {out} (solve and show read it as the rank-1 tree)")
    return 0


_FEWER = " (or fewer trees: --top, fewer --starts or a shorter --seconds)"


def _advance(bar, done: int, total: int) -> None:
    if bar.total is None:
        bar.total = total
    bar.update_to(done)


def _projection(system, trees, estimate: str, options: dict) -> tuple[float, str]:
    """Projected seconds of the estimate and its settings in words (the defaults the estimate takes included)."""
    if estimate == "closed-loop":
        from ..estimate.closed_loop import STARTS, projected_seconds

        starts, seconds = options.get("starts", STARTS), options.get("seconds", 4.0)
        used = f"{starts} starts x {seconds:g} s at the system's dt"
        return projected_seconds(system, len(trees), starts=starts, seconds=seconds), used
    from ..estimate.ddp import LONG_HORIZON_STEPS, default_settings, projected_seconds

    defaults = default_settings(system)
    starts = options.get("starts", defaults["starts"])
    seconds = options.get("seconds", defaults["seconds"])
    max_iter = options.get("max_iter", defaults["max_iter"])
    used = f"{starts} starts x {seconds:g} s, {1000 * defaults['step']:g} ms steps, at most {max_iter} iLQR iterations"
    if defaults["light"] and not {"starts", "seconds", "max_iter"} <= set(options):
        used += f" (light defaults: a 4 s horizon takes more than {LONG_HORIZON_STEPS:,} steps)"
    return projected_seconds(system, trees, starts=starts, seconds=seconds, max_iter=max_iter), used


def add_filter_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "filter",
        help="re-rank a shortlist by the closed-loop LQR or the DDP estimate (sees input limits)",
        description=(
            "decomp-gym filter SYSTEM --from FILE [--top K] --estimate closed-loop|ddp [--starts N] [--seconds T] [--seed K] ...\n"
            "Re-ranks a shortlist by a second-stage estimate (docs/spec.md section 7) that sees lims and the\n"
            "nonlinear model: err_cl (closed-loop LQR: 64 starts x 4 s) or err_ddp (box-constrained DDP: 16\n"
            "starts x 4 s, at most 50 iLQR iterations per problem; where the DDP step is under 4 ms, so that a 4 s\n"
            "horizon takes more than 1,000 steps, as on the manipulator and the biped, 4 starts x 2 s and 10\n"
            "iterations). The settings used and a projection go to stderr first; work projected beyond 10 minutes\n"
            "needs --yes, and a progress bar follows it on stderr. FILE is a\n"
            "result of search, exhaustive (its top list) or filter, or a JSON-lines file of trees\n"
            "(one per line, as estimate --batch reads); --top K keeps its first K trees. Prints\n"
            "err_lqr, the new estimate, the success rate and the rank change per tree; --json prints\n"
            '{"system", "estimate", "settings", "trees": [{"tree", "err_lqr", "estimate", "success_rate", "rank", ...}]}\n'
            'sorted by the new rank. --out writes that object with the best tree\'s JSON under "tree",\n'
            "so solve and show accept the file as that tree, and filter and pick read it back."
        )
        + "\n\nexamples:\n  decomp-gym filter manipulator --from search.json --top 10 --estimate closed-loop\n"
        "  decomp-gym filter quadcopter --from exhaustive.json --estimate ddp --starts 8 --json --out filtered.json",
        formatter_class=_FORMATTER,
    )
    add_run_arguments(p, "system", system={"help": "registered system name"})
    p.add_argument(
        "--from",
        dest="source",
        required=True,
        metavar="FILE",
        help="result of search, exhaustive or filter, or a JSON-lines file of trees",
    )
    p.add_argument("--top", type=positive_int, default=None, help="keep the file's first K trees")
    p.add_argument(
        "--estimate",
        choices=["closed-loop", "ddp"],
        default="closed-loop",
        help="the second-stage estimate (default closed-loop)",
    )
    p.add_argument(
        "--starts",
        type=positive_int,
        default=None,
        help="seeded starts in state_bounds (default 64 closed-loop; ddp 16, or 4 where its step is under 4 ms)",
    )
    p.add_argument(
        "--seconds",
        type=positive_float,
        default=None,
        help="horizon in seconds (default 4; ddp 4, or 2 where its step is under 4 ms)",
    )
    p.add_argument(
        "--max-iter",
        type=positive_int,
        default=None,
        help="ddp: iLQR iterations per problem at most (default 50, or 10 where its step is under 4 ms)",
    )
    add_run_arguments(
        p,
        *("seed", "json", "out", "no-progress"),
        seed={"help": "seed of the starts (default 0)"},
        json={"help": "print JSON"},
        out={"help": "write the result JSON (atomically)"},
    )
    add_yes_argument(p, "the estimate")
    p.set_defaults(handler=cmd_filter)
    return p


# ---- pick ------------------------------------------------------------------------------------------


def cmd_pick(args: argparse.Namespace) -> int:
    """Handler of ``pick``."""
    from ..estimate.picking import ComputeBudget, pick

    system = load_system(args.system)
    trees, estimates = read_shortlist(system, args.front, front=True)
    chosen = [
        (flag, value)
        for flag, value in (
            ("params", args.max_params),
            ("dp_seconds", args.max_dp_seconds),
            ("node_states", args.max_node_states),
        )
        if value is not None
    ]
    if len(chosen) != 1:
        raise CliError("give exactly one budget: --max-params N, --max-dp-seconds S or --max-node-states D")
    result = pick(system, trees, ComputeBudget(*chosen[0]), errors=estimates)
    if args.json:
        print(json_text(result.as_dict(system)))
    else:
        print(result.explain(system))
    return 0


def add_pick_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "pick",
        help="the lowest-error tree of a Pareto front within a compute budget, with the runner-up",
        description=(
            "decomp-gym pick SYSTEM --front FILE (--max-params N | --max-dp-seconds S | --max-node-states D) [--json]\n"
            "The lowest-error tree of a Pareto front (exhaustive's Pareto set, an NSGA-II search\n"
            "result) or any result file above that fits the budget, with the runner-up and why\n"
            "(decomp_gym.estimate.pick)."
        )
        + "\n\nexamples:\n  decomp-gym pick quadcopter --front nsga2.json --max-params 15000000\n"
        "  decomp-gym pick biped --front exhaustive.json --max-dp-seconds 60",
        formatter_class=_FORMATTER,
    )
    add_run_arguments(p, "system", system={"help": "registered system name"})
    p.add_argument(
        "--front",
        required=True,
        metavar="FILE",
        help="a Pareto front or any result file (search, exhaustive, filter) or JSON lines",
    )
    group = p.add_mutually_exclusive_group()
    group.add_argument(
        "--max-params",
        type=positive_int,
        default=None,
        metavar="N",
        help="at most N policy parameters (sum_v |U_v| prod num_points[X^_v])",
    )
    group.add_argument(
        "--max-dp-seconds",
        type=positive_float,
        default=None,
        metavar="S",
        help="at most S seconds of DP by the fitted per-node time model",
    )
    group.add_argument(
        "--max-node-states",
        type=positive_int,
        default=None,
        metavar="D",
        help="no node with more than D subtree states",
    )
    add_run_arguments(p, "json", json={"help": "print JSON"})
    p.set_defaults(handler=cmd_pick)
    return p


def add_filter_parsers(sub) -> None:
    """Add ``filter`` and ``pick`` to the sub-command action ``sub``."""
    add_filter_parser(sub)
    add_pick_parser(sub)
