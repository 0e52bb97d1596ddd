"""The LQR value-error estimate: the paper's figures, independent recomputations, and the batched Evaluator."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest
import scipy.integrate
import scipy.linalg

from decomp_gym.combinatorics import enumerate_all, sample_uniform
from decomp_gym.estimate import (
    Evaluator,
    box_moments,
    combine,
    decomposed_gain,
    decomposed_value,
    estimate,
    f_comp,
    node_flops,
    reference,
)
from decomp_gym.exhaustive_search import exhaustive, pareto_front
from decomp_gym.systems import get_system
from decomp_gym.tree import parse_tree

BIPED_GA = "[pi_{tau_r}(theta, dtheta), pi_{tau_l}(l_r), pi_{F_r}(l_r, dz, pi_{tau_l}), pi_{F_l}(alpha_r, dx)]"
MANIPULATOR_DECENTRALISED = "[" + ", ".join(f"pi_{{tau_{i}}}(theta_{i}, dtheta_{i})" for i in range(1, 5)) + "]"
QUADCOPTER_GA = "[pi_{F_psi}(psi, dpsi), pi_{T, F_phi}(z, dz, phi, dphi, dy, dtheta), pi_{F_theta}(z, dz, phi, dphi, dy, theta, dtheta, dx, pi_{T, F_phi})]"


@pytest.fixture(scope="module")
def systems():
    return {name: get_system(name) for name in ("biped", "manipulator", "quadcopter", "cartpole", "manipulator3")}


# ---- the paper's figures (docs/spec.md section 2) -------------------------------------------------------


@pytest.mark.parametrize("scorer", ["reference", "evaluator"])
def test_paper_figures(systems, scorer):
    score = estimate if scorer == "reference" else (lambda s, t: Evaluator(s)(t))
    biped = systems["biped"]
    assert score(biped, parse_tree(BIPED_GA, biped)).err_lqr == pytest.approx(0.10179, abs=5e-6)
    manip = systems["manipulator"]
    assert score(manip, parse_tree(MANIPULATOR_DECENTRALISED, manip)).err_lqr == pytest.approx(0.03571, abs=5e-6)
    quad = systems["quadcopter"]
    est = score(quad, parse_tree(QUADCOPTER_GA, quad))
    assert est.stable and abs(est.err_lqr) < 1e-12
    # Exact decompositions sit on the numerical floor, so they rank by F_comp alone.
    ref = reference(quad)
    assert est.f_err == pytest.approx(-math.expm1(-ref.eps), rel=1e-12)


QUADCOPTER_CERTIFIED = "[pi_{T}(z, dz), pi_{F_phi}(z, phi, dy, dz, dphi, pi_{T}), pi_{F_theta}(z, phi, theta, dx, dy, dz, dphi, dtheta, pi_{F_phi}), pi_{F_psi}(psi, dpsi)]"


@pytest.mark.parametrize("scorer", ["reference", "evaluator"])
def test_quadcopter_certified_optimum_is_exact_and_beats_the_papers_ga_tree(systems, scorer):
    """The optimum of `decomp-gym exhaustive quadcopter` (all 121,645,676 trees): a cascade
    T -> F_phi -> F_theta beside F_psi, exact like the paper's GA tree but cheaper (F_comp 6.469e-8
    against 6.587e-8). Both scorers must agree on it."""
    score = estimate if scorer == "reference" else (lambda s, t: Evaluator(s)(t))
    quad = systems["quadcopter"]
    best = score(quad, parse_tree(QUADCOPTER_CERTIFIED, quad))
    paper = score(quad, parse_tree(QUADCOPTER_GA, quad))
    assert best.stable and abs(best.err_lqr) < 1e-12
    assert best.fitness == pytest.approx(2.93162e-20, rel=1e-5)
    assert best.fitness < paper.fitness == pytest.approx(2.98531e-20, rel=1e-5)


def test_policy_parameter_counts(systems):
    quad = systems["quadcopter"]
    assert parse_tree(QUADCOPTER_GA, quad).num_policy_parameters(quad.num_points) == 14_817_796


# ---- independent recomputations -----------------------------------------------------------------


def _random_stable_trees(system, count, seed):
    rng = np.random.default_rng(seed)
    out = []
    for tree in sample_uniform(system.n, system.m, 5 * count, rng):
        K = decomposed_gain(system, tree)
        if K is not None and decomposed_value(system, K) is not None:
            out.append((tree, K))
        if len(out) == count:
            break
    return out


@pytest.mark.parametrize("name", ["biped", "manipulator", "quadcopter", "cartpole"])
def test_err_matches_monte_carlo_box_average(systems, name):
    system = systems[name]
    ref = reference(system)
    rng = np.random.default_rng(7)
    lo, hi = system.state_bounds[:, 0], system.state_bounds[:, 1]
    x = rng.uniform(lo, hi, size=(200_000, system.n)) - system.goal
    for tree, K in _random_stable_trees(system, 3, seed=11):
        D = decomposed_value(system, K, ref) - ref.P
        samples = np.einsum("bi,ij,bj->b", x, D, x)
        mean, sem = samples.mean(), samples.std() / math.sqrt(len(samples))
        err = estimate(system, tree, ref).err_lqr
        assert abs(err - mean) < 5 * sem + 1e-9 * abs(err), (tree.notation(system), err, mean, sem)


def test_box_moments_match_sampling(systems):
    system = systems["biped"]
    rng = np.random.default_rng(0)
    x = rng.uniform(system.state_bounds[:, 0], system.state_bounds[:, 1], size=(400_000, system.n)) - system.goal
    assert np.allclose(box_moments(system), x.T @ x / len(x), rtol=2e-2, atol=1e-4)


@pytest.mark.parametrize("name", ["biped", "cartpole", "quadcopter"])
def test_value_equals_simulated_discounted_cost(systems, name):
    """``x0' P_delta x0`` equals the discounted cost of the linear closed loop, integrated in time."""
    system = systems[name]
    ref = reference(system)
    ((tree, K),) = _random_stable_trees(system, 1, seed=3)
    P = decomposed_value(system, K, ref)
    A_cl = ref.A - ref.B @ K
    W = system.Q + K.T @ system.R @ K
    rng = np.random.default_rng(1)
    x0 = rng.uniform(system.state_bounds[:, 0], system.state_bounds[:, 1]) - system.goal
    # Augmented state [x, J]: dx = A_cl x, dJ = e^{-lambda t} x'Wx; integrate with exact matrix exponentials.
    horizon = 60.0 / max(system.lam, 0.2)
    steps = 60_000
    dt = horizon / steps
    step = scipy.linalg.expm(A_cl * dt)
    x = x0.copy()
    weights = np.exp(-system.lam * dt * np.arange(steps + 1))
    values = np.empty(steps + 1)
    for k in range(steps + 1):
        values[k] = x @ W @ x
        x = step @ x
    cost = scipy.integrate.trapezoid(values * weights, dx=dt)
    assert cost == pytest.approx(x0 @ P @ x0, rel=2e-3)


