"""How an LQR estimate reads to a user: figures within the numerical floor are shown as an exact 0.

``err_lqr`` is reported as computed (docs/spec.md section 2), so an exact decomposition comes out as
round-off such as ``-5.9e-15``. Printed as is, that reads as a tiny negative error. Every table, report
and one-line summary of the package shows a value within the floor ``eps = 1e-12 * Vbar*`` as
``0 (exact)`` instead; JSON keeps the raw value.
"""

from __future__ import annotations

import math
import re

__all__ = ["EXACT", "FLOOR_NOTE", "err_text", "exact_text", "is_exact", "short_number"]

#: How an ``err_lqr`` within the numerical floor is shown.
EXACT = "0 (exact)"

#: The sentence that explains :data:`EXACT` beneath a table that shows it.
FLOOR_NOTE = (
    f"{EXACT}: |err_lqr| is below the numerical floor eps = 1e-12 Vbar* (docs/spec.md section 2), "
    "so the decomposition loses nothing up to round-off; JSON keeps the raw value."
)

_EXPONENT = re.compile(r"e([+-])0*(\d)")


def short_number(value: float, digits: int = 4) -> str:
    """``value`` to ``digits`` significant digits with a bare exponent: ``4.2e-7``, not ``4.2e-07``."""
    text = f"{float(value):.{digits}g}"
    return _EXPONENT.sub(lambda m: "e" + ("-" if m.group(1) == "-" else "") + m.group(2), text)


def is_exact(err, floor: float | None) -> bool:
    """Whether ``err`` (a float, or the string ``"inf"`` of a JSON file) lies within the numerical ``floor``.

    ``floor`` ``None`` (not known) or not positive never makes a value exact.
    """
    if floor is None or not isinstance(err, (int, float)) or isinstance(err, bool):
        return False
    return math.isfinite(err) and floor > 0 and abs(err) < floor


def exact_text(floor: float) -> str:
    """The long form of :data:`EXACT`, naming the floor: ``0 (exact, |err| < floor 4.5e-13)``."""
    return f"0 (exact, |err| < floor {short_number(floor, 2)})"


def err_text(err, floor: float | None = None, digits: int = 4, *, long: bool = False) -> str:
    """``err_lqr`` as a user reads it.

    Parameters
    ----------
    err : float or "inf"
        The estimate; ``inf`` (or the string ``"inf"`` a JSON file holds) for an unstable decomposition.
    floor : float, optional
        The system's numerical floor ``eps`` (:attr:`~decomp_gym.estimate.LqrReference.eps`); without it
        every finite value is shown as computed.
    digits : int
        Significant digits of a value outside the floor.
    long : bool
        Name the floor (:func:`exact_text`) rather than the short :data:`EXACT` of a table, whose
        :data:`FLOOR_NOTE` explains it.

    Returns
    -------
    str
        ``"inf (unstable)"``, the exact text when ``|err| < floor``, ``"nan"``, or the value to ``digits``
        significant digits.
    """
    if err == "inf" or (isinstance(err, (int, float)) and math.isinf(err)):
        return "inf (unstable)"
    if is_exact(err, floor):
        return exact_text(floor) if long else EXACT
    if isinstance(err, (int, float)) and math.isnan(err):
        return "nan"
    return f"{float(err):.{digits}g}"
