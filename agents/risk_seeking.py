"""Risk-seeking policy gradient for PPO: learn only from the best episodes of each rollout.

A search for the best tree is judged by the best tree it finds, not by the mean return of its
episodes; plain PPO maximises the mean and settles on a policy whose typical tree is good. The
risk-seeking policy gradient (Petersen et al., "Deep symbolic regression", ICLR 2021) maximises the
mean of the top ``fraction`` of returns instead: in each rollout only the complete episodes whose
return ``G`` is at least the ``1 - fraction`` quantile ``q`` of the rollout's returns are pushed up,
each of their steps with advantage ``G - q``; every other step gets advantage 0 (it still counts
for the entropy bonus and the value loss). The env and its potential-based return are unchanged:
``G`` is ``score(F)`` of the episode's final tree.

An optional exploration bonus (``PpoSettings.novelty``) is added to the returns for this ranking only:
an episode counts as better by the bonus for every tree it scored that had never been scored before, so on
a plateau, where most elite episodes end in one tree and tie at ``q``, the episodes that try new trees
near it are the ones pushed up (a count-based exploration bonus that pays only for a count of zero).

:func:`elite_advantages` computes these advantages from SB3's rollout-buffer arrays (pure numpy);
:func:`risk_seeking_class` makes the MaskablePPO subclass that uses them (``PpoSettings.elite``).
"""

from __future__ import annotations

import numpy as np

__all__ = ["elite_advantages", "episode_returns", "risk_seeking_class"]


def episode_returns(rewards: np.ndarray, episode_starts: np.ndarray, last_dones: np.ndarray) -> list[tuple]:
    """The complete episodes of a rollout: ``(env, first step, end step, return)`` each.

    Parameters
    ----------
    rewards, episode_starts : ndarray, shape (steps, envs)
        SB3's rollout-buffer arrays (``episode_starts[t, e]`` is 1 when step ``t`` of env ``e`` begins
        an episode).
    last_dones : ndarray, shape (envs,)
        Whether the rollout's last step of each env ended its episode.

    An episode is complete when the rollout holds its first and its last step; the one running into
    the rollout from before and the one still running at its end are left out.
    """
    rewards, starts = np.asarray(rewards, dtype=float), np.asarray(episode_starts, dtype=bool)
    steps, envs = rewards.shape
    out = []
    for env in range(envs):
        begins = [int(t) for t in np.flatnonzero(starts[:, env])]
        for k, first in enumerate(begins):
            end = begins[k + 1] if k + 1 < len(begins) else steps
            if end == steps and not bool(last_dones[env]):
                continue
            out.append((env, first, end, float(rewards[first:end, env].sum())))
    return out


def elite_advantages(
    rewards: np.ndarray,
    episode_starts: np.ndarray,
    last_dones: np.ndarray,
    fraction: float,
    bonus: np.ndarray | None = None,
) -> np.ndarray:
    """Risk-seeking advantages: ``(G - q) / std(G)`` on every step of an episode with ``G >= q``, else 0.

    ``q`` is the ``1 - fraction`` quantile of the returns ``G`` of the rollout's complete episodes
    (:func:`episode_returns`) and ``std(G)`` their spread (1 when they are all equal), so the scale does
    not depend on the system's range of ``F``.

    ``bonus`` (same shape as ``rewards``, optional) is added to the rewards for this ranking only: an
    episode's ``G`` becomes its return plus the sum of its steps' bonuses (``PpoSettings.novelty`` puts one
    on every step that scored a tree never scored before). The env's return is unchanged.

    Returns
    -------
    ndarray, shape (steps, envs), float32
        All zero when the rollout holds no complete episode.
    """
    if not 0 < fraction <= 1:
        raise ValueError(f"fraction must be in (0, 1], got {fraction!r}")
    if bonus is not None:
        rewards = np.asarray(rewards, dtype=float) + np.asarray(bonus, dtype=float)
    episodes = episode_returns(rewards, episode_starts, last_dones)
    out = np.zeros(np.shape(rewards), dtype=np.float32)
    if not episodes:
        return out
    returns = np.array([g for *_, g in episodes])
    q = float(np.quantile(returns, 1 - fraction))
    spread = float(returns.std()) or 1.0
    for env, first, end, g in episodes:
        if g >= q:
            out[first:end, env] = (g - q) / spread
    return out


def risk_seeking_class(MaskablePPO):
    """A subclass of ``MaskablePPO`` whose update uses :func:`elite_advantages` with ``elite`` (a fraction).

    Built on demand so that this module imports without torch. ``normalize_advantage`` should be off:
    the advantages are already scaled, and centring them would push down the steps set to 0.
    """

    class RiskSeekingMaskablePPO(MaskablePPO):
        elite: float = 0.1
        novelty: float = 0.0
        novel_steps = None  # a callable giving the rollout's (steps, envs) flags of steps that scored a new tree

        def train(self) -> None:
            buffer = self.rollout_buffer
            dones = self._last_episode_starts
            bonus = None
            if self.novelty and self.novel_steps is not None:
                bonus = self.novelty * np.asarray(self.novel_steps(), dtype=float)
            advantages = elite_advantages(buffer.rewards, buffer.episode_starts, dones, self.elite, bonus)
            buffer.advantages[...] = advantages
            super().train()

    return RiskSeekingMaskablePPO
