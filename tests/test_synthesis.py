"""Tests of the DP synthesis: grids, RK4, one node's policy iteration, solve, and policy files."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
from scipy.linalg import solve_continuous_are

from decomp_gym.synthesis import DecomposedPolicy, Grid, Settings, SolveInterrupted, solve
from decomp_gym.synthesis.dynamics import rk4_step
from decomp_gym.synthesis.paper_scheme import NodeRun, Subproblem
from decomp_gym.synthesis.paper_sweeps import NumpySweeps, sweep_until
from decomp_gym.systems import get_system
from decomp_gym.systems.problem import ControlProblem
from decomp_gym.tree import InputTree, parse_tree

BIPED_GA = "[pi_{tau_r}(theta, dtheta), pi_{tau_l}(l_r), pi_{F_r}(l_r, dz, pi_{tau_l}), pi_{F_l}(alpha_r, dx)]"
#: the paper scheme (docs/spec.md section 4) on a coarse grid: its tables are what these tests pin down
QUICK = {"num_points": 7, "max_iter": 4, "max_policy_iter": 20, "num_action_samples": 3, "method": "paper"}


def linear_problem(
    npts: int, a=(0.5,), b=(1.0,), q=(1.0,), r=(0.1,), lam: float = 1.0, dt: float = 0.01
) -> ControlProblem:
    """Decoupled scalar systems ``x_i' = a_i x_i + b_i u_i`` with a diagonal quadratic cost and wide input limits."""
    a, b = np.array(a, float), np.array(b, float)
    k = a.size
    return ControlProblem(
        name=f"linear{k}",
        state_names=tuple(f"x{i}" for i in range(k)),
        input_names=tuple(f"u{i}" for i in range(k)),
        dynamics=lambda x, u: a * x + b * u,
        goal=np.zeros(k),
        u0=np.zeros(k),
        Q=np.diag(q),
        R=np.diag(r),
        gamma=1 - lam * dt,
        dt=dt,
        limits=[[-1, 1]] * k,
        state_bounds=[[-0.5, 0.5]] * k,
        lims=[[-20, 20]] * k,
        num_points=[npts] * k,
        num_action_samples=[30] * k,
        max_iter=300,
        max_policy_iter=300,
        gtol=1e-10,
    )


def riccati(a: float, b: float, q: float, r: float, lam: float = 1.0) -> float:
    """Scalar discounted CARE with ``A - lambda/2``."""
    return float(
        solve_continuous_are(np.array([[a - lam / 2]]), np.array([[b]]), np.array([[q]]), np.array([[r]]))[0, 0]
    )


@pytest.fixture(scope="module")
def biped_quick():
    return solve("biped", BIPED_GA, seed=3, **QUICK)


# ---- grid and RK4 ----------------------------------------------------------------------------------


def test_grid_interpolation_is_exact_for_multilinear_functions():
    rng = np.random.default_rng(0)
    for d in (1, 2, 3, 4):
        grid = Grid(tuple(range(d)), -np.ones(d), 2 * np.ones(d), rng.integers(2, 6, d))
        a = rng.normal(size=d)
        pts = grid.points()
        table = pts @ a + 0.5 * np.prod(pts, axis=1)  # multilinear: affine plus the product of all states
        x = rng.uniform(-1, 2, size=(40, d))
        assert np.allclose(grid.interpolate(table, x), x @ a + 0.5 * np.prod(x, axis=1), atol=1e-12)
        index, weight = grid.weights(rng.uniform(-3, 4, size=(5, 7, d)))
        assert index.shape == weight.shape == (5, 7, 2**d)
        assert np.all(weight >= 0) and np.allclose(weight.sum(-1), 1)
        assert index.min() >= 0 and index.max() < grid.size


