"""The control envs as RL users meet them: a reward under which staying beats leaving, headless rendering,
Gymnasium's and SB3's tools, videos, and running past the limits."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # headless rendering; before mujoco is imported

import json
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest

import decomp_gym  # noqa: F401  (registers the ids)
from decomp_gym import policies
from decomp_gym.closedloop import lqr_policy
from decomp_gym.costs import cost_scale, discounted_leaving_charge, start_box, worst_stage_cost
from decomp_gym.envs import SYSTEM_ENV_IDS
from decomp_gym.envs.gl import choose_gl_backend
from decomp_gym.systems import get_system

ROBOTS = list(SYSTEM_ENV_IDS)


# ---------------------------------------------------------------------------- reward


@pytest.mark.parametrize("name", ROBOTS)
def test_cost_scale_and_worst_cost_against_sampling(name):
    """``c_ref`` is the mean stage cost at u0 over the start box; ``c_max`` bounds every sample and is attained."""
    p = get_system(name)
    rng = np.random.default_rng(0)
    box = start_box(p)
    X = rng.uniform(box[:, 0], box[:, 1], size=(200_000, p.n))
    c = p.stage_cost(X, np.broadcast_to(p.u0, (len(X), p.m)))
    assert cost_scale(p) == pytest.approx(c.mean(), rel=5 * c.std() / c.mean() / np.sqrt(len(X)))
    worst = worst_stage_cost(p)
    lo, hi = p.limits[:, 0], p.limits[:, 1]
    X = rng.uniform(lo, hi, size=(50_000, p.n))
    U = rng.uniform(p.lims[:, 0], p.lims[:, 1], size=(50_000, p.m))
    assert np.all(p.stage_cost(X, U) <= worst)
    # the worst corner, found by brute force over all corners of the box
    corners_x = np.array(np.meshgrid(*p.limits, indexing="ij")).reshape(p.n, -1).T
    corners_u = np.array(np.meshgrid(*p.lims, indexing="ij")).reshape(p.m, -1).T
    best = p.stage_cost(corners_x, np.broadcast_to(p.u0, (len(corners_x), p.m))).max()
    best += p.stage_cost(np.broadcast_to(p.goal, (len(corners_u), p.n)), corners_u).max()
    assert worst == pytest.approx(best, rel=1e-12)


def _episode(env, policy, seed):
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    total, steps, infos = 0.0, 0, []
    while True:
        obs, reward, terminated, truncated, info = env.step(policy(obs, rng))
        total += reward
        steps += 1
        infos.append(info)
        if terminated or truncated:
            return total, steps, terminated, infos


@pytest.mark.parametrize("name", ROBOTS)
def test_joint_lqr_returns_more_than_zero_input_and_random_actions(name):
    """On every robot and seed, the joint LQR out-returns doing nothing and acting at random.

    At the default (RL) period with the sampled-data LQR designed for it, and at the closed-loop period with
    the spec's continuous gain. Before the reward was normalised and leaving penalised, random actions
    out-returned the LQR on the biped and the quadcopter (they fall within ~50 steps and stop paying).
    """
    env = gym.make(SYSTEM_ENV_IDS[name])
    p = env.unwrapped.problem
    sampled = policies.lqr(env, control_period=env.unwrapped.dt)
    baselines = {
        "zero": lambda x, rng: np.zeros(p.m),
        "random": lambda x, rng: rng.uniform(p.lims[:, 0], p.lims[:, 1]),
    }
    stayed = 0
    for seed in range(5):
        returns = {key: _episode(env, pol, seed)[0] for key, pol in baselines.items()}
        lqr, _, terminated, _ = _episode(env, lambda x, rng: sampled(x), seed)
        if not terminated:  # (from a few starts the clipped LQR itself falls: the biped's seed 1)
            stayed += 1
            assert lqr > max(returns.values()), (seed, lqr, returns)
    assert stayed >= 4
    closed_loop = gym.make(p.env_id, **p.env_kwargs)
    K = lqr_policy(p)
    lqr = _episode(closed_loop, lambda x, rng: K(x), 0)[0]
    returns = {key: _episode(closed_loop, pol, 0)[0] for key, pol in baselines.items()}
    assert lqr > max(returns.values()), (lqr, returns)


def test_leaving_costs_more_than_the_worst_stay_and_info_keeps_the_raw_cost():
    """The step that leaves pays the worst normalised stage cost for every physics step left, plus one."""
    env = gym.make("PolicyDecomp-Cartpole-v0", horizon=75, leaving_charge="remaining")
    base = env.unwrapped
    p, k = base.problem, base.frame_skip
    total, steps, terminated, infos = _episode(env, lambda x, rng: np.zeros(p.m), 0)
    assert terminated and steps < 75 and k == 4
    worst = worst_stage_cost(p) / cost_scale(p)
    fine = int(round(infos[-1]["time"] / base.timestep))  # physics steps taken, the leaving one included
    assert (steps - 1) * k < fine <= steps * k
    assert infos[-1]["penalty"] == pytest.approx(worst * (75 * k - (fine - 1)), rel=1e-12)
    assert all("penalty" not in info for info in infos[:-1])
    # every physics step inside would have paid at most `worst`: leaving loses to any stay from there
    assert total < -worst * (75 * k - fine)
    # info["cost"] is the raw integral of c(x, u) over the step, independent of the scaling
    fine_env = gym.make("PolicyDecomp-Cartpole-v0", frame_skip=1)
    fine_env.reset(seed=1)
    x = fine_env.unwrapped.state()
    _, reward, _, _, info = fine_env.step(p.u0 + 1.0)
    c = p.stage_cost(x, p.u0 + 1.0)
    assert info["cost"] == pytest.approx(c * base.timestep, rel=1e-12) and reward == pytest.approx(-c / base.cost_scale)


def test_the_discounted_charge_is_one_off_and_staying_still_returns_more():
    """``leaving_charge="discounted"``: the same charge on every step, ``worst k / (1 - gamma)``; any stay,
    discounted by the learner's ``gamma``, returns more than leaving."""
    env = gym.make("PolicyDecomp-Cartpole-v0", leaving_charge="discounted", discount=0.98)
    base = env.unwrapped
    p, k = base.problem, base.frame_skip
    worst_step = worst_stage_cost(p) / cost_scale(p) * k
    charge = worst_step / (1 - 0.98)
    assert charge == pytest.approx(discounted_leaving_charge(worst_step, 0.98), rel=1e-15)
    charges = []
    for seed in range(3):
        _, steps, terminated, infos = _episode(env, lambda x, rng: np.zeros(p.m), seed)
        assert terminated
        charges.append(infos[-1]["penalty"])
    assert charges == pytest.approx([charge] * 3, rel=1e-12)
    # the most any stay can cost from the next step on, discounted, over the longest horizon there is
    stay = worst_step * sum(0.98**j for j in range(1, base.horizon + 1))
    assert stay < charge
    with pytest.raises(ValueError, match="leaving_charge"):
        gym.make("PolicyDecomp-Cartpole-v0", leaving_charge="none")
    with pytest.raises(ValueError, match="discount"):
        gym.make("PolicyDecomp-Cartpole-v0", discount=1.0)


