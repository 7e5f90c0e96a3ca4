"""Progress reports on stderr: a tqdm bar on a terminal, plain lines in a redirected log.

tqdm redraws its bar with carriage returns, which fill a log file (``mfsim run s.toml 2> log``)
with one long line of partial bars. When stderr is not a terminal, :func:`progress_bar`
returns a :class:`LineProgress` instead: one complete line every ``interval`` seconds, and one
at the end.
"""

from __future__ import annotations

import sys
import time

from tqdm import tqdm


class LineProgress:
    """The part of tqdm's interface mfsim uses (update, set_postfix_str, close), as lines."""

    def __init__(
        self,
        total: int | None,
        *,
        initial: int = 0,
        unit: str = "it",
        desc: str | None = None,
        interval: float = 10.0,
        delay: float = 0.0,
        file=None,
    ):
        self.total, self.n, self.unit = total, initial, unit
        self.desc, self.interval, self.file = desc, interval, file or sys.stderr
        self.postfix = ""
        self._start = time.monotonic()
        # the first line after `delay` seconds (or one interval), then one every interval
        self._next = self._start + (delay if delay > 0 else interval)
        self._printed: int | None = None  # the count of the last line shown
        self._closed = False

    def _line(self) -> str:
        head = f"{self.desc}: " if self.desc else ""
        if self.total:
            body = f"{self.n}/{self.total} {self.unit}s ({100.0 * self.n / self.total:.0f} %)"
        else:
            body = f"{self.n} {self.unit}s"
        elapsed = time.monotonic() - self._start
        tail = f", {self.postfix}" if self.postfix else ""
        return f"{head}{body}, {elapsed:.0f} s{tail}"

    def _emit(self) -> None:
        print(self._line(), file=self.file, flush=True)
        self._printed = self.n

    def update(self, n: int = 1) -> None:
        self.n += n
        now = time.monotonic()
        if now >= self._next:
            self._next = now + self.interval
            self._emit()

    def set_postfix_str(self, s: str, refresh: bool = True) -> None:
        self.postfix = s

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self._printed is not None and self._printed != self.n:
            self._emit()  # a last line only where earlier ones were shown

    def __enter__(self) -> "LineProgress":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def progress_bar(
    total: int | None,
    *,
    enabled: bool = True,
    initial: int = 0,
    unit: str = "it",
    desc: str | None = None,
    delay: float = 0.0,
    interval: float = 10.0,
):
    """A tqdm bar on a terminal, :class:`LineProgress` otherwise; ``enabled=False``: silent.

    ``delay``: seconds before anything is shown (short tasks stay quiet).
    """
    stream = sys.stderr
    if not enabled:
        return tqdm(total=total, disable=True)
    isatty = getattr(stream, "isatty", None)
    if isatty is not None and isatty():
        return tqdm(
            total=total,
            initial=initial,
            unit=unit,
            desc=desc,
            dynamic_ncols=True,
            mininterval=0.5,
            leave=False,
            delay=delay,
            file=stream,
        )
    return LineProgress(
        total, initial=initial, unit=unit, desc=desc, interval=interval, delay=delay, file=stream
    )
