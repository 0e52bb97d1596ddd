"""Tests of ``decomp-gym filter`` and ``decomp-gym pick`` and of the pick's budget arithmetic."""

from __future__ import annotations

import json

import pytest

from decomp_gym import cli
from decomp_gym.estimate import ComputeBudget, Evaluator, dp_seconds, estimate, pick, rerank
from decomp_gym.report.paper import PAPER_TREES
from decomp_gym.synthesis.time_model import projected_dp_seconds
from decomp_gym.systems import get_system
from decomp_gym.tree import parse_tree

FAST = ["--starts", "8", "--seconds", "1"]


def _run(argv, capsys):
    code = cli.main(argv)
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.fixture(scope="module")
def manipulator():
    return get_system("manipulator")


@pytest.fixture()
def shortlist(tmp_path):
    path = tmp_path / "trees.jsonl"
    path.write_text("\n".join(text for text, _ in PAPER_TREES["manipulator"].values()) + "\n")
    return path


def test_filter_json_ranks_a_diverging_tree_last_and_writes_a_file_solve_and_show_read(
    shortlist, tmp_path, capsys, manipulator
):
    out_file = tmp_path / "filtered.json"
    code, out, err = _run(
        [
            "filter",
            "manipulator",
            "--from",
            str(shortlist),
            "--estimate",
            "closed-loop",
            *FAST,
            "--json",
            "--out",
            str(out_file),
        ],
        capsys,
    )
    assert code == 0, err
    data = json.loads(out)
    assert data["system"] == "manipulator" and data["estimate"] == "closed-loop"
    trees = data["trees"]
    assert [t["rank"] for t in trees] == [1, 2, 3]
    assert {"tree", "err_lqr", "estimate", "success_rate", "rank_lqr", "rank"} <= set(trees[0])
    # the paper's "Random" tree diverges: last, with its reason, not dropped
    random_tree = parse_tree(PAPER_TREES["manipulator"]["Random"][0], manipulator).notation(manipulator)
    assert trees[-1]["tree"] == random_tree and trees[-1]["status"] == "charged" and trees[-1]["reason"]
    # err_lqr is the Evaluator's, and rank_lqr its order
    for t in trees:
        assert t["err_lqr"] == pytest.approx(
            estimate(manipulator, parse_tree(t["tree"], manipulator)).err_lqr, rel=1e-6
        )
    assert sorted(trees, key=lambda t: t["err_lqr"]) == sorted(trees, key=lambda t: t["rank_lqr"])
    # show reads the written file as the rank-1 tree; filter reads it back as a shortlist
    code, out, _ = _run(["show", "manipulator", str(out_file), "--json"], capsys)
    assert code == 0 and json.loads(out)["tree"] == trees[0]["tree"]
    code, out, _ = _run(["filter", "manipulator", "--from", str(out_file), "--top", "2", *FAST], capsys)
    assert code == 0 and "err_cl" in out and out.count("%") == 2


def test_filter_reads_search_and_exhaustive_results(tmp_path, capsys):
    found = tmp_path / "search.json"
    assert (
        _run(
            ["search", "cartpole", "--method", "random", "--evals", "30", "--out", str(found), "--no-progress"], capsys
        )[0]
        == 0
    )
    code, out, err = _run(["filter", "cartpole", "--from", str(found), "--top", "3", *FAST, "--json"], capsys)
    assert code == 0, err
    assert len(json.loads(out)["trees"]) == 3
    full = tmp_path / "exhaustive.json"
    assert (
        _run(["exhaustive", "cartpole", "--top", "4", "--workers", "1", "--quiet", "--out", str(full)], capsys)[0] == 0
    )
    code, out, err = _run(["filter", "cartpole", "--from", str(full), *FAST, "--json"], capsys)
    assert code == 0, err
    assert len(json.loads(out)["trees"]) == 4


