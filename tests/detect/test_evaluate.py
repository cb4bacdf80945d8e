import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from torchcap.detect.evaluate import (
    axis_turns,
    procrustes_aligned_errors,
    scale_aligned_errors,
    swap_margins,
)
from torchcap.errors import ShapeError
from torchcap.rig.joints import JOINT_INDEX


def test_alignment_errors():
    rng = np.random.default_rng(0)
    g = rng.normal(size=(12, 3))
    r = Rotation.from_rotvec([0.3, -0.2, 0.5]).as_matrix()
    p = 1.7 * g @ r.T + [1.0, 2.0, 3.0]
    assert procrustes_aligned_errors(p, g).max() < 1e-9
    assert scale_aligned_errors(0.5 * g, g).max() < 1e-12
    assert scale_aligned_errors(g @ r.T, g).mean() > 0.1
    mirrored = g * [-1.0, 1.0, 1.0]  # a reflection is not a rotation
    assert procrustes_aligned_errors(mirrored, g).mean() > 0.1


def test_swap_margins_flag_a_swap():
    rng = np.random.default_rng(1)
    base = rng.uniform(0, 100, (16, 2))
    base[JOINT_INDEX["neck"]] = [50.0, 0.0]
    base[JOINT_INDEX["pelvis"]] = [50.0, 100.0]
    frames = np.stack([base + i for i in range(4)])
    m = swap_margins(frames)
    assert (m > 0).all()
    swapped = frames.copy()
    for a, b in (("left_wrist", "right_wrist"), ("left_knee", "right_knee"),
                 ("left_hip", "right_hip"), ("left_shoulder", "right_shoulder"),
                 ("left_elbow", "right_elbow"), ("left_ankle", "right_ankle")):
        swapped[2, [JOINT_INDEX[a], JOINT_INDEX[b]]] = frames[2, [JOINT_INDEX[b], JOINT_INDEX[a]]]
    m = swap_margins(swapped)
    assert m[1] < 0 and m[2] < 0 and m[0] > 0


def test_axis_turns():
    pts = np.zeros((3, 2, 3))
    pts[:, 0] = [[1, 0, 0], [1, 0, 0.1], [-1, 0, 0]]
    t = axis_turns(pts, 0, 1)
    assert t[0] < 10 and t[1] > 170


def test_follow_scores_count_subject_and_bystander_frames():
    from torchcap.detect.evaluate import follow_scores, limb_errors

    rng = np.random.default_rng(0)
    gt = rng.uniform(100, 200, (5, 16, 2))
    other = gt + 300.0
    pred = gt + 2.0
    pred[1] = other[1] + 1.0  # frame 1 follows the bystander
    pred[3] = np.nan  # frame 3 lost
    valid = np.array([True, True, True, False, True])
    pred[4] = gt[4] + 30.0  # too far off (height 100 -> 10 px)
    s = follow_scores(pred, valid, gt, np.full(5, 100.0), visible=np.array([1, 1, 1, 1, 0], bool),
                      others2d=other[None])
    assert s["frames"] == 4 and s["tracked"] == 0.75 and s["on_subject"] == 0.5
    assert s["on_bystander"] == 1
    np.testing.assert_allclose(limb_errors(pred[:1], gt[:1]), [2.0 * np.sqrt(2)])
    with pytest.raises(ShapeError, match=r"\(N, 16, 2\)"):
        limb_errors(pred[:, :3], gt[:, :3])


def test_swap_invariant_limb_errors():
    from torchcap.detect.evaluate import LIMB_PAIRS, limb_errors

    rng = np.random.default_rng(3)
    gt = rng.uniform(0, 100, (2, 16, 2))
    pred = gt.copy()
    for a, b in LIMB_PAIRS:
        pred[1, JOINT_INDEX[a]], pred[1, JOINT_INDEX[b]] = gt[1, JOINT_INDEX[b]], \
            gt[1, JOINT_INDEX[a]]
    plain = limb_errors(pred, gt)
    assert plain[0] == 0.0 and plain[1] > 1.0
    np.testing.assert_allclose(limb_errors(pred, gt, swap_invariant=True), [0.0, 0.0])
