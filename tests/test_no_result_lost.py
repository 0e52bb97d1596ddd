"""No result lost to an output that breaks during the run (issue 17).

Each command's output path passes the up-front check, then the folder it names is replaced by a regular
file while the command works (the real writers then fail with ``NotADirectoryError``/``FileExistsError``).
The command must exit 2 with one ``decomp-gym: error:`` line naming a fallback, and the fallback must hold
the result, read back with the project's own readers (policy files, PNGs, JSON).
"""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from decomp_gym import cli

CARTPOLE_TREE = "[pi_{F}(x,dx),pi_{tau}(theta,dtheta)]"


@pytest.fixture
def place(tmp_path, monkeypatch):
    """The current folder set to ``tmp_path``, with an empty folder ``gone`` that :func:`break_it` replaces by a file."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "gone").mkdir()
    return tmp_path


def break_it(place: Path) -> None:
    """Replace ``gone`` (and whatever it holds) by a regular file: every write into it now fails."""
    if (place / "gone").is_dir():
        shutil.rmtree(place / "gone")
    (place / "gone").write_text("the folder was replaced by a file during the run")


def sabotage_after(monkeypatch, place: Path, owner, name: str, *, before: bool = False) -> None:
    """Wrap ``owner.name`` so that the output folder breaks right after (or before) the work it does."""
    original = getattr(owner, name)

    def wrapped(*args, **kwargs):
        if before:
            break_it(place)
        result = original(*args, **kwargs)
        if not before:
            break_it(place)
        return result

    monkeypatch.setattr(owner, name, wrapped)


def run_and_find_fallback(args: list[str], capsys) -> Path:
    """Run the CLI; assert exit 2 and a last stderr line naming the fallback; return the fallback's path."""
    code = cli.main(args)
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2, err
    last = err[-1]
    assert last.startswith("decomp-gym: error: could not write") and "is saved in" in last, err
    fallback = Path(re.search(r"is saved in '([^']+)' instead", last).group(1))
    assert fallback.exists(), last
    return fallback


def assert_png(path: Path) -> None:
    import matplotlib.image

    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    image = matplotlib.image.imread(path)
    assert image.ndim == 3 and image.shape[0] > 50 and np.ptp(image) > 0  # a real, non-blank picture


def test_rollout_plot(place, capsys, monkeypatch):
    import decomp_gym.closedloop as closedloop

    sabotage_after(monkeypatch, place, closedloop, "simulate_one")
    args = "rollout cartpole --policy lqr --analytic --seconds 0.2 --state 0 0 3.0 0 --plot gone/run.png"
    fallback = run_and_find_fallback(args.split(), capsys)
    assert fallback.name.endswith(".png") and fallback.parent == place
    assert_png(fallback)


def test_basin_plot(place, capsys, monkeypatch):
    import decomp_gym.closedloop as closedloop

    sabotage_after(monkeypatch, place, closedloop, "basin_slice")
    args = "basin cartpole --policy lqr --seconds 0.1 --slice x theta --points 3 --plot gone/basin"
    assert_png(run_and_find_fallback(args.split(), capsys))


def test_show_picture(place, capsys, monkeypatch):
    from decomp_gym.cli import show

    sabotage_after(monkeypatch, place, show, "describe")
    assert_png(run_and_find_fallback(["show", "cartpole", CARTPOLE_TREE, "--out", "gone/tree.png"], capsys))


def test_render_frame(place, capsys, monkeypatch):
    from decomp_gym.cli import render

    sabotage_after(monkeypatch, place, render, "render_frame")
    assert_png(run_and_find_fallback(["render", "cartpole", "--out", "gone/frame.png"], capsys))


def test_solve_batch_keeps_every_policy(place, capsys, monkeypatch):
    import decomp_gym.solve_batch as module
    from decomp_gym.synthesis import DecomposedPolicy
    from decomp_gym.systems import get_system

    (place / "trees.txt").write_text(f"{CARTPOLE_TREE}\n[pi_{{F}}(x,theta),pi_{{tau}}(dx,dtheta)]\n")
    sabotage_after(monkeypatch, place, module, "solve_batch", before=True)  # every save fails, also the first
    args = "solve-batch cartpole trees.txt --out gone --num-points 5 --max-iter 2 --workers 1"
    fallback = run_and_find_fallback(args.split(), capsys)
    summary = json.loads((fallback / "summary.json").read_text())
    assert summary["solved"] == 2
    for row in summary["policies"]:
        policy = DecomposedPolicy.load(row["policy"], get_system("cartpole"))
        assert policy.complete and Path(row["policy"]).parent == fallback


def test_experiment(place, capsys, monkeypatch):
    import decomp_gym.agents.experiment as experiment

    sabotage_after(monkeypatch, place, experiment, "run_one", before=True)
    args = "experiment --systems cartpole --methods random --runs 2 --evals 5 --workers 1 --no-progress --out gone"
    with pytest.warns(UserWarning, match="the run is kept in memory"):
        fallback = run_and_find_fallback(args.split(), capsys)
    saved = json.loads((fallback / "experiment.json").read_text())
    assert len(saved["runs"]) == 2 and saved["table"][0]["runs"] == 2
    assert sorted(p.name for p in (fallback / "runs").iterdir()) == [
        "cartpole-random-seed0.json",
        "cartpole-random-seed1.json",
    ]
    assert "| cartpole | random | 2 |" in (fallback / "table.md").read_text()


def test_train_ppo_model_reloads_from_the_fallback(place, capsys, monkeypatch):
    pytest.importorskip("sb3_contrib")
    import decomp_gym.agents.ppo as ppo

    sabotage_after(monkeypatch, place, ppo, "_new_model")  # breaks the folder as training starts
    args = "train-ppo cartpole --timesteps 64 -o n_envs=2 -o n_steps=32 -o batch_size=32 -o n_epochs=1 --no-progress --out gone"
    fallback = run_and_find_fallback(args.split(), capsys)
    result = json.loads((fallback / "ppo_result.json").read_text())
    assert result["env_steps"] == 64 and result["model_path"] == str(fallback / "ppo_model.zip")
    model, env = ppo.load_ppo(fallback / "ppo_model.zip", "cartpole")  # its manifest matches: the model is whole
    tree, _, _ = ppo.policy_tree(model, env)
    assert tree.notation(env.system) == result["policy"]["tree"]  # it builds the tree the run reported
    assert_png(fallback / "learning_curve.png")


def test_reproduce_keeps_the_report(place, capsys, monkeypatch):
    import decomp_gym.report as report

    sabotage_after(monkeypatch, place, report, "section_counts")
    args = (
        "reproduce --quick --systems cartpole --methods random --runs 1 --seconds 0.3 --workers 1 "
        "--skip-exhaustive --skip-dp --skip-closedloop --quiet --out gone"
    )
    fallback = run_and_find_fallback(args.split(), capsys)
    text = (fallback / "report.md").read_text()
    assert "121,645,676" in text  # Fig. 2's counts (N(10, 4)), computed before the folder broke
    assert "| cartpole | random | 1 |" in text  # the search section ran after it, and is kept too
    assert "total time" in text


def test_fallback_names_and_replaced(place, capsys):
    """Overwriting a result says "replaced FILE" for folder outputs too (their main file)."""
    args = "experiment --systems cartpole --methods random --runs 1 --evals 3 --workers 1 --no-progress --out res"
    assert cli.main(args.split()) == 0
    assert "replaced" not in capsys.readouterr().err
    assert cli.main(args.split()) == 0
    assert f"replaced {Path('res') / 'experiment.json'}" in capsys.readouterr().err
