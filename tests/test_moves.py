"""Tests of the GA mutations (docs/spec.md section 1); the MCTS splits are in test_splitting.py."""

from __future__ import annotations

import itertools
from collections import Counter, deque

import numpy as np
import pytest
from conftest import BIPED, assert_valid, children_of, descendants, seeds, trees, view
from hypothesis import given, settings
from scipy.stats import chisquare

from decomp_gym import moves
from decomp_gym.combinatorics import enumerate_all
from decomp_gym.moves import (
    MUTATIONS,
    NEIGHBOURS,
    couple,
    couple_neighbours,
    decouple,
    decouple_neighbours,
    move_state,
    move_subtree,
    mutate,
    mutation_neighbours,
    swap_states,
)
from decomp_gym.tree import InputTree, Names

# ---- helpers: an independent view of a tree ---------------------------------------------------------


def check_swap(before: InputTree, after: InputTree) -> None:
    a, b = view(before), view(after)
    assert a.keys() == b.keys()
    assert all(a[g][1] == b[g][1] for g in a)
    changed = [g for g in a if a[g][0] != b[g][0]]
    assert len(changed) == 2
    g, h = changed
    assert b[g][0] == a[h][0] and b[h][0] == a[g][0]


def check_move_state(before: InputTree, after: InputTree) -> None:
    a, b = view(before), view(after)
    assert a.keys() == b.keys()
    assert all(a[g][1] == b[g][1] for g in a)
    owner_a = {i: g for g, (s, _) in a.items() for i in s}
    owner_b = {i: g for g, (s, _) in b.items() for i in s}
    assert sum(owner_a[i] != owner_b[i] for i in range(before.n)) == 1


def check_move_subtree(before: InputTree, after: InputTree) -> None:
    a, b = view(before), view(after)
    assert a.keys() == b.keys()
    assert all(a[g][0] == b[g][0] for g in a)
    moved = [g for g in a if a[g][1] != b[g][1]]
    assert len(moved) == 1
    g = moved[0]
    assert descendants(a, g) == descendants(b, g)  # the subtree travels whole
    assert b[g][1] is None or b[g][1] not in descendants(a, g) | {g}


def check_couple(before: InputTree, after: InputTree, inputs: tuple[int, int] | None = None) -> None:
    a, b = view(before), view(after)
    assert after.num_groups == before.num_groups - 1
    lost = [g for g in a if g not in b]
    new = [g for g in b if g not in a]
    assert len(lost) == 2 and len(new) == 1
    g, h = lost
    merged = new[0]
    assert merged == g | h
    if inputs is not None:
        assert set(inputs) <= merged and not any(set(inputs) <= x for x in lost)
    assert b[merged][0] == a[g][0] | a[h][0]
    assert children_of(b, merged) == (children_of(a, g) | children_of(a, h)) - {g, h}
    if h in descendants(a, g):
        assert b[merged][1] == a[g][1]
    elif g in descendants(a, h):
        assert b[merged][1] == a[h][1]
    else:
        assert b[merged][1] in (a[g][1], a[h][1])
    for x in b:
        if x != merged:
            assert b[x][0] == a[x][0]
            assert b[x][1] == (merged if a[x][1] in (g, h) else a[x][1])


def check_decouple(before: InputTree, after: InputTree, inputs: tuple[int, int] | None = None) -> None:
    a, b = view(before), view(after)
    assert after.num_groups == before.num_groups + 1
    lost = [g for g in a if g not in b]
    new = [g for g in b if g not in a]
    assert len(lost) == 1 and len(new) == 2
    old = lost[0]
    g, h = new
    assert g | h == old and not g & h
    if inputs is not None:
        assert (inputs[0] in g) != (inputs[1] in g)
    assert b[g][1] == b[h][1] == a[old][1]  # siblings where the old node hung
    assert b[g][0] | b[h][0] == a[old][0] and not b[g][0] & b[h][0]
    assert children_of(b, g) | children_of(b, h) == children_of(a, old)
    for x in b:
        if x not in (g, h):
            assert b[x][0] == a[x][0]
            assert b[x][1] == a[x][1] or (a[x][1] == old and b[x][1] in (g, h))


CHECKS = {
    "swap_states": check_swap,
    "move_state": check_move_state,
    "move_subtree": check_move_subtree,
    "couple": check_couple,
    "decouple": check_decouple,
}


