"""The figures read without guessing: legends that name every colour and stay off the data, one colour per
policy, an optimum line that hides no method, tick labels that do not run together, basin grids inside limits.

Every check is on the matplotlib objects (legend texts and handles, line colours and styles, zorders, the
window extents of drawn text and axes), not on pixels.
"""

from __future__ import annotations

import itertools

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from matplotlib.colors import to_rgba  # noqa: E402

from decomp_gym.agents.experiment import ExperimentResult, RunSpec, curves_figure  # noqa: E402
from decomp_gym.agents.result import CurvePoint, SearchResult  # noqa: E402
from decomp_gym.closedloop import Basin, Trajectory, basin_slice, lqr_policy  # noqa: E402
from decomp_gym.plots import (  # noqa: E402
    BASIN_COLOURS,
    learning_curve_figure,
    plot_basin,
    plot_trajectories,
    readable_count,
)
from decomp_gym.systems import get_system  # noqa: E402


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


def _extents(fig, artists):
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    return [a.get_window_extent(renderer) for a in artists]


def _overlap(a, b) -> bool:
    return a.x0 < b.x1 and b.x0 < a.x1 and a.y0 < b.y1 and b.y0 < a.y1


def _data_axes(fig):
    return [ax for ax in fig.axes if ax.axison]


def _assert_legend_off_the_axes(fig, legend):
    box = _extents(fig, [legend])[0]
    for ax, extent in zip(_data_axes(fig), _extents(fig, _data_axes(fig))):
        assert not _overlap(box, extent), f"the legend covers the panel {ax.get_title()!r}"


def _traj(x0: np.ndarray, rate: float, success: bool) -> Trajectory:
    t = np.linspace(0.0, 4.0, 41)
    states = x0[None, :] * np.exp(-rate * t)[:, None]
    return Trajectory(t, states, np.zeros((40, 2)), 1.0, success, not success)


def test_trajectories_one_colour_per_policy_and_a_legend_beside_the_data():
    system = get_system("cartpole")
    starts = [np.array([0.5, 0.1, 2.5, 0.2]), np.array([-0.4, -0.2, 3.6, -0.1])]
    runs = {
        "GA": [_traj(x, 1.0, True) for x in starts],
        "MCTS": [_traj(x, 0.1, False) for x in starts],
        "LQR (joint)": _traj(starts[0], 2.0, True),
    }
    fig = plot_trajectories(runs, system)
    colours = {}
    for ax in fig.axes:
        for line in ax.get_lines():
            if line.get_label() in runs:
                colours.setdefault(line.get_label(), set()).add(to_rgba(line.get_color()))
    assert set(colours) == set(runs)
    assert all(len(c) == 1 for c in colours.values()), colours  # one colour across panels and starts
    assert len({next(iter(c)) for c in colours.values()}) == len(runs)  # and a different one per policy
    lines = [line for ax in fig.axes for line in ax.get_lines() if line.get_label() == "GA"]
    assert len(lines) == 2 * system.n
    assert not any(ax.get_legend() for ax in fig.axes) and len(fig.legends) == 1
    legend = fig.legends[0]
    assert [t.get_text() for t in legend.get_texts()] == [*runs, "goal"]
    handle_colours = [to_rgba(h.get_color()) for h in legend.legend_handles[: len(runs)]]
    assert handle_colours == [next(iter(colours[k])) for k in runs]
    _assert_legend_off_the_axes(fig, legend)


def _slice(success: np.ndarray, clipped=(False, False)) -> Basin:
    vi, vj = np.linspace(-1, 1, success.shape[0]), np.linspace(-2, 2, success.shape[1])
    return Basin(np.zeros((success.size, 4)), success.ravel(), 0.1, (0, 1, vi, vj), clipped)


def test_basin_maps_have_a_colour_legend_off_the_data_and_say_where_they_were_clipped():
    system = get_system("cartpole")
    success = np.array([[True, False, True], [False, False, True]])
    fig = plot_basin({"A": _slice(success, (True, False)), "B": _slice(~success)}, system)
    assert len(fig.legends) == 1
    legend = fig.legends[0]
    assert [t.get_text() for t in legend.get_texts()] == ["reaches the goal", "fails", "goal"]
    patches = legend.legend_handles[:2]
    for ax in _data_axes(fig):
        image = ax.get_images()[0]
        # the legend's colours are the map's: the colour of a success (1) and of a failure (0)
        assert to_rgba(patches[0].get_facecolor()) == to_rgba(image.cmap(image.norm(1.0)))
        assert to_rgba(patches[1].get_facecolor()) == to_rgba(image.cmap(image.norm(0.0)))
    assert to_rgba(patches[0].get_facecolor()) == to_rgba(BASIN_COLOURS[1])
    a, b = _data_axes(fig)
    assert a.get_xlabel() == "x (clipped to limits)" and a.get_ylabel() == "dx"
    assert b.get_xlabel() == "x" and b.get_ylabel() == "dx"
    _assert_legend_off_the_axes(fig, legend)


