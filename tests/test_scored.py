"""Tests of decomp_gym.estimate.scored: the one scored-tree record, and files written by decomp_gym 0.1.0
(tests/data, written by main at 6709070, before the record was one) still loading."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from decomp_gym import exhaustive_search as ex
from decomp_gym.agents import SearchResult, search
from decomp_gym.estimate import Estimate, Evaluator, ScoredTree
from decomp_gym.systems import get_system
from decomp_gym.tree import Names, parse_tree

DATA = Path(__file__).parent / "data"


@pytest.fixture(scope="module")
def cartpole():
    return get_system("cartpole")


def test_a_search_result_file_of_0_1_0_loads_with_its_trees_and_figures(cartpole):
    raw = json.loads((DATA / "search_result_0.1.0.json").read_text())
    assert "f_err" not in raw["best"][0] and "state_names" not in raw  # the old format
    loaded = SearchResult.load(DATA / "search_result_0.1.0.json")
    assert (loaded.method, loaded.system, loaded.seed, loaded.unique) == ("random", "cartpole", 1, 12)
    assert len(loaded.best) == len(raw["best"]) == 10
    score = Evaluator(cartpole)
    for entry, item in zip(raw["best"], loaded.best, strict=True):
        assert isinstance(item, ScoredTree) and item.tree == parse_tree(entry["tree"], cartpole)
        assert item.notation == entry["tree"] and item.tree_json == parse_tree(entry["tree"], cartpole).to_json(
            cartpole
        )
        fresh = score(item.tree)  # independent truth: the tree scored again
        # to round-off: the file was written under other numpy / LAPACK builds than the one installed now
        assert item.f_comp == fresh.f_comp
        assert (item.err_lqr, item.fitness) == pytest.approx((fresh.err_lqr, fresh.fitness), rel=1e-12, abs=0)
        assert item.f_err == pytest.approx(fresh.f_err, rel=1e-12)  # derived as fitness / f_comp


def test_an_exhaustive_file_of_0_1_0_loads_and_equals_a_fresh_search(cartpole):
    raw = json.loads((DATA / "exhaustive_result_0.1.0.json").read_text())
    loaded = ex.load(DATA / "exhaustive_result_0.1.0.json", cartpole)
    fresh = ex.exhaustive(cartpole, top=3, workers=1)
    assert loaded.complete and loaded.count == fresh.count == 44
    for kept, now in ((loaded.top, fresh.top), (loaded.pareto, fresh.pareto)):
        assert [t.tree for t in kept] == [t.tree for t in now]
        # to round-off: the file was written under other numpy / LAPACK builds than the one installed now
        for a, b in zip(kept, now, strict=True):
            assert a.f_comp == b.f_comp
            assert (a.err_lqr, a.f_err, a.fitness) == pytest.approx((b.err_lqr, b.f_err, b.fitness), rel=1e-12, abs=0)
    again = ex.to_file(loaded)
    assert again["top"] == raw["top"] and again["pareto"] == raw["pareto"]  # the same JSON as 0.1.0 wrote


def test_search_and_exhaustive_return_the_same_record(cartpole):
    found = search(cartpole, "random", evals=8, seed=0).best[0]
    best = ex.exhaustive(cartpole, top=1, workers=1).optimum
    assert type(found) is type(best) is ScoredTree
    assert set(found.as_dict()) == set(best.as_dict()) == {"tree", "tree_json", "err_lqr", "f_comp", "f_err", "fitness"}
    assert not hasattr(ex, "RankedTree")


def test_a_new_file_round_trips_and_carries_its_names(tmp_path, cartpole):
    result = search(cartpole, "ga", evals=20, seed=2)
    path = result.save(tmp_path / "r.json")
    data = json.loads(path.read_text())
    assert data["state_names"] == list(cartpole.state_names) and data["input_names"] == list(cartpole.input_names)
    assert SearchResult.load(path) == result
    data["system"] = "not-registered"  # a user's own system: the file's names are enough
    path.write_text(json.dumps(data))
    assert SearchResult.load(path).best == result.best


def test_an_old_file_of_an_unregistered_system_needs_names(tmp_path, cartpole):
    data = json.loads((DATA / "search_result_0.1.0.json").read_text())
    data["system"] = "os:system"  # a file is data: never imported as module:attribute
    path = tmp_path / "old.json"
    path.write_text(json.dumps(data))
    with pytest.raises(ValueError, match="pass names="):
        SearchResult.load(path)
    names = Names(cartpole.state_names, cartpole.input_names)
    assert SearchResult.load(path, names=names).best == SearchResult.load(DATA / "search_result_0.1.0.json").best


def test_the_record_checks_its_fields(cartpole):
    tree = parse_tree("[pi_{F}(x, dx), pi_{tau}(theta, dtheta)]", cartpole)
    est = Estimate(0.1, 0.5, 0.1, 0.05)
    assert ScoredTree.of(tree, est, cartpole) == ScoredTree(
        tree, est, Names(cartpole.state_names, cartpole.input_names)
    )
    with pytest.raises(ValueError, match="do not fit"):
        ScoredTree.of(tree, est, get_system("biped"))
    with pytest.raises(TypeError, match="InputTree"):
        ScoredTree("[pi_{F}(x, dx)]", est, cartpole)
    with pytest.raises(ValueError, match="lacks 'fitness'"):
        ScoredTree.from_dict({"tree": tree.notation(cartpole), "err_lqr": 0.1, "f_comp": 0.5}, cartpole)
    entry = ScoredTree.of(tree, Estimate(float("inf"), 1.0, 1.0, 1.0), cartpole).as_dict()
    assert entry["err_lqr"] == "inf" and ScoredTree.from_dict(entry, cartpole).estimate.stable is False
