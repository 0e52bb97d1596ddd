"""Policies and success criteria of the closed loop: the joint LQR policy and the per-robot goal tolerances.

A run succeeds when it stayed inside ``limits`` and its final state is within the goal tolerance,
``|x_T - x_d| <= tol`` for every state. :data:`GOAL_TOLERANCES` holds the per-robot tolerances;
:func:`goal_tolerance` resolves them and takes overrides.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Mapping

import numpy as np

from ..systems.problem import ControlProblem

__all__ = ["DEFAULT_TOLERANCE", "GOAL_TOLERANCES", "SECONDS", "LinearPolicy", "Policy", "goal_tolerance", "lqr_policy"]

Policy = Callable[[np.ndarray], np.ndarray]

#: Default episode length in seconds (SPEC section 6).
SECONDS = 4.0

#: Per-robot goal tolerances by state name; a state missing here uses ``DEFAULT_TOLERANCE``.
#: Angles and positions within about 0.1 (rad or m), rates within 0.2-0.3: a run inside them has
#: settled near the goal after 4 s. The biped's task is balance: a decomposed policy may come to
#: rest in a stance a few centimetres off the goal (its sub-policies balance each other there), so
#: its leg length and angle get 0.05 m and 0.1 rad.
GOAL_TOLERANCES: dict[str, dict[str, float]] = {
    "cartpole": {"x": 0.15, "dx": 0.3, "theta": 0.1, "dtheta": 0.3},
    "biped": {"l_r": 0.05, "alpha_r": 0.1, "dx": 0.1, "dz": 0.1, "theta": 0.1, "dtheta": 0.2},
    "manipulator": {"theta_1": 0.1, "theta_2": 0.1, "theta_3": 0.1, "theta_4": 0.1, "dtheta_1": 0.3, "dtheta_2": 0.3, "dtheta_3": 0.3, "dtheta_4": 0.3},
    "manipulator2": {"theta_1": 0.1, "theta_2": 0.1, "dtheta_1": 0.3, "dtheta_2": 0.3},
    "manipulator3": {"theta_1": 0.1, "theta_2": 0.1, "theta_3": 0.1, "dtheta_1": 0.3, "dtheta_2": 0.3, "dtheta_3": 0.3},
    "quadcopter": {"z": 0.1, "phi": 0.1, "theta": 0.1, "psi": 0.1, "dx": 0.2, "dy": 0.2, "dz": 0.2, "dphi": 0.3, "dtheta": 0.3, "dpsi": 0.3},
}
GOAL_TOLERANCES["manipulator4"] = GOAL_TOLERANCES["manipulator"]

#: Tolerance fraction of the ``limits`` width for systems not in :data:`GOAL_TOLERANCES`.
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
    known = GOAL_TOLERANCES.get(system.name, {})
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
                raise ValueError(f"tolerance must have {system.n} entries (one per state of {system.name}), got {arr.size}")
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
