"""Counting, enumerating and uniformly sampling input-trees (paper appendices A and C).

A tree is built in three steps: a set partition of the ``m`` inputs into ``r`` groups, a rooted tree
over the groups (the virtual root is vertex ``r``), and a label in ``0..r-1`` for every state such that
every leaf group owns a state. Enumeration and sampling follow these steps.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator
from dataclasses import dataclass
from functools import cache, lru_cache
from math import comb, factorial

import numpy as np

from ._validate import check_int, check_rng, is_int
from .tree import InputTree, Node

__all__ = [
    "TreeBlock",
    "build_tree",
    "count",
    "count_by_groups",
    "count_terms",
    "enumerate_all",
    "enumerate_blocks",
    "leaf_groups",
    "partitions_count",
    "prufer_to_parents",
    "random_labels",
    "random_partition",
    "random_shape",
    "sample_uniform",
    "set_partitions",
    "state_assignments",
    "structures",
    "surjections",
    "tree_shapes",
]


def _check_sizes(n: int, m: int) -> tuple[int, int]:
    if not (is_int(n, integral_float=True) and is_int(m, integral_float=True)) or n < 1 or m < 1:
        raise ValueError(f"n and m must be positive integers, got n={n!r}, m={m!r}")
    return int(n), int(m)


@cache
def surjections(a: int, b: int) -> int:
    """``Delta^a_b``: the number of surjections from an ``a``-set onto a ``b``-set."""
    return sum((-1) ** c * comb(b, c) * (b - c) ** a for c in range(b))


def structures(r: int, k: int) -> int:
    """Rooted trees over ``r`` labelled groups (under the virtual root) with exactly ``k`` leaves."""
    return comb(r, k) * (surjections(r - 1, r - k) + surjections(r - 1, r - k + 1))


def state_assignments(n: int, r: int, k: int) -> int:
    """Labellings of ``n`` states onto ``r`` groups in which each of the ``k`` leaves owns a state.

    The paper's sum ``sum_i C(n, i) Delta^(n-i)_k (r-k)^i`` (``i`` states on inner groups) has ``n``
    terms; by inclusion-exclusion over the leaves left empty it equals ``sum_j (-1)^j C(k, j) (r-j)^n``,
    ``k + 1`` terms, which keeps ``count`` fast for large ``n``.
    """
    return sum((-1) ** j * comb(k, j) * (r - j) ** n for j in range(k + 1))


def partitions_count(m: int, r: int) -> int:
    """Stirling number of the second kind: set partitions of ``m`` inputs into ``r`` groups."""
    return surjections(m, r) // factorial(r)


def count_terms(n: int, m: int) -> dict[tuple[int, int], int]:
    """Trees with ``r`` groups and ``k`` leaves, keyed by ``(r, k)``, for ``r = 2..m``."""
    n, m = _check_sizes(n, m)
    return {
        (r, k): partitions_count(m, r) * structures(r, k) * state_assignments(n, r, k)
        for r in range(2, m + 1)
        for k in range(1, r + 1)
    }


def count_by_groups(n: int, m: int) -> dict[int, int]:
    """Trees with ``r`` groups, keyed by ``r``."""
    out: dict[int, int] = {}
    for (r, _), value in count_terms(n, m).items():
        out[r] = out.get(r, 0) + value
    return out


def count(n: int, m: int) -> int:
    """``N(n, m)``: the number of decompositions of a system with ``n`` states and ``m`` inputs.

    Examples
    --------
    >>> count(10, 4)
    121645676
    """
    return sum(count_terms(n, m).values())


# ---- building blocks -----------------------------------------------------------------------------


def set_partitions(m: int, r: int) -> Iterator[tuple[tuple[int, ...], ...]]:
    """Every partition of ``range(m)`` into ``r`` non-empty groups, each ordered by smallest element."""

    def grow(j: int, blocks: list[list[int]]):
        if j == m:
            if len(blocks) == r:
                yield tuple(tuple(b) for b in blocks)
            return
        if m - j < r - len(blocks):
            return
        for b in blocks:
            b.append(j)
            yield from grow(j + 1, blocks)
            b.pop()
        if len(blocks) < r:
            blocks.append([j])
            yield from grow(j + 1, blocks)
            blocks.pop()

    yield from grow(0, [])


def prufer_to_parents(code: tuple[int, ...], r: int) -> tuple[int, ...]:
    """Decode a Pruefer code over vertices ``0..r`` (vertex ``r`` is the root) into parent indices.

    Returns
    -------
    tuple of int
        ``parent[g]`` for each group ``g < r``; ``-1`` means the virtual root.
    """
    size = r + 1
    if len(code) != size - 2:
        raise ValueError(f"a Pruefer code for {size} vertices has length {size - 2}, got {len(code)}")
    degree = [1] * size
    for v in code:
        degree[v] += 1
    adjacency: list[list[int]] = [[] for _ in range(size)]
    for v in code:
        leaf = min(u for u in range(size) if degree[u] == 1)
        adjacency[leaf].append(v)
        adjacency[v].append(leaf)
        degree[leaf] -= 1
        degree[v] -= 1
    last = [u for u in range(size) if degree[u] == 1]
    adjacency[last[0]].append(last[1])
    adjacency[last[1]].append(last[0])
    parent = [-2] * size
    parent[r] = r
    stack = [r]
    while stack:
        v = stack.pop()
        for u in adjacency[v]:
            if parent[u] == -2:
                parent[u] = v
                stack.append(u)
    return tuple(-1 if parent[g] == r else parent[g] for g in range(r))


@cache
def tree_shapes(r: int) -> tuple[tuple[int, ...], ...]:
    """Every rooted tree over ``r`` labelled groups, as parent tuples (``-1`` = virtual root)."""
    if r == 1:
        return ((-1,),)
    return tuple(prufer_to_parents(code, r) for code in itertools.product(range(r + 1), repeat=r - 1))


def leaf_groups(parents: tuple[int, ...]) -> tuple[int, ...]:
    """Groups that are nobody's parent."""
    inner = set(parents)
    return tuple(g for g in range(len(parents)) if g not in inner)