def test_grid_clamps_outside_the_box_and_finds_nearest_and_projections():
    grid = Grid((1, 3), [0.0, -1.0], [1.0, 1.0], [3, 5])
    table = grid.points()[:, 0] * 10 + grid.points()[:, 1]
    assert grid.interpolate(table, [[5.0, -7.0]])[0] == pytest.approx(10 - 1)
    assert grid.nearest([0.49, 0.1]) == 1 * 5 + 2
    small = Grid((3,), [-1.0], [1.0], [5])
    proj = grid.project((3,))
    assert np.allclose(small.points()[proj, 0], grid.points()[:, 1])
    with pytest.raises(ValueError, match="not on this grid"):
        grid.project((0,))


def test_rk4_is_fourth_order_and_holds_masked_states():
    f = lambda x, u: -2.0 * x + u  # noqa: E731
    x0 = np.array([[1.0, 1.0]])
    step = rk4_step(f, x0, np.zeros((1, 2)), 0.1)
    assert np.allclose(step, np.exp(-0.2), atol=1e-5)
    held = rk4_step(f, x0, np.zeros((1, 2)), 0.1, free=np.array([True, False]))
    assert held[0, 1] == 1.0 and held[0, 0] == pytest.approx(step[0, 0])
    clipped = rk4_step(
        lambda x, u: np.ones_like(x) * 100, x0, np.zeros((1, 2)), 0.1, limits=np.array([[-2, 2], [-2, 2]])
    )
    assert np.all(clipped == 2)


def _textbook_rk4(f, x, u, dt, limits=None, free=None):
    """RK4 written out plainly, every k masked (the reference for the buffered implementation)."""
    mask = np.ones(x.shape[-1]) if free is None else np.asarray(free, dtype=float)
    k1 = f(x, u) * mask
    k2 = f(x + 0.5 * dt * k1, u) * mask
    k3 = f(x + 0.5 * dt * k2, u) * mask
    k4 = f(x + dt * k3, u) * mask
    out = x + (dt / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)
    return out if limits is None else np.clip(out, limits[:, 0], limits[:, 1])


@pytest.mark.parametrize("name", ["biped", "manipulator", "cartpole"])
def test_rk4_gives_the_textbook_numbers_in_either_layout(name):
    system = get_system(name)
    rng = np.random.default_rng(4)
    x = rng.uniform(system.limits[:, 0], system.limits[:, 1], size=(700, system.n))
    u = rng.uniform(system.lims[:, 0], system.lims[:, 1], size=(700, system.m))
    rows = rng.random((700, system.n)) < 0.5
    for free in (None, rows[0], rows):
        expected = _textbook_rk4(system.f, x, u, system.dt, system.limits, free)
        for order in ("C", "F"):
            mask = None if free is None else np.asarray(free, order=order)
            got = rk4_step(
                system.f, np.asarray(x, order=order), np.asarray(u, order=order), system.dt, system.limits, mask
            )
            assert np.array_equal(got, expected)


def test_rk4_survives_dynamics_that_return_their_input():
    x = np.array([[0.5, -1.0], [2.0, 3.0]])
    f = lambda x, u: x  # noqa: E731 - dx/dt = x, handed back as the very array it was given
    assert np.array_equal(rk4_step(f, x, np.zeros((2, 1)), 0.1), _textbook_rk4(f, x, np.zeros((2, 1)), 0.1))
    view = lambda x, u: x[..., ::-1]  # noqa: E731 - a view of the input
    assert np.array_equal(rk4_step(view, x, np.zeros((2, 1)), 0.1), _textbook_rk4(view, x, np.zeros((2, 1)), 0.1))


