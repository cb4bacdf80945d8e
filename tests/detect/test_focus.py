"""Focused crops: the mask about a skeleton, and the greyed crop."""

from __future__ import annotations

import numpy as np
import pytest

from torchcap.detect.focus import FILL, HEAD_SCALE, focus_mask, focus_patch
from torchcap.errors import ShapeError
from torchcap.rig.joints import JOINT_INDEX, NUM_JOINTS, PARENTS


def _standing(cx: float = 60.0, top: float = 10.0, height: float = 100.0) -> np.ndarray:
    """A crude upright skeleton ``(16, 2)`` in pixels."""
    j = np.zeros((NUM_JOINTS, 2))
    at = {"pelvis": (0, 0.55), "spine": (0, 0.45), "neck": (0, 0.2), "head": (0, 0.08),
          "left_shoulder": (12, 0.22), "left_elbow": (22, 0.38), "left_wrist": (28, 0.52),
          "right_shoulder": (-12, 0.22), "right_elbow": (-22, 0.38), "right_wrist": (-28, 0.52),
          "left_hip": (8, 0.56), "left_knee": (10, 0.75), "left_ankle": (11, 0.95),
          "right_hip": (-8, 0.56), "right_knee": (-10, 0.75), "right_ankle": (-11, 0.95)}
    for name, (dx, fy) in at.items():
        j[JOINT_INDEX[name]] = (cx + dx, top + fy * height)
    return j


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    d = b - a
    t = np.clip(((p - a) @ d) / max(float(d @ d), 1e-12), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[:, None] * d), axis=1)


def test_the_mask_is_the_capsules_about_the_bones_the_torso_and_the_head():
    """Cross-check against brute-force distances from every pixel centre to every bone."""
    joints, r, w, h = _standing(), 4.0, 120, 120
    keep = focus_mask(joints, w, h, r)
    yy, xx = np.mgrid[0:h, 0:w]
    pix = np.stack([xx.ravel(), yy.ravel()], axis=1).astype(np.float64)
    dist = np.min([_segment_distance(pix, joints[PARENTS[k]], joints[k])
                   for k in range(1, NUM_JOINTS)], axis=0).reshape(h, w)
    head = np.linalg.norm(pix - joints[JOINT_INDEX["head"]], axis=1).reshape(h, w)
    near = (dist <= r - 1.0) | (head <= HEAD_SCALE * r - 1.0)
    far = (dist > r + 1.5) & (head > HEAD_SCALE * r + 1.5)
    assert keep[near].all()
    # outside every capsule and the head, only the torso polygon is kept
    torso = [JOINT_INDEX[n] for n in ("left_shoulder", "right_shoulder", "right_hip",
                                      "left_hip")]
    lo, hi = joints[torso].min(axis=0), joints[torso].max(axis=0)
    in_box = (xx >= lo[0] - 1) & (xx <= hi[0] + 1) & (yy >= lo[1] - 1) & (yy <= hi[1] + 1)
    assert not keep[far & ~in_box].any()
    centre = joints[torso].mean(axis=0).round().astype(int)
    assert keep[centre[1], centre[0]]  # the torso is filled
    assert 0.05 < keep.mean() < 0.4


def test_bones_at_a_missing_joint_are_skipped_and_far_points_do_not_overflow():
    joints = _standing()
    joints[JOINT_INDEX["left_wrist"]] = np.nan
    keep = focus_mask(joints, 120, 120, 3.0)
    elbow, wrist = _standing()[JOINT_INDEX["left_elbow"]], _standing()[JOINT_INDEX["left_wrist"]]
    mid = ((elbow + wrist) / 2 + (wrist - elbow) * 0.3).round().astype(int)
    assert not keep[mid[1], mid[0]]
    everything_missing = np.full((NUM_JOINTS, 2), np.nan)
    assert not focus_mask(everything_missing, 20, 20, 3.0).any()
    far = _standing() + 1e12  # far off the crop: nothing drawn, no error
    assert not focus_mask(far, 50, 50, 3.0).any()


def test_the_patch_is_grey_outside_and_the_input_untouched():
    patch = np.random.default_rng(0).integers(0, 255, (30, 40, 3), dtype=np.uint8)
    keep = np.zeros((30, 40), bool)
    keep[5:10, 5:20] = True
    out = focus_patch(patch, keep)
    np.testing.assert_array_equal(out[keep], patch[keep])
    assert (out[~keep] == FILL).all() and out.dtype == np.uint8
    assert not (patch[~keep] == FILL).all()  # a copy
    assert (focus_patch(patch, keep, fill=0)[~keep] == 0).all()


def test_bad_inputs_say_what_is_wrong():
    with pytest.raises(ShapeError, match=r"joints must have shape \(16, 2\)"):
        focus_mask(np.zeros((15, 2)), 10, 10, 2.0)
    with pytest.raises(ValueError, match="radius must be positive"):
        focus_mask(_standing(), 10, 10, 0.0)
    with pytest.raises(ValueError, match="radius must be positive"):
        focus_mask(_standing(), 10, 10, float("nan"))
    with pytest.raises(ValueError, match="at least 1 x 1"):
        focus_mask(_standing(), 0, 10, 2.0)
    with pytest.raises(ShapeError, match="must agree"):
        focus_patch(np.zeros((10, 10, 3), np.uint8), np.zeros((10, 11), bool))
    with pytest.raises(ShapeError, match="must agree"):
        focus_patch(np.zeros((10, 10), np.uint8), np.zeros((10, 10), bool))


def test_fixed_point_scales_to_sixteenths_and_drops_what_cannot_be_drawn():
    from torchcap.detect.overlay import FAR_PX, SUBPIXEL_SHIFT, fixed_point

    pts = np.array([[1.5, 2.25], [np.nan, 0.0], [np.inf, 1.0], [FAR_PX, 0.0], [-3.0, 4.0]])
    ok, fixed = fixed_point(pts)
    assert ok.tolist() == [True, False, False, False, True]
    np.testing.assert_array_equal(fixed[ok], pts[ok] * (1 << SUBPIXEL_SHIFT))
    assert (fixed[~ok] == 0).all() and fixed.dtype == np.int64
