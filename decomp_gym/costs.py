"""What leaving the allowed box costs: the control envs' reward and the closed-loop cost of a run that leaves.

Envs
----
With ``c(x, u) = (x-x_d)'Q(x-x_d) + (u-u0)'R(u-u0)`` (the spec's stage cost), each env pays

- ``r_k = -c(x_k, u_k) / c_ref`` per step, where ``c_ref`` (:func:`cost_scale`) is the mean of ``c(x, u0)``
  over starts uniform in ``state_bounds`` clipped to ``limits``: a step from a typical start pays about
  -1, a step near the goal almost 0, whatever the robot's units and ``dt``;
- on the step that ends the episode by leaving the allowed box, in addition
  ``c_max / c_ref * (H - k)`` (:func:`leaving_penalty`), where ``c_max`` (:func:`worst_stage_cost`) is the
  largest stage cost anywhere in the box with any input in ``lims``, ``H`` the episode length in steps and
  ``k`` the index of this step (0 for the first).

Staying inside would have cost at most ``c_max / c_ref`` on each of the ``H - k - 1`` steps left, so
leaving always returns less than staying, for every discount factor in ``(0, 1]``.

Closed-loop costs
-----------------
A run that leaves the box at step ``k`` of ``N`` (control period ``h``) is charged, on top of the discounted
cost it paid, the discounted cost of sitting at the worst state for the rest of the horizon
(:func:`terminal_charge`): ``c_max * h * sum_{j=k+1}^{N-1} gamma^(j h / dt)``. Any run that stays pays at most
that over the same steps, so a run that leaves never looks cheaper than one that stays.
"""

from __future__ import annotations

import itertools

import numpy as np

from .systems.problem import ControlProblem

__all__ = [
    "start_box",
    "cost_scale",
    "worst_stage_cost",
    "leaving_penalty",
    "discounted_leaving_charge",
    "terminal_charge",
]

#: Beyond this many entries the box corners are not enumerated; the bound ``lambda_max * |d|^2`` is used.
_MAX_CORNER_DIM = 16


def start_box(problem: ControlProblem) -> np.ndarray:
    """``state_bounds`` clipped to ``limits``, shape (n, 2): the box where the two overlap, where every start is drawn.

    Raises
    ------
    ValueError
        If they do not overlap in some state (naming them).
    """
    box = np.asarray(problem.state_bounds, dtype=np.float64)
    limits = np.asarray(problem.limits, dtype=np.float64)
    out = np.stack([np.maximum(box[:, 0], limits[:, 0]), np.minimum(box[:, 1], limits[:, 1])], axis=1)
    empty = np.flatnonzero(out[:, 0] > out[:, 1])
    if empty.size:
        raise ValueError(f"state_bounds and limits of {problem.name} do not overlap in states {empty.tolist()}")
    return out


def cost_scale(problem: ControlProblem) -> float:
    """``c_ref``: the mean of ``c(x, u0)`` for ``x`` uniform in :func:`start_box` (exact, not sampled).

    For independent uniform entries with means ``mu`` and variances ``s2``,
    ``E[(x-x_d)'Q(x-x_d)] = sum_i Q_ii s2_i + (mu-x_d)'Q(mu-x_d)``.
    """
    box = start_box(problem)
    mu = box.mean(axis=1) - problem.goal
    s2 = (box[:, 1] - box[:, 0]) ** 2 / 12.0
    value = float(np.diag(problem.Q) @ s2 + mu @ problem.Q @ mu)
    if not value > 0:
        raise ValueError(f"the stage cost of {problem.name} is zero on its whole start box; no scale to normalise by")
    return value


def _box_max(M: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    """Max of ``d'M d`` over the box ``lo <= d <= hi`` (``M`` PSD: a convex function peaks at a corner)."""
    n = len(lo)
    if n == 0:
        return 0.0
    if np.count_nonzero(M - np.diag(np.diag(M))) == 0:  # diagonal: entry by entry
        return float(np.diag(M) @ np.maximum(lo**2, hi**2))
    if n > _MAX_CORNER_DIM:
        return float(np.linalg.eigvalsh(M)[-1] * np.sum(np.maximum(lo**2, hi**2)))
    corners = np.array(list(itertools.product(*zip(lo, hi))))
    return float(np.max(np.einsum("ki,ij,kj->k", corners, M, corners)))


def worst_stage_cost(problem: ControlProblem, region=None) -> float:
    """``c_max``: the largest ``c(x, u)`` over ``x`` in ``region`` (default ``limits``) and ``u`` in ``lims``.

    Exact (a corner of the box) for diagonal or small ``Q``, ``R``; an upper bound otherwise.
    """
    region = np.asarray(problem.limits if region is None else region, dtype=np.float64)
    lims = np.asarray(problem.lims, dtype=np.float64)
    x_part = _box_max(problem.Q, region[:, 0] - problem.goal, region[:, 1] - problem.goal)
    u_part = _box_max(problem.R, lims[:, 0] - problem.u0, lims[:, 1] - problem.u0)
    return x_part + u_part


def leaving_penalty(worst: float, horizon: int, step: int) -> float:
    """``worst * (horizon - step)``, at least ``worst``: the extra charge for leaving on step ``step`` (0-based)."""
    return worst * max(horizon - step, 1)


def discounted_leaving_charge(worst: float, discount: float) -> float:
    """``worst / (1 - discount)``: a one-off charge for leaving, the discounted cost of paying ``worst`` for ever.

    ``worst`` is the largest reward loss of one step. A learner whose discount per step is at most
    ``discount`` values any stay at no less than ``-worst * discount / (1 - discount)`` from the next step on,
    more than this charge, so staying returns more than leaving; unlike :func:`leaving_penalty` the charge
    does not depend on the time left, which the observation does not show.

    Raises
    ------
    ValueError
        If ``discount`` is not in (0, 1).
    """
    if not 0.0 < discount < 1.0:
        raise ValueError(f"discount must be in (0, 1), got {discount!r}")
    return float(worst) / (1.0 - float(discount))


def terminal_charge(system: ControlProblem, h: float, paid_steps, total_steps: int, region=None) -> np.ndarray:
    """The closed-loop charge for leaving after ``paid_steps`` of ``total_steps`` control steps of length ``h``.

    ``c_max * h * sum_{j=paid_steps}^{total_steps-1} gamma^(j h / dt)`` (0 when nothing is left), with
    ``c_max`` = :func:`worst_stage_cost` over ``region`` (default ``limits``). ``paid_steps`` may be an array.
    """
    paid = np.asarray(paid_steps, dtype=np.float64)
    left = np.maximum(total_steps - paid, 0.0)
    decay = system.gamma ** (h / system.dt)
    if decay == 1.0:
        series = left
    else:
        series = decay**paid * (1.0 - decay**left) / (1.0 - decay)
    return worst_stage_cost(system, region) * h * series