def _numpy_stencils(grid: Grid, x_t, dtype):
    """The stencil arithmetic of Grid.weights_t in plain numpy, state by state."""
    N = x_t.shape[1]
    index = np.zeros((2**grid.ndim, N), dtype=np.int64)
    weight = np.ones((2**grid.ndim, N), dtype=dtype)
    size = 1
    for k in range(grid.ndim):
        last = int(grid.num_points[k]) - 1
        t = np.clip((x_t[k] - grid.lower[k]) * (1.0 / grid.spacing[k]), 0.0, float(last))
        i0 = np.minimum(t.astype(np.int64), last - 1)
        frac = (t - i0).astype(dtype)
        base = i0 * grid.strides[k]
        index[size : 2 * size] = index[:size] + base + grid.strides[k]
        index[:size] += base
        weight[size : 2 * size] = weight[:size] * frac
        weight[:size] *= 1 - frac
        size *= 2
    return index, weight


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_compiled_stencils_and_interpolation_match_numpy(dtype):
    rng = np.random.default_rng(6)
    for d in (1, 2, 3, 5):
        grid = Grid(tuple(range(d)), rng.uniform(-2, 0, d), rng.uniform(0.5, 3, d), rng.integers(2, 7, d))
        x = rng.uniform(grid.lower - 0.5, grid.upper + 0.5, size=(500, d))
        x[:20] = grid.points()[rng.integers(0, grid.size, 20)]  # exactly on nodes, the upper faces included
        x_t = x.T.copy()
        index, weight = grid.weights_t(x_t, dtype)
        ref_index, ref_weight = _numpy_stencils(grid, x_t, dtype)
        assert weight.dtype == dtype and np.array_equal(index, ref_index) and np.array_equal(weight, ref_weight)
        table = rng.normal(size=grid.size).astype(dtype)
        got = grid.interpolate_t(table, x_t)
        assert got.dtype == dtype
        np.testing.assert_allclose(
            got,
            np.einsum("kn,kn->n", table[ref_index], ref_weight),
            rtol=8 * np.finfo(dtype).eps,
            atol=8 * np.finfo(dtype).eps,
        )
    with pytest.raises(ValueError, match="NaN"):
        grid.weights_t(np.full((d, 1), np.nan))


def _python_sweeps(index, weight, cost, value, max_sweeps, gtol):
    """Bellman sweeps row by row in Python, each row summed from its cost (as scipy's csr_matvec sums)."""
    value = value.copy()
    for sweep in range(1, max_sweeps + 1):
        new = value.copy()
        for i in range(len(cost)):
            total = cost[i]
            for j, w in zip(index[i], weight[i]):
                total = total + w * value[j]
            new[i] = total
        change = np.abs(new - value).max()
        value = new
        if gtol is not None and change < gtol:
            return value, sweep
    return value, max_sweeps


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_compiled_sweeps_match_the_row_sums(dtype):
    rng = np.random.default_rng(7)
    G, K = 40, 4
    index = rng.integers(0, G, size=(G, K)).astype(np.int32)
    weight = (rng.random((G, K)) * 0.99 / K).astype(dtype)
    cost = rng.random(G).astype(dtype)
    op = NumpySweeps(index, weight, cost)
    v0 = rng.random(G).astype(dtype)
    for max_sweeps, gtol in ((200, 1e-4), (15, None)):
        got, sweeps = op.run(v0, max_sweeps, gtol)
        ref, ref_sweeps = _python_sweeps(index, weight, cost, v0, max_sweeps, gtol)
        assert sweeps == ref_sweeps and got.dtype == dtype and np.array_equal(got, ref)
    assert 1 < op.run(v0, 200, 1e-4)[1] < 200
    assert np.array_equal(op.apply(v0), _python_sweeps(index, weight, cost, v0, 1, None)[0])
    # a NaN never passes for converged
    bad = cost.copy()
    bad[3] = np.nan
    assert sweep_until(op.indptr, op.indices, op.data, bad, v0, 9, 1e30)[1] == 9


# ---- settings --------------------------------------------------------------------------------------


def test_settings_defaults_overrides_and_unknown_options():
    biped = get_system("biped")
    s = Settings.for_system(biped, method="paper")
    assert s.num_points == tuple(biped.num_points) and s.max_iter == 1000 and s.solver.gtol == 2e-6
    assert Settings.for_system(get_system("quadcopter"), method="paper").solver.gtol is None
    quick = Settings.for_system(biped, method="paper", num_points=5, gtol=None, num_action_samples=[1, 2, 3, 4])
    assert quick.num_points == (5,) * 6 and quick.solver.gtol is None and quick.num_action_samples == (1, 2, 3, 4)
    assert Settings.from_dict(json.loads(json.dumps(quick.to_dict()))) == quick
    with pytest.raises(TypeError, match="unknown solver options"):
        Settings.for_system(biped, max_iters=3)
    with pytest.raises(ValueError, match="num_points needs 6"):
        Settings.for_system(biped, num_points=[5, 5])
    with pytest.raises(ValueError, match="max_iter must be a positive integer"):
        Settings.for_system(biped, max_iter=0)
    with pytest.raises(TypeError, match="unknown solver options"):
        solve("biped", BIPED_GA, max_iters=3)


