"""The cart-pole as a Gymnasium control env (``PolicyDecomp-Cartpole-v0``)."""

from __future__ import annotations

import mujoco
import numpy as np

from decomp_gym.systems import ControlProblem, get_system

from .base import ControlEnv, _positive_float, asset_path, env_manual, set_physics_options

__all__ = [
    "CartpoleEnv",
    "CLOSED_LOOP_PERIOD",
    "DEFAULT_CONTROL_PERIOD",
    "DEFAULT_TIMESTEP",
    "cartpole_model",
    "cartpole_spec",
]

#: Default physics step: one RK4 step of 5 ms (a closed-loop control step; 4 at the default period). Five RK4 steps
#: of the spec's 1 ms (``timestep=1e-3, control_period=5e-3``) agree to 7e-9 over 4 s LQR episodes (tested).
DEFAULT_TIMESTEP = 5e-3

#: Control period in seconds of the closed-loop checks of the DP policies and the spec's LQR: one physics step.
#: The system's ``env_kwargs`` name it, so ``gym.make(system.env_id, **system.env_kwargs)`` runs at it.
CLOSED_LOOP_PERIOD = float(get_system("cartpole").env_kwargs["control_period"])

#: Default control period in seconds: the period an RL agent acts at (the class docstring says why).
DEFAULT_CONTROL_PERIOD = 0.02


def cartpole_spec(problem: ControlProblem | None = None, timestep: float | None = None) -> mujoco.MjSpec:
    """The cart-pole's MJCF (``assets/cartpole.xml``) with ``problem``'s numbers.

    Cart mass ``mc``, pole mass ``mp`` (a point mass at distance ``l`` from the pivot), ``l``,
    and gravity are set from the problem, the timestep from ``timestep`` (default ``problem.dt``).
    """
    problem = get_system("cartpole") if problem is None else problem
    p = problem.parameters
    spec = mujoco.MjSpec.from_file(str(asset_path("cartpole.xml")))
    set_physics_options(spec, problem.dt if timestep is None else timestep, p["g"])
    length = float(p["l"])
    cart = spec.body("cart")
    cart.mass = float(p["mc"])
    cart.ipos = [0.0, 0.0, 0.0]
    pole = spec.body("pole")
    pole.pos = [0.0, 0.0, 0.0]
    pole.mass = float(p["mp"])
    pole.ipos = [0.0, 0.0, length]
    pole.iquat = [1.0, 0.0, 0.0, 0.0]
    spec.geom("rod").fromto = [0.0, 0.0, 0.0, 0.0, 0.0, length]
    spec.geom("bob").pos = [0.0, 0.0, length]
    spec.joint("theta").ref = np.pi
    spec.joint("theta").pos = [0.0, 0.0, 0.0]
    return spec


def cartpole_model(problem: ControlProblem | None = None, timestep: float | None = None) -> mujoco.MjModel:
    """The compiled cart-pole model; see :func:`cartpole_spec`."""
    return cartpole_spec(problem, timestep).compile()


@env_manual("cartpole", timestep=DEFAULT_TIMESTEP, control_period=DEFAULT_CONTROL_PERIOD)
class CartpoleEnv(ControlEnv):
    """Cart-pole with a force on the cart and a torque at the pivot (docs/spec.md section 3).

    ## Description

    A cart of mass ``mc = 5`` moves on a rail (slide x); a pole carries a point mass
    ``mp = 1`` at ``l = 0.9`` from the pivot (the spec's equations are those of a point mass on a
    massless rod; the pole's inertia about the pivot axis is ``1e-12``). ``F`` pushes the cart and
    ``tau`` turns the pole at the pivot, reacting on the cart. ``theta = 0`` hangs down, positive
    counter-clockwise in the x-z view (the bob moves to +x); the goal is upright,
    ``theta = pi``, which is the model's exact reference pose. RK4 with a 5 ms timestep
    (``timestep=1e-3`` integrates at the spec's ``dt`` instead), no contacts.

    ## Observation space

    ``Box(-inf, inf, (4,), float64)`` (float32 with ``dtype="float32"``): the spec's state
    ``[x, dx, theta, dtheta]`` (m, m/s, rad, rad/s), read from the joints ``x`` and ``theta`` by name.

    ## Action space

    ``Box(lims)``, float64: ``[F, tau]`` in N and N m, each in ``[-9, 9]``; with
    ``normalize_actions=True``, ``Box(-1, 1, (2,))`` mapped onto them. Actions are clipped to the box;
    a non-finite entry or a wrong shape raises ``ValueError``.

    {control_period}
    {reward}
    ## Starting state

    Uniform in the spec's ``state_bounds`` clipped to ``limits`` (drawn with ``np_random``), or exactly
    ``options["state"]`` (shape (4,), finite, inside ``limits``).

    ## Episode end

    Terminated when the state leaves the spec's ``limits`` (bounds included):
    ``x in [-1.5, 1.5]``, ``dx in [-3, 3]``, ``theta in [0, 2 pi]``, ``dtheta in [-3, 3]``.
    Truncated after 4 s (``horizon`` control steps).

    ## Arguments

    ``gym.make("PolicyDecomp-Cartpole-v0", control_period=0.02, timestep=5e-3, leaving_charge="discounted",
    discount=0.99, dtype="float64", normalize_actions=False, terminate_outside_limits=True, horizon=None,
    render_mode=None, width=640, height=480, camera="side")``

    - ``timestep``: the RK4 physics step in seconds, 5 ms by default (the spec's ``dt`` is 1 ms; five RK4
      steps of 1 ms agree with one of 5 ms to 7e-9 over 4 s). The control period is a multiple of it:
      20 ms by default, 5 ms (one physics step) in the closed-loop checks. The spec's LQR gain (fastest pole
      14 rad/s) tolerates holds up to 99 ms.
    {common_arguments}
    - ``width``, ``height``, ``camera``: frame size and model camera for rendering.

    Unknown keyword arguments raise ``TypeError``.

    {version_history}
    """

    def __init__(self, *, timestep: float = DEFAULT_TIMESTEP, camera: str = "side", **options) -> None:
        problem = get_system("cartpole")
        model = cartpole_model(problem, _positive_float("timestep", timestep))
        super().__init__(problem, model, default_control_period=DEFAULT_CONTROL_PERIOD, camera=camera, **options)
        jx, jt = self.model.joint("x"), self.model.joint("theta")
        self._q = (int(jx.qposadr[0]), int(jt.qposadr[0]))
        self._v = (int(jx.dofadr[0]), int(jt.dofadr[0]))

    def _read_state(self) -> np.ndarray:
        q, v = self.data.qpos, self.data.qvel
        return np.array([q[self._q[0]], v[self._v[0]], q[self._q[1]], v[self._v[1]]])

    def _write_state(self, x: np.ndarray) -> None:
        self.data.qpos[self._q[0]], self.data.qvel[self._v[0]] = x[0], x[1]
        self.data.qpos[self._q[1]], self.data.qvel[self._v[1]] = x[2], x[3]

    def _read_derivative(self) -> np.ndarray:
        v, a = self.data.qvel, self.data.qacc
        return np.array([v[self._v[0]], a[self._v[0]], v[self._v[1]], a[self._v[1]]])
