"""Tests of the MCTS split moves of the splitting MDP (decomp_gym/splitting.py, docs/spec.md section 1)."""

from __future__ import annotations

from collections import deque

import pytest
from conftest import BIPED, assert_valid, children_of, split_trees, view
from hypothesis import given, settings

from decomp_gym.combinatorics import count, enumerate_all
from decomp_gym.splitting import ARRANGEMENTS, Split, apply_split, split_actions, split_is_valid, splits
from decomp_gym.tree import InputTree

# ---- splits -------------------------------------------------------------------------------------------


@settings(max_examples=80, deadline=None)
@given(tree=split_trees())
def test_every_split_is_a_valid_child(tree):
    actions = split_actions(tree)
    children = splits(tree)
    assert len(children) == len(actions) == len(set(children)) == len({c.key() for c in children})
    v = view(tree)
    for action, child in zip(actions, children):
        assert_valid(child)
        assert apply_split(tree, action) == child
        assert split_is_valid(tree, action)
        w = view(child)
        # one leaf with >= 2 inputs is replaced by A and B; nothing else changes
        leaf = frozenset(action.leaf_inputs)
        a, b = frozenset(action.group_a), frozenset(action.group_b)
        assert not children_of(v, leaf) and len(leaf) >= 2 and a | b == leaf and a and b and not a & b
        assert set(w) == (set(v) - {leaf}) | {a, b}
        assert w[a][0] | w[b][0] == v[leaf][0] and w[a][0] == frozenset(action.states_a)
        expected_parents = {
            "decoupled": (v[leaf][1], v[leaf][1]),
            "a_under_b": (b, v[leaf][1]),
            "b_under_a": (v[leaf][1], a),
        }[action.arrangement]
        assert (w[a][1], w[b][1]) == expected_parents
        assert all(w[g] == v[g] for g in v if g != leaf)
        # A and B exchanged is the same child
        swapped = Split(
            action.leaf_inputs,
            action.group_b,
            tuple(sorted(w[b][0])),
            {"decoupled": "decoupled", "a_under_b": "b_under_a", "b_under_a": "a_under_b"}[action.arrangement],
        )
        assert apply_split(tree, swapped) == child


@pytest.mark.parametrize(("n", "m"), [(1, 2), (2, 2), (6, 4), (10, 4), (3, 5)])
def test_children_of_the_undecomposed_system_by_formula(n, m):
    # unordered input splits x (decoupled: both state sets non-empty; cascades: the leaf half non-empty, two ways)
    expected = (2 ** (m - 1) - 1) * ((2**n - 2) + 2 * (2**n - 1))
    assert len(splits(InputTree.undecomposed(n, m))) == len(split_actions(InputTree.undecomposed(n, m))) == expected


@pytest.mark.parametrize(("n", "m"), [(1, 2), (2, 2), (3, 2), (3, 3), (4, 3), (2, 4)])
def test_split_closure_is_exactly_the_space(n, m):
    start = InputTree.undecomposed(n, m)
    space = set(enumerate_all(n, m))
    assert set(splits(start)) == {t for t in space if t.num_groups == 2}
    seen, todo = {start}, deque([start])
    while todo:
        for child in splits(todo.popleft()):
            if child not in seen:
                seen.add(child)
                todo.append(child)
    assert seen - {start} == space
    assert len(seen) == count(n, m) + 1


def test_split_order_is_deterministic_and_documented():
    tree = InputTree.undecomposed(2, 2)
    actions = split_actions(tree)
    assert actions == split_actions(InputTree.undecomposed(2, 2))
    assert [(a.group_a, a.states_a, a.arrangement) for a in actions] == [
        ((0,), (0, 1), "a_under_b"),
        ((0,), (0,), "decoupled"),
        ((0,), (0,), "a_under_b"),
        ((0,), (0,), "b_under_a"),
        ((0,), (1,), "decoupled"),
        ((0,), (1,), "a_under_b"),
        ((0,), (1,), "b_under_a"),
        ((0,), (), "b_under_a"),
    ]
    assert set(ARRANGEMENTS) == {"decoupled", "a_under_b", "b_under_a"}


def test_bad_splits_are_rejected():
    tree = InputTree.parse(
        "[pi_{tau_l}(l_r), pi_{F_r, F_l}(alpha_r, dz, l_r, pi_{tau_l}), pi_{tau_r}(dx, theta, dtheta)]", BIPED
    )
    with pytest.raises(ValueError, match="not a leaf"):
        apply_split(tree, Split((0, 1), (0,), (), "decoupled"))
    with pytest.raises(ValueError, match="no node of the tree has exactly the inputs"):
        apply_split(tree, Split((0, 2), (0,), (), "decoupled"))
    with pytest.raises(ValueError, match="single input"):
        apply_split(tree, Split((2,), (2,), (), "decoupled"))
    with pytest.raises(ValueError, match="arrangement must be one of"):
        Split((0, 1), (0,), (), "sideways")
    two = InputTree.from_node_list(3, 3, [((0, 1), (0, 1), -1), ((2,), (2,), -1)])
    with pytest.raises(ValueError, match="proper subset"):
        apply_split(two, Split((0, 1), (0, 1), (0,), "decoupled"))
    with pytest.raises(ValueError, match="subset of the leaf's own states"):
        apply_split(two, Split((0, 1), (0,), (2,), "decoupled"))
    bad = Split((0, 1), (0,), (0, 1), "decoupled")  # B would be a leaf without states
    assert not split_is_valid(two, bad)
    with pytest.raises(ValueError, match="without a state"):
        apply_split(two, bad)
    assert splits(InputTree.from_node_list(2, 2, [((0,), (0,), -1), ((1,), (1,), -1)])) == ()
