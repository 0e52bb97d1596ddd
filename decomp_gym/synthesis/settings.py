"""Settings of the DP solvers (docs/spec.md section 4): the part both solvers share, and each solver's own.

:class:`Settings` holds what both solvers use (the grid, the iteration limit, the precision and place of
the sweeps, the memory budget) and ``solver``, a :class:`SemiLagrangian` (the default) or a
:class:`PaperScheme` holding only that solver's fields. Every field carries its rule and a one-line help
in its metadata (:func:`setting`): the checks, the messages on unknown keys and the command line's
options are all derived from them.

Keyword options stay flat: ``Settings.for_system(system, h_max=0.05)`` and ``solve(..., method="paper",
gtol=1e-6)`` route each key to the part it belongs to, and refuse a key of the other solver by name.
Files store the groups (``{"method": ..., "solver": {...}}``); files written before the groups existed,
with every field flat, still load (:meth:`Settings.from_dict`).
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from typing import Any, ClassVar

import numpy as np

from .._echo import echo
from .._validate import OptionError, check_int, check_number, is_int
from ..systems.problem import ControlProblem

__all__ = [
    "BOUNDARIES",
    "METHODS",
    "PaperScheme",
    "Rule",
    "SOLVERS",
    "SYSTEM",
    "SemiLagrangian",
    "Settings",
    "setting",
]

BOUNDARIES = ("clip", "exit")

# ---- rules: one check per kind of field, each naming the value and the rule it breaks -------------


@dataclass(frozen=True)
class Rule:
    """What values a setting takes; :meth:`check` returns the value normalised or raises ``ValueError``.

    Parameters
    ----------
    kind : {"count", "number", "choice", "flag", "text", "counts"}
        An integer (``minimum`` or more), a finite number above ``minimum`` (``minimum`` itself is not
        allowed), one of ``choices``, ``True``/``False``, a non-empty string, or one integer per state
        or input (each ``minimum`` or more).
    minimum : float, optional
    choices : tuple of str
        For ``"choice"``.
    optional : bool
        ``None`` is allowed too (it means what the field's help says).
    """

    kind: str
    minimum: float | None = None
    choices: tuple[str, ...] = ()
    optional: bool = False

    def check(self, name: str, value: Any) -> Any:
        """``value`` normalised (``int``, ``float``, ``bool``, ``str`` or a tuple of ``int``), or ``ValueError``."""
        if value is None and self.optional:
            return None
        if self.kind == "count":
            rule = None if not self.optional else f"an integer >= {self.minimum:g}, or None"
            return check_int(name, value, minimum=int(self.minimum), integral_float=True, rule=rule)
        if self.kind == "number":
            number = float(value) if isinstance(value, np.floating) else value
            rule = f"a finite number > {self.minimum:g}" + (", or None" if self.optional else "")
            return check_number(name, number, minimum=self.minimum, open_minimum=True, rule=rule)
        if self.kind == "choice":
            if value not in self.choices:
                raise ValueError(f"{name} must be one of {list(self.choices)}, got {value!r}")
            return str(value)
        if self.kind == "flag":
            if not isinstance(value, (bool, np.bool_)):
                raise ValueError(f"{name} must be True or False, got {value!r}")
            return bool(value)
        if self.kind == "text":
            if not isinstance(value, str) or not value:
                raise ValueError(f"{name} must be a non-empty string, got {value!r}")
            return value
        if self.kind == "counts":
            raw = np.asarray(value, dtype=object).reshape(-1) if np.ndim(value) else None
            if raw is None or raw.size == 0:
                raise ValueError(f"{name} must be a non-empty list of integers, got {value!r}")
            out = tuple(check_int(name, v, integral_float=True, rule="a list of integers") for v in raw)
            if min(out) < self.minimum:
                raise ValueError(f"{name} must be >= {self.minimum:g} for every entry, got {list(out)}")
            return out
        raise AssertionError(f"unknown rule kind {self.kind!r}")  # pragma: no cover - a programming error


SYSTEM = "the system's"
"""The ``default`` text of a setting whose default comes from the :class:`ControlProblem`."""


def setting(default: Any, rule: Rule, help: str, *, flag: str | None = None, metavar: str | None = None, **extra):
    """A dataclass field of a settings group, with its ``rule`` and one-line ``help`` in its metadata.

    Parameters
    ----------
    default : object
        The default; :data:`SYSTEM` (the text) for a field that :meth:`Settings.for_system` fills from the
        system (it then has no dataclass default).
    rule : Rule
    help : str
        What the field does, in a line (the command line shows it, with the default).
    flag : str, optional
        The command-line option, by default ``--`` and the name with dashes.
    metavar : str, optional
    **extra
        More metadata (``aliases``: other option strings of the command line).
    """
    metadata = {"rule": rule, "help": help, "flag": flag, "metavar": metavar, "system": default == SYSTEM, **extra}
    if default == SYSTEM:
        return field(metadata=metadata)
    return field(default=default, metadata=metadata)


def _check_fields(obj) -> None:
    """Normalise every field of the frozen dataclass ``obj`` by its rule (the ``__post_init__`` of a group)."""
    for f in fields(obj):
        rule = f.metadata.get("rule")
        if rule is not None:
            object.__setattr__(obj, f.name, rule.check(f.name, getattr(obj, f.name)))


def _names(cls) -> list[str]:
    return [f.name for f in fields(cls)]


# ---- the two solvers -------------------------------------------------------------------------------


@dataclass(frozen=True)
class SemiLagrangian:
    """The semi-Lagrangian solver's settings (:mod:`~decomp_gym.synthesis.semi_lagrangian`, the default).

    A backup steps about ``courant`` cells (``h`` in ``[dt, h_max]``), the evaluation sweeps to
    ``value_tol``, and the improvement minimises each input deterministically (``levels``, then
    ``refinements``).

    Parameters
    ----------
    h_max : float
        The longest step, in seconds.
    courant : float
        Cells a step moves along its fastest state, ``h = courant * min_i spacing_i / |f_i(x, u)|``, clipped
        to ``[dt, h_max]``.
    value_tol : float
        An evaluation stops after the first sweep whose largest change is below ``value_tol * max|V|``.
    early_value_tol : float or None
        While the policy still moves and the improvements search every grid node, an evaluation stops at a
        looser tolerance, ``value_tol * change / policy_tol`` for the last improvement's largest input change (a
        fraction of its range), at most this (:meth:`~.semi_lagrangian.SemiLagrangianRun.tolerance`): the next
        improvement overturns that value anyway. Only an improvement after an evaluation to ``value_tol`` can end the node, so ``converged``
        means what it does without it. ``None`` evaluates to ``value_tol`` every time, as files written before it
        existed did.
    max_sweeps : int
        Sweeps per evaluation at most (a safeguard; the tolerance stops it first).
    evaluation : {"gauss_seidel", "jacobi"}
        In-place sweeps of alternating direction, or Jacobi sweeps.
    interpolation : {"auto", "simplex", "multilinear"}
        Value interpolation at the next state; ``"auto"`` takes the simplex (``d + 1`` corners) for nodes
        of ``simplex_from`` states or more, multilinear (``2**d`` corners) below.
    simplex_from : int
        See ``interpolation``.
    improvement : {"coordinate", "grid", "random"}
        Deterministic minimisation input by input (``levels`` evenly spaced values over ``lims``, then
        ``refinements`` rounds of the best value plus and minus a halving offset); the search over every
        combination of the inputs' levels (``levels ** k`` one-step values), then the same refinements input by
        input (the full search, the coordinate search's reference); or ``prod num_action_samples[U_v]`` uniform
        random draws.
    local_search : bool
        A node whose last search moved no input by a level spacing or more (its action has settled) is searched
        around its action only: the refinement rounds, starting a level spacing away, without the coarse
        levels. An improvement that moves no input by more than ``policy_tol`` schedules a full search of every
        node, and only such a full search ends the node, so ``converged`` means what it does without it.
    levels : int
        Values per input on the coarse level (at least 2).
    refinements : int
        Offset rounds after the coarse level.
    search_margin : float
        A candidate replaces a node's action only where its one-step value is lower by more than
        ``search_margin * max|V|``, so that late improvements do not chase gains below what the
        evaluation resolves. Files written before it existed used ``value_tol``, and load so.
    policy_tol : float
        The node has converged when an improvement over every grid node changes no input by more than
        ``policy_tol`` times its range and the evaluation met ``value_tol``.
    cost_quadrature : {"discounted", "trapezoid"}
        How a backup integrates the stage cost over its step: ``"discounted"`` integrates ``gamma**(t/dt) c``
        (the trapezoid rule on the discounted state cost, the held input's cost exactly), second order in the
        step; ``"trapezoid"`` leaves the discount out inside the step, which biases the value up by about
        ``lambda h / 2`` of itself (``lambda = -ln(gamma) / dt``). Files written before it existed used
        ``"trapezoid"``, and load so.
    exit_step : bool
        A step that would leave ``limits`` is shortened to where it leaves (its chord cut at the box, ``h``
        scaled alike, at least ``dt``) before the clip; with False the whole step is taken and clipped.
    boundary : {"clip", "exit"}
        What a backup whose step leaves ``limits`` (over the node's states) leads to. ``"clip"``: the next
        state is clipped to ``limits`` and its value read there (docs/spec.md section 4's rule, which makes
        the box a wall that stops a state at no cost). ``"exit"``: the step ends the run, as the envs and
        ``closedloop.simulate`` end one that leaves ``limits``: the backup is the stage cost up to the exit
        plus, discounted, the exit value :func:`~.semi_lagrangian.exit_value`, which no run that stays
        exceeds. ``"exit"`` needs grids that resolve the box's edge (a step moves about one cell, so on few
        points per axis nearly every backup reads a node beside the edge), so ``"clip"`` is the default.
        Files written without it load as ``"clip"``.
    max_node_points : int or None
        Grid points a node may have; a larger node's grid is coarsened, the largest per-state count first,
        two points at a time (so odd counts keep their middle node) down to 3, until it fits
        (:meth:`Settings.node_points`). A parent reads its descendants' tables by multilinear interpolation
        where their grids differ.
    lazy_search : bool
        After an improvement over every grid node, search only the nodes near a change: those whose action
        moved in the last improvement, and those within ``ceil(courant)`` cells of a node whose value moved
        by more than the improvement margin. A one-step value reads corners only that far away, so
        elsewhere the search would find what it found before. A partial improvement that moves no input by
        more than ``policy_tol`` schedules a full one, and only a full one that moves none ends the node, so
        the convergence rule is the one without it. Files written before it existed load as False.
    threads : int
        Threads that run the fused kernel's improvement chunks at once (each chunk writes only its own
        rows, so the result is the same for any count), and the evaluation's ``evaluation_blocks``. Mind
        ``solve(workers=...)``: each worker process runs this many.
    evaluation_blocks : int or None
        The numpy backend's evaluation cuts the grid's rows into this many contiguous blocks swept at once,
        one per thread, each reading the others' values from before the sweep
        (:func:`~.sl_sweeps.evaluate_blocks`); one block is the serial Gauss-Seidel sweep. ``None`` takes
        ``threads``. The values depend on the blocks (within ``value_tol``), never on the threads. Files
        written before it existed load as 1.
    fused : bool
        Where the system's dynamics have a compiled twin, run each backup with the input search in one
        compiled pass per block of grid nodes (:mod:`~.sl_backup`); False takes the numpy path. Both give
        the same numbers up to round-off.
    """

    method: ClassVar[str] = "semi_lagrangian"

    h_max: float = setting(0.05, Rule("number", 0), "the longest backup step, in seconds", metavar="SECONDS")
    courant: float = setting(1.0, Rule("number", 0), "cells a backup step moves along its fastest state")
    value_tol: float = setting(
        1e-6, Rule("number", 0), "an evaluation stops once a sweep changes no value by TOL * max|V|", metavar="TOL"
    )
    early_value_tol: float | None = setting(
        1e-3,
        Rule("number", 0, optional=True),
        "while the policy moves, evaluate only to TOL * change / policy_tol, at most this (None: never looser)",
        metavar="TOL",
    )
    max_sweeps: int = setting(100_000, Rule("count", 1), "sweeps per evaluation at most (a safeguard)", metavar="N")
    evaluation: str = setting(
        "gauss_seidel", Rule("choice", choices=("gauss_seidel", "jacobi")), "how an evaluation sweeps"
    )
    interpolation: str = setting(
        "auto",
        Rule("choice", choices=("auto", "simplex", "multilinear")),
        "value interpolation (auto: simplex from --simplex-from states, multilinear below)",
    )
    simplex_from: int = setting(5, Rule("count", 1), "nodes of this many states or more interpolate on simplices")
    improvement: str = setting(
        "coordinate",
        Rule("choice", choices=("coordinate", "grid", "random")),
        "search input by input, over every combination of levels, or random draws (--num-action-samples)",
    )
    local_search: bool = setting(
        False, Rule("flag"), "search a node whose action has settled only around it (a full search decides)"
    )
    levels: int = setting(9, Rule("count", 2), "values per input on the search's coarse level", metavar="N")
    refinements: int = setting(5, Rule("count", 0), "halving offset rounds after the coarse level", metavar="N")
    search_margin: float = setting(
        1e-5,
        Rule("number", 0),
        "an action is replaced only where a candidate's one-step value is lower by more than TOL * max|V|",
        metavar="TOL",
    )
    policy_tol: float = setting(
        1e-3,
        Rule("number", 0),
        "a node has converged when a full improvement moves no input by more than TOL of its range",
        metavar="TOL",
    )
    cost_quadrature: str = setting(
        "discounted",
        Rule("choice", choices=("discounted", "trapezoid")),
        "the stage cost over a step: discounted inside the step (second order), or not (first order)",
    )
    exit_step: bool = setting(True, Rule("flag"), "a step that would leave the limits ends where it leaves them")
    boundary: str = setting(
        "clip",
        Rule("choice", choices=BOUNDARIES),
        "a step that leaves the limits is clipped back (clip, docs/spec.md section 4) or ends the run at the exit "
        "value (exit)",
    )
    max_node_points: int | None = setting(
        None, Rule("count", 1, optional=True), "coarsen nodes over G grid points", metavar="G"
    )
    lazy_search: bool = setting(
        True,
        Rule("flag"),
        "after a full improvement, search only the nodes near a change until a full one decides",
        aliases={"--full-search": False},
    )
    threads: int = setting(1, Rule("count", 1), "threads of the improvement's chunks and the evaluation's blocks")
    evaluation_blocks: int | None = setting(
        None,
        Rule("count", 1, optional=True),
        "sweep the evaluation in N blocks at once (None: --threads); the result depends on N, not on --threads",
        metavar="N",
    )
    fused: bool = setting(True, Rule("flag"), "one compiled pass per block of grid nodes where the dynamics allow")

    LEGACY: ClassVar[dict[str, Callable[[dict], Any]]] = {
        "boundary": lambda data: "clip",
        "lazy_search": lambda data: False,
        "evaluation_blocks": lambda data: 1,
        "search_margin": lambda data: data.get("value_tol", 1e-6),
        "cost_quadrature": lambda data: "trapezoid",
        "early_value_tol": lambda data: None,
        "local_search": lambda data: False,
    }
    """What a file written before a field existed did, by field: the value it loads with."""

    def __post_init__(self) -> None:
        _check_fields(self)

    def node_points(self, points: list[int]) -> tuple[int, ...]:
        """A node's points per state, coarsened to ``max_node_points`` (see the field)."""
        points = list(points)
        cap = self.max_node_points
        while cap is not None and int(np.prod(points, dtype=np.int64)) > cap and max(points) > 3:
            k = int(np.argmax(points))
            points[k] = max(3, points[k] - 2)
        return tuple(points)

    def node_run(self, system, node, descendants, settings, rng):
        """The run of one node (:class:`~.semi_lagrangian.SemiLagrangianRun`)."""
        from .semi_lagrangian import SemiLagrangianRun

        return SemiLagrangianRun(system, node, descendants, settings, rng)

    def check_memory(self, system, nodes, settings) -> None:
        """Refuse, before any node starts, a solve whose largest node would not fit (``InsufficientMemory``)."""
        from .semi_lagrangian import check_memory

        check_memory(system, nodes, settings)

    def lockstep(self):
        """The scheduler that runs ready nodes in lockstep, or None: each node runs alone."""
        return None


@dataclass(frozen=True)
class PaperScheme:
    """The paper scheme's settings (docs/spec.md section 4's modified policy iteration, unchanged:
    one RK4 step of ``dt``, random actions, the policy-change rule).

    Parameters
    ----------
    max_policy_iter : int
        Bellman sweeps per policy evaluation at most (the system's ``max_policy_iter``).
    gtol : float or None
        A policy evaluation stops once a sweep changes the value by less than this everywhere; ``None``
        runs every sweep (the system's ``gtol``).
    stable_iterations : int
        The node is converged after this many consecutive iterations whose policy change is within
        ``u_max_tol`` and ``u_mean_tol``.
    u_max_tol, u_mean_tol : float
        Fractions of each input's range: an iteration is stable when, for every input of the node,
        ``max|du| < u_max_tol * range`` and ``||du||_2 / G < u_mean_tol * range`` (``G`` grid nodes).
    """

    method: ClassVar[str] = "paper"

    max_policy_iter: int = setting(SYSTEM, Rule("count", 1), "Bellman sweeps per evaluation at most", metavar="N")
    gtol: float | None = setting(
        SYSTEM, Rule("number", 0, optional=True), "an evaluation stops once a sweep changes no value by TOL"
    )
    stable_iterations: int = setting(
        50, Rule("count", 1), "a node has converged after N stable iterations in a row", metavar="N"
    )
    u_max_tol: float = setting(
        1.0 / 12.0, Rule("number", 0), "stable: no input moves by TOL of its range or more", metavar="TOL"
    )
    u_mean_tol: float = setting(
        2e-6, Rule("number", 0), "stable: the inputs' mean move is under TOL of their range", metavar="TOL"
    )

    LEGACY: ClassVar[dict[str, Callable[[dict], Any]]] = {}

    def __post_init__(self) -> None:
        _check_fields(self)

    def node_points(self, points: list[int]) -> tuple[int, ...]:
        """A node's points per state: ``num_points`` as they are (the paper scheme never coarsens)."""
        return tuple(points)

    def node_run(self, system, node, descendants, settings, rng):
        """The run of one node (:class:`~.paper_scheme.NodeRun`)."""
        from .paper_scheme import NodeRun

        return NodeRun(system, node, descendants, settings, rng)

    def check_memory(self, system, nodes, settings) -> None:
        """The paper scheme estimates no memory; its nodes are refused by the operating system, if at all."""

    def lockstep(self):
        """The scheduler that runs ready nodes in lockstep, sharing one RK4 call per improvement."""
        from .paper_scheme import solve_lockstep

        return solve_lockstep


SOLVERS = {cls.method: cls for cls in (SemiLagrangian, PaperScheme)}
METHODS = tuple(SOLVERS)
_RENAMED = {"backend": "array_backend"}


# ---- the common part -------------------------------------------------------------------------------


@dataclass(frozen=True)
class Settings:
    """How one decomposition's policies are computed: the part both solvers share, and ``solver``.

    Build it with :meth:`for_system`, which takes the defaults from the :class:`ControlProblem` and routes
    flat keyword options to the part they belong to.

    Parameters
    ----------
    num_points : tuple of int, length n
        Grid nodes per state (the system's ``num_points``; lower it for quick runs).
    num_action_samples : tuple of int, length m
        Random actions per input and improvement; a node draws ``prod num_action_samples[U_v]``. The
        semi-Lagrangian solver uses it only with ``improvement="random"``.
    max_iter : int
        Policy iterations (evaluate, then improve) at most.
    dtype : {"float64", "float32"}
        Precision of the value table and the interpolation weights in the sweeps.
    array_backend : {"numpy", "torch"}
        Where the Bellman sweeps run; ``"torch"`` needs PyTorch and uses ``device``. Files written before
        0.2.0 call it ``backend``.
    device : str
        Torch device for the sweeps (``"cpu"``, ``"cuda"``); any other than ``"cpu"`` needs the torch backend.
    chunk_bytes : int
        Working-memory budget of one chunk of the policy improvement (and of building the interpolation
        stencils); the grid is processed in chunks of about this size.
    max_memory : int or None
        Bytes a node may hold; ``None`` takes the memory available now. The semi-Lagrangian solver refuses
        a node whose estimate exceeds it before it starts (``InsufficientMemory``).
    solver : SemiLagrangian or PaperScheme
        Which solver runs, with its own settings.
    """

    num_points: tuple[int, ...] = setting(SYSTEM, Rule("counts", 2), "grid points per state", metavar="K")
    num_action_samples: tuple[int, ...] = setting(
        SYSTEM,
        Rule("counts", 1),
        "random actions per input (the paper scheme, and --improvement random)",
        metavar="K",
        aliases={"--samples": None},
    )
    max_iter: int = setting(SYSTEM, Rule("count", 1), "policy iterations per node at most", metavar="N")
    dtype: str = setting("float64", Rule("choice", choices=("float64", "float32")), "precision of the sweeps")
    array_backend: str = setting(
        "numpy", Rule("choice", choices=("numpy", "torch")), "where the sweeps run", flag="--array-backend"
    )
    device: str = setting("cpu", Rule("text"), "torch device of --array-backend torch (e.g. cuda)")
    chunk_bytes: int = setting(
        64 * 2**20, Rule("count", 1), "working memory of one chunk of the improvement", metavar="BYTES"
    )
    max_memory: int | None = setting(
        None, Rule("count", 1, optional=True), "memory a node may use (None: the memory available)", metavar="SIZE"
    )
    solver: SemiLagrangian | PaperScheme = field(default_factory=SemiLagrangian)

    def __post_init__(self) -> None:
        _check_fields(self)
        if not isinstance(self.solver, tuple(SOLVERS.values())):
            raise TypeError(f"solver must be a SemiLagrangian or a PaperScheme, got {type(self.solver).__name__}")
        if self.array_backend == "numpy" and self.device != "cpu":
            raise ValueError(
                f"device={self.device!r} needs array_backend='torch' (--array-backend torch); the numpy backend runs on the "
                "CPU (device='cpu')"
            )

    @property
    def method(self) -> str:
        """Which solver runs: ``"semi_lagrangian"`` or ``"paper"``."""
        return self.solver.method

    def node_points(self, dims) -> tuple[int, ...]:
        """Grid points per state of a node over the states ``dims`` (sorted): ``num_points``, coarsened to
        ``max_node_points`` by the semi-Lagrangian solver."""
        return self.solver.node_points([self.num_points[i] for i in sorted(dims)])

    # ---- keyword options ---------------------------------------------------------------------------

    @classmethod
    def option_names(cls, method: str | None = None) -> list[str]:
        """The keyword options :meth:`for_system` accepts: the common ones, ``method`` and the solver's (both
        solvers' without ``method``)."""
        groups = [SOLVERS[method]] if method is not None else list(SOLVERS.values())
        return [n for n in _names(cls) if n != "solver"] + ["method"] + [n for g in groups for n in _names(g)]

    @classmethod
    def _split(cls, options: dict, method: str) -> tuple[dict, dict]:
        """``options`` cut into the common part's and ``method``'s; raises ``OptionError`` on any other key."""
        common_names = set(_names(cls)) - {"solver"}
        own = set(_names(SOLVERS[method]))
        common, solver = {}, {}
        for key, value in options.items():
            if key in common_names:
                common[key] = value
            elif key in own:
                solver[key] = value
            elif key != "method":
                raise OptionError(_unknown_message(key, method, cls.option_names(method)))
        return common, solver

    @classmethod
    def for_system(cls, system: ControlProblem, **options) -> Settings:
        """The system's defaults, with ``options`` overriding them.

        The defaults are, in increasing precedence: the groups', the system's grid and iteration limits, and
        the system's own ``solver_defaults`` (the configuration its results were measured with, e.g. the
        quadcopter's ``h_max``; those of the solver that does not run are left out); ``options`` override all
        of them. ``num_points`` and ``num_action_samples`` may be a single integer (the same for every state
        or input). ``method`` picks the solver; the other options may be common ones or that solver's.

        Raises
        ------
        TypeError
            (an ``OptionError``) On an unknown option, or one of the other solver's; the message names it and
            the options that are valid. Also for an unknown key in the system's ``solver_defaults``, naming
            the system.
        ValueError
            On a value that breaks a rule, or a list of the wrong length.
        """
        recommended = dict(system.solver_defaults)
        unknown = sorted(set(recommended) - set(cls.option_names()))
        if unknown:
            raise OptionError(
                f"system {system.name!r} has unknown solver_defaults {unknown}; known: {cls.option_names()}"
            )
        method = options.get("method", recommended.get("method", SemiLagrangian.method))
        if method not in SOLVERS:
            raise ValueError(f"method must be one of {list(METHODS)}, got {method!r}")
        mine = set(cls.option_names(method))
        common, own = cls._split({**{k: v for k, v in recommended.items() if k in mine}, **options}, method)
        values = {
            "num_points": tuple(int(k) for k in system.num_points),
            "num_action_samples": tuple(int(k) for k in system.num_action_samples),
            "max_iter": system.max_iter,
            **common,
        }
        for name, size in (("num_points", system.n), ("num_action_samples", system.m)):
            raw = values[name]
            if np.ndim(raw) == 0:
                raw = [raw] * size
            if len(raw) != size:
                raise ValueError(f"{name} needs {size} entries for {system.name}, got {len(raw)}: {list(raw)}")
            values[name] = tuple(raw)
        if method == PaperScheme.method:
            own = {"max_policy_iter": system.max_policy_iter, "gtol": system.gtol, **own}
        return cls(**values, solver=SOLVERS[method](**own))

    def replace(self, **options) -> Settings:
        """A copy with ``options`` changed (flat, as for :meth:`for_system`); a new ``method`` starts that
        solver from its defaults (the paper scheme's ``max_policy_iter`` and ``gtol`` must then be given).

        Raises
        ------
        TypeError
            (an ``OptionError``) On an unknown option, or one of the other solver's.
        """
        method = options.get("method", self.method)
        if method not in SOLVERS:
            raise ValueError(f"method must be one of {list(METHODS)}, got {method!r}")
        common, own = self._split(options, method)
        solver = dataclasses.replace(self.solver, **own) if method == self.method else SOLVERS[method](**own)
        return dataclasses.replace(self, **common, solver=solver)

    def check(self, system: ControlProblem) -> None:
        """Raise ``ValueError`` unless the list lengths match the system."""
        if len(self.num_points) != system.n:
            raise ValueError(f"num_points has {len(self.num_points)} entries; {system.name} has {system.n} states")
        if len(self.num_action_samples) != system.m:
            raise ValueError(
                f"num_action_samples has {len(self.num_action_samples)} entries; {system.name} has {system.m} inputs"
            )

    # ---- files -------------------------------------------------------------------------------------

    def to_dict(self) -> dict:
        """A JSON-ready dict: the common fields, ``method`` and ``solver`` (the solver's fields)."""
        out = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "solver"}
        out["num_points"] = list(self.num_points)
        out["num_action_samples"] = list(self.num_action_samples)
        out["method"] = self.method
        out["solver"] = {f.name: getattr(self.solver, f.name) for f in fields(self.solver)}
        return out

    @classmethod
    def from_dict(cls, data: dict) -> Settings:
        """Inverse of :meth:`to_dict`; unknown keys raise ``TypeError`` (an ``OptionError``) naming them.

        Files written before the groups existed hold every field of both solvers flat. Those load: each key
        goes to its part, the other solver's keys are dropped, ``backend`` reads as ``array_backend``, and a
        file without ``method`` was the paper scheme's (it predates the semi-Lagrangian solver). A field a file
        lacks takes what the solver did before the field existed (the groups' ``LEGACY``: ``boundary``
        ``"clip"``, ``lazy_search`` False, ``evaluation_blocks`` 1, ``search_margin`` the file's ``value_tol``).
        """
        if not isinstance(data, dict):
            raise ValueError(f"solver settings must be a JSON object, got {type(data).__name__}")
        _check_json_types(cls, {k: v for k, v in data.items() if k != "solver"})
        if isinstance(data.get("solver"), dict):
            _check_json_types(SOLVERS.get(data.get("method"), SemiLagrangian), data["solver"])
        data = dict(data)
        method = data.pop("method", PaperScheme.method)
        if method not in SOLVERS:
            raise ValueError(f"method must be one of {list(METHODS)}, got {method!r}")
        group = SOLVERS[method]
        common_names = [n for n in _names(cls) if n != "solver"]
        if "solver" in data:
            own = data.pop("solver")
            if not isinstance(own, dict):
                raise ValueError(f"solver settings' 'solver' must be a JSON object, got {type(own).__name__}")
            unknown = sorted(set(data) - set(common_names)) + sorted(set(own) - set(_names(group)))
            if unknown:
                raise OptionError(
                    f"unknown solver settings {unknown}; known: {common_names + ['method', 'solver']} and, in "
                    f"'solver' for method={method!r}, {_names(group)}"
                )
            common = data
        else:
            for old, new in _RENAMED.items():
                if old in data:
                    data.setdefault(new, data.pop(old))
            every = set(common_names) | {n for g in SOLVERS.values() for n in _names(g)}
            unknown = sorted(set(data) - every)
            if unknown:
                raise OptionError(f"unknown solver settings {echo(unknown)}; known: {sorted(every | {'method'})}")
            common = {k: v for k, v in data.items() if k in common_names}
            own = {k: v for k, v in data.items() if k in _names(group)}
        for name, legacy in group.LEGACY.items():
            if name not in own:
                own[name] = legacy(own)
        missing = [f.name for f in fields(group) if f.metadata.get("system") and f.name not in own]
        missing += [f.name for f in fields(cls) if f.metadata.get("system") and f.name not in common]
        if missing:
            raise ValueError(f"solver settings lack {missing}")
        if isinstance(common.get("num_points"), list):
            common["num_points"] = tuple(common["num_points"])
        return cls(**common, solver=group(**own))


