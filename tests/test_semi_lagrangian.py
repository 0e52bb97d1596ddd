"""Tests of the semi-Lagrangian DP solver against independent truth: the discounted CARE, direct
linear solves, barycentric coordinates, and the paper scheme's policies in closed loop."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.linalg import solve_continuous_are
from scipy.sparse.linalg import spsolve

from decomp_gym.closedloop import sample_states, simulate
from decomp_gym.synthesis import (
    DecomposedPolicy,
    Grid,
    InsufficientMemory,
    Settings,
    SolveInterrupted,
    sl_stencils,
    sl_sweeps,
    solve,
)
from decomp_gym.synthesis.semi_lagrangian import SemiLagrangianRun, check_memory
from decomp_gym.systems import get_system
from decomp_gym.systems.linear_kernel import LinearDynamics
from decomp_gym.systems.problem import ControlProblem
from decomp_gym.tree import InputTree, parse_tree

DATA = Path(__file__).parent / "data"

BIPED_GA = "[pi_{tau_r}(theta, dtheta), pi_{tau_l}(l_r), pi_{F_r}(l_r, dz, pi_{tau_l}), pi_{F_l}(alpha_r, dx)]"

# a linear system with a quadratic cost; its input limits are never active on the grid
A = np.array([[0.0, 1.0], [0.5, -0.2]])
B = np.array([[0.0], [1.0]])
Q = np.diag([1.0, 0.5])
R = np.array([[0.1]])
DT, GAMMA = 0.01, 0.99


def lq_problem(points: int) -> ControlProblem:
    return ControlProblem(
        name="lq2",
        state_names=("p", "v"),
        input_names=("u",),
        dynamics=LinearDynamics(A, B),  # compiled: the solver's fused backup runs
        goal=np.zeros(2),
        u0=np.zeros(1),
        Q=Q,
        R=R,
        gamma=GAMMA,
        dt=DT,
        limits=[[-1, 1], [-2, 2]],
        state_bounds=[[-0.5, 0.5], [-1, 1]],
        lims=[[-40, 40]],
        num_points=[points, points],
        num_action_samples=[10],
        max_iter=100,
        max_policy_iter=100,
        gtol=1e-8,
    )


def lq_error(points: int, **options) -> float:
    """Largest error of the grid value against ``x' P x`` inside the state bounds, relative to its largest there."""
    sol = solve(lq_problem(points), InputTree.undecomposed(2, 1), h_max=0.05, refinements=8, **options).solutions[0]
    assert sol.converged and sol.value[sol.grid.nearest([0.0, 0.0])] == 0
    return _care_error(sol)


def _care_error(sol) -> float:
    lam = -np.log(GAMMA) / DT  # the continuous discount rate that gamma per dt stands for
    P = solve_continuous_are(A - lam / 2 * np.eye(2), B, Q, R)
    x = sol.grid.points()
    inside = (np.abs(x[:, 0]) <= 0.5) & (np.abs(x[:, 1]) <= 1)
    exact = np.einsum("gi,ij,gj->g", x, P, x)[inside]
    return float(np.abs(sol.value[inside] - exact).max() / exact.max())


@pytest.mark.parametrize("interpolation", ["multilinear", "simplex"])
def test_value_converges_to_the_discounted_care_at_first_order_or_better(interpolation):
    errors = [lq_error(points, interpolation=interpolation) for points in (11, 21, 41)]
    orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    # a monotone scheme is at least first order in the spacing (h ~ one cell): the error halves per halving
    assert np.all(orders > 0.8), (errors, orders)
    assert errors[-1] < 0.05, errors


def test_the_default_solver_is_at_least_as_accurate_as_the_paper_scheme_on_the_same_grid():
    joint = InputTree.undecomposed(2, 1)
    for points in (11, 21):
        default = _care_error(solve(lq_problem(points), joint, seed=0).solutions[0])
        paper = _care_error(solve(lq_problem(points), joint, seed=0, method="paper").solutions[0])
        assert default <= paper, (points, default, paper)
    old = {"h_max": 0.01, "cost_quadrature": "trapezoid"}  # 0.1.0's defaults: first order, and no more accurate
    assert _care_error(solve(lq_problem(21), joint, seed=0, **old).solutions[0]) > default


