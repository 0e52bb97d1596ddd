"""Pick a decomposition from a Pareto front (or any shortlist) under a compute budget.

The pick is the tree of lowest error among those within the budget. Errors are compared on the
numerical floor ``eps = 1e-12 Vbar*`` of SPEC section 2 (``max(|err|, eps)``), so exact
decompositions tie (second-stage estimates given as ``errors`` are compared as they are), and ties go
to the cheaper tree by the budget's own measure, then by ``F_comp``.

Budgets
-------
- ``params``: policy parameters, ``sum_v |U_v| prod num_points[X^_v]`` (SPEC section 2.6).
- ``node_states``: the largest sub-problem, ``max_v |X^_v|``.
- ``dp_seconds``: DP time predicted by :data:`DP_TIME_MODEL`, a model of the semi-Lagrangian solver
  (the default of :func:`decomp_gym.synthesis.solve`) fitted to ``benchmarks/synthesis.py`` runs.

The DP time model
-----------------
``seconds(tree) = c_solve + sum_v (c_node + c_point * G_v)``, with ``G_v = prod num_points[X^_v]``
the node's grid points on the system's grid. The solver's nodes converge in 5-35 iterations whatever
their size, each a few Gauss-Seidel sweeps and one improvement over every grid point, so a node's
time grows with its grid; ``c_solve`` is the once-per-solve cost (loading the compiled kernels, which
lands in the first node's time) and ``c_node`` a node's fixed cost. :func:`fit_dp_time_model` fits
the three (non-negative, least squares on the log-ratios of predicted to measured times) to the per-node wall times of
``benchmarks/synthesis.py --no-paper --json FILE`` (the ``nodes`` rows of its ``semi_lagrangian`` runs).

Fit: ``benchmarks/dp_time_model.json``, wall seconds on one core of the shared 2-core machine at
load 4-9 (December 2026): the biped GA and MCTS trees and the manipulator GA tree
(``benchmarks/synthesis.py --cases biped-ga biped-mcts manipulator-ga --no-paper``), the
manipulator MCTS tree (two 4-D nodes of 48,841 points, 33-35 s each) and issue 13's quadcopter
Pareto run (``--set max_node_points=400000 h_max=0.05``: an 8-D node of 390,625 points in 318 s, a
5-D node of 26,411 in 34 s). Result: ``c_solve = 1.72 s``, ``c_node = 0`` (the
data need none beside ``c_solve``), ``c_point = 6.22e-4 s`` per grid point. Predicted over measured node
times: 0.76-0.98 on the 4-D and 8-D nodes, 0.48 on the quadcopter's 5-D node, 0.75-1.3 on the 2-D ones
(3x high on one 0.25 s node). It predicts the paper's manipulator MCTS tree at 62 s and the
quadcopter's Pareto tree on SPEC's grid (a 14.2 M-point node) at 8,900 s. Wall time on a loaded
shared machine, and iteration counts vary, so it is a budget, not a promise.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..systems.problem import ControlProblem
from ..tree import InputTree
from .evaluator import Evaluator
from .lqr import reference

__all__ = ["BUDGETS", "DP_TIME_MODEL", "Budget", "PickResult", "dp_seconds", "fit_dp_time_model", "pick", "tree_cost"]

#: The budget measures by name.
BUDGETS = ("params", "dp_seconds", "node_states")

#: DP time model ``c_solve + sum_v (c_node + c_point * G_v)`` of the semi-Lagrangian solver (module docstring),
#: fitted by :func:`fit_dp_time_model` to ``benchmarks/dp_time_model.json``.
DP_TIME_MODEL: dict[str, float] = {"c_solve": 1.72, "c_node": 0.0, "c_point": 6.22e-4}


def _grid_points(system: ControlProblem, states) -> float:
    return float(np.prod([system.num_points[i] for i in states], dtype=float))


def dp_seconds(system: ControlProblem, tree: InputTree, model: dict[str, float] | None = None) -> float:
    """Predicted DP seconds of ``tree`` by :data:`DP_TIME_MODEL` (or ``model``), on the system's grid."""
    model = DP_TIME_MODEL if model is None else model
    nodes = sum(model["c_node"] + model["c_point"] * _grid_points(system, node.subtree_states) for node in tree.nodes)
    return model["c_solve"] + nodes


