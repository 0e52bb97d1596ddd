"""Expert iteration (``train_ppo(guide="mcts")``): the search spends the budget, the learning costs no evaluation,
the episodes are the search's paths with the env's returns, the ranker is the policy's masked softmax, the update
raises the probability of the search's best path, and the split head scores a split from its fields."""

from __future__ import annotations

import math

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("sb3_contrib")

from decomp_gym.agents.common import SearchRun  # noqa: E402
from decomp_gym.agents.expert_iteration import _fill_buffer, _policy_ranker, expert_episodes  # noqa: E402
from decomp_gym.agents.mcts import MctsSettings  # noqa: E402
from decomp_gym.agents.mcts_prior import PriorPlanner  # noqa: E402
from decomp_gym.agents.ppo import PpoSettings, _new_model, _vectorised, train_ppo  # noqa: E402
from decomp_gym.agents.result import Budget  # noqa: E402
from decomp_gym.agents.table_policy import SplitLogits  # noqa: E402
from decomp_gym.envs.decomposition import DecompositionEnv  # noqa: E402
from decomp_gym.estimate import Evaluator  # noqa: E402
from decomp_gym.splitting import decode_index, legal_splits, next_tree, score, stop_index  # noqa: E402
from decomp_gym.systems import get_system  # noqa: E402
from decomp_gym.tree import InputTree  # noqa: E402

GUIDED = {"action": "flat", "observation": "table", "guide": "mcts", "n_envs": 2, "n_steps": 32, "batch_size": 64}


def _model(system, evaluator, **over):
    from sb3_contrib import MaskablePPO

    cfg = PpoSettings(**{**GUIDED, **over})
    envs = [
        DecompositionEnv(system, evaluator=evaluator, action="flat", observation="table") for _ in range(cfg.n_envs)
    ]
    return cfg, _new_model(MaskablePPO, cfg, _vectorised(envs), system.m, seed=0)


def _searched(system, evaluator, evals: int) -> PriorPlanner:
    run = SearchRun(evaluator, Budget(evals=evals), method="mcts", seed=0)
    planner = PriorPlanner(run, MctsSettings())
    while planner.rollout():
        pass
    return planner


@pytest.mark.slow
def test_guided_training_spends_the_budget_on_the_search_and_learns_for_free():
    system = get_system("manipulator3")
    evaluator = Evaluator(system)
    result = train_ppo(evaluator, seed=0, budget=Budget(evals=300), timesteps=10**6, guide_evals=100, **GUIDED)
    settings = result.search.settings
    assert settings["updates"] == 3 and result.env_steps == 3 * 32 * 2
    # the search scored 300 trees; the policy's own episode may add up to m - 1 = 2 more; the learning none
    assert 300 <= result.unique == evaluator.unique <= 302
    assert settings["search_nodes"] == 300 and result.search.unique == result.unique
    assert result.policy is not None and result.policy.tree.is_decomposition
    fitness = [b.fitness for b in result.search.best]
    assert fitness == sorted(fitness) and result.search.curve[-1].best_fitness == fitness[0]
    # every complete episode's return is the score of a tree the search had scored
    scores = {round(score(est.fitness), 12) for est in evaluator.cache.values()}
    assert result.episode_returns and all(round(g, 12) in scores for g in result.episode_returns)
    assert result.stopped_by == "evals" and settings["stopped_by"] == "evals"


def test_guided_training_says_what_stopped_it():
    cartpole = get_system("cartpole")  # 44 decompositions: a budget of 1,000 cannot be spent
    done = train_ppo(Evaluator(cartpole), seed=0, budget=Budget(evals=1000), guide_evals=16, **GUIDED)
    assert done.stopped_by == "exhausted" and done.unique == 44
    steps = train_ppo(Evaluator(get_system("manipulator3")), seed=0, timesteps=64, guide_evals=8, **GUIDED)
    assert steps.stopped_by == "timesteps" and steps.env_steps == 64 and steps.search.settings["updates"] == 1


