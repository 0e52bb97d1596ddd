"""Tests of the compiled quadcopter rates, the fused linear-feedback runner and the closed-loop LQR estimate."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg
from conftest import double_integrator_matrices, double_integrators, rk4_linear_map

from decomp_gym.closedloop import lqr_policy, simulate
from decomp_gym.closedloop.linear import compiled_rates, run_linear
from decomp_gym.estimate import closed_loop_estimates, cost_bound, decomposed_gain, draw_starts, reference
from decomp_gym.estimate.closed_loop import stop_box
from decomp_gym.report.paper import PAPER_TREES
from decomp_gym.systems import get_system
from decomp_gym.systems.biped_kernel import biped_rates
from decomp_gym.systems.biped_model import PARAMETERS as BIPED
from decomp_gym.systems.biped_model import biped_dynamics
from decomp_gym.systems.quadcopter_model import PARAMETERS, quadcopter_dynamics
from decomp_gym.tree import parse_tree


def test_compiled_quadcopter_matches_the_numpy_reference():
    system = get_system("quadcopter")
    rng = np.random.default_rng(3)
    wide = system.limits * 1.5
    x = rng.uniform(wide[:, 0], wide[:, 1], size=(5000, 10))
    u = rng.uniform(system.lims[:, 0] * 1.5, system.lims[:, 1] * 1.5, size=(5000, 4))
    ref = quadcopter_dynamics(x, u, **PARAMETERS)
    got = system.f(x, u)
    assert np.max(np.abs(got - ref) / (1 + np.abs(ref))) < 1e-12
    # broadcasting and one sample, as the numpy reference does them
    assert np.allclose(system.f(x[:3], u[0]), quadcopter_dynamics(x[:3], u[0], **PARAMETERS), rtol=1e-12, atol=1e-12)
    assert system.f(x[0], u[0]).shape == (10,)
    # the complex step still goes through the numpy reference: exact Jacobians
    z = x[0] + 1e-30j * np.eye(10)
    assert np.array_equal(system.f(z, u[0]), quadcopter_dynamics(z, u[0], **PARAMETERS))


def test_compiled_biped_matches_the_numpy_reference():
    system = get_system("biped")
    rng = np.random.default_rng(4)
    # a box wide enough that either leg loses contact (l > l0) in part of the samples
    x = rng.uniform([0.8, 1.3, -1, -1, -0.6, -3], [1.3, 2.4, 1, 1, 0.6, 3], size=(4000, 6))
    u = rng.uniform(system.lims[:, 0], system.lims[:, 1], size=(4000, 4))
    kind, params = system.dynamics.compiled()
    out = np.empty((6, len(x)))
    biped_rates(np.ascontiguousarray(x.T), np.ascontiguousarray(u.T), params, out)
    ref = biped_dynamics(x, u, **BIPED)
    l_l = np.hypot(x[:, 0] * np.cos(x[:, 1]) + BIPED["df"], x[:, 0] * np.sin(x[:, 1]))
    assert kind == "biped" and 0.1 < np.mean((x[:, 0] > BIPED["l0"]) | (l_l > BIPED["l0"])) < 0.9
    assert np.max(np.abs(out.T - ref) / (1 + np.abs(ref))) < 1e-12
    assert np.array_equal(system.f(x, u), ref)  # the numpy path is still the system's f


@pytest.mark.parametrize("name", ["manipulator3", "quadcopter", "biped"])
def test_fused_runner_matches_the_numpy_runner_and_simulate(name):
    system = get_system(name)
    assert compiled_rates(system) is not None
    lqr = lqr_policy(system)
    K = lqr.K
    X0 = draw_starts(system, 70, 1)  # more than one block, a padded last one
    gains = np.stack([K, 0.3 * K, np.zeros_like(K)])  # the last ones diverge or leave the limits
    seconds = 0.3
    fused = run_linear(system, gains, X0, seconds=seconds, stop_box=system.limits)
    plain = run_linear(system, gains, X0, seconds=seconds, stop_box=system.limits, compiled=False)
    assert np.array_equal(fused.stopped, plain.stopped) and np.array_equal(fused.left, plain.left)
    assert np.allclose(fused.costs, plain.costs, rtol=1e-12, atol=0)
    assert np.allclose(fused.final_states, plain.final_states, rtol=1e-10, atol=1e-12)
    assert 0 < np.mean(fused.completed) < 1
    # the joint LQR's row is what simulate's own loop gives with a plain callable policy
    run = simulate(lambda x: lqr(x), X0, system, seconds=seconds, record=False)
    assert np.allclose(fused.costs[0], run.costs - run.charges, rtol=1e-12, atol=0)  # simulate also charges leaving
    assert np.array_equal(~fused.completed[0], run.terminated)
    stopped = simulate(lqr, X0, system, seconds=seconds, record=False)  # the fused path charges it the same way
    assert np.allclose(stopped.costs, run.costs, rtol=1e-12, atol=0) and np.array_equal(stopped.charges, run.charges)
    assert np.array_equal(stopped.left_limits, run.left_limits)
    # and simulate's fused path for a LinearPolicy gives the same as its loop
    fast = simulate(lqr, X0, system, seconds=seconds, record=False, stop_outside_limits=False)
    slow = simulate(lambda x: lqr(x), X0, system, seconds=seconds, record=False, stop_outside_limits=False)
    assert np.allclose(fast.costs, slow.costs, rtol=1e-12, atol=0) and np.array_equal(fast.success, slow.success)


def test_linear_runs_equal_the_discrete_discounted_lyapunov_value():
    """On a linear system with inactive bounds, RK4 with the input held over the step is the linear map
    ``x+ = T4(hA) x + h S(hA) B u`` (``T4`` the Taylor polynomial of exp to degree 4, ``S`` that of
    ``(exp(z) - 1) / z`` to degree 3), so the discounted cost is ``x0' P_N x0`` from a discrete Lyapunov sum."""
    system = double_integrators(-0.1)
    A, B = double_integrator_matrices(-0.1)
    K = reference(system).K
    X0 = draw_starts(system, 5, 2)
    h, steps = system.dt, 300
    runs = run_linear(system, K[None], X0, seconds=steps * h)
    Ad, Bd = rk4_linear_map(A, B, h)
    Phi = Ad - Bd @ K
    Qc = system.Q + K.T @ system.R @ K
    P = scipy.linalg.solve_discrete_lyapunov(np.sqrt(system.gamma) * Phi.T, h * Qc)
    tail = np.linalg.matrix_power(Phi, steps)
    P_N = P - system.gamma**steps * tail.T @ P @ tail
    expected = np.einsum("si,ij,sj->s", X0, P_N, X0)
    assert np.allclose(runs.costs[0], expected, rtol=1e-10)