def test_bad_input_is_one_line_and_exit_2(shortlist, tmp_path, capsys):
    other = tmp_path / "other.json"
    other.write_text(json.dumps({"system": "biped", "trees": [{"tree": "x"}]}))
    empty = tmp_path / "empty.json"
    empty.write_text(json.dumps({"system": "manipulator", "pareto": [], "top": []}))
    cases = [
        (["filter", "manipulator", "--from", str(other)], "system 'biped'"),
        (["filter", "manipulator", "--from", str(empty)], "no trees"),
        (["filter", "manipulator", "--from", str(tmp_path / "missing.json")], "no result file"),
        (["pick", "manipulator", "--front", str(empty), "--max-params", "10"], "no trees"),
        (["pick", "manipulator", "--front", str(shortlist), "--max-params", "10"], "impossible budget"),
        (["pick", "manipulator", "--front", str(shortlist)], "exactly one budget"),
        (["filter", "manipulator", "--from", str(shortlist), "--estimate", "mpc"], "invalid choice"),
    ]
    for argv, message in cases:
        code, out, err = _run(argv, capsys)
        assert code == 2 and err.count("\n") == 1 and err.startswith("decomp-gym: error:") and message in err, (
            argv,
            err,
        )


def test_pick_takes_the_lowest_error_within_the_budget_and_says_why(manipulator, shortlist, capsys):
    trees = [parse_tree(text, manipulator) for text, _ in PAPER_TREES["manipulator"].values()]
    ga, mcts, random_tree = trees
    # 884 parameters for the decentralised and the Random tree, 97,682 for MCTS (paper table IV)
    result = pick(manipulator, trees, ComputeBudget("params", 1000))
    assert result.chosen.tree == ga and result.runner_up.tree == random_tree and "lower error" in result.reason()
    assert pick(manipulator, trees, ComputeBudget("params", 10**6)).chosen.tree == mcts  # its err_lqr 0.0122 < 0.0357
    assert pick(manipulator, trees, ComputeBudget("node_states", 2)).chosen.tree == ga
    code, out, _ = _run(["pick", "manipulator", "--front", str(shortlist), "--max-node-states", "3", "--json"], capsys)
    data = json.loads(out)
    assert code == 0 and data["chosen"]["tree"] == ga.notation(manipulator) and data["runner_up"]["node_states"] == 2.0
    # the budget asks the solver's time model at the system's default settings
    assert dp_seconds(manipulator, ga) == projected_dp_seconds(manipulator, ga) > 0
    assert dp_seconds(manipulator, mcts) > 10 * dp_seconds(manipulator, ga)  # 4-D nodes of 48,841 points against 221
    assert pick(manipulator, trees, ComputeBudget("dp_seconds", dp_seconds(manipulator, ga) * 1.01)).chosen.tree == ga


def test_pick_breaks_ties_on_the_error_floor_by_cost():
    """Exact quadcopter trees tie on the floor; the cheaper one by the budget's measure wins."""
    quad = get_system("quadcopter")
    trees = [parse_tree(PAPER_TREES["quadcopter"][label][0], quad) for label in ("GA", "MCTS", "Pareto", "Heuristic")]
    errs = [e.err_lqr for e in Evaluator(quad).evaluate(trees)]
    assert max(abs(e) for e in errs[:3]) < 1e-12  # all three exact
    result = pick(quad, trees, ComputeBudget("params", 5e7))
    # Pareto 14,263,214 < GA 14,817,796 < MCTS 42,707,812 parameters
    assert result.chosen.tree == trees[2] and result.runner_up.tree == trees[0] and "floor" in result.reason()


def test_rerank_api_rejects_bad_input(manipulator):
    with pytest.raises(ValueError, match="unknown estimate"):
        rerank(manipulator, [], "mpc")
    with pytest.raises(ValueError, match="empty"):
        rerank(manipulator, [], "closed-loop")
    with pytest.raises(ValueError, match="positive"):
        ComputeBudget("params", 0)


