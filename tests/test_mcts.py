"""Tests of the MCTS agent (SPEC section 5): completeness, optimality, budget, seeds, registry, CLI."""

from __future__ import annotations

import functools
import json
import os

import numpy as np
import pytest

from decomp_gym.agents import METHODS, get_method
from decomp_gym.agents.common import SearchRun
from decomp_gym.agents.mcts import MctsPlanner, MctsSettings, mcts_search
from decomp_gym.agents.result import Budget, SearchResult
from decomp_gym.combinatorics import count, enumerate_all
from decomp_gym.estimate import Evaluator
from decomp_gym.splitting import legal_splits, score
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
    planner = MctsPlanner(run, MctsSettings(value=value))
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


@pytest.mark.parametrize("name", ["cartpole", "manipulator2"])
def test_mcts_search_to_completion_with_a_fresh_evaluator(name):
    system = get_system(name)
    _, optimum = brute_force(name)
    result = mcts_search(system, Budget(evals=1000), seed=0)
    assert result.unique == count(system.n, system.m) == result.settings["nodes"]
    assert result.settings["complete"]
    assert result.best[0].fitness == optimum
    assert result.curve[-1].best_fitness == optimum and result.curve[-1].evals == result.unique


def test_biped_within_10x_of_the_certified_optimum():
    result = mcts_search(get_system("biped"), Budget(evals=700), seed=0)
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


def test_same_seed_same_search_and_seeds_differ():
    system = get_system("manipulator3")
    a = mcts_search(system, Budget(evals=80), seed=3)
    b = mcts_search(system, Budget(evals=80), seed=3)
    c = mcts_search(system, Budget(evals=80), seed=4)
    assert [x.tree for x in a.best] == [x.tree for x in b.best]
    assert [(p.evals, p.best_fitness) for p in a.curve] == [(p.evals, p.best_fitness) for p in b.curve]
    assert a.settings["rollouts"] == b.settings["rollouts"]
    assert [x.tree for x in a.best] != [x.tree for x in c.best]


def test_budget_and_shared_cache():
    system = get_system("manipulator3")
    evaluator = Evaluator(system)
    first = mcts_search(evaluator, Budget(evals=60), seed=1)
    assert first.unique == 60 == evaluator.unique
    again = mcts_search(evaluator, Budget(evals=60), seed=1)  # same seed, same trees: all cache hits
    assert again.unique == 60 and evaluator.unique == 60
    assert [x.tree for x in again.best] == [x.tree for x in first.best]
    timed = mcts_search(system, Budget(seconds=0.3), seed=0)
    assert timed.seconds >= 0.3 and timed.unique > 0 and not timed.interrupted  # stopped on its budget


def test_log_value_and_exploration_settings():
    planner = MctsPlanner(
        SearchRun(get_system("cartpole"), Budget(evals=5), method="mcts", seed=0), MctsSettings(value="log")
    )
    assert planner.value(1.0) == 1.0 and planner.value(1e-25) == 0.0
    assert planner.value(1e-5) == pytest.approx(1 - score(1e-5))
    with pytest.raises(ValueError, match="value"):
        MctsSettings(value="sqrt")
    with pytest.raises(ValueError, match="exploration"):
        MctsSettings(exploration=-1.0)
    with pytest.raises(TypeError, match="no option"):
        mcts_search(get_system("cartpole"), Budget(evals=5), temperature=1.0)
    result = mcts_search(get_system("cartpole"), Budget(evals=5), seed=0, value="log", exploration=0.5)
    assert result.settings["value"] == "log" and result.settings["exploration"] == 0.5


def test_selection_is_uct_with_random_ties():
    run = SearchRun(get_system("cartpole"), Budget(evals=10**6), method="mcts", seed=0)
    planner = MctsPlanner(run, MctsSettings(exploration=0.0))
    while planner.root.num_actions < 0 or planner.root.expanded < planner.root.num_actions:
        planner.rollout()
    kids = planner.root.children
    for kid in kids:
        kid.done = False
    # With no exploration, UCT is argmin Q.
    assert planner._select(planner.root).q == min(c.q for c in kids)
    # The bonus sqrt(2 ln(N + 1) / N_c) favours the less visited child.
    planner.settings = MctsSettings(exploration=1.0)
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
    planner = MctsPlanner(run, MctsSettings(value="raw", exploration=0.1))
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
        planner.settings = MctsSettings(value=value, exploration=0.1)
        good.q, poor.q = planner.value(1e-10), planner.value(1e-3)  # log: 0.6 and 0.88
        scores = np.array([good.q, poor.q]) - bonus
        choices[value] = planner._select(planner.root)
        assert choices[value] is (good, poor)[int(np.argmin(scores))]
    assert choices["raw"] is poor and choices["log"] is good


def test_interrupt_keeps_what_was_found():
    calls = []

    def hook(info):
        calls.append(info)
        if len(calls) == 3:
            raise KeyboardInterrupt

    from decomp_gym.agents.common import SearchRun as Run

    old = Run.progress_interval
    Run.progress_interval = 0.0
    try:
        result = mcts_search(get_system("manipulator3"), Budget(evals=10**6), seed=0, progress=hook)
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
