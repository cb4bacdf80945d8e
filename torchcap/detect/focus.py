"""Focused crops: the landmark model shown only where the subject's body was.

When another person crosses the subject, the landmark model sees two people in
its crop, and its pose score drops or its landmarks slide onto the other one.
A focused crop keeps only the pixels near the subject's last known skeleton:
capsules of radius ``radius * roi.size`` about its 15 bones, the torso polygon
filled, and the rest of the crop set to mid-grey (:data:`FILL`, zero after the
detector's input normalisation). A person beside or behind the subject is
mostly greyed out; one in front stays where it covers the subject's body.

The skeleton is torchcap's 16 joints (:mod:`torchcap.rig.joints`), from the
detector's keypoints through its mapping file, so any detector spec with a
mapping can use it.

Example:
    >>> import numpy as np
    >>> joints = np.stack([np.full(16, 32.0), np.linspace(8.0, 56.0, 16)], axis=1)
    >>> keep = focus_mask(joints, 64, 64, 4.0)
    >>> bool(keep[32, 32]), bool(keep[32, 2])
    (True, False)
"""

from __future__ import annotations

import cv2
import numpy as np

from torchcap.detect.identity import TORSO_NAMES
from torchcap.detect.overlay import SUBPIXEL_SHIFT, fixed_point
from torchcap.errors import ShapeError
from torchcap.rig.joints import JOINT_INDEX, NUM_JOINTS, PARENTS

FILL = 128
"""Grey level of the pixels outside the focus (each channel)."""

HEAD_SCALE = 1.5
"""The head joint's disc is this many capsule radii wide."""

_BONES = tuple((int(PARENTS[k]), k) for k in range(1, NUM_JOINTS))
_TORSO = tuple(JOINT_INDEX[n] for n in TORSO_NAMES)  # the polygon filled


def focus_mask(joints: np.ndarray, width: int, height: int, radius: float) -> np.ndarray:
    """Pixels near a skeleton: capsules about its bones, the torso filled, a head disc.

    Args:
        joints: ``(16, 2)`` joint positions in the mask's pixels (torchcap's joint order);
            bones touching a non-finite or absurdly far joint
            (:func:`~torchcap.detect.overlay.fixed_point`) are skipped.
        width: Mask width in pixels.
        height: Mask height in pixels.
        radius: Capsule radius in pixels (> 0).

    Returns:
        ``(height, width)`` bool, True near the skeleton.

    Raises:
        ShapeError: If ``joints`` is not ``(16, 2)``.
        ValueError: If ``radius`` is not positive or the size not at least 1 x 1.
    """
    pts = np.asarray(joints, dtype=np.float64)
    if pts.shape != (NUM_JOINTS, 2):
        raise ShapeError(f"joints must have shape ({NUM_JOINTS}, 2), got {pts.shape}")
    if not radius > 0:
        raise ValueError(f"radius must be positive, got {radius}")
    if width < 1 or height < 1:
        raise ValueError(f"mask size must be at least 1 x 1, got {width} x {height}")
    shift = SUBPIXEL_SHIFT
    mask = np.zeros((height, width), np.uint8)
    ok, fixed = fixed_point(pts)
    thick = max(1, int(round(2.0 * radius)))
    for a, b in _BONES:
        if ok[a] and ok[b]:
            cv2.line(mask, (int(fixed[a, 0]), int(fixed[a, 1])),
                     (int(fixed[b, 0]), int(fixed[b, 1])), 255, thick, cv2.LINE_8, shift)
    if ok[list(_TORSO)].all():
        cv2.fillConvexPoly(mask, fixed[list(_TORSO)].astype(np.int32), 255, cv2.LINE_8, shift)
    head = JOINT_INDEX["head"]
    if ok[head]:
        cv2.circle(mask, (int(fixed[head, 0]), int(fixed[head, 1])),
                   int(round(HEAD_SCALE * radius * (1 << shift))), 255, -1, cv2.LINE_8, shift)
    return mask > 0


def focus_patch(patch: np.ndarray, keep: np.ndarray, fill: int = FILL) -> np.ndarray:
    """A copy of a crop with the pixels outside ``keep`` set to ``fill``.

    Args:
        patch: ``(H, W, 3)`` uint8 crop.
        keep: ``(H, W)`` bool.
        fill: Grey level of the pixels outside.

    Returns:
        ``(H, W, 3)`` uint8.

    Raises:
        ShapeError: If the shapes disagree.
    """
    if patch.ndim != 3 or keep.shape != patch.shape[:2]:
        raise ShapeError(f"patch (H, W, 3) and keep (H, W) must agree, got {patch.shape} "
                         f"and {keep.shape}")
    out = patch.copy()
    out[~keep] = fill
    return out
