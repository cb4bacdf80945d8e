"""Picking the frames of an orbit video to reconstruct: sharp ones, spread evenly over time.

:func:`pick_frames` splits the clip into ``count`` equal spans of time and keeps
the sharpest frame of each (:func:`sharpness`: the variance of the Laplacian of
the grey image at a fixed working width, so that clips of any size compare
alike). Motion blur and defocus lower the variance; spreading by time spreads
the views over the orbit when the camera moves at a roughly steady pace.

Example:
    >>> import numpy as np
    >>> flat = np.full((40, 60, 3), 128, np.uint8)
    >>> edges = flat.copy(); edges[:, ::4] = 255
    >>> sharpness(edges) > sharpness(flat)
    True
    >>> pick_spans(10, 3)
    [(0, 3), (3, 7), (7, 10)]
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import cv2
import numpy as np

from torchcap.errors import ConfigError, InputFileError

WORK_WIDTH = 640
"""Frames are measured at this width (the aspect ratio kept)."""

MIN_FRAMES = 8
"""Fewest frames a template can be built from."""


def sharpness(frame: np.ndarray) -> float:
    """The variance of the Laplacian of the grey frame at :data:`WORK_WIDTH` pixels wide.

    Args:
        frame: ``(H, W, 3)`` uint8 (BGR or RGB: the weights barely differ) or ``(H, W)`` grey.
    """
    img = np.asarray(frame)
    grey = img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    h, w = grey.shape[:2]
    if w > WORK_WIDTH:
        grey = cv2.resize(grey, (WORK_WIDTH, max(1, round(h * WORK_WIDTH / w))),
                          interpolation=cv2.INTER_AREA)
    return float(cv2.Laplacian(grey.astype(np.float32), cv2.CV_32F).var())


def pick_spans(num_frames: int, count: int) -> list[tuple[int, int]]:
    """``count`` contiguous spans ``[start, stop)`` splitting ``num_frames`` frames evenly."""
    edges = np.linspace(0, num_frames, count + 1).round().astype(int)
    return [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:], strict=True) if b > a]


@dataclass(frozen=True)
class FramePick:
    """The frames chosen for reconstruction.

    Attributes:
        indices: Chosen frame numbers, increasing.
        sharpness: Their sharpness.
        all_sharpness: Every frame's sharpness, ``(N,)``.
    """

    indices: list[int]
    sharpness: list[float]
    all_sharpness: np.ndarray


def pick_frames(frames: Iterable[np.ndarray], count: int = 60, *,
                num_frames: int | None = None) -> tuple[FramePick, dict[int, np.ndarray]]:
    """The sharpest frame of each of ``count`` equal spans of the clip, and those frames.

    Args:
        frames: The clip's frames, in order (uint8 ``(H, W, 3)``, as a frame source gives).
        count: Frames wanted (fewer when the clip is shorter).
        num_frames: The clip's length when known (then only the best frame of each
            span is kept in memory while reading); else every frame's sharpness is
            measured first and the clip read once more is not needed: the frames are
            kept until their span is decided.

    Returns:
        ``(pick, {frame number: frame})`` for the chosen frames.

    Raises:
        ConfigError: If ``count`` is below :data:`MIN_FRAMES`.
        InputFileError: If the clip has fewer than :data:`MIN_FRAMES` frames.
    """
    if count < MIN_FRAMES:
        raise ConfigError(f"at least {MIN_FRAMES} frames are needed to build a template, "
                          f"got --frames {count}")
    scores: list[float] = []
    kept: list[np.ndarray] = []
    if num_frames is not None and num_frames >= MIN_FRAMES:
        spans = pick_spans(num_frames, min(count, num_frames))
        best: dict[int, tuple[float, int, np.ndarray]] = {}
        span_of = np.zeros(num_frames, dtype=int)
        for k, (a, b) in enumerate(spans):
            span_of[a:b] = k
        for i, frame in enumerate(frames):
            if i >= num_frames:
                break
            s = sharpness(frame)
            scores.append(s)
            k = int(span_of[i])
            if k not in best or s > best[k][0]:
                best[k] = (s, i, np.array(frame, copy=True))
        n = len(scores)
        if n < MIN_FRAMES:
            raise InputFileError(f"the clip has {n} frames; a template needs at least "
                                 f"{MIN_FRAMES} (film a full circle around the actor)")
        chosen = sorted(best.values(), key=lambda x: x[1])
        pick = FramePick([c[1] for c in chosen], [c[0] for c in chosen], np.asarray(scores))
        return pick, {c[1]: c[2] for c in chosen}
    for frame in frames:
        scores.append(sharpness(frame))
        kept.append(np.array(frame, copy=True))
    n = len(scores)
    if n < MIN_FRAMES:
        raise InputFileError(f"the clip has {n} frames; a template needs at least {MIN_FRAMES} "
                             "(film a full circle around the actor)")
    idx = [a + int(np.argmax(scores[a:b])) for a, b in pick_spans(n, min(count, n))]
    pick = FramePick(idx, [scores[i] for i in idx], np.asarray(scores))
    return pick, {i: kept[i] for i in idx}


__all__ = ["MIN_FRAMES", "WORK_WIDTH", "FramePick", "pick_frames", "pick_spans", "sharpness"]
