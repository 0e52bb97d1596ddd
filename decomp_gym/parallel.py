"""Blocks of work on a local process pool or a Ray cluster, behind one function.

:func:`map_blocks` runs ``fn(task, *args(task))`` for every task and yields ``(index, result)`` pairs
in completion order. The ``"local"`` backend is a :class:`concurrent.futures.ProcessPoolExecutor`
(or this process when ``workers == 1``); the ``"ray"`` backend sends one Ray task per block to a
cluster, where a task whose worker or node dies is retried. Either way each worker process runs
``initializer(*initargs)`` once before its first block, and tasks are submitted lazily (``ahead``
per worker), so ``args`` can hand each block the freshest shared state (e.g. pruning bounds).

Ray is optional (``pip install "decomp_gym[ray]"``). A missing engine or a cluster that cannot be
reached raises :class:`BackendError` with one line that names the extra or the address tried; the
connection is bounded by :data:`CONNECT_TIMEOUT` seconds, so it never hangs.
"""

from __future__ import annotations

import contextlib
import itertools
import os
import socket
import subprocess
import sys
import uuid
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, wait
from typing import Any

from ._workers import pool_size, stop_pool, worker_pool

__all__ = ["BACKENDS", "CONNECT_TIMEOUT", "RAY_EXTRA", "BackendError", "check_backend", "map_blocks", "ray_session"]

BACKENDS = ("local", "ray")
"""The engines :func:`map_blocks` knows."""

RAY_EXTRA = 'pip install "decomp_gym[ray]"'
"""What a user runs to get the Ray backend."""

CONNECT_TIMEOUT = 30.0
"""Seconds to wait for a Ray cluster's address to answer, and to join it, before giving up."""


class BackendError(ValueError):
    """The execution engine is not installed, or its cluster cannot be reached (a one-line message)."""


