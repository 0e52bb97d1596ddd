"""Tests of the splitting MDP: encoding, masks against ``splitting.splits``, rewards, env API."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import decomp_gym  # noqa: F401  (registers the env ids)
from decomp_gym.combinatorics import count, enumerate_all, sample_uniform
from decomp_gym.envs.decomposition import (
    STOP,
    ActionCode,
    DecompositionEnv,
    action_mask,
    decode_action,
    decode_index,
    encode_split,
    is_terminal,
    legal_actions,
    legal_splits,
    next_tree,
    num_actions,
    potential,
    score,
    stop_index,
    transition,
)
from decomp_gym.envs.registration import DECOMPOSE_ENVS, register_envs
from decomp_gym.estimate import Evaluator
from decomp_gym.splitting import Split, split_actions, splits
from decomp_gym.systems import get_system
from decomp_gym.tree import InputTree, Names

register_envs()
SYSTEM_IDS = [env_id for env_id, system in DECOMPOSE_ENVS.items() if system is not None]


def mirrored(tree: InputTree, split: Split) -> Split:
    leaf = next(node for node in tree.leaves if node.inputs == split.leaf_inputs)
    arrangement = {"decoupled": "decoupled", "a_under_b": "b_under_a", "b_under_a": "a_under_b"}[split.arrangement]
    return Split(
        split.leaf_inputs, split.group_b, tuple(i for i in leaf.states if i not in split.states_a), arrangement
    )


# ---- encoding and masks ---------------------------------------------------------------------------


@pytest.mark.parametrize(("n", "m", "size"), [(4, 2, 97), (6, 4, 2689), (8, 4, 10753), (10, 4, 43009)])
def test_action_space_sizes(n, m, size):
    assert num_actions(n, m) == size
    assert stop_index(n, m) == size - 1
    assert decode_index(size - 1, n, m) is STOP


def test_decode_index_fields():
    # a_mask = 0b0101 (inputs 0, 2), s_mask = 0b110 (states 1, 2), arrangement 2 (B under A), n = 3
    index = ((0b0101 - 1) * 2**3 + 0b110) * 3 + 2
    assert decode_index(index, 3, 4) == ActionCode((0, 2), (1, 2), "b_under_a")
    for bad in (-1, num_actions(3, 4), 2.0, True, "3"):
        with pytest.raises(ValueError):
            decode_index(bad, 3, 4)


@pytest.mark.parametrize(("n", "m"), [(4, 2), (3, 3), (2, 4), (1, 3)])
def test_masks_agree_with_splits_on_every_tree(n, m):
    trees = [InputTree.undecomposed(n, m), *enumerate_all(n, m)]
    assert len(trees) == count(n, m) + 1
    for tree in trees:
        actions = legal_splits(tree)
        children = [next_tree(tree, int(a)) for a in actions]
        expected = splits(tree)
        assert len(children) == len(expected) == len(set(children))
        assert set(children) == set(expected)
        assert sorted(encode_split(tree, s) for s in split_actions(tree)) == actions.tolist()
        mask = action_mask(tree)
        assert mask.any(), "a mask is never all False"
        assert mask[-1] == tree.is_decomposition
        assert np.flatnonzero(mask).tolist() == legal_actions(tree).tolist()
        assert is_terminal(tree) == (len(actions) == 0)


@pytest.mark.parametrize("name", ["biped", "quadcopter"])
def test_masks_agree_with_splits_on_robot_trees(name):
    system = get_system(name)
    rng = np.random.default_rng(3)
    trees = [InputTree.undecomposed(system.n, system.m), *sample_uniform(system.n, system.m, 12, rng)]
    for tree in trees:
        actions = legal_splits(tree)
        assert len(actions) == len(split_actions(tree))
        assert sorted(encode_split(tree, s) for s in split_actions(tree)) == actions.tolist()
    tree = trees[0]
    picks = rng.choice(legal_splits(tree), size=30, replace=False)
    assert {next_tree(tree, int(a)) for a in picks} <= set(splits(tree))


def test_mirrored_split_has_the_canonical_index():
    tree = InputTree.undecomposed(3, 3)
    for split in split_actions(tree):
        twin = mirrored(tree, split)
        assert encode_split(tree, twin) == encode_split(tree, split)
        assert next_tree(tree, twin) == next_tree(tree, split)
        assert decode_action(encode_split(tree, split), tree) == split


def test_illegal_actions_are_refused_with_a_reason():
    tree = InputTree.undecomposed(3, 3)
    with pytest.raises(ValueError, match="stop needs a decomposition"):
        next_tree(tree, STOP)
    # The mirror's raw index (A lacks the smallest input 0) is illegal.
    mirror_index = ((0b110 - 1) * 2**3 + 0b001) * 3 + 0
    with pytest.raises(ValueError, match="smallest input"):
        decode_action(mirror_index, tree)
    # A split that leaves B without a state.
    empty_b = ((0b001 - 1) * 2**3 + 0b111) * 3 + 0
    with pytest.raises(ValueError, match="without a state"):
        next_tree(tree, empty_b)
    child = next_tree(tree, ((0b001 - 1) * 2**3 + 0b001) * 3 + 1)  # A={0} under B={1,2}
    inner = ((0b010 - 1) * 2**3 + 0b010) * 3 + 0  # splits {1,2}, which is now an inner node
    with pytest.raises(ValueError, match="inner node|smallest"):
        decode_action(inner, child)
    assert next_tree(child, STOP) is child


def test_score_is_the_log_scale():
    assert score(1.0) == 0.0 and math.copysign(1, score(1.0)) == 1
    assert score(1e-5) == pytest.approx(0.2)
    assert score(1e-30) == 1.0 and score(0.0) == 1.0
    assert score(2.0) == 0.0


# ---- the env ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("env_id", SYSTEM_IDS)
def test_check_env_gymnasium_and_sb3(env_id):
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = gym.make(env_id)
    check_env(env.unwrapped, skip_render_check=False)
    with _no_warning():
        sb3_check_env(env.unwrapped, warn=True)
    env.close()


class _no_warning:
    def __enter__(self):
        import warnings

        self._ctx = warnings.catch_warnings(record=True)
        self.records = self._ctx.__enter__()
        warnings.simplefilter("always")
        return self

    def __exit__(self, *exc):
        self._ctx.__exit__(*exc)
        messages = [str(w.message) for w in self.records]
        assert not messages, messages
        return False


def test_generic_id_takes_a_system_or_a_name():
    system = get_system("manipulator3")
    for arg in (system, "manipulator3"):
        env = gym.make("PolicyDecomp-Decompose-v0", system=arg)
        obs, _ = env.reset(seed=0)
        assert obs["S"].shape == (3, 6) and env.action_space.n == num_actions(6, 3)
    with pytest.raises(TypeError, match="system="):
        gym.make("PolicyDecomp-Decompose-v0")
    with pytest.raises(ValueError, match="unknown system"):
        DecompositionEnv("no-such-robot")


def random_episode(env: DecompositionEnv, rng: np.random.Generator, stop_prob: float = 0.2):
    obs, info = env.reset()
    rewards, trees = [], [env.tree]
    done = False
    while not done:
        legal = np.flatnonzero(env.action_masks())
        splits_only = legal[legal != stop_index(env.n, env.m)]
        if len(splits_only) and (not env.tree.is_decomposition or rng.random() > stop_prob):
            action = int(rng.choice(splits_only))
        else:
            action = stop_index(env.n, env.m)
        obs, reward, terminated, truncated, info = env.step(action)
        assert env.observation_space.contains(obs)
        assert not info["invalid_action"] and not truncated
        rewards.append(reward)
        trees.append(env.tree)
        done = terminated
    return rewards, trees, info


@pytest.mark.parametrize("name", ["biped", "quadcopter", "cartpole"])
def test_valid_actions_give_valid_trees_and_the_return_is_the_final_score(name):
    system = get_system(name)
    evaluator = Evaluator(system)
    env = DecompositionEnv(system, evaluator=evaluator)
    rng = np.random.default_rng(1)
    for _ in range(8):
        rewards, trees, info = random_episode(env, rng)
        final = trees[-1]
        assert isinstance(final, InputTree) and final.is_decomposition
        InputTree(final.n, final.m, final.roots)  # the constructor validates every rule
        assert len(rewards) <= system.m
        for before, after in zip(trees, trees[1:]):
            assert after == before or after.num_groups == before.num_groups + 1
            if name != "quadcopter":  # 21,476 children at its root: too many to build here
                assert after == before or after in splits(before)
        assert sum(rewards) == pytest.approx(score(evaluator(final).fitness), abs=1e-12)
        assert info["fitness"] == evaluator(final).fitness
        assert info["is_decomposition"] and (env.action_masks()[:-1].any() != is_terminal(final))
    assert InputTree.undecomposed(system.n, system.m).key() not in evaluator.cache


def test_returns_rank_the_cartpole_trees_like_f():
    system = get_system("cartpole")
    env = DecompositionEnv(system)
    returns, fitness = [], []
    env.reset()
    for action in legal_splits(env.tree):
        env.reset()
        _, reward, terminated, _, info = env.step(int(action))
        assert terminated  # two inputs: one split and no split is left
        returns.append(reward)
        fitness.append(info["fitness"])
    assert len(returns) == count(4, 2)
    order_by_f = np.argsort(fitness, kind="stable")
    assert all(returns[a] >= returns[b] for a, b in zip(order_by_f, order_by_f[1:]))


def test_same_seed_same_episode():
    def play(seed: int):
        env = gym.make("PolicyDecomp-Decompose-Biped-v0")
        obs, _ = env.reset(seed=seed)
        env.action_space.seed(seed)
        out, done = [], False
        while not done:
            action = env.action_space.sample(mask=env.unwrapped.action_masks().astype(np.int8))
            obs, reward, terminated, truncated, info = env.step(action)
            out.append((int(action), reward, info["tree"], {k: v.tolist() for k, v in obs.items()}))
            done = terminated or truncated
        return out

    assert play(5) == play(5)
    assert play(5) != play(6)


def test_invalid_actions_are_penalised_no_ops_and_truncate():
    system = get_system("biped")
    env = DecompositionEnv(system, invalid_penalty=0.5, max_steps=6)
    obs, _ = env.reset()
    start = env.tree
    bad = [stop_index(6, 4), -3, num_actions(6, 4), 10**9, 1.5, "x", np.array([1, 2])]
    mirror = ((0b1110 - 1) * 2**6 + 0b111111) * 3 + 1  # A lacks input 0
    for step, action in enumerate([*bad[:5], mirror], 1):
        obs2, reward, terminated, truncated, info = env.step(action)
        assert reward == -0.5 and info["invalid_action"] and not terminated
        assert env.tree is start and all(np.array_equal(obs[k], obs2[k]) for k in obs)
        assert truncated == (step >= 6)
    env.reset()
    for action in bad[5:]:
        _, reward, _, _, info = env.step(action)
        assert info["invalid_action"] and reward == -0.5
    with pytest.raises(ValueError, match="max_steps"):
        DecompositionEnv(system, max_steps=2)


def test_stop_after_a_split_ends_the_episode_and_only_stop_at_the_end():
    env = DecompositionEnv("biped")
    env.reset()
    action = int(legal_splits(env.tree)[0])
    _, r1, terminated, _, info = env.step(action)
    assert not terminated and info["is_decomposition"]
    assert env.action_masks()[-1]
    _, r2, terminated, _, info = env.step(stop_index(6, 4))
    assert terminated and r2 == 0.0
    # A fully split tree: no split is left, only stop is legal.
    leaves = InputTree.from_node_list(
        6, 4, [((0,), (0, 1), -1), ((1,), (2,), -1), ((2,), (3,), -1), ((3,), (4, 5), -1)]
    )
    env.reset(options={"tree": leaves})
    assert np.flatnonzero(env.action_masks()).tolist() == [stop_index(6, 4)]


def test_shared_evaluator_never_rescores_and_reset_from_a_tree():
    system = get_system("manipulator2")
    evaluator = Evaluator(system)
    a, b = DecompositionEnv(system, evaluator=evaluator), DecompositionEnv(evaluator=evaluator)
    for env in (a, b):
        env.reset()
        env.step(int(legal_splits(env.tree)[3]))
    assert evaluator.unique == 1 and evaluator.hits >= 1
    tree = a.tree
    obs, info = b.reset(options={"tree": tree.to_json(system)})
    assert b.tree == tree and info["fitness"] == evaluator(tree).fitness
    with pytest.raises(ValueError, match="unknown reset options"):
        b.reset(options={"state": 1})
    with pytest.raises(ValueError, match="scores system"):
        DecompositionEnv("cartpole", evaluator=evaluator)


def test_observation_and_render():
    system = get_system("biped")
    env = DecompositionEnv(system, render_mode="ansi")
    obs, info = env.reset()
    assert obs["leaf"].tolist() == [1, 1, 1, 1] and obs["C"].sum() == 12 and obs["S"].sum() == 24
    assert info["fitness"] is None and info["num_groups"] == 1
    assert 0 < obs["fitness"][0] <= 1 and obs["fitness"][1] == 0  # exact (the floor) and the full cost
    assert "pi_{F_r, F_l, tau_r, tau_l}" in env.render()
    # A under B: A's node becomes a leaf under an inner node.
    split = Split((0, 1, 2, 3), (0,), (0, 1), "a_under_b")
    obs, *_ = env.step(encode_split(env.tree, split))
    C, S = env.tree.key_matrices()
    assert np.array_equal(obs["C"], C) and np.array_equal(obs["S"], S)
    assert obs["leaf"].tolist() == [1, 0, 0, 0]
    with pytest.raises(ValueError, match="render_mode"):
        DecompositionEnv(system, render_mode="human")


def test_names_from_a_names_object_are_not_a_system():
    with pytest.raises(TypeError):
        DecompositionEnv(Names.default(3, 2))  # type: ignore[arg-type]


def test_transition_is_the_env_step_without_an_env():
    system = get_system("biped")
    evaluator = Evaluator(system)
    env = DecompositionEnv(system, evaluator=evaluator)
    env.reset()
    tree = env.tree
    assert potential(tree, evaluator) == 0.0 and evaluator.unique == 0
    rng = np.random.default_rng(0)
    for _ in range(3):
        action = int(rng.choice(legal_splits(tree)))
        expected = transition(tree, action, evaluator)
        _, reward, terminated, _, _ = env.step(action)
        assert (env.tree, reward, terminated) == expected
        tree = env.tree
        if terminated:
            break
    assert transition(tree, STOP, evaluator) == (tree, 0.0, True)


def test_env_pickles():
    import pickle

    env = DecompositionEnv("biped")
    env.reset()
    env.step(int(legal_splits(env.tree)[5]))
    clone = pickle.loads(pickle.dumps(env))
    assert clone.tree == env.tree and np.array_equal(clone.action_masks(), env.action_masks())
