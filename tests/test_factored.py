"""Tests of the factored action, the node-table observation and their env options.

The truth they hold the factored masks to is ``splitting.split_actions`` / ``splitting.splits`` (tested against
``enumerate_all`` in test_moves.py) and the flat encoding's ``legal_splits``; the table is held to the tree it came
from and to ``estimate.f_comp`` and a scipy Riccati solution.
"""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
import scipy.linalg

import decomp_gym  # noqa: F401  (registers the env ids)
from decomp_gym.combinatorics import enumerate_all, sample_uniform
from decomp_gym.envs.decomposition import ACTIONS, OBSERVATIONS, DecompositionEnv
from decomp_gym.envs.registration import DECOMPOSE_ENVS, register_envs
from decomp_gym.estimate import Evaluator, box_moments, f_comp
from decomp_gym.node_table import NodeFeatures, table_columns, table_width
from decomp_gym.splitting import Split, apply_split, legal_splits, score, split_actions, splits
from decomp_gym.splitting_factored import (
    EMPTY,
    Partial,
    advance,
    choice_mask,
    choose,
    factored_size,
    skip_forced,
    split_choices,
)
from decomp_gym.systems import get_system
from decomp_gym.tree import InputTree

register_envs()
SYSTEM_IDS = [env_id for env_id, system in DECOMPOSE_ENVS.items() if system is not None]


def flat_index(n: int, a_mask: int, s_mask: int, arrangement: int) -> int:
    """The flat encoding of splitting's module docstring, written out again."""
    return ((a_mask - 1) * 2**n + s_mask) * 3 + arrangement


def complete_sequences(tree: InputTree, step=choose, start: Partial = EMPTY):
    """Every sequence of legal choices from ``start`` that ends in a split, with the Split it makes."""
    out = []

    def walk(partial: Partial, path: tuple):
        legal = np.flatnonzero(choice_mask(tree, partial))
        assert len(legal), f"dead end at {partial}"
        for choice in legal:
            if partial.phase == 0 and choice == tree.m:
                continue  # stop
            nxt = step(tree, partial, int(choice))
            if isinstance(nxt, Partial):
                walk(nxt, path + (int(choice),))
            else:
                assert isinstance(nxt, Split)
                out.append((path + (int(choice),), nxt))

    walk(start, ())
    return out


@pytest.mark.parametrize(("n", "m"), [(4, 2), (3, 3), (2, 4), (1, 3)])
def test_every_split_is_reachable_exactly_once_on_every_tree(n, m):
    for tree in [InputTree.undecomposed(n, m), *enumerate_all(n, m)]:
        sequences = complete_sequences(tree)
        made = [split for _, split in sequences]
        expected = split_actions(tree)
        assert len(made) == len(set(made)) == len(expected)
        assert set(made) == set(expected)
        assert {apply_split(tree, s) for s in made} == set(splits(tree))
        # The four choices are the flat index's fields: the exact masks give exactly the legal flat indices.
        indices = sorted(flat_index(n, *path[1:]) for path, _ in sequences)
        assert indices == legal_splits(tree).tolist()
        for path, split in sequences:
            assert split_choices(tree, split) == path
        root = choice_mask(tree)
        assert root[m] == tree.is_decomposition and root.any()
        # With forced choices taken by the env the same splits are reached, each once.
        start = skip_forced(tree)
        if isinstance(start, Partial):
            forced = [s for _, s in complete_sequences(tree, advance, start)]
            assert len(forced) == len(set(forced)) and set(forced) == set(expected)


@pytest.mark.parametrize("name", ["biped", "quadcopter"])
def test_factored_masks_agree_with_the_flat_masks_on_robot_trees(name):
    system = get_system(name)
    rng = np.random.default_rng(5)
    trees = [InputTree.undecomposed(system.n, system.m), *sample_uniform(system.n, system.m, 10, rng)]
    for tree in trees:
        sequences = complete_sequences(tree)
        indices = [flat_index(system.n, *path[1:]) for path, _ in sequences]
        assert len(indices) == len(set(indices))
        assert sorted(indices) == legal_splits(tree).tolist()
        assert len(indices) == len(split_actions(tree))


