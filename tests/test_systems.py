"""Tests of the robot models against docs/spec.md section 3 and independent derivations."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from decomp_gym.systems import (
    ControlProblem,
    available_systems,
    biped,
    cartpole,
    get_system,
    manipulator,
    quadcopter,
)
from decomp_gym.systems.arm_kernel import BLOCK, _sincos, arm_block, arm_workspace
from decomp_gym.systems.manipulator_model import manipulator_dynamics
from decomp_gym.systems.quadcopter_model import euler_rate_matrix, euler_rate_matrix_dot

ALL = available_systems()


def _sample(problem: ControlProblem, rng: np.random.Generator):
    """One state uniform in ``limits`` and one input uniform in ``lims``."""
    x = rng.uniform(problem.limits[:, 0], problem.limits[:, 1])
    u = rng.uniform(problem.lims[:, 0], problem.lims[:, 1])
    return x, u


def _sample_batch(problem: ControlProblem, rng: np.random.Generator, k: int):
    x = rng.uniform(problem.limits[:, 0], problem.limits[:, 1], size=(k, problem.n))
    u = rng.uniform(problem.lims[:, 0], problem.lims[:, 1], size=(k, problem.m))
    return x, u


def _central_jacobian(problem: ControlProblem, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Fourth-order central differences of f in (x, u), one batched call."""
    n = problem.n
    z = np.concatenate([x, u])
    h = 1e-3 * np.maximum(1.0, np.abs(z))
    steps = np.diag(h)
    pts = np.stack([z + 2 * steps, z + steps, z - steps, z - 2 * steps])  # (4, n+m, n+m)
    F = problem.f(pts[..., :n], pts[..., n:])  # (4, n+m, n)
    return ((8 * (F[1] - F[2]) - (F[0] - F[3])) / (12 * h[:, None])).T


# ---------------------------------------------------------------- registry


def test_registry_names():
    assert ALL == ["biped", "manipulator", "manipulator2", "manipulator3", "manipulator4", "quadcopter", "cartpole"]
    assert get_system("manipulator").n == 8
    assert get_system("manipulator", n_links=3).name == "manipulator3"
    assert get_system("manipulator2").n == 4
    assert get_system("manipulator4").name == "manipulator"


def test_unknown_system_lists_names():
    with pytest.raises(ValueError, match="unknown system 'pendulum'.*biped.*cartpole"):
        get_system("pendulum")


def test_unknown_option_rejected():
    with pytest.raises(TypeError, match="n_links"):
        get_system("biped", n_links=3)
    with pytest.raises(TypeError, match="n_links"):
        get_system("manipulator2", n_links=3)
    with pytest.raises(ValueError, match="n_links must be one of"):
        manipulator(5)


@pytest.mark.parametrize("name", ALL)
def test_problem_pickles(name):
    p = get_system(name)
    q = pickle.loads(pickle.dumps(p))
    x, u = _sample(p, np.random.default_rng(1))
    np.testing.assert_array_equal(q.f(x, u), p.f(x, u))


# ---------------------------------------------------------------- generic properties


@pytest.mark.parametrize("name", ALL)
def test_complex_step_matches_central_differences(name):
    """The complex step is exact to round-off; 4th-order differences with h = 1e-3 |z| are good to ~1e-9.

    A dynamics function that drops imaginary parts (abs, clip, real casts) would fail this by O(1).
    """
    p = get_system(name)
    rng = np.random.default_rng(0)
    for _ in range(6):
        x, u = _sample(p, rng)
        if name == "biped":  # keep the central differences off the contact switches
            x[0] = rng.uniform(0.85, 1.14)
        A, B = p.jacobians(x, u)
        J = np.hstack([A, B])
        Jfd = _central_jacobian(p, x, u)
        scale = np.abs(J).max(axis=1, keepdims=True)
        np.testing.assert_array_less(np.abs(J - Jfd), 1e-6 * np.abs(J) + 1e-8 * scale + 1e-300)


@pytest.mark.parametrize("name", ALL)
def test_batched_equals_per_sample(name):
    p = get_system(name)
    x, u = _sample_batch(p, np.random.default_rng(2), 12)
    x = x.reshape(3, 4, p.n)
    u = u.reshape(3, 4, p.m)
    batched = p.f(x, u)
    assert batched.shape == (3, 4, p.n)
    for i in range(3):
        for j in range(4):
            np.testing.assert_allclose(batched[i, j], p.f(x[i, j], u[i, j]), rtol=1e-13, atol=1e-13)
    # broadcasting one input over a batch of states
    np.testing.assert_allclose(p.f(x[0], u[0, 0]), p.f(x[0], np.broadcast_to(u[0, 0], (4, p.m))), rtol=1e-13)


@pytest.mark.parametrize("name", ALL)
def test_goal_is_equilibrium(name):
    p = get_system(name)
    residual = np.abs(p.f(p.goal, p.u0)).max()
    assert residual < 1e-12, residual


