"""Monte-Carlo tree search over input-trees, top-down from the undecomposed system (SPEC section 5).

The search graph's nodes are input-trees; a node's children are its splits
(:func:`decomp_gym.splitting.legal_splits`, one per tree of :func:`decomp_gym.splitting.splits`).
One rollout:

1. starts at the root, the undecomposed system (which is not a decomposition and is never scored);
2. at a node with unexpanded children, **expands** one drawn uniformly among them: builds the child,
   scores it through the shared Evaluator (``Q`` is initialised to its value, see below) and moves to
   it; a child already in the transposition table (reached earlier by another path) is linked, not
   scored again;
3. at a node whose children are all expanded, **selects** ``argmin_c Q(c) - exploration *
   sqrt(2 ln(N + 1) / N_c)`` over its children that are not *done*, ties drawn uniformly;
4. stops at a node without children (no leaf holds two inputs);
5. **backs up**: every node on the path gets one more visit ``N``, and ``Q(v) = min(Q(v), Q(children))``.

``Q`` is kept exact over the graph: when a node's ``Q`` drops, the drop is passed to all its parents
(transpositions have several), so ``Q(v)`` is the best value among the expanded trees below ``v``; on a
plain tree this is the paper's backup along the path. A node is *done*, and leaves selection, when all
its children are expanded and done (a node without children is done once reached). The search ends
when the budget is spent or the root is done, at which point every decomposition reachable by splits
(all ``N(n, m)`` of them) has been scored once. The best decomposition is the root's best child's ``Q``,
which is the best ``F`` scored.

Values (``value=``):

- ``"raw"`` (the paper's): ``Q = F``;
- ``"log"``: ``Q = 1 - score(F) = clip(1 + log10(F) / 25, 0, 1)``. ``F`` spans ``1e-25 .. 1`` while the
  exploration bonus is of order 1, so raw values barely separate good subtrees from poor ones; the
  log scale spreads them over ``[0, 1]``.

When the values matter: ``value`` and ``exploration`` are read only by selection (step 3), which
happens only at a node whose children are all expanded, while the expansion draws (step 2) never look at
values. The root's children are the two-leaf trees, reachable from the root alone, so until the root is
fully expanded every rollout expands a new one, scores at least one new tree and never selects there.
The robots' roots have 1,316 / 5,348 / 21,476 children (biped / manipulator / quadcopter). On the
manipulator a rollout scores about 2.2 new trees (seed 0: 4,565 rollouts in 10,000 unique evaluations),
so a 10,000-evaluation search expands 4,565 of the root's 5,348 children, selects nowhere, and ``raw``,
``log`` and any ``exploration`` draw the same random numbers and return the same trees; on the
quadcopter no budget below 21,476 evaluations can select at the root. The biped's root is full after
1,316 rollouts (2,861 evaluations, seed 0), and from there the settings diverge. Once the root is full,
its children all have one visit and the bonus gap between one and two visits,
``sqrt(2 ln(N + 1)) (1 - 1/sqrt 2)``, is 1.21 at ``N = 5,349``: more than the whole range of either value
scale, so with ``exploration=1`` every root selection goes to a least-visited child and the values only
order a breadth sweep (raw and log order it alike, the log being monotone, up to ties). On the
manipulator at 20,000 evaluations (seed 0) all 5,741 raw and 5,754 log root selections were such, and both
end at the same best ``F`` (7.47e-9); with ``exploration=0.1`` 942 of 5,356 were not, and it ends at
4.82e-9. ``selections`` in :func:`mcts_search`'s settings counts the UCT decisions a search took.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Literal

import numpy as np

from decomp_gym._validate import check_number
from decomp_gym.estimate import Evaluator
from decomp_gym.splitting import legal_splits, next_tree, score
from decomp_gym.systems.problem import ControlProblem
from decomp_gym.tree import InputTree

from .common import Progress, SearchRun, make_settings
from .result import Budget, SearchResult

__all__ = ["MctsSettings", "MctsPlanner", "SearchNode", "mcts_search", "VALUES"]

VALUES = ("raw", "log")


@dataclass(frozen=True)
class MctsSettings:
    """Settings of :func:`mcts_search`.

    Attributes
    ----------
    value : {"raw", "log"}
        ``Q`` on the scale of ``F`` (the paper) or of ``log10 F`` normalised to [0, 1].
    exploration : float
        Factor on the paper's bonus ``sqrt(2 ln(N + 1) / N_c)``; 1 is the paper's UCT.
    """

    value: Literal["raw", "log"] = "raw"
    exploration: float = 1.0

    def __post_init__(self) -> None:
        if self.value not in VALUES:
            raise ValueError(f"MctsSettings.value must be one of {list(VALUES)}, got {self.value!r}")
        check_number("MctsSettings.exploration", self.exploration, minimum=0)


class SearchNode:
    """One node of the search graph (mutable; the planner owns it).

    Attributes
    ----------
    tree : InputTree
    fitness : float
        ``F`` of the tree (``nan`` for the root).
    q : float
        Best value among this node and the expanded nodes below it (``inf`` for the root until its
        first child).
    visits : int
        Rollouts through this node (``N``).
    children, parents : list of SearchNode
        Expanded children; nodes that have this one as an expanded child.
    num_actions : int
        Number of children (``-1`` until the node is first reached).
    expanded : int
        Children expanded so far.
    done : bool
        Whether every node below is expanded, so selection skips it.
    """

    __slots__ = (
        "tree",
        "fitness",
        "q",
        "visits",
        "children",
        "parents",
        "actions",
        "num_actions",
        "expanded",
        "done_children",
        "done",
    )

    def __init__(self, tree: InputTree, fitness: float, q: float) -> None:
        self.tree = tree
        self.fitness = fitness
        self.q = q
        self.visits = 0
        self.children: list[SearchNode] = []
        self.parents: list[SearchNode] = []
        self.actions: np.ndarray | None = None
        self.num_actions = -1
        self.expanded = 0
        self.done_children = 0
        self.done = False


class MctsPlanner:
    """The search graph and its rollouts; :func:`mcts_search` drives it under a budget.

    Parameters
    ----------
    run : SearchRun
        Scores trees (through the shared Evaluator, within the budget) and records the best ones.
    settings : MctsSettings

    Attributes
    ----------
    root : SearchNode
        The undecomposed system.
    table : dict
        Transposition table ``tree.key() -> SearchNode``; the root included.
    selections : int
        UCT decisions taken so far (the only place ``value`` and ``exploration`` act).
    """

    def __init__(self, run: SearchRun, settings: MctsSettings) -> None:
        self.run = run
        self.settings = settings
        self.rng = run.rng
        system = run.system
        self.root = SearchNode(InputTree.undecomposed(system.n, system.m), math.nan, math.inf)
        self.table: dict[bytes, SearchNode] = {self.root.tree.key(): self.root}
        self.selections = 0

    @property
    def complete(self) -> bool:
        """Whether every tree reachable from the root has been expanded."""
        return self.root.done

    @property
    def decompositions(self) -> int:
        """Decompositions in the search graph (the root excluded)."""
        return len(self.table) - 1

    def value(self, fitness: float) -> float:
        """``Q`` of a tree of fitness ``F``."""
        return fitness if self.settings.value == "raw" else 1.0 - score(fitness)

    # -- one rollout --

    def rollout(self) -> bool:
        """Run one rollout; return False when there is nothing left to do (complete or budget spent).

        The children a rollout expands are scored together, in one batch, when it ends. This is the
        sequential algorithm exactly: the expansion order is drawn without looking at values, and
        selection only reads the values of nodes below the current one, never of the new nodes above it.
        """
        if self.root.done:
            return False
        node, path, fresh = self.root, [self.root], []
        allowed = self.run.remaining_evals
        stopped = False
        while True:
            self._reach(node)
            if node.num_actions == 0:
                break
            if node.expanded < node.num_actions:
                child = self._expand(node, fresh, allowed)
                if child is None:
                    stopped = True
                    break
            else:
                child = self._select(node)
                if child is None:  # cannot happen while done flags are exact; end this rollout safely
                    break
            path.append(child)
            node = child
        self._score(fresh)
        for visited in path:
            visited.visits += 1
        return not stopped

    def _reach(self, node: SearchNode) -> None:
        """List a node's children the first time a rollout reaches it."""
        if node.num_actions >= 0:
            return
        actions = legal_splits(node.tree)
        node.actions, node.num_actions = actions, len(actions)
        if node.num_actions == 0:
            node.actions = None
            self._mark_done(node)

    def _expand(self, node: SearchNode, fresh: list[SearchNode], allowed: float) -> SearchNode | None:
        """Expand a uniformly drawn unexpanded child; a new one joins ``fresh`` (scored at the rollout's end).

        Returns ``None``, expanding nothing, when a new tree would exceed the ``allowed`` evaluations.
        """
        actions = node.actions
        pick = int(self.rng.integers(node.expanded, node.num_actions))
        actions[node.expanded], actions[pick] = actions[pick], actions[node.expanded]
        tree = next_tree(node.tree, int(actions[node.expanded]))
        key = tree.key()
        child = self.table.get(key)
        if child is None:
            if len(fresh) >= allowed:
                return None
            child = SearchNode(tree, math.nan, math.inf)
            self.table[key] = child
            fresh.append(child)
        node.expanded += 1
        if node.expanded == node.num_actions:
            node.actions = None
        node.children.append(child)
        child.parents.append(node)
        self._improve(node, child.q)
        if child.done:
            self._child_done(node)
        elif node.expanded == node.num_actions and node.done_children == node.num_actions:
            self._mark_done(node)
        return child

    def _score(self, fresh: list[SearchNode]) -> None:
        """Score the new nodes of a rollout in one batch and pass their values up."""
        if not fresh:
            return
        estimates = self.run.evaluate([node.tree for node in fresh])
        if len(estimates) != len(fresh):  # the budget was checked when they were made
            raise RuntimeError(
                f"scored {len(estimates)} of {len(fresh)} new trees; the evaluation budget changed during a rollout"
            )
        for node, est in zip(fresh, estimates):
            node.fitness = est.fitness
            self._improve(node, self.value(est.fitness))

    def _select(self, node: SearchNode) -> SearchNode | None:
        """UCT among the children that are not done: ``argmin Q - c sqrt(2 ln(N + 1) / N_c)``."""
        candidates = [c for c in node.children if not c.done]
        if not candidates:
            return None
        self.selections += 1
        q = np.fromiter((c.q for c in candidates), float, len(candidates))
        visits = np.fromiter((c.visits for c in candidates), float, len(candidates))
        bonus = self.settings.exploration * np.sqrt(2.0 * math.log(node.visits + 1) / np.maximum(visits, 1.0))
        scores = q - bonus
        ties = np.flatnonzero(scores == scores.min())
        return candidates[int(ties[0] if len(ties) == 1 else self.rng.choice(ties))]

    # -- backup --

    @staticmethod
    def _improve(node: SearchNode, q: float) -> None:
        """``Q(v) = min(Q(v), q)`` for ``node`` and, while it drops, for every ancestor."""
        stack = [node]
        while stack:
            v = stack.pop()
            if q < v.q:
                v.q = q
                stack.extend(v.parents)

    def _mark_done(self, node: SearchNode) -> None:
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

    def _child_done(self, parent: SearchNode) -> None:
        parent.done_children += 1
        if parent.expanded == parent.num_actions and parent.done_children == parent.num_actions:
            self._mark_done(parent)

    def best_child(self) -> SearchNode | None:
        """The root's child of least ``Q`` (ties by key); ``None`` before the first expansion."""
        if not self.root.children:
            return None
        return min(self.root.children, key=lambda c: (c.q, c.tree.key()))


