"""The quadcopter as a Gymnasium control env (``PolicyDecomp-Quadcopter-v0``)."""

from __future__ import annotations

import math

import mujoco
import numpy as np

from decomp_gym.systems import ControlProblem, get_system
from decomp_gym.systems.quadcopter_model import euler_rate_matrix, euler_rate_matrix_dot

from .base import ControlEnv, _positive_float, asset_path, env_manual, set_physics_options

__all__ = [
    "CLOSED_LOOP_PERIOD",
    "DEFAULT_CONTROL_PERIOD",
    "DEFAULT_TIMESTEP",
    "QuadcopterEnv",
    "euler_rates",
    "euler_to_quat",
    "quadcopter_model",
    "quadcopter_spec",
    "quat_to_euler",
]

#: Default physics step: one RK4 step of 1 ms (a closed-loop control step; 20 at the default period). Four RK4 steps
#: of the spec's 0.25 ms (``timestep=2.5e-4, control_period=1e-3``) agree to 4e-11 over 4 s LQR episodes
#: (tested) and cost four times as much.
DEFAULT_TIMESTEP = 1e-3

#: Control period in seconds of the closed-loop checks of the DP policies and the spec's LQR: one physics step.
#: The system's ``env_kwargs`` name it, so ``gym.make(system.env_id, **system.env_kwargs)`` runs at it.
CLOSED_LOOP_PERIOD = float(get_system("quadcopter").env_kwargs["control_period"])

#: Default control period in seconds: the period an RL agent acts at (the class docstring says why).
DEFAULT_CONTROL_PERIOD = 0.02


def quadcopter_spec(problem: ControlProblem | None = None, timestep: float | None = None) -> mujoco.MjSpec:
    """The quadcopter's MJCF (``assets/quadcopter.xml``) with ``problem``'s numbers.

    Mass, inertia, the torque gears ``l`` and ``k_M`` and gravity are set from the problem, the
    timestep from ``timestep`` (default ``problem.dt``); the XML's own values are only defaults for
    viewing the file.
    """
    problem = get_system("quadcopter") if problem is None else problem
    p = problem.parameters
    spec = mujoco.MjSpec.from_file(str(asset_path("quadcopter.xml")))
    set_physics_options(spec, problem.dt if timestep is None else timestep, p["g"])
    body = spec.body("quad")
    body.mass = float(p["m"])
    body.ipos = [0.0, 0.0, 0.0]
    body.iquat = [1.0, 0.0, 0.0, 0.0]
    body.inertia = [float(v) for v in p["I"]]
    spec.site("thrust").pos = [0.0, 0.0, 0.0]
    spec.site("thrust").quat = [1.0, 0.0, 0.0, 0.0]
    arm, k_M = float(p["l"]), float(p["k_M"])
    spec.actuator("T").gear = [0, 0, 1, 0, 0, 0]
    spec.actuator("F_phi").gear = [0, 0, 0, arm, 0, 0]
    spec.actuator("F_theta").gear = [0, 0, 0, 0, arm, 0]
    spec.actuator("F_psi").gear = [0, 0, 0, 0, 0, k_M]
    return spec


def quadcopter_model(problem: ControlProblem | None = None, timestep: float | None = None) -> mujoco.MjModel:
    """The compiled quadcopter model; see :func:`quadcopter_spec`."""
    return quadcopter_spec(problem, timestep).compile()


def euler_to_quat(phi: float, theta: float, psi: float) -> np.ndarray:
    """Unit quaternion ``(w, x, y, z)`` of ``R = Rz(psi) Ry(theta) Rx(phi)``."""
    cx, sx = np.cos(phi / 2), np.sin(phi / 2)
    cy, sy = np.cos(theta / 2), np.sin(theta / 2)
    cz, sz = np.cos(psi / 2), np.sin(psi / 2)
    return np.array(
        [
            cz * cy * cx + sz * sy * sx,
            cz * cy * sx - sz * sy * cx,
            cz * sy * cx + sz * cy * sx,
            sz * cy * cx - cz * sy * sx,
        ]
    )


