"""Shared test helpers."""

from __future__ import annotations

import pytest


def _exhaustive_tables(result) -> tuple:
    """What must be bit-identical between two exhaustive runs: the trees and every figure of the top
    trees and of the Pareto set, and the trees covered and found unstable."""

    def rows(items):
        return [(t.tree, t.estimate.fitness, t.estimate.f_err, t.estimate.f_comp, t.estimate.err_lqr) for t in items]

    return rows(result.top), rows(result.pareto), result.count, result.unstable


@pytest.fixture(scope="session")
def tables():
    """:func:`_exhaustive_tables`, for comparing exhaustive results."""
    return _exhaustive_tables
