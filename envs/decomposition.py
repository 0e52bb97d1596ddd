"""The top-down splitting MDP over input-trees (``PolicyDecomp-Decompose-*-v0``).

An episode starts at the undecomposed system; each action splits one leaf in two (SPEC section 1,
"MCTS children") or stops. The transition functions are public and pure, so that planners (MCTS)
use them without an env:

- :func:`num_actions`, :func:`stop_index`: the size of the action space and the stop action;
- :func:`encode_split` / :func:`decode_action`: a :class:`~decomp_gym.moves.Split` on a tree <-> an index;
- :func:`decode_index`: the fields of an index, without a tree;
- :func:`legal_splits`, :func:`legal_actions`, :func:`action_mask`: the valid actions of a tree;
- :func:`next_tree`: the tree an action leads to; :func:`is_terminal`: no split is left;
- :func:`score`, :func:`potential`: the log-scaled fitness that the reward is built on;
- :func:`transition`: one step, ``(next tree, reward, terminated)``, through an Evaluator.

Action encoding
---------------
For a system with ``n`` states and ``m`` inputs, an action index is::

    index = ((a_mask - 1) * 2**n + s_mask) * 3 + arrangement,   a_mask in 1 .. 2**m - 2

and ``stop_index(n, m) = (2**m - 2) * 2**n * 3`` is the last index, so the space is
``Discrete((2**m - 2) * 2**n * 3 + 1)`` (cart-pole 97, biped 2,689, manipulator 10,753, quadcopter 43,009).

- ``a_mask``: bit ``j`` set when input ``j`` is in group A. The inputs partition the system's inputs, so A
  names the leaf that is split: the node holding A's inputs.
- ``s_mask``: bit ``i`` set when state ``i`` goes to A. The leaf's other own states go to B.
- ``arrangement``: the index into :data:`~decomp_gym.moves.ARRANGEMENTS`: 0 decoupled, 1 A under B,
  2 B under A.

A split index is legal when A is a non-empty proper subset of the inputs of one leaf, **A holds the
leaf's smallest input** (so each unordered split {A, B} has exactly one index; its mirror with A and
B exchanged is illegal), ``s_mask`` is a subset of that leaf's own states, and the result is valid
(every leaf owns a state). The legal split indices of a tree are in one-to-one correspondence with
:func:`decomp_gym.moves.split_actions` and so with its children :func:`decomp_gym.moves.splits`.
The stop index is legal once the tree is a decomposition (two groups or more).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Final

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from decomp_gym.estimate import Estimate, Evaluator, combine
from decomp_gym.moves import ARRANGEMENTS, Split, apply_split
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

#: ``score`` maps ``F`` in ``[10**-SCORE_DECADES, 1]`` linearly in ``log10 F`` onto ``[1, 0]``.
SCORE_DECADES: Final = 25.0


@dataclass(frozen=True)
class Stop:
    """The stop action: end the episode at the current decomposition."""

    def __repr__(self) -> str:
        return "STOP"


STOP: Final = Stop()
"""The one :class:`Stop` value."""


@dataclass(frozen=True)
class ActionCode:
    """The fields of a split index, independent of any tree.

    Attributes
    ----------
    group_a : tuple of int
        The inputs of group A (``a_mask``), sorted.
    states_a : tuple of int
        The states that go to A (``s_mask``), sorted.
    arrangement : str
        One of :data:`~decomp_gym.moves.ARRANGEMENTS`.
    """

    group_a: tuple[int, ...]
    states_a: tuple[int, ...]
    arrangement: str


# ---- sizes -------------------------------------------------------------------------------------


def _check_sizes(n: int, m: int) -> tuple[int, int]:
    if isinstance(n, bool) or isinstance(m, bool) or int(n) != n or int(m) != m or n < 1 or m < 2:
        raise ValueError(f"the splitting MDP needs n >= 1 states and m >= 2 inputs, got n={n!r}, m={m!r}")
    return int(n), int(m)


def num_actions(n: int, m: int) -> int:
    """The size of the action space: ``(2**m - 2) * 2**n * 3 + 1`` (the last index is stop)."""
    n, m = _check_sizes(n, m)
    return (2**m - 2) * 2**n * 3 + 1


def stop_index(n: int, m: int) -> int:
    """The index of the stop action, ``num_actions(n, m) - 1``."""
    return num_actions(n, m) - 1


def _index_dtype(n: int, m: int) -> type:
    return np.uint16 if num_actions(n, m) <= 2**16 else np.int64


# ---- encoding ----------------------------------------------------------------------------------


def _mask(items) -> int:
    out = 0
    for i in items:
        out |= 1 << int(i)
    return out


def _bits(mask: int) -> tuple[int, ...]:
    return tuple(i for i in range(mask.bit_length()) if mask >> i & 1)


def encode_split(tree: InputTree, split: Split) -> int:
    """The action index of ``split`` on ``tree`` (see the module docstring).

    A split whose group A lacks the leaf's smallest input is first mirrored (A and B exchanged, the
    leaf's own states complemented, ``a_under_b`` and ``b_under_a`` swapped), which gives the same tree.

    Raises
    ------
    TypeError
        If ``split`` is not a :class:`~decomp_gym.moves.Split`.
    ValueError
        If the split does not fit ``tree`` (no such leaf, A or its states outside it); a split that fits
        but leaves a leaf without a state still gets its (illegal) index.
    """
    if not isinstance(tree, InputTree):
        raise TypeError(f"tree must be an InputTree, got {type(tree).__name__}")
    if not isinstance(split, Split):
        raise TypeError(f"split must be a Split, got {type(split).__name__}")
    n, m = _check_sizes(tree.n, tree.m)
    leaf = _leaf_with_inputs(tree, split.leaf_inputs)
    if not split.group_a or not set(split.group_a) < set(leaf.inputs):
        raise ValueError(f"group_a {list(split.group_a)} must be a non-empty proper subset of the leaf's inputs {list(leaf.inputs)}")
    if not set(split.states_a) <= set(leaf.states):
        raise ValueError(f"states_a {list(split.states_a)} must be a subset of the leaf's own states {list(leaf.states)}")
    group_a, states_a, arrangement = split.group_a, split.states_a, split.arrangement
    if leaf.inputs[0] not in group_a:
        group_a = split.group_b
        states_a = tuple(i for i in leaf.states if i not in split.states_a)
        arrangement = {"decoupled": "decoupled", "a_under_b": "b_under_a", "b_under_a": "a_under_b"}[arrangement]
    return ((_mask(group_a) - 1) * 2**n + _mask(states_a)) * 3 + ARRANGEMENTS.index(arrangement)


def _leaf_with_inputs(tree: InputTree, inputs: tuple[int, ...]):
    for node in tree.leaves:
        if node.inputs == tuple(inputs):
            return node
    raise ValueError(f"no leaf of the tree has exactly the inputs {list(inputs)}")


def decode_index(index: int, n: int, m: int) -> ActionCode | Stop:
    """The fields of an action index, or :data:`STOP`; no tree is needed.

    Raises
    ------
    ValueError
        If ``index`` is not an integer in ``0 .. num_actions(n, m) - 1``.
    """
    total = num_actions(n, m)
    index = _check_index(index, total)
    if index == total - 1:
        return STOP
    code, arrangement = divmod(index, 3)
    a_code, s_mask = divmod(code, 2**n)
    return ActionCode(_bits(a_code + 1), _bits(s_mask), ARRANGEMENTS[arrangement])


def _check_index(index, total: int) -> int:
    if isinstance(index, (bool, np.bool_)) or not isinstance(index, (int, np.integer)):
        if isinstance(index, np.ndarray) and index.shape in ((), (1,)) and np.issubdtype(index.dtype, np.integer):
            index = int(index.reshape(-1)[0])
        else:
            raise ValueError(f"an action must be an integer index, got {index!r}")
    if not 0 <= index < total:
        raise ValueError(f"action {index} is out of range 0..{total - 1}")
    return int(index)


def decode_action(index: int, tree: InputTree) -> Split | Stop:
    """The :class:`~decomp_gym.moves.Split` (or :data:`STOP`) that a legal ``index`` means on ``tree``.

    Raises
    ------
    ValueError
        If ``index`` is not legal on ``tree`` (see :func:`legal_actions`); the message says why.
    """
    action = decode_index(index, tree.n, tree.m)
    reason = _illegal_reason(tree, action)
    if reason:
        raise ValueError(f"action {int(index)} is illegal on this tree: {reason}")
    if isinstance(action, Stop):
        return STOP
    leaf = tree.node_of_input(action.group_a[0])
    return Split(leaf.inputs, action.group_a, action.states_a, action.arrangement)  # type: ignore[arg-type]


def _illegal_reason(tree: InputTree, action: ActionCode | Stop) -> str:
    """Why ``action`` is illegal on ``tree``, or ``""``."""
    if isinstance(action, Stop):
        return "" if tree.is_decomposition else "stop needs a decomposition (two groups or more)"
    leaf = tree.node_of_input(action.group_a[0])
    if not leaf.is_leaf:
        return f"inputs {list(action.group_a)} are in an inner node; only leaves are split"
    if not set(action.group_a) < set(leaf.inputs):
        return f"group A {list(action.group_a)} is not a proper subset of one leaf's inputs {list(leaf.inputs)}"
    if leaf.inputs[0] not in action.group_a:
        return f"group A {list(action.group_a)} lacks the leaf's smallest input {leaf.inputs[0]} (the mirrored index is the legal one)"
    if not set(action.states_a) <= set(leaf.states):
        return f"states {list(action.states_a)} are not all own states of the leaf {list(leaf.states)}"
    states_b = [i for i in leaf.states if i not in action.states_a]
    need_a = action.arrangement in ("decoupled", "a_under_b")
    need_b = action.arrangement in ("decoupled", "b_under_a")
    if (need_a and not action.states_a) or (need_b and not states_b):
        return f"arrangement {action.arrangement!r} would leave a leaf without a state"
    return ""


# ---- legal actions -----------------------------------------------------------------------------


def _submasks(mask: int) -> np.ndarray:
    """Every submask of ``mask`` (including 0 and ``mask``), ascending."""
    bits = np.array(_bits(mask), dtype=np.int64)
    idx = np.arange(2 ** len(bits), dtype=np.int64)
    return np.sort(((idx[:, None] >> np.arange(len(bits))) & 1) @ (np.int64(1) << bits)) if len(bits) else np.zeros(1, np.int64)


def legal_splits(tree: InputTree) -> np.ndarray:
    """The legal split indices of ``tree``, ascending (stop excluded).

    One index per child in :func:`decomp_gym.moves.splits`. Empty when no leaf has two inputs.
    """
    if not isinstance(tree, InputTree):
        raise TypeError(f"tree must be an InputTree, got {type(tree).__name__}")
    n, m = _check_sizes(tree.n, tree.m)
    parts = []
    for leaf in tree.leaves:
        if len(leaf.inputs) < 2:
            continue
        full_inputs, full_states = _mask(leaf.inputs), _mask(leaf.states)
        rest = full_inputs & ~(1 << leaf.inputs[0])
        a_masks = (1 << leaf.inputs[0]) | _submasks(rest)
        a_masks = a_masks[a_masks != full_inputs]
        s = _submasks(full_states)
        base = ((a_masks[:, None] - 1) * 2**n + s[None, :]) * 3
        has_a, has_b = s != 0, s != full_states
        valid = np.stack([np.broadcast_to(has_a & has_b, base.shape), np.broadcast_to(has_a, base.shape), np.broadcast_to(has_b, base.shape)], axis=-1)
        parts.append((base[..., None] + np.arange(3))[valid])
    if not parts:
        return np.zeros(0, dtype=_index_dtype(n, m))
    return np.sort(np.concatenate(parts)).astype(_index_dtype(n, m))


def legal_actions(tree: InputTree) -> np.ndarray:
    """The legal action indices of ``tree``, ascending: :func:`legal_splits`, then stop if ``tree`` is a decomposition."""
    out = legal_splits(tree)
    if tree.is_decomposition:
        out = np.append(out, np.array(stop_index(tree.n, tree.m), dtype=out.dtype))
    return out


def action_mask(tree: InputTree) -> np.ndarray:
    """Boolean mask over ``num_actions(n, m)``: True where the action is legal on ``tree``."""
    mask = np.zeros(num_actions(tree.n, tree.m), dtype=bool)
    mask[legal_actions(tree).astype(np.int64)] = True
    return mask


def is_terminal(tree: InputTree) -> bool:
    """Whether ``tree`` has no split left (no leaf holds two inputs)."""
    return all(len(leaf.inputs) < 2 for leaf in tree.leaves)


def next_tree(tree: InputTree, action: int | Split | Stop) -> InputTree:
    """The tree that ``action`` leads to from ``tree``; stop returns ``tree`` itself.

    Parameters
    ----------
    tree : InputTree
    action : int, Split or Stop
        A legal action index, a :class:`~decomp_gym.moves.Split`, or :data:`STOP`.

    Raises
    ------
    ValueError
        If the action is illegal on ``tree``.
    """
    if isinstance(action, Split):
        action = encode_split(tree, action)
    elif isinstance(action, Stop):
        action = stop_index(tree.n, tree.m)
    decoded = decode_action(action, tree)
    if isinstance(decoded, Stop):
        return tree
    return apply_split(tree, decoded)


def score(fitness: float) -> float:
    """``clip(-log10(F) / 25, 0, 1)``: 0 at ``F = 1`` (and for unstable trees), 1 at ``F <= 1e-25``."""
    if not fitness > 0:
        return 1.0 if fitness == 0 else 0.0
    return float(min(max(-math.log10(fitness) / SCORE_DECADES, 0.0), 1.0)) + 0.0  # no -0.0


def potential(tree: InputTree, evaluator: Evaluator) -> float:
    """The reward's potential: ``score(F(tree))``, and 0 for the undecomposed system (never scored)."""
    return score(evaluator(tree).fitness) if tree.is_decomposition else 0.0


