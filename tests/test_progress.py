"""The solve's progress lines (:func:`decomp_gym.progress.solve_progress_lines`).

Truth: the events a real solve hands its callback, recorded beside the printer (one line per finished node and,
with no wait, per event), a clock under the test's control for the wait between iteration lines, and the
figures of hand-made events.
"""

from __future__ import annotations

import io
import math

import pytest

from decomp_gym import progress
from decomp_gym.progress import solve_progress_lines
from decomp_gym.synthesis import SolveProgress, solve
from decomp_gym.tree import parse_tree
from decomp_gym.warmup import warm_up_problem


def _event(**fields) -> SolveProgress:
    toy = warm_up_problem()
    tree = parse_tree("[pi_{u1}(p), pi_{u2}(v)]", toy)
    base = dict(node=tree.nodes[0], index=0, num_nodes=2, iteration=7, max_iter=40, stable=1, finished=False)
    return SolveProgress(**{**base, **fields})


@pytest.mark.parametrize("every, only_finished", [(0.0, False), (math.inf, True)])
def test_a_real_solve_prints_every_event_or_only_the_finished_nodes(every, only_finished):
    toy = warm_up_problem()
    tree = parse_tree("[pi_{u1}(p), pi_{u2}(v)]", toy)
    out, events = io.StringIO(), []
    printer = solve_progress_lines("> ", every=every, file=out)
    solve(toy, tree, seed=0, progress=lambda event: (events.append(event), printer(event)))
    lines = out.getvalue().splitlines()
    shown = [e for e in events if e.finished or not only_finished]
    assert sum(e.finished for e in events) == len(tree.nodes) and len(events) > len(tree.nodes)
    assert len(lines) == len(shown)
    for line, event in zip(lines, shown, strict=True):
        assert line.startswith(f"> node {event.index + 1}/{len(tree.nodes)} ")
        assert ("finished" in line) == event.finished
        assert line.endswith(" s CPU") and " s wall, " in line


def test_iteration_lines_wait_every_seconds_and_a_finished_node_does_not(monkeypatch):
    clock = [100.0]
    monkeypatch.setattr(progress.time, "perf_counter", lambda: clock[0])
    out = io.StringIO()
    report = solve_progress_lines(every=10.0, file=out)
    for now, event in ((101.0, _event()), (111.0, _event(iteration=8)), (115.0, _event(iteration=9))):
        clock[0] = now
        report(event)
    clock[0] = 116.0
    report(_event(finished=True, iteration=10))
    walls = [line.rsplit(", ", 1)[0] for line in out.getvalue().splitlines()]  # the CPU seconds are the test's
    assert walls == ["node 1/2 iteration 8 (stable 1): 11 s wall", "node 1/2 finished: 16 s wall"]


@pytest.mark.parametrize(
    "fields, text",
    [
        ({}, "node 1/2 iteration 7 (stable 1): "),
        ({"policy_change": 0.0312}, "node 1/2 iteration 7 (stable 1), change 0.031: "),
        ({"searched": 0.42}, "node 1/2 iteration 7 (stable 1), searched 42.0% of the grid: "),
        ({"index": 1, "finished": True, "policy_change": 0.5, "searched": 1.0}, "node 2/2 finished: "),
    ],
)
def test_a_line_shows_the_known_figures_only(fields, text):
    out = io.StringIO()
    solve_progress_lines("  biped: ", every=0.0, file=out)(_event(**fields))
    assert out.getvalue().startswith("  biped: " + text) and out.getvalue().count("\n") == 1
