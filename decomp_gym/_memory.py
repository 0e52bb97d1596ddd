"""Memory checks before large allocations: estimate the bytes, compare with what the machine has free.

:func:`check_memory` raises :class:`InsufficientMemory` (a ``ValueError``, so the CLI prints it as one
line) naming what needs the memory, how much, how much is available and the setting to change,
instead of a ``MemoryError`` traceback (or the machine swapping) halfway through the work.
"""

from __future__ import annotations

import os

__all__ = ["InsufficientMemory", "available_bytes", "check_memory", "format_bytes"]


class InsufficientMemory(ValueError):
    """Work that would need more memory than the machine has available."""


def available_bytes() -> int | None:
    """Memory available to a new allocation: Linux's ``MemAvailable``, else free physical pages; None if unknown."""
    try:
        with open("/proc/meminfo", encoding="ascii") as handle:
            for line in handle:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (AttributeError, ValueError, OSError):
        return None


def format_bytes(count: float) -> str:
    """``count`` bytes in binary units, e.g. ``'3.2 GiB'``."""
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if abs(count) < 1024 or unit == "PiB":
            return f"{count:.0f} {unit}" if unit == "B" else f"{count:.1f} {unit}"
        count /= 1024
    return f"{count:.1f} EiB"  # pragma: no cover - unreachable


def check_memory(needed: float, what: str, change: str, *, available: int | None = None) -> None:
    """Refuse work whose arrays would not fit in the memory available.

    Parameters
    ----------
    needed : float
        Estimated bytes.
    what : str
        What needs them, e.g. ``"the trajectory of 1e9 s at dt = 0.001"``.
    change : str
        What to change to need less, e.g. ``"lower --seconds"``.
    available : int, optional
        Bytes available; :func:`available_bytes` by default. Unknown availability lets the work run.

    Raises
    ------
    InsufficientMemory
        If ``needed`` exceeds ``available``.
    """
    available = available_bytes() if available is None else available
    if available is not None and needed > available:
        raise InsufficientMemory(
            f"{what} needs about {format_bytes(needed)} of memory, but {format_bytes(available)} is available; {change}"
        )
