"""Expert iteration on the splitting MDP: MaskablePPO learns from the MCTS, and its policy is the MCTS's prior.

``train_ppo(..., guide="mcts")`` (:class:`~decomp_gym.agents.ppo.PpoSettings`) runs this loop instead of plain
PPO. One search graph (:class:`~decomp_gym.agents.mcts_prior.PriorPlanner`) and one Evaluator persist across
iterations; each iteration

1. **searches**: MCTS rollouts until ``guide_evals`` new trees are scored (or the budget is spent). The
   planner opens a node's splits in the order of the product of two experts, the cheap split prior
   (:mod:`decomp_gym.splitting_prior`) and the policy: ascending ``log10 guess(a) - log10 pi(a | tree)``,
   re-ranked before a node's next batch after every update, so what the policy learned changes what the search
   opens next (between updates the policy is fixed and the order stands). An untrained
   policy is near uniform, so the first iteration is the plain prior MCTS;
2. **learns**: one MaskablePPO update (``n_epochs`` epochs of the clipped surrogate, value loss and entropy
   bonus) on a rollout buffer of ``n_steps x n_envs`` env steps. The episodes are played in the env
   (:class:`~decomp_gym.envs.decomposition.DecompositionEnv`, flat action) along the search's paths of
   splits: half to the best trees of the graph, half to trees of the graph drawn uniformly. Their returns are
   the env's (``score`` of the final tree), and the advantages are the risk-seeking ones
   (:func:`~decomp_gym.agents.risk_seeking.elite_advantages`), so the update pushes the policy towards the
   search's best paths: MCTS improves the policy's action distribution. The log-probabilities the clipped
   ratio starts from are the policy's own at the time the buffer is filled, so the clip bounds each update
   as in PPO; the episodes' actions are the search's choices, not samples of the policy.

Every tree on those paths is already scored, so the learning steps cost no unique evaluation: the budget is
spent by the search alone, and the result counts every tree the Evaluator scored for the run. The learned
policy's own tree (one deterministic episode from the undecomposed system) is reported beside the best tree
found.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from decomp_gym.envs.decomposition import DecompositionEnv
from decomp_gym.estimate import Evaluator
from decomp_gym.splitting import stop_index

from .common import Progress, SearchRun, in_memory_logger
from .mcts_prior import PriorPlanner, path_to
from .result import Budget

__all__ = ["GuidedRun", "expert_episodes", "guided_training"]


@dataclass
class GuidedRun:
    """What :func:`guided_training` hands back to :func:`~decomp_gym.agents.ppo.train_ppo`.

    Attributes
    ----------
    run : SearchRun
        The search's bookkeeping: best trees, curve, unique evaluations (``method="ppo"``).
    planner : PriorPlanner
    env_steps : int
        Env steps fed to the PPO updates.
    evaluations : int
        Fitness look-ups of those steps (one per split; all cache hits).
    updates : int
        PPO updates made.
    returns, ends : list
        Every episode's return and the env step at which it ended.
    interrupted : bool
        Stopped by Ctrl-C (or a progress hook raising ``KeyboardInterrupt``).
    stopped_by : str or None
        What stopped it, one of :data:`decomp_gym.agents.ppo.STOPS` (``None`` while it runs).
    """

    run: SearchRun
    planner: PriorPlanner
    env_steps: int = 0
    evaluations: int = 0
    updates: int = 0
    returns: list = field(default_factory=list)
    ends: list = field(default_factory=list)
    interrupted: bool = False
    stopped_by: str | None = None


def expert_episodes(planner: PriorPlanner, count: int, rng: np.random.Generator) -> list[list[int]]:
    """Paths of split indices to ``count`` trees of the search graph: the best by turns with a uniform draw.

    The best half of ``count`` (by ``F``, ties by key, best first) and trees drawn uniformly from the other
    scored trees (with replacement when there are too few) take turns; a graph smaller than ``count // 2``
    gives its best trees once and draws the rest. Returns ``[]`` before anything is scored.
    """
    scored = [node for node in planner.table.values() if node is not planner.root and math.isfinite(node.fitness)]
    if not scored or count < 1:
        return []
    scored.sort(key=lambda node: (node.fitness, node.tree.key()))
    best = scored[: (count + 1) // 2]
    rest = scored[len(best) :] or scored
    size = count - len(best)
    drawn = [rest[int(i)] for i in rng.choice(len(rest), size=size, replace=len(rest) < size)]
    picked = [node for pair in zip(best, drawn) for node in pair]
    picked += best[len(drawn) :] + drawn[len(best) :]
    return [path_to(node) for node in picked]


def _play(env: DecompositionEnv, actions: list[int]) -> list[tuple[dict, np.ndarray, int, float, bool]]:
    """Play a path in the env, then stop unless it ended: ``(obs, mask, action, reward, done)`` per step."""
    obs, _ = env.reset()
    steps = []
    for action in [*actions, stop_index(env.n, env.m)]:
        mask = env.action_masks()
        if action == stop_index(env.n, env.m) and not mask[action]:
            raise RuntimeError("a path of the search ended at the undecomposed system")
        new_obs, reward, terminated, truncated, info = env.step(action)
        if info["invalid_action"]:
            raise RuntimeError(f"split {action} of a search path is illegal in the env")
        steps.append((obs, mask, action, float(reward), terminated or truncated))
        obs = new_obs
        if terminated or truncated:
            break
    return steps


def _policy_ranker(model, env: DecompositionEnv, torch):
    """The planner's ranker: ``log10 guess - log10 pi(a | tree)`` from one forward pass of the policy."""
    from stable_baselines3.common.utils import obs_as_tensor

    def ranker(tree, actions: np.ndarray, guess: np.ndarray) -> np.ndarray:
        obs, _ = env.reset(options={"tree": tree})
        legal = np.flatnonzero(env.action_masks())
        with torch.no_grad():  # the policy's logits, normalised over the legal actions only (the mask's softmax)
            obs_tensor = obs_as_tensor({k: v[None] for k, v in obs.items()}, model.device)
            features = model.policy.extract_features(obs_tensor, model.policy.pi_features_extractor)
            logits = model.policy.action_net(model.policy.mlp_extractor.forward_actor(features))[0].cpu().numpy()
        legal_logits = logits[legal]
        top = legal_logits.max()
        logp = logits - (top + math.log(np.exp(legal_logits - top).sum()))
        return np.log10(guess) - logp[np.asarray(actions, dtype=np.int64)] / math.log(10.0)

    return ranker