# ---- mutations --------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", list(MUTATIONS))
@settings(max_examples=60, deadline=None)
@given(tree=trees(), seed=seeds)
def test_each_mutation_is_valid_and_does_what_it_claims(name, tree, seed):
    rng = np.random.default_rng(seed)
    for _ in range(5):
        after = MUTATIONS[name](tree, rng)
        assert_valid(after)
        if after is not tree:
            assert after != tree
            CHECKS[name](tree, after)
            assert after in NEIGHBOURS[name](tree)


@pytest.mark.parametrize("name", list(NEIGHBOURS))
@settings(max_examples=40, deadline=None)
@given(tree=trees(max_n=5, max_m=4))
def test_every_enumerated_neighbour_is_valid_and_does_what_the_operator_claims(name, tree):
    outcomes = NEIGHBOURS[name](tree)
    assert len(set(outcomes)) == len(outcomes)
    for after in outcomes:
        assert_valid(after)
        assert after != tree
        CHECKS[name](tree, after)


@settings(max_examples=60, deadline=None)
@given(tree=trees(), seed=seeds)
def test_couple_and_decouple_of_a_given_pair(tree, seed):
    rng = np.random.default_rng(seed)
    for j, k in itertools.combinations(range(tree.m), 2):
        same = tree.node_of_input(j) is tree.node_of_input(k)
        op, other = (decouple, couple) if same else (couple, decouple)
        after = op(tree, rng, inputs=(j, k))
        assert_valid(after)
        if after is not tree:
            CHECKS[op.__name__](tree, after, (j, k))
            assert after in NEIGHBOURS[op.__name__](tree, inputs=(j, k))
        with pytest.raises(ValueError, match="same node" if other is couple else "different nodes"):
            other(tree, rng, inputs=(j, k))


@settings(max_examples=60, deadline=None)
@given(tree=trees(), seed=seeds)
def test_mutate_is_valid_and_one_move_away(tree, seed):
    rng = np.random.default_rng(seed)
    for _ in range(5):
        after = mutate(tree, rng)
        assert_valid(after)
        assert after is tree or after in mutation_neighbours(tree)


def test_random_operators_draw_uniformly_over_their_outcomes():
    """Each outcome of swap, move_state, move_subtree and decouple(pair) is one move: frequencies are uniform."""
    tree = InputTree.parse(
        "[pi_{tau_l}(l_r), pi_{F_r, F_l}(l_r, alpha_r, dz, pi_{tau_l}), pi_{tau_r}(dx, theta, dtheta)]", BIPED
    )
    rng = np.random.default_rng(11)
    ops = {
        "swap_states": (swap_states, NEIGHBOURS["swap_states"](tree)),
        "move_state": (move_state, NEIGHBOURS["move_state"](tree)),
        "move_subtree": (move_subtree, NEIGHBOURS["move_subtree"](tree)),
        "decouple": (lambda t, r: decouple(t, r, inputs=(0, 1)), decouple_neighbours(tree, inputs=(0, 1))),
    }
    for name, (op, outcomes) in ops.items():
        assert len(outcomes) >= 3, name
        draws = Counter(op(tree, rng) for _ in range(40 * len(outcomes)))
        assert set(draws) == set(outcomes), name
        assert chisquare([draws[t] for t in outcomes]).pvalue > 1e-3, name


def test_mutate_uses_the_paper_probabilities(monkeypatch):
    tree = InputTree.parse(
        "[pi_{tau_l}(l_r), pi_{F_r, F_l}(l_r, alpha_r, dz, pi_{tau_l}), pi_{tau_r}(dx, theta, dtheta)]", BIPED
    )
    calls = Counter()
    for name in MUTATIONS:
        monkeypatch.setattr(moves, name, lambda t, rng, inputs=None, _name=name: calls.update([_name]) or t)
    draws = 8000
    rng = np.random.default_rng(0)
    for _ in range(draws):
        mutate(tree, rng)
    # 6 input pairs; only (F_r, F_l) shares a node
    expected = {
        "swap_states": 0.25,
        "move_state": 0.25,
        "move_subtree": 0.25,
        "couple": 0.25 * 5 / 6,
        "decouple": 0.25 / 6,
    }
    assert sum(calls.values()) == draws
    assert chisquare([calls[k] for k in expected], [expected[k] * draws for k in expected]).pvalue > 1e-3