# ---- kernels ---------------------------------------------------------------------------------------


def test_simplex_weights_are_the_barycentric_coordinates_of_a_kuhn_simplex():
    rng = np.random.default_rng(0)
    for d in (1, 2, 3, 5, 8):
        grid = Grid(tuple(range(d)), -rng.uniform(1, 2, d), rng.uniform(1, 2, d), rng.integers(2, 6, d))
        x = grid.lower + (grid.upper - grid.lower) * rng.random((300, d))
        index = np.empty((300, d + 1), dtype=np.int64)
        weight = np.empty((300, d + 1))
        sl_stencils.stencils(
            np.ascontiguousarray(x.T),
            grid.lower,
            1 / grid.spacing,
            grid.num_points - 1,
            grid.strides,
            True,
            np.ones(300),
            index,
            weight,
        )
        nodes = grid.points()
        assert np.all(weight >= -1e-15)
        assert np.allclose(weight.sum(axis=1), 1)
        # the weighted corners give back the point: barycentric coordinates
        assert np.allclose(np.einsum("pc,pci->pi", weight, nodes[index]), x)
        # consecutive corners differ by one step along one state: a Kuhn simplex of one cell
        steps = np.diff(index, axis=1)
        assert np.all(np.isin(steps, grid.strides))
        assert all(len(set(row)) == d for row in steps)
        # so affine functions are interpolated exactly
        a, c = rng.normal(size=d), rng.normal()
        out = np.empty(300)
        sl_stencils.interpolate(
            np.ascontiguousarray(x.T),
            grid.lower,
            1 / grid.spacing,
            grid.num_points - 1,
            grid.strides,
            True,
            nodes @ a + c,
            out,
        )
        assert np.allclose(out, x @ a + c)


def test_multilinear_stencils_match_the_grid_interpolation():
    rng = np.random.default_rng(1)
    grid = Grid((0, 1, 2), [0, -1, 2], [1, 1, 3], [4, 5, 3])
    table = rng.normal(size=grid.size)
    x = rng.uniform([-0.1, -1.1, 2], [1.1, 1.1, 3], size=(200, 3))
    out = np.empty(200)
    sl_stencils.interpolate(
        np.ascontiguousarray(x.T), grid.lower, 1 / grid.spacing, grid.num_points - 1, grid.strides, False, table, out
    )
    assert np.allclose(out, grid.interpolate(table, x))


def _random_chain(G: int = 400, C: int = 4):
    """A random discounted chain (stencils, weights, cost) and its exact value by a sparse solve."""
    rng = np.random.default_rng(2)
    index = rng.integers(0, G, size=(G, C))
    index[::7, 0] = np.arange(G)[::7]  # some self-loops, which the sweeps solve for
    weight = rng.random((G, C))
    weight *= rng.uniform(0.9, 0.999, G)[:, None] / weight.sum(axis=1, keepdims=True)
    weight[5] = 0
    cost = rng.random(G)
    exact = spsolve(
        sp.eye(G, format="csr")
        - sp.csr_matrix((weight.ravel(), index.ravel(), np.arange(0, G * C + 1, C)), shape=(G, G)),
        cost,
    )
    return index, weight, cost, exact


@pytest.mark.parametrize("gauss_seidel", [True, False])
def test_evaluation_solves_the_linear_system_to_its_tolerance(gauss_seidel):
    index, weight, cost, exact = _random_chain()
    value = np.zeros(len(cost))
    sweeps, change = sl_sweeps.evaluate(index, weight, cost, value, 1e-10, 100_000, gauss_seidel)
    assert change < 1e-10 and sweeps < 100_000
    assert np.allclose(value, exact, rtol=1e-7)


