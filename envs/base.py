"""A small base class for the MuJoCo control envs, written on ``mujoco`` directly.

It is not ``gymnasium.envs.mujoco.MujocoEnv``: that class resolves relative asset paths inside
Gymnasium's own package, needs ``imageio`` and reads states as raw ``qpos``/``qvel``. Here every
env speaks the spec's state vector (names, order, units of its :class:`~decomp_gym.systems.ControlProblem`)
and the spec's inputs in physical units; the MuJoCo model is an implementation detail behind a few hooks:

- :meth:`ControlEnv._write_state` maps a spec state to ``qpos``/``qvel`` (the inverse map, used by
  ``reset``),
- :meth:`ControlEnv._read_state` maps ``qpos``/``qvel`` back to the spec state,
- :meth:`ControlEnv._read_derivative` maps ``qvel``/``qacc`` to the spec's state derivative (velocity
  kinematics),
- :meth:`ControlEnv._ctrl` maps the spec's inputs to ``ctrl``,
- :meth:`ControlEnv._terminated` decides termination.

The reward, shared by every env, is in :mod:`decomp_gym.costs`. Rendering never ends the process:
``render_mode="human"`` without a display warns once and shows nothing, and ``rgb_array`` runs headless
(:mod:`decomp_gym.envs.gl` picks EGL or OSMesa when ``MUJOCO_GL`` is unset and there is no display).
"""

from __future__ import annotations

import importlib
import math
import os
import time
import warnings
from pathlib import Path
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from decomp_gym._validate import check_int
from decomp_gym.costs import cost_scale, discounted_leaving_charge, leaving_penalty, start_box, worst_stage_cost
from decomp_gym.policies import unit_to_input
from decomp_gym.systems import ControlProblem, get_system

__all__ = [
    "ASSETS_DIR",
    "ControlEnv",
    "DEFAULT_DISCOUNT",
    "DEFAULT_LEAVING_CHARGE",
    "EPISODE_SECONDS",
    "LEAVING_CHARGES",
    "RENDER_MODES",
    "physics_steps_per_control_step",
    "asset_path",
    "check_no_passive_terms",
    "set_physics_options",
    "display_available",
    "env_manual",
]

#: Folder of the MJCF files, found next to this module (package data ``assets/*.xml``).
ASSETS_DIR = Path(__file__).resolve().parent / "assets"

#: Episode length of the registered envs, in seconds.
EPISODE_SECONDS = 4.0

RENDER_MODES = ("human", "rgb_array")

#: What the step that leaves the allowed box is charged (the envs' *Reward* section).
LEAVING_CHARGES = ("remaining", "discounted")

#: The charge by default.
DEFAULT_LEAVING_CHARGE = "discounted"

#: The learner's discount per control step that ``leaving_charge="discounted"`` is sized for (SB3's default).
DEFAULT_DISCOUNT = 0.99

#: How far a control period may be from a whole number of physics steps, relative to the step.
_PERIOD_TOLERANCE = 1e-9


def asset_path(name: str) -> Path:
    """Absolute path of an MJCF file in ``assets/``.

    Raises
    ------
    FileNotFoundError
        If there is no such file.
    """
    path = ASSETS_DIR / name
    if not path.is_file():
        raise FileNotFoundError(f"no MJCF asset {name!r} in {ASSETS_DIR}")
    return path


#: Pipeline stages the models never use (no contacts, constraints, limits, sensors or damping): skipping
#: them changes no number and saves about 10% of an ``mj_step``.
_UNUSED_STAGES = (
    "mjDSBL_CONTACT",
    "mjDSBL_CONSTRAINT",
    "mjDSBL_EQUALITY",
    "mjDSBL_FRICTIONLOSS",
    "mjDSBL_LIMIT",
    "mjDSBL_WARMSTART",
    "mjDSBL_MIDPHASE",
    "mjDSBL_FILTERPARENT",
    "mjDSBL_EULERDAMP",
    "mjDSBL_SENSOR",
)


def set_physics_options(spec: mujoco.MjSpec, timestep: float, gravity: float) -> None:
    """Options shared by every model: RK4 at ``timestep``, gravity ``-gravity e_z``, no contacts."""
    spec.option.timestep = float(timestep)
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_RK4
    spec.option.gravity = [0.0, 0.0, -float(gravity)]
    for flag in _UNUSED_STAGES:
        spec.option.disableflags |= int(getattr(mujoco.mjtDisableBit, flag))


def display_available() -> bool:
    """Whether a window can be opened: GLFW initialises (it fails, without ending the process, headless)."""
    try:
        import glfw  # a dependency of mujoco
    except ImportError:
        return False
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # glfw reports a missing display as a GLFWError warning
        try:
            return bool(glfw.init())
        except Exception:  # noqa: BLE001 - any failure means: no window
            return False


def check_no_passive_terms(model: mujoco.MjModel) -> None:
    """Raise if the model has joint damping, armature, friction loss or springs.

    The envs' physics must equal the analytic model, which has none of them.
    """
    for field in ("dof_damping", "dof_armature", "dof_frictionloss"):
        values = getattr(model, field)
        if np.any(values != 0):
            raise ValueError(f"the model has non-zero {field}: {values.tolist()}")
    if np.any(model.jnt_stiffness != 0) or np.any(model.tendon_stiffness != 0) or np.any(model.tendon_damping != 0):
        raise ValueError("the model has joint or tendon springs or tendon damping")


