"""The true value error: a decomposition's DP policy evaluated on the full system's grid against the joint DP policy.

Truth: the optimal policy against itself (0 up to the evaluation's tolerance), a linear-quadratic pair whose
exact LQR value error ``err_lqr`` (the discounted CARE, docs/spec.md section 2) the DP must reproduce, blocks
that do not interact (error 0), exact means of multilinear functions, and the policy's own tables.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from decomp_gym import cli
from decomp_gym.estimate import estimate, true_value_error
from decomp_gym.estimate.true_error import closed_loop_true_error
from decomp_gym.synthesis import Grid, solve
from decomp_gym.synthesis.policy_evaluation import box_mean, evaluate_policy, grid_actions
from decomp_gym.systems.linear_kernel import LinearDynamics
from decomp_gym.systems.problem import ControlProblem
from decomp_gym.tree import InputTree, parse_tree

CUT = "[pi_{u1}(x1), pi_{u2}(x2)]"


def pair(points: int, coupling: float) -> ControlProblem:
    """Two scalar systems ``x1' = 0.5 x1 + c x2 + u1``, ``x2' = -0.3 x2 + c x1 + u2``; limits never bind in
    ``state_bounds`` (the inputs' limits are far beyond the LQR's inputs there)."""
    return ControlProblem(
        name="lq_pair",
        state_names=("x1", "x2"),
        input_names=("u1", "u2"),
        dynamics=LinearDynamics([[0.5, coupling], [coupling, -0.3]], np.eye(2)),
        goal=np.zeros(2),
        u0=np.zeros(2),
        Q=np.diag([1.0, 1.0]),
        R=np.diag([0.1, 0.1]),
        gamma=0.99,
        dt=0.01,
        limits=[[-2, 2], [-2, 2]],
        state_bounds=[[-1, 1], [-1, 1]],
        lims=[[-60, 60], [-60, 60]],
        num_points=[points, points],
        num_action_samples=[10, 10],
        max_iter=100,
        max_policy_iter=100,
        gtol=1e-8,
    )


@pytest.fixture(scope="module")
def coupled():
    system = pair(41, 1.0)
    return system, solve(system, InputTree.undecomposed(2, 2), seed=0), solve(system, CUT, seed=0)


def test_the_optimal_policy_has_no_true_value_error(coupled):
    system, optimal, _ = coupled
    cold = true_value_error(optimal, optimal, warm_start=False)  # sweeps from 0 back to V*
    warm = true_value_error(optimal, optimal)
    tol = optimal.settings.solver.value_tol
    assert cold.sweeps > warm.sweeps >= 1
    for got in (cold, warm):
        assert abs(got.err_true) <= 10 * tol * np.abs(optimal.solutions[0].value).max()
        assert abs(got.relative) <= 1e-4 and got.mean_value == pytest.approx(got.mean_optimal, rel=1e-5)


def test_cutting_a_coupling_costs_what_the_lqr_estimate_predicts(coupled):
    system, optimal, cut = coupled
    got = true_value_error(cut, optimal)
    lqr = estimate(system, parse_tree(CUT, system)).err_lqr
    # the estimate is exact for this linear problem without active limits: the DP's error is its discretisation
    assert got.err_true > 0 and 0.8 < lqr / got.err_true < 1.25, (lqr, got)
    assert got.relative > 0 and got.mean_value > got.mean_optimal


def test_a_decomposition_that_matches_uncoupled_blocks_loses_nothing():
    system = pair(41, 0.0)
    optimal = solve(system, InputTree.undecomposed(2, 2), seed=0)
    got = true_value_error(solve(system, CUT, seed=0), optimal)
    assert abs(got.err_true) <= 1e-4 * got.mean_optimal and abs(got.relative) <= 1e-4


def test_box_means_are_exact_for_multilinear_tables():
    rng = np.random.default_rng(3)
    grid = Grid((0, 1, 2), [-1.0, 0.0, 2.0], [1.0, 3.0, 4.0], [5, 4, 7])
    x = grid.points()
    a, b, c = rng.normal(size=3)
    table = 1.5 + a * x[:, 0] + b * x[:, 0] * x[:, 1] + c * x[:, 0] * x[:, 1] * x[:, 2]
    box = np.array([[-0.3, 0.9], [0.2, 2.5], [2.1, 3.3]])
    m = box.mean(axis=1)  # each factor's mean over its side
    assert box_mean(grid, table, box) == pytest.approx(1.5 + a * m[0] + b * m[0] * m[1] + c * np.prod(m), rel=1e-12)
    # a table that is not multilinear: the mean of its interpolant, by a fine midpoint rule
    table = np.sin(x).sum(axis=1) + x[:, 1] ** 2
    axes = [np.linspace(lo, hi, 121)[:-1] + (hi - lo) / 240 for lo, hi in box]
    mesh = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    assert box_mean(grid, table, box) == pytest.approx(grid.interpolate(table, mesh).mean(), rel=1e-4)
    with pytest.raises(ValueError, match="inside the grid"):
        box_mean(grid, table, [[-2, 0], [0, 1], [2, 3]])


def test_a_policy_is_read_at_the_grid_nodes_as_it_acts_there(coupled):
    system, optimal, cut = coupled
    grid = optimal.solutions[0].grid
    x = grid.points()
    assert np.allclose(grid_actions(cut, system, grid), cut(x), rtol=0, atol=1e-9)  # exact, up to round-off at x
    lqr = np.array([[3.0, 1.0], [1.0, 2.0]])
    got = grid_actions(lambda s: -s @ lqr.T, system, grid)
    assert np.allclose(got, np.clip(-x @ lqr.T, system.lims[:, 0], system.lims[:, 1]))
    with pytest.raises(ValueError, match="semi-Lagrangian"):
        evaluate_policy(system, cut, cut.settings.replace(method="paper", max_policy_iter=5, gtol=None))


def test_the_optimal_policy_must_be_a_complete_joint_solve(coupled):
    system, optimal, cut = coupled
    with pytest.raises(ValueError, match="joint policy"):
        true_value_error(optimal, cut)
    with pytest.raises(TypeError, match="DecomposedPolicy"):
        true_value_error(cut, lambda x: x)


def test_the_closed_loop_version_compares_discounted_costs_from_the_same_starts(coupled):
    system, optimal, cut = coupled
    got = closed_loop_true_error(cut, optimal, starts=20, seed=1, seconds=2.0)
    again = closed_loop_true_error(cut, optimal, starts=20, seed=1, seconds=2.0)
    figures = [{k: v for k, v in r.to_dict().items() if k != "seconds"} for r in (got, again)]
    assert figures[0] == figures[1]  # seeded starts, deterministic runs
    assert got.err_true_cl == pytest.approx((got.cost - got.optimal_cost) / got.optimal_cost)
    assert got.err_true_cl > 0 and got.success_rate == got.optimal_success_rate == 1.0
    assert closed_loop_true_error(optimal, optimal, starts=5).err_true_cl == 0.0


def test_true_error_on_the_command_line(tmp_path, capsys):
    joint, cut = tmp_path / "joint.npz", tmp_path / "cut.npz"
    base = ["--num-points", "9", "--quiet"]
    assert cli.main(["solve", "cartpole", "joint", "--out", str(joint), *base]) == 0
    assert cli.main(["solve", "cartpole", "[pi_{F}(x, dx), pi_{tau}(theta, dtheta)]", "--out", str(cut), *base]) == 0
    capsys.readouterr()
    argv = ["true-error", "cartpole", "--optimal", str(joint), "--policy", str(cut), "lqr"]
    assert cli.main([*argv, "--closed-loop", "--analytic", "--starts", "4", "--seconds", "1", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)["policies"]
    assert [r["policy"] for r in rows] == [str(cut), "lqr"] and "err_lqr" in rows[0] and "err_lqr" not in rows[1]
    assert all(r["closed_loop"]["starts"] == 4 and r["closed_loop"]["simulator"] == "analytic" for r in rows)
    # the same starts in the closed loop's MuJoCo env, at its 5 ms period: the model's costs to a few percent
    short = ["true-error", "cartpole", "--optimal", str(joint), "--policy", "lqr", "--closed-loop", "--starts", "2"]
    short += ["--seconds", "0.5", "--json"]
    runs = {}
    for simulator, extra in (("analytic", ["--analytic"]), ("env", [])):
        assert cli.main([*short, *extra]) == 0
        (runs[simulator],) = [r["closed_loop"] for r in json.loads(capsys.readouterr().out)["policies"]]
        assert runs[simulator]["simulator"] == simulator and runs[simulator]["starts"] == 2
    for key in ("cost", "optimal_cost"):
        assert runs["env"][key] == pytest.approx(runs["analytic"][key], rel=0.05)
    assert cli.main(argv) == 0
    assert len(capsys.readouterr().out.strip().splitlines()) == 2
    assert cli.main(["true-error", "cartpole", "--optimal", str(cut), "--policy", "lqr"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "joint policy" in err[0]


@pytest.mark.slow
def test_the_joint_cartpole_solve_agrees_with_the_paper_scheme_and_the_former_defaults():
    from decomp_gym.closedloop import lqr_policy
    from decomp_gym.systems import get_system

    # a coarse joint grid (9^4); the closed loops of both solvers agree on 15^4 (test_semi_lagrangian's slow test)
    cartpole = get_system("cartpole")
    joint = InputTree.undecomposed(4, 2)
    optimal = solve(cartpole, joint, seed=0, num_points=9)
    others = {
        "paper scheme": solve(cartpole, joint, seed=0, num_points=9, method="paper", num_action_samples=4, max_iter=40),
        "0.1.0 defaults": solve(cartpole, joint, seed=0, num_points=9, h_max=0.01, cost_quadrature="trapezoid"),
    }
    floor = 10 * optimal.settings.solver.value_tol * np.abs(optimal.solutions[0].value).max()
    for label, policy in others.items():
        got = true_value_error(policy, optimal)
        # evaluated alike, the earlier joint solves' policies are not better than the optimal one, and nearly as good
        assert -floor <= got.err_true and got.relative < 0.02, (label, got)
    lqr = true_value_error(lqr_policy(cartpole), optimal)  # the joint LQR, clipped: no swing-up plan
    assert lqr.relative > 0.05 and lqr.err_true > max(true_value_error(p, optimal).err_true for p in others.values())
