"""Tests of input-trees (docs/spec.md section 1): keys, round-trips, the biped example and errors that name the rule."""

from __future__ import annotations

import json
import random

import numpy as np
import pytest
from conftest import trees
from hypothesis import given, settings
from hypothesis import strategies as st

from decomp_gym.combinatorics import enumerate_all
from decomp_gym.tree import InputTree, Names, Node, parse_tree

BIPED = Names(("l_r", "alpha_r", "dx", "dz", "theta", "dtheta"), ("F_r", "F_l", "tau_r", "tau_l"))
BIPED_POINTS = [13, 13, 14, 19, 14, 21]
SPEC_NOTATION = "[pi_{tau_r}(theta, dtheta), pi_{tau_l}(l_r), pi_{F_r}(l_r, dz, pi_{tau_l}), pi_{F_l}(alpha_r, dx)]"
SPEC_JSON = (
    '[{"inputs":["tau_r"],"states":["theta","dtheta"]}, {"inputs":["F_r"],"states":["dz"],'
    '"children":[{"inputs":["tau_l"],"states":["l_r"]}]}, {"inputs":["F_l"],"states":["alpha_r","dx"]}]'
)
# The same tree in the canonical order that `notation` prints: roots by smallest input, children first.
CANONICAL_NOTATION = (
    "[pi_{tau_l}(l_r), pi_{F_r}(l_r, dz, pi_{tau_l}), pi_{F_l}(alpha_r, dx), pi_{tau_r}(theta, dtheta)]"
)
HEURISTIC = "[pi_{F_r,F_l}(l_r,alpha_r,dx,dz), pi_{tau_r,tau_l}(l_r, alpha_r, dx, dz, theta, dtheta, pi_{F_r,F_l})]"


def reference_key(tree: InputTree) -> tuple[np.ndarray, np.ndarray]:
    """``C`` and ``S`` straight from the spec's definition, input by input."""
    node_of = {j: node for node in tree.nodes for j in node.inputs}
    parent_of = {id(child): node for node in tree.nodes for child in node.children}
    C = np.zeros((tree.m, tree.m), dtype=int)
    S = np.zeros((tree.m, tree.n), dtype=int)
    for j in range(tree.m):
        here = node_of[j]
        parent = parent_of.get(id(here))
        for k in range(tree.m):
            if k != j and (k in here.inputs or (parent is not None and k in parent.inputs)):
                C[j, k] = 1
        for i in range(tree.n):
            S[j, i] = int(i in here.states)
    return C, S


def node_list(tree: InputTree) -> list[tuple[tuple[int, ...], tuple[int, ...], int]]:
    index = {id(node): v for v, node in enumerate(tree.nodes)}
    parent = {id(child): index[id(node)] for node in tree.nodes for child in node.children}
    return [(node.inputs, node.states, parent.get(id(node), -1)) for node in tree.nodes]


def rebuild_reversed(node: Node) -> Node:
    """The same node with inputs, states and children given in reverse order."""
    return Node(node.inputs[::-1], node.states[::-1], tuple(rebuild_reversed(c) for c in node.children[::-1]))


# ---- the biped example -------------------------------------------------------------------------


def test_spec_notation_and_json_give_the_same_tree():
    from_notation = InputTree.parse(SPEC_NOTATION, BIPED)
    from_json = InputTree.from_json(SPEC_JSON, BIPED)
    by_hand = InputTree(
        6,
        4,
        (
            Node((2,), (4, 5)),
            Node((0,), (3,), (Node((3,), (0,)),)),
            Node((1,), (1, 2)),
        ),
    )
    assert from_notation == from_json == by_hand
    assert from_notation.key() == from_json.key() == by_hand.key()
    assert parse_tree(SPEC_NOTATION, BIPED) == parse_tree(SPEC_JSON, BIPED) == by_hand


