"""The ``design`` sub-command of ``decomp-gym``: from a system to a verified policy in one command.

``decomp-gym design SYSTEM --out DIR [--budget SECONDS] [...]`` runs :func:`decomp_gym.workflow.design`:
candidates, budget, screen, solve, verify, choose and report, writing ``DIR/policy.npz``, every candidate's
policy, ``DIR/design.json`` and ``DIR/report.md``. ``decomp-gym design SYSTEM --resume DIR`` continues an
interrupted one.
"""

from __future__ import annotations

import argparse
import sys

from .common import (
    add_backend_arguments,
    confirm_long,
    duration,
    load_system,
    output_path,
    positive_float,
    positive_int,
    seed,
)
from .synthesis import add_dp_arguments, solve_options

__all__ = ["add_design_parser", "cmd_design"]

_DESCRIPTION = """\
Find a decomposition of SYSTEM whose policy works, within a compute budget, and write it with the evidence.

Stages: candidates (the exhaustive search's certified best and Pareto set when it fits a quarter of the
budget, else GA runs and an NSGA-II front), budget (drop the trees whose projected DP time or memory does
not fit), screen (err_cl orders the rest), solve (the best few that fit, as local processes or Ray tasks),
verify (every policy, the joint LQR and the system's heuristic tree from the same seeded starts, in the
system's MuJoCo env, or on the analytic model when it has none or with --analytic), choose (success, then
cost, then the smaller tree) and report. DIR gets policy.npz (the choice, for rollout, basin and show),
policies/ (every candidate's), design.json (every stage) and report.md with its figures.

If no candidate reaches the joint LQR's success (within --margin), it says that no verified
decomposition was found, and still writes the best. Ctrl-C or SIGTERM keeps every finished stage and
policy; --resume DIR continues. The budget is the run's projected wall time: above 10 minutes it needs
--yes. DP flags (--num-points, --h-max, ...) apply to every solve, over the system's own defaults.

example: decomp-gym design biped --out biped_design
example: decomp-gym design quadcopter --budget 3600 --yes --out quad_design
example: decomp-gym design cartpole --out cp --num-points 9 --starts 40 --budget 300
example: decomp-gym design cartpole --resume cp"""


#: The tuning flags: (flag, type, metavar, help); each default is the :class:`~decomp_gym.workflow.DesignConfig` field's.
_TUNING = (
    ("--budget", positive_float, "SECONDS", "wall seconds the whole run may take on this machine"),
    ("--max-params", positive_int, "N", "drop candidates with more policy table entries"),
    (
        "--top",
        positive_int,
        "K",
        "candidates from the exhaustive search's best (and each GA run's), beside the Pareto set",
    ),
    ("--ga-seeds", int, "K", "GA runs when the exhaustive search does not fit the budget (one NSGA-II run beside)"),
    ("--max-solves", positive_int, "K", "candidates solved at most; fewer when the budget holds fewer"),
    ("--starts", positive_int, "N", "seeded starts of the verification"),
    ("--screen-starts", positive_int, "N", "seeded starts of the err_cl screen"),
    ("--seconds", positive_float, "SECONDS", "simulated seconds of each closed-loop run"),
    ("--margin", float, "SHARE", "verified = success at least the joint LQR's minus this"),
    ("--seed", seed, "SEED", "seed of every draw"),
    ("--workers", positive_int, "N", "local processes, all cores when none is given"),
)


def add_design_parser(sub) -> argparse.ArgumentParser:
    """Add ``design SYSTEM (--out DIR | --resume DIR)`` to the sub-command action ``sub``."""
    from ..workflow import DesignConfig

    defaults = DesignConfig()
    p = sub.add_parser(
        "design",
        help="from a system to a verified policy: search, budget, screen, solve, verify, choose, report",
        description=_DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("system", help="registered system name, or module:attribute")
    where = p.add_mutually_exclusive_group(required=True)
    where.add_argument("--out", metavar="DIR", help="a new design folder (refused if it holds a design)")
    where.add_argument(
        "--resume", metavar="DIR", help="continue the design in DIR: finished stages and solves are kept"
    )
    for flag, kind, metavar, what in _TUNING:
        field = flag[2:].replace("-", "_")
        default = getattr(defaults, field)
        shown = "none" if default is None else f"{default:g}"
        p.add_argument(flag, type=kind, default=default, metavar=metavar, help=f"{what} (default: {shown})")
    p.add_argument(
        "--analytic", action="store_true", help="verify on the analytic model (RK4 on f) instead of the MuJoCo env"
    )
    add_backend_arguments(p, "solves")
    add_dp_arguments(p, "the design")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    p.set_defaults(handler=cmd_design, array_backend=None, device=None)  # the sweeps run on numpy
    return p


def cmd_design(args: argparse.Namespace) -> int:
    """Handler of ``design``."""
    from ..workflow import DesignConfig, DesignInterrupted, design

    folder = output_path(
        args.out if args.resume is None else args.resume, "dir", flag="--resume" if args.resume else "--out"
    )
    system = load_system(args.system)
    config = DesignConfig(
        budget=args.budget,
        max_params=args.max_params,
        top=args.top,
        ga_seeds=args.ga_seeds,
        max_solves=args.max_solves,
        starts=args.starts,
        screen_starts=args.screen_starts,
        seconds=args.seconds,
        margin=args.margin,
        simulator="analytic" if args.analytic else "auto",
        seed=args.seed,
        workers=args.workers,
        backend=args.engine,
        address=args.address,
        solver=solve_options(args, system),
    )
    confirm_long(
        config.budget, f"design of {system.name} (--budget {config.budget:g})", args.yes, " (or lower --budget)"
    )

    def say(line: str) -> None:
        if not args.quiet:
            print(line, file=sys.stderr, flush=True)

    try:
        result = design(system, folder, config, resume=args.resume is not None, progress=say)
    except DesignInterrupted as stop:
        done = ", ".join(stop.result.document.get("stages", {})) or "none"
        print(
            f"decomp-gym: interrupted; finished stages ({done}) and policies are kept in {folder}; "
            f"continue with: decomp-gym design {args.system} --resume {folder}",
            file=sys.stderr,
        )
        return 130
    doc = result.document
    chosen = doc["chosen"]
    loop = chosen["closed_loop"]
    lqr = doc["references"]["joint LQR"]
    where = f"{doc['env_id']} (MuJoCo)" if doc["simulator"] == "mujoco" else "the analytic model"
    print(f"chosen: candidate {chosen['index']}: {chosen['tree']}")
    print(
        f"  {100 * loop['success_rate']:.0f}% success from {loop['starts']} starts in {where}, mean cost "
        f"{loop['mean_cost']:.4g}; joint LQR {100 * lqr['success_rate']:.0f}%, {lqr['mean_cost']:.4g}"
    )
    if result.verified:
        print("  verified: it reaches the joint LQR's success")
    else:
        print(
            "  no verified decomposition was found: no candidate reaches the joint LQR's success; the best is written"
        )
    print(f"  {duration(doc['elapsed'])} wall; policy {result.policy_path}, report {result.folder / 'report.md'}")
    return 0
