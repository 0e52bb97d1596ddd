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

import errno
import json
import os
import re
import stat
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from ._echo import echo_path
from .fileformat import json_value

__all__ = [
    "NotARegularFileError",
    "UnsavedResult",
    "atomic_path",
    "file_kind",
    "output_target",
    "write_bytes_atomic",
    "write_json_atomic",
    "write_text_atomic",
]


class NotARegularFileError(OSError):
    """An output path that exists and is not a regular file: the atomic writer would replace it, so it refuses.

    An ``OSError`` (as ``IsADirectoryError`` is), so that a command that finds it only when it writes its
    result saves the result to its fallback file instead.
    """

    def __init__(self, path: str | os.PathLike, kind: str) -> None:
        super().__init__(
            errno.EINVAL,
            f"{echo_path(path)} is {kind}, not a regular file; results are written to a temporary file that is "
            "renamed over the target, which would replace it: name a regular file",
            os.fspath(path),
        )

    def __str__(self) -> str:
        return self.strerror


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


def file_kind(mode: int) -> str:
    """What a file of ``stat`` mode ``mode`` is, in words: ``"a regular file"``, ``"a FIFO (named pipe)"``, ..."""
    for test, name in (
        (stat.S_ISREG, "a regular file"),
        (stat.S_ISDIR, "a folder"),
        (stat.S_ISFIFO, "a FIFO (named pipe)"),
        (stat.S_ISCHR, "a character device"),
        (stat.S_ISBLK, "a block device"),
        (stat.S_ISSOCK, "a socket"),
    ):
        if test(mode):
            return name
    return "a special file"


#: Folders whose entries are links to a process's open file descriptors (``/dev/fd`` links to one of them).
_DESCRIPTOR_FOLDER = re.compile(r"/proc/[^/]+(/task/[^/]+)?/fd")

_MAX_LINKS = 40


def output_target(path: str | os.PathLike) -> Path:
    """The path a write of ``path`` replaces: ``path`` itself, or the file its symbolic link(s) lead to.

    Parameters
    ----------
    path : path-like
        The output path as given.

    Returns
    -------
    pathlib.Path
        Where the new content goes (it may not exist yet).

    Raises
    ------
    NotARegularFileError
        If the path (after its links) exists and is not a regular file, or a link leads to an open file
        descriptor (``/dev/stdout``).
    OSError
        If the links loop, or the path cannot be examined (a name too long, a folder that is a file).
    """
    current = Path(path)
    for _ in range(_MAX_LINKS):
        if not current.is_symlink():
            break
        folder = os.path.realpath(current.parent if str(current.parent) else ".")
        if _DESCRIPTOR_FOLDER.fullmatch(folder):
            raise NotARegularFileError(path, "a link to an open file descriptor (a standard stream)")
        link = os.readlink(current)
        current = Path(folder) / link
    else:
        raise OSError(errno.ELOOP, f"too many levels of symbolic links from {os.fspath(path)}", os.fspath(path))
    _check_regular(current, path)
    return current


def _check_regular(target: Path, path: str | os.PathLike) -> None:
    """Nothing, or :class:`NotARegularFileError` (naming ``path``) if ``target`` exists and is not a regular file."""
    try:
        mode = os.stat(target).st_mode
    except (FileNotFoundError, NotADirectoryError):  # nothing there to replace (making its folder may fail later)
        return
    if not stat.S_ISREG(mode):
        raise NotARegularFileError(path, file_kind(mode))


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
        The target. Its folder is created if missing. A symbolic link is followed (the file it points to
        is replaced, the link stays); a target that is not a regular file is refused (:func:`output_target`).
    suffix : str
        The temporary file's suffix, for writers that insist on one (SB3 appends ``.zip`` otherwise).

    Yields
    ------
    pathlib.Path
        Write the whole content there (the file exists, empty). If the block raises, the temporary file
        is removed and the target is untouched.

    Raises
    ------
    NotARegularFileError
        Before anything is written, if the target exists and is not a regular file.
    """
    target = output_target(path)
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
        _check_regular(target, path)  # again: the target may have been replaced while the content was written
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
    """Write ``data`` as JSON to ``path`` atomically; returns the path.

    Non-finite floats are written as the strings ``"inf"``, ``"-inf"`` and ``"nan"``
    (:func:`~decomp_gym.fileformat.json_value`), so the file is standard JSON.
    """
    return write_text_atomic(path, json.dumps(json_value(data), indent=1, allow_nan=False))
