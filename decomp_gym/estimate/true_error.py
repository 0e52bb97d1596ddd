"""The true value error of a decomposition: what ``err_lqr`` estimates, measured on the nonlinear system.

``err_lqr`` (docs/spec.md section 2) is the mean over ``state_bounds`` of ``V_delta - V*`` for the
linearised system without input limits. Here both values come from the DP on the full system's grid
(docs/spec.md section 4): ``V*`` is the value of the optimal (joint, undecomposed) policy from
``solve(system, InputTree.undecomposed(n, m))``, and ``V_delta`` the value of the decomposition's policy
acting on the whole system, by policy evaluation only, with the same backups, sweeps and tolerance
(:func:`~decomp_gym.synthesis.policy_evaluation.evaluate_policy`).

- :func:`true_value_error`: ``err_true = mean over state_bounds of (V_delta - V*)``, the quantity ``err_lqr``
  estimates, and ``relative = mean over state_bounds of (V_delta - V*) / V*``; the means are exact over the
  multilinear interpolants of the grid tables.
- :func:`closed_loop_true_error`: the same comparison in closed loop, ``(mean J_delta - mean J*) / mean J*``
  over seeded starts in ``state_bounds``, run in an env handed in (the MuJoCo env from the command line) or on
  the analytic model.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np

from ..closedloop.analytic import simulate
from ..closedloop.basins import sample_states
from ..closedloop.env_rollout import rollout
from ..closedloop.policies import SECONDS
from ..costs import start_box
from ..synthesis.policy import DecomposedPolicy
from ..synthesis.policy_evaluation import box_mean, evaluate_policy

__all__ = ["ClosedLoopTrueError", "TrueValueError", "closed_loop_true_error", "true_value_error"]


@dataclass(frozen=True)
class TrueValueError:
    """The true value error of one policy against the optimal policy, on the optimal policy's grid.

    Attributes
    ----------
    err_true : float
        ``mean over state_bounds of (V_delta - V*)``: the paper's value error (its eq. 1), the quantity
        ``err_lqr`` estimates. At least about ``-value_tol * max|V|``: no policy beats the optimal one.
    relative : float
        ``mean over state_bounds of (V_delta - V*) / V*`` (0 where ``V*`` is 0, at the goal node).
    mean_optimal : float
        ``mean over state_bounds of V*``.
    mean_value : float
        ``mean over state_bounds of V_delta``.
    sweeps : int
        Sweeps of the evaluation of ``V_delta``.
    residual : float
        Its last sweep's largest change relative to ``max|V|``.
    seconds : float
        Wall time of the evaluation.
    """

    err_true: float
    relative: float
    mean_optimal: float
    mean_value: float
    sweeps: int
    residual: float
    seconds: float

    def to_dict(self) -> dict:
        """A JSON-ready dict of the figures."""
        return asdict(self)


def _check_optimal(optimal) -> DecomposedPolicy:
    if not isinstance(optimal, DecomposedPolicy):
        raise TypeError(f"optimal must be a DecomposedPolicy (a joint solve), got {type(optimal).__name__}")
    if optimal.tree.is_decomposition or not optimal.complete:
        raise ValueError(
            "optimal must be the complete joint policy: solve(system, InputTree.undecomposed(n, m)) or 'solve SYSTEM joint'"
        )
    if optimal.settings.method != "semi_lagrangian":
        raise ValueError(
            f"optimal was solved by method={optimal.settings.method!r}; the true value error evaluates with the "
            "semi-Lagrangian solver's backups, so the optimal policy must be its solve"
        )
    return optimal


def true_value_error(policy, optimal: DecomposedPolicy, *, warm_start: bool = True) -> TrueValueError:
    """The true value error of ``policy`` against the optimal policy ``optimal``.

    Parameters
    ----------
    policy : DecomposedPolicy or callable
        A decomposition's policy (or any policy of the system, ``policy(x (b, n)) -> u (b, m)``, such as the
        joint LQR). It is read at the optimal policy's grid nodes and evaluated there.
    optimal : DecomposedPolicy
        The joint (undecomposed) policy of the same system, solved by the semi-Lagrangian solver; its value
        table is ``V*`` and its settings are the evaluation's.
    warm_start : bool
        Start the evaluation's sweeps from ``V*`` (fewer sweeps; the tolerance is the same either way).

    Returns
    -------
    TrueValueError

    Raises
    ------
    TypeError
        If ``optimal`` is not a :class:`DecomposedPolicy`.
    ValueError
        If ``optimal`` is not a complete semi-Lagrangian joint solve, or ``policy`` is for another system.
    """
    optimal = _check_optimal(optimal)
    system = optimal.system
    if isinstance(policy, DecomposedPolicy) and policy.system.name != system.name:
        raise ValueError(f"policy is for {policy.system.name!r}, the optimal policy for {system.name!r}")
    best = optimal.solutions[0]
    got = evaluate_policy(system, policy, optimal.settings, value=best.value if warm_start else None)
    if got.grid.shape != best.grid.shape:  # pragma: no cover - both grids come from the same settings
        raise ValueError(f"the evaluation's grid {got.grid.shape} is not the optimal policy's {best.grid.shape}")
    optimal_value = best.value
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(optimal_value > 0, (got.value - optimal_value) / optimal_value, 0.0)
    bounds = start_box(system)  # state_bounds where they overlap limits
    return TrueValueError(
        err_true=box_mean(got.grid, got.value - optimal_value, bounds),
        relative=box_mean(got.grid, ratio, bounds),
        mean_optimal=box_mean(got.grid, optimal_value, bounds),
        mean_value=box_mean(got.grid, got.value, bounds),
        sweeps=got.sweeps,
        residual=got.residual,
        seconds=got.seconds,
    )


@dataclass(frozen=True)
class ClosedLoopTrueError:
    """The closed-loop true value error: discounted costs from the same seeded starts, against the optimal policy.

    Attributes
    ----------
    err_true_cl : float
        ``(mean J_delta - mean J*) / mean J*``.
    cost, optimal_cost : float
        ``mean J_delta`` and ``mean J*`` over the starts (an env's charge for a run it ended early included).
    success_rate, optimal_success_rate : float
        Shares of runs that end within the goal tolerance.
    starts : int
    simulator : str
        ``"env"`` or ``"analytic"``.
    seconds : float
        Wall time of all the runs.
    """

    err_true_cl: float
    cost: float
    optimal_cost: float
    success_rate: float
    optimal_success_rate: float
    starts: int
    simulator: str
    seconds: float

    def to_dict(self) -> dict:
        """A JSON-ready dict of the figures."""
        return asdict(self)


def closed_loop_true_error(
    policy,
    optimal,
    system=None,
    *,
    env: Callable | None = None,
    starts: int = 30,
    seed: int = 0,
    seconds: float = SECONDS,
) -> ClosedLoopTrueError:
    """``(mean J_delta - mean J*) / mean J*`` of ``policy`` against ``optimal`` from the same seeded starts.

    Parameters
    ----------
    policy, optimal : callable
        Policies of the system (``DecomposedPolicy`` or any ``x -> u``); ``optimal`` is usually the joint solve.
    system : ControlProblem, optional
        By default ``optimal.system``.
    env : callable, optional
        A factory of the system's Gymnasium env (the closed loop runs there, one start at a time); without it the
        analytic model runs all starts at once (RK4 at the system's ``dt``, runs stopped where they leave
        ``limits``, as the envs stop them).
    starts : int
        Starts drawn uniformly from ``state_bounds`` clipped to ``limits``, seeded by ``seed``.
    seed : int
    seconds : float
        Horizon of every run.

    Raises
    ------
    ValueError
        On a non-positive ``starts`` or ``seconds``.
    """
    from .._validate import check_int, check_number

    check_int("starts", starts, minimum=1)
    check_number("seconds", seconds, minimum=0.0, open_minimum=True)
    system = system if system is not None else getattr(optimal, "system", None)
    if system is None:
        raise ValueError("pass the system: the optimal policy does not name one")
    x0 = sample_states(system, starts, np.random.default_rng(seed), "state_bounds")
    began = time.perf_counter()
    figures = []
    for pi in (policy, optimal):
        if env is None:
            run = simulate(pi, x0, system, seconds=seconds, record=False)
            figures.append((float(np.mean(run.costs)), float(np.mean(run.success))))
        else:
            runs = [rollout(pi, env, x, system, seconds=seconds) for x in x0]
            figures.append((float(np.mean([r.cost for r in runs])), float(np.mean([r.success for r in runs]))))
    (cost, rate), (best, best_rate) = figures
    return ClosedLoopTrueError(
        err_true_cl=(cost - best) / best,
        cost=cost,
        optimal_cost=best,
        success_rate=rate,
        optimal_success_rate=best_rate,
        starts=int(starts),
        simulator="analytic" if env is None else "env",
        seconds=time.perf_counter() - began,
    )