@pytest.mark.parametrize("name", ALL)
def test_goal_and_bounds_consistent(name):
    p = get_system(name)
    assert np.all(p.limits[:, 0] <= p.goal) and np.all(p.goal <= p.limits[:, 1])
    inside = (p.state_bounds[:, 0] <= p.goal) & (p.goal <= p.state_bounds[:, 1])
    # the spec's biped box S sits beside the goal in alpha_r: [pi/2 + 0.3, pi/2 + 0.4] vs. goal 1.834 = pi/2 + 0.264.
    expected_outside = ["alpha_r"] if name == "biped" else []
    assert [s for s, ok in zip(p.state_names, inside) if not ok] == expected_outside
    assert np.all(p.lims[:, 0] <= p.u0) and np.all(p.u0 <= p.lims[:, 1])
    within = (p.limits[:, 0] <= p.state_bounds[:, 0]) & (p.state_bounds[:, 1] <= p.limits[:, 1])
    # the spec's quadcopter box S reaches +-pi/4 in roll and pitch, beyond the DP grid's +-0.7.
    expected_beyond = ["phi", "theta"] if name == "quadcopter" else []
    assert [s for s, ok in zip(p.state_names, within) if not ok] == expected_beyond


# ---------------------------------------------------------------- the spec's numbers


def test_biped_spec_numbers():
    p = biped()
    assert p.state_names == ("l_r", "alpha_r", "dx", "dz", "theta", "dtheta")
    assert p.input_names == ("F_r", "F_l", "tau_r", "tau_l")
    assert p.parameters == {"m": 72.0, "I": 3.0, "d": 0.2, "df": 0.5, "l0": 1.15, "g": 9.81}
    np.testing.assert_allclose(p.goal, [0.96, 1.8342500616, 0, 0, 0, 0], atol=1e-10)
    np.testing.assert_array_equal(p.u0, [365.7807799922, 365.7807799922, 0, 0])
    np.testing.assert_array_equal(np.diag(p.Q), [350, 700, 1.5, 1.5, 500, 5])
    np.testing.assert_array_equal(np.diag(p.R), [1e-6, 1e-6, 1e-5, 1e-5])
    assert p.lam == pytest.approx(1.0) and p.gamma == 0.999 and p.dt == 1e-3
    np.testing.assert_allclose(p.lims, [[0, 3 * 72 * 9.81]] * 2 + [[-0.25 * 72 * 9.81, 0.25 * 72 * 9.81]] * 2)
    np.testing.assert_allclose(p.lims[0], [0, 2118.96])
    np.testing.assert_allclose(p.limits[1], [np.pi / 2, np.pi / 2 + 0.6])
    np.testing.assert_allclose(p.state_bounds[1], [np.pi / 2 + 0.3, np.pi / 2 + 0.4])
    np.testing.assert_allclose(p.limits[4], [-np.pi / 8, np.pi / 8])
    np.testing.assert_array_equal(p.num_points, [13, 13, 14, 19, 14, 21])
    np.testing.assert_array_equal(p.num_action_samples, [5, 5, 5, 5])
    assert (p.max_iter, p.max_policy_iter, p.gtol) == (1000, 100, 2e-6)


def test_manipulator_spec_numbers():
    p = manipulator()
    assert p.name == "manipulator"
    assert p.state_names == tuple(f"theta_{i}" for i in range(1, 5)) + tuple(f"dtheta_{i}" for i in range(1, 5))
    assert p.input_names == ("tau_1", "tau_2", "tau_3", "tau_4")
    assert p.parameters["m"] == (5.4, 1.8, 0.6, 0.2) and p.parameters["l"] == (0.2, 0.5, 0.25, 0.125)
    np.testing.assert_array_equal(p.goal, [np.pi, 0, 0, 0, 0, 0, 0, 0])
    np.testing.assert_array_equal(p.u0, 0)
    np.testing.assert_array_equal(np.diag(p.Q), [4, 4, 4, 4, 0.1, 0.1, 0.1, 0.1])
    np.testing.assert_array_equal(np.diag(p.R), [0.002, 0.004, 0.024, 0.144])
    assert p.lam == pytest.approx(3.0)
    np.testing.assert_array_equal(p.lims, [[-24, 24], [-15, 15], [-7.5, 7.5], [-1, 1]])
    t = np.pi / 3
    np.testing.assert_allclose(p.state_bounds, [[np.pi - t, np.pi + t]] + [[-t, t]] * 3 + [[-0.5, 0.5]] * 4)
    half = np.pi / 2
    np.testing.assert_allclose(p.limits, [[half, 3 * half]] + [[-half, half]] * 3 + [[-1.5, 1.5]] * 4)
    np.testing.assert_array_equal(p.num_points, [17] * 4 + [13] * 4)
    np.testing.assert_array_equal(p.num_action_samples, [12, 8, 3, 2])
    assert (p.max_iter, p.max_policy_iter, p.gtol) == (2000, 100, 1e-5)


@pytest.mark.parametrize("n", [2, 3])
def test_small_manipulators_are_prefixes_of_the_4_link_preset(n):
    p, full = manipulator(n), manipulator(4)
    idx = list(range(n)) + list(range(4, 4 + n))
    assert p.n == 2 * n and p.m == n
    assert p.parameters["m"] == full.parameters["m"][:n]
    np.testing.assert_array_equal(p.Q, full.Q[np.ix_(idx, idx)])
    np.testing.assert_array_equal(p.R, full.R[:n, :n])
    np.testing.assert_array_equal(p.lims, full.lims[:n])
    np.testing.assert_array_equal(p.limits, full.limits[idx])
    np.testing.assert_array_equal(p.state_bounds, full.state_bounds[idx])
    np.testing.assert_array_equal(p.num_points, full.num_points[idx])
    np.testing.assert_array_equal(p.num_action_samples, full.num_action_samples[:n])


