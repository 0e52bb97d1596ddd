"""The LQR value-error estimate, the compute fraction and the fitness of one decomposition (docs/spec.md section 2).

The package has two implementations of the same definitions:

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
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

from ..fileformat import json_number
from ..linalg import care
from ..systems.problem import ControlProblem
from ..tree import InputTree
from .display import err_text, is_exact, short_number

__all__ = [
    "FLOOR_RELATIVE",
    "Estimate",
    "LqrReference",
    "box_moments",
    "combine",
    "decomposed_gain",
    "decomposed_value",
    "err_lqr",
    "estimate",
    "f_comp",
    "fitness",
    "flops_formula",
    "linearise_subtree",
    "node_flops",
    "reference",
]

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
    floor : float or None
        The system's numerical floor ``eps`` the estimate was made with (docs/spec.md section 2), or
        ``None`` where it is not known (a record read back from a file). It only says how the figures
        read (:attr:`exact`, ``str``); it takes no part in comparisons.

    Examples
    --------
    ``str`` is the line a user reads, ``repr`` the dataclass one:

    >>> print(Estimate(0.10179286119479854, 4.2128894721684613e-07, 0.0967833764944794, 4.077376679145087e-08))
    err_lqr = 0.10179, F_comp = 4.2e-7, F = 4.1e-8
    >>> print(Estimate(-5.9e-15, 6.6e-08, 4.5e-13, 3.0e-20, floor=4.5e-13))
    err_lqr = 0 (exact, |err| < floor 4.5e-13), F_comp = 6.6e-8, F = 3e-20
    """

    err_lqr: float
    f_comp: float
    f_err: float
    fitness: float
    floor: float | None = field(default=None, compare=False)

    @property
    def stable(self) -> bool:
        """Whether the decomposed linear closed loop is stable."""
        return math.isfinite(self.err_lqr)

    @property
    def exact(self) -> bool:
        """Whether ``|err_lqr|`` is below the numerical floor: exact up to round-off (False when the floor is unknown)."""
        return is_exact(self.err_lqr, self.floor)

    def __str__(self) -> str:
        finite = self.stable and not self.exact
        err = short_number(self.err_lqr, 5) if finite else err_text(self.err_lqr, self.floor, long=True)
        return f"err_lqr = {err}, F_comp = {short_number(self.f_comp, 2)}, F = {short_number(self.fitness, 2)}"

    def as_dict(self) -> dict:
        """JSON-ready figures; ``err_lqr`` is the string ``"inf"`` when unstable."""
        return {
            "err_lqr": json_number(self.err_lqr) if self.stable else "inf",
            "f_comp": self.f_comp,
            "f_err": self.f_err,
            "fitness": self.fitness,
        }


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


def flops_formula(system: ControlProblem, grid, actions, d):
    """docs/spec.md section 2, step 5: ``M * (G*(MP*2^d + 4d) + G*NA*(1 + 4d + 2^d + 2))``, on scalars or arrays.

    ``grid`` = G (grid points of the sub-problem's states), ``actions`` = NA (action samples of its inputs),
    ``d`` = its number of states; ``M``, ``MP`` are the system's ``max_iter`` and ``max_policy_iter``.
    """
    return system.max_iter * (
        grid * (system.max_policy_iter * 2.0**d + 4 * d) + grid * actions * (1 + 4 * d + 2.0**d + 2)
    )


def node_flops(system: ControlProblem, states: Sequence[int], inputs: Sequence[int]) -> float:
    """Estimated policy-iteration flops of one sub-problem (docs/spec.md section 2, step 5)."""
    grid = float(np.prod(system.num_points[list(states)].astype(float)))
    actions = float(np.prod(system.num_action_samples[list(inputs)].astype(float)))
    return flops_formula(system, grid, actions, len(states))