# ---- the linear-quadratic check --------------------------------------------------------------------


def test_dp_value_matches_discounted_riccati_and_improves_with_the_grid():
    a, b, q, r = 0.5, 1.0, 1.0, 0.1
    P = riccati(a, b, q, r)
    errors = {}
    for npts in (21, 81):
        problem = linear_problem(npts)
        policy = solve(problem, InputTree.undecomposed(1, 1), seed=0)
        sol = policy.solutions[0]
        x = sol.grid.points()[:, 0]
        near = np.abs(x) <= 0.5 + 1e-9
        errors[npts] = np.abs(sol.value[near] - P * x[near] ** 2).max() / (P * 0.25)
        assert sol.value[sol.grid.nearest([0.0])] == 0
    # the error is the first-order numerical diffusion of interpolation with dt << h, plus O(dt)
    assert errors[81] < errors[21]
    assert errors[81] < 0.06, errors
    assert errors[21] < 0.2, errors


def test_decoupled_decomposition_is_exact_for_decoupled_systems():
    a, b, q, r = (0.5, -0.2), (1.0, 2.0), (1.0, 3.0), (0.1, 0.2)
    problem = linear_problem(41, a, b, q, r)
    tree = InputTree.from_node_list(2, 2, [((0,), (0,), -1), ((1,), (1,), -1)])
    policy = solve(problem, tree, seed=1)
    for i, sol in enumerate(policy.solutions):
        x = sol.grid.points()[:, 0]
        near = np.abs(x) <= 0.5 + 1e-9
        P = riccati(a[i], b[i], q[i], r[i])
        assert np.abs(sol.value[near] - P * x[near] ** 2).max() < 0.1 * P * 0.25
    # the LQR gain, read off the policy near the goal: u = -K x with K = b P / r
    xs = np.array([[0.2, 0.0], [0.0, -0.2]])
    K = np.array([b[i] * riccati(a[i], b[i], q[i], r[i]) / r[i] for i in range(2)])
    u = policy(xs)
    assert u[0, 0] == pytest.approx(-K[0] * 0.2, rel=0.25) and u[1, 1] == pytest.approx(K[1] * 0.2, rel=0.25)


# ---- the subproblem of a node ----------------------------------------------------------------------


def test_subproblem_reads_descendant_tables_and_zeroes_other_inputs(biped_quick):
    system = biped_quick.system
    tree = biped_quick.tree
    node = next(n for n in tree.nodes if n.inputs == (system.input_index("F_r"),))
    child = biped_quick.solution_for("tau_l")
    sub = Subproblem(system, node, [child], biped_quick.settings)
    assert sub.grid.dims == (system.state_index("l_r"), system.state_index("dz"))
    x = np.tile(system.goal, (sub.grid.size, 1))
    x[:, list(sub.grid.dims)] = sub.points
    j = system.input_index("tau_l")
    assert np.allclose(sub.base_input[:, j], child.actions(x)[:, 0])
    others = [system.input_index("F_l"), system.input_index("tau_r")]
    assert np.all(sub.base_input[:, others] == 0)
    # states outside X^_v stay at the goal through the RK4 step
    actions = np.full((3, 2, 1), 500.0)
    xb, ub = sub.batch(slice(0, 3), actions)
    nxt = rk4_step(system.f, xb, ub, system.dt, system.limits, sub.free)
    held = [i for i in range(system.n) if i not in sub.grid.dims]
    assert np.all(nxt[:, held] == system.goal[held])
    with pytest.raises(ValueError, match="needs solved tables"):
        Subproblem(system, node, [], biped_quick.settings)


