"""What the report's rows say: the quadcopter's compute-time row names the tree its pointed-to section solves,
and the kernels are compiled before the first section, with the time reported apart in the preamble."""

from __future__ import annotations

import pytest

import decomp_gym.synthesis
import decomp_gym.warmup
from decomp_gym import report as rep
from decomp_gym.report import sections
from decomp_gym.systems import get_system
from decomp_gym.tree import parse_tree


class _Solved(Exception):
    """Raised by the spy in place of a solve: the test needs only which tree was asked for."""


def _context(tmp_path, quick: bool = True):
    config = rep.Config.make(tmp_path, quick=quick, systems=["quadcopter"], progress=False)
    return rep.Context(config, lambda message: None)


def test_the_quadcopter_row_names_the_tree_its_section_solves(tmp_path, monkeypatch):
    asked = []

    def spy(system, tree, *args, **kwargs):
        asked.append((system.name, tree))
        raise _Solved

    monkeypatch.setattr(decomp_gym.synthesis, "solve", spy)
    body = sections.section_dp(_context(tmp_path))
    rows = [line for line in body.splitlines() if line.startswith("| quadcopter |")]
    assert len(rows) == 1
    named = rows[0].split("|")[2].strip()
    label, notation = named.split(" ", 1)
    assert "'Closed loop: the quadcopter'" in rows[0]
    with pytest.raises(_Solved):
        sections.section_quadcopter_loop(_context(tmp_path))
    quad = get_system("quadcopter")
    system, solved = asked[-1]
    assert system == "quadcopter" and solved == parse_tree(notation.strip("`"), quad)
    assert label == "Pareto" and solved != parse_tree(rep.PAPER_TREES["quadcopter"]["GA"][0], quad)
    assert f"| {rep.PAPER_DP_SECONDS['quadcopter']:g} (its GA tree) |" in rows[0]


def _one_section(monkeypatch, order):
    def section(ctx):
        order.append("section")
        return "body"

    monkeypatch.setattr(rep, "_sections", lambda config: [("Only", section)])


@pytest.mark.slow
def test_the_kernels_are_compiled_before_the_first_section_and_reported_apart(tmp_path, monkeypatch):
    order, real = [], decomp_gym.warmup.warm_up

    def warm_up(systems, **kwargs):
        order.append(("warm_up", tuple(systems)))
        return real(systems, **kwargs)

    monkeypatch.setattr(decomp_gym.warmup, "warm_up", warm_up)
    _one_section(monkeypatch, order)
    config = rep.Config.make(tmp_path, quick=True, systems=["cartpole"], progress=False)
    text = rep.reproduce(config).read_text()
    assert order == [("warm_up", ("cartpole",)), "section"]
    line = next(x for x in text.splitlines() if "numba kernels" in x)
    assert line.startswith("- numba kernels compiled or loaded before any timing, so no time below includes them: ")
    assert "estimator" in line and "cartpole" in line


def test_a_failed_warm_up_is_reported_and_the_sections_still_run(tmp_path, monkeypatch):
    order = []

    def broken(systems, **kwargs):
        raise RuntimeError("no compiler")

    monkeypatch.setattr(decomp_gym.warmup, "warm_up", broken)
    _one_section(monkeypatch, order)
    config = rep.Config.make(tmp_path, quick=True, systems=["cartpole"], progress=False)
    text = rep.reproduce(config).read_text()
    assert order == ["section"] and "## Only" in text
    assert "kernel warm-up **failed** (`RuntimeError: no compiler`)" in text
