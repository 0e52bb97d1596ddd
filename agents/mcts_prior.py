"""The default MCTS planner: children expanded in the order of a cheap prior, in growing batches (progressive widening).

The paper's MCTS (:class:`decomp_gym.agents.mcts.MctsPlanner`) expands a node's children uniformly at random
until all are expanded, so on a root of thousands of children it never selects. This planner knows more
before it scores:

- **Prior order.** The first time a rollout reaches a node, every legal split of its tree is ranked by
  :func:`decomp_gym.splitting_prior.split_prior` (the child's exact compute fraction and the joint LQR gain
  it loses, on top of the node's own scored error), ties broken by the run's generator. Children are expanded
  in that order and never pruned: every legal split stays reachable.
- **Progressive widening in batches.** A node opens its children a batch at a time, scored in one call of
  the Evaluator: the first batch has ``chunk`` children and each later one as many as are open already, so
  the open set doubles. A node opens its next batch when the new trees scored below its open children have
  caught up with the trees its own batches scored (``widen`` times them), or when every open child is done.
  So at every node the search spends about as much on trying more of its splits as on refining the open
  ones, with no constant tied to the size of the root (1,316 to 21,476 children on the robots).
- **Selection** among a node's open children that are not done: ``argmin q - exploration *
  sqrt(2 ln(N + 1) / (N_c + 1))``, where ``q`` is the child's value (the best ``F`` below it, on the log
  scale by default) normalised to [0, 1] over those children, so the bonus means the same whatever the range
  of ``F``; ties are drawn from the run's generator.
- **Backup** as in the paper variant: exact ``Q(v) = min`` over the graph, transpositions shared through the
  table, done flags (a node is done when all its children are open and done; a tree without splits is done
  when it is made).

A rollout descends by selection until a node opens a batch, scores the batch and backs up. The budget is
counted in unique evaluations, the prior costs none (it reads the joint LQR solution and the trees'
structure), and every draw comes from the run's generator, so a seed gives one search. Run without a budget
the search opens every child of every node and scores all ``N(n, m)`` decompositions once.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from decomp_gym.splitting import SCORE_DECADES, is_terminal, score
from decomp_gym.splitting_prior import PriorModel, split_prior
from decomp_gym.tree import InputTree

from .common import SearchRun
from .mcts_graph import SearchGraph

__all__ = ["PRIOR_EXPLORATION", "PriorNode", "PriorPlanner", "Ranker", "path_to"]

PRIOR_EXPLORATION = 0.5
"""The default exploration factor: values are normalised to [0, 1] over the candidates, so the paper's 1 would
let the bonus outweigh the whole spread of values after a few visits."""

Ranker = Callable[[InputTree, np.ndarray, np.ndarray], np.ndarray]
"""``ranker(tree, actions, guess) -> keys``: the opening order of a node's splits (see :class:`PriorPlanner`)."""


def path_to(node: PriorNode) -> list[int]:
    """The split indices that lead from the undecomposed system to ``node``'s tree (following ``via``)."""
    actions = []
    while node.via is not None:
        node, action = node.via
        actions.append(action)
    return actions[::-1]


class PriorNode:
    """One node of the prior planner's search graph (mutable; the planner owns it).

    Attributes
    ----------
    tree : InputTree
    via : (PriorNode, int) or None
        The node and split index that first expanded this one (``None`` for the root): following ``via`` up
        gives a path of splits from the undecomposed system to the tree.
    fitness, err : float
        ``F`` and ``err_lqr`` of the tree (``nan`` and 0 for the root, which is never scored).
    q : float
        Best ``F`` among this node and the open nodes below it (``inf`` until known).
    visits : int
        Rollouts through this node.
    order : ndarray or None
        The legal split indices in prior order (``None`` until a rollout first reaches the node).
    keys : ndarray or None
        The prior's fitness guess of each entry of ``order``, kept only where a ranker re-ranks the
        unopened splits (see :class:`PriorPlanner`).
    expanded : int
        How many of ``order`` are open (their children made and linked).
    children, parents : list of PriorNode
        Open children, in opening order; nodes that have this one as an open child.
    breadth, depth : int
        New trees scored by this node's own batches; new trees scored below its open children.
    done : bool
        Every split below is open and scored, so selection skips the node.
    ranked : int
        The planner's ``ranker_version`` when the node's unopened splits were last ranked (``-1``: never).
    """

    __slots__ = (
        "tree",
        "via",
        "fitness",
        "err",
        "q",
        "visits",
        "order",
        "keys",
        "expanded",
        "children",
        "parents",
        "breadth",
        "depth",
        "done_children",
        "done",
        "ranked",
    )

    def __init__(self, tree: InputTree, via: tuple[PriorNode, int] | None = None) -> None:
        self.tree = tree
        self.via = via
        self.fitness = math.nan
        self.err = 0.0
        self.q = math.inf
        self.visits = 0
        self.order: np.ndarray | None = None
        self.keys: np.ndarray | None = None
        self.expanded = 0
        self.children: list[PriorNode] = []
        self.parents: list[PriorNode] = []
        self.breadth = 0
        self.depth = 0
        self.done_children = 0
        self.done = False
        self.ranked = -1

    @property
    def num_actions(self) -> int:
        """Legal splits of the tree (``-1`` until reached)."""
        return -1 if self.order is None else len(self.order)


