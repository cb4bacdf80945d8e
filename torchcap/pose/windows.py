"""Overlapping frame windows and their linear blending.

The batch stage solves windows of ``window`` frames that overlap by ``overlap``
frames; consecutive windows start ``window - overlap`` frames apart and the
last one ends at the last frame (it may be shorter). In an overlap the two
solutions are blended linearly: the earlier window's weight falls from 1 to 0
across the shared frames.

Example:
    >>> window_spans(120, 50, 10)
    [(0, 50), (40, 90), (80, 120)]
    >>> window_spans(30, 50, 10)
    [(0, 30)]
"""

from __future__ import annotations

import numpy as np

from torchcap.errors import ConfigError


def window_spans(num_frames: int, window: int, overlap: int) -> list[tuple[int, int]]:
    """``(start, stop)`` of every window, covering ``0..num_frames``.

    Args:
        num_frames: ``N >= 1``.
        window: Frames per window, ``>= 2``.
        overlap: Frames shared by consecutive windows, ``0 <= overlap < window``.

    Returns:
        Half-open spans in order; a clip shorter than one window is one span,
        and the last window may be shorter than ``window``.

    Raises:
        ConfigError: On invalid sizes.
    """
    if num_frames < 1:
        raise ConfigError(f"need at least 1 frame, got {num_frames}")
    if window < 2 or not 0 <= overlap < window:
        raise ConfigError(f"pose.window must be >= 2 and 0 <= pose.overlap < window, got "
                          f"window={window}, overlap={overlap}")
    step = window - overlap
    spans = []
    start = 0
    while True:
        stop = min(start + window, num_frames)
        spans.append((start, stop))
        if stop >= num_frames:
            return spans
        start += step


def blend_weights(spans: list[tuple[int, int]], num_frames: int) -> np.ndarray:
    """Per-window weights ``(W, N)``: 1 inside, linear ramps across overlaps, summing to 1.

    In the frames shared by windows ``i`` and ``i + 1``, window ``i + 1``'s weight
    rises as ``(k + 1) / (m + 1)`` for the ``k``-th of ``m`` shared frames.
    """
    w = np.zeros((len(spans), num_frames))
    for i, (a, b) in enumerate(spans):
        w[i, a:b] = 1.0
    for i in range(len(spans) - 1):
        a, _ = spans[i + 1]
        b = spans[i][1]
        m = b - a
        if m <= 0:
            continue
        ramp = (np.arange(m) + 1.0) / (m + 1.0)
        w[i + 1, a:b] = ramp
        w[i, a:b] = 1.0 - ramp
    return w
