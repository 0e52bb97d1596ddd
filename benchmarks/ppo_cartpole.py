"""SB3 PPO on ``PolicyDecomp-Cartpole-v0`` from near-upright starts: its learning curve against random and LQR.

Usage::

    python benchmarks/ppo_cartpole.py [--timesteps 60000] [--evals 6] [--episodes 10] [--seed 0]

The starts are ``theta = pi + U(-0.15, 0.15)``, ``x, dx, dtheta ~ U(-0.1, 0.1)`` (a wrapper passes them to
``reset(options={"state": ...})``); episodes last up to 4 s (800 steps of 5 ms). PPO (SB3 defaults, an MLP,
``gamma = 0.99``) sees the spec state and acts through ``RescaleAction`` to ``[-1, 1]`` (on the cart-pole the
middle of ``lims`` is ``u0 = 0``); rewards are normalised with ``VecNormalize`` during training only.
After every ``timesteps / evals`` steps the deterministic policy is evaluated on the same ``episodes`` starts
as uniform random actions and the joint LQR: mean episode length (steps, 800 = kept up for 4 s) and mean
return of the env's own reward. Needs the ``rl`` extra.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

import decomp_gym  # noqa: F401  (registers the ids)
from decomp_gym.closedloop import lqr_policy

ENV_ID = "PolicyDecomp-Cartpole-v0"

#: The 5 ms control period and the leaving charge this benchmark was measured at (the env's defaults are now
#: 20 ms and the discounted charge, for learning; see benchmarks/rl_control.py for PPO and SAC from the default
#: starts at the default period).
ENV_KWARGS = {"control_period": 0.005, "leaving_charge": "remaining"}


class NearUprightStarts(gym.Wrapper):
    """Reset to a state drawn near the upright goal from the env's own ``np_random``."""

    def reset(self, *, seed=None, options=None):
        if seed is not None:
            self.env.reset(seed=seed)
        rng = self.env.unwrapped.np_random
        goal = self.env.unwrapped.problem.goal
        x = goal + rng.uniform(-1.0, 1.0, size=4) * np.array([0.1, 0.1, 0.15, 0.1])
        return self.env.reset(options={"state": x})


def make_env() -> gym.Env:
    return gym.wrappers.RescaleAction(NearUprightStarts(gym.make(ENV_ID, **ENV_KWARGS)), -1.0, 1.0)


def evaluate(act, episodes: int, seed: int) -> tuple[float, float]:
    """Mean episode length and return of ``act(obs, rng)`` over ``episodes`` seeded near-upright starts."""
    env = make_env()
    lengths, returns = [], []
    for k in range(episodes):
        obs, _ = env.reset(seed=seed + 1000 + k)
        rng = np.random.default_rng(seed + k)
        total, steps, done = 0.0, 0, False
        while not done:
            obs, reward, terminated, truncated, _ = env.step(act(obs, rng))
            total += reward
            steps += 1
            done = terminated or truncated
        lengths.append(steps)
        returns.append(total)
    return float(np.mean(lengths)), float(np.mean(returns))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--timesteps", type=int, default=60_000, help="PPO training steps (default 60000)")
    parser.add_argument("--evals", type=int, default=6, help="evaluations along training (default 6)")
    parser.add_argument("--episodes", type=int, default=10, help="episodes per evaluation (default 10)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    from decomp_gym.agents.common import in_memory_logger

    torch.set_num_threads(1)
    base = gym.make(ENV_ID, **ENV_KWARGS).unwrapped
    K = lqr_policy(base.problem)
    lo, hi = base.problem.lims[:, 0], base.problem.lims[:, 1]
    to_unit = lambda u: 2 * (u - lo) / (hi - lo) - 1  # noqa: E731  (the inverse of RescaleAction)
    rand = evaluate(lambda obs, rng: rng.uniform(-1, 1, size=2), args.episodes, args.seed)
    lqr = evaluate(lambda obs, rng: to_unit(K(obs)), args.episodes, args.seed)
    print(f"{'policy':>22s} {'mean length (of 800)':>21s} {'mean return':>12s}")
    print(f"{'random':>22s} {rand[0]:21.1f} {rand[1]:12.1f}")
    print(f"{'joint LQR':>22s} {lqr[0]:21.1f} {lqr[1]:12.1f}")

    vec = VecNormalize(make_vec_env(make_env, n_envs=1, seed=args.seed), norm_obs=False, norm_reward=True)
    model = PPO("MlpPolicy", vec, seed=args.seed, device="cpu", verbose=0)
    model.set_logger(in_memory_logger())
    chunk = max(1, args.timesteps // args.evals)
    start = time.perf_counter()
    for _ in range(1, args.evals + 1):
        model.learn(total_timesteps=chunk, reset_num_timesteps=False)
        length, ret = evaluate(lambda obs, rng: model.predict(obs, deterministic=True)[0], args.episodes, args.seed)
        label = f"PPO @ {model.num_timesteps} steps"
        print(f"{label:>22s} {length:21.1f} {ret:12.1f}   ({time.perf_counter() - start:.0f} s)", flush=True)


if __name__ == "__main__":
    main()