def reference(system: ControlProblem) -> LqrReference:
    """The undecomposed LQR solution, box moments and numerical floor of ``system``.

    Raises
    ------
    ValueError
        If the dynamics are not finite at ``(goal, u0)`` (the system is broken: no tree can be scored), or
        the undecomposed discounted LQR problem has no stabilising, finite solution.
    """
    A, B = system.jacobians()
    shifted = A - 0.5 * system.lam * np.eye(system.n)
    P, ok = care(shifted, B, system.Q, system.R)
    if not ok:
        raise ValueError(f"system {system.name!r} has no stabilising discounted LQR solution at its goal")
    K = np.linalg.solve(system.R, B.T @ P)
    M = box_moments(system)
    value_mean = float(np.sum(P * M))
    if not (np.all(np.isfinite(P)) and np.all(np.isfinite(K)) and math.isfinite(value_mean)):
        raise ValueError(f"system {system.name!r}: its discounted LQR solution at the goal is not finite")
    joint = node_flops(system, range(system.n), range(system.m))
    for arr in (A, B, P, K, M):
        arr.setflags(write=False)
    return LqrReference(A, B, P, K, M, value_mean, FLOOR_RELATIVE * value_mean, joint)


def combine(err: float, f_comp: float, eps: float) -> Estimate:
    """Fitness ``F = (1 - exp(-max(|err|, eps))) * F_comp``; unstable (``err = inf``) gives ``F = 1``, and so does
    an ``err`` that is NaN (a non-finite estimate never scores)."""
    if not math.isfinite(err):
        return Estimate(math.inf, 1.0, 1.0, 1.0, floor=eps)
    f_err = -math.expm1(-max(abs(err), eps))
    return Estimate(float(err), float(f_comp), f_err, f_err * f_comp, floor=eps)


def f_comp(system: ControlProblem, tree: InputTree, ref: LqrReference | None = None) -> float:
    """The compute fraction of ``tree``: its policy-iteration flops over the undecomposed problem's."""
    ref = ref or reference(system)
    return sum(node_flops(system, node.subtree_states, node.inputs) for node in tree.nodes) / ref.joint_flops


def _check_tree(system: ControlProblem, tree: InputTree) -> None:
    if not isinstance(tree, InputTree):
        raise TypeError(f"expected an InputTree, got {type(tree).__name__}")
    if (tree.n, tree.m) != (system.n, system.m):
        raise ValueError(
            f"tree is for n={tree.n}, m={tree.m} but system {system.name!r} has n={system.n}, m={system.m}"
        )


def linearise_subtree(system: ControlProblem, subtree_inputs: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    """Jacobians at ``(goal, u0_v)``: ``u0`` on ``subtree_inputs`` and 0 on every other input.

    They hold NaN where the dynamics are not finite there: only the trees with such a sub-problem fail
    (they are scored unstable), not the system.
    """
    u = np.zeros(system.m)
    idx = list(subtree_inputs)
    u[idx] = system.u0[idx]
    return system.jacobians(system.goal, u, check_finite=False)


def decomposed_gain(system: ControlProblem, tree: InputTree) -> np.ndarray | None:
    """``K_delta`` (m x n): the sum of the root's sub-tree gains, solved child-first (docs/spec.md section 2, step 2).

    Returns ``None`` when a sub-problem's Riccati equation has no stabilising solution, or its linearisation
    or its gain is not finite.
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
        if not (np.all(np.isfinite(A_t)) and np.all(np.isfinite(B_t)) and np.all(np.isfinite(Q_t))):
            return None
        P, solved = care(A_t, B_t, Q_t, R_t)
        if not solved:
            return None
        K = K.copy()
        K[np.ix_(U, X)] = np.linalg.solve(R_t, B_t.T @ P)
        if not np.all(np.isfinite(K)):
            return None
        totals[id(node)] = K
    return sum(totals[id(r)] for r in tree.roots)


def decomposed_value(system: ControlProblem, K_delta: np.ndarray, ref: LqrReference | None = None) -> np.ndarray | None:
    """``P_delta``: the discounted value matrix of ``u = u0 - K_delta (x - x_d)`` on the linearisation, or ``None`` if
    unstable or not finite."""
    ref = ref or reference(system)
    with np.errstate(invalid="ignore", over="ignore"):  # a non-finite gain is checked on the next line
        A_cl = ref.A - ref.B @ K_delta - 0.5 * system.lam * np.eye(system.n)
    if not np.all(np.isfinite(A_cl)) or np.linalg.eigvals(A_cl).real.max() >= 0:
        return None
    P = scipy.linalg.solve_continuous_lyapunov(A_cl.T, -(system.Q + K_delta.T @ system.R @ K_delta))
    return P if np.all(np.isfinite(P)) else None


def estimate(system: ControlProblem, tree: InputTree, ref: LqrReference | None = None) -> Estimate:
    """Score one tree exactly as docs/spec.md section 2 reads, with one scipy solve per node (the reference).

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
