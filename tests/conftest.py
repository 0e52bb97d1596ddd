"""Shared test helpers: the hypothesis strategies of trees, toy ``ControlProblem``s (one to break, linear ones of
any size, two coupled double integrators) and a check that a figure was drawn."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import strategies as st

from decomp_gym.combinatorics import sample_uniform
from decomp_gym.tree import InputTree, Names

#: The biped's names (docs/spec.md section 3), for trees written in the paper's notation.
BIPED = Names(("l_r", "alpha_r", "dx", "dz", "theta", "dtheta"), ("F_r", "F_l", "tau_r", "tau_l"))


@pytest.fixture
def toy_problem():
    """``toy_problem(**over)``: a valid two-state, one-input ``ControlProblem``, its fields replaced by ``over``
    (the constructor's checks raise inside the call)."""
    from decomp_gym.systems import ControlProblem

    def make(**over):
        fields = dict(
            name="toy",
            state_names=("a", "b"),
            input_names=("u",),
            dynamics=lambda x, u: x,
            goal=[0, 0],
            u0=[0],
            Q=np.eye(2),
            R=np.eye(1),
            gamma=0.99,
            dt=0.01,
            limits=[[-1, 1], [-1, 1]],
            state_bounds=[[-1, 1], [-1, 1]],
            lims=[[-1, 1]],
            num_points=[3, 3],
            num_action_samples=[2],
            max_iter=10,
            max_policy_iter=5,
        )
        return ControlProblem(**{**fields, **over})

    return make


@pytest.fixture
def linear_problem():
    """``linear_problem(n, m, name=None)``: the cart-pole's settings on ``x' = -x + (u, u, ...)`` with ``n`` states
    and ``m`` inputs, a cheap system of any size for the size refusals."""
    import dataclasses

    from decomp_gym.systems import get_system

    def make(n: int, m: int, name: str | None = None):
        return dataclasses.replace(
            get_system("cartpole"),
            name=name or f"linear{n}x{m}",
            state_names=tuple(f"x{i}" for i in range(n)),
            input_names=tuple(f"u{j}" for j in range(m)),
            dynamics=lambda x, u: -x + np.concatenate([u] * (n // m) + [u[..., : n % m]], axis=-1),
            goal=np.zeros(n),
            u0=np.zeros(m),
            Q=np.eye(n),
            R=np.eye(m),
            limits=[[-1, 1]] * n,
            state_bounds=[[-0.5, 0.5]] * n,
            lims=[[-1, 1]] * m,
            num_points=[3] * n,
            num_action_samples=[2] * m,
            goal_tolerances={},
            env_id=None,
            env_kwargs={},
            camera=None,
        )

    return make


def double_integrator_matrices(coupling: float) -> tuple[np.ndarray, np.ndarray]:
    """``(A, B)`` of two double integrators ``p'' = a`` and ``q'' = b + coupling * p``, states ``(p, v, q, w)``."""
    A = np.array([[0, 1, 0, 0], [0, 0, 0, 0], [0, 0, 0, 1], [coupling, 0, 0, 0]], dtype=float)
    B = np.array([[0, 0], [1, 0], [0, 0], [0, 1]], dtype=float)
    return A, B


def rk4_linear_map(A: np.ndarray, B: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """RK4's step on ``x' = A x + B u``, the input held over the step, as the exact linear map ``(Ad, Bd)``:
    ``Ad = T4(hA)`` (the Taylor polynomial of exp to degree 4), ``Bd = h S3(hA) B`` (that of ``(exp(z) - 1) / z``
    to degree 3)."""
    M = h * A
    Ad = np.eye(len(A)) + M + M @ M / 2 + M @ M @ M / 6 + M @ M @ M @ M / 24
    Bd = h * (np.eye(len(A)) + M / 2 + M @ M / 6 + M @ M @ M / 24) @ B
    return Ad, Bd


def double_integrators(coupling: float, limit: float = 50.0, dt: float = 1e-2):
    """The linear ``ControlProblem`` of :func:`double_integrator_matrices` (no compiled kernel), inputs ``a, b`` in
    ``+-limit`` (a plain function, not a fixture: module-level helpers of the tests call it)."""
    from decomp_gym.systems import ControlProblem

    A, B = double_integrator_matrices(coupling)
    return ControlProblem(
        name="toy",
        state_names=("p", "v", "q", "w"),
        input_names=("a", "b"),
        dynamics=lambda x, u: x @ A.T + u @ B.T,
        goal=np.zeros(4),
        u0=np.zeros(2),
        Q=np.diag([1.0, 0.1, 1.0, 0.1]),
        R=np.diag([0.01, 0.01]),
        gamma=0.999,
        dt=dt,
        limits=[[-1, 1], [-2, 2], [-1, 1], [-2, 2]],
        state_bounds=[[-0.5, 0.5]] * 4,
        lims=[[-limit, limit]] * 2,
        num_points=[5, 5, 5, 5],
        num_action_samples=[4, 4],
        max_iter=10,
        max_policy_iter=5,
    )


#: Seeds of ``numpy.random.default_rng``.
seeds = st.integers(0, 2**32 - 1)


@st.composite
def trees(draw, max_n: int = 6, max_m: int = 5) -> InputTree:
    """Uniformly sampled decompositions of systems with ``1..max_n`` states and ``2..max_m`` inputs."""
    n = draw(st.integers(1, max_n))
    m = draw(st.integers(2, max_m))
    seed = draw(seeds)
    return sample_uniform(n, m, 1, np.random.default_rng(seed))[0]


def split_trees():
    """Sampled trees and undecomposed systems (the starting points of the splitting MDP)."""
    undecomposed = st.builds(InputTree.undecomposed, st.integers(1, 6), st.integers(1, 5))
    return st.one_of(trees(), undecomposed)


# ---- views of a tree by input groups, straight from the spec's definitions (shared by the moves' tests) ----


def view(tree: InputTree) -> dict[frozenset, tuple[frozenset, frozenset | None]]:
    """Group (its inputs) -> (own states, parent group or None)."""
    parent = {id(child): node for node in tree.nodes for child in node.children}
    return {
        frozenset(node.inputs): (
            frozenset(node.states),
            frozenset(parent[id(node)].inputs) if id(node) in parent else None,
        )
        for node in tree.nodes
    }


def children_of(v: dict, group: frozenset) -> set[frozenset]:
    return {g for g, (_, p) in v.items() if p == group}


def descendants(v: dict, group: frozenset) -> set[frozenset]:
    out, todo = set(), [group]
    while todo:
        g = todo.pop()
        for c in children_of(v, g):
            out.add(c)
            todo.append(c)
    return out


def assert_valid(tree: InputTree) -> None:
    assert isinstance(tree, InputTree)
    assert tree.is_decomposition
    rebuilt = InputTree(tree.n, tree.m, tree.roots)  # runs every rule again
    assert rebuilt == tree
    assert all(leaf.states for leaf in tree.leaves)


def check_drawn_png(path, min_side: int = 100) -> np.ndarray:
    """Read a PNG and fail unless it is a real picture: large enough, and not one flat colour."""
    import matplotlib.image

    path = Path(path)
    assert path.is_file() and path.stat().st_size > 1000, f"{path} is missing or tiny"
    image = matplotlib.image.imread(path)
    assert image.ndim == 3 and min(image.shape[:2]) >= min_side, image.shape
    rgb = image[..., :3].reshape(-1, 3)
    assert rgb.std(axis=0).max() > 0.02, f"{path} is blank (one flat colour)"
    background = np.median(rgb, axis=0)
    drawn = np.mean(np.abs(rgb - background).max(axis=1) > 0.1)
    assert drawn > 0.005, f"{path} has almost nothing drawn on it ({drawn:.2%} of the pixels)"
    return image


def _exhaustive_tables(result) -> tuple:
    """What must be bit-identical between two exhaustive runs: the trees and every figure of the top
    trees and of the Pareto set, and the trees covered and found unstable."""

    def rows(items):
        return [(t.tree, t.estimate.fitness, t.estimate.f_err, t.estimate.f_comp, t.estimate.err_lqr) for t in items]

    return rows(result.top), rows(result.pareto), result.count, result.unstable


@pytest.fixture(scope="session")
def tables():
    """:func:`_exhaustive_tables`, for comparing exhaustive results."""
    return _exhaustive_tables
