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
    "draw_tree",
    "plot_basin",
    "plot_control_learning",
    "plot_learning_curve",
    "plot_trajectories",
    "save_figure",
    "tree_image",
]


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
    """Lay ``fig`` out; with a ``path``, write it there and close it. Returns ``fig``."""
    fig.tight_layout()
    if path is not None:
        save_figure(fig, path)
        _pyplot().close(fig)
    return fig


def plot_trajectories(
    trajectories: Mapping[str, Trajectory] | list,
    system: ControlProblem,
    path=None,
    *,
    states=None,
    title: str | None = None,
):
    """State trajectories against time, one panel per state, one line per run (panel (b) of the paper's figures).

    Parameters
    ----------
    trajectories : dict or list
        Label -> :class:`Trajectory` (or a list, labelled by position).
    system : ControlProblem
    path : path-like, optional
        Write a PNG there.
    states : list of int or str, optional
        The states to draw; all by default.

    Returns
    -------
    matplotlib.figure.Figure
    """
    plt = _pyplot()
    if not isinstance(trajectories, Mapping):
        trajectories = {f"run {i}": t for i, t in enumerate(trajectories)}
    chosen = (
        list(range(system.n))
        if states is None
        else [system.state_index(s) if isinstance(s, str) else int(s) for s in states]
    )
    cols = min(4, len(chosen))
    rows = int(np.ceil(len(chosen) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.4 * rows), squeeze=False)
    for ax, i in zip(axes.ravel(), chosen):
        for label, traj in trajectories.items():
            style = "-" if traj.success else "--"
            ax.plot(traj.times, traj.states[:, i], style, label=label, lw=1.2)
        ax.axhline(system.goal[i], color="k", lw=0.6, ls=":")
        ax.set_title(system.state_names[i], fontsize=9)
        ax.set_xlabel("t [s]", fontsize=8)
        ax.tick_params(labelsize=7)
    for ax in axes.ravel()[len(chosen) :]:
        ax.axis("off")
    axes.ravel()[0].legend(fontsize=6, loc="best")
    fig.suptitle(title or f"{system.name}: closed loop (dashed: not settled at the goal)", fontsize=10)
    return _finish(fig, path)


def plot_basin(result: Basin | Mapping[str, Basin], system: ControlProblem, path=None, *, title: str | None = None):
    """Basin maps over 2-D slices (panel (c)): success (filled) or failure over two states, the others at the goal.

    Parameters
    ----------
    result : Basin or dict of Basin
        From :func:`basin_slice`; a dict draws one panel per label.
    path : path-like, optional
        Write a PNG there.

    Returns
    -------
    matplotlib.figure.Figure
    """
    plt = _pyplot()
    results = result if isinstance(result, Mapping) else {"": result}
    fig, axes = plt.subplots(1, len(results), figsize=(3.4 * len(results), 3.2), squeeze=False)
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
            cmap="Greens",
            vmin=0,
            vmax=1.3,
        )
        ax.plot(system.goal[i], system.goal[j], "r+", ms=10)
        ax.set_xlabel(system.state_names[i])
        ax.set_ylabel(system.state_names[j])
        ax.set_title(f"{label} ({100 * res.success_rate:.0f}% succeed)".strip(), fontsize=9)
    fig.suptitle(title or f"{system.name}: basin of attraction", fontsize=10)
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


def plot_learning_curve(
    returns: Sequence[float],
    ends: Sequence[int],
    curve,
    path,
    *,
    title: str | None = None,
    optimum: float | None = None,
) -> Path:
    """A training run's learning curve: episode returns against env steps, and best ``F`` against unique evaluations.

    Parameters
    ----------
    returns, ends : sequences
        Each finished episode's return and the env step at which it ended.
    curve : sequence
        Best-so-far points with ``evals`` and ``best_fitness`` (a search result's ``curve``).
    path : path-like
        The PNG to write (atomically).
    title : str, optional
    optimum : float, optional
        A known optimum ``F``, drawn dashed on the right panel.

    Returns
    -------
    pathlib.Path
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
        right.axhline(optimum, color="k", ls="--", lw=0.8, label="optimum")
        right.legend(fontsize=7)
    right.set_xlabel("unique evaluations")
    right.set_ylabel("best F seen")
    fig.suptitle(title or "learning curve", fontsize=10)
    fig.tight_layout()
    path = save_figure(fig, path)
    plt.close(fig)
    return path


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
    from matplotlib.ticker import EngFormatter

    for ax in (left, right):
        ax.xaxis.set_major_formatter(EngFormatter(sep=""))
    left.set_xlabel("env steps")
    left.set_ylabel("success (%)")
    left.set_ylim(-3, 103)
    right.set_xlabel("env steps")
    right.set_ylabel("mean return")
    right.set_yscale("symlog", linthresh=100.0)
    left.legend(fontsize=7)
    fig.suptitle(title or "learning curves", fontsize=10)
    fig.tight_layout()
    path = save_figure(fig, path)
    plt.close(fig)
    return path
