"""The batched :class:`Evaluator`: scores stacks of decompositions at once, with a sub-tree cache and the
fitness cache keyed by ``(C, S)`` that every search shares (docs/spec.md section 2).

It computes ``P_delta - P*`` directly as the solution ``E`` of
``A_cl' E + E A_cl + (K - K*)' R (K - K*) = 0``, which follows from subtracting the Riccati equation
of ``P*`` from the Lyapunov equation of ``P_delta``. It is the same quantity, but round-off in the
gains enters squared, so exact decompositions come out exact to far below the numerical floor.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np
from threadpoolctl import ThreadpoolController

from .._kernels.lyapunov import value_errors
from ..linalg import RESIDUAL_TOL, care_gain_batch, lyapunov_batch
from ..systems.problem import ControlProblem
from ..tree import InputTree
from .lqr import Estimate, _check_tree, flops_formula, linearise_subtree, reference

__all__ = ["Evaluator", "Shape", "tree_shape"]

# Tiny matrices: BLAS threads only contend (docs/architecture.md, "Threads and BLAS"); a controller made once limits cheaply.
_BLAS = ThreadpoolController()


@dataclass(frozen=True, eq=False)
class Shape:
    """The structure shared by trees that differ only in which node owns which state.

    Groups are listed in any order; ``parents[g]`` is the parent group (``-1``: the virtual root).
    A sub-tree's identity is its canonical structure (each node's inputs and its parent's inputs,
    sorted by inputs) plus the own-state bitmasks of its nodes in that order, so equal sub-trees of
    different trees share one cached solution.
    """

    groups: tuple[tuple[int, ...], ...]
    parents: tuple[int, ...]
    order: tuple[tuple[int, ...], ...]
    structure: tuple[tuple, ...]
    children: tuple[tuple[int, ...], ...]
    below: tuple[tuple[int, ...], ...]
    levels: tuple[tuple[int, ...], ...]
    roots: tuple[int, ...]

    @classmethod
    def of(cls, groups, parents) -> Shape:
        """Derive the sub-tree orders, structures and levels of ``(groups, parents)``."""
        groups = tuple(tuple(g) for g in groups)
        parents = tuple(int(p) for p in parents)
        r = len(groups)
        children = [[] for _ in range(r)]
        for g, p in enumerate(parents):
            if p >= 0:
                children[p].append(g)

        def members(g: int) -> list[int]:
            out = [g]
            for c in children[g]:
                out += members(c)
            return out

        def height(g: int) -> int:
            return 1 + max((height(c) for c in children[g]), default=-1)

        order, structure, below = [], [], []
        for g in range(r):
            sub = sorted(members(g), key=lambda h: groups[h])
            order.append(tuple(sub))
            structure.append(tuple((groups[h], groups[parents[h]] if h != g else ()) for h in sub))
            below.append(tuple(sorted(j for h in sub for j in groups[h])))
        heights = [height(g) for g in range(r)]
        levels = tuple(tuple(g for g in range(r) if heights[g] == h) for h in range(max(heights) + 1))
        return cls(
            groups,
            parents,
            tuple(order),
            tuple(structure),
            tuple(tuple(c) for c in children),
            tuple(below),
            levels,
            tuple(g for g in range(r) if parents[g] < 0),
        )


def tree_shape(tree: InputTree) -> tuple[Shape, tuple[int, ...]]:
    """The :class:`Shape` of ``tree`` and its own-state bitmask per group (groups in preorder)."""
    index = {id(node): i for i, node in enumerate(tree.nodes)}
    groups = tuple(node.inputs for node in tree.nodes)
    parents = tuple(index[id(tree.parent(node))] if tree.parent(node) is not None else -1 for node in tree.nodes)
    masks = tuple(sum(1 << i for i in node.states) for node in tree.nodes)
    return _shape_cached(groups, parents), masks


_SHAPES: dict[tuple, Shape] = {}


def _shape_cached(groups, parents) -> Shape:
    key = (groups, parents)
    shape = _SHAPES.get(key)
    if shape is None:
        shape = _SHAPES[key] = Shape.of(groups, parents)
    return shape


def _unique_rows(rows: np.ndarray, bits: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Distinct rows of a (B, k) array of ``bits``-bit masks: ``(unique, first index, inverse)``."""
    if len(rows) == 1:
        return rows, np.zeros(1, dtype=np.intp), np.zeros(1, dtype=np.intp)
    if bits * rows.shape[1] <= 62:
        packed = (rows << (bits * np.arange(rows.shape[1], dtype=np.int64))).sum(axis=1)
        _, first, inverse = np.unique(packed, return_index=True, return_inverse=True)
        return rows[first], first, inverse.reshape(-1)
    unique, first, inverse = np.unique(rows, axis=0, return_index=True, return_inverse=True)
    return unique, first, inverse.reshape(-1)