def test_batches_are_state_major_and_draws_are_the_generator_uniforms(biped_quick):
    system = biped_quick.system
    node = next(n for n in biped_quick.tree.nodes if n.inputs == (system.input_index("F_r"),))
    sub = Subproblem(system, node, [biped_quick.solution_for("tau_l")], biped_quick.settings)
    actions = np.random.default_rng(0).uniform(0, 2000, size=(4, 3, 1))
    x, u = sub.batch(slice(2, 6), actions)
    assert x.T.flags.c_contiguous and u.T.flags.c_contiguous
    expected_x = np.tile(system.goal, (12, 1))
    expected_x[:, list(sub.dims)] = np.repeat(sub.points[2:6], 3, axis=0)
    expected_u = np.repeat(sub.base_input[2:6], 3, axis=0)
    expected_u[:, sub.own] = actions.reshape(12, 1)
    assert np.array_equal(x, expected_x) and np.array_equal(u, expected_u)
    run = NodeRun(system, node, [biped_quick.solution_for("tau_l")], biped_quick.settings, np.random.default_rng(9))
    twin = np.random.default_rng(9)
    twin.uniform(run.lo, run.hi, size=(sub.grid.size, 1))  # the initial policy
    assert np.array_equal(run.draw(slice(0, 5)), twin.uniform(run.lo, run.hi, size=(5, run.samples, 1)))


def test_manipulator_tables_do_not_depend_on_scheduling():
    tree = "[pi_{tau_1}(theta_1, dtheta_1), pi_{tau_2}(theta_2, dtheta_2), pi_{tau_3}(theta_3, dtheta_3)]"
    quick = {"num_points": 5, "max_iter": 3, "max_policy_iter": 10, "num_action_samples": 3, "method": "paper"}
    lockstep = solve("manipulator3", tree, seed=2, **quick)
    for other in (
        solve("manipulator3", tree, seed=2, batch_nodes=False, **quick),
        solve("manipulator3", tree, seed=2, workers=2, **quick),
    ):
        for s1, s2 in zip(lockstep.solutions, other.solutions):
            assert np.array_equal(s1.policy, s2.policy) and np.array_equal(s1.value, s2.value)


def test_goal_node_has_value_zero_and_action_u0(biped_quick):
    system = biped_quick.system
    for sol in biped_quick.solutions:
        g = sol.grid.nearest(system.goal[list(sol.grid.dims)])
        assert sol.value[g] == 0
        assert np.allclose(sol.policy[g], system.u0[list(sol.inputs)])


def test_policy_actions_are_within_lims_and_ignore_states_outside_each_node(biped_quick):
    system = biped_quick.system
    rng = np.random.default_rng(5)
    wide = system.limits + np.array([-1.0, 1.0]) * (system.limits[:, 1:] - system.limits[:, :1])
    x = rng.uniform(wide[:, 0], wide[:, 1], size=(200, system.n))
    u = biped_quick(x)
    assert u.shape == (200, system.m)
    assert np.all(u >= system.lims[:, 0]) and np.all(u <= system.lims[:, 1])
    for sol in biped_quick.solutions:
        outside = [i for i in range(system.n) if i not in sol.grid.dims]
        y = x.copy()
        y[:, outside] = rng.uniform(wide[outside, 0], wide[outside, 1], size=(200, len(outside)))
        assert np.array_equal(biped_quick(y)[:, list(sol.inputs)], u[:, list(sol.inputs)])


# ---- solve -----------------------------------------------------------------------------------------


def test_solve_is_reproducible_and_independent_of_scheduling_and_chunks(biped_quick):
    again = solve("biped", BIPED_GA, seed=3, batch_nodes=False, chunk_bytes=4096, **QUICK)
    for s1, s2 in zip(biped_quick.solutions, again.solutions):
        assert s1.inputs == s2.inputs
        assert np.array_equal(s1.policy, s2.policy)
        assert np.allclose(s1.value, s2.value, rtol=1e-12, atol=1e-12)
    other = solve("biped", BIPED_GA, seed=4, **QUICK)
    assert not np.array_equal(other.solutions[0].policy, biped_quick.solutions[0].policy)


