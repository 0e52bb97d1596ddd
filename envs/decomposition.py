"""The splitting MDP as a Gymnasium env (``PolicyDecomp-Decompose-*-v0``).

:class:`DecompositionEnv` wraps the pure transition functions of :mod:`decomp_gym.splitting` (the
action encoding, legal actions and masks, the potential-based reward); see that module for the
encoding. The names below are re-exported from it for compatibility.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from decomp_gym.estimate import Estimate, Evaluator, combine
from decomp_gym.splitting import (
    SCORE_DECADES,
    STOP,
    ActionCode,
    Stop,
    _check_index,
    _check_sizes,
    action_mask,
    decode_action,
    decode_index,
    encode_split,
    is_terminal,
    legal_actions,
    legal_splits,
    next_tree,
    num_actions,
    potential,
    score,
    stop_index,
    transition,
)
from decomp_gym.systems import ControlProblem, get_system
from decomp_gym.tree import InputTree, parse_tree

__all__ = [
    "STOP",
    "SCORE_DECADES",
    "ActionCode",
    "DecompositionEnv",
    "Stop",
    "action_mask",
    "decode_action",
    "decode_index",
    "encode_split",
    "is_terminal",
    "legal_actions",
    "legal_splits",
    "next_tree",
    "num_actions",
    "potential",
    "score",
    "stop_index",
    "transition",
]


# ---- the env -----------------------------------------------------------------------------------


class DecompositionEnv(gym.Env):
    """Decompose a control problem top-down, one split at a time (SPEC section 1 and 5).

    ## Description

    The state is an input-tree of the system. An episode starts at the undecomposed system (all
    inputs and states in one node). Each step splits one leaf that holds two inputs or more into two
    groups A and B, shares the leaf's own states between them, and arranges them decoupled (both in
    the leaf's place), A under B, or B under A. These are exactly MCTS's children of a tree
    (:func:`decomp_gym.splitting.splits`). The agent may stop at any decomposition; the episode also ends
    when no split is left, so an episode has at most ``m - 1`` splits.

    Every tree reached is scored by a shared :class:`~decomp_gym.estimate.Evaluator` (its fitness
    cache: a tree is never scored twice, across episodes and across envs that share it). The
    undecomposed tree is never sent to the Evaluator: it is not a decomposition.

    ## Action space

    ``Discrete((2**m - 2) * 2**n * 3 + 1)``; see this module's docstring for the encoding. The last
    index is stop. :meth:`action_masks` (True = legal) is what ``sb3_contrib.MaskablePPO`` reads;
    it is never all False (at a tree without splits only stop is legal). ``info["action_mask"]``
    holds the same mask after every ``reset`` and ``step``.

    ## Observation space

    ``Dict``:

    - ``"C"``: ``MultiBinary((m, m))``, the key matrix ``C`` of appendix B (coupling and parent links);
    - ``"S"``: ``MultiBinary((m, n))``, the key matrix ``S`` (the own states of each input's node);
    - ``"leaf"``: ``MultiBinary(m)``, 1 where the input's node is a leaf;
    - ``"fitness"``: ``Box(0, 1, (2,), float32)``, ``[score(F_err), score(F_comp)]`` of the current tree
      with :func:`score`. For the undecomposed tree these are ``F_err = 1 - exp(-eps)`` (the numerical
      floor of an exact tree) and ``F_comp = 1``.

    ## Reward

    With ``score(F) = clip(-log10(F) / 25, 0, 1)`` and ``score(undecomposed) = 0`` (potential-based):

    - a split from tree ``T`` to ``T'`` pays ``score(F(T')) - score(F(T))``;
    - stop pays 0;
    - an illegal action pays ``-invalid_penalty`` and changes nothing.

    An episode of legal actions therefore returns ``score(F(final tree))``, which ranks the final
    decompositions in the order of ``F`` (lower ``F``, higher return; unstable trees, ``F = 1``, return 0).

    ## Starting state

    The undecomposed system, or ``options["tree"]`` (an :class:`~decomp_gym.tree.InputTree`, its
    JSON or its notation). From a given tree the potential starts at its score, so the return is
    ``score(final) - score(start)``. The env has no randomness: the same actions give the same
    episode, whatever the seed.

    ## Episode end

    - Terminated: after stop, or when the new tree has no split left.
    - Truncated: after ``max_steps`` steps (default ``4 m``), which only illegal actions can reach.

    An illegal action (``check_env`` sends random ones) is a no-op with a penalty and
    ``info["invalid_action"] = True``: it neither raises nor changes the state.

    ## Info

    ``tree`` (paper notation), ``fitness`` (``F`` of the current tree; ``None`` for the undecomposed),
    ``f_err``, ``f_comp``, ``num_groups``, ``is_decomposition``, ``invalid_action``, ``evaluations``
    (the Evaluator's unique count), ``action_mask``.

    ## Arguments

    ```python
    import gymnasium as gym
    import decomp_gym.envs

    decomp_gym.envs.register_envs()
    env = gym.make("PolicyDecomp-Decompose-Biped-v0")
    env = gym.make("PolicyDecomp-Decompose-v0", system="manipulator3", evaluator=my_evaluator)
    ```

    - ``system``: a :class:`~decomp_gym.systems.ControlProblem` or a registered name (default:
      ``evaluator.system``).
    - ``evaluator``: the shared :class:`~decomp_gym.estimate.Evaluator` (default: a new one).
    - ``invalid_penalty``: the penalty of an illegal action (default 1.0, more than any return).
    - ``max_steps``: the truncation length (default ``4 m``).
    - ``render_mode``: ``None``, ``"ansi"`` (the tree in the paper's notation, with ``F``) or
      ``"rgb_array"`` (the current tree drawn as ``decomp-gym show`` draws it, an RGB image of
      ``height x width``, about 50-150 ms a frame). ``rgb_array`` is also what SB3's ``make_vec_env``
      asks for.
    - ``width``, ``height``: size of the ``rgb_array`` frames in pixels (default 640 x 480).

    ## Version history

    - v0: initial version.
    """

    metadata = {"render_modes": ["ansi", "rgb_array"], "render_fps": 1}

    def __init__(
        self,
        system: ControlProblem | str | None = None,
        *,
        evaluator: Evaluator | None = None,
        invalid_penalty: float = 1.0,
        max_steps: int | None = None,
        render_mode: str | None = None,
        width: int = 640,
        height: int = 480,
    ) -> None:
        if system is None and evaluator is None:
            raise TypeError("DecompositionEnv needs system= (a ControlProblem or a registered name) or evaluator=")
        if isinstance(system, str):
            system = get_system(system)
        if system is None:
            system = evaluator.system
        if not isinstance(system, ControlProblem):
            raise TypeError(f"system must be a ControlProblem or a registered name, got {type(system).__name__}")
        if evaluator is None:
            evaluator = Evaluator(system)
        if not isinstance(evaluator, Evaluator):
            raise TypeError(f"evaluator must be an Evaluator, got {type(evaluator).__name__}")
        if evaluator.system is not system and (evaluator.system.name, evaluator.system.n, evaluator.system.m) != (system.name, system.n, system.m):
            raise ValueError(f"evaluator scores system {evaluator.system.name!r}, not {system.name!r}")
        if not (isinstance(invalid_penalty, (int, float)) and math.isfinite(invalid_penalty) and invalid_penalty >= 0):
            raise ValueError(f"invalid_penalty must be a finite number >= 0, got {invalid_penalty!r}")
        n, m = _check_sizes(system.n, system.m)
        max_steps = 4 * m if max_steps is None else max_steps
        if isinstance(max_steps, bool) or not isinstance(max_steps, (int, np.integer)) or max_steps < m:
            raise ValueError(f"max_steps must be an integer >= m = {m} (an episode can take m steps), got {max_steps!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.system = system
        self.evaluator = evaluator
        self.invalid_penalty = float(invalid_penalty)
        self.max_steps = int(max_steps)
        self.render_mode = render_mode
        for name, value in (("width", width), ("height", height)):
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 16:
                raise ValueError(f"{name} must be an integer >= 16 pixels, got {value!r}")
        self.width, self.height = int(width), int(height)
        self.n, self.m = n, m
        self.action_space = spaces.Discrete(num_actions(n, m))
        self.observation_space = spaces.Dict(
            {
                "C": spaces.MultiBinary((m, m)),
                "S": spaces.MultiBinary((m, n)),
                "leaf": spaces.MultiBinary(m),
                "fitness": spaces.Box(0.0, 1.0, (2,), np.float32),
            }
        )
        self._undecomposed = InputTree.undecomposed(n, m)
        self._start_estimate = combine(0.0, 1.0, evaluator.ref.eps)
        self._set_tree(self._undecomposed)
        self._steps = 0

    # -- state --

    @property
    def tree(self) -> InputTree:
        """The current input-tree."""
        return self._tree

    @property
    def estimate(self) -> Estimate | None:
        """The current tree's :class:`~decomp_gym.estimate.Estimate` (``None`` for the undecomposed)."""
        return self._estimate

    def _set_tree(self, tree: InputTree) -> None:
        self._tree = tree
        self._estimate = self.evaluator(tree) if tree.is_decomposition else None
        self._potential = potential(tree, self.evaluator)
        self._mask = action_mask(tree)

    def action_masks(self) -> np.ndarray:
        """The legal actions of the current tree (True = legal); never all False."""
        return self._mask.copy()

    # -- gymnasium API --

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        options = options or {}
        unknown = set(options) - {"tree"}
        if unknown:
            raise ValueError(f"unknown reset options {sorted(unknown)}; allowed: tree")
        start = options.get("tree")
        if start is None:
            start = self._undecomposed
        elif not isinstance(start, InputTree):
            start = parse_tree(start, self.system)
        if (start.n, start.m) != (self.n, self.m):
            raise ValueError(f"options['tree'] is for n={start.n}, m={start.m}, not this system's n={self.n}, m={self.m}")
        self._set_tree(start)
        self._steps = 0
        return self._obs(), self._info(invalid=False)

    def step(self, action):
        self._steps += 1
        legal, index = False, -1
        try:
            index = _check_index(action, self.action_space.n)
            legal = bool(self._mask[index])
        except ValueError:
            pass
        terminated = False
        if not legal:
            reward = -self.invalid_penalty
        else:
            after, reward, terminated = transition(self._tree, index, self.evaluator)
            if after is not self._tree:
                self._set_tree(after)
        truncated = not terminated and self._steps >= self.max_steps
        return self._obs(), float(reward), terminated, truncated, self._info(invalid=not legal)

    def render(self) -> str | np.ndarray | None:
        """The current tree: its notation and ``F`` (``"ansi"``), or its drawing (``"rgb_array"``)."""
        fitness = "-" if self._estimate is None else f"{self._estimate.fitness:.3e}"
        if self.render_mode == "ansi":
            return f"{self._tree.notation(self.system)}  F={fitness}\n"
        if self.render_mode == "rgb_array":
            from decomp_gym.plots import tree_image

            title = f"{self._tree.notation(self.system)}   F = {fitness}"
            return tree_image(self.system, self._tree, self.width, self.height, title)
        gym.logger.warn("render() was called without a render mode; use render_mode 'ansi' or 'rgb_array'")
        return None

    # -- helpers --

    def _obs(self) -> dict[str, np.ndarray]:
        C, S = self._tree.key_matrices()
        leaf = np.array([self._tree.node_of_input(j).is_leaf for j in range(self.m)], dtype=np.int8)
        est = self._estimate or self._start_estimate
        return {
            "C": C.astype(np.int8),
            "S": S.astype(np.int8),
            "leaf": leaf,
            "fitness": np.array([score(est.f_err), score(est.f_comp)], dtype=np.float32),
        }

    def _info(self, invalid: bool) -> dict[str, Any]:
        est = self._estimate
        return {
            "tree": self._tree.notation(self.system),
            "fitness": None if est is None else est.fitness,
            "f_err": None if est is None else est.f_err,
            "f_comp": None if est is None else est.f_comp,
            "num_groups": self._tree.num_groups,
            "is_decomposition": self._tree.is_decomposition,
            "invalid_action": invalid,
            "evaluations": self.evaluator.unique,
            "action_mask": self._mask.copy(),
        }
