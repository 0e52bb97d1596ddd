"""The layers of the house, read from the source with ``ast`` (nothing is imported).

- The core (``decomp_gym`` outside ``cli/``, ``report/`` and ``workflow/``) imports neither the wiring (``cli``,
  ``report``, ``workflow``) nor the outer layers (``envs``, ``agents``).
- No two ``decomp_gym`` modules import each other, directly or through others.

How imports count: every ``import`` statement counts wherever it stands, at module level or inside a
function (a lazy import is still a dependency: it runs as soon as that function does). Only imports under
``if TYPE_CHECKING:`` are left out, as they never run. ``from pkg import name`` is an edge to the submodule
``pkg.name`` when that is a module, otherwise to ``pkg``; importing ``pkg.sub`` is an edge to ``pkg.sub`` only
(not to ``pkg``'s ``__init__``, which Python runs first but which is the package's own business).

One exemption: ``decomp_gym/__init__.py`` is the front door, not the core. It registers the env ids
(``decomp_gym.envs.registration``) and lazily exposes the curated API, whose ``search`` runs an agent.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FOLDERS = {"decomp_gym": ROOT / "decomp_gym", "decomp_gym.envs": ROOT / "envs", "decomp_gym.agents": ROOT / "agents"}
OUTER = ("decomp_gym.cli", "decomp_gym.report", "decomp_gym.workflow", "decomp_gym.envs", "decomp_gym.agents")
FRONT_DOOR_ALLOWED = ("decomp_gym.envs.registration", "decomp_gym.agents")


def _modules() -> dict[str, tuple[Path, bool]]:
    """Module name -> (file, is a package ``__init__``), for the three installed folders."""
    found = {}
    for package, folder in FOLDERS.items():
        for path in sorted(folder.rglob("*.py")):
            parts = list(path.relative_to(folder).with_suffix("").parts)
            if package == "decomp_gym" and parts[0] in ("envs", "agents"):
                continue
            is_package = parts[-1] == "__init__"
            if is_package:
                parts = parts[:-1]
            found[".".join([package, *parts])] = (path, is_package)
    return found


MODULES = _modules()


def _owner(name: str) -> str | None:
    """The longest known module that ``name`` (a module or ``module.attribute``) lies in."""
    while name and name not in MODULES:
        name = name.rpartition(".")[0]
    return name or None


def _is_type_checking(node: ast.AST) -> bool:
    return isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test)


def imports_of(module: str) -> list[tuple[str, int]]:
    """``(imported decomp_gym module, line)`` for every import in ``module`` that can run."""
    path, is_package = MODULES[module]
    base = module if is_package else module.rpartition(".")[0]
    found: list[tuple[str, int]] = []

    def visit(node: ast.AST) -> None:
        for child in ast.iter_child_nodes(node):
            if _is_type_checking(child):
                continue
            names: list[str] = []
            if isinstance(child, ast.Import):
                names = [alias.name for alias in child.names]
            elif isinstance(child, ast.ImportFrom):
                if child.level:
                    anchor = base
                    for _ in range(child.level - 1):
                        anchor = anchor.rpartition(".")[0]
                    target = f"{anchor}.{child.module}" if child.module else anchor
                else:
                    target = child.module or ""
                names = [f"{target}.{a.name}" if f"{target}.{a.name}" in MODULES else target for a in child.names]
            for name in names:
                owner = _owner(name) if name.split(".")[0] == "decomp_gym" else None
                if owner and owner != module:
                    found.append((owner, child.lineno))
            visit(child)

    visit(ast.parse(path.read_text(), filename=str(path)))
    return found


def _in(module: str, package: str) -> bool:
    return module == package or module.startswith(package + ".")


def _find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of ``graph`` as a path ``[a, b, ..., a]``, or None (iterative depth-first search)."""
    state: dict[str, int] = {}  # 1 = on the stack, 2 = done
    for start in sorted(graph):
        if start in state:
            continue
        stack = [(start, iter(sorted(graph[start])))]
        path = [start]
        state[start] = 1
        while stack:
            node, children = stack[-1]
            child = next(children, None)
            if child is None:
                state[node] = 2
                stack.pop()
                path.pop()
            elif state.get(child) == 1:
                return path[path.index(child) :] + [child]
            elif child not in state:
                state[child] = 1
                stack.append((child, iter(sorted(graph.get(child, ())))))
                path.append(child)
    return None


def test_the_parser_sees_the_known_edges():
    # Guards the test itself: a parser that found nothing would pass every rule below.
    assert any(m == "decomp_gym.envs.registration" for m, _ in imports_of("decomp_gym"))
    assert any(m == "decomp_gym.estimate.lqr" for m, _ in imports_of("decomp_gym.estimate.evaluator"))
    assert any(_in(m, "decomp_gym.agents") for m, _ in imports_of("decomp_gym.cli.search"))
    assert (
        "decomp_gym.cli.common" in MODULES and "decomp_gym.envs.base" in MODULES and "decomp_gym.agents.mcts" in MODULES
    )


def test_core_imports_no_outer_layer():
    core = [m for m in MODULES if m != "decomp_gym" and not any(_in(m, p) for p in OUTER)]
    assert len(core) > 20
    bad = [f"{m} imports {t} (line {line})" for m in core for t, line in imports_of(m) if any(_in(t, p) for p in OUTER)]
    assert bad == [], "the core must not import cli, report, workflow, envs or agents:\n" + "\n".join(bad)


def test_front_door_imports_only_registration_and_the_search_entry():
    bad = [t for t, _ in imports_of("decomp_gym") if any(_in(t, p) for p in OUTER) and t not in FRONT_DOOR_ALLOWED]
    assert bad == []


def test_no_import_cycles():
    graph = {m: {t for t, _ in imports_of(m)} for m in MODULES}
    assert _find_cycle(graph) is None, f"import cycle: {' -> '.join(_find_cycle(graph))}"


@pytest.mark.parametrize(
    "graph, cyclic",
    [
        ({"a": {"b"}, "b": {"c"}, "c": {"a"}}, True),
        ({"a": {"b", "c"}, "b": {"c"}, "c": set()}, False),
        ({"a": {"a"}}, True),
    ],
)
def test_cycle_finder(graph, cyclic):
    cycle = _find_cycle(graph)
    assert (cycle is not None) == cyclic
    if cycle:
        assert cycle[0] == cycle[-1] and all(b in graph[a] for a, b in zip(cycle, cycle[1:]))


def test_parser_counts_lazy_imports_and_skips_type_checking(tmp_path, monkeypatch):
    source = "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from .cli import main\ndef f():\n    from .report import Config\n"
    path = tmp_path / "probe.py"
    path.write_text(source)
    monkeypatch.setitem(MODULES, "decomp_gym.probe", (path, False))
    assert [m for m, _ in imports_of("decomp_gym.probe")] == ["decomp_gym.report"]
