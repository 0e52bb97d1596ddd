"""decomp_gym.policies: the normalised action map, policies as env callables, and the sampled-data LQR."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym
import numpy as np
import pytest
from scipy.linalg import expm

import decomp_gym  # noqa: F401  (registers the ids)
from decomp_gym import policies
from decomp_gym.closedloop import lqr_policy
from decomp_gym.envs import SYSTEM_ENV_IDS
from decomp_gym.systems import get_system

ROBOTS = list(SYSTEM_ENV_IDS)


# ---------------------------------------------------------------------------- the action map


@pytest.mark.parametrize("name", ROBOTS)
def test_unit_map_sends_zero_to_u0_and_the_unit_box_onto_lims(name):
    p = get_system(name)
    lo, hi = p.lims[:, 0], p.lims[:, 1]
    np.testing.assert_array_equal(policies.unit_to_input(np.zeros(p.m), p.lims, p.u0), p.u0)
    np.testing.assert_allclose(policies.unit_to_input(np.ones(p.m), p.lims, p.u0), hi, rtol=1e-15)
    np.testing.assert_allclose(policies.unit_to_input(-np.ones(p.m), p.lims, p.u0), lo, rtol=1e-15, atol=1e-12)
    rng = np.random.default_rng(1)
    a = rng.uniform(-1, 1, size=(500, p.m))
    u = policies.unit_to_input(a, p.lims, p.u0)
    assert np.all((u >= lo - 1e-9) & (u <= hi + 1e-9))
    np.testing.assert_allclose(policies.input_to_unit(u, p.lims, p.u0), a, rtol=0, atol=1e-12)
    # monotone in each input, and affine (the middle of lims) where u0 is the middle
    order = np.argsort(a[:, 0])
    assert np.all(np.diff(u[order, 0]) >= 0)
    middle = np.isclose(p.u0, (lo + hi) / 2)
    affine = lo + (a + 1) / 2 * (hi - lo)
    np.testing.assert_allclose(u[:, middle], affine[:, middle], rtol=1e-12, atol=1e-12)
    assert middle.all() == (name != "biped")  # the biped's standing forces sit low in their range
    np.testing.assert_array_equal(policies.input_to_unit(hi + 5.0, p.lims, p.u0), np.ones(p.m))


# ---------------------------------------------------------------------------- EnvPolicy


def test_lqr_of_an_env_speaks_its_spaces():
    env = gym.make("PolicyDecomp-Cartpole-v0", dtype="float32", normalize_actions=True)
    act = policies.lqr(env)
    p = env.unwrapped.problem
    assert act.normalized and act.dtype == np.float32
    obs, _ = env.reset(seed=0)
    a = act(obs)
    assert a.dtype == np.float32 and env.action_space.contains(a)
    K = lqr_policy(p)
    np.testing.assert_allclose(a, policies.input_to_unit(K(obs.astype(np.float64)), p.lims, p.u0), rtol=1e-6)
    batch = np.stack([obs, obs + 0.01])
    actions, state = act.predict(batch)
    assert actions.shape == (2, p.m) and state is None
    np.testing.assert_allclose(actions[0], a, rtol=1e-6)
    # the same by name, by env id and by system, with the options written out
    for target in ("cartpole", "PolicyDecomp-Cartpole-v0", "decomp_gym:PolicyDecomp-Cartpole-v0", p):
        same = policies.lqr(target, normalized=True, dtype=np.float32)
        np.testing.assert_array_equal(same(obs), a)
    plain = policies.lqr("cartpole")
    np.testing.assert_allclose(plain(obs), K(obs.astype(np.float64)), rtol=1e-12)
    with pytest.raises(ValueError, match="neither a system"):
        policies.lqr("PolicyDecomp-Nothing-v0")
    with pytest.raises(TypeError):
        policies.lqr(3)
    with pytest.raises(ValueError, match="last dimension"):
        act(np.zeros(3))


def test_an_env_policy_runs_in_sb3_evaluate_policy():
    """``EnvPolicy.predict`` is SB3's interface: ``evaluate_policy`` gives the LQR's returns on a vector env."""
    evaluation = pytest.importorskip("stable_baselines3.common.evaluation")
    from stable_baselines3.common.env_util import make_vec_env

    vec = make_vec_env("PolicyDecomp-Cartpole-v0", n_envs=2, seed=5, env_kwargs={"normalize_actions": True})
    act = policies.lqr(vec.envs[0])
    returns, lengths = evaluation.evaluate_policy(act, vec, n_eval_episodes=2, return_episode_rewards=True)
    env = gym.make("PolicyDecomp-Cartpole-v0", normalize_actions=True)
    expected = []
    for k in range(2):  # make_vec_env seeds env k with seed + k
        obs, _ = env.reset(seed=5 + k)
        total, steps, done = 0.0, 0, False
        while not done:
            obs, r, term, trunc, _ = env.step(act(obs))
            total, steps, done = total + r, steps + 1, term or trunc
        expected.append((total, steps))
    got = sorted(zip(returns, lengths))
    assert [length for _, length in got] == [steps for _, steps in sorted(expected)]
    np.testing.assert_allclose([r for r, _ in got], [r for r, _ in sorted(expected)], rtol=1e-6)  # SB3 keeps float32


def test_for_env_refuses_another_systems_policy():
    env = gym.make("PolicyDecomp-Cartpole-v0")

    class Foreign:
        system = get_system("quadcopter")

        def __call__(self, x):
            return np.zeros(4)

    with pytest.raises(ValueError, match="quadcopter"):
        policies.for_env(Foreign(), env)
    with pytest.raises(TypeError, match="no system"):
        policies.for_env(lambda x: x, None)
    with pytest.raises(TypeError, match="callable"):
        policies.EnvPolicy(3, get_system("cartpole"))


def test_a_dp_policy_as_an_env_callable():
    """``DecomposedPolicy.as_callable``: the tables' inputs, in the env's convention; incomplete policies refuse."""
    from decomp_gym.synthesis import DecomposedPolicy, solve

    system = get_system("cartpole")
    dp = solve(system, "[pi_{F}(x, dx), pi_{tau}(theta, dtheta)]", seed=0, num_points=7)
    env = gym.make("PolicyDecomp-Cartpole-v0", normalize_actions=True, dtype="float32")
    act = dp.as_callable(env)
    obs, _ = env.reset(seed=2)
    np.testing.assert_allclose(act(obs), policies.input_to_unit(dp(obs.astype(float)), system.lims, system.u0), 1e-6)
    assert act(obs).dtype == np.float32
    physical = dp.as_callable()
    np.testing.assert_array_equal(physical(obs), dp(obs.astype(float)))
    partial = DecomposedPolicy(dp.system, dp.tree, dp.settings, dp.solutions[:1])
    with pytest.raises(ValueError, match="incomplete"):
        partial.as_callable()
    with pytest.raises(ValueError, match="quadcopter"):
        dp.as_callable(gym.make("PolicyDecomp-Quadcopter-v0"))


# ---------------------------------------------------------------------------- the sampled-data LQR


def _hold_cost_by_quadrature(system, K, x0, h, holds, substeps=40):
    """``int e^(-lambda t) c dt`` of the linearised system under ``u = -K x`` held ``h`` (fine matrix steps)."""
    A, B = system.jacobians()
    n, m = system.n, system.m
    F = np.zeros((n + m, n + m))
    F[:n, :n], F[:n, n:] = A, B
    step = expm(F * (h / substeps))
    total, x, t = 0.0, np.array(x0, dtype=float), 0.0
    for _ in range(holds):
        z = np.concatenate([x, -K @ x])
        for _ in range(substeps):  # trapezoid over the hold
            z_next = step @ z
            c0 = z[:n] @ system.Q @ z[:n] + z[n:] @ system.R @ z[n:]
            c1 = z_next[:n] @ system.Q @ z_next[:n] + z_next[n:] @ system.R @ z_next[n:]
            dt = h / substeps
            total += 0.5 * dt * (np.exp(-system.lam * t) * c0 + np.exp(-system.lam * (t + dt)) * c1)
            z, t = z_next, t + dt
        x = z[:n]
    return total


@pytest.mark.parametrize("name", ROBOTS)
def test_sampled_lqr_tends_to_the_continuous_gain(name):
    system = get_system(name)
    K = lqr_policy(system).K
    Kd = policies.sampled_lqr_gain(system, 1e-6)
    assert np.abs(Kd - K).max() <= 1e-3 * np.abs(K).max()


def test_sampled_lqr_is_optimal_among_gains_for_its_hold():
    """On the cart-pole's linearisation held 40 ms: the sampled gain's discounted cost (by quadrature, not
    Van Loan) is below the continuous gain's and below every perturbed gain's."""
    system = get_system("cartpole")
    h = 0.04
    Kd = policies.sampled_lqr_gain(system, h)
    Kc = lqr_policy(system).K
    rng = np.random.default_rng(3)
    x0 = np.array([0.3, 0.1, 0.2, -0.1])
    best = _hold_cost_by_quadrature(system, Kd, x0, h, holds=100)
    assert best < _hold_cost_by_quadrature(system, Kc, x0, h, holds=100)
    for _ in range(3):
        other = Kd * (1 + 0.05 * rng.standard_normal(Kd.shape))
        assert best < _hold_cost_by_quadrature(system, other, x0, h, holds=100)


@pytest.mark.parametrize("name", ROBOTS)
def test_sampled_lqr_stabilises_the_hold_where_the_continuous_gain_may_not(name):
    """The sampled closed loop ``Phi - Gamma K`` at 20 ms: stable with the sampled gain on every robot; the spec's
    continuous gain is unstable there but on the cart-pole (it holds up to a 4.9 ms hold on the biped, 1.02 ms
    on the manipulator, 15 ms on the quadcopter and 99 ms on the cart-pole)."""
    system = get_system(name)
    A, B = system.jacobians()
    n, m = system.n, system.m
    F = np.zeros((n + m, n + m))
    F[:n, :n], F[:n, n:] = A, B
    E = expm(F * 0.02)
    Phi, Gamma = E[:n, :n], E[:n, n:]

    def radius(K):
        return np.abs(np.linalg.eigvals(Phi - Gamma @ K)).max()

    assert radius(policies.sampled_lqr_gain(system, 0.02)) < 1.0
    assert (radius(lqr_policy(system).K) > 1.0) == (name != "cartpole")
    with pytest.raises(ValueError, match="control_period"):
        policies.sampled_lqr_gain(system, 0.0)