def check_backend(backend: str, address: str | None = None) -> None:
    """Reject an unknown ``backend``, or an ``address`` given with the local one.

    Raises
    ------
    ValueError
        Naming the value and the backends known.
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if backend == "local" and address is not None:
        raise ValueError(f"an address ({address!r}) is only meaningful with backend='ray'")


def _import_ray():
    try:
        import ray
    except ImportError:
        raise BackendError(f"backend 'ray' needs Ray, which is not installed: {RAY_EXTRA}") from None
    return ray


def _probe(address: str, timeout: float) -> None:
    """Fail fast, with the address in the message, when nothing listens at ``host:port``."""
    target = address.removeprefix("ray://")
    host, sep, port = target.rpartition(":")
    if not sep or not port.isdigit():
        return  # "auto" and other forms Ray resolves itself, quickly
    try:
        with socket.create_connection((host.strip("[]") or "127.0.0.1", int(port)), timeout=timeout):
            pass
    except OSError as exc:
        raise BackendError(
            f"cannot reach a Ray cluster at {address} ({exc}); start one with `ray start --head` or pass another --address"
        ) from None


_JOIN = "import sys, ray; ray.init(address=sys.argv[1], log_to_driver=False, configure_logging=False); ray.shutdown()"


def _try_join(address: str, timeout: float) -> None:
    """Join and leave the cluster in a child process, which is killed after ``timeout`` seconds.

    Ray's own client waits for minutes on a port that answers but is not a Ray cluster, and cannot
    be stopped from inside this process; a child can.
    """
    try:
        done = subprocess.run([sys.executable, "-c", _JOIN, address], capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        raise BackendError(f"no Ray cluster answered at {address} within {timeout:g} s") from None
    if done.returncode != 0:
        lines = [
            line for line in done.stderr.splitlines() if line.strip() and not line.startswith((" ", "Traceback", "["))
        ]
        reason = lines[-1] if lines else f"exit status {done.returncode}"
        raise BackendError(f"cannot join the Ray cluster at {address}: {reason}")


@contextlib.contextmanager
def ray_session(address: str | None = None, workers: int | None = None, timeout: float | None = None):
    """Connect to Ray for the duration of a ``with`` block; yields the ``ray`` module.

    ``address`` is a cluster address (``host:port``, ``ray://host:port`` or ``"auto"``); without one,
    ``RAY_ADDRESS`` is used, and without that a local Ray with ``workers`` CPUs is started for the
    block and stopped after it. A session already open in this process is reused and left open.

    Raises
    ------
    BackendError
        If Ray is not installed, or nothing listens at the address, or no Ray cluster there can be
        joined within ``timeout`` seconds (default :data:`CONNECT_TIMEOUT`; checked in a child
        process, so that it cannot hang).
    """
    ray = _import_ray()
    timeout = CONNECT_TIMEOUT if timeout is None else timeout
    if ray.is_initialized():
        yield ray
        return
    address = address or os.environ.get("RAY_ADDRESS") or None
    kwargs: dict[str, Any] = {"log_to_driver": False, "configure_logging": False}
    if address is None:
        kwargs.update(num_cpus=workers or os.cpu_count() or 1, include_dashboard=False)
    else:
        _probe(address, timeout)
        _try_join(address, timeout)
    try:
        ray.init(address=address, **kwargs)
    except (ConnectionError, RuntimeError, TimeoutError, ValueError) as exc:
        where = f"at {address}" if address else "locally"
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise BackendError(f"cannot start or join a Ray cluster {where}: {first}") from None
    try:
        yield ray
    finally:
        ray.shutdown()


_INITIALISED: set[str] = set()


def _ray_call(token: str, setup, fn, task, *args):
    """Body of a Ray task: run the block's initializer once per worker process and session, then ``fn``."""
    if token not in _INITIALISED:
        initializer, initargs = setup
        if initializer is not None:
            initializer(*initargs)
        _INITIALISED.clear()  # one session's state at a time, as in a pool's worker
        _INITIALISED.add(token)
    return fn(task, *args)


def map_blocks(
    fn: Callable,
    tasks: Sequence,
    *,
    args: Callable[[Any], tuple] | None = None,
    backend: str = "local",
    address: str | None = None,
    workers: int | None = None,
    initializer: Callable | None = None,
    initargs: tuple = (),
    ahead: int = 2,
    retries: int = 3,
    oversubscribe: bool = False,
    admit: Callable[[int], bool] | None = None,
) -> Iterator[tuple[int, Any]]:
    """Yield ``(index, fn(tasks[index], *args(tasks[index])))`` for every task, in completion order.

    Parameters
    ----------
    fn, initializer : callable
        Module-level functions (they are pickled by reference); ``initializer(*initargs)`` runs once
        in each worker process before its first task.
    tasks : sequence
        The blocks; each is submitted as one pool job or one Ray task.
    args : callable, optional
        Extra arguments of a task, computed when it is submitted.
    backend : {"local", "ray"}
    address : str, optional
        Ray cluster address; see :func:`ray_session`.
    workers : int, optional
        Local processes (all cores by default; 1 runs in this process), or the CPUs of a Ray started
        for the run. On a cluster, its CPUs decide. Locally, never more than the tasks, nor than the
        available cores unless ``oversubscribe`` (:func:`decomp_gym._workers.pool_size`).
    ahead : int
        Tasks in flight per worker.
    retries : int
        Times Ray resubmits a task whose worker or node died.
    oversubscribe : bool
        Let ``workers`` exceed the available cores (local backend).
    admit : callable, optional
        ``admit(index)`` is asked as a task's turn comes, just before it is submitted (after every result
        yielded so far was consumed); a task it refuses is neither run nor yielded. A caller re-plans with it
        from what the finished tasks showed.

    Notes
    -----
    Close the generator (or let ``KeyboardInterrupt`` leave the loop) to cancel the pending tasks.

    Raises
    ------
    BackendError
        If the Ray backend is asked for and is not installed or not reachable.
    """
    check_backend(backend, address)
    args = args or (lambda task: ())
    if backend == "ray":
        yield from _map_ray(fn, tasks, args, address, workers, initializer, initargs, ahead, retries, admit)
        return
    workers = pool_size(workers, len(tasks), oversubscribe=oversubscribe)
    if workers == 1:
        if initializer is not None:
            initializer(*initargs)
        for index, task in _admitted(tasks, admit):
            yield index, fn(task, *args(task))
        return
    with worker_pool(workers, initializer, initargs) as pool:
        queue = _admitted(tasks, admit)
        pending: dict = {}

        def submit(n: int) -> None:
            for index, task in itertools.islice(queue, n):
                pending[pool.submit(fn, task, *args(task))] = index

        try:
            submit(ahead * workers)
            while pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for future in done:
                    index = pending.pop(future)
                    yield index, future.result()
                    submit(1)
        finally:
            if pending:  # interrupted or closed early: drop the rest and end the running workers now
                stop_pool(pool)


def _admitted(tasks: Sequence, admit: Callable[[int], bool] | None) -> Iterator[tuple[int, Any]]:
    """``(index, task)`` in order, each asked of ``admit`` only when the one before it was taken."""
    return ((i, t) for i, t in enumerate(tasks) if admit is None or admit(i))


def _map_ray(fn, tasks, args, address, workers, initializer, initargs, ahead, retries, admit):
    with ray_session(address, workers) as ray:
        remote = ray.remote(_ray_call).options(num_cpus=1, max_retries=retries, retry_exceptions=False)
        setup = ray.put((initializer, initargs))
        token = uuid.uuid4().hex
        slots = max(1, int(ray.cluster_resources().get("CPU", 1))) * ahead
        queue = _admitted(tasks, admit)
        pending: dict = {}

        def submit(n: int) -> None:
            for index, task in itertools.islice(queue, n):
                pending[remote.remote(token, setup, fn, task, *args(task))] = index

        try:
            submit(slots)
            while pending:
                done, _ = ray.wait(list(pending), num_returns=1)
                index = pending.pop(done[0])
                yield index, _get(ray, done[0], retries)
                submit(1)
        finally:
            for ref in pending:
                ray.cancel(ref, force=True)


def _get(ray, ref, retries: int):
    """A task's value; an error of the task itself is raised as it is, a lost node or worker as :class:`BackendError`."""
    try:
        return ray.get(ref)
    except ray.exceptions.RayTaskError:
        raise
    except ray.exceptions.RayError as exc:
        first = (str(exc).strip().splitlines() or [""])[0]
        raise BackendError(f"a Ray task failed after {retries} retries ({type(exc).__name__}: {first})") from None
