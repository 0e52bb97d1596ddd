"""The one Pareto filter (decomp_gym/pareto.py) against a brute-force dominance check."""

from __future__ import annotations

import numpy as np
import pytest

from decomp_gym.pareto import front_superset, pareto_front


def brute_force(points):
    """Every point that no other point dominates (<= in both, < in one)."""
    return [
        p for p in points if not any(q[0] <= p[0] and q[1] <= p[1] and (q[0], q[1]) != (p[0], p[1]) for q in points)
    ]


@pytest.mark.parametrize("seed", range(5))
def test_keep_ties_is_the_brute_force_front(seed):
    rng = np.random.default_rng(seed)
    points = [(float(a), float(b), i) for i, (a, b) in enumerate(rng.integers(0, 8, (200, 2)))]  # many exact ties
    front = pareto_front(points, rtol=0, keep_ties=True)
    assert sorted(front, key=lambda p: p[2]) == sorted(brute_force(points), key=lambda p: p[2])
    assert [p[:2] for p in front] == sorted(p[:2] for p in front)
    single = pareto_front(points, rtol=0)
    assert {p[:2] for p in single} == {p[:2] for p in front} and len(single) == len({p[:2] for p in front})


def test_rtol_merges_round_off_and_keeps_the_cheapest():
    points = [(1.0, 5.0, "a"), (1.0 + 1e-12, 3.0, "b"), (2.0, 1.0, "c"), (2.0, 4.0, "d")]
    assert [p[2] for p in pareto_front(points)] == ["b", "c"]
    assert [p[2] for p in pareto_front(points, rtol=0)] == ["a", "b", "c"]


@pytest.mark.parametrize("seed", range(3))
def test_front_superset_contains_the_front(seed):
    rng = np.random.default_rng(seed)
    f_err, f_comp = rng.random(300), rng.random(300)
    keep = front_superset(f_err, f_comp)
    exact = {p[2] for p in brute_force([(a, b, i) for i, (a, b) in enumerate(zip(f_err, f_comp))])}
    assert exact <= set(keep.tolist())
    assert len(front_superset(np.zeros(0), np.zeros(0))) == 0
