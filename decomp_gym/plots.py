"""Figures: closed-loop trajectories, basin maps and decomposition trees (matplotlib, imported on first use).

Library code never picks a matplotlib backend; the CLI and the report choose Agg.
"""

from __future__ import annotations

import textwrap
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .systems.problem import ControlProblem
from .tree import InputTree, Node

if TYPE_CHECKING:
    from .closedloop import Basin, Trajectory

__all__ = [
    "BASIN_COLOURS",
    "draw_tree",
    "learning_curve_figure",
    "plot_basin",
    "plot_control_learning",
    "plot_estimates",
    "plot_front",
    "plot_learning_curve",
    "plot_trajectories",
    "readable_count",
    "save_figure",
    "tree_image",
]

#: Colours of the basin maps: failure, success.
BASIN_COLOURS = ("#f3d3cf", "#3a8f4a")


def _pyplot():
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path, *, dpi: int = 110) -> Path:
    """Write the matplotlib figure ``fig`` to ``path`` atomically, in the format its suffix names (PNG without one).

    The figure stays open, so that a failed write can be retried elsewhere; returns the path.
    """
    from .io import atomic_path

    path = Path(path)
    fmt = path.suffix[1:].lower() or "png"
    with atomic_path(path, suffix=path.suffix or ".png") as tmp:
        fig.savefig(tmp, dpi=dpi, format=fmt)
    return path


def _finish(fig, path):
    """Lay ``fig`` out (unless it has a layout engine); with a ``path``, write it there and close it. Returns ``fig``."""
    if fig.get_layout_engine() is None:
        fig.tight_layout()
    if path is not None:
        save_figure(fig, path)
        _pyplot().close(fig)
    return fig


