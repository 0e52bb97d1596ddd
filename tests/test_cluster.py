"""The Ray backend against a real two-node Ray cluster on loopback: the same answers as the local pool.

The cluster is started with ``ray start`` (a head and a second node joined to it, one CPU each, no
dashboard, a small object store, token authentication with a throwaway token) in process groups of
their own, and torn down after the module by killing exactly those groups.
"""

from __future__ import annotations

import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from decomp_gym.parallel import map_blocks
from decomp_gym.solve_batch import solve_batch
from decomp_gym.synthesis import solve
from decomp_gym.systems import get_system

ray = pytest.importorskip("ray", reason='the Ray backend is not installed: pip install "decomp_gym[ray]"')

from decomp_gym import exhaustive_search as ex  # noqa: E402
from decomp_gym.agents.experiment import run_experiment  # noqa: E402

ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])  # this module is not importable on the nodes

STORE_BYTES = 80 * 1024 * 1024


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class LoopbackCluster:
    """A head and one worker node on 127.0.0.1, each a ``ray start --block`` in its own process group."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.port = _free_port()
        self.address = f"127.0.0.1:{self.port}"
        token = root / "token"
        token.write_text(secrets.token_hex(32))
        # Fast health checks, so that the GCS declares a killed node dead within seconds.
        checks = {
            "RAY_health_check_initial_delay_ms": "1000",
            "RAY_health_check_period_ms": "1000",
            "RAY_health_check_timeout_ms": "1000",
            "RAY_health_check_failure_threshold": "2",
        }
        self.env = {**os.environ, **checks, "RAY_AUTH_TOKEN_PATH": str(token), "RAY_USAGE_STATS_ENABLED": "0"}
        self.env.pop("RAY_ADDRESS", None)
        self.nodes: list[subprocess.Popen] = []

    def _start(self, name: str, *args: str) -> subprocess.Popen:
        ray_bin = str(Path(sys.executable).with_name("ray"))
        common = [
            "--block",
            "--num-cpus",
            "1",
            "--node-ip-address",
            "127.0.0.1",
            "--disable-usage-stats",
            "--object-store-memory",
            str(STORE_BYTES),
        ]
        log = open(self.root / f"{name}.log", "w")
        proc = subprocess.Popen(
            [ray_bin, "start", *args, *common],
            env=self.env,
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        self.nodes.append(proc)
        deadline = time.monotonic() + 90
        while "Ray runtime started" not in (self.root / f"{name}.log").read_text():
            if proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"ray start ({name}) failed:\n{(self.root / f'{name}.log').read_text()[-2000:]}")
            time.sleep(0.2)
        return proc

    def start(self) -> None:
        self._start(
            "head", "--head", "--port", str(self.port), "--include-dashboard=false", "--temp-dir", str(self.root / "t")
        )
        self.worker = self._start("worker", "--address", self.address)

    def group_members(self, proc: subprocess.Popen, name: str) -> list[int]:
        """PIDs of processes called ``name`` in ``proc``'s process group."""
        found = []
        for entry in Path("/proc").iterdir():
            if not entry.name.isdigit():
                continue
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            comm = stat[stat.index("(") + 1 : stat.rindex(")")]
            pgrp = int(stat[stat.rindex(")") + 2 :].split()[2])
            if pgrp == proc.pid and comm == name:
                found.append(int(entry.name))
        return found

    def stop(self) -> None:
        for sig, grace in ((signal.SIGTERM, 4), (signal.SIGKILL, 5)):
            for proc in self.nodes:
                try:
                    os.killpg(proc.pid, sig)
                except ProcessLookupError:
                    pass
            deadline = time.monotonic() + grace
            while (
                any(self.group_members(p, n) for p in self.nodes for n in ("raylet", "gcs_server"))
                and time.monotonic() < deadline
            ):
                time.sleep(0.2)
        for proc in self.nodes:
            try:
                proc.wait(5)
            except subprocess.TimeoutExpired:
                pass


@pytest.fixture(scope="module")
def cluster():
    root = Path(tempfile.mkdtemp(prefix="dg-ray-", dir="/tmp"))
    lc = LoopbackCluster(root)
    saved = {k: os.environ.get(k) for k in ("RAY_AUTH_TOKEN_PATH", "RAY_ADDRESS")}
    os.environ["RAY_AUTH_TOKEN_PATH"] = lc.env["RAY_AUTH_TOKEN_PATH"]
    os.environ.pop("RAY_ADDRESS", None)
    try:
        lc.start()
        yield lc
    finally:
        if ray.is_initialized():
            ray.shutdown()
        lc.stop()
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        shutil.rmtree(root, ignore_errors=True)


@pytest.fixture(scope="module")
def driver(cluster):
    """One driver session for the tests after the first, so that they reuse the nodes' warm worker processes."""
    ray.init(address=cluster.address, log_to_driver=False)
    yield cluster
    ray.shutdown()


@pytest.fixture(scope="module")
def biped():
    return get_system("biped")


BIPED_SHARD = (1, 8)  # 30 of the biped's 242 blocks, about 50,000 trees: a few seconds per core


