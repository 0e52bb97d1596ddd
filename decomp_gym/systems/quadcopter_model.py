"""Quadcopter: a rigid body with ZYX Euler angles; horizontal position is not a state (docs/spec.md section 3)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .problem import ControlProblem
from .quadcopter_kernel import quadcopter_rates

__all__ = [
    "INPUT_NAMES",
    "PARAMETERS",
    "STATE_NAMES",
    "euler_rate_matrix",
    "euler_rate_matrix_dot",
    "quadcopter",
    "quadcopter_dynamics",
    "QuadcopterDynamics",
]

#: Mass, principal inertia (diagonal), arm length, rotor moment factor, gravity.
PARAMETERS = {"m": 0.5, "I": (4.86e-3, 4.86e-3, 8.8e-3), "l": 0.225, "k_M": 0.0382550336, "g": 9.81}

STATE_NAMES = ("z", "phi", "theta", "psi", "dx", "dy", "dz", "dphi", "dtheta", "dpsi")
INPUT_NAMES = ("T", "F_phi", "F_theta", "F_psi")


def euler_rate_matrix(phi, theta):
    """``W(phi, theta)`` with body rates ``omega = W deta``, shape ``(..., 3, 3)``."""
    phi, theta = np.broadcast_arrays(phi, theta)
    sp, cp, st, ct = np.sin(phi), np.cos(phi), np.sin(theta), np.cos(theta)
    one, zero = np.ones_like(sp), np.zeros_like(sp)
    return np.stack(
        [np.stack([one, zero, -st], -1), np.stack([zero, cp, sp * ct], -1), np.stack([zero, -sp, cp * ct], -1)], -2
    )


def euler_rate_matrix_dot(phi, theta, dphi, dtheta):
    """Exact time derivative ``dW/dt`` of :func:`euler_rate_matrix`, shape ``(..., 3, 3)``."""
    phi, theta, dphi, dtheta = np.broadcast_arrays(phi, theta, dphi, dtheta)
    sp, cp, st, ct = np.sin(phi), np.cos(phi), np.sin(theta), np.cos(theta)
    zero = np.zeros_like(sp * dphi)
    return np.stack(
        [
            np.stack([zero, zero, -ct * dtheta], -1),
            np.stack([zero, -sp * dphi, cp * ct * dphi - sp * st * dtheta], -1),
            np.stack([zero, -cp * dphi, -sp * ct * dphi - cp * st * dtheta], -1),
        ],
        -2,
    )


def quadcopter_dynamics(x, u, m: float, I, l: float, k_M: float, g: float) -> np.ndarray:  # noqa: E741
    """State derivative of the quadcopter for batches ``x (..., 10)``, ``u (..., 4)``."""
    x = np.asarray(x)
    u = np.asarray(u)
    phi, theta, psi = x[..., 1], x[..., 2], x[..., 3]
    deta = x[..., 7:10]
    T, F_phi, F_theta, F_psi = (u[..., i] for i in range(4))
    sp, cp, st, ct = np.sin(phi), np.cos(phi), np.sin(theta), np.cos(theta)
    ss, cs = np.sin(psi), np.cos(psi)
    # (T/m) R e_z - g e_z, with R e_z the third column of Rz(psi) Ry(theta) Rx(phi).
    a = T / m
    ddx = a * (cs * st * cp + ss * sp)
    ddy = a * (ss * st * cp - cs * sp)
    ddz = a * (ct * cp) - g
    W = euler_rate_matrix(phi, theta)
    dW = euler_rate_matrix_dot(phi, theta, deta[..., 0], deta[..., 1])
    omega = np.einsum("...ij,...j->...i", W, deta)
    inertia = np.asarray(I, dtype=float)
    tau = np.stack(np.broadcast_arrays(l * F_phi, l * F_theta, k_M * F_psi), axis=-1)
    domega = (tau - np.cross(omega, inertia * omega)) / inertia
    rhs = domega - np.einsum("...ij,...j->...i", dW, deta)
    shape = np.broadcast_shapes(W.shape[:-2], rhs.shape[:-1])
    ddeta = np.linalg.solve(np.broadcast_to(W, shape + (3, 3)), np.broadcast_to(rhs, shape + (3,))[..., None])[..., 0]
    parts = np.broadcast_arrays(
        x[..., 6], deta[..., 0], deta[..., 1], deta[..., 2], ddx, ddy, ddz, ddeta[..., 0], ddeta[..., 1], ddeta[..., 2]
    )
    return np.stack(parts, axis=-1)


@dataclass(frozen=True, eq=False)
class QuadcopterDynamics:
    """``f(x, u)`` of the quadcopter: the compiled kernel on real input, :func:`quadcopter_dynamics` on complex.

    Parameters
    ----------
    m, I, l, k_M, g
        As in :data:`PARAMETERS` (``I`` the diagonal inertia).
    """

    m: float
    I: tuple[float, float, float]  # noqa: E741
    l: float  # noqa: E741
    k_M: float
    g: float
    params: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "I", tuple(float(v) for v in self.I))
        params = np.array([self.m, *self.I, self.l, self.k_M, self.g], dtype=float)
        params.setflags(write=False)
        object.__setattr__(self, "params", params)

    def __call__(self, x, u) -> np.ndarray:
        """State derivatives for batches ``x (..., 10)`` and ``u (..., 4)`` (broadcast against each other)."""
        x = np.asarray(x)
        u = np.asarray(u)
        if np.iscomplexobj(x) or np.iscomplexobj(u):
            return quadcopter_dynamics(x, u, self.m, self.I, self.l, self.k_M, self.g)
        shape = np.broadcast_shapes(x.shape[:-1], u.shape[:-1])
        xt = np.require(np.broadcast_to(x, shape + (10,)).reshape(-1, 10).T, dtype=np.float64, requirements=["C", "W"])
        ut = np.require(np.broadcast_to(u, shape + (4,)).reshape(-1, 4).T, dtype=np.float64, requirements=["C", "W"])
        out = np.empty((10, xt.shape[1]))
        quadcopter_rates(xt, ut, np.array(self.params), out)
        return out.T.reshape(shape + (10,))

    def compiled(self) -> tuple[str, np.ndarray]:
        """``("quadcopter", params)``: the name of the compiled kernel and its parameter vector, for the
        fused closed-loop runner (:mod:`decomp_gym.closedloop.linear`)."""
        return "quadcopter", np.array(self.params)


def quadcopter() -> ControlProblem:
    """The quadcopter of the paper, with docs/spec.md section 3's costs, boxes and grids.

    Returns
    -------
    ControlProblem
        States ``z, phi, theta, psi, dx, dy, dz, dphi, dtheta, dpsi`` (world velocities, Euler-angle
        rates); inputs ``T, F_phi, F_theta, F_psi`` giving body torques ``(l F_phi, l F_theta, k_M F_psi)``.
        ``parameters`` holds ``m``, ``I`` (diagonal), ``l``, ``k_M`` and ``g``. ``gtol`` is ``None``:
        policy evaluation runs every sweep. ``solver_defaults`` sets the semi-Lagrangian step cap ``h_max`` to
        50 ms; ``heuristic`` is docs/spec.md section 6's hand-made tree (which fails to stabilise it).
    """
    p = PARAMETERS
    mg = p["m"] * p["g"]
    q4 = np.pi / 4
    return ControlProblem(
        name="quadcopter",
        state_names=STATE_NAMES,
        input_names=INPUT_NAMES,
        dynamics=QuadcopterDynamics(**p),
        goal=[1, 0, 0, 0, 0, 0, 0, 0, 0, 0],
        u0=[mg, 0, 0, 0],
        Q=np.diag([5, 0.001, 0.001, 5, 0.5, 0.5, 0.05, 0.075, 0.075, 0.05]),
        R=np.diag([0.002, 0.01, 0.01, 0.004]),
        gamma=0.99975,
        dt=2.5e-4,
        limits=[
            [0.5, 1.5],
            [-0.7, 0.7],
            [-0.7, 0.7],
            [-np.pi, np.pi],
            [-2, 2],
            [-2, 2],
            [-1.5, 1.5],
            [-6, 6],
            [-6, 6],
            [-2.5, 2.5],
        ],
        state_bounds=[
            [0.7, 1.3],
            [-q4, q4],
            [-q4, q4],
            [-q4, q4],
            [-1, 1],
            [-1, 1],
            [-0.75, 0.75],
            [-0.5, 0.5],
            [-0.5, 0.5],
            [-0.25, 0.25],
        ],
        lims=[[0, 2 * mg], [-0.25 * mg, 0.25 * mg], [-0.25 * mg, 0.25 * mg], [-0.125 * mg, 0.125 * mg]],
        num_points=[7, 7, 7, 35, 7, 7, 7, 11, 11, 35],
        num_action_samples=[40, 40, 40, 40],
        max_iter=5000,
        max_policy_iter=800,
        gtol=None,
        parameters=dict(p),
        goal_tolerances={
            "z": 0.1,
            "phi": 0.1,
            "theta": 0.1,
            "psi": 0.1,
            "dx": 0.2,
            "dy": 0.2,
            "dz": 0.2,
            "dphi": 0.3,
            "dtheta": 0.3,
            "dpsi": 0.3,
        },
        env_id="PolicyDecomp-Quadcopter-v0",
        env_kwargs={"control_period": 1e-3},  # one 1 ms RK4 step a control step (the env's RL default is coarser)
        # its grid cells are large against its speeds: steps up to 50 ms (the configuration of its results)
        solver_defaults={"h_max": 0.05},
        heuristic="[pi_{F_psi}(psi, dpsi), pi_{T}(z, dz), pi_{F_phi}(phi, dphi, dy), pi_{F_theta}(theta, dtheta, dx)]",
    )