def test_expert_episodes_are_paths_of_the_graph_best_first_by_turns():
    system = get_system("manipulator3")
    planner = _searched(system, Evaluator(system), 200)
    scored = sorted(
        (n for n in planner.table.values() if n is not planner.root), key=lambda n: (n.fitness, n.tree.key())
    )
    paths = expert_episodes(planner, 40, np.random.default_rng(0))
    assert len(paths) == 40
    reached = []
    for path in paths:
        tree = InputTree.undecomposed(system.n, system.m)
        for action in path:
            assert action in set(int(a) for a in legal_splits(tree))
            tree = next_tree(tree, action)
        reached.append(planner.table[tree.key()])
    assert [node.tree.key() for node in reached[::2]] == [node.tree.key() for node in scored[:20]]
    assert all(node not in scored[:20] for node in reached[1::2])


def test_the_buffer_holds_the_paths_with_the_envs_rewards_and_costs_no_evaluation():
    system = get_system("manipulator3")
    evaluator = Evaluator(system)
    planner = _searched(system, evaluator, 150)
    cfg, model = _model(system, evaluator)
    env = DecompositionEnv(evaluator=evaluator, action="flat", observation="table")
    from decomp_gym.agents.expert_iteration import GuidedRun

    guided = GuidedRun(planner.run, planner)
    before = evaluator.unique
    paths = expert_episodes(planner, 64, np.random.default_rng(1))
    assert _fill_buffer(model, env, paths, guided, torch)
    assert evaluator.unique == before  # every tree on the paths was scored by the search
    buffer = model.rollout_buffer
    assert buffer.full and guided.env_steps == 64
    stop = stop_index(system.n, system.m)
    # column 0 replays the first paths: their actions, then stop where the tree still had a split left
    expected, path_iter = [], iter(paths)
    while len(expected) < 32:
        path = next(path_iter)
        tree = InputTree.undecomposed(system.n, system.m)
        for action in path:
            tree = next_tree(tree, action)
        expected += [*path, stop] if legal_splits(tree).size else list(path)
    assert [int(a) for a in buffer.actions[:, 0, 0]] == expected[:32]
    # an episode's rewards add up to the score of its final tree
    starts = np.flatnonzero(buffer.episode_starts[:, 0])
    for first, end in zip(starts, starts[1:]):
        tree = InputTree.undecomposed(system.n, system.m)
        for action in buffer.actions[first:end, 0, 0]:
            if int(action) != stop:
                tree = next_tree(tree, int(action))
        assert buffer.rewards[first:end, 0].sum() == pytest.approx(score(evaluator(tree).fitness), abs=1e-6)
    # the masks are the env's
    for t in range(4):
        assert buffer.action_masks[t, 0, int(buffer.actions[t, 0, 0])] == 1.0


def test_the_ranker_is_the_policys_masked_softmax_times_the_prior():
    system = get_system("manipulator3")
    evaluator = Evaluator(system)
    _, model = _model(system, evaluator, head="split")
    env = DecompositionEnv(evaluator=evaluator, action="flat", observation="table")
    ranker = _policy_ranker(model, env, torch)
    tree = InputTree.undecomposed(system.n, system.m)
    actions = legal_splits(tree).astype(np.int64)
    guess = np.geomspace(1e-9, 1e-2, len(actions))
    keys = ranker(tree, actions, guess)
    from stable_baselines3.common.utils import obs_as_tensor

    obs, _ = env.reset()
    with torch.no_grad():
        obs_tensor = obs_as_tensor({k: v[None] for k, v in obs.items()}, model.device)
        dist = model.policy.get_distribution(obs_tensor, action_masks=env.action_masks()[None])
        logp = dist.distribution.logits[0].numpy()
    np.testing.assert_allclose(keys, np.log10(guess) - logp[actions] / math.log(10), rtol=1e-5, atol=1e-6)


