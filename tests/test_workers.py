"""Tests of decomp_gym._workers: pool workers exit when their parent dies, even by SIGKILL (Linux /proc)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import pytest

pytestmark = pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="needs Linux /proc")


def children(pid: int) -> list[int]:
    """Live (not zombie) processes whose parent is ``pid``."""
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            fields = stat[stat.rindex(")") + 2 :].split()
            if fields[0] != "Z" and int(fields[1]) == pid:
                out.append(int(entry.name))
    return out


def alive(pid: int) -> bool:
    """Whether ``pid`` is a live process (a zombie counts as dead)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat[stat.rindex(")") + 2] != "Z"


def wait_for(predicate, seconds: float) -> bool:
    """Poll ``predicate`` until it holds or ``seconds`` pass (a deadline on waiting, not a timed assertion)."""
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.05)
    return predicate()


def kill_all(pids) -> None:
    for pid in pids:
        try:
            os.kill(pid, signal.SIGKILL)
        except OSError:
            pass


def test_exhaustive_workers_exit_when_the_parent_is_killed(tmp_path):
    proc = subprocess.Popen(
        [sys.executable, "-m", "decomp_gym.cli", "exhaustive", "biped", "--workers", "2", "--quiet"],
        cwd=tmp_path,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    workers: list[int] = []
    try:
        assert wait_for(lambda: len(children(proc.pid)) >= 2, 120), "the pool never started"
        workers = children(proc.pid)
        proc.kill()
        proc.wait()
        assert wait_for(lambda: not any(alive(w) for w in workers), 5), (
            f"workers {[w for w in workers if alive(w)]} outlived their parent"
        )
    finally:
        proc.kill()
        kill_all(workers)


@pytest.mark.parametrize("how", ["kernel", "thread"])
def test_a_worker_exits_when_its_parent_dies(tmp_path, how):
    # The parent forks one worker (as a pool does) and prints its pid; the worker arms one mechanism only.
    arm = (
        "_workers.init_worker(parent)"
        if how == "kernel"
        else "threading.Thread(target=_workers._watch_parent, args=(parent,), daemon=True).start()"
    )
    script = textwrap.dedent(
        f"""
        import os, sys, threading, time
        from decomp_gym import _workers
        parent = os.getpid()
        pid = os.fork()
        if pid == 0:
            {arm}
            time.sleep(60)
            os._exit(0)
        print(pid, flush=True)
        time.sleep(60)
        """
    )
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    worker = None
    try:
        worker = int(proc.stdout.readline())
        assert alive(worker)
        time.sleep(0.3)  # let the worker arm its watch
        proc.kill()
        proc.wait()
        assert wait_for(lambda: not alive(worker), 5), "the worker outlived its parent"
    finally:
        proc.kill()
        if worker is not None:
            kill_all([worker])


def _sigterm_is_default() -> bool:
    return signal.getsignal(signal.SIGTERM) == signal.SIG_DFL


def test_a_new_worker_has_the_default_sigterm_before_its_initializer_runs(monkeypatch):
    import multiprocessing as mp

    from decomp_gym import _workers

    # the parent's handler raises, as Ray's does; the initializer no longer resets it, so only the at-fork hook can
    monkeypatch.setattr(_workers, "init_worker", lambda parent=None, **_: None)
    previous = signal.signal(signal.SIGTERM, lambda *_: sys.exit(15))
    try:
        with _workers.worker_pool(1, mp_context=mp.get_context("fork")) as pool:
            assert pool.submit(_sigterm_is_default).result(timeout=60) is True
        # a plain fork (not one of our pools starting a worker) keeps the parent's handler
        with ProcessPoolExecutor(1, mp_context=mp.get_context("fork")) as pool:
            assert pool.submit(_sigterm_is_default).result(timeout=60) is False
    finally:
        signal.signal(signal.SIGTERM, previous)
