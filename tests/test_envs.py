"""Tests of the MuJoCo control envs: physics against the analytic model, Gymnasium API, rendering."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # headless rendering; before mujoco is imported

import subprocess
import sys
import warnings

import gymnasium as gym
import mujoco
import numpy as np
import pytest

from decomp_gym.envs import ENVS, SYSTEM_ENV_IDS, register_envs
from decomp_gym.envs.biped import BipedEnv
from decomp_gym.envs.cartpole import CartpoleEnv
from decomp_gym.envs.manipulator import ManipulatorEnv
from decomp_gym.envs.quadcopter import QuadcopterEnv, euler_to_quat, quat_to_euler
from decomp_gym.systems import get_system
from decomp_gym.systems.biped_model import left_leg

register_envs()

IDS = list(ENVS)

#: One factory per physics variant; the manipulator with every link count.
FACTORIES = {
    "biped": BipedEnv,
    "manipulator2": lambda **kw: ManipulatorEnv(n_links=2, **kw),
    "manipulator3": lambda **kw: ManipulatorEnv(n_links=3, **kw),
    "manipulator": ManipulatorEnv,
    "quadcopter": QuadcopterEnv,
    "cartpole": CartpoleEnv,
}


def _in_contact(x: np.ndarray, l0: float) -> bool:
    return x[0] < l0 and left_leg(x[0], x[1])[0] < l0


def _random_states(env, count: int, rng: np.random.Generator, box: str = "limits"):
    """States uniform in the problem's box and inputs uniform in ``lims`` (biped: both legs < l0)."""
    p = env.problem
    lo, hi = getattr(p, box)[:, 0], getattr(p, box)[:, 1]
    lo, hi = np.maximum(lo, p.limits[:, 0]), np.minimum(hi, p.limits[:, 1])
    out = []
    while len(out) < count:
        x = rng.uniform(lo, hi)
        if isinstance(env, BipedEnv) and not _in_contact(x, env.l0):
            continue
        out.append((x, rng.uniform(p.lims[:, 0], p.lims[:, 1])))
    return out


def _rk4(problem, x, u, h):
    k1 = problem.f(x, u)
    k2 = problem.f(x + h / 2 * k1, u)
    k3 = problem.f(x + h / 2 * k2, u)
    k4 = problem.f(x + h * k3, u)
    return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


# ---------------------------------------------------------------------------- physics


@pytest.mark.parametrize("name", list(FACTORIES))
def test_state_derivative_equals_analytic_f(name):
    """At 200 random states in ``limits`` and inputs in ``lims``, MuJoCo's ``dx/dt`` equals ``f(x, u)``.

    MuJoCo's accelerations (``mj_forward``, ``qacc``) are mapped to the spec's state derivative by the
    velocity kinematics. The relative error of each entry is measured against ``|f|`` plus a
    floor of 1e-9 times that entry's RMS over the sample (for entries that cross zero). Asked for
    is 1e-6; the models agree to round-off (measured below 1e-11), so the test demands 1e-9.
    """
    env = FACTORIES[name]()
    p = env.problem
    pairs = _random_states(env, 200, np.random.default_rng(11))
    mj = np.array([env.state_derivative(x, u) for x, u in pairs])
    f = np.array([p.f(x, u) for x, u in pairs])
    floor = 1e-9 * np.sqrt(np.mean(f**2, axis=0)) + 1e-300
    rel = np.abs(mj - f) / (np.abs(f) + floor)
    assert rel.max() < 1e-9, f"{name}: max relative error {rel.max():.3e} per state {rel.max(axis=0)}"