def test_an_update_raises_the_probability_of_the_searchs_best_path():
    system = get_system("manipulator3")
    evaluator = Evaluator(system)
    planner = _searched(system, evaluator, 400)
    cfg, model = _model(system, evaluator, n_epochs=8)
    from stable_baselines3.common.logger import configure

    from decomp_gym.agents.expert_iteration import GuidedRun

    model.set_logger(configure(None, []))
    env = DecompositionEnv(evaluator=evaluator, action="flat", observation="table")
    ranker = _policy_ranker(model, env, torch)
    best = min((n for n in planner.table.values() if n is not planner.root), key=lambda n: (n.fitness, n.tree.key()))
    from decomp_gym.agents.mcts_prior import path_to

    first = path_to(best)[0]
    root = InputTree.undecomposed(system.n, system.m)
    actions = legal_splits(root).astype(np.int64)
    where = int(np.flatnonzero(actions == first)[0])

    def logp() -> float:
        return -ranker(root, actions, np.ones(len(actions)))[where] * math.log(10)

    before = logp()
    guided = GuidedRun(planner.run, planner)
    for _ in range(3):
        assert _fill_buffer(model, env, expert_episodes(planner, 64, planner.run.rng), guided, torch)
        model.train()
    assert logp() > before + 0.5  # at least 1.6 times as likely as before (it starts near 1 / 564)


def test_guide_needs_the_flat_action_and_the_risk_seeking_update():
    with pytest.raises(ValueError, match="guide"):
        PpoSettings(guide="mcts", action="factored")
    with pytest.raises(ValueError, match="guide"):
        PpoSettings(guide="mcts", elite=None)
    with pytest.raises(ValueError, match="guide"):
        PpoSettings(guide="ga")
    with pytest.raises(ValueError, match="head"):
        PpoSettings(head="split", action="factored")
    with pytest.raises(ValueError, match="guide_evals"):
        PpoSettings(guide="mcts", guide_evals=0)


def test_split_logits_score_a_split_from_its_group_states_and_arrangement():
    torch.manual_seed(0)
    n, m = 3, 3
    head = SplitLogits(7, n, m)
    latent = torch.randn(2, 7)
    with torch.no_grad():
        logits = head(latent).numpy()
        g, h = head.group(latent).numpy(), head.states(latent).numpy().reshape(2, -1, n)
        k, stop = head.arrangement(latent).numpy().reshape(2, -1, 3), head.stop(latent).numpy()
    assert logits.shape == (2, (2**m - 2) * 2**n * 3 + 1)
    for index in range(logits.shape[1] - 1):
        code = decode_index(index, n, m)
        a = sum(1 << j for j in code.group_a) - 1
        bits = np.array([i in code.states_a for i in range(n)], dtype=float)
        arrangement = ("decoupled", "a_under_b", "b_under_a").index(code.arrangement)
        np.testing.assert_allclose(logits[:, index], g[:, a] + h[:, a] @ bits + k[:, a, arrangement], rtol=1e-5)
    np.testing.assert_allclose(logits[:, -1], stop[:, 0], rtol=1e-6)


def test_cli_train_ppo_takes_the_guide(tmp_path, capsys):
    import json

    from decomp_gym import cli
    from decomp_gym.cli.rl import add_train_ppo_parser

    parser = cli._Parser(prog="decomp-gym")
    add_train_ppo_parser(parser.add_subparsers(dest="command", required=True, parser_class=cli._Parser))
    argv = ["train-ppo", "manipulator2", "--evals", "20", "--observation", "table", "--json", "--no-progress"]
    argv += ["-o", "guide=mcts", "-o", "n_envs=2", "-o", "n_steps=16", "-o", "batch_size=32", "-o", "guide_evals=10"]
    args = parser.parse_args([*argv, "--out", str(tmp_path)])
    assert args.handler(args) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["unique"] <= 21 and printed["policy"]["tree"] and printed["env_steps"] >= 32