@pytest.fixture(scope="module")
def biped_local(biped):
    return ex.exhaustive(biped, top=5, workers=1, shard=BIPED_SHARD)


def test_both_nodes_take_blocks(cluster):
    # The first test joins through the address (probe, join in a child, init) and leaves again.
    assert not ray.is_initialized()
    seen = {node for _, node in map_blocks(_node_of, range(8), backend="ray", address=cluster.address)}
    assert not ray.is_initialized()
    assert len(seen) == 2  # the blocks ran on both nodes


def test_a_task_admit_refuses_is_not_run_through_ray(driver):
    out = dict(map_blocks(_square, range(6), backend="ray", address=driver.address, admit=lambda i: i != 2))
    assert out == {i: i * i for i in range(6) if i != 2}


def _square(i):
    return i * i


def _node_of(i):
    time.sleep(0.3)
    return ray.get_runtime_context().get_node_id()


def test_arm3_exhaustive_through_ray_equals_local(driver, tables):
    arm3 = get_system("manipulator3")
    local = ex.exhaustive(arm3, top=7, workers=1)
    remote = ex.exhaustive(arm3, top=7, backend="ray", address=driver.address)
    assert remote.complete and tables(remote) == tables(local)


def test_biped_blocks_through_ray_equal_local(driver, biped, biped_local, tables):
    remote = ex.exhaustive(biped, top=5, backend="ray", address=driver.address, shard=BIPED_SHARD)
    assert remote.complete and tables(remote) == tables(biped_local)
    assert biped_local.optimum.estimate.fitness < 1e-6  # a real, stable optimum, not an empty table


def test_experiment_grid_through_ray_equals_local(driver, tmp_path):
    grid = dict(
        systems=["manipulator3"], methods=["ga", "random"], runs=2, evals=120, options={"ga": {"population": 30}}
    )
    local = run_experiment(**grid, workers=1)
    remote = run_experiment(**grid, backend="ray", address=driver.address, out=tmp_path)

    def same(result):
        return [(spec, r.unique, r.best, [(p.evals, p.best_fitness) for p in r.curve]) for spec, r in result.runs]

    assert same(remote) == same(local)
    assert sorted(p.name for p in (tmp_path / "runs").iterdir()) == sorted(f"{s.name}.json" for s, _ in local.runs)


def test_solve_batch_through_ray_equals_one_solve_per_tree(driver):
    cart = get_system("cartpole")
    trees = [
        '[{"inputs":["F"],"states":["x","dx"]},{"inputs":["tau"],"states":["theta","dtheta"]}]',
        '[{"inputs":["tau"],"states":["theta","dtheta"],"children":[{"inputs":["F"],"states":["x","dx"]}]}]',
    ]
    dp = dict(num_points=7, num_action_samples=3, max_iter=12)
    batch = solve_batch(cart, trees, seed=5, backend="ray", address=driver.address, **dp)
    for text, policy in zip(trees, batch):
        alone = solve(cart, text, seed=5, **dp)
        assert [(s.policy.tobytes(), s.value.tobytes()) for s in policy.solutions] == [
            (s.policy.tobytes(), s.value.tobytes()) for s in alone.solutions
        ]


@pytest.mark.slow
def test_design_solves_through_ray_as_it_does_locally(driver, tmp_path):
    from decomp_gym.synthesis import DecomposedPolicy
    from decomp_gym.workflow import design

    cart = get_system("cartpole")
    quick = dict(top=2, max_solves=2, starts=8, screen_starts=8, seconds=1.0, simulator="analytic", workers=1)
    quick.update(budget=300.0, solver={"num_points": 5, "max_iter": 4})
    local = design(cart, tmp_path / "local", **quick)
    remote = design(cart, tmp_path / "ray", backend="ray", address=driver.address, **quick)
    jobs = remote.document["stages"]["solve"]["jobs"]
    assert remote.complete and len(jobs) == 2 and jobs == local.document["stages"]["solve"]["jobs"]
    for job in jobs:
        a, b = (DecomposedPolicy.load(r.folder / job["file"], cart) for r in (local, remote))
        assert [s.policy.tobytes() for s in a.solutions] == [s.policy.tobytes() for s in b.solutions]
    assert remote.chosen["index"] == local.chosen["index"]


def test_killing_the_worker_nodes_raylet_mid_run_gives_the_identical_result(driver, biped, biped_local, tables):
    # Kept last: the worker node does not come back. Its blocks in flight are retried on the head.
    killed = []

    def kill_once(done, total):
        if not killed:
            raylets = driver.group_members(driver.worker, "raylet")
            assert raylets, "the worker node's raylet is not running"
            for pid in raylets:
                os.kill(pid, signal.SIGKILL)
            killed.extend(raylets)

    remote = ex.exhaustive(biped, top=5, backend="ray", address=driver.address, shard=BIPED_SHARD, progress=kill_once)
    assert killed and not driver.group_members(driver.worker, "raylet")
    assert remote.complete and tables(remote) == tables(biped_local)
