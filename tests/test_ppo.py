"""Tests of the MaskablePPO baseline: a short training run completes, saves, reloads and builds valid trees."""

from __future__ import annotations

import json

import pytest

pytest.importorskip("sb3_contrib")

from decomp_gym.agents.ppo import MODEL_FILE, RESULT_FILE, PpoSettings, load_ppo, policy_tree, train_ppo  # noqa: E402
from decomp_gym.agents.result import Budget, SearchResult  # noqa: E402
from decomp_gym.combinatorics import count  # noqa: E402
from decomp_gym.estimate import Evaluator  # noqa: E402
from decomp_gym.systems import get_system  # noqa: E402
from decomp_gym.tree import parse_tree  # noqa: E402

SHORT = {"timesteps": 1024, "n_steps": 128, "batch_size": 64, "n_epochs": 2}


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    out = tmp_path_factory.mktemp("ppo")
    system = get_system("cartpole")
    evaluator = Evaluator(system)
    result = train_ppo(evaluator, seed=0, out=out, **SHORT)
    return system, evaluator, out, result


def test_training_completes_and_counts_steps_and_evaluations(trained):
    system, evaluator, _, result = trained
    assert result.env_steps == SHORT["timesteps"]
    # Cart-pole episodes are one split long (stop is illegal at the start), so every step is a look-up.
    assert result.evaluations == result.env_steps
    assert result.unique == evaluator.unique <= count(4, 2)
    assert result.search.curve[-1].evals <= result.unique
    assert result.search.unique == result.unique and result.search.method == "ppo"
    fitness = [b.fitness for b in result.search.best]
    assert fitness == sorted(fitness) and result.search.curve[-1].best_fitness == fitness[0]


def test_policy_tree_is_valid_and_scored(trained):
    system, evaluator, _, result = trained
    tree = result.policy.tree
    assert tree.is_decomposition and parse_tree(result.policy.notation, system) == tree
    assert result.policy.fitness == evaluator(tree).fitness


def test_saves_and_reloads(trained):
    system, evaluator, out, result = trained
    assert (out / MODEL_FILE).is_file() and result.model_path == str(out / MODEL_FILE)
    saved = SearchResult.load(out / RESULT_FILE)
    assert saved.method == "ppo" and saved.unique == result.unique
    data = json.loads((out / RESULT_FILE).read_text())
    assert data["env_steps"] == result.env_steps and data["policy"]["tree"] == result.policy.notation
    model, env = load_ppo(out, evaluator)
    tree, estimate, steps = policy_tree(model, env)
    assert tree == result.policy.tree and estimate.fitness == result.policy.fitness and steps == 1
    with pytest.raises(FileNotFoundError):
        load_ppo(out / "missing.zip", system)


def test_evaluation_budget_stops_training_early():
    result = train_ppo(
        get_system("manipulator2"),
        seed=1,
        budget=Budget(evals=12),
        timesteps=4096,
        n_steps=64,
        batch_size=32,
        n_epochs=1,
    )
    assert result.env_steps < 4096
    # The budget is checked after every vectorised step of the n_envs envs (each may score one new tree), and the
    # policy's one-split episode may add one more.
    n_envs = result.search.settings["n_envs"]
    assert 12 <= result.unique <= 12 + (n_envs - 1) + 1


SMALL = {"n_steps": 16, "n_envs": 2, "batch_size": 32, "n_epochs": 1, "net_arch": (32,)}


def test_an_evaluation_budget_alone_is_what_stops_training(monkeypatch):
    from decomp_gym.agents import ppo

    # Without a step count the default step limit must not apply: made smaller than the budget can be
    # reached in (each env step scores at most one tree), it would stop the run first.
    monkeypatch.setattr(ppo, "DEFAULT_TIMESTEPS", 16, raising=False)
    result = train_ppo(get_system("biped"), seed=0, budget=Budget(evals=40), **SMALL)
    assert result.stopped_by == "evals" == result.search.settings["stopped_by"]
    assert result.env_steps >= 40 > 16 and result.unique >= 40
    assert result.summary()["stopped_by"] == "evals"