def mcts_search(
    target: ControlProblem | Evaluator,
    budget: Budget,
    seed: int = 0,
    *,
    top: int = 10,
    progress: Progress | None = None,
    settings: MctsSettings | None = None,
    **options,
) -> SearchResult:
    """Search decompositions with MCTS until ``budget`` is spent or the search graph is complete.

    Parameters
    ----------
    target : ControlProblem or Evaluator
        The system, or an Evaluator whose cache to share.
    budget : Budget
        Wall-clock seconds (checked between rollouts) and/or unique evaluations.
    seed : int
        Seed of ``numpy.random.default_rng``: the same seed gives the same search.
    top : int
        How many best trees the result lists.
    progress : callable, optional
        Progress hook (see :mod:`decomp_gym.agents.common`).
    settings : MctsSettings, optional
        Base settings; ``options`` override its fields.
    **options
        Fields of :class:`MctsSettings` (``value``, ``exploration``); an unknown one raises ``TypeError``.

    Returns
    -------
    SearchResult
        ``method="mcts"``; ``settings`` also records ``rollouts``, ``selections`` (UCT decisions: the only
        steps that read ``value`` and ``exploration``), ``nodes`` (decompositions in the graph) and
        ``complete`` (every decomposition scored). On Ctrl-C, what was found so far, with ``interrupted=True``.
    """
    cfg = make_settings(MctsSettings, settings, options)
    run = SearchRun(target, budget, method="mcts", seed=seed, settings=asdict(cfg), top=top, progress=progress)
    planner = MctsPlanner(run, cfg)
    rollouts = 0

    def step() -> bool:
        nonlocal rollouts
        rollouts += 1
        return planner.rollout()

    run.loop(step)
    run.settings.update(
        rollouts=rollouts,
        selections=planner.selections,
        nodes=planner.decompositions,
        complete=planner.complete or run.exhausted,
    )
    return run.result()
