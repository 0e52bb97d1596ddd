"""``closedloop.rollouts``: many starts in MuJoCo envs side by side give the runs that ``rollout`` gives one by one."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest

import decomp_gym  # noqa: F401 - registers the env ids
from decomp_gym.closedloop import env_factory, lqr_policy, rollout, rollouts, sample_states
from decomp_gym.synthesis import solve
from decomp_gym.systems import get_system


@pytest.mark.parametrize("name", ["cartpole", "quadcopter"])
def test_lockstep_runs_equal_one_by_one_runs(name):
    system = get_system(name)
    policy = lqr_policy(system)
    X = sample_states(system, 5, np.random.default_rng(3), "limits")  # some leave the limits
    factory = env_factory(system)
    batch = rollouts(policy, factory, X, system, seconds=1.0, batch=2)  # three batches of envs
    alone = [rollout(policy, factory, x, system, seconds=1.0) for x in X]
    assert batch.costs == pytest.approx([r.cost for r in alone], rel=1e-9)
    assert batch.success.tolist() == [r.success for r in alone]
    assert batch.terminated.tolist() == [r.terminated for r in alone]
    assert batch.charges == pytest.approx([r.charge for r in alone], rel=1e-9)
    assert np.allclose(batch.final_states, [r.final_state for r in alone], atol=1e-9)


def test_a_dp_policy_in_lockstep_and_bad_input():
    cart = get_system("cartpole")
    policy = solve(
        cart,
        '[{"inputs":["F"],"states":["x","dx"]},{"inputs":["tau"],"states":["theta","dtheta"]}]',
        num_points=5,
        max_iter=3,
    )
    X = sample_states(cart, 3, 0, "state_bounds")
    factory = lambda: gymnasium.make(cart.env_id)  # noqa: E731
    batch = rollouts(policy, factory, X, seconds=0.5)
    alone = [rollout(policy, factory, x, seconds=0.5) for x in X]
    assert batch.costs == pytest.approx([r.cost for r in alone], rel=1e-9)
    with pytest.raises(ValueError, match="starts must have shape"):
        rollouts(policy, factory, np.zeros((2, 3)))
    with pytest.raises(ValueError, match="batch must be a positive integer"):
        rollouts(policy, factory, X, batch=0)
