"""The planar biped as a Gymnasium control env (``PolicyDecomp-Biped-v0``)."""

from __future__ import annotations

import math

import mujoco
import numpy as np

from decomp_gym.systems import ControlProblem, get_system

from .base import ControlEnv, asset_path, env_manual, set_physics_options

__all__ = ["BipedEnv", "CLOSED_LOOP_PERIOD", "DEFAULT_CONTROL_PERIOD", "biped_model", "biped_spec"]

#: Control period in seconds of the closed-loop checks of the DP policies and the spec's LQR: one physics step.
#: The system's ``env_kwargs`` name it, so ``gym.make(system.env_id, **system.env_kwargs)`` runs at it.
CLOSED_LOOP_PERIOD = float(get_system("biped").env_kwargs["control_period"])

#: Default control period in seconds: the period an RL agent acts at (the class docstring says why).
DEFAULT_CONTROL_PERIOD = 0.01

_LEGS = ("r", "l")
#: Horizontal distance of the pulley-tendon anchors from their foot, and their height.
_ANCHOR_DX, _ANCHOR_Z = 3.0, -0.1


def biped_spec(problem: ControlProblem | None = None) -> mujoco.MjSpec:
    """The biped's MJCF (``assets/biped.xml``) as an :class:`mujoco.MjSpec`, with ``problem``'s numbers.

    Every physical number is set from ``problem.parameters`` (``m, I, d, df, g``) and the
    timestep from ``problem.dt``; the XML's own values are only defaults for viewing the file.
    """
    problem = get_system("biped") if problem is None else problem
    p = problem.parameters
    spec = mujoco.MjSpec.from_file(str(asset_path("biped.xml")))
    set_physics_options(spec, problem.dt, p["g"])
    torso = spec.body("torso")
    torso.pos = [0.0, 0.0, 0.0]
    torso.mass = float(p["m"])
    torso.ipos = [0.0, 0.0, 0.0]
    torso.iquat = [1.0, 0.0, 0.0, 0.0]
    torso.inertia = [float(p["I"])] * 3  # only the pitch axis (y) matters in the plane
    spec.site("hip").pos = [0.0, 0.0, -float(p["d"])]
    spec.site("torso").pos = [0.0, 0.0, 0.0]
    for leg, foot_x in zip(_LEGS, (0.0, -float(p["df"]))):
        rho = float(spec.geom(f"pulley_{leg}").size[0])
        spec.site(f"foot_{leg}").pos = [foot_x, 0.0, 0.0]
        spec.geom(f"pulley_{leg}").pos = [foot_x, 0.0, 0.0]
        spec.site(f"anchor_{leg}_a").pos = [foot_x - _ANCHOR_DX, 0.0, _ANCHOR_Z]
        spec.site(f"anchor_{leg}_b").pos = [foot_x + _ANCHOR_DX, 0.0, _ANCHOR_Z]
        spec.site(f"side_{leg}_a").pos = [foot_x + 2 * rho, 0.0, 0.0]
        spec.site(f"side_{leg}_b").pos = [foot_x - 2 * rho, 0.0, 0.0]
        spec.actuator(f"tau_{leg}_pulley_a").gear = [-1.0 / (2 * rho), 0, 0, 0, 0, 0]
        spec.actuator(f"tau_{leg}_pulley_b").gear = [1.0 / (2 * rho), 0, 0, 0, 0, 0]
    return spec


def biped_model(problem: ControlProblem | None = None) -> mujoco.MjModel:
    """The compiled biped model; see :func:`biped_spec`."""
    return biped_spec(problem).compile()