def test_with_steps_and_evaluations_the_first_reached_stops_training():
    biped = get_system("biped")
    steps = train_ppo(biped, seed=0, budget=Budget(evals=10_000), timesteps=64, **SMALL)
    assert steps.stopped_by == "timesteps" and steps.env_steps == 64 and steps.unique < 10_000
    evals = train_ppo(biped, seed=0, budget=Budget(evals=20), timesteps=10_000, **SMALL)
    assert evals.stopped_by == "evals" and 20 <= evals.unique and evals.env_steps < 10_000
    plain = train_ppo(biped, seed=0, timesteps=32, **SMALL)
    assert plain.stopped_by == "timesteps" and plain.env_steps == 32


def test_an_evaluation_budget_beyond_every_tree_ends_when_all_are_scored():
    evaluator = Evaluator(get_system("cartpole"))
    result = train_ppo(evaluator, seed=0, budget=Budget(evals=1000), **SMALL)
    assert result.stopped_by == "exhausted" and evaluator.unique == count(4, 2) == 44


def test_cli_says_what_stopped_training_and_its_help_states_the_default(capsys):
    from decomp_gym import cli
    from decomp_gym.agents.ppo import DEFAULT_TIMESTEPS

    small = [x for k, v in SMALL.items() if k != "net_arch" for x in ("-o", f"{k}={v}")]
    assert cli.main(["train-ppo", "cartpole", "--evals", "10", "--no-progress", *small]) == 0
    assert "stopped by the evaluation budget (--evals 10)" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        cli.main(["train-ppo", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert f"env steps to train for (default {DEFAULT_TIMESTEPS})" in text
    assert (
        f"Without --timesteps it trains for {DEFAULT_TIMESTEPS:,} env steps, or, given --evals and/or --seconds, until that budget is spent"
        in text
    )


def test_settings_are_checked():
    with pytest.raises(ValueError, match="timesteps"):
        PpoSettings(timesteps=0)
    with pytest.raises(ValueError, match="net_arch"):
        PpoSettings(net_arch=())
    with pytest.raises(TypeError, match="no option"):
        train_ppo(get_system("cartpole"), learning_rat=1e-3)


def test_cli_train_ppo(tmp_path, capsys):
    from decomp_gym import cli
    from decomp_gym.cli.rl import add_train_ppo_parser

    parser = cli._Parser(prog="decomp-gym")
    add_train_ppo_parser(parser.add_subparsers(dest="command", required=True, parser_class=cli._Parser))
    args = parser.parse_args(
        [
            "train-ppo",
            "cartpole",
            "--timesteps",
            "64",
            "-o",
            "n_steps=32",
            "-o",
            "batch_size=32",
            "-o",
            "n_envs=2",
            "--out",
            str(tmp_path),
            "--json",
            "--no-progress",
        ]
    )
    assert args.handler(args) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["env_steps"] == 64 and printed["method"] == "ppo" and printed["policy"]["tree"]
    assert (tmp_path / MODEL_FILE).is_file()


class _WritesMarker:
    """A pickle payload: unpickling it creates the file ``path`` (as hostile code would do worse)."""

    def __init__(self, path) -> None:
        self.path = str(path)

    def __reduce__(self):
        return (open, (self.path, "w"))


def _crafted(model_zip, folder, marker, *, poison_weights: bool = False):
    """A copy of a real model zip whose pickled ``data`` entry (and optionally ``policy.pth``) creates ``marker``."""
    import base64
    import pickle
    import zipfile

    import torch

    with zipfile.ZipFile(model_zip) as archive:
        entries = {name: archive.read(name) for name in archive.namelist()}
    data = json.loads(entries["data"])
    data["policy_class"] = {
        ":type:": "<class 'type'>",
        ":serialized:": base64.b64encode(pickle.dumps(_WritesMarker(marker))).decode(),
    }
    entries["data"] = json.dumps(data).encode()
    if poison_weights:
        import io

        buffer = io.BytesIO()
        torch.save({"weights": _WritesMarker(marker)}, buffer)
        entries["policy.pth"] = buffer.getvalue()
    path = folder / MODEL_FILE
    with zipfile.ZipFile(path, "w") as archive:
        for name, blob in entries.items():
            archive.writestr(name, blob)
    return path


def test_train_writes_a_manifest_with_the_zip_hash(trained):
    import hashlib

    from decomp_gym.agents.ppo import manifest_path

    _, _, out, _ = trained
    manifest = json.loads(manifest_path(out / MODEL_FILE).read_text())
    assert manifest["sha256"] == hashlib.sha256((out / MODEL_FILE).read_bytes()).hexdigest()
    assert manifest["system"] == "cartpole" and manifest["settings"]["n_steps"] == SHORT["n_steps"]


def test_load_refuses_a_zip_without_manifest_and_runs_none_of_its_code(trained, tmp_path):
    system, _, out, _ = trained
    marker = tmp_path / "pwned"
    crafted = _crafted(out / MODEL_FILE, tmp_path, marker)
    with pytest.raises(ValueError, match="no manifest.*only loads zips that train_ppo wrote"):
        load_ppo(crafted, system)
    assert not marker.exists()


def test_load_refuses_a_zip_changed_after_training(trained, tmp_path):
    import shutil

    from decomp_gym.agents.ppo import manifest_path

    system, _, out, _ = trained
    marker = tmp_path / "pwned"
    crafted = _crafted(out / MODEL_FILE, tmp_path, marker)
    shutil.copy(manifest_path(out / MODEL_FILE), manifest_path(crafted))
    with pytest.raises(ValueError, match="SHA-256 does not match"):
        load_ppo(crafted, system)
    assert not marker.exists()


def test_load_with_a_forged_manifest_still_runs_no_pickled_code(trained, tmp_path):
    from decomp_gym.agents.ppo import PpoSettings, write_manifest

    system, _, out, _ = trained
    marker = tmp_path / "pwned"
    crafted = _crafted(out / MODEL_FILE, tmp_path, marker, poison_weights=True)
    write_manifest(crafted, "cartpole", PpoSettings(**SHORT))  # an attacker can write a matching hash too
    with pytest.raises(ValueError, match="weights_only"):
        load_ppo(crafted, system)
    assert not marker.exists()


def test_vectorised_envs_share_the_tracker_and_every_return_is_a_final_trees_score():
    from decomp_gym.combinatorics import enumerate_all
    from decomp_gym.splitting import score

    system = get_system("cartpole")
    evaluator = Evaluator(system)
    result = train_ppo(evaluator, seed=2, timesteps=512, n_envs=4, n_steps=32, batch_size=64, n_epochs=1)
    assert result.env_steps == 512 and result.search.settings["n_envs"] == 4
    # One split per cart-pole episode: 512 episodes over the four envs, each returning score(F) of its tree.
    assert len(result.episode_returns) == 512 and result.episode_ends[-1] == 512
    scores = {score(e.fitness) for e in Evaluator(system).evaluate(list(enumerate_all(4, 2)))}
    assert all(min(abs(r - s) for s in scores) < 1e-12 for r in result.episode_returns)
    assert result.unique == evaluator.unique <= count(4, 2)
    with pytest.raises(ValueError, match="n_envs"):
        PpoSettings(n_envs=0)


@pytest.mark.parametrize("guide", [None, "mcts"])
def test_training_leaves_no_logger_folder_in_the_temporary_directory(tmp_path, monkeypatch, guide):
    # SB3's default logger makes an empty SB3-<date> folder in the temporary directory on every learn()
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    monkeypatch.delenv("SB3_LOGDIR", raising=False)
    result = train_ppo(get_system("cartpole"), seed=0, timesteps=64, guide=guide, **SMALL)
    assert result.env_steps >= 1
    assert sorted(p.name for p in tmp_path.glob("SB3-*")) == []
