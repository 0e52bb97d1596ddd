"""The semi-Lagrangian DP's boundary rule, ``clip`` (docs/spec.md section 4) against ``exit``, in closed loop.

Usage::

    nice -n 10 python benchmarks/boundary.py --cases manipulator-ga manipulator-mcts manipulator-lqr --out b.json
    nice -n 10 python benchmarks/boundary.py --cases biped-ga cartpole-joint quadcopter-quick --out c.json

Each case solves one tree with each boundary rule (default settings otherwise, the system's grid unless the case
says), and reports the solve's wall and CPU seconds, every node's iterations, sweeps, last policy change, value
residual and ``converged``; then the closed loop from ``--starts`` seeded starts in ``state_bounds`` clipped to
``limits`` (analytic RK4 at the system's ``dt``, 4 s, a run that leaves ``limits`` stopped as a failure): the
success rate, the share that left, the mean charged cost, and the success rate when runs may leave. Manipulator
cases also run the first ``--mujoco`` starts in ``PolicyDecomp-Manipulator-v0``, with its default 8 rad/s rate box
and with the spec's 1.5 (``rate_limit=1.5``). ``manipulator-lqr`` runs the joint LQR instead of a DP policy, and
``manipulator-hold`` / ``manipulator-swing`` two computed-torque references that show whether the rate box can be
kept at all (:func:`computed_torque`).

The figures (with the machine they came from) are docs/results.md's
manipulator rows and ``Settings.boundary``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass

import numpy as np

from decomp_gym import closedloop as cl
from decomp_gym.io import write_json_atomic
from decomp_gym.report.paper import PAPER_TREES, QUAD_QUICK
from decomp_gym.synthesis import solve
from decomp_gym.systems import get_system
from decomp_gym.tree import InputTree


@dataclass(frozen=True)
class Case:
    system: str
    tree: str | None  # None: the joint LQR; "hold" / "swing": the computed-torque references
    options: tuple = ()
    starts: int | None = None  # None: --starts


def computed_torque(system, kp: float, kd: float, rate: float):
    """``u`` with ``qdd = kd (clip(-kp (q - q_d), +-rate) - qd)`` on the arm's model (clipped to ``lims`` by the
    closed loop): a rate-limited swing-up, or with ``kp = 0`` a hold that damps the rates."""
    n = system.n // 2

    def policy(x):
        x = np.atleast_2d(x)
        free = system.f(x, np.zeros((len(x), n)))[:, n:]
        gain = np.stack([system.f(x, np.tile(np.eye(n)[j], (len(x), 1)))[:, n:] - free for j in range(n)], axis=-1)
        wanted = kd * (np.clip(-kp * (x[:, :n] - system.goal[:n]), -rate, rate) - x[:, n:])
        return np.linalg.solve(gain, (wanted - free)[..., None])[..., 0]

    return policy


CASES = {
    "manipulator-ga": Case("manipulator", PAPER_TREES["manipulator"]["GA"][0]),
    "manipulator-mcts": Case("manipulator", PAPER_TREES["manipulator"]["MCTS"][0]),
    "manipulator-lqr": Case("manipulator", None),
    # can a policy stay inside the +-1.5 rad/s box? a hold that damps the rates, and a slow swing-up
    "manipulator-hold": Case("manipulator", "hold"),
    "manipulator-swing": Case("manipulator", "swing"),
    "biped-ga": Case("biped", PAPER_TREES["biped"]["GA"][0]),
    # the joint swing-up on 15^4 points, as tests/test_semi_lagrangian.py's agreement test
    "cartpole-joint": Case("cartpole", "joint", (("num_points", 15),)),
    "quadcopter-quick": Case("quadcopter", PAPER_TREES["quadcopter"]["Pareto"][0], tuple(QUAD_QUICK.items()), 60),
    # the 8-D node on 5^8 points: is the exit's trouble on the quick grid its 3-point axes?
    "quadcopter-5^8": Case(
        "quadcopter", PAPER_TREES["quadcopter"]["Pareto"][0], (("h_max", 0.05), ("max_node_points", 400_000)), 60
    ),
}


def _closed_loop(policy, system, x0: np.ndarray) -> dict:
    runs = cl.simulate(policy, x0, system, record=False)
    free = cl.simulate(policy, x0, system, record=False, stop_outside_limits=False)
    stalled = ~runs.success & ~runs.terminated
    return {
        "starts": len(x0),
        "success": float(runs.success.mean()),
        "left_limits": float(runs.terminated.mean()),
        "mean_cost": float(runs.costs.mean()),
        "success_if_may_leave": float(free.success.mean()),
        # the runs that neither leave nor arrive: where they end, state by state
        "stalled": float(stalled.mean()),
        "stalled_median_error": dict(
            zip(
                system.state_names,
                np.median(np.abs(runs.final_states[stalled] - system.goal), axis=0).round(3).tolist(),
            )
        )
        if stalled.any()
        else {},
    }


def _mujoco(policy, system, x0: np.ndarray) -> dict:
    out = {}
    for label, kwargs in (("env_default", {}), ("env_rate_1.5", {"rate_limit": 1.5})):
        make = cl.env_factory(system, overrides=kwargs)  # the closed-loop period
        runs = [cl.rollout(policy, make, x, system) for x in x0]
        out[label] = {
            "starts": len(runs),
            "success": int(sum(r.success for r in runs)),
            "terminated": int(sum(r.terminated for r in runs)),
        }
    return out


def run_case(name: str, boundary: str, starts: int, mujoco: int) -> dict:
    case = CASES[name]
    system = get_system(case.system)
    x0 = cl.sample_states(system, case.starts or starts, np.random.default_rng(0), bounds="state_bounds")
    row: dict = {"case": name, "boundary": boundary}
    if case.tree in (None, "hold", "swing"):
        policy = (
            cl.lqr_policy(system)
            if case.tree is None
            else computed_torque(system, 0.0 if case.tree == "hold" else 2.0, 20.0, 1.0)
        )
        row["boundary"] = None
    else:
        tree = InputTree.undecomposed(system.n, system.m) if case.tree == "joint" else case.tree
        wall, cpu = time.perf_counter(), time.process_time()
        policy = solve(system, tree, seed=0, boundary=boundary, **dict(case.options))
        row["solve_wall_s"] = round(time.perf_counter() - wall, 2)
        row["solve_cpu_s"] = round(time.process_time() - cpu, 2)
        row["nodes"] = [
            {
                "inputs": [system.input_names[j] for j in sol.inputs],
                "points": int(sol.grid.size),
                "iterations": sol.iterations,
                "sweeps": sol.sweeps,
                "policy_change": sol.policy_change,
                "value_residual": sol.value_residual,
                "converged": sol.converged,
                "value_mean": float(sol.value.mean()),
                "value_max": float(sol.value.max()),
            }
            for sol in policy.solutions
        ]
    row["analytic"] = _closed_loop(policy, system, x0)
    if system.name == "manipulator" and mujoco:
        row["mujoco"] = _mujoco(policy, system, x0[:mujoco])
    return row


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cases", nargs="+", choices=sorted(CASES), default=sorted(CASES))
    parser.add_argument("--boundaries", nargs="+", choices=["clip", "exit"], default=["clip", "exit"])
    parser.add_argument("--starts", type=int, default=200)
    parser.add_argument("--mujoco", type=int, default=30, help="manipulator starts run in MuJoCo (0: none)")
    parser.add_argument("--out", help="JSON file of every row")
    args = parser.parse_args(argv)
    rows = []
    for name in args.cases:
        for boundary in args.boundaries if CASES[name].tree not in (None, "hold", "swing") else ["clip"]:
            rows.append(run_case(name, boundary, args.starts, args.mujoco))
            print(json.dumps(rows[-1]), flush=True)
            if args.out:
                write_json_atomic(args.out, rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
