"""Reading the files a user hands in: UTF-8 text and JSON, refused in one line that names the file and the rule.

Every reader of a tree file, a result, a shard, a checkpoint or a manifest reads through here, so
that the rules are the same everywhere:

- the path must be a regular file (a FIFO or a device is refused, never read, so a read cannot block);
- the text is UTF-8, and a leading UTF-8 byte-order mark is dropped; a UTF-16 or UTF-32 file (told by
  its byte-order mark), Latin-1 text or binary data is refused naming the file and the encoding rule;
- JSON must be standard JSON: ``NaN`` and ``Infinity``, which Python's ``json`` reads but no file of
  this project writes (they are written as ``"inf"``), are refused, and so is nesting deeper than
  Python can parse.

Files are data: nothing read here is imported, evaluated or unpickled. A file naming a system is
resolved among the registered systems only (:func:`~decomp_gym.systems.registered_system`).
"""

from __future__ import annotations

import codecs
import json
import os
import stat
from pathlib import Path
from typing import Any

from ._echo import echo_path, excerpt
from .io import file_kind

__all__ = ["FileContentError", "decode_text", "parse_json", "read_json_file", "read_text_file"]

#: Byte-order marks of encodings that are not UTF-8, longest first (UTF-32's starts like UTF-16's).
_OTHER_BOMS = (
    (codecs.BOM_UTF32_LE, "UTF-32"),
    (codecs.BOM_UTF32_BE, "UTF-32"),
    (codecs.BOM_UTF16_LE, "UTF-16"),
    (codecs.BOM_UTF16_BE, "UTF-16"),
)

_RULE = "files are read as UTF-8 text (a UTF-8 byte-order mark is allowed)"


class FileContentError(ValueError):
    """A file that cannot be read as what it should be: ``"{where} is {problem}"``.

    Attributes
    ----------
    where : str
        The file, as the message names it (``the search result results/x.json``).
    problem : str
        What is wrong, as a phrase (``not UTF-8 text (...)``, ``nested too deeply to parse``), for a caller
        that words its own message around it.
    """

    def __init__(self, where: str, problem: str) -> None:
        super().__init__(f"{where} is {problem}")
        self.where, self.problem = where, problem


def read_text_file(path: str | os.PathLike, what: str = "file") -> str:
    """The UTF-8 text of the file at ``path``, without a leading byte-order mark.

    Parameters
    ----------
    path : path-like
        The file.
    what : str
        What the file is, for the messages (``"tree file"``, ``"search result"``).

    Returns
    -------
    str

    Raises
    ------
    FileNotFoundError
        ``no {what} at PATH`` when nothing is there.
    FileContentError
        A ``ValueError``: it is not a regular file, or not UTF-8 text (naming the file, the encoding found
        or the first bad byte, and the rule).
    """
    where = f"the {what} {echo_path(path)}"
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        raise FileNotFoundError(f"no {what} at {echo_path(path)}") from None
    except OSError as exc:  # a loop of links, a name too long, no permission
        raise OSError(exc.errno, f"cannot read {where}: {exc.strerror or exc}") from None
    if not stat.S_ISREG(mode):
        raise FileContentError(where, f"{file_kind(mode)}, not a regular file")
    return decode_text(Path(path).read_bytes(), where)


def decode_text(raw: bytes, where: str) -> str:
    """``raw`` decoded as UTF-8 (a leading byte-order mark dropped), or :class:`FileContentError` naming ``where``
    and the rule."""
    if raw.startswith(codecs.BOM_UTF8):
        raw = raw[len(codecs.BOM_UTF8) :]
    else:
        for bom, name in _OTHER_BOMS:
            if raw.startswith(bom):
                raise FileContentError(
                    where, f"not UTF-8 text but {name} (it starts with a {name} byte-order mark); {_RULE}"
                )
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        byte = raw[exc.start : exc.start + 1].hex()
        raise FileContentError(
            where,
            f"not UTF-8 text (byte 0x{byte} at offset {exc.start}: {exc.reason}; Latin-1, UTF-16 or binary data?); "
            + _RULE,
        ) from None


def _no_constant(token: str):
    raise ValueError(f'the non-standard JSON constant {token} (a number must be finite; write infinity as "inf")')


def read_json_file(path: str | os.PathLike, what: str = "file") -> Any:
    """The JSON value of the file at ``path`` (read as :func:`read_text_file` reads it, parsed by :func:`parse_json`).

    Raises
    ------
    FileNotFoundError
        When nothing is at ``path``.
    FileContentError
        A ``ValueError``: it is not a regular UTF-8 file, not standard JSON (the message gives the line and
        column), holds ``NaN`` or ``Infinity``, or is nested too deeply to parse.
    """
    return parse_json(read_text_file(path, what), f"the {what} {echo_path(path)}")


def parse_json(text: str, where: str) -> Any:
    """``text`` parsed as standard JSON, or :class:`FileContentError` naming ``where`` and what is wrong.

    Refused: text that is not JSON (the message gives the line and column), the constants ``NaN``,
    ``Infinity`` and ``-Infinity``, and nesting deeper than Python's recursion limit.
    """
    try:
        return json.loads(text, parse_constant=_no_constant)
    except json.JSONDecodeError as exc:
        raise FileContentError(where, f"not valid JSON ({exc.msg} at line {exc.lineno}, column {exc.colno})") from None
    except RecursionError:
        raise FileContentError(
            where, "nested too deeply to parse (more levels than Python's recursion limit)"
        ) from None
    except ValueError as exc:
        raise FileContentError(where, f"not valid JSON: it holds {excerpt(str(exc))}") from None