def _check_json_types(cls, data: dict) -> None:
    """Raise ``ValueError`` naming the first key of ``data`` whose JSON value is not of the type of the field of
    that name in ``cls`` or in either solver (a string for a number, a float for an integer); keys of no field
    are left to the unknown-key check."""
    hints = {}
    for group in (*SOLVERS.values(), cls):
        types_of = typing.get_type_hints(group)
        hints.update({name: types_of[name] for name in _names(group)})
    hints["method"] = str
    for key, value in data.items():
        if key in hints and key != "solver" and not _fits(value, hints[key]):
            raise ValueError(f"solver setting {key} must be {_described(hints[key])}, got {echo(value)}")


def _fits(value, hint) -> bool:
    """Whether the JSON value ``value`` is of the type ``hint`` (a field annotation of a settings group)."""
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


def _unknown_message(key: str, method: str, known: list[str]) -> str:
    """Why ``key`` is refused for ``method``: another solver's setting, a renamed one, or unknown."""
    for other, group in SOLVERS.items():
        if other != method and key in _names(group):
            return f"solver option {key!r} belongs to method={other!r}, not method={method!r}; known: {known}"
    if key in _RENAMED:
        return f"unknown solver option {key!r} (renamed {_RENAMED[key]!r} in 0.2.0); known: {known}"
    return f"unknown solver options [{key!r}]; known: {known}"