def test_worker_processes_give_the_same_tables(biped_quick):
    events = []
    parallel = solve("biped", BIPED_GA, seed=3, workers=2, oversubscribe=True, progress=events.append, **QUICK)
    for s1, s2 in zip(biped_quick.solutions, parallel.solutions):
        assert np.array_equal(s1.policy, s2.policy)
    assert sorted(e.index for e in events if e.finished) == [0, 1, 2, 3]
    with pytest.raises(ValueError, match="workers"):
        solve("biped", BIPED_GA, seed=3, workers=0, **QUICK)


def test_solve_names_a_bad_system_seed_rng_or_device():
    # issue 25: solve(system=42) raised AttributeError, a negative seed numpy's message, and device="cuda" with
    # the numpy backend was accepted and ignored
    tree = "[pi_{F}(x, dx), pi_{tau}(theta, dtheta)]"
    with pytest.raises(TypeError, match="system must be a ControlProblem or str, got int"):
        solve(system=42, tree=tree)
    with pytest.raises(ValueError, match="seed must be a non-negative integer, got -1"):
        solve("cartpole", tree, seed=-1, **QUICK)
    with pytest.raises(TypeError, match="rng must be a numpy.random.Generator, got int"):
        solve("cartpole", tree, rng=3, **QUICK)
    with pytest.raises(
        ValueError,
        match=r"device='cuda' needs array_backend='torch' \(--array-backend torch\); the numpy backend runs on the CPU",
    ):
        solve("cartpole", tree, device="cuda", **QUICK)
    with pytest.raises(ValueError, match="device='cuda:1' needs array_backend='torch'"):
        Settings.for_system(get_system("cartpole"), device="cuda:1")
    assert Settings.for_system(get_system("cartpole"), array_backend="torch", device="cuda").device == "cuda"


def test_solve_reports_per_node_statistics(biped_quick):
    rows = biped_quick.summary()
    assert [r["inputs"] for r in rows] == [["tau_l"], ["F_r"], ["F_l"], ["tau_r"]]
    assert rows[1]["states"] == ["l_r", "dz"] and rows[1]["grid_points"] == 49
    assert all(
        r["iterations"] == QUICK["max_iter"] and r["seconds"] > 0 and r["sweeps"] >= r["iterations"] for r in rows
    )
    assert biped_quick.num_parameters == 7 + 49 + 49 + 49
    assert biped_quick.complete


def test_policy_iteration_converges_by_the_policy_change_rule():
    problem = linear_problem(9)
    policy = solve(
        problem,
        InputTree.undecomposed(1, 1),
        seed=0,
        stable_iterations=3,
        u_max_tol=1.0,
        u_mean_tol=1.0,
        max_iter=50,
        method="paper",
    )
    sol = policy.solutions[0]
    assert sol.converged and sol.iterations == 3


def test_float32_sweeps_match_float64(biped_quick):
    f32 = solve("biped", BIPED_GA, seed=3, dtype="float32", **QUICK)
    for s64, s32 in zip(biped_quick.solutions, f32.solutions):
        assert np.allclose(s32.value, s64.value, rtol=1e-3, atol=1e-3 * np.abs(s64.value).max())