def plot_trajectories(
    trajectories: Mapping[str, Trajectory | Sequence[Trajectory]] | list,
    system: ControlProblem,
    path=None,
    *,
    states=None,
    title: str | None = None,
    colors: Mapping[str, str] | None = None,
):
    """State trajectories against time, one panel per state (panel (b) of the paper's figures).

    Each label has one colour in every panel, and one legend entry, below the panels where it covers no data.
    A run that does not settle at the goal is dashed.

    Parameters
    ----------
    trajectories : dict or list
        Label -> a :class:`Trajectory`, or several (a policy from several starts, drawn in the label's colour);
        or a list of trajectories, labelled by position.
    system : ControlProblem
    path : path-like, optional
        Write a PNG there.
    states : list of int or str, optional
        The states to draw; all by default.
    colors : dict, optional
        Label -> a matplotlib colour (the paper's figures colour each policy); matplotlib's cycle by default.

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.lines import Line2D

    plt = _pyplot()
    if not isinstance(trajectories, Mapping):
        trajectories = {f"run {i}": t for i, t in enumerate(trajectories)}
    runs = {label: [t] if hasattr(t, "states") else list(t) for label, t in trajectories.items()}
    colours = {label: (colors or {}).get(label) or f"C{k % 10}" for k, label in enumerate(runs)}
    chosen = (
        list(range(system.n))
        if states is None
        else [system.state_index(s) if isinstance(s, str) else int(s) for s in states]
    )
    cols = min(4, len(chosen))
    rows = int(np.ceil(len(chosen) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.4 * rows + 0.5), squeeze=False, layout="constrained")
    for ax, i in zip(axes.ravel(), chosen):
        for label, group in runs.items():
            for traj in group:
                style = "-" if traj.success else "--"
                ax.plot(traj.times, traj.states[:, i], style, color=colours[label], label=label, lw=1.2)
        ax.axhline(system.goal[i], color="k", lw=0.6, ls=":")
        ax.set_title(system.state_names[i], fontsize=9)
        ax.set_xlabel("t [s]", fontsize=8)
        ax.tick_params(labelsize=7)
    for ax in axes.ravel()[len(chosen) :]:
        ax.axis("off")
    handles = [Line2D([], [], color=colours[label], lw=1.5, label=label) for label in runs]
    handles.append(Line2D([], [], color="k", lw=0.6, ls=":", label="goal"))
    fig.legend(handles=handles, loc="outside lower center", ncol=min(len(handles), 4), fontsize=7, frameon=False)
    fig.suptitle(title or f"{system.name}: closed loop (dashed: not settled at the goal)", fontsize=10)
    return _finish(fig, path)


def plot_basin(
    result: Basin | Mapping[str, Basin],
    system: ControlProblem,
    path=None,
    *,
    title: str | None = None,
    colors: Mapping[str, str] | None = None,
):
    """Basin maps over 2-D slices (panel (c)): success or failure over two states, the others at the goal.

    A legend below the panels names the colours (:data:`BASIN_COLOURS`) and the goal's marker; an axis whose
    range :func:`~decomp_gym.closedloop.basin_slice` clipped to ``limits`` says so in its label.

    Parameters
    ----------
    result : Basin or dict of Basin
        From :func:`basin_slice`; a dict draws one panel per label.
    path : path-like, optional
        Write a PNG there.
    colors : dict, optional
        Label -> a matplotlib colour that fills that panel's successes (the paper's figures colour each
        policy); ``BASIN_COLOURS[1]`` by default.

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.colors import ListedColormap
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    plt = _pyplot()
    results = result if isinstance(result, Mapping) else {"": result}
    fig, axes = plt.subplots(1, len(results), figsize=(3.4 * len(results), 3.7), squeeze=False, layout="constrained")
    for ax, (label, res) in zip(axes.ravel(), results.items()):
        if res.axes is None:
            raise ValueError("plot_basin needs a 2-D slice from basin_slice")
        i, j, vi, vj = res.axes
        grid = res.success.reshape(len(vi), len(vj)).astype(float)
        ax.imshow(
            grid.T,
            origin="lower",
            extent=(vi[0], vi[-1], vj[0], vj[-1]),
            aspect="auto",
            cmap=ListedColormap([BASIN_COLOURS[0], (colors or {}).get(label) or BASIN_COLOURS[1]]),
            vmin=0,
            vmax=1,
            interpolation="nearest",
        )
        ax.plot(system.goal[i], system.goal[j], "k+", ms=10)
        ax.set_xlabel(system.state_names[i] + (" (clipped to limits)" if res.clipped[0] else ""))
        ax.set_ylabel(system.state_names[j] + (" (clipped to limits)" if res.clipped[1] else ""))
        ax.set_title(f"{label} ({100 * res.success_rate:.0f}% succeed)".strip(), fontsize=9)
    handles = [
        Patch(facecolor=BASIN_COLOURS[1], label="reaches the goal" + (" (or the panel's colour)" if colors else "")),
        Patch(facecolor=BASIN_COLOURS[0], label="fails"),
        Line2D([], [], color="k", marker="+", ls="", ms=10, label="goal"),
    ]
    fig.legend(handles=handles, loc="outside lower center", ncol=3, fontsize=8, frameon=False)
    fig.suptitle(title or f"{system.name}: basin of attraction", fontsize=10)
    return _finish(fig, path)


def plot_front(
    points: Mapping[str, tuple[float, float]],
    path=None,
    *,
    front: Sequence[str] = (),
    marked: Sequence[str] = (),
    chosen: str | None = None,
    xlabel: str = "F_comp",
    ylabel: str = "F_err",
    title: str | None = None,
):
    """A Pareto front of two costs (lower is better in both), on log axes: every point grey, the front's points
    joined by a staircase, the ``marked`` ones ringed and the ``chosen`` one starred.

    Parameters
    ----------
    points : dict
        Label -> ``(x, y)``; non-positive or non-finite values are left out (log axes).
    path : path-like, optional
        Write a PNG there.
    front : sequence of str
        The labels on the front.
    marked : sequence of str
        Labels to ring (the candidates solved, say).
    chosen : str, optional
        The label to star.

    Returns
    -------
    matplotlib.figure.Figure
    """
    plt = _pyplot()
    shown = {k: v for k, v in points.items() if all(np.isfinite(v)) and min(v) > 0}
    fig, ax = plt.subplots(figsize=(6.0, 4.2))
    if shown:
        xy = np.array(list(shown.values()))
        ax.scatter(xy[:, 0], xy[:, 1], s=14, color="0.6", label="candidates", zorder=2)
    line = sorted((shown[k] for k in front if k in shown), key=lambda v: v[0])
    if line:
        ax.step([v[0] for v in line], [v[1] for v in line], where="post", color="C0", lw=1, label="Pareto front")
    ringed = [shown[k] for k in marked if k in shown]
    if ringed:
        xy = np.array(ringed)
        ax.scatter(xy[:, 0], xy[:, 1], s=70, facecolors="none", edgecolors="C1", lw=1.4, label="solved", zorder=3)
    if chosen in shown:
        ax.scatter(*shown[chosen], s=180, marker="*", color="C3", label="chosen", zorder=4)
    if shown:
        ax.set_xscale("log")
        ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.legend(fontsize=7, loc="best")
    ax.set_title(title or "candidates and the Pareto front", fontsize=10)
    return _finish(fig, path)


