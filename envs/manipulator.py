"""The planar n-link arm as a Gymnasium control env (``PolicyDecomp-Manipulator-v0``)."""

from __future__ import annotations

import mujoco
import numpy as np

from decomp_gym._validate import is_int
from decomp_gym.systems import ControlProblem, get_system

from .base import ControlEnv, asset_path, env_manual, set_physics_options

__all__ = [
    "CLOSED_LOOP_PERIOD",
    "DEFAULT_CONTROL_PERIOD",
    "LINK_COUNTS",
    "ManipulatorEnv",
    "manipulator_model",
    "manipulator_spec",
    "DEFAULT_RATE_LIMIT",
]

#: Control period in seconds of the closed-loop checks of the DP policies and the spec's LQR: one physics step.
#: The system's ``env_kwargs`` name it, so ``gym.make(system.env_id, **system.env_kwargs)`` runs at it.
CLOSED_LOOP_PERIOD = float(get_system("manipulator").env_kwargs["control_period"])

#: Default control period in seconds: the period an RL agent acts at (the class docstring says why).
DEFAULT_CONTROL_PERIOD = 0.01

#: Link counts with presets in :func:`decomp_gym.systems.get_system`.
LINK_COUNTS = (2, 3, 4)

#: Default bound on the joint rates of the env's allowed region, in rad/s (the spec's ``limits`` say 1.5).
#: The joint LQR, clipped to ``lims``, swings up from all of 100 starts drawn from ``state_bounds`` on the
#: analytic model, and 99 of them pass +-1.5 rad/s on the way, peaking at 3.5 / 4.8 / 6.6 / 5.1 rad/s on
#: joints 1-4: inside the spec's limits no episode would last beyond the first 1-40 ms.
DEFAULT_RATE_LIMIT = 8.0

#: Inertia about a rod's own axis (irrelevant in the plane; MuJoCo needs it positive).
_AXIAL_INERTIA = 1e-12


