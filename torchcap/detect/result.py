"""Detection results: the per-frame arrays of ``torchcap detect`` and their ``.npz`` file.

Keys of the file (``N`` frames, ``K`` detector keypoints, 33 for BlazePose):

==============  ============  =====================================================
key             shape         meaning
==============  ============  =====================================================
``joints2d``    (N, 16, 2)    torchcap joints, image pixels
``conf2d``      (N, 16)       per-joint confidence (visibility x presence, mapped)
``joints3d``    (N, 16, 3)    root-relative joints, metres, pelvis at the origin,
                              camera-frame axes (x right, y down, z forward)
``joint_names`` (16,)         torchcap joint names
``keypoints2d`` (N, K, 3)     raw detector keypoints: x, y (pixels), visibility
``world33``     (N, K, 3)     raw 3D landmarks (metres, origin at mid-hip,
                              camera-frame axes after undoing the ROI angle)
``pose_score``  (N,)          pose score of the best attempt (0: nobody detected)
``valid``       (N,)          False where nobody was found
``fps``         ()            frames per second
``width``       ()            frame width, pixels
``height``      ()            frame height, pixels
``model_joints`` (16, 16)    optional: each detector joint as a combination of
                              torchcap's skeleton joints (identity if absent)
``segmentation`` (N, H', W')  optional: person probability, uint8 (0-255 = 0-1),
                              the frame scaled to a long side of at most 256
``reason``      (N,)          optional: ``tracked`` where valid, else why not:
                              ``not_found``, ``occluded`` or ``rejected_identity``
                              (:mod:`torchcap.detect.tracker`)
``subject_rule`` ()           optional: how the subject was chosen: ``auto``,
                              ``box`` (``--subject X,Y,W,H@F``), ``first`` (the
                              first person found) or ``point`` (``--person``)
``subject_box`` (4,)          optional: the chosen person's extent ``x, y, w, h``,
                              pixels, at ``subject_frame`` (NaN when not known)
``subject_frame`` ()          optional: the frame of the choice (-1 when not known)
==============  ============  =====================================================

Frames where nobody was found hold NaN positions and zero confidences,
visibilities and scores, never stale or made-up values.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from torchcap.atomic import atomic_path
from torchcap.detect.mapping import JointMapping
from torchcap.detect.roi import warp_to_image
from torchcap.detect.tracker import MISSING, NOT_FOUND, TRACKED, FramePose
from torchcap.errors import InputFileError
from torchcap.rig.joints import JOINT_NAMES

KEYS = ("joints2d", "conf2d", "joints3d", "joint_names", "keypoints2d", "world33", "pose_score",
        "valid", "fps", "width", "height")
OPTIONAL_KEYS = ("segmentation", "model_joints", "reason", "subject_rule", "subject_box",
                 "subject_frame")


@dataclass
class DetectionResult:
    """Per-frame detections (see the module docstring for the keys).

    Attributes:
        joints2d: ``(N, 16, 2)`` pixels.
        conf2d: ``(N, 16)``.
        joints3d: ``(N, 16, 3)`` metres, root-relative.
        joint_names: ``(16,)``.
        keypoints2d: ``(N, K, 3)``.
        world33: ``(N, K, 3)`` metres.
        pose_score: ``(N,)``.
        valid: ``(N,)`` bool.
        fps: Frames per second.
        width: Frame width.
        height: Frame height.
        segmentation: ``(N, H', W')`` uint8, or ``None``.
        model_joints: ``(16, 16)`` (see :class:`~torchcap.detect.mapping.JointMapping`),
            or ``None`` for the identity.
        reason: ``(N,)`` str, per-frame status, or ``None`` (files of older versions:
            :meth:`reasons` derives it from ``valid``).
        subject_rule: How the subject was chosen (``""``: not recorded).
        subject_box: ``(4,)`` ``x, y, w, h`` of the chosen person, or ``None``.
        subject_frame: Frame of the choice (``-1``: not known).
    """

    joints2d: np.ndarray
    conf2d: np.ndarray
    joints3d: np.ndarray
    joint_names: np.ndarray
    keypoints2d: np.ndarray
    world33: np.ndarray
    pose_score: np.ndarray
    valid: np.ndarray
    fps: float
    width: int
    height: int
    segmentation: np.ndarray | None = None
    model_joints: np.ndarray | None = None
    reason: np.ndarray | None = None
    subject_rule: str = ""
    subject_box: np.ndarray | None = None
    subject_frame: int = -1

    @property
    def num_frames(self) -> int:
        """``N``."""
        return int(self.valid.shape[0])

    def reasons(self) -> np.ndarray:
        """``(N,)`` per-frame status.

        :attr:`reason`, or ``tracked`` / ``not_found`` from ``valid`` when the file has none.
        """
        if self.reason is not None:
            return np.asarray(self.reason)
        return np.where(np.asarray(self.valid, dtype=bool), TRACKED, NOT_FOUND)

    def missing_counts(self) -> dict[str, int]:
        """Frames without the subject, by reason (every reason of :data:`MISSING`, 0 too)."""
        reasons = self.reasons()
        return {r: int(np.count_nonzero(reasons == r)) for r in MISSING}

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the ``.npz`` file atomically (compressed)."""
        arrays = {k: getattr(self, k) for k in KEYS}
        if self.segmentation is not None:
            arrays["segmentation"] = self.segmentation
        if self.model_joints is not None:
            arrays["model_joints"] = np.asarray(self.model_joints)
        if self.reason is not None:
            arrays["reason"] = np.asarray(self.reason, dtype=str)
        if self.subject_rule:
            arrays["subject_rule"] = np.array(self.subject_rule)
            box = self.subject_box if self.subject_box is not None else np.full(4, np.nan)
            arrays["subject_box"] = np.asarray(box, dtype=np.float64)
            arrays["subject_frame"] = np.int64(self.subject_frame)
        with atomic_path(path) as tmp, tmp.open("wb") as f:
            np.savez_compressed(f, **arrays)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> DetectionResult:
        """Read a file written by :meth:`save`.

        Raises:
            InputFileError: If the file is missing or lacks keys.
        """
        p = Path(path)
        if not p.is_file():
            raise InputFileError(f"{p}: no such detection file")
        with np.load(p, allow_pickle=False) as z:
            missing = [k for k in KEYS if k not in z.files]
            if missing:
                raise InputFileError(f"{p}: not a torchcap detection file (lacks "
                                     f"{', '.join(missing)})")
            d = {k: z[k] for k in KEYS}
            seg = z["segmentation"] if "segmentation" in z.files else None
            model = z["model_joints"] if "model_joints" in z.files else None
            reason = z["reason"] if "reason" in z.files else None
            rule = str(z["subject_rule"]) if "subject_rule" in z.files else ""
            box = z["subject_box"] if "subject_box" in z.files else None
            sframe = int(z["subject_frame"]) if "subject_frame" in z.files else -1
        if model is not None and model.shape != (16, 16):
            raise InputFileError(f"{p}: model_joints must have shape (16, 16), got {model.shape}")
        n = d["valid"].shape[0]
        if reason is not None and reason.shape != (n,):
            raise InputFileError(f"{p}: reason must have shape ({n},), got {reason.shape}")
        if box is not None and box.shape != (4,):
            raise InputFileError(f"{p}: subject_box must have shape (4,), got {box.shape}")
        return cls(joints2d=d["joints2d"], conf2d=d["conf2d"], joints3d=d["joints3d"],
                   joint_names=d["joint_names"], keypoints2d=d["keypoints2d"],
                   world33=d["world33"], pose_score=d["pose_score"], valid=d["valid"],
                   fps=float(d["fps"]), width=int(d["width"]), height=int(d["height"]),
                   segmentation=seg, model_joints=model, reason=reason, subject_rule=rule,
                   subject_box=box, subject_frame=sframe)


