"""The risk-seeking advantages: complete episodes found in SB3's rollout arrays, and only the top fraction pushed up."""

from __future__ import annotations

import numpy as np
import pytest

from decomp_gym.agents.risk_seeking import elite_advantages, episode_returns


def test_a_hand_made_rollout():
    # env 0: an episode from before (steps 0-1), one of steps 2-4 (return 0.3), one still running (5).
    # env 1: episodes 0-2 (return 0.1), 3-5 (return 0.5, ends with the rollout).
    rewards = np.array([[0.2, 0.0], [0.1, 0.05], [0.0, 0.05], [0.1, 0.2], [0.2, 0.2], [0.4, 0.1]])
    starts = np.array([[0, 1], [0, 0], [1, 0], [0, 1], [0, 0], [1, 0]])
    episodes = episode_returns(rewards, starts, last_dones=np.array([False, True]))
    assert [(e, a, b) for e, a, b, _ in episodes] == [(0, 2, 5), (1, 0, 3), (1, 3, 6)]
    assert [g for *_, g in episodes] == pytest.approx([0.3, 0.1, 0.5])
    # Top half of (0.1, 0.3, 0.5): q = the median 0.3; only the 0.5 episode moves, by 0.2 / std.
    adv = elite_advantages(rewards, starts, np.array([False, True]), 0.5)
    expected = np.zeros_like(rewards)
    expected[3:6, 1] = 0.2 / np.std([0.3, 0.1, 0.5])
    assert adv == pytest.approx(expected, abs=1e-6)
    assert not elite_advantages(rewards[:2, :1], starts[:2, :1], np.array([False]), 0.5).any()  # nothing complete


@pytest.mark.parametrize("fraction", [0.05, 0.25, 1.0])
def test_against_a_step_by_step_walk(fraction):
    rng = np.random.default_rng(7)
    steps, envs = 60, 5
    rewards = rng.normal(size=(steps, envs))
    starts = rng.random((steps, envs)) < 0.3
    starts[0, :2] = True
    dones = rng.random(envs) < 0.5
    # Walk each env's steps, closing an episode at the next start (or at a done last step).
    found = []
    for e in range(envs):
        current, total = None, 0.0
        for t in range(steps):
            if starts[t, e]:
                if current is not None:
                    found.append((e, current, t, total))
                current, total = t, 0.0
            total += rewards[t, e]
        if current is not None and dones[e]:
            found.append((e, current, steps, total))
    got = episode_returns(rewards, starts, dones)
    assert [x[:3] for x in got] == [x[:3] for x in found]
    assert [x[3] for x in got] == pytest.approx([x[3] for x in found])
    returns = np.array([x[3] for x in found])
    adv = elite_advantages(rewards, starts, dones, fraction)
    pushed = [x for x in found if adv[x[1], x[0]] > 0]
    # The pushed episodes are those strictly above the quantile, and at most ceil(fraction * count) of them.
    q = np.quantile(returns, 1 - fraction)
    assert {x[:3] for x in pushed} == {x[:3] for x in found if x[3] > q}
    assert len(pushed) <= int(np.ceil(fraction * len(found)))
    for e, a, b, g in found:
        assert np.allclose(adv[a:b, e], max(g - q, 0.0) / returns.std())
    covered = np.zeros((steps, envs), bool)
    for e, a, b, _ in found:
        covered[a:b, e] = True
    assert not adv[~covered].any()  # incomplete episodes get nothing


def test_fraction_is_checked():
    with pytest.raises(ValueError, match="fraction"):
        elite_advantages(np.zeros((2, 1)), np.ones((2, 1)), np.ones(1, bool), 0.0)


def test_a_bonus_changes_the_ranking_not_the_rewards():
    # Three one-env episodes of returns 0.1, 0.3, 0.5; a bonus of 0.5 on the first one's last step lifts it to 0.6,
    # above the others: with the top half (q = the median of 0.6, 0.3, 0.5 = 0.5) only it is pushed, by 0.1 / std.
    rewards = np.array([[0.0], [0.1], [0.3], [0.2], [0.3]])
    starts = np.array([[1], [0], [1], [1], [0]])
    bonus = np.zeros_like(rewards)
    bonus[1, 0] = 0.5
    adv = elite_advantages(rewards, starts, np.array([True]), 0.5, bonus=bonus)
    expected = np.zeros_like(rewards)
    expected[0:2, 0] = 0.1 / np.std([0.6, 0.3, 0.5])
    assert adv == pytest.approx(expected, abs=1e-6)
    assert rewards[1, 0] == 0.1  # the caller's rewards are untouched
    plain = elite_advantages(rewards, starts, np.array([True]), 0.5)  # without it, the 0.5 episode is the elite
    assert plain[0:2, 0].tolist() == [0.0, 0.0] and plain[3:5, 0] == pytest.approx(0.2 / np.std([0.1, 0.3, 0.5]))
