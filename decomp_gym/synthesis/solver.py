"""Solve every node of an input-tree, child-first, into a :class:`DecomposedPolicy`."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .._validate import check_int, check_rng, check_type
from .._workers import pool_size
from ..systems.problem import ControlProblem
from ..tree import InputTree, Node, parse_tree
from .node import NodeSolution, solved_descendants
from .policy import DecomposedPolicy
from .settings import Settings

__all__ = ["SolveProgress", "SolveInterrupted", "solve", "node_run"]


@dataclass(frozen=True)
class SolveProgress:
    """What a ``progress`` callback of :func:`solve` receives.

    Attributes
    ----------
    node : Node
        The node concerned.
    index : int
        Its position in the tree's solve order.
    num_nodes : int
        Nodes in the tree.
    iteration : int
        Policy iterations done on the node.
    max_iter : int
        The iteration limit.
    stable : int
        Consecutive stable iterations so far.
    finished : bool
        True once, when the node's tables are stored (``solution`` is then set).
    solution : NodeSolution or None
    policy_change : float
        The iteration's largest input change, as a fraction of the input's range (NaN on a finished node's
        report and from worker processes).
    searched : float
        Semi-Lagrangian: the share of the node's grid its improvement searched (1 for a full one, less for a
        lazy one); NaN for the paper scheme, a finished node's report and worker processes.
    """

    node: Node
    index: int
    num_nodes: int
    iteration: int
    max_iter: int
    stable: int
    finished: bool
    solution: NodeSolution | None = None
    policy_change: float = float("nan")
    searched: float = float("nan")


class SolveInterrupted(KeyboardInterrupt):
    """A :func:`solve` stopped by ``KeyboardInterrupt``; ``policy`` holds the nodes finished before it."""

    def __init__(self, policy: DecomposedPolicy) -> None:
        super().__init__(f"solve interrupted after {len(policy.solutions)} of {len(policy.tree.nodes)} nodes")
        self.policy = policy


def solve(
    system: ControlProblem | str,
    tree: InputTree | str | list,
    settings: Settings | None = None,
    *,
    seed: int | None = None,
    rng: np.random.Generator | None = None,
    progress: Callable[[SolveProgress], None] | None = None,
    batch_nodes: bool = True,
    workers: int = 1,
    oversubscribe: bool = False,
    **options,
) -> DecomposedPolicy:
    """Compute the policies of a decomposition by policy iteration on grids, child-first.

    ``settings.method`` picks the solver: ``"semi_lagrangian"`` (the default; steps matched to the
    grid, evaluation to a value tolerance, deterministic improvement, see
    :mod:`~decomp_gym.synthesis.semi_lagrangian`) or ``"paper"`` (docs/spec.md section 4's modified policy
    iteration, unchanged).

    Parameters
    ----------
    system : ControlProblem or str
        The system, or its registered name.
    tree : InputTree, str or list
        The decomposition (an :class:`InputTree`, JSON, or the paper's notation). Pass
        ``InputTree.undecomposed(n, m)`` for the joint optimal policy.
    settings : Settings, optional
        Solver settings; by default :meth:`Settings.for_system`.
    seed : int, optional
        Seed of the random stream; or pass ``rng``. Each node draws from its own child stream
        (``rng.spawn``, one per node in solve order), so the result does not depend on scheduling.
    rng : numpy.random.Generator, optional
    progress : callable, optional
        Called with a :class:`SolveProgress` after every iteration of every node and once per finished node.
        It may raise ``KeyboardInterrupt`` to stop.
    batch_nodes : bool
        Paper scheme: run the nodes whose descendants are solved in lockstep, sharing one dynamics
        call per improvement (fewer, larger numpy calls on small grids). The result is the same either way.
    workers : int
        With more than 1, solve ready nodes in that many worker processes (one node per job);
        ``progress`` then hears only of finished nodes. The result is the same. Never more processes than
        nodes, nor than the available cores unless ``oversubscribe``.
    oversubscribe : bool
        Allow more worker processes than available cores.
    **options
        Overrides of :class:`Settings` fields (``max_iter``, ``num_points``, ...).

    Returns
    -------
    DecomposedPolicy
        Complete; :meth:`DecomposedPolicy.summary` reports per-node times and iterations.

    Raises
    ------
    SolveInterrupted
        On ``KeyboardInterrupt``; its ``policy`` has the finished nodes (``complete`` is False).
    TypeError
        On an unknown option, both ``seed`` and ``rng``, a ``system`` that is neither a ``ControlProblem`` nor a
        name, or an ``rng`` that is not a ``numpy.random.Generator``.
    ValueError
        On a ``seed`` that is not a non-negative integer, a setting that breaks its rule, or dynamics that are not
        finite somewhere in ``limits`` x ``lims``.
    InsufficientMemory
        (a ``ValueError``) Before a node starts whose tables would not fit ``max_memory``; the nodes
        finished before it are lost unless the caller solves again with a larger budget.
    """
    if isinstance(system, str):
        from ..systems import get_system

        system = get_system(system)
    check_type("system", system, (ControlProblem, str))
    if not isinstance(tree, InputTree):
        tree = parse_tree(tree, system)
    if tree.n != system.n or tree.m != system.m:
        raise ValueError(
            f"tree is over {tree.n} states and {tree.m} inputs; {system.name} has {system.n} and {system.m}"
        )
    if settings is None:
        settings = Settings.for_system(system, **options)
    elif options:
        settings = settings.replace(**options)
    settings.check(system)
    if seed is not None and rng is not None:
        raise TypeError("pass either seed or rng, not both")
    if rng is None:
        rng = np.random.default_rng(None if seed is None else check_int("seed", seed, minimum=0))
    check_rng(rng)
    order = tree.solve_order
    settings.solver.check_memory(system, order, settings)
    streams = dict(zip((id(n) for n in order), rng.spawn(len(order))))
    position = {id(n): i for i, n in enumerate(order)}
    done: dict[int, NodeSolution] = {}

    def partial() -> DecomposedPolicy:
        return DecomposedPolicy(system, tree, settings, tuple(done[id(n)] for n in order if id(n) in done), seed)

    def report(
        node: Node, iteration: int, stable: int, finished: bool, solution: NodeSolution | None = None, run=None
    ) -> None:
        if progress is not None:
            figures = (float(run.policy_change), float(run.last_searched)) if run is not None else ()
            progress(
                SolveProgress(
                    node,
                    position[id(node)],
                    len(order),
                    iteration,
                    settings.max_iter,
                    stable,
                    finished,
                    solution,
                    *figures,
                )
            )

    check_int("workers", workers, minimum=1, integral_float=True)
    workers = pool_size(int(workers), len(order), oversubscribe=oversubscribe)
    try:
        if workers > 1:
            _parallel(system, order, settings, streams, done, report, workers)
        elif batch_nodes and settings.solver.lockstep() is not None:
            settings.solver.lockstep()(system, order, settings, streams, done, report)
        else:
            for node in order:
                run = node_run(system, node, solved_descendants(node, done), settings, streams[id(node)])
                while not run.iterate(lambda it, st, node=node, run=run: report(node, it, st, False, run=run)):
                    pass
                done[id(node)] = sol = run.solution()
                report(node, run.iteration, run.stable, True, sol)
    except KeyboardInterrupt as exc:
        if isinstance(exc, SolveInterrupted):
            raise
        raise SolveInterrupted(partial()) from None
    return partial()


def node_run(system: ControlProblem, node: Node, descendants, settings: Settings, rng: np.random.Generator):
    """The iteration of one node by ``settings.solver``: a :class:`~.paper_scheme.NodeRun` or a
    :class:`~.semi_lagrangian.SemiLagrangianRun`."""
    return settings.solver.node_run(system, node, descendants, settings, rng)


def _solve_one(system: ControlProblem, node: Node, descendants, settings: Settings, rng) -> tuple[NodeSolution, int]:
    run = node_run(system, node, descendants, settings, rng)
    while not run.iterate():
        pass
    return run.solution(), run.stable


def _parallel(system: ControlProblem, order, settings: Settings, streams, done: dict, report, workers: int) -> None:
    """Solve ready nodes in worker processes; a parent is submitted once its children are back."""
    import multiprocessing as mp
    import pickle
    from concurrent.futures import FIRST_COMPLETED, wait

    from .._workers import stop_pool, worker_pool

    try:
        pickle.dumps(system)
    except Exception as exc:  # noqa: BLE001 - any pickling failure means the same thing here
        raise ValueError(
            f"workers > 1 sends the system to worker processes, but {system.name!r} does not pickle ({exc}); use workers=1"
        ) from None

    method = "fork" if "fork" in mp.get_all_start_methods() else "spawn"
    pool = worker_pool(workers, mp_context=mp.get_context(method))
    pending: dict = {}
    submitted: set[int] = set()
    try:
        while len(done) < len(order):
            for node in order:
                if id(node) not in submitted and all(id(c) in done for c in node.children):
                    submitted.add(id(node))
                    job = pool.submit(
                        _solve_one, system, node, solved_descendants(node, done), settings, streams[id(node)]
                    )
                    pending[job] = node
            finished, _ = wait(list(pending), return_when=FIRST_COMPLETED)
            for job in finished:
                node = pending.pop(job)
                sol, stable = job.result()
                done[id(node)] = sol
                report(node, sol.iterations, stable, True, sol)
    except KeyboardInterrupt:
        stop_pool(pool)  # the finished nodes are in done; running ones would only be waited for
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
