"""The paper's qualitative closed-loop findings (docs/spec.md section 6), as PNGs of trajectories and basins.

Usage::

    python benchmarks/qualitative.py --out /tmp/figs            # all three studies
    python benchmarks/qualitative.py --only quadcopter --quick

Studies:

- ``manipulator``: the decentralised decomposition GA found, ``pi_{tau_i}(theta_i, dtheta_i)``, swings
  the arm up; the one MCTS found (joints 1-2 and 3-4 coupled) has a lower ``err_lqr`` but fails
  under the input limits. GA runs on the system's grid; the coupled tree's 4-D nodes are too large
  for that grid on a CPU (hours projected), so both trees are also solved on one coarse grid
  (9 points per angle, 7 per rate, every sweep run) for a like-for-like comparison.
- ``quadcopter``: the heuristic ``[pi_{F_psi}(psi, dpsi), pi_T(z, dz), pi_{F_phi}(phi, dphi, dy),
  pi_{F_theta}(theta, dtheta, dx)]`` does not bring the quadcopter to rest (in its F_phi and F_theta
  subproblems T is 0, so dy and dx are uncontrollable there); the joint LQR does.
- ``biped``: the GA decomposition on the full grid, its trajectories and a basin slice.

Every run uses the analytic model (``closedloop.simulate``); pass ``--mujoco`` to also roll the
trajectories out in the MuJoCo envs. The script prints success rates and writes PNGs to ``--out``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from decomp_gym import closedloop as cl
from decomp_gym.report import sections
from decomp_gym.report.paper import MANIP_COARSE
from decomp_gym.synthesis import DecomposedPolicy, solve
from decomp_gym.systems import get_system
from decomp_gym.tree import parse_tree

MANIP_GA = "[pi_{tau_1}(theta_1, dtheta_1), pi_{tau_2}(theta_2, dtheta_2), pi_{tau_3}(theta_3, dtheta_3), pi_{tau_4}(theta_4, dtheta_4)]"
MANIP_MCTS = (
    "[pi_{tau_1, tau_2}(theta_1, theta_2, dtheta_1, dtheta_2), pi_{tau_3, tau_4}(theta_3, theta_4, dtheta_3, dtheta_4)]"
)
QUAD_HEURISTIC = "[pi_{F_psi}(psi, dpsi), pi_{T}(z, dz), pi_{F_phi}(phi, dphi, dy), pi_{F_theta}(theta, dtheta, dx)]"
BIPED_GA = "[pi_{tau_r}(theta, dtheta), pi_{tau_l}(l_r), pi_{F_r}(l_r, dz, pi_{tau_l}), pi_{F_l}(alpha_r, dx)]"


def _solve(system, text: str, out: Path, tag: str, reuse: bool, **options) -> DecomposedPolicy:
    path = out / f"{tag}.npz"
    if reuse and path.exists():
        policy = DecomposedPolicy.load(path, system)
        print(f"  {tag}: reused {path}")
        return policy
    start = time.perf_counter()
    policy = solve(system, parse_tree(text, system), seed=0, **options)
    policy.save(path)
    print(
        f"  {tag}: solved in {time.perf_counter() - start:.1f} s ({policy.num_parameters:,} parameters) -> {path}",
        flush=True,
    )
    return policy


def _lqr_error(system, text: str) -> str:
    try:
        from decomp_gym.estimate import err_lqr

        return f"{err_lqr(system, parse_tree(text, system)):.4g}"
    except Exception:  # noqa: BLE001 - the estimator is another module; its absence only drops a number
        return "n/a"


def _report(label: str, runs) -> None:
    print(
        f"  {label}: {100 * np.mean(runs.success):.0f}% succeed, {100 * np.mean(runs.terminated):.0f}% leave the limits, mean cost {np.mean(runs.costs):.4g}"
    )


def manipulator(out: Path, quick: bool, reuse: bool, mujoco: bool) -> None:
    system = get_system("manipulator")
    print("manipulator: decentralised (GA) vs joints 1-2 / 3-4 coupled (MCTS)")
    coarse = {**MANIP_COARSE, "max_iter": 40 if quick else 120}
    ga_full = _solve(system, MANIP_GA, out, "manipulator_ga", reuse, **({"max_iter": 300} if quick else {}))
    ga = _solve(system, MANIP_GA, out, "manipulator_ga_coarse", reuse, **coarse)
    mcts = _solve(system, MANIP_MCTS, out, "manipulator_mcts_coarse", reuse, **coarse)
    print(f"  err_lqr: GA {_lqr_error(system, MANIP_GA)}, MCTS {_lqr_error(system, MANIP_MCTS)}")
    policies = {
        "GA, full grid": ga_full,
        "GA, coarse grid": ga,
        "MCTS, coarse grid": mcts,
        "LQR (joint)": cl.lqr_policy(system),
    }
    for label, runs in sections.manipulator_trajectories(policies, system, out).items():
        _report(label + " from the two starts", runs)
    X = cl.sample_states(system, 32 if quick else 96, 0, "state_bounds")
    for label, pol in policies.items():
        _report(label + " from state_bounds", cl.simulate(pol, X, system, record=False))
    slices = sections.manipulator_basins(policies, system, out, 9 if quick else 15)
    for label, res in slices.items():
        print(f"  basin slice {label}: {100 * res.success_rate:.0f}% of {res.success.size}")
    if mujoco:
        _mujoco_check(system, {"GA": ga_full, "MCTS": mcts}, np.array(sections.MANIP_STARTS[0]))


def quadcopter(out: Path, quick: bool, reuse: bool, mujoco: bool) -> None:
    system = get_system("quadcopter")
    print("quadcopter: the heuristic decomposition vs the joint LQR")
    heuristic = _solve(
        system,
        QUAD_HEURISTIC,
        out,
        "quadcopter_heuristic",
        reuse,
        num_action_samples=10,
        max_iter=60 if quick else 200,
    )
    print(f"  err_lqr heuristic: {_lqr_error(system, QUAD_HEURISTIC)}")
    lqr = cl.lqr_policy(system)
    X = cl.sample_states(system, 24 if quick else 64, 0, "state_bounds")
    for label, pol in (("heuristic", heuristic), ("LQR", lqr)):
        _report(label + " from state_bounds", cl.simulate(pol, X, system, record=False))
    x0 = np.array([1.2, 0.4, -0.3, 0.3, 0.5, -0.5, 0.3, 0.2, -0.2, 0.1])
    trajs = {
        "heuristic": cl.simulate_one(heuristic, x0, system, stop_outside_limits=False),
        "LQR (joint)": cl.simulate_one(lqr, x0, system),
    }
    cl.plot_trajectories(
        trajs, system, out / "quadcopter_trajectories.png", title="quadcopter: hover from a tilted, moving start"
    )
    sl = {
        label: cl.basin_slice(
            pol, system, states=("phi", "dy"), points=9 if quick else 13, box=system.state_bounds[[1, 5]]
        )
        for label, pol in (("heuristic", heuristic), ("LQR", lqr))
    }
    cl.plot_basin(
        sl,
        system,
        out / "quadcopter_basins.png",
        title="quadcopter: basin over (phi, dy) in state_bounds clipped to limits, the rest at the goal",
    )
    if mujoco:
        _mujoco_check(system, {"heuristic": heuristic}, x0)


def biped(out: Path, quick: bool, reuse: bool, mujoco: bool) -> None:
    system = get_system("biped")
    print("biped: the GA decomposition on the full grid")
    ga = _solve(system, BIPED_GA, out, "biped_ga", reuse, **({"max_iter": 200} if quick else {}))
    lqr = cl.lqr_policy(system)
    X = cl.sample_states(system, 32, 0, "state_bounds")
    for label, pol in (("GA", ga), ("LQR", lqr)):
        _report(label + " from state_bounds", cl.simulate(pol, X, system, record=False))
    x0 = np.array([0.98, system.goal[1] + 0.08, 0.1, -0.2, 0.15, 0.1])
    cl.plot_trajectories(
        {"GA": cl.simulate_one(ga, x0, system), "LQR (joint)": cl.simulate_one(lqr, x0, system)},
        system,
        out / "biped_trajectories.png",
    )
    sl = {
        label: cl.basin_slice(pol, system, states=("dx", "dz"), points=9 if quick else 13)
        for label, pol in (("GA", ga), ("LQR", lqr))
    }
    cl.plot_basin(sl, system, out / "biped_basins.png", title="biped: basin over (dx, dz), the rest at the goal")
    if mujoco:
        _mujoco_check(system, {"GA": ga}, x0)


def _mujoco_check(system, policies: dict, x0) -> None:
    make = cl.env_factory(system)
    for label, pol in policies.items():
        traj = cl.rollout(pol, make, x0, system)
        model = cl.simulate_one(pol, x0, system)
        print(
            f"  MuJoCo {label}: success {traj.success} (model: {model.success}), cost {traj.cost:.4g} (model: {model.cost:.4g})"
        )


STUDIES = {"manipulator": manipulator, "quadcopter": quadcopter, "biped": biped}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="/tmp/decomp_gym_qualitative", help="folder for PNGs and policy files")
    parser.add_argument("--only", nargs="+", choices=list(STUDIES), default=list(STUDIES))
    parser.add_argument("--quick", action="store_true", help="fewer iterations and coarser basins")
    parser.add_argument("--reuse", action="store_true", help="reuse policy files already in --out")
    parser.add_argument("--mujoco", action="store_true", help="also roll out in the MuJoCo envs")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for name in args.only:
        start = time.perf_counter()
        STUDIES[name](out, args.quick, args.reuse, args.mujoco)
        print(f"  ({time.perf_counter() - start:.0f} s)\n", flush=True)
    print(f"figures in {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
