"""The top-down splitting MDP over input-trees: the MCTS split moves and the pure transition functions.

The Gymnasium env :class:`decomp_gym.envs.decomposition.DecompositionEnv` (``PolicyDecomp-Decompose-*-v0``)
wraps these functions; MCTS uses them directly, without gymnasium.

An episode starts at the undecomposed system; each action splits one leaf in two (docs/spec.md section 1,
"MCTS children") or stops. The transition functions are public and pure, so that planners (MCTS)
use them without an env:

- :class:`Split`, :func:`split_actions`, :func:`apply_split`, :func:`splits`: the MCTS children of a tree
  (docs/spec.md section 1) as structured moves and as trees;
- :func:`num_actions`, :func:`stop_index`: the size of the action space and the stop action;
- :func:`encode_split` / :func:`decode_action`: a :class:`Split` on a tree <-> an index;
- :func:`decode_index`: the fields of an index, without a tree;
- :func:`legal_splits`, :func:`legal_actions`, :func:`action_mask`: the valid actions of a tree;
- :func:`next_tree`: the tree an action leads to; :func:`is_terminal`: no split is left;
- :func:`score`, :func:`potential`: the log-scaled fitness that the reward is built on;
- :func:`transition`: one step, ``(next tree, reward, terminated)``, through an Evaluator.

Action encoding
---------------
For a system with ``n`` states and ``m`` inputs, an action index is::

    index = ((a_mask - 1) * 2**n + s_mask) * 3 + arrangement,   a_mask in 1 .. 2**m - 2

and ``stop_index(n, m) = (2**m - 2) * 2**n * 3`` is the last index, so the space is
``Discrete((2**m - 2) * 2**n * 3 + 1)`` (cart-pole 97, biped 2,689, manipulator 10,753, quadcopter 43,009).

- ``a_mask``: bit ``j`` set when input ``j`` is in group A. The inputs partition the system's inputs, so A
  names the leaf that is split: the node holding A's inputs.
- ``s_mask``: bit ``i`` set when state ``i`` goes to A. The leaf's other own states go to B.
- ``arrangement``: the index into :data:`ARRANGEMENTS`: 0 decoupled, 1 A under B,
  2 B under A.

A split index is legal when A is a non-empty proper subset of the inputs of one leaf, **A holds the
leaf's smallest input** (so each unordered split {A, B} has exactly one index; its mirror with A and
B exchanged is illegal), ``s_mask`` is a subset of that leaf's own states, and the result is valid
(every leaf owns a state). The legal split indices of a tree are in one-to-one correspondence with
:func:`split_actions` and so with its children :func:`splits`.
The stop index is legal once the tree is a decomposition (two groups or more).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Final, Literal

import numpy as np

from ._validate import check_type, is_int, unique
from .estimate import Evaluator
from .tree import InputTree, Node

__all__ = [
    "ARRANGEMENTS",
    "STOP",
    "SCORE_DECADES",
    "ActionCode",
    "Split",
    "Stop",
    "apply_split",
    "action_mask",
    "decode_action",
    "decode_index",
    "encode_split",
    "is_terminal",
    "legal_actions",
    "legal_splits",
    "next_tree",
    "num_actions",
    "potential",
    "score",
    "split_actions",
    "split_is_valid",
    "splits",
    "stop_index",
    "transition",
    "Arrangement",
]

# ---- MCTS splits ---------------------------------------------------------------------------------

Arrangement = Literal["decoupled", "a_under_b", "b_under_a"]
ARRANGEMENTS: tuple[str, ...] = ("decoupled", "a_under_b", "b_under_a")
"""How the two halves of a split leaf hang: siblings in the leaf's place, or one the parent of the other."""