def test_spec_notation_round_trips():
    tree = InputTree.parse(SPEC_NOTATION, BIPED)
    printed = tree.notation(BIPED)
    # `notation` prints in a canonical node order (roots by smallest input, children first), which is not
    # the paper's order; the entries are exactly the paper's.
    assert printed == CANONICAL_NOTATION
    assert sorted(printed[1:-1].split(", pi_")) == sorted(CANONICAL_NOTATION[1:-1].split(", pi_"))
    spec_entries = {"pi_" + e.removeprefix("pi_") for e in SPEC_NOTATION[1:-1].split(", pi_")}
    printed_entries = {"pi_" + e.removeprefix("pi_") for e in printed[1:-1].split(", pi_")}
    assert spec_entries == printed_entries
    assert InputTree.parse(CANONICAL_NOTATION, BIPED).notation(BIPED) == CANONICAL_NOTATION
    assert InputTree.parse(printed, BIPED) == tree


def test_spec_json_round_trips():
    tree = InputTree.from_json(SPEC_JSON, BIPED)
    assert tree.to_json(BIPED) == sorted(
        json.loads(SPEC_JSON), key=lambda node: BIPED.input_names.index(node["inputs"][0])
    )
    assert InputTree.from_json(json.dumps(tree.to_json(BIPED)), BIPED) == tree


def test_biped_key_matrices_match_the_definition_by_hand():
    # inputs F_r=0, F_l=1, tau_r=2, tau_l=3; states l_r=0, alpha_r=1, dx=2, dz=3, theta=4, dtheta=5
    C, S = InputTree.parse(SPEC_NOTATION, BIPED).key_matrices()
    expected_C = np.array(
        [
            [0, 0, 0, 0],
            [0, 0, 0, 0],
            [0, 0, 0, 0],
            [1, 0, 0, 0],  # tau_l's node hangs under F_r's node
        ]
    )
    expected_S = np.array(
        [
            [0, 0, 0, 1, 0, 0],  # F_r owns dz
            [0, 1, 1, 0, 0, 0],  # F_l owns alpha_r, dx
            [0, 0, 0, 0, 1, 1],  # tau_r owns theta, dtheta
            [1, 0, 0, 0, 0, 0],  # tau_l owns l_r
        ]
    )
    np.testing.assert_array_equal(C, expected_C)
    np.testing.assert_array_equal(S, expected_S)


def test_heuristic_key_matrices_match_the_definition_by_hand():
    C, S = InputTree.parse(HEURISTIC, BIPED).key_matrices()
    expected_C = np.array(
        [
            [0, 1, 1, 1],  # F_r: F_l shares its node; tau_r, tau_l are in the parent node
            [1, 0, 1, 1],
            [0, 0, 0, 1],  # tau_r: tau_l shares its node; the parent is the root
            [0, 0, 1, 0],
        ]
    )
    expected_S = np.array([[1, 1, 1, 1, 0, 0], [1, 1, 1, 1, 0, 0], [0, 0, 0, 0, 1, 1], [0, 0, 0, 0, 1, 1]])
    np.testing.assert_array_equal(C, expected_C)
    np.testing.assert_array_equal(S, expected_S)


def test_policy_parameters_of_the_spec_examples():
    assert InputTree.parse(SPEC_NOTATION, BIPED).num_policy_parameters(BIPED_POINTS) == 736
    assert InputTree.parse(HEURISTIC, BIPED).num_policy_parameters(BIPED_POINTS) == 26_522_860
    # by hand: 1*14*21 + 1*13 + 1*13*19 + 1*13*14
    assert 14 * 21 + 13 + 13 * 19 + 13 * 14 == 736


def test_structure_accessors_on_the_biped_tree():
    tree = InputTree.parse(SPEC_NOTATION, BIPED)
    assert tree.num_groups == 4 and tree.is_decomposition
    assert [node.inputs for node in tree.solve_order] == [(3,), (0,), (1,), (2,)]
    assert sorted(node.inputs for node in tree.leaves) == [(1,), (2,), (3,)]
    f_r = tree.node_of_input(0)
    assert tree.parent(tree.node_of_input(3)) is f_r and tree.parent(f_r) is None
    assert f_r.subtree_states == (0, 3) and f_r.subtree_inputs == (0, 3)


