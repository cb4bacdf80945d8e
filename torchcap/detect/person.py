"""The person detector: letterbox, run the SSD model, decode, pick the person to track.

The frame is scaled (area interpolation) so that its long side fits the
detector's square input and padded with black; detections are mapped back to
image pixels (integer coordinates at pixel centres).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from torchcap.detect.roi import Roi, roi_from_points
from torchcap.detect.session import input_name, open_session, resolve_model
from torchcap.detect.spec import PersonDetectorSpec
from torchcap.detect.ssd import Candidates, decode_candidates, ssd_anchors, weighted_nms
from torchcap.errors import ConfigError, ShapeError


@dataclass(frozen=True)
class Detection:
    """One detected person in image pixels.

    BlazePose's detector boxes the face; the person's extent is the ``region``,
    the bounds of the landmark ROI its keypoints define.

    Attributes:
        score: Probability.
        box: ``(x0, y0, x1, y1)`` the detector's box.
        keypoints: ``(P, 2)`` detector keypoints.
        region: ``(x0, y0, x1, y1)`` the person's extent (default: ``box``).
        turn: Degrees clockwise the frame was turned when the detector found them
            (:func:`torchcap.detect.people.find_people`; 0: upright).
    """

    score: float
    box: tuple[float, float, float, float]
    keypoints: np.ndarray
    region: tuple[float, float, float, float] | None = None
    turn: int = 0

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """``region`` if known, else ``box``."""
        return self.region if self.region is not None else self.box

    @property
    def area(self) -> float:
        """Area of the person's extent in square pixels."""
        x0, y0, x1, y1 = self.extent
        return max(x1 - x0, 0.0) * max(y1 - y0, 0.0)

    @property
    def center(self) -> np.ndarray:
        """``(2,)`` centre of the person's extent."""
        x0, y0, x1, y1 = self.extent
        return np.array([(x0 + x1) / 2, (y0 + y1) / 2])

    def contains(self, point: Sequence[float] | np.ndarray) -> bool:
        """Whether ``(x, y)`` lies inside the person's extent."""
        x0, y0, x1, y1 = self.extent
        return x0 <= point[0] <= x1 and y0 <= point[1] <= y1


@dataclass(frozen=True)
class Letterbox:
    """How an image sits in the detector's square input.

    Attributes:
        size: Input side in pixels.
        left: Left padding in input pixels.
        top: Top padding in input pixels.
        scale_x: Input pixels per image pixel along x.
        scale_y: Input pixels per image pixel along y.
    """

    size: int
    left: int
    top: int
    scale_x: float
    scale_y: float

    def to_image(self, norm: np.ndarray) -> np.ndarray:
        """``(..., 2)`` normalised input coordinates to image pixels."""
        px = np.asarray(norm, dtype=np.float64) * self.size  # pixel-edge coordinates
        x = (px[..., 0] - self.left) / self.scale_x - 0.5
        y = (px[..., 1] - self.top) / self.scale_y - 0.5
        return np.stack([x, y], axis=-1)


def letterbox(image: np.ndarray, size: int) -> tuple[np.ndarray, Letterbox]:
    """Fit ``image`` into a black ``size x size`` square, centred, aspect kept.

    Args:
        image: ``(H, W, 3)`` uint8 image.
        size: Square side in pixels.

    Returns:
        The ``(size, size, 3)`` square and its :class:`Letterbox`.
    """
    h, w = image.shape[:2]
    s = size / max(h, w)
    rw, rh = max(1, round(w * s)), max(1, round(h * s))
    small = cv2.resize(image, (rw, rh), interpolation=cv2.INTER_AREA)
    out = np.zeros((size, size, 3), dtype=image.dtype)
    left, top = (size - rw) // 2, (size - rh) // 2
    out[top : top + rh, left : left + rw] = small
    return out, Letterbox(size, left, top, rw / w, rh / h)


def select_person(detections: Sequence[Detection],
                  prefer: Sequence[float] | None = None) -> Detection | None:
    """The person to track.

    Args:
        detections: Candidates.
        prefer: A point ``(x, y)`` in pixels (``--person``, or where the tracked person
            was last seen): the detection whose extent contains it, nearest centre first;
            if none contains it, the nearest centre. ``None``: the largest extent.

    Returns:
        The chosen detection, or ``None`` when there is none.
    """
    if not detections:
        return None
    if prefer is None:
        return max(detections, key=lambda d: d.area)
    p = np.asarray(prefer, dtype=np.float64)
    inside = [d for d in detections if d.contains(prefer)]
    pool = inside or list(detections)
    return min(pool, key=lambda d: float(np.linalg.norm(d.center - p)))


