"""Tests of decomp_gym.fileformat: one JSON encoding of inf, -inf and NaN, read back by every reader, and one
format tag on every file the project writes, with files written before the tags still loading."""

from __future__ import annotations

import io
import json
import math
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from decomp_gym import exhaustive_search as ex
from decomp_gym.agents import SearchResult
from decomp_gym.agents.result import CurvePoint
from decomp_gym.cli.common import json_text
from decomp_gym.cli.filter import read_shortlist
from decomp_gym.estimate import Estimate, ScoredTree
from decomp_gym.estimate.closed_loop import ClosedLoopEstimate
from decomp_gym.estimate.filter import FilteredTree, FilterResult
from decomp_gym.fileformat import check_format, format_tag, json_number, json_value, read_number
from decomp_gym.io import write_json_atomic
from decomp_gym.synthesis import DecomposedPolicy, solve
from decomp_gym.systems import get_system
from decomp_gym.tree import parse_tree
from decomp_gym.workflow.records import Record
from decomp_gym.workflow.store import DesignFolder

DATA = Path(__file__).parent / "data"
TREE = "[pi_{F}(x, dx), pi_{tau}(theta, dtheta)]"
INF, NAN = math.inf, math.nan


def _same(a: float, b: float) -> bool:
    return (math.isnan(a) and math.isnan(b)) or a == b


@pytest.fixture(scope="module")
def cartpole():
    return get_system("cartpole")


# ---- the encoding ---------------------------------------------------------------------------------


@pytest.mark.parametrize("value", [INF, -INF, NAN, 0.0, -2.5, 1e300])
def test_each_number_reads_back_as_itself(value):
    text = json.dumps(json_number(value), allow_nan=False)
    assert _same(read_number("x", json.loads(text)), value)


def test_the_three_non_finite_numbers_are_told_apart():
    assert [json_number(v) for v in (INF, -INF, NAN)] == ["inf", "-inf", "nan"]
    assert json_value({"a": (np.float64(NAN), [np.float64(-INF)]), "b": 1}) == {"a": ["nan", ["-inf"]], "b": 1}


def test_a_reader_refuses_what_its_field_may_not_hold():
    with pytest.raises(ValueError, match=r'err must be a finite number or "inf", got .nan.'):
        read_number("err", "nan", allowed=("inf",))
    for bad in (True, "Infinity", None, [1]):
        with pytest.raises(ValueError, match="x must be"):
            read_number("x", bad)


def test_the_atomic_writer_and_json_output_use_the_encoding(tmp_path):
    value = {"v": [INF, -INF, NAN]}
    path = write_json_atomic(tmp_path / "a.json", value)
    assert json.loads(path.read_text()) == json.loads(json_text(value)) == {"v": ["inf", "-inf", "nan"]}


def test_a_search_result_round_trips_an_infinite_curve_and_an_unstable_tree(tmp_path, cartpole):
    tree = parse_tree(TREE, cartpole)
    best = (ScoredTree.of(tree, Estimate(INF, 0.25, 1.0, 0.25), cartpole),)
    result = SearchResult("random", "cartpole", 0, 1.5, 1, best, (CurvePoint(0.5, 1, INF),), {"x": -INF})
    loaded = SearchResult.load(result.save(tmp_path / "r.json"))
    assert loaded.best[0].err_lqr == INF and loaded.curve[0].best_fitness == INF
    assert loaded.settings == {"x": "-inf"}  # settings are the method's own: kept as the file holds them


def test_a_filter_result_keeps_nan_apart_from_inf(tmp_path, cartpole):
    trees = [parse_tree(TREE, cartpole), parse_tree("[pi_{F}(x, theta), pi_{tau}(dx, dtheta)]", cartpole)]
    rows = tuple(
        FilteredTree(t, err, est, 0.5, i + 1, i + 1, "ok", None)
        for i, (t, err, est) in enumerate(zip(trees, (INF, 1.0), (NAN, INF)))
    )
    data = FilterResult("cartpole", "closed-loop", rows, {}).as_dict(cartpole)
    path = write_json_atomic(tmp_path / "f.json", data)
    assert [t["estimate"] for t in json.loads(path.read_text())["trees"]] == ["nan", "inf"]
    _, estimates = read_shortlist(cartpole, path)
    assert math.isnan(estimates[0]) and estimates[1] == INF


def test_closed_loop_figures_keep_the_sign_of_an_infinity():
    est = ClosedLoopEstimate(err_cl=INF, cost=-INF, joint_cost=NAN, success_rate=0.0, left_limits=1.0, charged=0.0)
    figures = est.as_dict()
    assert (figures["err_cl"], figures["cost"], figures["joint_cost"]) == ("inf", "-inf", "nan")


@dataclass(frozen=True)
class _Figures(Record):
    a: float
    b: tuple[float, ...]


def test_a_design_record_round_trips_every_non_finite_number(tmp_path):
    folder = DesignFolder(tmp_path / "d")
    folder.check_writable()
    content = folder.write({"figures": _Figures(NAN, (INF, -INF)).to_dict()})
    back = _Figures.from_dict(folder.read()["figures"])
    assert content["format"] == "decomp_gym.design" and math.isnan(back.a) and back.b == (INF, -INF)