def test_undecomposed_is_not_a_decomposition():
    tree = InputTree.undecomposed(6, 4)
    assert tree.num_groups == 1 and not tree.is_decomposition
    assert tree.roots == (Node((0, 1, 2, 3), tuple(range(6))),)


# ---- keys ----------------------------------------------------------------------------------------


def test_keys_unique_over_all_of_4_3():
    all_trees = list(enumerate_all(4, 3))
    assert len(all_trees) == 1008
    assert len({t.key() for t in all_trees}) == 1008
    assert len(set(all_trees)) == 1008


@settings(max_examples=80, deadline=None)
@given(trees())
def test_key_matrices_match_the_definition(tree):
    C, S = tree.key_matrices()
    C_ref, S_ref = reference_key(tree)
    np.testing.assert_array_equal(C, C_ref)
    np.testing.assert_array_equal(S, S_ref)


@settings(max_examples=80, deadline=None)
@given(trees(), st.randoms(use_true_random=False))
def test_rebuilt_trees_are_equal_and_share_the_key(tree, rnd: random.Random):
    reordered = InputTree(tree.n, tree.m, tuple(rebuild_reversed(r) for r in tree.roots[::-1]))
    entries = node_list(tree)
    order = list(range(len(entries)))
    rnd.shuffle(order)
    position = {old: new for new, old in enumerate(order)}
    shuffled = [
        (entries[old][0], entries[old][1], position[entries[old][2]] if entries[old][2] >= 0 else -1) for old in order
    ]
    from_list = InputTree.from_node_list(tree.n, tree.m, shuffled)
    from_key = InputTree.from_key(tree.key())
    for other in (reordered, from_list, from_key):
        assert other == tree
        assert other.key() == tree.key()
        assert hash(other) == hash(tree)


@settings(max_examples=80, deadline=None)
@given(trees(), trees())
def test_equal_keys_iff_equal_trees(a, b):
    assert (a.key() == b.key()) == (a == b)


@settings(max_examples=80, deadline=None)
@given(trees())
def test_notation_and_json_round_trip_exactly(tree):
    names = Names.default(tree.n, tree.m)
    text = tree.notation(names)
    assert InputTree.parse(text, names) == tree
    assert InputTree.parse(text, names).notation(names) == text
    assert parse_tree(text, names) == tree
    data = tree.to_json(names)
    assert InputTree.from_json(data, names) == tree
    assert InputTree.from_json(json.dumps(data), names) == tree
    assert parse_tree(json.dumps(data), names) == tree


# ---- bad input -------------------------------------------------------------------------------------


def test_leaf_without_states_is_rejected():
    with pytest.raises(ValueError, match="leaf .* owns no state"):
        InputTree(2, 2, (Node((0,), (0, 1)), Node((1,), ())))
    with pytest.raises(ValueError, match="owns no state"):
        InputTree.from_json(
            '[{"inputs": ["F_r"], "states": []}, {"inputs": ["F_l", "tau_r", "tau_l"], "states": ["l_r", "alpha_r", "dx", "dz", "theta", "dtheta"]}]',
            BIPED,
        )


def test_repeated_input_is_rejected():
    with pytest.raises(ValueError, match="input 0 appears in two nodes"):
        InputTree(2, 2, (Node((0,), (0,)), Node((0, 1), (1,))))
    with pytest.raises(ValueError, match="repeats a input"):
        InputTree(2, 2, (Node((0, 0), (0,)), Node((1,), (1,))))
    with pytest.raises(ValueError, match="'F_r' is repeated"):
        InputTree.from_json('[{"inputs": ["F_r", "F_r"], "states": ["l_r"]}]', BIPED)
    with pytest.raises(ValueError, match="two nodes have inputs"):
        InputTree.parse("[pi_{F_r}(l_r), pi_{F_r}(dz)]", BIPED)