@dataclass(frozen=True)
class Split:
    """One MCTS child of a tree: split a leaf into groups A and B.

    Attributes
    ----------
    leaf_inputs : tuple of int
        The inputs of the leaf to split (they identify it), sorted, at least two.
    group_a : tuple of int
        The inputs of group A, a non-empty proper subset of ``leaf_inputs``; B gets the rest.
    states_a : tuple of int
        The leaf's own states that go to A; B gets the rest.
    arrangement : {"decoupled", "a_under_b", "b_under_a"}
        ``"decoupled"``: A and B both hang where the leaf hung; ``"a_under_b"``: B takes the leaf's
        place and A is B's child; ``"b_under_a"``: the reverse.
    """

    leaf_inputs: tuple[int, ...]
    group_a: tuple[int, ...]
    states_a: tuple[int, ...]
    arrangement: Arrangement

    def __post_init__(self) -> None:
        for name in ("leaf_inputs", "group_a", "states_a"):
            object.__setattr__(self, name, tuple(sorted(int(x) for x in getattr(self, name))))
        if self.arrangement not in ARRANGEMENTS:
            raise ValueError(f"arrangement must be one of {list(ARRANGEMENTS)}, got {self.arrangement!r}")

    @property
    def group_b(self) -> tuple[int, ...]:
        """The inputs of group B."""
        return tuple(j for j in self.leaf_inputs if j not in self.group_a)


def _find_leaf(tree: InputTree, leaf_inputs: tuple[int, ...]) -> Node:
    for node in tree.nodes:
        if node.inputs == leaf_inputs:
            if not node.is_leaf:
                raise ValueError(f"node with inputs {list(leaf_inputs)} is not a leaf; only leaves are split")
            return node
    raise ValueError(f"no node of the tree has exactly the inputs {list(leaf_inputs)}")


def _halves_valid(states_a: tuple[int, ...], states_b: tuple[int, ...], arrangement: str) -> bool:
    if arrangement == "decoupled":
        return bool(states_a) and bool(states_b)
    if arrangement == "a_under_b":
        return bool(states_a)
    return bool(states_b)


def _check_split(tree: InputTree, split: Split) -> tuple[Node, tuple[int, ...]]:
    """The leaf and B's states; raises ``ValueError`` for a malformed split (not for an invalid result)."""
    if not isinstance(split, Split):
        raise TypeError(f"split must be a Split, got {type(split).__name__}")
    leaf = _find_leaf(tree, split.leaf_inputs)
    if len(leaf.inputs) < 2:
        raise ValueError(f"leaf with inputs {list(leaf.inputs)} has a single input and cannot be split")
    if not split.group_a or not set(split.group_a) < set(leaf.inputs):
        raise ValueError(
            f"group_a {list(split.group_a)} must be a non-empty proper subset of the leaf's inputs {list(leaf.inputs)}"
        )
    if not set(split.states_a) <= set(leaf.states):
        raise ValueError(
            f"states_a {list(split.states_a)} must be a subset of the leaf's own states {list(leaf.states)}"
        )
    return leaf, tuple(i for i in leaf.states if i not in split.states_a)


def split_is_valid(tree: InputTree, split: Split) -> bool:
    """Whether :func:`apply_split` would give a valid tree (every leaf owning a state).

    Raises
    ------
    ValueError
        If the split does not fit the tree (no such leaf, ``group_a`` or ``states_a`` out of it).
    """
    check_type("tree", tree, InputTree)
    _, states_b = _check_split(tree, split)
    return _halves_valid(split.states_a, states_b, split.arrangement)


def _replace_leaf(tree: InputTree, leaf: Node, replacement: tuple[Node, ...]) -> InputTree:
    """Rebuild only the path from ``leaf`` to the root; every other node object is shared."""
    current, new = leaf, replacement
    parent = tree.parent(current)
    while parent is not None:
        kids = tuple(c for c in parent.children if c is not current) + new
        current, new = parent, (Node(parent.inputs, parent.states, kids),)
        parent = tree.parent(current)
    roots = tuple(c for c in tree.roots if c is not current) + new
    return InputTree(tree.n, tree.m, roots)


