"""The semi-Lagrangian DP's boundary rule (``Settings.boundary``): docs/spec.md section 4's clip makes ``limits`` a wall that
stops a state at no cost; ``"exit"`` makes leaving them an absorbing failure, as the closed loop does.

The truth here is a double integrator whose goal sits next to the wall: from a state whose braking distance
(``v**2 / 2`` at full braking) reaches past the wall, every real run leaves the box, so its exit value is
bounded below by the exit discounted over the latest possible exit time; the clipped model stops it at the
wall for free. ``closedloop.simulate`` (which ends a run that leaves ``limits``) judges the policies.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from decomp_gym import cli
from decomp_gym.closedloop import simulate
from decomp_gym.synthesis import DecomposedPolicy, Settings, solve
from decomp_gym.synthesis.semi_lagrangian import SemiLagrangianRun, exit_value
from decomp_gym.synthesis.sl_backup import STORE
from decomp_gym.systems import get_system
from decomp_gym.systems.linear_kernel import LinearDynamics
from decomp_gym.systems.problem import ControlProblem
from decomp_gym.tree import InputTree

TOP, DT, GAMMA = 0.05, 0.01, 0.99


def wall_problem(points: int = 41, Q=((10.0, 0.0), (0.0, 0.01))) -> ControlProblem:
    """``p' = v, v' = u``, ``|u| <= 1``, the goal at 0 and the wall of ``limits`` at ``p = TOP``, just past it."""
    return ControlProblem(
        name="wall",
        state_names=("p", "v"),
        input_names=("u",),
        dynamics=LinearDynamics([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0]]),
        goal=[0.0, 0.0],
        u0=[0.0],
        Q=np.array(Q),
        R=np.eye(1) * 0.01,
        gamma=GAMMA,
        dt=DT,
        limits=[[-1.0, TOP], [-1.0, 1.0]],
        state_bounds=[[-1.0, TOP], [-1.0, 1.0]],
        lims=[[-1.0, 1.0]],
        num_points=[points, points],
        num_action_samples=[5],
        max_iter=50,
        max_policy_iter=10,
    )


@pytest.fixture(scope="module")
def wall_solutions():
    problem = wall_problem()
    tree = InputTree.undecomposed(2, 1)
    return problem, {b: solve(problem, tree, boundary=b) for b in ("clip", "exit")}


def _feasible_starts(problem: ControlProblem, count: int) -> np.ndarray:
    """Seeded starts from which full braking stops inside the box (with a margin): an in-box run exists."""
    rng = np.random.default_rng(0)
    x = np.column_stack([rng.uniform(-1.0, TOP, 4 * count), rng.uniform(-1.0, 1.0, 4 * count)])
    stop = x[:, 0] + x[:, 1] * np.abs(x[:, 1]) / 2
    return x[(stop < TOP - 0.02) & (stop > -0.98)][:count]


def test_the_clip_wall_gives_a_policy_that_leaves_and_exit_removes_it(wall_solutions):
    problem, policies = wall_solutions
    x0 = _feasible_starts(problem, 150)
    clip = simulate(policies["clip"], x0, problem, record=False)
    out = simulate(policies["exit"], x0, problem, record=False)
    # the clipped model brakes at the wall for free, so its policy drives through it
    assert clip.terminated.mean() > 0.5
    assert not out.terminated.any() and out.success.mean() >= 0.95
    assert out.costs.mean() < clip.costs.mean()


def test_exit_values_bound_the_clipped_ones_and_are_bounded_by_the_exit_value(wall_solutions):
    problem, policies = wall_solutions
    clip, out = policies["clip"].solutions[0], policies["exit"].solutions[0]
    assert clip.converged and out.converged
    B = exit_value(problem, [0, 1], [0], Settings.for_system(problem).solver.h_max)
    # the exit Bellman operator is the clipped one with V(clip(x')) raised to B, so its fixed point is higher
    assert np.all(out.value >= clip.value - 1e-5 * B)
    assert np.all(out.value <= B * (1 + 1e-9)) and out.value.max() > 0.99 * B
    # where full braking cannot stop before the wall, every run leaves by T = v - sqrt(v^2 - 2 (TOP - p)); a
    # margin of a few cells keeps the interpolation's smearing from the states that can still stop out of it
    p, v = (axis.ravel() for axis in np.meshgrid(*out.grid.axes(), indexing="ij"))
    doomed = (v > 0) & (p + v**2 / 2 > TOP + 0.2)
    assert doomed.sum() > 20
    latest = v[doomed] - np.sqrt(v[doomed] ** 2 - 2 * (TOP - p[doomed]))
    assert np.all(out.value[doomed] >= 0.95 * GAMMA ** (latest / DT) * B)
    # and the clipped model prices the same states at a few percent of that
    assert np.all(clip.value[doomed] < 0.05 * out.value[doomed])


def test_exit_value_is_the_worst_corner_held_for_ever():
    problem = wall_problem(Q=((2.0, 0.5), (0.5, 1.0)))  # not diagonal: the corners are searched
    p, v = np.meshgrid(np.linspace(-1.0, TOP, 201), np.linspace(-1.0, 1.0, 201))
    c_state = np.max(2.0 * p**2 + p * v + v**2)  # brute force over the box, corners included
    c_max = c_state + 0.01 * 1.0
    # the trapezoid without the discount inside a step bounds a step's cost by c_max h
    old = "trapezoid"
    assert exit_value(problem, [0, 1], [0], DT, old) == pytest.approx(c_max * DT / (1 - GAMMA), rel=1e-12)
    h = 0.05
    g = GAMMA ** (h / DT)
    assert exit_value(problem, [0, 1], [0], h, old) == pytest.approx(c_max * h / (1 - g), rel=1e-12)
    # a state outside the node (here v) and an input outside the subtree add nothing
    assert exit_value(problem, [0], [], DT, old) == pytest.approx(2.0 * DT / (1 - GAMMA), rel=1e-12)
    # the discounted quadrature bounds it by c_max h (1 + g) / 2; held for ever in steps of h
    assert exit_value(problem, [0, 1], [0], h) == pytest.approx(c_max * h * (1 + g) / 2 / (1 - g), rel=1e-12)
    assert exit_value(problem, [0, 1], [0], h) < exit_value(problem, [0, 1], [0], h, old)


@pytest.mark.parametrize("fused", [True, False])
def test_an_exit_backup_has_no_next_value_and_costs_the_exit(fused):
    problem = wall_problem(points=11)
    settings = Settings.for_system(problem, boundary="exit", fused=fused, exit_step=False)
    node = InputTree.undecomposed(2, 1).nodes[0]
    rng = np.random.default_rng(2)
    policy, value = rng.uniform(-1.0, 1.0, size=(121, 1)), rng.random(121)
    runs = {}
    for boundary in ("exit", "clip"):
        run = runs[boundary] = SemiLagrangianRun(problem, node, [], settings.replace(boundary=boundary), rng)
        assert (run.kernel is not None) == fused
        run.policy[:], run.value[:] = policy, value
        rows = slice(0, run.grid.size)
        run._backup(rows, mode=STORE) if fused else run._store(rows, *run._chunk(rows))
    run, clip = runs["exit"], runs["clip"]
    points, base = clip._chunk(slice(0, clip.grid.size))
    _, cost, disc = clip.transition(points, base, policy[:, None, :])
    # the step is exact for the double integrator: p + v h + u h^2 / 2, v + u h over the whole step h
    h = np.log(disc) / np.log(GAMMA) * DT
    (p, v), u = points.T, policy[:, 0]
    end = np.stack([p + v * h + u * h**2 / 2, v + u * h])
    box = problem.limits
    leaves = np.any((end < box[:, [0]]) | (end > box[:, [1]]), axis=0) & (np.arange(run.grid.size) != run.goal)
    assert 5 < leaves.sum() < run.grid.size // 2
    # an exit: no stencil weight; the cost to the exit plus the discounted exit value
    assert np.all(run.weight[leaves] == 0)
    assert np.allclose(run.cost[leaves], cost[leaves] + disc[leaves] * run.exit_value, rtol=1e-12)
    # the other backups are the clipped model's
    assert np.allclose(run.cost[~leaves], clip.cost[~leaves], rtol=1e-12)
    assert np.allclose(run.weight[~leaves], clip.weight[~leaves], rtol=1e-12)
    assert np.all(clip.weight[leaves].sum(axis=1) > 0)


def test_fused_and_numpy_paths_agree_on_exit():
    system = get_system("manipulator")
    tree = (
        "[pi_{tau_1, tau_2}(theta_1, theta_2, dtheta_1, dtheta_2), pi_{tau_3, tau_4}(theta_3, theta_4, dtheta_3, "
        "dtheta_4)]"
    )
    options = {"num_points": 7, "max_iter": 3, "boundary": "exit"}
    fused = solve(system, tree, seed=0, **options)
    reference = solve(system, tree, seed=0, fused=False, **options)
    clip = solve(system, tree, seed=0, **{**options, "boundary": "clip"})
    span = np.ptp(system.lims, axis=1)
    for a, b, c in zip(fused.solutions, reference.solutions, clip.solutions):
        assert (a.iterations, a.sweeps, a.converged) == (b.iterations, b.sweeps, b.converged)
        assert np.allclose(a.value, b.value, rtol=1e-9, atol=1e-12 * np.abs(b.value).max())
        assert np.allclose(a.policy, b.policy, rtol=0, atol=1e-9 * span[list(a.inputs)].min())
        assert not np.allclose(a.value, c.value, rtol=1e-3)  # the arm does leave its rate box


def test_boundary_is_recorded_and_files_without_it_clip(tmp_path):
    problem = wall_problem(points=9)
    policy = solve(problem, InputTree.undecomposed(2, 1), boundary="exit", max_iter=2)
    path = policy.save(tmp_path / "exit.npz")
    assert DecomposedPolicy.read_header(path)["settings"]["solver"]["boundary"] == "exit"
    loaded = DecomposedPolicy.load(path, system=problem)
    assert loaded.settings.solver.boundary == "exit"
    assert np.array_equal(loaded.solutions[0].value, policy.solutions[0].value)
    with np.load(path, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    header = json.loads(str(arrays["header"]))
    del header["settings"]["solver"]["boundary"]
    arrays["header"] = np.array(json.dumps(header))
    np.savez(tmp_path / "old.npz", **arrays)
    assert DecomposedPolicy.load(tmp_path / "old.npz", system=problem).settings.solver.boundary == "clip"
    assert Settings.for_system(problem).solver.boundary == "clip"


def test_a_bad_boundary_names_the_value_and_the_known_ones(capsys):
    with pytest.raises(ValueError, match=r"boundary must be one of \['clip', 'exit'\], got 'wall'"):
        Settings.for_system(get_system("cartpole"), boundary="wall")
    assert cli.main(["solve", "cartpole", "joint", "--boundary", "wall"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "'wall'" in err[0] and "clip" in err[0] and "exit" in err[0]


def test_solve_takes_the_boundary_flag(tmp_path, capsys):
    out = tmp_path / "p.npz"
    code = cli.main(
        ["solve", "cartpole", "joint", "--num-points", "5", "--max-iter", "2", "--boundary", "exit", "--quiet"]
        + ["--out", str(out)]
    )
    assert code == 0
    assert DecomposedPolicy.read_header(out)["settings"]["solver"]["boundary"] == "exit"


def test_the_torch_backend_evaluates_exits_like_numpy():
    pytest.importorskip("torch")
    problem = wall_problem(points=21)
    options = {"boundary": "exit", "value_tol": 1e-9}
    ref = solve(problem, InputTree.undecomposed(2, 1), **options)
    dev = solve(problem, InputTree.undecomposed(2, 1), array_backend="torch", device="cpu", **options)
    a, b = ref.solutions[0], dev.solutions[0]
    assert np.allclose(a.value, b.value, rtol=1e-6, atol=1e-6 * np.abs(a.value).max())
    assert np.allclose(a.policy, b.policy, atol=1e-9)
