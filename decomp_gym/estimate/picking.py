"""Pick a decomposition from a Pareto front (or any shortlist) under a compute budget.

The pick is the tree of lowest error among those within the budget. Errors are compared on the
numerical floor ``eps = 1e-12 Vbar*`` of docs/spec.md section 2 (``max(|err|, eps)``), so exact
decompositions tie (second-stage estimates given as ``errors`` are compared as they are), and ties go
to the cheaper tree by the budget's own measure, then by ``F_comp``.

Budgets
-------
- ``params``: policy parameters, ``sum_v |U_v| prod num_points[X^_v]`` (docs/spec.md section 2, step 6).
- ``node_states``: the largest sub-problem, ``max_v |X^_v|``.
- ``dp_seconds``: the DP's projected seconds with a core to itself, by the solver's fitted time model
  (:func:`decomp_gym.synthesis.time_model.projected_dp_seconds`, at the system's default settings: its grid and
  its ``solver_defaults``), the model behind the CLI's ``--yes`` and ``design``'s budget.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from ..fileformat import json_number
from ..systems.problem import ControlProblem
from ..tree import InputTree
from .display import err_text
from .evaluator import Evaluator
from .lqr import reference

__all__ = ["BUDGETS", "ComputeBudget", "PickResult", "dp_seconds", "pick", "tree_cost"]

#: The budget measures by name.
BUDGETS = ("params", "dp_seconds", "node_states")


def dp_seconds(system: ControlProblem, tree: InputTree) -> float:
    """Projected DP seconds of ``tree`` at the system's default settings, with a core to itself
    (:func:`decomp_gym.synthesis.time_model.projected_dp_seconds`)."""
    from ..synthesis.time_model import projected_dp_seconds

    return projected_dp_seconds(system, tree)


@dataclass(frozen=True)
class ComputeBudget:
    """A compute budget: ``kind`` in :data:`BUDGETS` and its upper limit."""

    kind: str
    limit: float

    def __post_init__(self) -> None:
        if self.kind not in BUDGETS:
            raise ValueError(f"unknown budget {self.kind!r}; choose one of {', '.join(BUDGETS)}")
        if not (self.limit > 0) or not math.isfinite(self.limit):
            raise ValueError(f"a budget must be a positive number, got {self.limit}")


def tree_cost(system: ControlProblem, tree: InputTree, kind: str) -> float:
    """``tree``'s measure for a budget of ``kind``."""
    if kind == "params":
        return float(tree.num_policy_parameters(system.num_points))
    if kind == "node_states":
        return float(max(len(node.subtree_states) for node in tree.nodes))
    if kind == "dp_seconds":
        return dp_seconds(system, tree)
    raise ValueError(f"unknown budget {kind!r}; choose one of {', '.join(BUDGETS)}")


@dataclass(frozen=True)
class _Candidate:
    tree: InputTree
    error: float
    cost: float
    f_comp: float

    def as_dict(self, names, kind: str) -> dict:
        return {
            "tree": self.tree.notation(names),
            "tree_json": self.tree.to_json(names),
            "error": json_number(self.error),
            kind: self.cost,
            "f_comp": self.f_comp,
        }


