"""PPO with the env's action/observation options: a tiny factored + table run saves, and a fresh process reloads it
and rebuilds the same deterministic decomposition; train-ppo takes the options and writes the learning curve."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

pytest.importorskip("sb3_contrib")

from decomp_gym.agents.ppo import CURVE_FILE, MODEL_FILE, RESULT_FILE, PpoSettings, env_options, train_ppo  # noqa: E402
from decomp_gym.envs.decomposition import ACTIONS, OBSERVATIONS  # noqa: E402
from decomp_gym.systems import get_system  # noqa: E402

TINY = {"timesteps": 256, "n_steps": 64, "n_envs": 2, "batch_size": 32, "n_epochs": 1, "net_arch": (32,)}

RELOAD = """
import json, sys
from decomp_gym.agents.ppo import load_ppo, policy_tree
model, env = load_ppo(sys.argv[1], sys.argv[2])
tree, estimate, steps = policy_tree(model, env)
out = {"tree": tree.notation(env.system), "fitness": estimate.fitness}
print(json.dumps({**out, "action": env.action, "observation": env.observation}))
"""


def test_factored_table_model_reloads_in_a_fresh_process_and_rebuilds_its_tree(tmp_path):
    name = "biped"  # episodes of several splits, each made in sub-steps
    result = train_ppo(get_system(name), seed=3, out=tmp_path, action="factored", observation="table", **TINY)
    assert (
        result.env_steps == TINY["timesteps"] and 0 < result.evaluations < result.env_steps
    )  # sub-steps score nothing
    assert (tmp_path / MODEL_FILE).is_file() and env_options(tmp_path) == {"action": "factored", "observation": "table"}
    assert (tmp_path / CURVE_FILE).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    saved = json.loads((tmp_path / RESULT_FILE).read_text())
    assert saved["best"] and saved["best"][0]["fitness"] == min(b["fitness"] for b in saved["best"])
    assert len(saved["episode_returns"]) == len(saved["episode_ends"]) == len(result.episode_returns) > 0
    done = subprocess.run(
        [sys.executable, "-c", RELOAD, str(tmp_path), name], capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr[-2000:]
    again = json.loads(done.stdout.strip().splitlines()[-1])
    assert (again["action"], again["observation"]) == ("factored", "table")
    assert again["tree"] == result.policy.notation and again["fitness"] == result.policy.fitness


def test_settings_check_the_options():
    with pytest.raises(ValueError, match="action must be one of"):
        PpoSettings(action="multidiscrete")
    with pytest.raises(ValueError, match="observation must be one of"):
        PpoSettings(observation="graph")


def test_cli_train_ppo_takes_the_options(tmp_path, capsys):
    from decomp_gym import cli
    from decomp_gym.cli import rl

    assert (rl.ACTIONS, rl.OBSERVATIONS) == (ACTIONS, OBSERVATIONS)
    parser = cli._Parser(prog="decomp-gym")
    rl.add_train_ppo_parser(parser.add_subparsers(dest="command", required=True, parser_class=cli._Parser))
    argv = [
        "train-ppo",
        "cartpole",
        "--action",
        "factored",
        "--observation",
        "keys",
        "--timesteps",
        "64",
        "-o",
        "n_steps=32",
    ]
    args = parser.parse_args(
        argv + ["-o", "batch_size=32", "-o", "n_envs=2", "--out", str(tmp_path), "--json", "--no-progress"]
    )
    assert args.handler(args) == 0
    printed = json.loads(capsys.readouterr().out)
    assert (printed["action"], printed["observation"]) == ("factored", "keys")
    assert json.loads((tmp_path / RESULT_FILE).read_text())["settings"]["action"] == "factored"
    assert printed["env_steps"] == 64 and (tmp_path / CURVE_FILE).is_file()
    with pytest.raises(cli.CliError, match="multidiscrete"):
        parser.parse_args(["train-ppo", "cartpole", "--action", "multidiscrete"])


def test_novelty_flags_mark_exactly_the_steps_that_scored_a_tree_never_scored_before():
    import collections

    import numpy as np

    from decomp_gym.agents.ppo import _TrackedEnv
    from decomp_gym.estimate import Evaluator

    system = get_system("manipulator2")
    evaluator = Evaluator(system)
    envs = [_TrackedEnv(system, evaluator=evaluator, action="factored", observation="table") for _ in range(2)]
    rng = np.random.default_rng(0)
    expected = [[], []]
    for env in envs:
        env.novel = collections.deque(maxlen=10_000)
        env.reset()
    for _ in range(300):  # the two envs step in turn and share the cache, as in DummyVecEnv
        for e, env in enumerate(envs):
            seen = set(evaluator.cache)
            _, _, terminated, truncated, info = env.step(int(rng.choice(np.flatnonzero(env.action_masks()))))
            expected[e].append(bool(info["scored"]) and env.tree.key() not in seen)
            if terminated or truncated:
                env.reset()
    assert [list(env.novel) for env in envs] == expected
    assert 0 < sum(map(sum, expected)) == evaluator.unique < sum(1 for flags in expected for _ in flags)


def test_novelty_is_checked_and_trains():
    with pytest.raises(ValueError, match="novelty"):
        PpoSettings(novelty=-0.1)
    result = train_ppo(get_system("manipulator2"), seed=0, novelty=0.05, action="factored", observation="table", **TINY)
    assert result.env_steps == TINY["timesteps"] and result.search.settings["novelty"] == 0.05
    assert result.policy is not None