def _build_split(tree: InputTree, leaf: Node, group_a, group_b, states_a, states_b, arrangement: str) -> InputTree:
    if arrangement == "decoupled":
        replacement = (Node(group_a, states_a), Node(group_b, states_b))
    elif arrangement == "a_under_b":
        replacement = (Node(group_b, states_b, (Node(group_a, states_a),)),)
    else:
        replacement = (Node(group_a, states_a, (Node(group_b, states_b),)),)
    return _replace_leaf(tree, leaf, replacement)


def apply_split(tree: InputTree, split: Split) -> InputTree:
    """The child of ``tree`` made by ``split``.

    ``split`` and the split with A and B exchanged (``group_a`` and ``states_a`` complemented,
    ``a_under_b`` and ``b_under_a`` swapped) give the same tree.

    Raises
    ------
    ValueError
        If the split does not fit the tree, or its result would leave a leaf without a state
        (see :func:`split_is_valid`).
    """
    check_type("tree", tree, InputTree)
    leaf, states_b = _check_split(tree, split)
    if not _halves_valid(split.states_a, states_b, split.arrangement):
        raise ValueError(f"{split} leaves a leaf without a state; every leaf must own at least one state")
    return _build_split(tree, leaf, split.group_a, split.group_b, split.states_a, states_b, split.arrangement)


def _valid_splits(
    tree: InputTree,
) -> Iterator[tuple[Node, tuple[int, ...], tuple[int, ...], tuple[int, ...], tuple[int, ...], str]]:
    for leaf in tree.nodes:
        if not leaf.is_leaf or len(leaf.inputs) < 2:
            continue
        first, rest = leaf.inputs[0], leaf.inputs[1:]
        for size in range(len(rest)):  # A takes `first` and `size` of the rest; B is never empty
            for extra in itertools.combinations(rest, size):
                group_a = (first, *extra)
                group_b = tuple(j for j in rest if j not in extra)
                for mask in itertools.product((True, False), repeat=len(leaf.states)):
                    states_a = tuple(i for i, s in zip(leaf.states, mask) if s)
                    states_b = tuple(i for i, s in zip(leaf.states, mask) if not s)
                    for arrangement in ARRANGEMENTS:
                        if _halves_valid(states_a, states_b, arrangement):
                            yield leaf, group_a, group_b, states_a, states_b, arrangement


def split_actions(tree: InputTree) -> tuple[Split, ...]:
    """Every valid split of ``tree``, each child once, in a deterministic order.

    Leaves are taken in preorder; A is the group that holds the leaf's smallest input (so each
    unordered pair {A, B} appears once); A's input subsets by size, then lexicographically; A's state
    subsets from all states downwards (binary order); arrangements in :data:`ARRANGEMENTS` order.
    Distinct actions give distinct trees.

    Parameters
    ----------
    tree : InputTree
        Any tree, including :meth:`InputTree.undecomposed`.

    Returns
    -------
    tuple of Split
    """
    check_type("tree", tree, InputTree)
    return tuple(Split(leaf.inputs, a, sa, arr) for leaf, a, _, sa, _, arr in _valid_splits(tree))  # type: ignore[arg-type]


def splits(tree: InputTree) -> tuple[InputTree, ...]:
    """The MCTS children of ``tree`` (docs/spec.md section 1), distinct, in the order of :func:`split_actions`.

    ``splits(tree)[i] == apply_split(tree, split_actions(tree)[i])``. Distinct actions give distinct
    trees; the result is still de-duplicated (by tree equality, which is key equality).

    Parameters
    ----------
    tree : InputTree
        Any tree, including :meth:`InputTree.undecomposed`.

    Returns
    -------
    tuple of InputTree
        Empty when no leaf has two inputs.
    """
    check_type("tree", tree, InputTree)
    return unique(_build_split(tree, *args) for args in _valid_splits(tree))


# ---- the splitting MDP --------------------------------------------------------------------------