def _fill_buffer(model, env: DecompositionEnv, paths: list[list[int]], guided: GuidedRun, torch) -> bool:
    """Play ``paths`` in the env into the model's rollout buffer, episode after episode per column.

    Returns False when there was nothing to fill. Sets ``model._last_episode_starts`` (the risk-seeking
    update reads it): whether each column's last step ended an episode.
    """
    from stable_baselines3.common.utils import obs_as_tensor

    buffer = model.rollout_buffer
    rows, cols = buffer.buffer_size, buffer.n_envs
    columns: list[list] = [[] for _ in range(cols)]
    queue = iter(paths)
    for k, column in enumerate(columns):
        while len(column) < rows:
            path = next(queue, None)
            if path is None:
                return False
            steps = _play(env, path)
            column.extend(steps)
            guided.evaluations += len(path)
            if len(column) <= rows:  # a complete episode: its return, and where it ends among the steps fed
                guided.returns.append(sum(s[3] for s in steps))
                guided.ends.append(guided.env_steps + k * rows + len(column))
        del column[rows:]
    flat = [column[t] for t in range(rows) for column in columns]  # row-major: step t of every column
    keys = flat[0][0].keys()
    obs = {k: np.stack([s[0][k] for s in flat]) for k in keys}
    masks = np.stack([s[1] for s in flat])
    actions = np.array([s[2] for s in flat], dtype=np.int64)
    with torch.no_grad():
        values, log_probs, _ = model.policy.evaluate_actions(
            obs_as_tensor(obs, model.device), torch.as_tensor(actions, device=model.device), action_masks=masks
        )
    buffer.reset()
    starts = np.ones(cols, dtype=np.float32)
    for t in range(rows):
        part = slice(t * cols, (t + 1) * cols)
        buffer.add(
            {k: v[part] for k, v in obs.items()},
            actions[part].reshape(-1, 1),
            np.array([s[3] for s in flat[part]], dtype=np.float32),
            starts,
            values[part],
            log_probs[part],
            action_masks=masks[part],
        )
        starts = np.array([s[4] for s in flat[part]], dtype=np.float32)
    last = starts.astype(bool)
    buffer.compute_returns_and_advantage(last_values=torch.zeros((cols, 1)), dones=last)
    model._last_episode_starts = last
    guided.env_steps += rows * cols
    return True