def transition(tree: InputTree, action: int | Split | Stop, evaluator: Evaluator) -> tuple[InputTree, float, bool]:
    """One env step without an env: ``(next tree, reward, terminated)`` for a legal ``action``.

    Raises
    ------
    ValueError
        If the action is illegal on ``tree`` (the env turns that into a penalised no-op instead).
    """
    after = next_tree(tree, action)
    if after is tree:  # stop
        return tree, 0.0, True
    return after, potential(after, evaluator) - potential(tree, evaluator), is_terminal(after)


# ---- the env -----------------------------------------------------------------------------------


class DecompositionEnv(gym.Env):
    """Decompose a control problem top-down, one split at a time (SPEC section 1 and 5).

    ## Description

    The state is an input-tree of the system. An episode starts at the undecomposed system (all
    inputs and states in one node). Each step splits one leaf that holds two inputs or more into two
    groups A and B, shares the leaf's own states between them, and arranges them decoupled (both in
    the leaf's place), A under B, or B under A. These are exactly MCTS's children of a tree
    (:func:`decomp_gym.moves.splits`). The agent may stop at any decomposition; the episode also ends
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
    - ``render_mode``: ``None`` or ``"ansi"`` (the tree in the paper's notation).

    ## Version history

    - v0: initial version.
    """

    metadata = {"render_modes": ["ansi"], "render_fps": 1}

    def __init__(
        self,
        system: ControlProblem | str | None = None,
        *,
        evaluator: Evaluator | None = None,
        invalid_penalty: float = 1.0,
        max_steps: int | None = None,
        render_mode: str | None = None,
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
        elif index == self.action_space.n - 1:
            reward, terminated = 0.0, True
        else:
            before = self._potential
            self._set_tree(next_tree(self._tree, index))
            reward = self._potential - before
            terminated = is_terminal(self._tree)
        truncated = not terminated and self._steps >= self.max_steps
        return self._obs(), float(reward), terminated, truncated, self._info(invalid=not legal)

    def render(self) -> str | None:
        if self.render_mode == "ansi":
            fitness = "-" if self._estimate is None else f"{self._estimate.fitness:.3e}"
            return f"{self._tree.notation(self.system)}  F={fitness}\n"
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
