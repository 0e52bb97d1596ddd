"""The curated top level (``decomp_gym/__init__.py``): lazy names, no MuJoCo or torch on import, and an
``__all__`` in every module of the package whose names all exist."""

from __future__ import annotations

import ast
import importlib
import subprocess
import sys
import types
from pathlib import Path

import pytest

import decomp_gym

ROOT = Path(__file__).resolve().parents[1]
CURATED = ("get_system", "Evaluator", "exhaustive", "solve", "rollout", "search")


def test_curated_names_load_neither_mujoco_nor_torch():
    code = (
        "import sys\n"
        "import decomp_gym\n"
        "assert not [m for m in ('decomp_gym.estimate', 'decomp_gym.synthesis', 'decomp_gym.agents') if m in sys.modules]\n"
        f"from decomp_gym import {', '.join(CURATED)}\n"
        "for name in decomp_gym.__all__: getattr(decomp_gym, name)\n"
        "bad = [m for m in ('mujoco', 'torch') if m in sys.modules]; assert not bad, bad\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=300)


def test_curated_names_are_the_implementations():
    from decomp_gym.agents import search
    from decomp_gym.closedloop import rollout
    from decomp_gym.estimate import Evaluator
    from decomp_gym.synthesis import solve
    from decomp_gym.systems import get_system

    exhaustive_module = importlib.import_module("decomp_gym.exhaustive_search")
    assert decomp_gym.exhaustive is exhaustive_module.exhaustive  # the function, not the submodule
    assert isinstance(exhaustive_module, types.ModuleType) and hasattr(exhaustive_module, "pareto_front")
    for name, value in zip(CURATED, (get_system, Evaluator, exhaustive_module.exhaustive, solve, rollout, search)):
        assert getattr(decomp_gym, name) is value
    assert set(decomp_gym.__all__) <= set(dir(decomp_gym))
    with pytest.raises(AttributeError, match="no attribute 'nosuch'"):
        decomp_gym.nosuch  # noqa: B018


def test_search_runs_a_named_method_deterministically():
    first = decomp_gym.search("cartpole", "random", evals=15, seed=3)
    again = decomp_gym.search(decomp_gym.get_system("cartpole"), "random", evals=15, seed=3)
    assert first.method == "random" and first.unique == 15
    assert [b.tree for b in first.best] == [b.tree for b in again.best]
    with pytest.raises(ValueError, match="unknown search method"):
        decomp_gym.search("cartpole", "nosuch", evals=5)
    with pytest.raises(ValueError, match="budget"):
        decomp_gym.search("cartpole", "random")


def _module_files():
    for folder in ("decomp_gym", "envs", "agents"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            if path.name != "__main__.py":
                yield path


@pytest.mark.parametrize("path", list(_module_files()), ids=lambda p: str(p.relative_to(ROOT)))
def test_every_module_declares_all(path):
    tree = ast.parse(path.read_text())
    declared = [
        n
        for n in tree.body
        if isinstance(n, (ast.Assign, ast.AnnAssign))
        and any(
            isinstance(t, ast.Name) and t.id == "__all__"
            for t in (n.targets if isinstance(n, ast.Assign) else [n.target])
        )
    ]
    assert declared, f"{path.relative_to(ROOT)} has no __all__"
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    name = ".".join(["decomp_gym", *parts[1:]] if parts[0] == "decomp_gym" else ["decomp_gym", *parts])
    module = sys.modules.get(name) or importlib.import_module(name)
    missing = [n for n in module.__all__ if not hasattr(module, n)]
    assert missing == [], f"{name}.__all__ names what it lacks: {missing}"
