"""Moves on input-trees: the five GA mutations (docs/spec.md section 1).

Mutations
---------
Each operator is a function ``f(tree, rng) -> InputTree``. It draws **uniformly among its valid moves**
and returns the new tree, or returns ``tree`` itself (the same object) when the operator has no valid
move on it. A move is valid when the result satisfies every rule of :class:`~decomp_gym.tree.InputTree`
(every leaf owns a state, at least two groups). Validity is decided before the tree is built, so no
draw is wasted and no exception escapes:

- :func:`swap_states` (i): swap the own state sets of two nodes;
- :func:`move_state` (ii): move one state to another node;
- :func:`move_subtree` (iii): hang a node, with its subtree, under another node or the root;
- :func:`couple` (iv): merge the nodes of two inputs into one;
- :func:`decouple` (v): split the node of two inputs into two sibling nodes that separate them.

:func:`mutate` dispatches with the paper's probabilities. Every operator also has a deterministic
enumeration of all its outcomes (``*_neighbours``); :func:`mutation_neighbours` is their union, the
mutation graph's out-edges. That graph is strongly connected on every space tested with ``n >= 2``
((2,2), (3,2), (2,3), (3,3), (2,4), (4,3)); with a single state (``n = 1``, every tree a chain) it is
not: there many trees have no valid move at all. The operators also accept the undecomposed system
(only :func:`decouple` changes it).

The MCTS split moves live in :mod:`decomp_gym.splitting`.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from ._validate import check_rng, check_type, unique
from .tree import InputTree, Node

__all__ = [
    "MUTATIONS",
    "NEIGHBOURS",
    "couple",
    "couple_neighbours",
    "decouple",
    "decouple_neighbours",
    "move_state",
    "move_state_neighbours",
    "move_subtree",
    "move_subtree_neighbours",
    "mutate",
    "mutation_neighbours",
    "swap_neighbours",
    "swap_states",
]

# ---- a flat, index-based working copy ----------------------------------------------------------


@dataclass(frozen=True)
class _Flat:
    """A tree as parallel tuples over its nodes (preorder): inputs, own states, parent index (-1 = root)."""

    n: int
    m: int
    inputs: tuple[tuple[int, ...], ...]
    states: tuple[tuple[int, ...], ...]
    parents: tuple[int, ...]

    @property
    def size(self) -> int:
        return len(self.inputs)

    def children(self) -> list[list[int]]:
        out: list[list[int]] = [[] for _ in range(self.size)]
        for v, p in enumerate(self.parents):
            if p >= 0:
                out[p].append(v)
        return out

    def subtree(self, v: int) -> set[int]:
        """``v`` and its descendants."""
        kids = self.children()
        out, stack = set(), [v]
        while stack:
            u = stack.pop()
            out.add(u)
            stack.extend(kids[u])
        return out

    def node_of_input(self, j: int) -> int:
        for v, inp in enumerate(self.inputs):
            if j in inp:
                return v
        raise ValueError(f"input {j} is out of range 0..{self.m - 1}")

    def leaves_own_states(self, inputs=None, states=None, parents=None) -> bool:
        """Whether every leaf of the (possibly edited) node lists owns a state."""
        inputs = self.inputs if inputs is None else inputs
        states = self.states if states is None else states
        parents = self.parents if parents is None else parents
        inner = {p for p in parents if p >= 0}
        return all(states[v] for v in range(len(inputs)) if v not in inner)

    def build(self, inputs=None, states=None, parents=None) -> InputTree:
        inputs = self.inputs if inputs is None else inputs
        states = self.states if states is None else states
        parents = self.parents if parents is None else parents
        kids: list[list[int]] = [[] for _ in inputs]
        for v, p in enumerate(parents):
            if p >= 0:
                kids[p].append(v)

        def make(v: int) -> Node:
            return Node(tuple(inputs[v]), tuple(states[v]), tuple(make(c) for c in kids[v]))

        return InputTree(self.n, self.m, tuple(make(v) for v, p in enumerate(parents) if p < 0))


def _flatten(tree: InputTree) -> _Flat:
    nodes = tree.nodes
    index = {id(node): v for v, node in enumerate(nodes)}
    parents = [-1] * len(nodes)
    for v, node in enumerate(nodes):
        for child in node.children:
            parents[index[id(child)]] = v
    return _Flat(
        tree.n, tree.m, tuple(node.inputs for node in nodes), tuple(node.states for node in nodes), tuple(parents)
    )


def _pick(rng: np.random.Generator, items: Sequence):
    return items[int(rng.integers(len(items)))]


def _random_move(tree: InputTree, rng: np.random.Generator, moves_of, do) -> InputTree:
    """``do(flat, *move)`` for one move of ``moves_of(flat)`` drawn uniformly, or ``tree`` when there is none."""
    check_type("tree", tree, InputTree)
    check_rng(rng)
    flat = _flatten(tree)
    moves = moves_of(flat)
    if not moves:
        return tree
    return do(flat, *_pick(rng, moves))


def _every_move(tree: InputTree, moves_of, do) -> tuple[InputTree, ...]:
    """The distinct trees ``do(flat, *move)`` over every move of ``moves_of(flat)``, in their order."""
    check_type("tree", tree, InputTree)
    flat = _flatten(tree)
    return unique(do(flat, *move) for move in moves_of(flat))


# ---- (i) swap the own state sets of two nodes --------------------------------------------------


def _swap_moves(flat: _Flat) -> list[tuple[int, int]]:
    inner = {p for p in flat.parents if p >= 0}
    moves = []
    for a, b in itertools.combinations(range(flat.size), 2):
        sa, sb = flat.states[a], flat.states[b]
        if sa == sb:  # both empty: a swap changes nothing
            continue
        if (a not in inner and not sb) or (b not in inner and not sa):
            continue
        moves.append((a, b))
    return moves


def _do_swap(flat: _Flat, a: int, b: int) -> InputTree:
    states = list(flat.states)
    states[a], states[b] = states[b], states[a]
    return flat.build(states=states)


def swap_states(tree: InputTree, rng: np.random.Generator) -> InputTree:
    """Mutation (i): swap the own state sets of two nodes.

    The pair is drawn uniformly among the pairs whose swap changes the tree and leaves every leaf
    owning a state.

    Parameters
    ----------
    tree : InputTree
        The candidate.
    rng : numpy.random.Generator
        The source of the draw.

    Returns
    -------
    InputTree
        The mutated tree, or ``tree`` itself when no swap is valid.
    """
    return _random_move(tree, rng, _swap_moves, _do_swap)


def swap_neighbours(tree: InputTree) -> tuple[InputTree, ...]:
    """Every tree that :func:`swap_states` can return other than ``tree``, in a deterministic order."""
    return _every_move(tree, _swap_moves, _do_swap)


# ---- (ii) move one state to another node --------------------------------------------------------


def _move_state_moves(flat: _Flat) -> list[tuple[int, int, int]]:
    inner = {p for p in flat.parents if p >= 0}
    moves = []
    for source in range(flat.size):
        own = flat.states[source]
        if source not in inner and len(own) == 1:
            continue
        for i in own:
            moves.extend((i, source, target) for target in range(flat.size) if target != source)
    return moves


def _do_move_state(flat: _Flat, i: int, source: int, target: int) -> InputTree:
    states = list(flat.states)
    states[source] = tuple(s for s in states[source] if s != i)
    states[target] = tuple(sorted(states[target] + (i,)))
    return flat.build(states=states)


def move_state(tree: InputTree, rng: np.random.Generator) -> InputTree:
    """Mutation (ii): move one state to another node.

    The (state, target node) pair is drawn uniformly among the moves that leave every leaf owning a state.

    Parameters
    ----------
    tree : InputTree
        The candidate.
    rng : numpy.random.Generator
        The source of the draw.

    Returns
    -------
    InputTree
        The mutated tree, or ``tree`` itself when no move is valid.
    """
    return _random_move(tree, rng, _move_state_moves, _do_move_state)


def move_state_neighbours(tree: InputTree) -> tuple[InputTree, ...]:
    """Every tree that :func:`move_state` can return other than ``tree``, in a deterministic order."""
    return _every_move(tree, _move_state_moves, _do_move_state)


# ---- (iii) move a subtree ----------------------------------------------------------------------


def _move_subtree_moves(flat: _Flat) -> list[tuple[int, int]]:
    kids = flat.children()
    moves = []
    for v in range(flat.size):
        old = flat.parents[v]
        # The old parent loses a child; if that was its only one, it becomes a leaf and needs a state.
        if old >= 0 and len(kids[old]) == 1 and not flat.states[old]:
            continue
        below = flat.subtree(v)
        moves.extend((v, t) for t in [-1, *range(flat.size)] if t != old and t not in below)
    return moves


def _do_move_subtree(flat: _Flat, v: int, target: int) -> InputTree:
    parents = list(flat.parents)
    parents[v] = target
    return flat.build(parents=parents)


def move_subtree(tree: InputTree, rng: np.random.Generator) -> InputTree:
    """Mutation (iii): hang one node, with its whole subtree, under another node or under the root.

    The (node, new parent) pair is drawn uniformly among the moves that change the tree, create no
    cycle (the new parent is not in the node's own subtree) and leave every leaf owning a state.
    Node contents are unchanged.

    Parameters
    ----------
    tree : InputTree
        The candidate.
    rng : numpy.random.Generator
        The source of the draw.

    Returns
    -------
    InputTree
        The mutated tree, or ``tree`` itself when no move is valid.
    """
    return _random_move(tree, rng, _move_subtree_moves, _do_move_subtree)


def move_subtree_neighbours(tree: InputTree) -> tuple[InputTree, ...]:
    """Every tree that :func:`move_subtree` can return other than ``tree``, in a deterministic order."""
    return _every_move(tree, _move_subtree_moves, _do_move_subtree)


# ---- (iv) couple two nodes ---------------------------------------------------------------------


def _check_pair(tree: InputTree, inputs) -> tuple[int, int]:
    try:
        j, k = (int(x) for x in inputs)
    except (TypeError, ValueError):
        raise ValueError(f"inputs must be a pair of input indices, got {inputs!r}") from None
    for x in (j, k):
        if not 0 <= x < tree.m:
            raise ValueError(f"input {x} is out of range 0..{tree.m - 1}")
    if j == k:
        raise ValueError(f"inputs must be two distinct inputs, got {j} twice")
    return j, k


def _input_pairs(flat: _Flat, same_node: bool) -> list[tuple[int, int]]:
    node = [flat.node_of_input(j) for j in range(flat.m)]
    return [(j, k) for j, k in itertools.combinations(range(flat.m), 2) if (node[j] == node[k]) == same_node]


def _couple_outcomes(flat: _Flat, a: int, b: int) -> list[InputTree]:
    """Every valid tree made by merging nodes ``a`` and ``b``: at the ancestor's place, else at either's."""
    if flat.size <= 2:
        return []
    if b in flat.subtree(a):
        places = [(a, b)]
    elif a in flat.subtree(b):
        places = [(b, a)]
    else:
        places = [(a, b), (b, a)]
    out = []
    for keep, drop in places:
        inputs = list(flat.inputs)
        states = list(flat.states)
        parents = list(flat.parents)
        inputs[keep] = tuple(sorted(inputs[keep] + inputs[drop]))
        states[keep] = tuple(sorted(states[keep] + states[drop]))
        parents = [keep if p == drop else p for p in parents]
        remap = {v: v - (v > drop) for v in range(flat.size) if v != drop}
        remap[-1] = -1
        inputs = [x for v, x in enumerate(inputs) if v != drop]
        states = [x for v, x in enumerate(states) if v != drop]
        parents = [remap[p] for v, p in enumerate(parents) if v != drop]
        if flat.leaves_own_states(inputs, states, parents):
            out.append(flat.build(inputs, states, parents))
    return out


def couple(tree: InputTree, rng: np.random.Generator, inputs: tuple[int, int] | None = None) -> InputTree:
    """Mutation (iv): merge the nodes of two inputs into one node.

    The merged node has both input sets, both own state sets, and the children of both (less the
    merged nodes themselves). Where it hangs:

    - if one node is an ancestor of the other, the merged node takes the ancestor's place;
    - otherwise it takes the place of either node, drawn uniformly among the placements that are valid.

    A placement is invalid when the removed node's parent is left as a leaf without states. A merge
    that would leave a single group (from a 2-group tree) is not a decomposition, so it is not made.

    Parameters
    ----------
    tree : InputTree
        The candidate.
    rng : numpy.random.Generator
        The source of the draws.
    inputs : tuple of int, optional
        Two inputs in different nodes. By default a pair is drawn uniformly among the input pairs that
        lie in different nodes.

    Returns
    -------
    InputTree
        The tree with one group fewer, or ``tree`` itself when no valid merge exists.

    Raises
    ------
    ValueError
        If ``inputs`` is not two distinct inputs in different nodes.
    """
    check_type("tree", tree, InputTree)
    check_rng(rng)
    flat = _flatten(tree)
    if inputs is None:
        pairs = _input_pairs(flat, same_node=False)
        if not pairs:
            return tree
        j, k = _pick(rng, pairs)
    else:
        j, k = _check_pair(tree, inputs)
    a, b = flat.node_of_input(j), flat.node_of_input(k)
    if a == b:
        raise ValueError(
            f"inputs {j} and {k} are in the same node; couple needs inputs in different nodes (use decouple)"
        )
    outcomes = _couple_outcomes(flat, a, b)
    if not outcomes:
        return tree
    return _pick(rng, outcomes)


def couple_neighbours(tree: InputTree, inputs: tuple[int, int] | None = None) -> tuple[InputTree, ...]:
    """Every tree that :func:`couple` can return other than ``tree`` (for one pair, or for all pairs)."""
    check_type("tree", tree, InputTree)
    flat = _flatten(tree)
    if inputs is None:
        node_pairs = list(itertools.combinations(range(flat.size), 2))
    else:
        j, k = _check_pair(tree, inputs)
        a, b = flat.node_of_input(j), flat.node_of_input(k)
        if a == b:
            raise ValueError(f"inputs {j} and {k} are in the same node; couple needs inputs in different nodes")
        node_pairs = [(a, b)]
    return unique(t for a, b in node_pairs for t in _couple_outcomes(flat, a, b))


# ---- (v) decouple a node -----------------------------------------------------------------------


def _do_decouple(flat: _Flat, v: int, side_inputs, side_states, side_children) -> InputTree:
    """Split node ``v``: what is marked ``False`` stays at ``v``, what is marked ``True`` goes to a new sibling."""
    w = flat.size
    inputs = list(flat.inputs)
    states = list(flat.states)
    parents = list(flat.parents)
    inputs[v] = tuple(j for j, s in zip(flat.inputs[v], side_inputs) if not s)
    states[v] = tuple(i for i, s in zip(flat.states[v], side_states) if not s)
    inputs.append(tuple(j for j, s in zip(flat.inputs[v], side_inputs) if s))
    states.append(tuple(i for i, s in zip(flat.states[v], side_states) if s))
    parents.append(flat.parents[v])
    for c, s in zip(flat.children()[v], side_children):
        if s:
            parents[c] = w
    return flat.build(inputs, states, parents)


def _sides_valid(side_states, side_children) -> bool:
    """Each of the two new nodes keeps a child or a state (a childless one must own a state)."""
    return all(any(s == side for s in side_states) or any(c == side for c in side_children) for side in (False, True))


def decouple(
    tree: InputTree, rng: np.random.Generator, inputs: tuple[int, int] | None = None, max_tries: int = 64
) -> InputTree:
    """Mutation (v): split the node of two inputs into two sibling nodes that separate them.

    The node's other inputs, its own states and its children are each sent to one of the two new
    nodes by a fair coin; both new nodes hang where the old node hung (decoupled). A draw in which a
    new node has neither a child nor a state is re-drawn, so the result is uniform over the valid
    splits. A node with fewer than two (states + children) has no valid split. Since a node with at
    least two has a valid draw with probability at least 1/2, ``max_tries`` failures in a row
    (probability at most ``2**-max_tries``) return ``tree`` unchanged.

    Parameters
    ----------
    tree : InputTree
        The candidate (the undecomposed system is allowed).
    rng : numpy.random.Generator
        The source of the draws.
    inputs : tuple of int, optional
        Two inputs in the same node. By default a pair is drawn uniformly among the input pairs that
        share a node.
    max_tries : int
        Bound on the re-draws.

    Returns
    -------
    InputTree
        The tree with one group more, or ``tree`` itself when no valid split exists.

    Raises
    ------
    ValueError
        If ``inputs`` is not two distinct inputs of the same node.
    """
    check_type("tree", tree, InputTree)
    check_rng(rng)
    flat = _flatten(tree)
    if inputs is None:
        pairs = _input_pairs(flat, same_node=True)
        if not pairs:
            return tree
        j, k = _pick(rng, pairs)
    else:
        j, k = _check_pair(tree, inputs)
    v = flat.node_of_input(j)
    if flat.node_of_input(k) != v:
        raise ValueError(f"inputs {j} and {k} are in different nodes; decouple needs inputs of one node (use couple)")
    num_children = len(flat.children()[v])
    if len(flat.states[v]) + num_children < 2:
        return tree
    for _ in range(int(max_tries)):
        side_inputs = rng.integers(0, 2, size=len(flat.inputs[v])).astype(bool)
        side_inputs[flat.inputs[v].index(j)] = False
        side_inputs[flat.inputs[v].index(k)] = True
        side_states = rng.integers(0, 2, size=len(flat.states[v])).astype(bool).tolist()
        side_children = rng.integers(0, 2, size=num_children).astype(bool).tolist()
        if _sides_valid(side_states, side_children):
            return _do_decouple(flat, v, side_inputs.tolist(), side_states, side_children)
    return tree


def decouple_neighbours(tree: InputTree, inputs: tuple[int, int] | None = None) -> tuple[InputTree, ...]:
    """Every tree that :func:`decouple` can return other than ``tree`` (for one pair, or for all pairs)."""
    check_type("tree", tree, InputTree)
    flat = _flatten(tree)
    kids = flat.children()
    if inputs is None:
        targets = [(v, None) for v in range(flat.size) if len(flat.inputs[v]) >= 2]
    else:
        j, k = _check_pair(tree, inputs)
        v = flat.node_of_input(j)
        if flat.node_of_input(k) != v:
            raise ValueError(f"inputs {j} and {k} are in different nodes; decouple needs inputs of one node")
        targets = [(v, (j, k))]

    def generate() -> Iterator[InputTree]:
        for v, pair in targets:
            own = flat.inputs[v]
            for side_inputs in itertools.product((False, True), repeat=len(own)):
                if side_inputs[0] or not any(side_inputs):
                    continue  # the first input stays; the other side must be non-empty (unordered split)
                if pair is not None and side_inputs[own.index(pair[0])] == side_inputs[own.index(pair[1])]:
                    continue
                for side_states in itertools.product((False, True), repeat=len(flat.states[v])):
                    for side_children in itertools.product((False, True), repeat=len(kids[v])):
                        if _sides_valid(side_states, side_children):
                            yield _do_decouple(flat, v, side_inputs, side_states, side_children)

    return unique(generate())


# ---- dispatch ------------------------------------------------------------------------------------

MUTATIONS: Mapping[str, Callable[..., InputTree]] = {
    "swap_states": swap_states,
    "move_state": move_state,
    "move_subtree": move_subtree,
    "couple": couple,
    "decouple": decouple,
}
"""The five operators by name."""

NEIGHBOURS: Mapping[str, Callable[..., tuple[InputTree, ...]]] = {
    "swap_states": swap_neighbours,
    "move_state": move_state_neighbours,
    "move_subtree": move_subtree_neighbours,
    "couple": couple_neighbours,
    "decouple": decouple_neighbours,
}
"""Each operator's deterministic enumeration of outcomes, by name."""


def mutate(tree: InputTree, rng: np.random.Generator) -> InputTree:
    """One GA mutation with the paper's probabilities (docs/spec.md section 1).

    With probability 1/4 each: :func:`swap_states`, :func:`move_state`, :func:`move_subtree`.
    Otherwise two distinct inputs are drawn uniformly: :func:`couple` them if they lie in different
    nodes, :func:`decouple` them if they share one.

    Parameters
    ----------
    tree : InputTree
        The candidate.
    rng : numpy.random.Generator
        The source of every draw.

    Returns
    -------
    InputTree
        A valid tree; ``tree`` itself when the drawn operator has no valid move.
    """
    check_type("tree", tree, InputTree)
    check_rng(rng)
    choice = int(rng.integers(4))
    if choice == 0:
        return swap_states(tree, rng)
    if choice == 1:
        return move_state(tree, rng)
    if choice == 2:
        return move_subtree(tree, rng)
    if tree.m < 2:
        return tree
    j, k = (int(x) for x in rng.choice(tree.m, size=2, replace=False))
    if tree.node_of_input(j) is tree.node_of_input(k):
        return decouple(tree, rng, inputs=(j, k))
    return couple(tree, rng, inputs=(j, k))


def mutation_neighbours(tree: InputTree, operators: Sequence[str] | None = None) -> tuple[InputTree, ...]:
    """Every tree one mutation away from ``tree`` (the union over ``operators``, default all five).

    Parameters
    ----------
    tree : InputTree
        The start.
    operators : sequence of str, optional
        Names from :data:`NEIGHBOURS`.

    Returns
    -------
    tuple of InputTree
        Distinct trees, ``tree`` excluded, in a deterministic order.
    """
    names = list(NEIGHBOURS) if operators is None else list(operators)
    unknown = [name for name in names if name not in NEIGHBOURS]
    if unknown:
        raise ValueError(f"unknown mutation operators {unknown}; known: {list(NEIGHBOURS)}")
    return unique(t for name in names for t in NEIGHBOURS[name](tree) if t != tree)
