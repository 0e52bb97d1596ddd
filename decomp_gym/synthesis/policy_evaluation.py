"""Policy evaluation of any policy of a system on the full system's grid, by the semi-Lagrangian backups.

A decomposition's policy acts on the whole system: every state moves and every input comes from the
policy. Its value there, ``V_delta``, is what the true value error compares with the optimal (joint)
policy's value ``V*`` (docs/spec.md section 2's ``err_lqr`` is its linear-quadratic estimate). The
evaluation is the solver's own (docs/spec.md section 4): the same backups (step, cost quadrature, boundary),
the same sweeps and the same tolerance as the joint solve whose settings it is given, so that evaluating the
optimal policy itself gives back ``V*`` to that tolerance.

:func:`box_mean` averages a grid table over a box exactly: the mean of its multilinear interpolant.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ..systems.problem import ControlProblem
from ..tree import InputTree
from .grid import Grid
from .semi_lagrangian import SemiLagrangianRun

if TYPE_CHECKING:
    from .settings import Settings

__all__ = ["PolicyValue", "box_mean", "evaluate_policy", "grid_actions"]


@dataclass(frozen=True, eq=False)
class PolicyValue:
    """The value of a policy on a system's full grid.

    Attributes
    ----------
    grid : Grid
        The grid over every state (``max_node_points`` may have coarsened it, as for the joint solve).
    value : ndarray, shape (G,)
        The policy's value at each grid node (0 at the node nearest the goal, as in the solver).
    actions : ndarray, shape (G, m)
        The policy's inputs at the grid nodes, clipped to ``lims``.
    sweeps : int
        Sweeps the evaluation ran.
    residual : float
        Its last sweep's largest change relative to ``max|V|``.
    seconds : float
        Wall time of the evaluation, stencils included.
    """

    grid: Grid
    value: np.ndarray
    actions: np.ndarray
    sweeps: int
    residual: float
    seconds: float


def grid_actions(policy, system: ControlProblem, grid: Grid, chunk: int = 1 << 16) -> np.ndarray:
    """The inputs of ``policy`` at every node of ``grid`` (over all of ``system``'s states), clipped to ``lims``.

    A :class:`~.policy.DecomposedPolicy` is read node by node: where a node's grid has the same axes as
    ``grid`` along its states (the solver's grids coincide), its table is read at each grid node's
    projection, exactly; elsewhere by interpolation. Any other policy is called on chunks of ``chunk``
    states of shape ``(b, n)`` and must return ``(b, m)``.

    Raises
    ------
    ValueError
        If ``grid`` does not cover every state, the policy is incomplete, or its inputs are not finite.
    """
    if grid.dims != tuple(range(system.n)):
        raise ValueError(f"a full grid covers all {system.n} states, this one covers {list(grid.dims)}")
    out = np.empty((grid.size, system.m))
    solutions = getattr(policy, "solutions", None)
    if solutions is not None and getattr(policy, "complete", False):
        for sol in solutions:
            pos = list(sol.grid.dims)
            if np.array_equal(sol.grid.num_points, grid.num_points[pos]):
                out[:, list(sol.inputs)] = sol.policy[grid.project(sol.grid.dims)]
            else:
                for start in range(0, grid.size, chunk):
                    rows = np.arange(start, min(grid.size, start + chunk))
                    out[rows[:, None], list(sol.inputs)] = sol.actions(_points(grid, rows))
    elif solutions is not None:
        raise ValueError("the policy is incomplete (an interrupted solve); it cannot be evaluated")
    elif callable(policy):
        for start in range(0, grid.size, chunk):
            rows = np.arange(start, min(grid.size, start + chunk))
            out[rows] = np.asarray(policy(_points(grid, rows)), dtype=float).reshape(len(rows), system.m)
    else:
        raise TypeError(f"policy must be a DecomposedPolicy or a callable, got {type(policy).__name__}")
    if not np.all(np.isfinite(out)):
        raise ValueError("the policy's inputs are not finite at every grid node")
    return np.clip(out, system.lims[:, 0], system.lims[:, 1])


def _points(grid: Grid, rows: np.ndarray) -> np.ndarray:
    sub = (rows[:, None] // grid.strides) % grid.num_points
    return grid.lower + sub * grid.spacing


def evaluate_policy(
    system: ControlProblem,
    policy: Callable | object,
    settings: Settings,
    *,
    value: np.ndarray | None = None,
) -> PolicyValue:
    """The value of ``policy`` on ``system``'s full grid: the semi-Lagrangian backups and sweeps of ``settings``.

    Parameters
    ----------
    system : ControlProblem
    policy : DecomposedPolicy or callable
        Any policy of the whole system (:func:`grid_actions` reads it at the grid nodes).
    settings : Settings
        A semi-Lagrangian solver's settings: the grid (``num_points``, ``max_node_points``), the backups and
        the evaluation's tolerance (``value_tol``); pass the joint solve's to compare with its value.
    value : ndarray, shape (G,), optional
        Where the sweeps start (for example the optimal policy's value, which is near); by default 0.

    Returns
    -------
    PolicyValue

    Raises
    ------
    ValueError
        If ``settings`` are not the semi-Lagrangian solver's, or the policy cannot be read on the grid.
    InsufficientMemory
        If the full grid's tables would not fit (``settings.max_memory``, else the memory available).
    """
    if settings.method != "semi_lagrangian":
        raise ValueError(
            f"a policy is evaluated by the semi-Lagrangian solver's backups, not method={settings.method!r}"
        )
    start = time.perf_counter()
    settings.check(system)
    node = InputTree.undecomposed(system.n, system.m).nodes[0]
    grid = Grid.for_node(system.limits, settings, node.subtree_states)
    actions = grid_actions(policy, system, grid)
    run = SemiLagrangianRun(system, node, [], settings, np.random.default_rng(0), policy=actions, value=value)
    run.evaluate()
    return PolicyValue(
        run.grid,
        np.asarray(run.value, dtype=np.float64),
        run.policy.copy(),
        run.total_sweeps,
        run.value_residual,
        time.perf_counter() - start,
    )


def box_mean(grid: Grid, table: np.ndarray, bounds: np.ndarray) -> float:
    """The mean over the box ``bounds`` (``(d, 2)``, inside the grid) of the multilinear interpolant of ``table``.

    Exact: the interpolant is a sum of products of one-dimensional hat functions, so its integral over a box
    is the table contracted, axis by axis, with each node's share of the hat's integral over the box's side.

    Raises
    ------
    ValueError
        If the box is empty or leaves the grid, or ``table`` has the wrong size.
    """
    bounds = np.asarray(bounds, dtype=float).reshape(grid.ndim, 2)
    table = np.asarray(table, dtype=float)
    if table.size != grid.size:
        raise ValueError(f"table must have {grid.size} entries (one per grid node), got {table.size}")
    lo, hi = bounds[:, 0], bounds[:, 1]
    span = grid.upper - grid.lower
    if np.any(lo >= hi) or np.any(lo < grid.lower - 1e-12 * span) or np.any(hi > grid.upper + 1e-12 * span):
        raise ValueError(f"the box {bounds.tolist()} must be non-empty and inside the grid's box")
    out = table.reshape(grid.shape)
    for k in range(grid.ndim - 1, -1, -1):
        out = out @ _hat_shares(
            grid.num_points[k], (lo[k] - grid.lower[k]) / grid.spacing[k], (hi[k] - grid.lower[k]) / grid.spacing[k]
        )
    return float(out)


def _hat_shares(points: int, a: float, b: float) -> np.ndarray:
    """Each node's share of the mean over ``[a, b]`` (in cell units from the first node) of the hat functions."""

    def antiderivative(s: np.ndarray) -> np.ndarray:
        s = np.clip(s, -1.0, 1.0)
        return np.where(s <= 0, 0.5 * (s + 1) ** 2, 1 - 0.5 * (1 - s) ** 2)

    nodes = np.arange(points, dtype=float)
    return (antiderivative(b - nodes) - antiderivative(a - nodes)) / (b - a)
