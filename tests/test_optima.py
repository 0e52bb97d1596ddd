"""The shipped certified optima: each file still describes its system, every tree in it rescores to the same
figures with a fresh Evaluator, and on the small systems brute force finds the same optimum."""

from __future__ import annotations

import dataclasses
import math

import pytest

from decomp_gym.combinatorics import count, enumerate_all
from decomp_gym.estimate import Evaluator
from decomp_gym.exhaustive_search import fingerprint
from decomp_gym.optima import OPTIMUM_RTOL, certified_optimum, certified_systems
from decomp_gym.systems import get_system

SHIPPED = certified_systems()


def test_the_robots_and_the_small_systems_are_shipped():
    assert {"biped", "manipulator", "quadcopter", "cartpole", "manipulator2", "manipulator3"} <= set(SHIPPED)


@pytest.mark.parametrize("name", SHIPPED)
def test_every_shipped_tree_rescores_to_its_figures(name):
    system = get_system(name)
    optimum = certified_optimum(name)
    assert optimum.fingerprint == fingerprint(system) and optimum.count == count(system.n, system.m)
    assert optimum.command.startswith(f"decomp-gym exhaustive {name} ")
    evaluator = Evaluator(system)
    fresh = evaluator.evaluate([t.tree for t in optimum.top])
    for shipped, key, est in zip(optimum.top, optimum.keys, fresh):
        assert shipped.tree.key().hex() == key
        assert est.fitness == pytest.approx(shipped.fitness, rel=1e-9)
        assert est.f_comp == pytest.approx(shipped.f_comp, rel=1e-12)
        # err_lqr of an exact tree is round-off, far below the floor eps that F uses
        assert abs(est.err_lqr - shipped.err_lqr) <= max(1e-9 * abs(shipped.err_lqr), 1e-6 * evaluator.ref.eps)
    fitness = [t.fitness for t in optimum.top]
    assert fitness == sorted(fitness) and optimum.fitness == fitness[0]
    assert optimum.optimal and all(optimum.reached(t.fitness) for t in optimum.optimal)
    assert optimum.score(optimum.fitness) == 1.0 and optimum.score(10 * optimum.fitness) == pytest.approx(0.1)
    assert optimum.score(math.inf) == 0.0


@pytest.mark.parametrize("name", [n for n in SHIPPED if count(get_system(n).n, get_system(n).m) <= 20_000])
def test_brute_force_finds_the_shipped_optimum_on_the_small_systems(name):
    system = get_system(name)
    estimates = Evaluator(system).evaluate(list(enumerate_all(system.n, system.m)))
    best = min(e.fitness for e in estimates)
    optimum = certified_optimum(name)
    assert best == pytest.approx(optimum.fitness, rel=1e-12)
    ties = sum(e.fitness <= best * (1 + OPTIMUM_RTOL) for e in estimates)
    assert len(optimum.optimal) == min(ties, len(optimum.top))


def test_a_changed_system_or_an_unknown_one_is_refused():
    changed = dataclasses.replace(get_system("cartpole"), Q=get_system("cartpole").Q * 2)
    with pytest.raises(ValueError, match="fingerprint"):
        certified_optimum(changed)
    with pytest.raises(ValueError, match="no certified optimum"):
        certified_optimum(dataclasses.replace(get_system("cartpole"), name="cartpole_copy"))
    with pytest.raises(TypeError, match="ControlProblem"):
        certified_optimum(42)
