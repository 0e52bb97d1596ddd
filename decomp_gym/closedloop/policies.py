"""Policies and success criteria of the closed loop: the joint LQR policy and the per-robot goal tolerances.

A run succeeds when it stayed inside ``limits`` and its final state is within the goal tolerance,
``|x_T - x_d| <= tol`` for every state. Each system carries its tolerances
(``ControlProblem.goal_tolerances``); :func:`goal_tolerance` resolves them and takes overrides.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np

from ..systems.problem import ControlProblem

__all__ = ["DEFAULT_TOLERANCE", "SECONDS", "LinearPolicy", "Policy", "goal_tolerance", "lqr_policy"]

Policy = Callable[[np.ndarray], np.ndarray]

#: Default episode length in seconds (docs/spec.md section 6).
SECONDS = 4.0

#: Tolerance fraction of the ``limits`` width for states missing in ``ControlProblem.goal_tolerances``.
DEFAULT_TOLERANCE = 0.05


def goal_tolerance(system: ControlProblem, overrides: Mapping[str, float] | np.ndarray | None = None) -> np.ndarray:
    """Per-state goal tolerance of ``system``, shape ``(n,)``.

    Parameters
    ----------
    system : ControlProblem
    overrides : dict or array, optional
        By state name (changing only those), or a full array of ``n`` tolerances.

    Raises
    ------
    ValueError
        On an unknown state name, a wrong length, or a tolerance that is not positive.
    """
    width = system.limits[:, 1] - system.limits[:, 0]
    known = system.goal_tolerances
    tol = np.array([known.get(name, DEFAULT_TOLERANCE * w) for name, w in zip(system.state_names, width)], dtype=float)
    if overrides is not None:
        if isinstance(overrides, Mapping):
            for name, value in overrides.items():
                tol[system.state_index(name)] = float(value)
        else:
            arr = np.asarray(overrides, dtype=float).reshape(-1)
            if arr.size == 1:
                arr = np.full(system.n, arr[0])
            if arr.shape != (system.n,):
                raise ValueError(
                    f"tolerance must have {system.n} entries (one per state of {system.name}), got {arr.size}"
                )
            tol = arr
    if np.any(~(tol > 0)):
        raise ValueError(f"goal tolerances must be positive, got {tol.tolist()}")
    return tol


# ---- policies --------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class LinearPolicy:
    """``u = u0 - K (x - x_d)``, clipped to ``lims``.

    Attributes
    ----------
    K : ndarray, shape (m, n)
    goal : ndarray, shape (n,)
    u0 : ndarray, shape (m,)
    lims : ndarray, shape (m, 2)
    """

    K: np.ndarray
    goal: np.ndarray
    u0: np.ndarray
    lims: np.ndarray

    def __call__(self, x) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        u = self.u0 - (x - self.goal) @ self.K.T
        return np.clip(u, self.lims[:, 0], self.lims[:, 1])


def lqr_policy(system: ControlProblem) -> LinearPolicy:
    """The joint discounted LQR policy at the goal.

    ``K = R^-1 B' P`` with ``P`` from the CARE of ``(A - lambda/2 I, B, Q, R)``, where ``A, B`` are the
    Jacobians at ``(x_d, u0)`` and ``lambda = (1 - gamma) / dt``.
    """
    from scipy.linalg import solve_continuous_are

    A, B = system.jacobians()
    P = solve_continuous_are(A - 0.5 * system.lam * np.eye(system.n), B, system.Q, system.R)
    K = np.linalg.solve(system.R, B.T @ P)
    return LinearPolicy(K, system.goal.copy(), system.u0.copy(), system.lims.copy())