# ---- properties on random trees -----------------------------------------------------------------


@pytest.mark.parametrize("name", ["biped", "manipulator", "quadcopter", "cartpole"])
def test_err_is_non_negative(systems, name):
    system = systems[name]
    evaluator = Evaluator(system)
    trees = sample_uniform(system.n, system.m, 300, np.random.default_rng(5))
    errs = [e.err_lqr for e in evaluator.evaluate(trees) if e.stable]
    assert errs and min(errs) >= -1e-9


@pytest.mark.slow
@pytest.mark.parametrize("name", ["biped", "manipulator", "quadcopter", "cartpole"])
def test_evaluator_equals_reference(systems, name):
    system = systems[name]
    evaluator = Evaluator(system)
    ref = evaluator.ref
    trees = sample_uniform(system.n, system.m, 200, np.random.default_rng(17))
    fast = evaluator.evaluate(trees)
    compared = 0
    for tree, got in zip(trees, fast):
        want = estimate(system, tree, ref)
        # Near-singular closed loops (err beyond 1e6, F_err = 1) may fall either side of the stability line.
        if got.stable != want.stable:
            assert max(got.err_lqr if got.stable else want.err_lqr, 0) > 1e6, tree.notation(system)
            continue
        assert got.f_comp == pytest.approx(want.f_comp, rel=1e-12)
        if want.stable and abs(want.err_lqr) < 1e6:
            assert got.err_lqr == pytest.approx(want.err_lqr, rel=1e-6, abs=100 * ref.eps)
            assert got.fitness == pytest.approx(want.fitness, rel=1e-6)
            compared += 1
    assert compared > 80


