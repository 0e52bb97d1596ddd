"""The one atomic writer: content, mode from the umask, nothing left behind, the old file kept on failure."""

from __future__ import annotations

import json
import os
import stat

import pytest

from decomp_gym.io import atomic_path, write_bytes_atomic, write_json_atomic, write_text_atomic


@pytest.mark.parametrize("umask", [0o022, 0o077, 0o002])
def test_mode_follows_the_umask_like_open_does(tmp_path, umask):
    old = os.umask(umask)
    try:
        write_text_atomic(tmp_path / "ours.txt", "x")
        with open(tmp_path / "plain.txt", "w") as handle:
            handle.write("x")
    finally:
        os.umask(old)
    ours = stat.S_IMODE((tmp_path / "ours.txt").stat().st_mode)
    plain = stat.S_IMODE((tmp_path / "plain.txt").stat().st_mode)
    assert ours == plain == 0o666 & ~umask


def test_json_round_trip_and_replacement(tmp_path):
    path = tmp_path / "sub" / "r.json"
    write_json_atomic(path, {"a": [1, 2.5]})
    write_json_atomic(path, {"b": None})
    assert json.loads(path.read_text()) == {"b": None}
    assert sorted(p.name for p in path.parent.iterdir()) == ["r.json"]


def test_non_finite_numbers_are_written_as_strings(tmp_path):
    path = write_json_atomic(tmp_path / "r.json", {"x": [float("nan"), float("inf"), -float("inf"), 1.5]})
    assert json.loads(path.read_text()) == {"x": ["nan", "inf", "-inf", 1.5]}


def test_a_value_json_cannot_hold_is_refused_and_the_old_file_survives(tmp_path):
    path = tmp_path / "r.json"
    write_json_atomic(path, {"ok": 1})
    with pytest.raises(TypeError):
        write_json_atomic(path, {"bad": object()})
    assert json.loads(path.read_text()) == {"ok": 1}
    assert [p.name for p in tmp_path.iterdir()] == ["r.json"]


def test_a_failing_writer_leaves_no_temporary_file(tmp_path):
    path = tmp_path / "model.zip"
    write_bytes_atomic(path, b"old")
    with pytest.raises(RuntimeError):
        with atomic_path(path, suffix=".zip") as tmp:
            assert tmp.suffix == ".zip" and tmp.parent == tmp_path and tmp.name.startswith(".model.zip.")
            tmp.write_bytes(b"half")
            raise RuntimeError("writer died")
    assert path.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["model.zip"]


def test_temporary_names_are_unique(tmp_path):
    with atomic_path(tmp_path / "a") as one, atomic_path(tmp_path / "a") as two:
        assert one != two
        one.write_text("1")
        two.write_text("2")
    assert (tmp_path / "a").read_text() == "1"


def test_stale_temporary_files_of_dead_writers_are_removed(tmp_path):
    import subprocess
    import sys

    dead = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True
    ).stdout.strip()
    stale = tmp_path / f".r.json.{dead}.abc123.tmp"  # what a writer killed with kill -9 leaves
    stale.write_text("half")
    live = tmp_path / f".r.json.{os.getppid()}.def456.tmp"  # a running writer's: kept
    live.write_text("in progress")
    other = tmp_path / f".other.json.{dead}.x.tmp"  # another target's: not ours to judge now
    other.write_text("half")
    write_json_atomic(tmp_path / "r.json", {"a": 1})
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["r.json", live.name, other.name])
