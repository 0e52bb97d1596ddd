"""The DP time models of :mod:`decomp_gym.synthesis.time_model` against measured solves.

Usage::

    nice -n 10 python benchmarks/dp_time_model.py --measure --out benchmarks/dp_time_model.json
    python benchmarks/dp_time_model.py                      # the committed measurements against the models
    python benchmarks/dp_time_model.py --fit                # refit the coefficients to the file and print them
    nice -n 10 python benchmarks/dp_time_model.py --measure --cases biped-ga cartpole-joint-11 --out /tmp/t.json

``--measure`` solves every case (each in a forked process, with its options, today's default solver otherwise)
and records its wall and CPU seconds, the machine's load and every node's row (grid points, inputs, states,
iterations, sweeps, seconds). Without it the file given by ``--file`` (default: the committed
``benchmarks/dp_time_model.json``) is read. Either way the script prints, per case, the time the model
projects for that solve (:func:`~decomp_gym.synthesis.time_model.projected_dp_seconds`, the projection behind
``--yes``, ``pick --max-dp-seconds`` and ``design``'s budget) against the solve's measured CPU seconds (its wall
time with a core to itself: on a shared machine the wall time also holds the other processes' share), and the
ratio; it exits with status 1 when a ratio lies outside ``[1/1.5, 1.5]``. ``--fit`` refits the coefficients to the
file's node rows (:func:`~decomp_gym.synthesis.time_model.fit_time_model`) and prints them beside the
committed ones, with the ratios the refitted model would give.

The cases span what the models must cover: small nodes where the fixed costs dominate, 4-D nodes of 15,000 to
50,000 points with two inputs, the quadcopter's 8-D node coarsened to 80,000 points with one and with three
inputs, a 6-D biped node with two inputs, two threads on the improvement, and the paper scheme.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from decomp_gym.io import write_json_atomic
from decomp_gym.synthesis import Settings, solve
from decomp_gym.systems import get_system
from decomp_gym.tree import InputTree, parse_tree

HERE = Path(__file__).resolve().parent
COMMITTED = HERE / "dp_time_model.json"
FORMAT = {"format": "decomp_gym.dp_time_model", "version": 2}
TOLERANCE = 1.5

BIPED_GA = "[pi_{tau_r}(theta, dtheta), pi_{tau_l}(l_r), pi_{F_r}(l_r, dz, pi_{tau_l}), pi_{F_l}(alpha_r, dx)]"
BIPED_MCTS = "[pi_{tau_r}(l_r), pi_{tau_l}(theta, dtheta), pi_{F_r}(l_r, dz, pi_{tau_r}), pi_{F_l}(alpha_r, dx)]"
BIPED_HEURISTIC = (
    "[pi_{F_r, F_l}(l_r, alpha_r, dx, dz), pi_{tau_r, tau_l}(l_r, alpha_r, dx, dz, theta, dtheta, pi_{F_r, F_l})]"
)
MANIP_GA = (
    "[pi_{tau_1}(theta_1, dtheta_1), pi_{tau_2}(theta_2, dtheta_2), pi_{tau_3}(theta_3, dtheta_3), "
    "pi_{tau_4}(theta_4, dtheta_4)]"
)
MANIP_MCTS = (
    "[pi_{tau_1, tau_2}(theta_1, theta_2, dtheta_1, dtheta_2), pi_{tau_3, tau_4}(theta_3, theta_4, dtheta_3, dtheta_4)]"
)
QUAD_PARETO = (
    "[pi_{F_psi}(psi, dpsi), pi_{T}(z, dz), pi_{F_phi}(z, dz, phi, dphi, dy, pi_{T}), "
    "pi_{F_theta}(z, dz, phi, dphi, dy, theta, dtheta, dx, pi_{F_phi})]"
)
QUAD_MCTS = "[pi_{F_psi}(psi, dpsi), pi_{T, F_phi, F_theta}(z, dz, phi, dphi, dy, theta, dtheta, dx)]"
QUAD_HEURISTIC = "[pi_{F_psi}(psi, dpsi), pi_{T}(z, dz), pi_{F_phi}(phi, dphi, dy), pi_{F_theta}(theta, dtheta, dx)]"
CARTPOLE_SPLIT = '[{"inputs":["tau"],"states":["theta","dtheta"],"children":[{"inputs":["F"],"states":["x","dx"]}]}]'


@dataclass(frozen=True)
class Case:
    system: str
    tree: str  # a tree, or "joint"
    options: dict = field(default_factory=dict)


CASES: dict[str, Case] = {
    "biped-ga": Case("biped", BIPED_GA),
    "biped-mcts": Case("biped", BIPED_MCTS),
    "manipulator-ga": Case("manipulator", MANIP_GA),
    "quadcopter-heuristic": Case("quadcopter", QUAD_HEURISTIC),
    "cartpole-split": Case("cartpole", CARTPOLE_SPLIT),
    "cartpole-joint-11": Case("cartpole", "joint", {"num_points": 11}),
    "cartpole-joint-15": Case("cartpole", "joint", {"num_points": 15}),
    "manipulator-mcts": Case("manipulator", MANIP_MCTS),
    "manipulator-mcts-2threads": Case("manipulator", MANIP_MCTS, {"threads": 2}),
    "quadcopter-pareto-80k": Case("quadcopter", QUAD_PARETO, {"max_node_points": 80_000}),
    "quadcopter-pareto-80k-2threads": Case("quadcopter", QUAD_PARETO, {"max_node_points": 80_000, "threads": 2}),
    "quadcopter-mcts-80k": Case("quadcopter", QUAD_MCTS, {"max_node_points": 80_000}),
    "biped-heuristic-100k": Case("biped", BIPED_HEURISTIC, {"max_node_points": 100_000}),
    "biped-ga-paper": Case("biped", BIPED_GA, {"method": "paper"}),
    "manipulator-ga-paper": Case("manipulator", MANIP_GA, {"method": "paper"}),
    "cartpole-split-paper": Case("cartpole", CARTPOLE_SPLIT, {"method": "paper", "num_points": 7, "max_iter": 100}),
    "biped-mcts-paper": Case("biped", BIPED_MCTS, {"method": "paper"}),
    "quadcopter-heuristic-paper": Case("quadcopter", QUAD_HEURISTIC, {"method": "paper", "max_iter": 300}),
    "cartpole-joint-paper": Case("cartpole", "joint", {"method": "paper", "num_points": 7, "max_iter": 50}),
}


def _tree(system, text: str) -> InputTree:
    return InputTree.undecomposed(system.n, system.m) if text == "joint" else parse_tree(text, system)


def _child(case: Case, pipe) -> None:
    system = get_system(case.system)
    tree = _tree(system, case.tree)
    t0, c0 = time.perf_counter(), os.times()
    try:
        policy = solve(system, tree, seed=0, **case.options)
    except Exception as exc:  # noqa: BLE001 - reported to the parent as the case's outcome
        pipe.send({"error": f"{type(exc).__name__}: {exc}"})
        return
    c1 = os.times()
    pipe.send(
        {
            "wall": time.perf_counter() - t0,
            "cpu": c1.user + c1.system - c0.user - c0.system,
            "nodes": policy.summary(),
        }
    )


def measure(case: Case) -> dict:
    """One solve of ``case`` in a forked process (so that every case starts alike): wall and CPU seconds, nodes."""
    import multiprocessing as mp

    ctx = mp.get_context("fork")
    here, there = ctx.Pipe(duplex=False)
    child = ctx.Process(target=_child, args=(case, there))
    load = os.getloadavg()[0]
    child.start()
    there.close()
    try:
        result = here.recv()
    except EOFError:
        result = {"error": f"the solve process died (exit code {child.exitcode})"}
    child.join()
    return {"system": case.system, "tree": case.tree, "options": case.options, "load": load, **result}


def _warm_up() -> None:
    """Load (or compile) the solver's kernels in this process, so that the forked cases inherit them."""
    solve(get_system("cartpole"), CARTPOLE_SPLIT, seed=0, num_points=5, max_iter=2)


