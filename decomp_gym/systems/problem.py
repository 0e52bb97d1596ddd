"""The control problem: dynamics, costs, boxes and grids of one robot."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np

from .._validate import check_int, check_number
from ..tree import parse_tree

__all__ = ["ControlProblem", "Dynamics"]

Dynamics = Callable[[np.ndarray, np.ndarray], np.ndarray]


def _as_matrix(name: str, value, shape: tuple[int, ...]) -> np.ndarray:
    try:
        raw = np.asarray(value)
    except (TypeError, ValueError):  # ragged lists, ...
        raise ValueError(f"{name} must be a real array of shape {shape}, got {value!r:.80}") from None
    if np.iscomplexobj(raw):
        raise ValueError(f"{name} must be real, got a complex array")
    try:
        array = np.array(raw, dtype=float)
    except (TypeError, ValueError):  # strings, objects
        raise ValueError(f"{name} must be a real array of shape {shape}, got {value!r:.80}") from None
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


def _inside(name: str, point: np.ndarray, box: np.ndarray, names: tuple[str, ...], box_name: str) -> None:
    outside = np.flatnonzero((point < box[:, 0]) | (point > box[:, 1]))
    if outside.size:
        where = ", ".join(f"{names[i]}={point[i]:g} not in [{box[i, 0]:g}, {box[i, 1]:g}]" for i in outside)
        raise ValueError(f"{name} must lie inside {box_name}: {where}")


def _mapping(name: str, value) -> dict:
    if not isinstance(value, Mapping):
        raise ValueError(f"{name} must be a dict, got {type(value).__name__} {value!r:.80}")
    return dict(value)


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
        gamma = check_number("gamma", self.gamma)
        if not 0 < gamma <= 1:
            raise ValueError(f"gamma must lie in (0, 1], got {self.gamma!r}")
        set_("gamma", gamma)
        set_("dt", check_number("dt", self.dt, minimum=0, open_minimum=True, rule="a finite positive number"))
        set_("limits", _as_box("limits", self.limits, n))
        set_("state_bounds", _as_box("state_bounds", self.state_bounds, n))
        set_("lims", _as_box("lims", self.lims, m))
        _inside("goal", self.goal, self.limits, states, "limits")
        _inside("u0", self.u0, self.lims, inputs, "lims")
        set_("num_points", _as_counts("num_points", self.num_points, n, 2))
        set_("num_action_samples", _as_counts("num_action_samples", self.num_action_samples, m, 1))
        for key in ("max_iter", "max_policy_iter"):
            set_(key, check_int(key, getattr(self, key), minimum=1, integral_float=True))
        if self.gtol is not None:
            rule = "a finite positive number or None"
            set_("gtol", check_number("gtol", self.gtol, minimum=0, open_minimum=True, rule=rule))
        set_("parameters", _mapping("parameters", self.parameters))
        tolerances = {}
        for key, value in _mapping("goal_tolerances", self.goal_tolerances).items():
            if key not in states:
                raise ValueError(f"goal_tolerances names unknown state {key!r}; states: {list(states)}")
            rule = "a finite positive number"
            tolerances[key] = check_number(f"goal_tolerances[{key!r}]", value, minimum=0, open_minimum=True, rule=rule)
        set_("goal_tolerances", tolerances)
        for key in ("env_id", "camera"):
            value = getattr(self, key)
            if value is not None and (not isinstance(value, str) or not value):
                raise ValueError(f"{key} must be a non-empty string or None, got {value!r}")
        set_("env_kwargs", _mapping("env_kwargs", self.env_kwargs))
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
            If the trailing dimensions are not ``n`` and ``m``, or if ``dynamics`` returns an array whose
            shape is not the batch shape of ``x`` and ``u`` followed by ``n`` (the message names both).
        """
        x = np.asarray(x)
        u = np.asarray(u)
        if x.shape[-1:] != (self.n,):
            raise ValueError(f"x must have trailing dimension n={self.n}, got shape {x.shape}")
        if u.shape[-1:] != (self.m,):
            raise ValueError(f"u must have trailing dimension m={self.m}, got shape {u.shape}")
        return self._rates(x, u)

    def _rates(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """``dynamics(x, u)``, its shape checked against what ``x`` and ``u`` ask for."""
        same = x.shape[:-1] == u.shape[:-1]
        try:
            expected = x.shape[:-1] + (self.n,) if same else np.broadcast_shapes(x.shape[:-1], u.shape[:-1]) + (self.n,)
        except ValueError:
            raise ValueError(
                f"x and u of system {self.name!r} have batch shapes {x.shape[:-1]} and {u.shape[:-1]}, which do not "
                "broadcast"
            ) from None
        out = self.dynamics(x, u)
        shape = np.shape(out)
        if shape == expected:
            return out
        # a batch dimension of 1 where x and u have more is numpy broadcasting, and harmless
        if shape[-1:] != (self.n,) or len(shape) > len(expected) or np.broadcast_shapes(shape, expected) != expected:
            raise ValueError(
                f"dynamics of system {self.name!r} must return dx/dt of shape {expected} for x of shape {x.shape} and "
                f"u of shape {u.shape}, got shape {shape}"
            )
        return out

    def jacobians(
        self, x=None, u=None, step: float = 1e-30, *, check_finite: bool = True
    ) -> tuple[np.ndarray, np.ndarray]:
        """Jacobians ``A = df/dx`` (n x n) and ``B = df/du`` (n x m) by the complex step.

        Parameters
        ----------
        x : array, shape (n,), optional
            Linearisation state; the goal by default.
        u : array, shape (m,), optional
            Linearisation input; ``u0`` by default.
        step : float
            Imaginary step; the complex step has no cancellation, so it can be tiny.
        check_finite : bool
            Raise when ``dynamics`` is not finite at the point (real or imaginary part). With False the
            Jacobians are returned as they come (NaN where ``f`` is not finite), for callers that treat a
            non-finite linearisation as a failed sub-problem.

        Raises
        ------
        ValueError
            On a wrong shape of ``x``, ``u`` or of what ``dynamics`` returns; when ``dynamics`` returns a real
            array for complex inputs (it dropped the imaginary part, so every derivative would read 0); and,
            with ``check_finite``, when its values at the point are not finite.
        """
        x = self.goal if x is None else np.asarray(x, dtype=float)
        u = self.u0 if u is None else np.asarray(u, dtype=float)
        if x.shape != (self.n,) or u.shape != (self.m,):
            raise ValueError(f"x and u must have shapes ({self.n},) and ({self.m},), got {x.shape} and {u.shape}")
        n, m = self.n, self.m
        eye = np.eye(n + m) * (1j * step)
        xs = x.astype(complex) + eye[:, :n]
        us = u.astype(complex) + eye[:, n:]
        out = np.asarray(self._rates(xs, us))
        if not np.iscomplexobj(out):
            raise ValueError(
                f"dynamics of system {self.name!r} returned real values for complex x and u, so its Jacobians by the "
                "complex step would be 0: it must carry complex numbers through (compare only np.real parts)"
            )
        if check_finite and not np.all(np.isfinite(out)):
            raise ValueError(
                f"dynamics of system {self.name!r} are not finite at x={x.tolist()}, u={u.tolist()}: its Jacobians "
                "there (and the LQR estimates built on them) need f finite at and around that point"
            )
        J = np.imag(np.broadcast_to(out, (n + m, n))) / step
        if not check_finite:
            J = np.where(np.isfinite(out), J, np.nan)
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