@env_manual("biped", timestep=1e-3, control_period=DEFAULT_CONTROL_PERIOD)
class BipedEnv(ControlEnv):
    """Planar biped in double stance: a torso on two massless telescopic legs (docs/spec.md section 3).

    ## Description

    A torso of mass ``m = 72`` and pitch inertia ``I = 3`` stands on two massless telescopic legs
    whose feet are pinned at ``(0, 0)`` (leg ``r``) and ``(-df, 0) = (-0.5, 0)`` (leg ``l``). Both
    legs meet at the hip, ``d = 0.2`` below the centre of mass along the torso. Each leg pushes
    along itself with ``F`` and has a hip motor ``tau`` between torso and leg; since the leg is
    massless and pinned, the hip motor gives the torso a torque ``tau`` and the hip a force
    ``tau / l`` perpendicular to the leg. A leg longer than ``l0 = 1.15`` has lost contact: its
    ``F`` and ``tau`` act no more. The MuJoCo model (``assets/biped.xml``) reproduces the spec's ``f``
    exactly: the torso is a planar body (slide x, slide z, hinge theta), the legs are tendons
    (see the XML's header), the integrator is RK4 with timestep the spec's ``dt = 1e-3`` s.

    ## Observation space

    ``Box(-inf, inf, (6,), float64)`` (float32 with ``dtype="float32"``): the spec's state
    ``[l_r, alpha_r, dx, dz, theta, dtheta]``, i.e. leg ``r``'s length (m) and angle from the +x ground
    axis (rad), the COM velocity (m/s), the torso pitch (rad, counter-clockwise) and its rate (rad/s).
    ``l_r, alpha_r`` are computed from the hip position (torso joints and the hip site), ``dx, dz`` are
    the COM velocity.

    ## Action space

    ``Box(lims)``, float64: ``[F_r, F_l, tau_r, tau_l]`` in N and N m, with
    ``F in [0, 2118.96]`` (3 m g) and ``tau in [-176.58, 176.58]`` (0.25 m g / l0); with
    ``normalize_actions=True``, ``Box(-1, 1, (4,))``, whose 0 is the standing input ``u0``. Actions are
    clipped to the box; a non-finite entry or a wrong shape raises ``ValueError``.
    Note for ``gymnasium.wrappers.RescaleAction(env, -1, 1)``: its action 0 is the middle of the
    box, ``F = 1059.48`` N per leg, not the standing input ``u0`` (``F = 365.78`` N, ``tau = 0``);
    an agent that outputs 0 pushes the biped up and off the ground. ``normalize_actions=True`` maps
    ``[-1, 0]`` onto ``[0, u0]`` and ``[0, 1]`` onto ``[u0, 3 m g]`` instead. (On the other robots the
    middle of ``lims`` is ``u0``.)

    {control_period}
    {reward}
    ## Starting state

    Uniform in the spec's ``state_bounds`` clipped to ``limits`` (drawn with ``np_random``), or exactly
    ``options["state"]``, which must have shape (6,), be finite and lie inside ``limits``.

    ## Episode end

    - Terminated when the state leaves the spec's ``limits``
      (``l_r in [0.85, 1.25]``, ``alpha_r in [pi/2, pi/2 + 0.6]``, ``dx in [-0.3, 0.5]``,
      ``dz in [-0.5, 1]``, ``theta in [-pi/8, pi/8]``, ``dtheta in [-2, 2]``, bounds included), or
    - when the biped falls, i.e. (with ``terminate_on_liftoff=True``, the default) a leg has lost
      contact: ``l_r > l0`` or ``l_l > l0`` after the step, ``l_l`` being leg ``l``'s length.
      The pinned-foot model no longer describes a robot one of whose feet has lifted.
      With ``terminate_on_liftoff=False`` only ``limits`` end an episode and the spec's rule applies
      throughout: a leg longer than ``l0`` exerts no force.
    - Truncated after 4 s (``horizon`` control steps).

    Contact is evaluated at the start of every physics step and held over it.

    ## Arguments

    ``gym.make("PolicyDecomp-Biped-v0", control_period=0.01, terminate_on_liftoff=True,
    leaving_charge="discounted", discount=0.99, dtype="float64", normalize_actions=False,
    terminate_outside_limits=True, horizon=None, render_mode=None, width=640, height=480,
    camera="side")``

    The physics step is the spec's ``dt = 1`` ms; the control period is a multiple of it, 10 ms by default
    and 1 ms in the closed-loop checks. The spec's LQR gain (tiny ``R``, fastest closed-loop pole 404 rad/s)
    makes the linearised closed loop unstable under a hold longer than 4.9 ms. The default is shorter
    than the cart-pole's and the quadcopter's because the clipped LQR designed for the hold keeps its
    success at 10 ms and loses starts at 20 ms (``docs/envs.md``).
    - ``terminate_on_liftoff``: see *Episode end*.
    {common_arguments}
    - ``width``, ``height``, ``camera``: frame size and model camera for rendering.

    Unknown keyword arguments raise ``TypeError``.

    {version_history}
    """

    def __init__(self, *, terminate_on_liftoff: bool = True, camera: str = "side", **options) -> None:
        problem = get_system("biped")
        model = biped_model(problem)
        actuators = {
            "F_r": [("F_r", 1.0)],
            "F_l": [("F_l", 1.0)],
            "tau_r": [("tau_r_torso", 1.0), ("tau_r_pulley_a", 1.0), ("tau_r_pulley_b", 1.0)],
            "tau_l": [("tau_l_torso", 1.0), ("tau_l_pulley_a", 1.0), ("tau_l_pulley_b", 1.0)],
        }
        super().__init__(
            problem,
            model,
            default_control_period=DEFAULT_CONTROL_PERIOD,
            camera=camera,
            input_actuators=actuators,
            **options,
        )
        if not isinstance(terminate_on_liftoff, (bool, np.bool_)):
            raise TypeError(f"terminate_on_liftoff must be a bool, got {terminate_on_liftoff!r}")
        self.terminate_on_liftoff = bool(terminate_on_liftoff)
        p = problem.parameters
        self.l0 = float(p["l0"])
        self.df = float(p["df"])
        joints = {name: model.joint(name) for name in ("x", "z", "theta")}
        self._qpos = {k: int(j.qposadr[0]) for k, j in joints.items()}
        self._qvel = {k: int(j.dofadr[0]) for k, j in joints.items()}
        hip = model.site("hip")
        if model.site_bodyid[hip.id] != model.body("torso").id:
            raise ValueError("the hip site must be on the torso")
        torso = model.body("torso")
        if np.any(model.body_pos[torso.id] != 0) or np.any(model.body_ipos[torso.id] != 0):
            raise ValueError("the torso frame must be at the world origin at qpos = 0 and at its centre of mass")
        self._iq_x, self._iq_z, self._iq_theta = (self._qpos[k] for k in ("x", "z", "theta"))
        self._iv_x, self._iv_z, self._iv_theta = (self._qvel[k] for k in ("x", "z", "theta"))
        self._hip_local = tuple(float(v) for v in model.site_pos[hip.id][[0, 2]])  # (x, z) in the torso frame
        self._foot = {leg: model.site_pos[model.site(f"foot_{leg}").id][[0, 2]].copy() for leg in _LEGS}
        self._foot_r = tuple(float(v) for v in self._foot["r"])
        self._pulley_tendons = [model.tendon(f"pulley_{leg}_{s}").id for leg in _LEGS for s in "ab"]

    # ------------------------------------------------------------------ geometry
    def _hip_offset(self, theta):
        """Hip minus COM in the x-z plane for torso pitch ``theta`` (rotation about -y)."""
        a, c = self._hip_local
        ct, st = np.cos(theta), np.sin(theta)
        return np.array([a * ct - c * st, a * st + c * ct])

    def _hip_offset_rate(self, theta, dtheta):
        a, c = self._hip_local
        ct, st = np.cos(theta), np.sin(theta)
        return dtheta * np.array([-a * st - c * ct, a * ct - c * st])

    def hip_position(self) -> np.ndarray:
        """The hip ``(x, z)`` from the torso joints and the hip site's place on the torso."""
        q = self.data.qpos
        com = np.array([q[self._qpos["x"]], q[self._qpos["z"]]])
        return com + self._hip_offset(q[self._qpos["theta"]])

    def leg_lengths(self) -> tuple[float, float]:
        """Current lengths ``(l_r, l_l)`` of the two legs."""
        hip = self.hip_position()
        return float(np.hypot(*(hip - self._foot["r"]))), float(np.hypot(*(hip - self._foot["l"])))

    def pulleys_engaged(self) -> bool:
        """True when all four hip-torque tendons wrap their pulleys (needs a forward pass).

        Holds whenever the hip is above the ground and farther than the pulley radius from both
        feet, which includes all of ``limits``; outside, the hip torques would be wrong.
        """
        return bool(np.all(self.data.ten_wrapnum[self._pulley_tendons] == 4))

    # ------------------------------------------------------------------ hooks
    def _read_state(self) -> np.ndarray:
        q, v = self.data.qpos, self.data.qvel
        theta = float(q[self._iq_theta])
        ct, st = math.cos(theta), math.sin(theta)
        a, c = self._hip_local
        hx = q[self._iq_x] + a * ct - c * st - self._foot_r[0]
        hz = q[self._iq_z] + a * st + c * ct - self._foot_r[1]
        return np.array(
            [math.hypot(hx, hz), math.atan2(hz, hx), v[self._iv_x], v[self._iv_z], theta, v[self._iv_theta]]
        )

    def _write_state(self, x: np.ndarray) -> None:
        l_r, alpha_r, dx, dz, theta, dtheta = x
        hip = self._foot["r"] + l_r * np.array([np.cos(alpha_r), np.sin(alpha_r)])
        com = hip - self._hip_offset(theta)
        q, v = self.data.qpos, self.data.qvel
        q[self._qpos["x"]], q[self._qpos["z"]], q[self._qpos["theta"]] = com[0], com[1], theta
        v[self._qvel["x"]], v[self._qvel["z"]], v[self._qvel["theta"]] = dx, dz, dtheta

    def _read_derivative(self) -> np.ndarray:
        x = self._read_state()
        l_r, alpha_r, dx, dz, theta, dtheta = x
        hip_velocity = np.array([dx, dz]) + self._hip_offset_rate(theta, dtheta)
        along = np.array([np.cos(alpha_r), np.sin(alpha_r)])
        across = np.array([-np.sin(alpha_r), np.cos(alpha_r)])
        a = self.data.qacc
        return np.array(
            [
                along @ hip_velocity,
                across @ hip_velocity / l_r,
                a[self._qvel["x"]],
                a[self._qvel["z"]],
                dtheta,
                a[self._qvel["theta"]],
            ]
        )

    def _contact(self, x: np.ndarray) -> tuple[bool, bool]:
        """Whether legs r and l touch the ground (length at most ``l0``) at spec state ``x``."""
        l_r, alpha_r = float(x[0]), float(x[1])
        l_l = math.hypot(l_r * math.cos(alpha_r) + self.df, l_r * math.sin(alpha_r))
        return l_r <= self.l0, l_l <= self.l0

    def _effective_input(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        on_r, on_l = self._contact(x)
        if on_r and on_l:
            return u
        return u * np.array([on_r, on_l, on_r, on_l], dtype=np.float64)

    def _hold(self, u: np.ndarray) -> None:
        """Nothing to set once: contact, and so ``ctrl``, is re-evaluated at every physics step."""

    def _physics_step(self, x: np.ndarray, u: np.ndarray) -> None:
        self.data.ctrl[:] = self._ctrl(x, u)
        mujoco.mj_step(self.model, self.data)

    @property
    def _extra_termination(self) -> bool:
        return self.terminate_on_liftoff

    def _terminated(self, x: np.ndarray, inside: bool) -> bool:
        if super()._terminated(x, inside):
            return True
        return self.terminate_on_liftoff and not all(self._contact(x))
