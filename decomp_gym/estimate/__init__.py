"""Scores of decompositions: the LQR value-error estimate, the compute fraction and the fitness (docs/spec.md section 2).

- :mod:`~decomp_gym.estimate.lqr`: :func:`estimate` scores one tree the straightforward way, one scipy
  call per node and per tree. It is the reference and the benchmarks' baseline.
- :mod:`~decomp_gym.estimate.evaluator`: :class:`Evaluator` scores batches with caches; every search uses it.
- :mod:`~decomp_gym.estimate.scored`: :class:`ScoredTree`, the one record of a tree with its figures that
  every search and the exhaustive search return.
- :mod:`~decomp_gym.estimate.closed_loop` and :mod:`~decomp_gym.estimate.ddp`: the second-stage estimates of
  docs/spec.md section 7 (``err_cl``, ``err_ddp``), which see ``lims`` and the nonlinear model;
  :mod:`~decomp_gym.estimate.filter` re-ranks a shortlist by either.
- :mod:`~decomp_gym.estimate.true_error`: :func:`true_value_error`, the truth these estimate: a decomposition's
  DP policy evaluated on the full system's grid against the optimal (joint) DP policy.
"""

from .closed_loop import ClosedLoopEstimate, closed_loop_estimates, cost_bound, draw_starts
from .ddp import DdpEstimate, LocalPolicy, box_qp, ddp_estimates, solve_ddp
from .evaluator import Evaluator, Shape, tree_shape
from .filter import ESTIMATES, FilteredTree, FilterResult, rerank
from .lqr import (
    FLOOR_RELATIVE,
    Estimate,
    LqrReference,
    box_moments,
    combine,
    decomposed_gain,
    decomposed_value,
    err_lqr,
    estimate,
    f_comp,
    fitness,
    linearise_subtree,
    node_flops,
    reference,
)
from .picking import ComputeBudget, PickResult, dp_seconds, pick
from .scored import ScoredTree
from .true_error import ClosedLoopTrueError, TrueValueError, closed_loop_true_error, true_value_error

__all__ = [
    "ESTIMATES",
    "ComputeBudget",
    "DdpEstimate",
    "FilterResult",
    "FilteredTree",
    "LocalPolicy",
    "PickResult",
    "box_qp",
    "ddp_estimates",
    "dp_seconds",
    "pick",
    "rerank",
    "solve_ddp",
    "ClosedLoopEstimate",
    "closed_loop_estimates",
    "cost_bound",
    "draw_starts",
    "FLOOR_RELATIVE",
    "Estimate",
    "Evaluator",
    "LqrReference",
    "ScoredTree",
    "Shape",
    "box_moments",
    "combine",
    "decomposed_gain",
    "decomposed_value",
    "err_lqr",
    "estimate",
    "f_comp",
    "fitness",
    "linearise_subtree",
    "node_flops",
    "reference",
    "tree_shape",
    "ClosedLoopTrueError",
    "TrueValueError",
    "closed_loop_true_error",
    "true_value_error",
]