def test_pick_refuses_a_nan_estimate_naming_its_tree(manipulator, shortlist, tmp_path, capsys):
    # issue 25: a hand-edited filter result with a NaN estimate counted the tree as fitting, then neither picked it
    # nor named it runner-up
    filtered = tmp_path / "filtered.json"
    code, _, err = _run(
        ["filter", "manipulator", "--from", str(shortlist), *FAST, "--out", str(filtered), "--no-progress"], capsys
    )
    assert code == 0, err
    text = filtered.read_text()
    data = json.loads(text)
    data["trees"][1]["estimate"] = float("nan")
    filtered.write_text(json.dumps(data))  # json writes the NaN as the bare word NaN, as an editor might
    code, out, err = _run(["pick", "manipulator", "--front", str(filtered), "--max-params", "1000000"], capsys)
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and out == "" and "NaN" in lines[0] and str(filtered) in lines[0], err
    # a number JSON reads as infinity (1e400) is no estimate either: refused, naming the entry and its tree
    filtered.write_text(json.dumps(data).replace("NaN", "1e400"))
    code, out, err = _run(["pick", "manipulator", "--front", str(filtered), "--max-params", "1000000"], capsys)
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and out == "", err
    assert "entry 1 of 'trees' has estimate inf" in lines[0] and data["trees"][1]["tree"] in lines[0]
    assert "must be a finite number or" in lines[0]
    trees = [parse_tree(t["tree"], manipulator) for t in data["trees"]]
    with pytest.raises(ValueError, match=r"the error of tree .*tau.* is NaN"):
        pick(manipulator, trees, ComputeBudget("params", 10**6), errors=[0.1, float("nan"), 0.2])


def test_filter_states_its_settings_gates_long_work_and_shows_progress(shortlist, tmp_path, capsys):
    from decomp_gym.estimate.ddp import LIGHT

    # the spec's DDP defaults (16 starts x 4 s, 50 iterations) on the manipulator's 1 ms steps: refused up front
    spec = "--estimate ddp --starts 16 --seconds 4 --max-iter 50".split()
    code, out, err = _run(["filter", "manipulator", "--from", str(shortlist), *spec], capsys)
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and "projected" in lines[0] and "--yes" in lines[0] and out == "", err
    assert "16 starts x 4 s, 1 ms steps, at most 50 iLQR iterations" in lines[0]
    # --max-iter belongs to the DDP
    code, _, err = _run(["filter", "manipulator", "--from", str(shortlist), "--max-iter", "3"], capsys)
    assert code == 2 and "--max-iter" in err and "--estimate ddp" in err
    # the help states the defaults, the light ones included
    help_text = cli.build_parser()._subparsers._group_actions[0].choices["filter"].format_help()
    light = f"{LIGHT['starts']} starts x {LIGHT['seconds']:g} s and {LIGHT['max_iter']} iterations"
    assert "16 starts x 4 s" in " ".join(help_text.split()) and light in " ".join(help_text.split())
    # a small run: its settings and a projection first, progress lines on a stderr that is not a terminal
    cartpole = tmp_path / "cartpole.jsonl"
    cartpole.write_text("[pi_{F}(x, dx), pi_{tau}(theta, dtheta)]\n[pi_{tau}(x, dx), pi_{F}(theta, dtheta)]\n")
    code, out, err = _run(
        ["filter", "cartpole", "--from", str(cartpole), "--estimate", "ddp", "--starts", "2", "--seconds", "0.2"],
        capsys,
    )
    assert code == 0, err
    assert "ddp estimate: 2 starts x 0.2 s, 20 ms steps, at most 50 iLQR iterations; about" in err
    progress = [line for line in err.splitlines() if line.startswith("filter cartpole:")]
    assert progress and progress[-1].rstrip().endswith("]") and " 7/7 " in progress[-1], err  # 1 + 2 x (2 + 1)
    assert "2 starts x 0.2 s" in out.splitlines()[0]
    # the closed-loop estimate states its settings and projection too
    code, out, err = _run(
        ["filter", "cartpole", "--from", str(cartpole), "--starts", "3", "--seconds", "0.2", "--no-progress"], capsys
    )
    assert code == 0 and "closed-loop estimate: 3 starts x 0.2 s at the system's dt; about" in err, err
    assert "(closed-loop; 3 starts x 0.2 s at the system's dt)" in out.splitlines()[0]