@pytest.mark.parametrize("gauss_seidel", [True, False])
def test_block_evaluation_solves_the_system_and_depends_on_the_blocks_not_the_threads(gauss_seidel):
    index, weight, cost, exact = _random_chain()
    serial = np.zeros(len(cost))
    serial_sweeps, _ = sl_sweeps.evaluate(index, weight, cost, serial, 1e-10, 100_000, gauss_seidel)
    runs = {}
    for blocks, threads in ((1, 1), (1, 3), (5, 1), (5, 3)):
        value = np.zeros(len(cost))
        sweeps, change = sl_sweeps.evaluate_blocks(
            index, weight, cost, value, 1e-10, 100_000, gauss_seidel, blocks, threads
        )
        assert change < 1e-10 and sweeps < 100_000
        assert np.allclose(value, exact, rtol=1e-7)
        runs[blocks, threads] = (sweeps, value)
    # one block is the serial sweep value for value, and so is Jacobi in any blocks
    assert runs[1, 1][0] == serial_sweeps and np.array_equal(runs[1, 1][1], serial)
    if not gauss_seidel:
        assert runs[5, 1][0] == serial_sweeps and np.array_equal(runs[5, 1][1], serial)
    for blocks in (1, 5):
        assert runs[blocks, 1][0] == runs[blocks, 3][0] and np.array_equal(runs[blocks, 1][1], runs[blocks, 3][1])


def test_block_evaluation_carries_values_across_a_blocks_edge_one_sweep_late():
    # a chain 0 <- 1 <- 2 <- 3 (each row reads the next): a forward Gauss-Seidel sweep in one block takes the
    # first values as they were; cut into blocks {0, 1} and {2, 3}, row 1 reads row 2 from before the sweep
    index = np.array([[1], [2], [3], [3]])
    weight = np.array([[0.5], [0.5], [0.5], [0.0]])
    cost = np.ones(4)
    for blocks, expected in ((1, [1.0, 1.0, 1.0, 1.0]), (2, [1.0, 1.0, 1.0, 1.0])):
        value = np.zeros(4)
        sl_sweeps.evaluate_blocks(index, weight, cost, value, 0.0, 1, True, blocks, 1)
        assert value.tolist() == expected
    value = np.zeros(4)
    sl_sweeps.evaluate_blocks(index, weight, cost, value, 0.0, 2, True, 2, 1)  # the second sweep runs backward
    one = np.zeros(4)
    sl_sweeps.evaluate_blocks(index, weight, cost, one, 0.0, 2, True, 1, 1)
    # backward in one block, row 2 reads the new row 3 (1.0) and so on down: 1.5, 1.75, 1.875
    assert one.tolist() == [1.875, 1.75, 1.5, 1.0]
    # in two blocks, row 1 reads row 2 from before the sweep (1.0), so the lower block lags by one step
    assert value.tolist() == [1.75, 1.5, 1.5, 1.0]


def test_solve_in_evaluation_blocks_is_the_same_for_any_thread_count_and_close_to_serial():
    tree = "[pi_{tau_1}(theta_1, dtheta_1), pi_{tau_2}(theta_2, dtheta_2), pi_{tau_3}(theta_3, dtheta_3), pi_{tau_4}(theta_4, dtheta_4)]"
    serial = solve("manipulator", tree, seed=0)
    one, two = (solve("manipulator", tree, seed=0, evaluation_blocks=3, threads=t) for t in (1, 2))
    for a, b, c in zip(serial.solutions, one.solutions, two.solutions):
        assert np.array_equal(b.value, c.value) and np.array_equal(b.policy, c.policy)
        assert (b.iterations, b.sweeps) == (c.iterations, c.sweeps)
        assert b.converged and a.converged
        assert np.max(np.abs(b.value - a.value)) <= 1e-3 * np.max(np.abs(a.value))
    assert Settings.for_system(get_system("biped"), threads=2).solver.evaluation_blocks is None
    old = Settings.for_system(get_system("biped")).to_dict()
    del old["solver"]["evaluation_blocks"]
    assert Settings.from_dict(old).solver.evaluation_blocks == 1
    with pytest.raises(ValueError, match="evaluation_blocks"):
        Settings.for_system(get_system("biped"), evaluation_blocks=0)


