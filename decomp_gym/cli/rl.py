"""The ``train-ppo`` sub-command of ``decomp-gym``.

``decomp-gym train-ppo SYSTEM [--action flat|factored] [--observation keys|table] [--timesteps N] [--evals N]
[--seconds S] [--out DIR] [--seed K] [--json] [-o KEY=VALUE ...]``
    Trains MaskablePPO (sb3-contrib) on the splitting MDP ``PolicyDecomp-Decompose`` of SYSTEM with the env's
    action and observation options, saves the model (``DIR/ppo_model.zip``, SB3's format), the result
    (``DIR/ppo_result.json``: the best trees seen, the curves) and the learning curve
    (``DIR/learning_curve.png``), and prints the
    best decompositions the env reached during training and the one the trained policy builds
    (deterministically, with masks), with ``F``, plus the env steps, fitness look-ups and unique
    evaluations, and what stopped training. Without ``--timesteps`` it trains for 20,000 env steps, or,
    given ``--evals`` and/or ``--seconds``, until that budget is spent (or every decomposition is scored);
    with both a step count and a budget, whichever is reached first stops it. Needs the ``rl`` extra.
    Ctrl-C stops training, saves and prints what it has, and exits with 130.

User errors raise ``ValueError``/``TypeError`` (one line and exit status 2 through ``cli.main``).
"""

from __future__ import annotations

import argparse
import sys

from .common import add_run_arguments, json_text, load_system, output_path, tree_table, unsaved_to_fallback
from .common import number_text as _num
from .common import options as _options
from .common import positive_float as _positive_float
from .common import positive_int as _positive_int

__all__ = ["add_train_ppo_parser", "cmd_train_ppo"]


#: The env's options (``envs.decomposition.ACTIONS`` / ``OBSERVATIONS``, written out: the parser stays light).
ACTIONS, OBSERVATIONS = ("flat", "factored"), ("keys", "table")


