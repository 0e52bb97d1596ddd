"""The one JSON form of the project's files: non-finite numbers as strings, and the format tag.

JSON has no infinity or NaN, and an estimate is infinite for an unstable tree, a statistic NaN when it is
unknown. Every file and every ``--json`` output writes them the same way, as the strings ``"inf"``,
``"-inf"`` and ``"nan"`` (:func:`json_number`, :func:`json_value`; :func:`~decomp_gym.io.write_json_atomic`
applies it), and every reader turns them back with :func:`read_number`.

Every file the project writes opens with its format tag ``{"format": "decomp_gym.<kind>", "version": N}``
(:func:`format_tag`). A reader checks it with :func:`check_format`: a file of another kind or an unknown
version is refused with a message that names both; a file written before the tags (no ``"format"``) is
read as the first version, so old files still load.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

from ._echo import echo
from ._validate import is_int

__all__ = ["NON_FINITE", "check_format", "format_tag", "json_number", "json_value", "read_number"]

#: The strings that stand for the non-finite floats in the project's JSON.
NON_FINITE = {"inf": math.inf, "-inf": -math.inf, "nan": math.nan}

_PREFIX = "decomp_gym."


def json_number(value: float) -> float | str:
    """``value`` as the project's JSON holds it: itself when finite, else ``"inf"``, ``"-inf"`` or ``"nan"``."""
    if math.isnan(value):
        return "nan"
    if math.isinf(value):
        return "inf" if value > 0 else "-inf"
    return value


def json_value(value):
    """``value`` with every non-finite float (numpy floats too) in it replaced by :func:`json_number`'s string.

    Dicts, lists and tuples are walked (a tuple becomes a list, as ``json.dumps`` writes it); anything else is
    returned as it is.
    """
    if isinstance(value, float):  # numpy's float64 is a float too
        return json_number(value)
    if isinstance(value, Mapping):
        return {k: json_value(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_value(v) for v in value]
    return value


def read_number(name: str, value, *, allowed: tuple[str, ...] = ("inf", "-inf", "nan")) -> float:
    """A number read from the project's JSON: a JSON number, or one of the ``allowed`` strings of :data:`NON_FINITE`.

    Parameters
    ----------
    name : str
        The field, as the message should name it.
    value : object
        What the file holds.
    allowed : tuple of str
        The non-finite strings the field may hold.

    Returns
    -------
    float

    Raises
    ------
    ValueError
        Naming the field, the value and the rule (a ``bool`` is never a number).
    """
    if isinstance(value, str) and value in allowed:
        return NON_FINITE[value]
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        strings = " or ".join(f'"{s}"' for s in allowed)
        rule = f"a finite number or {strings}" if allowed else "a finite number"
        raise ValueError(f"{name} must be {rule}, got {echo(value)}")
    return float(value)


def format_tag(kind: str, version: int) -> dict:
    """The tag ``{"format": "decomp_gym.<kind>", "version": version}`` a file of ``kind`` opens with."""
    return {"format": _PREFIX + kind, "version": version}


def check_format(data, kind: str, versions: tuple[int, ...], where: str, *, legacy: Mapping | None = None) -> int:
    """The version of the file ``data`` of ``kind``, or ``ValueError`` naming what it is and what is read.

    Parameters
    ----------
    data : object
        The file's JSON value.
    kind : str
        The kind the reader reads (``"search_result"``: the tag ``"decomp_gym.search_result"``).
    versions : tuple of int
        The versions the reader reads.
    where : str
        The file, as the message names it.
    legacy : mapping, optional
        Older ``"format"`` values of this kind and the version each one is (``{"decomp_gym.exhaustive/1": 1}``).

    Returns
    -------
    int
        The file's version; a file without a ``"format"`` (written before the tags) is version 1.

    Raises
    ------
    ValueError
        When ``data`` is not a JSON object, is tagged as another kind, or is of a version not in ``versions``.
    """
    if not isinstance(data, Mapping):
        raise ValueError(f"{where} is not a {_PREFIX}{kind} file: it holds {type(data).__name__}, not an object")
    if "format" not in data:
        return 1
    tag = data["format"]
    if legacy and isinstance(tag, str) and tag in legacy:
        return legacy[tag]
    if tag != _PREFIX + kind:
        raise ValueError(f"{where} is not a {_PREFIX}{kind} file (its format is {echo(tag)})")
    version = data.get("version")
    if not is_int(version) or version not in versions:
        readable = ", ".join(str(v) for v in versions)
        raise ValueError(
            f"{where} is a {_PREFIX}{kind} file of version {echo(version)}; this version of decomp_gym reads "
            f"version {readable}"
        )
    return version
