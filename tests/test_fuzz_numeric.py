"""Non-finite dynamics never score (issue 25, item 3): NaN or infinite ``f`` is an error naming the system, or a
tree marked unstable (``err = inf``, ``F = 1``), in every estimator, search, exhaustive search, the DP and the closed
loop; never a finite good score.

Three classes of broken dynamics, on small linear toys registered here (4 states, 2 inputs):

- broken at the goal (NaN, inf, a NaN real part with a zero imaginary part, which the complex step alone reads as a
  zero Jacobian, and a real array for complex inputs): the system itself is broken, so every entry point refuses it
  with a ``ValueError`` naming it;
- broken in a sub-problem only (NaN wherever input ``ub`` is exactly 0): docs/spec.md section 2 linearises a node at ``u0`` on
  its subtree's inputs and 0 elsewhere, so exactly the trees with a node whose subtree lacks ``ub`` are non-finite.
  Those must be unstable, and every other tree must score exactly as on the same dynamics without the NaN (the
  independent truth: at every point those trees read, the two dynamics agree);
- finite at the goal, NaN away from it: the closed-loop and DDP estimates must charge or drop such runs, never count
  them as successes, and the DP must stop with a message naming the system instead of a NaN table.
"""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest
from threadpoolctl import threadpool_limits

from decomp_gym import cli
from decomp_gym.combinatorics import count, enumerate_all
from decomp_gym.estimate import Evaluator, closed_loop_estimates, ddp_estimates, estimate, reference
from decomp_gym.systems import SYSTEMS, ControlProblem
from decomp_gym.tree import InputTree

COUPLING = 0.3


def _linear(x, u, u0=(1.0, 1.0)):
    """Two coupled double integrators, an equilibrium at the origin with ``u = u0``."""
    a, da, b, db = (x[..., i] for i in range(4))
    ua, ub = u[..., 0] - u0[0], u[..., 1] - u0[1]
    return np.stack(np.broadcast_arrays(da, a + ua + COUPLING * b, db, b + ub + 0.2 * a), axis=-1)


def _toy(dynamics, name: str = "numtoy", **over) -> ControlProblem:
    fields = dict(
        name=name,
        state_names=("a", "da", "b", "db"),
        input_names=("ua", "ub"),
        dynamics=dynamics,
        goal=[0, 0, 0, 0],
        u0=[1, 1],
        Q=np.eye(4),
        R=np.eye(2),
        gamma=0.99,
        dt=0.01,
        limits=[[-1, 1]] * 4,
        state_bounds=[[-0.5, 0.5]] * 4,
        lims=[[-4, 6]] * 2,
        num_points=[5, 5, 5, 5],
        num_action_samples=[3, 3],
        max_iter=5,
        max_policy_iter=5,
    )
    return ControlProblem(**{**fields, **over})


# ---- broken at the goal ---------------------------------------------------------------------------


def _nan(x, u):
    return _linear(x, u) * np.nan


def _inf(x, u):
    return _linear(x, u) + np.inf


def _nan_real_part(x, u):
    """NaN + 0j: the imaginary part that the complex step reads is 0, so its Jacobians alone look like zeros."""
    return np.where(np.ones(np.shape(x)[:-1] + (4,), dtype=bool), np.nan, _linear(x, u))


def _real_only(x, u):
    return np.real(_linear(x, u))


BROKEN = {"nan": _nan, "inf": _inf, "nan+0j": _nan_real_part, "real": _real_only}


@pytest.mark.parametrize("kind", list(BROKEN))
def test_a_system_broken_at_its_goal_is_refused_by_every_estimator(kind):
    system = _toy(BROKEN[kind])
    tree = next(iter(enumerate_all(4, 2)))
    match = r"system 'numtoy'.*(not finite|real values)"
    with pytest.raises(ValueError, match=match):
        system.jacobians()
    for call in (
        lambda: reference(system),
        lambda: estimate(system, tree),
        lambda: Evaluator(system),
        lambda: closed_loop_estimates(system, [tree], starts=4, seconds=0.1),
        lambda: ddp_estimates(system, [tree], starts=2, seconds=0.1, max_iter=2),
    ):
        with pytest.raises(ValueError, match=match):
            call()


@pytest.mark.parametrize("method", ["ga", "random", "nsga2", "mcts"])
def test_no_search_scores_a_system_broken_at_its_goal(method):
    from decomp_gym.agents import Budget, get_method

    with pytest.raises(ValueError, match=r"system 'numtoy'.*not finite"):
        get_method(method)(_toy(_nan_real_part), Budget(evals=10), seed=0)


