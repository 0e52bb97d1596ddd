"""Tests of the box-constrained DDP estimate against the discrete Riccati recursion, the CARE and brute force."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.optimize
from conftest import double_integrator_matrices, double_integrators, rk4_linear_map

from decomp_gym.estimate import box_qp, ddp_estimates, draw_starts, reference, solve_ddp
from decomp_gym.estimate.ddp import _steps
from decomp_gym.systems import ControlProblem
from decomp_gym.tree import parse_tree

COUPLING = -0.5  # q'' = b - 0.5 p
A, B = double_integrator_matrices(COUPLING)


def _toy(limit: float = 50.0, dt: float = 1e-2) -> ControlProblem:
    """Two double integrators, the second pushed by the first's position: linear, inputs in +-limit."""
    return double_integrators(COUPLING, limit, dt)


def _riccati_value(system, x0, seconds, step):
    """``x0' P_0 x0`` of the finite-horizon discounted discrete Riccati recursion on RK4's exact linear map."""
    h, N, w = _steps(system, seconds, step)
    Ad, Bd = rk4_linear_map(A, B, h)
    P = np.zeros((4, 4))
    for k in range(N - 1, -1, -1):
        Rk = w[k] * np.asarray(system.R)
        G = np.linalg.solve(Rk + Bd.T @ P @ Bd, Bd.T @ P @ Ad)
        P = w[k] * np.asarray(system.Q) + Ad.T @ P @ Ad - Ad.T @ P @ Bd @ G
    return np.einsum("si,ij,sj->s", x0, P, x0)


def test_box_qp_matches_a_bounded_minimiser():
    rng = np.random.default_rng(0)
    k, count = 3, 40
    L = rng.normal(size=(count, k, k))
    H = L @ L.transpose(0, 2, 1) + 0.1 * np.eye(k)
    g = rng.normal(size=(count, k)) * 3
    lo, hi = -rng.uniform(0.1, 1, (count, k)), rng.uniform(0.1, 1, (count, k))
    x, free = box_qp(H, g, lo, hi)
    assert np.all((x >= lo - 1e-15) & (x <= hi + 1e-15))
    clamped_somewhere = 0
    for i in range(count):
        f = lambda z, i=i: 0.5 * z @ H[i] @ z + g[i] @ z  # noqa: E731
        ref = scipy.optimize.minimize(
            f,
            np.zeros(k),
            jac=lambda z, i=i: H[i] @ z + g[i],
            bounds=list(zip(lo[i], hi[i])),
            method="L-BFGS-B",
            options={"ftol": 1e-15, "gtol": 1e-12},
        )
        assert f(x[i]) <= ref.fun + 1e-9
        clamped_somewhere += int((~free[i]).any())
    assert clamped_somewhere > 5  # the bounds were active in many of them


def test_joint_ddp_with_inactive_bounds_is_the_discrete_riccati_value_and_near_the_care():
    system = _toy()
    x0 = draw_starts(system, 4, 0)
    policy = solve_ddp(system, x0, seconds=3.0, step=0.02)
    assert np.allclose(policy.cost, _riccati_value(system, x0, 3.0, 0.02), rtol=1e-8)
    assert np.all(np.abs(policy.u_bar) < 50)  # the bounds stayed inactive
    # with h = dt and a long horizon, the value tends to x0' P* x0 of the discounted CARE (2% here, O(h))
    fine = solve_ddp(system, x0, seconds=15.0, step=system.dt)
    care = np.einsum("si,ij,sj->s", x0, reference(system).P, x0)
    assert np.allclose(fine.cost, care, rtol=2e-2)


def test_active_bounds_never_beat_the_unconstrained_value_and_keep_the_inputs_inside():
    tight = _toy(limit=0.6)
    x0 = draw_starts(tight, 6, 1)
    free = _riccati_value(tight, x0, 3.0, 0.02)
    policy = solve_ddp(tight, x0, seconds=3.0, step=0.02)
    assert np.all(policy.cost >= free * (1 - 1e-9))
    assert np.any(policy.cost > free * 1.01)  # the bounds bind
    assert np.all(np.abs(policy.u_bar) <= 0.6 + 1e-12)


