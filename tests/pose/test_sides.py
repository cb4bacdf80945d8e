"""Left/right relabelling of limb pairs: swap_sides, consistent_sides, real BlazePose."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from helpers import detect_video

from torchcap.camera.camera import Camera
from torchcap.config import PoseConfig
from torchcap.errors import ConfigError, ShapeError
from torchcap.motion.procedural import procedural_motion
from torchcap.pose import estimate_motion
from torchcap.pose.sides import SIDE_GROUPS, consistent_sides, swap_sides
from torchcap.rig.joints import JOINT_INDEX
from torchcap.rig.skeleton import Skeleton

CAM = Camera.from_fov(640, 480, 55.0)


def _track(n: int = 40) -> torch.Tensor:
    """2D joints of a procedural jumping jack facing the camera, (n, 16, 2) pixels."""
    sk = Skeleton.default(dtype=torch.float64)
    params = procedural_motion(n, 30.0, "jumping_jack", dtype=torch.float64)
    params[:, 2] = 4.0
    return CAM.project(sk(params).joints)


def _marks(n: int, frames: dict[int, tuple[int, ...]]) -> torch.Tensor:
    out = torch.zeros(n, len(SIDE_GROUPS), dtype=torch.bool)
    for f, groups in frames.items():
        out[f, list(groups)] = True
    return out


def test_swap_sides_exchanges_the_pairs_and_is_an_involution() -> None:
    gen = torch.Generator().manual_seed(0)
    x = torch.randn(5, 16, 3, generator=gen)
    marks = _marks(5, {1: (0,), 2: (1,), 3: (0, 1)})
    y = swap_sides(x, marks)
    la, ra = JOINT_INDEX["left_wrist"], JOINT_INDEX["right_wrist"]
    lk, rk = JOINT_INDEX["left_knee"], JOINT_INDEX["right_knee"]
    torch.testing.assert_close(y[0], x[0])
    torch.testing.assert_close(y[1, la], x[1, ra])
    torch.testing.assert_close(y[1, lk], x[1, lk])  # legs untouched in frame 1
    torch.testing.assert_close(y[2, rk], x[2, lk])
    torch.testing.assert_close(y[3, [la, lk]], x[3, [ra, rk]])
    for j in ("pelvis", "spine", "neck", "head"):  # the centre line never moves
        torch.testing.assert_close(y[:, JOINT_INDEX[j]], x[:, JOINT_INDEX[j]])
    torch.testing.assert_close(swap_sides(y, marks), x)
    conf = torch.rand(5, 16, generator=gen)  # (N, 16) values work too
    torch.testing.assert_close(swap_sides(conf, marks)[1, la], conf[1, ra])


def test_short_runs_of_swapped_labels_are_found() -> None:
    clean = _track()
    n = clean.shape[0]
    truth = _marks(n, {12: (0, 1), 13: (0, 1), 14: (0, 1), 30: (1,)})
    noisy = swap_sides(clean, truth) + 0.5 * torch.randn(
        n, 16, 2, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    conf, valid = torch.full((n, 16), 0.9), torch.ones(n, dtype=torch.bool)
    found = consistent_sides(noisy, conf, valid, cost=0.05)
    assert torch.equal(found, truth)
    assert not consistent_sides(clean, conf, valid, cost=0.05).any()


def test_frames_without_a_person_and_low_confidence_joints_are_left_alone() -> None:
    clean = _track()
    n = clean.shape[0]
    truth = _marks(n, {20: (0, 1), 21: (0, 1)})
    swapped = swap_sides(clean, truth)
    valid = torch.ones(n, dtype=torch.bool)
    valid[5:8] = False
    swapped[5:8] = float("nan")
    conf = torch.full((n, 16), 0.9)
    conf[21] = 0.1  # below min_confidence: frame 21 cannot be judged, and is not relabelled
    found = consistent_sides(swapped, conf, valid, cost=0.05, min_confidence=0.3)
    assert not found[5:8].any() and not found[21].any()
    assert torch.equal(found[20], torch.tensor([True, True]))
    assert torch.equal(found, _marks(n, {20: (0, 1)}))


def test_a_clip_that_is_swapped_throughout_is_not_relabelled() -> None:
    clean = _track()
    n = clean.shape[0]
    everything = swap_sides(clean, torch.ones(n, len(SIDE_GROUPS), dtype=torch.bool))
    found = consistent_sides(everything, torch.full((n, 16), 0.9),
                             torch.ones(n, dtype=torch.bool), cost=0.05)
    assert not found.any()


def test_tiny_inputs() -> None:
    one = _track(2)[:1]
    assert not consistent_sides(one, torch.ones(1, 16), torch.ones(1, dtype=torch.bool),
                                cost=0.05).any()
    nobody = consistent_sides(_track(3), torch.ones(3, 16), torch.zeros(3, dtype=torch.bool),
                              cost=0.05)
    assert nobody.shape == (3, 2) and not nobody.any()


def test_bad_input() -> None:
    x = _track(4)
    ok = torch.ones(4, dtype=torch.bool)
    with pytest.raises(ShapeError, match="joints2d"):
        consistent_sides(x[:, :15], torch.ones(4, 15), ok, cost=0.05)
    with pytest.raises(ShapeError, match="valid"):
        consistent_sides(x, torch.ones(4, 16), ok[:3], cost=0.05)
    with pytest.raises(ConfigError, match="cost must be > 0"):
        consistent_sides(x, torch.ones(4, 16), ok, cost=0.0)
    with pytest.raises(ShapeError, match="swap_sides"):
        swap_sides(x, torch.zeros(4, 3, dtype=torch.bool))
    with pytest.raises(ShapeError, match="swap_sides"):
        swap_sides(x[:, :10], torch.zeros(4, 2, dtype=torch.bool))


def test_estimate_motion_relabels_before_fitting() -> None:
    sk = Skeleton.default(dtype=torch.float64)
    params = procedural_motion(50, 30.0, "jumping_jack", dtype=torch.float64)
    params[:, 2] = 4.0
    joints = sk(params).joints
    marks = _marks(50, {20: (0, 1), 21: (0, 1), 22: (0, 1)})
    import types

    det = types.SimpleNamespace(
        joints2d=swap_sides(CAM.project(joints), marks).numpy(), conf2d=np.full((50, 16), 0.95),
        joints3d=(joints - joints[:, :1]).numpy(), valid=np.ones(50, dtype=bool))
    fixed = estimate_motion(det, sk, CAM, PoseConfig())
    assert np.array_equal(fixed.swapped, marks.numpy())
    err = (fixed.joints3d - joints).norm(dim=-1).mean(-1)
    assert float(err[20:23].max()) < 0.02  # metres: the swapped frames fit like the others
    kept = estimate_motion(det, sk, CAM, PoseConfig(swap_cost=0.0))
    assert not kept.swapped.any()
    err_kept = (kept.joints3d - joints).norm(dim=-1).mean(-1)
    assert float(err_kept[20:23].mean()) > 2 * float(err[20:23].mean())
    single = estimate_motion(det, sk, CAM, PoseConfig(), per_frame=True)
    assert not single.swapped.any()  # unrelated images: no temporal relabelling


def test_real_blazepose_swaps_on_a_rendered_jumping_jack(tmp_path: Path) -> None:
    """BlazePose reads a back view for a few frames of this clip; the relabelling finds them."""
    from torchcap.eval import root_relative_mpjpe
    from torchcap.rig.template import Template
    from torchcap.synth import SynthOptions, synthesize

    out = tmp_path / "jj"
    synthesize(out, None, SynthOptions(motion="jumping_jack", frames=24, cloth="loose", seed=5,
                                       pitch_deg=10.0, size=(640, 360)))
    det = detect_video(out / "video.mp4")
    cam = Camera.from_file(out / "camera.json")
    with np.load(out / "gt.npz") as gt:
        truth = torch.from_numpy(gt["joints3d"])
    gt2d = cam.project(truth).to(torch.float64)
    d2 = torch.from_numpy(det.joints2d).to(torch.float64)
    # frames whose pair is nearer the truth with its labels exchanged (by half or more)
    wrong = torch.zeros(d2.shape[0], len(SIDE_GROUPS), dtype=torch.bool)
    right_ = torch.zeros_like(wrong)  # clearly right as detected (exchanging doubles the error)
    for g, (_, left, right) in enumerate(SIDE_GROUPS):
        idx = list(left + right)
        marks = torch.zeros_like(wrong)
        marks[:, g] = True
        as_is = (d2[:, idx] - gt2d[:, idx]).norm(dim=-1).mean(-1)
        exchanged = (swap_sides(d2, marks)[:, idx] - gt2d[:, idx]).norm(dim=-1).mean(-1)
        wrong[:, g] = exchanged < 0.5 * as_is
        right_[:, g] = exchanged > 2.0 * as_is
    assert int(wrong.sum()) >= 2, "the clip was chosen for its swapped frames"
    found = consistent_sides(d2, torch.from_numpy(det.conf2d), torch.from_numpy(det.valid),
                             cost=PoseConfig().swap_cost, min_confidence=0.3)
    # every wrong pair is found; a pair is only relabelled where its sides are close
    # together in the image (legs side by side), never where it was clearly right
    assert bool((found >= wrong).all()) and not bool((found & right_).any()), (
        torch.nonzero(found).tolist(), torch.nonzero(wrong).tolist())
    rig = Template.load(out / "template.npz").skeleton
    fixed = estimate_motion(det, rig, cam, PoseConfig())
    kept = estimate_motion(det, rig, cam, PoseConfig(swap_cost=0.0))
    assert np.array_equal(fixed.swapped, found.numpy())
    rr_fixed = float(root_relative_mpjpe(fixed.joints3d, truth).mean())
    rr_kept = float(root_relative_mpjpe(kept.joints3d, truth).mean())
    assert rr_fixed < rr_kept - 0.005, (rr_fixed, rr_kept)
