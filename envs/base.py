"""A small base class for the MuJoCo control envs, written on ``mujoco`` directly.

It is not ``gymnasium.envs.mujoco.MujocoEnv``: that class resolves relative asset paths inside
Gymnasium's own package, needs ``imageio`` and reads states as raw ``qpos``/``qvel``. Here every
env speaks SPEC's state vector (names, order, units of its :class:`~decomp_gym.systems.ControlProblem`)
and SPEC's inputs in physical units; the MuJoCo model is an implementation detail behind a few hooks:

- :meth:`ControlEnv._write_state` maps a SPEC state to ``qpos``/``qvel`` (the inverse map, used by
  ``reset``),
- :meth:`ControlEnv._read_state` maps ``qpos``/``qvel`` back to the SPEC state,
- :meth:`ControlEnv._read_derivative` maps ``qvel``/``qacc`` to SPEC's state derivative (velocity
  kinematics),
- :meth:`ControlEnv._ctrl` maps SPEC's inputs to ``ctrl``,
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
from decomp_gym.costs import cost_scale, leaving_penalty, start_box, worst_stage_cost
from decomp_gym.systems import ControlProblem, get_system

__all__ = [
    "ASSETS_DIR",
    "ControlEnv",
    "EPISODE_SECONDS",
    "RENDER_MODES",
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
_REWARD_DOC = """    ## Reward

    ``-c(x, u) / cost_scale`` per step, with SPEC's stage cost
    ``c = (x-x_d)'Q(x-x_d) + (u-u0)'R(u-u0)`` (:meth:`ControlProblem.stage_cost`) at the state ``x``
    where the step starts and the clipped action ``u``. ``env.unwrapped.cost_scale`` is the mean of
    ``c(x, u0)`` over starts uniform in ``state_bounds`` clipped to ``limits`` ({scale:.4g}), so a step
    from a typical start pays about -1 and a step at the goal 0, on every robot alike.

    The step that ends the episode by leaving the allowed region pays, in addition,
    ``worst_cost / cost_scale * (horizon - k)`` (``info["penalty"]``), where ``worst_cost`` is the
    largest stage cost anywhere in the region with any input in ``lims`` ({worst:.4g}), ``horizon`` the
    episode length in steps ({horizon}) and ``k`` the index of this step (0 for the first). Staying
    inside would have cost at most that, so **staying always returns more than leaving**, for any
    discount factor. ``info["cost"]`` keeps the raw, unscaled control cost ``c(x, u) * dt`` of the step.

