"""A cheap prior over the splits of a tree: what a search can know about a child before it scores it.

For every legal split of a tree (:func:`decomp_gym.splitting.legal_splits`) :func:`split_prior` gives, in one
vectorised pass and without building the child trees:

- ``f_comp``: the child's compute fraction, exact (docs/spec.md section 2, step 5). A split changes only the
  split leaf's sub-problems, so the child's flops are the tree's minus the leaf's plus the two new nodes';
- ``lost``: the child's *lost gain*, ``sum_v sum_{u in U_v, i not in X^_v} R_uu K*_ui^2 M_ii``, times the optimal
  closed loop's horizon ``Vbar* / trace((Q + K*' R K*) M)``: the part of the joint optimal feedback that the
  child's sub-problems cannot express, in the units of ``err_lqr``. It reads the joint LQR solution (``K*``,
  ``M``, ``P*``) only; no Riccati or Lyapunov equation is solved per child;
- ``fitness``: the prior's guess of the child's ``F``, ``(1 - exp(-max(err + lost_child - lost_tree, eps))) *
  f_comp`` with ``err`` the tree's own ``err_lqr`` where it has been scored (0 for the undecomposed system):
  the fitness formula (docs/spec.md section 2, step 7) with the error the tree already has plus the gain the
  split newly loses.

The guess costs microseconds per child against a batched evaluation's tenth of a millisecond, so a search
may order thousands of children by it. It is only an ordering: the gain a split loses is the joint gain's,
not the re-optimised gain that the child's own Riccati equations give, so two redundant inputs (one can
take over the other's feedback) look worse than they are, and instability is not predicted at all. A
search that uses it must keep every split reachable (it never prunes by it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from ._validate import check_type
from .estimate import LqrReference, reference
from .estimate.lqr import flops_formula
from .splitting import _check_sizes, _index_dtype, _mask, _submasks
from .systems.problem import ControlProblem
from .tree import InputTree

__all__ = ["PriorModel", "SplitPrior", "split_prior"]


@dataclass(frozen=True)
class SplitPrior:
    """The prior over the legal splits of one tree, one entry per split.

    Attributes
    ----------
    actions : ndarray of int, shape (k,)
        The legal split indices, ascending: exactly :func:`decomp_gym.splitting.legal_splits`.
    f_comp : ndarray, shape (k,)
        Each child's compute fraction (exact).
    lost : ndarray, shape (k,)
        Each child's lost gain (see the module docstring), ``>= 0``.
    fitness : ndarray, shape (k,)
        The prior's guess of each child's ``F``, in ``(0, 1]``.
    """

    actions: np.ndarray
    f_comp: np.ndarray
    lost: np.ndarray
    fitness: np.ndarray

    def __len__(self) -> int:
        return len(self.actions)


class PriorModel:
    """The per-system tables :func:`split_prior` reads: the joint LQR solution's gain weights and the flops.

    Parameters
    ----------
    system : ControlProblem
    ref : LqrReference, optional
        The system's reference (an Evaluator's ``ref``); computed when omitted.
    """

    def __init__(self, system: ControlProblem, ref: LqrReference | None = None) -> None:
        check_type("system", system, ControlProblem)
        self.system = system
        self.ref = ref if ref is not None else reference(system)
        n, m = _check_sizes(system.n, system.m)
        self.n, self.m = n, m
        K, M = self.ref.K, self.ref.M
        rate = float(np.trace((system.Q + K.T @ system.R @ K) @ M))
        horizon = self.ref.value_mean / rate if rate > 0 else 1.0
        #: weight[u, i]: the value that input u's feedback on state i carries, in err_lqr's units
        self.weight = horizon * np.diag(system.R)[:, None] * K**2 * np.diag(M)[None, :]
        self.weight.setflags(write=False)

    @cached_property
    def _state_bits(self) -> np.ndarray:
        return (1 << np.arange(self.n, dtype=np.int64)).astype(np.int64)

    def flops(self, inputs_mask: np.ndarray, states_mask: np.ndarray) -> np.ndarray:
        """Policy-iteration flops of sub-problems given as input and state bitmasks (broadcast together)."""
        inputs_mask, states_mask = np.broadcast_arrays(np.asarray(inputs_mask), np.asarray(states_mask))
        sbits = (states_mask[..., None] >> np.arange(self.n)) & 1
        abits = (inputs_mask[..., None] >> np.arange(self.m)) & 1
        grid = np.prod(np.where(sbits, self.system.num_points.astype(float), 1.0), axis=-1)
        actions = np.prod(np.where(abits, self.system.num_action_samples.astype(float), 1.0), axis=-1)
        return flops_formula(self.system, grid, actions, sbits.sum(axis=-1))

    def lost(self, inputs_mask: np.ndarray, states_mask: np.ndarray) -> np.ndarray:
        """Lost gain of sub-problems (inputs, sub-tree states) given as bitmasks (broadcast together)."""
        inputs_mask, states_mask = np.broadcast_arrays(np.asarray(inputs_mask), np.asarray(states_mask))
        abits = ((inputs_mask[..., None] >> np.arange(self.m)) & 1).astype(float)
        outside = 1.0 - ((states_mask[..., None] >> np.arange(self.n)) & 1)
        return np.einsum("...u,ui,...i->...", abits, self.weight, outside)

    def tree_terms(self, tree: InputTree) -> tuple[float, float]:
        """The tree's flops (absolute) and lost gain, summed over its nodes."""
        flops = lost = 0.0
        for node in tree.nodes:
            a, s = _mask(node.inputs), _mask(node.subtree_states)
            flops += float(self.flops(np.int64(a), np.int64(s)))
            lost += float(self.lost(np.int64(a), np.int64(s)))
        return flops, lost