def test_quadcopter_spec_numbers():
    p = quadcopter()
    assert p.state_names == ("z", "phi", "theta", "psi", "dx", "dy", "dz", "dphi", "dtheta", "dpsi")
    assert p.input_names == ("T", "F_phi", "F_theta", "F_psi")
    mg = 0.5 * 9.81
    np.testing.assert_array_equal(p.goal, [1, 0, 0, 0, 0, 0, 0, 0, 0, 0])
    np.testing.assert_allclose(p.u0, [mg, 0, 0, 0])
    np.testing.assert_array_equal(np.diag(p.Q), [5, 0.001, 0.001, 5, 0.5, 0.5, 0.05, 0.075, 0.075, 0.05])
    np.testing.assert_array_equal(np.diag(p.R), [0.002, 0.01, 0.01, 0.004])
    assert p.lam == pytest.approx(1.0) and p.dt == 2.5e-4
    np.testing.assert_allclose(p.lims, [[0, 2 * mg], [-mg / 4, mg / 4], [-mg / 4, mg / 4], [-mg / 8, mg / 8]])
    np.testing.assert_allclose(p.limits[3], [-np.pi, np.pi])
    np.testing.assert_allclose(p.state_bounds[1:4], [[-np.pi / 4, np.pi / 4]] * 3)
    np.testing.assert_array_equal(p.num_points, [7, 7, 7, 35, 7, 7, 7, 11, 11, 35])
    np.testing.assert_array_equal(p.num_action_samples, [40] * 4)
    assert (p.max_iter, p.max_policy_iter, p.gtol) == (5000, 800, None)
    assert p.parameters["I"] == (4.86e-3, 4.86e-3, 8.8e-3) and p.parameters["k_M"] == 0.0382550336


def test_cartpole_spec_numbers():
    p = cartpole()
    assert p.state_names == ("x", "dx", "theta", "dtheta") and p.input_names == ("F", "tau")
    np.testing.assert_array_equal(p.goal, [0, 0, np.pi, 0])
    np.testing.assert_array_equal(np.diag(p.Q), [25, 0.02, 25, 0.02])
    np.testing.assert_array_equal(np.diag(p.R), [1e-3, 1e-3])
    np.testing.assert_allclose(p.limits, [[-1.5, 1.5], [-3, 3], [0, 2 * np.pi], [-3, 3]])
    np.testing.assert_array_equal(p.num_points, [31] * 4)
    np.testing.assert_array_equal(p.num_action_samples, [12, 12])
    assert (p.max_iter, p.max_policy_iter, p.gtol, p.gamma) == (1000, 100, 2e-6, 0.997)


# ---------------------------------------------------------------- biped


def _biped_newton(x, u, m=72.0, I=3.0, d=0.2, df=0.5, l0=1.15, g=9.81):  # noqa: E741
    """Independent biped: forces as vectors from the feet to the hip, moments by cross products."""
    l_r, a, dx, dz, th, dth = x
    hip = l_r * np.array([np.cos(a), np.sin(a)])
    com = hip + d * np.array([-np.sin(th), np.cos(th)])
    force = np.array([0.0, -m * g])
    torque = 0.0
    for foot, F, tau in ((np.zeros(2), u[0], u[2]), (np.array([-df, 0.0]), u[1], u[3])):
        leg = hip - foot
        length = np.linalg.norm(leg)
        if length > l0:
            continue
        e = leg / length
        push = F * e + (tau / length) * np.array([e[1], -e[0]])
        r = hip - com
        force += push
        torque += tau + r[0] * push[1] - r[1] * push[0]
    hip_vel = np.array([dx, dz]) + d * dth * np.array([np.cos(th), np.sin(th)])
    # polar rates of the hip from its Cartesian velocity
    J = np.array([[np.cos(a), -l_r * np.sin(a)], [np.sin(a), l_r * np.cos(a)]])
    dl, da = np.linalg.solve(J, hip_vel)
    return np.array([dl, da, force[0] / m, force[1] / m, dth, torque / I]), com


def test_biped_matches_vector_mechanics():
    p = biped()
    rng = np.random.default_rng(3)
    for _ in range(20):
        x, u = _sample(p, rng)
        expected, _ = _biped_newton(x, u)
        np.testing.assert_allclose(p.f(x, u), expected, rtol=1e-10, atol=1e-10)


def test_biped_com_velocity_is_consistent():
    """d/dt of the COM computed from (l_r, alpha_r, theta) equals the state's (dx, dz)."""
    p = biped()
    rng = np.random.default_rng(4)
    x, u = _sample(p, rng)
    com = lambda s: _biped_newton(s, u)[1]  # noqa: E731
    h = 1e-6
    xdot = p.f(x, u)
    vel = (com(x + h * xdot) - com(x - h * xdot)) / (2 * h)
    np.testing.assert_allclose(vel, x[2:4], rtol=1e-7, atol=1e-8)