def _positive_int(name: str, value) -> int:
    return check_int(name, value, minimum=1)


# ---------------------------------------------------------------------------- the envs' manual
_CONTROL_PERIOD_DOC = """    ## Control period

    Each action is held for ``control_period`` seconds ({period_ms:g} ms by default) while the physics keep
    their RK4 step ``timestep`` ({timestep_ms:g} ms): a control step is ``frame_skip`` physics steps
    ({frame_skip} by default; ``frame_skip`` is an alias of ``control_period``, as in Gymnasium's MuJoCo
    envs). An episode lasts 4 s at any period: the env truncates it after ``horizon`` control steps
    ({horizon} at the default period), and no ``max_episode_steps`` is registered. The default period is
    the one to learn at: with SB3's discount 0.99 an agent sees {lookahead:g} s ahead (0.1 s at 1 ms).
    The project's DP policies and the spec's LQR gain are designed for {closed_ms:g} ms, the period of its
    closed-loop checks: ``gym.make(system.env_id, **system.env_kwargs)`` with
    ``system = decomp_gym.get_system("{system}")`` makes the env at that period (``rollout``, ``basin --env``
    and ``render`` do so). At the default period use the LQR designed for the hold,
    ``decomp_gym.policies.lqr(env, control_period=env.unwrapped.dt)``.

"""

_REWARD_DOC = """    ## Reward

    The integral of the spec's stage cost ``c = (x-x_d)'Q(x-x_d) + (u-u0)'R(u-u0)`` over the control step,
    normalised: the sum over the step's physics steps ``j`` of ``-c(x_j, u) / cost_scale``, with ``x_j`` the
    state where physics step ``j`` starts and ``u`` the applied input (clipped to ``lims``). A control step
    thus pays the sum of what ``frame_skip=1`` pays over the same time, and returns compare across periods.
    ``env.unwrapped.cost_scale`` is the mean of ``c(x, u0)`` over starts uniform in ``state_bounds`` clipped
    to ``limits`` ({scale:.4g}): a physics step from a typical start pays about -1 and one at the goal 0, on
    every robot alike. ``info["cost"]`` keeps the raw control cost of the step, ``sum_j c(x_j, u) timestep``.

    Leaving the allowed region ends the episode with a charge in the reward (``info["penalty"]``), in units
    of ``worst_cost / cost_scale`` ({worst_ratio:.4g}), the largest normalised stage cost anywhere in the
    region with any input in ``lims``, picked by ``leaving_charge``:

    - ``"discounted"`` (default): a one-off ``worst_cost / cost_scale * frame_skip / (1 - discount)``
      ({discounted:.4g} at the default period and ``discount=0.99``): the worst reward of a control step,
      paid for ever and discounted. A learner whose discount per control step is at most ``discount``
      values any stay above it, so **staying returns more than leaving**. The charge is the same on every
      step, as the observation shows no clock.
    - ``"remaining"``: the worst stage cost for every physics step left in the episode,
      ``worst_cost / cost_scale * (horizon * frame_skip - j)`` on physics step ``j`` (0-based; at least
      one step's worth): staying returns more than leaving for any discount, but the charge falls with
      time the agent cannot see, from {remaining:.4g} at the start. Until issue 29 it was the only charge.

    ``docs/envs.md`` shows how each trains PPO and SAC (``benchmarks/rl_control.py``).

"""

_ARGUMENTS_DOC = """    - ``control_period``: seconds each action is held, a whole number of physics steps (see *Control
      period*); ``frame_skip``: the same in physics steps. Give one, or both if they agree.
    - ``leaving_charge``: ``"discounted"`` (default) or ``"remaining"``, and ``discount`` (0.99): the
      learner's discount per control step that the discounted charge is sized for (see *Reward*).
    - ``dtype``: ``"float64"`` (default) or ``"float32"``, the dtype of both spaces and the observations.
      The physics and ``info`` stay float64.
    - ``normalize_actions``: False (default) takes the spec's inputs in physical units, clipped to ``lims``;
      True takes actions in ``[-1, 1]`` and maps them piecewise linearly onto ``lims`` with ``0`` at the
      equilibrium ``u0`` (:func:`decomp_gym.policies.unit_to_input`; on the biped the middle of ``lims``
      is not ``u0``, so ``RescaleAction`` would push it off the ground at action 0). Physical units stay
      the default because the observation and the action are the spec's state and input, which the LQR, the
      DP policies and the closed-loop code speak; ``decomp_gym.policies.lqr(env)`` and
      ``DecomposedPolicy.as_callable(env)`` follow the env's choice. ``info["action"]`` is always the
      applied input in physical units.
    - ``terminate_outside_limits``: True (default) ends an episode on leaving the allowed region, with
      the charge above; False lets it run on (``info["outside_limits"]`` flags the steps outside,
      the spec's ``limits`` then only bound the DP grid), and only a non-finite state ends it.
    - ``horizon``: the episode length in control steps, after which the env truncates ({horizon} by
      default: 4 s); the ``"remaining"`` charge counts it. ``gym.make(..., max_episode_steps=N)`` can
      only shorten an episode; pass ``horizon=N`` to lengthen one.
    - ``render_mode``: ``"rgb_array"`` or ``"human"``. ``rgb_array`` renders offscreen; with
      ``MUJOCO_GL`` unset and no display, ``import decomp_gym`` sets it to ``egl`` (else ``osmesa``).
      A 640 x 480 frame costs about 60-200 ms with software EGL on a 2-core machine without a GPU
      (about 10-35 ms at 160 x 120). ``"human"`` opens MuJoCo's viewer, at most in real time; without
      a display it warns once and shows nothing. ``metadata["render_fps"]`` is ``1 / dt`` ({fps} at the
      default period), so ``RecordVideo`` (``pip install "decomp_gym[video]"``), one frame per control
      step, plays in real time; at finer periods :class:`decomp_gym.envs.RealTimeVideo` keeps a frame every
      ``k``-th step for about 50 fps.
"""

