"""Basins of attraction: success over sampled initial states or over 2-D slices of the state space."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .._memory import check_memory
from .._validate import check_int
from ..costs import start_box
from ..systems.problem import ControlProblem
from .analytic import _system_of, simulate
from .env_rollout import rollout
from .policies import SECONDS, Policy

__all__ = ["Basin", "BasinInterrupted", "basin", "basin_slice", "sample_states"]


@dataclass(frozen=True, eq=False)
class Basin:
    """Success over a set of initial states.

    Attributes
    ----------
    states : ndarray, shape (N, n)
    success : ndarray of bool, shape (N,)
    seconds : float
        Wall time of the evaluation.
    axes : tuple, optional
        For a 2-D slice: ``(i, j, values_i, values_j)``; ``success.reshape(len(values_i), len(values_j))``
        is the map.
    clipped : tuple of bool
        For a 2-D slice: whether the range asked for state ``i`` (``j``) reached outside ``limits`` and was
        cut to them.
    planned : int, optional
        The initial states asked for; more than ``success.size`` when an interrupted run kept its first runs.
    """

    states: np.ndarray
    success: np.ndarray
    seconds: float
    axes: tuple | None = None
    clipped: tuple[bool, bool] = (False, False)
    planned: int | None = None

    @property
    def success_rate(self) -> float:
        """Share of initial states that succeed."""
        return float(np.mean(self.success)) if self.success.size else 0.0

    @property
    def complete(self) -> bool:
        """Whether every planned initial state was run (False for the part an interrupted run kept)."""
        return self.planned is None or self.success.size == self.planned

    def to_dict(self) -> dict:
        """``samples`` (the states run), ``planned``, ``complete``, ``success_rate``, ``seconds`` (JSON-ready)."""
        return {
            "samples": int(self.success.size),
            "planned": int(self.success.size if self.planned is None else self.planned),
            "complete": self.complete,
            "success_rate": self.success_rate,
            "seconds": float(self.seconds),
        }


class BasinInterrupted(KeyboardInterrupt):
    """A :func:`basin` (or :func:`basin_slice`) stopped by ``KeyboardInterrupt``; ``basin`` holds the runs done.

    ``basin.states`` and ``basin.success`` are the first ``basin.success.size`` of the ``basin.planned`` initial
    states, in order, so the part kept is an unbiased sample of the box when the states were drawn at random.
    """

    def __init__(self, basin: Basin) -> None:
        super().__init__(f"basin interrupted after {basin.success.size} of {basin.planned} initial states")
        self.basin = basin


def sample_states(
    system: ControlProblem,
    samples: int,
    rng: np.random.Generator | int | None = None,
    bounds: str | np.ndarray = "limits",
) -> np.ndarray:
    """``samples`` initial states uniform in ``limits`` (default), ``state_bounds``, or an explicit (n, 2) box.

    ``"state_bounds"`` means ``state_bounds`` clipped to ``limits`` (docs/spec.md section 7), as the envs' ``reset``
    draws them: uniform in the box where the two overlap (:func:`~decomp_gym.costs.start_box`), not uniform
    samples of ``state_bounds`` clipped afterwards, which would put mass on the limits (the quadcopter's
    +-pi/4 on ``phi`` and ``theta`` exceed its limits' +-0.7). Every start of the package is drawn here.
    """
    if isinstance(bounds, str):
        if bounds not in ("limits", "state_bounds"):
            raise ValueError(f"bounds must be 'limits', 'state_bounds' or an (n, 2) box, got {bounds!r}")
        box = start_box(system) if bounds == "state_bounds" else system.limits
    else:
        box = np.asarray(bounds, dtype=float)
        if box.shape != (system.n, 2):
            raise ValueError(f"bounds box must have shape ({system.n}, 2), got {box.shape}")
    samples = check_int("samples", samples, minimum=1, integral_float=True)
    check_memory(4 * 8 * int(samples) * system.n, f"{int(samples):,} initial states", "draw fewer states (--samples)")
    if not isinstance(rng, np.random.Generator):
        rng = np.random.default_rng(None if rng is None else check_int("seed", rng, minimum=0))
    return rng.uniform(box[:, 0], box[:, 1], size=(int(samples), system.n))


def basin(
    policy: Policy,
    system: ControlProblem | None = None,
    *,
    samples: int = 200,
    seed: int | None = 0,
    states: np.ndarray | None = None,
    bounds: str | np.ndarray = "limits",
    env=None,
    seconds: float = SECONDS,
    tolerance=None,
    stop_outside_limits: bool = True,
    batch: int = 1024,
    progress: Callable[[int, int], None] | None = None,
) -> Basin:
    """Basin of attraction: the share of initial states whose run succeeds.

    Parameters
    ----------
    policy : callable
    system : ControlProblem, optional
    samples, seed, bounds
        Initial states uniform in ``bounds`` (:func:`sample_states`) unless ``states`` is given.
    states : array, shape (N, n), optional
        Explicit initial states (a grid, say).
    env : gymnasium.Env or callable, optional
        Run each state in this env (a loop); without it the analytic model runs all states at once,
        in batches of ``batch``.
    seconds, tolerance, stop_outside_limits
        As in :func:`simulate`. The envs always stop at the limits; with the analytic model
        ``stop_outside_limits=False`` counts a run that leaves ``limits`` on the way and still ends
        at the goal as a success.
    progress : callable, optional
        ``progress(done, total)`` after every env run, or every analytic batch.

    Raises
    ------
    BasinInterrupted
        On ``KeyboardInterrupt``; its ``basin`` holds the runs finished before it (``complete`` is False).
    """
    system = _system_of(policy, system)
    start = time.perf_counter()
    X = (
        sample_states(system, samples, seed, bounds)
        if states is None
        else np.atleast_2d(np.asarray(states, dtype=float))
    )
    done: list[np.ndarray] = []

    def kept() -> Basin:
        ok = np.concatenate(done) if done else np.zeros(0, dtype=bool)
        return Basin(X[: len(ok)], ok, time.perf_counter() - start, planned=len(X))

    try:
        if env is None:
            for i in range(0, len(X), batch):
                runs = simulate(
                    policy,
                    X[i : i + batch],
                    system,
                    seconds=seconds,
                    tolerance=tolerance,
                    stop_outside_limits=stop_outside_limits,
                    record=False,
                )
                done.append(np.asarray(runs.success, dtype=bool))
                _report(progress, len(X), done)
        else:
            if not stop_outside_limits:
                raise ValueError("stop_outside_limits=False needs the analytic model; the envs stop at the limits")
            factory = env if not hasattr(env, "step") else None
            live = env() if factory is not None else env
            try:
                for x in X:
                    done.append(
                        np.array([rollout(policy, live, x, system, seconds=seconds, tolerance=tolerance).success])
                    )
                    _report(progress, len(X), done)
            finally:
                if factory is not None:
                    live.close()
    except KeyboardInterrupt as exc:
        if isinstance(exc, BasinInterrupted):
            raise
        raise BasinInterrupted(kept()) from None
    return kept()


def _report(progress: Callable[[int, int], None] | None, total: int, done: list[np.ndarray]) -> None:
    if progress is not None:
        progress(sum(len(d) for d in done), total)


def basin_slice(
    policy: Policy,
    system: ControlProblem | None = None,
    *,
    states: tuple = (0, 1),
    points: int | tuple[int, int] = 21,
    box: np.ndarray | None = None,
    center=None,
    **kwargs,
) -> Basin:
    """Success over a 2-D grid of two states, the others at the goal (the paper's basin panels).

    Parameters
    ----------
    states : pair of int or str
        The two states (indices or names).
    points : int or pair
        Grid points per state.
    box : array (2, 2), optional
        Ranges of the two states; ``limits`` by default. A range is cut to ``limits`` where it reaches
        outside them (a start there fails by construction: the runs stop at the limits), and the result's
        ``clipped`` says which; a range wholly outside raises ``ValueError``.
    center : array (n,), optional
        Values of the other states; the goal by default.
    **kwargs
        Passed to :func:`basin` (``env``, ``seconds``, ``tolerance``, ``stop_outside_limits``).
    """
    system = _system_of(policy, system)
    i, j = (system.state_index(s) if isinstance(s, str) else int(s) for s in states)
    if i == j:
        raise ValueError(f"basin_slice needs two different states, got {states}")
    pi, pj = (points, points) if np.ndim(points) == 0 else points
    check_memory(
        4 * 8 * int(pi) * int(pj) * system.n,
        f"a {int(pi)} x {int(pj)} slice of initial states",
        "use fewer grid points (--points)",
    )
    limits = system.limits[[i, j]]
    asked = limits if box is None else np.asarray(box, dtype=float)
    if asked.shape != (2, 2) or not np.all(np.isfinite(asked)) or np.any(asked[:, 0] > asked[:, 1]):
        raise ValueError(f"box must be two finite ranges [[lo, hi], [lo, hi]] with lo <= hi, got {box!r}")
    rng_box = np.clip(asked, limits[:, :1], limits[:, 1:])
    outside = [k for k in range(2) if asked[k, 1] < limits[k, 0] or asked[k, 0] > limits[k, 1]]
    if outside:
        k = outside[0]
        raise ValueError(
            f"box range {asked[k].tolist()} of state {system.state_names[(i, j)[k]]!r} lies outside its limits "
            f"{limits[k].tolist()}; a basin slice must lie inside limits"
        )
    clipped = tuple(bool(np.any(rng_box[k] != asked[k])) for k in range(2))
    vi = np.linspace(rng_box[0, 0], rng_box[0, 1], int(pi))
    vj = np.linspace(rng_box[1, 0], rng_box[1, 1], int(pj))
    base = system.goal if center is None else np.asarray(center, dtype=float)
    X = np.tile(base, (len(vi) * len(vj), 1))
    gi, gj = np.meshgrid(vi, vj, indexing="ij")
    X[:, i], X[:, j] = gi.ravel(), gj.ravel()
    result = basin(policy, system, states=X, **kwargs)  # interrupted: the part kept has no map (axes None)
    return Basin(result.states, result.success, result.seconds, (i, j, vi, vj), clipped, planned=len(X))