def test_illegal_choices_are_refused_and_every_mask_entry_is_exact():
    tree = InputTree.undecomposed(3, 3)
    assert factored_size(3, 3) == 8
    mask = choice_mask(tree)
    assert mask.tolist() == [True, False, False, False, False, False, False, False]  # leaf 0 only; no stop yet
    for choice in (1, 2, 3):
        with pytest.raises(ValueError, match="illegal"):
            choose(tree, EMPTY, choice)
    leaf = Partial(leaf=0)
    assert np.flatnonzero(choice_mask(tree, leaf)).tolist() == [0b001, 0b011, 0b101]  # A holds input 0, proper
    with pytest.raises(ValueError, match="illegal"):
        choose(tree, leaf, 0b110)  # the mirror of {0}: A lacks the smallest input
    assert choice_mask(tree, Partial(0, 0b001)).sum() == 8  # any subset of the 3 own states
    assert choice_mask(tree, Partial(0, 0b001, 0)).tolist()[:3] == [False, False, True]  # A gets no state: B under A
    assert choice_mask(tree, Partial(0, 0b001, 0b111)).tolist()[:3] == [False, True, False]
    assert choice_mask(tree, Partial(0, 0b001, 0b010)).tolist()[:3] == [True, True, True]
    split = choose(tree, Partial(0, 0b011, 0b100), 2)
    assert split == Split((0, 1, 2), (0, 1), (2,), "b_under_a")
    with pytest.raises(ValueError, match="splittable leaf"):
        choice_mask(apply_split(tree, split), Partial(leaf=0))  # {0, 1} is now an inner node
    for bad in (-1, 8, 2.0, True):
        with pytest.raises(ValueError, match="integer"):
            choose(tree, EMPTY, bad)
    # Forced choices: the start of (3, 3) has one splittable leaf and no stop, so the env asks for A first.
    assert skip_forced(tree) == Partial(leaf=0)
    assert advance(tree, Partial(0, 0b001), 0) == Split((0, 1, 2), (0,), (), "b_under_a")


# ---- the env ----------------------------------------------------------------------------------------

COMBOS = [(a, o) for a in ACTIONS for o in OBSERVATIONS]


@pytest.mark.parametrize(("action", "observation"), COMBOS)
@pytest.mark.parametrize("env_id", SYSTEM_IDS)
def test_check_env_for_every_option(env_id, action, observation):
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = gym.make(env_id, action=action, observation=observation).unwrapped
    assert (env.action, env.observation) == (action, observation)
    check_env(env, skip_render_check=True)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sb3_check_env(env, warn=True)


def test_options_are_checked_and_the_defaults_unchanged():
    env = gym.make("PolicyDecomp-Decompose-Biped-v0").unwrapped
    assert (env.action, env.observation, env.action_space.n) == ("flat", "keys", 2689)
    assert set(env.observation_space.spaces) == {"C", "S", "leaf", "fitness"}
    factored = gym.make("PolicyDecomp-Decompose-Quadcopter-v0", action="factored").unwrapped
    assert factored.action_space.n == 1024 and factored.max_steps == 4 * 13
    with pytest.raises(ValueError, match="action must be one of"):
        DecompositionEnv("biped", action="multidiscrete")
    with pytest.raises(ValueError, match="observation must be one of"):
        DecompositionEnv("biped", observation="graph")
    with pytest.raises(ValueError, match="max_steps"):
        DecompositionEnv("biped", action="factored", max_steps=5)


def random_episode(env: DecompositionEnv, rng: np.random.Generator, stop_prob: float = 0.2):
    env.reset()
    rewards, trees, done, info = [], [env.tree], False, {}
    while not done:
        legal = np.flatnonzero(env.action_masks())
        if env.partial.phase == 0 and len(legal) > 1 and rng.random() > stop_prob:
            legal = legal[legal != env.m]
        obs, reward, terminated, truncated, info = env.step(int(rng.choice(legal)))
        assert env.observation_space.contains(obs) and not info["invalid_action"] and not truncated
        if not info["scored"]:
            assert reward == 0.0 and (env.tree == trees[-1])
        rewards.append(reward)
        trees.append(env.tree)
        done = terminated
    return rewards, trees, info