#: ``score`` maps ``F`` in ``[10**-SCORE_DECADES, 1]`` linearly in ``log10 F`` onto ``[1, 0]``.
SCORE_DECADES: Final = 25.0


@dataclass(frozen=True)
class Stop:
    """The stop action: end the episode at the current decomposition."""

    def __repr__(self) -> str:
        return "STOP"


STOP: Final = Stop()
"""The one :class:`Stop` value."""


@dataclass(frozen=True)
class ActionCode:
    """The fields of a split index, independent of any tree.

    Attributes
    ----------
    group_a : tuple of int
        The inputs of group A (``a_mask``), sorted.
    states_a : tuple of int
        The states that go to A (``s_mask``), sorted.
    arrangement : str
        One of :data:`ARRANGEMENTS`.
    """

    group_a: tuple[int, ...]
    states_a: tuple[int, ...]
    arrangement: str


# ---- sizes -------------------------------------------------------------------------------------


def _check_sizes(n: int, m: int) -> tuple[int, int]:
    if not (is_int(n, integral_float=True) and is_int(m, integral_float=True)) or n < 1 or m < 2:
        raise ValueError(f"the splitting MDP needs n >= 1 states and m >= 2 inputs, got n={n!r}, m={m!r}")
    return int(n), int(m)


def num_actions(n: int, m: int) -> int:
    """The size of the action space: ``(2**m - 2) * 2**n * 3 + 1`` (the last index is stop)."""
    n, m = _check_sizes(n, m)
    return (2**m - 2) * 2**n * 3 + 1


def stop_index(n: int, m: int) -> int:
    """The index of the stop action, ``num_actions(n, m) - 1``."""
    return num_actions(n, m) - 1


def _index_dtype(n: int, m: int) -> type:
    return np.uint16 if num_actions(n, m) <= 2**16 else np.int64


# ---- encoding ----------------------------------------------------------------------------------


def _mask(items) -> int:
    out = 0
    for i in items:
        out |= 1 << int(i)
    return out


def _bits(mask: int) -> tuple[int, ...]:
    return tuple(i for i in range(mask.bit_length()) if mask >> i & 1)


def encode_split(tree: InputTree, split: Split) -> int:
    """The action index of ``split`` on ``tree`` (see the module docstring).

    A split whose group A lacks the leaf's smallest input is first mirrored (A and B exchanged, the
    leaf's own states complemented, ``a_under_b`` and ``b_under_a`` swapped), which gives the same tree.

    Raises
    ------
    TypeError
        If ``split`` is not a :class:`Split`.
    ValueError
        If the split does not fit ``tree`` (no such leaf, A or its states outside it); a split that fits
        but leaves a leaf without a state still gets its (illegal) index.
    """
    check_type("tree", tree, InputTree)
    check_type("split", split, Split)
    n, m = _check_sizes(tree.n, tree.m)
    leaf = _leaf_with_inputs(tree, split.leaf_inputs)
    if not split.group_a or not set(split.group_a) < set(leaf.inputs):
        raise ValueError(
            f"group_a {list(split.group_a)} must be a non-empty proper subset of the leaf's inputs {list(leaf.inputs)}"
        )
    if not set(split.states_a) <= set(leaf.states):
        raise ValueError(
            f"states_a {list(split.states_a)} must be a subset of the leaf's own states {list(leaf.states)}"
        )
    group_a, states_a, arrangement = split.group_a, split.states_a, split.arrangement
    if leaf.inputs[0] not in group_a:
        group_a = split.group_b
        states_a = tuple(i for i in leaf.states if i not in split.states_a)
        arrangement = {"decoupled": "decoupled", "a_under_b": "b_under_a", "b_under_a": "a_under_b"}[arrangement]
    return ((_mask(group_a) - 1) * 2**n + _mask(states_a)) * 3 + ARRANGEMENTS.index(arrangement)


