"""Tests of decomp_gym.cli.common's guards: output paths checked before any work, a late write failure
saved to a fallback file, and SIGTERM handled as Ctrl-C (real signals to real subprocesses)."""

from __future__ import annotations

import json
import os
import pty
import select
import signal
import subprocess
import sys
import termios
import time
from pathlib import Path

import pytest

from decomp_gym import cli
from decomp_gym.cli.common import CliError, output_path, save_or_fallback
from decomp_gym.io import write_json_atomic

CARTPOLE_TREE = "[pi_{F}(x, dx), pi_{tau}(theta, dtheta)]"


@pytest.fixture
def places(tmp_path, monkeypatch):
    """A regular file ``afile``, a folder ``adir``, and the current folder set to ``tmp_path``."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "afile").write_text("not a folder")
    (tmp_path / "adir").mkdir()
    return tmp_path


#: ``(arguments, flag)``; ``{bad}`` is the bad output path.
COMMANDS = {
    "exhaustive": ("exhaustive cartpole --quiet --out {bad}", "--out"),
    "search": ("search cartpole --evals 5 --no-progress --out {bad}", "--out"),
    "solve": ("solve cartpole joint --num-points 5 --max-iter 2 --quiet --out {bad}", "--out"),
    "show": (f"show cartpole {CARTPOLE_TREE.replace(' ', '')} --out {{bad}}", "--out"),
    "render": ("render cartpole --out {bad}", "--out"),
    "rollout": ("rollout cartpole --policy lqr --analytic --seconds 0.1 --plot {bad}", "--plot"),
    "basin": ("basin cartpole --policy lqr --samples 2 --seconds 0.1 --slice x theta --plot {bad}", "--plot"),
}
DIR_COMMANDS = {
    "train-ppo": ("train-ppo cartpole --timesteps 8 --no-progress --out {bad}", "--out"),
    "experiment": (
        "experiment --systems cartpole --methods random --runs 1 --evals 3 --no-progress --out {bad}",
        "--out",
    ),
    "reproduce": ("reproduce --quick --systems cartpole --quiet --out {bad}", "--out"),
}


def _main(args: str, bad, capsys) -> tuple[int, str]:
    code = cli.main([a.replace("{bad}", bad) for a in args.split(" ")])
    err = capsys.readouterr().err
    return code, err


CASES = [(c, bad) for c in sorted(COMMANDS) for bad in ("afile/x.png", "adir", "")] + [
    (c, bad) for c in sorted(DIR_COMMANDS) for bad in ("afile", "afile/sub", "")
]


@pytest.mark.parametrize(("command", "bad"), CASES)
def test_bad_output_is_refused_before_any_work(places, capsys, command, bad):
    args, flag = {**COMMANDS, **DIR_COMMANDS}[command]
    code, err = _main(args, bad, capsys)
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("decomp-gym: error:") and flag in lines[0], err
    assert sorted(p.name for p in places.iterdir()) == ["adir", "afile"]  # nothing written, nothing begun
    assert not any((places / "adir").iterdir())


def test_output_path_rules(places):
    assert output_path("new.json") == Path("new.json")
    assert output_path("adir/deeper/new.json") == Path("adir/deeper/new.json")  # missing folders are made
    assert output_path("adir", "dir") == Path("adir") and output_path("newdir", "dir") == Path("newdir")
    assert output_path("picture", "figure") == Path("picture.png")  # what matplotlib writes, and what is printed
    assert output_path("picture.svg", "figure") == Path("picture.svg")
    with pytest.raises(CliError, match="name too long|cannot be used"):
        output_path("x" * 300 + "/y.json")


def test_show_prints_the_path_it_wrote(places, capsys):
    assert cli.main(["show", "cartpole", CARTPOLE_TREE, "--out", "adir/tree"]) == 0
    assert "picture: adir/tree.png" in capsys.readouterr().out
    assert (places / "adir" / "tree.png").is_file()


def test_a_late_write_failure_saves_to_a_named_fallback(places):
    target = places / "gone" / "result.json"
    (places / "gone").mkdir()
    output_path(str(target))  # valid when the run starts ...
    (places / "gone").rmdir()
    (places / "gone").write_text("the folder was replaced by a file during the run")
    with pytest.raises(CliError) as info:
        save_or_fallback(target, lambda path: write_json_atomic(path, {"F": 1.5}), "search result")
    message = str(info.value)
    fallback = Path(message.split("saved in ")[1].split("'")[1])
    assert "could not write" in message and json.loads(fallback.read_text()) == {"F": 1.5}


def test_overwriting_says_replaced(places, capsys):
    save_or_fallback(places / "r.json", lambda path: write_json_atomic(path, 1), "result")
    assert "replaced" not in capsys.readouterr().err
    save_or_fallback(places / "r.json", lambda path: write_json_atomic(path, 2), "result")
    assert f"replaced {places / 'r.json'}" in capsys.readouterr().err


# ---- SIGTERM ---------------------------------------------------------------------------------------


needs_proc = pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="needs Linux /proc")


@needs_proc
def test_sigterm_stops_a_search_which_saves_and_exits_143(tmp_path):
    # stderr on a terminal, so that the progress bar shows when the search loop runs.
    master, slave = pty.openpty()
    termios.tcsetwinsize(slave, (24, 160))  # tqdm draws nothing on a terminal 0 columns wide
    out = tmp_path / "search.json"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "decomp_gym.cli",
            "search",
            "manipulator",
            "--method",
            "random",
            "--seconds",
            "60",
            "--out",
            str(out),
        ],
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=slave,
        text=True,
    )
    os.close(slave)
    seen = b""
    try:
        deadline = time.monotonic() + 60
        while b"unique=" not in seen and time.monotonic() < deadline and proc.poll() is None:
            if select.select([master], [], [], 0.5)[0]:
                seen += os.read(master, 4096)
        assert b"unique=" in seen, seen[-300:]  # the search loop runs
        proc.send_signal(signal.SIGTERM)
        stdout, _ = proc.communicate(timeout=60)
        while select.select([master], [], [], 0.2)[0]:
            try:
                chunk = os.read(master, 4096)
            except OSError:
                break
            if not chunk:
                break
            seen += chunk
    finally:
        proc.kill()
        os.close(master)
    assert proc.returncode == 143, seen[-500:]
    assert b"Traceback" not in seen and b"search interrupted" in seen
    saved = json.loads(out.read_text())
    assert saved["interrupted"] is True and saved["unique"] > 0 and saved["best"]
    assert "best decompositions" in stdout


@needs_proc
def test_sigterm_stops_an_exhaustive_run_which_saves_and_leaves_no_worker(tmp_path):
    from test_workers import alive, children, kill_all, wait_for

    out = tmp_path / "biped.json"
    proc = subprocess.Popen(
        [sys.executable, "-m", "decomp_gym.cli", "exhaustive", "biped", "--workers", "2", "--quiet", "--out", str(out)],
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    workers: list[int] = []
    try:
        assert wait_for(lambda: len(children(proc.pid)) >= 2, 120)  # the pool runs
        workers = children(proc.pid)
        time.sleep(1.0)  # a task or two finish
        proc.send_signal(signal.SIGTERM)
        stdout, stderr = proc.communicate(timeout=60)
        assert wait_for(lambda: not any(alive(w) for w in workers), 5)
    finally:
        proc.kill()
        kill_all(workers)
    assert proc.returncode == 143, stderr
    assert "Traceback" not in stderr and "INTERRUPTED" in stdout
    saved = json.loads(out.read_text())
    assert saved["complete"] is False and saved["total"] == 396716 and saved["count"] < saved["total"]


# ---- the shared argument block and the one JSON-lines tree reader -----------------------------------

DATA = Path(__file__).parent / "data"


def _option_rows(name: str) -> list[dict]:
    import argparse

    sub = next(a for a in cli.build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    return [
        {
            "flags": list(a.option_strings) or [a.dest],
            "dest": a.dest,
            "default": repr(a.default),
            "type": getattr(a.type, "__name__", repr(a.type)),
            "choices": None if a.choices is None else list(a.choices),
            "nargs": a.nargs,
            "required": a.required,
            "action": type(a).__name__,
            "metavar": a.metavar,
            "help": a.help,
        }
        for a in sub.choices[name]._actions
    ]


@pytest.mark.parametrize("command", ["search", "train-ppo", "filter", "pick"])
def test_commands_built_with_add_run_arguments_accept_the_options_of_0_1_0(command):
    # tests/data/cli_options_0.1.0.json: every argument of these commands as main at 6709070 defined them
    # (flags, type, default, action, metavar, help), before they shared add_run_arguments. New options may come.
    before = json.loads((DATA / "cli_options_0.1.0.json").read_text())[command]
    now = _option_rows(command)
    # changed on purpose, keeping their flags, types and actions: filter's defaults of --starts and --seconds,
    # which the DDP estimate now takes from the system (issue 25: light defaults where its step is fine)
    changed = {("filter", "starts"), ("filter", "seconds")}
    same = ("flags", "dest", "type", "nargs", "required", "action")

    def kept(row: dict) -> dict:
        return {k: row[k] for k in same} if (command, row["dest"]) in changed else row

    assert [kept(row) for row in now if kept(row) in map(kept, before)] == [kept(row) for row in before]


def test_add_run_arguments_refuses_names_it_does_not_know():
    from decomp_gym.cli.common import add_run_arguments

    with pytest.raises(ValueError, match="unknown or unused run arguments"):
        add_run_arguments(cli._Parser(), "seed", "verbose")
    with pytest.raises(ValueError, match="unknown or unused run arguments"):
        add_run_arguments(cli._Parser(), "seed", top={"default": 3})  # a change for an argument not added


@pytest.fixture
def cartpole():
    from decomp_gym.systems import get_system

    return get_system("cartpole")


TREES = [
    "[pi_{F}(x, dx), pi_{tau}(theta, dtheta)]",
    '[{"inputs": ["F"], "states": ["x", "dx"], "children": [{"inputs": ["tau"], "states": ["theta", "dtheta"]}]}]',
]


def test_read_tree_lines_drops_a_bom_and_skips_blank_lines(tmp_path, cartpole):
    from decomp_gym.cli.common import read_tree_lines
    from decomp_gym.tree import parse_tree

    path = tmp_path / "trees.jsonl"
    path.write_bytes(b"\xef\xbb\xbf" + f"{TREES[0]}\n\n   \n{TREES[1]}\r\n\n".encode())
    assert read_tree_lines(cartpole, path) == [parse_tree(t, cartpole) for t in TREES]
    path.write_text("\n \n")
    assert read_tree_lines(cartpole, path) == []


def test_filter_reads_a_result_file_that_starts_with_a_bom(tmp_path, capsys, cartpole):
    from decomp_gym.agents import search

    path = search(cartpole, "random", evals=6, seed=0).save(tmp_path / "search.json")
    path.write_bytes(b"\xef\xbb\xbf" + path.read_bytes())
    assert (
        cli.main(
            ["filter", "cartpole", "--from", str(path), "--top", "2", "--starts", "2", "--seconds", "0.2", "--json"]
        )
        == 0
    )
    assert len(json.loads(capsys.readouterr().out)["trees"]) == 2


def test_read_tree_lines_names_the_file_and_the_line(tmp_path, cartpole):
    from decomp_gym.cli.common import read_tree_lines

    path = tmp_path / "trees.jsonl"
    path.write_text(f"{TREES[0]}\n\n[pi_{{F}}(x, nosuch)]\n")
    with pytest.raises(ValueError, match=r"trees\.jsonl:3: ") as info:
        read_tree_lines(cartpole, path)
    assert "\n" not in str(info.value) and "nosuch" in str(info.value)
    path.write_bytes(b"\xff\xfe[pi")
    with pytest.raises(ValueError, match="is not UTF-8 text"):
        read_tree_lines(cartpole, path)
    with pytest.raises(FileNotFoundError, match="no batch file at"):
        read_tree_lines(cartpole, tmp_path / "missing.jsonl", "batch file")


@pytest.mark.parametrize(
    "command",
    [
        ["estimate", "cartpole", "--batch", "{path}", "--json"],
        ["filter", "cartpole", "--from", "{path}", "--starts", "2", "--seconds", "0.2", "--json"],
        [
            "solve-batch",
            "cartpole",
            "{path}",
            "--out",
            "{out}",
            "--num-points",
            "3",
            "--samples",
            "3",
            "--max-iter",
            "2",
            "--workers",
            "1",
        ],
    ],
    ids=["estimate--batch", "filter", "solve-batch"],
)
def test_every_reader_of_tree_lines_takes_a_bom_and_names_a_bad_line(tmp_path, capsys, command):
    path = tmp_path / "trees.jsonl"
    fill = {"path": str(path), "out": str(tmp_path / "out")}
    path.write_bytes(b"\xef\xbb\xbf" + f"{TREES[1]}\n\n{TREES[0]}\n".encode())  # JSON right after the mark
    assert cli.main([a.format(**fill) for a in command]) == 0
    capsys.readouterr()
    path.write_bytes(b"\xef\xbb\xbf" + f"{TREES[1]}\n\nnot a tree\n".encode())
    assert cli.main([a.format(**fill) for a in command]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("decomp-gym: error: ") and f"{path}:3: " in err and "\n" not in err
