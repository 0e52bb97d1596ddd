"""Atomic file writes: every file the project writes goes through here.

A file is written to a temporary file beside its target (a name unique to the process, made by
:func:`tempfile.mkstemp`), flushed to disk, given the mode the user's umask asks for (as a plain
``open`` would; ``mkstemp`` alone gives 0600) and then moved over the target with :func:`os.replace`.
A reader therefore sees either the old file or the whole new one, and a failure leaves no temporary
file behind. A process killed outright (``kill -9``) cannot clean up, so the temporary name holds the
writer's process id (``.<name>.<pid>.<random><suffix>``) and the next write of the same target removes
the temporary files of writers that are no longer running.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

__all__ = ["UnsavedResult", "atomic_path", "write_bytes_atomic", "write_json_atomic", "write_text_atomic"]


class UnsavedResult(OSError):
    """A computation finished (or was interrupted) but writing its files failed; nothing is lost yet.

    Raised by functions that write their results at the end of a long run (``run_experiment``,
    ``train_ppo``, ``reproduce``) in place of the bare ``OSError``, so that the caller can still save
    the result elsewhere: ``exc.save(path)`` writes the same files to ``path`` (a file or a folder, as
    the function's output was), and ``exc.result`` is the result itself.

    Attributes
    ----------
    error : OSError
        The failure.
    save : callable
        ``save(path)`` writes the result to ``path``.
    result : object
        The result (what the function would have returned).
    """

    def __init__(self, error: OSError, save: Callable[[Path], object], result: Any = None) -> None:
        super().__init__(error.errno, error.strerror or str(error), error.filename)
        self.error, self.save, self.result = error, save, result

    def __str__(self) -> str:
        return f"the result was computed but not written: {self.error}"


def _umask_mode() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError, ValueError):
        return True  # someone else's process, or not a pid: leave its file alone
    return True


def _remove_stale(folder: Path, name: str, suffix: str) -> None:
    """Remove ``.<name>.<pid>.*<suffix>`` files left by writers of ``name`` that are no longer running."""
    prefix = f".{name}."
    try:
        candidates = [p for p in folder.iterdir() if p.name.startswith(prefix) and p.name.endswith(suffix)]
    except OSError:
        return
    for candidate in candidates:
        pid = candidate.name[len(prefix) :].split(".", 1)[0]
        if pid.isdigit() and int(pid) != os.getpid() and not _alive(int(pid)):
            candidate.unlink(missing_ok=True)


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
    _remove_stale(folder, target.name, suffix)
    fd, name = tempfile.mkstemp(prefix=f".{target.name}.{os.getpid()}.", suffix=suffix, dir=folder)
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
