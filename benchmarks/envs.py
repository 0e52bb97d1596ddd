"""Throughput of the MuJoCo control envs against raw ``mujoco.mj_step`` on the same models.

Usage::

    python benchmarks/envs.py [--seconds 1.0]

For each robot it prints the env's control steps per second (``env.step`` through ``gym.make``,
with Gymnasium's wrappers, random actions, resetting on episode end), the raw physics steps per
second of ``mj_step`` on the env's own model and data, and the ratio of the physics steps the env
achieves (``frame_skip`` per control step) to the raw rate: 1.0 would mean no Python overhead.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import mujoco
import numpy as np

from decomp_gym.envs import ENVS, register_envs


def _env_rate(env_id: str, seconds: float) -> tuple[float, int]:
    env = gym.make(env_id)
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


def _raw_rate(env_id: str, seconds: float) -> float:
    env = gym.make(env_id).unwrapped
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
    print(f"{'env':30s} {'frame_skip':>10s} {'env steps/s':>12s} {'sim s / s':>10s} {'mj_step/s':>12s} {'ratio':>7s}")
    for env_id in ENVS:
        rate, frame_skip = _env_rate(env_id, args.seconds)
        raw = _raw_rate(env_id, args.seconds)
        dt = gym.make(env_id).unwrapped.dt
        print(f"{env_id:30s} {frame_skip:10d} {rate:12.0f} {rate * dt:10.2f} {raw:12.0f} {rate * frame_skip / raw:7.3f}")


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
