"""The splitting MDP's leaderboard protocol (benchmarks/mdp_leaderboard.py): an outside agent's budget and best F are
counted from the env's info alone and match the env's Evaluator, runs stop at the certified optimum, the table ranks."""

from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from decomp_gym.optima import certified_optimum

_PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "mdp_leaderboard.py"
_SPEC = importlib.util.spec_from_file_location("mdp_leaderboard", _PATH)
board = sys.modules.setdefault("mdp_leaderboard", importlib.util.module_from_spec(_SPEC))
_SPEC.loader.exec_module(board)


def test_an_outside_agent_is_stopped_at_its_budget_and_its_best_is_counted_from_info():
    env = board.BudgetedEnv(gym.make("PolicyDecomp-Decompose-v0", system="manipulator3"), budget=40)
    with pytest.raises(board.BudgetSpent):
        board.random_env_agent(env, seed=3)
    evaluator = env.unwrapped.evaluator
    assert env.unique == evaluator.unique == 40
    assert env.best == min(e.fitness for e in evaluator.cache.values())
    bests = [f for _, f in env.curve]
    assert bests == sorted(bests, reverse=True) and len(set(bests)) == len(bests)
    with pytest.raises(board.BudgetSpent):
        env.step(0)


def test_runs_stop_once_the_certified_optimum_is_seen_and_the_table_ranks_them():
    optimum = certified_optimum("manipulator3")
    mcts = board.run_agent("mcts", "manipulator3", 0, 2000)
    assert mcts.stopped and optimum.reached(mcts.best_at(2000)) and mcts.unique < 2000
    hit = mcts.evals_to(optimum)
    assert hit is not None and hit <= mcts.unique and not optimum.reached(mcts.best_at(hit - 1))
    lazy = board.run_agent("env-random", "manipulator3", 0, 30)
    assert not lazy.stopped and lazy.unique == 30 and lazy.evals_to(optimum) is None
    text = board.table([lazy, mcts])
    rows = [line for line in text.splitlines() if line.startswith("| mcts") or line.startswith("| env-random")]
    assert rows[0].startswith("| mcts | 1 | 1 |") and "1 of 1" in rows[0]
    score = optimum.score(lazy.best_at(30))
    assert f"| {score:.4g} |" in rows[1] and "0 of 1" in rows[1] and 0 < score < 1
    assert math.isinf(board.Run("x", "manipulator3", 0, 1, [], 0, 0.0).best_at(1))


def test_every_agent_is_registered_and_the_protocol_names_the_envs():
    assert {"mcts", "mcts-paper", "ga", "random", "nsga2", "ppo-exit", "ppo-factored"} <= set(board.AGENTS)
    assert "env-random" in board.ENV_AGENTS
    for system, env_id in board.ENV_IDS.items():
        assert gym.spec(env_id).kwargs == {"system": system}
        assert board.BUDGETS[system] >= 10_000
        assert certified_optimum(system).fitness > 0
    assert list(board.SEEDS) == list(np.arange(5))
