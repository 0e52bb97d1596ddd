"""A system's own solver defaults (the configuration its results were measured with) and its heuristic tree:
``solve``, ``solve-batch`` and the Python API use the defaults unless told otherwise; bad ones are refused."""

from __future__ import annotations

import dataclasses

import pytest

from decomp_gym import cli
from decomp_gym._validate import OptionError
from decomp_gym.report.paper import PAPER_TREES
from decomp_gym.synthesis import DecomposedPolicy, Settings, solve
from decomp_gym.synthesis.settings import SemiLagrangian
from decomp_gym.systems import get_system
from decomp_gym.tree import parse_tree

SPLIT = '[{"inputs":["F"],"states":["x","dx"]},{"inputs":["tau"],"states":["theta","dtheta"]}]'


def test_the_quadcopter_solves_with_its_measured_step_cap_unless_told():
    quad = get_system("quadcopter")
    assert quad.solver_defaults == {"h_max": 0.05}
    assert Settings.for_system(quad).solver.h_max == 0.05
    assert Settings.for_system(quad, h_max=0.01).solver.h_max == 0.01  # the caller's option wins
    assert Settings.for_system(get_system("biped")).solver.h_max == SemiLagrangian().h_max  # the generic default
    cart = dataclasses.replace(get_system("cartpole"), solver_defaults={"h_max": 0.02})
    assert Settings.for_system(cart).solver.h_max == 0.02
    # the other solver's recommended settings are left out, and the paper scheme runs with its own
    assert (
        Settings.for_system(cart, method="paper").solver
        == Settings.for_system(get_system("cartpole"), method="paper").solver
    )


def test_solve_and_solve_batch_record_the_systems_defaults(tmp_path, capsys, monkeypatch):
    import decomp_gym.systems.registry as registry

    cart = dataclasses.replace(get_system("cartpole"), name="cart_h", solver_defaults={"h_max": 0.02})
    monkeypatch.setitem(registry.SYSTEMS, "cart_h", lambda: cart)
    small = ["--num-points", "5", "--max-iter", "3", "--quiet"]
    assert cli.main(["solve", "cart_h", SPLIT, "--out", str(tmp_path / "a.npz"), *small]) == 0
    assert DecomposedPolicy.load(tmp_path / "a.npz", cart).settings.solver.h_max == 0.02
    assert cli.main(["solve", "cart_h", SPLIT, "--out", str(tmp_path / "b.npz"), "--h-max", "0.03", *small]) == 0
    assert DecomposedPolicy.load(tmp_path / "b.npz", cart).settings.solver.h_max == 0.03
    (tmp_path / "trees.txt").write_text(SPLIT + "\n")
    args = ["solve-batch", "cart_h", str(tmp_path / "trees.txt"), "--out", str(tmp_path / "batch"), "--workers", "1"]
    assert cli.main([*args, "--num-points", "5", "--max-iter", "3"]) == 0
    assert DecomposedPolicy.load(tmp_path / "batch" / "tree_001.npz", cart).settings.solver.h_max == 0.02
    assert solve(cart, SPLIT, num_points=5, max_iter=2).settings.solver.h_max == 0.02
    capsys.readouterr()


def test_unknown_or_malformed_solver_defaults_are_refused(capsys, monkeypatch):
    import decomp_gym.systems.registry as registry

    bad = dataclasses.replace(get_system("cartpole"), name="bad_defaults", solver_defaults={"h_maximum": 0.05})
    with pytest.raises(OptionError, match="system 'bad_defaults' has unknown solver_defaults \\['h_maximum'\\]"):
        Settings.for_system(bad)
    monkeypatch.setitem(registry.SYSTEMS, "bad_defaults", lambda: bad)
    assert cli.main(["solve", "bad_defaults", SPLIT, "--quiet"]) == 2
    assert "unknown solver_defaults" in capsys.readouterr().err
    with pytest.raises(ValueError, match="solver_defaults must be a dict"):
        dataclasses.replace(get_system("cartpole"), solver_defaults=[("h_max", 1)])
    with pytest.raises(ValueError, match="h_max must be a finite number > 0"):
        Settings.for_system(dataclasses.replace(get_system("cartpole"), solver_defaults={"h_max": -1}))


def test_heuristics_are_the_papers_and_are_checked():
    for name in ("biped", "quadcopter"):
        system = get_system(name)
        assert parse_tree(system.heuristic, system) == parse_tree(PAPER_TREES[name]["Heuristic"][0], system)
    assert get_system("manipulator").heuristic is None and get_system("cartpole").heuristic is None
    cart = get_system("cartpole")
    with pytest.raises(ValueError, match="heuristic of system 'cartpole' is not a tree of it"):
        dataclasses.replace(cart, heuristic="[pi_{F}(x, dx), pi_{T}(theta, dtheta)]")
    with pytest.raises(ValueError, match="not a decomposition"):
        dataclasses.replace(cart, heuristic='[{"inputs":["F","tau"],"states":["x","dx","theta","dtheta"]}]')
    with pytest.raises(ValueError, match="heuristic must be a tree"):
        dataclasses.replace(cart, heuristic=3)
