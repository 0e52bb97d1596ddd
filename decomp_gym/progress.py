"""The one progress bar of the package: tqdm on stderr, silent when disabled (or, by choice, when not a terminal).

Every bar is made here (:func:`new_bar`, or :func:`progress_bar` as a context manager), so all long work
looks and behaves alike; the search hook :func:`decomp_gym.agents.tqdm_progress` draws on it too.

A long DP solve that is followed from a log rather than a terminal can print whole lines instead
(:func:`solve_progress_lines`, a ``progress`` callback of :func:`~decomp_gym.synthesis.solve`).

On a terminal a bar redraws itself in place. Shown on a stderr that is not a terminal (a log file, a batch
job's output), it is a :class:`LineBar` instead: a whole line every :data:`LINE_SECONDS` while the work runs,
whether or not it advanced, and one when it ends, so a log reads as a steady series of progress lines
rather than one line of carriage returns.
"""

from __future__ import annotations

import math
import os
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import TYPE_CHECKING

from tqdm.auto import tqdm

if TYPE_CHECKING:
    from .synthesis.solver import SolveProgress

__all__ = ["LINE_SECONDS", "LineBar", "new_bar", "progress_bar", "solve_progress_lines"]

LINE_SECONDS = 10.0
"""Seconds between the lines of a :class:`LineBar`."""


class _Bar(tqdm):
    def update_to(self, done: float) -> None:
        """Move the bar to an absolute position."""
        self.update(done - self.n)


class LineBar:
    """Progress as whole lines on a stream that is not a terminal: tqdm's meter every :data:`LINE_SECONDS`
    (from a daemon thread, so a long step still shows the time going by) and once more on :meth:`close`.

    It has the part of the tqdm interface the package uses: ``n``, ``total``, :meth:`update`, :meth:`update_to`,
    :meth:`set_postfix_str`, :meth:`write` and :meth:`close`.
    """

    def __init__(self, total: float | None, description: str, unit: str, file, unit_scale: bool = False) -> None:
        self.total, self.desc, self.unit, self.fp, self.unit_scale = total, description, unit, file, unit_scale
        self.n = 0
        self.postfix = ""
        self.start = time.monotonic()
        self._lock = threading.Lock()
        self._closed = threading.Event()
        threading.Thread(target=self._tick, name="progress-lines", daemon=True).start()

    def _tick(self) -> None:
        while not self._closed.wait(LINE_SECONDS):
            self._line()

    def _line(self) -> None:
        meter = tqdm.format_meter(
            self.n,
            self.total,
            time.monotonic() - self.start,
            prefix=self.desc,
            unit=self.unit,
            unit_scale=self.unit_scale,
            postfix=self.postfix or None,
            ascii=True,  # a log may not be UTF-8
        )
        with self._lock:
            try:
                self.fp.write(meter + "\n")
                self.fp.flush()
            except (OSError, ValueError):  # the stream went away: progress is not worth an error
                pass

    def update(self, count: float = 1) -> None:
        """Advance by ``count``."""
        self.n += count

    def update_to(self, done: float) -> None:
        """Move to an absolute position."""
        self.n = done

    def set_postfix_str(self, text: str = "", refresh: bool = True) -> None:
        """The text after the meter."""
        self.postfix = text

    def write(self, text: str, file=None, end: str = "\n") -> None:
        """A line of its own (a finished node, say), between the meter lines."""
        with self._lock:
            (file or self.fp).write(text + end)

    def close(self) -> None:
        """Stop the lines; the last one shows where the work ended."""
        if not self._closed.is_set():
            self._closed.set()
            self._line()


def new_bar(
    total: float | None, description: str, unit: str = "it", enabled: bool | None = True, **options
) -> _Bar | LineBar:
    """A tqdm bar on stderr with ``update_to(done)`` (a :class:`LineBar` where stderr is not a terminal and the
    bar is to be shown); close it when done.

    Parameters
    ----------
    total : float or None
        Where the bar ends (None: a counter).
    description : str
        The label before the bar.
    unit : str
        What is counted.
    enabled : bool or None
        ``False`` hides the bar; ``None`` hides it when stderr is not a terminal; ``True`` shows it, as lines
        (:class:`LineBar`) where stderr is not a terminal.
    **options
        Other tqdm options (``leave``, ``bar_format``, ``unit_scale``, ...), over the defaults
        ``unit_scale=True, dynamic_ncols=True, leave=False``.
    """
    settings = {"unit_scale": True, "dynamic_ncols": True, "leave": False, **options}
    if enabled and not _terminal(sys.stderr):
        return LineBar(total, description, unit, sys.stderr, unit_scale=bool(settings["unit_scale"]))
    return _Bar(
        total=total,
        desc=description,
        unit=unit,
        file=sys.stderr,
        disable=None if enabled is None else not enabled,
        **settings,
    )


def _terminal(stream) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):  # closed, or not a file
        return False


@contextmanager
def progress_bar(
    total: float | None, description: str, unit: str = "it", enabled: bool | None = True, **options
) -> Iterator[_Bar | LineBar]:
    """:func:`new_bar` as a context manager that closes the bar."""
    bar = new_bar(total, description, unit, enabled, **options)
    try:
        yield bar
    finally:
        bar.close()


def solve_progress_lines(prefix: str = "", every: float = LINE_SECONDS, file=None) -> Callable[[SolveProgress], None]:
    """A ``progress`` callback of :func:`~decomp_gym.synthesis.solve` that prints a line per finished node, and
    per iteration once ``every`` seconds have passed since the last line, so that a long solve read from a log,
    or stopped by hand, says how far it got.

    Parameters
    ----------
    prefix : str
        Text before each line (an indent, a label).
    every : float
        Seconds between two iteration lines (0: every iteration); a finished node always prints.
    file : file-like, optional
        Where the lines go (default: ``sys.stderr`` at the time of each line).

    Returns
    -------
    callable
        ``report(event)``. A line reads ``{prefix}node 2/5 iteration 7 (stable 1), change 0.031, searched 42.0% of
        the grid: 12 s wall, 20 s CPU`` (``finished`` in place of the iteration's figures once the node is done;
        figures that are not known, NaN, left out); wall and CPU seconds (this process's and its waited-for
        children's) count from this call.
    """
    start, cpu0 = time.perf_counter(), _cpu_seconds()
    last = start

    def report(event: SolveProgress) -> None:
        nonlocal last
        now = time.perf_counter()
        if not event.finished and now - last < every:
            return
        last = now
        what = "finished" if event.finished else f"iteration {event.iteration} (stable {event.stable})"
        if not event.finished and math.isfinite(event.policy_change):
            what += f", change {event.policy_change:.2g}"
        if not event.finished and math.isfinite(event.searched):
            what += f", searched {event.searched:.1%} of the grid"
        print(
            f"{prefix}node {event.index + 1}/{event.num_nodes} {what}: {now - start:.0f} s wall, "
            f"{_cpu_seconds() - cpu0:.0f} s CPU",
            file=file or sys.stderr,
            flush=True,
        )

    return report


def _cpu_seconds() -> float:
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system