@dataclass(frozen=True)
class PickResult:
    """The pick, the runner-up and the reason.

    Attributes
    ----------
    budget : ComputeBudget
    chosen, runner_up : candidate or None
        Tree, error, cost under the budget's measure, ``F_comp``.
    best_overall : candidate
        The lowest-error tree of the whole front (it may lie outside the budget).
    floor : float
        The error floor ``eps``.
    within : int
        How many trees fit the budget.
    """

    budget: ComputeBudget
    chosen: _Candidate
    runner_up: _Candidate | None
    best_overall: _Candidate
    floor: float
    within: int
    total: int

    def reason(self) -> str:
        """Why the chosen tree beat the runner-up."""
        kind = self.budget.kind
        if self.runner_up is None:
            return "it is the only tree within the budget"
        a, b = self.chosen, self.runner_up
        if max(a.error, self.floor) < max(b.error, self.floor):
            return f"lower error ({a.error:.4g} against {b.error:.4g})"
        if a.cost < b.cost:
            return f"same error on the floor ({self.floor:.3g}), cheaper by {kind}: {a.cost:.6g} against {b.cost:.6g}"
        if a.f_comp < b.f_comp:
            return f"the same error and {kind}, lower F_comp ({a.f_comp:.6g} against {b.f_comp:.6g})"
        return f"an exact tie (same error, {kind} and F_comp: a mirror image, say); the notation's order decides"

    def explain(self, names) -> str:
        """The chosen tree, the runner-up and why, in words."""
        kind, limit = self.budget.kind, self.budget.limit

        def error(value: float) -> str:  # an err_lqr within the floor reads as an exact 0
            return err_text(value, self.floor, long=True)

        lines = [
            f"budget: {kind} <= {limit:.6g}; {self.within} of {self.total} trees fit",
            f"pick:      {self.chosen.tree.notation(names)}",
            f"           error {error(self.chosen.error)}, {kind} {self.chosen.cost:.6g}, F_comp {self.chosen.f_comp:.4g}",
        ]
        if self.runner_up is not None:
            lines += [
                f"runner-up: {self.runner_up.tree.notation(names)}",
                f"           error {error(self.runner_up.error)}, {kind} {self.runner_up.cost:.6g},"
                f" F_comp {self.runner_up.f_comp:.4g}",
            ]
        lines.append(f"why: {self.reason()}")
        if self.best_overall.tree != self.chosen.tree and max(self.best_overall.error, self.floor) < max(
            self.chosen.error, self.floor
        ):
            lines.append(
                f"the front's lowest error, {error(self.best_overall.error)}, needs {kind}"
                f" {self.best_overall.cost:.6g}: over the budget"
            )
        return "\n".join(lines)

    def as_dict(self, names) -> dict:
        """JSON form (``"tree"`` is the chosen tree's JSON, so ``solve`` and ``show`` read it)."""
        kind = self.budget.kind
        return {
            "budget": {"kind": kind, "limit": self.budget.limit},
            "within": self.within,
            "total": self.total,
            "tree": self.chosen.tree.to_json(names),
            "chosen": self.chosen.as_dict(names, kind),
            "runner_up": None if self.runner_up is None else self.runner_up.as_dict(names, kind),
            "reason": self.reason(),
        }


def pick(
    system: ControlProblem, trees: Sequence[InputTree], budget: ComputeBudget, errors: Sequence[float] | None = None
) -> PickResult:
    """The lowest-error tree of ``trees`` within ``budget`` (module docstring).

    Parameters
    ----------
    system : ControlProblem
    trees : sequence of InputTree
    budget : ComputeBudget
    errors : sequence of float, optional
        Each tree's error (a second-stage estimate, say); ``err_lqr`` by default.

    Raises
    ------
    ValueError
        On an empty front, an error that is NaN (naming its tree), or a budget no tree fits (naming the cheapest
        tree's measure).
    """
    trees = list(trees)
    if not trees:
        raise ValueError("the front is empty: nothing to pick from")
    estimates = Evaluator(system).evaluate(trees)
    errs = [e.err_lqr for e in estimates] if errors is None else [float(e) for e in errors]
    if len(errs) != len(trees):
        raise ValueError(f"got {len(errs)} errors for {len(trees)} trees")
    for tree, err in zip(trees, errs):
        if math.isnan(err):  # it would neither fit nor fail the budget's ranking: refuse it by name
            raise ValueError(f"the error of tree {tree.notation(system)} is NaN; errors must be numbers or inf")
    floor = reference(system).eps
    cands = [
        _Candidate(t, err, tree_cost(system, t, budget.kind), est.f_comp) for t, err, est in zip(trees, errs, estimates)
    ]

    # err_lqr on the spec's floor; a second-stage estimate as it is (a negative err_cl beats the clipped joint LQR)
    level = (lambda e: max(abs(e), floor)) if errors is None else (lambda e: e)

    def key(c: _Candidate):
        return (level(c.error) if math.isfinite(c.error) else math.inf, c.cost, c.f_comp, c.tree.notation(system))

    fits = sorted((c for c in cands if c.cost <= budget.limit), key=key)
    if not fits:
        cheapest = min(c.cost for c in cands)
        raise ValueError(
            f"impossible budget: {budget.kind} <= {budget.limit:.6g},"
            f" but the cheapest of the {len(cands)} trees needs {cheapest:.6g}"
        )
    return PickResult(
        budget,
        fits[0],
        fits[1] if len(fits) > 1 else None,
        min(cands, key=key),
        floor if errors is None else -math.inf,
        len(fits),
        len(cands),
    )
