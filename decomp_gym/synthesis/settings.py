"""Settings of the DP solver: the system's defaults (SPEC sections 3-4), overridable by keyword."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, fields

import numpy as np

from ..systems.problem import ControlProblem

_DTYPES = ("float64", "float32")
_BACKENDS = ("numpy", "torch")


@dataclass(frozen=True)
class Settings:
    """How one decomposition's policies are computed.

    Build it with :meth:`for_system`, which takes the defaults from the :class:`ControlProblem`.

    Parameters
    ----------
    num_points : tuple of int, length n
        Grid nodes per state (the system's ``num_points``; lower it for quick runs).
    num_action_samples : tuple of int, length m
        Random actions per input and improvement; a node draws ``prod num_action_samples[U_v]``.
    max_iter : int
        Policy iterations (evaluate, then improve) at most.
    max_policy_iter : int
        Bellman sweeps per policy evaluation at most.
    gtol : float or None
        A policy evaluation stops once a sweep changes the value by less than this everywhere;
        ``None`` runs every sweep.
    stable_iterations : int
        The node is converged after this many consecutive iterations whose policy change is
        within ``u_max_tol`` and ``u_mean_tol``.
    u_max_tol, u_mean_tol : float
        Fractions of each input's range: an iteration is stable when, for every input of the node,
        ``max|du| < u_max_tol * range`` and ``||du||_2 / G < u_mean_tol * range`` (``G`` grid nodes).
    chunk_bytes : int
        Working-memory budget of one chunk of the policy improvement (and of building the
        interpolation stencils); the grid is processed in chunks of about this size.
    dtype : {"float64", "float32"}
        Precision of the value table and the interpolation weights in the sweeps.
    backend : {"numpy", "torch"}
        Where the Bellman sweeps run; ``"torch"`` needs PyTorch and uses ``device``.
    device : str
        Torch device for the sweeps (``"cpu"``, ``"cuda"``), used only by the torch backend.
    """

    num_points: tuple[int, ...]
    num_action_samples: tuple[int, ...]
    max_iter: int
    max_policy_iter: int
    gtol: float | None
    stable_iterations: int = 50
    u_max_tol: float = 1.0 / 12.0
    u_mean_tol: float = 2e-6
    chunk_bytes: int = 64 * 2**20
    dtype: str = "float64"
    backend: str = "numpy"
    device: str = "cpu"

    def __post_init__(self) -> None:
        for name in ("num_points", "num_action_samples"):
            raw = np.asarray(getattr(self, name))
            if raw.ndim != 1 or raw.size == 0 or not np.all(np.mod(raw, 1) == 0):
                raise ValueError(f"{name} must be a non-empty list of integers, got {getattr(self, name)!r}")
            object.__setattr__(self, name, tuple(int(v) for v in raw))
        if min(self.num_points) < 2:
            raise ValueError(f"num_points must be >= 2 for every state, got {list(self.num_points)}")
        if min(self.num_action_samples) < 1:
            raise ValueError(f"num_action_samples must be >= 1 for every input, got {list(self.num_action_samples)}")
        for name in ("max_iter", "max_policy_iter", "stable_iterations", "chunk_bytes"):
            value = getattr(self, name)
            if isinstance(value, bool) or int(value) != value or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
            object.__setattr__(self, name, int(value))
        if self.gtol is not None:
            if not (math.isfinite(float(self.gtol)) and float(self.gtol) > 0):
                raise ValueError(f"gtol must be a finite positive number or None, got {self.gtol!r}")
            object.__setattr__(self, "gtol", float(self.gtol))
        for name in ("u_max_tol", "u_mean_tol"):
            if not float(getattr(self, name)) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)!r}")
            object.__setattr__(self, name, float(getattr(self, name)))
        if self.dtype not in _DTYPES:
            raise ValueError(f"dtype must be one of {list(_DTYPES)}, got {self.dtype!r}")
        if self.backend not in _BACKENDS:
            raise ValueError(f"backend must be one of {list(_BACKENDS)}, got {self.backend!r}")
        if not isinstance(self.device, str) or not self.device:
            raise ValueError(f"device must be a non-empty string such as 'cpu' or 'cuda', got {self.device!r}")

    @classmethod
    def option_names(cls) -> list[str]:
        """The keyword options :meth:`for_system` accepts."""
        return [f.name for f in fields(cls)]

    @classmethod
    def for_system(cls, system: ControlProblem, **options) -> "Settings":
        """The system's defaults, with ``options`` overriding them.

        ``num_points`` and ``num_action_samples`` may be a single integer (the same for every
        state or input).

        Raises
        ------
        TypeError
            On an unknown option.
        ValueError
            On a value that breaks a rule, or a list of the wrong length.
        """
        unknown = sorted(set(options) - set(cls.option_names()))
        if unknown:
            raise TypeError(f"unknown solver options {unknown}; known: {cls.option_names()}")
        values = {
            "num_points": tuple(int(k) for k in system.num_points),
            "num_action_samples": tuple(int(k) for k in system.num_action_samples),
            "max_iter": system.max_iter,
            "max_policy_iter": system.max_policy_iter,
            "gtol": system.gtol,
        }
        values.update(options)
        for name, size in (("num_points", system.n), ("num_action_samples", system.m)):
            raw = values[name]
            if np.ndim(raw) == 0:
                raw = [raw] * size
            if len(raw) != size:
                raise ValueError(f"{name} needs {size} entries for {system.name}, got {len(raw)}: {list(raw)}")
            values[name] = tuple(raw)
        return cls(**values)

    def replace(self, **options) -> "Settings":
        """A copy with ``options`` changed; unknown options raise ``TypeError``."""
        unknown = sorted(set(options) - set(self.option_names()))
        if unknown:
            raise TypeError(f"unknown solver options {unknown}; known: {self.option_names()}")
        return dataclasses.replace(self, **options)

    def check(self, system: ControlProblem) -> None:
        """Raise ``ValueError`` unless the list lengths match the system."""
        if len(self.num_points) != system.n:
            raise ValueError(f"num_points has {len(self.num_points)} entries; {system.name} has {system.n} states")
        if len(self.num_action_samples) != system.m:
            raise ValueError(f"num_action_samples has {len(self.num_action_samples)} entries; {system.name} has {system.m} inputs")

    def to_dict(self) -> dict:
        """A JSON-ready dict."""
        out = dataclasses.asdict(self)
        out["num_points"] = list(self.num_points)
        out["num_action_samples"] = list(self.num_action_samples)
        return out

    @classmethod
    def from_dict(cls, data: dict) -> "Settings":
        """Inverse of :meth:`to_dict`; unknown keys raise ``TypeError``."""
        unknown = sorted(set(data) - set(cls.option_names()))
        if unknown:
            raise TypeError(f"unknown solver settings {unknown}; known: {cls.option_names()}")
        return cls(**data)