def test_biped_equilibrium_force_is_half_the_weight_along_the_legs():
    p = biped()
    F = 72 * 9.81 / (2 * np.sin(p.goal[1]))
    assert p.u0[0] == pytest.approx(F, rel=1e-12)


@pytest.mark.parametrize(
    "state, leg",
    [([1.2, 1.9, 0.1, -0.2, 0.1, 0.3], "r"), ([1.1, np.pi / 2, 0.1, -0.2, 0.1, 0.3], "l")],
)
def test_biped_leg_beyond_l0_pushes_nothing(state, leg):
    p = biped()
    x = np.array(state)
    hx, hz = x[0] * np.cos(x[1]), x[0] * np.sin(x[1])
    lengths = {"r": x[0], "l": np.hypot(hx + 0.5, hz)}
    assert lengths[leg] > 1.15 and lengths["l" if leg == "r" else "r"] < 1.15
    u = np.array([500.0, 400.0, 30.0, -20.0])
    off = u.copy()
    idx = [0, 2] if leg == "r" else [1, 3]
    off[idx] = 0
    np.testing.assert_array_equal(p.f(x, u), p.f(x, off))
    other = u.copy()
    other[[1, 3] if leg == "r" else [0, 2]] = 0
    np.testing.assert_array_equal(p.f(x, other), p.f(x, 0 * u))  # only the off leg's inputs: nothing
    assert not np.allclose(p.f(x, u), p.f(x, 0 * u))  # the leg in contact still pushes
    # gravity alone when both legs are off
    far = np.array([1.25, np.pi / 2, 0, 0, 0, 0])
    np.testing.assert_allclose(p.f(far, u), [0, 0, 0, -9.81, 0, 0])


# ---------------------------------------------------------------- manipulator


def _arm_energy_terms(theta, dtheta, masses, lengths, g=9.81):
    """Independent forward kinematics: kinetic and potential energy by summing over rods."""
    q = -np.pi / 2
    dq = 0.0
    joint = np.zeros(2, dtype=np.result_type(theta, float))
    joint_vel = np.zeros(2, dtype=np.result_type(theta, dtheta, float))
    T = 0.0
    V = 0.0
    for k, (m, l) in enumerate(zip(masses, lengths)):  # noqa: E741
        q = q + theta[k]
        dq = dq + dtheta[k]
        axis = np.array([np.cos(q), np.sin(q)])
        axis_dot = dq * np.array([-np.sin(q), np.cos(q)])
        com = joint + 0.5 * l * axis
        com_vel = joint_vel + 0.5 * l * axis_dot
        T = T + 0.5 * m * (com_vel @ com_vel) + 0.5 * (m * l**2 / 12) * dq**2
        V = V + m * g * com[1]
        joint = joint + l * axis
        joint_vel = joint_vel + l * axis_dot
    return T, V


def _arm_acceleration_from_energy(theta, dtheta, tau, masses, lengths, g=9.81):
    """Euler-Lagrange from the energies alone: M by polarisation, N and C by complex steps."""
    n = len(theta)
    eye = np.eye(n)
    cs = 1e-30

    def kinetic(th, dth):
        return _arm_energy_terms(th, dth, masses, lengths, g)[0]

    def mass(th):
        diag = [kinetic(th, eye[i]) for i in range(n)]
        return np.array(
            [
                [kinetic(th, eye[i] + eye[j]) - diag[i] - diag[j] if i != j else 2 * diag[i] for j in range(n)]
                for i in range(n)
            ]
        )

    M = mass(theta).real
    N = np.array(
        [np.imag(_arm_energy_terms(theta + 1j * cs * eye[a], dtheta, masses, lengths, g)[1]) / cs for a in range(n)]
    )
    Mdot = np.imag(mass(theta + 1j * cs * dtheta)) / cs
    dT = np.array([np.imag(kinetic(theta + 1j * cs * eye[a], dtheta)) / cs for a in range(n)])
    c = Mdot @ dtheta - dT
    return np.linalg.solve(M, tau - c - N)


@pytest.mark.parametrize("n", [2, 3, 4])
def test_manipulator_matches_euler_lagrange_of_independent_energy(n):
    p = manipulator(n)
    rng = np.random.default_rng(5 + n)
    for _ in range(5):
        x, u = _sample(p, rng)
        expected = _arm_acceleration_from_energy(x[:n], x[n:], u, p.parameters["m"], p.parameters["l"])
        f = p.f(x, u)
        np.testing.assert_array_equal(f[:n], x[n:])
        np.testing.assert_allclose(f[n:], expected, rtol=1e-9, atol=1e-9 * np.abs(expected).max())