def split_prior(tree: InputTree, model: PriorModel, err: float = 0.0) -> SplitPrior:
    """The prior over the legal splits of ``tree`` (see the module docstring).

    Parameters
    ----------
    tree : InputTree
        Any tree of the model's system, the undecomposed one included.
    model : PriorModel
        The system's tables.
    err : float
        ``err_lqr`` of ``tree`` where it has been scored (``inf`` for an unstable tree); 0 for the
        undecomposed system, which is exact.

    Returns
    -------
    SplitPrior
        Empty arrays when no leaf holds two inputs.

    Raises
    ------
    TypeError
        If ``tree`` is not an InputTree or ``model`` not a PriorModel.
    ValueError
        If ``tree`` is of another size than the model's system, or ``err`` is negative or NaN.
    """
    check_type("tree", tree, InputTree)
    check_type("model", model, PriorModel)
    n, m = model.n, model.m
    if (tree.n, tree.m) != (n, m):
        raise ValueError(f"tree is for n={tree.n}, m={tree.m}, not the model's system n={n}, m={m}")
    if isinstance(err, bool) or not (isinstance(err, (int, float, np.floating)) and not math.isnan(err) and err >= 0):
        raise ValueError(f"err must be a number >= 0 (inf for an unstable tree), got {err!r}")
    joint, eps = model.ref.joint_flops, model.ref.eps
    flops_tree, lost_tree = model.tree_terms(tree)
    actions, f_comp, lost = [], [], []
    for leaf in tree.leaves:
        if len(leaf.inputs) < 2:
            continue
        full_inputs, own = _mask(leaf.inputs), _mask(leaf.states)
        first = 1 << leaf.inputs[0]
        a = first | _submasks(full_inputs & ~first)
        a = a[a != full_inputs][:, None]
        b = full_inputs & ~a
        sa = _submasks(own)[None, :]
        sb = own & ~sa
        base_flops = flops_tree - float(model.flops(np.int64(full_inputs), np.int64(own)))
        base_lost = lost_tree - float(model.lost(np.int64(full_inputs), np.int64(own)))
        fa, fb = model.flops(a, sa), model.flops(b, sb)
        la, lb = model.lost(a, sa), model.lost(b, sb)
        parent_a, parent_b = model.flops(a, own), model.flops(b, own)
        lost_pa, lost_pb = model.lost(a, own), model.lost(b, own)
        shape = np.broadcast_shapes(a.shape, sa.shape)
        options = (
            ((sa != 0) & (sb != 0), fa + fb, la + lb),  # decoupled
            (np.broadcast_to(sa != 0, shape), fa + parent_b, la + lost_pb),  # A under B
            (np.broadcast_to(sb != 0, shape), parent_a + fb, lost_pa + lb),  # B under A
        )
        index = ((a - 1) * 2**n + sa) * 3
        for arrangement, (valid, flops, lost_new) in enumerate(options):
            valid = np.broadcast_to(valid, shape)
            actions.append(np.broadcast_to(index + arrangement, shape)[valid])
            f_comp.append((base_flops + np.broadcast_to(flops, shape)[valid]) / joint)
            lost.append(np.maximum(base_lost + np.broadcast_to(lost_new, shape)[valid], 0.0))
    if not actions:
        empty = np.zeros(0)
        return SplitPrior(np.zeros(0, dtype=_index_dtype(n, m)), empty, empty, empty)
    acts = np.concatenate(actions)
    order = np.argsort(acts, kind="stable")
    fc, lo = np.concatenate(f_comp)[order], np.concatenate(lost)[order]
    base_err = err if math.isfinite(err) else math.inf
    e = np.maximum(base_err + np.maximum(lo - lost_tree, 0.0), eps) if math.isfinite(base_err) else np.inf
    f_err = -np.expm1(-np.asarray(e, dtype=float)) if math.isfinite(base_err) else np.ones_like(fc)
    return SplitPrior(acts[order].astype(_index_dtype(n, m)), fc, lo, np.broadcast_to(f_err, fc.shape) * fc)