def plot_estimates(
    estimates: Mapping[str, Mapping[str, float]],
    measured: Mapping[str, float],
    path=None,
    *,
    chosen: str | None = None,
    correlations: Mapping[str, float | None] | None = None,
    ylabel: str = "measured mean cost",
    title: str | None = None,
):
    """One panel per estimate: each candidate's estimate against its measured figure, the ``chosen`` one starred.

    Parameters
    ----------
    estimates : dict
        Estimate name -> (label -> value). Values that are not finite are drawn at the panel's right edge.
    measured : dict
        Label -> the measured figure (the y axis of every panel).
    path : path-like, optional
        Write a PNG there.
    chosen : str, optional
    correlations : dict, optional
        Estimate name -> rank correlation, shown in the panel's title.

    Returns
    -------
    matplotlib.figure.Figure
    """
    plt = _pyplot()
    names = list(estimates)
    fig, axes = plt.subplots(1, max(1, len(names)), figsize=(3.6 * max(1, len(names)), 3.2), squeeze=False)
    for ax, name in zip(axes.ravel(), names):
        values = {k: v for k, v in estimates[name].items() if k in measured}
        finite = [v for v in values.values() if np.isfinite(v)]
        edge = (max(finite) * 1.5 if finite and max(finite) > 0 else 1.0) if finite else 1.0
        for label, value in values.items():
            x = value if np.isfinite(value) else edge
            style = dict(marker="*", s=160, color="C3", zorder=3) if label == chosen else dict(s=24, color="C0")
            ax.scatter(x, measured[label], **style)
        positive = finite and min(finite) > 0 and max(finite) / min(finite) > 100
        if positive:
            ax.set_xscale("log")
        rho = None if correlations is None else correlations.get(name)
        ax.set_title(f"{name} (Spearman {'-' if rho is None else f'{rho:.2f}'})", fontsize=9)
        ax.set_xlabel(name, fontsize=8)
        ax.set_ylabel(ylabel, fontsize=8)
        ax.tick_params(labelsize=7)
    fig.suptitle(title or "estimates against the measured cost", fontsize=10)
    return _finish(fig, path)


def _layout(roots: Sequence[Node]) -> tuple[dict[int, tuple[float, int]], float]:
    """``{id(node): (x, depth)}`` with leaves spaced one apart and parents centred over their children."""
    pos: dict[int, tuple[float, int]] = {}
    next_x = [0.0]

    def place(node: Node, depth: int) -> float:
        if node.is_leaf:
            x = next_x[0]
            next_x[0] += 1.0
        else:
            xs = [place(c, depth + 1) for c in node.children]
            x = (xs[0] + xs[-1]) / 2
        pos[id(node)] = (x, depth)
        return x

    for root in roots:
        place(root, 1)
    return pos, next_x[0]


def _node_label(system, node: Node) -> str:
    inputs = ", ".join(system.input_names[j] for j in node.inputs)
    states = ", ".join(system.state_names[i] for i in node.states) or "(none)"
    return f"u: {inputs}\nx: {states}"


def _tree_extent(tree: InputTree) -> tuple[float, int]:
    """Width (leaves) and depth (levels below the virtual root) of the drawing."""
    pos, width = _layout(tree.roots)
    return width, max(d for _, d in pos.values())