def test_two_link_closed_form():
    """Textbook double pendulum of uniform rods (e.g. Spong), theta from hanging down."""
    p = manipulator(2)
    m1, m2 = p.parameters["m"]
    l1, l2 = p.parameters["l"]
    g = 9.81
    c1, c2 = l1 / 2, l2 / 2
    I1, I2 = m1 * l1**2 / 12, m2 * l2**2 / 12
    rng = np.random.default_rng(9)
    for _ in range(10):
        x, u = _sample(p, rng)
        t1, t2, d1, d2 = x
        M12 = I2 + m2 * (c2**2 + l1 * c2 * np.cos(t2))
        M = np.array(
            [[I1 + I2 + m1 * c1**2 + m2 * (l1**2 + c2**2 + 2 * l1 * c2 * np.cos(t2)), M12], [M12, I2 + m2 * c2**2]]
        )
        h = m2 * l1 * c2 * np.sin(t2)
        C = np.array([-h * (2 * d1 * d2 + d2**2), h * d1**2])
        N2 = m2 * c2 * g * np.sin(t1 + t2)
        N = np.array([(m1 * c1 + m2 * l1) * g * np.sin(t1) + N2, N2])
        np.testing.assert_allclose(p.f(x, u)[2:], np.linalg.solve(M, u - C - N), rtol=1e-10, atol=1e-10)


def _reference_arm(p: ControlProblem):
    """The plain-numpy arm (``np.linalg.solve`` on the relative-angle M, C, N)."""
    return lambda x, u: manipulator_dynamics(x, u, p.parameters["m"], p.parameters["l"], p.parameters["g"])


@pytest.mark.parametrize("n", [2, 3, 4])
def test_compiled_arm_matches_the_numpy_reference(n):
    """The compiled kernel (absolute angles, Cholesky, its own sin/cos) against the numpy reference."""
    p = manipulator(n)
    ref = _reference_arm(p)
    rng = np.random.default_rng(20 + n)
    wide = p.limits + np.array([-2.0, 2.0]) * (p.limits[:, 1:] - p.limits[:, :1])
    x = rng.uniform(wide[:, 0], wide[:, 1], size=(3000, 2 * n))  # more than one kernel block, a partial last one
    u = rng.uniform(2 * p.lims[:, 0], 2 * p.lims[:, 1], size=(3000, n))
    expected = ref(x, u)
    scale = np.abs(expected).max(axis=0)
    for xs, us in ((x, u), (np.asfortranarray(x), np.asfortranarray(u))):
        got = p.f(xs, us)
        assert got.shape == expected.shape
        worst = (np.abs(got - expected) / scale).max()  # relative to each derivative's magnitude
        assert worst < 1e-12, worst
    # leading batch dimensions, one input broadcast over many states, read-only input
    got = p.f(x[:12].reshape(3, 4, 2 * n), u[0])
    np.testing.assert_allclose(got, ref(x[:12], u[0]).reshape(3, 4, 2 * n), rtol=1e-12, atol=1e-12 * scale.max())
    np.testing.assert_allclose(p.f(p.goal, p.u0), ref(p.goal, p.u0), atol=1e-12)


@pytest.mark.parametrize("n", [2, 4])
def test_fused_runner_arm_block_matches_the_reference_dynamics(n):
    """The allocation-free block kernel of the fused closed-loop runner against the numpy reference (to 1e-12
    of each derivative's magnitude) and, bit for bit, against the problem's own ``f``."""
    p = manipulator(n)
    rng = np.random.default_rng(40 + n)
    wide = p.limits + np.array([-2.0, 2.0]) * (p.limits[:, 1:] - p.limits[:, :1])
    x = rng.uniform(wide[:, 0], wide[:, 1], size=(BLOCK, 2 * n))
    u = rng.uniform(2 * p.lims[:, 0], 2 * p.lims[:, 1], size=(BLOCK, n))
    _, params = p.dynamics.compiled()
    H, w, g = params[: n * n].reshape(n, n).copy(), params[n * n : n * n + n].copy(), float(params[-1])
    out = np.full((2 * n, BLOCK), np.nan)
    work, L = arm_workspace(n)
    work[:] = np.nan  # scratch left over from an earlier call must not matter
    arm_block(np.ascontiguousarray(x.T), np.ascontiguousarray(u.T), H, w, g, out, work, L)
    expected = _reference_arm(p)(x, u)
    worst = (np.abs(out.T - expected) / np.abs(expected).max(axis=0)).max()
    assert worst < 1e-12, worst
    np.testing.assert_array_equal(out.T, p.f(x, u))


def test_compiled_arm_far_angles_and_non_finite_states():
    """Angles beyond the kernel's range reduction fall back to the C library; NaN propagates."""
    p = manipulator(3)
    ref = _reference_arm(p)
    x = np.array([[1e6, -3e5, 2.5, 0.3, -0.2, 0.1], [np.pi, 0, 0, 0, 0, 0]])
    u = np.array([[1.0, -2.0, 0.5], [0.0, 0.0, 0.0]])
    np.testing.assert_allclose(p.f(x, u), ref(x, u), rtol=1e-9, atol=1e-9)
    x[1, 1] = np.nan
    out = p.f(x, u)
    assert np.all(np.isnan(out[1, 3:])) and np.all(np.isfinite(out[0]))


def test_compiled_arm_agrees_with_its_complex_path():
    """Complex input (the complex-step Jacobians) takes the numpy path; its real part is the real f."""
    p = manipulator(4)
    x, u = _sample_batch(p, np.random.default_rng(31), 50)
    np.testing.assert_allclose(p.f(x.astype(complex), u).real, p.f(x, u), rtol=1e-12, atol=1e-12)
    assert np.iscomplexobj(p.f(x, u.astype(complex)))


