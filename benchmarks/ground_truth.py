"""The DP's ground truth on the biped: the optimal (joint) policy, the true value error of decompositions, and
the input search that makes the joint solve affordable.

Usage::

    python benchmarks/ground_truth.py search --points 5 --variants coordinate grid local   # searches, small grid
    python benchmarks/ground_truth.py joint --out results/biped_joint.npz                  # hours on 2 cores
    python benchmarks/ground_truth.py joint --out results/biped_joint.npz --resume         # after a stop
    python benchmarks/ground_truth.py trees --optimal results/biped_joint.npz              # the truth table
    python benchmarks/ground_truth.py joint --points 7 --out results/biped_joint7.npz      # a coarse try
    python benchmarks/ground_truth.py solve --label heuristic --tree "$HEURISTIC" --out results/biped_joint/tree_04.npz

``search`` solves the biped's joint problem on a small grid (``--points`` per state) once per input search:
``grid`` (every combination of each input's levels, then the refinements: the full search), ``coordinate``
(input by input, the default) and ``local`` (``local_search``: once the policy settles, around each node's
action only). It prints each one's wall and CPU seconds, iterations and sweeps, and measures it against the
full search: the true value error of its policy with the full search's policy as the optimum
(:func:`decomp_gym.estimate.true_value_error`; the same grid, backups and tolerance), and the closed loop from
200 seeded starts in ``state_bounds`` (analytic model, 4 s).

``joint`` solves the joint problem (6 states, 4 inputs) on the paper's grid (13,216,476 points, 52,865,904
policy parameters) or on ``--points``, by the default solver (``--set key=value`` changes its settings). The
node's memory is estimated and a node that would not fit is refused before it starts. It prints a line per
iteration (policy change, share of the grid searched, sweeps, the evaluation's tolerance, wall and CPU
seconds), checkpoints the policy and value every ``--checkpoint-minutes`` (atomically; ``--resume`` starts
from the checkpoint, the counts carried on), and at the end writes the policy file (``--out``, keep it out of
git) and its figures (wall, CPU, peak resident memory, iterations, sweeps, converged) into ``--json``. Ctrl-C or
SIGTERM stops it after writing the checkpoint (exit status 130 or 143).

``solve`` solves one tree on the paper's grid (or ``--points``) with a line per iteration, saves its policy
and records its wall and CPU seconds, peak memory and per-node figures. ``trees`` solves the paper's four biped trees and the certified top 10 (the rows of
``benchmarks/estimates_biped.json``, 11 distinct trees) on the optimal policy's grid (a policy file already in
the folder, ``tree_NN.npz`` in the rows' order, is used as it is), saves each policy next to the optimal one, and measures per tree ``err_lqr``, ``err_true`` (mean over ``state_bounds`` of ``V_delta -
V*``), the relative error, ``err_lqr / err_true`` and the closed-loop version in the MuJoCo env (``--starts``
seeded starts, discounted cost against the optimal policy's); then the Spearman rank correlation of
``err_lqr`` against ``err_true`` and every pair of trees that ``err_lqr`` orders the other way. The JSON is
rewritten after every tree. Timings are wall seconds of this machine; on a shared one they move with the load.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import signal
import sys
import time
from pathlib import Path

import numpy as np
from key_values import key_values

from decomp_gym.io import atomic_path
from decomp_gym.progress import solve_progress_lines
from decomp_gym.synthesis import DecomposedPolicy, Settings, solve
from decomp_gym.synthesis.semi_lagrangian import SemiLagrangianRun
from decomp_gym.systems import get_system
from decomp_gym.tree import InputTree, parse_tree

HERE = Path(__file__).resolve().parent
TREES_FROM = HERE / "estimates_biped.json"


def _write_json(path, data) -> None:
    with atomic_path(path) as tmp, open(tmp, "w") as handle:
        json.dump(data, handle, indent=1)


def _cpu() -> float:
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def _peak_bytes() -> int:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


class _Stop(Exception):
    """SIGTERM, as an exception the loops can catch."""


def _on_sigterm(signum, frame):
    raise _Stop


# ---- joint ------------------------------------------------------------------------------------------


def _checkpoint(path: Path, run: SemiLagrangianRun, wall: float, cpu: float) -> None:
    with atomic_path(path, suffix=".npz") as tmp:
        np.savez(
            tmp,
            policy=run.policy,
            value=np.asarray(run.value, dtype=np.float64),
            counts=np.array([run.iteration, run.total_sweeps, run.searched]),
            figures=np.array([run.policy_change, wall, cpu]),
        )


def joint(args) -> int:
    system = get_system("biped")
    options = key_values(args.set)
    if args.points:
        options["num_points"] = args.points[0] if len(args.points) == 1 else args.points
    settings = Settings.for_system(system, **options)
    tree = InputTree.undecomposed(system.n, system.m)
    node = tree.nodes[0]
    out = Path(args.out)
    ckpt = out.with_suffix(".checkpoint.npz")
    start_policy = start_value = None
    done_wall = done_cpu = 0.0
    counts = (0, 0, 0)
    change = np.inf
    if args.resume and ckpt.is_file():
        with np.load(ckpt, allow_pickle=False) as data:
            start_policy, start_value = data["policy"], data["value"]
            counts = tuple(int(v) for v in data["counts"])
            change, done_wall, done_cpu = (float(v) for v in data["figures"])
        print(f"resuming from {ckpt}: iteration {counts[0]}, {done_wall:.0f} s wall so far", file=sys.stderr)
    t0, c0 = time.perf_counter(), _cpu()
    run = SemiLagrangianRun(
        system, node, [], settings, np.random.default_rng(0), policy=start_policy, value=start_value
    )
    run.iteration, run.total_sweeps, run.searched = counts
    run.policy_change = change
    setup = time.perf_counter() - t0
    print(
        f"joint biped: {run.grid.size:,} points, {len(node.inputs)} inputs, {run.C} corners; setup {setup:.0f} s; "
        f"settings {settings.to_dict()['solver']}",
        file=sys.stderr,
        flush=True,
    )
    last = time.perf_counter()
    signal.signal(signal.SIGTERM, _on_sigterm)

    def elapsed():
        return done_wall + time.perf_counter() - t0, done_cpu + _cpu() - c0

    try:
        while True:
            sweeps = run.total_sweeps
            finished = run.iterate()
            wall, cpu = elapsed()
            print(
                f"iteration {run.iteration}: change {run.policy_change:.3g}, searched {run.last_searched:.1%}, "
                f"{run.total_sweeps - sweeps} sweeps to {run.last_tolerance:.2g}, stable {run.stable}; "
                f"{wall:.0f} s wall, {cpu:.0f} s CPU, peak {_peak_bytes() / 2**30:.2f} GiB",
                file=sys.stderr,
                flush=True,
            )
            if finished:
                break
            if time.perf_counter() - last > 60 * args.checkpoint_minutes:
                _checkpoint(ckpt, run, *elapsed())
                last = time.perf_counter()
    except (KeyboardInterrupt, _Stop) as exc:
        _checkpoint(ckpt, run, *elapsed())
        print(f"stopped; checkpoint {ckpt} (resume with --resume)", file=sys.stderr)
        return 143 if isinstance(exc, _Stop) else 130
    sol = run.solution()
    wall, cpu = elapsed()
    policy = DecomposedPolicy(system, tree, settings, (sol,), 0)
    policy.save(out)
    figures = {
        "policy": str(out),
        "grid_points": run.grid.size,
        "parameters": policy.num_parameters,
        "wall": wall,
        "cpu": cpu,
        "peak_bytes": _peak_bytes(),
        "iterations": sol.iterations,
        "sweeps": sol.sweeps,
        "searched_grids": sol.improvements,
        "converged": sol.converged,
        "value_residual": sol.value_residual,
        "settings": settings.to_dict(),
        "load_at_end": os.getloadavg()[0],
        "resumed": bool(args.resume and done_wall > 0),
    }
    print(json.dumps({k: v for k, v in figures.items() if k != "settings"}), flush=True)
    if args.json:
        data = json.loads(Path(args.json).read_text()) if Path(args.json).is_file() else {}
        data[f"joint_{run.grid.size}"] = figures
        _write_json(args.json, data)
    if ckpt.is_file():
        ckpt.unlink()
    return 0


# ---- one tree ---------------------------------------------------------------------------------------


def one_tree(args) -> int:
    system = get_system("biped")
    tree = parse_tree(args.tree, system)
    options = key_values(args.set)
    if args.points:
        options["num_points"] = args.points[0] if len(args.points) == 1 else args.points
    settings = Settings.for_system(system, **options)
    signal.signal(signal.SIGTERM, _on_sigterm)
    t, c = time.perf_counter(), _cpu()
    try:
        policy = solve(system, tree, settings, seed=0, progress=solve_progress_lines(f"  {args.label}: ", every=0))
    except (KeyboardInterrupt, _Stop) as exc:
        print("stopped (a node's run keeps no checkpoint)", file=sys.stderr)
        return 143 if isinstance(exc, _Stop) else 130
    wall, cpu = time.perf_counter() - t, _cpu() - c
    policy.save(args.out)
    figures = {
        "tree": tree.notation(system),
        "policy": args.out,
        "wall": wall,
        "cpu": cpu,
        "peak_bytes": _peak_bytes(),
        "nodes": policy.summary(),
        "load_at_end": os.getloadavg()[0],
    }
    print(json.dumps(figures), flush=True)
    if args.json:
        data = json.loads(Path(args.json).read_text()) if Path(args.json).is_file() else {}
        data[f"solve_{args.label}_{policy.solutions[-1].grid.size}"] = figures
        _write_json(args.json, data)
    return 0


# ---- search -----------------------------------------------------------------------------------------


SEARCHES = {"coordinate": {}, "grid": {"improvement": "grid"}, "local": {"local_search": True}}


def search(args) -> int:
    from decomp_gym.closedloop import sample_states, simulate
    from decomp_gym.estimate import true_value_error

    system = get_system("biped")
    tree = InputTree.undecomposed(system.n, system.m)
    x0 = sample_states(system, 200, np.random.default_rng(0), "state_bounds")
    common = key_values(args.set)
    rows, policies = {}, {}
    for name in args.variants:
        options = {**common, **SEARCHES[name], "num_points": args.points}
        t, c = time.perf_counter(), _cpu()
        policy = solve(system, tree, seed=0, **options)
        wall, cpu = time.perf_counter() - t, _cpu() - c
        sol = policy.solutions[0]
        runs = simulate(policy, x0, system, record=False)
        policies[name] = policy
        rows[name] = {
            "options": options,
            "wall": wall,
            "cpu": cpu,
            "iterations": sol.iterations,
            "sweeps": sol.sweeps,
            "searched_grids": sol.improvements,
            "converged": sol.converged,
            "success": float(np.mean(runs.success)),
            "cost": float(np.mean(runs.costs)),
        }
        print(f"{name}: {json.dumps(rows[name])}", flush=True)
    reference = "grid" if "grid" in policies else args.variants[0]
    for name, policy in policies.items():
        got = true_value_error(policy, policies[reference])
        rows[name][f"err_true_against_{reference}"] = got.err_true
        rows[name][f"relative_against_{reference}"] = got.relative
        rows[name]["mean_value"] = got.mean_value
        print(
            f"{name}: {rows[name]['cpu']:.1f} s CPU ({rows[name]['cpu'] / rows[reference]['cpu']:.2f} of {reference}'s), "
            f"{rows[name]['iterations']} iterations, err_true against {reference} {got.err_true:.4g} "
            f"(relative {got.relative:.3g}), mean V {got.mean_value:.5g}; closed loop {100 * rows[name]['success']:.1f}% "
            f"success, mean cost {rows[name]['cost']:.4g}",
            flush=True,
        )
    if args.json:
        data = json.loads(Path(args.json).read_text()) if Path(args.json).is_file() else {}
        data[f"search_{args.points}"] = {"load_at_end": os.getloadavg()[0], "rows": rows}
        _write_json(args.json, data)
    return 0


# ---- trees ------------------------------------------------------------------------------------------


def _paper_and_top_trees(path: Path, system) -> list[tuple[str, object]]:
    rows = json.loads(path.read_text())["rows"]
    return [(row["label"], parse_tree(row["tree"], system)) for row in rows]


def _discordant(names, lqr, true) -> list[list[str]]:
    """Pairs that err_lqr strictly orders one way and err_true the other."""
    out = []
    for i in range(len(names)):
        for j in range(i + 1, len(names)):
            if (lqr[i] - lqr[j]) * (true[i] - true[j]) < 0:
                lo, hi = (i, j) if lqr[i] < lqr[j] else (j, i)
                out.append([names[lo], names[hi]])
    return out


def trees(args) -> int:
    from scipy.stats import spearmanr

    from decomp_gym.closedloop import env_factory
    from decomp_gym.estimate import closed_loop_true_error, estimate, true_value_error

    system = get_system("biped")
    optimal = DecomposedPolicy.load(args.optimal, system)
    folder = Path(args.policies) if args.policies else Path(args.optimal).with_suffix("")
    folder.mkdir(parents=True, exist_ok=True)
    options = {**key_values(args.set), "num_points": list(optimal.settings.num_points)}
    env = env_factory(system, analytic=not args.starts)
    json_path = Path(args.json) if args.json else None
    data = json.loads(json_path.read_text()) if json_path and json_path.is_file() else {}
    key = f"trees_{optimal.solutions[0].grid.size}"
    table = data.get(key, {"rows": []}) if args.resume else {"rows": []}
    done = {row["tree"] for row in table["rows"]}
    signal.signal(signal.SIGTERM, _on_sigterm)
    seen = set()
    try:
        if args.starts:
            opt_cl = closed_loop_true_error(optimal, optimal, system, env=env, starts=args.starts, seed=args.seed)
            table["optimal_closed_loop"] = opt_cl.to_dict()
        for label, tree in _paper_and_top_trees(Path(args.trees_from), system):
            notation = tree.notation(system)
            if notation in seen:
                continue
            seen.add(notation)
            if notation in done:
                continue
            path = folder / f"tree_{len(seen):02d}.npz"
            t, c = time.perf_counter(), _cpu()
            policy = DecomposedPolicy.load(path, system) if path.is_file() else None
            if policy is not None and policy.tree.notation(system) != notation:
                raise ValueError(f"{path} holds another tree ({policy.tree.notation(system)}), not {notation}")
            if policy is None:
                policy = solve(
                    system, tree, seed=0, progress=solve_progress_lines(f"  {label}: ", every=30.0), **options
                )
                policy.save(path)
            solve_wall, solve_cpu = time.perf_counter() - t, _cpu() - c
            got = true_value_error(policy, optimal)
            lqr = estimate(system, tree).err_lqr
            row = {
                "label": label,
                "tree": notation,
                "policy": str(path),
                "solve_wall": solve_wall,
                "solve_cpu": solve_cpu,
                "nodes": policy.summary(),
                "err_lqr": lqr,
                **got.to_dict(),
                "err_lqr_over_err_true": lqr / got.err_true if got.err_true > 0 else None,
            }
            if args.starts:
                row["closed_loop"] = closed_loop_true_error(
                    policy, optimal, system, env=env, starts=args.starts, seed=args.seed
                ).to_dict()
            table["rows"].append(row)
            print(
                f"{label}: err_lqr {lqr:.5g}, err_true {got.err_true:.5g} (relative {got.relative:.4g}), ratio "
                f"{row['err_lqr_over_err_true']}, solve {solve_wall:.0f} s"
                + (f", closed loop {row['closed_loop']['err_true_cl']:+.4g}" if args.starts else ""),
                flush=True,
            )
            _summarise(table)
            if json_path:
                data[key] = table
                _write_json(json_path, data)
    except (KeyboardInterrupt, _Stop) as exc:
        print("stopped; the finished trees are in the JSON (resume with --resume)", file=sys.stderr)
        return 143 if isinstance(exc, _Stop) else 130
    rows = table["rows"]
    if len(rows) > 2:
        rho, p = spearmanr([r["err_lqr"] for r in rows], [r["err_true"] for r in rows])
        print(f"Spearman rho(err_lqr, err_true) = {rho:.3f} (p = {p:.3g}) over {len(rows)} trees", flush=True)
        print(f"err_lqr orders these pairs (lower first) the other way: {table['discordant']}", flush=True)
    return 0


def _summarise(table: dict) -> None:
    from scipy.stats import spearmanr

    rows = table["rows"]
    if len(rows) < 3:
        return
    names = [r["label"] for r in rows]
    lqr, true = [r["err_lqr"] for r in rows], [r["err_true"] for r in rows]
    rho, p = spearmanr(lqr, true)
    table["spearman"] = {"rho": float(rho), "p": float(p), "trees": len(rows)}
    table["discordant"] = _discordant(names, lqr, true)
    if all("closed_loop" in r for r in rows):
        rho_cl, p_cl = spearmanr(lqr, [r["closed_loop"]["err_true_cl"] for r in rows])
        table["spearman_closed_loop"] = {"rho": float(rho_cl), "p": float(p_cl), "trees": len(rows)}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("joint", help="the biped's optimal (joint) policy")
    p.add_argument("--points", type=int, nargs="+", help="grid points per state (default: the paper's grid)")
    p.add_argument("--set", nargs="+", metavar="KEY=VALUE", help="solver settings")
    p.add_argument("--out", default="results/biped_joint.npz", help="the policy file (keep it out of git)")
    p.add_argument("--resume", action="store_true", help="start from the checkpoint next to --out")
    p.add_argument("--checkpoint-minutes", type=float, default=15.0)
    p.add_argument("--json", default=str(HERE / "ground_truth_biped.json"))
    p.set_defaults(handler=joint)
    p = sub.add_parser("solve", help="one tree's policies, with a line per iteration")
    p.add_argument("--tree", required=True, help="the decomposition (notation or JSON)")
    p.add_argument("--label", default="tree")
    p.add_argument("--points", type=int, nargs="+", help="grid points per state (default: the paper's grid)")
    p.add_argument("--set", nargs="+", metavar="KEY=VALUE", help="solver settings")
    p.add_argument("--out", required=True, help="the policy file (keep it out of git)")
    p.add_argument("--json", default=str(HERE / "ground_truth_biped.json"))
    p.set_defaults(handler=one_tree)
    p = sub.add_parser("search", help="the input searches on a small grid, against the full search")
    p.add_argument("--points", type=int, default=5)
    p.add_argument("--variants", nargs="+", choices=list(SEARCHES), default=list(SEARCHES))
    p.add_argument("--set", nargs="+", metavar="KEY=VALUE")
    p.add_argument("--json", default=str(HERE / "ground_truth_biped.json"))
    p.set_defaults(handler=search)
    p = sub.add_parser("trees", help="the true value error of the paper's trees and the certified top 10")
    p.add_argument("--optimal", required=True, help="the joint policy file")
    p.add_argument("--trees-from", default=str(TREES_FROM), help="a JSON with rows of trees (label, tree)")
    p.add_argument("--policies", help="folder of the trees' policy files (default: next to --optimal)")
    p.add_argument("--set", nargs="+", metavar="KEY=VALUE", help="solver settings of the trees")
    p.add_argument("--starts", type=int, default=30, help="closed-loop starts in the MuJoCo env (0: none)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--resume", action="store_true", help="keep the trees already in the JSON")
    p.add_argument("--json", default=str(HERE / "ground_truth_biped.json"))
    p.set_defaults(handler=trees)
    args = parser.parse_args(argv)
    return args.handler(args)


if __name__ == "__main__":
    sys.exit(main())
