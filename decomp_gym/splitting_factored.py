"""The splitting MDP's factored action: one split as a short sequence of small, exactly masked choices.

The flat action of :mod:`decomp_gym.splitting` names a whole split with one index out of
``(2**m - 2) * 2**n * 3 + 1`` (43,009 on the quadcopter). The factored action makes the same split in
up to four sub-steps, each a choice out of ``factored_size(n, m) = max(m + 1, 2**m, 2**n, 3)``
(1,024 on the quadcopter), each masked exactly given the choices made before it:

1. **leaf** (phase 0): choice ``j < m`` picks the leaf whose smallest input is ``j`` (legal when that
   leaf holds two inputs or more); choice ``m`` is stop (legal once the tree is a decomposition);
2. **inputs** (phase 1): choice ``a_mask`` is group A's input bitmask; legal when A is a proper subset
   of the leaf's inputs holding the leaf's smallest input (so each unordered {A, B} has one choice);
3. **states** (phase 2): choice ``s_mask`` is the bitmask of the leaf's own states that go to A;
   legal when it is a subset of the leaf's own states;
4. **arrangement** (phase 3): 0 decoupled, 1 A under B, 2 B under A (:data:`ARRANGEMENTS`); legal when
   every new leaf owns a state.

No legal choice is a dead end (a leaf owns a state, so some arrangement is always valid), and the
complete legal sequences are in one-to-one correspondence with :func:`decomp_gym.splitting.split_actions`
(tested on every tree of small systems). :func:`advance` also takes every *forced* choice (a phase
with one legal choice, e.g. the inputs of a two-input leaf, or the arrangement when A or B gets no
state), so an agent is only asked real questions.

Why not ``MultiDiscrete``: sb3-contrib's MaskablePPO reads a ``MultiDiscrete`` mask as the
concatenation of one independent mask per dimension and samples the dimensions independently, so it
cannot say "this state subset only with that leaf"; illegal combinations would stay sampleable.
The sub-steps above are masked exactly instead.

These functions are pure; :class:`decomp_gym.envs.decomposition.DecompositionEnv` (``action="factored"``)
wraps them and pays the potential-based reward when a split completes (sub-steps pay 0).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Final

import numpy as np

from ._validate import is_int
from .splitting import ARRANGEMENTS, STOP, Split, Stop, _check_sizes
from .tree import InputTree, Node

__all__ = [
    "EMPTY",
    "PHASES",
    "Partial",
    "advance",
    "choice_mask",
    "choose",
    "factored_size",
    "skip_forced",
    "split_choices",
]

PHASES: Final = ("leaf", "inputs", "states", "arrangement")
"""The sub-steps of one factored split, in order."""


@dataclass(frozen=True)
class Partial:
    """The choices made so far towards one split (``-1``: not chosen yet).

    Attributes
    ----------
    leaf : int
        The smallest input of the chosen leaf.
    a_mask : int
        Group A's input bitmask.
    s_mask : int
        The bitmask of the leaf's own states that go to A.
    """

    leaf: int = -1
    a_mask: int = -1
    s_mask: int = -1

    @property
    def phase(self) -> int:
        """The index into :data:`PHASES` of the next choice."""
        if self.leaf < 0:
            return 0
        if self.a_mask < 0:
            return 1
        return 2 if self.s_mask < 0 else 3


EMPTY: Final = Partial()
"""No choice made: the start of every split."""


def factored_size(n: int, m: int) -> int:
    """The number of choices of one sub-step, ``max(m + 1, 2**m, 2**n, 3)`` (the env's ``Discrete`` size)."""
    n, m = _check_sizes(n, m)
    return max(m + 1, 2**m, 2**n, 3)


def _mask(items) -> int:
    out = 0
    for i in items:
        out |= 1 << int(i)
    return out


def _leaf(tree: InputTree, partial: Partial) -> Node:
    node = tree.node_of_input(partial.leaf)
    if not node.is_leaf or node.inputs[0] != partial.leaf or len(node.inputs) < 2:
        raise ValueError(
            f"partial choice {partial} names no splittable leaf of the tree (smallest input {partial.leaf})"
        )
    return node


@lru_cache(maxsize=4096)
def _submasks(mask: int) -> np.ndarray:
    """Every submask of ``mask`` (0 and ``mask`` included), read-only."""
    bits = [i for i in range(mask.bit_length()) if mask >> i & 1]
    idx = np.arange(2 ** len(bits), dtype=np.int64)
    out = (
        ((idx[:, None] >> np.arange(len(bits))) & 1) @ (np.int64(1) << np.array(bits, dtype=np.int64))
        if bits
        else np.zeros(1, np.int64)
    )
    out.setflags(write=False)
    return out


def choice_mask(tree: InputTree, partial: Partial = EMPTY) -> np.ndarray:
    """Boolean mask over ``factored_size(n, m)``: the legal next choices after ``partial`` on ``tree``.

    At phase 0 of a tree with no split left only stop is legal, so the mask is never all False.

    Raises
    ------
    ValueError
        If ``partial`` does not fit ``tree``.
    """
    if not isinstance(tree, InputTree):
        raise TypeError(f"tree must be an InputTree, got {type(tree).__name__}")
    if not isinstance(partial, Partial):
        raise TypeError(f"partial must be a Partial, got {type(partial).__name__}")
    return _choice_mask(tree, partial).copy()


@lru_cache(maxsize=256)
def _choice_mask(tree: InputTree, partial: Partial) -> np.ndarray:
    """:func:`choice_mask` without the type checks, memoised (an episode asks for a mask several times); read-only."""
    mask = _build_mask(tree, partial)
    mask.setflags(write=False)
    return mask


def _build_mask(tree: InputTree, partial: Partial) -> np.ndarray:
    n, m = _check_sizes(tree.n, tree.m)
    mask = np.zeros(factored_size(n, m), dtype=bool)
    phase = partial.phase
    if phase == 0:
        for leaf in tree.leaves:
            if len(leaf.inputs) >= 2:
                mask[leaf.inputs[0]] = True
        mask[m] = tree.is_decomposition
        return mask
    leaf = _leaf(tree, partial)
    inputs = _mask(leaf.inputs)
    if phase == 1:
        first = 1 << leaf.inputs[0]
        a = first | _submasks(inputs & ~first)
        mask[a[a != inputs]] = True
        return mask
    _check_a(leaf, partial)
    states = _mask(leaf.states)
    if phase == 2:
        mask[_submasks(states)] = True
        return mask
    _check_s(leaf, partial)
    has_a, has_b = partial.s_mask != 0, partial.s_mask != states
    mask[:3] = (has_a and has_b, has_a, has_b)
    return mask


def _check_a(leaf: Node, partial: Partial) -> None:
    inputs = _mask(leaf.inputs)
    a = partial.a_mask
    if a & ~inputs or a == inputs or not a >> leaf.inputs[0] & 1:
        raise ValueError(
            f"a_mask {a:#b} must be a proper subset of the leaf's inputs {list(leaf.inputs)}"
            f" holding input {leaf.inputs[0]}"
        )


def _check_s(leaf: Node, partial: Partial) -> None:
    if partial.s_mask & ~_mask(leaf.states):
        raise ValueError(f"s_mask {partial.s_mask:#b} must be a subset of the leaf's own states {list(leaf.states)}")


def _bits(mask: int) -> tuple[int, ...]:
    return tuple(i for i in range(mask.bit_length()) if mask >> i & 1)


def choose(tree: InputTree, partial: Partial, choice: int) -> Partial | Split | Stop:
    """Make one choice: the next :class:`Partial`, or the completed :class:`Split`, or :data:`STOP`.

    Raises
    ------
    ValueError
        If ``choice`` is not legal after ``partial`` (see :func:`choice_mask`).
    """
    if not isinstance(tree, InputTree) or not isinstance(partial, Partial):
        raise TypeError(
            f"choose needs an InputTree and a Partial, got {type(tree).__name__} and {type(partial).__name__}"
        )
    mask = _choice_mask(tree, partial)
    if not is_int(choice) or not 0 <= choice < len(mask):
        raise ValueError(f"a factored choice must be an integer in 0..{len(mask) - 1}, got {choice!r}")
    choice = int(choice)
    phase = partial.phase
    if not mask[choice]:
        raise ValueError(f"choice {choice} is illegal at phase {PHASES[phase]!r} after {partial}")
    if phase == 0:
        return STOP if choice == tree.m else Partial(leaf=choice)
    if phase == 1:
        return Partial(partial.leaf, choice)
    if phase == 2:
        return Partial(partial.leaf, partial.a_mask, choice)
    leaf = _leaf(tree, partial)
    arrangement = ARRANGEMENTS[choice]
    return Split(leaf.inputs, _bits(partial.a_mask), _bits(partial.s_mask), arrangement)  # type: ignore[arg-type]


def advance(tree: InputTree, partial: Partial, choice: int) -> Partial | Split | Stop:
    """:func:`choose`, then every forced choice (a phase with exactly one legal choice) after it.

    Returns the :class:`Partial` at which the agent has a real choice, or the completed split or stop.
    """
    out = choose(tree, partial, choice)
    return skip_forced(tree, out) if isinstance(out, Partial) else out


def skip_forced(tree: InputTree, partial: Partial = EMPTY) -> Partial | Split:
    """Take every forced choice from ``partial``: stop at a phase with two legal choices or more, or at the split.

    Stop is never taken for the agent: where it is the only legal choice (no split left), ``partial`` is returned.
    """
    while True:
        legal = np.flatnonzero(_choice_mask(tree, partial))
        if len(legal) != 1 or (partial.phase == 0 and legal[0] == tree.m):
            return partial
        out = choose(tree, partial, int(legal[0]))
        if not isinstance(out, Partial):
            return out
        partial = out


def split_choices(tree: InputTree, split: Split) -> tuple[int, int, int, int]:
    """The four choices (leaf, a_mask, s_mask, arrangement) that make ``split`` on ``tree``.

    A split whose group A lacks the leaf's smallest input is first mirrored (same tree). Raises
    ``ValueError`` if the split does not fit the tree.
    """
    from .splitting import decode_index, encode_split

    code = decode_index(encode_split(tree, split), tree.n, tree.m)
    return code.group_a[0], _mask(code.group_a), _mask(code.states_a), ARRANGEMENTS.index(code.arrangement)
