"""How estimates read to a user: the one-line ``str`` of an estimate, and exact trees shown as 0, not round-off.

The truth: the biped GA tree's figures (docs/spec.md section 2: err 0.10179...), and the quadcopter's
paper trees, exact in exact arithmetic, whose ``|err_lqr|`` the reference and the Evaluator both put
below the floor ``1e-12 Vbar*`` recomputed here from ``P*`` and the box moments.
"""

from __future__ import annotations

import json
import math
import types

import numpy as np
import pytest

from decomp_gym import cli
from decomp_gym.estimate import Estimate, Evaluator, ScoredTree, box_moments, estimate, reference
from decomp_gym.estimate.display import EXACT, FLOOR_NOTE, err_text, exact_text, is_exact, short_number
from decomp_gym.report import markdown as md
from decomp_gym.report import sections
from decomp_gym.report.paper import PAPER_TREES
from decomp_gym.systems import get_system
from decomp_gym.tree import parse_tree

BIPED_GA = PAPER_TREES["biped"]["GA"][0]
QUAD_EXACT = [PAPER_TREES["quadcopter"][k][0] for k in ("GA", "MCTS", "Pareto")]


@pytest.fixture(scope="module")
def quad():
    return get_system("quadcopter")


@pytest.fixture(scope="module")
def quad_floor(quad):
    """``1e-12 Vbar*``, from ``P*`` and the box's second moments."""
    ref = reference(quad)
    return 1e-12 * float(np.sum(ref.P * box_moments(quad)))


def test_the_tours_line_is_what_the_biped_ga_tree_prints():
    biped = get_system("biped")
    est = Evaluator(biped)(parse_tree(BIPED_GA, biped))
    assert str(est) == "err_lqr = 0.10179, F_comp = 4.2e-7, F = 4.1e-8"
    assert repr(est).startswith(f"Estimate(err_lqr={est.err_lqr!r}, f_comp={est.f_comp!r}, ")
    assert not est.exact and abs(est.err_lqr - 0.1017928611947981) < 1e-12


def test_the_readme_tour_promises_what_the_estimate_prints():
    from pathlib import Path

    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text(encoding="utf-8")
    promised = [
        line.split("#", 1)[1].strip() for line in readme.splitlines() if "print(Evaluator(biped)(tree))" in line
    ]
    biped = get_system("biped")
    assert promised == [str(Evaluator(biped)(parse_tree(BIPED_GA, biped)))], promised


def test_short_numbers_drop_the_exponents_padding():
    assert [short_number(v, 2) for v in (4.2128894721684613e-07, 4.0773766791450873e-08, 1.0, 2.5e10)] == [
        "4.2e-7",
        "4.1e-8",
        "1",
        "2.5e10",
    ]
    assert short_number(-5.9e-15, 3) == "-5.9e-15" and short_number(0.10179286, 5) == "0.10179"
    assert float(short_number(1.23456e-100, 3)) == 1.23e-100


@pytest.mark.parametrize(
    ("err", "floor", "text"),
    [
        (-5.9e-15, 1e-12, EXACT),
        (5.9e-15, 1e-12, EXACT),
        (0.0, 1e-12, EXACT),
        (1e-12, 1e-12, "1e-12"),  # at the floor is not within it
        (-5.9e-15, None, "-5.9e-15"),  # no floor known: as computed
        (-5.9e-15, 0.0, "-5.9e-15"),
        (math.inf, 1e-12, "inf (unstable)"),
        ("inf", 1e-12, "inf (unstable)"),
        (math.nan, 1e-12, "nan"),
        (0.1017928611947981, 1e-12, "0.1018"),
    ],
)
def test_err_text(err, floor, text):
    assert err_text(err, floor) == text
    assert is_exact(err, floor) == (text == EXACT)


def test_err_text_long_names_the_floor():
    assert err_text(-5.9e-15, 4.53e-13, long=True) == exact_text(4.53e-13) == "0 (exact, |err| < floor 4.5e-13)"


