"""The control envs' control period, spaces and episode length, and the closed loop pinned to its own period.

A control step of ``k`` physics steps must be the fine-step run with the action held: the same states, the sum
of the fine rewards and costs, the same termination. The closed-loop checks of the project (``rollout``,
``basin --env``, ``render``, the reports) make their envs from ``system.env_kwargs`` and so keep the period
their policies are designed for, whatever the RL default.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # headless rendering; before mujoco is imported

import warnings

import gymnasium as gym
import numpy as np
import pytest

import decomp_gym  # noqa: F401  (registers the ids)
from decomp_gym import policies
from decomp_gym.closedloop import env_factory, lqr_policy, rollout, simulate_one
from decomp_gym.envs import SYSTEM_ENV_IDS, biped, cartpole, manipulator, quadcopter
from decomp_gym.systems import get_system

ROBOTS = list(SYSTEM_ENV_IDS)
MODULES = {"biped": biped, "manipulator": manipulator, "quadcopter": quadcopter, "cartpole": cartpole}

#: Warnings the checkers give on purpose: observations are unbounded (a terminal state lies outside any box);
#: by default actions are the spec's inputs, float64 and in physical units.
UNBOUNDED = ("observation space maximum value is infinity", "observation space minimum value is -infinity")
PHYSICAL_ACTIONS = ("symmetric and normalized", "action space has dtype float64")


def _steps_of(env_id, **kwargs) -> int:
    return gym.make(env_id, **kwargs).unwrapped.frame_skip


# ---------------------------------------------------------------------------- a control step is the fine run


def _compare_episode(coarse, fine, act, seed: int, max_steps: int) -> tuple[int, bool]:
    """Step ``coarse`` and, ``k`` times per step, ``fine`` with the same held input; assert they agree."""
    k = coarse.frame_skip
    x, _ = coarse.reset(seed=seed)
    y, _ = fine.reset(seed=seed)
    np.testing.assert_array_equal(x, y)
    rng = np.random.default_rng(seed)
    for step in range(max_steps):
        u = act(x, rng)
        x, reward, terminated, truncated, info = coarse.step(u)
        rewards, costs, done = [], [], False
        for _ in range(k):
            y, r, done, trunc_fine, fine_info = fine.step(u)
            rewards.append(r)
            costs.append(fine_info["cost"])
            if done:
                break
        np.testing.assert_array_equal(x, y)  # the same physics steps, bit for bit
        assert terminated == done
        assert reward == pytest.approx(sum(rewards), rel=1e-12, abs=1e-12)
        assert info["cost"] == pytest.approx(sum(costs), rel=1e-12, abs=1e-15)
        assert info["time"] == fine_info["time"] and info["outside_limits"] == fine_info["outside_limits"]
        np.testing.assert_array_equal(info["action"], fine_info["action"])
        if terminated:
            assert info["penalty"] == pytest.approx(fine_info["penalty"], rel=1e-12)
            return step + 1, True
        assert truncated == trunc_fine
        if truncated:
            return step + 1, False
    return max_steps, False


@pytest.mark.parametrize("name", ROBOTS)
def test_a_control_step_is_the_fine_step_run_with_the_action_held(name):
    """At the default period (k physics steps) against ``frame_skip=1`` with the horizon in physics steps:
    the states are the same bit for bit, the reward and ``info["cost"]`` are the sums of the fine ones, and a
    run that leaves within a control step stops there, charged as the fine run is."""
    env_id = SYSTEM_ENV_IDS[name]
    coarse = gym.make(env_id, leaving_charge="remaining").unwrapped
    k = coarse.frame_skip
    assert k > 1
    fine = gym.make(env_id, frame_skip=1, horizon=coarse.horizon * k, leaving_charge="remaining").unwrapped
    p = coarse.problem
    lqr = policies.lqr(p, control_period=coarse.dt)
    left = 0
    for seed in range(2):
        steps, terminated = _compare_episode(coarse, fine, lambda x, rng: rng.uniform(*p.lims.T), seed, coarse.horizon)
        left += terminated
    assert left == 2  # random inputs leave the allowed box on every robot, mid-step at some point
    steps, terminated = _compare_episode(coarse, fine, lambda x, rng: lqr(x), 3, 25)
    assert steps == 25 and not terminated


def test_a_run_that_leaves_mid_step_stops_at_the_physics_step_that_left():
    """The cart-pole falls from a tilted start with no input: the control step that leaves ends where the
    fine run's last step ends, inside the control period, and its observation is outside the box."""
    coarse = gym.make("PolicyDecomp-Cartpole-v0", control_period=0.2).unwrapped  # 40 physics steps of 5 ms
    x0 = np.array([0.0, 0.0, np.pi - 0.9, 0.0])
    coarse.reset(options={"state": x0})
    times = []
    while True:
        obs, _, terminated, truncated, info = coarse.step(np.zeros(2))
        times.append(info["time"])
        if terminated or truncated:
            break
    assert terminated and info["outside_limits"]
    fine = gym.make("PolicyDecomp-Cartpole-v0", frame_skip=1).unwrapped
    fine.reset(options={"state": x0})
    steps = 0
    while not fine.step(np.zeros(2))[2]:
        steps += 1
    assert times[-1] == pytest.approx((steps + 1) * fine.timestep, rel=1e-12)
    assert times[-1] < len(times) * coarse.dt - 1e-9  # stopped inside its last control period
    np.testing.assert_array_equal(obs, fine.state())