def test_a_basin_slice_lies_inside_limits_and_says_which_range_it_cut():
    quad = get_system("quadcopter")
    lqr = lqr_policy(quad)
    # state_bounds' phi (+-pi/4) reaches past limits (+-0.7); dy (+-1) lies inside (+-2)
    sl = basin_slice(lqr, quad, states=("phi", "dy"), points=3, box=quad.state_bounds[[1, 5]], seconds=0.01)
    _, _, phis, dys = sl.axes
    assert sl.clipped == (True, False)
    assert phis.tolist() == [-0.7, 0.0, 0.7] and dys.tolist() == [-1.0, 0.0, 1.0]
    assert np.all(sl.states >= quad.limits[:, 0]) and np.all(sl.states <= quad.limits[:, 1])
    inside = basin_slice(lqr, quad, states=("phi", "dy"), points=2, box=[[-0.1, 0.1], [-1, 1]], seconds=0.01)
    assert inside.clipped == (False, False) and inside.axes[2].tolist() == [-0.1, 0.1]
    with pytest.raises(ValueError, match="outside its limits"):
        basin_slice(lqr, quad, states=("phi", "dy"), points=2, box=[[0.8, 1.0], [-1, 1]], seconds=0.01)
    with pytest.raises(ValueError, match="lo <= hi"):
        basin_slice(lqr, quad, states=("phi", "dy"), points=2, box=[[0.1, -0.1], [-1, 1]], seconds=0.01)


@pytest.mark.parametrize("steps", [20_000, 1_000_000])
def test_learning_curve_tick_labels_do_not_run_together(steps):
    ends = np.linspace(10, steps, 400).astype(int)
    returns = np.sin(ends / steps * 6.0)
    curve = [CurvePoint(0.0, e, 1.0 / (1 + k)) for k, e in enumerate(np.linspace(1, steps // 3, 30).astype(int))]
    fig = learning_curve_figure(returns, ends, curve, optimum=0.02)
    for ax in fig.axes:
        labels = [t for t in ax.get_xticklabels() if t.get_text() and ax.get_xlim()[0] <= t.get_position()[0]]
        labels = [t for t in labels if t.get_position()[0] <= ax.get_xlim()[1]]
        assert len(labels) >= 2, [t.get_text() for t in ax.get_xticklabels()]
        boxes = _extents(fig, labels)
        gap = 0.5 * labels[0].get_fontsize() * fig.dpi / 72  # half an em: labels that touch read as one number
        for (a, ta), (b, tb) in itertools.combinations(zip(boxes, labels), 2):
            assert not _overlap(a.padded(gap / 2), b.padded(gap / 2)), (ta.get_text(), tb.get_text())
    right = fig.axes[1]
    optimum = [line for line in right.get_lines() if line.get_label() == "optimum"][0]
    assert all(optimum.get_zorder() < line.get_zorder() for line in right.get_lines() if line is not optimum)


def test_readable_counts():
    assert [readable_count(v) for v in (0, 950, 12_500, 20_000, 3_000_000, 2.5e9)] == [
        "0",
        "950",
        "12.5k",
        "20k",
        "3M",
        "2.5G",
    ]


def _run(method: str, seed: int, points) -> tuple[RunSpec, SearchResult]:
    curve = tuple(CurvePoint(t, k + 1, f) for k, (t, f) in enumerate(points))
    return RunSpec("cartpole", method, seed), SearchResult(method, "cartpole", seed, 3.0, 44, (), curve, {})


def test_curves_keep_methods_on_the_optimum_visible():
    optimum = 1e-6
    runs = tuple(
        _run(m, s, [(0.0, 1e-3), (0.01 * (s + 1), optimum)]) for m in ("ga", "mcts", "random", "nsga2") for s in (0, 1)
    )
    fig = curves_figure(ExperimentResult((), runs, {"cartpole": optimum}, {}))
    ax = fig.axes[0]
    opt = [line for line in ax.get_lines() if line.get_label() == "F_opt"]
    assert len(opt) == 1 and opt[0].get_ydata()[0] == optimum
    data = [line for line in ax.get_lines() if line is not opt[0]]
    assert len(data) == len(runs)
    assert all(opt[0].get_zorder() < line.get_zorder() for line in data)  # the optimum lies beneath
    style = {}
    for line in data:
        style.setdefault(line.get_color(), set()).add((str(line.get_linestyle()), line.get_marker()))
    assert len(style) == 4 and all(len(s) == 1 for s in style.values())  # one colour and style per method
    assert len({next(iter(s)) for s in style.values()}) == 4  # four distinct line style and marker pairs
    assert all(line.get_marker() not in (None, "None", "") for line in data)
    # coinciding curves stay apart: each one drawn on top of another is narrower than it
    widths = [line.get_linewidth() for line in data]
    assert all(a >= b for a, b in itertools.pairwise(widths)) and len(set(widths)) == 4
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["ga", "mcts", "random", "nsga2", "F_opt"]