@lru_cache(maxsize=8)
def _all_labels(n: int, r: int) -> np.ndarray:
    grids = np.indices((r,) * n, dtype=np.uint8).reshape(n, -1).T
    grids.setflags(write=False)
    return grids


def build_tree(n: int, m: int, groups, parents, labels) -> InputTree:
    """Assemble an :class:`InputTree` from groups, parent indices and a state label per state."""
    r = len(groups)
    own = [[] for _ in range(r)]
    for i, g in enumerate(labels):
        own[int(g)].append(i)
    built: list[Node | None] = [None] * r
    children: list[list[int]] = [[] for _ in range(r)]
    for g, p in enumerate(parents):
        if p >= 0:
            children[p].append(g)

    def make(g: int) -> Node:
        if built[g] is None:
            built[g] = Node(groups[g], tuple(own[g]), tuple(make(c) for c in children[g]))
        return built[g]

    return InputTree(n, m, tuple(make(g) for g in range(r) if parents[g] == -1))


# ---- enumeration --------------------------------------------------------------------------------


@dataclass(frozen=True)
class TreeBlock:
    """A block of trees sharing groups and shape, differing in the state labels.

    Attributes
    ----------
    groups : tuple of tuple of int
        The input groups, ordered by smallest input.
    parents : tuple of int
        Parent group of each group; ``-1`` is the virtual root.
    labels : ndarray of uint8, shape (B, n)
        The group owning each state, one row per tree.
    """

    groups: tuple[tuple[int, ...], ...]
    parents: tuple[int, ...]
    labels: np.ndarray


def enumerate_blocks(n: int, m: int, max_block: int = 65536) -> Iterator[TreeBlock]:
    """Stream every decomposition once, in blocks of at most ``max_block`` trees (the fast path).

    Memory stays at ``O(r^n)`` labels per shape, whatever the number of trees.
    """
    n, m = _check_sizes(n, m)
    for r in range(2, m + 1):
        labels_all = _all_labels(n, r)
        for groups in set_partitions(m, r):
            for parents in tree_shapes(r):
                leaves = leaf_groups(parents)
                valid = np.ones(len(labels_all), dtype=bool)
                for leaf in leaves:
                    valid &= (labels_all == leaf).any(axis=1)
                labels = labels_all[valid]
                for start in range(0, len(labels), max_block):
                    yield TreeBlock(groups, parents, labels[start : start + max_block])


