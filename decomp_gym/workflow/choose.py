"""Stage 6, choose: the verified policy with the highest success rate, then the lowest mean cost, then the smaller
tree; verified when it reaches the joint LQR's success (within the margin), otherwise the best is still chosen and
the run says that no verified decomposition was found."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from .records import Record
from .verify import Verification

__all__ = ["Choice", "choose"]


@dataclass(frozen=True)
class Choice(Record):
    """The design's pick.

    Attributes
    ----------
    label : str
        The chosen candidate (``"candidate 3"``).
    ranking : tuple of str
        Every verified candidate, best first.
    verified : bool
        Whether its success rate is at least the joint LQR's minus the margin.
    reason : str
        Why it beat the runner-up, and how it compares with the joint LQR.
    """

    label: str
    ranking: tuple[str, ...]
    verified: bool
    reason: str


def choose(flown: Mapping[str, Verification], params: Mapping[str, int], lqr: Verification, margin: float) -> Choice:
    """The best of ``flown`` (candidate label -> verification) by success, then cost, then ``params``.

    Raises
    ------
    ValueError
        When nothing was flown.
    """
    if not flown:
        raise ValueError("no candidate was solved and flown, so none can be chosen")
    ranking = sorted(flown, key=lambda label: (*flown[label].ranking(), params[label], label))
    best = flown[ranking[0]]
    verified = best.success_rate >= lqr.success_rate - margin
    if len(ranking) == 1:
        why = "the only candidate flown"
    else:
        other = flown[ranking[1]]
        if best.success_rate > other.success_rate:
            why = f"higher success ({best.success_rate:.0%} against {other.success_rate:.0%} for {ranking[1]})"
        elif best.mean_cost < other.mean_cost:
            why = f"the same success ({best.success_rate:.0%}), lower mean cost ({best.mean_cost:.4g} against {other.mean_cost:.4g} for {ranking[1]})"
        else:
            why = f"the same success and cost as {ranking[1]}, with fewer policy parameters ({params[ranking[0]]:,} against {params[ranking[1]]:,})"
    against = f"the joint LQR: {lqr.success_rate:.0%} success, mean cost {lqr.mean_cost:.4g}"
    if verified:
        reason = f"{why}; verified against {against} (margin {100 * margin:.0f} points)"
    else:
        reason = (
            f"{why}; NOT verified: no candidate reaches the success of {against} (within {100 * margin:.0f} points), so no "
            "verified decomposition was found and the best is written anyway"
        )
    return Choice(ranking[0], tuple(ranking), verified, reason)