# ---- the paper scheme against the new one in closed loop --------------------------------------------


def _closed_loop_agreement(system, tree, options_new, options_paper, starts: int = 200):
    x0 = sample_states(system, starts, np.random.default_rng(0), bounds="state_bounds")
    new = simulate(solve(system, tree, seed=0, **options_new), x0, system, record=False)
    old = simulate(solve(system, tree, seed=0, method="paper", **options_paper), x0, system, record=False)
    return new, old


def test_new_solver_matches_the_paper_scheme_on_the_biped_ga_tree():
    biped = get_system("biped")
    new, old = _closed_loop_agreement(biped, BIPED_GA, {}, {})
    assert new.success.sum() >= old.success.sum()
    both = new.success & old.success
    assert abs(new.costs[both].mean() / old.costs[both].mean() - 1) < 0.05


@pytest.mark.slow
def test_new_solver_matches_the_paper_scheme_on_the_joint_cartpole():
    cartpole = get_system("cartpole")
    # 15^4: on 13^4 either solver leaves a start or so short of the cart's goal tolerance after 4 s
    new, old = _closed_loop_agreement(
        cartpole,
        InputTree.undecomposed(4, 2),
        {"num_points": 15},
        {"num_points": 15, "num_action_samples": 4, "max_iter": 40},
    )
    assert new.success.sum() >= old.success.sum()
    both = new.success & old.success
    assert abs(new.costs[both].mean() / old.costs[both].mean() - 1) < 0.05


def test_deterministic_improvement_beats_random_draws_on_the_biped():
    biped = get_system("biped")
    tree = parse_tree(BIPED_GA, biped)
    coordinate = solve(biped, tree, seed=0, num_points=9)
    drawn = solve(biped, tree, seed=0, num_points=9, improvement="random", max_iter=30)
    for a, b in zip(coordinate.solutions, drawn.solutions):
        assert a.converged
        # the same operator, so the better policy has the lower value at every grid node
        assert np.mean(a.value) <= np.mean(b.value) * (1 + 1e-9)


# ---- settings, reports, memory, files, interruption, torch ------------------------------------------


def test_settings_pick_the_solver_and_old_files_read_as_the_paper_scheme():
    biped = get_system("biped")
    assert Settings.for_system(biped).method == "semi_lagrangian"
    old = DecomposedPolicy.read_header(DATA / "policy_paper_0.1.0.npz")["settings"]
    del old["method"], old["h_max"]
    assert Settings.from_dict(old).method == "paper"
    with pytest.raises(ValueError, match="method must be one of"):
        Settings.for_system(biped, method="fast")
    with pytest.raises(ValueError, match="levels must be an integer >= 2"):
        Settings.for_system(biped, levels=1)
    with pytest.raises(TypeError, match="unknown solver options.*known:.*h_max"):
        solve("biped", BIPED_GA, hmax=0.1)


def test_nodes_report_convergence_in_the_policy_header(tmp_path):
    # every evaluation to value_tol: converged is then a last improvement that moved nothing and a final residual
    # within the tolerance (with the looser early evaluation, the improvement must also follow an exact one)
    policy = solve("biped", BIPED_GA, num_points=7, max_iter=2, early_value_tol=None)
    path = policy.save(tmp_path / "p.npz")
    header = json.loads(str(np.load(path, allow_pickle=False)["header"]))
    assert header["settings"]["method"] == "semi_lagrangian"
    for info, sol in zip(header["nodes"], policy.solutions):
        assert set(info) >= {"iterations", "sweeps", "policy_change", "value_residual", "converged"}
        assert info["converged"] == (info["policy_change"] <= 1e-3 and info["value_residual"] < 1e-6)
        assert sol.iterations <= 2
    for sol in solve("biped", BIPED_GA, num_points=7, max_iter=2).solutions:
        assert not sol.converged or (sol.policy_change <= 1e-3 and sol.value_residual < 1e-6)
    loaded = DecomposedPolicy.load(path)
    assert [s.policy_change for s in loaded.solutions] == [s.policy_change for s in policy.solutions]
    x = sample_states(get_system("biped"), 20, np.random.default_rng(0))
    assert np.array_equal(loaded(x), policy(x))