def quat_to_euler(quat) -> np.ndarray:
    """ZYX Euler angles ``(phi, theta, psi)`` of a quaternion ``(w, x, y, z)``; ``phi, psi`` in (-pi, pi]."""
    w, x, y, z = (float(v) for v in quat)
    s = 2.0 / (w * w + x * x + y * y + z * z)  # also normalises
    r00 = 1.0 - s * (y * y + z * z)
    r10 = s * (x * y + w * z)
    r20 = s * (x * z - w * y)
    r21 = s * (y * z + w * x)
    r22 = 1.0 - s * (x * x + y * y)
    return np.array([math.atan2(r21, r22), -math.asin(min(1.0, max(-1.0, r20))), math.atan2(r10, r00)])


def euler_rates(phi: float, theta: float, omega) -> np.ndarray:
    """Euler-angle rates ``deta = W(phi, theta)^-1 omega`` from the body angular velocity."""
    sp, cp = math.sin(phi), math.cos(phi)
    ct, tt = math.cos(theta), math.tan(theta)
    p, q, r = (float(v) for v in omega)
    return np.array([p + (sp * q + cp * r) * tt, cp * q - sp * r, (sp * q + cp * r) / ct])


@env_manual("quadcopter", timestep=DEFAULT_TIMESTEP, control_period=DEFAULT_CONTROL_PERIOD)
class QuadcopterEnv(ControlEnv):
    """Quadcopter with thrust and three body torques, ZYX Euler angles (docs/spec.md section 3).

    ## Description

    A rigid body of mass ``m = 0.5`` and inertia ``diag(4.86e-3, 4.86e-3, 8.8e-3)`` (a MuJoCo free
    body) is driven by a thrust ``T`` along its z axis and the body torques
    ``(l F_phi, l F_theta, k_M F_psi)`` with ``l = 0.225``, ``k_M = 0.0382550336``, applied by four
    motors on one site at the centre of mass (gears ``[0 0 1 0 0 0]``, ``[0 0 0 l 0 0]``, ...).
    The attitude is described by Euler angles ``R = Rz(psi) Ry(theta) Rx(phi)``. The horizontal
    position is not a state; it starts at 0. RK4 with a 1 ms timestep (``timestep=2.5e-4``
    integrates at the spec's ``dt`` instead, and agrees to 4e-11 over 4 s), no contacts.

    ## Observation space

    ``Box(-inf, inf, (10,), float64)`` (float32 with ``dtype="float32"``): the spec's state
    ``[z, phi, theta, psi, dx, dy, dz, dphi, dtheta, dpsi]``: height (m), Euler angles (rad),
    world-frame velocity (m/s) and Euler-angle rates (rad/s). The angles come from the free joint's
    quaternion; the rates from its angular velocity, which MuJoCo gives in the body frame
    (``omega = W(phi, theta) deta``). ``psi`` is kept continuous (unwrapped) along an episode, so
    it can leave ``[-pi, pi]`` and end the episode.

    ## Action space

    ``Box(lims)``, float64: ``[T, F_phi, F_theta, F_psi]`` in N with ``T in [0, 2 m g]``,
    ``F_phi, F_theta in [-0.25 m g, 0.25 m g]``, ``F_psi in [-0.125 m g, 0.125 m g]``; with
    ``normalize_actions=True``, ``Box(-1, 1, (4,))`` mapped onto them (0 is hover). Actions are clipped
    to the box; a non-finite entry or a wrong shape raises ``ValueError``.

    {control_period}
    {reward}
    ## Starting state

    Uniform in the spec's ``state_bounds`` clipped to ``limits`` (drawn with ``np_random``), or exactly
    ``options["state"]`` (shape (10,), finite, inside ``limits``), at horizontal position 0.

    ## Episode end

    Terminated when the state leaves the spec's ``limits`` (bounds included):
    ``z in [0.5, 1.5]``, ``phi, theta in [-0.7, 0.7]``, ``psi in [-pi, pi]``, ``dx, dy in [-2, 2]``,
    ``dz in [-1.5, 1.5]``, ``dphi, dtheta in [-6, 6]``, ``dpsi in [-2.5, 2.5]``.
    Truncated after 4 s (``horizon`` control steps).

    ## Arguments

    ``gym.make("PolicyDecomp-Quadcopter-v0", control_period=0.02, timestep=1e-3,
    leaving_charge="discounted", discount=0.99, dtype="float64", normalize_actions=False,
    terminate_outside_limits=True, horizon=None, render_mode=None, width=640, height=480,
    camera="chase")``

    - ``timestep``: the RK4 physics step in seconds, 1 ms by default (the spec's ``dt`` is 0.25 ms). The
      control period is a multiple of it: 20 ms by default, 1 ms (one physics step) in the closed-loop
      checks. The spec's LQR gain makes the linearised closed loop unstable under a hold longer than 15 ms;
      ``decomp_gym.policies.lqr(env, control_period=0.02)`` is the LQR designed for the 20 ms hold.
    {common_arguments}
    - ``width``, ``height``, ``camera``: frame size and model camera (``"chase"`` follows the body).

    Unknown keyword arguments raise ``TypeError``.

    {version_history}
    """

    def __init__(self, *, timestep: float = DEFAULT_TIMESTEP, camera: str = "chase", **options) -> None:
        problem = get_system("quadcopter")
        model = quadcopter_model(problem, _positive_float("timestep", timestep))
        super().__init__(problem, model, default_control_period=DEFAULT_CONTROL_PERIOD, camera=camera, **options)
        root = self.model.joint("root")
        if root.type[0] != mujoco.mjtJoint.mjJNT_FREE:
            raise ValueError("the quadcopter's root joint must be a free joint")
        self._qpos0 = int(root.qposadr[0])
        self._qvel0 = int(root.dofadr[0])
        self._psi_ref = 0.0

    # ------------------------------------------------------------------ hooks
    def _read_state(self) -> np.ndarray:
        # quat_to_euler and euler_rates fused on Python floats: this runs once per step
        i, j = self._qpos0, self._qvel0
        _, _, z, w, qx, qy, qz = self.data.qpos[i : i + 7].tolist()
        vx, vy, vz, p, q, r = self.data.qvel[j : j + 6].tolist()
        s = 2.0 / (w * w + qx * qx + qy * qy + qz * qz)
        phi = math.atan2(s * (qy * qz + w * qx), 1.0 - s * (qx * qx + qy * qy))
        r20 = s * (qx * qz - w * qy)
        theta = -math.asin(1.0 if r20 > 1.0 else (-1.0 if r20 < -1.0 else r20))
        psi = math.atan2(s * (qx * qy + w * qz), 1.0 - s * (qy * qy + qz * qz))
        psi += 2 * math.pi * round((self._psi_ref - psi) / (2 * math.pi))  # the branch nearest the last value
        sp, cp = math.sin(phi), math.cos(phi)
        yaw = (sp * q + cp * r) / math.cos(theta)
        return np.array([z, phi, theta, psi, vx, vy, vz, p + yaw * math.sin(theta), cp * q - sp * r, yaw])

    def _write_state(self, x: np.ndarray) -> None:
        z, phi, theta, psi = x[0:4]
        q = self.data.qpos
        q[self._qpos0 : self._qpos0 + 3] = [0.0, 0.0, z]
        q[self._qpos0 + 3 : self._qpos0 + 7] = euler_to_quat(phi, theta, psi)
        v = self.data.qvel
        v[self._qvel0 : self._qvel0 + 3] = x[4:7]
        v[self._qvel0 + 3 : self._qvel0 + 6] = euler_rate_matrix(phi, theta) @ x[7:10]

    def _read_derivative(self) -> np.ndarray:
        x = self._read_state()
        phi, theta = x[1], x[2]
        deta = x[7:10]
        a = self.data.qacc[self._qvel0 : self._qvel0 + 6]
        domega = a[3:6]  # derivative of the body-frame angular velocity
        dW = euler_rate_matrix_dot(phi, theta, deta[0], deta[1])
        ddeta = np.linalg.solve(euler_rate_matrix(phi, theta), domega - dW @ deta)
        return np.concatenate([[x[6]], deta, a[0:3], ddeta])

    def _after_observe(self, x: np.ndarray) -> None:
        self._psi_ref = float(x[3])