"""

_ARGUMENTS_DOC = """    - ``terminate_outside_limits``: True (default) ends an episode on leaving the allowed region, with
      the penalty above; False lets it run on (``info["outside_limits"]`` flags the steps outside,
      SPEC's ``limits`` then only bound the DP grid), and only a non-finite state ends it.
    - ``horizon``: the episode length in steps that the penalty counts ({horizon} by default, the
      registered ``max_episode_steps``); pass the same number as ``max_episode_steps`` when you change it.
    - ``render_mode``: ``"rgb_array"`` or ``"human"``. ``rgb_array`` renders offscreen; with
      ``MUJOCO_GL`` unset and no display, ``import decomp_gym`` sets it to ``egl`` (else ``osmesa``).
      A 640 x 480 frame costs about 60-200 ms with software EGL on a 2-core machine without a GPU
      (about 10-35 ms at 160 x 120). ``"human"`` opens MuJoCo's viewer, at most in real time; without
      a display it warns once and shows nothing. ``metadata["render_fps"]`` is ``1 / dt``, so a video
      recorded with one frame per step (``RecordVideo``, ``pip install decomp_gym[video]``) plays in
      simulated time.
"""

_VERSION_DOC = """    ## Version history

    - v0: initial version. Until issue 14 the reward was the raw ``-c(x, u) dt`` with no charge for
      leaving (random actions then out-returned the LQR); the ids were kept, as nothing was released.
"""


def env_manual(system: str, horizon: int, region=None, **system_kwargs):
    """Class decorator: fill an env docstring's shared sections with its problem's numbers.

    The placeholders ``{reward}``, ``{common_arguments}`` and ``{version_history}`` (each alone on a
    line) become the reward, the arguments every control env takes, and the version history.
    ``region(problem)`` gives the allowed box when it is not ``limits``.
    """

    def decorate(cls):
        problem = get_system(system, **system_kwargs)
        box = problem.limits if region is None else region(problem)
        values = {"scale": cost_scale(problem), "worst": worst_stage_cost(problem, box), "horizon": horizon}
        doc = cls.__doc__
        if doc is None:  # python -OO
            return cls
        sections = (("reward", _REWARD_DOC), ("common_arguments", _ARGUMENTS_DOC), ("version_history", _VERSION_DOC))
        for key, text in sections:
            placeholder = "    {" + key + "}\n"
            if placeholder not in doc:
                raise ValueError(f"{cls.__name__}'s docstring has no {{{key}}} line")
            doc = doc.replace(placeholder, text.format(**values))
        cls.__doc__ = doc
        return cls

    return decorate


def _positive_float(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) or not value > 0:
        raise ValueError(f"{name} must be a positive number of seconds, got {value!r}")
    return float(value)


class ControlEnv(gym.Env[np.ndarray, np.ndarray]):
    """Base class of the control envs: one MuJoCo model of one :class:`ControlProblem`.

    Subclasses build the model, then call this ``__init__``; they implement the hooks
    :meth:`_write_state`, :meth:`_read_state` and :meth:`_read_derivative`, and may override
    :meth:`_ctrl`, :meth:`_simulate`, :meth:`_terminated` and :meth:`_check_state`.

    Parameters
    ----------
    problem : ControlProblem
        Names, costs, boxes and the analytic dynamics; the env's numbers all come from it.
    model : mujoco.MjModel
        The compiled model. Its timestep is the physics step; one env step is ``frame_skip`` of them.
    frame_skip : int
        Physics steps per control step; ``dt = frame_skip * model.opt.timestep``.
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
        True (default): leaving the allowed box ends the episode, with the penalty of
        :mod:`decomp_gym.costs`. False: episodes run on past it (the box then only bounds the DP
        grid); only a non-finite state ends one. ``info["outside_limits"]`` says where the state is.
    region : array (n, 2), optional
        The allowed box; ``problem.limits`` by default.
    horizon : int, optional
        Episode length in steps for the leaving penalty; by default 4 s of control steps, the registered
        ``max_episode_steps``. Pass the same number when you make the env with another
        ``max_episode_steps`` (the env cannot see Gymnasium's time limit).
    """

    metadata = {"render_modes": list(RENDER_MODES), "render_fps": 50}

    def __init__(
        self,
        problem: ControlProblem,
        model: mujoco.MjModel,
        *,
        frame_skip: int,
        render_mode: str | None = None,
        width: int = 640,
        height: int = 480,
        camera: str,
        input_actuators: dict[str, list[tuple[str, float]]] | None = None,
        terminate_outside_limits: bool = True,
        region=None,
        horizon: int | None = None,
    ) -> None:
        if not isinstance(problem, ControlProblem):
            raise TypeError(f"problem must be a ControlProblem, got {type(problem).__name__}")
        if render_mode is not None and render_mode not in RENDER_MODES:
            raise ValueError(f"render_mode must be None or one of {list(RENDER_MODES)}, got {render_mode!r}")
        self.problem = problem
        self.model = model
        self.data = mujoco.MjData(model)
        self.frame_skip = _positive_int("frame_skip", frame_skip)
        self._dt = float(model.opt.timestep) * self.frame_skip
        default_horizon = max(1, int(round(EPISODE_SECONDS / self._dt)))
        self._horizon = default_horizon if horizon is None else _positive_int("horizon", horizon)
        self.render_mode = render_mode
        self.width = _positive_int("width", width)
        self.height = _positive_int("height", height)
        self.camera = str(camera)
        self._camera_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, self.camera)
        if self._camera_id < 0:
            cams = [model.camera(i).name for i in range(model.ncam)]
            raise ValueError(f"unknown camera {camera!r}; the model has {cams}")
        check_no_passive_terms(model)
        # a recorded video plays in real time: one frame per control step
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
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(n,), dtype=np.float64)
        self.action_space = spaces.Box(self._lims[:, 0].copy(), self._lims[:, 1].copy(), dtype=np.float64)
        self._input_matrix = self._build_input_matrix(input_actuators)
        self._identity_input = bool(np.array_equal(self._input_matrix, np.eye(model.nu, m)))

        #: ``c_ref`` and ``c_max`` of :mod:`decomp_gym.costs`.
        self.cost_scale = cost_scale(problem)
        self.worst_cost = worst_stage_cost(problem, self._limits)
        self._inv_scale = 1.0 / self.cost_scale
        self._goal = np.array(problem.goal, dtype=np.float64)
        self._u0 = np.array(problem.u0, dtype=np.float64)
        self._Q, self._R = np.array(problem.Q, dtype=np.float64), np.array(problem.R, dtype=np.float64)
        self._Q_diag = np.diag(self._Q).copy() if np.count_nonzero(self._Q - np.diag(np.diag(self._Q))) == 0 else None
        self._R_diag = np.diag(self._R).copy() if np.count_nonzero(self._R - np.diag(np.diag(self._R))) == 0 else None
        self._steps = 0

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
        """Episode length ``H`` in steps that the leaving penalty charges for: the ``horizon`` argument,
        by default 4 s of control steps (the registered ``max_episode_steps``)."""
        return self._horizon

    @property
    def region(self) -> np.ndarray:
        """The allowed box, shape (n, 2) (a copy): ``limits`` unless the env widens it."""
        return self._limits.copy()

    @property
    def state_names(self) -> tuple[str, ...]:
        """Names of the observation entries (SPEC's state names)."""
        return self.problem.state_names

    @property
    def input_names(self) -> tuple[str, ...]:
        """Names of the action entries (SPEC's input names)."""
        return self.problem.input_names

    # ------------------------------------------------------------------ hooks
    def _write_state(self, x: np.ndarray) -> None:
        """Write the SPEC state ``x`` into ``self.data.qpos``/``qvel`` (no forward call needed)."""
        raise NotImplementedError

    def _read_state(self) -> np.ndarray:
        """The SPEC state from ``self.data.qpos``/``qvel`` (must not rely on derived quantities)."""
        raise NotImplementedError

    def _read_derivative(self) -> np.ndarray:
        """SPEC's state derivative from ``qvel``/``qacc`` after :func:`mujoco.mj_forward`."""
        raise NotImplementedError

    def _effective_input(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The input that acts at state ``x``; the identity except for the biped's contact switch."""
        return u

    def _ctrl(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """``ctrl`` for input ``u`` at state ``x``."""
        return self._input_matrix @ self._effective_input(x, u)

    def _simulate(self, u: np.ndarray) -> None:
        """Advance one control step with the input held (zero-order hold)."""
        self.data.ctrl[:] = u if self._identity_input else self._ctrl(self._x, u)
        mujoco.mj_step(self.model, self.data, nstep=self.frame_skip)

    def _check_state(self, x: np.ndarray) -> None:
        """Extra validation of an initial state; raise ``ValueError`` naming the rule."""

    def _stage_cost(self, x: np.ndarray, u: np.ndarray) -> float:
        """SPEC's ``c(x, u)`` for one state and input (``ControlProblem.stage_cost`` without its einsums)."""
        d = x - self._goal
        e = u - self._u0
        if self._Q_diag is not None and self._R_diag is not None:
            return float(d * d @ self._Q_diag + e * e @ self._R_diag)
        return float(d @ self._Q @ d + e @ self._R @ e)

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
        if type(action) is np.ndarray and action.dtype == np.float64 and action.shape == self._lo.shape:
            if math.isfinite(action.sum()):  # the common case, checked in a few microseconds
                return np.minimum(np.maximum(action, self._lo), self._hi)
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
        return np.minimum(np.maximum(u, self._lo), self._hi)

    def validate_state(self, x) -> np.ndarray:
        """Check a SPEC state for use as an initial state and return it as a float array.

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
        """The current SPEC state vector (a fresh array), in the problem's order and units."""
        return self._read_state()

    def state_derivative(self, x, u) -> np.ndarray:
        """SPEC's ``dx/dt`` as MuJoCo computes it at state ``x`` and input ``u``.

        Sets the state, the controls (``u`` is used as given, not clipped), runs
        :func:`mujoco.mj_forward` and maps ``qvel``/``qacc`` to the SPEC state derivative. It
        overwrites the simulator state: call :meth:`reset` before stepping again.

        Parameters
        ----------
        x : array, shape (n,)
            SPEC state (any finite value; ``limits`` are not enforced here).
        u : array, shape (m,)
            SPEC input in physical units.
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
            ``{"state": x}`` starts at exactly the SPEC state ``x`` (validated: shape, finite, inside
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
        if self.render_mode == "human":
            self.render()
        return self._x.copy(), {}

    def step(self, action):
        """Apply SPEC's input ``action`` (clipped to ``lims``) for one control period ``dt``.

        Returns
        -------
        observation : ndarray, shape (n,)
            The SPEC state after the step.
        reward : float
            ``-c(x, u) / cost_scale`` with ``x`` the state at the start of the step and ``u`` the clipped
            action, minus ``worst_cost / cost_scale * (horizon - k)`` on the step ``k`` (0-based) that ends
            the episode by leaving the allowed box (see :mod:`decomp_gym.costs`).
        terminated : bool
            The new state is outside the allowed box (``limits``; systems may add rules, see the class
            docstring), unless ``terminate_outside_limits=False``; always when it is not finite.
        truncated : bool
            Always False here; the registered envs add a 4 s time limit.
        info : dict
            ``cost``: the raw control cost of the step, ``c(x, u) * dt`` (the discounted sum of these is
            the closed-loop cost); ``action``: the clipped action; ``time``: simulated time;
            ``outside_limits``: whether the new state is outside the allowed box; ``penalty`` (only on
            a terminating step): the leaving charge included in the reward.

        Raises
        ------
        ValueError
            If the action has the wrong shape or a non-finite entry.
        """
        u = self._check_action(action)
        cost = self._stage_cost(self._x, u)
        self._simulate(u)
        x = self._read_state()
        self._x = x
        self._after_observe(x)
        inside = bool(((x >= self._limits_lo) & (x <= self._limits_hi)).all())
        terminated = False if inside else self._terminated(x, inside)
        if self._extra_termination and inside:
            terminated = self._terminated(x, inside)
        reward = -cost * self._inv_scale
        info = {"cost": cost * self._dt, "action": u, "time": self.data.time, "outside_limits": not inside}
        if terminated:
            penalty = leaving_penalty(self.worst_cost * self._inv_scale, self.horizon, self._steps)
            reward -= penalty
            info["penalty"] = penalty
        self._steps += 1
        if self.render_mode == "human":
            self.render()
        return x.copy(), reward, terminated, False, info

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