class PersonDetector:
    """BlazePose-style SSD person detector on an onnxruntime session.

    Args:
        spec: The person detector spec.
        session: An onnxruntime session of its model.

    Raises:
        ConfigError: If the model's outputs do not look like SSD scores and regressors.
    """

    def __init__(self, spec: PersonDetectorSpec, session: Any) -> None:
        self.spec = spec
        self.session = session
        self.anchors = ssd_anchors(spec.input_size, spec.strides, spec.anchors_per_layer)
        self.input_name = input_name(session, 0, "person detector")
        want = 4 + 2 * spec.num_keypoints
        outs = session.get_outputs()
        self._score_idx = self._reg_idx = -1
        for i, o in enumerate(outs):
            last = o.shape[-1] if o.shape else None
            if last == 1 and self._score_idx < 0:
                self._score_idx = i
            elif last == want and self._reg_idx < 0:
                self._reg_idx = i
        if self._score_idx < 0 or self._reg_idx < 0:
            listing = ", ".join(f"{o.name} {o.shape}" for o in outs)
            raise ConfigError(f"person detector: expected outputs (N, A, 1) scores and "
                              f"(N, A, {want}) regressors, got {listing}")

    @classmethod
    def from_spec(cls, spec: PersonDetectorSpec, models_dir: str | os.PathLike[str] | None = None,
                  *, threads: int | None = None,
                  log: Callable[[str], Any] = print) -> PersonDetector:
        """Open the detector model (installing it on first use); its threads do not spin."""
        path = resolve_model(spec.model, models_dir, log=log)
        return cls(spec, open_session(path, threads, spinning=False))

    def preprocess(self, image: np.ndarray) -> tuple[np.ndarray, Letterbox]:
        """``(1, 3, S, S)`` RGB input in the spec's value range, and its letterbox."""
        if image.ndim != 3 or image.shape[2] != 3:
            raise ShapeError(f"image must have shape (H, W, 3), got {image.shape}")
        square, lb = letterbox(image, self.spec.input_size)
        lo, hi = self.spec.value_range
        rgb = square[..., ::-1].astype(np.float32) * np.float32((hi - lo) / 255.0) + np.float32(lo)
        return np.ascontiguousarray(rgb.transpose(2, 0, 1)[None]), lb

    def candidates(self, image: np.ndarray) -> tuple[Candidates, Letterbox]:
        """Run the model; merged candidates in normalised input coordinates."""
        tensor, lb = self.preprocess(image)
        outs = self.session.run(None, {self.input_name: tensor})
        cands = decode_candidates(outs[self._score_idx][0], outs[self._reg_idx][0], self.anchors,
                                  self.spec.input_size, min_score=self.spec.min_score,
                                  score_clip=self.spec.score_clip)
        return weighted_nms(cands, self.spec.iou), lb

    def __call__(self, image: np.ndarray) -> list[Detection]:
        """Detect people in a ``(H, W, 3)`` BGR uint8 image, best first."""
        cands, lb = self.candidates(image)
        out = []
        for s, b, k in zip(cands.scores, cands.boxes, cands.keypoints, strict=True):
            corners = lb.to_image(b.reshape(2, 2))
            box = (float(corners[0, 0]), float(corners[0, 1]), float(corners[1, 0]),
                   float(corners[1, 1]))
            kps = lb.to_image(k)
            region = self._roi_from_keypoints(kps, 1.0).box()
            out.append(Detection(float(s), box, kps, region))
        return out

    def roi(self, detection: Detection, aspect: float = 1.0) -> Roi:
        """The landmark ROI of a detection (keypoints ``center`` and ``scale_point``)."""
        return self._roi_from_keypoints(detection.keypoints, aspect)

    def _roi_from_keypoints(self, kp: np.ndarray, aspect: float) -> Roi:
        return roi_from_points(kp[self.spec.center], kp[self.spec.scale_point],
                               self.spec.roi_scale, aspect)
