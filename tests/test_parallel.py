"""decomp_gym.parallel: every block once, with its submit-time arguments; clear errors for a missing engine."""

from __future__ import annotations

import socket
import sys
import threading

import pytest

from decomp_gym import parallel
from decomp_gym.exhaustive_search import exhaustive
from decomp_gym.parallel import BackendError, map_blocks
from decomp_gym.systems import get_system


def _square_plus(x, offset):
    return x * x + offset


@pytest.mark.parametrize("workers", [1, 2])
def test_every_block_once_with_the_arguments_of_its_submission(workers):
    submitted = []

    def args(task):
        submitted.append(task)
        return (len(submitted),)  # state at submission time, as exhaustive's pruning bounds

    out = dict(map_blocks(_square_plus, list(range(20)), args=args, workers=workers, ahead=1, oversubscribe=True))
    assert sorted(out) == list(range(20))
    assert submitted == list(range(20))  # lazily, in order
    assert out == {i: i * i + i + 1 for i in range(20)}


def test_closing_early_drops_the_rest():
    jobs = map_blocks(_square_plus, list(range(50)), args=lambda t: (0,), workers=2, ahead=1, oversubscribe=True)
    first = next(jobs)
    jobs.close()
    assert first[1] == first[0] ** 2


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"backend": "dask"}, r"backend must be one of \('local', 'ray'\), got 'dask'"),
        ({"address": "127.0.0.1:6379"}, r"only meaningful with backend='ray'"),
    ],
)
def test_bad_backend(kwargs, message):
    with pytest.raises(ValueError, match=message):
        list(map_blocks(_square_plus, [1], **kwargs))
    with pytest.raises(ValueError, match=message):
        exhaustive(get_system("cartpole"), **kwargs)


def test_missing_ray_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError, as without the extra
    with pytest.raises(BackendError, match=r'needs Ray, which is not installed: pip install "decomp_gym\[ray\]"'):
        exhaustive(get_system("cartpole"), backend="ray")


def test_a_port_that_is_not_ray_fails_within_the_timeout(monkeypatch):
    pytest.importorskip("ray", reason='the Ray backend is not installed: pip install "decomp_gym[ray]"')
    server = socket.socket()
    server.bind(("0.0.0.0", 0))
    server.listen()
    port = server.getsockname()[1]
    threading.Thread(target=lambda: [server.accept() for _ in range(50)], daemon=True).start()
    monkeypatch.setattr(parallel, "CONNECT_TIMEOUT", 4.0)
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    try:
        with pytest.raises(BackendError, match=rf"127\.0\.0\.1:{port}"):
            exhaustive(get_system("cartpole"), backend="ray", address=f"127.0.0.1:{port}")
    finally:
        server.close()


@pytest.mark.parametrize("workers", [1, 2])
def test_a_task_admit_refuses_is_neither_run_nor_yielded_and_admit_sees_the_results_before_it(workers):
    consumed: list[int] = []
    asked: list[tuple[int, int]] = []

    def admit(index: int) -> bool:
        asked.append((index, len(consumed)))
        return index % 3 != 1

    jobs = map_blocks(
        _square_plus, list(range(9)), args=lambda t: (0,), workers=workers, ahead=1, admit=admit, oversubscribe=True
    )
    for index, value in jobs:
        assert value == index * index
        consumed.append(index)
    assert sorted(consumed) == [0, 2, 3, 5, 6, 8]
    assert [i for i, _ in asked] == list(range(9))  # each asked once, in order
    # lazily: when a task is asked, at most `workers` admitted before it are still unconsumed
    for index, seen in asked:
        admitted_before = sum(i % 3 != 1 for i in range(index))
        assert seen >= admitted_before - workers
        if workers == 1:
            assert seen == admitted_before