# ---------------------------------------------------------------------------- the period's arguments


@pytest.mark.parametrize("name", ROBOTS)
def test_default_and_closed_loop_periods(name):
    """The default period is the module's RL default; the system's ``env_kwargs`` give the closed-loop one."""
    module, system = MODULES[name], get_system(name)
    env = gym.make(SYSTEM_ENV_IDS[name]).unwrapped
    assert env.dt == pytest.approx(module.DEFAULT_CONTROL_PERIOD, rel=1e-12)
    assert env.frame_skip == round(module.DEFAULT_CONTROL_PERIOD / env.timestep)
    closed = gym.make(system.env_id, **system.env_kwargs).unwrapped
    assert closed.dt == pytest.approx(module.CLOSED_LOOP_PERIOD, rel=1e-12)
    assert closed.frame_skip == 1  # one physics step a control step, as before the RL default
    assert closed.horizon * closed.dt == pytest.approx(4.0) and env.horizon * env.dt == pytest.approx(4.0)


def test_control_period_and_frame_skip_are_aliases_and_are_checked():
    make = "PolicyDecomp-Quadcopter-v0"
    assert _steps_of(make, control_period=0.005) == 5 == _steps_of(make, frame_skip=5)
    assert _steps_of(make, control_period=0.005, frame_skip=5) == 5
    assert _steps_of("PolicyDecomp-Cartpole-v0", timestep=1e-3) == 20  # the default period, in 1 ms steps
    assert gym.make(make, control_period=0.003).unwrapped.dt == pytest.approx(0.003, rel=1e-12)
    with pytest.raises(ValueError, match=r"control_period must be a whole number of physics steps of 0\.005 s"):
        gym.make("PolicyDecomp-Cartpole-v0", control_period=0.012)
    with pytest.raises(ValueError, match="disagree"):
        gym.make(make, control_period=0.005, frame_skip=4)
    for bad in (0.0, -0.02, float("nan"), float("inf"), True, "20ms", 1e-4):
        with pytest.raises(ValueError, match="control_period"):
            gym.make(make, control_period=bad)
    with pytest.raises(ValueError, match="frame_skip"):
        gym.make(make, frame_skip=0)
    with pytest.raises(ValueError, match="dtype"):
        gym.make(make, dtype="float16")
    with pytest.raises(TypeError, match="normalize_actions"):
        gym.make(make, normalize_actions="yes")
    with pytest.raises(TypeError):
        gym.make(make, control_periods=0.02)


@pytest.mark.parametrize("name", ROBOTS)
def test_an_episode_lasts_four_seconds_at_any_period(name):
    """No registered time limit: the env truncates after ``horizon = 4 s / dt`` steps, at any period."""
    env_id = SYSTEM_ENV_IDS[name]
    assert gym.spec(env_id).max_episode_steps is None
    default = gym.make(env_id).unwrapped.frame_skip
    free = {"terminate_on_liftoff": False} if name == "biped" else {}
    for kwargs in ({}, {"frame_skip": 2 * default}, {"frame_skip": 4}):
        env = gym.make(env_id, terminate_outside_limits=False, **free, **kwargs)
        base = env.unwrapped
        env.reset(seed=0)
        steps, truncated = 0, False
        while not truncated:
            _, _, terminated, truncated, info = env.step(base.problem.u0)
            assert not terminated
            steps += 1
        assert steps == base.horizon == round(4.0 / base.dt)
        assert info["time"] == pytest.approx(4.0, rel=1e-9)
        assert base.metadata["render_fps"] == round(1 / base.dt)


# ---------------------------------------------------------------------------- checkers at every period


def _periods(name: str) -> list[float]:
    """The physics step, the closed-loop period, the default period and 50 ms."""
    env = gym.make(SYSTEM_ENV_IDS[name]).unwrapped
    closed = get_system(name).env_kwargs["control_period"]
    return sorted({env.timestep, closed, env.dt, 0.05})


def _check(env_id: str, **kwargs) -> list[str]:
    """Gymnasium's and SB3's checkers on the env; the warnings they give."""
    from gymnasium.utils.env_checker import check_env

    sb3_checker = pytest.importorskip("stable_baselines3.common.env_checker")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(gym.make(env_id, **kwargs).unwrapped, skip_render_check=True)
        sb3_checker.check_env(gym.make(env_id, **kwargs).unwrapped, warn=True)
    return [str(w.message) for w in caught]


