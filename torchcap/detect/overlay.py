"""The overlay video: skeleton and confidences drawn over the frames with OpenCV.

Bones are drawn in the actor's side colours (left orange, right blue, centre
white); each joint is a dot coloured from red (confidence 0) through yellow to
green (confidence 1) with its confidence printed beside it, and a header line
gives the frame index and the pose score ("no person" where nobody was found).
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator

import cv2
import numpy as np

from torchcap.io.video import open_video_writer
from torchcap.rig.joints import JOINT_NAMES, PARENTS

_LEFT, _RIGHT, _CENTRE = (0, 140, 255), (255, 120, 0), (235, 235, 235)  # BGR


def _side_colour(name: str) -> tuple[int, int, int]:
    if name.startswith("left_"):
        return _LEFT
    if name.startswith("right_"):
        return _RIGHT
    return _CENTRE


def confidence_colour(conf: float) -> tuple[int, int, int]:
    """BGR colour: red at 0, yellow at 0.5, green at 1."""
    c = float(np.clip(conf, 0.0, 1.0))
    red = 255 * min(1.0, 2.0 * (1.0 - c))
    green = 255 * min(1.0, 2.0 * c)
    return (0, int(green), int(red))


SUBPIXEL_SHIFT = 4
"""OpenCV's sub-pixel drawing: coordinates in 1/16 pixel."""

FAR_PX = 1e6
"""Points this far out (pixels) are not drawn: OpenCV's fixed-point coordinates are int32."""


def fixed_point(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(N, 2)`` pixels as OpenCV's sub-pixel coordinates (:data:`SUBPIXEL_SHIFT`).

    Returns:
        ``(drawable (N,) bool, fixed (N, 2) int64)``: which points are finite and nearer
        than :data:`FAR_PX`, and the coordinates times ``2**SUBPIXEL_SHIFT`` (0 where not
        drawable).
    """
    p = np.asarray(points, dtype=np.float64)
    drawable = np.asarray(np.isfinite(p).all(axis=1)
                          & (np.abs(np.nan_to_num(p)) < FAR_PX).all(axis=1), dtype=bool)
    fixed = np.rint(np.where(drawable[:, None], p, 0.0) * (1 << SUBPIXEL_SHIFT))
    return drawable, fixed.astype(np.int64)


def draw_bones(frame: np.ndarray, joints2d: np.ndarray,
               joint_colours: list[tuple[int, int, int]], thick: int, radius: int) -> np.ndarray:
    """Draw the 16 joints as dots and the bones between them, sub-pixel, in place.

    Bones take the actor's side colours (left orange, right blue, centre white);
    joint ``j`` is a dot of ``joint_colours[j]``. Non-finite (or absurdly far)
    joints and the bones touching them are skipped.

    Args:
        frame: ``(H, W, 3)`` BGR uint8.
        joints2d: ``(16, 2)`` pixels.
        joint_colours: 16 BGR colours.
        thick: Bone thickness, pixels.
        radius: Dot radius, pixels.

    Returns:
        ``frame``.
    """
    shift = SUBPIXEL_SHIFT
    finite, pts = fixed_point(joints2d)
    for j, p in enumerate(PARENTS):
        if p >= 0 and finite[j] and finite[p]:
            cv2.line(frame, (int(pts[p, 0]), int(pts[p, 1])), (int(pts[j, 0]), int(pts[j, 1])),
                     _side_colour(JOINT_NAMES[j]), thick, cv2.LINE_AA, shift)
    for j in range(len(JOINT_NAMES)):
        if finite[j]:
            cv2.circle(frame, (int(pts[j, 0]), int(pts[j, 1])), radius * (1 << shift),
                       joint_colours[j], -1, cv2.LINE_AA, shift)
    return frame


def draw_pose(frame: np.ndarray, joints2d: np.ndarray, conf2d: np.ndarray, score: float,
              valid: bool, index: int | None = None) -> np.ndarray:
    """Draw one frame's skeleton and confidences (in place).

    Args:
        frame: ``(H, W, 3)`` BGR uint8 frame.
        joints2d: ``(16, 2)`` pixels.
        conf2d: ``(16,)`` confidences.
        score: Pose score.
        valid: Whether a person was found.
        index: Frame index for the header.

    Returns:
        ``frame``.
    """
    h = frame.shape[0]
    unit = max(1.0, h / 540.0)
    thick = max(1, round(2 * unit))
    radius = max(2, round(4 * unit))
    font = 0.4 * unit
    head = f"frame {index}  " if index is not None else ""
    if valid:
        draw_bones(frame, joints2d, [confidence_colour(float(c)) for c in conf2d], thick, radius)
        for j in range(len(JOINT_NAMES)):
            c = float(conf2d[j])
            x, y = joints2d[j]
            if np.isfinite(x) and np.isfinite(y):
                cv2.putText(frame, f"{c:.2f}", (int(x) + radius + 2, int(y) - radius),
                            cv2.FONT_HERSHEY_SIMPLEX, font, confidence_colour(c),
                            max(1, thick // 2), cv2.LINE_AA)
        text = f"{head}pose score {score:.2f}"
    else:
        text = f"{head}no person"
    cv2.putText(frame, text, (round(10 * unit), round(24 * unit)), cv2.FONT_HERSHEY_SIMPLEX,
                1.5 * font, (0, 0, 0), thick + 2, cv2.LINE_AA)
    cv2.putText(frame, text, (round(10 * unit), round(24 * unit)), cv2.FONT_HERSHEY_SIMPLEX,
                1.5 * font, (255, 255, 255), thick, cv2.LINE_AA)
    return frame


class OverlayWriter:
    """Writes the overlay video frame by frame (mp4v codec); see :func:`open_overlay`."""

    def __init__(self, writer: cv2.VideoWriter) -> None:
        self._writer = writer
        self.frames = 0

    def write(self, frame: np.ndarray, joints2d: np.ndarray, conf2d: np.ndarray, score: float,
              valid: bool) -> None:
        """Draw on a copy of ``frame`` and append it."""
        out = draw_pose(frame.copy(), joints2d, conf2d, score, valid, self.frames)
        self._writer.write(out)
        self.frames += 1


@contextlib.contextmanager
def open_overlay(path: str | os.PathLike[str], width: int, height: int,
                 fps: float) -> Iterator[OverlayWriter]:
    """Open an overlay video for writing; it appears at ``path`` only when complete.

    Args:
        path: Output file (``.mp4``, or another container OpenCV writes).
        width: Frame width.
        height: Frame height.
        fps: Frame rate.

    Yields:
        An :class:`OverlayWriter`.

    Raises:
        InputFileError: If OpenCV cannot write that file.
    """
    with open_video_writer(path, width, height, fps) as vw:
        yield OverlayWriter(vw)
