"""DP policy-compute time on this CPU for the paper's decompositions, next to the paper's GPU times.

Usage::

    python benchmarks/synthesis.py                       # every case (full runs where they fit the budget)
    python benchmarks/synthesis.py --cases biped-ga manipulator-ga
    python benchmarks/synthesis.py --cases biped-ga --variants evaluation=jacobi improvement=random interpolation=simplex
    python benchmarks/synthesis.py --cases quadcopter-pareto --set num_points=5 h_max=0.05 --no-paper
    python benchmarks/synthesis.py --cases biped-heuristic --probe-iters 3
    python benchmarks/synthesis.py --cases biped-ga manipulator-ga manipulator-mcts --no-paper --variants fused=false
    python benchmarks/synthesis.py --cases quadcopter-pareto quadcopter-mcts --profile --set h_max=0.05
    python benchmarks/synthesis.py --cases manipulator-mcts --no-paper --variants lazy_search=false,search_margin=1e-6

Each case runs the semi-Lagrangian solver (the default; ``--set`` changes its settings, ``--variants``
adds runs with one choice changed: Jacobi against Gauss-Seidel, random draws against the deterministic
improvement, simplex against multilinear interpolation), each in a forked process that reports its
wall and CPU seconds and its peak resident memory. Then the paper scheme (``method="paper"``) in the
same run. For the paper scheme the script first *probes* every node: it runs ``--probe-iters`` policy iterations of
that node alone (on a coarser grid of the same dimension when the node's tables would not fit
``--max-memory``, scaling the time by the grid size) and projects ``per-iteration time x max_iter``.
When the projection is within ``--budget`` seconds it then runs the full solve (all nodes, the
system's settings) and reports the measured wall and CPU time. The projection is an upper bound: a
node that meets the policy-change rule stops before ``max_iter``.

The paper's numbers are MATLAB on an RTX 2080 Ti (table "Summary of search results"): biped GA
7.35 s, biped MCTS 23 s (mean over runs), manipulator GA 14.94 s, manipulator MCTS 821 s, quadcopter
GA 9534 s. On a shared machine wall seconds move with the load, so CPU seconds are printed next to them. The probe's
first iterations run more sweeps than later ones (the value starts at 0), so projections for
nodes with ``gtol`` lean high.

A solve prints a line to stderr per finished node, and per iteration once 10 s have passed since the last line.
The first solve after installing compiles the numba kernels (cached on disk afterwards).

``--profile`` times the largest node of each case on its full grid instead, the numpy path (``fused=False``) and
the fused kernel in the same process, per grid point, and projects the node from ``--project`` iterations and
sweeps. The figures these runs gave are in docs/results.md, each with its command and machine.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import dataclass

import numpy as np
from key_values import key_values

from decomp_gym.progress import solve_progress_lines
from decomp_gym.synthesis import Settings, solve
from decomp_gym.synthesis.node import NodeSolution
from decomp_gym.synthesis.paper_scheme import NodeRun
from decomp_gym.systems import get_system
from decomp_gym.tree import parse_tree


@dataclass(frozen=True)
class Case:
    system: str
    tree: str
    paper_seconds: float | None
    note: str
    options: tuple = ()


CASES: dict[str, Case] = {
    "biped-ga": Case(
        "biped",
        "[pi_{tau_r}(theta, dtheta), pi_{tau_l}(l_r), pi_{F_r}(l_r, dz, pi_{tau_l}), pi_{F_l}(alpha_r, dx)]",
        7.35,
        "paper table III row GA",
    ),
    "biped-mcts": Case(
        "biped",
        "[pi_{tau_r}(l_r), pi_{tau_l}(theta, dtheta), pi_{F_r}(l_r, dz, pi_{tau_r}), pi_{F_l}(alpha_r, dx)]",
        23.0,
        "paper table III row MCTS; 23 s is the mean over MCTS runs",
    ),
    "biped-heuristic": Case(
        "biped",
        "[pi_{F_r, F_l}(l_r, alpha_r, dx, dz), pi_{tau_r, tau_l}(l_r, alpha_r, dx, dz, theta, dtheta, pi_{F_r, F_l})]",
        None,
        "paper table III row Heuristic; the paper gives no time",
    ),
    "manipulator-ga": Case(
        "manipulator",
        "[pi_{tau_1}(theta_1, dtheta_1), pi_{tau_2}(theta_2, dtheta_2), pi_{tau_3}(theta_3, dtheta_3), pi_{tau_4}(theta_4, dtheta_4)]",
        14.94,
        "decentralised; samples [12,8,3,2]",
    ),
    "manipulator-mcts": Case(
        "manipulator",
        "[pi_{tau_1, tau_2}(theta_1, theta_2, dtheta_1, dtheta_2), pi_{tau_3, tau_4}(theta_3, theta_4, dtheta_3, dtheta_4)]",
        821.0,
        "joints 1-2 and 3-4 coupled; 821 s is the paper's MCTS mean",
    ),
    "quadcopter-ga": Case(
        "quadcopter",
        "[pi_{F_psi}(psi, dpsi), pi_{T, F_phi}(z, dz, phi, dphi, dy, dtheta), pi_{F_theta}(z, dz, phi, dphi, dy, theta, dtheta, dx, pi_{T, F_phi})]",
        9534.5,
        "paper table V row GA; samples 10 per input",
        (("num_action_samples", 10),),
    ),
    "quadcopter-pareto": Case(
        "quadcopter",
        "[pi_{F_psi}(psi, dpsi), pi_{T}(z, dz), pi_{F_phi}(z, dz, phi, dphi, dy, pi_{T}), pi_{F_theta}(z, dz, phi, dphi, dy, theta, dtheta, dx, pi_{F_phi})]",
        None,
        "paper table V row Pareto = the certified optimum (T -> F_phi -> F_theta beside F_psi)",
        (("num_action_samples", 10),),
    ),
    "quadcopter-mirror": Case(
        "quadcopter",
        "[pi_{F_psi}(psi, dpsi), pi_{T}(z, dz), pi_{F_theta}(z, dz, theta, dtheta, dx, pi_{T}), pi_{F_phi}(z, dz, phi, dphi, dy, theta, dtheta, dx, pi_{F_theta})]",
        None,
        "the Pareto tree with F_phi and F_theta swapped; ties it as the certified optimum",
        (("num_action_samples", 10),),
    ),
    "quadcopter-mcts": Case(
        "quadcopter",
        "[pi_{F_psi}(psi, dpsi), pi_{T, F_phi, F_theta}(z, dz, phi, dphi, dy, theta, dtheta, dx)]",
        None,
        "paper table V row MCTS: 3 inputs on the 8-D node",
        (("num_action_samples", 10),),
    ),
    "quadcopter-heuristic": Case(
        "quadcopter",
        "[pi_{F_psi}(psi, dpsi), pi_{T}(z, dz), pi_{F_phi}(phi, dphi, dy), pi_{F_theta}(theta, dtheta, dx)]",
        None,
        "samples 10 per input (the spec: DP may use 10); the paper's 9534 s is its GA tree",
        (("num_action_samples", 10),),
    ),
}


def node_bytes(G: int, d: int, k: int, m: int, itemsize: int) -> int:
    """Persistent bytes of a node (see ``paper_scheme``'s memory note)."""
    return G * ((2**d) * (4 + itemsize) + 8 * (d + m + 3 * k + 4))


def probe(system, tree, settings: Settings, iters: int, max_memory: int, seed: int = 0) -> list[dict]:
    """Time ``iters`` iterations of every node alone and project to ``max_iter``."""
    rng = np.random.default_rng(seed)
    done: dict[int, NodeSolution] = {}
    rows = []
    itemsize = np.dtype(settings.dtype).itemsize
    for node in tree.solve_order:
        dims = list(node.subtree_states)
        full = np.array(settings.num_points)[dims]
        G_full = int(np.prod(full, dtype=np.int64))
        d, k = len(dims), len(node.inputs)
        samples = int(np.prod([settings.num_action_samples[j] for j in node.inputs]))
        per_point = node_bytes(1, d, k, system.m, itemsize)
        points = np.array(settings.num_points)
        scale = 1.0
        if G_full * per_point > max_memory or G_full * samples > 5e7:
            # a coarser grid of the same dimension; the per-iteration time is linear in G for large G
            target = max(2.0, (min(max_memory / per_point, 5e7 / samples) / 1.0) ** (1.0 / d))
            coarse = np.minimum(full, int(target))
            points = points.copy()
            points[dims] = coarse
            scale = G_full / float(np.prod(coarse))
        node_settings = settings.replace(num_points=tuple(int(p) for p in points), max_iter=iters)
        if scale != 1.0:
            descendants = [
                _stand_in(system, d_node, node_settings) for d_node in node.postorder() if d_node is not node
            ]
        else:
            descendants = [done[id(c)] for c in node.postorder() if c is not node]
        t0 = time.perf_counter()
        run = NodeRun(system, node, descendants, node_settings, rng)
        setup = time.perf_counter() - t0
        t1, c1 = time.perf_counter(), time.process_time()
        while not run.iterate():
            pass
        wall, cpu = time.perf_counter() - t1, time.process_time() - c1
        sweeps = run.total_sweeps
        sol = run.solution()
        if scale == 1.0:
            done[id(node)] = sol
        per_iter = wall / run.iteration
        rows.append(
            {
                "node": "pi_{"
                + ", ".join(system.input_names[j] for j in node.inputs)
                + "}("
                + ", ".join(system.state_names[i] for i in dims)
                + ")",
                "grid_points": G_full,
                "samples": samples,
                "probe_grid": int(np.prod(points[dims])),
                "iterations": run.iteration,
                "sweeps_per_iter": sweeps / max(1, run.iteration),
                "seconds_per_iter": per_iter * scale,
                "cpu_per_iter": cpu / run.iteration * scale,
                "projected_seconds": (setup + per_iter * settings.max_iter) * scale,
                "projected_cpu": cpu / run.iteration * settings.max_iter * scale,
                "memory_bytes": G_full * per_point,
            }
        )
    return rows


def _stand_in(system, node, settings: Settings) -> NodeSolution:
    """A descendant's tables on a probe grid (values do not matter for timing)."""
    from decomp_gym.synthesis.grid import Grid

    grid = Grid.for_states(system.limits, np.array(settings.num_points), node.subtree_states)
    u0 = system.u0[list(node.inputs)]
    return NodeSolution(node.inputs, grid, np.tile(u0, (grid.size, 1)), np.zeros(grid.size), 0, 0, False, 0.0)


def _cpu_seconds() -> tuple[float, float]:
    """CPU seconds of this process and of its reaped children (the solve's worker processes)."""
    t = os.times()
    return t.user + t.system, t.children_user + t.children_system


def run_full(system, tree, settings: Settings, workers: int, seed: int = 0) -> dict:
    t0, (own0, kids0) = time.perf_counter(), _cpu_seconds()
    policy = solve(system, tree, settings, seed=seed, workers=workers)
    wall, (own1, kids1) = time.perf_counter() - t0, _cpu_seconds()
    cpu = {"cpu": own1 - own0 + kids1 - kids0, "cpu_workers": kids1 - kids0}
    return {
        "wall": wall,
        **cpu,
        "load": os.getloadavg()[0],
        "nodes": policy.summary(),
        "parameters": policy.num_parameters,
    }


def _measure_child(system, tree, settings: Settings, pipe) -> None:
    import resource

    t0, c0 = time.perf_counter(), os.times()
    try:
        policy = solve(system, tree, settings, seed=0, progress=solve_progress_lines("       "))
        c1 = os.times()
        pipe.send(
            {
                "wall": time.perf_counter() - t0,
                "cpu": c1.user + c1.system - c0.user - c0.system,
                "peak_bytes": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024,
                "nodes": policy.summary(),
                "parameters": policy.num_parameters,
            }
        )
    except Exception as exc:  # noqa: BLE001 - reported to the parent as the case's outcome
        pipe.send({"error": f"{type(exc).__name__}: {exc}"})


def run_isolated(system, tree, settings: Settings) -> dict:
    """One solve in a forked process: wall and CPU seconds, and the process's peak resident memory."""
    import multiprocessing as mp

    ctx = mp.get_context("fork")
    here, there = ctx.Pipe(duplex=False)
    child = ctx.Process(target=_measure_child, args=(system, tree, settings, there))
    child.start()
    there.close()
    try:
        result = here.recv()
    except EOFError:
        result = {"error": f"the solve process died (exit code {child.exitcode})"}
    child.join()
    result["load"] = os.getloadavg()[0]
    return result


def _print_nodes(nodes) -> None:
    for row in nodes:
        state = "converged" if row["converged"] else "NOT converged"
        extra = ""
        if row.get("policy_change") is not None and row.get("value_residual") is not None:
            extra = f", change {row['policy_change']:.2g}, residual {row['value_residual']:.2g}"
        if row.get("improvements") is not None:
            extra += f", searches worth {row['improvements']:.1f} full improvements"
        print(
            f"     {row['inputs']}({', '.join(row['states'])}): G={row['grid_points']:,}, {row['iterations']} it, {row['sweeps']} sweeps, {row['seconds']:.2f} s, {state}{extra}"
        )


def profile_node(system, tree, settings: Settings, numpy_rows: int, fused_rows: int, sweeps: int = 3) -> dict:
    """Time the largest node of ``tree`` on its full grid: setup, evaluation sweeps, and the improvement per grid
    point by the numpy path (``numpy_rows`` rows) and by the fused kernel (``fused_rows`` rows), in this process.

    The descendants are solved first (fused). CPU seconds by ``time.process_time``; the peak resident memory is
    the process's so far.
    """
    import resource

    from decomp_gym.synthesis.semi_lagrangian import SemiLagrangianRun
    from decomp_gym.synthesis.solver import node_run

    def clock():
        return time.perf_counter(), time.process_time()

    def since(t):
        return time.perf_counter() - t[0], time.process_time() - t[1]

    node = max(tree.solve_order, key=lambda v: int(np.prod(settings.node_points(v.subtree_states))))
    below = [v for v in tree.solve_order if v is not node and v in list(node.postorder())]
    done: list[NodeSolution] = []
    t = clock()
    for v in below:
        run = node_run(system, v, list(done), settings, np.random.default_rng(0))
        while not run.iterate():
            pass
        done.append(run.solution())
    out = {"descendants": since(t)}
    t = clock()
    run = SemiLagrangianRun(system, node, done, settings, np.random.default_rng(0))
    out.update(G=run.grid.size, inputs=len(node.inputs), corners=run.C, setup=since(t))
    run.settings = settings.replace(max_sweeps=sweeps, value_tol=1e-300)
    t = clock()
    run.evaluate()
    out["sweep"] = tuple(v / sweeps for v in since(t))
    run.settings = settings
    for label, rows in (("numpy", numpy_rows), ("fused", fused_rows)):
        kernel, chunk = run.kernel, run.rows_per_chunk
        if label == "numpy":
            run.kernel = None
            run.rows_per_chunk = max(
                1,
                settings.chunk_bytes
                // (settings.solver.levels * (8 * (20 * system.n + 4 * system.m + 4 * system.n**2 + 16) + 16 * run.C)),
            )
        pieces = [r for r in run.chunks() if r.start < rows]
        run.improve(slice(0, 64))  # loads (or compiles) the path's kernels outside the timing
        t = clock()
        for r in pieces:
            run.improve(r)
        wall, cpu = since(t)
        points = pieces[-1].stop
        out[label] = (wall / points, cpu / points)
        run.kernel, run.rows_per_chunk = kernel, chunk
    out["peak_bytes"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    return out


def _profile(name, system, tree, settings, args) -> dict:
    got = profile_node(system, tree, settings, args.profile_rows[0], args.profile_rows[1])
    G = got["G"]
    (nw, nc), (fw, fc) = got["numpy"], got["fused"]
    print(
        f"   largest node: G={G:,}, {got['inputs']} input(s), {got['corners']} corners; setup {got['setup'][0]:.1f} s wall / "
        f"{got['setup'][1]:.1f} s CPU; a sweep {got['sweep'][0]:.2f} s / {got['sweep'][1]:.2f} s CPU; peak {got['peak_bytes'] / 2**30:.2f} GiB",
        flush=True,
    )
    print(
        f"   improvement per grid point: numpy {1e6 * nw:.1f} us wall / {1e6 * nc:.1f} us CPU, fused {1e6 * fw:.2f} / {1e6 * fc:.2f}: "
        f"{nc / fc:.1f}x less CPU (same run); per iteration over the node {G * nc:.0f} s -> {G * fc:.0f} s CPU",
        flush=True,
    )
    iters, sweeps = args.project
    cpu = got["setup"][1] + iters * G * fc + sweeps * got["sweep"][1]
    print(
        f"   projected node ({iters} iterations, {sweeps} sweeps): {cpu:.0f} s CPU fused, "
        f"{got['setup'][1] + iters * G * nc + sweeps * got['sweep'][1]:.0f} s on the numpy path",
        flush=True,
    )
    return {**got, "projected_cpu_fused": cpu}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", nargs="+", choices=list(CASES), default=list(CASES))
    parser.add_argument(
        "--set",
        nargs="+",
        metavar="KEY=VALUE",
        help="settings of the semi-Lagrangian runs (e.g. num_points=5 h_max=0.05)",
    )
    parser.add_argument(
        "--variants",
        nargs="+",
        metavar="KEY=VALUE",
        default=[],
        help="extra semi-Lagrangian runs, each with these changes (e.g. evaluation=jacobi improvement=random interpolation=simplex)",
    )
    parser.add_argument("--no-new", action="store_true", help="skip the semi-Lagrangian solver")
    parser.add_argument("--no-paper", action="store_true", help="skip the paper scheme (its probe and full run)")
    parser.add_argument(
        "--probe-iters", type=int, default=20, help="iterations per node in the paper scheme's probe (default 20)"
    )
    parser.add_argument(
        "--budget",
        type=float,
        default=300.0,
        help="run the paper scheme's full solve when its projection is below this many seconds",
    )
    parser.add_argument(
        "--max-memory", type=float, default=4.0, help="GiB per node before the paper probe uses a coarser grid"
    )
    parser.add_argument("--workers", type=int, default=1, help="worker processes of the paper scheme's full solve")
    parser.add_argument("--dtype", choices=["float64", "float32"], default="float64")
    parser.add_argument("--no-full", action="store_true", help="probe only (paper scheme)")
    parser.add_argument(
        "--profile",
        action="store_true",
        help="time the largest node on its full grid instead: numpy path against the fused kernel, per grid point",
    )
    parser.add_argument(
        "--profile-rows",
        type=int,
        nargs=2,
        default=(4000, 1_000_000),
        metavar=("NUMPY", "FUSED"),
        help="grid rows the profile improves by each path (default 4000 1000000)",
    )
    parser.add_argument(
        "--project",
        type=int,
        nargs=2,
        default=(10, 500),
        metavar=("ITERATIONS", "SWEEPS"),
        help="the profile's projection of the node: policy iterations and evaluation sweeps (default 10 500)",
    )
    parser.add_argument("--json", help="write the results to this JSON file")
    args = parser.parse_args(argv)
    results = {}
    common = key_values(args.set)
    for name in args.cases:
        case = CASES[name]
        system = get_system(case.system)
        tree = parse_tree(case.tree, system)
        print(f"\n== {name}: {tree.notation(system)}", flush=True)
        entry = {"tree": tree.notation(system), "paper_gpu_seconds": case.paper_seconds}
        if args.profile:
            settings = Settings.for_system(system, dtype=args.dtype, **common)
            entry["profile"] = _profile(name, system, tree, settings, args)
            results[name] = entry
            continue
        if not args.no_new:
            runs = {}
            for label, change in [("semi_lagrangian", {})] + [(v, key_values([v])) for v in args.variants]:
                settings = Settings.for_system(system, dtype=args.dtype, **{**common, **change})
                got = run_isolated(system, tree, settings)
                runs[label] = {"settings": {**common, **change}, **got}
                if "error" in got:
                    print(f"   {label}: {got['error']}", flush=True)
                    continue
                ratio = f", {case.paper_seconds / got['wall']:.1f}x the paper's GPU speed" if case.paper_seconds else ""
                print(
                    f"   {label} {common or ''}: {got['wall']:.2f} s wall, {got['cpu']:.2f} s CPU, peak {got['peak_bytes'] / 2**30:.2f} GiB "
                    f"(load {got['load']:.2f}); paper GPU: {case.paper_seconds} s{ratio}",
                    flush=True,
                )
                _print_nodes(got["nodes"])
            entry["semi_lagrangian"] = runs
        if args.no_paper:
            results[name] = entry
            continue
        settings = Settings.for_system(system, dtype=args.dtype, method="paper", **dict(case.options))
        print(
            f"   paper scheme: {case.note}; {tree.num_policy_parameters(settings.num_points):,} parameters; max_iter {settings.max_iter}, max_policy_iter {settings.solver.max_policy_iter}, gtol {settings.solver.gtol}"
        )
        rows = probe(system, tree, settings, args.probe_iters, int(args.max_memory * 2**30))
        for r in rows:
            coarse = "" if r["probe_grid"] == r["grid_points"] else f" (probed on {r['probe_grid']} points, scaled)"
            print(
                f"   {r['node']}: G={r['grid_points']:,} x {r['samples']} samples, {r['sweeps_per_iter']:.1f} sweeps/iter, {1e3 * r['seconds_per_iter']:.2f} ms/iter -> {r['projected_seconds']:.1f} s projected{coarse}",
                flush=True,
            )
        projected = sum(r["projected_seconds"] for r in rows)
        entry.update({"projected_seconds": projected, "probe": rows})
        if not args.no_full and projected <= args.budget:
            full = run_full(system, tree, settings, args.workers)
            entry["measured"] = full
            ratio = f", {case.paper_seconds / full['wall']:.2f}x the paper's GPU speed" if case.paper_seconds else ""
            print(
                f"   paper scheme measured: {full['wall']:.2f} s wall, {full['cpu']:.2f} s CPU with the workers' (workers={args.workers}, load {full['load']:.2f}); paper GPU: {case.paper_seconds} s{ratio}"
            )
            _print_nodes(full["nodes"])
            new = entry.get("semi_lagrangian", {}).get("semi_lagrangian", {})
            if "wall" in new:
                print(f"   semi-Lagrangian / paper scheme, same run: {new['wall'] / full['wall']:.3f} of the wall time")
        else:
            hours = projected / 3600
            print(
                f"   paper scheme projected: {projected:.1f} s ({hours:.2f} h) on this CPU; paper GPU: {case.paper_seconds} s; full run skipped (budget {args.budget:.0f} s)"
            )
        results[name] = entry
    if args.json:
        with open(args.json, "w") as handle:
            json.dump(results, handle, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
