"""The ``solve``, ``rollout`` and ``basin`` sub-commands of ``decomp-gym``.

:func:`add_solve_parser`, :func:`add_rollout_parser` and :func:`add_basin_parser` each add one
sub-parser whose handler (in ``set_defaults(handler=...)``) returns the exit status. User errors
raise ``ValueError``; the main CLI prints them as one line with exit status 2.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

from .._echo import echo
from .._workers import pool_size
from .common import (
    CliError,
    add_workers_arguments,
    add_yes_argument,
    byte_size,
    confirm_dp,
    confirm_long,
    json_text,
    load_system,
    output_path,
    positive_float,
    positive_int,
    read_tree,
    save_or_fallback,
    seed,
    workers_used,
)

__all__ = [
    "BASIN_STEPS_PER_SECOND",
    "ROLLOUT_STEPS_PER_SECOND",
    "add_basin_parser",
    "add_rollout_parser",
    "add_solve_parser",
    "add_true_error_parser",
    "cmd_true_error",
    "EVALUATION_SECONDS_PER_POINT",
    "cmd_basin",
    "cmd_rollout",
    "cmd_solve",
    "add_dp_arguments",
    "dp_option_fields",
    "solve_options",
]

_FORMATTER = argparse.RawDescriptionHelpFormatter


# ---- solve -----------------------------------------------------------------------------------------


def add_solve_parser(sub) -> argparse.ArgumentParser:
    """Add ``solve SYSTEM TREE``: DP policies of a decomposition, saved as ``.npz``."""
    p = sub.add_parser(
        "solve",
        help="compute a decomposition's policies by dynamic programming",
        description=(
            "Compute the lookup-table policies of a decomposition by policy iteration on grids, child-first,\n"
            "and save them as a .npz policy file. TREE is JSON, the paper's notation, a file holding either, or\n"
            "'joint' for the undecomposed (joint optimal) policy. Ctrl-C saves the finished nodes in a file\n"
            "marked incomplete.\n\n"
            "--method semi_lagrangian (the default) steps about one cell per backup, evaluates to --value-tol and\n"
            "minimises each input deterministically; --method paper is docs/spec.md section 4's scheme (the options\n"
            "marked 'paper scheme' apply to it, the ones marked 'semi-Lagrangian' to the default). Each node reports its iterations, sweeps, last policy\n"
            "change and value residual, and whether it converged. A node that would not fit --max-memory (by\n"
            "default the memory available) is refused before anything starts.\n\n"
            "example: decomp-gym solve biped '[pi_{tau_r}(theta, dtheta), pi_{tau_l}(l_r), pi_{F_r}(l_r, dz, pi_{tau_l}), pi_{F_l}(alpha_r, dx)]'\n"
            "example: decomp-gym solve cartpole joint --num-points 17 --max-iter 100 --out cartpole.npz"
        ),
        formatter_class=_FORMATTER,
    )
    p.add_argument("system", help="system name (biped, manipulator, manipulator2, manipulator3, quadcopter, cartpole)")
    p.add_argument("tree", help="decomposition: JSON, paper notation, a file, or 'joint'")
    p.add_argument("--out", default="policy.npz", help="policy file to write (default: policy.npz)")
    p.add_argument("--seed", type=seed, default=0, help="random seed (default: 0)")
    add_dp_arguments(p, array_backend=True)
    p.add_argument("--backend", action=_RenamedBackend, help=argparse.SUPPRESS)
    add_workers_arguments(p, "nodes (independent ones run at once; the same result)", default=1)
    p.add_argument("--json", action="store_true", help="print a JSON summary instead of a table")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(handler=cmd_solve)
    return p


class _RenamedBackend(argparse.Action):
    """``solve --backend``: the numpy/torch choice is ``--array-backend`` now, and ``--backend`` means local/ray."""

    def __call__(self, parser, namespace, values, option_string=None):
        raise CliError(
            f"solve has no --backend (given {echo(values)}): the sweeps' array library is --array-backend numpy|torch; "
            "--backend local|ray is where solve-batch, design and exhaustive run their jobs"
        )


def _dp_option_type(name: str, rule):
    """The argparse ``type`` of a setting's rule (the settings check the value again)."""
    if name == "max_memory":
        return byte_size
    if rule.kind in ("count", "counts"):
        return positive_int if (rule.minimum or 0) >= 1 else _count
    if rule.kind == "number":
        return _number_or_none if rule.optional else positive_float
    return None


