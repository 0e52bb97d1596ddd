"""Markdown pieces of the report: numbers, tables, code spans and images."""

from __future__ import annotations

import math
from collections.abc import Sequence

__all__ = ["code", "image", "num", "pair", "table"]


def num(value: float, digits: int = 4) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    if isinstance(value, float) and math.isinf(value):
        return "inf (unstable)"
    return f"{value:.{digits}g}"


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
