"""The control problem: dynamics, costs, boxes and grids of one robot."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ..tree import parse_tree

__all__ = ["ControlProblem", "Dynamics"]

Dynamics = Callable[[np.ndarray, np.ndarray], np.ndarray]


def _as_matrix(name: str, value, shape: tuple[int, ...]) -> np.ndarray:
    array = np.array(value, dtype=float)
    if array.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite, got {array.tolist()}")
    array.setflags(write=False)
    return array


def _as_box(name: str, value, size: int) -> np.ndarray:
    box = _as_matrix(name, value, (size, 2))
    bad = np.flatnonzero(box[:, 0] >= box[:, 1])
    if bad.size:
        raise ValueError(f"{name} rows must have lower < upper; rows {bad.tolist()} do not: {box[bad].tolist()}")
    return box


def _as_counts(name: str, value, size: int, minimum: int) -> np.ndarray:
    raw = np.array(value)
    if raw.shape != (size,) or not np.all(np.equal(np.mod(raw, 1), 0)):
        raise ValueError(f"{name} must be {size} integers, got {raw.tolist()}")
    counts = raw.astype(np.int64)
    if np.any(counts < minimum):
        raise ValueError(f"{name} must be >= {minimum} everywhere, got {counts.tolist()}")
    counts.setflags(write=False)
    return counts


@dataclass(frozen=True, eq=False)
class ControlProblem:
    """A control-affine or general nonlinear system with a quadratic discounted cost.

    Parameters
    ----------
    name : str
        Registry name, e.g. ``"biped"``.
    state_names, input_names : tuple of str
        Names of the ``n`` states and ``m`` inputs, in system order.
    dynamics : callable
        ``dynamics(x, u) -> dx/dt`` on batches: ``x`` has shape ``(..., n)``, ``u`` shape ``(..., m)``.
        It must accept complex arrays (the Jacobians use the complex step), so compare only
        real parts (``np.real``) in branches.
    goal : array, shape (n,)
        Target state ``x_d``.
    u0 : array, shape (m,)
        Nominal input at the goal.
    Q : array, shape (n, n)
        Symmetric positive semi-definite state cost.
    R : array, shape (m, m)
        Symmetric positive definite input cost.
    gamma : float
        Discount per step of length ``dt``, in (0, 1].
    dt : float
        Time step in seconds.
    limits : array, shape (n, 2)
        DP grid box and the control envs' allowed region.
    state_bounds : array, shape (n, 2)
        The box ``S`` of the value-error estimate.
    lims : array, shape (m, 2)
        Input limits.
    num_points : array of int, shape (n,)
        Grid points per state for DP.
    num_action_samples : array of int, shape (m,)
        Random action samples per input and policy-improvement step.
    max_iter, max_policy_iter : int
        Policy-iteration limits.
    gtol : float or None
        Policy-evaluation tolerance; ``None`` runs every sweep.
    parameters : dict
        Physical parameters, for reference and for the MuJoCo models.
    goal_tolerances : dict of str to float
        Closed-loop goal tolerance by state name (a run succeeds when ``|x_T - x_d| <= tol`` for every
        state); a state missing here gets 5 % of its ``limits`` width.
    env_id : str or None
        Gymnasium id of the system's control env (for ``rollout``, ``basin --env`` and ``render``);
        ``None`` when it has none, and the closed loop then simulates ``f`` itself.
    env_kwargs : dict
        Keyword arguments for ``gymnasium.make(env_id, ...)`` in the closed-loop checks, e.g. ``{"n_links": 2}``;
        the built-in systems name the ``control_period`` their policies are checked at.
    camera : str or None
        Model camera that ``render`` uses; ``None`` takes the env's default.
    solver_defaults : dict
        The DP settings this system is solved with unless told otherwise (keys of
        :class:`~decomp_gym.synthesis.Settings`, e.g. ``{"h_max": 0.05}``): the configuration its documented
        results were measured with. :meth:`Settings.for_system <decomp_gym.synthesis.Settings.for_system>`
        applies them over the generic defaults and under the caller's options, so ``solve``, ``solve-batch``
        and ``design`` run it without flags. The keys are checked there, where the settings are known.
    heuristic : str or None
        A hand-made decomposition to compare against (JSON or the paper's notation), such as the
        paper's heuristic trees; ``design`` flies it beside the joint LQR as a reference. Checked to be
        a decomposition of this system.
    """

    name: str
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    dynamics: Dynamics
    goal: np.ndarray
    u0: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    gamma: float
    dt: float
    limits: np.ndarray
    state_bounds: np.ndarray
    lims: np.ndarray
    num_points: np.ndarray
    num_action_samples: np.ndarray
    max_iter: int
    max_policy_iter: int
    gtol: float | None = None
    parameters: dict = field(default_factory=dict)
    goal_tolerances: dict[str, float] = field(default_factory=dict)
    env_id: str | None = None
    env_kwargs: dict = field(default_factory=dict)
    camera: str | None = None
    solver_defaults: dict = field(default_factory=dict)
    heuristic: str | None = None

    def __post_init__(self) -> None:
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731
        states = tuple(str(s) for s in self.state_names)
        inputs = tuple(str(s) for s in self.input_names)
        for kind, names in (("state_names", states), ("input_names", inputs)):
            if not names:
                raise ValueError(f"{kind} must not be empty")
            if len(set(names)) != len(names):
                raise ValueError(f"{kind} must be unique, got {list(names)}")
        if set(states) & set(inputs):
            raise ValueError(f"state and input names must differ; both have {sorted(set(states) & set(inputs))}")
        set_("state_names", states)
        set_("input_names", inputs)
        n, m = len(states), len(inputs)
        if not callable(self.dynamics):
            raise TypeError(f"dynamics must be callable f(x, u), got {type(self.dynamics).__name__}")
        set_("goal", _as_matrix("goal", self.goal, (n,)))
        set_("u0", _as_matrix("u0", self.u0, (m,)))
        Q = _as_matrix("Q", self.Q, (n, n))
        R = _as_matrix("R", self.R, (m, m))
        if not np.allclose(Q, Q.T, rtol=1e-12, atol=1e-12):
            raise ValueError("Q must be symmetric")
        if not np.allclose(R, R.T, rtol=1e-12, atol=1e-12):
            raise ValueError("R must be symmetric")
        if np.linalg.eigvalsh(Q).min() < -1e-12 * max(1.0, np.abs(Q).max()):
            raise ValueError(f"Q must be positive semi-definite, eigenvalues {np.linalg.eigvalsh(Q).tolist()}")
        if np.linalg.eigvalsh(R).min() <= 0:
            raise ValueError(f"R must be positive definite, eigenvalues {np.linalg.eigvalsh(R).tolist()}")
        set_("Q", Q)
        set_("R", R)
        if not (0 < float(self.gamma) <= 1):
            raise ValueError(f"gamma must lie in (0, 1], got {self.gamma}")
        if not (math.isfinite(float(self.dt)) and float(self.dt) > 0):
            raise ValueError(f"dt must be positive, got {self.dt}")
        set_("gamma", float(self.gamma))
        set_("dt", float(self.dt))
        set_("limits", _as_box("limits", self.limits, n))
        set_("state_bounds", _as_box("state_bounds", self.state_bounds, n))
        set_("lims", _as_box("lims", self.lims, m))
        set_("num_points", _as_counts("num_points", self.num_points, n, 2))
        set_("num_action_samples", _as_counts("num_action_samples", self.num_action_samples, m, 1))
        for key in ("max_iter", "max_policy_iter"):
            value = getattr(self, key)
            if int(value) != value or value < 1:
                raise ValueError(f"{key} must be a positive integer, got {value}")
            set_(key, int(value))
        if self.gtol is not None and not (self.gtol > 0):
            raise ValueError(f"gtol must be positive or None, got {self.gtol}")
        set_("parameters", dict(self.parameters))
        tolerances = {}
        for key, value in dict(self.goal_tolerances).items():
            if key not in states:
                raise ValueError(f"goal_tolerances names unknown state {key!r}; states: {list(states)}")
            if not (float(value) > 0 and np.isfinite(float(value))):
                raise ValueError(f"goal_tolerances[{key!r}] must be a positive number, got {value!r}")
            tolerances[key] = float(value)
        set_("goal_tolerances", tolerances)
        for key in ("env_id", "camera"):
            value = getattr(self, key)
            if value is not None and (not isinstance(value, str) or not value):
                raise ValueError(f"{key} must be a non-empty string or None, got {value!r}")
        set_("env_kwargs", dict(self.env_kwargs))
        if not isinstance(self.solver_defaults, dict) or not all(isinstance(k, str) for k in self.solver_defaults):
            raise ValueError(f"solver_defaults must be a dict of setting names to values, got {self.solver_defaults!r}")
        set_("solver_defaults", dict(self.solver_defaults))
        if self.heuristic is not None:
            if not isinstance(self.heuristic, str) or not self.heuristic.strip():
                raise ValueError(f"heuristic must be a tree (JSON or paper notation) or None, got {self.heuristic!r}")
            try:
                parse_tree(self.heuristic, self)  # refuses the single-group tree too: not a decomposition
            except ValueError as exc:
                raise ValueError(f"heuristic of system {self.name!r} is not a tree of it: {exc}") from None

    @property
    def n(self) -> int:
        """Number of states."""
        return len(self.state_names)

    @property
    def m(self) -> int:
        """Number of inputs."""
        return len(self.input_names)

    @property
    def lam(self) -> float:
        """Continuous discount rate ``lambda = (1 - gamma) / dt``."""
        return (1.0 - self.gamma) / self.dt

    def f(self, x, u) -> np.ndarray:
        """State derivative ``dx/dt`` for batches ``x (..., n)`` and ``u (..., m)``.

        Raises
        ------
        ValueError
            If the trailing dimensions are not ``n`` and ``m``.
        """
        x = np.asarray(x)
        u = np.asarray(u)
        if x.shape[-1:] != (self.n,):
            raise ValueError(f"x must have trailing dimension n={self.n}, got shape {x.shape}")
        if u.shape[-1:] != (self.m,):
            raise ValueError(f"u must have trailing dimension m={self.m}, got shape {u.shape}")
        return self.dynamics(x, u)

    def jacobians(self, x=None, u=None, step: float = 1e-30) -> tuple[np.ndarray, np.ndarray]:
        """Jacobians ``A = df/dx`` (n x n) and ``B = df/du`` (n x m) by the complex step.

        Parameters
        ----------
        x : array, shape (n,), optional
            Linearisation state; the goal by default.
        u : array, shape (m,), optional
            Linearisation input; ``u0`` by default.
        step : float
            Imaginary step; the complex step has no cancellation, so it can be tiny.
        """
        x = self.goal if x is None else np.asarray(x, dtype=float)
        u = self.u0 if u is None else np.asarray(u, dtype=float)
        if x.shape != (self.n,) or u.shape != (self.m,):
            raise ValueError(f"x and u must have shapes ({self.n},) and ({self.m},), got {x.shape} and {u.shape}")
        n, m = self.n, self.m
        eye = np.eye(n + m) * (1j * step)
        xs = x.astype(complex) + eye[:, :n]
        us = u.astype(complex) + eye[:, n:]
        J = np.imag(self.dynamics(xs, us)) / step
        return J[:n].T.copy(), J[n:].T.copy()

    def stage_cost(self, x, u) -> np.ndarray:
        """``c(x, u) = (x-x_d)'Q(x-x_d) + (u-u0)'R(u-u0)`` on batches."""
        dx = np.asarray(x) - self.goal
        du = np.asarray(u) - self.u0
        return np.einsum("...i,ij,...j->...", dx, self.Q, dx) + np.einsum("...i,ij,...j->...", du, self.R, du)

    def state_index(self, name: str) -> int:
        """Index of a state by name."""
        try:
            return self.state_names.index(name)
        except ValueError:
            raise ValueError(f"unknown state {name!r} for {self.name}; known: {list(self.state_names)}") from None

    def input_index(self, name: str) -> int:
        """Index of an input by name."""
        try:
            return self.input_names.index(name)
        except ValueError:
            raise ValueError(f"unknown input {name!r} for {self.name}; known: {list(self.input_names)}") from None
