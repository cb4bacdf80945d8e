"""Wall-clock accounting: per named stage (:class:`StageTimer`) and by laps (:class:`LapClock`).

Example:
    >>> t = StageTimer()
    >>> with t.stage("crop"):
    ...     pass
    >>> t.count("crop")
    1
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator

STAGES = ("decode", "crop", "model", "segmentation_views", "decode_output", "detector")
"""Stages of the detection pipeline, in processing order (``segmentation_views``: the extra
model runs of the person-probability map's test-time augmentation)."""


class StageTimer:
    """Accumulates seconds and call counts per named stage."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}
        self.calls: dict[str, int] = {}

    @contextlib.contextmanager
    def stage(self, name: str) -> Iterator[None]:
        """Time the enclosed block under ``name``."""
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.add(name, time.perf_counter() - t0)

    def add(self, name: str, seconds: float) -> None:
        """Add ``seconds`` to ``name`` and count one call."""
        self.seconds[name] = self.seconds.get(name, 0.0) + seconds
        self.calls[name] = self.calls.get(name, 0) + 1

    def count(self, name: str) -> int:
        """Calls recorded under ``name``."""
        return self.calls.get(name, 0)

    def ms_per(self, name: str, frames: int) -> float:
        """Milliseconds spent in ``name`` per frame over ``frames`` frames."""
        return 1000.0 * self.seconds.get(name, 0.0) / max(frames, 1)


class LapClock:
    """Adds the seconds since the previous lap to ``timings[name]`` (a no-op without a dict).

    Example:
        >>> spent: dict[str, float] = {}
        >>> clock = LapClock(spent)
        >>> clock.lap("work")
        >>> list(spent)
        ['work']
    """

    def __init__(self, timings: dict[str, float] | None) -> None:
        self.timings = timings
        self.last = time.perf_counter()

    def lap(self, name: str) -> None:
        """Charge the time since the previous lap (or since the clock started) to ``name``."""
        if self.timings is None:
            return
        now = time.perf_counter()
        self.timings[name] = self.timings.get(name, 0.0) + now - self.last
        self.last = now
