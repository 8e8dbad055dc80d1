"""The progress bar of long imports: tqdm on stderr, shown only when asked for and only once an
import has run for :data:`PROGRESS_DELAY` seconds (a quick import prints nothing).

A reader decorated with :func:`closes_bars` closes every bar it opened when it returns or
raises, so an error message never lands on a half-drawn bar's line.
"""

from __future__ import annotations

import functools
import sys

__all__ = ["PROGRESS_DELAY", "progress_bar", "closes_bars"]

#: Seconds an import runs before its bar appears.
PROGRESS_DELAY = 1.0

_open_bars: list = []


class _NoBar:
    def update(self, n: int = 1) -> None:
        pass

    def close(self) -> None:
        pass


class _Bar:
    """A tqdm bar that leaves the list of open bars when it is closed (by its user or by
    :func:`closes_bars`), so a long job that opens a bar per pass holds none of the old ones."""

    def __init__(self, bar):
        self._bar = bar

    def update(self, n: int = 1) -> None:
        self._bar.update(n)

    def close(self) -> None:
        _open_bars[:] = [b for b in _open_bars if b is not self]
        self._bar.close()


def progress_bar(enabled: bool, total: int, desc: str, unit: str):
    """A tqdm bar on stderr (``enabled``), else an object with the same ``update`` / ``close``."""
    if not enabled:
        return _NoBar()
    from tqdm import tqdm

    bar = _Bar(tqdm(total=total, desc=desc, unit=unit, file=sys.stderr, leave=False, delay=PROGRESS_DELAY,
                    dynamic_ncols=True))
    _open_bars.append(bar)
    return bar


def closes_bars(reader):
    """Decorator: the bars ``reader`` opens are closed when it returns or raises."""
    @functools.wraps(reader)
    def wrapper(*args, **kwargs):
        mark = len(_open_bars)
        try:
            return reader(*args, **kwargs)
        finally:
            while len(_open_bars) > mark:
                _open_bars.pop().close()
    return wrapper
