"""How long a DP solve will take, and how much memory it needs, before it starts.

The CLI's ``--yes`` gate, ``pick --max-dp-seconds`` and ``design``'s budget all ask :func:`projected_dp_seconds`;
the models are fitted by :func:`fit_time_model` to measured solves (``benchmarks/dp_time_model.py``, which also
prints each model's ratio to the measured time).

The semi-Lagrangian solver (the default)
----------------------------------------
A node's policy iterations each evaluate the policy by Gauss-Seidel sweeps over its ``G`` grid points (each
backup reading ``C`` interpolation corners: ``d + 1`` for the simplex interpolation, ``2**d`` for the multilinear
one) and search its ``k`` inputs, one after the other, at the points near a change. A value settles after about
``E = 1 / (1 - gamma ** (h / dt))`` backups, the discounted horizon in steps of ``h``, the step that moves a state
about ``courant`` cells (clipped to ``[dt, h_max]``); more inputs take more iterations to agree. So::

    seconds = c_solve + sum_v (c_node + G_v * (c_sweep * C_v * E_v + c_search * k_v ** 1.5 / t))

with ``G_v`` the node's grid points after ``max_node_points``, ``t`` the threads that share the search
(``SemiLagrangian.threads``, at most the machine's cores) and ``E_v`` from the median step over 256 states of the
node's box drawn from a fixed seed, with the node's inputs drawn in ``lims`` (:func:`node_features`).
``c_solve`` is paid once (loading the compiled kernels). The figures are seconds with a core to itself; on a
shared machine the wall time grows with the load, which ``design`` measures and applies.

The paper scheme (``method="paper"``)
-------------------------------------
``seconds = sum_v (c_node + c_sweep * M * MP + c_evaluation * e_v + c_improvement * i_v)``, with ``e_v`` and
``i_v`` the two terms of docs/spec.md section 2 step 5's flop count of the node (policy evaluation and policy
improvement, from :func:`~decomp_gym.estimate.lqr.flops_formula`) at the settings' grid, action samples and iteration
limits, and ``M * MP`` the node's sweeps at most, each of which has a fixed cost beside its flops (it dominates
on the small nodes).
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..systems.problem import ControlProblem
from ..tree import InputTree, Node, parse_tree
from .settings import Settings

__all__ = [
    "PAPER_SCHEME_MODEL",
    "SEMI_LAGRANGIAN_MODEL",
    "PaperSchemeModel",
    "SemiLagrangianModel",
    "fit_time_model",
    "node_features",
    "paper_node_features",
    "projected_dp_bytes",
    "projected_dp_seconds",
]


@dataclass(frozen=True)
class SemiLagrangianModel:
    """Coefficients of the semi-Lagrangian solver's time (module docstring), in seconds."""

    c_solve: float
    c_node: float
    c_sweep: float
    c_search: float

    def node_seconds(self, points: float, corners: int, horizon: float, inputs: int, threads: int) -> float:
        """One node's seconds: ``c_node + G (c_sweep C E + c_search k**1.5 / t)``."""
        return self.c_node + points * (self.c_sweep * corners * horizon + self.c_search * inputs**1.5 / threads)


@dataclass(frozen=True)
class PaperSchemeModel:
    """Coefficients of the paper scheme's time (module docstring), in seconds."""

    c_node: float
    c_sweep: float
    c_evaluation: float
    c_improvement: float

    def node_seconds(self, sweeps: float, evaluation: float, improvement: float) -> float:
        """One node's seconds: ``c_node + c_sweep M MP + c_evaluation e + c_improvement i``."""
        return self.c_node + self.c_sweep * sweeps + self.c_evaluation * evaluation + self.c_improvement * improvement


#: Fitted by :func:`fit_time_model` to the semi-Lagrangian solves of ``benchmarks/dp_time_model.json``
#: (``benchmarks/dp_time_model.py --fit``). Its solves load the compiled kernels beforehand, so the per-solve
#: cost fits to nothing: a fresh process adds the kernels' loading, about a second.
SEMI_LAGRANGIAN_MODEL = SemiLagrangianModel(c_solve=0.0, c_node=3.36e-3, c_sweep=4.37e-8, c_search=1.36e-4)

