"""Planar n-link arm of uniform rods with relative joint angles (docs/spec.md section 3).

Only the 4-link arm has numbers in the spec. The 2- and 3-link presets take the first ``n`` entries of
every per-link list of the 4-link preset (masses, lengths, the diagonals of ``Q`` and ``R``,
``lims``, boxes, ``num_points`` and ``num_action_samples``), so they are the base of the 4-link arm.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .._validate import is_int
from .arm_kernel import arm_rates
from .problem import ControlProblem

__all__ = ["ArmDynamics", "GRAVITY", "LENGTHS", "MASSES", "manipulator", "manipulator_dynamics", "manipulator_terms"]

MASSES = (5.4, 1.8, 0.6, 0.2)
LENGTHS = (0.2, 0.5, 0.25, 0.125)
GRAVITY = 9.81
_R_DIAG = (0.002, 0.004, 0.024, 0.144)
_TORQUE_LIMITS = (24.0, 15.0, 7.5, 1.0)
_ACTION_SAMPLES = (12, 8, 3, 2)
_N_LINKS = (2, 3, 4)


def _chain_constants(masses, lengths) -> tuple[np.ndarray, np.ndarray]:
    """Constants of the chain in absolute link angles.

    Returns ``H`` (n x n) with the kinetic energy ``T = 1/2 sum_ab H_ab cos(q_a - q_b) dq_a dq_b`` and
    ``w`` (n,) with the potential energy ``V = g sum_a w_a sin(q_a)``.
    """
    m = np.asarray(masses, dtype=float)
    l = np.asarray(lengths, dtype=float)  # noqa: E741
    n = m.size
    # r[j, a]: lever of link a's angle on the COM of link j (l_a above it, l_a/2 for itself).
    r = np.where(np.arange(n)[None, :] < np.arange(n)[:, None], l[None, :], 0.0) + np.diag(l / 2)
    H = np.einsum("j,ja,jb->ab", m, r, r) + np.diag(m * l**2 / 12)
    return H, m @ r


def manipulator_terms(theta, dtheta, masses, lengths, g: float = GRAVITY):
    """Lagrangian terms ``M(theta)``, ``C(theta, dtheta) dtheta`` and ``N(theta)`` of the arm.

    Parameters
    ----------
    theta, dtheta : array, shape (..., n)
        Relative joint angles (all zero hangs down) and their rates. Complex input is allowed.
    masses, lengths : sequence of float, length n
        Link masses and lengths (uniform rods).
    g : float
        Gravity.

    Returns
    -------
    M : ndarray, shape (..., n, n)
        Mass matrix.
    c : ndarray, shape (..., n)
        Coriolis and centrifugal terms ``C(theta, dtheta) dtheta``.
    N : ndarray, shape (..., n)
        Gravity terms ``dV/dtheta``.
    """
    H, w = _chain_constants(masses, lengths)
    n = w.size
    S = np.tril(np.ones((n, n)))  # q = S theta - pi/2
    q = np.cumsum(theta, axis=-1) - np.pi / 2
    dq = np.cumsum(dtheta, axis=-1)
    diff = q[..., :, None] - q[..., None, :]
    M_abs = H * np.cos(diff)
    c_abs = np.einsum("...ab,...b->...a", H * np.sin(diff), dq * dq)
    N_abs = g * w * np.cos(q)
    # Euler-Lagrange in theta: S' (M_abs S ddtheta + c_abs + N_abs) = tau.
    M = S.T @ M_abs @ S
    return M, c_abs @ S, N_abs @ S


def manipulator_dynamics(x, u, masses, lengths, g: float) -> np.ndarray:
    """State derivative ``(dtheta, M^-1 (tau - C dtheta - N))`` for batches ``x (..., 2n)``, ``u (..., n)``.

    The reference implementation in plain numpy (``np.linalg.solve`` on :func:`manipulator_terms`);
    it takes complex input. :class:`ArmDynamics` is the fast one.
    """
    x = np.asarray(x)
    u = np.asarray(u)
    n = len(masses)
    theta, dtheta = x[..., :n], x[..., n:]
    M, c, N = manipulator_terms(theta, dtheta, masses, lengths, g)
    rhs = u - c - N
    shape = np.broadcast_shapes(M.shape[:-2], rhs.shape[:-1])
    M = np.broadcast_to(M, shape + (n, n))
    rhs = np.broadcast_to(rhs, shape + (n,))
    ddtheta = np.linalg.solve(M, rhs[..., None])[..., 0]
    dtheta = np.broadcast_to(dtheta, shape + (n,))
    return np.concatenate([dtheta, ddtheta], axis=-1)


@dataclass(frozen=True, eq=False)
class ArmDynamics:
    """``f(x, u)`` of the arm: the compiled kernel on real input, :func:`manipulator_dynamics` on complex.

    Parameters
    ----------
    masses, lengths : tuple of float
        Per link, base first.
    g : float
        Gravity.
    """

    masses: tuple[float, ...]
    lengths: tuple[float, ...]
    g: float = GRAVITY
    H: np.ndarray = field(init=False, repr=False)
    w: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "masses", tuple(float(m) for m in self.masses))
        object.__setattr__(self, "lengths", tuple(float(v) for v in self.lengths))
        H, w = _chain_constants(self.masses, self.lengths)
        object.__setattr__(self, "H", H)
        object.__setattr__(self, "w", w)

    def __call__(self, x, u) -> np.ndarray:
        """State derivatives for batches ``x (..., 2n)`` and ``u (..., n)`` (broadcast against each other)."""
        x = np.asarray(x)
        u = np.asarray(u)
        if np.iscomplexobj(x) or np.iscomplexobj(u):
            return manipulator_dynamics(x, u, self.masses, self.lengths, self.g)
        n = len(self.masses)
        shape = np.broadcast_shapes(x.shape[:-1], u.shape[:-1])
        xt = _samples_last(x, shape, 2 * n)
        ut = _samples_last(u, shape, n)
        out = np.empty((2 * n, xt.shape[1]))
        arm_rates(xt, ut, self.H, self.w, self.g, out)
        return out.T.reshape(shape + (2 * n,))

    def compiled(self) -> tuple[str, np.ndarray]:
        """``("arm", params)``: the name of the compiled kernel and ``[H.ravel(), w, g]``, for the fused
        closed-loop runner (:mod:`decomp_gym.closedloop.linear`)."""
        return "arm", np.concatenate([self.H.ravel(), self.w, [self.g]])


def _samples_last(a: np.ndarray, shape: tuple[int, ...], width: int) -> np.ndarray:
    """``a`` broadcast to ``shape + (width,)`` as a C-contiguous float64 ``(width, N)`` array.

    No copy when ``a`` is already the transpose of such an array (the layout the DP's RK4 uses).
    """
    if a.shape != shape + (width,):
        a = np.broadcast_to(a, shape + (width,))
    # writable too: numba compiles read-only arrays (views of broadcasts, frozen goals) separately
    return np.require(a.reshape(-1, width).T, dtype=np.float64, requirements=["C", "W"])


def manipulator(n_links: int = 4) -> ControlProblem:
    """The planar arm with ``n_links`` links (2, 3 or 4), upright goal.

    Parameters
    ----------
    n_links : int
        Number of links. 4 is the paper's arm (name ``"manipulator"``); 2 and 3 take the first
        links of it and every per-link number of its preset (names ``"manipulator2"``, ``"manipulator3"``).

    Returns
    -------
    ControlProblem
        States ``theta_1..theta_n, dtheta_1..dtheta_n``; inputs ``tau_1..tau_n``.
        ``parameters`` holds ``m`` and ``l`` (per link), ``g`` and ``n_links``.

    Raises
    ------
    ValueError
        If ``n_links`` is not 2, 3 or 4.
    """
    if not is_int(n_links, integral_float=True) or n_links not in _N_LINKS:
        raise ValueError(f"n_links must be one of {list(_N_LINKS)}, got {n_links!r}")
    n = int(n_links)
    masses, lengths = MASSES[:n], LENGTHS[:n]
    third, half = np.pi / 3, np.pi / 2
    return ControlProblem(
        name="manipulator" if n == 4 else f"manipulator{n}",
        state_names=tuple(f"theta_{i + 1}" for i in range(n)) + tuple(f"dtheta_{i + 1}" for i in range(n)),
        input_names=tuple(f"tau_{i + 1}" for i in range(n)),
        dynamics=ArmDynamics(masses, lengths, GRAVITY),
        goal=[np.pi] + [0.0] * (2 * n - 1),
        u0=np.zeros(n),
        Q=np.diag([4.0] * n + [0.1] * n),
        R=np.diag(_R_DIAG[:n]),
        gamma=0.997,
        dt=1e-3,
        limits=[[half, 3 * half]] + [[-half, half]] * (n - 1) + [[-1.5, 1.5]] * n,
        state_bounds=[[np.pi - third, np.pi + third]] + [[-third, third]] * (n - 1) + [[-0.5, 0.5]] * n,
        lims=[[-t, t] for t in _TORQUE_LIMITS[:n]],
        num_points=[17] * n + [13] * n,
        num_action_samples=_ACTION_SAMPLES[:n],
        max_iter=2000,
        max_policy_iter=100,
        gtol=1e-5,
        parameters={"m": masses, "l": lengths, "g": GRAVITY, "n_links": n},
        goal_tolerances={**{f"theta_{i + 1}": 0.1 for i in range(n)}, **{f"dtheta_{i + 1}": 0.3 for i in range(n)}},
        env_id="PolicyDecomp-Manipulator-v0",
        # the closed loop at the spec's dt (the env's RL default is coarser)
        env_kwargs={"control_period": 1e-3, **({} if n == 4 else {"n_links": n})},
    )
