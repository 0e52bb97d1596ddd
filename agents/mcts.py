"""Monte-Carlo tree search over input-trees, top-down from the undecomposed system (docs/spec.md section 5).

The search graph's nodes are input-trees; a node's children are its splits
(:func:`decomp_gym.splitting.legal_splits`, one per tree of :func:`decomp_gym.splitting.splits`). Two
planners share that graph's rules (exact ``min`` backup over transpositions, done flags, a budget of unique
evaluations) and differ in how they grow it; :class:`MctsSettings` ``variant`` picks one.

``variant="prior"`` (the default), :class:`decomp_gym.agents.mcts_prior.PriorPlanner`: a node's children are
ranked by a cheap prior (:mod:`decomp_gym.splitting_prior`: exact compute fraction and lost joint LQR gain)
and opened in that order in doubling batches, each scored in one call of the Evaluator (progressive
widening); a node widens when the trees scored below it catch up with those its batches scored, and
selection is UCT on values normalised over the candidates. See that module for the design.

``variant="paper"``, :class:`MctsPlanner`, the paper's MCTS, kept as it was. One rollout:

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

Values (``value=``): ``"raw"`` (the paper's), ``Q = F``; ``"log"``, ``Q = 1 - score(F) = clip(1 + log10(F) /
25, 0, 1)``, which spreads ``F`` (``1e-25 .. 1``) over ``[0, 1]``. ``"auto"`` (the default) is ``"raw"`` for
the paper variant and ``"log"`` for the prior one.

Why the paper variant cannot use its values on a large root: ``value`` and ``exploration`` are read only by
selection (step 3), which happens only at a node whose children are all expanded, and expansion (step 2)
never looks at values. The root's children are the two-group trees, so until all of them are expanded
every rollout expands a new one and never selects there: below that many evaluations (``len(legal_splits)``
of the undecomposed tree, thousands on the robots) every value, exploration constant and seed gives a random
breadth sweep. ``selections`` in :func:`mcts_search`'s settings counts the decisions a search took.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Literal

import numpy as np

from decomp_gym._validate import check_int, check_number
from decomp_gym.estimate import Evaluator
from decomp_gym.splitting import legal_splits, score
from decomp_gym.systems.problem import ControlProblem
from decomp_gym.tree import InputTree

from .common import Progress, SearchRun, make_settings
from .mcts_graph import SearchGraph
from .mcts_prior import PRIOR_EXPLORATION, PriorPlanner
from .result import Budget, SearchResult

__all__ = ["MctsSettings", "MctsPlanner", "SearchNode", "mcts_search", "VALUES", "VARIANTS"]

VALUES = ("auto", "raw", "log")
VARIANTS = ("prior", "paper")


@dataclass(frozen=True)
class MctsSettings:
    """Settings of :func:`mcts_search`.

    Attributes
    ----------
    variant : {"prior", "paper"}
        ``"prior"``: children opened in the order of a cheap prior, in doubling batches
        (:mod:`decomp_gym.agents.mcts_prior`); ``"paper"``: the paper's uniform expansion, then UCT.
    value : {"auto", "raw", "log"}
        ``Q`` on the scale of ``F`` (the paper) or of ``log10 F`` normalised to [0, 1]; ``"auto"``: raw for the
        paper variant, log for the prior one.
    exploration : float
        Factor on the UCT bonus; 1 is the paper's UCT. ``None`` (the default): 1 for the paper variant and
        0.5 for the prior one, whose values are normalised to [0, 1] over the candidates.
    chunk : int
        Prior variant: children in a node's first batch (later batches double the open set).
    widen : float
        Prior variant: a node opens its next batch once ``widen`` times the trees scored below its open
        children reach the trees its own batches scored (1: as much breadth as depth at every node).
    mix : float
        Prior variant: the share of each batch drawn uniformly from the unopened splits rather than taken in
        the prior's order (0: the prior's order alone; 1: no prior).
    temperature : float
        Prior variant: Gumbel noise on the opening order, in decades of the prior's fitness guess. The order
        is then a sample without replacement from the softmax of ``-log10(guess) / temperature`` (Gumbel
        top-k); 0 opens in the prior's order, ties drawn at random.
    """

    variant: Literal["prior", "paper"] = "prior"
    value: Literal["auto", "raw", "log"] = "auto"
    exploration: float | None = None
    chunk: int = 1
    widen: float = 1.0
    mix: float = 0.0
    temperature: float = 0.0

    def __post_init__(self) -> None:
        if self.variant not in VARIANTS:
            raise ValueError(f"MctsSettings.variant must be one of {list(VARIANTS)}, got {self.variant!r}")
        if self.value not in VALUES:
            raise ValueError(f"MctsSettings.value must be one of {list(VALUES)}, got {self.value!r}")
        if self.exploration is not None:
            check_number("MctsSettings.exploration", self.exploration, minimum=0)
        check_int("MctsSettings.chunk", self.chunk, minimum=1)
        check_number("MctsSettings.widen", self.widen, minimum=0, open_minimum=True)
        check_number("MctsSettings.temperature", self.temperature, minimum=0)
        check_number("MctsSettings.mix", self.mix, minimum=0, maximum=1)

    @property
    def value_scale(self) -> str:
        """The value scale used: ``value``, with ``"auto"`` resolved for the variant."""
        if self.value != "auto":
            return self.value
        return "raw" if self.variant == "paper" else "log"

    @property
    def exploration_factor(self) -> float:
        """The exploration factor used: ``exploration``, with ``None`` resolved for the variant."""
        if self.exploration is not None:
            return float(self.exploration)
        return 1.0 if self.variant == "paper" else PRIOR_EXPLORATION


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


class MctsPlanner(SearchGraph):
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

    def value(self, fitness: float) -> float:
        """``Q`` of a tree of fitness ``F``."""
        return fitness if self.settings.value in ("auto", "raw") else 1.0 - score(fitness)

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
        child = self._link(node, int(actions[node.expanded]), fresh, allowed)
        if child is None:
            return None
        if node.expanded == node.num_actions:
            node.actions = None
        self._improve(node, child.q)
        if child.done:
            self._child_done(node)
        elif node.expanded == node.num_actions and node.done_children == node.num_actions:
            self._mark_done(node)
        return child

    def _new_node(self, tree: InputTree, parent: SearchNode, action: int) -> SearchNode:
        """An unscored node for ``tree``."""
        return SearchNode(tree, math.nan, math.inf)

    def _score(self, fresh: list[SearchNode]) -> None:
        """Score the new nodes of a rollout in one batch and pass their values up."""
        for node, est in zip(fresh, self._scored(fresh)):
            self._improve(node, self.value(est.fitness))

    def _select(self, node: SearchNode) -> SearchNode | None:
        """UCT among the children that are not done: ``argmin Q - c sqrt(2 ln(N + 1) / N_c)``."""
        candidates = [c for c in node.children if not c.done]
        if not candidates:
            return None
        self.selections += 1
        q = np.fromiter((c.q for c in candidates), float, len(candidates))
        visits = np.fromiter((c.visits for c in candidates), float, len(candidates))
        factor = 1.0 if self.settings.exploration is None else self.settings.exploration  # the paper's UCT
        bonus = factor * np.sqrt(2.0 * math.log(node.visits + 1) / np.maximum(visits, 1.0))
        scores = q - bonus
        ties = np.flatnonzero(scores == scores.min())
        return candidates[int(ties[0] if len(ties) == 1 else self.rng.choice(ties))]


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
        Fields of :class:`MctsSettings` (``variant``, ``value``, ``exploration``, ``chunk``, ``widen``); an
        unknown one raises ``TypeError``.

    Returns
    -------
    SearchResult
        ``method="mcts"``; ``settings`` also records ``value_scale`` and ``exploration_factor`` (the resolved
        defaults), ``rollouts``, ``selections`` (UCT decisions: the only steps that read ``value`` and
        ``exploration``), ``nodes`` (decompositions in the graph), ``complete`` (every decomposition scored)
        and, for the prior variant, ``batches`` (batches of children opened). On Ctrl-C, what was found so
        far, with ``interrupted=True``.
    """
    cfg = make_settings(MctsSettings, settings, options)
    recorded = asdict(cfg)
    recorded.update(value_scale=cfg.value_scale, exploration_factor=cfg.exploration_factor)
    run = SearchRun(target, budget, method="mcts", seed=seed, settings=recorded, top=top, progress=progress)
    planner: MctsPlanner | PriorPlanner = MctsPlanner(run, cfg) if cfg.variant == "paper" else PriorPlanner(run, cfg)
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
    if isinstance(planner, PriorPlanner):
        run.settings["batches"] = planner.batches
    return run.result()