def test_a_node_that_cannot_fit_is_refused_before_anything_starts():
    quad = get_system("quadcopter")
    tree = (
        "[pi_{F_psi}(psi, dpsi), pi_{T, F_phi}(z, dz, phi, dphi, dy, dtheta), "
        "pi_{F_theta}(z, dz, phi, dphi, dy, theta, dtheta, dx, pi_{T, F_phi})]"
    )
    with pytest.raises(InsufficientMemory, match=r"node pi_\{F_theta\}.*needs .* bytes.*max_memory is .*--max-memory"):
        solve(quad, tree, max_memory=10**9, interpolation="multilinear")
    settings = Settings.for_system(quad, max_memory=None)
    with pytest.raises(InsufficientMemory, match="the available memory is"):
        check_memory(quad, parse_tree(tree, quad).solve_order, settings, available=10**6)


def test_interrupted_solve_keeps_the_finished_nodes():
    calls = []

    def stop(event):
        calls.append(event)
        if event.finished and event.index == 1:
            raise KeyboardInterrupt

    with pytest.raises(SolveInterrupted) as info:
        solve("biped", BIPED_GA, num_points=7, progress=stop)
    assert len(info.value.policy.solutions) == 2 and not info.value.policy.complete


def test_torch_backend_runs_the_new_solver_like_numpy():
    pytest.importorskip("torch")
    options = {"num_points": 7, "value_tol": 1e-9, "early_value_tol": None}  # every evaluation to 1e-9 on both
    ref = solve("cartpole", "[pi_{F}(x, dx), pi_{tau}(theta, dtheta)]", **options)
    dev = solve("cartpole", "[pi_{F}(x, dx), pi_{tau}(theta, dtheta)]", array_backend="torch", device="cpu", **options)
    for a, b in zip(ref.solutions, dev.solutions):
        assert np.allclose(a.value, b.value, rtol=1e-6, atol=1e-6 * np.abs(a.value).max())
        assert np.allclose(a.policy, b.policy, atol=1e-9 * np.ptp(get_system("cartpole").lims))


def test_one_node_run_exposes_its_transition():
    """The backup: a step of about one cell, clipped to [dt, h_max], discounted by gamma**(h/dt)."""
    problem = lq_problem(11)
    tree = InputTree.undecomposed(2, 1)
    run = SemiLagrangianRun(
        problem, tree.nodes[0], [], Settings.for_system(problem, h_max=0.05), np.random.default_rng(0)
    )
    points = np.array([[0.0, 1.0], [0.0, 0.0]])
    nxt, cost, disc = run.transition(points, np.zeros((2, 1)), np.zeros((2, 1, 1)))
    h = np.log(disc) / np.log(GAMMA) * DT
    # from (0, 1) the position moves at speed 1: one cell of p (0.2) would take 0.2 s, over h_max
    assert h[0] == pytest.approx(0.05) and nxt[0, 0] == pytest.approx(0.05, rel=0.02)
    # from the goal nothing moves: the longest step, no cost
    assert h[1] == pytest.approx(0.05) and cost[1] == 0 and np.all(nxt[:, 1] == 0)


