"""Template acquisition's geometry: frame picking, joint triangulation, the actor frame."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from torchcap.errors import ConfigError, InputFileError, ShapeError
from torchcap.rig.joints import JOINT_INDEX
from torchcap.rig.template import Template
from torchcap.scan.align import HEIGHT_SPREAD, actor_frame, check_height
from torchcap.scan.frames import MIN_FRAMES, pick_frames, pick_spans, sharpness
from torchcap.scan.sfm import circular_pairs
from torchcap.scan.triangulate import project, triangulate_dlt, triangulate_joints


def _orbit_cameras(n: int, radius: float = 3.0, seed: int = 0) -> tuple[np.ndarray, ...]:
    """``n`` cameras on a circle around the origin (y down world), looking at it."""
    rng = np.random.default_rng(seed)
    K = np.array([[600.0, 0, 320], [0, 600.0, 240], [0, 0, 1]])
    R, t = [], []
    for k in range(n):
        a = 2 * np.pi * k / n
        c = np.array([radius * np.sin(a), -0.2 + 0.05 * rng.standard_normal(), -radius * np.cos(a)])
        z = -c / np.linalg.norm(c)
        x = np.cross([0.0, 1.0, 0.0], z)
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        rot = np.stack([x, y, z])
        R.append(rot)
        t.append(-rot @ c)
    return K, np.stack(R), np.stack(t)


def test_sharpness_prefers_focused_frames_and_picks_span_the_clip() -> None:
    rng = np.random.default_rng(0)
    img = (rng.uniform(0, 255, (120, 160, 3))).astype(np.uint8)
    blurred = cv2.GaussianBlur(img, (9, 9), 3)
    assert sharpness(img) > 5 * sharpness(blurred)
    frames = [blurred if i % 3 else img for i in range(30)]
    pick, kept = pick_frames(iter(frames), 10)
    assert len(pick.indices) == 10 and sorted(kept) == pick.indices
    assert all(i % 3 == 0 for i in pick.indices)  # the sharp frame of each span
    spans = pick_spans(30, 10)
    assert all(a <= i < b for i, (a, b) in zip(pick.indices, spans, strict=True))
    streamed, _ = pick_frames(iter(frames), 10, num_frames=30)
    assert streamed.indices == pick.indices


def test_pick_frames_bad_inputs() -> None:
    with pytest.raises(ConfigError, match="at least"):
        pick_frames(iter([]), MIN_FRAMES - 1)
    few = [np.zeros((8, 8, 3), np.uint8)] * (MIN_FRAMES - 1)
    with pytest.raises(InputFileError, match="full circle"):
        pick_frames(iter(few), 60)
    with pytest.raises(InputFileError, match="full circle"):
        pick_frames(iter(few), 60, num_frames=len(few))


def test_circular_pairs_close_the_orbit() -> None:
    names = [f"f{i}" for i in range(10)]
    pairs = circular_pairs(names, 2)
    assert len(pairs) == 20 and len(set(pairs)) == 20
    assert ("f0", "f9") in pairs and ("f0", "f8") in pairs and ("f1", "f9") in pairs


def test_dlt_and_ransac_triangulation_against_opencv() -> None:
    K, R, t = _orbit_cameras(12)
    rng = np.random.default_rng(1)
    joints = rng.uniform(-0.5, 0.5, (16, 3))
    uv = np.stack([project(K, R[v], t[v], joints) for v in range(12)])
    # cross-check one point with OpenCV's two-view triangulation
    p0 = K @ np.concatenate([R[0], t[0][:, None]], 1)
    p1 = K @ np.concatenate([R[3], t[3][:, None]], 1)
    h = cv2.triangulatePoints(p0, p1, uv[0, :1].T, uv[3, :1].T)
    np.testing.assert_allclose(triangulate_dlt(K, R[[0, 3]], t[[0, 3]], uv[[0, 3], 0]),
                               (h[:3] / h[3]).ravel(), atol=1e-6)
    noisy = uv + rng.normal(0, 0.5, uv.shape)
    noisy[2, 5] += 80.0  # a wrong detection
    noisy[7, 11] -= 60.0
    conf = np.ones((12, 16))
    conf[4, 0] = 0.1  # left out
    tri = triangulate_joints(noisy, conf, K, R, t, threshold_px=5.0)
    assert np.abs(tri.joints - joints).max() < 0.01
    assert not tri.inliers[5, 2] and not tri.inliers[11, 7] and not tri.inliers[0, 4]
    assert tri.inliers.sum() == 16 * 12 - 3
    assert (tri.error_px < 2.0).all()


def test_triangulation_bad_inputs_and_missing_joints() -> None:
    K, R, t = _orbit_cameras(4)
    uv = np.zeros((4, 16, 2))
    conf = np.zeros((4, 16))
    conf[0] = 1.0
    tri = triangulate_joints(uv, conf, K, R, t)
    assert np.isnan(tri.joints).all()  # one view per joint is not enough
    with pytest.raises(ShapeError, match="do not agree"):
        triangulate_joints(uv[:3], conf, K, R, t)
    bad = R.copy()
    bad[0, 0, 0] = np.nan
    with pytest.raises(ShapeError, match="NaN"):
        triangulate_joints(uv, conf, K, bad, t)


def _yup_joints(scale: float = 1.0) -> np.ndarray:
    j = Template.default().bind_joints.detach().double().numpy()
    return j @ np.diag([1.0, -1.0, -1.0]) * scale


def test_actor_frame_recovers_axes_scale_and_floor() -> None:
    from scipy.spatial.transform import Rotation

    rot = Rotation.from_euler("xyz", [20, 130, -10], degrees=True).as_matrix()
    j_true = _yup_joints()
    sfm = (j_true * 0.37) @ rot.T + np.array([1.0, -2.0, 0.5])  # arbitrary similarity
    f = actor_frame(sfm)
    assert f.scale_from == "bones" and f.scale == pytest.approx(1 / 0.37, rel=1e-6)
    back = f.apply(sfm)
    pelvis = j_true[0]
    expect = j_true - np.array([pelvis[0], 0.0, pelvis[2]])
    # rotation recovered: the actor stands up, faces +z, left is +x
    np.testing.assert_allclose(back[:, [0, 2]], expect[:, [0, 2]], atol=0.02)
    assert back[JOINT_INDEX["head"], 1] > back[JOINT_INDEX["left_ankle"], 1]
    mesh = Template.default().vertices.detach().double().numpy() @ np.diag([1.0, -1, -1])
    g = actor_frame(sfm, height=1.75, surface=(mesh * 0.37) @ rot.T + np.array([1.0, -2.0, 0.5]))
    assert g.scale_from == "height"
    body = g.apply((mesh * 0.37) @ rot.T + np.array([1.0, -2.0, 0.5]))
    assert body[:, 1].min() == pytest.approx(0.0, abs=1e-9)  # on the floor
    assert body[:, 1].max() == pytest.approx(1.75, rel=1e-6)
    assert 0.0 < HEIGHT_SPREAD < 0.1


@pytest.mark.parametrize("h", [0.3, 3.0, float("nan")])
def test_implausible_height_is_refused(h: float) -> None:
    with pytest.raises(ConfigError, match="--height"):
        check_height(h)


def test_actor_frame_needs_every_joint() -> None:
    j = _yup_joints()
    j[3] = np.nan
    with pytest.raises(ShapeError, match="16 joints"):
        actor_frame(j)


def test_model_skeleton_puts_back_the_joints_the_detector_does_not_see() -> None:
    from scipy.spatial.transform import Rotation

    from torchcap.detect.mapping import load_mapping
    from torchcap.detect.spec import load_spec
    from torchcap.scan.build import model_skeleton

    spec = load_spec()
    mapping = load_mapping(spec.mapping, spec.keypoints)
    m = mapping.model_joints
    assert m is not None
    own = Template.default().bind_joints.detach().double().numpy()
    rot = Rotation.from_euler("xyz", [10, 70, -5], degrees=True).as_matrix()
    world = (own * 1.3) @ rot.T + 2.0  # another frame and scale
    detected = m @ world  # BlazePose's pelvis: the hips' middle, ...
    assert np.linalg.norm(detected[0] - world[0]) > 0.02
    np.testing.assert_allclose(model_skeleton(detected, m), world, atol=1e-9)
    np.testing.assert_array_equal(model_skeleton(detected, None), detected)