@dataclass(frozen=True, eq=False)
class _Job:
    """Distinct sub-trees of one (block, group) waiting for their CARE: table rows, children's gain sum, states."""

    block: int
    group: int
    rows: np.ndarray
    K: np.ndarray
    state_masks: np.ndarray
    keys: list | None

    def subset(self, pick: np.ndarray) -> _Job:
        return _Job(self.block, self.group, self.rows[pick], self.K[pick], self.state_masks[pick], self.keys)


@dataclass(eq=False)
class Evaluator:
    """Batched, caching scorer of decompositions of one system.

    Parameters
    ----------
    system : ControlProblem
    subtree_cache_size : int
        Most sub-tree solutions kept; the cache is cleared when it grows past this.

    Attributes
    ----------
    cache : dict
        Fitness cache ``tree.key() -> Estimate``, the hash table that searches share.
    """

    system: ControlProblem
    subtree_cache_size: int = 1_000_000
    cache: dict = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        if not isinstance(self.system, ControlProblem):
            raise TypeError(f"Evaluator needs a ControlProblem, got {type(self.system).__name__}")
        self.ref = reference(self.system)
        self._rows: dict[tuple, int] = {}
        self._table_K = np.zeros((0, self.system.m, self.system.n))
        self._table_ok = np.zeros(0, dtype=bool)
        self._used = 0
        self._linear: dict[tuple[int, ...], tuple[np.ndarray, np.ndarray]] = {}
        self._hits = 0
        self._q_definite = bool(np.linalg.eigvalsh(self.system.Q).min() > 0)
        n = self.system.n
        bits = (np.arange(1 << n)[:, None] >> np.arange(n)) & 1
        self._mask_points = np.prod(np.where(bits, self.system.num_points.astype(float), 1.0), axis=1)
        self._mask_size = bits.sum(axis=1)

    # -- public API --

    @property
    def unique(self) -> int:
        """Number of distinct decompositions scored so far."""
        return len(self.cache)

    @property
    def hits(self) -> int:
        """Number of look-ups answered from the fitness cache."""
        return self._hits

    def __call__(self, tree: InputTree) -> Estimate:
        """Score one tree (through the cache)."""
        return self.evaluate([tree])[0]

    def evaluate(self, trees: Iterable[InputTree]) -> list[Estimate]:
        """Score a batch of trees; cached trees are not re-scored.

        Returns
        -------
        list of Estimate
            In the order of ``trees``.
        """
        trees = list(trees)
        keys = []
        for tree in trees:
            _check_tree(self.system, tree)
            keys.append(tree.key())
        todo: dict[bytes, InputTree] = {}
        for key, tree in zip(keys, trees):
            if key in self.cache or key in todo:
                self._hits += 1
            else:
                todo[key] = tree
        by_shape: dict[Shape, list[tuple[bytes, tuple[int, ...]]]] = {}
        for key, tree in todo.items():
            shape, masks = tree_shape(tree)
            by_shape.setdefault(shape, []).append((key, masks))
        if by_shape:
            blocks = [(shape, np.array([m for _, m in items], dtype=np.int64)) for shape, items in by_shape.items()]
            scores = self.evaluate_blocks(blocks)
            for items, (fitness, f_err, f_comp, err) in zip(by_shape.values(), scores):
                for (key, _), values in zip(
                    items, zip(err.tolist(), f_comp.tolist(), f_err.tolist(), fitness.tolist())
                ):
                    self.cache[key] = Estimate(*values, floor=self.ref.eps)
        return [self.cache[k] for k in keys]

    def evaluate_block(self, shape: Shape, masks: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Score trees of one :class:`Shape` given their own-state bitmasks (B, r); bypasses the fitness cache.

        Returns
        -------
        fitness, f_err, f_comp, err_lqr : ndarray, shape (B,)
            As in :class:`Estimate` (``err_lqr = inf``, ``F = 1``, ``F_comp = 1`` when unstable).
        """
        return self.evaluate_blocks([(shape, masks)])[0]

    def evaluate_blocks(
        self, blocks: Sequence[tuple[Shape, np.ndarray]]
    ) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
        """Score several shape blocks at once: sub-problems of equal size are solved as one stack across blocks."""
        checked = []
        for shape, masks in blocks:
            masks = np.asarray(masks, dtype=np.int64)
            if masks.ndim != 2 or masks.shape[1] != len(shape.groups):
                raise ValueError(f"masks must have shape (B, {len(shape.groups)}), got {masks.shape}")
            checked.append((shape, masks))
        with _BLAS.limit(limits=1):
            gains = self._subtree_gains(checked)
            sizes = [len(masks) for _, masks in checked]
            err_all = self._final_errors(np.concatenate([K for K, _ in gains]), np.concatenate([ok for _, ok in gains]))
        out = []
        offset = 0
        for (shape, masks), size in zip(checked, sizes):
            err = err_all[offset : offset + size]
            offset += size
            stable = np.isfinite(err)
            f_err = np.where(stable, -np.expm1(-np.maximum(np.abs(np.where(stable, err, 0.0)), self.ref.eps)), 1.0)
            f_comp = np.where(stable, self.f_comp_block(shape, masks), 1.0)
            out.append((f_err * f_comp, f_err, f_comp, err))
        return out

    def best_known(self, count: int = 10) -> list[tuple[bytes, Estimate]]:
        """The ``count`` best cached trees, by fitness."""
        return sorted(self.cache.items(), key=lambda kv: kv[1].fitness)[:count]

    # -- internals --

    def f_comp_block(self, shape: Shape, masks: np.ndarray) -> np.ndarray:
        """``F_comp`` of trees of one shape from their own-state bitmasks (B, r); no LQR solve."""
        system = self.system
        total = np.zeros(len(masks))
        for g, inputs in enumerate(shape.groups):
            below = np.bitwise_or.reduce(masks[:, list(shape.order[g])], axis=1)
            grid = self._mask_points[below]
            d = self._mask_size[below]
            actions = float(np.prod(system.num_action_samples[list(inputs)].astype(float)))
            total += flops_formula(system, grid, actions, d)
        return total / self.ref.joint_flops

    def _subtree_gains(self, blocks: list[tuple[Shape, np.ndarray]]) -> list[tuple[np.ndarray, np.ndarray]]:
        """``K_delta`` per tree of every block, as stacks ``(B, m, n)`` with a flag per tree.

        Sub-trees are handled by their distinct own-state patterns: per block and group the rows of
        the masks of the group's sub-tree are made unique, the gains of every distinct sub-tree are
        looked up in the sub-tree cache or solved, and trees index them. Uncached sub-trees are solved
        level by level (children first) across all blocks, so every CARE of one size in a level is one
        stack. Whole-tree branches are never shared between trees, so they bypass the cache.
        """
        m, n = self.system.m, self.system.n
        everything = tuple(range(m))
        inverse: dict[tuple[int, int], np.ndarray] = {}
        tables: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}
        depth = max(len(shape.levels) for shape, _ in blocks)
        for height in range(depth):
            jobs: dict[tuple[int, int], list[_Job]] = {}
            for k, (shape, masks) in enumerate(blocks):
                if height >= len(shape.levels):
                    continue
                for g in shape.levels[height]:
                    order = list(shape.order[g])
                    unique, first, inverse[(k, g)] = _unique_rows(masks[:, order], n)
                    gains = np.zeros((len(unique), m, n))
                    ok = np.ones(len(unique), dtype=bool)
                    tables[(k, g)] = gains, ok
                    keys = None
                    todo = np.arange(len(unique))
                    if shape.below[g] != everything:
                        keys, todo = self._cached(shape.structure[g], unique, gains, ok)
                    if not todo.size:
                        continue
                    K = np.zeros((todo.size, m, n))
                    for c in shape.children[g]:
                        child_gains, child_ok = tables[(k, c)]
                        rows = inverse[(k, c)][first[todo]]
                        K += child_gains[rows]
                        ok[todo] &= child_ok[rows]
                    state_masks = np.bitwise_or.reduce(unique[todo], axis=1)
                    failed = todo[~ok[todo]]
                    if keys is not None and failed.size:
                        self._store([keys[i] for i in failed.tolist()], gains[failed], ok[failed])
                    live = ok[todo]
                    job = _Job(k, g, todo[live], K[live], state_masks[live], keys)
                    for d in np.unique(self._mask_size[job.state_masks]).tolist():
                        pick = self._mask_size[job.state_masks] == d
                        jobs.setdefault((d, len(shape.groups[g])), []).append(job.subset(pick))
            for (d, _), parts in jobs.items():
                self._solve_group(blocks, d, parts, tables)
        out = []
        for k, (shape, masks) in enumerate(blocks):
            K = np.zeros((len(masks), m, n))
            ok = np.ones(len(masks), dtype=bool)
            for g in shape.roots:
                gains, good = tables[(k, g)]
                K += gains[inverse[(k, g)]]
                ok &= good[inverse[(k, g)]]
            out.append((K, ok))
        return out

    def _cached(
        self, structure: tuple, unique: np.ndarray, gains: np.ndarray, ok: np.ndarray
    ) -> tuple[list, np.ndarray]:
        """Fill ``gains``/``ok`` of the distinct sub-trees found in the cache; return all keys and the misses."""
        raw = unique.tobytes()
        width = unique.shape[1] * unique.itemsize
        keys = [(structure, raw[i * width : (i + 1) * width]) for i in range(len(unique))]
        found = np.array([self._rows.get(key, -1) for key in keys], dtype=np.intp)
        hit = found >= 0
        gains[hit] = self._table_K[found[hit]]
        ok[hit] = self._table_ok[found[hit]]
        return keys, np.flatnonzero(~hit)

    def _store(self, keys: list, gains: np.ndarray, ok: np.ndarray) -> None:
        """Add solved sub-trees to the cache (cleared when it outgrows ``subtree_cache_size``)."""
        if self._used + len(keys) > self.subtree_cache_size:
            self._rows.clear()
            self._used = 0
        # Rows are counted apart from the dict: a key stored twice in one batch takes two rows.
        start = self._used
        need = self._used = start + len(keys)
        if need > len(self._table_K):
            size = max(need, 2 * len(self._table_K), 1024)
            self._table_K = np.concatenate([self._table_K[:start], np.zeros((size - start,) + self._table_K.shape[1:])])
            self._table_ok = np.concatenate([self._table_ok[:start], np.zeros(size - start, dtype=bool)])
        self._table_K[start:need] = gains
        self._table_ok[start:need] = ok
        self._rows.update(zip(keys, range(start, need)))

    def _linearised(self, subtree_inputs: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
        if subtree_inputs not in self._linear:
            self._linear[subtree_inputs] = linearise_subtree(self.system, subtree_inputs)
        return self._linear[subtree_inputs]

    def _solve_group(self, blocks, d: int, parts: list[_Job], tables: dict) -> None:
        """Assemble and solve the sub-problem CAREs of sub-trees with ``d`` states as one stack."""
        system, n = self.system, self.system.n
        K = np.concatenate([job.K for job in parts])
        bits = (K.shape[0], n)
        masks = np.concatenate([job.state_masks for job in parts])
        X = np.flatnonzero(((masks[:, None] >> np.arange(n)) & 1).ravel()).reshape(bits[0], d) % n
        counts = [len(job.rows) for job in parts]
        U = np.repeat(
            np.array([blocks[job.block][0].groups[job.group] for job in parts], dtype=np.intp), counts, axis=0
        )
        linear = [self._linearised(blocks[job.block][0].below[job.group]) for job in parts]
        A_v = np.repeat(np.stack([pair[0] for pair in linear]), counts, axis=0)
        B_v = np.repeat(np.stack([pair[1] for pair in linear]), counts, axis=0)
        b = np.arange(len(K))[:, None, None]
        A_full = A_v - B_v @ K
        Q_full = system.Q + np.swapaxes(K, 1, 2) @ system.R @ K
        A_t = A_full[b, X[:, :, None], X[:, None, :]] - 0.5 * system.lam * np.eye(d)
        Q_t = Q_full[b, X[:, :, None], X[:, None, :]]
        B_t = B_v[b, X[:, :, None], U[:, None, :]]
        R_t = system.R[U[:, :, None], U[:, None, :]]
        # a sub-problem whose linearisation is not finite (f is not at that u0_v) fails like one with no solution
        finite = (
            np.isfinite(A_t).all(axis=(1, 2)) & np.isfinite(B_t).all(axis=(1, 2)) & np.isfinite(Q_t).all(axis=(1, 2))
        )
        gains = np.zeros((len(K),) + B_t.shape[2:] + (d,))
        ok = np.zeros(len(K), dtype=bool)
        if finite.any():
            rows = np.flatnonzero(finite) if not finite.all() else slice(None)
            gains[rows], ok[rows] = care_gain_batch(
                A_t[rows], B_t[rows], Q_t[rows], R_t[rows], slow_pole=0.5 * system.lam
            )
        ok &= np.isfinite(gains).all(axis=(1, 2))
        K[b, U[:, :, None], X[:, None, :]] = np.where(ok[:, None, None], gains, 0.0)
        K[~ok] = 0.0
        offset = 0
        for job in parts:
            size = len(job.rows)
            table_K, table_ok = tables[(job.block, job.group)]
            table_K[job.rows] = K[offset : offset + size]
            table_ok[job.rows] = ok[offset : offset + size]
            if job.keys is not None:
                self._store(
                    [job.keys[i] for i in job.rows.tolist()], K[offset : offset + size], ok[offset : offset + size]
                )
            offset += size

    def _final_errors(self, K: np.ndarray, solved: np.ndarray) -> np.ndarray:
        system, ref = self.system, self.ref
        errs = np.full(len(K), math.inf)
        rows = np.flatnonzero(solved)
        if not rows.size:
            return errs
        K = K[rows]
        A_cl = ref.A - ref.B @ K - 0.5 * system.lam * np.eye(system.n)
        G = K - ref.K
        D = np.swapaxes(G, 1, 2) @ system.R @ G
        D = 0.5 * (D + np.swapaxes(D, 1, 2))
        err = np.zeros(len(K))
        status = np.full(len(K), -1, dtype=np.int64)
        if self._q_definite:
            value_errors(np.ascontiguousarray(A_cl), np.ascontiguousarray(D), ref.P, ref.M, err, status, RESIDUAL_TOL)
        retry = np.flatnonzero(status < 0)
        if retry.size:
            E, ok = lyapunov_batch(A_cl[retry], D[retry])
            stable = ok & self._hurwitz(A_cl[retry], E, ok)
            err[retry] = np.einsum("bij,ij->b", np.where(stable[:, None, None], E, 0.0), ref.M)
            status[retry] = stable
        stable = (status == 1) & np.isfinite(err)  # a non-finite estimate is never a score
        errs[rows[stable]] = err[stable]
        return errs

    def _hurwitz(self, A_cl: np.ndarray, E: np.ndarray, ok: np.ndarray) -> np.ndarray:
        """``A_cl`` is Hurwitz iff ``P* + E`` (the Lyapunov solution for ``Q + K'RK``) is positive definite, when ``Q > 0``."""
        out = np.zeros(len(A_cl), dtype=bool)
        idx = np.flatnonzero(ok)
        if not idx.size:
            return out
        if self._q_definite:
            P = self.ref.P + E[idx]
            out[idx] = np.linalg.eigvalsh(0.5 * (P + np.swapaxes(P, 1, 2)))[:, 0] > 0
        else:
            out[idx] = np.linalg.eigvals(A_cl[idx]).real.max(axis=1) < 0
        return out
