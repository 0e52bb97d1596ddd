"""A user's own system, end to end: the README's recipe run verbatim, ``register_system``, and every CLI
command on ``module:attribute`` for a system module that lives outside the package (on ``PYTHONPATH``)."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from decomp_gym import cli, combinatorics
from decomp_gym.closedloop import goal_tolerance
from decomp_gym.estimate import Evaluator
from decomp_gym.systems import SYSTEMS, ControlProblem, get_system, register_system
from decomp_gym.tree import parse_tree

ROOT = Path(__file__).resolve().parents[1]
TREE = "[pi_{a}(p, v), pi_{b}(q, w)]"


def readme_recipe() -> str:
    """The first Python block of the README's "Your own system" section, as written there."""
    text = (ROOT / "README.md").read_text()
    section = text[text.index("## Your own system") :]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


@pytest.fixture
def registry():
    """Restore the system registry after a test that registers."""
    before = dict(SYSTEMS)
    yield SYSTEMS
    SYSTEMS.clear()
    SYSTEMS.update(before)


@pytest.fixture
def mymod(tmp_path, monkeypatch, registry):
    """The README's recipe saved as ``mymod.py`` on ``sys.path``, plus a factory and a non-system."""
    (tmp_path / "mymod.py").write_text(readme_recipe() + "\n\ndef make_toy():\n    return toy\n\nnot_a_system = 3\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, "mymod", raising=False)
    yield tmp_path
    sys.modules.pop("mymod", None)


def run_cli(capsys, *argv: str) -> tuple[int, str, str]:
    code = cli.main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


# ---- in Python -------------------------------------------------------------------------------------


def test_readme_recipe_runs_verbatim_and_registers_the_system(registry):
    namespace: dict = {}
    exec(compile(readme_recipe(), "README.md", "exec"), namespace)
    toy = namespace["toy"]
    assert isinstance(toy, ControlProblem) and get_system("toy") is toy
    # p and q by the recipe; v and w get 5 % of their limits' width (4) = 0.2
    assert goal_tolerance(toy).tolist() == pytest.approx([0.02, 0.2, 0.02, 0.2])
    # the certified optimum over every tree equals a brute-force minimum of the Evaluator over all of them
    from decomp_gym import exhaustive

    trees = list(combinatorics.enumerate_all(toy.n, toy.m))
    fitness = [e.fitness for e in Evaluator(toy).evaluate(trees)]
    result = exhaustive(toy, top=1, workers=1)
    assert result.complete and result.count == len(trees) == combinatorics.count(4, 2) == 44
    assert result.top[0].estimate.fitness == pytest.approx(min(fitness), rel=1e-9)


def test_register_system_rules(registry):
    toy = get_system("cartpole")
    register_system("mine", lambda: toy)
    assert get_system("mine") is toy
    with pytest.raises(ValueError, match="registered already"):
        register_system("mine", lambda: toy)
    register_system("mine", toy, replace=True)
    assert get_system("mine") is toy
    for bad in ("", "a:b", 3):
        with pytest.raises(ValueError, match="non-empty string"):
            register_system(bad, toy)
    with pytest.raises(ValueError, match="callable"):
        register_system("other", 3)
    register_system("broken", lambda: 3)
    with pytest.raises(ValueError, match="must build a ControlProblem"):
        get_system("broken")


def test_module_attribute_references(mymod):
    toy = get_system("mymod:toy")
    assert toy.name == "toy" and get_system("mymod:make_toy") is toy
    with pytest.raises(ValueError, match="no attribute"):
        get_system("mymod:nosuch")
    with pytest.raises(ValueError, match="ControlProblem"):
        get_system("mymod:not_a_system")
    with pytest.raises(ValueError, match="cannot import module"):
        get_system("no_such_module_xyz:toy")
    with pytest.raises(ValueError, match="module:attribute"):
        get_system("mymod:")


def test_problem_rejects_bad_per_system_facts():
    base = get_system("cartpole")
    import dataclasses

    with pytest.raises(ValueError, match="unknown state"):
        dataclasses.replace(base, goal_tolerances={"nosuch": 0.1})
    with pytest.raises(ValueError, match="positive"):
        dataclasses.replace(base, goal_tolerances={"x": 0.0})
    with pytest.raises(ValueError, match="env_id"):
        dataclasses.replace(base, env_id="")


# ---- on the command line ---------------------------------------------------------------------------


def test_cli_estimate_exhaustive_search_on_module_attribute(mymod, capsys):
    toy = get_system("mymod:toy")
    expected = Evaluator(toy)(parse_tree(TREE, toy))
    code, out, _ = run_cli(capsys, "estimate", "mymod:toy", TREE, "--json")
    assert code == 0
    assert json.loads(out)["fitness"] == pytest.approx(expected.fitness, rel=1e-12)
    code, out, _ = run_cli(capsys, "exhaustive", "mymod:make_toy", "--top", "1", "--workers", "1", "--quiet", "--json")
    assert code == 0 and json.loads(out)["count"] == 44
    code, out, _ = run_cli(
        capsys, "search", "mymod:toy", "--method", "random", "--evals", "10", "--no-progress", "--json"
    )
    assert code == 0 and json.loads(out)["unique"] == 10


def test_cli_solve_and_rollout_use_the_analytic_model_and_the_systems_tolerance(mymod, capsys):
    policy = mymod / "toy.npz"
    code, out, _ = run_cli(capsys, "solve", "mymod:toy", TREE, "--out", str(policy), "--quiet", "--json")
    assert code == 0 and policy.is_file()
    # No env_id: rollout falls back to the analytic model and says so.
    code, out, err = run_cli(
        capsys, "rollout", "mymod:toy", "--policy", str(policy), "--state", "0.2", "0", "-0.2", "0", "--json"
    )
    assert code == 0 and "analytic" in err and json.loads(out)["simulator"] == "analytic"
    # One step from p = 0.05: p stays near 0.05, outside the toy's 0.02 but inside the default 5 % (0.1).
    code, out, _ = run_cli(
        capsys,
        "rollout",
        "mymod:toy",
        "--policy",
        "lqr",
        "--analytic",
        "--seconds",
        "0.001",
        "--state",
        "0.05",
        "0",
        "0",
        "0",
        "--json",
    )
    run = json.loads(out)
    assert code == 0 and not run["terminated"]
    assert abs(run["final_state"][0] - 0.05) < 0.01
    assert run["success"] is False
    tol = np.array([0.02, 0.2, 0.02, 0.2])
    assert run["success"] == bool(np.all(np.abs(np.array(run["final_state"])) <= tol))


def test_cli_errors_on_a_bad_reference_are_one_line(mymod, capsys):
    code, _, err = run_cli(capsys, "estimate", "mymod:nosuch", TREE)
    assert (
        code == 2
        and err.startswith("decomp-gym: error: ")
        and "no attribute" in err
        and len(err.strip().splitlines()) == 1
    )


def test_console_finds_the_module_on_pythonpath(mymod, tmp_path_factory):
    elsewhere = tmp_path_factory.mktemp("elsewhere")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(mymod), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.run(
        [sys.executable, "-m", "decomp_gym.cli", "estimate", "mymod:toy", TREE, "--json"],
        cwd=elsewhere,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["fitness"] > 0