def test_err_cl_is_zero_for_an_exact_decomposition_and_ranks_a_diverging_tree_last():
    system = get_system("quadcopter")
    trees = {label: parse_tree(text, system) for label, (text, _) in PAPER_TREES["quadcopter"].items()}
    est = dict(zip(trees, closed_loop_estimates(system, list(trees.values()), starts=8, seconds=1.0)))
    # the GA tree is exact (err_lqr on the floor): its gain is K*, so its runs are the joint LQR's
    assert abs(est["GA"].err_cl) < 1e-9 and est["GA"].status == "ok" and est["GA"].charged == 0
    # the heuristic fails (docs/spec.md section 6): charged runs, with the reason, and costlier than any uncharged run
    heuristic = est["Heuristic"]
    assert heuristic.status == "charged" and heuristic.reason and heuristic.charged > 0
    assert heuristic.success_rate < est["GA"].success_rate
    W = system.dt * np.sum(system.gamma ** np.arange(int(round(1.0 / system.dt))))
    bound = cost_bound(system) * W * heuristic.charged
    assert heuristic.cost >= bound > est["GA"].cost


def test_charged_runs_cost_more_than_any_uncharged_run():
    system = get_system("manipulator")
    trees = [parse_tree(PAPER_TREES["manipulator"][label][0], system) for label in ("GA", "Random")]
    X0 = draw_starts(system, 16, 0)
    gains = [decomposed_gain(system, t) for t in trees]
    runs = run_linear(system, np.stack(gains), X0, seconds=1.0, stop_box=stop_box(system))
    est = closed_loop_estimates(system, trees, starts=X0, seconds=1.0, gains=gains)
    W = runs.weight
    assert est[0].status == "ok" and est[1].status == "charged"
    # every run that stays in the divergence box costs at most c_bound * W; each charged run at least that
    assert runs.costs[0].max() < cost_bound(system) * W
    assert est[1].cost >= est[1].charged * cost_bound(system) * W
    assert est[1].err_cl > est[0].err_cl


