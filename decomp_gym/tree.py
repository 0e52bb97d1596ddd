"""Input-trees: the decompositions of a control problem (docs/spec.md section 1).

A tree is held by indices; names enter only when it is parsed or printed, through any object with
``state_names`` and ``input_names`` (a :class:`~decomp_gym.systems.ControlProblem`, or :class:`Names`).
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Protocol

import numpy as np

from ._echo import echo
from ._validate import is_int

__all__ = ["HasNames", "InputTree", "Names", "Node", "parse_tree"]


class HasNames(Protocol):
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]


@dataclass(frozen=True)
class Names:
    """State and input names of a system, for trees over systems that have no ``ControlProblem``."""

    state_names: tuple[str, ...]
    input_names: tuple[str, ...]

    @classmethod
    def default(cls, n: int, m: int) -> Names:
        """Names ``x0..x{n-1}`` and ``u0..u{m-1}``."""
        return cls(tuple(f"x{i}" for i in range(n)), tuple(f"u{j}" for j in range(m)))


def _index(value, kind: str) -> int:
    """An input or state index: an integer (not a bool, not a float such as 0.7 that ``int`` would truncate)."""
    if not is_int(value):
        raise TypeError(f"{kind} indices must be integers, got {echo(value)}")
    return int(value)


@dataclass(frozen=True)
class Node:
    """One node of an input-tree.

    Attributes
    ----------
    inputs : tuple of int
        The node's input indices ``U_v``, sorted, non-empty.
    states : tuple of int
        The node's own state indices ``X_v``, sorted; empty is allowed on an inner node.
    children : tuple of Node
        Child nodes, ordered by their smallest input.
    """

    inputs: tuple[int, ...]
    states: tuple[int, ...] = ()
    children: tuple[Node, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "inputs", tuple(sorted(_index(i, "input") for i in self.inputs)))
        object.__setattr__(self, "states", tuple(sorted(_index(i, "state") for i in self.states)))
        children = tuple(self.children)
        for child in children:
            if not isinstance(child, Node):
                raise TypeError(f"children must be Node objects, got {type(child).__name__}")
        object.__setattr__(self, "children", tuple(sorted(children, key=_node_order)))

    @cached_property
    def subtree_states(self) -> tuple[int, ...]:
        """``X^_v``: the own states of this node and all its descendants, sorted."""
        out = set(self.states)
        for child in self.children:
            out.update(child.subtree_states)
        return tuple(sorted(out))

    @cached_property
    def subtree_inputs(self) -> tuple[int, ...]:
        """The inputs of this node and all its descendants, sorted."""
        out = set(self.inputs)
        for child in self.children:
            out.update(child.subtree_inputs)
        return tuple(sorted(out))

    @property
    def is_leaf(self) -> bool:
        """Whether the node has no children."""
        return not self.children

    def postorder(self) -> Iterator[Node]:
        """This subtree's nodes, children before parents."""
        for child in self.children:
            yield from child.postorder()
        yield self

    def preorder(self) -> Iterator[Node]:
        """This subtree's nodes, parents before children."""
        yield self
        for child in self.children:
            yield from child.preorder()


def _node_order(node: Node) -> tuple[int, ...]:
    return node.inputs