def _count(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None


def _number_or_none(text: str):
    """A positive number, or ``none`` (kept as the text: ``None`` on the command line means 'not given')."""
    return "none" if text.lower() == "none" else positive_float(text)


def dp_option_fields(array_backend: bool = False) -> list[tuple[str, object]]:
    """``(group, field)`` for every solver setting the command line offers, in its order: the common ones
    (``array_backend`` and ``device`` only with ``array_backend``), then the semi-Lagrangian solver's, then the
    paper scheme's. ``group`` is ``""``, ``"semi_lagrangian"`` or ``"paper"``."""
    from dataclasses import fields

    from ..synthesis.settings import PaperScheme, SemiLagrangian, Settings

    out = []
    for group, cls in (("", Settings), ("semi_lagrangian", SemiLagrangian), ("paper", PaperScheme)):
        for f in fields(cls):
            if f.name == "solver" or (not array_backend and f.name in ("array_backend", "device")):
                continue
            out.append((group, f))
    return out


_GROUP_LABEL = {"": "", "semi_lagrangian": "semi-Lagrangian: ", "paper": "paper scheme (--method paper): "}


def _default_text(f) -> str:
    import dataclasses

    if f.metadata.get("system"):
        return "the system's"
    default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
    return "none" if default is None else str(default)


def add_dp_arguments(p: argparse.ArgumentParser, what: str = "a DP", *, array_backend: bool = False) -> None:
    """The DP settings shared by ``solve``, ``solve-batch`` and ``design`` (read back by :func:`solve_options`),
    one option per field of :class:`~decomp_gym.synthesis.Settings` and of its solvers, with the fields' help,
    choices and defaults (a system's ``solver_defaults`` override these), and ``--yes`` for ``what``.
    ``array_backend`` adds ``--array-backend numpy|torch`` and ``--device`` (``solve`` only: ``solve-batch``'s
    ``--backend`` is local or ray)."""
    from ..synthesis.settings import METHODS

    p.add_argument("--method", choices=list(METHODS), help=f"DP solver (default: {METHODS[0]})")
    for group, f in dp_option_fields(array_backend):
        meta = f.metadata
        rule = meta["rule"]
        flag = meta.get("flag") or "--" + f.name.replace("_", "-")
        aliases = dict(meta.get("aliases", {}))
        help_text = f"{_GROUP_LABEL[group]}{meta['help']} (default: {_default_text(f)})"
        if rule.kind == "flag":
            p.add_argument(flag, dest=f.name, action=argparse.BooleanOptionalAction, default=None, help=help_text)
            for alias, value in aliases.items():
                p.add_argument(
                    alias,
                    dest=f.name,
                    action="store_const",
                    const=value,
                    default=None,
                    help=f"the same as {'--no-' if value is False else ''}{flag[2:] if value is False else flag}",
                )
            continue
        options = {"dest": f.name, "default": None, "help": help_text}
        if rule.kind == "choice":
            options["choices"] = list(rule.choices)
        else:
            options["type"] = _dp_option_type(f.name, rule)
            options["metavar"] = meta.get("metavar")
        if rule.kind == "counts":
            options["nargs"] = "+"
            options["help"] = (
                f"{_GROUP_LABEL[group]}{meta['help']}: one value for all, or one each (default: the system's)"
            )
        p.add_argument(flag, *aliases, **options)
    add_yes_argument(p, what)


def solve_options(args, system) -> dict:
    """The :func:`~decomp_gym.synthesis.solve` settings given on the command line (those left out are absent)."""
    options = {}
    if getattr(args, "method", None) is not None:
        options["method"] = args.method
    for _, f in dp_option_fields(array_backend=True):
        value = getattr(args, f.name, None)
        if value is None:
            continue
        if f.metadata["rule"].kind == "counts":
            size = system.n if f.name == "num_points" else system.m
            if len(value) not in (1, size):
                flag = f.metadata.get("flag") or "--" + f.name.replace("_", "-")
                raise ValueError(f"{flag} takes 1 or {size} values for {system.name}, got {len(value)}")
            value = value[0] if len(value) == 1 else tuple(value)
        options[f.name] = None if value == "none" else value
    if options.get("device") is not None and options.get("array_backend") != "torch":
        raise ValueError(
            f"--device {options['device']} needs --array-backend torch (the numpy backend runs on the CPU)"
        )
    return options


BASIN_STEPS_PER_SECOND = {"analytic": 4e5, "env": 2e4}
"""Closed-loop steps a second for ``basin``'s projection: batched RK4 on ``f`` (measured 4.5e5-7e5 on the
cart-pole, DP and LQR policies, at load) and one MuJoCo env stepped run after run (6k-30k, benchmarks/envs.py)."""


ROLLOUT_STEPS_PER_SECOND = {"analytic": 1e3, "env": 2e4}
"""Steps a second of one ``rollout`` for its projection: one recorded run of numpy RK4 on ``f`` (the cost of the
numpy calls, not of the batch: 20,000 cart-pole steps with the LQR policy in 20 s at load 11) and one MuJoCo env
(as for ``basin``)."""


def _state_of(node) -> str:
    """``converged`` or ``NOT converged``, with the last policy change and value residual where known."""
    get = node.get if isinstance(node, dict) else lambda key: getattr(node, key)
    figures = [
        f"{label} {value:.2g}"
        for label, value in (("policy change", get("policy_change")), ("residual", get("value_residual")))
        if value is not None and np.isfinite(value)
    ]
    return ("converged" if get("converged") else "NOT converged") + (f": {', '.join(figures)}" if figures else "")


class _Bar:
    """A tqdm bar over the nodes on stderr, with the running nodes' iterations as postfix."""

    def __init__(self, tree, system, enabled: bool) -> None:
        self.tqdm = None
        self.system = system
        self.running: dict[int, str] = {}
        self.last = 0.0
        if enabled:
            from ..progress import new_bar

            self.tqdm = new_bar(len(tree.nodes), "nodes", "node", leave=True, unit_scale=False)

    def __call__(self, event) -> None:
        if self.tqdm is None:
            return
        name = ",".join(self.system.input_names[j] for j in event.node.inputs)
        if event.finished:
            self.running.pop(event.index, None)
            sol = event.solution
            self.tqdm.write(
                f"  pi_{{{name}}}: {event.iteration} iterations, {sol.sweeps} sweeps, {sol.seconds:.2f} s ({_state_of(sol)})",
                file=sys.stderr,
            )
            self.tqdm.update(1)
        else:
            self.running[event.index] = f"{name} {event.iteration}/{event.max_iter}"
        now = time.monotonic()
        if event.finished or now - self.last > 0.25:
            self.last = now
            self.tqdm.set_postfix_str(" ".join(self.running.values()))

    def close(self) -> None:
        if self.tqdm is not None:
            self.tqdm.close()


def cmd_solve(args: argparse.Namespace) -> int:
    """Handler of ``solve``."""
    from ..synthesis import SolveInterrupted, solve

    out = output_path(args.out)
    system = load_system(args.system)
    tree = read_tree(system, args.tree, allow_joint=True)
    options = solve_options(args, system)
    workers = pool_size(args.workers, len(tree.nodes), oversubscribe=args.oversubscribe)
    confirm_dp(args, system, [tree], options, workers=workers)
    workers = workers_used(args, len(tree.nodes), "nodes")
    bar = _Bar(tree, system, enabled=not args.quiet)
    start = time.perf_counter()
    try:
        policy = solve(
            system, tree, seed=args.seed, progress=bar, workers=workers, oversubscribe=args.oversubscribe, **options
        )
    except SolveInterrupted as stop:
        bar.close()
        partial = stop.policy
        out = save_or_fallback(out, partial.save, "partial policy")
        done = len(partial.solutions)
        print(
            f"decomp-gym: interrupted; saved {done} of {len(tree.nodes)} finished nodes to {out} (incomplete)",
            file=sys.stderr,
        )
        return 130
    bar.close()
    save_or_fallback(out, policy.save, "policy")
    wall = time.perf_counter() - start
    if args.json:
        print(
            json_text(
                {"policy": str(out), "seconds": wall, "parameters": policy.num_parameters, "nodes": policy.summary()}
            )
        )
    else:
        print(f"{tree.notation(system) if tree.is_decomposition else 'joint (undecomposed)'}")
        for row in policy.summary():
            print(
                f"  pi_{{{', '.join(row['inputs'])}}}({', '.join(row['states'])}): {row['grid_points']} points, {row['iterations']} iterations, "
                f"{row['sweeps']} sweeps{_searches(row)}, {row['seconds']:.2f} s, {_state_of(row)}"
            )
        print(f"total {wall:.2f} s, {policy.num_parameters} parameters -> {out}")
    return 0


def _searches(row: dict) -> str:
    """The lazy search's work, where it searched fewer nodes than every node in every iteration."""
    work = row.get("improvements")
    return "" if work is None or work >= row["iterations"] else f" (searches worth {work:.1f} full improvements)"


# ---- shared by rollout and basin -------------------------------------------------------------------


def _policy(system, text: str):
    from ..closedloop import lqr_policy

    if text.lower() == "lqr":
        return lqr_policy(system)
    from ..synthesis import DecomposedPolicy

    if not os.path.exists(text):  # what exists but is not a file (a FIFO, a folder) is refused by the reader
        raise FileNotFoundError(f"no policy file {echo(text)} (pass a .npz from 'decomp-gym solve', or 'lqr')")
    policy = DecomposedPolicy.load(text, system)
    if not policy.complete:
        names = [[system.input_names[j] for j in n.inputs] for n in policy.missing_nodes()]
        raise ValueError(
            f"policy file {text} is incomplete (an interrupted solve); nodes with inputs {names} have no tables"
        )
    return policy


def _closed_loop_env(system, analytic: bool, instead: str):
    """:func:`~decomp_gym.closedloop.env_factory` for a command, saying so on stderr when the analytic model runs
    because the system names no env."""
    from ..closedloop import env_factory

    if not analytic and system.env_id is None:
        print(
            f"decomp-gym: {system.name} names no env (ControlProblem.env_id); using the analytic model instead",
            file=sys.stderr,
        )
    return env_factory(system, analytic=analytic, instead=instead)


def _state(system, values, seed: int) -> np.ndarray:
    if values is None:
        from ..closedloop import sample_states

        return sample_states(system, 1, seed, "state_bounds")[0]
    if len(values) != system.n:
        raise ValueError(f"--state needs {system.n} values ({', '.join(system.state_names)}), got {len(values)}")
    x = np.array(values, dtype=float)
    lo, hi = system.limits[:, 0], system.limits[:, 1]
    bad = np.flatnonzero((x < lo) | (x > hi))
    if bad.size:
        raise ValueError(
            "--state must lie inside limits: "
            + ", ".join(f"{system.state_names[i]}={x[i]:g} not in [{lo[i]:g}, {hi[i]:g}]" for i in bad)
        )
    return x


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("system", help="system name")
    p.add_argument(
        "--policy", required=True, help="policy file from 'decomp-gym solve', or 'lqr' for the joint LQR gain"
    )
    p.add_argument("--seconds", type=float, default=4.0, help="simulated time (default: 4)")
    p.add_argument("--seed", type=seed, default=0, help="seed of sampled initial states (default: 0)")
    p.add_argument("--json", action="store_true", help="print JSON")


def _save_figure(fig, path, what: str) -> None:
    """Write ``fig`` to ``path`` (to a named fallback file if that fails late) and close it."""
    import matplotlib.pyplot as plt

    from ..plots import save_figure

    try:
        save_or_fallback(path, lambda target: save_figure(fig, target), what)
    finally:
        plt.close(fig)


# ---- rollout ---------------------------------------------------------------------------------------


def add_rollout_parser(sub) -> argparse.ArgumentParser:
    """Add ``rollout SYSTEM --policy P``: one closed-loop run in the MuJoCo env."""
    p = sub.add_parser(
        "rollout",
        help="run a policy from one initial state",
        description=(
            "Run a policy in the system's MuJoCo env (PolicyDecomp-<Name>-v0) from one initial state and report\n"
            "success, discounted cost and the final state. Without --state the state is drawn from state_bounds.\n\n"
            "example: decomp-gym rollout cartpole --policy cartpole.npz --state 0 0 2.6 0 --plot run.png --json"
        ),
        formatter_class=_FORMATTER,
    )
    _common(p)
    p.add_argument("--state", type=float, nargs="+", metavar="X", help="initial state, one value per state")
    p.add_argument("--plot", help="write the trajectory as a PNG")
    p.add_argument("--analytic", action="store_true", help="simulate the analytic model (RK4 on f) instead of MuJoCo")
    add_yes_argument(p, "the rollout")
    p.set_defaults(handler=cmd_rollout)
    return p


def cmd_rollout(args: argparse.Namespace) -> int:
    """Handler of ``rollout``."""
    from ..closedloop import plot_trajectories, rollout, simulate_one

    plot = None if args.plot is None else output_path(args.plot, "figure", flag="--plot")
    system = load_system(args.system)
    policy = _policy(system, args.policy)
    x0 = _state(system, args.state, args.seed)
    if not 0 < args.seconds < float("inf"):
        raise ValueError(f"--seconds must be a finite positive number, got {args.seconds}")
    steps = args.seconds / system.dt
    confirm_long(
        steps / ROLLOUT_STEPS_PER_SECOND["analytic" if args.analytic else "env"],
        f"a rollout of {args.seconds:g} s ({steps:,.0f} steps)",
        args.yes,
        " (or fewer --seconds)",
    )
    factory = _closed_loop_env(system, args.analytic, "pass --analytic to simulate the analytic model")
    if factory is None:
        traj = simulate_one(policy, x0, system, seconds=args.seconds)
        source = "analytic"
    else:
        traj = rollout(policy, factory, x0, system, seconds=args.seconds)
        source = "mujoco"
    if plot is not None:
        title = f"{system.name} ({source}) from {np.array2string(x0, precision=3)}"
        _save_figure(plot_trajectories({args.policy: traj}, system, None, title=title), plot, "trajectory plot")
    if args.json:
        print(json_text({**traj.to_dict(), "simulator": source}))
    else:
        print(
            f"{'success' if traj.success else 'failure'}{' (left the limits)' if traj.terminated else ''}: cost {traj.cost:.6g} over {traj.seconds_simulated:.3f} s ({source})"
        )
        print("final state: " + ", ".join(f"{n}={v:.4g}" for n, v in zip(system.state_names, traj.final_state)))
    return 0


# ---- basin -----------------------------------------------------------------------------------------


def add_basin_parser(sub) -> argparse.ArgumentParser:
    """Add ``basin SYSTEM --policy P``: the share of initial states that reach the goal."""
    p = sub.add_parser(
        "basin",
        help="estimate a policy's basin of attraction",
        description=(
            "Estimate the basin of attraction: the share of initial states, uniform in limits, whose run ends\n"
            "within the goal tolerance. The analytic model runs all states at once; --env runs each in MuJoCo.\n"
            "--slice A B maps success over a grid of two states (the others at the goal) instead.\n\n"
            "example: decomp-gym basin cartpole --policy cartpole.npz --samples 500 --json\n"
            "example: decomp-gym basin manipulator --policy ga.npz --slice theta_1 dtheta_1 --points 21 --plot basin.png"
        ),
        formatter_class=_FORMATTER,
    )
    _common(p)
    p.add_argument("--samples", type=int, default=200, help="initial states (default: 200)")
    p.add_argument(
        "--bounds", choices=["limits", "state_bounds"], default="limits", help="box the initial states are drawn from"
    )
    p.add_argument("--env", action="store_true", help="run each state in the MuJoCo env (slower)")
    p.add_argument(
        "--through-limits",
        action="store_true",
        help="analytic runs may leave limits on the way and still succeed (the envs stop there)",
    )
    p.add_argument("--slice", nargs=2, metavar=("A", "B"), help="a 2-D map over states A and B")
    p.add_argument("--points", type=int, default=21, help="grid points per state of --slice (default: 21)")
    p.add_argument("--plot", help="write the --slice map as a PNG")
    p.add_argument(
        "--out",
        metavar="FILE",
        help="write the result as JSON, atomically: the figures, every initial state and whether it succeeded; an "
        "interrupted run writes the states done ('complete': false)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    add_yes_argument(p, "the runs")
    p.set_defaults(handler=cmd_basin)
    return p


def _basin_record(args, system, result) -> dict:
    """What ``basin --out`` writes: the command's settings, the figures, and every initial state with its outcome."""
    from ..fileformat import format_tag

    return {
        **format_tag("basin", 1),
        "system": system.name,
        "policy": args.policy,
        "simulator": "mujoco" if args.env else "analytic",
        "seconds_simulated": args.seconds,
        "seed": args.seed,
        "bounds": None if args.slice else args.bounds,
        "slice": list(args.slice) if args.slice else None,
        **result.to_dict(),
        "states": np.asarray(result.states).tolist(),
        "success": np.asarray(result.success, dtype=bool).tolist(),
    }


def cmd_basin(args: argparse.Namespace) -> int:
    """Handler of ``basin``."""
    from ..closedloop import BasinInterrupted, basin, basin_slice, plot_basin
    from ..io import write_json_atomic
    from ..progress import new_bar

    plot = None if args.plot is None else output_path(args.plot, "figure", flag="--plot")
    out = None if args.out is None else output_path(args.out)
    system = load_system(args.system)
    policy = _policy(system, args.policy)
    if args.samples < 1:
        raise ValueError(f"--samples must be a positive integer, got {args.samples}")
    if args.plot and not args.slice:
        raise ValueError("--plot draws a --slice map; pass --slice A B")
    if args.env and args.through_limits:
        raise ValueError("--through-limits needs the analytic model; the MuJoCo envs stop at the limits")
    if not 0 < args.seconds < float("inf"):
        raise ValueError(f"--seconds must be a finite positive number, got {args.seconds}")
    runs = args.points**2 if args.slice else args.samples
    rate = BASIN_STEPS_PER_SECOND["env" if args.env else "analytic"]
    confirm_long(
        runs * args.seconds / system.dt / rate,
        f"{runs:,} closed-loop runs of {args.seconds:g} s ({'MuJoCo' if args.env else 'analytic'})",
        args.yes,
        " (or fewer --samples / --points)",
    )
    if args.slice and args.points < 2:
        raise ValueError(f"--points must be at least 2, got {args.points}")
    env = _closed_loop_env(system, not args.env, "drop --env to run the analytic model")
    bar = new_bar(runs, f"basin {system.name}", "run", enabled=not args.no_progress, unit_scale=False)
    run = dict(env=env, seconds=args.seconds, stop_outside_limits=not args.through_limits)
    run["progress"] = lambda done, _: bar.update_to(done)
    try:
        if args.slice:
            result = basin_slice(policy, system, states=tuple(args.slice), points=args.points, **run)
        else:
            result = basin(policy, system, samples=args.samples, seed=args.seed, bounds=args.bounds, **run)
    except BasinInterrupted as stop:
        result = stop.basin
    finally:
        bar.close()
    if out is not None:
        save_or_fallback(out, lambda path: write_json_atomic(path, _basin_record(args, system, result)), "basin")
    if plot is not None and result.complete:
        _save_figure(plot_basin({args.policy: result}, system, None), plot, "basin map")
    if args.json:
        print(json_text(result.to_dict()))
    else:
        print(
            f"{100 * result.success_rate:.1f}% of {result.success.size} initial states reach the goal "
            f"({result.seconds:.1f} s, {'mujoco' if env else 'analytic'})"
            + ("" if result.complete else f"; interrupted after {result.success.size} of {result.planned} runs")
        )
    if not result.complete:
        kept = f"; kept in {out}" if out is not None else ""
        print(
            f"decomp-gym: basin interrupted after {result.success.size} of {result.planned} runs{kept}",
            file=sys.stderr,
        )
        return 130
    return 0


# ---- true-error ------------------------------------------------------------------------------------

EVALUATION_SECONDS_PER_POINT = 2e-5
"""Rough seconds per grid point of one policy evaluation on the full grid (the stencils, then a few hundred
sweeps from the optimal value), for ``true-error``'s projection."""


def add_true_error_parser(sub) -> argparse.ArgumentParser:
    """Add ``true-error SYSTEM --optimal JOINT --policy P...``: the true value error of decompositions."""
    p = sub.add_parser(
        "true-error",
        help="measure decompositions' true value error against the optimal (joint) policy",
        description=(
            "Evaluate each policy on the full system's grid of the optimal policy (a 'solve SYSTEM joint' file):\n"
            "policy evaluation only, with the optimal solve's backups, sweeps and tolerance. err_true is the mean\n"
            "over state_bounds of V_delta - V* (what err_lqr estimates), relative the mean of (V_delta - V*) / V*.\n"
            "A policy file of a decomposition also gets its err_lqr and err_lqr / err_true. --closed-loop adds the\n"
            "discounted cost from seeded starts in the MuJoCo env (--analytic: the model) against the optimal\n"
            "policy's: (mean J_delta - mean J*) / mean J*.\n\n"
            "example: decomp-gym solve cartpole joint --num-points 9 --out joint.npz\n"
            "example: decomp-gym solve cartpole '[pi_{F}(x, dx), pi_{tau}(theta, dtheta)]' --num-points 9 --out d.npz\n"
            "example: decomp-gym true-error cartpole --optimal joint.npz --policy d.npz lqr --closed-loop --json"
        ),
        formatter_class=_FORMATTER,
    )
    p.add_argument("system", help="system name")
    p.add_argument("--optimal", required=True, help="the joint policy file ('decomp-gym solve SYSTEM joint')")
    p.add_argument(
        "--policy", required=True, nargs="+", metavar="P", help="policy files from 'decomp-gym solve', or 'lqr'"
    )
    p.add_argument("--closed-loop", action="store_true", help="also the closed-loop cost against the optimal policy's")
    p.add_argument("--analytic", action="store_true", help="closed loop on the analytic model instead of MuJoCo")
    p.add_argument("--starts", type=positive_int, default=30, help="closed-loop starts in state_bounds (default: 30)")
    p.add_argument("--seconds", type=positive_float, default=4.0, help="closed-loop horizon (default: 4)")
    p.add_argument("--seed", type=seed, default=0, help="seed of the closed-loop starts (default: 0)")
    p.add_argument("--json", action="store_true", help="print JSON")
    add_yes_argument(p, "the evaluations")
    p.set_defaults(handler=cmd_true_error)
    return p


def cmd_true_error(args: argparse.Namespace) -> int:
    """Handler of ``true-error``."""
    from ..estimate import closed_loop_true_error, estimate, true_value_error
    from ..synthesis import DecomposedPolicy

    system = load_system(args.system)
    if not os.path.isfile(args.optimal):
        raise FileNotFoundError(f"no policy file {args.optimal!r} (pass a file of 'decomp-gym solve SYSTEM joint')")
    optimal = DecomposedPolicy.load(args.optimal, system)
    policies = [(text, _policy(system, text)) for text in args.policy]
    points = optimal.solutions[0].grid.size if optimal.solutions else 0
    confirm_long(
        EVALUATION_SECONDS_PER_POINT * points * len(policies),
        f"{len(policies)} policy evaluation(s) on {points:,} grid points",
        args.yes,
        " (or solve the joint policy on a coarser grid: --num-points)",
    )
    env = _closed_loop_env(system, args.analytic or not args.closed_loop, "pass --analytic to run the analytic model")
    rows = []
    for text, policy in policies:
        got = true_value_error(policy, optimal)
        row = {"policy": text, **got.to_dict()}
        tree = getattr(policy, "tree", None)
        if tree is not None and tree.is_decomposition:
            lqr = estimate(system, tree).err_lqr
            row["tree"] = tree.notation(system)
            row["err_lqr"] = lqr
            row["err_lqr_over_err_true"] = lqr / got.err_true if got.err_true > 0 else None
        if args.closed_loop:
            cl = closed_loop_true_error(
                policy, optimal, system, env=env, starts=args.starts, seed=args.seed, seconds=args.seconds
            )
            row["closed_loop"] = cl.to_dict()
        rows.append(row)
    if args.json:
        print(json_text({"system": system.name, "optimal": args.optimal, "policies": rows}))
        return 0
    for row in rows:
        line = f"{row['policy']}: err_true {row['err_true']:.6g}, relative {row['relative']:.4g} (mean V* {row['mean_optimal']:.6g}, {row['sweeps']} sweeps)"
        if "err_lqr" in row:
            ratio = row["err_lqr_over_err_true"]
            line += f"; err_lqr {row['err_lqr']:.6g}" + (
                f", err_lqr / err_true {ratio:.3g}" if ratio is not None else ""
            )
        if "closed_loop" in row:
            cl = row["closed_loop"]
            line += f"; closed loop ({cl['simulator']}, {cl['starts']} starts): {cl['err_true_cl']:+.4g} ({cl['cost']:.5g} against {cl['optimal_cost']:.5g}, success {100 * cl['success_rate']:.0f}% / {100 * cl['optimal_success_rate']:.0f}%)"
        print(line)
    return 0
