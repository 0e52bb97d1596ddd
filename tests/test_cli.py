"""Tests of the ``decomp-gym`` command line: user errors, ``--help``, ``show`` and a ``reproduce`` smoke run.

User errors (unknown systems, malformed trees, missing files) run the real command in a subprocess
(``python -m decomp_gym.cli``) and must print exactly one line on stderr and exit with status 2,
with no traceback.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest
from conftest import check_drawn_png

from decomp_gym import cli
from decomp_gym import report as rep
from decomp_gym.report import sections as rep_sections
from decomp_gym.systems import get_system
from decomp_gym.tree import parse_tree

BIPED_GA = "[pi_{tau_r}(theta, dtheta), pi_{tau_l}(l_r), pi_{F_r}(l_r, dz, pi_{tau_l}), pi_{F_l}(alpha_r, dx)]"
CARTPOLE_TREE = "[pi_{F}(x, dx), pi_{tau}(theta, dtheta)]"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"

#: ``(sub-command arguments, a word the message must contain)``; ``{missing}`` is a path that does not exist.
USER_ERRORS = {
    # unknown systems
    "estimate-system": (["estimate", "nosuch", CARTPOLE_TREE], "unknown system"),
    "exhaustive-system": (["exhaustive", "nosuch", "--quiet"], "unknown system"),
    "search-system": (["search", "nosuch", "--evals", "5", "--no-progress"], "unknown system"),
    "solve-system": (["solve", "nosuch", "joint", "--quiet"], "unknown system"),
    "rollout-system": (["rollout", "nosuch", "--policy", "lqr"], "unknown system"),
    "basin-system": (["basin", "nosuch", "--policy", "lqr"], "unknown system"),
    "show-system": (["show", "nosuch", CARTPOLE_TREE], "unknown system"),
    "render-system": (["render", "nosuch"], "unknown system"),
    "train-ppo-system": (["train-ppo", "nosuch", "--timesteps", "10", "--no-progress"], "unknown system"),
    "reproduce-system": (["reproduce", "--systems", "nosuch", "--out", "{missing}"], "unknown system"),
    # malformed trees
    "estimate-tree": (["estimate", "cartpole", "[pi_{F}(x, dx), pi_{tau}(theta, bogus)]"], "unknown state"),
    "show-tree": (["show", "cartpole", "[pi_{F}(x, dx, theta, dtheta), pi_{tau}()]"], "owns no state"),
    "solve-tree": (["solve", "cartpole", '[{"inputs": ["F"], "states": ["x"]}]', "--quiet"], "partition"),
    "show-json": (["show", "cartpole", '[{"inputs": ["F"], "states": ["x"]'], "JSON"),
    # missing files
    "estimate-file": (["estimate", "cartpole", "{missing}"], "neither"),
    "estimate-batch": (["estimate", "cartpole", "--batch", "{missing}"], "no batch file"),
    "show-file": (["show", "cartpole", "{missing}"], "neither"),
    "solve-file": (["solve", "cartpole", "{missing}", "--quiet"], "neither"),
    "rollout-file": (["rollout", "cartpole", "--policy", "{missing}"], "no policy file"),
    "basin-file": (["basin", "cartpole", "--policy", "{missing}"], "no policy file"),
    "render-state": (["render", "cartpole", "--state", "[1, 2"], "JSON"),
    # a node over the memory budget is refused before anything starts, naming the flag
    "solve-memory": (
        [
            "solve",
            "quadcopter",
            "[pi_{F_psi}(psi, dpsi), pi_{T, F_phi, F_theta}(z, dz, phi, dphi, dy, theta, dtheta, dx)]",
            "--max-memory",
            "1G",
            "--quiet",
        ],
        "--max-memory",
    ),
    "solve-memory-unit": (["solve", "cartpole", "joint", "--max-memory", "12X", "--quiet"], "memory size"),
}


def _run(args: list[str], cwd: Path, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "decomp_gym.cli", *args], cwd=cwd, capture_output=True, text=True, timeout=timeout
    )


@pytest.fixture(scope="module")
def error_runs(tmp_path_factory) -> dict[str, tuple[subprocess.CompletedProcess, str]]:
    """Every case of :data:`USER_ERRORS`, run two at a time (each is a fresh interpreter)."""
    where = tmp_path_factory.mktemp("errors")
    missing = str(where / "does_not_exist.json")

    def one(item):
        name, (args, word) = item
        return name, (_run([a.replace("{missing}", missing) for a in args], where), word)

    with ThreadPoolExecutor(max_workers=2) as pool:
        return dict(pool.map(one, USER_ERRORS.items()))


@pytest.mark.slow
@pytest.mark.parametrize("case", sorted(USER_ERRORS))
def test_user_error_is_one_line_and_exit_2(error_runs, case):
    proc, word = error_runs[case]
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    assert "Traceback" not in proc.stderr
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("decomp-gym: error: ")
    assert word.lower() in lines[0].lower(), lines[0]


def _subcommands() -> list[str]:
    parser = cli.build_parser()
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return sorted(action.choices)


@pytest.mark.parametrize(
    "bug", [TypeError("unsupported operand"), KeyError("x"), AttributeError("no attr"), ZeroDivisionError()]
)
def test_a_bug_keeps_its_traceback(bug, monkeypatch):
    # Only user errors (ValueError, OSError, CliError) become one line; a bug in a handler propagates.
    from decomp_gym.cli import estimate as cli_estimate

    def broken(args):
        raise bug

    monkeypatch.setattr(cli_estimate, "_cmd_count", broken)
    with pytest.raises(type(bug)):
        cli.main(["count", "4", "2"])


@pytest.mark.parametrize("error", [ValueError("bad value"), FileNotFoundError("no file x"), PermissionError("denied")])
def test_user_errors_are_one_line(error, monkeypatch, capsys):
    from decomp_gym.cli import estimate as cli_estimate

    def failing(args):
        raise error

    monkeypatch.setattr(cli_estimate, "_cmd_count", failing)
    assert cli.main(["count", "4", "2"]) == 2
    assert capsys.readouterr().err == f"decomp-gym: error: {error}\n"


def test_unknown_method_option_is_a_user_error(capsys):
    assert (
        cli.main(["search", "cartpole", "--method", "random", "--evals", "5", "--no-progress", "-o", "nosuch=1"]) == 2
    )
    assert "no option" in capsys.readouterr().err


def test_every_documented_subcommand_is_wired():
    assert {
        "count",
        "estimate",
        "exhaustive",
        "search",
        "experiment",
        "train-ppo",
        "solve",
        "rollout",
        "basin",
        "render",
        "show",
        "reproduce",
    } <= set(_subcommands())


@pytest.mark.parametrize("command", _subcommands())
def test_help_exits_0_with_an_example(command, capsys):
    with pytest.raises(SystemExit) as stop:
        cli.main([command, "--help"])
    assert stop.value.code == 0
    assert "example" in capsys.readouterr().out.lower()


# ---- show ------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_show_prints_notation_json_subproblems_and_writes_png(tmp_path):
    out = tmp_path / "tree.png"
    proc = _run(["show", "biped", BIPED_GA, "--out", str(out)], tmp_path)
    assert proc.returncode == 0, proc.stderr
    text = proc.stdout
    system = get_system("biped")
    tree = parse_tree(BIPED_GA, system)
    assert tree.notation(system) in text
    assert json.dumps(tree.to_json(system)) in text
    # grid sizes prod num_points[X^_v]: l_r -> 13, (l_r, dz) -> 13*19, (alpha_r, dx) -> 13*14, (theta, dtheta) -> 14*21
    for grid in (13, 247, 182, 294):
        assert re.search(rf"\b{grid}\b", text), grid
    assert "policy parameters: 736" in text
    assert "err_lqr = 0.10179" in text
    assert out.read_bytes()[:8] == PNG_MAGIC
    check_drawn_png(out)


def test_show_json_object(tmp_path, capsys):
    (tmp_path / "tree.json").write_text(
        json.dumps(parse_tree(CARTPOLE_TREE, get_system("cartpole")).to_json(get_system("cartpole")))
    )
    assert cli.main(["show", "cartpole", str(tmp_path / "tree.json"), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["tree"] == CARTPOLE_TREE
    assert [sp["grid"] for sp in info["subproblems"]] == [31 * 31, 31 * 31]
    assert [sp["action_samples"] for sp in info["subproblems"]] == [12, 12]
    assert info["policy_parameters"] == 2 * 31 * 31
    assert 0 < info["fitness"] < 1


# ---- reproduce -------------------------------------------------------------------------------------


def test_paper_trees_parse_and_match_the_paper():
    """The transcribed trees of tables III-V give the paper's parameter counts and the spec's err_lqr figures.

    The one exception is the manipulator's MCTS tree: the paper prints 97,682, one table per node; the spec's
    formula counts one per input, 2 x 97,682.
    """
    from decomp_gym.estimate import estimate

    for name, trees in rep.PAPER_TREES.items():
        system = get_system(name)
        for label, (text, params) in trees.items():
            tree = parse_tree(text, system)
            factor = 2 if (name, label) == ("manipulator", "MCTS") else 1
            assert tree.num_policy_parameters(system.num_points) == factor * int(params.replace(",", "")), (name, label)
    assert math.isclose(
        estimate(get_system("biped"), parse_tree(rep.PAPER_TREES["biped"]["GA"][0], get_system("biped"))).err_lqr,
        0.1018,
        abs_tol=5e-5,
    )
    assert math.isclose(
        estimate(
            get_system("manipulator"), parse_tree(rep.PAPER_TREES["manipulator"]["GA"][0], get_system("manipulator"))
        ).err_lqr,
        0.0357,
        abs_tol=5e-5,
    )
    assert (
        abs(
            estimate(
                get_system("quadcopter"), parse_tree(rep.PAPER_TREES["quadcopter"]["GA"][0], get_system("quadcopter"))
            ).err_lqr
        )
        < 1e-12
    )


@pytest.mark.slow
def test_reproduce_smoke(tmp_path):
    out = tmp_path / "repro"
    args = [
        "reproduce",
        "--quick",
        "--out",
        str(out),
        "--systems",
        "cartpole",
        "--methods",
        "ga",
        "random",
        "--seconds",
        "1",
        "--runs",
        "1",
        "--skip-dp",
        "--skip-closedloop",
        "--workers",
        "2",
    ]
    proc = _run(args, tmp_path)
    assert proc.returncode == 0, proc.stderr
    report = (out / "report.md").read_text()
    for heading in ("# decomp_gym", "## Fig. 2", "## Certified optima", "## Table II", "## Tables III-V"):
        assert heading in report, heading
    assert "failed" not in report.lower()
    images = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", report)
    assert "fig2_counts.png" in images and "experiment/curves.png" in images
    for name in images:
        assert (out / name).read_bytes()[:8] == PNG_MAGIC, name
        check_drawn_png(out / name)
    assert "2.589e-06" in report  # the cart-pole's certified optimum F


def test_failing_section_is_reported_and_interrupt_keeps_finished_sections(tmp_path, monkeypatch):
    def boom(ctx):
        raise RuntimeError("synthetic failure")

    def stop(ctx):
        raise KeyboardInterrupt

    monkeypatch.setattr(
        rep,
        "_sections",
        lambda config: [
            ("Broken", boom),
            ("Counts", rep_sections.section_counts),
            ("Stopped", stop),
            ("Never", rep_sections.section_counts),
        ],
    )
    config = rep.Config.make(tmp_path, quick=True, systems=["cartpole"], progress=False)
    with pytest.raises(KeyboardInterrupt):
        rep.reproduce(config)
    report = (tmp_path / "report.md").read_text()
    assert "**This section failed:** `RuntimeError: synthetic failure`" in report
    assert "## Counts" in report
    check_drawn_png(tmp_path / "fig2_counts.png")
    assert "**Interrupted**" in report and "## Never" not in report
    assert not list(tmp_path.glob(".*.tmp"))


def test_reproduce_config_defaults():
    quick = rep.Config.make("x", quick=True)
    full = rep.Config.make("x")
    assert quick.runs == 2 and full.runs == 5
    assert full.seconds["biped"] == 300 and full.seconds["manipulator"] == 600 and full.seconds["quadcopter"] == 1200
    assert max(quick.seconds.values()) <= 10
    with pytest.raises(ValueError, match="unknown search method"):
        rep.Config.make("x", methods=["nosuch"])
