"""Tests of decomp_gym._workers: pool workers exit when their parent dies, even by SIGKILL (Linux /proc)."""

from __future__ import annotations

import json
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
        [sys.executable, "-m", "decomp_gym.cli", "exhaustive", "biped", "--workers", "2", "--oversubscribe", "--quiet"],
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


# ---- how many workers a pool gets (issue 25: exhaustive cartpole --workers 24 started 24 processes for 44 trees) ----


def test_pool_size_caps_at_the_work_and_at_the_cores_unless_asked():
    from decomp_gym._workers import available_cores, pool_size

    cores = available_cores()
    assert cores == len(os.sched_getaffinity(0))
    assert pool_size(24, 5) == min(5, cores) and pool_size(None, 10**6) == cores
    assert pool_size(24, 5, oversubscribe=True) == 5 and pool_size(24, 100, oversubscribe=True) == 24
    assert pool_size(3, 0) == 1 and pool_size(1, 10) == 1
    for bad in (0, -2, 2.5, True, "4"):
        with pytest.raises(ValueError, match="workers must be a positive integer or None"):
            pool_size(bad, 10)


@pytest.fixture
def started(monkeypatch):
    """The ``max_workers`` of every pool that the project's worker pool makes (the pools still run)."""
    from decomp_gym import _workers, parallel

    sizes: list[int] = []
    real = _workers.worker_pool

    def recording(max_workers, *args, **kwargs):
        sizes.append(max_workers)
        return real(max_workers, *args, **kwargs)

    monkeypatch.setattr(_workers, "worker_pool", recording)
    monkeypatch.setattr(parallel, "worker_pool", recording)
    monkeypatch.setattr(_workers, "available_cores", lambda: 2)  # as on the shared 2-core machine
    return sizes


def test_exhaustive_starts_no_more_workers_than_blocks_or_cores(started, capsys):
    from decomp_gym import cli
    from decomp_gym.exhaustive_search import exhaustive, plan, worker_count
    from decomp_gym.systems import get_system

    cartpole = get_system("cartpole")
    blocks = len(plan(cartpole))  # the 44 trees of N(4, 2) come in this many blocks
    assert worker_count(cartpole, 24) == 2 and worker_count(cartpole, 24, oversubscribe=True) == min(24, blocks)
    code = cli.main(["exhaustive", "cartpole", "--workers", "24", "--quiet", "--json"])
    captured = capsys.readouterr()
    assert code == 0 and started == [2], started
    assert f"2 worker process(es) for {blocks} blocks (asked for 24; capped at the 2 available cores" in captured.err
    assert "--oversubscribe" in captured.err and json.loads(captured.out)["count"] == 44
    started.clear()
    assert exhaustive(cartpole, workers=blocks + 5, oversubscribe=True).complete and started == [blocks]


def test_solve_starts_no_more_workers_than_nodes(monkeypatch):
    from decomp_gym import _workers
    from decomp_gym.synthesis import solve

    sizes = []

    class Started(Exception):
        pass

    def recording(max_workers, *args, **kwargs):
        sizes.append(max_workers)
        raise Started  # the size is what this test is about; the parallel solve has its own tests

    monkeypatch.setattr(_workers, "worker_pool", recording)
    tree = "[pi_{F}(x, dx), pi_{tau}(theta, dtheta)]"
    with pytest.raises(Started):
        solve("cartpole", tree, seed=1, workers=8, oversubscribe=True, num_points=5, max_iter=2)
    monkeypatch.setattr(_workers, "available_cores", lambda: 1)
    quick = {"num_points": 3, "max_iter": 1, "max_policy_iter": 1, "num_action_samples": 1, "method": "paper"}
    solve("cartpole", tree, seed=1, workers=8, **quick)  # one core: solved here, no pool
    assert sizes == [2]  # two nodes: two processes, not eight