def enumerate_all(n: int, m: int) -> Iterator[InputTree]:
    """Every decomposition of an ``(n, m)`` system exactly once, as :class:`InputTree` values, streamed.

    For millions of trees use :func:`enumerate_blocks`, which skips building Python objects.
    """
    for block in enumerate_blocks(n, m):
        for labels in block.labels:
            yield build_tree(n, m, block.groups, block.parents, labels)


# ---- uniform sampling --------------------------------------------------------------------------


def _draw(rng: np.random.Generator, weights: dict) -> object:
    keys = list(weights)
    total = sum(weights.values())
    # Exact integer weights can exceed float precision in sum; the ratio is what matters.
    probs = np.array([weights[k] / total for k in keys], dtype=float)
    return keys[int(rng.choice(len(keys), p=probs / probs.sum()))]


def random_partition(m: int, r: int, rng: np.random.Generator) -> tuple[tuple[int, ...], ...]:
    """A uniformly random partition of ``range(m)`` into ``r`` groups (a uniform surjection, labels forgotten)."""
    while True:
        labels = rng.integers(0, r, size=m)
        if len(np.unique(labels)) == r:
            blocks = [tuple(int(j) for j in np.flatnonzero(labels == g)) for g in range(r)]
            return tuple(sorted(blocks))


def random_shape(r: int, k: int, rng: np.random.Generator) -> tuple[int, ...]:
    """A uniformly random rooted tree over ``r`` groups with ``k`` leaves, from a Pruefer code.

    The code has length ``r - 1`` over ``0..r`` (``r`` = root) with exactly ``r - k`` distinct non-root entries.
    """
    if not 1 <= k <= r:
        raise ValueError(f"k must lie in 1..r={r}, got {k}")
    if r == 1:
        return (-1,)
    inner = rng.choice(r, size=r - k, replace=False)
    alphabet = np.append(inner, r)
    while True:
        code = rng.choice(alphabet, size=r - 1)
        if set(inner.tolist()) <= set(code.tolist()):
            return prufer_to_parents(tuple(int(c) for c in code), r)


def random_labels(n: int, r: int, leaves: tuple[int, ...], rng: np.random.Generator) -> np.ndarray:
    """Uniform state labels in ``0..r-1``, re-drawn until every leaf owns a state."""
    while True:
        labels = rng.integers(0, r, size=n)
        if all((labels == leaf).any() for leaf in leaves):
            return labels


@dataclass(frozen=True)
class _SamplerTables:
    """Probability arrays of :func:`sample_uniform` for one ``(n, m)``, computed once.

    ``shapes[(r, k)]`` holds every parent tuple with ``k`` leaves, shape ``(S, r)``, for ``r <= _SHAPE_TABLE_MAX_R``.
    """

    r_values: np.ndarray
    r_cdf: np.ndarray
    k_values: dict[int, np.ndarray]
    k_cdf: dict[int, np.ndarray]
    shapes: dict[tuple[int, int], np.ndarray]


_SHAPE_TABLE_MAX_R = 5


def _cdf(weights: list[int]) -> np.ndarray:
    total = sum(weights)
    # Exact integers can exceed float range in a sum; the ratios are what matter.
    cdf = np.cumsum([w / total for w in weights])
    cdf[-1] = 1.0
    return cdf


@lru_cache(maxsize=64)
def _sampler_tables(n: int, m: int) -> _SamplerTables:
    terms = count_terms(n, m)
    by_r = count_by_groups(n, m)
    r_values = [r for r in sorted(by_r) if by_r[r] > 0]
    k_values, k_cdf, shapes = {}, {}, {}
    for r in r_values:
        ks = [k for k in range(1, r + 1) if terms[(r, k)] > 0]
        k_values[r] = np.array(ks)
        k_cdf[r] = _cdf([terms[(r, k)] for k in ks])
        if r <= _SHAPE_TABLE_MAX_R:
            for k in ks:
                rows = [p for p in tree_shapes(r) if len(leaf_groups(p)) == k]
                shapes[(r, k)] = np.array(rows, dtype=np.int64).reshape(len(rows), r)
    return _SamplerTables(np.array(r_values), _cdf([by_r[r] for r in r_values]), k_values, k_cdf, shapes)