def test_a_tree_without_gain_is_ranked_last_with_its_reason():
    system = get_system("biped")
    bad = parse_tree(
        "[pi_{F_r}(alpha_r, dx, dz, theta), pi_{F_l}(dtheta), pi_{tau_r}(l_r), pi_{tau_l}(l_r, pi_{tau_r})]", system
    )
    good = parse_tree(PAPER_TREES["biped"]["GA"][0], system)
    assert decomposed_gain(system, bad) is None
    est = closed_loop_estimates(system, [bad, good], starts=4, seconds=0.05)
    assert est[0].status == "no gain" and math.isinf(est[0].err_cl) and "Riccati" in est[0].reason
    assert math.isfinite(est[1].err_cl) and est[1].as_dict()["err_cl"] == est[1].err_cl
    assert est[0].as_dict()["err_cl"] == "inf"


def test_starts_are_seeded_and_inside_both_boxes():
    system = get_system("manipulator")
    a, b = draw_starts(system, 200, 5), draw_starts(system, 200, 5)
    assert np.array_equal(a, b) and not np.array_equal(a, draw_starts(system, 200, 6))
    lo = np.maximum(system.state_bounds[:, 0], system.limits[:, 0])
    hi = np.minimum(system.state_bounds[:, 1], system.limits[:, 1])
    assert np.all((a >= lo) & (a <= hi))
    with pytest.raises(ValueError, match="positive integer"):
        draw_starts(system, 0)
    with pytest.raises(ValueError, match="dt_multiple"):
        closed_loop_estimates(system, [], dt_multiple=0)
    with pytest.raises(ValueError, match="gains must have shape"):
        run_linear(system, np.zeros((1, 3, 3)), a, seconds=0.1)


@pytest.mark.parametrize("name", ["manipulator", "cartpole"])  # the fused kernel, and numpy on f
def test_chunks_of_gains_give_the_same_estimates_and_report_progress(name, monkeypatch):
    from decomp_gym.estimate import closed_loop

    system = get_system(name)
    trees = [parse_tree(text, system) for text, _ in PAPER_TREES.get(name, {}).values()] or [
        parse_tree(t, system)
        for t in ("[pi_{F}(x, dx), pi_{tau}(theta, dtheta)]", "[pi_{tau}(x, dx, theta), pi_{F}(dtheta)]")
    ]
    whole = closed_loop_estimates(system, trees, starts=6, seconds=0.3)
    monkeypatch.setattr(closed_loop, "CHUNK", 1)
    calls = []
    chunked = closed_loop_estimates(system, trees, starts=6, seconds=0.3, progress=lambda *a: calls.append(a))
    assert chunked == whole  # every run is independent: one batch or one gain at a time, the same numbers
    have = sum(decomposed_gain(system, t) is not None for t in trees) + 1  # and the joint LQR's
    assert calls == [(k, have) for k in range(1, have + 1)]
    assert closed_loop.projected_seconds(system, len(trees), starts=6, seconds=0.3) > 0
