"""Closed-loop costs never let a run that leaves the limits look cheaper than one that stays; starts lie inside."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import json

import gymnasium as gym
import numpy as np
import pytest

import decomp_gym  # noqa: F401  (registers the ids)
from decomp_gym import cli
from decomp_gym.closedloop import compare_values, env_factory, lqr_policy, rollout, sample_states, simulate
from decomp_gym.costs import worst_stage_cost
from decomp_gym.envs import SYSTEM_ENV_IDS
from decomp_gym.systems import get_system

ROBOTS = list(SYSTEM_ENV_IDS)


def _brute_charge(system, h, paid, steps, region=None):
    """The discounted worst-state cost of the steps ``paid .. steps-1``, summed term by term."""
    worst = worst_stage_cost(system, region)
    return sum(worst * h * system.gamma ** (j * h / system.dt) for j in range(paid, steps))


def _zero(system):
    return lambda x: np.zeros((*np.shape(x)[:-1], system.m))


@pytest.mark.parametrize("name", ["quadcopter", "biped"])
def test_a_policy_that_falls_never_costs_less_than_the_lqr(name):
    """Zero input falls out of the limits within a second; before, its truncated cost undercut the LQR's.

    This is the report's quadcopter-heuristic bug in small: runs stopped being charged when they left.
    """
    system = get_system(name)
    X = sample_states(system, 12, 0, "state_bounds")
    lqr = simulate(lqr_policy(system), X, system, seconds=0.6, dt=1e-3, record=False)
    zero = simulate(_zero(system), X, system, seconds=0.6, dt=1e-3, record=False)
    assert zero.terminated.all()
    assert np.mean(zero.costs) > np.mean(lqr.costs)
    assert np.all(zero.charges > 0) and np.all(lqr.charges[~lqr.terminated] == 0)


def test_charge_equals_the_term_by_term_sum_in_simulate_and_in_the_env():
    system = get_system("cartpole")
    x0 = np.array([0.3, 0.0, np.pi - 0.9, 0.0])
    run = simulate(_zero(system), x0, system, seconds=1.0).trajectory(0)
    assert run.terminated
    inside = np.all((run.states >= system.limits[:, 0]) & (run.states <= system.limits[:, 1]), axis=-1)
    paid = int(np.argmax(~inside))  # the first state outside came after this many steps
    assert run.charge == pytest.approx(_brute_charge(system, system.dt, paid, 1000), rel=1e-9)
    env = env_factory(system)()  # the closed loop's env, at its 5 ms period
    h = env.unwrapped.dt
    traj = rollout(_zero(system), env, x0, system, seconds=2.0)
    assert traj.terminated and len(traj.actions) < 400
    assert traj.charge == pytest.approx(_brute_charge(system, h, len(traj.actions), 400), rel=1e-9)
    free = np.sum(system.gamma ** (traj.times[:-1] / system.dt) * system.stage_cost(traj.states[:-1], traj.actions)) * h
    assert traj.cost == pytest.approx(free + traj.charge, rel=1e-12)
    # the LQR from the same start stays, and pays less than the run that fell
    stay = rollout(lqr_policy(system), env, x0, system, seconds=2.0)
    assert not stay.terminated and stay.charge == 0.0 and stay.cost < traj.cost


def test_compare_values_reports_the_share_of_runs_that_left():
    system = get_system("cartpole")
    policies = {"lqr": lqr_policy(system), "zero": _zero(system)}
    result = compare_values(policies, system, reference="lqr", samples=8, seconds=1.0)
    assert result.left_limits["zero"] == 1.0 and 0.0 <= result.left_limits["lqr"] < 1.0
    assert result.mean_cost["zero"] > result.mean_cost["lqr"]


@pytest.mark.parametrize("name", ROBOTS)
def test_starts_drawn_from_state_bounds_lie_inside_the_limits(name):
    """Seeds 0-19: the starts of rollout, basin and compare_values are valid env starts (state_bounds clipped)."""
    system = get_system(name)
    env = gym.make(SYSTEM_ENV_IDS[name]).unwrapped
    lo = np.maximum(system.state_bounds[:, 0], system.limits[:, 0])
    hi = np.minimum(system.state_bounds[:, 1], system.limits[:, 1])
    for seed in range(20):
        x = sample_states(system, 1, seed, "state_bounds")[0]
        assert np.all((x >= lo) & (x <= hi)), (seed, x)
        env.validate_state(x)  # raises ValueError outside the limits
    X = sample_states(system, 2000, 0, "state_bounds")  # still uniform over the whole clipped box
    tol = 0.01 * (hi - lo)
    assert np.allclose(X.min(0), lo, atol=tol) and np.allclose(X.max(0), hi, atol=tol)


def test_cli_rollout_of_the_quadcopter_lqr_runs_on_its_default_seed(capsys):
    """``decomp-gym rollout quadcopter --policy lqr`` failed on seed 0 (theta = -0.721 outside +-0.7)."""
    assert cli.main(["rollout", "quadcopter", "--policy", "lqr", "--seconds", "0.2", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert "cost" in json.dumps(out)
