"""Worker processes that do not outlive their parent.

Every process pool of the project starts its workers through :func:`worker_pool` (or passes
:func:`init_worker` as, or inside, its initializer). A worker then exits when the process that
started it dies, even by ``SIGKILL``: on Linux the kernel sends it ``SIGKILL``
(``prctl(PR_SET_PDEATHSIG)``, set through ctypes); elsewhere, or if that call fails, a daemon thread
polls the parent's process id and ends the worker once the parent is gone. Workers also restore the
default ``SIGTERM`` action, so that :func:`stop_pool` can end them at once: already inside ``fork``, before
any Python code runs in the child (an at-fork hook, armed only while one of these pools starts workers). Without
that, a ``SIGTERM`` that hit a new worker before its initializer ran went to a handler inherited from the parent
(Ray installs one that raises ``SystemExit``), and the exception unwound the parent's copied stack in the child,
which then ran on as a second copy of the parent program.

How many workers a pool gets is decided in one place, :func:`pool_size`: never more than the jobs to run,
and never more than the cores this process may use unless the caller asks to oversubscribe them.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from typing import Any

from ._validate import check_int

__all__ = ["available_cores", "init_worker", "pool_size", "stop_pool", "worker_pool"]

_PR_SET_PDEATHSIG = 1
POLL_SECONDS = 0.5
"""How often the portable fallback checks that the parent is alive."""


def available_cores() -> int:
    """The CPUs this process may run on: its affinity mask where the system has one (a batch scheduler's
    allocation, ``taskset``), else ``os.cpu_count()``."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def pool_size(workers: int | None, work: int, *, oversubscribe: bool = False) -> int:
    """Worker processes to start for ``work`` jobs: ``workers`` (all available cores when None), capped.

    A pool never gets more workers than jobs (the rest would start, import and sit idle), nor, unless
    ``oversubscribe``, more than :func:`available_cores` (more processes than cores only share them, each with
    its own memory). At least 1.

    Raises
    ------
    ValueError
        If ``workers`` is not a positive integer or None, or ``work`` is negative.
    """
    work = check_int("work", work, minimum=0)
    cores = available_cores()
    wanted = cores if workers is None else check_int("workers", workers, minimum=1, rule="a positive integer or None")
    if not oversubscribe:
        wanted = min(wanted, cores)
    return max(1, min(wanted, int(work)))


def _set_parent_death_signal() -> bool:
    """Ask Linux to send this process SIGKILL when its parent dies; whether that worked."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        return libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def _watch_parent(parent: int) -> None:
    while os.getppid() == parent:
        time.sleep(POLL_SECONDS)
    os._exit(1)  # the parent is gone: nobody will read this worker's results


def init_worker(parent: int | None = None, *, watch_thread: bool | None = None) -> None:
    """Make this (worker) process exit when its parent dies.

    Parameters
    ----------
    parent : int, optional
        The parent's process id, as the parent saw itself (``os.getpid()`` there); by default this
        process's current parent.
    watch_thread : bool, optional
        Start the polling thread; by default only where the kernel's parent-death signal is not available.
    """
    parent = os.getppid() if parent is None else int(parent)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    kernel = _set_parent_death_signal()
    if os.getppid() != parent:  # the parent died before the signal was armed
        os._exit(1)
    if watch_thread if watch_thread is not None else not kernel:
        threading.Thread(target=_watch_parent, args=(parent,), name="parent-watch", daemon=True).start()


def _init(parent: int, initializer: Callable | None, initargs: tuple) -> None:
    init_worker(parent)
    if initializer is not None:
        initializer(*initargs)


_starting_workers = 0
"""Pools of :func:`worker_pool` inside ``submit`` now (where ``ProcessPoolExecutor`` forks its workers)."""


def _default_sigterm_in_new_worker() -> None:
    """The at-fork hook: in a child forked while one of our pools starts workers, the default ``SIGTERM``."""
    if _starting_workers:
        try:
            signal.signal(signal.SIGTERM, signal.SIG_DFL)
        except ValueError:  # pragma: no cover - not the main thread (the forking thread is main in the child)
            pass


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_default_sigterm_in_new_worker)


class _WorkerPool(ProcessPoolExecutor):
    """A pool that arms :func:`_default_sigterm_in_new_worker` while it may fork (in ``submit``)."""

    def submit(self, fn, /, *args, **kwargs):
        global _starting_workers
        _starting_workers += 1
        try:
            return super().submit(fn, *args, **kwargs)
        finally:
            _starting_workers -= 1


def worker_pool(
    max_workers: int, initializer: Callable | None = None, initargs: tuple = (), **kwargs: Any
) -> ProcessPoolExecutor:
    """A :class:`ProcessPoolExecutor` whose workers run :func:`init_worker`, then ``initializer(*initargs)``."""
    return _WorkerPool(
        max_workers=max_workers, initializer=_init, initargs=(os.getpid(), initializer, tuple(initargs)), **kwargs
    )


def stop_pool(pool: ProcessPoolExecutor) -> None:
    """Cancel queued work, end the running workers now (SIGTERM) and shut the pool down.

    For an interrupted run: ``shutdown(wait=True)`` alone would wait for every running task, and a
    worker never sees a SIGTERM sent to its parent only.
    """
    processes = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        if process.is_alive():
            process.terminate()
    for process in processes:
        process.join(timeout=5)
        if (
            process.is_alive()
        ):  # e.g. hit before its initializer reset SIGTERM, and stuck in an inherited handler's exit
            process.kill()
            process.join(timeout=5)