def test_exhaustive_and_the_dp_refuse_a_system_broken_at_its_goal():
    from decomp_gym.exhaustive_search import exhaustive
    from decomp_gym.synthesis import solve

    system = _toy(_nan)
    with pytest.raises(ValueError, match=r"system 'numtoy'.*not finite"):
        exhaustive(system, workers=1)
    with pytest.raises(ValueError, match=r"system 'numtoy'.*not finite"):
        solve(system, InputTree.undecomposed(4, 2), num_points=3, max_iter=2, seed=0)


@pytest.fixture
def registered(monkeypatch):
    """``registered(name, dynamics)``: the toy registered under ``name`` for the CLI, removed afterwards."""

    def add(name: str, dynamics) -> str:
        monkeypatch.setitem(SYSTEMS, name, lambda: _toy(dynamics, name=name))
        return name

    return add


@pytest.mark.parametrize(
    "command",
    [
        ["estimate", "{name}", '[{{"inputs":["ua"],"states":["a","da"]}},{{"inputs":["ub"],"states":["b","db"]}}]'],
        ["search", "{name}", "--method", "ga", "--evals", "10", "--no-progress"],
        ["exhaustive", "{name}", "--workers", "1", "--quiet"],
        ["rollout", "{name}", "--policy", "lqr"],
        ["basin", "{name}", "--policy", "lqr", "--samples", "4", "--no-progress"],
        ["solve", "{name}", "joint", "--num-points", "3", "--max-iter", "2", "--quiet", "--out", "{tmp}/p.npz"],
    ],
)
def test_the_cli_refuses_a_system_broken_at_its_goal_in_one_line(command, registered, capsys, tmp_path):
    name = registered("numtoy_nan", _nan_real_part)
    code = cli.main([part.format(name=name, tmp=tmp_path) for part in command])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and err[0].startswith("decomp-gym: error:"), err
    assert "numtoy_nan" in err[0] and "not finite" in err[0], err[0]


# ---- broken in some sub-problems only -------------------------------------------------------------


def _nan_without_ub(x, u):
    """The linear toy, NaN wherever ``ub`` is exactly 0 (as in a node's linearisation when ``ub`` is not below it)."""
    return np.where((np.real(u[..., 1]) == 0)[..., None], np.nan, _linear(x, u))


def _reads_only_ub(tree: InputTree) -> bool:
    """Whether every node's subtree holds input ``ub`` (1): then no linearisation sets ``ub = 0``."""
    return all(1 in node.subtree_inputs for node in tree.nodes)


@pytest.fixture(autouse=True)
def _one_blas_thread():
    """scipy's CARE on tiny matrices crawls when BLAS threads contend for a busy core (docs/architecture.md, "Threads and BLAS")."""
    with threadpool_limits(1):
        yield


def test_trees_with_a_non_finite_sub_problem_are_unstable_and_the_rest_score_as_without_the_nan():
    broken, clean = _toy(_nan_without_ub), _toy(_linear)
    trees = list(enumerate_all(4, 2))
    assert len(trees) == count(4, 2) == 44
    batched = Evaluator(broken).evaluate(trees)
    finite = [t for t in trees if _reads_only_ub(t)]
    assert 0 < len(finite) < len(trees)
    ref_broken, ref_clean = reference(broken), reference(clean)
    for tree, scored in zip(trees, batched):
        one = estimate(broken, tree, ref_broken)
        if _reads_only_ub(tree):
            truth = estimate(clean, tree, ref_clean)
            for got in (scored, one):
                assert got.stable == truth.stable
                if truth.stable:
                    assert got.err_lqr == pytest.approx(truth.err_lqr, rel=1e-7, abs=1e-12)
                    assert got.fitness == pytest.approx(truth.fitness, rel=1e-7)
        else:
            for got in (scored, one):
                assert math.isinf(got.err_lqr) and got.fitness == 1.0 and got.f_comp == 1.0, tree
    # the closed-loop and DDP estimates of those trees have no gain either
    bad = next(t for t in trees if not _reads_only_ub(t))
    assert closed_loop_estimates(broken, [bad], starts=4, seconds=0.1)[0].status == "no gain"
    assert ddp_estimates(broken, [bad], starts=2, seconds=0.1, max_iter=2)[0].status == "no gain"


@functools.cache
def _clean_optimum() -> tuple[float, int]:
    """The best fitness among the trees that never read the NaN (scored on the clean toy, by the reference) and how
    many of them are stable."""
    clean = _toy(_linear)
    ref = reference(clean)
    scores = [estimate(clean, t, ref) for t in enumerate_all(4, 2) if _reads_only_ub(t)]
    return min(s.fitness for s in scores), sum(s.stable for s in scores)


@pytest.mark.parametrize("method", ["ga", "random", "nsga2", "mcts"])
def test_no_search_returns_a_tree_whose_sub_problem_is_not_finite(method):
    from decomp_gym.agents import Budget, get_method

    result = get_method(method)(_toy(_nan_without_ub), Budget(seconds=3, evals=30), seed=1)
    assert result.best
    best_fitness, _ = _clean_optimum()
    for scored in result.best:
        assert not (math.isnan(scored.err_lqr) or math.isnan(scored.fitness))
        if scored.fitness < 1:
            assert _reads_only_ub(scored.tree), scored.notation
    assert result.best[0].fitness >= best_fitness * (1 - 1e-9)
    assert _reads_only_ub(result.best[0].tree)


