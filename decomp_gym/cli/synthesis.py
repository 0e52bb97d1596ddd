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
    "cmd_basin",
    "cmd_rollout",
    "cmd_solve",
    "add_dp_arguments",
    "solve_options",
]

_FORMATTER = argparse.RawDescriptionHelpFormatter


def _gtol(text: str):
    if text.lower() == "none":
        return None
    try:
        return float(text)
    except ValueError:
        raise ValueError(f"--gtol must be a positive number or 'none', got {text!r}") from None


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
            "minimises each input deterministically; --method paper is SPEC section 4's scheme (--samples,\n"
            "--max-policy-iter and --gtol apply to it). Each node reports its iterations, sweeps, last policy\n"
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
    add_dp_arguments(p)
    p.add_argument(
        "--array-backend", choices=["numpy", "torch"], help="the array library the sweeps run on (default: numpy)"
    )
    p.add_argument("--device", help="torch device for --array-backend torch (e.g. cuda)")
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


def add_dp_arguments(p: argparse.ArgumentParser, what: str = "a DP") -> None:
    """The DP settings shared by ``solve``, ``solve-batch`` and ``design`` (read back by :func:`solve_options`), and
    ``--yes`` for ``what``."""
    p.add_argument(
        "--num-points",
        type=int,
        nargs="+",
        metavar="K",
        help="grid points per state: one value for all, or one per state",
    )
    p.add_argument(
        "--samples",
        type=int,
        nargs="+",
        metavar="K",
        help="action samples per input: one value for all, or one per input",
    )
    p.add_argument("--max-iter", type=int, help="policy iterations per node (default: the system's)")
    p.add_argument("--max-policy-iter", type=int, help="Bellman sweeps per evaluation (default: the system's)")
    p.add_argument("--gtol", help="evaluation tolerance, or 'none' to run every sweep (default: the system's)")
    p.add_argument("--method", choices=["semi_lagrangian", "paper"], help="DP solver (default: semi_lagrangian)")
    p.add_argument(
        "--max-memory",
        type=byte_size,
        metavar="SIZE",
        help="memory a node may use, e.g. 8G (default: the memory available)",
    )
    p.add_argument(
        "--max-node-points",
        type=positive_int,
        metavar="G",
        help="semi-Lagrangian: coarsen nodes over G grid points (default: none)",
    )
    p.add_argument(
        "--h-max",
        type=positive_float,
        metavar="SECONDS",
        help="semi-Lagrangian: longest backup step (default: the system's recommended setting, else 0.01; the "
        "quadcopter's is 0.05)",
    )
    p.add_argument(
        "--value-tol",
        type=positive_float,
        metavar="TOL",
        help="semi-Lagrangian: relative evaluation tolerance (default: 1e-6)",
    )
    p.add_argument(
        "--search-margin",
        type=positive_float,
        metavar="TOL",
        help="semi-Lagrangian: an action is replaced only where a candidate's one-step value is lower by more than "
        "TOL times max|V| (default: 1e-5)",
    )
    p.add_argument(
        "--full-search",
        dest="lazy_search",
        action="store_false",
        default=None,
        help="semi-Lagrangian: search every grid node in every improvement (default: after a full improvement, only "
        "the nodes near a change, until a full one decides)",
    )
    p.add_argument(
        "--threads",
        type=positive_int,
        help="semi-Lagrangian: threads that run the improvement's chunks, and the evaluation's blocks, at once "
        "(default: 1)",
    )
    p.add_argument(
        "--evaluation-blocks",
        type=positive_int,
        metavar="N",
        help="semi-Lagrangian: sweep the evaluation in N blocks at once (default: --threads); the result depends on N, "
        "not on --threads",
    )
    p.add_argument(
        "--interpolation",
        choices=["auto", "simplex", "multilinear"],
        help="semi-Lagrangian: value interpolation (default: auto)",
    )
    p.add_argument(
        "--improvement",
        choices=["coordinate", "random"],
        help="semi-Lagrangian: deterministic search or random draws (default: coordinate)",
    )
    p.add_argument(
        "--boundary",
        choices=["clip", "exit"],
        help="semi-Lagrangian: a step that leaves the limits is clipped back (clip, SPEC section 4) or ends the run "
        "at the exit value (exit) (default: clip)",
    )
    p.add_argument("--dtype", choices=["float64", "float32"], help="precision of the sweeps (default: float64)")
    add_yes_argument(p, what)


def solve_options(args, system) -> dict:
    """The :func:`~decomp_gym.synthesis.solve` settings given on the command line."""
    options = {}
    for flag, key, size in (("num_points", "num_points", system.n), ("samples", "num_action_samples", system.m)):
        value = getattr(args, flag)
        if value is not None:
            if len(value) not in (1, size):
                raise ValueError(
                    f"--{flag.replace('_', '-')} takes 1 or {size} values for {system.name}, got {len(value)}"
                )
            options[key] = value[0] if len(value) == 1 else tuple(value)
    for key in (
        "max_iter",
        "max_policy_iter",
        "dtype",
        "device",
        "method",
        "max_memory",
        "h_max",
        "value_tol",
        "search_margin",
        "lazy_search",
        "threads",
        "evaluation_blocks",
        "interpolation",
        "improvement",
        "max_node_points",
        "boundary",
    ):
        if getattr(args, key, None) is not None:
            options[key] = getattr(args, key)
    array_backend = getattr(args, "array_backend", None)
    if array_backend is not None:
        options["backend"] = array_backend  # Settings.backend: the array library
    if args.gtol is not None:
        options["gtol"] = _gtol(args.gtol)
    if args.device is not None and array_backend != "torch":
        raise ValueError(f"--device {args.device} needs --array-backend torch (the numpy backend runs on the CPU)")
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


def _env_factory(system, instead: str):
    """A factory of the system's control env (``system.env_id``), or None (with a message) for a system that names
    none; an env that cannot be made (MuJoCo missing or broken) is a ``ValueError`` that names ``instead``."""
    from ..workflow.verify import checked_env_factory

    if system.env_id is None:
        print(
            f"decomp-gym: {system.name} names no env (ControlProblem.env_id); using the analytic model instead",
            file=sys.stderr,
        )
        return None
    return checked_env_factory(system, instead)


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
    factory = None if args.analytic else _env_factory(system, "pass --analytic to simulate the analytic model")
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
    env = _env_factory(system, "drop --env to run the analytic model") if args.env else None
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
