"""``ToleranceBonus``: the env's reward plus the stated bonus, recomputed from the spec's tolerances; the checkers."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import warnings

import gymnasium as gym
import numpy as np
import pytest

import decomp_gym  # noqa: F401  (registers the ids)
from decomp_gym import policies
from decomp_gym.envs import ToleranceBonus
from decomp_gym.systems import get_system


def _tolerance_by_hand(problem) -> np.ndarray:
    """The spec's goal tolerances: the named ones, else 5% of the limits' width (docs/spec.md section 6)."""
    width = problem.limits[:, 1] - problem.limits[:, 0]
    return np.array([problem.goal_tolerances.get(name, 0.05 * w) for name, w in zip(problem.state_names, width)])


@pytest.mark.parametrize(("robot", "bonus", "all_states"), [("quadcopter", 0.5, 1.0), ("cartpole", 0.1, 0.0)])
def test_reward_is_the_envs_plus_the_bonus(robot, bonus, all_states):
    """Side by side with the plain env from the same start: ``r + frame_skip (bonus k / n + all_states [k = n])``.

    The LQR held for the period brings every state inside (the full bonus), the largest inputs then make
    it leave (no bonus on the terminating step).
    """
    problem = get_system(robot)
    env_id = problem.env_id
    plain, shaped = gym.make(env_id), ToleranceBonus(gym.make(env_id), bonus=bonus, all_states=all_states)
    tol = _tolerance_by_hand(problem)
    skip = plain.unwrapped.frame_skip
    lqr = policies.lqr(plain, control_period=plain.unwrapped.dt)
    rng = np.random.default_rng(3)
    obs, _ = plain.reset(seed=7)
    obs_w, _ = shaped.reset(seed=7)
    np.testing.assert_array_equal(obs, obs_w)
    counts, terminated, steps = [], False, 0
    while not terminated:
        steps += 1
        action = lqr(obs) if steps <= 100 else problem.lims[:, 1] * rng.uniform(1.0, 3.0)
        obs, reward, terminated, truncated, _ = plain.step(action)
        obs_w, reward_w, terminated_w, truncated_w, info = shaped.step(action)
        np.testing.assert_array_equal(obs, obs_w)
        assert (terminated, truncated) == (terminated_w, truncated_w)
        k = int(np.sum(np.abs(obs - problem.goal) <= tol))  # float64 observations are the spec state
        expected = reward + (0.0 if terminated else skip * (bonus * k / problem.n + all_states * (k == problem.n)))
        assert reward_w == pytest.approx(expected, rel=1e-12, abs=1e-12)
        assert info["env_reward"] == reward
        assert info["in_tolerance"] == (k == problem.n)
        counts.append(0 if terminated else k)
        assert steps < plain.unwrapped._horizon, "the largest inputs must leave before the episode ends"
    assert problem.n in counts[:100], "the LQR must reach the full bonus"
    assert counts[-1] == 0 and "penalty" in info


def test_bonus_follows_the_period():
    """The bonus is per physics step: the same per second at 1 ms and at 20 ms."""
    fine = ToleranceBonus(gym.make("PolicyDecomp-Quadcopter-v0", control_period=1e-3), bonus=0.2)
    coarse = ToleranceBonus(gym.make("PolicyDecomp-Quadcopter-v0"), bonus=0.2)
    goal = get_system("quadcopter").goal
    for env in (fine, coarse):
        env.reset(options={"state": goal})
        _, reward, *_, info = env.step(env.unwrapped.problem.u0)
        assert info["tolerance_bonus"] == pytest.approx(0.2 * env.unwrapped.frame_skip)
        assert reward == pytest.approx(info["env_reward"] + 0.2 * env.unwrapped.frame_skip)
    assert coarse.unwrapped.frame_skip == 20 * fine.unwrapped.frame_skip


def test_checkers_pass_with_the_wrapper():
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    kwargs = {"normalize_actions": True, "dtype": "float32"}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "is different from the unwrapped version": a wrapper is the point
        check_env(ToleranceBonus(gym.make("PolicyDecomp-Quadcopter-v0", **kwargs)), skip_render_check=True)
        sb3_check_env(ToleranceBonus(gym.make("PolicyDecomp-Quadcopter-v0", **kwargs)), warn=True)


@pytest.mark.parametrize("bonus", [0, -1.0, float("nan"), float("inf"), True, "1"])
def test_bad_bonus_raises(bonus):
    with pytest.raises(ValueError, match="bonus"):
        ToleranceBonus(gym.make("PolicyDecomp-Cartpole-v0"), bonus=bonus)


@pytest.mark.parametrize("all_states", [-0.1, float("nan"), float("inf"), None])
def test_bad_all_states_bonus_raises(all_states):
    with pytest.raises(ValueError, match="all_states"):
        ToleranceBonus(gym.make("PolicyDecomp-Cartpole-v0"), all_states=all_states)


def test_bad_tolerance_and_env_raise():
    with pytest.raises(ValueError, match="tolerance"):
        ToleranceBonus(gym.make("PolicyDecomp-Cartpole-v0"), tolerance={"theta": -0.1})
    with pytest.raises(TypeError, match="control env"):
        ToleranceBonus(gym.make("CartPole-v1"))
