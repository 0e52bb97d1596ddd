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
"""

from __future__ import annotations

import importlib
import math
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from decomp_gym.systems import ControlProblem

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


def set_physics_options(spec: mujoco.MjSpec, timestep: float, gravity: float) -> None:
    """Options shared by every model: RK4 at ``timestep``, gravity ``-gravity e_z``, no contacts."""
    spec.option.timestep = float(timestep)
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_RK4
    spec.option.gravity = [0.0, 0.0, -float(gravity)]
    spec.option.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT)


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
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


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
    ) -> None:
        if not isinstance(problem, ControlProblem):
            raise TypeError(f"problem must be a ControlProblem, got {type(problem).__name__}")
        if render_mode is not None and render_mode not in RENDER_MODES:
            raise ValueError(f"render_mode must be None or one of {list(RENDER_MODES)}, got {render_mode!r}")
        self.problem = problem
        self.model = model
        self.data = mujoco.MjData(model)
        self.frame_skip = _positive_int("frame_skip", frame_skip)
        self.render_mode = render_mode
        self.width = _positive_int("width", width)
        self.height = _positive_int("height", height)
        self.camera = str(camera)
        self._camera_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, self.camera)
        if self._camera_id < 0:
            cams = [model.camera(i).name for i in range(model.ncam)]
            raise ValueError(f"unknown camera {camera!r}; the model has {cams}")
        check_no_passive_terms(model)
        self.metadata = {**type(self).metadata, "render_fps": int(round(1.0 / self.dt))}

        n, m = problem.n, problem.m
        self._limits = np.array(problem.limits, dtype=np.float64)
        self._lims = np.array(problem.lims, dtype=np.float64)
        self._lo, self._hi = self._lims[:, 0].copy(), self._lims[:, 1].copy()
        self._limits_lo, self._limits_hi = self._limits[:, 0].copy(), self._limits[:, 1].copy()
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(n,), dtype=np.float64)
        self.action_space = spaces.Box(self._lims[:, 0].copy(), self._lims[:, 1].copy(), dtype=np.float64)
        self._input_matrix = self._build_input_matrix(input_actuators)

        self._renderer: mujoco.Renderer | None = None
        self._viewer: Any = None
        self._last_render_time: float | None = None
        self._x = np.array(problem.goal, dtype=np.float64)

    # ------------------------------------------------------------------ properties
    @property
    def dt(self) -> float:
        """Control period in seconds: ``frame_skip * model.opt.timestep``."""
        return float(self.model.opt.timestep) * self.frame_skip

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
        self.data.ctrl[:] = self._ctrl(self._x, u)
        mujoco.mj_step(self.model, self.data, nstep=self.frame_skip)

    def _check_state(self, x: np.ndarray) -> None:
        """Extra validation of an initial state; raise ``ValueError`` naming the rule."""

    def _terminated(self, x: np.ndarray) -> bool:
        """True when the state has left ``limits`` (or is not finite)."""
        return not bool(((x >= self._limits_lo) & (x <= self._limits_hi)).all())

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
            raise ValueError(f"state must be finite; got {({names[i]: float(arr[i]) for i in np.flatnonzero(bad)})}")
        lo, hi = self._limits[:, 0], self._limits[:, 1]
        out = np.flatnonzero((arr < lo) | (arr > hi))
        if out.size:
            detail = ", ".join(f"{names[i]}={arr[i]:.6g} not in [{lo[i]:.6g}, {hi[i]:.6g}]" for i in out)
            raise ValueError(f"state must lie inside the limits box: {detail}")
        self._check_state(arr)
        return arr

    def _sample_state(self) -> np.ndarray:
        # state_bounds clipped to limits (the quadcopter's +-pi/4 on phi, theta exceed limits' +-0.7)
        box = self.problem.state_bounds
        lo = np.maximum(box[:, 0], self._limits[:, 0])
        hi = np.minimum(box[:, 1], self._limits[:, 1])
        return self.np_random.uniform(lo, hi)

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
            raise ValueError(f"x and u must have shapes ({self.problem.n},) and ({self.problem.m},), got {x.shape} and {u.shape}")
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
            ``-c(x, u) * dt`` with ``x`` the state at the start of the step and ``u`` the clipped action.
        terminated : bool
            The new state is outside ``limits`` (systems may add rules, see the class docstring).
        truncated : bool
            Always False here; the registered envs add a 4 s time limit.
        info : dict
            ``cost``: the stage cost ``c(x, u)``; ``action``: the clipped action; ``time``: simulated time.

        Raises
        ------
        ValueError
            If the action has the wrong shape or a non-finite entry.
        """
        u = self._check_action(action)
        cost = float(self.problem.stage_cost(self._x, u))
        self._simulate(u)
        x = self._read_state()
        self._x = x
        self._after_observe(x)
        terminated = self._terminated(x)
        if self.render_mode == "human":
            self.render()
        info = {"cost": cost, "action": u, "time": float(self.data.time)}
        return x.copy(), -cost * self.dt, terminated, False, info

    # ------------------------------------------------------------------ rendering
    def render(self):
        """Render the current state.

        Returns
        -------
        ndarray of uint8, shape (height, width, 3), or None
            The frame for ``render_mode="rgb_array"``; None for ``"human"`` (and with a warning when
            no render mode was given).
        """
        if self.render_mode is None:
            gym.logger.warn(
                f"render() was called without a render mode; make the env with render_mode in {list(RENDER_MODES)}"
            )
            return None
        mujoco.mj_forward(self.model, self.data)  # derived quantities after mj_step are one stage stale
        if self.render_mode == "rgb_array":
            if self._renderer is None:
                vis = self.model.vis.global_
                vis.offwidth = max(int(vis.offwidth), self.width)
                vis.offheight = max(int(vis.offheight), self.height)
                self._renderer = mujoco.Renderer(self.model, height=self.height, width=self.width)
            self._renderer.update_scene(self.data, camera=self._camera_id)
            return self._renderer.render()
        if self._viewer is None:
            viewer = importlib.import_module("mujoco.viewer")  # lazily: it needs a display

            self._viewer = viewer.launch_passive(self.model, self.data)
            self._viewer.cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
            self._viewer.cam.fixedcamid = self._camera_id
        if self._viewer.is_running():
            self._viewer.sync()
        now = time.perf_counter()
        if self._last_render_time is not None:  # at most real time
            time.sleep(max(0.0, self.dt - (now - self._last_render_time)))
        self._last_render_time = time.perf_counter()
        return None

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