def test_evaluator_cache_counts_unique(systems):
    system = systems["biped"]
    evaluator = Evaluator(system)
    trees = sample_uniform(system.n, system.m, 50, np.random.default_rng(2))
    first = evaluator.evaluate(trees + trees)
    assert evaluator.unique == len({t.key() for t in trees})
    assert evaluator.hits >= len(trees)
    again = evaluator.evaluate(list(reversed(trees)))
    assert again == list(reversed(first[: len(trees)]))
    assert evaluator.unique == len({t.key() for t in trees})


@pytest.mark.parametrize("name", ["manipulator3", "biped", "quadcopter"])
def test_evaluator_results_do_not_depend_on_batching_or_cache(systems, name):
    """Bit-identical scores whether a tree is scored alone, in one batch, after overlapping batches
    filled the sub-tree cache, or with a cache so small that it is cleared between batches."""
    system = systems[name]
    trees = sample_uniform(system.n, system.m, 400, np.random.default_rng(3))
    whole = Evaluator(system).evaluate(trees)
    warmed = Evaluator(system)
    warmed.evaluate(trees[200:])
    warmed.evaluate(trees[50:300])
    tiny = Evaluator(system, subtree_cache_size=40)
    for start in range(0, len(trees), 37):
        tiny.evaluate(trees[start : start + 37])
    alone = Evaluator(system)
    assert warmed.evaluate(trees) == whole
    assert tiny.evaluate(trees) == whole
    assert [alone(t) for t in trees[:40]] == whole[:40]


# ---- fitness arithmetic -------------------------------------------------------------------------


def test_fitness_combination():
    assert combine(math.inf, 0.3, 1e-12).fitness == 1.0
    assert combine(math.inf, 0.3, 1e-12).f_comp == 1.0
    tiny = combine(1e-12, 0.5, 1e-20)
    assert tiny.f_err == pytest.approx(1e-12, rel=1e-11)  # 1 - exp(-e) written naively loses ~3 digits here
    floored = combine(-8e-15, 0.5, 1e-13)
    assert floored.f_err == pytest.approx(1e-13, rel=1e-12) and floored.err_lqr == -8e-15
    assert combine(50.0, 0.25, 1e-12).fitness == pytest.approx(0.25)


def test_f_comp_formula(systems):
    system = systems["biped"]
    tree = parse_tree(BIPED_GA, system)
    n_points = system.num_points

    def flops(states, inputs):
        d = len(states)
        G = np.prod([float(n_points[i]) for i in states])
        NA = np.prod([float(system.num_action_samples[j]) for j in inputs])
        return system.max_iter * (G * (system.max_policy_iter * 2**d + 4 * d) + G * NA * (1 + 4 * d + 2**d + 2))

    want = sum(flops(node.subtree_states, node.inputs) for node in tree.nodes) / flops(range(6), range(4))
    assert f_comp(system, tree) == pytest.approx(want, rel=1e-12)
    assert node_flops(system, range(6), range(4)) == pytest.approx(flops(range(6), range(4)))


# ---- exhaustive search --------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("name", ["cartpole", "manipulator3"])
def test_exhaustive_equals_brute_force(systems, name):
    system = systems[name]
    result = exhaustive(system, top=5, workers=1)
    assert result.complete and result.count == result.total
    ref = reference(system)
    scored = [(estimate(system, t, ref), t) for t in enumerate_all(system.n, system.m)]
    best_est, best_tree = min(scored, key=lambda p: p[0].fitness)
    assert result.optimum.estimate.fitness == pytest.approx(best_est.fitness, rel=1e-9)
    assert result.optimum.tree == best_tree
    assert result.unstable == sum(not e.stable for e, _ in scored)
    front = pareto_front([(e.f_err, e.f_comp, t.key()) for e, t in scored if e.stable])
    got = sorted((p.estimate.f_err, p.estimate.f_comp) for p in result.pareto)
    want = sorted((f, c) for f, c, _ in front)
    assert np.allclose(got, want, rtol=1e-9)


