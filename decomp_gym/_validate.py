"""Argument checks shared by the whole package: each names the value and the rule it breaks.

Numbers from users: :func:`check_int` and :func:`check_number` raise ``ValueError``; a ``bool`` is never a
number here (``True`` is an ``int`` to Python). Wrong types of objects (:func:`check_type`,
:func:`check_rng`) raise ``TypeError``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import TypeVar

import numpy as np

from ._echo import echo

__all__ = [
    "OptionError",
    "check_field",
    "check_int",
    "check_number",
    "check_rng",
    "check_type",
    "field_number",
    "is_int",
    "unique",
]

_T = TypeVar("_T")


class OptionError(TypeError, ValueError):
    """An unknown keyword option.

    A ``TypeError``, as Python raises for an unknown keyword argument, and a ``ValueError``, so that the
    CLI reports it (``-o nosuch=1``) as bad input in one line rather than as a bug.
    """


def is_int(value, *, integral_float: bool = False) -> bool:
    """Whether ``value`` is an integer: a Python or numpy ``int`` (never a ``bool``).

    With ``integral_float``, a float with an integral value (``3.0``) counts too.
    """
    if isinstance(value, (bool, np.bool_)):
        return False
    if isinstance(value, (int, np.integer)):
        return True
    return (
        integral_float
        and isinstance(value, (float, np.floating))
        and math.isfinite(value)
        and float(value).is_integer()
    )


def _integer_rule(minimum: int | None) -> str:
    if minimum == 1:
        return "a positive integer"
    if minimum == 0:
        return "a non-negative integer"
    return "an integer" if minimum is None else f"an integer >= {minimum}"


def check_int(
    name: str, value, *, minimum: int | None = None, integral_float: bool = False, rule: str | None = None
) -> int:
    """``value`` as an ``int``, or ``ValueError("{name} must be {rule}, got {value!r}")``.

    Parameters
    ----------
    name : str
        What the value is, as the message should name it (``"GASettings.population"``).
    value : object
        The value to check.
    minimum : int, optional
        The smallest value allowed.
    integral_float : bool
        Accept floats with an integral value (``3.0``).
    rule : str, optional
        The rule as the message states it; by default "a positive integer", "an integer >= 2", ...

    Returns
    -------
    int
    """
    if not is_int(value, integral_float=integral_float) or (minimum is not None and value < minimum):
        raise ValueError(f"{name} must be {rule or _integer_rule(minimum)}, got {echo(value)}")
    return int(value)


def check_number(
    name: str,
    value,
    *,
    minimum: float | None = None,
    maximum: float | None = None,
    open_minimum: bool = False,
    rule: str | None = None,
) -> float:
    """``value`` as a finite ``float`` within ``[minimum, maximum]`` (``(minimum, maximum]`` with ``open_minimum``).

    Raises
    ------
    ValueError
        Naming ``name`` and the rule, for a ``bool``, a non-number, ``nan``/``inf`` or a value out of range.
        Python and numpy integers and floats are numbers.
    """
    ok = (
        not isinstance(value, (bool, np.bool_))
        and isinstance(value, (int, float, np.integer, np.floating))
        and math.isfinite(value)
    )
    if ok and minimum is not None:
        ok = value > minimum if open_minimum else value >= minimum
    if ok and maximum is not None:
        ok = value <= maximum
    if not ok:
        if rule is None:
            low = "" if minimum is None else (f" > {minimum:g}" if open_minimum else f" >= {minimum:g}")
            high = "" if maximum is None else f" <= {maximum:g}"
            rule = "a finite number" + low + ("," if low and high else "") + high
        raise ValueError(f"{name} must be {rule}, got {echo(value)}")
    return float(value)


def check_type(name: str, value: _T, cls: type | tuple[type, ...]) -> _T:
    """``value`` itself, or ``TypeError`` when it is not an instance of ``cls``."""
    if not isinstance(value, cls):
        expected = cls.__name__ if isinstance(cls, type) else " or ".join(c.__name__ for c in cls)
        article = "an" if expected[0].lower() in "aeiou" else "a"
        raise TypeError(f"{name} must be {article} {expected}, got {type(value).__name__}")
    return value


def check_field(name: str, value: _T, cls: type) -> _T:
    """``value`` itself, or ``ValueError`` naming the field when it is not a ``cls`` (a ``bool`` is not an ``int``).

    For values read from files: a wrong type there is bad data (``ValueError``), not a bug (``TypeError``).
    """
    if not isinstance(value, cls) or (cls is int and isinstance(value, bool)):
        raise ValueError(f"{name} must be {cls.__name__}, got {echo(value)}")
    return value


def field_number(name: str, value) -> float:
    """A finite number read from a file (an ``int`` or ``float``, not a ``bool`` or a string), else ``ValueError``."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {echo(value)}")
    return float(value)


def check_rng(rng) -> np.random.Generator:
    """``rng`` itself, or ``TypeError`` unless it is a ``numpy.random.Generator`` (the only source of draws)."""
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    return rng


def unique(items: Iterable[_T]) -> tuple[_T, ...]:
    """The distinct ``items`` in first-seen order (trees are hashable by their key)."""
    return tuple(dict.fromkeys(items))