@dataclass(frozen=True)
class InputTree:
    """A decomposition of a system with ``n`` states and ``m`` inputs: the subtrees of the virtual root.

    Construct it from :class:`Node` objects, from JSON (:meth:`from_json`), from a node list with parent
    indices (:meth:`from_node_list`) or from the paper's notation (:meth:`parse`). The constructor enforces
    every rule of docs/spec.md section 1 and raises ``ValueError`` naming the node and the rule.
    The undecomposed system, a single node, exists only as :meth:`undecomposed`.

    Attributes
    ----------
    n, m : int
        Numbers of states and inputs.
    roots : tuple of Node
        The root's children, ordered by their smallest input.
    """

    n: int
    m: int
    roots: tuple[Node, ...]

    def __post_init__(self) -> None:
        if (
            not (is_int(self.n, integral_float=True) and is_int(self.m, integral_float=True))
            or self.n < 1
            or self.m < 1
        ):
            raise ValueError(f"n and m must be positive integers, got n={self.n!r}, m={self.m!r}")
        object.__setattr__(self, "n", int(self.n))
        object.__setattr__(self, "m", int(self.m))
        roots = tuple(self.roots)
        if not roots:
            raise ValueError("a tree needs at least one node under the root")
        for root in roots:
            if not isinstance(root, Node):
                raise TypeError(f"tree roots must be Node objects, got {type(root).__name__}")
        object.__setattr__(self, "roots", tuple(sorted(roots, key=_node_order)))
        self._validate(single_allowed=False)

    @classmethod
    def undecomposed(cls, n: int, m: int) -> InputTree:
        """The single-group tree: every input and every state in one node.

        It is the start of MCTS and of the DecompositionEnv, and the reference; it is not a decomposition.
        """
        tree = object.__new__(cls)
        object.__setattr__(tree, "n", int(n))
        object.__setattr__(tree, "m", int(m))
        object.__setattr__(tree, "roots", (Node(tuple(range(m)), tuple(range(n))),))
        return tree

    def _validate(self, single_allowed: bool) -> None:
        seen_inputs: dict[int, Node] = {}
        seen_states: dict[int, Node] = {}
        for node in self.nodes:
            if not isinstance(node, Node):
                raise TypeError(f"tree nodes must be Node objects, got {type(node).__name__}")
            if not node.inputs:
                raise ValueError(
                    f"node with states {list(node.states)} has no inputs; every node needs at least one input"
                )
            for kind, items in (("input", node.inputs), ("state", node.states)):
                if len(set(items)) != len(items):
                    raise ValueError(
                        f"node {_describe(node)} repeats a {kind}; each {kind} belongs to exactly one node, once"
                    )
            for j in node.inputs:
                if not 0 <= j < self.m:
                    raise ValueError(f"input index {j} in node {_describe(node)} is out of range 0..{self.m - 1}")
                if j in seen_inputs:
                    raise ValueError(
                        f"input {j} appears in two nodes, {_describe(seen_inputs[j])} and {_describe(node)}; input sets must partition the inputs"
                    )
                seen_inputs[j] = node
            for i in node.states:
                if not 0 <= i < self.n:
                    raise ValueError(f"state index {i} in node {_describe(node)} is out of range 0..{self.n - 1}")
                if i in seen_states:
                    raise ValueError(
                        f"state {i} appears in two nodes, {_describe(seen_states[i])} and {_describe(node)}; state sets must partition the states"
                    )
                seen_states[i] = node
            if node.is_leaf and not node.states:
                raise ValueError(f"leaf {_describe(node)} owns no state; every leaf must own at least one state")
        missing_inputs = sorted(set(range(self.m)) - set(seen_inputs))
        if missing_inputs:
            raise ValueError(f"inputs {missing_inputs} belong to no node; input sets must partition the inputs")
        missing_states = sorted(set(range(self.n)) - set(seen_states))
        if missing_states:
            raise ValueError(f"states {missing_states} belong to no node; state sets must partition the states")
        if not single_allowed and len(self.nodes) < 2:
            raise ValueError(
                "a tree with a single input group is the undecomposed system, not a decomposition; it needs at least two groups"
            )

    # ---- structure -------------------------------------------------------------------------------

    @cached_property
    def nodes(self) -> tuple[Node, ...]:
        """All nodes, parents before children (preorder), roots in order."""
        return tuple(node for root in self.roots for node in root.preorder())

    @cached_property
    def solve_order(self) -> tuple[Node, ...]:
        """All nodes, children before parents: the order in which sub-policies are solved."""
        return tuple(node for root in self.roots for node in root.postorder())

    @cached_property
    def leaves(self) -> tuple[Node, ...]:
        """The nodes without children."""
        return tuple(node for node in self.nodes if node.is_leaf)

    @cached_property
    def _parents(self) -> dict[int, Node | None]:
        out: dict[int, Node | None] = {id(root): None for root in self.roots}
        for node in self.nodes:
            for child in node.children:
                out[id(child)] = node
        return out

    def parent(self, node: Node) -> Node | None:
        """The parent of ``node`` in this tree, or ``None`` under the virtual root."""
        try:
            return self._parents[id(node)]
        except KeyError:
            raise ValueError(f"node {_describe(node)} is not a node of this tree") from None

    def node_of_input(self, j: int) -> Node:
        """The node that holds input ``j``."""
        for node in self.nodes:
            if j in node.inputs:
                return node
        raise ValueError(f"input {j} is out of range 0..{self.m - 1}")

    @property
    def num_groups(self) -> int:
        """The number of input groups ``r``."""
        return len(self.nodes)

    @property
    def is_decomposition(self) -> bool:
        """Whether the tree has at least two groups (the undecomposed system has one)."""
        return len(self.nodes) >= 2

    # ---- key ---------------------------------------------------------------------------------------

    def key_matrices(self) -> tuple[np.ndarray, np.ndarray]:
        """The binary matrices ``C`` (m x m) and ``S`` (m x n) of appendix B."""
        C = np.zeros((self.m, self.m), dtype=np.uint8)
        S = np.zeros((self.m, self.n), dtype=np.uint8)
        for node in self.nodes:
            parent = self.parent(node)
            rows = list(node.inputs)
            cols = rows + (list(parent.inputs) if parent is not None else [])
            C[np.ix_(rows, cols)] = 1
            if node.states:
                S[np.ix_(rows, list(node.states))] = 1
        C[np.arange(self.m), np.arange(self.m)] = 0
        return C, S

    @cached_property
    def _key(self) -> bytes:
        n, m = self.n, self.m
        bits = 0
        for node in self.nodes:
            parent = self.parent(node)
            linked = node.inputs + (parent.inputs if parent is not None else ())
            for j in node.inputs:
                for k in linked:
                    if k != j:
                        bits |= 1 << (j * m + k)
                for i in node.states:
                    bits |= 1 << (m * m + j * n + i)
        size = m * m + m * n
        # Same bytes as np.packbits over [C.ravel(), S.ravel()]: bit 0 is the most significant.
        packed = int(f"{bits:0{size}b}"[::-1], 2) << ((-size) % 8) if bits else 0
        return n.to_bytes(2, "big") + m.to_bytes(2, "big") + packed.to_bytes((size + 7) // 8, "big")

    def key(self) -> bytes:
        """The ``(C, S)`` hash key as bytes; equal trees, and only they, have equal keys."""
        return self._key

    @classmethod
    def from_key(cls, key: bytes) -> InputTree:
        """Rebuild a tree from :meth:`key`."""
        if not isinstance(key, (bytes, bytearray)) or len(key) < 4:
            raise ValueError(f"a tree key is bytes with a 4-byte header, got {echo(key)}")
        n, m = int.from_bytes(key[0:2], "big"), int.from_bytes(key[2:4], "big")
        if len(key) != 4 + (m * m + m * n + 7) // 8:
            raise ValueError(f"key of length {len(key)} does not fit n={n}, m={m}")
        bits = np.unpackbits(np.frombuffer(key[4:], dtype=np.uint8))[: m * m + m * n]
        C = bits[: m * m].reshape(m, m)
        S = bits[m * m :].reshape(m, n)
        group_of = [min([j] + [k for k in range(m) if C[j, k] and C[k, j]]) for j in range(m)]
        groups = sorted({g for g in group_of})
        members = {g: tuple(j for j in range(m) if group_of[j] == g) for g in groups}
        parent_of: dict[int, int] = {}
        for g in groups:
            j = members[g][0]
            outside = [k for k in range(m) if C[j, k] and group_of[k] != g]
            parent_of[g] = group_of[outside[0]] if outside else -1
        node_list = [
            (
                members[g],
                tuple(int(i) for i in np.flatnonzero(S[members[g][0]])),
                groups.index(parent_of[g]) if parent_of[g] >= 0 else -1,
            )
            for g in groups
        ]
        return cls.from_node_list(n, m, node_list)

    # ---- construction ------------------------------------------------------------------------------

    @classmethod
    def from_node_list(cls, n: int, m: int, node_list: Sequence[tuple[Iterable[int], Iterable[int], int]]) -> InputTree:
        """Build a tree from ``(inputs, own_states, parent_index)`` triples; parent ``-1`` is the root.

        Raises
        ------
        ValueError
            On a parent index out of range, a cycle, or any rule of :class:`InputTree`.
        """
        entries = [(tuple(inp), tuple(st), int(par)) for inp, st, par in node_list]
        count = len(entries)
        for idx, (_, _, par) in enumerate(entries):
            if not -1 <= par < count:
                raise ValueError(f"node {idx} has parent {par}, outside -1..{count - 1}")
            if par == idx:
                raise ValueError(f"node {idx} is its own parent; a tree has no cycle")
        for idx in range(count):
            path = {idx}
            par = entries[idx][2]
            while par != -1:
                if par in path:
                    raise ValueError(f"nodes {sorted(path)} form a cycle through their parents; a tree has no cycle")
                path.add(par)
                par = entries[par][2]
        built: dict[int, Node] = {}

        def build(idx: int) -> Node:
            if idx not in built:
                kids = tuple(build(c) for c, e in enumerate(entries) if e[2] == idx)
                built[idx] = Node(entries[idx][0], entries[idx][1], kids)
            return built[idx]

        roots = tuple(build(idx) for idx, e in enumerate(entries) if e[2] == -1)
        if (
            len(entries) == 1
            and roots
            and set(roots[0].inputs) == set(range(m))
            and set(roots[0].states) == set(range(n))
        ):
            raise ValueError(
                "a tree with a single input group is the undecomposed system, not a decomposition; use InputTree.undecomposed"
            )
        return cls(n, m, roots)

    @classmethod
    def from_json(cls, data, names: HasNames) -> InputTree:
        """Build a tree from the spec's JSON form (text or parsed): a list of the root's subtrees.

        Each node is ``{"inputs": [...], "states": [...], "children": [...]}``, with names or indices.
        """
        if isinstance(data, (str, bytes)):
            try:
                data = json.loads(data)
            except json.JSONDecodeError as exc:
                raise ValueError(f"tree JSON does not parse: {exc}") from None
        if isinstance(data, dict) and "tree" in data:
            data = data["tree"]
        if not isinstance(data, list):
            raise ValueError(f"tree JSON must be a list of the root's subtrees, got {type(data).__name__}")
        n, m = len(names.state_names), len(names.input_names)

        def build(obj, path: str) -> Node:
            if not isinstance(obj, dict):
                raise ValueError(f"tree node at {path} must be an object with 'inputs' and 'states', got {echo(obj)}")
            unknown = set(obj) - {"inputs", "states", "children"}
            if unknown:
                raise ValueError(
                    f"tree node at {path} has unknown keys {echo(sorted(map(str, unknown)))}; allowed: inputs, states, children"
                )
            if "inputs" not in obj:
                raise ValueError(f"tree node at {path} has no 'inputs'")
            inputs = _indices(obj["inputs"], names.input_names, "input", path)
            states = _indices(obj.get("states", []), names.state_names, "state", path)
            kids = obj.get("children", [])
            if not isinstance(kids, list):
                raise ValueError(f"'children' of tree node at {path} must be a list")
            return Node(inputs, states, tuple(build(k, f"{path}.children[{c}]") for c, k in enumerate(kids)))

        roots = tuple(build(obj, f"[{idx}]") for idx, obj in enumerate(data))
        return cls(n, m, roots)

    def to_json(self, names: HasNames) -> list:
        """The spec's JSON form with names (a list; ``json.dumps`` it for text)."""

        def dump(node: Node) -> dict:
            out: dict = {
                "inputs": [names.input_names[j] for j in node.inputs],
                "states": [names.state_names[i] for i in node.states],
            }
            if node.children:
                out["children"] = [dump(c) for c in node.children]
            return out

        return [dump(root) for root in self.roots]

    # ---- notation ----------------------------------------------------------------------------------

    def notation(self, names: HasNames) -> str:
        """The paper's notation, nodes child-first: ``[pi_{tau_l}(l_r), pi_{F_r}(l_r, dz, pi_{tau_l}), ...]``."""
        return "[" + ", ".join(_node_notation(node, names) for node in self.solve_order) + "]"

    @classmethod
    def parse(cls, text: str, names: HasNames) -> InputTree:
        """Parse the paper's notation (see :meth:`notation`); ``π`` may stand for ``pi``.

        Each entry lists the node's subtree states ``X^_v`` and references its children by their inputs.
        """
        body = text.strip().replace("π", "pi")
        if body.startswith("[") and body.endswith("]"):
            body = body[1:-1]
        entries = _split_top(body)
        if not entries:
            raise ValueError(f"no node in tree notation {echo(text)}")
        parsed = []
        for entry in entries:
            match = _NODE_RE.fullmatch(entry.strip())
            if not match:
                raise ValueError(
                    f"cannot parse {echo(entry.strip())} as a node 'pi_{{inputs}}(states, pi_{{child}}...)'"
                )
            where = echo(entry.strip())
            inputs = _indices(_split_names(match.group(1)), names.input_names, "input", where)
            args = _split_names(match.group(2) or "")
            child_refs = [
                tuple(_indices(_split_names(_REF_RE.fullmatch(a).group(1)), names.input_names, "input", where))
                for a in args
                if _REF_RE.fullmatch(a)
            ]
            state_args = [a for a in args if not _REF_RE.fullmatch(a)]
            states = _indices(state_args, names.state_names, "state", where)
            parsed.append((tuple(sorted(inputs)), set(states), [tuple(sorted(r)) for r in child_refs], entry.strip()))
        by_inputs: dict[tuple[int, ...], int] = {}
        for idx, (inputs, _, _, entry) in enumerate(parsed):
            if inputs in by_inputs:
                raise ValueError(
                    f"two nodes have inputs {list(inputs)}: {echo(parsed[by_inputs[inputs]][3])} and {echo(entry)}"
                )
            by_inputs[inputs] = idx
        parent = [-1] * len(parsed)
        for idx, (_, _, refs, entry) in enumerate(parsed):
            for ref in refs:
                if ref not in by_inputs:
                    raise ValueError(
                        f"{echo(entry)} refers to a child policy pi_{{{', '.join(names.input_names[j] for j in ref)}}} that is not in the list"
                    )
                child = by_inputs[ref]
                if parent[child] != -1:
                    raise ValueError(
                        f"node {echo(parsed[child][3])} is the child of two nodes; a tree node has one parent"
                    )
                parent[child] = idx
        own = []
        for _, states, refs, entry in parsed:
            below: set[int] = set()
            for ref in refs:
                below |= _subtree_state_set(by_inputs[ref], parsed, by_inputs, set())
            if not below <= states:
                lost = sorted(below - states)
                raise ValueError(
                    f"{echo(entry)} omits states {[names.state_names[i] for i in lost]} of its children; a node lists its whole subtree's states"
                )
            own.append(sorted(states - below))
        return cls.from_node_list(
            len(names.state_names), len(names.input_names), [(p[0], own[i], parent[i]) for i, p in enumerate(parsed)]
        )

    # ---- parameters --------------------------------------------------------------------------------

    def num_policy_parameters(self, num_points: Sequence[int]) -> int:
        """``sum_v |U_v| * prod num_points[X^_v]`` (tables III-V of the paper)."""
        return sum(
            len(node.inputs) * int(np.prod([int(num_points[i]) for i in node.subtree_states], dtype=object))
            for node in self.nodes
        )


def _describe(node: Node) -> str:
    return f"(inputs {list(node.inputs)}, states {list(node.states)})"


def _node_notation(node: Node, names: HasNames) -> str:
    label = ", ".join(names.input_names[j] for j in node.inputs)
    args = [names.state_names[i] for i in node.subtree_states]
    args += ["pi_{" + ", ".join(names.input_names[j] for j in child.inputs) + "}" for child in node.children]
    return "pi_{" + label + "}(" + ", ".join(args) + ")"


_NODE_RE = re.compile(r"pi_\{([^{}]*)\}\s*\((.*)\)", re.S)
_REF_RE = re.compile(r"pi_\{([^{}]*)\}")


def _split_top(text: str) -> list[str]:
    out, depth, start = [], 0, 0
    for pos, ch in enumerate(text):
        if ch in "({":
            depth += 1
        elif ch in ")}":
            depth -= 1
            if depth < 0:
                raise ValueError(f"unbalanced brackets in tree notation {echo(text)}")
        elif ch == "," and depth == 0:
            out.append(text[start:pos])
            start = pos + 1
    if depth != 0:
        raise ValueError(f"unbalanced brackets in tree notation {echo(text)}")
    tail = text[start:]
    if tail.strip():
        out.append(tail)
    return [e for e in out if e.strip()]


def _split_names(text: str) -> list[str]:
    return [part.strip() for part in _split_top(text) if part.strip()]


def _subtree_state_set(idx, parsed, by_inputs, visiting) -> set[int]:
    if idx in visiting:
        raise ValueError(f"nodes refer to each other in a cycle through {echo(parsed[idx][3])}; a tree has no cycle")
    visiting = visiting | {idx}
    out = set(parsed[idx][1])
    for ref in parsed[idx][2]:
        if ref in by_inputs:
            out |= _subtree_state_set(by_inputs[ref], parsed, by_inputs, visiting)
    return out


def _indices(items, known: tuple[str, ...], kind: str, where: str) -> list[int]:
    if isinstance(items, (str, bytes)) or not isinstance(items, (list, tuple)):
        raise ValueError(f"{kind}s at {where} must be a list, got {echo(items)}")
    out = []
    for item in items:
        if isinstance(item, (bool, np.bool_)):
            raise ValueError(f"{kind} {echo(item)} at {where} is neither a name nor an index")
        if isinstance(item, (int, np.integer)):
            if not 0 <= item < len(known):
                raise ValueError(f"{kind} index {item} at {where} is out of range 0..{len(known) - 1}")
            idx = int(item)
        elif isinstance(item, str):
            if item not in known:
                raise ValueError(f"unknown {kind} {echo(item)} at {where}; known {kind}s: {list(known)}")
            idx = known.index(item)
        else:
            raise ValueError(f"{kind} {echo(item)} at {where} is neither a name nor an index")
        if idx in out:
            raise ValueError(f"{kind} {known[idx]!r} is repeated at {where}")
        out.append(idx)
    return out


def parse_tree(text_or_data, names: HasNames) -> InputTree:
    """Parse a tree given as JSON text, parsed JSON, or the paper's notation.

    A leading UTF-8 byte-order mark (as some editors write) is ignored.

    Raises
    ------
    ValueError
        If the text is neither, or the tree breaks a rule (nesting deeper than Python's recursion limit
        included: a tree is at most ``m`` levels deep).
    """
    try:
        return _parse_tree(text_or_data, names)
    except RecursionError:
        raise ValueError(
            "tree nests too deeply to be a decomposition (a tree has at most one level per input)"
        ) from None


def _parse_tree(text_or_data, names: HasNames) -> InputTree:
    if isinstance(text_or_data, InputTree):
        return text_or_data
    if isinstance(text_or_data, str):
        stripped = text_or_data.lstrip("\ufeff").strip()
        if stripped.startswith("[") and "pi_" in stripped.replace("π", "pi_") and not stripped.startswith("[{"):
            return InputTree.parse(stripped, names)
        if stripped.startswith(("[", "{")):
            return InputTree.from_json(stripped, names)
        if stripped.startswith(("pi_", "π")):
            return InputTree.parse(stripped, names)
        raise ValueError(
            f"tree {echo(text_or_data, 60)} is neither JSON (a list of nodes) nor paper notation ('[pi_{{...}}(...), ...]')"
        )
    return InputTree.from_json(text_or_data, names)