def test_kernel_sin_cos_match_the_c_library():
    rng = np.random.default_rng(3)
    near_quadrants = np.arange(-40, 41)[:, None] * (np.pi / 2) + np.array([-1e-9, 0.0, 1e-12, 1e-6])
    points = np.concatenate(
        [rng.uniform(-10, 10, 4000), near_quadrants.ravel(), rng.uniform(-1e5, 1e5, 2000), [0.0, -0.0]]
    )
    got = np.array([_sincos(v) for v in points])
    small = np.abs(points) < 10
    assert np.abs(got[small, 0] - np.sin(points[small])).max() <= 2.3e-16
    assert np.abs(got[small, 1] - np.cos(points[small])).max() <= 2.3e-16
    assert np.abs(got[:, 0] - np.sin(points)).max() <= 1e-15
    assert np.abs(got[:, 1] - np.cos(points)).max() <= 1e-15


def _rk4(problem, x, u, dt, steps):
    for _ in range(steps):
        k1 = problem.f(x, u)
        k2 = problem.f(x + dt / 2 * k1, u)
        k3 = problem.f(x + dt / 2 * k2, u)
        k4 = problem.f(x + dt * k3, u)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def test_manipulator_conserves_energy_without_torque():
    p = manipulator(4)
    rng = np.random.default_rng(11)
    x0, _ = _sample_batch(p, rng, 4)
    u = np.zeros(4)
    energy = lambda x: sum(_arm_energy_terms(x[:4], x[4:], p.parameters["m"], p.parameters["l"]))  # noqa: E731
    x1 = _rk4(p, x0, u, 1e-3, 500)
    assert not np.allclose(x1, x0, atol=1e-2)  # it really moved
    for a, b in zip(x0, x1):
        assert abs(energy(b) - energy(a)) < 1e-7 * (1 + abs(energy(a)))


def test_manipulator_power_balance():
    """dE/dt = tau . dtheta for any torque (checks where the joint torques act)."""
    p = manipulator(4)
    rng = np.random.default_rng(12)
    x, u = _sample(p, rng)
    xdot = p.f(x, u)
    cs = 1e-30
    z = x + 1j * cs * xdot
    dE = np.imag(sum(_arm_energy_terms(z[:4], z[4:], p.parameters["m"], p.parameters["l"]))) / cs
    assert dE == pytest.approx(u @ x[4:], rel=1e-10, abs=1e-10)


# ---------------------------------------------------------------- quadcopter