_VERSION_DOC = """    ## Version history

    - v0: initial version. In 0.1.0 the reward at first was the raw ``-c(x, u) dt`` with no charge for
      leaving (random actions then out-returned the LQR). Until 0.2.0 the control period was the
      closed-loop period, the reward of a step ``-c(x_k, u_k) / cost_scale`` at its start only, the only
      charge ``"remaining"``, and ``max_episode_steps`` was registered. The ids were kept, as nothing was
      released.
"""


def env_manual(system: str, *, timestep: float, control_period: float, region=None, **system_kwargs):
    """Class decorator: fill an env docstring's shared sections with its problem's numbers.

    The placeholders ``{control_period}``, ``{reward}``, ``{common_arguments}`` and ``{version_history}``
    (each alone on a line) become the control period, the reward, the arguments every control env takes,
    and the version history, with the numbers of the default ``control_period`` on physics steps of
    ``timestep``. ``region(problem)`` gives the allowed box when it is not ``limits``.
    """

    def decorate(cls):
        problem = get_system(system, **system_kwargs)
        box = problem.limits if region is None else region(problem)
        skip = int(round(control_period / timestep))
        horizon = max(1, int(round(EPISODE_SECONDS / control_period)))
        ratio = worst_stage_cost(problem, box) / cost_scale(problem)
        values = {
            "system": system,
            "scale": cost_scale(problem),
            "worst_ratio": ratio,
            "discounted": discounted_leaving_charge(ratio * skip, DEFAULT_DISCOUNT),
            "remaining": ratio * horizon * skip,
            "horizon": horizon,
            "frame_skip": skip,
            "period_ms": 1e3 * control_period,
            "timestep_ms": 1e3 * timestep,
            "closed_ms": 1e3 * float(problem.env_kwargs.get("control_period", problem.dt)),
            "lookahead": control_period / (1.0 - DEFAULT_DISCOUNT),
            "fps": int(round(1.0 / control_period)),
        }
        doc = cls.__doc__
        if doc is None:  # python -OO
            return cls
        sections = (
            ("control_period", _CONTROL_PERIOD_DOC),
            ("reward", _REWARD_DOC),
            ("common_arguments", _ARGUMENTS_DOC),
            ("version_history", _VERSION_DOC),
        )
        for key, text in sections:
            placeholder = "    {" + key + "}\n"
            if placeholder not in doc:
                raise ValueError(f"{cls.__name__}'s docstring has no {{{key}}} line")
            doc = doc.replace(placeholder, text.format(**values))
        cls.__doc__ = doc
        return cls

    return decorate


def physics_steps_per_control_step(
    timestep: float, control_period: float | None, frame_skip: int | None, default_control_period: float
) -> int:
    """Physics steps per control step from ``control_period`` (seconds) or its alias ``frame_skip`` (steps).

    With neither, ``default_control_period``. A period must be a whole number of physics steps.

    Raises
    ------
    ValueError
        If a period is not a positive whole multiple of ``timestep``, ``frame_skip`` is not a positive
        integer, or the two are given and disagree.
    """
    skip = None if frame_skip is None else _positive_int("frame_skip", frame_skip)
    period = control_period
    if period is None and skip is None:
        period = default_control_period
    if period is not None:
        name = "control_period" if control_period is not None else "the default control period"
        period = _positive_float(name, period)
        if not math.isfinite(period):
            raise ValueError(f"{name} must be a finite number of seconds, got {period!r}")
        steps = round(period / timestep)
        if steps < 1 or abs(steps * timestep - period) > _PERIOD_TOLERANCE * timestep * max(steps, 1):
            raise ValueError(
                f"{name} must be a whole number of physics steps of {timestep:g} s, got {period!r} s "
                f"({period / timestep:.6g} steps)"
            )
        if skip is not None and skip != steps:
            raise ValueError(
                f"frame_skip={skip} and control_period={period!r} disagree: the period is {steps} physics steps "
                f"of {timestep:g} s; give one of them"
            )
        return int(steps)
    return skip


def _float_dtype(dtype) -> np.dtype:
    """``float64`` or ``float32`` (a numpy dtype, a type or its name); ``ValueError`` otherwise."""
    try:
        found = np.dtype(dtype)
    except TypeError as exc:
        raise ValueError(f"dtype must be float64 or float32, got {dtype!r}") from exc
    if found not in (np.dtype(np.float64), np.dtype(np.float32)):
        raise ValueError(f"dtype must be float64 or float32, got {dtype!r}")
    return found


