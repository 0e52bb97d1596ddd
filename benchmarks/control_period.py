"""The joint LQR at each control period: the spec's continuous gain against the LQR designed for the hold.

Usage::

    nice -n 10 python benchmarks/control_period.py [--robots biped ...] [--periods 0.001 0.005 0.01 0.02]
        [--starts 30] [--out period.json]

For each robot and period (a whole number of the env's physics steps; others are skipped), the env is made with
``control_period`` and run from ``--starts`` seeded default starts (seeds ``1000 + k``) for 4 s, with
``decomp_gym.policies.lqr(system)`` (the spec's gain, designed for the system's ``dt``) and with
``decomp_gym.policies.lqr(system, control_period=h)`` (the LQR for a zero-order hold of ``h``). It prints the
success rate (docs/spec.md section 6), the share that left the allowed region, the mean return (the env's reward with
the ``"remaining"`` charge, comparable across periods) and the mean discounted cost
``sum_k gamma^(t_k / dt) info["cost"]_k`` plus, for a run that left, the closed loop's charge for the rest of
the 4 s (:func:`decomp_gym.costs.terminal_charge`). Uses the envs' defaults otherwise; the closed-loop period
of each robot is ``system.env_kwargs["control_period"]``.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym
import numpy as np
from threadpoolctl import threadpool_limits

import decomp_gym  # noqa: F401  (registers the ids)
from decomp_gym import policies
from decomp_gym.closedloop import goal_tolerance
from decomp_gym.costs import terminal_charge
from decomp_gym.envs import SYSTEM_ENV_IDS
from decomp_gym.io import write_json_atomic

PERIODS = (0.001, 0.002, 0.005, 0.01, 0.02, 0.04)


def run(env, act, seeds) -> dict:
    """Success, leaving share, mean return and mean discounted cost of ``act`` from each seed."""
    base = env.unwrapped
    p, h = base.problem, base.dt
    tol = goal_tolerance(p)
    success, left, returns, costs = [], [], [], []
    for seed in seeds:
        obs, _ = env.reset(seed=seed)
        total, cost, steps, terminated, truncated = 0.0, 0.0, 0, False, False
        while not (terminated or truncated):
            t = steps * h
            obs, reward, terminated, truncated, info = env.step(act(obs))
            total += reward
            cost += p.gamma ** (t / p.dt) * info["cost"]
            steps += 1
        if terminated:
            cost += float(terminal_charge(p, h, steps, base.horizon, base.region))
        success.append((not terminated) and bool(np.all(np.abs(obs - p.goal) <= tol)))
        left.append(terminated)
        returns.append(total)
        costs.append(cost)
    return {
        "success": float(np.mean(success)),
        "left": float(np.mean(left)),
        "mean_return": float(np.mean(returns)),
        "mean_cost": float(np.mean(costs)),
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", nargs="+", choices=list(SYSTEM_ENV_IDS), default=list(SYSTEM_ENV_IDS))
    parser.add_argument("--periods", nargs="+", type=float, default=list(PERIODS))
    parser.add_argument("--starts", type=int, default=30)
    parser.add_argument("--out", default=None, help="write the rows as JSON")
    args = parser.parse_args(argv)
    rows = []
    print(f"{'robot':12s} {'period':>7s} {'gain':>10s} {'success':>8s} {'left':>6s} {'mean return':>12s} {'cost':>8s}")
    with threadpool_limits(1):
        for robot in args.robots:
            for h in args.periods:
                try:
                    env = gym.make(SYSTEM_ENV_IDS[robot], control_period=h, leaving_charge="remaining")
                except ValueError:
                    continue  # not a whole number of physics steps
                p = env.unwrapped.problem
                seeds = range(1000, 1000 + args.starts)
                for gain, act in (("spec", policies.lqr(p)), ("hold", policies.lqr(p, control_period=h))):
                    start = time.perf_counter()
                    row = {"robot": robot, "period": h, "gain": gain, **run(env, act, seeds)}
                    row["wall_s"] = round(time.perf_counter() - start, 1)
                    rows.append(row)
                    print(
                        f"{robot:12s} {1e3 * h:5.0f}ms {gain:>10s} {100 * row['success']:7.0f}% "
                        f"{100 * row['left']:5.0f}% {row['mean_return']:12.1f} {row['mean_cost']:8.4f}",
                        flush=True,
                    )
    if args.out:
        write_json_atomic(args.out, {"starts": args.starts, "rows": rows})


if __name__ == "__main__":
    main()