def test_biped_pulley_tendons_give_exact_leg_angles():
    """The hip-torque tendons: ``L_a - L_b = 2 rho alpha + const`` over the whole limits box."""
    env = BipedEnv()
    m, d = env.model, env.data
    rho = {leg: m.geom_size[m.geom(f"pulley_{leg}").id][0] for leg in "rl"}
    offsets = {"r": [], "l": []}
    for x, u in _random_states(env, 300, np.random.default_rng(3)):
        env.state_derivative(x, u)
        assert env.pulleys_engaged()
        np.testing.assert_allclose(d.site_xpos[m.site("hip").id][[0, 2]], env.hip_position(), atol=1e-14)
        hip = env.hip_position()
        for leg, foot_x in (("r", 0.0), ("l", -env.df)):
            alpha = np.arctan2(hip[1], hip[0] - foot_x)
            la, lb = d.ten_length[m.tendon(f"pulley_{leg}_a").id], d.ten_length[m.tendon(f"pulley_{leg}_b").id]
            offsets[leg].append((la - lb) / (2 * rho[leg]) - alpha)
    for leg, values in offsets.items():
        assert np.ptp(values) < 1e-12, f"leg {leg}: L_a - L_b - 2 rho alpha varies by {np.ptp(values):.2e}"


@pytest.mark.parametrize("name", ["biped", "manipulator", "quadcopter", "cartpole"])
def test_one_control_step_matches_rk4_of_f(name):
    """One physics step (``frame_skip=1``) equals one classic RK4 step of ``f`` with MuJoCo's timestep.

    MuJoCo's RK4 and the RK4 of ``f`` are the same 4th-order method with the same step on the same
    vector field (the previous test), but they combine their stages in different coordinates
    (COM position / quaternion / joint angles versus the spec's state), which changes a step by
    O(h^5). Measured: below 1e-10 for every system (the biped, whose spec coordinates are the most
    curved, is the largest at about 3e-11), while each method's own truncation error against a
    10x finer RK4 reaches 1e-6 (manipulator); so 1e-9 absolute (states are O(1)) is strict.
    """
    env = FACTORIES[name](frame_skip=1)
    p = env.problem
    h = env.model.opt.timestep
    for x, u in _random_states(env, 25, np.random.default_rng(5), box="state_bounds"):
        env.reset(options={"state": x})
        obs, *_ = env.step(u)
        y = x.copy()
        for _ in range(env.frame_skip):
            y = _rk4(p, y, u, h)
        np.testing.assert_allclose(obs, y, rtol=0, atol=1e-9)


def test_quadcopter_free_joint_angular_velocity_is_in_body_frame():
    """MuJoCo's free-joint ``qvel[3:6]`` is the body-frame angular velocity, as the env assumes.

    Integrating the orientation for a short time ``h`` must give ``q0 * exp(omega h)`` (rotation
    about a body axis), not ``exp(omega h) * q0`` (about a world axis).
    """
    env = QuadcopterEnv(frame_skip=1)
    q0 = euler_to_quat(0.3, -0.2, 0.5)
    omega = np.array([0.4, -1.1, 0.7])
    d = env.data
    mujoco.mj_resetData(env.model, d)
    d.qpos[3:7] = q0
    d.qvel[3:6] = omega
    h = 1e-6
    mujoco.mj_integratePos(env.model, d.qpos, d.qvel, h)
    angle = h * np.linalg.norm(omega)
    step = np.r_[np.cos(angle / 2), np.sin(angle / 2) * omega / np.linalg.norm(omega)]
    body, world = np.empty(4), np.empty(4)
    mujoco.mju_mulQuat(body, q0, step)
    mujoco.mju_mulQuat(world, step, q0)
    assert np.abs(d.qpos[3:7] - body).max() < 1e-14
    assert np.abs(d.qpos[3:7] - world).max() > 1e-8


def test_quadcopter_euler_convention():
    """``euler_to_quat`` is ``Rz(psi) Ry(theta) Rx(phi)`` and ``quat_to_euler`` inverts it."""
    rng = np.random.default_rng(0)
    for _ in range(50):
        phi, theta, psi = rng.uniform(-1.2, 1.2), rng.uniform(-1.2, 1.2), rng.uniform(-3, 3)
        c, s = np.cos, np.sin
        Rx = np.array([[1, 0, 0], [0, c(phi), -s(phi)], [0, s(phi), c(phi)]])
        Ry = np.array([[c(theta), 0, s(theta)], [0, 1, 0], [-s(theta), 0, c(theta)]])
        Rz = np.array([[c(psi), -s(psi), 0], [s(psi), c(psi), 0], [0, 0, 1]])
        R = np.empty(9)
        mujoco.mju_quat2Mat(R, euler_to_quat(phi, theta, psi))
        np.testing.assert_allclose(R.reshape(3, 3), Rz @ Ry @ Rx, atol=1e-14)
        np.testing.assert_allclose(quat_to_euler(euler_to_quat(phi, theta, psi)), [phi, theta, psi], atol=1e-12)


