"""The command's --version and its --help texts, which must read as plain text."""

from __future__ import annotations

import re
import subprocess
import sys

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
