"""The solver settings: a common part and one group per solver, each field's rule and help in its metadata.

Truth here is the field list itself (every field is checked, documented, offered on the command line with
its default and choices), hand-picked bad values, and the flat settings of files written by 0.1.0.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from decomp_gym import cli
from decomp_gym.synthesis import Settings
from decomp_gym.synthesis.settings import METHODS, SOLVERS, PaperScheme, SemiLagrangian
from decomp_gym.systems import get_system

DATA = Path(__file__).parent / "data"
BIPED = get_system("biped")
GROUPS = {"": Settings, **SOLVERS}

# one value per kind of rule that breaks it
BAD = {"count": [0, 2.5, True, "3"], "number": [0.0, -1.0, float("inf"), float("nan"), True, "x"]}
BAD |= {"choice": ["nosuch", 1], "flag": [1, "yes", None], "text": ["", 3], "counts": [0, 1, 2.5, "ab"]}


def _fields(cls):
    return [f for f in dataclasses.fields(cls) if f.name != "solver"]


@pytest.mark.parametrize("group", list(GROUPS))
def test_every_field_has_a_rule_and_a_help_line(group):
    for f in _fields(GROUPS[group]):
        assert f.metadata["rule"].kind in BAD, f.name
        assert f.metadata["help"] and "\n" not in f.metadata["help"], f.name
        assert f"{f.name} :" in GROUPS[group].__doc__ or f"{f.name}," in GROUPS[group].__doc__, f.name


@pytest.mark.parametrize("group", list(GROUPS))
def test_a_bad_value_of_any_field_is_refused_naming_the_field(group):
    method = group or "semi_lagrangian"
    checked = 0
    for f in _fields(GROUPS[group]):
        rule = f.metadata["rule"]
        for value in BAD[rule.kind]:
            if rule.kind in ("count", "counts") and value in (0, 1) and value >= rule.minimum:
                continue  # allowed by this field (refinements may be 0, num_action_samples 1)
            with pytest.raises(ValueError, match=rf"^{f.name} must be"):
                Settings.for_system(BIPED, method=method, **{f.name: value})
            checked += 1
    assert checked >= len(_fields(GROUPS[group]))


def test_lists_are_one_entry_per_state_or_input_and_a_single_number_is_spread():
    assert Settings.for_system(BIPED, num_points=7).num_points == (7,) * 6
    with pytest.raises(ValueError, match="num_points needs 6 entries for biped, got 2"):
        Settings.for_system(BIPED, num_points=[7, 7])
    assert Settings.for_system(BIPED, num_points=np.array([5.0] * 6)).num_points == (5,) * 6


def test_each_solver_shows_only_its_own_fields_and_refuses_the_others_by_name():
    sl, paper = Settings.for_system(BIPED), Settings.for_system(BIPED, method="paper")
    assert isinstance(sl.solver, SemiLagrangian) and isinstance(paper.solver, PaperScheme)
    assert "gtol" not in repr(sl.solver) and "h_max" not in repr(paper.solver)
    assert paper.solver.gtol == BIPED.gtol and paper.solver.max_policy_iter == BIPED.max_policy_iter
    with pytest.raises(
        TypeError, match=r"solver option 'gtol' belongs to method='paper', not method='semi_lagrangian'"
    ):
        Settings.for_system(BIPED, gtol=1e-6)
    with pytest.raises(TypeError, match=r"'h_max' belongs to method='semi_lagrangian'.*known: \[.*'gtol'"):
        Settings.for_system(BIPED, method="paper", h_max=0.05)
    with pytest.raises(TypeError, match=r"unknown solver options \['hmax'\]; known: \[.*'h_max'"):
        sl.replace(hmax=0.05)
    with pytest.raises(TypeError, match="renamed 'array_backend'"):
        Settings.for_system(BIPED, backend="torch")
    with pytest.raises(ValueError, match="method must be one of"):
        Settings.for_system(BIPED, method="fast")


def test_replace_routes_flat_keys_and_a_new_method_starts_its_solver_afresh():
    sl = Settings.for_system(BIPED, h_max=0.05)
    changed = sl.replace(h_max=0.02, max_iter=7)
    assert (changed.solver.h_max, changed.max_iter, changed.solver.courant) == (0.02, 7, sl.solver.courant)
    paper = sl.replace(method="paper", max_policy_iter=20, gtol=None)
    assert paper.method == "paper" and paper.solver.gtol is None and paper.num_points == sl.num_points
    assert paper.replace(method="semi_lagrangian").solver == SemiLagrangian()


@pytest.mark.parametrize("method", METHODS)
def test_settings_round_trip_through_their_json_form(method):
    settings = Settings.for_system(BIPED, method=method, num_points=5, dtype="float32", max_memory=2**30)
    data = json.loads(json.dumps(settings.to_dict()))
    assert set(data) == {f.name for f in _fields(Settings)} | {"method", "solver"}
    assert set(data["solver"]) == {f.name for f in dataclasses.fields(SOLVERS[method])}
    assert Settings.from_dict(data) == settings


def test_unknown_keys_in_a_file_are_refused_naming_them_and_the_valid_ones():
    data = Settings.for_system(BIPED).to_dict()
    with pytest.raises(TypeError, match=r"unknown solver settings \['nosuch'\]; known: .*'solver'.*'h_max'"):
        Settings.from_dict({**data, "nosuch": 1})
    with pytest.raises(TypeError, match=r"unknown solver settings \['gtol'\].*method='semi_lagrangian'"):
        Settings.from_dict({**data, "solver": {**data["solver"], "gtol": 1e-6}})
    flat = DecomposedPolicyHeader.flat("semi_lagrangian")
    with pytest.raises(TypeError, match=r"unknown solver settings \['nosuch'\]"):
        Settings.from_dict({**flat, "nosuch": 1})


class DecomposedPolicyHeader:
    """The flat settings of the committed 0.1.0 policy files."""

    @staticmethod
    def flat(method: str) -> dict:
        from decomp_gym.synthesis import DecomposedPolicy

        return DecomposedPolicy.read_header(DATA / f"policy_{method}_0.1.0.npz")["settings"]


def test_flat_settings_of_0_1_0_load_with_the_keys_each_solver_had_then():
    flat = DecomposedPolicyHeader.flat("semi_lagrangian")
    settings = Settings.from_dict(flat)
    assert settings.method == "semi_lagrangian" and settings.array_backend == flat["backend"]
    stored = [f.name for f in dataclasses.fields(SemiLagrangian) if f.name in flat]
    assert len(stored) >= 19 and all(getattr(settings.solver, name) == flat[name] for name in stored)
    assert settings.solver.cost_quadrature == "trapezoid"  # 0.1.0 integrated the cost so
    # a field the file lacks takes what the solver did before the field existed
    older = {k: v for k, v in flat.items() if k not in ("lazy_search", "search_margin", "boundary")}
    restored = Settings.from_dict(older).solver
    assert (restored.lazy_search, restored.search_margin, restored.boundary) == (False, flat["value_tol"], "clip")
    paper = Settings.from_dict(DecomposedPolicyHeader.flat("paper"))
    assert paper.method == "paper" and paper.solver.gtol == BIPED.gtol


# ---- the command line derives its options from the fields --------------------------------------------


def _solve_parser() -> argparse.ArgumentParser:
    sub = next(a for a in cli.build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    return sub.choices["solve"]


@pytest.mark.parametrize("group", list(GROUPS))
def test_every_setting_has_a_solve_option_with_its_default_and_choices(group):
    actions: dict = {}
    for a in _solve_parser()._actions:
        actions.setdefault(a.dest, a)  # the field's own option comes first, its aliases after
    for f in _fields(GROUPS[group]):
        action = actions[f.name]
        rule = f.metadata["rule"]
        assert action.default is None, f.name  # left out means: the system's or the field's default
        if f.metadata["system"]:
            assert "(default: the system's)" in action.help, f.name
        else:
            default = f.default
            assert f"(default: {'none' if default is None else default})" in action.help, f.name
        if rule.kind == "choice":
            assert list(action.choices) == list(rule.choices), f.name
        if group:
            assert action.help.startswith({"semi_lagrangian": "semi-Lagrangian: ", "paper": "paper scheme"}[group])


def test_solve_options_given_on_the_command_line_build_the_settings_they_name():
    from decomp_gym.cli.synthesis import solve_options

    parser = _solve_parser()
    assert solve_options(parser.parse_args(["biped", "joint"]), BIPED) == {}
    args = parser.parse_args(
        ["biped", "joint", "--h-max", "0.05", "--no-lazy-search", "--samples", "3", "--max-memory", "2G"]
    )
    settings = Settings.for_system(BIPED, **solve_options(args, BIPED))
    assert settings.solver.h_max == 0.05 and settings.solver.lazy_search is False
    assert settings.num_action_samples == (3,) * 4 and settings.max_memory == 2 * 2**30
    full = parser.parse_args(["biped", "joint", "--full-search"])
    assert solve_options(full, BIPED) == {"lazy_search": False}
    paper = parser.parse_args(["biped", "joint", "--method", "paper", "--gtol", "none", "--max-policy-iter", "9"])
    settings = Settings.for_system(BIPED, **solve_options(paper, BIPED))
    assert settings.method == "paper" and settings.solver.gtol is None and settings.solver.max_policy_iter == 9


def test_an_option_of_the_other_solver_is_one_line_and_exit_status_2(capsys):
    assert cli.main(["solve", "cartpole", "joint", "--gtol", "1e-6", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "'gtol' belongs to method='paper'" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
