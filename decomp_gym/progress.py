"""The one progress bar of the package: tqdm on stderr, silent when disabled (or, by choice, when not a terminal).

Every bar is made here (:func:`new_bar`, or :func:`progress_bar` as a context manager), so all long work
looks and behaves alike; the search hook :func:`decomp_gym.agents.tqdm_progress` draws on it too.
"""

from __future__ import annotations

import sys
from collections.abc import Iterator
from contextlib import contextmanager

from tqdm.auto import tqdm

__all__ = ["new_bar", "progress_bar"]


class _Bar(tqdm):
    def update_to(self, done: float) -> None:
        """Move the bar to an absolute position."""
        self.update(done - self.n)


def new_bar(total: float | None, description: str, unit: str = "it", enabled: bool | None = True, **options) -> _Bar:
    """A tqdm bar on stderr with ``update_to(done)``; close it when done.

    Parameters
    ----------
    total : float or None
        Where the bar ends (None: a counter).
    description : str
        The label before the bar.
    unit : str
        What is counted.
    enabled : bool or None
        ``False`` hides the bar; ``None`` hides it when stderr is not a terminal.
    **options
        Other tqdm options (``leave``, ``bar_format``, ``unit_scale``, ...), over the defaults
        ``unit_scale=True, dynamic_ncols=True, leave=False``.
    """
    settings = {"unit_scale": True, "dynamic_ncols": True, "leave": False, **options}
    return _Bar(
        total=total,
        desc=description,
        unit=unit,
        file=sys.stderr,
        disable=None if enabled is None else not enabled,
        **settings,
    )


@contextmanager
def progress_bar(
    total: float | None, description: str, unit: str = "it", enabled: bool | None = True, **options
) -> Iterator[_Bar]:
    """:func:`new_bar` as a context manager that closes the bar."""
    bar = new_bar(total, description, unit, enabled, **options)
    try:
        yield bar
    finally:
        bar.close()
