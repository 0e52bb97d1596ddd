"""The closed-loop LQR estimate ``err_cl`` (docs/spec.md section 7): the decomposition's LQR gains on the nonlinear
model with the inputs clipped to ``lims``, against the joint LQR run the same way from the same starts.

Per tree, ``K_delta`` is the gain ``err_lqr`` builds (:func:`~decomp_gym.estimate.decomposed_gain`).
Every gain runs ``u = clip(u0 - K (x - x_d), lims)`` from the same seeded starts, uniform in
``state_bounds`` clipped to ``limits``, for ``seconds`` (4 s) with RK4 at the system's ``dt`` (or
``dt_multiple`` times it), all trees and starts in one batch (:func:`~decomp_gym.closedloop.linear.run_linear`).
``err_cl = (mean J_delta - mean J*) / mean J*``.

Runs that leave ``limits``
--------------------------
A run is never cut short at ``limits``: it goes on, and its cost is the real discounted cost of the
whole horizon. (Freezing it there, as the envs do, would stop its cost and make it look cheap; and
on the manipulator even the joint LQR leaves the +-1.5 rad/s rate box in 98% of the runs from
``state_bounds`` for about 0.2 s and comes back.) The share of runs that leave ``limits`` is reported.

Charged runs
------------
A run is *charged* when it diverges (a state stops being finite or leaves the divergence box,
``limits`` widened by :data:`DIVERGENCE_WIDTHS` times its width on each side; the run stops there) or
ends outside ``limits`` (it left and never came back). Its cost is its cost so far plus
``c_bound * W``, where ``W`` is the discounted length of the horizon and ``c_bound`` bounds the stage
cost over the divergence box and ``lims`` (``a'|Q|a + b'|R|b`` with ``a``, ``b`` the largest deviations
from ``x_d`` and ``u0``). Every run that is not charged costs at most ``c_bound * W``, so a charged
run always costs more than any run that is not. A tree with charged runs ranks behind every tree
without, and a tree whose gain does not exist (a sub-problem's CARE fails) ranks last; both carry
their reason.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from .._validate import check_int
from ..closedloop.basins import sample_states
from ..closedloop.linear import LinearRuns, compiled_rates, run_linear
from ..closedloop.policies import SECONDS, goal_tolerance
from ..systems.problem import ControlProblem
from ..tree import InputTree
from .lqr import decomposed_gain, reference

__all__ = [
    "CHUNK",
    "CL_TIME_MODEL",
    "DIVERGENCE_WIDTHS",
    "STARTS",
    "ClosedLoopEstimate",
    "cost_bound",
    "closed_loop_estimates",
    "draw_starts",
    "stop_box",
    "STATUSES",
    "json_figures",
    "projected_seconds",
]

#: Default number of starts.
STARTS = 64
#: Gains run in one batch (the trees of a long shortlist run in batches of this many, with progress between).
CHUNK = 64
#: Run-steps a second of :func:`~decomp_gym.closedloop.linear.run_linear` for :func:`projected_seconds`: the fused
#: kernel (about 2.5e6 measured on the biped at load, README) and the numpy path per step of a batch
#: (``numpy_step + numpy_row * rows``: 2 ms a step at 64 rows, 2.6 ms at 1,024, the basin's figures).
CL_TIME_MODEL = {"compiled": 1.5e6, "numpy_step": 2.0e-3, "numpy_row": 6.0e-7}
#: The divergence box is ``limits`` widened by this many widths on each side.
DIVERGENCE_WIDTHS = 3.0

#: Status of an estimate, best first: the order in which trees rank before their value.
STATUSES = ("ok", "charged", "no gain")


@dataclass(frozen=True)
class ClosedLoopEstimate:
    """The closed-loop LQR estimate of one tree.

    Attributes
    ----------
    err_cl : float
        ``(mean J_delta - mean J*) / mean J*``; ``inf`` when the tree has no gain.
    cost, joint_cost : float
        ``mean J_delta`` and ``mean J*`` over the starts (charged runs included).
    success_rate : float
        Share of runs that are not charged and end within the goal tolerance.
    left_limits : float
        Share of runs whose state left ``limits`` at some step.
    charged : float
        Share of charged runs (module docstring).
    status : str
        ``"ok"``, ``"charged"`` (some runs charged) or ``"no gain"``.
    reason : str or None
        Why the tree is not ``"ok"``.
    """

    err_cl: float
    cost: float
    joint_cost: float
    success_rate: float
    left_limits: float
    charged: float
    status: str = "ok"
    reason: str | None = None

    @property
    def value(self) -> float:
        """The estimate (``err_cl``), for the filter."""
        return self.err_cl

    def as_dict(self) -> dict:
        """JSON-ready figures; non-finite values as the strings ``"inf"``, ``"-inf"`` and ``"nan"``."""
        return json_figures(self)


def json_figures(estimate) -> dict:
    """The fields of a frozen estimate dataclass as JSON-ready values (non-finite floats as
    :func:`~decomp_gym.fileformat.json_value` writes them)."""
    from dataclasses import fields

    from ..fileformat import json_value

    return json_value({f.name: getattr(estimate, f.name) for f in fields(estimate)})


def projected_seconds(
    system: ControlProblem,
    trees: int,
    *,
    starts: int | np.ndarray = STARTS,
    seconds: float = SECONDS,
    dt_multiple: int = 1,
) -> float:
    """Projected seconds of :func:`closed_loop_estimates` for ``trees`` trees, by :data:`CL_TIME_MODEL`."""
    S = int(starts) if np.ndim(starts) == 0 else len(np.atleast_2d(starts))
    steps = seconds / (dt_multiple * system.dt)
    gains = trees + 1
    if compiled_rates(system) is not None:
        return gains * S * steps / CL_TIME_MODEL["compiled"]
    chunks = [min(CHUNK, gains - first) for first in range(0, gains, CHUNK)]
    return sum(steps * (CL_TIME_MODEL["numpy_step"] + CL_TIME_MODEL["numpy_row"] * c * S) for c in chunks)


def draw_starts(system: ControlProblem, count: int = STARTS, seed: int | np.random.Generator | None = 0) -> np.ndarray:
    """``count`` states uniform in ``state_bounds`` clipped to ``limits`` (the box where the two overlap), from a
    seeded generator: :func:`~decomp_gym.closedloop.sample_states` with ``bounds="state_bounds"``."""
    count = check_int("the number of starts", count, minimum=1, integral_float=True)
    return sample_states(system, count, seed, "state_bounds")


def stop_box(system: ControlProblem) -> np.ndarray:
    """The divergence box: ``limits`` widened by :data:`DIVERGENCE_WIDTHS` widths on each side."""
    width = system.limits[:, 1] - system.limits[:, 0]
    return np.column_stack(
        [system.limits[:, 0] - DIVERGENCE_WIDTHS * width, system.limits[:, 1] + DIVERGENCE_WIDTHS * width]
    )


def cost_bound(system: ControlProblem, box: np.ndarray | None = None) -> float:
    """An upper bound of the stage cost ``c(x, u)`` over ``box`` (the divergence box by default) and ``lims``."""
    box = stop_box(system) if box is None else np.asarray(box, dtype=float)
    a = np.max(np.abs(box - system.goal[:, None]), axis=1)
    b = np.max(np.abs(system.lims - system.u0[:, None]), axis=1)
    return float(a @ np.abs(system.Q) @ a + b @ np.abs(system.R) @ b)


def closed_loop_estimates(
    system: ControlProblem,
    trees: Sequence[InputTree],
    *,
    starts: int | np.ndarray = STARTS,
    seconds: float = SECONDS,
    seed: int = 0,
    dt_multiple: int = 1,
    tolerance=None,
    gains: Sequence[np.ndarray | None] | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> list[ClosedLoopEstimate]:
    """``err_cl`` of every tree, all trees and starts in one batch (module docstring).

    Parameters
    ----------
    system : ControlProblem
    trees : sequence of InputTree
    starts : int or array (S, n)
        How many seeded starts to draw (:func:`draw_starts`), or the starts themselves.
    seconds : float
        Horizon (docs/spec.md section 6: 4 s).
    seed : int
        Seed of the starts.
    dt_multiple : int
        RK4 step and control period in units of the system's ``dt`` (1: the system's ``dt``).
    tolerance : dict or array, optional
        Goal tolerance overrides (:func:`~decomp_gym.closedloop.goal_tolerance`).
    gains : sequence of arrays, optional
        ``K_delta`` per tree when already known (``None`` for a tree without one); computed otherwise.
    progress : callable, optional
        ``progress(done, total)`` after every :data:`CHUNK` gains run (``total``: the trees with a gain, plus the
        joint LQR's).
    """
    dt_multiple = check_int("dt_multiple", dt_multiple, minimum=1, integral_float=True)
    X0 = draw_starts(system, starts, seed) if np.ndim(starts) == 0 else np.atleast_2d(np.asarray(starts, dtype=float))
    if X0.shape[1:] != (system.n,):
        raise ValueError(f"starts must have shape (S, {system.n}), got {X0.shape}")
    trees = list(trees)
    if gains is None:
        gains = [decomposed_gain(system, tree) for tree in trees]
    elif len(gains) != len(trees):
        raise ValueError(f"got {len(gains)} gains for {len(trees)} trees")
    have = [i for i, K in enumerate(gains) if K is not None]
    joint = reference(system).K
    stack = np.stack([joint] + [np.asarray(gains[i], dtype=float) for i in have])
    box = stop_box(system)
    parts = []
    for first in range(0, len(stack), CHUNK):  # every run is independent: chunks give the same numbers
        parts.append(
            run_linear(
                system, stack[first : first + CHUNK], X0, seconds=seconds, dt=dt_multiple * system.dt, stop_box=box
            )
        )
        if progress is not None:
            progress(min(first + CHUNK, len(stack)), len(stack))
    runs = LinearRuns(
        *(np.concatenate([getattr(p, name) for p in parts]) for name in ("costs", "left", "stopped", "final_states")),
        parts[0].steps,
        parts[0].weight,
    )
    lo, hi = system.limits[:, 0], system.limits[:, 1]
    ends_out = ~np.all((runs.final_states >= lo) & (runs.final_states <= hi), axis=-1)
    charged = ~runs.completed | ends_out
    costs = runs.costs + charged * (cost_bound(system, box) * runs.weight)
    tol = goal_tolerance(system, tolerance)
    success = ~charged & np.all(np.abs(runs.final_states - system.goal) <= tol, axis=-1)
    left = runs.left | ~runs.completed
    J_star = float(np.mean(costs[0]))
    out: list[ClosedLoopEstimate | None] = [None] * len(trees)
    for row, i in enumerate(have, 1):
        mean = float(np.mean(costs[row]))
        share = float(np.mean(charged[row]))
        reason = None
        if share > 0:
            diverged = int(np.sum(~runs.completed[row]))
            count = int(np.sum(charged[row]))
            reason = f"{count} of {len(X0)} runs charged ({diverged} diverged, {count - diverged} ended outside limits)"
        out[i] = ClosedLoopEstimate(
            (mean - J_star) / J_star,
            mean,
            J_star,
            float(np.mean(success[row])),
            float(np.mean(left[row])),
            share,
            "charged" if share > 0 else "ok",
            reason,
        )
    for i, K in enumerate(gains):
        if K is None:
            out[i] = ClosedLoopEstimate(
                math.inf,
                math.inf,
                J_star,
                0.0,
                1.0,
                1.0,
                "no gain",
                "a sub-problem's Riccati equation has no stabilising solution",
            )
    return out