def test_a_typical_step_pays_the_same_order_on_every_robot():
    """A physics step from a start, or at random, pays O(1) on every robot; raw costs differed ~100x between robots."""
    first, random = {}, {}
    for name in ROBOTS:
        env = gym.make(SYSTEM_ENV_IDS[name], frame_skip=1)
        p = env.unwrapped.problem
        K = lqr_policy(p)
        rng = np.random.default_rng(0)
        rewards = [], []
        for seed in range(20):
            x, _ = env.reset(seed=seed)
            rewards[0].append(env.step(K(x))[1])
            rewards[1].append(env.step(rng.uniform(p.lims[:, 0], p.lims[:, 1]))[1])
        first[name], random[name] = -np.mean(rewards[0]), -np.median(rewards[1])
    assert all(0.3 <= v <= 3.0 for v in [*first.values(), *random.values()]), (first, random)
    assert max(random.values()) / min(random.values()) < 3.0


def test_episodes_run_past_the_limits_when_asked():
    """``terminate_outside_limits=False`` keeps the episode going outside and says so in info."""
    env = gym.make("PolicyDecomp-Cartpole-v0", terminate_outside_limits=False)
    p = env.unwrapped.problem
    _, steps, terminated, infos = _episode(env, lambda x, rng: np.zeros(p.m), 0)
    assert not terminated and steps == 200 == env.unwrapped.horizon
    assert any(info["outside_limits"] for info in infos)
    assert all("penalty" not in info for info in infos)
    with pytest.raises(TypeError, match="terminate_outside_limits"):
        gym.make("PolicyDecomp-Cartpole-v0", terminate_outside_limits="no")