def _one_thread(settings):
    """``settings`` on one thread (the paper scheme has no threads setting)."""
    return settings.replace(threads=1) if settings.method == "semi_lagrangian" else settings


def compare(cases: dict, models: dict | None = None) -> list[tuple[str, float, float, float]]:
    """``(case, projected, measured, ratio)`` for every measured case, by ``models`` (the committed ones by default).

    The measure is the solve's CPU seconds: a one-thread solve's wall time with a core to itself, whatever else
    the machine runs. Threads share the work without changing it, so a case with more threads is projected at
    one thread here (its projected wall time with free cores is printed beside it).
    """
    from decomp_gym.synthesis.time_model import projected_dp_seconds

    rows = []
    for name, run in cases.items():
        if "error" in run:
            continue
        system = get_system(run["system"])
        settings = Settings.for_system(system, **run["options"])
        model = None if models is None else models[settings.method]
        tree = _tree(system, run["tree"])
        projected = projected_dp_seconds(system, tree, _one_thread(settings), model=model)
        if getattr(settings.solver, "threads", 1) > 1:
            wall = projected_dp_seconds(system, tree, settings, model=model)
            name = f"{name} (free-core wall {wall:.1f} s)"
        rows.append((name, projected, run["cpu"], projected / run["cpu"]))
    return rows


