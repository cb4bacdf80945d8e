"""Who the tracked person is: a torso colour model and a motion prediction.

Appearance is a colour histogram of the torso: the quadrilateral between the
shoulders and hips of the landmarks, warped to a small upright patch, binned in
HSV (hue x saturation x value), each bin spread a little over its neighbours,
normalised to sum 1. Two histograms are compared
by the Bhattacharyya distance (0: the same colours, 1: no colour in common;
``cv2.HISTCMP_BHATTACHARYYA``). The subject's model is updated slowly (an
exponential moving average) on frames that pass the checks, so lighting may
drift but a bystander never becomes the model in one frame.

Motion is the last accepted ROI centre plus its velocity (frames where the
subject was not seen extrapolate it, damped), with a gate that widens with the
frames since the subject was last seen.

Example:
    >>> import numpy as np
    >>> patch = np.zeros((40, 40, 3), np.uint8); patch[:] = (0, 0, 200)   # red, BGR
    >>> quad = np.array([[5.0, 5.0], [30.0, 5.0], [30.0, 30.0], [5.0, 30.0]])
    >>> h = torso_histogram(patch, quad)
    >>> round(float(h.sum()), 6), round(appearance_distance(h, h), 6)
    (1.0, 0.0)
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from torchcap.errors import ShapeError

Point = Sequence[float] | np.ndarray
"""An ``(x, y)`` position in pixels."""

HIST_BINS = (12, 4, 4)
"""Hue, saturation and value bins of the torso histogram."""

PATCH_SIZE = (16, 24)
"""``(width, height)`` of the upright torso patch the histogram is taken from, pixels."""

TORSO_NAMES = ("left_shoulder", "right_shoulder", "right_hip", "left_hip")
"""Landmarks whose quadrilateral is the torso (by keypoint name in the detector spec)."""

TORSO_SHRINK = 0.15
"""The quadrilateral is shrunk by this fraction towards its centre: the patch stays on the
shirt when the landmarks sit on the body's outline."""


def torso_quad(points: np.ndarray, indices: Sequence[int] | None) -> np.ndarray | None:
    """The torso quadrilateral ``(4, 2)`` from ``(L, 2)`` landmarks, or ``None`` if unusable.

    Args:
        points: Landmark pixels.
        indices: Indices of :data:`TORSO_NAMES` in ``points``, or ``None`` when the detector
            has no such keypoints.

    Returns:
        Corners (left shoulder, right shoulder, right hip, left hip), shrunk by
        :data:`TORSO_SHRINK`; ``None`` when a corner is not finite or the quad is degenerate.
    """
    if indices is None:
        return None
    quad = np.asarray(points, dtype=np.float64)[list(indices)]
    if not np.isfinite(quad).all():
        return None
    centre = quad.mean(axis=0)
    quad = centre + (1.0 - TORSO_SHRINK) * (quad - centre)
    d1, d2 = quad[2] - quad[0], quad[3] - quad[1]
    if abs(d1[0] * d2[1] - d1[1] * d2[0]) < 4.0:  # area (x2) under 2 px^2: nothing to see
        return None
    return quad


def torso_histogram(frame: np.ndarray, quad: np.ndarray) -> np.ndarray:
    """HSV histogram of the torso patch, flattened, summing to 1.

    Args:
        frame: ``(H, W, 3)`` BGR uint8 image.
        quad: ``(4, 2)`` corners (top-left, top-right, bottom-right, bottom-left of the patch).

    Returns:
        ``(prod(HIST_BINS),)`` float32.

    Raises:
        ShapeError: If ``frame`` is not ``(H, W, 3)`` or ``quad`` not ``(4, 2)``.
    """
    if frame.ndim != 3 or frame.shape[2] != 3:
        raise ShapeError(f"frame must have shape (H, W, 3), got {frame.shape}")
    q = np.asarray(quad, dtype=np.float32)
    if q.shape != (4, 2):
        raise ShapeError(f"quad must have shape (4, 2), got {q.shape}")
    pw, ph = PATCH_SIZE
    dst = np.array([[0, 0], [pw - 1, 0], [pw - 1, ph - 1], [0, ph - 1]], dtype=np.float32)
    m = cv2.getPerspectiveTransform(q, dst)
    patch = cv2.warpPerspective(frame, m, (pw, ph), flags=cv2.INTER_AREA,
                                borderMode=cv2.BORDER_REPLICATE)
    hsv = cv2.cvtColor(patch, cv2.COLOR_BGR2HSV)
    hist = cv2.calcHist([hsv], [0, 1, 2], None, list(HIST_BINS), [0, 180, 0, 256, 0, 256])
    hist = _soften(hist.astype(np.float32)).reshape(-1)
    return hist / max(float(hist.sum()), 1e-12)


