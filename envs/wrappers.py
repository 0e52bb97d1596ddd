"""Reward shaping for learning on the control envs, stated apart from the env's own reward.

The env's reward is the spec's stage cost (docs/spec.md section 4), and success (docs/spec.md section 6) is a
threshold on the final state: within the goal tolerance in every state. A quadratic cost hardly pays for the
last part of the way: its slope vanishes at the goal, so a hover that sits a tolerance away in height or yaw,
or drifts at a tolerance's speed, returns nearly what the LQR does. :class:`ToleranceBonus` pays a bonus for
every state inside its tolerance, the share of the criterion the learner meets on that step, so that closing
the last offset pays. It changes what the learner optimises: report returns in the env's own reward
(``info["env_reward"]``, or an unwrapped evaluation env) and success by the env's criterion.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from decomp_gym._validate import check_number
from decomp_gym.closedloop import goal_tolerance

__all__ = ["ToleranceBonus"]


class ToleranceBonus(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Add a bonus to a control env's reward for each state inside its goal tolerance, and for all of them.

    On a step that does not terminate, the reward becomes ``r + frame_skip * (bonus * k / n + all_states [k = n])``,
    with ``r`` the env's reward, ``k`` the number of the ``n`` states ``x_i`` after the step with
    ``|x_i - goal_i| <= tol_i``, and ``tol`` the system's goal tolerance (the success criterion's,
    :func:`decomp_gym.closedloop.goal_tolerance`). ``bonus`` is shared out over the states, so each one brought
    inside pays on its own; ``all_states`` pays only when every state is inside, the success criterion
    itself. Both are in the env's reward units per physics step (a physics step from a typical start pays
    about -1), so the bonus per second is the same at every control period. A terminating step gets no
    bonus, so leaving never pays more than it does unwrapped.

    Parameters
    ----------
    env : gymnasium.Env
        A control env (its ``unwrapped`` has ``problem``, ``frame_skip`` and ``state()``).
    bonus : float
        The bonus per physics step with every state inside its tolerance, a share ``1 / n`` for each state
        inside; positive and finite.
    all_states : float
        The further bonus per physics step with every state inside; finite, 0 (no such bonus) or more.
    tolerance : dict or array, optional
        Overrides of the goal tolerance, as ``goal_tolerance(problem, tolerance)`` takes them.

    Notes
    -----
    ``info["env_reward"]`` carries the env's own reward and ``info["tolerance_bonus"]`` the bonus added;
    ``info["in_tolerance"]`` says whether every state is inside (the success criterion, were the episode
    to end there).

    Raises
    ------
    ValueError
        If ``bonus`` is not a positive finite number, ``all_states`` is negative or not finite, or
        ``tolerance`` is invalid.
    TypeError
        If ``env`` is not a control env.
    """

    def __init__(self, env: gym.Env, bonus: float = 0.1, *, all_states: float = 0.0, tolerance=None) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, bonus=bonus, all_states=all_states, tolerance=tolerance)
        gym.Wrapper.__init__(self, env)
        base = env.unwrapped
        if not all(hasattr(base, name) for name in ("problem", "frame_skip", "state")):
            raise TypeError(f"ToleranceBonus wraps a decomp_gym control env, got {type(base).__name__}")
        self.bonus = check_number("bonus", bonus, minimum=0.0, open_minimum=True)
        self.all_states = check_number("all_states", all_states, minimum=0.0)
        problem = base.problem
        self.tolerance = goal_tolerance(problem, tolerance)
        self._goal = np.asarray(problem.goal, dtype=np.float64)
        self._per_state = self.bonus * int(base.frame_skip) / problem.n
        self._all = self.all_states * int(base.frame_skip)

    def step(self, action):
        """Step the env and add the bonus (see the class docstring)."""
        obs, reward, terminated, truncated, info = self.env.step(action)
        inside = np.abs(self.env.unwrapped.state() - self._goal) <= self.tolerance
        every = bool(inside.all())
        extra = 0.0 if terminated else self._per_state * int(np.count_nonzero(inside)) + self._all * every
        info = {**info, "env_reward": reward, "tolerance_bonus": extra, "in_tolerance": every}
        return obs, reward + extra, terminated, truncated, info