def test_operators_without_a_valid_move_return_the_tree_itself():
    rng = np.random.default_rng(0)
    # n = 1, m = 2: x0 at the leaf F_r under F_l; no operator has a valid move
    chain = InputTree.from_node_list(1, 2, [((1,), (), -1), ((0,), (0,), 0)])
    for name, op in MUTATIONS.items():
        assert op(chain, rng) is chain, name
        assert NEIGHBOURS[name](chain) == (), name
    # couple of a 2-group tree would leave one group
    pair = InputTree.from_node_list(2, 2, [((0,), (0,), -1), ((1,), (1,), -1)])
    assert couple(pair, rng) is pair and couple(pair, rng, inputs=(0, 1)) is pair
    # decouple of a node with one state and no child is impossible (siblings would leave a stateless leaf)
    one = InputTree.from_node_list(3, 3, [((0, 1), (0,), -1), ((2,), (1, 2), -1)])
    assert decouple(one, rng, inputs=(0, 1)) is one
    assert decouple_neighbours(one) == ()


def test_mutations_of_the_undecomposed_system():
    rng = np.random.default_rng(0)
    start = InputTree.undecomposed(4, 3)
    for name in ("swap_states", "move_state", "move_subtree", "couple"):
        assert MUTATIONS[name](start, rng) is start, name
    for _ in range(20):
        after = decouple(start, rng)
        assert_valid(after)
        assert after.num_groups == 2 and all(t.parent(node) is None for t in [after] for node in after.nodes)
    assert {mutate(start, rng).num_groups for _ in range(50)} == {1, 2}


def test_couple_places_the_merged_node():
    names = Names.default(3, 3)
    # u0 -> u1 -> u2 (u2 the leaf): merging u0 and u2 takes u0's place, u1 (stateless) would become a stateless leaf
    chain = InputTree.from_node_list(3, 3, [((0,), (0,), -1), ((1,), (), 0), ((2,), (1, 2), 1)])
    assert couple_neighbours(chain, inputs=(0, 2)) == ()
    # u1 owns a state: merging u0 and u2 works, at u0's place, with u1 as the merged node's leaf child
    chain = InputTree.from_node_list(3, 3, [((0,), (0,), -1), ((1,), (1,), 0), ((2,), (2,), 1)])
    assert couple_neighbours(chain, inputs=(0, 2)) == (
        InputTree.parse("[pi_{u1}(x1), pi_{u0, u2}(x0, x1, x2, pi_{u1})]", names),
    )
    # two root leaves and an inner node: merging siblings may take either place (same result)
    siblings = InputTree.from_node_list(3, 3, [((0,), (0,), -1), ((1,), (1,), -1), ((2,), (2,), 1)])
    assert set(couple_neighbours(siblings, inputs=(0, 2))) == {
        InputTree.parse("[pi_{u1}(x1), pi_{u0, u2}(x0, x2)]", names),  # at u0's place, under the root
        InputTree.parse("[pi_{u0, u2}(x0, x2), pi_{u1}(x0, x1, x2, pi_{u0, u2})]", names),  # at u2's place, under u1
    }


@pytest.mark.parametrize(("n", "m"), [(2, 2), (3, 2), (2, 3), (3, 3), (2, 4)])
def test_mutation_graph_is_strongly_connected(n, m):
    space = set(enumerate_all(n, m))
    edges = {t: set(mutation_neighbours(t)) for t in space}
    assert all(out <= space for out in edges.values())
    reverse: dict = {t: set() for t in space}
    for t, out in edges.items():
        for u in out:
            reverse[u].add(t)
    start = next(iter(space))
    for graph in (edges, reverse):
        seen, todo = {start}, deque([start])
        while todo:
            for u in graph[todo.popleft()]:
                if u not in seen:
                    seen.add(u)
                    todo.append(u)
        assert seen == space


def test_mutation_graph_with_one_state_is_not_connected():
    """A documented limit of the paper's operators: with n = 1 every tree is a chain and few moves are valid."""
    space = set(enumerate_all(1, 3))
    assert sum(len(mutation_neighbours(t)) for t in space) < len(space) * (len(space) - 1)
    assert any(not mutation_neighbours(t) for t in space)


def test_bad_arguments_are_rejected():
    tree = InputTree.from_node_list(2, 2, [((0,), (0,), -1), ((1,), (1,), -1)])
    rng = np.random.default_rng(0)
    with pytest.raises(TypeError, match="InputTree"):
        swap_states("tree", rng)
    with pytest.raises(TypeError, match="Generator"):
        mutate(tree, 3)
    with pytest.raises(ValueError, match="distinct"):
        couple(tree, rng, inputs=(1, 1))
    with pytest.raises(ValueError, match="out of range"):
        couple(tree, rng, inputs=(0, 5))
    with pytest.raises(ValueError, match="unknown mutation operators"):
        mutation_neighbours(tree, ["crossover"])