@pytest.mark.parametrize("name", ROBOTS)
def test_checkers_pass_at_every_period(name):
    """Gymnasium's and SB3's ``check_env`` pass at every period, warning only about what is on purpose."""
    env_id = SYSTEM_ENV_IDS[name]
    for period in _periods(name):
        found = _check(env_id, control_period=period)
        unexpected = [w for w in found if not any(e in w for e in UNBOUNDED + PHYSICAL_ACTIONS)]
        assert not unexpected, (period, unexpected)
    found = _check(env_id, dtype="float32", normalize_actions=True)
    assert not [w for w in found if not any(e in w for e in UNBOUNDED)], found


# ---------------------------------------------------------------------------- spaces


@pytest.mark.parametrize("name", ROBOTS)
def test_float32_spaces_and_normalised_actions(name):
    """``dtype="float32"`` gives float32 spaces and observations; ``normalize_actions`` maps [-1, 1] onto
    ``lims`` with 0 at ``u0``; the physics is the default env's."""
    env_id = SYSTEM_ENV_IDS[name]
    unit = gym.make(env_id, dtype="float32", normalize_actions=True)
    plain = gym.make(env_id)
    p = unit.unwrapped.problem
    assert unit.observation_space.dtype == np.float32 and unit.action_space.dtype == np.float32
    np.testing.assert_array_equal(unit.action_space.low, -np.ones(p.m, np.float32))
    np.testing.assert_array_equal(unit.action_space.high, np.ones(p.m, np.float32))
    np.testing.assert_array_equal(plain.action_space.low, p.lims[:, 0])
    obs, _ = unit.reset(seed=3)
    x, _ = plain.reset(seed=3)
    assert obs.dtype == np.float32 and np.array_equal(obs, x.astype(np.float32))
    rng = np.random.default_rng(0)
    for a in [np.zeros(p.m), np.ones(p.m), -np.ones(p.m), rng.uniform(-1, 1, p.m), 3 * rng.uniform(-1, 1, p.m)]:
        u = policies.unit_to_input(np.clip(a, -1, 1), p.lims, p.u0)
        obs, r1, *_, info = unit.step(a.astype(np.float32))
        x, r2, *_, info2 = plain.step(u)
        np.testing.assert_allclose(info["action"], u, rtol=1e-6, atol=1e-6 * np.abs(p.lims).max())
        np.testing.assert_allclose(obs, x.astype(np.float32), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(unit.unwrapped.action_to_input(np.zeros(p.m)), p.u0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(unit.unwrapped.action_to_input(np.ones(p.m)), p.lims[:, 1], rtol=1e-15)
    np.testing.assert_allclose(unit.unwrapped.action_to_input(-np.ones(p.m)), p.lims[:, 0], rtol=1e-15)


# ---------------------------------------------------------------------------- the closed loop keeps its period


def test_the_closed_loop_keeps_the_period_its_policies_are_designed_for():
    """``rollout`` and ``decomp-gym rollout`` make their envs from ``env_kwargs``: the biped's LQR runs at 1 ms,
    matches the analytic model there and stands, while at the RL default of 10 ms the same gain fails."""
    system = get_system("biped")
    x0 = np.array([0.97, np.pi / 2 + 0.35, 0.05, -0.1, 0.1, 0.0])
    K = lqr_policy(system)
    factory = env_factory(system)
    assert factory().unwrapped.dt == pytest.approx(1e-3, rel=1e-12)
    run = rollout(K, factory, x0, system, seconds=1.0)
    model = simulate_one(K, x0, system, seconds=1.0)
    assert np.allclose(np.diff(run.times), 1e-3) and run.states.shape == model.states.shape
    np.testing.assert_allclose(run.states, model.states, rtol=0, atol=1e-6)
    assert run.cost == pytest.approx(model.cost, rel=1e-6) and not run.terminated
    assert rollout(K, factory, x0, system).success
    fast = rollout(K, lambda: gym.make(system.env_id), x0, system)
    assert not fast.success  # why the closed loop pins its period: the gain chatters at the input bounds
    held = rollout(policies.lqr(system, control_period=0.01).policy, lambda: gym.make(system.env_id), x0, system)
    assert held.success  # the LQR designed for the 10 ms hold stands


@pytest.mark.parametrize("name", ROBOTS)
def test_every_closed_loop_env_factory_runs_at_the_closed_loop_period(name):
    from decomp_gym.cli.render import render_frame

    system = get_system(name)
    assert env_factory(system)().unwrapped.dt == pytest.approx(MODULES[name].CLOSED_LOOP_PERIOD, rel=1e-12)
    assert render_frame(system, width=32, height=24).shape == (24, 32, 3)