@pytest.mark.parametrize("limit", [50.0, 0.6])
def test_decomposed_value_is_never_below_the_joint_one(limit):
    system = _toy(limit=limit)
    trees = [
        parse_tree(text, system)
        for text in (
            "[pi_{a}(p, v), pi_{b}(q, w)]",
            "[pi_{a}(p, v), pi_{b}(p, v, q, w, pi_{a})]",
            "[pi_{b}(q, w), pi_{a}(p, v, q, w, pi_{b})]",
        )
    ]
    est = ddp_estimates(system, trees, starts=6, seconds=3.0)
    for e in est:
        assert e.status == "ok" and e.err_ddp >= -1e-6
    # the decoupled tree ignores the coupling of q to p; the cascade that solves a first and b over all states sees it
    assert est[0].err_ddp > 1e-4 and est[1].err_ddp < est[0].err_ddp


def _plain_rollout(system, policies, x0, seconds, step):
    """Cost of the combined local policies on the full (unclipped) linear system, by a loop of its own."""
    h, N, w = _steps(system, seconds, step)
    Ad, Bd = rk4_linear_map(A, B, h)
    lo, hi = system.lims[:, 0], system.lims[:, 1]
    x, cost = x0.copy(), np.zeros(len(x0))
    for k in range(N):
        u = np.zeros((len(x), 2))
        for p in policies:
            idx = list(p.inputs)
            for s in range(len(x)):
                j = k
                if p.states is not None:  # the nearest point of the start's own trajectory, in the node's states
                    dims = list(p.states)
                    width = system.limits[dims, 1] - system.limits[dims, 0]
                    j = int(np.argmin([np.sum(((x[s, dims] - p.x_bar[s, t, dims]) / width) ** 2) for t in range(N)]))
                law = p.u_bar[s, j] + p.K[s, j] @ (x[s] - p.x_bar[s, j])
                u[s, idx] = np.clip(law, lo[idx], hi[idx])
        cost += w[k] * (np.einsum("si,ij,sj->s", x, system.Q, x) + np.einsum("si,ij,sj->s", u, system.R, u))
        x = x @ Ad.T + u @ Bd.T
    return cost


def test_node_subsystems_are_clipped_to_limits_as_the_dps_and_the_final_pass_is_not():
    from dataclasses import replace

    from decomp_gym.estimate.ddp import _decomposed
    from decomp_gym.estimate.lqr import decomposed_gain

    tree_text = "[pi_{a}(p, v), pi_{b}(q, w)]"
    wide = _toy(limit=0.6)
    narrow = replace(wide, limits=np.array([[-1, 1], [-0.25, 0.25], [-1, 1], [-0.25, 0.25]], dtype=float))
    x0 = draw_starts(narrow, 6, 2)
    h, N, w = _steps(narrow, 3.0, 0.02)
    for system, binds in ((wide, False), (narrow, True)):
        tree = parse_tree(tree_text, system)
        K = decomposed_gain(system, tree)
        clipped = _decomposed(system, tree, K, x0, h, N, w, 50, 1e-9, True)
        free = _decomposed(system, tree, K, x0, h, N, w, 50, 1e-9, False)
        bound = system.limits[1, 1]
        rates = np.concatenate([np.abs(p.x_bar[..., [1, 3]]).ravel() for p in clipped])
        unclipped_rates = np.concatenate([np.abs(p.x_bar[..., [1, 3]]).ravel() for p in free])
        assert rates.max() <= bound + 1e-12
        assert (unclipped_rates.max() > bound) == binds  # the rate box binds only on the narrow system
        est = ddp_estimates(system, [tree], starts=x0, seconds=3.0, step=0.02)[0]
        assert np.isclose(est.cost, np.mean(_plain_rollout(system, clipped, x0, 3.0, 0.02)), rtol=1e-10)
        off = ddp_estimates(system, [tree], starts=x0, seconds=3.0, step=0.02, subsystem_limits=False)[0]
        assert np.isclose(off.cost, np.mean(_plain_rollout(system, free, x0, 3.0, 0.02)), rtol=1e-10)
        if not binds:
            assert off.cost == est.cost