def _positive_float(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) or not value > 0:
        raise ValueError(f"{name} must be a positive number of seconds, got {value!r}")
    return float(value)


class ControlEnv(gym.Env[np.ndarray, np.ndarray]):
    """Base class of the control envs: one MuJoCo model of one :class:`ControlProblem`.

    Subclasses build the model, then call this ``__init__``; they implement the hooks
    :meth:`_write_state`, :meth:`_read_state` and :meth:`_read_derivative`, and may override
    :meth:`_ctrl`, :meth:`_hold`, :meth:`_physics_step`, :meth:`_terminated` and :meth:`_check_state`.

    Parameters
    ----------
    problem : ControlProblem
        Names, costs, boxes and the analytic dynamics; the env's numbers all come from it.
    model : mujoco.MjModel
        The compiled model. Its timestep is the physics step; a control step is ``frame_skip`` of them.
    default_control_period : float
        The control period in seconds when neither ``control_period`` nor ``frame_skip`` is given.
    control_period : float, optional
        Seconds each action is held, a whole number of physics steps; ``dt`` is this period.
    frame_skip : int, optional
        The same in physics steps (Gymnasium's name); with ``control_period`` too, they must agree.
    render_mode : {None, "human", "rgb_array"}
        ``"rgb_array"`` renders offscreen with :class:`mujoco.Renderer` (headless with ``MUJOCO_GL=egl``);
        ``"human"`` opens :func:`mujoco.viewer.launch_passive`.
    width, height : int
        Size of the ``rgb_array`` frames in pixels.
    camera : str
        Name of the model camera used for rendering.
    input_actuators : dict, optional
        For each input name, the ``(actuator name, coefficient)`` pairs it drives; by default each
        input drives the actuator of the same name with coefficient 1.
    terminate_outside_limits : bool
        True (default): leaving the allowed box ends the episode, with the leaving charge.
        False: episodes run on past it (the box then only bounds the DP grid); only a non-finite state
        ends one. ``info["outside_limits"]`` says where the state is.
    region : array (n, 2), optional
        The allowed box; ``problem.limits`` by default.
    horizon : int, optional
        Episode length in control steps, after which ``step`` truncates; 4 s by default.
    leaving_charge : {"discounted", "remaining"}
        The charge for leaving the box (:func:`decomp_gym.costs.discounted_leaving_charge`,
        :func:`decomp_gym.costs.leaving_penalty`; the subclasses' *Reward* section).
    discount : float
        The learner's discount per control step that the ``"discounted"`` charge is sized for, in (0, 1).
    dtype : {"float64", "float32"}
        dtype of the spaces and of the observations.
    normalize_actions : bool
        Actions in ``[-1, 1]``, mapped onto ``lims`` by :func:`decomp_gym.policies.unit_to_input`.

    Raises
    ------
    ValueError
        For a period that is not a whole number of physics steps, disagreeing ``control_period`` and
        ``frame_skip``, an unknown charge, a discount outside (0, 1), another dtype, a bad box or camera.
    TypeError
        For a ``problem`` that is not a ControlProblem or flags that are not bools.
    """

    metadata = {"render_modes": list(RENDER_MODES), "render_fps": 50}

    def __init__(
        self,
        problem: ControlProblem,
        model: mujoco.MjModel,
        *,
        default_control_period: float,
        control_period: float | None = None,
        frame_skip: int | None = None,
        render_mode: str | None = None,
        width: int = 640,
        height: int = 480,
        camera: str,
        input_actuators: dict[str, list[tuple[str, float]]] | None = None,
        terminate_outside_limits: bool = True,
        region=None,
        horizon: int | None = None,
        leaving_charge: str = DEFAULT_LEAVING_CHARGE,
        discount: float = DEFAULT_DISCOUNT,
        dtype="float64",
        normalize_actions: bool = False,
    ) -> None:
        if not isinstance(problem, ControlProblem):
            raise TypeError(f"problem must be a ControlProblem, got {type(problem).__name__}")
        if render_mode is not None and render_mode not in RENDER_MODES:
            raise ValueError(f"render_mode must be None or one of {list(RENDER_MODES)}, got {render_mode!r}")
        self.problem = problem
        self.model = model
        self.data = mujoco.MjData(model)
        self.timestep = float(model.opt.timestep)
        self.frame_skip = physics_steps_per_control_step(
            self.timestep, control_period, frame_skip, default_control_period
        )
        self._dt = self.timestep * self.frame_skip
        default_horizon = max(1, int(round(EPISODE_SECONDS / self._dt)))
        self._horizon = default_horizon if horizon is None else _positive_int("horizon", horizon)
        if leaving_charge not in LEAVING_CHARGES:
            raise ValueError(f"leaving_charge must be one of {list(LEAVING_CHARGES)}, got {leaving_charge!r}")
        self.leaving_charge = leaving_charge
        if isinstance(discount, (bool, np.bool_)) or not isinstance(discount, (int, float, np.integer, np.floating)):
            raise ValueError(f"discount must be a number in (0, 1), got {discount!r}")
        if not 0.0 < float(discount) < 1.0:
            raise ValueError(f"discount must be a number in (0, 1), got {discount!r}")
        self.discount = float(discount)
        self.dtype = _float_dtype(dtype)
        if not isinstance(normalize_actions, (bool, np.bool_)):
            raise TypeError(f"normalize_actions must be a bool, got {normalize_actions!r}")
        self.normalize_actions = bool(normalize_actions)
        self.render_mode = render_mode
        self.width = _positive_int("width", width)
        self.height = _positive_int("height", height)
        self.camera = str(camera)
        self._camera_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, self.camera)
        if self._camera_id < 0:
            cams = [model.camera(i).name for i in range(model.ncam)]
            raise ValueError(f"unknown camera {camera!r}; the model has {cams}")
        check_no_passive_terms(model)
        # a recorded video plays in real time: one frame per control step (RealTimeVideo thins finer periods)
        self.metadata = {**type(self).metadata, "render_fps": int(round(1.0 / self.dt))}
        if not isinstance(terminate_outside_limits, (bool, np.bool_)):
            raise TypeError(f"terminate_outside_limits must be a bool, got {terminate_outside_limits!r}")
        self.terminate_outside_limits = bool(terminate_outside_limits)

        n, m = problem.n, problem.m
        self._limits = np.array(problem.limits if region is None else region, dtype=np.float64)
        if self._limits.shape != (n, 2) or not np.all(self._limits[:, 0] < self._limits[:, 1]):
            raise ValueError(f"region must be an ({n}, 2) box with lower < upper bounds, got {self._limits.tolist()}")
        self._start_box = start_box(problem)
        self._lims = np.array(problem.lims, dtype=np.float64)
        self._lo, self._hi = self._lims[:, 0].copy(), self._lims[:, 1].copy()
        self._limits_lo, self._limits_hi = self._limits[:, 0].copy(), self._limits[:, 1].copy()
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(n,), dtype=self.dtype)
        if self.normalize_actions:
            self.action_space = spaces.Box(-1.0, 1.0, shape=(m,), dtype=self.dtype)
        else:
            self.action_space = spaces.Box(self._lo.astype(self.dtype), self._hi.astype(self.dtype), dtype=self.dtype)
        self._input_matrix = self._build_input_matrix(input_actuators)
        self._identity_input = bool(np.array_equal(self._input_matrix, np.eye(model.nu, m)))

        #: ``c_ref`` and ``c_max`` of :mod:`decomp_gym.costs`.
        self.cost_scale = cost_scale(problem)
        self.worst_cost = worst_stage_cost(problem, self._limits)
        self._inv_scale = 1.0 / self.cost_scale
        #: The one-off charge of ``leaving_charge="discounted"``: the worst reward of a control step, for ever.
        self._discounted_charge = discounted_leaving_charge(
            self.worst_cost * self._inv_scale * self.frame_skip, self.discount
        )
        self._goal = np.array(problem.goal, dtype=np.float64)
        self._u0 = np.array(problem.u0, dtype=np.float64)
        self._Q, self._R = np.array(problem.Q, dtype=np.float64), np.array(problem.R, dtype=np.float64)
        self._Q_diag = np.diag(self._Q).copy() if np.count_nonzero(self._Q - np.diag(np.diag(self._Q))) == 0 else None
        self._R_diag = np.diag(self._R).copy() if np.count_nonzero(self._R - np.diag(np.diag(self._R))) == 0 else None
        self._steps = 0
        self._fine_steps = 0
        self._starts = np.empty((self.frame_skip, n))

        self._renderer: mujoco.Renderer | None = None
        self._no_display = False
        self._viewer: Any = None
        self._last_render_time: float | None = None
        self._x = np.array(problem.goal, dtype=np.float64)

    # ------------------------------------------------------------------ properties
    @property
    def dt(self) -> float:
        """Control period in seconds: ``frame_skip * model.opt.timestep``."""
        return self._dt

    @property
    def horizon(self) -> int:
        """Episode length in control steps, after which ``step`` truncates: the ``horizon`` argument, by
        default 4 s. The ``"remaining"`` leaving charge counts its physics steps, ``horizon * frame_skip``."""
        return self._horizon

    @property
    def region(self) -> np.ndarray:
        """The allowed box, shape (n, 2) (a copy): ``limits`` unless the env widens it."""
        return self._limits.copy()

    @property
    def state_names(self) -> tuple[str, ...]:
        """Names of the observation entries (the spec's state names)."""
        return self.problem.state_names

    @property
    def input_names(self) -> tuple[str, ...]:
        """Names of the action entries (the spec's input names)."""
        return self.problem.input_names

    # ------------------------------------------------------------------ hooks
    def _write_state(self, x: np.ndarray) -> None:
        """Write the spec state ``x`` into ``self.data.qpos``/``qvel`` (no forward call needed)."""
        raise NotImplementedError

    def _read_state(self) -> np.ndarray:
        """The spec state from ``self.data.qpos``/``qvel`` (must not rely on derived quantities)."""
        raise NotImplementedError

    def _read_derivative(self) -> np.ndarray:
        """The spec's state derivative from ``qvel``/``qacc`` after :func:`mujoco.mj_forward`."""
        raise NotImplementedError

    def _effective_input(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The input that acts at state ``x``; the identity except for the biped's contact switch."""
        return u

    def _ctrl(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """``ctrl`` for input ``u`` at state ``x``."""
        return self._input_matrix @ self._effective_input(x, u)

    def _hold(self, u: np.ndarray) -> None:
        """Set ``ctrl`` for a control step that holds ``u`` (zero-order hold) before its physics steps."""
        self.data.ctrl[:] = u if self._identity_input else self._ctrl(self._x, u)

    def _physics_step(self, x: np.ndarray, u: np.ndarray) -> None:
        """One physics step from state ``x`` with ``u`` held; ``ctrl`` was set by :meth:`_hold`."""
        mujoco.mj_step(self.model, self.data)

    def _check_state(self, x: np.ndarray) -> None:
        """Extra validation of an initial state; raise ``ValueError`` naming the rule."""

    def _hold_cost(self, X: np.ndarray, u: np.ndarray) -> float:
        """``sum_j c(X[j], u)``: the spec's stage cost summed over the states ``X (k, n)`` with one input ``u``."""
        D = X - self._goal
        e = u - self._u0
        state = (D * D) @ self._Q_diag if self._Q_diag is not None else np.einsum("ki,ij,kj->k", D, self._Q, D)
        control = e * e @ self._R_diag if self._R_diag is not None else e @ self._R @ e
        return float(state.sum() + len(X) * control)

    #: Whether :meth:`_terminated` may end an episode inside the box (the biped's lift-off rule).
    _extra_termination = False

    def _terminated(self, x: np.ndarray, inside: bool) -> bool:
        """Whether the step into ``x`` ends the episode: it left the box, or the state is not finite."""
        if inside:
            return False
        return self.terminate_outside_limits or not math.isfinite(float(x.sum()))

    def _after_observe(self, x: np.ndarray) -> None:
        """Called with each new observed state (e.g. to keep an angle unwrapped)."""

    # ------------------------------------------------------------------ helpers
    def _build_input_matrix(self, input_actuators) -> np.ndarray:
        model = self.model
        names = self.problem.input_names
        mapping = input_actuators or {name: [(name, 1.0)] for name in names}
        unknown = sorted(set(mapping) - set(names))
        if unknown:
            raise ValueError(f"input_actuators names unknown inputs {unknown}; inputs are {list(names)}")
        G = np.zeros((model.nu, len(names)))
        for j, name in enumerate(names):
            for act, coef in mapping.get(name, []):
                a = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, act)
                if a < 0:
                    raise ValueError(f"input {name!r} drives unknown actuator {act!r}")
                G[a, j] += coef
        idle = [model.actuator(a).name for a in range(model.nu) if not np.any(G[a])]
        if idle:
            raise ValueError(f"actuators {idle} are driven by no input")
        return G

    def _check_action(self, action) -> np.ndarray:
        """The action as a finite float array of shape (m,), not yet clipped; raise ``ValueError`` otherwise."""
        if type(action) is np.ndarray and action.dtype == np.float64 and action.shape == self._lo.shape:
            if math.isfinite(action.sum()):  # the common case, checked in a few microseconds
                return action
        if np.iscomplexobj(action):
            raise ValueError(f"action must be real, got a complex value {action!r}")
        try:
            u = np.array(action, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"action must be numeric with shape ({self.problem.m},), got {action!r}") from exc
        if u.shape != (self.problem.m,):
            raise ValueError(
                f"action must have shape ({self.problem.m},) for inputs {list(self.problem.input_names)}, got shape {u.shape}"
            )
        if not math.isfinite(u.sum()):  # cheap test first: a nan or +-inf anywhere, or an overflow
            bad = np.flatnonzero(~np.isfinite(u))
            if bad.size:
                named = {self.problem.input_names[i]: float(u[i]) for i in bad}
                raise ValueError(f"action must be finite; got non-finite values {named}")
        return u

    def action_to_input(self, action) -> np.ndarray:
        """The spec's input (physical units, clipped to ``lims``) that ``step(action)`` applies.

        With ``normalize_actions`` the action is first clipped to ``[-1, 1]`` and mapped by
        :func:`decomp_gym.policies.unit_to_input` (``0`` is ``u0``, ``-1`` and ``1`` the bounds of ``lims``).

        Raises
        ------
        ValueError
            If the action has the wrong shape or a non-finite entry.
        """
        a = self._check_action(action)
        if self.normalize_actions:
            return unit_to_input(np.minimum(np.maximum(a, -1.0), 1.0), self._lims, self._u0)
        return np.minimum(np.maximum(a, self._lo), self._hi)

    def validate_state(self, x) -> np.ndarray:
        """Check a spec state for use as an initial state and return it as a float array.

        Raises
        ------
        ValueError
            If it is not numeric, has the wrong shape, is not finite, lies outside ``limits``, or
            breaks a system-specific rule; the message names the offending entries.
        """
        names = self.problem.state_names
        try:
            arr = np.array(x, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"state must be numeric with shape ({len(names)},), got {x!r}") from exc
        if arr.shape != (len(names),):
            raise ValueError(f"state must have shape ({len(names)},) for states {list(names)}, got shape {arr.shape}")
        bad = ~np.isfinite(arr)
        if np.any(bad):
            raise ValueError(f"state must be finite; got { ({names[i]: float(arr[i]) for i in np.flatnonzero(bad)}) }")
        lo, hi = self._limits[:, 0], self._limits[:, 1]
        out = np.flatnonzero((arr < lo) | (arr > hi))
        if out.size:
            detail = ", ".join(f"{names[i]}={arr[i]:.6g} not in [{lo[i]:.6g}, {hi[i]:.6g}]" for i in out)
            raise ValueError(f"state must lie inside the limits box (the env's allowed region): {detail}")
        self._check_state(arr)
        return arr

    def _sample_state(self) -> np.ndarray:
        # state_bounds clipped to limits (the quadcopter's +-pi/4 on phi, theta exceed limits' +-0.7)
        return self.np_random.uniform(self._start_box[:, 0], self._start_box[:, 1])

    def _set_state(self, x: np.ndarray) -> None:
        mujoco.mj_resetData(self.model, self.data)
        self._write_state(x)
        self.data.ctrl[:] = 0.0
        mujoco.mj_forward(self.model, self.data)
        self._after_observe(x)
        self._x = self._read_state()

    # ------------------------------------------------------------------ public API
    def state(self) -> np.ndarray:
        """The current spec state vector (a fresh array), in the problem's order and units."""
        return self._read_state()

    def state_derivative(self, x, u) -> np.ndarray:
        """The spec's ``dx/dt`` as MuJoCo computes it at state ``x`` and input ``u``.

        Sets the state, the controls (``u`` is used as given, not clipped), runs
        :func:`mujoco.mj_forward` and maps ``qvel``/``qacc`` to the spec state derivative. It
        overwrites the simulator state: call :meth:`reset` before stepping again.

        Parameters
        ----------
        x : array, shape (n,)
            spec state (any finite value; ``limits`` are not enforced here).
        u : array, shape (m,)
            spec input in physical units.
        """
        x = np.array(x, dtype=np.float64)
        u = np.array(u, dtype=np.float64)
        if x.shape != (self.problem.n,) or u.shape != (self.problem.m,):
            raise ValueError(
                f"x and u must have shapes ({self.problem.n},) and ({self.problem.m},), got {x.shape} and {u.shape}"
            )
        mujoco.mj_resetData(self.model, self.data)
        self._write_state(x)
        self.data.ctrl[:] = self._ctrl(x, u)
        mujoco.mj_forward(self.model, self.data)
        self._after_observe(x)
        self._x = self._read_state()
        return self._read_derivative()

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start an episode.

        Parameters
        ----------
        seed : int, optional
            Seeds ``self.np_random``, which draws the initial state.
        options : dict, optional
            ``{"state": x}`` starts at exactly the spec state ``x`` (validated: shape, finite, inside
            ``limits``); without it the initial state is uniform in the problem's ``state_bounds``
            intersected with ``limits``.

        Returns
        -------
        observation : ndarray, shape (n,)
        info : dict
            Empty.

        Raises
        ------
        ValueError
            For unknown option keys or an invalid ``options["state"]``.
        """
        super().reset(seed=seed)
        if options is None:
            options = {}
        if not isinstance(options, dict):
            raise ValueError(f"options must be a dict or None, got {type(options).__name__}")
        unknown = sorted(set(options) - {"state"})
        if unknown:
            raise ValueError(f"unknown reset options {unknown}; known: ['state']")
        x = options.get("state")
        x = self._sample_state() if x is None else self.validate_state(x)
        self._set_state(x)
        self._steps = 0
        self._fine_steps = 0
        if self.render_mode == "human":
            self.render()
        return self._observe(self._x), {}

    def step(self, action):
        """Hold the input of ``action`` for one control period ``dt`` (``frame_skip`` physics steps).

        Returns
        -------
        observation : ndarray, shape (n,)
            The spec state after the step, or where it left the allowed box if it did so within the step.
        reward : float
            The sum over the step's physics steps ``j`` of ``-c(x_j, u) / cost_scale``, with ``x_j`` the state
            where physics step ``j`` starts and ``u`` the applied input (:meth:`action_to_input`); so it
            equals the sum of the rewards of ``frame_skip`` steps at ``frame_skip=1``. On the step that ends
            the episode by leaving the allowed box it includes the leaving charge ``info["penalty"]`` (the
            class docstring's *Reward*).
        terminated : bool
            The state left the allowed box (``limits``; systems may add rules, see the class docstring),
            unless ``terminate_outside_limits=False``; always when it is not finite. The physics steps stop
            where it happened.
        truncated : bool
            True on step ``horizon`` of an episode (4 s at the default arguments) unless it terminated.
        info : dict
            ``cost``: the raw control cost of the step, the sum of ``c(x_j, u) * timestep`` (the
            closed-loop cost is the discounted sum of these); ``action``: the applied input, clipped to
            ``lims`` in physical units; ``time``: simulated time; ``outside_limits``: whether the new state
            is outside the allowed box; ``penalty`` (only on a terminating step): the leaving charge
            included in the reward.

        Raises
        ------
        ValueError
            If the action has the wrong shape or a non-finite entry.
        """
        u = self.action_to_input(action)
        x = self._x
        self._hold(u)
        terminated = False
        lo, hi = self._limits_lo, self._limits_hi
        starts = self._starts  # the state where each physics step starts, for the cost below
        taken = 0
        while taken < self.frame_skip:
            starts[taken] = x
            self._physics_step(x, u)
            x = self._read_state()
            self._after_observe(x)
            taken += 1
            inside = bool((x >= lo).all() and (x <= hi).all())
            terminated = self._terminated(x, inside) if (self._extra_termination or not inside) else False
            if terminated:
                break
        self._fine_steps += taken
        self._x = x
        cost = self._hold_cost(starts[:taken], u)
        reward = -cost * self._inv_scale
        info = {"cost": cost * self.timestep, "action": u, "time": self.data.time, "outside_limits": not inside}
        if terminated:
            penalty = self._leaving_charge()
            reward -= penalty
            info["penalty"] = penalty
        self._steps += 1
        truncated = not terminated and self._steps >= self._horizon
        if self.render_mode == "human":
            self.render()
        return self._observe(x), reward, terminated, truncated, info

    def _leaving_charge(self) -> float:
        """The charge of the physics step just taken, which left the box (``leaving_charge``, *Reward*)."""
        if self.leaving_charge == "discounted":
            return self._discounted_charge
        # the worst stage cost for every physics step left, this one included (0-based index fine_steps - 1)
        return leaving_penalty(self.worst_cost * self._inv_scale, self._horizon * self.frame_skip, self._fine_steps - 1)

    def _observe(self, x: np.ndarray) -> np.ndarray:
        return x.copy() if self.dtype == np.float64 else x.astype(self.dtype)

    # ------------------------------------------------------------------ rendering
    def render(self):
        """Render the current state.

        Returns
        -------
        ndarray of uint8, shape (height, width, 3), or None
            The frame for ``render_mode="rgb_array"``; None for ``"human"`` (and with a warning when
            no render mode was given).

        Notes
        -----
        ``"human"`` without a display (GLFW cannot start) warns once and shows nothing, so that
        e.g. Gymnasium's ``check_env`` runs headless; so does a viewer that fails to launch (macOS
        without ``mjpython``). ``rgb_array`` needs an offscreen GL context: with ``MUJOCO_GL`` unset and
        no display, :mod:`decomp_gym.envs.gl` has chosen EGL or OSMesa; a context that cannot be made
        raises :class:`gymnasium.error.DependencyNotInstalled`.
        """
        if self.render_mode is None:
            gym.logger.warn(
                f"render() was called without a render mode; make the env with render_mode in {list(RENDER_MODES)}"
            )
            return None
        if self.render_mode == "rgb_array":
            mujoco.mj_forward(self.model, self.data)  # derived quantities after mj_step are one stage stale
            if self._renderer is None:
                self._renderer = self._make_renderer()
            self._renderer.update_scene(self.data, camera=self._camera_id)
            return self._renderer.render()
        if self._no_display:
            return None
        if self._viewer is None and not self._launch_viewer():
            return None
        mujoco.mj_forward(self.model, self.data)
        if self._viewer.is_running():
            self._viewer.sync()
        now = time.perf_counter()
        if self._last_render_time is not None:  # at most real time
            time.sleep(max(0.0, self.dt - (now - self._last_render_time)))
        self._last_render_time = time.perf_counter()
        return None

    def _make_renderer(self) -> mujoco.Renderer:
        vis = self.model.vis.global_
        vis.offwidth = max(int(vis.offwidth), self.width)
        vis.offheight = max(int(vis.offheight), self.height)
        try:
            return mujoco.Renderer(self.model, height=self.height, width=self.width)
        except Exception as exc:  # noqa: BLE001 - mujoco raises FatalError, ImportError or RuntimeError here
            backend = os.environ.get("MUJOCO_GL", "") or "glfw (MUJOCO_GL unset)"
            raise gym.error.DependencyNotInstalled(
                f"rgb_array rendering needs an OpenGL context and none could be made with MUJOCO_GL={backend}: {exc}. "
                "On a machine without a display set MUJOCO_GL=egl (or osmesa) before mujoco is imported."
            ) from exc

    def _launch_viewer(self) -> bool:
        """Open the passive viewer; on failure warn once, remember it and return False."""
        reason = None
        if not display_available():
            reason = "no display could be opened (GLFW failed to initialise)"
        else:
            try:
                viewer = importlib.import_module("mujoco.viewer")  # lazily: it needs a display
                self._viewer = viewer.launch_passive(self.model, self.data)
            except Exception as exc:  # noqa: BLE001 - e.g. RuntimeError on macOS outside mjpython
                reason = f"the MuJoCo viewer did not start ({type(exc).__name__}: {exc})"
        if reason is not None:
            self._no_display = True
            gym.logger.warn(
                f'render_mode="human": {reason}; nothing will be shown. Use render_mode="rgb_array" headless.'
            )
            return False
        self._viewer.cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._viewer.cam.fixedcamid = self._camera_id
        return True

    def __getstate__(self) -> dict:
        # the renderer and the viewer hold GL/GUI resources: a copy starts without them
        state = self.__dict__.copy()
        state["_renderer"] = None
        state["_viewer"] = None
        state["_last_render_time"] = None
        return state

    def close(self) -> None:
        """Release the renderer and the viewer; safe to call more than once."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        if self._viewer is not None:
            self._viewer.close()
            self._viewer = None
