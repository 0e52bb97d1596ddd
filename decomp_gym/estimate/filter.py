"""Re-rank a shortlist of decompositions by a second-stage estimate (docs/spec.md section 7), beside the Evaluator.

:func:`rerank` scores the trees by ``err_lqr`` (the :class:`~decomp_gym.estimate.Evaluator`) and by
``err_cl`` (:mod:`~decomp_gym.estimate.closed_loop`) or ``err_ddp`` (:mod:`~decomp_gym.estimate.ddp`),
and ranks them by the latter. Trees rank by status first (``"ok"``, then ``"charged"`` or
``"diverged"``, then ``"no gain"``), then by the estimate, then by ``err_lqr``: a tree whose runs
diverge ranks behind every tree whose runs do not, and keeps its reason; none is dropped.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

from ..closedloop.policies import SECONDS
from ..fileformat import format_tag, json_number
from ..systems.problem import ControlProblem
from ..tree import InputTree
from .evaluator import Evaluator

__all__ = ["ESTIMATES", "FORMAT", "FilterResult", "FilteredTree", "rerank"]

#: The format tag of a filter result file.
FORMAT = format_tag("filter_result", 1)

#: The second-stage estimates by name.
ESTIMATES = ("closed-loop", "ddp")
_STATUS_ORDER = {"ok": 0, "charged": 1, "diverged": 1, "no gain": 2}


@dataclass(frozen=True)
class FilteredTree:
    """One tree of a :class:`FilterResult`.

    Attributes
    ----------
    tree : InputTree
    err_lqr : float
    estimate : float
        ``err_cl`` or ``err_ddp``.
    success_rate : float
    rank_lqr, rank : int
        1-based ranks by ``err_lqr`` and by the new estimate.
    status : str
    reason : str or None
    details : dict
        The estimate's other figures (mean costs, shares of runs).
    """

    tree: InputTree
    err_lqr: float
    estimate: float
    success_rate: float
    rank_lqr: int
    rank: int
    status: str
    reason: str | None
    details: dict = field(default_factory=dict)

    def as_dict(self, names) -> dict:
        """``{"tree", "tree_json", "err_lqr", "estimate", "success_rate", "rank_lqr", "rank", "status", "reason"}``
        and the estimate's other figures."""
        return {
            "tree": self.tree.notation(names),
            "tree_json": self.tree.to_json(names),
            "err_lqr": json_number(self.err_lqr),
            "estimate": json_number(self.estimate),
            "success_rate": self.success_rate,
            "rank_lqr": self.rank_lqr,
            "rank": self.rank,
            "status": self.status,
            "reason": self.reason,
            **self.details,
        }


@dataclass(frozen=True)
class FilterResult:
    """A shortlist re-ranked by :func:`rerank`, best first.

    Attributes
    ----------
    system, estimate : str
    trees : tuple of FilteredTree
        Sorted by ``rank``.
    settings : dict
        Starts, horizon, seed and the estimate's options.
    """

    system: str
    estimate: str
    trees: tuple[FilteredTree, ...]
    settings: dict

    @property
    def best(self) -> FilteredTree:
        """The tree ranked first."""
        return self.trees[0]

    def as_dict(self, names) -> dict:
        """JSON form: the tag :data:`FORMAT`, then ``{"system", "estimate", "settings", "tree", "trees"}``. ``"tree"`` is the best tree's JSON,
        so ``solve`` and ``show`` read the file as that tree."""
        return {
            **FORMAT,
            "system": self.system,
            "estimate": self.estimate,
            "settings": self.settings,
            "tree": self.best.tree.to_json(names),
            "trees": [t.as_dict(names) for t in self.trees],
        }


def rerank(
    system: ControlProblem, trees: Sequence[InputTree], estimate: str = "closed-loop", **options
) -> FilterResult:
    """Score ``trees`` by ``err_lqr`` and by ``estimate`` and rank them by the latter (module docstring).

    Parameters
    ----------
    system : ControlProblem
    trees : sequence of InputTree
        The shortlist; not empty.
    estimate : str
        ``"closed-loop"`` (:func:`~decomp_gym.estimate.closed_loop_estimates`) or ``"ddp"``
        (:func:`~decomp_gym.estimate.ddp.ddp_estimates`).
    **options
        Passed to the estimate (``starts``, ``seconds``, ``seed``, ``progress``, ...). The result's ``settings`` are
        the estimate's own defaults (:func:`~decomp_gym.estimate.ddp.default_settings` for ``"ddp"``) overridden
        by these.

    Raises
    ------
    ValueError
        On an unknown estimate or an empty shortlist.
    """
    if estimate not in ESTIMATES:
        raise ValueError(f"unknown estimate {estimate!r}; choose one of {', '.join(ESTIMATES)}")
    trees = list(trees)
    if not trees:
        raise ValueError("the shortlist is empty: nothing to filter")
    lqr = [e.err_lqr for e in Evaluator(system).evaluate(trees)]
    if estimate == "closed-loop":
        from .closed_loop import STARTS
        from .closed_loop import closed_loop_estimates as run

        used = {"starts": STARTS, "seconds": SECONDS, **options}
    else:
        from .ddp import ddp_estimates as run
        from .ddp import default_settings

        defaults = default_settings(system, options.get("step"))
        used = {k: v for k, v in defaults.items() if k not in ("step", "light")}
        used.update({k: v for k, v in options.items() if v is not None})
    scores = run(system, trees, **options)
    order_lqr = sorted(range(len(trees)), key=lambda i: (lqr[i], i))
    rank_lqr = {i: r for r, i in enumerate(order_lqr, 1)}
    order = sorted(range(len(trees)), key=lambda i: (_STATUS_ORDER[scores[i].status], scores[i].value, lqr[i], i))
    items = []
    for r, i in enumerate(order, 1):
        s = scores[i].as_dict()
        details = {k: v for k, v in s.items() if k not in ("err_cl", "err_ddp", "success_rate", "status", "reason")}
        items.append(
            FilteredTree(
                trees[i],
                lqr[i],
                scores[i].value,
                scores[i].success_rate,
                rank_lqr[i],
                r,
                scores[i].status,
                scores[i].reason,
                details,
            )
        )
    used.pop("progress", None)
    settings = {k: (v.tolist() if hasattr(v, "tolist") else v) for k, v in used.items()}
    return FilterResult(system.name, estimate, tuple(items), settings)
