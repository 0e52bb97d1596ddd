"""What both MCTS planners share: expanding a child through the transposition table, exact ``min`` values and done
flags over the graph.

A node here is anything with ``tree``, ``q``, ``parents``, ``children``, ``expanded`` (children made so far),
``num_actions``, ``done_children`` and ``done``: :class:`decomp_gym.agents.mcts.SearchNode` and
:class:`decomp_gym.agents.mcts_prior.PriorNode`. A node's ``q`` is the best value among it and the nodes
made below it; a node is done when every one of its children is made and done, so that selection can skip it.
"""

from __future__ import annotations

from decomp_gym.splitting import next_tree

__all__ = ["SearchGraph"]


class SearchGraph:
    """Expansion and backup methods of a planner whose ``root`` heads a graph of such nodes and ``table`` maps keys
    to them; the planner makes its own kind of node (:meth:`_new_node`)."""

    root = None
    table: dict = {}
    run = None

    def _scored(self, fresh: list) -> list:
        """Score the new nodes of a rollout in one call of the run's Evaluator; set and return their estimates."""
        if not fresh:
            return []
        estimates = self.run.evaluate([node.tree for node in fresh])
        if len(estimates) != len(fresh):  # the budget was checked when they were made
            raise RuntimeError(
                f"scored {len(estimates)} of {len(fresh)} new trees; the evaluation budget changed during a rollout"
            )
        for node, est in zip(fresh, estimates):
            node.fitness = est.fitness
        return estimates

    def _new_node(self, tree, parent, action: int):
        """A node for ``tree``, first reached from ``parent`` by the split ``action`` (each planner's own kind)."""
        raise NotImplementedError

    def _link(self, node, action: int, fresh: list, allowed: float):
        """Expand ``node``'s child by the split ``action``: the table's node of that tree (a transposition, linked
        at no cost) or a new one from :meth:`_new_node`, entered in the table and appended to ``fresh`` (scored by
        the caller).

        Returns the child, or ``None``, expanding nothing, when a new node would exceed the ``allowed`` evaluations.
        """
        tree = next_tree(node.tree, action)
        key = tree.key()
        child = self.table.get(key)
        if child is None:
            if len(fresh) >= allowed:
                return None
            child = self._new_node(tree, node, action)
            self.table[key] = child
            fresh.append(child)
        node.expanded += 1
        node.children.append(child)
        child.parents.append(node)
        return child

    @property
    def complete(self) -> bool:
        """Whether every tree reachable from the root has been made (and scored)."""
        return self.root.done

    @property
    def decompositions(self) -> int:
        """Decompositions in the search graph (the root excluded)."""
        return len(self.table) - 1

    @staticmethod
    def _improve(node, q: float) -> None:
        """``Q(v) = min(Q(v), q)`` for ``node`` and, while it drops, for every ancestor."""
        stack = [node]
        while stack:
            v = stack.pop()
            if q < v.q:
                v.q = q
                stack.extend(v.parents)

    def _mark_done(self, node) -> None:
        """Mark ``node`` done, and every ancestor whose children are then all made and done."""
        stack = [node]
        while stack:
            v = stack.pop()
            if v.done:
                continue
            v.done = True
            for parent in v.parents:
                parent.done_children += 1
                if parent.expanded == parent.num_actions and parent.done_children == parent.num_actions:
                    stack.append(parent)

    def _child_done(self, parent) -> None:
        """A child of ``parent`` is done: count it, and mark ``parent`` done when it was the last one."""
        parent.done_children += 1
        if parent.expanded == parent.num_actions and parent.done_children == parent.num_actions:
            self._mark_done(parent)

    def best_child(self):
        """The root's child of least ``Q`` (ties by key); ``None`` before the first one is made."""
        if not self.root.children:
            return None
        return min(self.root.children, key=lambda c: (c.q, c.tree.key()))