def _print(rows, title: str) -> bool:
    print(f"\n{title}")
    print(f"  {'case':<52} {'projected s':>12} {'CPU s':>9} {'ratio':>7}")
    for name, projected, measured, ratio in rows:
        flag = "" if 1 / TOLERANCE <= ratio <= TOLERANCE else "  <- outside 1.5x"
        print(f"  {name:<52} {projected:>12.2f} {measured:>9.2f} {ratio:>7.2f}{flag}")
    ratios = [r[3] for r in rows]
    ok = all(1 / TOLERANCE <= r <= TOLERANCE for r in ratios)
    print(f"  ratios {min(ratios):.2f} to {max(ratios):.2f}: {'within' if ok else 'NOT within'} {TOLERANCE}x")
    return ok


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--measure", action="store_true", help="solve the cases and record them (minutes)")
    parser.add_argument("--cases", nargs="+", choices=list(CASES), default=list(CASES))
    parser.add_argument("--file", default=str(COMMITTED), help="measurements to read (default: the committed file)")
    parser.add_argument("--out", help="write the measurements here (with --measure)")
    parser.add_argument("--fit", action="store_true", help="refit the coefficients to the measurements and print them")
    args = parser.parse_args(argv)
    if args.measure:
        _warm_up()
        cases = {}
        for name in args.cases:
            print(f"== {name}", flush=True)
            cases[name] = run = measure(CASES[name])
            if "error" in run:
                print(f"   {run['error']}", flush=True)
            else:
                print(f"   {run['wall']:.2f} s wall, {run['cpu']:.2f} s CPU (load {run['load']:.1f})", flush=True)
        data = {**FORMAT, "machine": f"{os.cpu_count()} cores, CPU", "cases": cases}
        if args.out:
            write_json_atomic(args.out, data)
    else:
        data = json.loads(Path(args.file).read_text())
        cases = {k: v for k, v in data["cases"].items() if k in args.cases}
    ok = _print(compare(cases), "the committed model (decomp_gym.synthesis.time_model) against the measured solves")
    if args.fit:
        from decomp_gym.synthesis.time_model import fit_time_model

        models = fit_time_model(list(data["cases"].values()))
        for method, model in models.items():
            print(f"\nrefitted {method}: {model}")
        _print(compare(cases, models), "the refitted models against the same solves")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