def test_exhaustive_two_workers_same_answer(systems):
    system = systems["manipulator3"]
    one = exhaustive(system, top=3, workers=1)
    two = exhaustive(system, top=3, workers=2)
    assert [t.tree for t in one.top] == [t.tree for t in two.top]


def test_pareto_front_is_non_dominated():
    rng = np.random.default_rng(0)
    pts = [(float(a), float(b), i) for i, (a, b) in enumerate(rng.random((500, 2)))]
    front = pareto_front(pts)
    for a in front:
        assert not any(b[0] <= a[0] and b[1] <= a[1] and (b[0], b[1]) != (a[0], a[1]) for b in pts)
    assert all(any(f[0] <= p[0] and f[1] <= p[1] for f in front) for p in pts)


# ---- bad input ----------------------------------------------------------------------------------


def test_bad_inputs(systems, toy_problem):
    biped = systems["biped"]
    cart_tree = next(iter(enumerate_all(4, 2)))
    with pytest.raises(ValueError, match="n=4, m=2"):
        estimate(biped, cart_tree)
    with pytest.raises(ValueError, match="n=4, m=2"):
        Evaluator(biped)(cart_tree)
    with pytest.raises(TypeError, match="ControlProblem"):
        Evaluator("biped")
    assert toy_problem().n == 2  # the toy itself is valid: each refusal below is its one changed field
    with pytest.raises(ValueError, match="Q must have shape"):
        toy_problem(Q=np.eye(3))
    with pytest.raises(ValueError, match="Q must be symmetric"):
        toy_problem(Q=[[1, 0.5], [0, 1]])
    with pytest.raises(ValueError, match="R must be positive definite"):
        toy_problem(R=[[0.0]])


# ---- CLI ----------------------------------------------------------------------------------------


def _cli(*args, stdin=None):
    return subprocess.run(
        [sys.executable, "-m", "decomp_gym.cli", *args], capture_output=True, text=True, input=stdin, timeout=120
    )


@pytest.mark.slow
def test_cli_estimate_json_and_batch(tmp_path):
    out = _cli("estimate", "biped", BIPED_GA, "--json")
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    assert data["err_lqr"] == pytest.approx(0.10179, abs=5e-6)
    assert set(data) >= {"err_lqr", "f_comp", "fitness", "tree"}
    system = get_system("biped")
    assert parse_tree(data["tree"], system) == parse_tree(BIPED_GA, system)
    unstable = next(t for t in enumerate_all(system.n, system.m) if not estimate(system, t).stable)
    batch = tmp_path / "trees.jsonl"
    batch.write_text(json.dumps(unstable.to_json(system)) + "\n" + BIPED_GA + "\n")
    out = _cli("estimate", "biped", "--batch", str(batch), "--json")
    assert out.returncode == 0, out.stderr
    lines = [json.loads(line) for line in out.stdout.splitlines()]
    assert lines[0]["err_lqr"] == "inf" and lines[0]["fitness"] == 1.0
    assert lines[1]["err_lqr"] == pytest.approx(0.10179, abs=5e-6)


@pytest.mark.parametrize(
    "args, message",
    [
        (("estimate", "rocket", BIPED_GA), "unknown system"),
        (("estimate", "biped", "[pi_{tau_r}(theta)]"), "partition"),
        (("estimate", "biped", "missing_tree.json"), "neither a tree"),
        (("exhaustive", "biped", "--top", "0"), "--top"),
    ],
)
def test_cli_bad_input_one_line_exit_2(args, message):
    out = _cli(*args)
    assert out.returncode == 2
    assert message in out.stderr and "Traceback" not in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1


def test_cli_exhaustive_json(tmp_path):
    target = tmp_path / "cart.json"
    out = _cli("exhaustive", "cartpole", "--top", "3", "--json", "--quiet", "--out", str(target))
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    assert data["count"] == 44 and len(data["top"]) == 3
    assert data["top"][0]["fitness"] <= data["top"][1]["fitness"] <= data["top"][2]["fitness"]
    assert json.loads(target.read_text())["count"] == 44
