"""Frame-to-frame tracking of one person: detect, crop, regress, follow the ROI.

The rules (issue 4, MediaPipe's pose tracking):

- The person detector runs on the first frame and whenever the pose score drops
  below ``roi.min_score``; a drop re-runs the detector on the same frame at once,
  and the frame is kept if the new crop scores well enough.
- With several people, the tracker keeps the one chosen first: the largest box,
  or the box containing ``person=(x, y)``; after that, re-detection picks the
  detection nearest to where the tracked person was last seen.
- Between detections the next frame's ROI comes from this frame's landmarks
  (auxiliary landmarks C, S for BlazePose, else the confident keypoints' box).
- A spec without a person detector starts (and restarts) from the whole frame.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from torchcap.detect.person import PersonDetector, select_person
from torchcap.detect.regressor import CropLandmarks, JointRegressor, preprocess
from torchcap.detect.roi import (
    Roi,
    crop,
    crop_to_image,
    full_frame_roi,
    roi_from_box,
    roi_from_points,
    rotate_xy,
)
from torchcap.detect.seg_tta import augmentation_views, combine_views, scaled_roi
from torchcap.errors import ShapeError
from torchcap.timing import StageTimer

MIN_ROI_PIXELS = 8.0
"""An ROI smaller than this (pixels) means the track is lost."""


@dataclass(frozen=True)
class FramePose:
    """The tracked person in one frame (image pixels).

    Attributes:
        valid: Whether a person was found (pose score >= the spec's ``min_score``).
        score: Pose score of the best attempt (0 when nobody was detected).
        points: ``(L, 2)`` landmark positions, pixels; NaN when not valid.
        z: ``(L,)`` landmark depth in pixels relative to the hips (smaller = nearer), or
            ``None`` when the model has none; NaN when not valid.
        visibility: ``(L,)``; 0 when not valid.
        presence: ``(L,)``; 0 when not valid.
        world: ``(L3, 3)`` 3D landmarks in metres, axes aligned with the camera frame,
            or ``None``; NaN when not valid.
        roi: The crop used, or ``None`` when nobody was detected.
        segmentation: ``(h, w)`` person probability in the crop, or ``None``.
        detected: Whether the person detector ran on this frame.
    """

    valid: bool
    score: float
    points: np.ndarray
    z: np.ndarray | None
    visibility: np.ndarray
    presence: np.ndarray
    world: np.ndarray | None
    roi: Roi | None
    segmentation: np.ndarray | None
    detected: bool

    def invalidated(self) -> FramePose:
        """The same frame marked not valid, landmarks blanked (NaN / 0)."""
        nan = np.full_like(self.points, np.nan)
        return FramePose(
            valid=False, score=self.score, points=nan,
            z=None if self.z is None else np.full_like(self.z, np.nan),
            visibility=np.zeros_like(self.visibility), presence=np.zeros_like(self.presence),
            world=None if self.world is None else np.full_like(self.world, np.nan),
            roi=self.roi, segmentation=None, detected=self.detected)


def frame_pose(out: CropLandmarks, i: int, roi: Roi, min_score: float, rotate_world: bool,
               detected: bool) -> FramePose:
    """Map crop ``i`` of a regressor output to image pixels.

    Args:
        out: The regressor output.
        i: Index in the batch.
        roi: The ROI crop ``i`` was taken from.
        min_score: Validity threshold on the pose score.
        rotate_world: Undo the ROI angle on the world landmarks' x, y.
        detected: Whether the ROI came from the detector on this frame.

    Returns:
        The :class:`FramePose` (blanked when the score is below ``min_score``).
    """
    pts = crop_to_image(out.points[i], roi)
    z = None if out.z is None else out.z[i] * roi.size * roi.aspect
    world = None
    if out.world is not None:
        world = rotate_xy(out.world[i], roi.theta) if rotate_world else out.world[i].copy()
    seg = None if out.segmentation is None else out.segmentation[i]
    score = float(out.score[i])
    pose = FramePose(valid=bool(score >= min_score), score=score, points=pts, z=z,
                     visibility=np.asarray(out.visibility[i], dtype=np.float64),
                     presence=np.asarray(out.presence[i], dtype=np.float64), world=world,
                     roi=roi, segmentation=seg, detected=detected)
    return pose if pose.valid else pose.invalidated()


class PoseTracker:
    """Tracks one person through a sequence of frames.

    Args:
        regressor: The joint regressor.
        detector: The person detector, or ``None`` to start from the whole frame.
        person: ``(x, y)`` pixels picking the person to track on the first detection.
        timer: Accumulates stage times (``crop``, ``model``, ``decode_output``, ``detector``).
    """

    def __init__(self, regressor: JointRegressor, detector: PersonDetector | None = None, *,
                 person: Sequence[float] | None = None, timer: StageTimer | None = None) -> None:
        self.regressor = regressor
        self.detector = detector
        self.spec = regressor.spec
        self.timer = timer if timer is not None else StageTimer()
        self.person = None if person is None else (float(person[0]), float(person[1]))
        self.aspect = self.spec.input.width / self.spec.input.height
        self.reset()

    def reset(self) -> None:
        """Forget the track: the next frame starts with a detection."""
        self._roi: Roi | None = None
        self._last_seen: tuple[float, float] | None = self.person

    def detect_roi(self, frame: np.ndarray) -> Roi | None:
        """Run the person detector and return the chosen person's ROI (``None``: nobody).

        Without a person detector the ROI is the whole frame.
        """
        h, w = frame.shape[:2]
        if self.detector is None:
            inp = self.spec.input
            return full_frame_roi(w, h, inp.width, inp.height, inp.sample_offset)
        with self.timer.stage("detector"):
            found = self.detector(frame)
        chosen = select_person(found, self._last_seen)
        return None if chosen is None else self.detector.roi(chosen, self.aspect)

    def _landmarks(self, frame: np.ndarray, roi: Roi, detected: bool) -> FramePose:
        inp = self.spec.input
        with self.timer.stage("crop"):
            patch = crop(frame, roi, inp.width, inp.height, inp.sample_offset)
            tensor = preprocess(patch[None], self.spec)
        with self.timer.stage("model"):
            raw = self.regressor.run(tensor)
        with self.timer.stage("decode_output"):
            out = self.regressor.decode(raw)
            rotate = self.spec.world is not None and self.spec.world.rotate_with_roi
            pose = frame_pose(out, 0, roi, self.spec.roi.min_score, rotate, detected)
        if pose.valid and pose.segmentation is not None and self.spec.segmentation is not None:
            pose = self._augmented_segmentation(frame, roi, pose)
        return pose

    def _augmented_segmentation(self, frame: np.ndarray, roi: Roi, pose: FramePose) -> FramePose:
        """``pose`` with its person-probability map averaged over the spec's extra views."""
        seg_spec = self.spec.segmentation
        views = [] if seg_spec is None else augmentation_views(seg_spec.scales, seg_spec.flip)
        if not views or pose.segmentation is None:
            return pose
        inp = self.spec.input
        with self.timer.stage("crop"):
            patches = []
            for scale, mirrored in views:
                patch = crop(frame, scaled_roi(roi, scale), inp.width, inp.height,
                             inp.sample_offset)
                patches.append(patch[:, ::-1] if mirrored else patch)
            tensor = preprocess(np.stack(patches), self.spec)
        with self.timer.stage("segmentation_views"):
            extra = self.regressor.decode(self.regressor.run(tensor)).segmentation
        if extra is None:
            return pose
        with self.timer.stage("decode_output"):
            seg = combine_views(pose.segmentation, list(extra), roi, views)
        return dataclasses.replace(pose, segmentation=seg)

    def next_roi(self, pose: FramePose) -> Roi | None:
        """The ROI for the next frame from a valid pose, or ``None`` when it is unusable."""
        r = self.spec.roi
        if r.tracking == "auxiliary":
            roi = roi_from_points(pose.points[r.center], pose.points[r.scale_point], r.scale,
                                  self.aspect)
        else:
            k = self.spec.num_keypoints
            conf = pose.visibility[:k] * pose.presence[:k]
            good = pose.points[:k][conf >= r.min_visibility]
            if len(good) < 2:
                return None
            lo, hi = good.min(axis=0), good.max(axis=0)
            roi = roi_from_box(lo[0], lo[1], hi[0], hi[1], r.scale, self.aspect)
        if not all(math.isfinite(v) for v in roi[:4]) or roi.size < MIN_ROI_PIXELS:
            return None
        return roi

    def step(self, frame: np.ndarray) -> FramePose:
        """Process the next frame.

        Args:
            frame: ``(H, W, 3)`` BGR uint8 frame.

        Returns:
            The :class:`FramePose` of the tracked person.

        Raises:
            ShapeError: If the frame is not ``(H, W, 3)``.
        """
        if frame.ndim != 3 or frame.shape[2] != 3:
            raise ShapeError(f"frame must have shape (H, W, 3), got {frame.shape}")
        detected = self._roi is None
        roi = self.detect_roi(frame) if detected else self._roi
        if roi is None:
            self._roi = None
            return self.nobody()
        pose = self._landmarks(frame, roi, detected)
        if not pose.valid and not detected:
            again = self.detect_roi(frame)
            if again is not None:
                retry = self._landmarks(frame, again, True)
                pose = retry if retry.valid or retry.score > pose.score else pose
        self._roi = self.next_roi(pose) if pose.valid else None
        seen = self._roi if self._roi is not None else (pose.roi if pose.valid else None)
        if seen is not None:  # where re-detection looks first (BlazePose: the mid-hip)
            self._last_seen = (seen.cx, seen.cy)
        return pose

    def nobody(self) -> FramePose:
        """The blank :class:`FramePose` of a frame where nobody was detected."""
        n = self.spec.landmarks.count if self.spec.landmarks is not None else \
            self.spec.num_keypoints
        nan2 = np.full((n, 2), np.nan)
        has_z = self.spec.landmarks is not None and "z" in self.spec.landmarks.fields
        world = None
        if self.spec.world is not None:
            world = np.full((n, 3), np.nan)
        return FramePose(valid=False, score=0.0, points=nan2,
                         z=np.full(n, np.nan) if has_z else None, visibility=np.zeros(n),
                         presence=np.zeros(n), world=world, roi=None, segmentation=None,
                         detected=True)