def manipulator_spec(problem: ControlProblem | None = None) -> mujoco.MjSpec:
    """The arm's model as an :class:`mujoco.MjSpec`: the scene ``assets/manipulator.xml`` plus the links.

    Parameters
    ----------
    problem : ControlProblem, optional
        A manipulator problem (default: the 4-link arm). Its ``parameters`` give the link masses
        ``m`` and lengths ``l`` and gravity ``g``; ``dt`` gives the timestep.

    Notes
    -----
    Link ``j`` is a body at the end of link ``j-1`` with a hinge ``theta_j`` about ``-y`` at its
    upper end, an explicit inertial (mass ``m_j`` at the midpoint, inertia ``m_j l_j^2 / 12`` about
    the hinge axis) and a motor ``tau_j``. The links are built upright with ``ref = pi`` on
    ``theta_1``, so ``qpos`` equals the spec's relative angles (all zero hangs down) and the upright
    goal is the exact reference pose. Geoms are visual only.
    """
    problem = get_system("manipulator") if problem is None else problem
    p = problem.parameters
    masses = [float(v) for v in p["m"]]
    lengths = [float(v) for v in p["l"]]
    if len(masses) != len(lengths) or len(masses) != problem.m:
        raise ValueError(f"the problem's masses {masses} and lengths {lengths} must have one entry per input")
    spec = mujoco.MjSpec.from_file(str(asset_path("manipulator.xml")))
    spec.modelname = f"decomp_gym_manipulator{len(masses)}"
    set_physics_options(spec, problem.dt, p["g"])
    parent = spec.body("base")
    offset = 0.0
    radius = 0.035
    for j, (mass, length) in enumerate(zip(masses, lengths), start=1):
        body = parent.add_body(name=f"link_{j}", pos=[0.0, 0.0, offset])
        body.explicitinertial = True
        body.mass = mass
        body.ipos = [0.0, 0.0, length / 2]
        body.iquat = [1.0, 0.0, 0.0, 0.0]
        rod = mass * length**2 / 12
        body.inertia = [rod, rod, _AXIAL_INERTIA]
        body.add_joint(
            name=f"theta_{j}",
            type=mujoco.mjtJoint.mjJNT_HINGE,
            axis=[0.0, -1.0, 0.0],
            pos=[0.0, 0.0, 0.0],
            ref=np.pi if j == 1 else 0.0,
        )
        body.add_geom(
            name=f"link_{j}",
            type=mujoco.mjtGeom.mjGEOM_CAPSULE,
            fromto=[0.0, 0.0, 0.0, 0.0, 0.0, length],
            size=[radius, 0.0, 0.0],
            material="link_odd" if j % 2 else "link_even",
            mass=0.0,
            contype=0,
            conaffinity=0,
        )
        body.add_geom(
            name=f"joint_{j}",
            type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            fromto=[0.0, -radius * 1.3, 0.0, 0.0, radius * 1.3, 0.0],
            size=[radius * 1.25, 0.0, 0.0],
            material="joint",
            mass=0.0,
            contype=0,
            conaffinity=0,
        )
        act = spec.add_actuator(name=f"tau_{j}", target=f"theta_{j}", trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_motor()
        parent, offset, radius = body, length, radius * 0.8
    parent.add_site(name="tip", pos=[0.0, 0.0, offset], size=[radius, 0.0, 0.0], rgba=[0.95, 0.95, 0.95, 1.0])
    return spec


def _allowed_region(problem: ControlProblem, rate_limit: float) -> np.ndarray:
    """The spec's ``limits`` of an arm problem with every joint rate bounded by ``rate_limit`` instead."""
    n = problem.m
    region = np.array(problem.limits, dtype=np.float64)
    region[n:] = [-rate_limit, rate_limit]
    return region


def manipulator_model(problem: ControlProblem | None = None) -> mujoco.MjModel:
    """The compiled arm model; see :func:`manipulator_spec`."""
    return manipulator_spec(problem).compile()


@env_manual(
    "manipulator",
    timestep=1e-3,
    control_period=DEFAULT_CONTROL_PERIOD,
    region=lambda problem: _allowed_region(problem, DEFAULT_RATE_LIMIT),
)
class ManipulatorEnv(ControlEnv):
    """Planar n-link arm of uniform rods with joint torque motors (docs/spec.md section 3).

    ## Description

    An arm of ``n_links`` uniform rods (2, 3 or 4; default 4 with masses ``[5.4, 1.8, 0.6, 0.2]``
    and lengths ``[0.2, 0.5, 0.25, 0.125]``, the 2- and 3-link presets being the base of it)
    hangs from a fixed shoulder in the vertical x-z plane under gravity. The hinges use relative
    angles, counter-clockwise in the x-z view; all zero hangs straight down and the goal is
    upright, ``theta_1 = pi``. Each joint has a torque motor; no damping, armature or friction.
    The model is generated with :class:`mujoco.MjSpec` (:func:`manipulator_spec`). RK4, timestep
    the spec's ``dt = 1e-3`` s, no contacts.

    ## Observation space

    ``Box(-inf, inf, (2 n,), float64)`` (float32 with ``dtype="float32"``): the spec's state
    ``[theta_1..theta_n, dtheta_1..dtheta_n]`` (rad, rad/s), read from the hinges by name.

    ## Action space

    ``Box(lims)``, float64: ``[tau_1..tau_n]`` in N m, within ``[+-24, +-15, +-7.5, +-1]``
    (first ``n``); with ``normalize_actions=True``, ``Box(-1, 1, (n,))`` mapped onto them. Actions are
    clipped to the box; a non-finite entry or a wrong shape raises ``ValueError``.

    {control_period}
    {reward}
    ## Starting state

    Uniform in the spec's ``state_bounds`` clipped to ``limits`` (drawn with ``np_random``), or exactly
    ``options["state"]`` (shape (2 n,), finite, inside ``limits``).

    ## Episode end

    Terminated when the state leaves the allowed region (bounds included): the spec's ``limits`` on the
    angles, ``theta_1 in [pi/2, 3 pi/2]`` and the other angles in ``[-pi/2, pi/2]``, and
    ``[-rate_limit, rate_limit]`` on every rate, 8 rad/s by default, where the spec's ``limits`` say 1.5.

    Why the rates are wider than the spec's: the spec's ``limits`` are the DP grid box and, by default, the
    envs' allowed region. The arm's +-1.5 rad/s cannot hold under the joint LQR: from 100 starts drawn
    from ``state_bounds``, the LQR (clipped to ``lims``) swings up every time on the analytic model, yet
    99 of the runs pass 1.5 rad/s, peaking at 3.5 / 4.8 / 6.6 / 5.1 rad/s on joints 1-4, within the first
    1-40 ms. Ending those episodes would end almost every episode of every good policy. So the env
    allows 8 rad/s and the +-1.5 box only bounds the DP grid (a policy table is read clipped to it).
    ``rate_limit=1.5`` gives the spec's box exactly.

    DP policies leave even 8 rad/s: the decentralised GA tree solved on the system grid (300
    iterations) swings up from all of 50 such starts on the analytic model, but its light fourth link
    chatters at up to 55 rad/s (joints 1-3: 2.1 / 4.0 / 9.6 rad/s), and 36 of the 50 runs pass 8 rad/s.
    The spec's DP clips every next state to ``limits``, so the policy never learns what happens beyond
    1.5 rad/s. To judge such a policy by where it ends up, make the env with
    ``terminate_outside_limits=False`` (the report's closed-loop checks run the analytic model with
    ``stop_outside_limits=False`` for the same reason).

    Truncated after 4 s (``horizon`` control steps).

    ## Arguments

    ``gym.make("PolicyDecomp-Manipulator-v0", n_links=4, rate_limit=8.0, control_period=0.01,
    leaving_charge="discounted", discount=0.99, dtype="float64", normalize_actions=False,
    terminate_outside_limits=True, horizon=None, render_mode=None, width=640, height=480,
    camera="side")``

    - ``n_links``: 2, 3 or 4 (the presets of ``get_system("manipulator", n_links=n)``).
    - ``rate_limit``: bound on the joint rates of the allowed region (see *Episode end*); at least
      the spec's 1.5 rad/s.

    The physics step is the spec's ``dt = 1`` ms; the control period is a multiple of it, 10 ms by default
    and 1 ms in the closed-loop checks. The spec's LQR gain (fastest closed-loop pole near 2000 rad/s) makes
    the linearised closed loop unstable under any hold longer than 1.02 ms. The default is shorter than
    the cart-pole's and the quadcopter's because the clipped LQR designed for the hold keeps nearly all
    of its success at 10 ms and loses starts at 20 ms (``docs/envs.md``).
    {common_arguments}
    - ``width``, ``height``, ``camera``: frame size and model camera for rendering.

    Unknown keyword arguments raise ``TypeError``.

    {version_history}
    """

    def __init__(
        self, *, n_links: int = 4, rate_limit: float = DEFAULT_RATE_LIMIT, camera: str = "side", **options
    ) -> None:
        if not is_int(n_links, integral_float=True) or n_links not in LINK_COUNTS:
            raise ValueError(f"n_links must be one of {list(LINK_COUNTS)}, got {n_links!r}")
        self.n_links = int(n_links)
        problem = get_system("manipulator", n_links=self.n_links)
        spec_rate = float(np.max(np.abs(problem.limits[self.n_links :])))
        if isinstance(rate_limit, bool) or not isinstance(rate_limit, (int, float)) or not rate_limit >= spec_rate:
            raise ValueError(
                f"rate_limit must be a number >= the spec's rate limit {spec_rate} rad/s, got {rate_limit!r}"
            )
        self.rate_limit = float(rate_limit)
        super().__init__(
            problem,
            manipulator_model(problem),
            default_control_period=DEFAULT_CONTROL_PERIOD,
            camera=camera,
            region=_allowed_region(problem, self.rate_limit),
            **options,
        )
        joints = [self.model.joint(f"theta_{j}") for j in range(1, self.n_links + 1)]
        self._qpos_idx = np.array([int(j.qposadr[0]) for j in joints])
        self._qvel_idx = np.array([int(j.dofadr[0]) for j in joints])

    def _read_state(self) -> np.ndarray:
        return np.concatenate([self.data.qpos[self._qpos_idx], self.data.qvel[self._qvel_idx]])

    def _write_state(self, x: np.ndarray) -> None:
        n = self.n_links
        self.data.qpos[self._qpos_idx] = x[:n]
        self.data.qvel[self._qvel_idx] = x[n:]

    def _read_derivative(self) -> np.ndarray:
        return np.concatenate([self.data.qvel[self._qvel_idx], self.data.qacc[self._qvel_idx]])
