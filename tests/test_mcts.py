"""Tests of the MCTS agent (docs/spec.md section 5): both variants' completeness, optimality, budget, seeds,
the prior variant's widening and reachability, the paper variant's recorded results, registry, CLI."""

from __future__ import annotations

import functools
import importlib.util
import json
import os
from pathlib import Path

import numpy as np
import pytest

from decomp_gym.agents import METHODS, get_method
from decomp_gym.agents.common import SearchRun
from decomp_gym.agents.mcts import MctsPlanner, MctsSettings, mcts_search
from decomp_gym.agents.mcts_prior import PriorNode, PriorPlanner
from decomp_gym.agents.result import Budget, SearchResult
from decomp_gym.combinatorics import count, enumerate_all
from decomp_gym.estimate import Evaluator
from decomp_gym.splitting import legal_splits, score, splits
from decomp_gym.systems import get_system
from decomp_gym.tree import InputTree, parse_tree

#: The biped's certified optimum F. Obtained by scoring all N(6, 4) = 396,716 decompositions with the
#: Evaluator over ``enumerate_all`` (155 s on one core); ``test_biped_optimum_recomputed`` redoes it.
#: The tree is the GA's best of the paper (err_lqr 0.10179, F_comp 4.2129e-7):
#: [pi_{tau_l}(l_r), pi_{F_r}(l_r, dz, pi_{tau_l}), pi_{F_l}(alpha_r, dx), pi_{tau_r}(theta, dtheta)].
BIPED_OPTIMUM = 4.077376679144666e-08
BIPED_OPTIMUM_TREE = (
    "[pi_{tau_l}(l_r), pi_{F_r}(l_r, dz, pi_{tau_l}), pi_{F_l}(alpha_r, dx), pi_{tau_r}(theta, dtheta)]"
)


@functools.cache
def brute_force(name: str) -> tuple[Evaluator, float]:
    """An Evaluator holding every decomposition of ``name``, and the exhaustive optimum (computed once)."""
    system = get_system(name)
    evaluator = Evaluator(system)
    estimates = evaluator.evaluate(list(enumerate_all(system.n, system.m)))
    return evaluator, min(e.fitness for e in estimates)


@pytest.mark.parametrize("name", ["cartpole", "manipulator2", "manipulator3"])
@pytest.mark.parametrize("value", ["raw", "log"])
def test_complete_search_visits_every_decomposition_once_and_finds_the_optimum(name, value):
    evaluator, optimum = brute_force(name)  # a warm cache keeps this fast; the run counts its own trees
    system = evaluator.system
    total = count(system.n, system.m)
    run = SearchRun(evaluator, Budget(evals=10**9), method="mcts", seed=7)
    planner = MctsPlanner(run, MctsSettings(variant="paper", value=value))
    rollouts = 0
    while planner.rollout():
        rollouts += 1
    assert planner.complete and planner.root.done
    assert planner.decompositions == total == run.unique
    assert len({node.tree.key() for node in planner.table.values()}) == total + 1
    assert run.best_fitness == optimum
    best = planner.best_child()
    assert best.q == planner.root.q == planner.value(optimum)
    assert all(node.done for node in planner.table.values())
    # Transpositions are shared: some tree is the child of several trees.
    if system.m > 2:
        assert max(len(node.parents) for node in planner.table.values()) > 1


@pytest.mark.parametrize("variant", ["prior", "paper"])
@pytest.mark.parametrize("name", ["cartpole", "manipulator2"])
def test_mcts_search_to_completion_with_a_fresh_evaluator(name, variant):
    system = get_system(name)
    _, optimum = brute_force(name)
    result = mcts_search(system, Budget(evals=1000), seed=0, variant=variant)
    assert result.unique == count(system.n, system.m) == result.settings["nodes"]
    assert result.settings["complete"]
    assert result.best[0].fitness == optimum
    assert result.curve[-1].best_fitness == optimum and result.curve[-1].evals == result.unique


def test_paper_variant_on_the_biped_within_10x_of_the_certified_optimum():
    result = mcts_search(get_system("biped"), Budget(evals=700), seed=0, variant="paper")
    assert result.unique == 700
    assert result.best[0].fitness <= 10 * BIPED_OPTIMUM
    assert result.best[0].fitness >= BIPED_OPTIMUM * (1 - 1e-12)


