"""A small progress bar on stderr (no dependency).

On a terminal it redraws one line at most every 0.2 s; otherwise it prints a
line at every 10 % so logs stay short.
"""

from __future__ import annotations

import sys
import time
from typing import TextIO

_BAR = 24
_REDRAW_S = 0.2


class Progress:
    """Progress over ``total`` items (``None``: unknown total).

    Args:
        total: Expected number of items.
        label: Text before the bar.
        stream: Where to draw (default ``sys.stderr``).
        enabled: Draw at all.
    """

    def __init__(self, total: int | None, label: str = "", *, stream: TextIO | None = None,
                 enabled: bool = True) -> None:
        self.total = total if total and total > 0 else None
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.done = 0
        self._t0 = time.perf_counter()
        self._last = 0.0
        self._last_decile = -1

    def line(self) -> str:
        """The current progress line."""
        dt = max(time.perf_counter() - self._t0, 1e-9)
        rate = self.done / dt
        if self.total:
            frac = min(1.0, self.done / self.total)
            fill = int(round(frac * _BAR))
            eta = (self.total - self.done) / rate if rate > 0 else float("inf")
            eta_s = f"{eta:4.0f} s" if eta != float("inf") else "   ? s"
            return (f"{self.label} [{'#' * fill}{'.' * (_BAR - fill)}] {self.done}/{self.total} "
                    f"{100 * frac:3.0f}%  {rate:5.1f} fps  eta {eta_s}")
        return f"{self.label} {self.done} frames  {rate:5.1f} fps"

    def advance_to(self, done: int, total: int) -> None:
        """Set the total and advance to ``done`` items: a ``progress(done, total)`` callback."""
        self.total = total if total and total > 0 else None
        self.update(done - self.done)

    def update(self, n: int = 1) -> None:
        """Advance by ``n`` items."""
        self.done += n
        if not self.enabled:
            return
        now = time.perf_counter()
        if self.tty:
            if now - self._last >= _REDRAW_S:
                self._last = now
                self.stream.write("\r" + self.line())
                self.stream.flush()
        elif self.total:
            decile = int(10 * self.done / self.total)
            if decile > self._last_decile:
                self._last_decile = decile
                self.stream.write(self.line() + "\n")
                self.stream.flush()

    def close(self) -> None:
        """Draw the final state and end the line."""
        if not self.enabled:
            return
        if self.tty:
            self.stream.write("\r" + self.line() + "\n")
        elif not self.total:
            self.stream.write(self.line() + "\n")
        self.stream.flush()
