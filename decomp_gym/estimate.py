"""The LQR value-error estimate, the compute fraction and the fitness of decompositions (SPEC section 2).

Two implementations of the same definitions:

- :func:`estimate` scores one tree the straightforward way, one scipy call per node and per tree.
  It is the reference and the benchmarks' baseline.
- :class:`Evaluator` scores batches: it caches sub-tree LQR solutions, solves the sub-problem Riccati
  equations and the final Lyapunov equations for stacks of trees at once, and holds the fitness cache
  keyed by ``(C, S)`` that every search shares.

The Evaluator computes ``P_delta - P*`` directly as the solution ``E`` of
``A_cl' E + E A_cl + (K - K*)' R (K - K*) = 0``, which follows from subtracting the Riccati equation
of ``P*`` from the Lyapunov equation of ``P_delta``. It is the same quantity, but round-off in the
gains enters squared, so exact decompositions come out exact to far below the numerical floor.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Iterable, Sequence

import numpy as np
import scipy.linalg
from threadpoolctl import threadpool_limits

from .linalg import care, care_batch, lyapunov_batch
from .systems.problem import ControlProblem
from .tree import InputTree

FLOOR_RELATIVE = 1e-12


@dataclass(frozen=True)
class Estimate:
    """Scores of one decomposition.

    Attributes
    ----------
    err_lqr : float
        The LQR value-error estimate; ``inf`` when the decomposition is unstable.
    f_comp : float
        Estimated compute fraction; reported as 1 for unstable decompositions.
    f_err : float
        ``1 - exp(-max(|err|, eps))``, or 1 when unstable.
    fitness : float
        ``F = f_err * f_comp`` in [0, 1]; lower is better.
    """

    err_lqr: float
    f_comp: float
    f_err: float
    fitness: float

    @property
    def stable(self) -> bool:
        """Whether the decomposed linear closed loop is stable."""
        return math.isfinite(self.err_lqr)

    def as_dict(self) -> dict:
        """JSON-ready figures; ``err_lqr`` is the string ``"inf"`` when unstable."""
        return {"err_lqr": self.err_lqr if self.stable else "inf", "f_comp": self.f_comp, "f_err": self.f_err, "fitness": self.fitness}


@dataclass(frozen=True, eq=False)
class LqrReference:
    """The undecomposed LQR problem of a system, and the box moments of the estimate.

    Attributes
    ----------
    A, B : ndarray
        Jacobians at ``(goal, u0)``.
    P, K : ndarray
        Optimal discounted value matrix ``P*`` and gain ``K* = R^-1 B' P*``.
    M : ndarray, shape (n, n)
        ``E[(x - x_d)(x - x_d)']`` for ``x`` uniform in ``state_bounds``.
    value_mean : float
        ``Vbar* = sum(P* * M)``.
    eps : float
        The numerical floor ``1e-12 * Vbar*``.
    joint_flops : float
        Policy-iteration flops of the undecomposed problem.
    """

    A: np.ndarray
    B: np.ndarray
    P: np.ndarray
    K: np.ndarray
    M: np.ndarray
    value_mean: float
    eps: float
    joint_flops: float


def box_moments(system: ControlProblem) -> np.ndarray:
    """Second moments ``M_ij = E[(x_i - xd_i)(x_j - xd_j)]`` of the uniform box ``state_bounds``."""
    a = system.state_bounds[:, 0] - system.goal
    b = system.state_bounds[:, 1] - system.goal
    mean = (b**2 - a**2) / (2 * (b - a))
    M = np.outer(mean, mean)
    np.fill_diagonal(M, (b**3 - a**3) / (3 * (b - a)))
    return M


def node_flops(system: ControlProblem, states: Sequence[int], inputs: Sequence[int]) -> float:
    """Estimated policy-iteration flops of one sub-problem (SPEC section 2, step 5)."""
    d = len(states)
    grid = float(np.prod(system.num_points[list(states)].astype(float)))
    actions = float(np.prod(system.num_action_samples[list(inputs)].astype(float)))
    return system.max_iter * (grid * (system.max_policy_iter * 2.0**d + 4 * d) + grid * actions * (1 + 4 * d + 2.0**d + 2))


def reference(system: ControlProblem) -> LqrReference:
    """The undecomposed LQR solution, box moments and numerical floor of ``system``.

    Raises
    ------
    ValueError
        If the undecomposed discounted LQR problem has no stabilising solution.
    """
    A, B = system.jacobians()
    shifted = A - 0.5 * system.lam * np.eye(system.n)
    P, ok = care(shifted, B, system.Q, system.R)
    if not ok:
        raise ValueError(f"system {system.name!r} has no stabilising discounted LQR solution at its goal")
    K = np.linalg.solve(system.R, B.T @ P)
    M = box_moments(system)
    value_mean = float(np.sum(P * M))
    joint = node_flops(system, range(system.n), range(system.m))
    for arr in (A, B, P, K, M):
        arr.setflags(write=False)
    return LqrReference(A, B, P, K, M, value_mean, FLOOR_RELATIVE * value_mean, joint)


def combine(err: float, f_comp: float, eps: float) -> Estimate:
    """Fitness ``F = (1 - exp(-max(|err|, eps))) * F_comp``; unstable (``err = inf``) gives ``F = 1``."""
    if not math.isfinite(err):
        return Estimate(math.inf, 1.0, 1.0, 1.0)
    f_err = -math.expm1(-max(abs(err), eps))
    return Estimate(float(err), float(f_comp), f_err, f_err * f_comp)


def f_comp(system: ControlProblem, tree: InputTree, ref: LqrReference | None = None) -> float:
    """The compute fraction of ``tree``: its policy-iteration flops over the undecomposed problem's."""
    ref = ref or reference(system)
    return sum(node_flops(system, node.subtree_states, node.inputs) for node in tree.nodes) / ref.joint_flops


def _check_tree(system: ControlProblem, tree: InputTree) -> None:
    if not isinstance(tree, InputTree):
        raise TypeError(f"expected an InputTree, got {type(tree).__name__}")
    if (tree.n, tree.m) != (system.n, system.m):
        raise ValueError(f"tree is for n={tree.n}, m={tree.m} but system {system.name!r} has n={system.n}, m={system.m}")


def linearise_subtree(system: ControlProblem, subtree_inputs: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    """Jacobians at ``(goal, u0_v)``: ``u0`` on ``subtree_inputs`` and 0 on every other input."""
    u = np.zeros(system.m)
    idx = list(subtree_inputs)
    u[idx] = system.u0[idx]
    return system.jacobians(system.goal, u)


def decomposed_gain(system: ControlProblem, tree: InputTree) -> np.ndarray | None:
    """``K_delta`` (m x n): the sum of the root's sub-tree gains, solved child-first (SPEC section 2, step 2).

    Returns ``None`` when a sub-problem's Riccati equation has no stabilising solution.
    """
    _check_tree(system, tree)
    n, m, half = system.n, system.m, 0.5 * system.lam
    totals: dict[int, np.ndarray] = {}
    for node in tree.solve_order:
        K = sum((totals[id(c)] for c in node.children), np.zeros((m, n)))
        A_v, B_v = linearise_subtree(system, node.subtree_inputs)
        X, U = list(node.subtree_states), list(node.inputs)
        A_t = (A_v - B_v @ K)[np.ix_(X, X)] - half * np.eye(len(X))
        Q_t = (system.Q + K.T @ system.R @ K)[np.ix_(X, X)]
        B_t = B_v[np.ix_(X, U)]
        R_t = system.R[np.ix_(U, U)]
        P, solved = care(A_t, B_t, Q_t, R_t)
        if not solved:
            return None
        K = K.copy()
        K[np.ix_(U, X)] = np.linalg.solve(R_t, B_t.T @ P)
        totals[id(node)] = K
    return sum(totals[id(r)] for r in tree.roots)


def decomposed_value(system: ControlProblem, K_delta: np.ndarray, ref: LqrReference | None = None) -> np.ndarray | None:
    """``P_delta``: the discounted value matrix of ``u = u0 - K_delta (x - x_d)`` on the linearisation, or ``None`` if unstable."""
    ref = ref or reference(system)
    A_cl = ref.A - ref.B @ K_delta - 0.5 * system.lam * np.eye(system.n)
    if np.linalg.eigvals(A_cl).real.max() >= 0:
        return None
    return scipy.linalg.solve_continuous_lyapunov(A_cl.T, -(system.Q + K_delta.T @ system.R @ K_delta))


def estimate(system: ControlProblem, tree: InputTree, ref: LqrReference | None = None) -> Estimate:
    """Score one tree exactly as SPEC section 2 reads, with one scipy solve per node (the reference).

    Parameters
    ----------
    system : ControlProblem
    tree : InputTree
        A decomposition of ``system``.
    ref : LqrReference, optional
        Precomputed :func:`reference` of ``system``.
    """
    ref = ref or reference(system)
    K_delta = decomposed_gain(system, tree)
    P_delta = None if K_delta is None else decomposed_value(system, K_delta, ref)
    if P_delta is None:
        return combine(math.inf, 1.0, ref.eps)
    err = float(np.sum((P_delta - ref.P) * ref.M))
    return combine(err, f_comp(system, tree, ref), ref.eps)


def err_lqr(system: ControlProblem, tree: InputTree) -> float:
    """The LQR value-error estimate of one tree (``inf`` when unstable)."""
    return estimate(system, tree).err_lqr


def fitness(system: ControlProblem, tree: InputTree) -> float:
    """The fitness ``F`` of one tree, in [0, 1]; lower is better."""
    return estimate(system, tree).fitness


# ---- the batched Evaluator -----------------------------------------------------------------------

# A sub-tree is identified by (inputs, own-state bitmask, child identities), built bottom-up.
SubtreeId = tuple


@dataclass(eq=False)
class _Job:
    ident: SubtreeId
    inputs: tuple[int, ...]
    states: tuple[int, ...]
    inputs_below: tuple[int, ...]
    children: tuple[SubtreeId, ...]
    height: int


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
    subtree_cache_size: int = 2_000_000
    cache: dict = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        if not isinstance(self.system, ControlProblem):
            raise TypeError(f"Evaluator needs a ControlProblem, got {type(self.system).__name__}")
        self.ref = reference(self.system)
        self._subtrees: dict[SubtreeId, np.ndarray | None] = {}
        self._linear: dict[tuple[int, ...], tuple[np.ndarray, np.ndarray]] = {}
        self._flops: dict[tuple, float] = {}
        self._hits = 0
        self._q_definite = bool(np.linalg.eigvalsh(self.system.Q).min() > 0)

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
        if todo:
            specs = [_tree_spec(t) for t in todo.values()]
            for key, est in zip(todo, self.evaluate_specs(specs)):
                self.cache[key] = est
        return [self.cache[k] for k in keys]

    def evaluate_specs(self, specs: Sequence[Sequence[tuple[tuple[int, ...], tuple[int, ...], int]]]) -> list[Estimate]:
        """Score trees given as node lists ``(inputs, own_states, parent_index)`` (parents listed first or not).

        This is the path of exhaustive search: no :class:`InputTree` objects, no fitness cache.
        """
        with threadpool_limits(1):
            roots_per_tree = self._register(specs)
            errs = self._final_errors(roots_per_tree)
            # A sub-tree holding every input is a whole tree's only branch: never shared, never kept.
            for roots in roots_per_tree:
                if len(roots) == 1:
                    self._subtrees.pop(roots[0], None)
        out = []
        for spec, err in zip(specs, errs):
            fc = self._f_comp(spec) if math.isfinite(err) else 1.0
            out.append(combine(err, fc, self.ref.eps))
        self._trim()
        return out

    def best_known(self, count: int = 10) -> list[tuple[bytes, Estimate]]:
        """The ``count`` best cached trees, by fitness."""
        return sorted(self.cache.items(), key=lambda kv: kv[1].fitness)[:count]

    # -- internals --

    def _trim(self) -> None:
        if len(self._subtrees) > self.subtree_cache_size:
            self._subtrees.clear()

    def _f_comp(self, spec) -> float:
        total = 0.0
        for inputs, states_below in _subtree_states(spec):
            key = (inputs, states_below)
            value = self._flops.get(key)
            if value is None:
                value = node_flops(self.system, states_below, inputs)
                self._flops[key] = value
            total += value
        return total / self.ref.joint_flops

    def _register(self, specs) -> list[list[SubtreeId]]:
        """Solve, in one batched pass, every sub-tree of ``specs`` not cached yet; return each tree's root ids."""
        pending: dict[SubtreeId, _Job] = {}
        roots_per_tree = []
        for spec in specs:
            jobs = _jobs_for(spec)
            for job in jobs:
                if job.ident not in self._subtrees and job.ident not in pending:
                    pending[job.ident] = job
            roots_per_tree.append([jobs[i].ident for i, (_, _, parent) in enumerate(spec) if parent < 0])
        if pending:
            self._solve_jobs(list(pending.values()))
        return roots_per_tree

    def _linearised(self, subtree_inputs: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
        if subtree_inputs not in self._linear:
            self._linear[subtree_inputs] = linearise_subtree(self.system, subtree_inputs)
        return self._linear[subtree_inputs]

    def _solve_jobs(self, jobs: list[_Job]) -> None:
        """Solve jobs level by level (children before parents), batching equal shapes."""
        system, half = self.system, 0.5 * self.system.lam
        n, m = system.n, system.m
        levels: dict[int, list[_Job]] = {}
        for job in jobs:
            levels.setdefault(job.height, []).append(job)
        for height in sorted(levels):
            groups: dict[tuple[int, int], list[tuple[_Job, np.ndarray]]] = {}
            for job in levels[height]:
                if job.ident in self._subtrees:
                    continue
                kids = [self._subtrees[c] for c in job.children]
                if any(k is None for k in kids):
                    self._subtrees[job.ident] = None
                    continue
                K = kids[0] if len(kids) == 1 else sum(kids, np.zeros((m, n)))
                groups.setdefault((len(job.states), len(job.inputs)), []).append((job, K))
            for items in groups.values():
                self._solve_group(items)

    def _solve_group(self, items: list[tuple["_Job", np.ndarray]]) -> None:
        """Assemble and solve the sub-problem CAREs of jobs of equal shape as one stack."""
        system, count = self.system, len(items)
        jobs = [job for job, _ in items]
        K = np.stack([k for _, k in items])
        X = np.array([job.states for job in jobs], dtype=np.intp)
        U = np.array([job.inputs for job in jobs], dtype=np.intp)
        A_v, B_v = self._linearised_stack([job.inputs_below for job in jobs])
        b = np.arange(count)[:, None, None]
        A_full = A_v - B_v @ K
        Q_full = system.Q + np.swapaxes(K, 1, 2) @ system.R @ K
        d = X.shape[1]
        A_t = A_full[b, X[:, :, None], X[:, None, :]] - 0.5 * system.lam * np.eye(d)
        Q_t = Q_full[b, X[:, :, None], X[:, None, :]]
        B_t = B_v[b, X[:, :, None], U[:, None, :]]
        R_t = system.R[U[:, :, None], U[:, None, :]]
        P, ok = care_batch(A_t, B_t, Q_t, R_t)
        gains = np.linalg.solve(R_t, np.swapaxes(B_t, 1, 2) @ np.where(ok[:, None, None], P, 0.0))
        K = K.copy()
        K[b, U[:, :, None], X[:, None, :]] = gains
        for job, good, K_b in zip(jobs, ok, K):
            self._subtrees[job.ident] = K_b if good else None

    def _linearised_stack(self, subtree_inputs: list[tuple[int, ...]]) -> tuple[np.ndarray, np.ndarray]:
        pairs = [self._linearised(s) for s in subtree_inputs]
        return np.stack([p[0] for p in pairs]), np.stack([p[1] for p in pairs])

    def _final_errors(self, roots_per_tree: list[list[SubtreeId]]) -> np.ndarray:
        system, ref = self.system, self.ref
        n = system.n
        errs = np.full(len(roots_per_tree), math.inf)
        gains, rows = [], []
        for t, roots in enumerate(roots_per_tree):
            parts = [self._subtrees.get(r) for r in roots]
            if any(p is None for p in parts):
                continue
            gains.append(sum(parts))
            rows.append(t)
        if not rows:
            return errs
        K = np.stack(gains)
        A_cl = ref.A - ref.B @ K - 0.5 * system.lam * np.eye(n)
        G = K - ref.K
        D = np.swapaxes(G, 1, 2) @ system.R @ G
        E, ok = lyapunov_batch(A_cl, 0.5 * (D + np.swapaxes(D, 1, 2)))
        stable = ok & self._hurwitz(A_cl, E, ok)
        err = np.einsum("bij,ij->b", np.where(stable[:, None, None], E, 0.0), ref.M)
        errs[np.array(rows)[stable]] = err[stable]
        return errs

    def _hurwitz(self, A_cl: np.ndarray, E: np.ndarray, ok: np.ndarray) -> np.ndarray:
        """``A_cl`` is Hurwitz iff ``P* + E`` (the Lyapunov solution for ``Q + K'RK``) is positive definite, when ``Q > 0``."""
        out = np.zeros(len(A_cl), dtype=bool)
        idx = np.flatnonzero(ok)
        if not idx.size:
            return out
        if self._q_definite:
            P = self.ref.P + E[idx]
            try:
                np.linalg.cholesky(P)
                out[idx] = True
            except np.linalg.LinAlgError:
                for b, Pb in zip(idx, P):
                    try:
                        np.linalg.cholesky(Pb)
                        out[b] = True
                    except np.linalg.LinAlgError:
                        pass
            # Cholesky is exact in theory; confirm borderline cases with eigenvalues.
            return out
        out[idx] = np.linalg.eigvals(A_cl[idx]).real.max(axis=1) < 0
        return out


def _tree_spec(tree: InputTree) -> list[tuple[tuple[int, ...], tuple[int, ...], int]]:
    index = {id(node): i for i, node in enumerate(tree.nodes)}
    return [(node.inputs, node.states, index[id(tree.parent(node))] if tree.parent(node) is not None else -1) for node in tree.nodes]


def _children_lists(spec) -> list[list[int]]:
    kids: list[list[int]] = [[] for _ in spec]
    for i, (_, _, parent) in enumerate(spec):
        if parent >= 0:
            kids[parent].append(i)
    return kids


def _subtree_states(spec) -> list[tuple[tuple[int, ...], tuple[int, ...]]]:
    kids = _children_lists(spec)
    below: list[set | None] = [None] * len(spec)

    def states(i: int) -> set:
        if below[i] is None:
            s = set(spec[i][1])
            for c in kids[i]:
                s |= states(c)
            below[i] = s
        return below[i]

    return [(tuple(spec[i][0]), tuple(sorted(states(i)))) for i in range(len(spec))]


def _jobs_for(spec) -> list[_Job]:
    kids = _children_lists(spec)
    jobs: list[_Job | None] = [None] * len(spec)

    def make(i: int) -> _Job:
        if jobs[i] is None:
            child_jobs = [make(c) for c in kids[i]]
            inputs = tuple(spec[i][0])
            own = tuple(spec[i][1])
            states = tuple(sorted(set(own).union(*(c.states for c in child_jobs))))
            below = tuple(sorted(set(inputs).union(*(c.inputs_below for c in child_jobs))))
            child_ids = tuple(sorted(c.ident for c in child_jobs))
            height = 1 + max((c.height for c in child_jobs), default=-1)
            jobs[i] = _Job((inputs, own, child_ids), inputs, states, below, tuple(c.ident for c in child_jobs), height)
        return jobs[i]

    for i in range(len(spec)):
        make(i)
    return jobs  # type: ignore[return-value]

