"""The CLI's cluster parts: exhaustive --shard/--resume/--backend, merge, solve-batch."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from decomp_gym import cli
from decomp_gym import exhaustive_search as ex
from decomp_gym.io import write_json_atomic
from decomp_gym.solve_batch import solve_batch
from decomp_gym.synthesis import solve
from decomp_gym.systems import get_system

DP = dict(num_points=7, num_action_samples=3, max_iter=12)  # a tiny grid: the tables, not their quality, are compared
CART_TREES = [
    '[{"inputs":["F"],"states":["x","dx"]},{"inputs":["tau"],"states":["theta","dtheta"]}]',
    '[{"inputs":["tau"],"states":["theta","dtheta"],"children":[{"inputs":["F"],"states":["x","dx"]}]}]',
]


def run(capsys, *argv) -> tuple[int, str, str]:
    code = cli.main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_shards_through_the_cli_merge_to_the_single_run(tmp_path, capsys):
    code, whole, _ = run(capsys, "exhaustive", "cartpole", "--top", "4", "--quiet", "--json")
    assert code == 0
    parts = []
    for i in (1, 2, 3):
        parts.append(str(tmp_path / f"part_{i}.json"))
        code, _, _ = run(
            capsys, "exhaustive", "cartpole", "--top", "4", "--quiet", "--shard", f"{i}/3", "--out", parts[-1]
        )
        assert code == 0
    code, merged, _ = run(capsys, "merge", *parts[::-1], "--out", str(tmp_path / "all.json"), "--json")
    assert code == 0
    whole, merged = json.loads(whole), json.loads(merged)
    assert merged["complete"] and merged["top"] == whole["top"] and merged["pareto"] == whole["pareto"]
    assert json.loads((tmp_path / "all.json").read_text())["top"] == whole["top"]
    code, _, err = run(capsys, "merge", parts[0], parts[2], "--out", str(tmp_path / "bad.json"))
    assert code == 2 and err.strip() == "decomp-gym: error: shards 2/3 are missing"
    assert not (tmp_path / "bad.json").exists()


def test_resume_finishes_an_interrupted_run(tmp_path, capsys):
    arm3 = get_system("manipulator3")
    seen = []

    def interrupt(done, total):
        seen.append(done)
        if len(seen) == 5:
            raise KeyboardInterrupt

    partial = ex.exhaustive(arm3, top=4, workers=1, progress=interrupt)
    path = tmp_path / "run.json"
    write_json_atomic(path, ex.to_file(partial))
    code, resumed, _ = run(
        capsys, "exhaustive", "manipulator3", "--top", "4", "--quiet", "--json", "--out", str(path), "--resume"
    )
    assert code == 0
    whole = ex.exhaustive(arm3, top=4, workers=1)
    resumed = json.loads(resumed)
    assert (
        resumed["complete"]
        and resumed["top"] == whole.as_dict()["top"]
        and resumed["pareto"] == whole.as_dict()["pareto"]
    )
    assert ex.load(path, arm3).complete
    code, _, err = run(capsys, "exhaustive", "manipulator3", "--top", "5", "--quiet", "--out", str(path), "--resume")
    assert code == 2 and "kept the best 4 trees, this search keeps 5" in err


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (
            ["exhaustive", "cartpole", "--backend", "ray", "--address", "127.0.0.1:1"],
            "cannot reach a Ray cluster at 127.0.0.1:1",
        ),
        (["exhaustive", "cartpole", "--address", "127.0.0.1:1"], "only meaningful with backend='ray'"),
        (["exhaustive", "cartpole", "--shard", "0/3"], "expected i/k with 1 <= i <= k"),
        (["exhaustive", "cartpole", "--resume"], "--resume continues the run saved in --out"),
        (
            [
                "experiment",
                "--systems",
                "cartpole",
                "--methods",
                "random",
                "--evals",
                "10",
                "--backend",
                "ray",
                "--address",
                "127.0.0.1:1",
            ],
            "cannot reach a Ray cluster at 127.0.0.1:1",
        ),
        (["merge", "nowhere.json", "--out", "x.json"], "no part file at nowhere.json"),
    ],
)
def test_cluster_errors_are_one_line_with_exit_2(argv, message, capsys, tmp_path, monkeypatch):
    pytest.importorskip(
        "ray", reason='the Ray backend is not installed: pip install "decomp_gym[ray]"'
    ) if "ray" in argv else None
    monkeypatch.chdir(tmp_path)
    code, _, err = run(capsys, *argv, *([] if argv[0] == "merge" or "experiment" in argv else ["--quiet"]))
    lines = [line for line in err.splitlines() if line.startswith("decomp-gym")]
    assert code == 2 and len(lines) == 1 and message in lines[0]


def test_solve_batch_equals_one_solve_per_tree():
    cart = get_system("cartpole")
    batch = solve_batch(cart, CART_TREES, seed=3, workers=2, **DP)
    for text, policy in zip(CART_TREES, batch):
        alone = solve(cart, text, seed=3, **DP)
        assert policy.tree == alone.tree and len(policy.solutions) == len(alone.solutions) == 2
        for a, b in zip(policy.solutions, alone.solutions):
            assert (
                np.array_equal(a.value, b.value) and np.array_equal(a.policy, b.policy) and a.iterations == b.iterations
            )


def test_solve_batch_cli_writes_every_policy(tmp_path, capsys):
    trees = tmp_path / "trees.txt"
    trees.write_text(CART_TREES[0] + "\n\n" + CART_TREES[1] + "\n")
    code, out, _ = run(
        capsys,
        "solve-batch",
        "cartpole",
        str(trees),
        "--out",
        str(tmp_path / "pol"),
        "--num-points",
        "7",
        "--samples",
        "3",
        "--max-iter",
        "12",
        "--workers",
        "1",
        "--json",
    )
    assert code == 0
    summary = json.loads(out)
    assert summary["solved"] == 2 and [p["index"] for p in summary["policies"]] == [1, 2]
    assert json.loads((tmp_path / "pol" / "summary.json").read_text()) == summary
    assert sorted(p.name for p in (tmp_path / "pol").glob("*.npz")) == ["tree_001.npz", "tree_002.npz"]
    trees.write_text(CART_TREES[0] + "\n[pi_{F}(x)]\n")
    code, _, err = run(capsys, "solve-batch", "cartpole", str(trees), "--out", str(tmp_path / "pol2"))
    assert code == 2 and f"{trees}:2:" in err


def test_ctrl_c_keeps_a_resumable_partial_result(tmp_path):
    # The 4-link arm's 7,147,628 trees take minutes: a real SIGINT after a few seconds interrupts it.
    out = tmp_path / "arm.json"
    child = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "decomp_gym.cli",
            "exhaustive",
            "manipulator",
            "--workers",
            "1",
            "--quiet",
            "--out",
            str(out),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=lambda: signal.signal(
            signal.SIGINT, signal.SIG_DFL
        ),  # Python's Ctrl-C handler, even if started in the background
    )
    time.sleep(10)
    child.send_signal(signal.SIGINT)
    stdout, _ = child.communicate(timeout=120)
    assert child.returncode == 130 and "INTERRUPTED after" in stdout
    arm = get_system("manipulator")
    partial = ex.load(out, arm)
    assert 0 < len(partial.blocks) < len(ex.plan(arm)) and not partial.complete
    assert partial.count == sum(ex.plan(arm)[i][3] for i in partial.blocks)
