"""Markdown pieces of the report: numbers, tables, code spans and images."""

from __future__ import annotations

import math
from collections.abc import Sequence

from ..estimate.display import EXACT, FLOOR_NOTE, is_exact

__all__ = ["code", "err", "floor_note", "image", "num", "pair", "table"]


def num(value: float, digits: int = 4) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    if isinstance(value, float) and math.isinf(value):
        return "inf (unstable)"
    return f"{value:.{digits}g}"


def err(value: float, floor: float | None, digits: int = 4) -> str:
    """An ``err_lqr``: :data:`~decomp_gym.estimate.display.EXACT` within the numerical ``floor``, else :func:`num`."""
    return EXACT if is_exact(value, floor) else num(value, digits)


def floor_note(body: str) -> str:
    """``body`` with the sentence that explains an exact 0 appended, where it shows one."""
    return body + (f"\n{FLOOR_NOTE}\n" if EXACT in body else "")


def pair(pair, digits: int = 4) -> str:
    if pair is None:
        return "-"
    mean, std = pair
    if not math.isfinite(mean):
        return "inf" if math.isinf(mean) else "-"
    return f"{mean:.{digits}g} ± {std:.2g}"


def code(text: str) -> str:
    return "`" + text.replace("|", "\\|").replace("`", "'") + "`"


def table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def image(name: str, caption: str) -> str:
    return f"![{caption}]({name})\n\n*{caption}*\n"