def _draw_tree_on(ax, system, tree: InputTree, title: str | None) -> None:
    """The drawing of :func:`draw_tree` on the axes ``ax``."""
    pos, width = _layout(tree.roots)
    depth = max(d for _, d in pos.values())
    root_x = (min(x for x, _ in pos.values()) + max(x for x, _ in pos.values())) / 2
    box = dict(boxstyle="round,pad=0.4", fc="#e8f0fe", ec="#3367d6", lw=1.2)

    def edges(node: Node, parent_xy: tuple[float, float]) -> None:
        x, d = pos[id(node)]
        ax.plot([parent_xy[0], x], [parent_xy[1], -d], color="0.4", lw=1.2, zorder=1)
        for child in node.children:
            edges(child, (x, -d))

    for root in tree.roots:
        edges(root, (root_x, 0.0))
    ax.text(
        root_x,
        0.0,
        "root",
        ha="center",
        va="center",
        fontsize=9,
        bbox=dict(boxstyle="round,pad=0.4", fc="0.9", ec="0.3", ls="--"),
        zorder=2,
    )
    for root in tree.roots:
        for node in root.preorder():
            x, d = pos[id(node)]
            ax.text(
                x,
                -d,
                _node_label(system, node),
                ha="center",
                va="center",
                fontsize=8,
                family="monospace",
                bbox=box,
                zorder=2,
            )
    ax.set_xlim(-0.7, width - 0.3)
    ax.set_ylim(-depth - 0.6, 0.6)
    ax.axis("off")
    text = title if title is not None else tree.notation(system)
    ax.set_title(textwrap.fill(text, width=max(60, int(40 * width))), fontsize=8)