def test_manipulator_allows_the_rates_of_its_lqr_swing_up():
    """The joint LQR from every seed stays in the arm's allowed region for 4 s; the spec's +-1.5 rad/s box ends it."""
    system = get_system("manipulator")
    K = lqr_policy(system)
    env = gym.make(system.env_id, **system.env_kwargs)  # at the closed-loop period the gain is designed for
    for seed in range(5):
        _, steps, terminated, _ = _episode(env, lambda x, rng: K(x), seed)
        assert not terminated and steps == 4000
    strict = gym.make("PolicyDecomp-Manipulator-v0", rate_limit=1.5, **system.env_kwargs)
    np.testing.assert_array_equal(strict.unwrapped.region, strict.unwrapped.problem.limits)
    lengths = [_episode(strict, lambda x, rng: K(x), seed)[1] for seed in range(5)]
    assert max(lengths) < 50
    with pytest.raises(ValueError, match="rate_limit"):
        gym.make("PolicyDecomp-Manipulator-v0", rate_limit=1.0)


@pytest.mark.parametrize(
    ("env_id", "fine"),
    [
        ("PolicyDecomp-Quadcopter-v0", {"timestep": 2.5e-4, "frame_skip": 4}),
        ("PolicyDecomp-Cartpole-v0", {"timestep": 1e-3, "frame_skip": 5}),
    ],
)
def test_one_coarse_rk4_step_per_control_step_matches_spec_dt(env_id, fine):
    """The default physics step (one a closed-loop control step) tracks RK4 at the spec's dt along LQR episodes."""
    system = gym.make(env_id).unwrapped.problem
    coarse, precise = gym.make(env_id, **system.env_kwargs).unwrapped, gym.make(env_id, **fine).unwrapped
    assert coarse.dt == precise.dt
    K = lqr_policy(coarse.problem)
    for seed in range(2):
        x, _ = coarse.reset(seed=seed)
        y, _ = precise.reset(options={"state": x})
        for _ in range(int(1.0 / coarse.dt)):
            x, _, t1, _, _ = coarse.step(K(x))
            y, _, t2, _, _ = precise.step(K(y))
            assert t1 == t2
            if t1:
                break
            np.testing.assert_allclose(x, y, rtol=0, atol=1e-7)


# ---------------------------------------------------------------------------- rendering


def test_gl_backend_is_chosen_only_when_unset_and_headless():
    found = {"EGL": "libEGL.so.1", "OSMesa": "libOSMesa.so"}.get
    if sys.platform != "linux":
        pytest.skip("the choice is made on Linux only")
    env = {}
    assert choose_gl_backend(env, found) == "egl" and env == {"MUJOCO_GL": "egl", "PYOPENGL_PLATFORM": "egl"}
    env = {}
    assert choose_gl_backend(env, {"OSMesa": "libOSMesa.so"}.get) == "osmesa" and env["MUJOCO_GL"] == "osmesa"
    for env in ({"MUJOCO_GL": "glfw"}, {"DISPLAY": ":0"}, {"WAYLAND_DISPLAY": "wayland-0"}):
        before = dict(env)
        assert choose_gl_backend(env, found) is None and env == before
    assert choose_gl_backend({}, lambda name: None) is None


_HEADLESS_CHECK = r"""
import json, warnings
import gymnasium as gym
import decomp_gym
from gymnasium.utils.env_checker import check_env
from decomp_gym.envs import register_envs
out = {"MUJOCO_GL": __import__("os").environ.get("MUJOCO_GL"), "checked": []}
for env_id in register_envs():
    kwargs = {"system": "cartpole"} if env_id == "PolicyDecomp-Decompose-v0" else {}
    check_env(gym.make(env_id, **kwargs))  # default arguments: every render mode, "human" included
    out["checked"].append(env_id)
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    env = gym.make("PolicyDecomp-Cartpole-v0", render_mode="human")
    env.reset(seed=0)
    env.step(env.action_space.sample())
    out["human"] = env.render()
out["warnings"] = [str(w.message) for w in caught]
frame = gym.make("PolicyDecomp-Cartpole-v0", render_mode="rgb_array")
frame.reset(seed=0)
img = frame.render()
out["frame"] = [list(img.shape), int(img.std() > 5)]
print(json.dumps(out))
"""