def _rot(phi, theta, psi):
    c, s = np.cos, np.sin
    Rx = np.array([[1, 0, 0], [0, c(phi), -s(phi)], [0, s(phi), c(phi)]])
    Ry = np.array([[c(theta), 0, s(theta)], [0, 1, 0], [-s(theta), 0, c(theta)]])
    Rz = np.array([[c(psi), -s(psi), 0], [s(psi), c(psi), 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def _body_rate(eta, deta, h=1e-5):
    """omega from R' dR/dt = [omega]x by central differences of rotation matrices."""
    dR = (_rot(*(eta + h * deta)) - _rot(*(eta - h * deta))) / (2 * h)
    S = _rot(*eta).T @ dR
    return np.array([S[2, 1] - S[1, 2], S[0, 2] - S[2, 0], S[1, 0] - S[0, 1]]) / 2


def test_quadcopter_hover_at_any_height_and_yaw():
    p = quadcopter()
    for z, psi in [(0.6, 0.0), (1.3, 2.0), (1.0, -3.0)]:
        x = np.zeros(10)
        x[0], x[3] = z, psi
        np.testing.assert_allclose(p.f(x, p.u0), 0, atol=1e-14)
    x = p.goal.copy()
    np.testing.assert_allclose(p.f(x, [0, 0, 0, 0])[6], -9.81)  # free fall


def test_quadcopter_yaw_only():
    p = quadcopter()
    x = p.goal.copy()
    x[3], x[9] = 0.7, 1.3
    u = np.array([p.u0[0], 0, 0, 0.4])
    f = p.f(x, u)
    expected = np.zeros(10)
    expected[3] = 1.3
    expected[9] = 0.0382550336 * 0.4 / 8.8e-3
    np.testing.assert_allclose(f, expected, atol=1e-12)


def test_quadcopter_translation_uses_zyx_rotation():
    p = quadcopter()
    rng = np.random.default_rng(13)
    for _ in range(5):
        x, u = _sample(p, rng)
        acc = u[0] / 0.5 * _rot(*x[1:4])[:, 2] - np.array([0, 0, 9.81])
        np.testing.assert_allclose(p.f(x, u)[4:7], acc, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(p.f(x, u)[[0, 1, 2, 3]], x[[6, 7, 8, 9]])


def test_euler_rate_matrix_and_derivative_numerically():
    rng = np.random.default_rng(14)
    for _ in range(5):
        eta = rng.uniform(-0.7, 0.7, 3)
        deta = rng.uniform(-3, 3, 3)
        omega = euler_rate_matrix(eta[0], eta[1]) @ deta
        np.testing.assert_allclose(omega, _body_rate(eta, deta), rtol=1e-8, atol=1e-9)
        h = 1e-6
        num = (euler_rate_matrix(*(eta[:2] + h * deta[:2])) - euler_rate_matrix(*(eta[:2] - h * deta[:2]))) / (2 * h)
        np.testing.assert_allclose(euler_rate_matrix_dot(eta[0], eta[1], deta[0], deta[1]), num, atol=1e-8)


def test_quadcopter_rotation_obeys_euler_equations():
    """Along eta(t) = eta + deta t + ddeta t^2 / 2 with ddeta from f, body rates from rotation
    matrices must change as I domega = tau - omega x I omega."""
    p = quadcopter()
    I = np.array([4.86e-3, 4.86e-3, 8.8e-3])  # noqa: E741
    rng = np.random.default_rng(15)
    for _ in range(5):
        x, u = _sample(p, rng)
        x[7:] *= 0.2  # moderate rates
        eta, deta = x[1:4], x[7:10]
        ddeta = p.f(x, u)[7:10]
        h = 1e-4
        omega = lambda t: _body_rate(eta + deta * t + ddeta * t**2 / 2, deta + ddeta * t)  # noqa: E731, B023 - used within this iteration
        domega = (omega(h) - omega(-h)) / (2 * h)
        w = omega(0.0)
        tau = np.array([0.225 * u[1], 0.225 * u[2], 0.0382550336 * u[3]])
        expected = (tau - np.cross(w, I * w)) / I
        np.testing.assert_allclose(domega, expected, rtol=1e-5, atol=1e-5 * np.abs(expected).max())


# ---------------------------------------------------------------- cart-pole


def test_cartpole_matches_lagrangian():
    """Cart x, point-mass pole at (x + l sin th, -l cos th): solve the 2x2 Euler-Lagrange system."""
    p = cartpole()
    mc, mp, l, g = 5.0, 1.0, 0.9, 9.81  # noqa: E741
    rng = np.random.default_rng(16)
    for _ in range(10):
        x, u = _sample(p, rng)
        _, dx, th, dth = x
        M = np.array([[mc + mp, mp * l * np.cos(th)], [mp * l * np.cos(th), mp * l**2]])
        rhs = np.array([u[0] + mp * l * np.sin(th) * dth**2, u[1] - mp * g * l * np.sin(th)])
        acc = np.linalg.solve(M, rhs)
        np.testing.assert_allclose(p.f(x, u), [dx, acc[0], dth, acc[1]], rtol=1e-11, atol=1e-11)


# ---------------------------------------------------------------- paper figures


def _lqr_value_error(p: ControlProblem, tree) -> float:
    """docs/spec.md section 2 written out plainly for one tree of ``(inputs, own states, children)`` by name.

    This pins the models to the paper's numbers; the estimator has its own, faster tests.
    """
    from scipy.linalg import solve_continuous_are, solve_continuous_lyapunov

    n, lam = p.n, p.lam
    A, B = p.jacobians()
    P_star = solve_continuous_are(A - lam / 2 * np.eye(n), B, p.Q, p.R)

    def solve(node):
        inputs, states, children = node
        U = [p.input_index(k) for k in inputs]
        K = np.zeros((p.m, n))
        X, sub = [p.state_index(k) for k in states], list(U)
        for child in children:
            K_c, X_c, U_c = solve(child)
            K, X, sub = K + K_c, X + X_c, sub + U_c
        X = sorted(X)
        A_v, B_v = p.jacobians(p.goal, np.where(np.isin(np.arange(p.m), sub), p.u0, 0.0))
        A_t, Q_t = (A_v - B_v @ K)[np.ix_(X, X)], (p.Q + K.T @ p.R @ K)[np.ix_(X, X)]
        B_s, R_s = B_v[np.ix_(X, U)], p.R[np.ix_(U, U)]
        P = solve_continuous_are(A_t - lam / 2 * np.eye(len(X)), B_s, Q_t, R_s)
        K[np.ix_(U, X)] = np.linalg.solve(R_s, B_s.T @ P)
        return K, X, sub

    K = sum(solve(node)[0] for node in tree)
    A_cl = A - B @ K - lam / 2 * np.eye(n)
    assert np.linalg.eigvals(A_cl).real.max() < 0
    P_delta = solve_continuous_lyapunov(A_cl.T, -(p.Q + K.T @ p.R @ K))
    a, b = p.state_bounds[:, 0] - p.goal, p.state_bounds[:, 1] - p.goal
    mean = (b**2 - a**2) / (2 * (b - a))
    moments = np.outer(mean, mean)
    np.fill_diagonal(moments, (b**3 - a**3) / (3 * (b - a)))
    return float(np.sum((P_delta - P_star) * moments))


def test_models_reproduce_paper_value_errors():
    """docs/spec.md section 2: biped GA's best 0.10179..., manipulator fully decentralised 0.03571."""
    biped_tree = [
        (["tau_r"], ["theta", "dtheta"], []),
        (["F_r"], ["dz"], [(["tau_l"], ["l_r"], [])]),
        (["F_l"], ["alpha_r", "dx"], []),
    ]
    assert _lqr_value_error(biped(), biped_tree) == pytest.approx(0.10179, abs=1e-5)
    arm_tree = [([f"tau_{i}"], [f"theta_{i}", f"dtheta_{i}"], []) for i in range(1, 5)]
    assert _lqr_value_error(manipulator(), arm_tree) == pytest.approx(0.03571, abs=1e-5)


# ---------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    "over, message",
    [
        (dict(Q=np.eye(3)), r"Q must have shape \(2, 2\)"),
        (dict(R=np.eye(2)), r"R must have shape \(1, 1\)"),
        (dict(Q=[[1, 0.5], [0, 1]]), "Q must be symmetric"),
        (dict(R=[[0.0]]), "R must be positive definite"),
        (dict(R=[[-1.0]]), "R must be positive definite"),
        (dict(Q=-np.eye(2)), "Q must be positive semi-definite"),
        (dict(goal=[0, 0, 0]), r"goal must have shape \(2,\)"),
        (dict(limits=[[1, -1], [-1, 1]]), "limits rows must have lower < upper"),
        (dict(gamma=1.5), "gamma must lie in"),
        (dict(num_points=[3, 1.5]), "num_points must be 2 integers"),
    ],
)
def test_control_problem_rejects_bad_input(toy_problem, over, message):
    toy_problem()  # valid as it is
    with pytest.raises(ValueError, match=message):
        toy_problem(**over)


@pytest.mark.parametrize(
    "over, message",
    [
        (dict(Q="abc"), r"^Q must be a real array of shape \(2, 2\), got 'abc'"),
        (dict(R=[["x"]]), r"^R must be a real array of shape \(1, 1\)"),
        (dict(R=[[1 + 1j]]), r"^R must be real, got a complex array"),
        (dict(Q=np.eye(2) * (1 + 0j)), r"^Q must be real"),
        (dict(goal=[0, 1j]), r"^goal must be real"),
        (dict(dt="fast"), r"^dt must be a finite positive number, got 'fast'"),
        (dict(dt=float("nan")), r"^dt must be a finite positive number"),
        (dict(gamma="high"), r"^gamma must be a finite number, got 'high'"),
        (dict(max_iter=float("inf")), r"^max_iter must be a positive integer, got inf"),
        (dict(max_iter=float("nan")), r"^max_iter must be a positive integer, got nan"),
        (dict(max_policy_iter="10"), r"^max_policy_iter must be a positive integer, got '10'"),
        (dict(gtol="tiny"), r"^gtol must be a finite positive number or None, got 'tiny'"),
        (dict(goal_tolerances="word"), r"^goal_tolerances must be a dict, got str 'word'"),
        (dict(goal_tolerances={"a": "wide"}), r"^goal_tolerances\['a'\] must be a finite positive number, got 'wide'"),
        (dict(parameters=3), r"^parameters must be a dict, got int"),
        (dict(env_kwargs=["n_links"]), r"^env_kwargs must be a dict, got list"),
        (dict(goal=[2.0, 0]), r"^goal must lie inside limits: a=2 not in \[-1, 1\]"),
        (dict(u0=[-3.0]), r"^u0 must lie inside lims: u=-3 not in \[-1, 1\]"),
    ],
)
def test_control_problem_names_the_field_of_a_bad_value(toy_problem, over, message):
    # issue 25: these raised OverflowError, numpy's conversion errors without the field, or nothing at all
    with pytest.raises(ValueError, match=message):
        toy_problem(**over)


def test_control_problem_takes_numpy_numbers(toy_problem):
    p = toy_problem(dt=np.float32(0.01), gamma=np.float64(0.99), max_iter=np.int64(7), max_policy_iter=3.0)
    assert (p.dt, p.gamma, p.max_iter, p.max_policy_iter) == (pytest.approx(0.01), 0.99, 7, 3)
    assert type(p.max_iter) is int and type(p.dt) is float


@pytest.mark.parametrize("name", ["biped", "quadcopter", "manipulator3"])
def test_wrong_state_or_input_shape(name):
    p = get_system(name)
    with pytest.raises(ValueError, match=f"x must have trailing dimension n={p.n}"):
        p.f(np.zeros(p.n + 1), p.u0)
    with pytest.raises(ValueError, match=f"u must have trailing dimension m={p.m}"):
        p.f(p.goal, np.zeros((2, p.m - 1)))
    with pytest.raises(ValueError, match="x and u must have shapes"):
        p.jacobians(np.zeros(p.n - 1), p.u0)


def test_compiled_quadcopter_matches_the_numpy_equations():
    from decomp_gym.systems.quadcopter_model import PARAMETERS, quadcopter_dynamics

    quad = get_system("quadcopter")
    rng = np.random.default_rng(5)
    wide = quad.limits * 1.5
    x = rng.uniform(wide[:, 0], wide[:, 1], size=(2000, 10))
    u = rng.uniform(quad.lims[:, 0], quad.lims[:, 1], size=(2000, 4))
    ref = quadcopter_dynamics(x, u, **PARAMETERS)
    np.testing.assert_allclose(quad.f(x, u), ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())
    # the state-major layout of the DP, broadcasting, and complex input (the numpy equations)
    np.testing.assert_allclose(
        quad.f(np.ascontiguousarray(x.T).T, u[0]), quadcopter_dynamics(x, u[0], **PARAMETERS), rtol=1e-12, atol=1e-10
    )
    z = x[:5] + 1e-20j
    assert np.iscomplexobj(quad.f(z, u[:5])) and np.allclose(quad.f(z, u[:5]).real, ref[:5])