def test_a_stationary_local_policy_depends_on_its_states_not_on_time():
    from decomp_gym.estimate.ddp import _decomposed
    from decomp_gym.estimate.lqr import decomposed_gain

    system = _toy(limit=0.6)
    tree = parse_tree("[pi_{a}(p, v), pi_{b}(p, v, q, w, pi_{a})]", system)
    x0 = draw_starts(system, 3, 4)
    h, N, w = _steps(system, 2.0, 0.02)
    K = decomposed_gain(system, tree)
    for policy in _decomposed(system, tree, K, x0, h, N, w, 20, 1e-9, True):
        assert policy.states is not None
        for j in (0, N // 3, N - 1):
            on = policy.x_bar[:, j].copy()
            u_here, _, _ = policy(0, on, system.lims)
            u_late, _, _ = policy(N - 1, on, system.lims)
            assert np.allclose(u_here, u_late)  # the same states give the same input at any time
            # the point found lies on the trajectory at these states (j itself or one where they repeat)
            found = policy.index(0, on)
            dims = list(policy.states)
            assert np.allclose(policy.x_bar[np.arange(3), found][:, dims], on[:, dims])
            off = on.copy()
            outside = [i for i in range(4) if i not in policy.states]
            off[:, outside] += 0.3  # states outside the node's do not change its input
            assert np.array_equal(policy(5, off, system.lims)[2], policy(5, on, system.lims)[2])


def test_a_clamped_input_keeps_the_unconstrained_newton_gain_in_its_local_law():
    # two steps of the linear toy with bounds so tight that both inputs sit at a bound at step 0: the box QP's gain
    # is zero there, the policy's is the unconstrained two-step Riccati gain (P_1 = w_1 Q: no terminal cost)
    tight = _toy(limit=1e-3)
    x0 = np.array([[0.4, 0.3, -0.4, 0.2], [-0.3, -0.4, 0.45, -0.1]])
    policy = solve_ddp(tight, x0, seconds=0.04, step=0.02)
    assert np.all(np.isclose(np.abs(policy.u_bar[:, 0]), 1e-3))  # clamped at step 0
    h, N, w = _steps(tight, 0.04, 0.02)
    assert N == 2
    M = h * A
    Ad = np.eye(4) + M + M @ M / 2 + M @ M @ M / 6 + M @ M @ M @ M / 24
    Bd = h * (np.eye(4) + M / 2 + M @ M / 6 + M @ M @ M / 24) @ B
    P1 = w[1] * np.asarray(tight.Q)
    G0 = np.linalg.solve(w[0] * np.asarray(tight.R) + Bd.T @ P1 @ Bd, Bd.T @ P1 @ Ad)
    assert np.allclose(policy.K[:, 0], -G0, rtol=1e-3)  # up to the Levenberg-Marquardt term
    zero = _zero_gain_policy(tight, x0)
    assert np.all(zero.K[:, 0] == 0)  # the solver's own gain (the old policy)


def _zero_gain_policy(system, x0):
    from decomp_gym.estimate.ddp import _optimise, _Problem

    h, N, w = _steps(system, 0.04, 0.02)
    prob = _Problem(system, h, N, w, np.ones(4, dtype=bool), (0, 1), np.asarray(system.Q), np.asarray(system.R), ())
    return _optimise(prob, x0, reference(system).K, 50, 1e-9, policy_gain=False)


def test_starts_the_joint_ddp_fails_are_left_out_of_both_means_for_every_tree():
    from decomp_gym.estimate import rerank

    system = _toy(limit=0.6)
    trees = [
        parse_tree("[pi_{a}(p, v), pi_{b}(q, w)]", system),
        parse_tree("[pi_{b}(q, w), pi_{a}(p, v, q, w, pi_{b})]", system),
    ]
    good = draw_starts(system, 3, 5)
    # at 1.9 length units a second with 0.6 of thrust, p leaves limits and cannot be brought back within 1.5 s
    hopeless = np.array([[0.9, 1.9, 0.0, 0.0]])
    joint = solve_ddp(system, np.vstack([good, hopeless]), seconds=1.5, step=0.02)
    lo, hi = system.limits[:, 0], system.limits[:, 1]
    assert joint.x_bar[-1, -1, 0] > hi[0]  # the hopeless start ends outside limits, the others inside
    assert np.all((joint.x_bar[:3, -1] >= lo) & (joint.x_bar[:3, -1] <= hi))
    mixed = rerank(system, trees, "ddp", starts=np.vstack([good[:2], hopeless, good[2:]]), seconds=1.5, step=0.02)
    alone = ddp_estimates(system, trees, starts=good, seconds=1.5, step=0.02)
    for m in mixed.trees:
        a = alone[[t.key() for t in trees].index(m.tree.key())]
        assert m.details["dropped_starts"] == 1 and a.dropped_starts == 0  # reported, not dropped silently
        assert np.isclose(m.estimate, a.err_ddp, rtol=1e-12)
        assert np.isclose(m.details["joint_cost"], a.joint_cost, rtol=1e-12)
    with pytest.raises(ValueError, match="from all 1 starts"):
        ddp_estimates(system, trees, starts=hopeless, seconds=1.5, step=0.02)


# ---- defaults, projection and progress (issue 25: the manipulator's err_ddp at the spec's defaults ran 24+ minutes) ----


def test_the_defaults_are_specs_unless_a_fine_step_makes_the_horizon_long():
    from decomp_gym.estimate.ddp import LIGHT, LONG_HORIZON_STEPS, MAX_ITER, STARTS, default_settings
    from decomp_gym.systems import get_system

    for name in ("manipulator", "biped", "quadcopter", "cartpole"):
        system = get_system(name)
        settings = default_settings(system)
        h, steps, _ = _steps(system, 4.0, None)
        assert settings["step"] == h
        if steps > LONG_HORIZON_STEPS:  # a step under 4 ms: the manipulator's 1 ms, the biped's 2 ms
            assert {k: settings[k] for k in LIGHT} == LIGHT and settings["light"], name
        else:
            assert (settings["starts"], settings["seconds"], settings["max_iter"]) == (STARTS, 4.0, MAX_ITER), name
    assert (
        default_settings(get_system("manipulator"))["light"] and not default_settings(get_system("quadcopter"))["light"]
    )


def test_ddp_estimates_takes_the_defaults_and_reports_every_problem(monkeypatch):
    from decomp_gym.estimate import ddp

    system = _toy()
    trees = [
        parse_tree("[pi_{a}(p, v), pi_{b}(q, w)]", system),
        parse_tree("[pi_{a}(p, v), pi_{b}(p, v, q, w, pi_{a})]", system),
    ]
    seen = {}
    original = ddp.solve_ddp

    def spy(system, x0, **kwargs):
        seen.update(kwargs, starts=len(x0))
        return original(system, x0, **kwargs)

    monkeypatch.setattr(
        ddp,
        "default_settings",
        lambda system, step=None: {"starts": 3, "seconds": 0.5, "max_iter": 2, "step": 0.02, "light": True},
    )
    monkeypatch.setattr(ddp, "solve_ddp", spy)
    calls = []
    found = ddp.ddp_estimates(system, trees, progress=lambda done, total: calls.append((done, total)))
    assert (seen["starts"], seen["seconds"], seen["max_iter"]) == (3, 0.5, 2) and len(found) == 2
    total = 1 + sum(len(t.nodes) + 1 for t in trees)  # the joint problem, each node, each final pass
    assert calls == [(k, total) for k in range(1, total + 1)]
    # the projection counts the same problems: one more tree of two nodes costs 2 iterations a node and a pass
    one, two = (ddp.projected_seconds(system, trees[:k], starts=3, seconds=0.5, max_iter=2) for k in (1, 2))
    per_pass = 25 * (ddp.DDP_TIME_MODEL["c_step"] + 3 * ddp.DDP_TIME_MODEL["c_start_step"])
    assert two - one == pytest.approx(per_pass * (2 * 2 + 1))