def fit_dp_time_model(benchmark: dict) -> dict[str, float]:
    """Fit :data:`DP_TIME_MODEL`'s ``c_solve``, ``c_node`` and ``c_point`` to ``benchmarks/synthesis.py`` output.

    Parameters
    ----------
    benchmark : dict
        ``{case: {"semi_lagrangian": {label: run}}}`` as ``benchmarks/synthesis.py --no-paper --json``
        writes it, or ``{case: {"semi_lagrangian": run}}``; each run's ``nodes`` rows (in solve order)
        give ``seconds`` and ``grid_points``. Runs with an ``"error"`` are skipped.

    Returns
    -------
    dict
        The non-negative coefficients that minimise the squared log-ratios of predicted to measured
        node times (factor errors, so small and large nodes count alike); node ``v`` is predicted as
        ``[v is its solve's first node] c_solve + c_node + c_point G_v``.

    Raises
    ------
    ValueError
        If there are fewer than three node rows.
    """
    from scipy.optimize import least_squares

    rows, seconds = [], []
    for case in benchmark.values():
        runs = case.get("semi_lagrangian", {})
        runs = [runs] if "nodes" in runs else list(runs.values())
        for run in runs:
            if "error" in run:
                continue
            for i, node in enumerate(run["nodes"]):
                rows.append((1.0 if i == 0 else 0.0, 1.0, float(node["grid_points"])))
                seconds.append(float(node["seconds"]))
    if len(rows) < 3:
        raise ValueError(f"fitting the DP time model needs at least 3 node rows, got {len(rows)}")
    A, t = np.array(rows), np.array(seconds)
    if not np.all(t > 0):
        raise ValueError("every node time must be positive to fit the DP time model")

    def log_ratio(p):
        return np.log(A @ np.exp(p)) - np.log(t)

    # positive coefficients through logs; a coefficient the data do not need tends to 0 (exp(-inf))
    start = np.log([max(np.min(t), 1e-6), max(np.min(t), 1e-6) / 10, np.median(t / A[:, 2])])
    coef = np.exp(least_squares(log_ratio, start, xtol=1e-12, ftol=1e-12).x)
    return {"c_solve": float(coef[0]), "c_node": float(coef[1]), "c_point": float(coef[2])}


@dataclass(frozen=True)
class Budget:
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
            "error": self.error if math.isfinite(self.error) else "inf",
            kind: self.cost,
            "f_comp": self.f_comp,
        }


@dataclass(frozen=True)
class PickResult:
    """The pick, the runner-up and the reason.

    Attributes
    ----------
    budget : Budget
    chosen, runner_up : candidate or None
        Tree, error, cost under the budget's measure, ``F_comp``.
    best_overall : candidate
        The lowest-error tree of the whole front (it may lie outside the budget).
    floor : float
        The error floor ``eps``.
    within : int
        How many trees fit the budget.
    """

    budget: Budget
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
        lines = [
            f"budget: {kind} <= {limit:.6g}; {self.within} of {self.total} trees fit",
            f"pick:      {self.chosen.tree.notation(names)}",
            f"           error {self.chosen.error:.4g}, {kind} {self.chosen.cost:.6g}, F_comp {self.chosen.f_comp:.4g}",
        ]
        if self.runner_up is not None:
            lines += [
                f"runner-up: {self.runner_up.tree.notation(names)}",
                f"           error {self.runner_up.error:.4g}, {kind} {self.runner_up.cost:.6g},"
                f" F_comp {self.runner_up.f_comp:.4g}",
            ]
        lines.append(f"why: {self.reason()}")
        if self.best_overall.tree != self.chosen.tree and max(self.best_overall.error, self.floor) < max(
            self.chosen.error, self.floor
        ):
            lines.append(
                f"the front's lowest error, {self.best_overall.error:.4g}, needs {kind}"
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
    system: ControlProblem, trees: Sequence[InputTree], budget: Budget, errors: Sequence[float] | None = None
) -> PickResult:
    """The lowest-error tree of ``trees`` within ``budget`` (module docstring).

    Parameters
    ----------
    system : ControlProblem
    trees : sequence of InputTree
    budget : Budget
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

    # err_lqr on SPEC's floor; a second-stage estimate as it is (a negative err_cl beats the clipped joint LQR)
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