#: Fitted by :func:`fit_time_model` to the paper-scheme solves of ``benchmarks/dp_time_model.json``.
PAPER_SCHEME_MODEL = PaperSchemeModel(c_node=0.0, c_sweep=5.33e-6, c_evaluation=1.19e-9, c_improvement=1.49e-8)


def _threads(settings: Settings) -> int:
    return max(1, min(getattr(settings.solver, "threads", 1), os.cpu_count() or 1))


def paper_node_features(system: ControlProblem, settings: Settings, node: Node) -> tuple[float, float, float]:
    """``(M MP, e, i)`` of a paper-scheme node (module docstring): its sweeps at most and the evaluation and
    improvement terms of its flop count (the count with no action samples is the evaluation's alone)."""
    from ..estimate.lqr import flops_formula

    sized = _sized(system, settings)
    grid = float(np.prod(sized.num_points[list(node.subtree_states)].astype(float)))
    actions = float(np.prod(sized.num_action_samples[list(node.inputs)].astype(float)))
    d = len(node.subtree_states)
    evaluation = float(flops_formula(sized, grid, 0.0, d))
    improvement = float(flops_formula(sized, grid, actions, d)) - evaluation
    return float(sized.max_iter * sized.max_policy_iter), evaluation, improvement


def node_features(system: ControlProblem, settings: Settings, node: Node) -> tuple[float, int, float, int]:
    """``(G, C, E, k)`` of a semi-Lagrangian node (module docstring): grid points after ``max_node_points``,
    interpolation corners, the discounted horizon in steps and the inputs."""
    from .semi_lagrangian import _simplex
    from .sl_stencils import corners

    dims = list(node.subtree_states)
    d = len(dims)
    points = np.array(settings.node_points(node.subtree_states), dtype=float)
    rng = np.random.default_rng(0)
    lo, hi = system.limits[dims, 0], system.limits[dims, 1]
    x = np.tile(system.goal, (256, 1))
    x[:, dims] = rng.uniform(lo, hi, (256, d))
    u = np.tile(system.u0, (256, 1))
    inputs = list(node.inputs)
    u[:, inputs] = rng.uniform(system.lims[inputs, 0], system.lims[inputs, 1], (256, len(inputs)))
    with np.errstate(all="ignore"):
        speed = np.abs(np.nan_to_num(np.real(system.f(x, u))[:, dims], nan=0.0, posinf=0.0, neginf=0.0))
        steps = settings.solver.courant * np.min((hi - lo) / (points - 1) / np.maximum(speed, 1e-12), axis=1)
    h = float(np.median(np.clip(steps, system.dt, max(settings.solver.h_max, system.dt))))
    horizon = 1.0 / (1.0 - system.gamma ** (h / system.dt)) if system.gamma < 1 else 1e6
    return float(np.prod(points)), corners(d, _simplex(settings, d)), horizon, len(node.inputs)


def projected_dp_seconds(
    system: ControlProblem,
    tree: InputTree,
    settings: Settings | None = None,
    *,
    model: SemiLagrangianModel | PaperSchemeModel | None = None,
    **options,
) -> float:
    """Projected seconds of ``solve(system, tree, settings)`` with a core to itself (module docstring).

    Parameters
    ----------
    system : ControlProblem
    tree : InputTree
    settings : Settings, optional
        The solve's settings; by default ``Settings.for_system(system, **options)`` (so the system's
        ``solver_defaults`` apply).
    model : SemiLagrangianModel or PaperSchemeModel, optional
        The coefficients; by default the fitted model of the settings' method.
    **options
        Settings overrides, when ``settings`` is not given.
    """
    if settings is None:
        settings = Settings.for_system(system, **options)
    elif options:
        settings = settings.replace(**options)
    if settings.method == "paper":
        paper = PAPER_SCHEME_MODEL if model is None else model
        return sum(paper.node_seconds(*paper_node_features(system, settings, node)) for node in tree.nodes)
    sl = SEMI_LAGRANGIAN_MODEL if model is None else model
    threads = _threads(settings)
    return sl.c_solve + sum(sl.node_seconds(*node_features(system, settings, node), threads) for node in tree.nodes)