@pytest.mark.parametrize("text", QUAD_EXACT)
def test_exact_trees_print_as_zero_and_keep_the_raw_value_in_json(quad, quad_floor, text):
    tree = parse_tree(text, quad)
    for est in (estimate(quad, tree), Evaluator(quad)(tree)):
        assert abs(est.err_lqr) < quad_floor and est.floor == pytest.approx(quad_floor, rel=1e-9)
        assert est.exact
        assert str(est).startswith("err_lqr = 0 (exact, |err| < floor 4.5e-13), F_comp = ")
        assert est.as_dict()["err_lqr"] == est.err_lqr  # raw, not 0
        scored = ScoredTree.of(tree, est, quad)
        assert "err_lqr = 0 (exact" in str(scored)
        assert ScoredTree.from_dict(scored.as_dict(), quad) == scored  # the floor takes no part in equality


def test_an_estimate_without_a_floor_prints_as_computed():
    est = Estimate(-5.9e-15, 6.6e-8, 4.5e-13, 3.0e-20)
    assert not est.exact and str(est) == "err_lqr = -5.9e-15, F_comp = 6.6e-8, F = 3e-20"
    assert str(Estimate(math.inf, 1.0, 1.0, 1.0, floor=1e-12)) == "err_lqr = inf (unstable), F_comp = 1, F = 1"


def test_cli_tables_and_lines_show_exact_trees_as_zero(quad, capsys, tmp_path):
    from decomp_gym.cli.common import tree_table

    ev = Evaluator(quad)
    trees = [ScoredTree.of(parse_tree(t, quad), ev(parse_tree(t, quad)), quad) for t in QUAD_EXACT]
    lines = tree_table(trees)
    assert [line.split()[2:4] for line in lines[1:4]] == [EXACT.split()] * 3 and lines[-1] == FLOOR_NOTE

    assert cli.main(["estimate", "quadcopter", QUAD_EXACT[0]]) == 0
    out = capsys.readouterr().out
    assert "err_lqr = 0 (exact, |err| < floor 4.5e-13)" in out

    assert cli.main(["show", "quadcopter", QUAD_EXACT[2]]) == 0
    assert "err_lqr = 0 (exact, |err| < floor 4.5e-13)" in capsys.readouterr().out
    assert cli.main(["show", "quadcopter", QUAD_EXACT[2], "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["err_lqr"] == estimate(quad, parse_tree(QUAD_EXACT[2], quad)).err_lqr and info["floor"] > 0


def test_report_tables_show_exact_trees_as_zero(quad, tmp_path):
    config = types.SimpleNamespace(systems=("quadcopter",), search_methods=lambda: ())
    ctx = types.SimpleNamespace(config=config, experiment=None, optima={})
    body = sections.section_trees(ctx)
    rows = [line for line in body.splitlines() if line.startswith("| ") and "(paper)" in line]
    assert len(rows) == 4
    exact = [r for r in rows if "Heuristic" not in r]
    assert all(f"| {EXACT} |" in r for r in exact), exact
    assert FLOOR_NOTE in body and "e-15" not in body and "e-16" not in body
    assert md.err(-5.9e-15, 1e-12) == EXACT and md.err(0.25, 1e-12) == "0.25" and md.floor_note("x") == "x"


def test_pick_explains_an_exact_choice_as_zero(quad, quad_floor):
    from decomp_gym.estimate import ComputeBudget, pick

    trees = [parse_tree(t, quad) for t in QUAD_EXACT]
    result = pick(quad, trees, ComputeBudget("params", 1e12))
    text = result.explain(quad)
    assert "error 0 (exact, |err| < floor 4.5e-13)" in text and "e-15" not in text and "e-28" not in text
    given = pick(quad, trees, ComputeBudget("params", 1e12), errors=[-5.9e-15, 1e-3, 2e-3]).explain(quad)
    assert "error -5.9e-15" in given  # a second-stage estimate has no floor: shown as computed
