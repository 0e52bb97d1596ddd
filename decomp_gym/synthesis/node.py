"""What both solvers share about one node of an input-tree (docs/spec.md section 4).

- :class:`NodeSolution`: a solved node's tables (policy and value on its grid) and its statistics;
- :func:`descendant_inputs`: the inputs a node reads from its solved descendants, checked, and
  :func:`solved_descendants`, those descendants' solutions as a walk of the tree has them;
- :class:`NodeRunBase`: the checked arguments, counters and final record of one node's run, which the
  paper scheme's :class:`~.paper_scheme.NodeRun` and the semi-Lagrangian
  :class:`~.semi_lagrangian.SemiLagrangianRun` build on.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ..systems.problem import ControlProblem
from ..tree import Node
from .grid import Grid

if TYPE_CHECKING:  # the settings call these modules' runs, so they are named for the annotations only
    from .settings import Settings

__all__ = ["NodeRunBase", "NodeSolution", "descendant_inputs", "solved_descendants"]


@dataclass(frozen=True, eq=False)
class NodeSolution:
    """The solved tables of one node.

    Attributes
    ----------
    inputs : tuple of int
        ``U_v``, sorted; column ``j`` of ``policy`` is input ``inputs[j]``.
    grid : Grid
        The grid over ``X^_v`` (``grid.dims``).
    policy : ndarray, shape (G, k)
        One table per input of the node, in physical units, within ``lims``.
    value : ndarray, shape (G,)
        The value of the subsystem's policy at each grid node.
    iterations : int
        Policy iterations run.
    sweeps : int
        Bellman sweeps run, over all evaluations.
    converged : bool
        Whether the node met its convergence rule before ``max_iter`` (paper scheme: the
        policy-change rule; semi-Lagrangian: a stable policy and an evaluation within ``value_tol``).
    seconds : float
        Wall time of the node's solve.
    policy_change : float
        The last improvement's largest input change, as a fraction of the input's range.
    value_residual : float
        The last evaluation's last sweep change: relative to ``max|V|`` (semi-Lagrangian), absolute
        (paper scheme). NaN when unknown (files written before these were recorded).
    improvements : float
        Semi-Lagrangian: the improvements' work in whole-grid searches (grid nodes searched over every
        improvement, divided by the grid size): ``iterations`` without ``lazy_search``, fewer with it. NaN for the
        paper scheme and files written before it was recorded.
    """

    inputs: tuple[int, ...]
    grid: Grid
    policy: np.ndarray
    value: np.ndarray
    iterations: int
    sweeps: int
    converged: bool
    seconds: float
    policy_change: float = float("nan")
    value_residual: float = float("nan")
    improvements: float = float("nan")

    @property
    def states(self) -> tuple[int, ...]:
        """``X^_v``: the states the node's tables are defined over."""
        return self.grid.dims

    def actions(self, x: np.ndarray) -> np.ndarray:
        """The node's inputs at full states ``x (..., n)`` by multilinear interpolation (not clipped)."""
        x = np.asarray(x, dtype=float)
        return self.grid.interpolate(self.policy, x[..., list(self.grid.dims)])


def descendant_inputs(node: Node, descendants: Sequence[NodeSolution]) -> list[int]:
    """The inputs of ``node``'s strict descendants, sorted; checks that ``descendants`` solve exactly those.

    Raises
    ------
    ValueError
        If the solved tables cover other inputs than the descendants' (a missing or extra solution).
    """
    below = sorted(set(node.subtree_inputs) - set(node.inputs))
    covered = sorted(j for sol in descendants for j in sol.inputs)
    if covered != below:
        raise ValueError(
            f"node with inputs {list(node.inputs)} needs solved tables for its descendants' inputs {below}, "
            f"got {covered}"
        )
    return below


def solved_descendants(node: Node, done: dict[int, NodeSolution]) -> list[NodeSolution]:
    """The solutions of ``node``'s strict descendants from ``done`` (``id(node)`` -> solution), child-first."""
    return [done[id(d)] for d in node.postorder() if d is not node]


class NodeRunBase:
    """What the node runs of both solvers share: their checked arguments, the counters of the iteration and the
    :class:`NodeSolution` they end with.

    :class:`NodeRun` (docs/spec.md section 4's scheme) and :class:`~.semi_lagrangian.SemiLagrangianRun` (the default
    solver) call it first; each then builds its own grid, tables and stencils.

    Parameters
    ----------
    system : ControlProblem
    node : Node
    settings : Settings
        Checked against ``system`` (:meth:`Settings.check`).
    rng : numpy.random.Generator
        The node's own stream.
    """

    def __init__(self, system: ControlProblem, node: Node, settings: Settings, rng: np.random.Generator) -> None:
        settings.check(system)
        self.system, self.node, self.settings, self.rng = system, node, settings, rng
        self.iteration = 0
        self.stable = 0
        self.total_sweeps = 0
        self.converged = False
        self.done = False

    def _solution(self, value_residual: float, improvements: float = float("nan")) -> NodeSolution:
        """The :class:`NodeSolution` of the run's ``grid``, ``policy`` and ``value`` and of its counters."""
        return NodeSolution(
            inputs=tuple(self.node.inputs),
            grid=self.grid,
            policy=self.policy,
            value=np.asarray(self.value, dtype=np.float64),
            iterations=self.iteration,
            sweeps=self.total_sweeps,
            converged=self.converged,
            seconds=self.seconds,
            policy_change=float(self.policy_change),
            value_residual=float(value_residual),
            improvements=float(improvements),
        )