def projected_dp_bytes(system: ControlProblem, tree: InputTree, settings: Settings | None = None, **options) -> int:
    """Bytes the largest node of ``tree`` holds while it is solved (semi-Lagrangian; the paper scheme's node
    tables, one value and one policy table per grid point and input, and its action batch, otherwise)."""
    from .semi_lagrangian import node_memory

    if settings is None:
        settings = Settings.for_system(system, **options)
    elif options:
        settings = settings.replace(**options)
    largest = 0
    for node in tree.nodes:
        points = int(np.prod(settings.node_points(node.subtree_states), dtype=np.int64))
        inputs = len(node.inputs)
        if settings.method == "semi_lagrangian":
            need = node_memory(points, len(node.subtree_states), inputs, settings)
        else:
            need = points * 8 * (2 + inputs) + settings.chunk_bytes
        largest = max(largest, need)
    return largest


def fit_time_model(runs: Sequence[dict]) -> dict:
    """Fit both models to measured solves.

    Parameters
    ----------
    runs : sequence of dict
        As ``benchmarks/dp_time_model.py --measure`` records them: ``system`` (a registered name), ``tree``
        (notation, JSON or ``"joint"``), ``options`` (the settings given) and ``cpu`` (the solve's CPU seconds).
        Runs with an ``"error"`` are skipped.

    Returns
    -------
    dict
        ``{"semi_lagrangian": SemiLagrangianModel, "paper": PaperSchemeModel}``: the non-negative coefficients
        that minimise the squared log-ratios of projected to measured times (factor errors, so that small and
        large solves count alike). A solve is measured by its CPU seconds: a one-thread solve's wall time with a
        core to itself, whatever else the machine runs. Threads do not change the work, so a solve with more
        threads enters as the same work on one (its projection at one thread).

    Raises
    ------
    ValueError
        If either method has fewer solves than coefficients, or a time is not positive.
    """
    from scipy.optimize import least_squares

    from ..systems import get_system

    rows: dict[str, list[list[float]]] = {"semi_lagrangian": [], "paper": []}
    times: dict[str, list[float]] = {"semi_lagrangian": [], "paper": []}
    for run in runs:
        if "error" in run:
            continue
        system = get_system(run["system"])
        settings = Settings.for_system(system, **run["options"])
        tree = InputTree.undecomposed(system.n, system.m) if run["tree"] == "joint" else parse_tree(run["tree"], system)
        if settings.method == "paper":
            features = [[1.0, *paper_node_features(system, settings, node)] for node in tree.nodes]
        else:
            features = []
            for node in tree.nodes:
                G, C, E, k = node_features(system, settings, node)
                features.append([0.0, 1.0, G * C * E, G * k**1.5])
            features[0][0] = 1.0
        rows[settings.method].append(list(np.sum(features, axis=0)))
        times[settings.method].append(float(run["cpu"]))
    fitted = {}
    for method, kind in (("semi_lagrangian", SemiLagrangianModel), ("paper", PaperSchemeModel)):
        A, t = np.array(rows[method], dtype=float), np.array(times[method], dtype=float)
        size = len(dataclasses.fields(kind))
        if len(t) < size:
            raise ValueError(f"fitting the {method} time model needs at least {size} solves, got {len(t)}")
        if not np.all(t > 0):
            raise ValueError(f"every {method} solve time must be positive")

        def log_ratio(p, A=A, t=t):
            return np.log(A @ np.exp(p)) - np.log(t)

        # positive coefficients through logs (one the data do not need tends to 0); each starts where its
        # column alone would explain the median solve
        start = np.log([max(float(np.median(t / np.maximum(c, 1e-300))) / size, 1e-15) for c in A.T])
        coef = np.exp(least_squares(log_ratio, start, xtol=1e-12, ftol=1e-12).x)
        fitted[method] = kind(*(float(c) for c in coef))
    return fitted


def _sized(system: ControlProblem, settings: Settings) -> ControlProblem:
    """``system`` with the settings' grid, action samples and iteration limits, for docs/spec.md section 2 step 5's flop
    count."""
    return dataclasses.replace(
        system,
        num_points=np.array(settings.num_points),
        num_action_samples=np.array(settings.num_action_samples),
        max_iter=settings.max_iter,
        max_policy_iter=settings.solver.max_policy_iter,
    )
