"""The semi-Lagrangian solver's searches and schedules: the full search over every combination of levels, the
local search once the policy settles, the looser early evaluation, and the discounted cost quadrature.

Truth: brute-force minima over the candidates, an independent full improvement after the end, an exact
evaluation of the final policy, and the exact discounted integral of the stage cost along a linear flow.
"""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.linalg import expm
from test_true_error import pair

from decomp_gym.synthesis import Settings, solve
from decomp_gym.synthesis.semi_lagrangian import SemiLagrangianRun
from decomp_gym.synthesis.sl_backup import COORDINATE
from decomp_gym.tree import InputTree

JOINT = InputTree.undecomposed(2, 2)


def _run(system, **options) -> SemiLagrangianRun:
    settings = Settings.for_system(system, **options)
    return SemiLagrangianRun(system, JOINT.solve_order[0], [], settings, np.random.default_rng(0))


def _to_the_end(run: SemiLagrangianRun) -> SemiLagrangianRun:
    while not run.iterate():
        pass
    return run


@pytest.mark.parametrize("fused", [True, False])
def test_the_full_search_takes_the_best_combination_of_levels(fused):
    system = pair(11, 1.0)
    run = _run(system, improvement="grid", levels=5, refinements=0, search_margin=1e-12, fused=fused)
    run.evaluate()
    rows = slice(0, run.grid.size)
    points, base = run._chunk(rows)
    levels = [np.linspace(*system.lims[j], 5) for j in range(2)]
    combos = np.array(list(itertools.product(*levels)))  # (25, 2)
    candidates = np.concatenate([run.policy[:, None, :], np.broadcast_to(combos, (run.grid.size, 25, 2))], axis=1)
    q = run.q_values(points, base, candidates)  # the current action, then every combination
    run.improve(rows)
    chosen = run.q_values(points, base, run.policy[:, None, :])[:, 0]
    free = np.arange(run.grid.size) != run.goal
    assert np.allclose(chosen[free], q[free].min(axis=1), rtol=1e-12, atol=1e-14)
    # the coordinate search sees fewer candidates (5 + 5 here, not 25): never a lower one-step value
    coordinate = _run(system, levels=5, refinements=0, search_margin=1e-12, fused=fused)
    coordinate.evaluate()
    coordinate.improve(rows)
    q_coordinate = coordinate.q_values(points, base, coordinate.policy[:, None, :])[:, 0]
    assert np.all(chosen[free] <= q_coordinate[free] + 1e-12)


@pytest.mark.parametrize("fused", [True, False])
def test_a_local_search_ends_only_where_a_full_search_moves_nothing(fused):
    run = _to_the_end(_run(pair(41, 1.0), local_search=True, fused=fused))
    assert run.stable == 1 and run.iteration < run.settings.max_iter and run.local_searched > 0
    policy = run.policy.copy()
    change = max(run._improve(rows, run._margin(), COORDINATE) for rows in run.chunks())  # a full search
    assert change <= run.sl.policy_tol
    assert np.max(np.abs(run.policy - policy) / run.span) <= run.sl.policy_tol


def test_the_looser_early_evaluation_ends_where_the_exact_one_does():
    system = pair(21, 1.0)
    exact = solve(system, JOINT, seed=0).solutions[0]
    early = solve(system, JOINT, seed=0, early_value_tol=1e-2).solutions[0]
    assert early.converged and exact.converged and early.sweeps < exact.sweeps
    assert np.max(np.abs(early.value - exact.value)) <= 1e-4 * np.abs(exact.value).max()
    # and the final value is its policy's, to value_tol: one more exact evaluation moves it by no more
    run = _run(system, early_value_tol=1e-2)
    _to_the_end(run)
    first = run.value.copy()
    run.evaluate(run.sl.value_tol)
    assert run.tolerance() == run.sl.value_tol  # the last improvement moved nothing: the tolerance is exact again
    assert np.max(np.abs(run.value - first)) <= 1e3 * run.sl.value_tol * np.abs(first).max()


def test_the_discounted_cost_quadrature_is_second_order_in_the_step():
    # x' = a x + u with u held: the exact discounted cost of one step, by quadrature along the exact flow
    q, r, u = 2.0, 0.5, 0.3
    system = dataclasses.replace(pair(41, 0.0), Q=np.diag([q, 1.0]), R=np.diag([r, 1.0]))  # x2 and u2 stay 0
    rate = -np.log(system.gamma) / system.dt
    A = np.array([[0.5, 0.0], [0.0, -0.3]])
    x0 = np.array([0.8, 0.0])
    errors = {}
    for quadrature in ("discounted", "trapezoid"):
        run = _run(system, cost_quadrature=quadrature, courant=1e9)  # the step is h_max
        got = []
        for h in (0.2, 0.1, 0.05):
            run.settings = run.settings.replace(h_max=h)
            _, cost, _ = run.transition(x0[None, :], np.zeros((1, 2)), np.array([[[u, 0.0]]]))

            def stage(t, h=h):
                x = expm(A * t) @ x0 + np.linalg.solve(A, (expm(A * t) - np.eye(2)) @ np.array([u, 0.0]))
                return np.exp(-rate * t) * (q * x[0] ** 2 + r * u**2)

            got.append(abs(cost[0] - quad(stage, 0.0, h, epsabs=1e-14)[0]))
        errors[quadrature] = got
    d, t = errors["discounted"], errors["trapezoid"]
    assert d[0] / d[1] > 6 and d[1] / d[2] > 6, d  # local error O(h^3): the step halved, the error / 8
    assert 3 < t[1] / t[2] < 5, t  # the discount left out: O(h^2), / 4
    assert all(x < y for x, y in zip(d, t))
