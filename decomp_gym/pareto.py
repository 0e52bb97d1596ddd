"""The one Pareto filter over ``(F_err, F_comp)``, both minimised: exact, and a vectorised pre-filter."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TypeVar

import numpy as np

__all__ = ["front_superset", "pareto_front"]

_P = TypeVar("_P", bound=Sequence)


def pareto_front(points: Sequence[_P], rtol: float = 1e-9, *, keep_ties: bool = False) -> list[_P]:
    """Non-dominated points of ``(f_err, f_comp, ...)`` tuples, sorted by ``f_err`` (then ``f_comp``).

    Parameters
    ----------
    points : sequence of tuples
        Each starts with ``f_err`` and ``f_comp``; the rest is carried along. Points with equal objectives
        keep their input order (the sort is stable).
    rtol : float
        ``f_err`` values within ``rtol`` of a group's first one count as equal, so that two trees whose errors
        differ only by round-off do not both appear. ``0`` compares exactly.
    keep_ties : bool
        Of a group of equal ``f_err``, keep every point with the group's lowest ``f_comp`` (neither dominates
        the other), instead of only the first of them.

    Returns
    -------
    list
        The front, each point as given.
    """
    ordered = sorted(points, key=lambda p: (p[0], p[1]))
    front: list[_P] = []
    best_comp = math.inf  # lowest f_comp among the groups of smaller f_err
    i = 0
    while i < len(ordered):
        limit = ordered[i][0] * (1 + rtol) + 1e-300 if rtol else ordered[i][0]
        j = i + 1
        while j < len(ordered) and ordered[j][0] <= limit:
            j += 1
        cheapest = min(p[1] for p in ordered[i:j])
        if cheapest < best_comp:
            group = [p for p in ordered[i:j] if p[1] == cheapest]
            front.extend(group if keep_ties else group[:1])
            best_comp = cheapest
        i = j
    return front


def front_superset(f_err: np.ndarray, f_comp: np.ndarray) -> np.ndarray:
    """Indices of a superset of the non-dominated points of two arrays, for a cheap first pass.

    One sort and a running minimum; it keeps near-ties (within ``1e-9``) that :func:`pareto_front` then
    filters exactly.
    """
    if not len(f_err):
        return np.zeros(0, dtype=np.intp)
    order = np.lexsort((f_comp, f_err))
    running = np.minimum.accumulate(f_comp[order])
    keep = np.ones(len(order), dtype=bool)
    keep[1:] = f_comp[order][1:] < running[:-1] * (1 + 1e-9)
    return order[keep]
