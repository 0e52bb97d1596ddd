"""Compile the numba kernels before anything is timed: :func:`warm_up`.

The estimator (:mod:`decomp_gym._kernels`), both DP solvers (:mod:`decomp_gym.synthesis.multilinear`,
``sl_stencils``, ``sl_sweeps``, ``sl_backup``), the closed-loop runner and the systems' compiled dynamics are numba
kernels. Each compiles on its first call in a fresh install (minutes in all on two cores), and loads
from numba's disk cache in a later process (a fraction of a second each). A timing that contains that
first call measures the compiler, not the work, and a small problem timed first can read slower than a
large one timed after it. :func:`warm_up` makes every first call on tiny problems, so that what is
timed next is the work.

Worker processes forked afterwards inherit the compiled code; spawned ones load it from the disk cache
written here.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from .systems.linear_kernel import LinearDynamics
from .systems.problem import ControlProblem
from .tree import InputTree, parse_tree

__all__ = ["WarmUp", "warm_up", "warm_up_problem"]

#: The toy's matrices: a double integrator ``p' = v + u1 / 2``, ``v' = u2`` (two inputs, so it has decompositions).
_A = np.array([[0.0, 1.0], [0.0, 0.0]])
_B = np.array([[0.5, 0.0], [0.0, 1.0]])


@dataclass(frozen=True)
class WarmUp:
    """What :func:`warm_up` did.

    Attributes
    ----------
    seconds : float
        Wall time of the whole warm-up: the compile (or cache load) that later timings no longer contain.
    parts : dict of str to float
        Wall time per part, in order: ``"estimator"``, ``"semi-Lagrangian DP"``, ``"paper DP"``, ``"closed loop"``,
        then one entry per system warmed up.
    """

    seconds: float
    parts: Mapping[str, float]

    def __str__(self) -> str:
        parts = ", ".join(f"{name} {seconds:.1f} s" for name, seconds in self.parts.items())
        return f"{self.seconds:.1f} s ({parts})"


def warm_up_problem(compiled: bool = True) -> ControlProblem:
    """The toy of :func:`warm_up`: two states, two inputs, linear, on a 5 x 5 grid.

    Parameters
    ----------
    compiled : bool
        Dynamics with a compiled twin (:class:`~decomp_gym.systems.linear_kernel.LinearDynamics`, which takes
        the semi-Lagrangian solver's fused kernel), or a plain function (its numpy path).
    """
    dynamics = LinearDynamics(_A, _B) if compiled else _plain_linear
    return ControlProblem(
        name="warm-up toy",
        state_names=("p", "v"),
        input_names=("u1", "u2"),
        dynamics=dynamics,
        goal=np.zeros(2),
        u0=np.zeros(2),
        Q=np.eye(2),
        R=0.1 * np.eye(2),
        gamma=0.99,
        dt=0.01,
        limits=[[-1.0, 1.0], [-1.0, 1.0]],
        state_bounds=[[-0.5, 0.5], [-0.5, 0.5]],
        lims=[[-1.0, 1.0], [-1.0, 1.0]],
        num_points=[5, 5],
        num_action_samples=[3, 3],
        max_iter=3,
        max_policy_iter=3,
        goal_tolerances={},
    )


def _plain_linear(x, u):
    return np.asarray(x) @ _A.T + np.asarray(u) @ _B.T


def warm_up(systems: Sequence[ControlProblem | str] = (), *, seed: int = 0) -> WarmUp:
    """Make the first call of every numba kernel now, on tiny problems, and return how long that took.

    Runs on :func:`warm_up_problem`: the Evaluator over all 8 of its trees (and their exhaustive search, in this
    process), the semi-Lagrangian DP (its fused
    and its numpy path) and the paper's scheme on a decoupled and a cascaded tree, and the closed loop of
    the LQR and of a solved policy. Then, for each system of ``systems``: its dynamics on a batch, the
    Evaluator on a few of its trees, both DP solvers on a decoupled tree over 3 points per state, and a few
    closed-loop steps (the first robot named warms the fused closed-loop runner of all of them, which
    linear dynamics do not take). Call it before timing anything; the report (``decomp-gym reproduce``) does, and
    reports the time apart.

    Parameters
    ----------
    systems : sequence of ControlProblem or str
        Systems (or registered names) whose own kernels to warm up too.
    seed : int
        Seed of the random draws (trees, starts, the paper scheme's actions).

    Returns
    -------
    WarmUp
    """
    from .systems import get_system

    problems = [get_system(s) if isinstance(s, str) else s for s in systems]
    for problem in problems:
        if not isinstance(problem, ControlProblem):
            raise TypeError(f"warm_up takes ControlProblems or registered names, got {type(problem).__name__}")
    rng = np.random.default_rng(seed)
    toy, plain = warm_up_problem(), warm_up_problem(compiled=False)
    cascade = [{"inputs": ["u1"], "states": ["p"], "children": [{"inputs": ["u2"], "states": ["v"]}]}]
    toy_trees = [_decoupled(toy), parse_tree(cascade, toy)]
    parts: dict[str, float] = {}
    start = time.perf_counter()

    def timed(name: str, fn: Callable[[], object]) -> None:
        t0 = time.perf_counter()
        fn()
        parts[name] = time.perf_counter() - t0

    timed("estimator", lambda: _estimate(toy, None, rng))
    timed("semi-Lagrangian DP", lambda: [_solve(p, t, seed) for p in (toy, plain) for t in toy_trees])
    timed("paper DP", lambda: [_solve(toy, t, seed, method="paper") for t in toy_trees])
    timed("closed loop", lambda: _closed_loop(toy, _solve(toy, toy_trees[1], seed), rng))
    for problem in problems:
        timed(problem.name, lambda p=problem: _system(p, rng, seed))
    return WarmUp(time.perf_counter() - start, parts)


def _estimate(system: ControlProblem, count: int | None, rng: np.random.Generator) -> None:
    """The Evaluator on ``count`` sampled trees; with ``None``, on every tree and through the exhaustive search's blocks."""
    from .combinatorics import enumerate_all, sample_uniform
    from .estimate import Evaluator
    from .exhaustive_search import exhaustive

    n, m = system.n, system.m
    trees = list(enumerate_all(n, m)) if count is None else sample_uniform(n, m, count, rng)
    Evaluator(system).evaluate(trees)
    if count is None:
        exhaustive(system, top=1, workers=1)


def _solve(system: ControlProblem, tree: InputTree, seed: int, **options):
    from .synthesis import solve

    coarse = {"num_points": (3,) * system.n} if system.name != "warm-up toy" else {}
    sweeps = {"max_policy_iter": 2} if options.get("method") == "paper" else {"max_sweeps": 2}
    return solve(system, tree, seed=seed, max_iter=2, **sweeps, **coarse, **options)


def _closed_loop(system: ControlProblem, policy, rng: np.random.Generator) -> None:
    from .closedloop import lqr_policy, sample_states, simulate

    x0 = sample_states(system, 4, rng, "state_bounds")
    for pol in (lqr_policy(system), policy):
        simulate(pol, x0, system, seconds=20 * system.dt, record=False)


def _decoupled(system: ControlProblem) -> InputTree:
    """A tree of ``min(n, m)`` decoupled nodes (input and state ``k`` in node ``k mod r``): the smallest nodes."""
    r = min(system.n, system.m)
    if r < 2:
        return InputTree.undecomposed(system.n, system.m)
    nodes = [
        {
            "inputs": [name for j, name in enumerate(system.input_names) if j % r == g],
            "states": [name for i, name in enumerate(system.state_names) if i % r == g],
        }
        for g in range(r)
    ]
    return parse_tree(nodes, system)


def _system(system: ControlProblem, rng: np.random.Generator, seed: int) -> None:
    from .closedloop import sample_states

    x = sample_states(system, 8, rng, "state_bounds")
    system.dynamics(x, np.broadcast_to(system.u0, (len(x), system.m)).copy())
    if system.m >= 2:
        _estimate(system, 8, rng)
    tree = _decoupled(system)
    policy = _solve(system, tree, seed)
    _solve(system, tree, seed, method="paper")
    _closed_loop(system, policy, rng)