def test_torch_backend_matches_numpy_on_cpu():
    torch = pytest.importorskip("torch")
    rng = np.random.default_rng(2)
    G, K = 60, 4
    index = rng.integers(0, G, size=(G, K)).astype(np.int32)
    weight = rng.random((G, K)) * 0.99 / K
    cost = rng.random(G)
    ref = NumpySweeps(index, weight.copy(), cost.copy())
    from decomp_gym.synthesis.torch_backend import TorchSweeps

    dev = TorchSweeps(index, weight, cost, device="cpu")
    v0 = rng.random(G)
    a, na = ref.run(v0, 50, 1e-9)
    b, nb = dev.run(v0, 50, 1e-9)
    assert na == nb and np.allclose(a, b, rtol=1e-13, atol=1e-13)
    rows = np.array([3, 7])
    for op in (ref, dev):
        op.set_rows(rows, index[rows][:, ::-1], weight[rows], cost[rows] * 2)
    assert np.allclose(ref.run(v0, 7, None)[0], dev.run(v0, 7, None)[0], rtol=1e-13)
    quick_np = solve("cartpole", "[pi_{F}(x, dx), pi_{tau}(theta, dtheta)]", seed=0, **QUICK)
    quick_t = solve(
        "cartpole", "[pi_{F}(x, dx), pi_{tau}(theta, dtheta)]", seed=0, array_backend="torch", device="cpu", **QUICK
    )
    for s1, s2 in zip(quick_np.solutions, quick_t.solutions):
        assert np.allclose(s1.value, s2.value, rtol=1e-9, atol=1e-12)
    assert torch.get_num_threads() >= 1


# ---- files and interruption ------------------------------------------------------------------------


def test_save_load_round_trip(biped_quick, tmp_path):
    path = biped_quick.save(tmp_path / "ga.npz")
    assert [p.name for p in tmp_path.iterdir()] == ["ga.npz"]  # no temporary left behind
    loaded = DecomposedPolicy.load(path)
    assert loaded.complete and loaded.system.name == "biped"
    assert loaded.tree.key() == biped_quick.tree.key()
    assert loaded.settings == biped_quick.settings and loaded.seed == 3
    x = np.random.default_rng(0).uniform(loaded.system.limits[:, 0], loaded.system.limits[:, 1], size=(50, 6))
    assert np.array_equal(loaded(x), biped_quick(x))
    with np.load(path, allow_pickle=False) as data:
        header = json.loads(str(data["header"]))
    assert header["system"] == "biped" and header["complete"] is True
    assert parse_tree(header["tree"], loaded.system).key() == biped_quick.tree.key()
    assert [n["iterations"] for n in header["nodes"]] == [4, 4, 4, 4]
    with pytest.raises(ValueError, match="not 'cartpole'"):
        DecomposedPolicy.load(path, get_system("cartpole"))
    bogus = tmp_path / "bogus.npz"
    np.savez(bogus, a=np.zeros(3))
    with pytest.raises(ValueError, match="not a decomp_gym policy file"):
        DecomposedPolicy.load(bogus)


def test_joint_policy_round_trips(tmp_path):
    problem = linear_problem(9)
    policy = solve(problem, InputTree.undecomposed(1, 1), seed=0, max_iter=3)
    loaded = DecomposedPolicy.load(policy.save(tmp_path / "joint.npz"), problem)
    assert not loaded.tree.is_decomposition
    assert np.array_equal(loaded(np.array([[0.3]])), policy(np.array([[0.3]])))


def test_interrupted_solve_keeps_the_finished_nodes(tmp_path):
    seen = []

    def stop_after_first(event):
        if event.finished:
            seen.append(event.node.inputs)
            raise KeyboardInterrupt

    with pytest.raises(SolveInterrupted) as info:
        solve("biped", BIPED_GA, seed=0, progress=stop_after_first, **QUICK)
    partial = info.value.policy
    assert isinstance(info.value, KeyboardInterrupt)
    assert len(partial.solutions) == 1 and not partial.complete
    assert partial.solutions[0].inputs == seen[0]
    assert len(partial.missing_nodes()) == 3
    path = partial.save(tmp_path / "partial.npz")
    header = DecomposedPolicy.read_header(path)
    assert header["complete"] is False and len(header["finished_nodes"]) == 1
    loaded = DecomposedPolicy.load(path)
    assert not loaded.complete and loaded.solutions[0].inputs == seen[0]
    with pytest.raises(ValueError, match="incomplete"):
        loaded(np.zeros((1, 6)))
    assert os.listdir(tmp_path) == ["partial.npz"]
