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

from decomp_gym._validate import check_int
from decomp_gym.estimate import Estimate, Evaluator, combine
from decomp_gym.node_table import NodeFeatures, table_width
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
from decomp_gym.splitting_factored import EMPTY, PHASES, Partial, advance, choice_mask, factored_size, skip_forced
from decomp_gym.systems import ControlProblem, get_system
from decomp_gym.tree import InputTree, parse_tree

__all__ = [
    "ACTIONS",
    "OBSERVATIONS",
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

ACTIONS = ("flat", "factored")
"""The action options of :class:`DecompositionEnv`."""
OBSERVATIONS = ("keys", "table")
"""The observation options of :class:`DecompositionEnv`."""


class DecompositionEnv(gym.Env):
    """Decompose a control problem top-down, one split at a time (docs/spec.md section 1 and 5).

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

    ``action="flat"`` (the default): ``Discrete((2**m - 2) * 2**n * 3 + 1)``, one index per split; see
    :mod:`decomp_gym.splitting` for the encoding. The last index is stop.

    ``action="factored"``: ``Discrete(max(m + 1, 2**m, 2**n, 3))`` (cart-pole 16, biped 64,
    manipulator 256, quadcopter 1,024). A split is made in sub-steps, each masked exactly given the
    choices before it (:mod:`decomp_gym.splitting_factored`): the leaf (by its smallest input; choice
    ``m`` is stop), then group A's input bitmask, then the bitmask of the leaf's own states that go to A,
    then the arrangement (0 decoupled, 1 A under B, 2 B under A). Forced choices (one legal option) are
    taken by the env, so every step asks a real question. Every legal split is reachable by exactly one
    sequence of legal choices, and no legal choice is a dead end.

    Either way :meth:`action_masks` (True = legal) is what ``sb3_contrib.MaskablePPO`` reads; it is never
    all False (at a tree without splits only stop is legal). ``info["action_mask"]`` holds the same mask
    after every ``reset`` and ``step``.

    ## Observation space

    ``observation="keys"`` (the default), a ``Dict``:

    - ``"C"``: ``MultiBinary((m, m))``, the key matrix ``C`` of appendix B (coupling and parent links);
    - ``"S"``: ``MultiBinary((m, n))``, the key matrix ``S`` (the own states of each input's node);
    - ``"leaf"``: ``MultiBinary(m)``, 1 where the input's node is a leaf;
    - ``"fitness"``: ``Box(0, 1, (2,), float32)``, ``[score(F_err), score(F_comp)]`` of the current tree
      with :func:`score`. For the undecomposed tree these are ``F_err = 1 - exp(-eps)`` (the numerical
      floor of an exact tree) and ``F_comp = 1``;
    - with ``action="factored"`` also ``"choice"``: ``MultiBinary(4 + 2 m + n)``, the sub-step (one-hot
      over leaf, inputs, states, arrangement), the chosen leaf (one-hot by its smallest input), the
      chosen input bitmask and the chosen state bitmask.

    ``observation="table"``, a ``Dict`` that carries the tree's structure:

    - ``"nodes"``: ``Box(0, 1, (m * W,), float32)``, the node table of
      :class:`decomp_gym.node_table.NodeFeatures` row-major (``obs["nodes"].reshape(m, W)``, with
      ``W = node_table.table_width(n, m)``; 1-D because SB3 wants vectors): row ``j`` is the node whose
      smallest input is ``j``
      (zero rows where no node starts), with its inputs, own and sub-tree states, parent (one-hot row),
      depth (one-hot), leaf and splittable flags, and two cheap LQR sub-scores from the joint solution
      alone: the node's compute share (log-scaled like :func:`score`) and the share of the joint LQR
      gain of its inputs that acts on states its sub-tree does not hold;
    - ``"globals"``: ``Box(0, 1, (3,), float32)``, ``score`` of the tree's ``F_err``, ``F_comp`` and ``F``
      (the Evaluator's), followed with ``action="factored"`` by the ``4 + 2 m + n`` sub-step entries above.

    :class:`decomp_gym.agents.table_policy.NodeTableExtractor` is an SB3 features extractor for it
    (a shared MLP per row, the rows' codes concatenated with the globals); ``train_ppo`` uses it
    when ``observation="table"``.

    ## Reward

    With ``score(F) = clip(-log10(F) / 25, 0, 1)`` and ``score(undecomposed) = 0`` (potential-based):

    - a split from tree ``T`` to ``T'`` pays ``score(F(T')) - score(F(T))`` (with ``action="factored"``:
      the sub-step that completes the split; the other sub-steps pay 0);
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
    - Truncated: after ``max_steps`` steps (default ``4 m`` flat, ``4 (4 (m - 1) + 1)`` factored), which only
      illegal actions can reach.

    An illegal action (``check_env`` sends random ones) is a no-op with a penalty and
    ``info["invalid_action"] = True``: it neither raises nor changes the state.

    ## Info

    ``tree`` (paper notation), ``fitness`` (``F`` of the current tree; ``None`` for the undecomposed),
    ``f_err``, ``f_comp``, ``num_groups``, ``is_decomposition``, ``invalid_action``, ``evaluations``
    (the Evaluator's unique count), ``action_mask``, ``scored`` (this step completed a split and so looked
    a tree up in the Evaluator), ``phase`` (the next sub-step's name in
    :data:`~decomp_gym.splitting_factored.PHASES`; always ``"leaf"`` with ``action="flat"``).

    ## Arguments

    ```python
    import gymnasium as gym
    import decomp_gym.envs

    decomp_gym.envs.register_envs()
    env = gym.make("PolicyDecomp-Decompose-Biped-v0")
    env = gym.make("PolicyDecomp-Decompose-v0", system="manipulator3", evaluator=my_evaluator)
    env = gym.make("PolicyDecomp-Decompose-Quadcopter-v0", action="factored", observation="table")
    ```

    - ``system``: a :class:`~decomp_gym.systems.ControlProblem` or a registered name (default:
      ``evaluator.system``).
    - ``evaluator``: the shared :class:`~decomp_gym.estimate.Evaluator` (default: a new one).
    - ``invalid_penalty``: the penalty of an illegal action (default 1.0, more than any return).
    - ``max_steps``: the truncation length (default ``4 m`` flat, ``4 (4 (m - 1) + 1)`` factored).
    - ``action``: ``"flat"`` (default) or ``"factored"`` (see Action space).
    - ``observation``: ``"keys"`` (default) or ``"table"`` (see Observation space).
    - ``render_mode``: ``None``, ``"ansi"`` (the tree in the paper's notation, with ``F``) or
      ``"rgb_array"`` (the current tree drawn as ``decomp-gym show`` draws it, an RGB image of
      ``height x width``, about 50-150 ms a frame). ``rgb_array`` is also what SB3's ``make_vec_env``
      asks for.
    - ``width``, ``height``: size of the ``rgb_array`` frames in pixels (default 640 x 480).

    ## As a benchmark

    docs/mdp.md gives the protocol (these ids, a budget of unique evaluations read from
    ``info["evaluations"]``, the score ``F_opt / F_best`` against the certified optima of
    :mod:`decomp_gym.optima`, 5 seeds) and ``benchmarks/mdp_leaderboard.py`` runs it for any agent.

    ## Version history

    - v0: initial version; ``action`` and ``observation`` options added (defaults unchanged).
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
        action: str = "flat",
        observation: str = "keys",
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
        if evaluator.system is not system and (evaluator.system.name, evaluator.system.n, evaluator.system.m) != (
            system.name,
            system.n,
            system.m,
        ):
            raise ValueError(f"evaluator scores system {evaluator.system.name!r}, not {system.name!r}")
        if not (isinstance(invalid_penalty, (int, float)) and math.isfinite(invalid_penalty) and invalid_penalty >= 0):
            raise ValueError(f"invalid_penalty must be a finite number >= 0, got {invalid_penalty!r}")
        if action not in ACTIONS:
            raise ValueError(f"action must be one of {list(ACTIONS)}, got {action!r}")
        if observation not in OBSERVATIONS:
            raise ValueError(f"observation must be one of {list(OBSERVATIONS)}, got {observation!r}")
        n, m = _check_sizes(system.n, system.m)
        longest = m if action == "flat" else 4 * (m - 1) + 1  # the longest episode of legal actions
        max_steps = 4 * longest if max_steps is None else max_steps
        check_int(
            "max_steps",
            max_steps,
            minimum=longest,
            rule=f"an integer >= {longest} (an episode of {action} actions can take {longest} steps)",
        )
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
        self.action, self.observation = action, observation
        self._factored = action == "factored"
        self.action_space = spaces.Discrete(factored_size(n, m) if self._factored else num_actions(n, m))
        choice = 4 + 2 * m + n if self._factored else 0
        if observation == "keys":
            obs_spaces = {
                "C": spaces.MultiBinary((m, m)),
                "S": spaces.MultiBinary((m, n)),
                "leaf": spaces.MultiBinary(m),
                "fitness": spaces.Box(0.0, 1.0, (2,), np.float32),
            }
            if choice:
                obs_spaces["choice"] = spaces.MultiBinary(choice)
        else:
            self._features = NodeFeatures(system, evaluator.ref)
            width = m * table_width(n, m)
            obs_spaces = {
                "nodes": spaces.Box(0.0, 1.0, (width,), np.float32),
                "globals": spaces.Box(0.0, 1.0, (3 + choice,), np.float32),
            }
        self.observation_space = spaces.Dict(obs_spaces)
        self._partial = EMPTY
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

    @property
    def partial(self) -> Partial:
        """The sub-step choices made towards the next split (``action="factored"``; always empty when flat)."""
        return self._partial

    def _set_tree(self, tree: InputTree) -> None:
        self._tree = tree
        self._estimate = self.evaluator(tree) if tree.is_decomposition else None
        self._potential = potential(tree, self.evaluator)
        if self._factored:
            start = skip_forced(tree, EMPTY)
            assert isinstance(start, Partial), "a split needs a real choice of the leaf's states"  # a leaf owns a state
            self._set_partial(start)
        else:
            self._mask = action_mask(tree)

    def _set_partial(self, partial: Partial) -> None:
        self._partial = partial
        self._mask = choice_mask(self._tree, partial)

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
            raise ValueError(
                f"options['tree'] is for n={start.n}, m={start.m}, not this system's n={self.n}, m={self.m}"
            )
        self._set_tree(start)
        self._steps = 0
        return self._obs(), self._info(invalid=False, scored=False)

    def step(self, action):
        self._steps += 1
        legal, index = False, -1
        try:
            index = _check_index(action, self.action_space.n)
            legal = bool(self._mask[index])
        except ValueError:
            pass
        terminated, scored, reward = False, False, 0.0
        if not legal:
            reward = -self.invalid_penalty
        else:
            move = advance(self._tree, self._partial, index) if self._factored else index
            if isinstance(move, Partial):
                self._set_partial(move)
            else:
                after, reward, terminated = transition(self._tree, move, self.evaluator)
                if after is not self._tree:
                    scored = True
                    self._set_tree(after)
        truncated = not terminated and self._steps >= self.max_steps
        return self._obs(), float(reward), terminated, truncated, self._info(invalid=not legal, scored=scored)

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

    def _choice(self) -> np.ndarray:
        """Sub-step one-hot, chosen leaf one-hot, chosen input bits, chosen state bits."""
        n, m, p = self.n, self.m, self._partial
        out = np.zeros(4 + 2 * m + n, dtype=np.int8)
        out[p.phase] = 1
        if p.leaf >= 0:
            out[4 + p.leaf] = 1
        if p.a_mask >= 0:
            out[4 + m : 4 + 2 * m] = (p.a_mask >> np.arange(m)) & 1
        if p.s_mask >= 0:
            out[4 + 2 * m :] = (p.s_mask >> np.arange(n)) & 1
        return out

    def _obs(self) -> dict[str, np.ndarray]:
        est = self._estimate or self._start_estimate
        if self.observation == "table":
            fitness = [score(est.f_err), score(est.f_comp), score(est.fitness) if self._estimate else 0.0]
            extra = self._choice() if self._factored else np.zeros(0)
            table = self._features.table(self._tree).reshape(-1)
            return {"nodes": table, "globals": np.concatenate([fitness, extra]).astype(np.float32)}
        C, S = self._tree.key_matrices()
        leaf = np.array([self._tree.node_of_input(j).is_leaf for j in range(self.m)], dtype=np.int8)
        obs = {
            "C": C.astype(np.int8),
            "S": S.astype(np.int8),
            "leaf": leaf,
            "fitness": np.array([score(est.f_err), score(est.f_comp)], dtype=np.float32),
        }
        if self._factored:
            obs["choice"] = self._choice()
        return obs

    def _info(self, invalid: bool, scored: bool) -> dict[str, Any]:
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
            "scored": scored,
            "phase": PHASES[self._partial.phase],
        }