@pytest.fixture(scope="module")
def policy_file(tmp_path_factory, cartpole):
    path = tmp_path_factory.mktemp("policy") / "cp.npz"
    solve(cartpole, parse_tree(TREE, cartpole), num_points=5, max_iter=2, num_action_samples=2).save(path)
    return path


def _rewrite_header(source: Path, target: Path, edit) -> Path:
    with zipfile.ZipFile(source) as archive:
        entries = {name: archive.read(name) for name in archive.namelist()}
    header = json.loads(str(np.load(io.BytesIO(entries["header.npy"]))))
    edit(header)
    buffer = io.BytesIO()
    np.save(buffer, np.array(json.dumps(header)), allow_pickle=False)
    entries["header.npy"] = buffer.getvalue()
    with zipfile.ZipFile(target, "w") as archive:
        for name, blob in entries.items():
            archive.writestr(name, blob)
    return target


def test_a_policy_reads_its_statistics_back_and_old_nulls_as_unknown(policy_file, cartpole, tmp_path):
    def edit(header):
        header["nodes"][0].update(policy_change="inf", value_residual="nan", improvements=None)

    policy = DecomposedPolicy.load(_rewrite_header(policy_file, tmp_path / "p.npz", edit), cartpole)
    node = policy.solutions[0]
    assert node.policy_change == INF and math.isnan(node.value_residual) and math.isnan(node.improvements)
    written = policy.header()["nodes"][0]
    assert (written["policy_change"], written["value_residual"], written["improvements"]) == ("inf", "nan", "nan")


# ---- the format tags ------------------------------------------------------------------------------


def test_every_writer_tags_its_file(tmp_path, cartpole, policy_file):
    old = ex.load(DATA / "exhaustive_result_0.1.0.json", cartpole)
    assert {k: ex.to_file(old)[k] for k in ("format", "version")} == {"format": "decomp_gym.exhaustive", "version": 1}
    result = SearchResult.load(DATA / "search_result_0.1.0.json")
    assert json.loads(result.save(tmp_path / "s.json").read_text())["format"] == "decomp_gym.search_result"
    row = FilteredTree(parse_tree(TREE, cartpole), 1.0, 1.0, 1.0, 1, 1, "ok", None)
    assert FilterResult("cartpole", "ddp", (row,), {}).as_dict(cartpole)["format"] == "decomp_gym.filter_result"
    header = DecomposedPolicy.load(policy_file, cartpole).header()
    assert (header["format"], header["version"]) == ("decomp_gym.policy", 1)


def test_files_written_before_the_tags_still_load(tmp_path, cartpole):
    raw = json.loads((DATA / "exhaustive_result_0.1.0.json").read_text())
    assert raw["format"] == "decomp_gym.exhaustive/1"  # the old convention
    old = ex.load(DATA / "exhaustive_result_0.1.0.json", cartpole)
    path = write_json_atomic(tmp_path / "e.json", ex.to_file(old))
    assert ex.load(path, cartpole).top == old.top  # and the new one reads back, fingerprint unchanged
    assert "format" not in json.loads((DATA / "search_result_0.1.0.json").read_text())
    assert len(SearchResult.load(DATA / "search_result_0.1.0.json").best) == 10
    assert check_format({"system": "x"}, "search_result", (1,), "f") == 1


@pytest.mark.parametrize("tag", [{"format": "decomp_gym.search_result", "version": 2}, {"format": "decomp_gym.basin"}])
def test_a_search_result_of_an_unknown_version_or_kind_is_refused(tmp_path, tag):
    data = {**json.loads((DATA / "search_result_0.1.0.json").read_text()), **tag}
    path = tmp_path / "s.json"
    path.write_text(json.dumps(data))
    with pytest.raises(ValueError, match=r"s\.json is not a valid search result file .*decomp_gym"):
        SearchResult.load(path)


@pytest.mark.parametrize(
    "tag, message",
    [
        ({"format": "decomp_gym.exhaustive", "version": 7}, "of version 7; this version of decomp_gym reads version 1"),
        ({"format": "decomp_gym.exhaustive", "version": True}, "of version True"),
        ({"format": "decomp_gym.exhaustive/2"}, "not a decomp_gym.exhaustive file"),
    ],
)
def test_an_exhaustive_file_of_an_unknown_version_is_refused(tmp_path, cartpole, tag, message):
    data = {**json.loads((DATA / "exhaustive_result_0.1.0.json").read_text()), **tag}
    path = tmp_path / "e.json"
    path.write_text(json.dumps(data))
    with pytest.raises(ValueError, match=message):
        ex.load(path, cartpole)


def test_a_shortlist_of_another_kind_is_refused(tmp_path, cartpole):
    data = {**json.loads((DATA / "search_result_0.1.0.json").read_text()), **format_tag("basin", 1)}
    path = tmp_path / "b.json"
    path.write_text(json.dumps(data))
    with pytest.raises(ValueError, match="its format is 'decomp_gym.basin'"):
        read_shortlist(cartpole, path)
