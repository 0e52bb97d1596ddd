"""Values echoed in error messages, cut to a bounded length so that one bad input gives one short line.

A message names the value it refuses, but the value may be a 100,000-character system name, a
10 MB tree file or a deeply nested JSON object: :func:`echo` shows ``repr(value)`` up to
:data:`ECHO_LIMIT` characters and states the full length of what it left out; :func:`excerpt` does
the same for text that is already a message (another exception's), on one line, and :func:`echo_path`
for a path, shown unquoted as messages name files.
"""

from __future__ import annotations

import os
import re
import reprlib

__all__ = ["ECHO_LIMIT", "echo", "echo_path", "excerpt"]

ECHO_LIMIT = 200
"""Characters of a value an error message shows at most (plus a note of the full length)."""

_REPR = reprlib.Repr()
_REPR.maxlevel = 3
_REPR.maxlist = _REPR.maxtuple = _REPR.maxdict = _REPR.maxset = _REPR.maxfrozenset = 8
_REPR.maxstring = 60
_REPR.maxother = 60
_REPR.maxlong = 60
_NEWLINES = re.compile(r"\s*[\r\n]+\s*")


def echo(value: object, limit: int = ECHO_LIMIT) -> str:
    """``repr(value)`` for an error message, at most ``limit`` characters of it.

    A longer string (or path, or bytes) is cut and followed by its length, e.g.
    ``'xxxx...'... (100,000 characters)``. Other values are shown as :mod:`reprlib` does (nested
    containers abbreviated, never recursing deeply), cut to ``limit`` as well.

    Parameters
    ----------
    value : object
        What the message refuses.
    limit : int
        The most characters of the value to show.

    Returns
    -------
    str
    """
    if isinstance(value, os.PathLike):
        value = os.fspath(value)
    if isinstance(value, (str, bytes)):
        if len(value) <= limit:
            return repr(value)
        unit = "characters" if isinstance(value, str) else "bytes"
        return f"{value[:limit]!r}... ({len(value):,} {unit})"
    try:
        text = _REPR.repr(value)
    except Exception:  # noqa: BLE001 - a value whose own repr fails is still named by its type
        text = f"<{type(value).__name__}>"
    if len(text) > limit:
        text = text[:limit] + "..."
    size = len(value) if isinstance(value, (list, tuple, dict, set, frozenset)) else None
    if size is not None and "..." in text:
        text += f" ({size:,} items)"
    return text


def excerpt(text: str, limit: int = 2 * ECHO_LIMIT) -> str:
    """``text`` on one line (newlines become spaces), cut to ``limit`` characters with its full length stated."""
    text = _NEWLINES.sub(" ", str(text)).strip()
    if len(text) <= limit:
        return text
    return f"{text[:limit]}... ({len(text):,} characters)"


def echo_path(path: str | os.PathLike) -> str:
    """A path for a message, unquoted (``no file at results/x.json``), cut to :data:`ECHO_LIMIT` characters."""
    return excerpt(os.fspath(path), ECHO_LIMIT)
