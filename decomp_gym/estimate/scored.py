"""The one record of a scored tree: a decomposition, its LQR figures and the names it is printed with.

Every search (:class:`~decomp_gym.agents.SearchResult`'s ``best``), the exhaustive search
(:class:`~decomp_gym.exhaustive_search.ExhaustiveResult`'s ``top`` and ``pareto``) and the PPO agent's
trained policy list their trees as :class:`ScoredTree`. Its JSON object (:meth:`ScoredTree.as_dict`) is
``{"tree": notation, "tree_json": [...], "err_lqr", "f_comp", "f_err", "fitness"}``;
:meth:`ScoredTree.from_dict` reads it back, and also the objects that search results held before
``f_err`` was written (see there).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .._validate import check_field, field_number
from ..fileformat import read_number
from ..tree import HasNames, InputTree, Names, parse_tree
from .display import err_text
from .lqr import Estimate

__all__ = ["ScoredTree"]


@dataclass(frozen=True)
class ScoredTree:
    """A decomposition with its figures.

    Attributes
    ----------
    tree : InputTree
    estimate : Estimate
        ``err_lqr``, ``f_comp``, ``f_err`` and ``fitness`` of ``tree``; each is also an attribute of the record.
    names : Names
        The system's state and input names, which :attr:`notation` and :attr:`tree_json` print with.
    """

    tree: InputTree
    estimate: Estimate
    names: Names

    def __post_init__(self) -> None:
        if not isinstance(self.tree, InputTree):
            raise TypeError(f"ScoredTree.tree must be an InputTree, got {type(self.tree).__name__}")
        if not isinstance(self.estimate, Estimate):
            raise TypeError(f"ScoredTree.estimate must be an Estimate, got {type(self.estimate).__name__}")
        if not isinstance(self.names, Names):  # a ControlProblem is reduced to its names, so records compare equal
            object.__setattr__(self, "names", _names(self.names))
        if (len(self.names.state_names), len(self.names.input_names)) != (self.tree.n, self.tree.m):
            raise ValueError(
                f"names of {len(self.names.state_names)} states and {len(self.names.input_names)} inputs do not fit "
                f"a tree over {self.tree.n} states and {self.tree.m} inputs"
            )

    @classmethod
    def of(cls, tree: InputTree, estimate: Estimate, names: HasNames) -> ScoredTree:
        """The record of ``tree`` scored ``estimate``; ``names`` is a system or any object with its names."""
        return cls(tree, estimate, _names(names))

    def __str__(self) -> str:
        err = err_text(self.err_lqr, self.estimate.floor, long=True)
        err = "inf" if not self.estimate.stable else err
        return f"F = {self.fitness:.4g}, err_lqr = {err}, F_comp = {self.f_comp:.4g}: {self.notation}"

    @property
    def notation(self) -> str:
        """The tree in the paper's notation."""
        return self.tree.notation(self.names)

    @property
    def tree_json(self) -> list:
        """The tree in the spec's JSON form, with names."""
        return self.tree.to_json(self.names)

    @property
    def err_lqr(self) -> float:
        """The LQR value-error estimate (``inf`` when unstable)."""
        return self.estimate.err_lqr

    @property
    def f_comp(self) -> float:
        """The compute fraction."""
        return self.estimate.f_comp

    @property
    def f_err(self) -> float:
        """``1 - exp(-max(|err|, eps))``, 1 when unstable."""
        return self.estimate.f_err

    @property
    def fitness(self) -> float:
        """``F = f_err * f_comp``; lower is better."""
        return self.estimate.fitness

    def as_dict(self) -> dict:
        """JSON object ``{"tree", "tree_json", "err_lqr", "f_comp", "f_err", "fitness"}``; ``err_lqr`` is ``"inf"`` when unstable."""
        return {"tree": self.notation, "tree_json": self.tree_json, **self.estimate.as_dict()}

    @classmethod
    def from_dict(cls, data: dict, names: HasNames) -> ScoredTree:
        """Inverse of :meth:`as_dict`; every field's type is checked.

        The tree is read from ``tree_json`` (from ``tree``, the notation, when there is none). Search result
        files written before the record was one (before ``f_err`` was stored) lack it; it is then
        ``fitness / f_comp`` (1 when unstable), which agrees with the value the tree scores to rounding.

        Raises
        ------
        ValueError
            Naming the first field that is missing or of the wrong type, or a tree that is not one of ``names``.
        """
        data = check_field("a tree entry", data, dict)
        if "tree_json" not in data and "tree" not in data:
            raise ValueError("a tree entry needs 'tree_json' or 'tree'")
        check_field("tree", data.get("tree", ""), str)
        tree = parse_tree(
            check_field("tree_json", data["tree_json"], list) if "tree_json" in data else data["tree"], names
        )
        for key in ("err_lqr", "f_comp", "fitness"):
            if key not in data:
                raise ValueError(f"a tree entry lacks {key!r}")
        err = read_number("err_lqr", data["err_lqr"], allowed=("inf",))
        f_comp, fitness = field_number("f_comp", data["f_comp"]), field_number("fitness", data["fitness"])
        if "f_err" in data:
            f_err = field_number("f_err", data["f_err"])
        else:
            f_err = 1.0 if math.isinf(err) or f_comp == 0 else fitness / f_comp
        return cls(tree, Estimate(err, f_comp, f_err, fitness), _names(names))


def _names(names: HasNames) -> Names:
    try:
        return Names(tuple(names.state_names), tuple(names.input_names))
    except AttributeError:
        raise TypeError(f"names must have state_names and input_names, got {type(names).__name__}") from None