def _draw_index(rng: np.random.Generator, cdf: np.ndarray, size: int) -> np.ndarray:
    return np.minimum(np.searchsorted(cdf, rng.random(size), side="right"), len(cdf) - 1)


def _covering_labels(num: int, r: int, required: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Rows of ``num`` uniform labels in ``0..r-1``, each row re-drawn until it hits every label marked in ``required``.

    ``required`` is a boolean array of shape ``(B, r)``; the result has shape ``(B, num)``.
    """
    count_rows = required.shape[0]
    labels = np.empty((count_rows, num), dtype=np.int64)
    todo = np.arange(count_rows)
    while todo.size:
        draw = rng.integers(0, r, size=(todo.size, num))
        hit = np.zeros((todo.size, r), dtype=bool)
        hit[np.arange(todo.size)[:, None], draw] = True
        ok = (hit | ~required[todo]).all(axis=1)
        labels[todo[ok]] = draw[ok]
        todo = todo[~ok]
    return labels


def sample_uniform(n: int, m: int, size: int, rng: np.random.Generator) -> list[InputTree]:
    """Draw ``size`` decompositions uniformly at random (appendix C).

    The draws follow docs/spec.md section 1 and are vectorised over the batch: ``r`` proportional to its count,
    a uniform set partition (a uniform surjection, re-drawn until onto), ``k`` proportional to its
    count, a uniform shape with ``k`` leaves (a uniform Pruefer code with exactly ``r - k`` distinct
    non-root entries; for ``r <= 5`` drawn from the table of all such shapes, which is the same
    distribution), and uniform state labels re-drawn until every leaf owns a state.

    Parameters
    ----------
    n, m : int
        Numbers of states and inputs.
    size : int
        Number of trees (duplicates possible).
    rng : numpy.random.Generator
        The source of every random draw.

    Returns
    -------
    list of InputTree
        ``size`` independent uniform draws; the same seed gives the same list.
    """
    n, m = _check_sizes(n, m)
    check_rng(rng)
    if m < 2:
        raise ValueError(f"a system with m={m} input has no decomposition; it needs at least two inputs")
    size = check_int("size", size, minimum=0, integral_float=True)
    tables = _sampler_tables(n, m)
    rs = tables.r_values[_draw_index(rng, tables.r_cdf, size)]
    out: list[InputTree | None] = [None] * size
    for r in np.unique(rs).tolist():
        rows = np.flatnonzero(rs == r)
        count_rows = rows.size
        partition = _covering_labels(m, r, np.ones((count_rows, r), dtype=bool), rng)
        ks = tables.k_values[r][_draw_index(rng, tables.k_cdf[r], count_rows)]
        parents = np.empty((count_rows, r), dtype=np.int64)
        for k in np.unique(ks).tolist():
            sel = np.flatnonzero(ks == k)
            table = tables.shapes.get((r, k))
            if table is not None:
                parents[sel] = table[rng.integers(0, len(table), size=sel.size)]
            else:
                for b in sel:
                    parents[b] = random_shape(r, k, rng)
        is_leaf = np.ones((count_rows, r), dtype=bool)
        inner = parents >= 0
        is_leaf[np.nonzero(inner)[0], parents[inner]] = False
        labels = _covering_labels(n, r, is_leaf, rng)
        for b, i in enumerate(rows.tolist()):
            blocks: list[list[int]] = [[] for _ in range(r)]
            for j, g in enumerate(partition[b].tolist()):
                blocks[g].append(j)
            out[i] = build_tree(n, m, sorted(tuple(block) for block in blocks), parents[b].tolist(), labels[b].tolist())
    return out  # type: ignore[return-value]
