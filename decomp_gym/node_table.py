"""A fixed-size table of an input-tree's nodes, with cheap per-node LQR features: the structured observation.

Row ``j`` of the table describes the node whose smallest input is ``j`` (a tree has at most ``m``
nodes, and every node has a smallest input, so rows never collide); the other rows are all zero.
Columns, for ``n`` states and ``m`` inputs (:func:`table_columns` names them):

- ``present`` (1): 1 for a node's row;
- ``inputs`` (m): the node's inputs;
- ``own_states`` (n): the states the node owns;
- ``subtree_states`` (n): the states of the node's sub-tree (what its sub-problem is solved on);
- ``parent`` (m): one-hot row of the parent node, all zero for a root;
- ``depth`` (m): one-hot depth (roots 0);
- ``leaf``, ``splittable`` (1 each): the node is a leaf; a leaf with two inputs or more;
- ``compute`` (1): ``score`` (:func:`decomp_gym.splitting.score`) of the node's share of the joint
  problem's policy-iteration flops (:func:`decomp_gym.estimate.node_flops`), so larger is cheaper;
- ``gain_lost`` (1): the share of the joint LQR gain of the node's inputs that acts on states outside
  its sub-tree, ``sum_{u in U, i in X'} K*_ui^2 M_ii / sum_{u in U, i} K*_ui^2 M_ii`` with ``K*`` the joint
  gain, ``M_ii`` the box second moments, ``U`` the node's inputs and ``X'`` the states its sub-problem does
  not see: 0 when the node sees every state its inputs react to in the joint optimum, 1 when it sees none.

Both LQR columns come from the system's :class:`~decomp_gym.estimate.LqrReference` alone: no Riccati
equation is solved per node, so a row costs microseconds (cached per (inputs, sub-tree states)). The
whole tree's ``F_err``, ``F_comp`` and ``F`` are the Evaluator's and go beside the table.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Final

import numpy as np

from .estimate import LqrReference, node_flops
from .splitting import score
from .systems.problem import ControlProblem
from .tree import InputTree

__all__ = ["NodeFeatures", "table_columns", "table_width"]


def table_width(n: int, m: int) -> int:
    """The number of columns of the node table."""
    return 1 + m + 2 * n + 2 * m + 4


def table_columns(n: int, m: int) -> tuple[str, ...]:
    """The name of every column, e.g. ``"inputs[2]"``; ``len(table_columns(n, m)) == table_width(n, m)``."""
    cols = ["present", *(f"inputs[{j}]" for j in range(m)), *(f"own_states[{i}]" for i in range(n))]
    cols += (
        [f"subtree_states[{i}]" for i in range(n)]
        + [f"parent[{j}]" for j in range(m)]
        + [f"depth[{d}]" for d in range(m)]
    )
    return tuple(cols + ["leaf", "splittable", "compute", "gain_lost"])


class NodeFeatures:
    """Builds the node table of trees of one system.

    Parameters
    ----------
    system : ControlProblem
    ref : LqrReference
        The system's reference (``evaluator.ref``).
    """

    def __init__(self, system: ControlProblem, ref: LqrReference) -> None:
        self.system, self.ref = system, ref
        self.n, self.m = system.n, system.m
        self.width: Final = table_width(self.n, self.m)
        self._row = lru_cache(maxsize=1 << 16)(self._lqr_columns)

    def _lqr_columns(self, inputs: tuple[int, ...], subtree_states: tuple[int, ...]) -> tuple[float, float]:
        share = node_flops(self.system, subtree_states, inputs) / self.ref.joint_flops
        weight = (self.ref.K[list(inputs)] ** 2 * np.diag(self.ref.M)).sum(axis=0)  # per state
        outside = [i for i in range(self.n) if i not in subtree_states]
        total = float(weight.sum())
        return score(share), (min(float(weight[outside].sum()) / total, 1.0) if total > 0 else 0.0)

    def table(self, tree: InputTree) -> np.ndarray:
        """The ``(m, table_width(n, m))`` float32 table of ``tree`` (see the module docstring)."""
        n, m = self.n, self.m
        out = np.zeros((m, self.width), dtype=np.float32)
        depth: dict[int, int] = {}
        for node in tree.nodes:  # preorder: a parent before its children
            row = out[node.inputs[0]]
            parent = tree.parent(node)
            depth[id(node)] = 0 if parent is None else depth[id(parent)] + 1
            row[0] = 1.0
            row[1 + np.array(node.inputs)] = 1.0
            if node.states:
                row[1 + m + np.array(node.states)] = 1.0
            row[1 + m + n + np.array(node.subtree_states)] = 1.0
            if parent is not None:
                row[1 + m + 2 * n + parent.inputs[0]] = 1.0
            row[1 + 2 * m + 2 * n + depth[id(node)]] = 1.0
            base = 1 + 3 * m + 2 * n
            row[base] = node.is_leaf
            row[base + 1] = node.is_leaf and len(node.inputs) >= 2
            row[base + 2], row[base + 3] = self._row(node.inputs, node.subtree_states)
        return out
