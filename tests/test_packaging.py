"""The wheel: it carries the MuJoCo assets and works outside the source tree.

Builds the wheel from a copy of the sources (``pip wheel --no-deps --no-build-isolation``, about 10 s
here), checks that ``envs/assets/*.xml`` are inside it as ``decomp_gym/envs/assets/*.xml``, installs it
into a private folder and makes an env from another directory.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SOURCES = ("pyproject.toml", "README.md", "decomp_gym", "envs", "agents")


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    src = tmp_path_factory.mktemp("src")
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info")
    for name in SOURCES:
        path = ROOT / name
        if path.is_dir():
            shutil.copytree(path, src / name, ignore=ignore)
        elif path.exists():
            shutil.copy2(path, src / name)
    dist = tmp_path_factory.mktemp("dist")
    proc = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", ".", "--no-deps", "--no-build-isolation", "-w", str(dist), "-q"],
        cwd=src,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    wheels = list(dist.glob("decomp_gym-*.whl"))
    assert len(wheels) == 1, wheels
    return wheels[0]


@pytest.mark.slow
def test_wheel_carries_the_env_assets(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    expected = {f"decomp_gym/envs/assets/{p.name}" for p in (ROOT / "envs" / "assets").glob("*.xml")}
    assert expected, "no envs/assets/*.xml in the source tree"
    assert expected <= names, sorted(expected - names)
    assert {
        "decomp_gym/__init__.py",
        "decomp_gym/envs/__init__.py",
        "decomp_gym/agents/__init__.py",
        "decomp_gym/systems/__init__.py",
        "decomp_gym/synthesis/__init__.py",
    } <= names
    assert not any(n.startswith(("envs/", "agents/", "tests/")) for n in names), (
        "generic top-level packages leaked into the wheel"
    )


@pytest.mark.slow
def test_installed_wheel_makes_an_env_from_another_directory(wheel, tmp_path):
    site = tmp_path / "site"
    proc = subprocess.run(
        [sys.executable, "-m", "pip", "install", "--no-deps", "--no-compile", "-q", "--target", str(site), str(wheel)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    work = tmp_path / "elsewhere"
    work.mkdir()
    code = (
        "import decomp_gym, gymnasium as gym; env = gym.make('PolicyDecomp-Quadcopter-v0'); env.reset(seed=0); env.close(); "
        "print(decomp_gym.__file__)"
    )
    env = {**os.environ, "PYTHONPATH": str(site)}
    proc = subprocess.run([sys.executable, "-c", code], cwd=work, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert Path(proc.stdout.strip()).resolve().is_relative_to(site.resolve()), proc.stdout


def test_constraints_pin_the_rl_extras_torch_and_say_why_in_the_projects_terms():
    import re
    import tomllib

    text = (ROOT / "constraints.txt").read_text()
    pins = [line for line in text.splitlines() if line.strip() and not line.startswith("#")]
    extra = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]["rl"]
    assert pins == [p for p in extra if p.startswith("torch")] == ["torch==2.13.0"], (pins, extra)
    comment = " ".join(line.lstrip("# ") for line in text.splitlines() if line.startswith("#"))
    assert "CPU" in comment and "CUDA" in comment and "project" in comment, comment
    assert not re.search(r"\b(these|this|the) machines?\b|on disk", comment, re.IGNORECASE), comment