@pytest.mark.parametrize("name", ["biped", "manipulator", "manipulator2", "quadcopter", "cartpole"])
def test_goal_is_held_with_u0(name):
    """With ``u = u0`` from the goal the robot stays at the goal for 4 s.

    The manipulator, cart-pole and quadcopter hold it exactly: their models put the goal at the
    joints' reference pose (``ref = pi``), so the kinematics do not round ``sin(pi)``, and hover
    thrust cancels gravity exactly. The biped's equilibrium is unstable (eigenvalue 7.65/s) and
    the spec's ``u0`` is given to 10 digits, leaving a residual acceleration of about 3e-13 that this
    mode amplifies by ``exp(7.65 t)``: about 1e-9 after 2 s and 6e-3 after 4 s (the analytic model
    does the same). Its test asserts 1e-8 over 2 s, where a model error of even 1e-9 m/s^2 would
    already show, and 0.05 over 4 s.
    """
    env = FACTORIES[name]()
    p = env.problem
    obs, _ = env.reset(options={"state": p.goal})
    steps = int(round(4.0 / env.dt))
    deviation = np.empty(steps)
    for k in range(steps):
        obs, _, terminated, _, _ = env.step(p.u0)
        assert not terminated
        deviation[k] = np.abs(obs - p.goal).max()
    if name == "biped":
        assert deviation[: steps // 2].max() < 1e-8
        assert deviation.max() < 0.05
    else:
        assert deviation.max() <= 1e-12


# ---------------------------------------------------------------------------- API


def test_registration_is_idempotent_and_uses_string_entry_points():
    first = register_envs()
    assert register_envs() == first and set(IDS) <= set(first)
    for env_id, entry in ENVS.items():
        spec = gym.spec(env_id)
        assert spec.entry_point == entry and isinstance(spec.entry_point, str)
        assert spec.max_episode_steps is None  # the envs end their own episodes after 4 s, at any period
    assert set(SYSTEM_ENV_IDS.values()) == set(IDS)


def test_importing_registration_loads_neither_mujoco_nor_torch():
    code = (
        "import sys, decomp_gym, decomp_gym.envs, decomp_gym.envs.registration as r; r.register_envs(); "
        "bad = [m for m in ('mujoco', 'torch') if m in sys.modules]; assert not bad, bad"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


# Episode length, check_env at every period and the spaces' options: tests/test_control_period.py.


@pytest.mark.parametrize("env_id", IDS)
def test_seeded_determinism(env_id):
    def rollout(seed):
        env = gym.make(env_id)
        obs, _ = env.reset(seed=seed)
        env.action_space.seed(seed)
        traj = [obs]
        for _ in range(20):
            obs, reward, *_ = env.step(env.action_space.sample())
            traj.append(np.r_[obs, reward])
        return traj

    a, b, c = rollout(7), rollout(7), rollout(8)
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert not np.array_equal(a[0], c[0])


@pytest.mark.parametrize("env_id", IDS)
def test_pickled_env_continues_identically(env_id):
    import pickle

    env = gym.make(env_id, render_mode="rgb_array", width=32, height=24).unwrapped
    env.reset(seed=4)
    env.render()
    copy = pickle.loads(pickle.dumps(env))
    action = env.action_space.sample()
    np.testing.assert_array_equal(env.step(action)[0], copy.step(action)[0])
    assert copy.render().shape == (24, 32, 3)
    env.close()
    copy.close()


@pytest.mark.parametrize("name", list(FACTORIES))
def test_reset_state_round_trips(name):
    env = FACTORIES[name]()
    p = env.problem
    rng = np.random.default_rng(2)
    states = [rng.uniform(p.limits[:, 0], p.limits[:, 1]) for _ in range(20)] + [
        p.limits[:, 0].copy(),
        p.limits[:, 1].copy(),
    ]
    for x in states:
        obs, info = env.reset(options={"state": x})
        np.testing.assert_allclose(obs, x, rtol=0, atol=1e-9)
        np.testing.assert_allclose(env.state(), x, rtol=0, atol=1e-9)
        assert info == {}


def test_default_reset_is_uniform_in_state_bounds_within_limits():
    for name in ("biped", "quadcopter"):
        env = FACTORIES[name]()
        p = env.problem
        lo = np.maximum(p.state_bounds[:, 0], p.limits[:, 0])
        hi = np.minimum(p.state_bounds[:, 1], p.limits[:, 1])
        xs = np.array([env.reset(seed=s)[0] for s in range(200)])
        assert np.all(xs >= lo - 1e-9) and np.all(xs <= hi + 1e-9)
        assert np.all(xs.min(axis=0) < lo + 0.2 * (hi - lo)) and np.all(xs.max(axis=0) > hi - 0.2 * (hi - lo))


@pytest.mark.parametrize(
    "options, match",
    [
        ({"state": [1.0, 2.0]}, "shape"),
        ({"state": [0.96, 1.83, 0, 0, np.nan, 0]}, "finite"),
        ({"state": [0.96, 1.83, 0, 0, 1.0, 0]}, "theta=1"),
        ({"state": [0.5, 1.83, 0, 0, 0, 0]}, "l_r=0.5"),
        ({"state": "abc"}, "numeric"),
        ({"start": [0.96, 1.83, 0, 0, 0, 0]}, "unknown reset options"),
        ([1, 2], "dict"),
    ],
)
def test_bad_reset_options_raise(options, match):
    env = BipedEnv()
    with pytest.raises(ValueError, match=match):
        env.reset(options=options)


def test_bad_actions_raise_and_actions_are_clipped():
    env = CartpoleEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step([0.0])
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros((2, 1)))
    with pytest.raises(ValueError, match=r"tau.*nan"):
        env.step([0.0, np.nan])
    with pytest.raises(ValueError, match="inf"):
        env.step([np.inf, 0.0])
    env = CartpoleEnv(frame_skip=1)
    env.reset(seed=0)
    x = env.state()
    _, reward, _, _, info = env.step([100.0, -100.0])
    np.testing.assert_array_equal(info["action"], [9.0, -9.0])
    c = env.problem.stage_cost(x, np.array([9.0, -9.0]))
    assert info["cost"] == pytest.approx(c * env.dt, rel=1e-12)  # the raw control cost of the step
    assert reward == pytest.approx(-c / env.cost_scale, rel=1e-12)


def test_constructor_arguments_are_checked():
    with pytest.raises(TypeError):
        BipedEnv(frameskip=2)
    with pytest.raises(TypeError):
        gym.make("PolicyDecomp-Quadcopter-v0", bogus=1)
    with pytest.raises(ValueError, match="frame_skip"):
        CartpoleEnv(frame_skip=0)
    with pytest.raises(ValueError, match="render_mode"):
        CartpoleEnv(render_mode="video")
    with pytest.raises(ValueError, match="camera"):
        CartpoleEnv(camera="nope")
    with pytest.raises(ValueError, match="n_links"):
        ManipulatorEnv(n_links=5)
    env = gym.make("PolicyDecomp-Manipulator-v0", n_links=2, frame_skip=3)
    assert env.observation_space.shape == (4,) and env.unwrapped.dt == pytest.approx(3e-3)


def test_termination_rules():
    # leaving limits
    env = CartpoleEnv()
    env.reset(options={"state": [1.5, 3.0, np.pi, 0.0]})
    assert env.step([0.0, 0.0])[2]
    # the biped falls when a leg loses contact; with terminate_on_liftoff=False only limits count
    x = np.array([1.16, np.pi / 2 + 0.3, 0.0, 0.0, 0.0, 0.0])  # l_r > l0 = 1.15, inside limits
    assert BipedEnv().reset(options={"state": x})[0][0] > 1.15
    fallen = BipedEnv()
    fallen.reset(options={"state": x})
    assert fallen.step([0, 0, 0, 0])[2]
    free = BipedEnv(terminate_on_liftoff=False)
    free.reset(options={"state": x})
    assert not free.step([0, 0, 0, 0])[2]
    # the leg out of contact exerts nothing, as in the spec's f (gravity and leg l only)
    u = np.array([1000.0, 300.0, 50.0, -20.0])
    np.testing.assert_allclose(free.state_derivative(x, u), free.problem.f(x, u), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(
        free.state_derivative(x, u), free.state_derivative(x, u * [0, 1, 0, 1]), rtol=0, atol=1e-12
    )


def test_quadcopter_yaw_is_unwrapped_and_ends_the_episode_past_pi():
    env = QuadcopterEnv()
    p = env.problem
    x = p.goal.copy()
    x[3], x[9] = np.pi - 0.01, 2.0
    env.reset(options={"state": x})
    psi = [x[3]]
    for _ in range(20):
        obs, _, terminated, _, _ = env.step(p.u0)
        psi.append(obs[3])
        if terminated:
            break
    assert terminated and psi[-1] > np.pi
    assert np.all(np.diff(psi) > 0)


# ---------------------------------------------------------------------------- rendering


@pytest.mark.parametrize("name", ["biped", "manipulator", "quadcopter", "cartpole"])
def test_rgb_array_frame_shows_the_robot(name):
    """A frame is (h, w, 3) uint8, not uniform, and differs from the same scene without the robot."""
    env = FACTORIES[name](render_mode="rgb_array", width=160, height=120)
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (120, 160, 3) and frame.dtype == np.uint8
    assert frame.std() > 10
    m = env.model
    robot = m.geom_bodyid != 0
    m.geom_rgba[robot, 3] = 0.0
    m.tendon_rgba[:, 3] = 0.0
    m.site_rgba[m.site_bodyid != 0, 3] = 0.0
    empty = env.render()
    changed = np.any(np.abs(frame.astype(int) - empty.astype(int)) > 30, axis=-1).mean()
    assert changed > 0.01, f"only {changed:.2%} of the pixels show the robot"
    env.close()
    env.close()  # closing twice is allowed


def test_render_without_mode_warns_and_returns_none():
    env = CartpoleEnv()
    env.reset(seed=0)
    with warnings.catch_warnings(record=True):
        warnings.simplefilter("always")
        assert env.render() is None


def test_cli_render_writes_png(tmp_path):
    import argparse

    import matplotlib.image

    from decomp_gym.cli.render import add_render_parser

    parser = argparse.ArgumentParser()
    add_render_parser(parser.add_subparsers(dest="command"))
    out = tmp_path / "frame.png"
    args = parser.parse_args(["render", "cartpole", "--out", str(out), "--width", "96", "--height", "64"])
    assert args.handler(args) == 0
    image = matplotlib.image.imread(out)
    assert image.shape[:2] == (64, 96) and image[..., :3].std() > 0.02
    args = parser.parse_args(["render", "cartpole", "--out", str(out), "--state", "[0, 0, 7, 0]"])
    with pytest.raises(ValueError, match="theta"):
        args.handler(args)


def test_system_names_match_problems():
    for system, env_id in SYSTEM_ENV_IDS.items():
        assert gym.make(env_id).unwrapped.problem.name == get_system(system).name
        assert get_system(system).env_id == env_id


@pytest.mark.parametrize("name", ["manipulator2", "manipulator3", "manipulator4"])
def test_each_system_names_the_env_that_simulates_it(name):
    problem = get_system(name)
    env = gym.make(problem.env_id, **problem.env_kwargs).unwrapped
    assert env.problem.state_names == problem.state_names and np.array_equal(env.problem.limits, problem.limits)
