"""The DP policies of several decompositions at once, on a local process pool or a Ray cluster.

Each tree is one job (:func:`decomp_gym.parallel.map_blocks`) that runs
:func:`decomp_gym.synthesis.solve` with the same seed and settings, so every policy equals the one
a single ``solve(system, tree, seed=seed, **options)`` gives, whatever the backend.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Sequence

from .parallel import check_backend, map_blocks
from .systems.problem import ControlProblem
from .tree import InputTree, parse_tree

__all__ = ["solve_batch"]


def _init_worker() -> None:
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)


def _solve_one(job):
    from .synthesis import solve

    system, tree, seed, options = job
    return solve(system, tree, seed=seed, **options)


def solve_batch(
    system: ControlProblem,
    trees: Sequence[InputTree | str | list],
    *,
    seed: int = 0,
    backend: str = "local",
    address: str | None = None,
    workers: int | None = None,
    on_policy: Callable[[int, object], None] | None = None,
    oversubscribe: bool = False,
    admit: Callable[[int], bool] | None = None,
    **options,
) -> list:
    """Solve every tree of ``trees`` by dynamic programming, one job per tree.

    Parameters
    ----------
    system : ControlProblem
    trees : sequence
        Decompositions (:class:`InputTree`, JSON or the paper's notation).
    seed : int
        The seed of every solve.
    backend : {"local", "ray"}
    address : str, optional
        The Ray cluster's address (see :func:`decomp_gym.parallel.ray_session`).
    workers : int, optional
        Local processes (default: all cores; 1 solves in this process one tree after another); never more than
        the trees, nor than the available cores unless ``oversubscribe``.
    on_policy : callable, optional
        ``on_policy(index, policy)`` as each tree finishes (e.g. to save it at once).
    oversubscribe : bool
        Allow more local processes than available cores.
    admit : callable, optional
        ``admit(index)`` is asked as tree ``index``'s turn comes, after the trees before it that finished were
        passed to ``on_policy``; a tree it refuses is not solved (to re-plan a budget from the solves done).
    **options
        Settings of :func:`decomp_gym.synthesis.solve` (``max_iter``, ``num_points``, ...).

    Returns
    -------
    list of DecomposedPolicy
        In the order of ``trees``: ``None`` for a tree ``admit`` refused and, on Ctrl-C, for those not finished.

    Raises
    ------
    ValueError
        On an invalid tree (naming its position), an unknown backend, or an unreachable cluster.
    """
    if not isinstance(system, ControlProblem):
        raise TypeError(f"solve_batch needs a ControlProblem, got {type(system).__name__}")
    check_backend(backend, address)
    parsed = []
    for i, tree in enumerate(trees):
        try:
            parsed.append(tree if isinstance(tree, InputTree) else parse_tree(tree, system))
        except ValueError as exc:
            raise ValueError(f"tree {i + 1}: {exc}") from None
    if not parsed:
        raise ValueError("solve_batch needs at least one tree")
    from .synthesis import Settings

    Settings.for_system(system, **options).check(system)  # bad settings fail here, not in a worker
    policies: list = [None] * len(parsed)
    jobs = map_blocks(
        _solve_one,
        [(system, t, seed, dict(options)) for t in parsed],
        backend=backend,
        address=address,
        workers=workers,
        initializer=_init_worker,
        ahead=1,
        oversubscribe=oversubscribe,
        admit=admit,
    )
    try:
        with contextlib.closing(jobs):
            for index, policy in jobs:
                policies[index] = policy
                if on_policy is not None:
                    on_policy(index, policy)
    except KeyboardInterrupt:
        pass
    return policies