@pytest.mark.skipif(not os.environ.get("DECOMP_GYM_SLOW"), reason="slow (minutes): set DECOMP_GYM_SLOW=1")
def test_biped_optimum_recomputed():
    system = get_system("biped")
    try:
        from decomp_gym.exhaustive_search import exhaustive
    except ImportError:
        evaluator, optimum = brute_force("biped")
        best_tree = None
    else:
        result = exhaustive(system, top=1)
        assert result.complete
        optimum, best_tree = result.optimum.estimate.fitness, result.optimum.tree
    assert optimum == pytest.approx(BIPED_OPTIMUM, rel=1e-9)
    if best_tree is not None:
        assert best_tree == parse_tree(BIPED_OPTIMUM_TREE, system)


@pytest.mark.parametrize("options", [{"variant": "paper"}, {"variant": "prior", "temperature": 1.0}])
def test_same_seed_same_search_and_seeds_differ(options):
    system = get_system("manipulator3")
    a = mcts_search(system, Budget(evals=80), seed=3, **options)
    b = mcts_search(system, Budget(evals=80), seed=3, **options)
    c = mcts_search(system, Budget(evals=80), seed=4, **options)
    assert [x.tree for x in a.best] == [x.tree for x in b.best]
    assert [(p.evals, p.best_fitness) for p in a.curve] == [(p.evals, p.best_fitness) for p in b.curve]
    assert a.settings["rollouts"] == b.settings["rollouts"]
    assert [x.tree for x in a.best] != [x.tree for x in c.best]


@pytest.mark.parametrize("variant", ["prior", "paper"])
def test_budget_and_shared_cache(variant):
    system = get_system("manipulator3")
    evaluator = Evaluator(system)
    first = mcts_search(evaluator, Budget(evals=60), seed=1, variant=variant)
    assert first.unique == 60 == evaluator.unique
    again = mcts_search(evaluator, Budget(evals=60), seed=1, variant=variant)  # same seed, same trees: cache hits
    assert again.unique == 60 and evaluator.unique == 60
    assert [x.tree for x in again.best] == [x.tree for x in first.best]
    timed = mcts_search(system, Budget(seconds=0.3), seed=0, variant=variant)
    assert timed.seconds >= 0.3 and timed.unique > 0 and not timed.interrupted  # stopped on its budget