def _leaf_with_inputs(tree: InputTree, inputs: tuple[int, ...]):
    for node in tree.leaves:
        if node.inputs == tuple(inputs):
            return node
    raise ValueError(f"no leaf of the tree has exactly the inputs {list(inputs)}")


def decode_index(index: int, n: int, m: int) -> ActionCode | Stop:
    """The fields of an action index, or :data:`STOP`; no tree is needed.

    Raises
    ------
    ValueError
        If ``index`` is not an integer in ``0 .. num_actions(n, m) - 1``.
    """
    total = num_actions(n, m)
    index = _check_index(index, total)
    if index == total - 1:
        return STOP
    code, arrangement = divmod(index, 3)
    a_code, s_mask = divmod(code, 2**n)
    return ActionCode(_bits(a_code + 1), _bits(s_mask), ARRANGEMENTS[arrangement])


def _check_index(index, total: int) -> int:
    if not is_int(index):
        if isinstance(index, np.ndarray) and index.shape in ((), (1,)) and np.issubdtype(index.dtype, np.integer):
            index = int(index.reshape(-1)[0])
        else:
            raise ValueError(f"an action must be an integer index, got {index!r}")
    if not 0 <= index < total:
        raise ValueError(f"action {index} is out of range 0..{total - 1}")
    return int(index)


def decode_action(index: int, tree: InputTree) -> Split | Stop:
    """The :class:`Split` (or :data:`STOP`) that a legal ``index`` means on ``tree``.

    Raises
    ------
    ValueError
        If ``index`` is not legal on ``tree`` (see :func:`legal_actions`); the message says why.
    """
    action = decode_index(index, tree.n, tree.m)
    reason = _illegal_reason(tree, action)
    if reason:
        raise ValueError(f"action {int(index)} is illegal on this tree: {reason}")
    if isinstance(action, Stop):
        return STOP
    leaf = tree.node_of_input(action.group_a[0])
    return Split(leaf.inputs, action.group_a, action.states_a, action.arrangement)  # type: ignore[arg-type]


def _illegal_reason(tree: InputTree, action: ActionCode | Stop) -> str:
    """Why ``action`` is illegal on ``tree``, or ``""``."""
    if isinstance(action, Stop):
        return "" if tree.is_decomposition else "stop needs a decomposition (two groups or more)"
    leaf = tree.node_of_input(action.group_a[0])
    if not leaf.is_leaf:
        return f"inputs {list(action.group_a)} are in an inner node; only leaves are split"
    if not set(action.group_a) < set(leaf.inputs):
        return f"group A {list(action.group_a)} is not a proper subset of one leaf's inputs {list(leaf.inputs)}"
    if leaf.inputs[0] not in action.group_a:
        return f"group A {list(action.group_a)} lacks the leaf's smallest input {leaf.inputs[0]} (the mirrored index is the legal one)"
    if not set(action.states_a) <= set(leaf.states):
        return f"states {list(action.states_a)} are not all own states of the leaf {list(leaf.states)}"
    states_b = [i for i in leaf.states if i not in action.states_a]
    need_a = action.arrangement in ("decoupled", "a_under_b")
    need_b = action.arrangement in ("decoupled", "b_under_a")
    if (need_a and not action.states_a) or (need_b and not states_b):
        return f"arrangement {action.arrangement!r} would leave a leaf without a state"
    return ""


# ---- legal actions -----------------------------------------------------------------------------


def _submasks(mask: int) -> np.ndarray:
    """Every submask of ``mask`` (including 0 and ``mask``), ascending."""
    bits = np.array(_bits(mask), dtype=np.int64)
    idx = np.arange(2 ** len(bits), dtype=np.int64)
    return (
        np.sort(((idx[:, None] >> np.arange(len(bits))) & 1) @ (np.int64(1) << bits))
        if len(bits)
        else np.zeros(1, np.int64)
    )


