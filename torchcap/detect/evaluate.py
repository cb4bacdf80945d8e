"""Accuracy and consistency measures of detections (used by the tests and the benchmark).

- :func:`scale_aligned_errors`, :func:`procrustes_aligned_errors`: 3D root-relative
  joint errors after the best scale, or the best similarity transform.
- :func:`swap_margins`: how much cheaper, per consecutive frame pair, keeping the
  left/right assignment is than mirroring it (negative = a left/right swap).
- :func:`axis_turns`: frame-to-frame turn of a left-to-right body axis in 3D; a
  swap reverses the axis, turning it by about 180 degrees in one frame.

Example:
    >>> import numpy as np
    >>> g = np.random.default_rng(0).normal(size=(12, 3))
    >>> float(scale_aligned_errors(2.0 * g, g).max()) < 1e-12
    True
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from torchcap.errors import ShapeError
from torchcap.eval.metrics import procrustes_align, scale_align
from torchcap.rig.joints import JOINT_INDEX

LIMB_PAIRS: tuple[tuple[str, str], ...] = (
    ("left_shoulder", "right_shoulder"),
    ("left_elbow", "right_elbow"),
    ("left_wrist", "right_wrist"),
    ("left_hip", "right_hip"),
    ("left_knee", "right_knee"),
    ("left_ankle", "right_ankle"),
)
"""The 12 limb joints as left/right pairs of torchcap joint names."""

LIMB_JOINTS: tuple[str, ...] = tuple(n for pair in LIMB_PAIRS for n in pair)


def _check(pred: np.ndarray, gt: np.ndarray) -> None:
    if pred.shape != gt.shape or pred.ndim != 2 or pred.shape[1] != 3:
        raise ShapeError(f"pred and gt must both have shape (J, 3), got {pred.shape} and "
                         f"{gt.shape}")


def scale_aligned_errors(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """Per-joint errors after scaling ``pred`` by the least-squares scale.

    Args:
        pred: ``(J, 3)`` root-relative prediction.
        gt: ``(J, 3)`` root-relative ground truth (same root).

    Returns:
        ``(J,)`` Euclidean errors in the units of ``gt``.
    """
    _check(pred, gt)
    aligned = scale_align(torch.as_tensor(pred, dtype=torch.float64),
                          torch.as_tensor(gt, dtype=torch.float64)).numpy()
    return np.linalg.norm(aligned - gt, axis=1)


def procrustes_aligned_errors(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """Per-joint errors after the best similarity transform (rotation, scale, translation).

    Args:
        pred: ``(J, 3)`` prediction.
        gt: ``(J, 3)`` ground truth.

    Returns:
        ``(J,)`` Euclidean errors in the units of ``gt``.
    """
    _check(pred, gt)
    aligned = procrustes_align(torch.as_tensor(pred, dtype=torch.float64),
                               torch.as_tensor(gt, dtype=torch.float64)).numpy()
    return np.linalg.norm(aligned - gt, axis=1)


def swap_margins(joints2d: np.ndarray, pairs: Sequence[tuple[str, str]] = LIMB_PAIRS
                 ) -> np.ndarray:
    """Mirrored-minus-kept assignment cost between consecutive frames, in torso lengths.

    For frames ``t`` and ``t + 1`` the kept cost is the summed motion of every
    left and right joint to itself, the mirrored cost the summed distances when
    every pair's left and right are exchanged in frame ``t + 1``. The difference
    is divided by frame ``t + 1``'s torso length (pelvis to neck). A negative
    value means the frame looks left/right swapped against its predecessor.

    Args:
        joints2d: ``(N, 16, 2)`` joints in pixels (NaN frames give NaN margins).
        pairs: Left/right joint name pairs.

    Returns:
        ``(N - 1,)`` margins.
    """
    if joints2d.ndim != 3 or joints2d.shape[1:] != (16, 2):
        raise ShapeError(f"joints2d must have shape (N, 16, 2), got {joints2d.shape}")
    li = [JOINT_INDEX[a] for a, _ in pairs]
    ri = [JOINT_INDEX[b] for _, b in pairs]
    left, right = joints2d[:, li].astype(np.float64), joints2d[:, ri].astype(np.float64)
    keep = np.linalg.norm(left[1:] - left[:-1], axis=-1) + np.linalg.norm(right[1:] - right[:-1],
                                                                         axis=-1)
    swap = np.linalg.norm(right[1:] - left[:-1], axis=-1) + np.linalg.norm(left[1:] - right[:-1],
                                                                         axis=-1)
    torso = np.linalg.norm(joints2d[1:, JOINT_INDEX["neck"]] - joints2d[1:, JOINT_INDEX["pelvis"]],
                           axis=-1)
    return (swap.sum(1) - keep.sum(1)) / np.maximum(torso, 1e-9)


def axis_turns(points3d: np.ndarray, left: int, right: int) -> np.ndarray:
    """Angle in degrees between consecutive frames' ``left - right`` axes.

    Args:
        points3d: ``(N, P, 3)`` 3D points (e.g. ``world33`` or ``joints3d``).
        left: Index of the left point.
        right: Index of the right point.

    Returns:
        ``(N - 1,)`` angles in ``[0, 180]``.
    """
    ax = points3d[:, left].astype(np.float64) - points3d[:, right].astype(np.float64)
    ax /= np.maximum(np.linalg.norm(ax, axis=1, keepdims=True), 1e-12)
    cos = np.clip((ax[1:] * ax[:-1]).sum(axis=1), -1.0, 1.0)
    return np.degrees(np.arccos(cos))


def limb_errors(joints2d: np.ndarray, gt2d: np.ndarray, *, swap_invariant: bool = False
                ) -> np.ndarray:
    """``(N,)`` mean 2D distance over the 12 limb joints (pixels; NaN where ``joints2d`` is).

    Args:
        joints2d: ``(N, 16, 2)`` detected joints.
        gt2d: ``(N, 16, 2)`` ground truth.
        swap_invariant: Per frame, the smaller of the errors of the joints as labelled and
            with every left/right pair exchanged (a detector's left/right swap, which the
            pose stage relabels, is then no error).

    Raises:
        ShapeError: If the shapes differ or are not ``(N, 16, 2)``.
    """
    if joints2d.shape != gt2d.shape or joints2d.ndim != 3 or joints2d.shape[1:] != (16, 2):
        raise ShapeError(f"joints2d and gt2d must both have shape (N, 16, 2), got "
                         f"{joints2d.shape} and {gt2d.shape}")
    idx = [JOINT_INDEX[j] for j in LIMB_JOINTS]
    err = np.linalg.norm(joints2d[:, idx] - gt2d[:, idx], axis=-1).mean(axis=1)
    if not swap_invariant:
        return err
    mirror = [JOINT_INDEX[b if j == a else a] for j in LIMB_JOINTS for a, b in LIMB_PAIRS
              if j in (a, b)]
    swapped = np.linalg.norm(joints2d[:, mirror] - gt2d[:, idx], axis=-1).mean(axis=1)
    return np.fmin(err, swapped)


def follow_scores(joints2d: np.ndarray, valid: np.ndarray, gt2d: np.ndarray,
                  height_px: np.ndarray, visible: np.ndarray | None = None,
                  others2d: np.ndarray | None = None, tolerance: float = 0.1
                  ) -> dict[str, float]:
    """How well a track follows its subject among other people (synthetic ground truth).

    A frame is *on the subject* when it is valid and the mean limb-joint error is at
    most ``tolerance`` times the subject's height in pixels there. It is *on a
    bystander* when it is valid and its joints lie nearer (mean limb distance) to one
    of ``others2d`` than to the subject. Distances are left/right-swap invariant
    (:func:`limb_errors`): a swap mislabels limbs, it does not follow someone else.

    Args:
        joints2d: ``(N, 16, 2)`` tracked joints, pixels (NaN where not valid).
        valid: ``(N,)`` bool.
        gt2d: ``(N, 16, 2)`` the subject's true joints.
        height_px: ``(N,)`` the subject's height in pixels per frame.
        visible: ``(N,)`` bool: the frames that count (default all), e.g. where at
            least half of the subject is visible.
        others2d: ``(B, N, 16, 2)`` other people's true joints, or ``None``.
        tolerance: Fraction of the height.

    Returns:
        ``frames`` (counted), ``tracked`` (valid share of them), ``on_subject`` (share on the
        subject), ``error_px`` (mean swap-invariant limb error over the valid counted frames),
        ``on_bystander`` (frames on a bystander, over all frames).
    """
    n = joints2d.shape[0]
    valid = np.asarray(valid, dtype=bool)
    err = limb_errors(joints2d, gt2d, swap_invariant=True)
    counted = np.ones(n, bool) if visible is None else np.asarray(visible, dtype=bool)
    on = valid & (err <= tolerance * np.asarray(height_px, dtype=np.float64))
    on_bystander = 0
    if others2d is not None and len(others2d):
        near = np.stack([limb_errors(joints2d, o, swap_invariant=True)
                         for o in others2d]).min(axis=0)
        on_bystander = int(np.count_nonzero(valid & (near < err)))
    k = max(int(counted.sum()), 1)
    good = valid & counted
    return {"frames": float(counted.sum()), "tracked": float(good.sum() / k),
            "on_subject": float((on & counted).sum() / k),
            "error_px": float(err[good].mean()) if good.any() else float("nan"),
            "on_bystander": float(on_bystander)}