def test_log_value_and_exploration_settings():
    planner = MctsPlanner(
        SearchRun(get_system("cartpole"), Budget(evals=5), method="mcts", seed=0),
        MctsSettings(variant="paper", value="log"),
    )
    assert planner.value(1.0) == 1.0 and planner.value(1e-25) == 0.0
    assert planner.value(1e-5) == pytest.approx(1 - score(1e-5))
    with pytest.raises(ValueError, match="value"):
        MctsSettings(value="sqrt")
    with pytest.raises(ValueError, match="exploration"):
        MctsSettings(exploration=-1.0)
    with pytest.raises(TypeError, match="no option"):
        mcts_search(get_system("cartpole"), Budget(evals=5), puct=1.0)
    result = mcts_search(get_system("cartpole"), Budget(evals=5), seed=0, value="log", exploration=0.5)
    assert result.settings["value"] == "log" and result.settings["exploration"] == 0.5
    for variant, scale, factor in (("paper", "raw", 1.0), ("prior", "log", 0.5)):  # what "auto" and None resolve to
        result = mcts_search(get_system("cartpole"), Budget(evals=5), seed=0, variant=variant)
        assert (result.settings["value_scale"], result.settings["exploration_factor"]) == (scale, factor)
    bad_settings = ({"variant": "greedy"}, {"chunk": 0}, {"widen": 0.0}, {"temperature": -1.0}, {"value": "sqrt"})
    for bad in (*bad_settings, {"mix": 1.5}, {"chunk": True}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            MctsSettings(**bad)


def test_selection_is_uct_with_random_ties():
    run = SearchRun(get_system("cartpole"), Budget(evals=10**6), method="mcts", seed=0)
    planner = MctsPlanner(run, MctsSettings(variant="paper", exploration=0.0))
    while planner.root.num_actions < 0 or planner.root.expanded < planner.root.num_actions:
        planner.rollout()
    kids = planner.root.children
    for kid in kids:
        kid.done = False
    # With no exploration, UCT is argmin Q.
    assert planner._select(planner.root).q == min(c.q for c in kids)
    # The bonus sqrt(2 ln(N + 1) / N_c) favours the less visited child.
    planner.settings = MctsSettings(variant="paper", exploration=1.0)
    for kid in kids:
        kid.q, kid.visits = 0.5, 10
    kids[5].visits = 1
    assert planner._select(planner.root) is kids[5]
    # Children that are done leave selection; equal scores are broken at random (both come up).
    kids[5].visits = 10
    for kid in kids[2:]:
        kid.done = True
    assert {id(planner._select(planner.root)) for _ in range(40)} == {id(kids[0]), id(kids[1])}


def test_value_and_exploration_act_only_once_the_root_is_fully_expanded():
    """Why the three benchmark variants coincide on the manipulator and the quadcopter (issue 18).

    Selection, the only step that reads ``value`` and ``exploration``, waits for a node's children to be
    expanded; every rollout before the root is full expands a new root child and scores it. Below that
    budget the searches are the same random rollouts; above it they diverge.
    """
    evaluator, _ = brute_force("manipulator3")  # warm cache: each run still counts its own trees
    system = evaluator.system
    children = len(legal_splits(InputTree.undecomposed(system.n, system.m)))  # 564
    variants = [{"value": "raw"}, {"value": "log"}, {"value": "log", "exploration": 0.1}]
    variants = [{"variant": "paper", **v} for v in variants]

    def trace(result):
        return [(p.evals, p.best_fitness) for p in result.curve], [(s.tree.key(), s.fitness) for s in result.best]

    small = [mcts_search(evaluator, Budget(evals=children), seed=0, **v) for v in variants]
    for result in small:
        assert result.settings["selections"] == 0 and result.settings["rollouts"] <= children
        assert result.unique == children
    assert trace(small[0]) == trace(small[1]) == trace(small[2])
    large = [mcts_search(evaluator, Budget(evals=4 * children), seed=0, **v) for v in variants]
    assert all(result.settings["selections"] > 0 for result in large)
    assert trace(large[0]) != trace(large[1]) != trace(large[2]) != trace(large[0])


def test_raw_and_log_values_select_differently_where_their_ucb_orderings_differ():
    """A good, well-visited child against a poor, rarely visited one: raw values are all below 1e-3,
    so the bonus decides (the rare child); on the log scale the good child's lead outweighs a tenth of it."""
    run = SearchRun(get_system("cartpole"), Budget(evals=10**6), method="mcts", seed=0)
    planner = MctsPlanner(run, MctsSettings(variant="paper", value="raw", exploration=0.1))
    while planner.root.num_actions < 0 or planner.root.expanded < planner.root.num_actions:
        planner.rollout()
    good, poor, *rest = planner.root.children
    for kid in rest:
        kid.done = True
    good.done = poor.done = False
    planner.root.visits, good.visits, poor.visits = 11, 10, 1
    bonus = 0.1 * np.sqrt(2 * np.log(12) / np.array([10, 1]))  # 0.0705, 0.2229
    choices = {}
    for value in ("raw", "log"):
        planner.settings = MctsSettings(variant="paper", value=value, exploration=0.1)
        good.q, poor.q = planner.value(1e-10), planner.value(1e-3)  # log: 0.6 and 0.88
        scores = np.array([good.q, poor.q]) - bonus
        choices[value] = planner._select(planner.root)
        assert choices[value] is (good, poor)[int(np.argmin(scores))]
    assert choices["raw"] is poor and choices["log"] is good


@pytest.mark.parametrize("variant", ["prior", "paper"])
def test_interrupt_keeps_what_was_found(variant):
    calls = []

    def hook(info):
        calls.append(info)
        if len(calls) == 3:
            raise KeyboardInterrupt

    from decomp_gym.agents.common import SearchRun as Run

    old = Run.progress_interval
    Run.progress_interval = 0.0
    try:
        result = mcts_search(get_system("manipulator3"), Budget(evals=10**6), seed=0, progress=hook, variant=variant)
    finally:
        Run.progress_interval = old
    assert result.interrupted and result.best and result.unique >= 2


def test_registered_for_the_cli_and_the_experiment(tmp_path, capsys):
    assert METHODS["mcts"] is mcts_search and get_method("mcts") is mcts_search
    from decomp_gym import cli
    from decomp_gym.cli.search import add_search_parser

    parser = cli._Parser(prog="decomp-gym")
    add_search_parser(parser.add_subparsers(dest="command", required=True, parser_class=cli._Parser))
    out = tmp_path / "mcts.json"
    args = parser.parse_args(
        [
            "search",
            "cartpole",
            "--method",
            "mcts",
            "--evals",
            "44",
            "--json",
            "--no-progress",
            "--out",
            str(out),
            "-o",
            "value=log",
        ]
    )
    assert args.handler(args) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["method"] == "mcts" and printed["unique"] == 44
    saved = SearchResult.load(out)
    assert saved.settings["value"] == "log" and saved.settings["complete"]
    assert saved.best[0].tree.is_decomposition and saved.best[0].names.input_names == ("F", "tau")


# ---- the prior variant ---------------------------------------------------------------------------------------


def _linear(n: int, m: int, seed: int):
    """A coupled linear system of n states and m inputs (the held-out benchmark's, ``benchmarks/held_out.py``)."""
    return _held_out().held_out_system(n, m, seed)


@functools.cache
def _held_out():
    path = Path(__file__).resolve().parents[1] / "benchmarks" / "held_out.py"
    spec = importlib.util.spec_from_file_location("held_out", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_prior_variant_visits_every_cartpole_tree_once_and_certifies_its_optimum():
    evaluator, optimum = brute_force("cartpole")
    run = SearchRun(evaluator, Budget(evals=10**9), method="mcts", seed=0)
    planner = PriorPlanner(run, MctsSettings())
    while planner.rollout():
        pass
    assert planner.complete and all(node.done for node in planner.table.values())
    assert planner.decompositions == run.unique == count(4, 2) == 44
    assert {node.tree.key() for node in planner.table.values()} == {
        t.key() for t in [*enumerate_all(4, 2), InputTree.undecomposed(4, 2)]
    }
    assert run.best_fitness == optimum == planner.best_child().q == planner.root.q


@pytest.mark.parametrize(("n", "m"), [(4, 2), (3, 3)])
def test_prior_variant_reaches_the_brute_force_optimum_on_random_linear_systems(n, m):
    for seed in range(2):
        system = _linear(n, m, seed)
        optimum = min(e.fitness for e in Evaluator(system).evaluate(list(enumerate_all(n, m))))
        result = mcts_search(system, Budget(evals=10**6), seed=seed)
        assert result.settings["complete"] and result.unique == count(n, m)
        assert result.best[0].fitness == optimum
        assert result.curve[-1].best_fitness == optimum


def test_prior_variant_reaches_the_manipulator3_optimum_within_a_tenth_of_its_trees():
    evaluator, optimum = brute_force("manipulator3")
    result = mcts_search(evaluator, Budget(evals=count(6, 3) // 10), seed=0)
    assert result.best[0].fitness == optimum and result.unique == count(6, 3) // 10


def test_prior_never_masks_a_legal_split():
    """Every legal split of every tree reached is in the node's opening order, and a complete search opens them all,
    even under a ranker that puts some splits last with infinite keys; on the robots' trees too, the order is a
    permutation of the legal splits."""

    def hostile(tree, actions, guess):  # the prior's order reversed, and a third of the splits at +inf
        keys = -np.log10(guess)
        keys[::3] = np.inf
        return keys

    system = _linear(4, 3, 0)
    evaluator = Evaluator(system)
    for ranker, mix in ((None, 0.0), (hostile, 0.0), (None, 0.5)):
        run = SearchRun(evaluator, Budget(evals=10**9), method="mcts", seed=0)
        planner = PriorPlanner(run, MctsSettings(chunk=4, mix=mix), ranker=ranker)
        while planner.rollout():
            pass
        assert planner.complete and planner.decompositions == count(4, 3)
        for node in planner.table.values():
            legal = sorted(int(a) for a in legal_splits(node.tree))
            assert sorted(int(a) for a in node.order) == legal and node.expanded == len(legal) == len(node.children)
            assert {c.tree.key() for c in node.children} == {t.key() for t in splits(node.tree)}
    from decomp_gym.combinatorics import sample_uniform

    for name in ("biped", "quadcopter"):
        robot = get_system(name)
        run = SearchRun(robot, Budget(evals=1), method="mcts", seed=0)
        planner = PriorPlanner(run, MctsSettings(temperature=2.0), ranker=hostile)
        trees = [InputTree.undecomposed(robot.n, robot.m), *sample_uniform(robot.n, robot.m, 10, planner.rng)]
        for tree in trees:
            node = PriorNode(tree)
            planner._reach(node)
            assert np.array_equal(np.sort(node.order), legal_splits(tree))


def test_batches_double_and_each_is_scored_in_one_call():
    system = get_system("manipulator3")
    evaluator = Evaluator(system)
    run = SearchRun(evaluator, Budget(evals=1500), method="mcts", seed=0)
    calls = []
    scored = run.evaluate
    run.evaluate = lambda trees: calls.append(len(trees)) or scored(trees)
    planner = PriorPlanner(run, MctsSettings(chunk=16))
    while planner.rollout():
        pass
    assert planner.batches == len(calls) and sum(calls) == run.unique == 1500
    for node in planner.table.values():
        if node.order is None or node.expanded in (0, len(node.order)):
            continue
        # the open set is 16, 32, 64, ...: each batch opens as many as are open (the last one may be cut by the budget)
        assert node.expanded in {16 * 2**k for k in range(12)} or run.remaining_evals == 0
        assert node.breadth <= node.expanded


def test_a_node_widens_only_when_its_subtree_caught_up():
    system = get_system("manipulator3")
    run = SearchRun(system, Budget(evals=1000), method="mcts", seed=0)
    planner = PriorPlanner(run, MctsSettings(chunk=16, widen=1.0))
    root = planner.root
    history = []
    while planner.rollout():
        history.append((root.expanded, root.breadth, root.depth))
    for (opened, breadth, depth), (after, *_) in zip(history, history[1:]):
        if after > opened:  # the root opened a batch in this rollout: its subtree had caught up before it
            assert breadth <= depth


def test_gumbel_top_k_opens_the_first_split_with_the_softmax_probabilities():
    """With a temperature, the first split opened is drawn from softmax(-log10(guess) / temperature)."""
    from scipy.stats import chisquare

    system = get_system("cartpole")
    run = SearchRun(system, Budget(evals=10), method="mcts", seed=0)
    planner = PriorPlanner(run, MctsSettings(temperature=0.5))
    guess = np.array([1e-3, 3e-3, 1e-2, 1e-1])
    actions = np.arange(4)
    counts = np.zeros(4)
    for _ in range(2000):
        node = PriorNode(InputTree.undecomposed(4, 2))
        node.order, node.keys = actions.copy(), guess.copy()
        planner._rank(node)
        counts[int(node.order[0])] += 1
    logits = -np.log10(guess) / 0.5
    expected = np.exp(logits - logits.max())
    expected *= 2000 / expected.sum()
    assert chisquare(counts, expected).pvalue > 1e-3
    assert counts.argmax() == 0


def test_split_prior_matches_the_children_it_describes():
    from decomp_gym.combinatorics import sample_uniform
    from decomp_gym.estimate import f_comp
    from decomp_gym.splitting import next_tree
    from decomp_gym.splitting_prior import PriorModel, split_prior

    for name in ("cartpole", "manipulator3", "quadcopter"):
        system = get_system(name)
        model = PriorModel(system)
        rng = np.random.default_rng(1)
        trees = [InputTree.undecomposed(system.n, system.m), *sample_uniform(system.n, system.m, 12, rng)]
        for tree in trees:
            prior = split_prior(tree, model, err=0.25)
            assert np.array_equal(prior.actions, legal_splits(tree))
            _, lost_tree = model.tree_terms(tree)
            for k in rng.choice(len(prior), size=min(6, len(prior)), replace=False) if len(prior) else []:
                child = next_tree(tree, int(prior.actions[k]))
                assert prior.f_comp[k] == pytest.approx(f_comp(system, child, model.ref), rel=1e-12)
                # the lost gain recomputed from the child's nodes, one by one
                lost = sum(
                    model.weight[
                        np.ix_(node.inputs, [i for i in range(system.n) if i not in node.subtree_states])
                    ].sum()
                    for node in child.nodes
                )
                assert prior.lost[k] == pytest.approx(lost, rel=1e-9, abs=1e-300)
                e = max(0.25 + max(prior.lost[k] - lost_tree, 0.0), model.ref.eps)
                assert prior.fitness[k] == pytest.approx(-np.expm1(-e) * prior.f_comp[k], rel=1e-12)
    with pytest.raises(ValueError, match="err"):
        split_prior(InputTree.undecomposed(4, 2), PriorModel(get_system("cartpole")), err=-1.0)
    with pytest.raises(ValueError, match="n=6"):
        split_prior(InputTree.undecomposed(6, 3), PriorModel(get_system("cartpole")))
    with pytest.raises(TypeError, match="model"):
        split_prior(InputTree.undecomposed(4, 2), get_system("cartpole"))


def _recorded_paper_cases():
    path = os.path.join(os.path.dirname(__file__), "data", "mcts_paper_results.json")
    with open(path) as handle:
        return json.load(handle)["cases"]


@pytest.mark.parametrize(
    "case",
    [pytest.param(c, marks=[pytest.mark.slow] if c["evals"] > 1000 else []) for c in _recorded_paper_cases()],
    ids=lambda c: f"{c['system']}-{c['evals']}",
)
def test_paper_variant_results_are_unchanged(case):
    """variant="paper" gives exactly what the paper MCTS gave before the prior variant existed (the 2,000-evaluation
    case is the one that selects: 1,096 UCT decisions)."""
    system = get_system(case["system"])
    result = mcts_search(system, Budget(evals=case["evals"]), seed=case["seed"], variant="paper", **case["options"])
    assert result.unique == case["unique"] and result.settings["nodes"] == case["nodes"]
    assert (result.settings["rollouts"], result.settings["selections"]) == (case["rollouts"], case["selections"])
    # the decisions exactly; the fitnesses to rounding, whose last bits differ between CPUs' vector units
    assert [p.evals for p in result.curve] == [evals for evals, _ in case["curve"]]
    assert [p.best_fitness for p in result.curve] == pytest.approx([f for _, f in case["curve"]], rel=1e-12)
    assert [b.tree.notation(system) for b in result.best] == [name for name, _ in case["best"]]
    assert [b.fitness for b in result.best] == pytest.approx([f for _, f in case["best"]], rel=1e-12)


def test_mix_draws_that_share_of_each_batch_uniformly_from_the_rest_of_the_order():
    system = get_system("manipulator3")
    run = SearchRun(system, Budget(evals=10**6), method="mcts", seed=0)
    planner = PriorPlanner(run, MctsSettings(chunk=40, mix=0.25))
    node = PriorNode(InputTree.undecomposed(system.n, system.m))
    planner._reach(node)
    prior_order = node.order.copy()
    planner._mix(node, 40)
    assert np.array_equal(node.order[:30], prior_order[:30])  # 30 in the prior's order, then 10 drawn
    drawn = node.order[30:40]
    assert set(drawn.tolist()) <= set(prior_order[30:].tolist()) and len(set(drawn.tolist())) == 10
    rest = [a for a in prior_order[30:].tolist() if a not in set(drawn.tolist())]
    assert node.order[40:].tolist() == rest  # the rest keeps its order
    assert sorted(node.order.tolist()) == sorted(prior_order.tolist())


def test_a_ranker_is_asked_again_only_after_it_changed():
    system = get_system("manipulator3")
    run = SearchRun(system, Budget(evals=400), method="mcts", seed=0)
    asked: list[str] = []

    def ranker(tree, actions, guess):
        asked.append(tree.key())
        return np.log10(guess)

    planner = PriorPlanner(run, MctsSettings(), ranker=ranker)
    while run.unique < 200 and planner.rollout():
        pass
    opened = {key for key, node in planner.table.items() if node.expanded > 0}
    # once per node, when first reached (the ranker never changed), and every node that opened a batch was ranked
    assert len(asked) == len(set(asked)) and opened <= set(asked)
    reached = set(asked)
    planner.ranker_version = 1
    asked.clear()
    while planner.rollout():
        pass
    again = [k for k, node in planner.table.items() if node.ranked == 1 and node.expanded > 0 and k in reached]
    assert again and set(again) <= set(asked) and len(asked) == len(set(asked))