@pytest.mark.parametrize("observation", OBSERVATIONS)
@pytest.mark.parametrize("name", ["biped", "quadcopter", "cartpole"])
def test_factored_episodes_return_the_final_score_and_make_mcts_children(name, observation):
    system = get_system(name)
    evaluator = Evaluator(system)
    env = DecompositionEnv(system, evaluator=evaluator, action="factored", observation=observation)
    rng = np.random.default_rng(2)
    for _ in range(6):
        rewards, trees, info = random_episode(env, rng)
        final = trees[-1]
        assert final.is_decomposition
        assert len(rewards) <= 4 * (system.m - 1) + 1
        distinct = [t for a, t in zip(trees, trees[1:]) if t != a]
        for before, after in zip([trees[0], *distinct], distinct):
            assert after.num_groups == before.num_groups + 1
            if name != "quadcopter":
                assert after in splits(before)
        assert sum(rewards) == pytest.approx(score(evaluator(final).fitness), abs=1e-12)
        assert info["fitness"] == evaluator(final).fitness


def test_factored_returns_rank_every_cartpole_tree_like_f():
    """Every one of the 44 cart-pole trees is one factored episode away; returns order them as F does."""
    system = get_system("cartpole")
    env = DecompositionEnv(system, action="factored")
    returns, fitness = {}, {}
    env.reset()
    for path, _split in complete_sequences(env.tree, advance, env.partial):
        env.reset()
        total = 0.0
        for choice in path:
            _, reward, terminated, _, info = env.step(choice)
            total += reward
        assert terminated and info["scored"]
        returns[env.tree] = total
        fitness[env.tree] = info["fitness"]
    assert len(returns) == 44 and set(returns) == set(enumerate_all(4, 2))
    order = sorted(returns, key=fitness.get)
    assert all(returns[a] >= returns[b] for a, b in zip(order, order[1:]))


# ---- the node table ------------------------------------------------------------------------------------


def tree_from_table(table: np.ndarray, n: int, m: int) -> InputTree:
    """Read the structure back out of the table: rows, inputs, own states and parents."""
    cols = table_columns(n, m)
    col = {c: i for i, c in enumerate(cols)}
    rows = [j for j in range(m) if table[j, col["present"]] == 1]
    position = {j: k for k, j in enumerate(rows)}
    entries = []
    for j in rows:
        inputs = [k for k in range(m) if table[j, col[f"inputs[{k}]"]] == 1]
        states = [i for i in range(n) if table[j, col[f"own_states[{i}]"]] == 1]
        parent = [k for k in range(m) if table[j, col[f"parent[{k}]"]] == 1]
        entries.append((inputs, states, position[parent[0]] if parent else -1))
    return InputTree.from_node_list(n, m, entries)


@pytest.mark.parametrize("name", ["biped", "quadcopter"])
def test_node_table_carries_the_tree_and_its_lqr_columns_are_right(name):
    system = get_system(name)
    evaluator = Evaluator(system)
    features = NodeFeatures(system, evaluator.ref)
    assert len(table_columns(system.n, system.m)) == table_width(system.n, system.m)
    col = {c: i for i, c in enumerate(table_columns(system.n, system.m))}
    A, B = system.jacobians()
    P = scipy.linalg.solve_continuous_are(A - 0.5 * system.lam * np.eye(system.n), B, system.Q, system.R)
    K = np.linalg.solve(system.R, B.T @ P)
    M = box_moments(system)
    for tree in sample_uniform(system.n, system.m, 15, np.random.default_rng(7)):
        table = features.table(tree)
        assert table.shape == (system.m, table_width(system.n, system.m)) and table.dtype == np.float32
        assert 0 <= table.min() and table.max() <= 1
        assert tree_from_table(table, system.n, system.m) == tree
        # compute = score(share) with score = -log10(x)/25, so the shares add up to the tree's F_comp.
        present = table[:, col["present"]] == 1
        shares = 10.0 ** (-25.0 * table[present, col["compute"]].astype(float))
        assert shares.sum() == pytest.approx(f_comp(system, tree), rel=1e-5)
        for node in tree.nodes:
            row = table[node.inputs[0]]
            depth = int(np.flatnonzero(row[[col[f"depth[{d}]"] for d in range(system.m)]])[0])
            parent, expected = tree.parent(node), 0
            while parent is not None:
                parent, expected = tree.parent(parent), expected + 1
            assert depth == expected
            U, out = list(node.inputs), [i for i in range(system.n) if i not in node.subtree_states]
            weight = K[U] ** 2 * np.diag(M)
            lost = weight[:, out].sum() / weight.sum()
            assert row[col["gain_lost"]] == pytest.approx(lost, abs=1e-6)
            assert row[col["splittable"]] == (node.is_leaf and len(node.inputs) > 1)