def add_train_ppo_parser(sub) -> argparse.ArgumentParser:
    """Add ``train-ppo`` to the sub-command action ``sub``; returns its parser."""
    p = sub.add_parser(
        "train-ppo",
        help="train a MaskablePPO baseline on the splitting MDP and report its decompositions",
        description=(
            "decomp-gym train-ppo SYSTEM [--action flat|factored] [--observation keys|table] [--timesteps N] [--evals N]\n"
            "[--seconds S] [--out DIR] [--seed K] [--json] [-o KEY=VALUE ...]\n"
            "Trains MaskablePPO (sb3-contrib) on the splitting MDP PolicyDecomp-Decompose of SYSTEM with the env's\n"
            "action and observation options, saves the model (DIR/ppo_model.zip, SB3's format), the result\n"
            "(DIR/ppo_result.json: the best trees seen, the curves) and the learning curve\n"
            "(DIR/learning_curve.png), and prints the\n"
            "best decompositions the env reached during training and the one the trained policy builds\n"
            "(deterministically, with masks), with F, plus the env steps, fitness look-ups and unique\n"
            "evaluations, and what stopped training. Without --timesteps it trains for 20,000 env steps, or,\n"
            "given --evals and/or --seconds, until that budget is spent (or every decomposition is scored);\n"
            "with both a step count and a budget, whichever is reached first stops it. Needs the rl extra.\n"
            "Ctrl-C stops training, saves and prints what it has, and exits with 130."
        )
        + "\n\nexamples:\n  decomp-gym train-ppo cartpole --timesteps 4000 --out ppo_cartpole\n  decomp-gym train-ppo biped --evals 2000 --seed 1 --json",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_run_arguments(p, "system")
    p.add_argument(
        "--action",
        choices=ACTIONS,
        default=None,
        help="one index per split (flat, default) or masked sub-steps (factored)",
    )
    p.add_argument(
        "--observation",
        choices=OBSERVATIONS,
        default=None,
        help="key matrices (keys, default) or the node table (table)",
    )
    # the help texts of these three are part of the CLI's 0.1.0 surface (tests/data/cli_options_0.1.0.json); the
    # description above says how a budget and the step count combine
    p.add_argument("--timesteps", type=_positive_int, default=None, help="env steps to train for (default 20000)")
    p.add_argument("--evals", type=_positive_int, default=None, help="stop once this many unique evaluations are used")
    p.add_argument("--seconds", type=_positive_float, default=None, help="stop after this many seconds of training")
    add_run_arguments(
        p,
        *("seed", "out", "json", "top", "option", "no-progress"),
        out={"metavar": "DIR", "help": "folder for ppo_model.zip and ppo_result.json"},
        top={"default": 5, "help": "how many trees to print (default 5)"},
        option={"help": "a PPO setting, e.g. -o n_steps=128 (repeatable)"},
    )
    p.set_defaults(handler=cmd_train_ppo)
    return p


def cmd_train_ppo(args: argparse.Namespace) -> int:
    """Handler of ``train-ppo``."""
    from decomp_gym.agents.common import tqdm_progress
    from decomp_gym.agents.ppo import train_ppo
    from decomp_gym.agents.result import Budget

    out = None if args.out is None else output_path(args.out, "dir")
    existed = out is not None and (out / "ppo_model.zip").is_file()
    system = load_system(args.system)
    options = _options(args.option)
    for name in ("timesteps", "action", "observation"):
        if getattr(args, name) is not None:
            options[name] = getattr(args, name)
    budget = (
        Budget(seconds=args.seconds, evals=args.evals) if args.seconds is not None or args.evals is not None else None
    )
    with tqdm_progress(desc=f"ppo {args.system}", disable=True if args.no_progress else None) as hook:
        result = unsaved_to_fallback(
            out,
            "ppo run",
            train_ppo,
            system,
            seed=args.seed,
            budget=budget,
            out=out,
            top=max(10, args.top),
            progress=hook,
            **options,
        )
    if existed:
        print(f"decomp-gym: replaced {result.model_path}", file=sys.stderr)
    if args.json:
        summary = result.summary()
        summary["best"] = summary["best"][: args.top]
        print(json_text(summary, indent=1))
    else:
        print(_table(result, args.top))
    if result.search.interrupted:
        print(
            f"decomp-gym: training interrupted; kept the model so far{' in ' + str(args.out) if args.out else ''}",
            file=sys.stderr,
        )
        return 130
    return 0


def _table(result, top: int) -> str:
    s = result.search
    lines = [
        f"ppo on {s.system}, seed {s.seed}: {result.env_steps:,} env steps, {result.evaluations:,} fitness look-ups, {result.unique:,} unique decompositions in {s.seconds:.1f} s"
        + (" (interrupted)" if s.interrupted else ""),
    ]
    if result.policy is not None:
        from ..estimate.display import err_text

        p = result.policy
        err = err_text(p.err_lqr, p.estimate.floor, long=True) if p.estimate.exact else _num(p.err_lqr)
        lines.append(
            f"trained policy (deterministic): F={_num(p.fitness)}  err_lqr={err}  F_comp={_num(p.f_comp)}  {p.notation}"
        )
    lines.append(f"stopped by {_stop_text(result.stopped_by, s.settings)}")
    lines.append("best decompositions reached in training:")
    lines += tree_table(s.best[:top])
    if result.model_path:
        lines.append(f"model saved to {result.model_path}")
    if result.curve_path:
        lines.append(f"learning curve in {result.curve_path}")
    return "\n".join(lines)


def _stop_text(stop: str | None, settings: dict) -> str:
    """What ended a training run, in the flags' words."""
    from decomp_gym.agents.ppo import DEFAULT_TIMESTEPS, STALL_ROLLOUTS

    budget = settings.get("budget") or {}
    steps = settings.get("timesteps")
    texts = {
        "timesteps": f"the step limit (--timesteps {steps})"
        if steps
        else f"the default {DEFAULT_TIMESTEPS:,} env steps",
        "evals": f"the evaluation budget (--evals {budget.get('evals')})",
        "seconds": f"the time budget (--seconds {budget.get('seconds')})",
        "exhausted": "having scored every decomposition of the system",
        "stalled": f"a stall: no new decomposition in the last {STALL_ROLLOUTS} rollouts",
        "interrupted": "Ctrl-C",
    }
    return texts.get(stop, str(stop))