def test_headless_check_env_human_and_rgb_array_in_a_fresh_process(tmp_path):
    """No display, no MUJOCO_GL: check_env with defaults passes on every id, "human" warns, rgb_array renders.

    Before, the "human" viewer printed "could not initialize GLFW" and ended the process (rc 1).
    """
    dropped = ("DISPLAY", "WAYLAND_DISPLAY", "MUJOCO_GL", "PYOPENGL_PLATFORM")
    env = {k: v for k, v in os.environ.items() if k not in dropped}
    run = subprocess.run(
        [sys.executable, "-c", _HEADLESS_CHECK], env=env, cwd=tmp_path, capture_output=True, text=True, timeout=300
    )
    assert run.returncode == 0, run.stderr[-3000:]
    out = json.loads(run.stdout.strip().splitlines()[-1])
    assert out["MUJOCO_GL"] in ("egl", "osmesa")
    assert len(out["checked"]) == 9
    assert out["human"] is None
    assert sum("nothing will be shown" in w for w in out["warnings"]) == 1
    assert out["frame"] == [[480, 640, 3], 1]


def test_recorded_video_plays_in_simulated_time(tmp_path):
    """RecordVideo (the ``video`` extra) writes a clip whose length is the simulated time: 50 fps at 20 ms."""
    pytest.importorskip("moviepy")
    imageio = pytest.importorskip("imageio.v3")
    env = gym.make("PolicyDecomp-Cartpole-v0", render_mode="rgb_array", width=160, height=120, max_episode_steps=40)
    folder = tmp_path / "videos"  # RecordVideo warns when its folder exists already
    env = gym.wrappers.RecordVideo(env, str(folder), episode_trigger=lambda k: True, disable_logger=True)
    env.reset(seed=0)
    K = lqr_policy(env.unwrapped.problem)
    done, obs = False, env.unwrapped.state()
    while not done:
        obs, _, terminated, truncated, _ = env.step(K(obs))
        done = terminated or truncated
    env.close()
    (clip,) = folder.glob("*.mp4")
    meta = imageio.immeta(clip, plugin="pyav") if _has_pyav() else imageio.immeta(clip)
    frames = imageio.imread(clip, index=None)
    assert frames.shape[0] == 41  # the reset frame and one per step
    assert meta["fps"] == pytest.approx(1 / env.unwrapped.dt) == pytest.approx(50.0)


def test_real_time_video_keeps_a_frame_every_kth_step_at_fine_periods(tmp_path):
    """At the closed-loop period (5 ms) a clip of 40 steps keeps every 4th frame and plays 0.2 s at 50 fps."""
    pytest.importorskip("moviepy")
    imageio = pytest.importorskip("imageio.v3")
    from decomp_gym.envs import RealTimeVideo
    from decomp_gym.envs.video import frames_every

    assert [frames_every(dt) for dt in (1e-3, 5e-3, 0.01, 0.02, 0.05)] == [20, 4, 2, 1, 1]
    with pytest.raises(ValueError, match="fps"):
        frames_every(0.01, fps=0)
    env = gym.make(
        "PolicyDecomp-Cartpole-v0", control_period=5e-3, render_mode="rgb_array", width=160, height=120, horizon=40
    )
    folder = tmp_path / "videos"
    env = RealTimeVideo(env, str(folder), episode_trigger=lambda k: True, disable_logger=True)
    assert env.frame_every == 4
    obs, _ = env.reset(seed=0)
    K = lqr_policy(env.unwrapped.problem)
    steps, done = 0, False
    while not done:
        obs, _, terminated, truncated, _ = env.step(K(obs))
        steps, done = steps + 1, terminated or truncated
    assert steps == 40 and len(env.recorded_frames) == 11  # the reset frame and one every 4 steps
    env.close()
    (clip,) = folder.glob("*.mp4")
    meta = imageio.immeta(clip, plugin="pyav") if _has_pyav() else imageio.immeta(clip)
    frames = imageio.imread(clip, index=None)
    assert frames.shape[0] in (10, 11)  # moviepy may drop the last frame when 11 / 50 s rounds down
    assert meta["fps"] == pytest.approx(50.0)


def _has_pyav() -> bool:
    try:
        import av  # noqa: F401
    except ImportError:
        return False
    return True
