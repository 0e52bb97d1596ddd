"""``KEY=VALUE`` arguments of the benchmark scripts (``--set``, ``--variants``) as settings."""

from __future__ import annotations

import json

__all__ = ["key_values"]


def key_values(items) -> dict:
    """``key=value`` pairs (values as JSON where they parse, else strings), comma-separated within an item."""
    out = {}
    for item in items or ():
        for pair in item.split(","):
            key, _, value = pair.partition("=")
            try:
                out[key] = json.loads(value)
            except json.JSONDecodeError:
                out[key] = value
    return out