def _soften(hist: np.ndarray) -> np.ndarray:
    """Spread each bin over its neighbours (1/4, 1/2, 1/4 per axis; hue wraps round).

    A colour near a bin edge then counts in both bins, so that a small change of
    light does not move it to a bin the model has never seen.
    """
    out = hist
    for axis in range(3):
        if axis == 0:
            prev, nxt = np.roll(out, 1, axis=0), np.roll(out, -1, axis=0)
        else:
            pad = np.concatenate([out.take([0], axis=axis), out, out.take([-1], axis=axis)],
                                 axis=axis)
            n = out.shape[axis]
            prev, nxt = pad.take(range(0, n), axis=axis), pad.take(range(2, n + 2), axis=axis)
        out = 0.5 * out + 0.25 * (prev + nxt)
    return out


def appearance_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Bhattacharyya distance of two histograms, in ``[0, 1]``."""
    d = cv2.compareHist(np.asarray(a, np.float32), np.asarray(b, np.float32),
                        cv2.HISTCMP_BHATTACHARYYA)
    return float(min(max(d, 0.0), 1.0))


@dataclass(frozen=True)
class IdentityOptions:
    """How strictly the tracker holds on to its subject (``subject`` section of the config).

    Attributes:
        max_appearance: Largest Bhattacharyya distance of the torso histogram from the
            subject's model that still counts as the subject.
        appearance_rate: Weight of each accepted frame in the model's moving average.
        motion_gate: A re-detection must lie within this many ROI sizes of the predicted
            centre ...
        motion_growth: ... plus this many ROI sizes per frame since the subject was last seen.
        reacquire_after: After this many frames unseen, a person who passes the appearance
            check is taken back wherever they are (the subject left the frame and returned).
    """

    max_appearance: float = 0.7
    appearance_rate: float = 0.05
    motion_gate: float = 0.5
    motion_growth: float = 0.05
    reacquire_after: int = 15


class Identity:
    """The subject's appearance model and predicted position.

    Args:
        histogram: The first torso histogram (``None``: taken from the first accepted frame
            that has one).
        center: ``(x, y)`` ROI centre where it was taken, pixels.
        size: ROI size there, pixels.
        frame: Frame index.
        options: The gates.
    """

    def __init__(self, histogram: np.ndarray | None, center: Point, size: float,
                 frame: int, options: IdentityOptions | None = None) -> None:
        self.options = options or IdentityOptions()
        self.histogram = None if histogram is None else np.asarray(histogram,
                                                                   dtype=np.float32).copy()
        self.center = np.asarray(center, dtype=np.float64).copy()
        self.velocity = np.zeros(2)
        self.size = float(size)
        self.frame = int(frame)

    def distance(self, histogram: np.ndarray | None) -> float:
        """Appearance distance of a histogram from the model.

        1 for ``None``; 0 while the model has no histogram yet.
        """
        if self.histogram is None:
            return 0.0
        if histogram is None:
            return 1.0
        return appearance_distance(self.histogram, histogram)

    def looks_like(self, histogram: np.ndarray | None) -> bool:
        """Whether a torso histogram passes the appearance check.

        ``None`` (no torso) fails, unless the model has no histogram yet.
        """
        return self.distance(histogram) <= self.options.max_appearance

    def unseen(self, frame: int) -> int:
        """Frames between ``frame`` and the last accepted one.

        Either way: a subject chosen at a later frame is looked for before it.
        """
        return abs(int(frame) - self.frame)

    def predict(self, frame: int) -> np.ndarray:
        """``(2,)`` predicted ROI centre at ``frame`` (velocity damped by half per frame lost)."""
        k = self.unseen(frame)
        damp = sum(0.5 ** i for i in range(k))
        return self.center + self.velocity * damp

    def gate(self, frame: int) -> float:
        """Radius (pixels) around :meth:`predict` within which a re-detection may be the subject."""
        o = self.options
        return self.size * (o.motion_gate + o.motion_growth * self.unseen(frame))

    def near(self, center: Point, frame: int) -> bool:
        """Whether a position passes the motion gate at ``frame``."""
        d = float(np.linalg.norm(np.asarray(center, dtype=np.float64) - self.predict(frame)))
        return d <= self.gate(frame)

    def accepts(self, histogram: np.ndarray | None, center: Point, frame: int) -> bool:
        """The re-acquisition rule.

        The appearance check, and the motion gate unless the subject has been unseen
        for ``reacquire_after`` frames. Failing both never passes.
        """
        if not self.looks_like(histogram):
            return False
        return self.near(center, frame) or self.unseen(frame) >= self.options.reacquire_after

    def update(self, histogram: np.ndarray | None, center: Point, size: float,
               frame: int) -> None:
        """Take an accepted frame: move the model towards its histogram, follow its motion."""
        c = np.asarray(center, dtype=np.float64)
        k = int(frame) - self.frame  # < 0 before a subject chosen at a later frame
        self.velocity = (c - self.center) / k if 0 < k <= 2 else np.zeros(2)
        self.center, self.size, self.frame = c, float(size), int(frame)
        if histogram is not None and self.histogram is None:
            self.histogram = np.asarray(histogram, dtype=np.float32).copy()
        elif histogram is not None and self.histogram is not None:
            a = self.options.appearance_rate
            self.histogram = ((1.0 - a) * self.histogram + a * histogram).astype(np.float32)
            self.histogram /= max(float(self.histogram.sum()), 1e-12)