def test_missing_state_and_input_are_rejected():
    with pytest.raises(ValueError, match=r"states \[1\] belong to no node"):
        InputTree(3, 2, (Node((0,), (0,)), Node((1,), (2,))))
    with pytest.raises(ValueError, match=r"inputs \[2\] belong to no node"):
        InputTree(2, 3, (Node((0,), (0,)), Node((1,), (1,))))
    with pytest.raises(ValueError, match="state 1 appears in two nodes"):
        InputTree(2, 2, (Node((0,), (0, 1)), Node((1,), (1,))))


def test_unknown_name_is_rejected():
    with pytest.raises(ValueError, match="unknown state 'bogus'"):
        InputTree.from_json('[{"inputs": ["F_r"], "states": ["bogus"]}]', BIPED)
    with pytest.raises(ValueError, match="unknown input 'F_x'"):
        InputTree.parse("[pi_{F_x}(l_r), pi_{F_l}(dz)]", BIPED)
    with pytest.raises(ValueError, match="unknown keys"):
        InputTree.from_json('[{"inputs": ["F_r"], "state": ["l_r"]}]', BIPED)


def test_cycles_are_rejected():
    with pytest.raises(ValueError, match="cycle"):
        InputTree.from_node_list(2, 3, [((0,), (0,), -1), ((1,), (1,), 2), ((2,), (), 1)])
    with pytest.raises(ValueError, match="its own parent"):
        InputTree.from_node_list(2, 2, [((0,), (0,), -1), ((1,), (1,), 1)])
    with pytest.raises(ValueError, match="cycle"):
        InputTree.parse(
            "[pi_{F_r}(l_r, alpha_r, pi_{F_l}), pi_{F_l}(l_r, alpha_r, pi_{F_r}), pi_{tau_r, tau_l}(dx, dz, theta, dtheta)]",
            BIPED,
        )
    with pytest.raises(ValueError, match="cycle"):
        InputTree.parse("[pi_{F_r}(l_r, pi_{F_r}), pi_{F_l, tau_r, tau_l}(alpha_r, dx, dz, theta, dtheta)]", BIPED)


def test_single_group_is_rejected():
    with pytest.raises(ValueError, match="single input group"):
        InputTree(2, 2, (Node((0, 1), (0, 1)),))
    with pytest.raises(ValueError, match="single input group"):
        InputTree.from_node_list(2, 2, [((0, 1), (0, 1), -1)])
    with pytest.raises(ValueError, match="single input group"):
        InputTree.parse("[pi_{F_r, F_l, tau_r, tau_l}(l_r, alpha_r, dx, dz, theta, dtheta)]", BIPED)


def test_other_malformed_input_is_rejected():
    with pytest.raises(ValueError, match="out of range"):
        InputTree(2, 2, (Node((0,), (0,)), Node((1,), (1, 2))))
    with pytest.raises(ValueError, match="omits states"):
        InputTree.parse(
            "[pi_{tau_l}(l_r), pi_{F_r}(dz, pi_{tau_l}), pi_{F_l}(alpha_r, dx), pi_{tau_r}(theta, dtheta)]", BIPED
        )
    with pytest.raises(ValueError, match="not in the list"):
        InputTree.parse("[pi_{F_r}(l_r, pi_{tau_l}), pi_{F_l, tau_r}(alpha_r, dx, dz, theta, dtheta)]", BIPED)
    with pytest.raises(ValueError, match="neither JSON"):
        parse_tree("F_r: l_r", BIPED)
    with pytest.raises(ValueError, match="does not parse"):
        InputTree.from_json("[{", BIPED)


def test_wrong_types_are_rejected_with_type_or_value_errors():
    with pytest.raises(TypeError, match="roots must be Node objects, got str"):
        InputTree(2, 2, ("x",))
    with pytest.raises(TypeError, match="children must be Node objects"):
        Node((0,), (0,), ("x",))
    with pytest.raises(ValueError, match="positive integers, got n=True"):
        InputTree(True, 2, (Node((0,), (0,)), Node((1,), ())))
    with pytest.raises(ValueError, match="at least one node"):
        InputTree(2, 2, ())