class PriorPlanner(SearchGraph):
    """The search graph and rollouts of the default MCTS; :func:`decomp_gym.agents.mcts.mcts_search` drives it.

    Parameters
    ----------
    run : SearchRun
        Scores trees (through the shared Evaluator, within the budget) and records the best ones.
    settings : MctsSettings
        ``chunk``, ``widen``, ``exploration`` and the value scale are read.
    ranker : callable, optional
        ``ranker(tree, actions, guess) -> keys``: the order in which to open the splits ``actions`` of ``tree``
        (ascending ``keys``; ``guess`` is the prior's fitness guess of each). Without one the splits are expanded
        in ascending ``guess``, ranked once. With one, the splits not yet open are ranked again before a
        batch whenever ``ranker_version`` has changed since the node was last ranked, so a ranker that learns
        (a policy trained between rollouts, its owner raising ``ranker_version`` after each update) changes
        what is expanded next, and a ranker that has not changed is not asked again. Ties are drawn from the
        run's generator either way.

    Attributes
    ----------
    root : PriorNode
        The undecomposed system.
    table : dict
        Transposition table ``tree.key() -> PriorNode``; the root included.
    selections : int
        Selection decisions taken so far.
    batches : int
        Batches of children expanded so far.
    ranker_version : int
        Raised by the ranker's owner whenever the ranker's keys may have changed (0 at the start).
    """

    def __init__(self, run: SearchRun, settings, ranker: Ranker | None = None) -> None:
        self.run = run
        self.settings = settings
        self.ranker = ranker
        self.rng = run.rng
        system = run.system
        self.model = PriorModel(system, run.evaluator.ref)
        self.root = PriorNode(InputTree.undecomposed(system.n, system.m))
        self.table: dict[bytes, PriorNode] = {self.root.tree.key(): self.root}
        self.selections = 0
        self.batches = 0
        self.ranker_version = 0

    def value(self, fitness: float) -> float:
        """The value of a tree of fitness ``F`` (lower is better): ``F`` or ``1 - score(F)``."""
        return fitness if self.settings.value == "raw" else 1.0 - score(fitness)

    def _values(self, fitness: np.ndarray) -> np.ndarray:
        """:meth:`value` of an array of ``F``."""
        if self.settings.value == "raw":
            return fitness
        with np.errstate(divide="ignore"):
            return 1.0 - np.clip(-np.log10(fitness) / SCORE_DECADES, 0.0, 1.0)

    # -- one rollout --

    def rollout(self) -> bool:
        """Descend by selection to a node that opens a batch, score the batch and back up.

        Returns False when there is nothing left to do: the graph is complete, or the next batch would
        exceed the evaluation budget.
        """
        if self.root.done:
            return False
        node, path = self.root, [self.root]
        while True:
            self._reach(node)
            if self._wants_batch(node):
                break
            child = self._select(node)
            if child is None:  # cannot happen while done flags are exact
                return True
            path.append(child)
            node = child
        fresh = self._open(node, self.run.remaining_evals)
        if fresh is None:
            return False
        self.batches += 1
        self._score(fresh)
        node.breadth += len(fresh)
        for visited in path[:-1]:
            visited.depth += len(fresh)
        for visited in path:
            visited.visits += 1
        return True

    def _reach(self, node: PriorNode) -> None:
        """Rank a node's splits by the prior the first time a rollout reaches it."""
        if node.order is not None:
            return
        prior = split_prior(node.tree, self.model, node.err)
        node.order, node.keys = prior.actions, prior.fitness
        self._rank(node)
        if self.ranker is None:
            node.keys = None

    def _rank(self, node: PriorNode) -> None:
        """Order the node's unopened splits: by the ranker's keys, else by the prior's guess; ties at random."""
        rest = slice(node.expanded, None)
        actions, guess = node.order[rest], node.keys[rest]
        if self.ranker is None:
            keys = np.log10(guess)
        else:
            keys = np.asarray(self.ranker(node.tree, actions, guess), dtype=float)
            if keys.shape != actions.shape:
                raise ValueError(f"the ranker gave {keys.shape} keys for {actions.shape} splits")
        if self.settings.temperature > 0:
            keys = keys - self.settings.temperature * self.rng.gumbel(size=len(keys))
        perm = np.lexsort((self.rng.random(len(actions)), keys))
        node.order[rest], node.keys[rest] = actions[perm], guess[perm]
        node.ranked = self.ranker_version

    def _wants_batch(self, node: PriorNode) -> bool:
        """Whether a rollout at ``node`` opens its next batch rather than descending (the widening rule)."""
        if node.expanded >= node.num_actions:
            return False
        if node.expanded == 0 or node.done_children == node.expanded:
            return True
        return node.breadth <= self.settings.widen * node.depth

    def _open(self, node: PriorNode, allowed: float) -> list[PriorNode] | None:
        """Open the node's next batch of children in prior order; return the new ones (scored by the caller).

        Children already in the table (reached by another path) are linked at no cost. Returns ``None``,
        opening nothing, when not one new tree fits in the ``allowed`` evaluations.
        """
        if self.ranker is not None and node.expanded and node.ranked != self.ranker_version:
            self._rank(node)
        size = max(self.settings.chunk, node.expanded)
        end = min(node.num_actions, node.expanded + size)
        self._mix(node, end - node.expanded)
        fresh: list[PriorNode] = []
        while node.expanded < end:
            child = self._link(node, int(node.order[node.expanded]), fresh, allowed)
            if child is None:
                break
            if child.done:
                self._child_done(node)
            elif child.order is None and is_terminal(child.tree):
                child.order = np.zeros(0, dtype=np.int64)
                self._mark_done(child)
        if node.expanded == node.num_actions:
            node.keys = None
        if not fresh and node.expanded < end:
            return None
        self._improve(node, min((c.q for c in node.children), default=math.inf))  # linked transpositions
        return fresh

    def _new_node(self, tree: InputTree, parent: PriorNode, action: int) -> PriorNode:
        """An unscored node for ``tree``, which remembers how it was first reached."""
        return PriorNode(tree, (parent, action))

    def _mix(self, node: PriorNode, size: int) -> None:
        """Bring ``mix`` of the next ``size`` splits forward from the rest of the order, drawn uniformly.

        The rest keeps its order. A prior that misleads then costs at most ``1 / mix`` in breadth, and a good
        one ``1 / (1 - mix)``.
        """
        drawn = int(round(self.settings.mix * size))
        cut = node.expanded + size - drawn
        rest = node.num_actions - cut
        if drawn <= 0 or rest <= drawn:
            return
        picked = cut + np.sort(self.rng.choice(rest, size=drawn, replace=False))
        keep = np.setdiff1d(np.arange(cut, node.num_actions), picked, assume_unique=True)
        order = np.concatenate([picked, keep])
        node.order[cut:] = node.order[order]
        if node.keys is not None:
            node.keys[cut:] = node.keys[order]

    def _score(self, fresh: list[PriorNode]) -> None:
        """Score a batch of new nodes in one call and pass their values up."""
        for node, est in zip(fresh, self._scored(fresh)):
            node.err = est.err_lqr if math.isfinite(est.err_lqr) else math.inf
            self._improve(node, est.fitness)

    def _select(self, node: PriorNode) -> PriorNode | None:
        """Normalised UCT among the open children that are not done."""
        candidates = [c for c in node.children if not c.done]
        if not candidates:
            return None
        self.selections += 1
        values = self._values(np.fromiter((c.q for c in candidates), float, len(candidates)))
        low, high = values.min(), values.max()
        spread = (values - low) / (high - low) if high > low else np.zeros_like(values)
        visits = np.fromiter((c.visits for c in candidates), float, len(candidates))
        factor = PRIOR_EXPLORATION if self.settings.exploration is None else self.settings.exploration
        bonus = factor * np.sqrt(2.0 * math.log(node.visits + 1) / (visits + 1.0))
        scores = spread - bonus
        ties = np.flatnonzero(scores == scores.min())
        return candidates[int(ties[0] if len(ties) == 1 else self.rng.choice(ties))]
