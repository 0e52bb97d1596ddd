"""The curated top level (``decomp_gym/__init__.py``): lazy names, no MuJoCo or torch on import; an
``__all__`` in every module of the package whose names all exist; every other top-level name private
(``_name``); and no submodule shadowed by a package attribute of the same name."""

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
    import decomp_gym.exhaustive_search as exhaustive_module
    from decomp_gym.agents import search
    from decomp_gym.closedloop import rollout
    from decomp_gym.estimate import Evaluator
    from decomp_gym.synthesis import solve
    from decomp_gym.systems import get_system

    assert decomp_gym.exhaustive is exhaustive_module.exhaustive  # the function; its module has another name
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
    name = _module_name(path)
    module = sys.modules.get(name) or importlib.import_module(name)
    missing = [n for n in module.__all__ if not hasattr(module, n)]
    assert missing == [], f"{name}.__all__ names what it lacks: {missing}"


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(["decomp_gym", *parts[1:]] if parts[0] == "decomp_gym" else ["decomp_gym", *parts])


def _defined_names(tree: ast.Module) -> list[str]:
    """Names a module defines at its top level (functions, classes, assignments), not the ones it imports."""
    names = []
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.append(node.name)
        elif isinstance(node, (ast.Assign, ast.AnnAssign)):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            names += [t.id for t in targets if isinstance(t, ast.Name)]
    return [n for n in names if not (n.startswith("__") and n.endswith("__"))]


PUBLIC_MODULES = [p for p in _module_files() if not any(part.startswith("_") for part in _module_name(p).split("."))]


@pytest.mark.parametrize("path", PUBLIC_MODULES, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_name_a_public_module_defines_is_exported_or_private(path):
    """The rule: in a public module (no part of its dotted name starts with ``_``), every top-level name it
    defines is either in its ``__all__`` (public API) or starts with ``_`` (internal)."""
    module = importlib.import_module(_module_name(path))
    undeclared = [n for n in _defined_names(ast.parse(path.read_text())) if n not in module.__all__ and n[0] != "_"]
    assert undeclared == [], f"{module.__name__} defines {undeclared}: add them to __all__ or rename them _name"


def _packages():
    import pkgutil

    # envs/ and agents/ are installed as decomp_gym.envs and decomp_gym.agents from folders of their own
    todo, seen = (
        [decomp_gym, importlib.import_module("decomp_gym.envs"), importlib.import_module("decomp_gym.agents")],
        [],
    )
    while todo:
        package = todo.pop()
        seen.append(package)
        for info in pkgutil.iter_modules(package.__path__):
            if info.ispkg:
                todo.append(importlib.import_module(f"{package.__name__}.{info.name}"))
    return seen


def test_no_submodule_is_shadowed_by_a_package_attribute():
    """``import decomp_gym.x.y as m`` must give the module y, never a function of the package named like it
    (as ``decomp_gym.exhaustive`` and ``decomp_gym.closedloop.simulate`` once did)."""
    import pkgutil

    shadowed = []
    for package in _packages():
        for info in pkgutil.iter_modules(package.__path__):
            if info.name == "__main__":
                continue
            module = importlib.import_module(f"{package.__name__}.{info.name}")
            attribute = getattr(package, info.name, module)
            if attribute is not module:
                shadowed.append(f"{module.__name__} (by a {type(attribute).__name__})")
    assert len(_packages()) == 11 and shadowed == []
    import decomp_gym.closedloop.analytic as analytic
    import decomp_gym.exhaustive_search as exhaustive_search

    assert isinstance(analytic, types.ModuleType) and isinstance(exhaustive_search, types.ModuleType)
