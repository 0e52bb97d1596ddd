"""Throughput of the MuJoCo control envs against raw ``mujoco.mj_step`` on the same models.

Usage::

    python benchmarks/envs.py [--seconds 1.0]

For each robot it prints the env's control steps per second (``env.step`` through ``gym.make``,
with Gymnasium's wrappers, random actions, resetting on episode end), the raw physics steps per
second of ``mj_step`` on the env's own model and data, the ratio of the physics steps the env
achieves (``frame_skip`` per control step) to the raw rate (1.0 would mean no Python overhead), the
Python overhead per control step in microseconds, and whether the 20,000 steps/s target is met. Two
baseline rows integrate at the spec's ``dt`` (quadcopter 4 x 0.25 ms, cart-pole 5 x 1 ms per control step),
as the envs did before they took one RK4 step per control step.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import mujoco
import numpy as np

from decomp_gym.envs import ENVS, register_envs

#: Steps per second per env that the envs are meant to reach.
TARGET = 20_000

#: Baselines at the spec's dt: label -> (env id, kwargs).
SPEC_DT = {
    "Quadcopter, spec dt": ("PolicyDecomp-Quadcopter-v0", {"timestep": 2.5e-4, "frame_skip": 4}),
    "Cartpole, spec dt": ("PolicyDecomp-Cartpole-v0", {"timestep": 1e-3, "frame_skip": 5}),
}


def _env_rate(env_id: str, seconds: float, **kwargs) -> tuple[float, int]:
    env = gym.make(env_id, **kwargs)
    env.reset(seed=0)
    env.action_space.seed(0)
    actions = [env.action_space.sample() for _ in range(1024)]
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        for a in actions[:256]:
            _, _, terminated, truncated, _ = env.step(a)
            steps += 1
            if terminated or truncated:
                env.reset()
    rate = steps / (time.perf_counter() - start)
    frame_skip = env.unwrapped.frame_skip
    env.close()
    return rate, frame_skip


def _raw_rate(env_id: str, seconds: float, **kwargs) -> float:
    env = gym.make(env_id, **kwargs).unwrapped
    env.reset(seed=0)
    model, data = env.model, env.data
    data.ctrl[:] = env._ctrl(env.state(), env.problem.u0)
    qpos, qvel = data.qpos.copy(), data.qvel.copy()
    steps, start, block = 0, time.perf_counter(), 1000
    while time.perf_counter() - start < seconds:
        data.qpos[:], data.qvel[:] = qpos, qvel  # stay near the start state
        mujoco.mj_step(model, data, nstep=block)
        steps += block
    return steps / (time.perf_counter() - start)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=1.0, help="time per measurement (default 1 s)")
    args = parser.parse_args(argv)
    register_envs()
    head = f"{'env':30s} {'frame_skip':>10s} {'env steps/s':>12s} {'sim s / s':>10s} {'mj_step/s':>12s} {'ratio':>7s}"
    print(head + f" {'overhead us':>11s} {'>= 20k':>7s}")
    rows = [(env_id, env_id, {}) for env_id in ENVS] + [(label, env_id, kw) for label, (env_id, kw) in SPEC_DT.items()]
    for label, env_id, kwargs in rows:
        rate, frame_skip = _env_rate(env_id, args.seconds, **kwargs)
        raw = _raw_rate(env_id, args.seconds, **kwargs)
        dt = gym.make(env_id, **kwargs).unwrapped.dt
        overhead = 1e6 * (1 / rate - frame_skip / raw)
        line = f"{label:30s} {frame_skip:10d} {rate:12.0f} {rate * dt:10.2f} {raw:12.0f} {rate * frame_skip / raw:7.3f}"
        print(line + f" {overhead:11.1f} {'yes' if rate >= TARGET else 'no':>7s}")


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