def test_exhaustive_certifies_the_best_tree_that_never_reads_the_nan():
    from decomp_gym.exhaustive_search import exhaustive

    result = exhaustive(_toy(_nan_without_ub), workers=1, prune=False)
    best_fitness, stable = _clean_optimum()
    assert result.complete and result.scored == 44
    assert result.unstable == 44 - stable
    assert result.top[0].fitness == pytest.approx(best_fitness, rel=1e-9)
    assert all(_reads_only_ub(t.tree) for t in result.top if t.fitness < 1)
    assert all(_reads_only_ub(t.tree) for t in result.pareto)


def test_a_non_finite_lyapunov_or_gain_is_unstable_not_a_score():
    from decomp_gym.estimate import decomposed_value

    system = _toy(_linear)
    assert decomposed_value(system, np.full((2, 4), np.nan)) is None
    assert decomposed_value(system, np.full((2, 4), np.inf)) is None


# ---- finite at the goal, NaN away from it ---------------------------------------------------------


def _nan_away(x, u):
    """The linear toy (unstable open loop), NaN once ``|a| > 0.45``: inside limits, reached from some starts."""
    return np.where((np.abs(np.real(x[..., 0])) > 0.45)[..., None], np.nan, _linear(x, u))


def test_runs_into_a_nan_region_are_charged_failures_never_successes():
    from decomp_gym.closedloop import simulate
    from decomp_gym.closedloop.policies import lqr_policy

    system = _toy(_nan_away, lims=[[-0.5, 2.5]] * 2)  # weak inputs: some starts cannot be held
    starts = np.array([[0.44, 0.5, 0, 0], [0.05, 0, 0, 0]])
    runs = simulate(lqr_policy(system), starts, system, seconds=2.0)
    assert runs.terminated[0] and not runs.success[0] and np.isfinite(runs.costs[0])
    assert runs.success[1] and not runs.terminated[1]
    assert runs.costs[0] > runs.costs[1]
    ref = reference(system)
    trees = [t for t in enumerate_all(4, 2) if estimate(system, t, ref).stable][:2]
    for est in closed_loop_estimates(system, trees, starts=starts, seconds=2.0):
        assert est.status == "charged" and np.isfinite(est.err_cl) and est.success_rate <= 0.5
    # the joint DDP from the start that reaches the NaN fails, so that start is dropped from both means: the
    # estimate is the one from the other start alone
    (est,) = ddp_estimates(system, trees[:1], starts=starts, seconds=0.3, max_iter=1)
    (alone,) = ddp_estimates(system, trees[:1], starts=starts[1:], seconds=0.3, max_iter=1)
    assert est.dropped_starts == 1 and alone.dropped_starts == 0 and math.isfinite(est.err_ddp)
    assert (est.err_ddp, est.cost, est.success_rate) == (alone.err_ddp, alone.cost, alone.success_rate)


@pytest.mark.parametrize("method", ["semi_lagrangian", "paper"])
def test_the_dp_names_the_system_where_its_dynamics_are_not_finite(method):
    from decomp_gym.synthesis import solve

    system = _toy(_nan_away)
    with pytest.raises(ValueError, match=r"dynamics of system 'numtoy' give a step that is not finite from a="):
        solve(system, InputTree.undecomposed(4, 2), method=method, num_points=3, max_iter=2, seed=0)


# ---- dynamics of the wrong shape ------------------------------------------------------------------


def test_dynamics_of_the_wrong_shape_are_named_with_both_shapes():
    from decomp_gym.synthesis import solve

    system = _toy(lambda x, u: _linear(x, u)[..., :3])
    with pytest.raises(ValueError, match=r"dynamics of system 'numtoy' must return dx/dt of shape \(6, 4\).*\(6, 3\)"):
        system.jacobians()
    with pytest.raises(ValueError, match=r"must return dx/dt of shape \(5, 4\) for x of shape \(5, 4\).*\(5, 3\)"):
        system.f(np.zeros((5, 4)), np.ones((5, 2)))
    with pytest.raises(ValueError, match="dynamics of system 'numtoy' must return"):
        Evaluator(system)
    with pytest.raises(ValueError, match="dynamics of system 'numtoy' must return"):
        solve(system, InputTree.undecomposed(4, 2), num_points=3, max_iter=2, seed=0)
    transposed = _toy(lambda x, u: _linear(x, u).T)
    with pytest.raises(ValueError, match=r"shape \(6, 4\) .* got shape \(4, 6\)"):
        transposed.jacobians()