def test_large_nodes_are_coarsened_and_read_their_descendants_by_interpolation(tmp_path):
    biped = get_system("biped")
    full = solve(biped, BIPED_GA, max_iter=3)
    capped = solve(biped, BIPED_GA, max_iter=3, max_node_points=150)
    for a, b in zip(full.solutions, capped.solutions):
        assert b.grid.size <= 150 and b.grid.dims == a.grid.dims
        if a.grid.size <= 150:
            assert b.grid.size == a.grid.size
        else:
            # the largest count loses two points at a time: odd counts keep the middle node
            assert b.grid.size < a.grid.size and np.all(b.grid.num_points % 2 == a.grid.num_points % 2)
    # F_r (l_r, dz) is coarsened while its child tau_l (l_r) is not: the child's table is interpolated
    F_r = capped.solution_for("F_r")
    assert tuple(F_r.grid.num_points) == (11, 13) and capped.solution_for("tau_l").grid.size == 13
    child = capped.solution_for("tau_l")
    node = parse_tree(BIPED_GA, biped).node_of_input(biped.input_index("F_r"))
    run = SemiLagrangianRun(biped, node, [child], capped.settings, np.random.default_rng(0))
    points, base = run._chunk(slice(0, run.grid.size))
    expected = np.interp(points[:, 0], child.grid.axes()[0], child.policy[:, 0])
    assert np.allclose(base[:, biped.input_index("tau_l")], expected)
    loaded = DecomposedPolicy.load(capped.save(tmp_path / "capped.npz"))
    x = sample_states(biped, 50, np.random.default_rng(1))
    assert np.array_equal(loaded(x), capped(x))
    # the paper scheme never coarsens, and refuses the semi-Lagrangian solver's setting by name
    assert Settings.for_system(biped, method="paper").node_points((0, 1)) == (13, 13)
    with pytest.raises(TypeError, match="'max_node_points' belongs to method='semi_lagrangian'"):
        Settings.for_system(biped, method="paper", max_node_points=10)


def test_files_written_before_the_new_solver_still_load_as_the_paper_scheme(tmp_path):
    # tests/data/policy_paper_0.1.0.npz, with its header as versions before the semi-Lagrangian solver wrote it:
    # no solver choice and no semi-Lagrangian fields, no convergence figures
    with np.load(DATA / "policy_paper_0.1.0.npz", allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    header = json.loads(str(arrays["header"]))
    old_keys = {"num_points", "num_action_samples", "max_iter", "max_policy_iter", "gtol", "stable_iterations"}
    old_keys |= {"u_max_tol", "u_mean_tol", "chunk_bytes", "dtype", "backend", "device"}
    header["settings"] = {k: v for k, v in header["settings"].items() if k in old_keys}
    for node in header["nodes"]:
        del node["policy_change"], node["value_residual"]
    arrays["header"] = np.array(json.dumps(header))
    np.savez(tmp_path / "old.npz", **arrays)
    old = DecomposedPolicy.load(tmp_path / "old.npz")
    assert old.settings.method == "paper" and np.isnan(old.solutions[0].policy_change)
    assert old.settings.solver.gtol == 2e-6 and old.settings.array_backend == "numpy"
    expected = json.loads((DATA / "policy_actions_0.1.0.json").read_text())
    assert np.allclose(old(np.array(expected["states"])), expected["paper"], rtol=0, atol=1e-12)


@pytest.mark.parametrize("method", ["semi_lagrangian", "paper"])
def test_policy_files_of_0_1_0_with_flat_settings_load_and_act_as_they_did(method, tmp_path):
    # written by 0.1.0 (every field of both solvers flat, "backend" for the array backend); the actions are
    # what 0.1.0 computed from them at the same states
    path = DATA / f"policy_{method}_0.1.0.npz"
    flat = DecomposedPolicy.read_header(path)["settings"]
    assert "backend" in flat and "h_max" in flat and "gtol" in flat and "solver" not in flat
    policy = DecomposedPolicy.load(path)
    settings = policy.settings
    assert settings.method == method and settings.array_backend == flat["backend"]
    assert settings.num_points == tuple(flat["num_points"]) and settings.max_iter == flat["max_iter"]
    own = {f: flat[f] for f in Settings.option_names(method) if f in flat and hasattr(settings.solver, f)}
    assert own and all(getattr(settings.solver, f) == value for f, value in own.items())
    expected = json.loads((DATA / "policy_actions_0.1.0.json").read_text())
    assert np.allclose(policy(np.array(expected["states"])), expected[method], rtol=0, atol=1e-12)
    # written again, the groups are stored and read back the same
    again = DecomposedPolicy.load(policy.save(tmp_path / "again.npz"))
    assert again.settings == settings and "solver" in DecomposedPolicy.read_header(tmp_path / "again.npz")["settings"]
