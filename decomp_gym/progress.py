"""Progress bars on stderr for long CLI work (tqdm), silent when disabled or not a terminal."""

from __future__ import annotations

import sys
from contextlib import contextmanager
from typing import Iterator

from tqdm import tqdm

__all__ = ["progress_bar"]


class _Bar(tqdm):
    def update_to(self, done: float) -> None:
        """Move the bar to an absolute position."""
        self.update(done - self.n)


@contextmanager
def progress_bar(total: float | None, description: str, unit: str = "it", enabled: bool = True) -> Iterator[_Bar]:
    """A tqdm bar on stderr with ``update_to(done)``; ``enabled=False`` hides it."""
    bar = _Bar(total=total, desc=description, unit=unit, unit_scale=True, file=sys.stderr, disable=not enabled, dynamic_ncols=True, leave=False)
    try:
        yield bar
    finally:
        bar.close()