def guided_training(
    model,
    evaluator: Evaluator,
    budget: Budget | None,
    cfg,
    *,
    seed: int,
    top: int,
    progress: Progress | None,
    settings: dict,
    torch,
) -> GuidedRun:
    """Alternate MCTS and MaskablePPO updates (see the module docstring) until the budget or the step limit.

    The step limit is ``cfg.timesteps`` env steps fed to the updates (none when it is ``None``).

    Parameters
    ----------
    model : sb3_contrib.MaskablePPO
        The risk-seeking MaskablePPO to train (flat action), built on envs of ``evaluator``'s system.
    evaluator : Evaluator
        Scores every tree; the search and the env share it.
    budget : Budget or None
        Unique evaluations and/or seconds; ``None``: until ``cfg.timesteps`` env steps were fed.
    cfg : PpoSettings
        ``guide_evals`` (new trees per search phase), ``observation`` and PPO's own settings.
    seed, top, progress, settings
        As for a search: the generator's seed, trees listed, progress hook, settings recorded.
    torch : module
        The torch module (imported by the caller).

    Returns
    -------
    GuidedRun
    """
    from .mcts import MctsSettings

    model.set_logger(in_memory_logger())
    run_budget = budget if budget is not None else Budget(evals=10**12)
    run = SearchRun(evaluator, run_budget, method="ppo", seed=seed, settings=settings, top=top, progress=progress)
    env = DecompositionEnv(evaluator=evaluator, action="flat", observation=cfg.observation)
    planner = PriorPlanner(run, MctsSettings(), ranker=_policy_ranker(model, env, torch))
    guided = GuidedRun(run, planner)
    steps_limit = cfg.timesteps
    steps = cfg.n_steps * cfg.n_envs  # every episode has a step at least, so this many paths fill the buffer
    try:
        while True:  # a search phase, then an update: at least one of each
            goal = run.unique + cfg.guide_evals
            while run.unique < goal and not run.spent() and planner.rollout():
                pass
            if _fill_buffer(model, env, expert_episodes(planner, steps, run.rng), guided, torch):
                model.num_timesteps = guided.env_steps
                model.train()
                guided.updates += 1
                planner.ranker_version = guided.updates  # the policy changed: rank again before the next batch
            if run.spent() or planner.complete or (steps_limit is not None and guided.env_steps >= steps_limit):
                break
    except KeyboardInterrupt:
        guided.interrupted = True
    run.interrupted = guided.interrupted
    guided.stopped_by = _stopped_by(guided, budget)
    return guided


def _stopped_by(guided: GuidedRun, budget: Budget | None) -> str:
    """What ended a guided run, in the terms of :attr:`decomp_gym.agents.ppo.PpoResult.stopped_by`."""
    if guided.interrupted:
        return "interrupted"
    if guided.planner.complete:
        return "exhausted"
    if guided.run.spent() and budget is not None:
        return "evals" if budget.evals is not None and guided.run.unique >= budget.evals else "seconds"
    return "timesteps"
