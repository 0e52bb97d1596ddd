"""The command's --version and its --help texts, which must read as plain text."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

import decomp_gym
from decomp_gym import cli

COMMANDS = [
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
]


def test_version_prints_the_package_version():
    command = [sys.executable, "-m", "decomp_gym.cli", "--version"]
    run = subprocess.run(command, capture_output=True, text=True, timeout=120)
    assert run.returncode == 0 and run.stdout.strip() == f"decomp-gym {decomp_gym.__version__}"


@pytest.mark.parametrize("command", COMMANDS)
def test_help_has_no_restructuredtext_markup(command, capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli.main([command, "--help"])
    assert exit_info.value.code == 0
    text = capsys.readouterr().out
    assert f"decomp-gym {command}" in text
    assert not re.search(r"``|:(mod|func|class|meth|attr|data):`", text), text


def test_no_cli_module_imports_private_names_or_cuts_its_help_from_a_docstring():
    import ast

    folder = Path(__file__).parent.parent / "decomp_gym" / "cli"
    for path in sorted(folder.glob("*.py")):
        module = ast.parse(path.read_text(encoding="utf-8"))
        for node in ast.walk(module):
            if isinstance(node, ast.ImportFrom) and node.level == 1:
                private = [a.name for a in node.names if a.name.startswith("_")]
                assert not private, f"{path.name} imports {private} from .{node.module}"
            assert not (isinstance(node, ast.Attribute) and node.attr == "__doc__"), f"{path.name} reads __doc__"
