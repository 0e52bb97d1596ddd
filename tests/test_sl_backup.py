"""The fused compiled backup against the solver's numpy path (itself checked against the discounted CARE and
the paper scheme), on the systems with compiled dynamics, and its refusals."""

from __future__ import annotations

import numpy as np
import pytest

from decomp_gym.synthesis import Settings, sl_stencils, solve
from decomp_gym.synthesis.semi_lagrangian import SemiLagrangianRun
from decomp_gym.synthesis.sl_backup import STORE
from decomp_gym.systems import get_system
from decomp_gym.systems.linear_kernel import LinearDynamics, linear_rates
from decomp_gym.systems.problem import ControlProblem
from decomp_gym.systems.rates_kernel import kernel_of
from decomp_gym.tree import InputTree, parse_tree

CASES = {
    # a 5-D node read by simplex interpolation, below it a 2-D node by multilinear; the quadcopter's own dt
    "quadcopter": (
        "[pi_{F_psi}(psi, dpsi), pi_{T}(z, dz), pi_{F_phi}(z, dz, phi, dphi, dy, pi_{T})"
        ", pi_{F_theta}(theta, dtheta, dx)]",
        {"num_points": [5, 5, 5, 7, 5, 5, 5, 5, 5, 7], "h_max": 0.05},
    ),
    # two inputs on one node: the search goes input by input
    "biped": (
        "[pi_{F_r, tau_r}(l_r, alpha_r, theta), pi_{F_l, tau_l}(dx, dz, dtheta)]",
        {"num_points": 7, "max_iter": 4},
    ),
    "manipulator": (
        "[pi_{tau_1, tau_2}(theta_1, theta_2, dtheta_1, dtheta_2), pi_{tau_3, tau_4}(theta_3, theta_4, dtheta_3, dtheta_4)]",
        {"num_points": 7, "max_iter": 3},
    ),
}


SEARCHES = {"coordinate": {}, "grid": {"improvement": "grid", "levels": 4}, "local": {"local_search": True}}


@pytest.mark.parametrize(
    ("name", "search"), [(name, "coordinate") for name in sorted(CASES)] + [("biped", "grid"), ("biped", "local")]
)
def test_fused_backup_gives_the_numpy_paths_policy_and_value(name, search):
    system = get_system(name)
    tree, options = CASES[name]
    options = {**options, **SEARCHES[search]}
    assert kernel_of(system.dynamics) is not None
    fused = solve(system, tree, seed=0, **options)
    reference = solve(system, tree, seed=0, fused=False, **options)
    span = np.ptp(system.lims, axis=1)
    for a, b in zip(fused.solutions, reference.solutions):
        assert (a.iterations, a.sweeps, a.converged) == (b.iterations, b.sweeps, b.converged)
        # the same search on the same numbers: equal up to round-off (a tie could flip a level; none here)
        assert np.allclose(a.value, b.value, rtol=1e-9, atol=1e-12 * np.abs(b.value).max())
        assert np.allclose(a.policy, b.policy, rtol=0, atol=1e-9 * span[list(a.inputs)].min())


def test_fused_stencils_and_costs_are_the_numpy_transitions():
    system = get_system("quadcopter")
    tree = parse_tree(CASES["quadcopter"][0], system)
    node = tree.node_of_input(system.input_index("F_theta"))
    settings = Settings.for_system(system, num_points=5, h_max=0.05)
    rng = np.random.default_rng(3)
    fused = SemiLagrangianRun(system, node, [], settings, rng)
    fused.policy[:] = rng.uniform(*system.lims[system.input_index("F_theta")], size=fused.policy.shape)
    fused.value[:] = rng.random(fused.grid.size)
    rows = slice(0, fused.grid.size)
    fused._backup(rows, mode=STORE)
    points, base = fused._chunk(rows)
    nxt, cost, disc = fused.transition(points, base, fused.policy[:, None, :])
    goal = np.arange(fused.grid.size) == fused.goal
    assert np.allclose(fused.cost[~goal], cost[~goal], rtol=1e-12) and fused.cost[goal] == 0
    # the stored stencil reads the table at the next state, discounted
    read = np.sum(fused.weight * fused.value[fused.index], axis=1)
    out = np.empty(nxt.shape[1])
    sl_stencils.interpolate(np.ascontiguousarray(nxt), *fused._grid_args(), fused.value, out)
    assert np.allclose(read[~goal], (disc * out)[~goal], rtol=1e-12) and np.all(fused.weight[goal] == 0)


def test_linear_dynamics_and_its_compiled_twin():
    rng = np.random.default_rng(0)
    A, B = rng.normal(size=(3, 3)), rng.normal(size=(3, 2))
    f = LinearDynamics(A, B)
    x, u = rng.normal(size=(7, 3)), rng.normal(size=(7, 2))
    assert np.allclose(f(x, u), x @ A.T + u @ B.T)
    out = np.empty((3, 7))
    kind, params = kernel_of(f)
    linear_rates(np.ascontiguousarray(x.T), np.ascontiguousarray(u.T), params, out)
    assert np.allclose(out.T, x @ A.T + u @ B.T)
    # complex-safe, so the complex-step Jacobians are the matrices themselves
    Jx, Ju = _linear(f).jacobians()
    assert np.allclose(Jx, A, atol=1e-14) and np.allclose(Ju, B, atol=1e-14)
    with pytest.raises(ValueError, match=r"A must be \(n, n\) and B \(n, m\)"):
        LinearDynamics(np.eye(2), np.ones((3, 1)))


def _linear(f):
    return ControlProblem(
        name="lin3",
        state_names=("a", "b", "c"),
        input_names=("u", "v"),
        dynamics=f,
        goal=np.zeros(3),
        u0=np.zeros(2),
        Q=np.eye(3),
        R=np.eye(2) * 0.1,
        gamma=0.99,
        dt=0.01,
        limits=[[-1, 1]] * 3,
        state_bounds=[[-0.5, 0.5]] * 3,
        lims=[[-1, 1]] * 2,
        num_points=[5, 5, 5],
        num_action_samples=[4, 4],
        max_iter=20,
        max_policy_iter=20,
    )


def test_a_backup_that_is_not_finite_names_the_node():
    A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, np.nan], [0.0, 0.0, -1.0]])
    problem = _linear(LinearDynamics(A, np.ones((3, 2))))
    with pytest.raises(FloatingPointError, match=r"node pi_\{u, v\}\(a, b, c\).*not finite"):
        solve(problem, InputTree.undecomposed(3, 2))


def test_fused_is_a_checked_setting():
    with pytest.raises(ValueError, match="fused must be True or False"):
        Settings.for_system(get_system("biped"), fused="yes")