def tree_image(system, tree: InputTree, width: int = 640, height: int = 480, title: str | None = None) -> np.ndarray:
    """:func:`draw_tree`'s drawing as an RGB image of a fixed size, for ``render_mode="rgb_array"``.

    Drawn on a bare :class:`matplotlib.figure.Figure` with the Agg canvas, so it never touches pyplot's
    backend or opens a window.

    Returns
    -------
    ndarray of uint8, shape (height, width, 3)
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    dpi = 100
    fig = Figure(figsize=(width / dpi, height / dpi), dpi=dpi)
    canvas = FigureCanvasAgg(fig)
    _draw_tree_on(fig.add_subplot(), system, tree, title)
    fig.tight_layout()
    canvas.draw()
    rgba = np.asarray(canvas.buffer_rgba())
    return np.ascontiguousarray(rgba[:height, :width, :3])


def draw_tree(system, tree: InputTree, path: str | Path, title: str | None = None) -> Path:
    """Draw ``tree`` as a PNG: one box per node (inputs and own states), edges to the parent, the virtual root on top.

    Parameters
    ----------
    system : ControlProblem
        For the names.
    tree : InputTree
    path : path-like
        The PNG to write (its folder is created).
    title : str, optional
        Defaults to the tree's notation.

    Returns
    -------
    pathlib.Path
    """
    plt = _pyplot()
    width, depth = _tree_extent(tree)
    fig, ax = plt.subplots(figsize=(max(4.0, 2.4 * width), 1.0 + 1.5 * (depth + 1)))
    _draw_tree_on(ax, system, tree, title)
    fig.tight_layout()
    path = save_figure(fig, path, dpi=120)
    plt.close(fig)
    return path


def readable_count(value: float, _position=None) -> str:
    """A tick label for a count: ``950``, ``12.5k``, ``3M`` (a matplotlib tick formatter)."""
    for size, suffix in ((1e9, "G"), (1e6, "M"), (1e3, "k")):
        if abs(value) >= size:
            return f"{value / size:.4g}{suffix}"
    return f"{value:.4g}"


def _count_axis(axis) -> None:
    """At most five ticks, labelled :func:`readable_count`, so that large counts never run together."""
    from matplotlib.ticker import FuncFormatter, MaxNLocator

    axis.set_major_locator(MaxNLocator(nbins=5, integer=True, min_n_ticks=2))
    axis.set_major_formatter(FuncFormatter(readable_count))


def plot_learning_curve(
    returns: Sequence[float],
    ends: Sequence[int],
    curve,
    path,
    *,
    title: str | None = None,
    optimum: float | None = None,
) -> Path:
    """Write :func:`learning_curve_figure` to the PNG ``path`` (atomically) and return the path."""
    fig = learning_curve_figure(returns, ends, curve, title=title, optimum=optimum)
    try:
        return save_figure(fig, path)
    finally:
        _pyplot().close(fig)


def learning_curve_figure(
    returns: Sequence[float],
    ends: Sequence[int],
    curve,
    *,
    title: str | None = None,
    optimum: float | None = None,
):
    """A training run's learning curve: episode returns against env steps, and best ``F`` against unique evaluations.

    Both x axes are counts that reach the hundred thousands; their ticks are few and short (``12.5k``).

    Parameters
    ----------
    returns, ends : sequences
        Each finished episode's return and the env step at which it ended.
    curve : sequence
        Best-so-far points with ``evals`` and ``best_fitness`` (a search result's ``curve``).
    title : str, optional
    optimum : float, optional
        A known optimum ``F``, drawn dashed on the right panel.

    Returns
    -------
    matplotlib.figure.Figure
    """
    plt = _pyplot()
    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 3.6))
    returns, ends = np.asarray(returns, dtype=float), np.asarray(ends, dtype=float)
    if len(returns):
        left.plot(ends, returns, ".", ms=2, color="0.6", label="episode")
        window = max(1, len(returns) // 20)
        smooth = np.convolve(returns, np.ones(window) / window, mode="valid")
        left.plot(ends[window - 1 :], smooth, color="C0", lw=1.5, label=f"mean of {window}")
        left.legend(fontsize=7)
    left.set_xlabel("env step")
    left.set_ylabel("episode return = score(final F)")
    points = [(p.evals, p.best_fitness) for p in curve if np.isfinite(p.best_fitness) and p.best_fitness > 0]
    if points:
        x, y = zip(*points)
        right.step(x, y, where="post", color="C1")
        right.set_yscale("log")
    if optimum is not None:
        right.axhline(optimum, color="k", ls="--", lw=0.8, label="optimum", zorder=1)  # beneath the curve
        right.legend(fontsize=7)
    right.set_xlabel("unique evaluations")
    right.set_ylabel("best F seen")
    for ax in (left, right):
        _count_axis(ax.xaxis)
    fig.suptitle(title or "learning curve", fontsize=10)
    fig.tight_layout()
    return fig


def plot_control_learning(
    curves: Mapping[str, Sequence[Mapping[str, float]]],
    references: Mapping[str, Mapping[str, float]],
    path,
    *,
    title: str | None = None,
) -> Path:
    """Learners on a control env: success rate and mean return of evaluations against env steps.

    Parameters
    ----------
    curves : mapping
        Learner name -> its evaluations, each with ``steps``, ``success`` (a fraction) and ``mean_return``.
    references : mapping
        Policy name -> ``success`` and ``mean_return``, drawn as horizontal lines (e.g. the joint LQR).
    path : path-like
        The PNG to write (atomically).
    title : str, optional

    Returns
    -------
    pathlib.Path
    """
    plt = _pyplot()
    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 3.6))
    for k, (name, points) in enumerate(curves.items()):
        if not points:
            continue
        steps = [p["steps"] for p in points]
        left.plot(steps, [100 * p["success"] for p in points], "o-", ms=3, color=f"C{k}", label=name)
        right.plot(steps, [p["mean_return"] for p in points], "o-", ms=3, color=f"C{k}", label=name)
    dashes = ("--", ":", "-.", (0, (5, 1, 1, 1, 1, 1)))
    for k, (name, ref) in enumerate(references.items()):
        style = {"color": f"C{k + len(curves)}", "ls": dashes[k % len(dashes)], "lw": 1.0, "label": name}
        left.axhline(100 * ref["success"], **style)
        right.axhline(ref["mean_return"], **style)
    for ax in (left, right):
        _count_axis(ax.xaxis)
    left.set_xlabel("env steps")
    left.set_ylabel("success (%)")
    left.set_ylim(-3, 103)
    right.set_xlabel("env steps")
    right.set_ylabel("mean return")
    right.set_yscale("symlog", linthresh=100.0)
    left.legend(fontsize=7)
    fig.suptitle(title or "learning curves", fontsize=10)
    fig.tight_layout()
    try:
        return save_figure(fig, path)
    finally:
        plt.close(fig)
