"""Atomic file writes: every file the project writes goes through here.

A file is written to a temporary file beside its target (a name unique to the process, made by
:func:`tempfile.mkstemp`), flushed to disk, given the mode the user's umask asks for (as a plain
``open`` would; ``mkstemp`` alone gives 0600) and then moved over the target with :func:`os.replace`.
A reader therefore sees either the old file or the whole new one, and a failure leaves no temporary
file behind.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

__all__ = ["atomic_path", "write_bytes_atomic", "write_json_atomic", "write_text_atomic"]


def _umask_mode() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


@contextmanager
def atomic_path(path: str | os.PathLike, *, suffix: str = ".tmp") -> Iterator[Path]:
    """A temporary path to write ``path``'s new content to; it replaces ``path`` when the block ends.

    Parameters
    ----------
    path : path-like
        The target. Its folder is created if missing.
    suffix : str
        The temporary file's suffix, for writers that insist on one (SB3 appends ``.zip`` otherwise).

    Yields
    ------
    pathlib.Path
        Write the whole content there (the file exists, empty). If the block raises, the temporary file
        is removed and the target is untouched.
    """
    target = Path(path)
    folder = target.parent if str(target.parent) else Path(".")
    folder.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=suffix, dir=folder)
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        with open(tmp, "rb+") as handle:
            os.fsync(handle.fileno())
        os.chmod(tmp, _umask_mode())
        os.replace(tmp, target)
    finally:
        tmp.unlink(missing_ok=True)


def write_bytes_atomic(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically; returns the path."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def write_text_atomic(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically; returns the path."""
    return write_bytes_atomic(path, text.encode("utf-8"))


def write_json_atomic(path: str | os.PathLike, data: Any) -> Path:
    """Write ``data`` as JSON (no NaN or infinity: ``allow_nan=False``) to ``path`` atomically; returns the path."""
    return write_text_atomic(path, json.dumps(data, indent=1, allow_nan=False))
