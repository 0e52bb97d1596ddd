"""benchmarks/rl_control.py: its smallest configuration runs every row, and its numbers are the envs' own."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import importlib.util
import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import decomp_gym  # noqa: F401  (registers the ids)
from decomp_gym import policies
from decomp_gym.closedloop import goal_tolerance
from decomp_gym.systems import get_system

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "rl_control.py"


def _script():
    spec = importlib.util.spec_from_file_location("rl_control", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _episodes(make, act, seeds):
    """Return, success and length of ``act`` from each seed, recomputed here."""
    out = []
    for seed in seeds:
        env = make()
        p = env.unwrapped.problem
        obs, _ = env.reset(seed=seed)
        total, steps, terminated, truncated = 0.0, 0, False, False
        while not (terminated or truncated):
            obs, r, terminated, truncated, _ = env.step(act(obs))
            total, steps = total + r, steps + 1
        x = env.unwrapped.state()
        out.append((total, (not terminated) and bool(np.all(np.abs(x - p.goal) <= goal_tolerance(p))), steps))
    return out


@pytest.mark.slow
def test_the_smallest_configuration_runs_every_row(tmp_path, capsys):
    pytest.importorskip("stable_baselines3")
    rl = _script()
    assert rl.main(["--smallest", "--out", str(tmp_path)]) == 0
    printed = capsys.readouterr().out
    result = json.loads((tmp_path / "rl_control.json").read_text())
    rows = result["robots"]["cartpole"]["rows"]
    for name in ("zero input", "random", "joint LQR, closed-loop period", "sampled-data LQR, default period"):
        assert name in rows and name in printed
    dp_rows = [name for name in rows if name.startswith("DP (")]  # the coarse cart-pole solve, at both periods
    assert sorted(name.rsplit(", ", 1)[1] for name in dp_rows) == ["closed-loop period", "default period"]
    for algo in ("ppo", "sac"):
        run = result["robots"]["cartpole"]["training"][algo]
        assert run["steps"] >= 512 and not run["interrupted"] and len(run["curve"]) == 1
        assert f"{algo.upper()} after {run['steps']:,} steps" in rows
    # the table's numbers are the envs' own: recomputed here from the same seeds
    system = get_system("cartpole")
    seeds = [10_000, 10_001]
    closed = _episodes(
        lambda: gym.make(system.env_id, **system.env_kwargs, leaving_charge="remaining"), policies.lqr(system), seeds
    )
    row = rows["joint LQR, closed-loop period"]
    assert row["mean_return"] == pytest.approx(np.mean([r for r, _, _ in closed]), rel=1e-9)
    assert row["success"] == np.mean([s for _, s, _ in closed]) and row["mean_length"] == 800
    unit = gym.make("PolicyDecomp-Cartpole-v0", normalize_actions=True, dtype="float32", leaving_charge="remaining")
    zero = policies.input_to_unit(np.zeros(2), system.lims, system.u0).astype(np.float32)
    fell = _episodes(lambda: unit, lambda obs: zero, seeds)
    assert rows["zero input"]["mean_return"] == pytest.approx(np.mean([r for r, _, _ in fell]), rel=1e-9)
    assert rows["zero input"]["success"] == 0.0
    # the saved model and its normaliser reproduce the final row's first episode
    from stable_baselines3 import PPO

    model = PPO.load(tmp_path / "ppo_cartpole.zip", device="cpu")
    stats = np.load(tmp_path / "ppo_cartpole.npz", allow_pickle=False)

    def act(obs):
        z = np.clip((obs - stats["obs_mean"]) / np.sqrt(stats["obs_var"] + stats["epsilon"]), -10, 10)
        return model.predict(z.astype(np.float32), deterministic=True)[0]

    again = _episodes(lambda: unit, act, seeds)
    final = rows[f"PPO after {result['robots']['cartpole']['training']['ppo']['steps']:,} steps"]
    assert final["mean_length"] == np.mean([n for _, _, n in again])
    assert final["mean_return"] == pytest.approx(np.mean([r for r, _, _ in again]), rel=1e-9)
    import matplotlib.image

    image = matplotlib.image.imread(tmp_path / "learning_cartpole.png")
    assert image.ndim == 3 and image[..., :3].std() > 0.05


def test_long_runs_are_refused_without_yes_and_bad_counts_exit_2(tmp_path, capsys):
    rl = _script()
    assert rl.main(["--robots", "cartpole", "--algos", "ppo", "--out", str(tmp_path)]) == 2
    assert "pass --yes" in capsys.readouterr().err
    assert rl.main(["--timesteps", "0", "--out", str(tmp_path)]) == 2
    assert not (tmp_path / "rl_control.json").exists()


def test_the_quadcopters_configuration_shapes_the_learner_and_not_the_table(tmp_path, capsys):
    """ROBOT_CONFIG's PPO settings and bonus reach the learner's env; --tolerance-bonus 0 and bad values."""
    from decomp_gym.envs import ToleranceBonus

    rl = _script()
    args = rl._parser().parse_args(["--robots", "quadcopter", "-o", "ppo.learning_rate=1e-4"])
    settings, shaping = rl.robot_settings("quadcopter", "ppo", rl.PPO_SETTINGS, args)
    assert settings["gamma"] == 0.995 and settings["gae_lambda"] == 0.98 and settings["learning_rate"] == 1e-4
    assert settings["n_steps"] == 512
    assert settings["policy_kwargs"] == {"net_arch": [128, 128], "log_std_init": -2.0}
    default = rl.robot_settings("quadcopter", "ppo", rl.PPO_SETTINGS, rl._parser().parse_args([]))[0]
    assert rl.with_schedules(default)["learning_rate"](0.5) == pytest.approx(1.5e-4)
    assert shaping == {"tolerance_bonus": 0.5, "all_states_bonus": 0.0}
    assert rl.PPO_SETTINGS["gamma"] == 0.99 and "log_std_init" not in rl.PPO_SETTINGS["policy_kwargs"]
    env = rl.learner_env("PolicyDecomp-Quadcopter-v0", discount=settings["gamma"], **shaping)
    assert isinstance(env, ToleranceBonus) and env.bonus == 0.5 and env.unwrapped.discount == 0.995
    assert not isinstance(rl.table_env("PolicyDecomp-Quadcopter-v0"), ToleranceBonus)
    plain = rl._parser().parse_args(["--tolerance-bonus", "0"])
    assert rl.robot_settings("quadcopter", "ppo", rl.PPO_SETTINGS, plain)[1]["tolerance_bonus"] == 0.0
    assert not isinstance(rl.learner_env("PolicyDecomp-Quadcopter-v0", tolerance_bonus=0.0), ToleranceBonus)
    cart = rl.robot_settings("cartpole", "ppo", rl.PPO_SETTINGS, rl._parser().parse_args([]))
    assert cart == ({**rl.PPO_SETTINGS}, {"tolerance_bonus": 0.0, "all_states_bonus": 0.0})
    for bad in (["--tolerance-bonus", "-1"], ["--all-states-bonus", "nan"]):
        assert rl.main([*bad, "--out", str(tmp_path)]) == 2
        assert "bonus must be a finite number >= 0" in capsys.readouterr().err


def test_an_interrupted_run_keeps_its_rows_and_exits_130(tmp_path, monkeypatch):
    """Ctrl-C during training: the rows measured so far are written, and the exit status is 130."""
    rl = _script()

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(rl, "train", interrupted)
    argv = ["--robots", "cartpole", "--algos", "ppo", "--timesteps", "100", "--episodes", "1", "--no-dp"]
    assert rl.main([*argv, "--out", str(tmp_path)]) == 130
    rows = json.loads((tmp_path / "rl_control.json").read_text())["robots"]["cartpole"]["rows"]
    assert rows["joint LQR, closed-loop period"]["success"] == 1.0 and rows["zero input"]["success"] == 0.0


@pytest.mark.slow
def test_the_manuals_training_example_runs(capsys, tmp_path, monkeypatch):
    """docs/envs.md's training example, with its step and episode counts cut, runs and prints both rows."""
    pytest.importorskip("stable_baselines3")
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))  # plain SB3 logs to a folder there, as it does for users
    text = (Path(__file__).resolve().parents[1] / "docs" / "envs.md").read_text()
    section = text[text.index("## A training run") :]
    code = section[section.index("```python") + len("```python") : section.index("```", section.index("```python") + 9)]
    assert code.count("\n") <= 14  # a short example
    assert "100_000" in code and "n_eval_episodes=20" in code
    exec(
        compile(code.replace("100_000", "512").replace("n_eval_episodes=20", "n_eval_episodes=2"), "envs.md", "exec"),
        {},
    )
    out = capsys.readouterr().out
    assert "PPO (" in out and "LQR (" in out


def test_rl_zoo_linear_schedules_go_from_their_value_to_zero_and_bad_ones_exit_2(tmp_path, capsys):
    rl = _script()
    settings = rl.with_schedules({"learning_rate": "lin_3e-4", "clip_range": 0.2, "gamma": 0.99})
    assert settings["clip_range"] == 0.2 and settings["gamma"] == 0.99
    # SB3 calls a schedule with the progress remaining: 1 at the start, 0 at the end
    assert [settings["learning_rate"](p) for p in (1.0, 0.5, 0.0)] == pytest.approx([3e-4, 1.5e-4, 0.0])
    for bad in ("ppo.learning_rate=lin_x", "ppo.clip_range=cosine", "ppo.learning_rate=lin_-1"):
        assert rl.main(["-o", bad, "--out", str(tmp_path)]) == 2
        assert "must be a number or 'lin_X'" in capsys.readouterr().err
