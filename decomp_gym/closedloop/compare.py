"""Closed-loop value comparisons: discounted costs of several policies from the same initial states."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from ..systems.problem import ControlProblem
from .analytic import simulate
from .basins import sample_states
from .policies import SECONDS, Policy

__all__ = ["ValueComparison", "compare_values"]


@dataclass(frozen=True)
class ValueComparison:
    """Closed-loop discounted costs of several policies from the same initial states.

    Attributes
    ----------
    mean_cost : dict
        Label -> mean discounted cost over the initial states.
    success_rate : dict
        Label -> share of successful runs.
    value_error : dict
        Label -> mean cost minus the reference's mean cost (``reference`` itself has 0).
    reference : str
        The label the errors are measured against: the joint policy where one exists, otherwise the
        policy with the lowest mean cost.
    samples : int
    left_limits : dict
        Label -> share of runs that were outside ``limits`` at some step (they run on; a diverging run
        pays its own cost, and one whose state stops being finite is charged as in :func:`simulate`).
    """

    mean_cost: dict
    success_rate: dict
    value_error: dict
    reference: str
    samples: int = 0
    costs: dict = field(default_factory=dict, repr=False)
    left_limits: dict = field(default_factory=dict)


def compare_values(
    policies: Mapping[str, Policy],
    system: ControlProblem,
    *,
    reference: str | None = None,
    samples: int = 100,
    seed: int | None = 0,
    seconds: float = SECONDS,
) -> ValueComparison:
    """Closed-loop value error: mean discounted cost over starts uniform in ``state_bounds`` clipped to ``limits``.

    Runs continue outside ``limits`` (``stop_outside_limits=False``) so a diverging policy is charged
    for its divergence rather than for a truncated run.

    Parameters
    ----------
    policies : dict
        Label -> policy.
    system : ControlProblem
    reference : str, optional
        The label of the joint policy; without it, the cheapest policy is the reference
        (comparison across decompositions).
    """
    if not policies:
        raise ValueError("compare_values needs at least one policy")
    if reference is not None and reference not in policies:
        raise ValueError(f"reference {reference!r} is not among the policies {list(policies)}")
    X = sample_states(system, samples, seed, "state_bounds")
    costs, rates, left = {}, {}, {}
    for label, policy in policies.items():
        run = simulate(policy, X, system, seconds=seconds, stop_outside_limits=False, record=False)
        costs[label] = run.costs
        rates[label] = float(np.mean(run.success))
        left[label] = float(np.mean(run.left_limits))
    means = {label: float(np.mean(c)) for label, c in costs.items()}
    ref = reference if reference is not None else min(means, key=means.get)
    errors = {label: means[label] - means[ref] for label in means}
    return ValueComparison(means, rates, errors, ref, int(samples), costs, left)
