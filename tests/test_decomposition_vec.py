"""The splitting MDP with SB3's vector helpers and MaskablePPO, and its rgb_array drawing."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import decomp_gym  # noqa: F401  (registers the ids)
from decomp_gym.agents.common import in_memory_logger
from decomp_gym.envs.decomposition import DecompositionEnv
from decomp_gym.plots import tree_image
from decomp_gym.systems import get_system
from decomp_gym.tree import InputTree

ENV_ID = "PolicyDecomp-Decompose-Cartpole-v0"


def test_rgb_array_draws_the_current_tree():
    """A frame of fixed size per episode; a split changes the picture; it is ``show``'s drawing."""
    env = gym.make(ENV_ID, render_mode="rgb_array", width=320, height=240)
    env.reset(seed=0)
    first = env.render()
    assert first.shape == (240, 320, 3) and first.dtype == np.uint8
    assert first.std() > 5  # not a blank canvas
    masks = env.unwrapped.action_masks()
    legal = np.flatnonzero(masks[:-1])  # a split, not STOP
    env.step(int(legal[0]))
    second = env.render()
    assert second.shape == first.shape and np.any(second != first)
    system = get_system("cartpole")
    tree = env.unwrapped.tree
    title = f"{tree.notation(system)}   F = {env.unwrapped.estimate.fitness:.3e}"
    same = tree_image(system, tree, 320, 240, title=title)
    np.testing.assert_array_equal(second, same)
    assert not np.array_equal(tree_image(system, InputTree.undecomposed(4, 2), 320, 240), same)


def test_make_vec_env_with_two_envs():
    """SB3's make_vec_env asks for render_mode="rgb_array"; the env used to reject it (ValueError)."""
    env_util = pytest.importorskip("stable_baselines3.common.env_util")
    vec = env_util.make_vec_env(ENV_ID, n_envs=2, seed=0)
    try:
        obs = vec.reset()
        assert obs["C"].shape == (2, 2, 2)
        masks = np.stack(vec.env_method("action_masks"))
        assert masks.shape == (2, vec.action_space.n) and masks.any(axis=1).all()
        actions = np.array([np.flatnonzero(m)[0] for m in masks])
        obs, rewards, dones, infos = vec.step(actions)
        assert rewards.shape == (2,) and np.all(np.isfinite(rewards))
        frames = vec.get_images()
        assert len(frames) == 2 and all(f.shape == (480, 640, 3) for f in frames)
    finally:
        vec.close()


def test_maskable_ppo_trains_through_make_vec_env_in_subprocesses():
    """A few hundred MaskablePPO steps on two SubprocVecEnv workers; every action it then takes is legal.

    Subprocesses do not import decomp_gym; Gymnasium's ``"module:id"`` form registers the ids there.
    Before, the workers raised ValueError on render_mode="rgb_array" (ConnectionResetError here).
    """
    sb3_contrib = pytest.importorskip("sb3_contrib")
    env_util = pytest.importorskip("stable_baselines3.common.env_util")
    from stable_baselines3.common.vec_env import SubprocVecEnv

    vec = env_util.make_vec_env(f"decomp_gym:{ENV_ID}", n_envs=2, seed=0, vec_env_cls=SubprocVecEnv)
    try:
        settings = {"n_steps": 64, "batch_size": 64, "n_epochs": 2, "seed": 0, "device": "cpu"}
        model = sb3_contrib.MaskablePPO("MultiInputPolicy", vec, **settings)
        model.set_logger(in_memory_logger())
        model.learn(total_timesteps=256)
        assert model.num_timesteps >= 256
    finally:
        vec.close()
    env = DecompositionEnv("cartpole")
    obs, _ = env.reset(seed=1)
    done = False
    while not done:
        action, _ = model.predict(obs, action_masks=env.action_masks(), deterministic=True)
        obs, reward, terminated, truncated, info = env.step(int(action))
        assert not info["invalid_action"]
        done = terminated or truncated