def _fit_rows(a: np.ndarray | None, k: int, cols: int, fill: float) -> np.ndarray:
    out = np.full((k, cols), fill)
    if a is not None:
        a = np.asarray(a, dtype=np.float64).reshape(len(a), -1)[:k, :cols]
        out[: len(a), : a.shape[1]] = a
    return out


class ResultBuilder:
    """Collects :class:`~torchcap.detect.tracker.FramePose` frames into a result.

    Per-frame arrays are small (a few hundred floats); segmentation maps, when
    kept, go to a temporary file so that long videos stay out of memory.

    Args:
        mapping: Keypoints to joints.
        width: Frame width.
        height: Frame height.
        fps: Frame rate.
        segmentation: Keep person-probability maps.
        seg_long_side: Long side of the stored maps in pixels.
    """

    def __init__(self, mapping: JointMapping, width: int, height: int, fps: float, *,
                 segmentation: bool = False, seg_long_side: int = 256) -> None:
        self.mapping = mapping
        self.k = len(mapping.keypoints)
        self.width, self.height, self.fps = int(width), int(height), float(fps)
        self._kp: list[np.ndarray] = []
        self._world: list[np.ndarray] = []
        self._conf: list[np.ndarray] = []
        self._score: list[float] = []
        self._valid: list[bool] = []
        self._status: list[str] = []
        self.subject_rule = ""
        self.subject_box: np.ndarray | None = None
        self.subject_frame = -1
        self.seg_size: tuple[int, int] | None = None
        self._seg_file = None
        if segmentation:
            f = min(1.0, seg_long_side / max(width, height))
            self.seg_size = (max(1, round(width * f)), max(1, round(height * f)))
            self._seg_file = tempfile.TemporaryFile(prefix="torchcap-seg-")

    def add(self, pose: FramePose) -> None:
        """Append one frame."""
        k = self.k
        xy = _fit_rows(pose.points, k, 2, np.nan)
        vis = _fit_rows(pose.visibility[:, None], k, 1, 0.0)[:, 0]
        pres = _fit_rows(pose.presence[:, None], k, 1, 0.0)[:, 0]
        if not pose.valid:
            xy[:] = np.nan
            vis[:] = 0.0
            pres[:] = 0.0
        self._kp.append(np.concatenate([xy, vis[:, None]], axis=1))
        world = _fit_rows(pose.world, k, 3, np.nan)
        if not pose.valid:
            world[:] = np.nan
        self._world.append(world)
        self._conf.append(vis * pres)
        self._score.append(float(pose.score))
        self._valid.append(bool(pose.valid))
        self._status.append(pose.status if not pose.valid else TRACKED)
        if self._seg_file is not None and self.seg_size is not None:
            self._seg_file.write(self._seg_map(pose).tobytes())

    def _seg_map(self, pose: FramePose) -> np.ndarray:
        w, h = self.seg_size or (1, 1)
        if not pose.valid or pose.segmentation is None or pose.roi is None:
            return np.zeros((h, w), dtype=np.uint8)
        prob = warp_to_image(pose.segmentation, pose.roi, self.width, self.height, (w, h))
        return np.clip(np.rint(prob * 255.0), 0, 255).astype(np.uint8)

    def build(self) -> DetectionResult:
        """The collected :class:`DetectionResult`."""
        n, k = len(self._valid), self.k
        kp = np.stack(self._kp) if n else np.zeros((0, k, 3))
        world = np.stack(self._world) if n else np.zeros((0, k, 3))
        conf = np.stack(self._conf) if n else np.zeros((0, k))
        valid = np.array(self._valid, dtype=bool)
        joints2d = self.mapping.positions(kp[..., :2])
        conf2d = np.where(valid[:, None], self.mapping.confidences(conf), 0.0)
        joints3d = self.mapping.root_relative(world)
        seg = None
        if self._seg_file is not None and self.seg_size is not None:
            w, h = self.seg_size
            self._seg_file.flush()
            self._seg_file.seek(0)
            # Memory-mapped: saving streams it into the zip in chunks.
            seg = np.memmap(self._seg_file, dtype=np.uint8, mode="r", shape=(n, h, w)) if n \
                else np.zeros((0, h, w), np.uint8)
        return DetectionResult(
            joints2d=joints2d.astype(np.float32), conf2d=conf2d.astype(np.float32),
            joints3d=joints3d.astype(np.float32), joint_names=np.array(JOINT_NAMES),
            keypoints2d=kp.astype(np.float32), world33=world.astype(np.float32),
            pose_score=np.array(self._score, dtype=np.float32), valid=valid,
            fps=self.fps, width=self.width, height=self.height, segmentation=seg,
            model_joints=self.mapping.model_joints, reason=np.array(self._status, dtype=str),
            subject_rule=self.subject_rule, subject_box=self.subject_box,
            subject_frame=self.subject_frame)

    def set_subject(self, rule: str, box: Sequence[float] | None, frame: int) -> None:
        """Record how the subject was chosen (``subject_rule``, ``_box``, ``_frame``)."""
        self.subject_rule = str(rule)
        self.subject_box = None if box is None else np.asarray(box, dtype=np.float64)
        self.subject_frame = int(frame)

    def close(self) -> None:
        """Drop the temporary segmentation file."""
        if self._seg_file is not None:
            self._seg_file.close()
            self._seg_file = None
