"""Settings of the DP solver: the system's defaults (SPEC sections 3-4), overridable by keyword."""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from dataclasses import dataclass, fields

import numpy as np

from .._echo import echo
from .._validate import OptionError, check_int, is_int
from ..systems.problem import ControlProblem

__all__ = ["BOUNDARIES", "Settings", "METHODS"]

_DTYPES = ("float64", "float32")
_BACKENDS = ("numpy", "torch")
METHODS = ("semi_lagrangian", "paper")
_INTERPOLATIONS = ("auto", "simplex", "multilinear")
_IMPROVEMENTS = ("coordinate", "random")
_EVALUATIONS = ("gauss_seidel", "jacobi")
BOUNDARIES = ("clip", "exit")


@dataclass(frozen=True)
class Settings:
    """How one decomposition's policies are computed.

    Build it with :meth:`for_system`, which takes the defaults from the :class:`ControlProblem`.

    Two solvers share these settings (``method``):

    - ``"semi_lagrangian"`` (the default; :mod:`~decomp_gym.synthesis.semi_lagrangian`): a backup
      steps about ``courant`` cells (``h`` in ``[dt, h_max]``), evaluation runs to ``value_tol``,
      improvement minimises each input deterministically (``levels``, then ``refinements``);
      it uses ``num_points``, ``max_iter``, ``dtype``, ``backend``, ``device`` and the settings
      marked *semi-Lagrangian* below.
    - ``"paper"``: SPEC section 4's scheme, unchanged (one RK4 step of ``dt``, random actions,
      the policy-change rule); it uses the settings not marked *semi-Lagrangian*.

    Parameters
    ----------
    num_points : tuple of int, length n
        Grid nodes per state (the system's ``num_points``; lower it for quick runs).
    num_action_samples : tuple of int, length m
        Random actions per input and improvement; a node draws ``prod num_action_samples[U_v]``.
        The semi-Lagrangian solver uses it only with ``improvement="random"``.
    max_iter : int
        Policy iterations (evaluate, then improve) at most.
    max_policy_iter : int
        Bellman sweeps per policy evaluation at most (paper scheme).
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
        Torch device for the sweeps (``"cpu"``, ``"cuda"``); any other than ``"cpu"`` needs the torch backend.
    method : {"semi_lagrangian", "paper"}
        Which solver runs.
    h_max : float
        *Semi-Lagrangian*: the longest step, in seconds.
    courant : float
        *Semi-Lagrangian*: cells a step moves along its fastest state, ``h = courant * min_i
        spacing_i / |f_i(x, u)|`` clipped to ``[dt, h_max]``.
    value_tol : float
        *Semi-Lagrangian*: an evaluation stops after the first sweep whose largest change is below
        ``value_tol * max|V|``.
    max_sweeps : int
        *Semi-Lagrangian*: sweeps per evaluation at most (a safeguard; the tolerance stops it first).
    evaluation : {"gauss_seidel", "jacobi"}
        *Semi-Lagrangian*: in-place sweeps of alternating direction, or Jacobi sweeps.
    interpolation : {"auto", "simplex", "multilinear"}
        *Semi-Lagrangian*: value interpolation at the next state; ``"auto"`` takes the simplex
        (``d + 1`` corners) for nodes of ``simplex_from`` states or more, multilinear below.
    simplex_from : int
        *Semi-Lagrangian*: see ``interpolation``.
    improvement : {"coordinate", "random"}
        *Semi-Lagrangian*: deterministic minimisation input by input (``levels`` evenly spaced
        values over ``lims``, then ``refinements`` rounds of the best value plus and minus a
        halving offset), or ``prod num_action_samples[U_v]`` uniform random draws (the fallback,
        and the baseline of the benchmark).
    levels : int
        *Semi-Lagrangian*: values per input on the coarse level (at least 2).
    refinements : int
        *Semi-Lagrangian*: offset rounds after the coarse level.
    search_margin : float
        *Semi-Lagrangian*: a candidate replaces a node's action only where its one-step value is lower by more
        than ``search_margin * max|V|``: the policy is then optimal to that margin per step. A smaller margin
        chases ever smaller gains: on the biped heuristic's 6-D node at 344,960 points, 1e-6 took 65 iterations
        (the last 40 each moving a few dozen nodes, with the value no more accurate to ``value_tol=1e-7``), 1e-5
        27, for a mean value 0.6% higher and the same closed loop (97% success from 200 starts either way, mean
        cost 9.61 against 9.65). Files written before it existed used ``value_tol``, and load so.
    policy_tol : float
        *Semi-Lagrangian*: the node has converged when an improvement changes no input by more than
        ``policy_tol`` times its range and the evaluation met ``value_tol``.
    exit_step : bool
        *Semi-Lagrangian*: a step that would leave ``limits`` is shortened to where it leaves (its
        chord cut at the box, ``h`` scaled alike, at least ``dt``) before the clip; with False the
        whole step is taken and clipped, as the paper scheme does.
    boundary : {"clip", "exit"}
        *Semi-Lagrangian*: what a backup whose step leaves ``limits`` (over the node's states) leads to.
        ``"clip"``: the next state is clipped to ``limits`` and its value read there (SPEC section 4's
        rule, which makes the box a wall that stops a state at no cost). ``"exit"``: the step ends the
        run, as the envs and ``closedloop.simulate`` end one that leaves ``limits`` (a
        failure): the backup is the stage cost up to the exit (with ``exit_step``, to where it leaves)
        plus, discounted, the exit value ``c_max * h_max / (1 - gamma ** (h_max / dt))``, where
        ``c_max`` is the largest stage cost rate on the node's box (states at a corner of ``limits``,
        inputs at a corner of ``lims``); no value of a run that stays exceeds it, so leaving is never
        cheaper than staying (at ``h_max = dt`` it is ``c_max * dt / (1 - gamma)``). ``"exit"`` needs grids
        that resolve the box's edge: a step moves about one cell, so on few points per axis nearly every
        backup reads a node beside the edge, and the table flattens towards the exit value (the quadcopter's
        8-D node on 3-5 points per axis: 13-23% success against 97% with ``"clip"``; the coupled manipulator
        tree on its system grid: 26.5% against 0%; ``benchmarks/boundary.py``). So ``"clip"`` is the default.
        The paper scheme always clips. Files written without it load as ``"clip"``.
    max_node_points : int or None
        *Semi-Lagrangian*: grid points a node may have; a larger node's grid is coarsened, the
        largest per-state count first, two points at a time (so odd counts keep their middle node)
        down to 3, until it fits (:meth:`node_points`). Smaller nodes keep ``num_points``; a
        parent reads its descendants' tables by multilinear interpolation where their grids differ.
    lazy_search : bool
        *Semi-Lagrangian*: after an improvement over every grid node, search only the nodes near a change: those
        whose action moved in the last improvement, and those within ``ceil(courant)`` cells (per state) of a
        node whose value moved by more than the improvement margin (``search_margin * max|V|``) in the last evaluation.
        A step moves about ``courant`` cells along its fastest state, so a one-step value reads corners only that
        far away, and elsewhere the search would find what it found before. When such a partial improvement moves no input by more than ``policy_tol``, the
        next improvement searches every node again, and only a full one that moves none ends the node: the
        convergence rule is the one without ``lazy_search``, on a full improvement. The search is the cost of an
        iteration, and late in a solve the policy changes at a few thousandths of the nodes (the biped heuristic's
        6-D node), so this cuts the work, not the answer (``benchmarks/synthesis.py --variants lazy_search=false``).
        Files written before it existed load as False.
    threads : int
        *Semi-Lagrangian*: threads that run the fused kernel's improvement chunks at once (the kernel releases the
        GIL; each chunk writes only its own rows, so the result is the same for any count), and the evaluation's
        ``evaluation_blocks``. Mind ``solve(workers=...)``: each worker process runs this many.
    evaluation_blocks : int or None
        *Semi-Lagrangian*, numpy backend: the evaluation cuts the grid's rows into this many contiguous blocks and
        sweeps them at once, one per thread; a block reads the other blocks' values from before the sweep
        (:func:`~.sl_kernels.evaluate_blocks`). One block is the serial Gauss-Seidel sweep. ``None`` takes
        ``threads``, so ``threads`` alone makes the evaluation parallel too; the values then differ from one
        thread's within ``value_tol`` (a value crosses a block's edge one sweep late), and are the same for any
        thread count once ``evaluation_blocks`` is fixed. Files written before it existed load as 1.
    fused : bool
        *Semi-Lagrangian*: where the system's dynamics have a compiled twin (``dynamics.compiled()``,
        see :mod:`~decomp_gym.systems.rates_kernel`), run each backup, with the input search, in one
        compiled pass per block of grid nodes (:mod:`~.sl_backup`); False
        (or no compiled twin) takes the numpy path. Both give the same numbers up to round-off.
    max_memory : int or None
        Bytes a node may hold; ``None`` takes the memory available now. A node whose estimate
        exceeds it is refused before it starts (``InsufficientMemory``).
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
    method: str = "semi_lagrangian"
    h_max: float = 0.01
    courant: float = 1.0
    value_tol: float = 1e-6
    max_sweeps: int = 100_000
    evaluation: str = "gauss_seidel"
    interpolation: str = "auto"
    simplex_from: int = 5
    improvement: str = "coordinate"
    levels: int = 9
    refinements: int = 5
    search_margin: float = 1e-5
    policy_tol: float = 1e-3
    max_memory: int | None = None
    exit_step: bool = True
    boundary: str = "clip"
    max_node_points: int | None = None
    lazy_search: bool = True
    threads: int = 1
    evaluation_blocks: int | None = None
    fused: bool = True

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
        for name in (
            "max_iter",
            "max_policy_iter",
            "stable_iterations",
            "chunk_bytes",
            "max_sweeps",
            "simplex_from",
            "threads",
        ):
            value = getattr(self, name)
            check_int(name, value, minimum=1, integral_float=True)
            object.__setattr__(self, name, int(value))
        if self.gtol is not None:
            if not (math.isfinite(float(self.gtol)) and float(self.gtol) > 0):
                raise ValueError(f"gtol must be a finite positive number or None, got {self.gtol!r}")
            object.__setattr__(self, "gtol", float(self.gtol))
        for name in ("u_max_tol", "u_mean_tol", "h_max", "courant", "value_tol", "search_margin", "policy_tol"):
            if isinstance(getattr(self, name), bool) or not float(getattr(self, name)) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)!r}")
            object.__setattr__(self, name, float(getattr(self, name)))
        for name in ("levels", "refinements"):
            value = getattr(self, name)
            least = 2 if name == "levels" else 0
            value = check_int(name, value, minimum=least, integral_float=True, rule=f"an integer >= {least}")
            object.__setattr__(self, name, value)
        if self.evaluation_blocks is not None:
            check_int("evaluation_blocks", self.evaluation_blocks, minimum=1, integral_float=True)
            object.__setattr__(self, "evaluation_blocks", int(self.evaluation_blocks))
        if self.max_node_points is not None:
            rule = "a positive integer or None"
            points = check_int("max_node_points", self.max_node_points, minimum=1, integral_float=True, rule=rule)
            object.__setattr__(self, "max_node_points", points)
        if self.max_memory is not None:
            rule = "a positive number of bytes or None"
            memory = check_int("max_memory", self.max_memory, minimum=1, integral_float=True, rule=rule)
            object.__setattr__(self, "max_memory", memory)
        for name in ("fused", "lazy_search"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise ValueError(f"{name} must be True or False, got {getattr(self, name)!r}")
            object.__setattr__(self, name, bool(getattr(self, name)))
        for name, known in (
            ("method", METHODS),
            ("interpolation", _INTERPOLATIONS),
            ("improvement", _IMPROVEMENTS),
            ("evaluation", _EVALUATIONS),
            ("boundary", BOUNDARIES),
        ):
            if getattr(self, name) not in known:
                raise ValueError(f"{name} must be one of {list(known)}, got {getattr(self, name)!r}")
        if self.dtype not in _DTYPES:
            raise ValueError(f"dtype must be one of {list(_DTYPES)}, got {self.dtype!r}")
        if self.backend not in _BACKENDS:
            raise ValueError(f"backend must be one of {list(_BACKENDS)}, got {self.backend!r}")
        if not isinstance(self.device, str) or not self.device:
            raise ValueError(f"device must be a non-empty string such as 'cpu' or 'cuda', got {self.device!r}")
        if self.backend == "numpy" and self.device != "cpu":
            raise ValueError(
                f"device={self.device!r} needs backend='torch'; the numpy backend runs on the CPU (device='cpu')"
            )

    def node_points(self, dims) -> tuple[int, ...]:
        """Grid points per state of a node over the states ``dims`` (sorted): ``num_points``, coarsened
        to ``max_node_points`` for the semi-Lagrangian solver."""
        points = [self.num_points[i] for i in sorted(dims)]
        cap = self.max_node_points if self.method == "semi_lagrangian" else None
        while cap is not None and int(np.prod(points, dtype=np.int64)) > cap and max(points) > 3:
            k = int(np.argmax(points))
            points[k] = max(3, points[k] - 2)
        return tuple(points)

    @classmethod
    def option_names(cls) -> list[str]:
        """The keyword options :meth:`for_system` accepts."""
        return [f.name for f in fields(cls)]

    @classmethod
    def for_system(cls, system: ControlProblem, **options) -> Settings:
        """The system's defaults, with ``options`` overriding them.

        The defaults are, in increasing precedence: this class's, the system's grid and iteration limits,
        and the system's own ``solver_defaults`` (the configuration its results were measured with, e.g.
        the quadcopter's ``h_max``); ``options`` override all of them. ``num_points`` and
        ``num_action_samples`` may be a single integer (the same for every state or input).

        Raises
        ------
        TypeError
            On an unknown option (an ``OptionError``, also raised for an unknown key in the system's
            ``solver_defaults``, naming the system).
        ValueError
            On a value that breaks a rule, or a list of the wrong length.
        """
        unknown = sorted(set(options) - set(cls.option_names()))
        if unknown:
            raise OptionError(f"unknown solver options {unknown}; known: {cls.option_names()}")
        recommended = dict(system.solver_defaults)
        unknown = sorted(set(recommended) - set(cls.option_names()))
        if unknown:
            raise OptionError(
                f"system {system.name!r} has unknown solver_defaults {unknown}; known: {cls.option_names()}"
            )
        values = {
            "num_points": tuple(int(k) for k in system.num_points),
            "num_action_samples": tuple(int(k) for k in system.num_action_samples),
            "max_iter": system.max_iter,
            "max_policy_iter": system.max_policy_iter,
            "gtol": system.gtol,
            **recommended,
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

    def replace(self, **options) -> Settings:
        """A copy with ``options`` changed; unknown options raise ``TypeError``."""
        unknown = sorted(set(options) - set(self.option_names()))
        if unknown:
            raise OptionError(f"unknown solver options {unknown}; known: {self.option_names()}")
        return dataclasses.replace(self, **options)

    def check(self, system: ControlProblem) -> None:
        """Raise ``ValueError`` unless the list lengths match the system."""
        if len(self.num_points) != system.n:
            raise ValueError(f"num_points has {len(self.num_points)} entries; {system.name} has {system.n} states")
        if len(self.num_action_samples) != system.m:
            raise ValueError(
                f"num_action_samples has {len(self.num_action_samples)} entries; {system.name} has {system.m} inputs"
            )

    def to_dict(self) -> dict:
        """A JSON-ready dict."""
        out = dataclasses.asdict(self)
        out["num_points"] = list(self.num_points)
        out["num_action_samples"] = list(self.num_action_samples)
        return out

    @classmethod
    def from_dict(cls, data: dict) -> Settings:
        """Inverse of :meth:`to_dict`, for settings read from a file: unknown keys raise ``OptionError``, and a
        value of the wrong JSON type (a string for a number, a float for an integer) or a missing required
        setting raises ``ValueError`` naming it.

        Settings written before the semi-Lagrangian solver existed have no ``method``: they were the
        paper scheme's, and read as such; those written before ``boundary`` existed clipped, and read as
        ``"clip"``; those written before ``lazy_search`` existed searched every node, and read as False; those
        written before ``evaluation_blocks`` existed evaluated serially, and read as 1; and those
        written before ``search_margin`` existed used ``value_tol`` as the margin, and read so.
        """
        if not isinstance(data, dict):
            raise ValueError(f"solver settings must be an object of options, got {type(data).__name__}")
        unknown = sorted(set(data) - set(cls.option_names()))
        if unknown:
            raise OptionError(f"unknown solver settings {echo(unknown)}; known: {cls.option_names()}")
        hints = typing.get_type_hints(cls)
        for key, value in data.items():
            if not _fits(value, hints[key]):
                raise ValueError(f"solver setting {key} must be {_described(hints[key])}, got {echo(value)}")
        missing = [f.name for f in fields(cls) if f.default is dataclasses.MISSING and f.name not in data]
        if missing:
            raise ValueError(f"solver settings lack {missing}")
        old = {
            "method": "paper",
            "boundary": "clip",
            "lazy_search": False,
            "evaluation_blocks": 1,
            "search_margin": data.get("value_tol", 1e-6),
        }
        return cls(**{**old, **data})


def _fits(value, hint) -> bool:
    """Whether the JSON value ``value`` is of the type ``hint`` (a field annotation of :class:`Settings`)."""
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        return any(_fits(value, arg) for arg in typing.get_args(hint))
    if typing.get_origin(hint) is tuple:
        return isinstance(value, (list, tuple)) and all(_fits(v, typing.get_args(hint)[0]) for v in value)
    if hint is type(None):
        return value is None
    if hint is int:
        return is_int(value)
    if hint is float:
        return is_int(value) or (isinstance(value, float) and math.isfinite(value))
    return isinstance(value, hint)


def _described(hint) -> str:
    """The type ``hint`` in words, for a message."""
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        return " or ".join(_described(arg) for arg in typing.get_args(hint))
    if typing.get_origin(hint) is tuple:
        return f"a list of {_described(typing.get_args(hint)[0]).split(' ', 1)[1]}s"
    words = {type(None): "null", int: "an integer", float: "a finite number", str: "a string", bool: "true or false"}
    return words.get(hint, hint.__name__)