def legal_splits(tree: InputTree) -> np.ndarray:
    """The legal split indices of ``tree``, ascending (stop excluded).

    One index per child in :func:`splits`. Empty when no leaf has two inputs.
    """
    check_type("tree", tree, InputTree)
    n, m = _check_sizes(tree.n, tree.m)
    parts = []
    for leaf in tree.leaves:
        if len(leaf.inputs) < 2:
            continue
        full_inputs, full_states = _mask(leaf.inputs), _mask(leaf.states)
        rest = full_inputs & ~(1 << leaf.inputs[0])
        a_masks = (1 << leaf.inputs[0]) | _submasks(rest)
        a_masks = a_masks[a_masks != full_inputs]
        s = _submasks(full_states)
        base = ((a_masks[:, None] - 1) * 2**n + s[None, :]) * 3
        has_a, has_b = s != 0, s != full_states
        valid = np.stack(
            [
                np.broadcast_to(has_a & has_b, base.shape),
                np.broadcast_to(has_a, base.shape),
                np.broadcast_to(has_b, base.shape),
            ],
            axis=-1,
        )
        parts.append((base[..., None] + np.arange(3))[valid])
    if not parts:
        return np.zeros(0, dtype=_index_dtype(n, m))
    return np.sort(np.concatenate(parts)).astype(_index_dtype(n, m))


def legal_actions(tree: InputTree) -> np.ndarray:
    """The legal action indices of ``tree``, ascending: :func:`legal_splits`, then stop if ``tree`` is a decomposition."""
    out = legal_splits(tree)
    if tree.is_decomposition:
        out = np.append(out, np.array(stop_index(tree.n, tree.m), dtype=out.dtype))
    return out


def action_mask(tree: InputTree) -> np.ndarray:
    """Boolean mask over ``num_actions(n, m)``: True where the action is legal on ``tree``."""
    mask = np.zeros(num_actions(tree.n, tree.m), dtype=bool)
    mask[legal_actions(tree).astype(np.int64)] = True
    return mask


def is_terminal(tree: InputTree) -> bool:
    """Whether ``tree`` has no split left (no leaf holds two inputs)."""
    return all(len(leaf.inputs) < 2 for leaf in tree.leaves)


def next_tree(tree: InputTree, action: int | Split | Stop) -> InputTree:
    """The tree that ``action`` leads to from ``tree``; stop returns ``tree`` itself.

    Parameters
    ----------
    tree : InputTree
    action : int, Split or Stop
        A legal action index, a :class:`Split`, or :data:`STOP`.

    Raises
    ------
    ValueError
        If the action is illegal on ``tree``.
    """
    if isinstance(action, Split):
        action = encode_split(tree, action)
    elif isinstance(action, Stop):
        action = stop_index(tree.n, tree.m)
    decoded = decode_action(action, tree)
    if isinstance(decoded, Stop):
        return tree
    return apply_split(tree, decoded)


def score(fitness: float) -> float:
    """``clip(-log10(F) / 25, 0, 1)``: 0 at ``F = 1`` (and for unstable trees), 1 at ``F <= 1e-25``."""
    if not fitness > 0:
        return 1.0 if fitness == 0 else 0.0
    return float(min(max(-math.log10(fitness) / SCORE_DECADES, 0.0), 1.0)) + 0.0  # no -0.0


def potential(tree: InputTree, evaluator: Evaluator) -> float:
    """The reward's potential: ``score(F(tree))``, and 0 for the undecomposed system (never scored)."""
    return score(evaluator(tree).fitness) if tree.is_decomposition else 0.0


def transition(tree: InputTree, action: int | Split | Stop, evaluator: Evaluator) -> tuple[InputTree, float, bool]:
    """One env step without an env: ``(next tree, reward, terminated)`` for a legal ``action``.

    Raises
    ------
    ValueError
        If the action is illegal on ``tree`` (the env turns that into a penalised no-op instead).
    """
    after = next_tree(tree, action)
    if after is tree:  # stop
        return tree, 0.0, True
    return after, potential(after, evaluator) - potential(tree, evaluator), is_terminal(after)
