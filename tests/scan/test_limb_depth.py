"""The depth prior of near-horizontal arms (torchcap.scan.limb_depth)."""

from __future__ import annotations

import numpy as np
import pytest

from torchcap.errors import ShapeError
from torchcap.io.axes import from_body
from torchcap.rig.joints import JOINT_INDEX as J
from torchcap.rig.template import Template
from torchcap.scan.limb_depth import MAX_ASPECT, limit_limb_depth

UP = np.array([0.0, 1.0, 0.0])


def _tube(start: np.ndarray, end: np.ndarray, height: float, depth: float) -> np.ndarray:
    """Points on an elliptic tube from ``start`` to ``end``: ``height`` along ``+y``
    (made perpendicular to the tube), ``depth`` across."""
    up = UP
    a = (end - start) / np.linalg.norm(end - start)
    u = up - (up @ a) * a
    u /= np.linalg.norm(u)
    w = np.cross(a, u)
    t, ang = np.meshgrid(np.linspace(0.0, 1.0, 60), np.linspace(0, 2 * np.pi, 36, endpoint=False))
    t, ang = t.ravel(), ang.ravel()
    return (start + t[:, None] * (end - start) + 0.5 * height * np.sin(ang)[:, None] * u
            + 0.5 * depth * np.cos(ang)[:, None] * w)


def _joints(shoulder: np.ndarray, elbow: np.ndarray, wrist: np.ndarray) -> np.ndarray:
    j = np.zeros((16, 3))
    j[:, 1] = 1.0  # the torso: far below the arm
    j[J["left_shoulder"]], j[J["left_elbow"]], j[J["left_wrist"]] = shoulder, elbow, wrist
    j[J["right_shoulder"]] = shoulder * [-1, 1, 1]
    j[J["right_elbow"]] = elbow * [-1, 1, 1]
    j[J["right_wrist"]] = wrist * [-1, 1, 1]
    return j


def _extents(points: np.ndarray, a: np.ndarray, u: np.ndarray) -> tuple[float, float]:
    w = np.cross(a, u)
    return float(np.ptp(points @ u)), float(np.ptp(points @ w))


def test_a_horizontal_arm_too_deep_gets_the_largest_aspect() -> None:
    s, e, wr = np.array([0.15, 1.4, 0.0]), np.array([0.40, 1.4, 0.0]), np.array([0.62, 1.4, 0.0])
    arm = np.concatenate([_tube(s, e, 0.07, 0.16), _tube(e, wr, 0.05, 0.12)])
    out = limit_limb_depth(arm, _joints(s, e, wr))
    x = np.array([1.0, 0.0, 0.0])
    for lo, hi in ((0.28, 0.36), (0.44, 0.54)):  # mid upper arm, mid forearm
        sel = (arm[:, 0] > lo) & (arm[:, 0] < hi)
        height, depth = _extents(out[sel], x, np.array([0.0, 1.0, 0.0]))
        assert depth / height == pytest.approx(MAX_ASPECT, rel=0.03)
        # only moved across: along the arm and up the same, centred where it was
        np.testing.assert_allclose(out[sel][:, :2], arm[sel][:, :2], atol=1e-12)
        assert abs(out[sel][:, 2].mean() - arm[sel][:, 2].mean()) < 2e-3
    # the shoulder end (the deltoid, the armpit) and the wrist end (the hand) are kept
    np.testing.assert_allclose(out[arm[:, 0] < 0.18], arm[arm[:, 0] < 0.18])
    np.testing.assert_allclose(out[arm[:, 0] > 0.619], arm[arm[:, 0] > 0.619], atol=1e-9)


def test_round_arms_steep_arms_and_other_limbs_are_left_alone() -> None:
    s, e, wr = np.array([0.15, 1.4, 0.0]), np.array([0.40, 1.4, 0.0]), np.array([0.62, 1.4, 0.0])
    round_arm = _tube(s, wr, 0.07, 0.075)
    np.testing.assert_array_equal(limit_limb_depth(round_arm, _joints(s, e, wr)), round_arm)
    # an A-pose arm (50 degrees down): views from all around carve it
    d = np.array([np.cos(np.radians(50)), -np.sin(np.radians(50)), 0.0])
    e2, w2 = s + 0.25 * d, s + 0.47 * d
    steep = _tube(s, w2, 0.07, 0.16)
    np.testing.assert_array_equal(limit_limb_depth(steep, _joints(s, e2, w2)), steep)
    # points of no arm (near the torso's bones) do not move
    torso = np.random.default_rng(0).normal([0.0, 1.0, 0.0], 0.05, size=(200, 3))
    np.testing.assert_array_equal(limit_limb_depth(torso, _joints(s, e, wr)), torso)


def test_the_weight_fades_with_the_tilt() -> None:
    s = np.array([0.15, 1.4, 0.0])
    aspects = []
    for deg in (0.0, 20.0, 35.0):
        d = np.array([np.cos(np.radians(deg)), -np.sin(np.radians(deg)), 0.0])
        e, wr = s + 0.25 * d, s + 0.47 * d
        arm = _tube(s, wr, 0.06, 0.16)
        out = limit_limb_depth(arm, _joints(s, e, wr))
        t = (arm - s) @ d
        sel = (t > 0.3) & (t < 0.38)
        u = np.array([0.0, 1.0, 0.0]) - d[1] * d
        height, depth = _extents(out[sel], d, u / np.linalg.norm(u))
        aspects.append(depth / height)
    assert aspects[0] == pytest.approx(MAX_ASPECT, rel=0.03)
    assert aspects[0] < aspects[1] < aspects[2] < 0.16 / 0.06


def test_up_axis_and_aspect_are_honoured() -> None:
    s, e, wr = np.array([0.15, 1.4, 0.0]), np.array([0.40, 1.4, 0.0]), np.array([0.62, 1.4, 0.0])
    arm = _tube(s, wr, 0.06, 0.16)
    out = limit_limb_depth(arm, _joints(s, e, wr), max_aspect=1.5)
    sel = (arm[:, 0] > 0.45) & (arm[:, 0] < 0.55)
    height, depth = _extents(out[sel], np.array([1.0, 0, 0]), np.array([0.0, 1, 0]))
    assert depth / height == pytest.approx(1.5, rel=0.03)
    # the same scene with z up: the same result, rotated
    rot = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])  # y -> z
    got = limit_limb_depth(arm @ rot.T, _joints(s, e, wr) @ rot.T, up=np.array([0.0, 0, 1]),
                           max_aspect=1.5)
    np.testing.assert_allclose(got, out @ rot.T, atol=1e-12)


def test_the_default_template_in_its_t_pose_keeps_its_arms() -> None:
    t = Template.default()
    v = from_body(t.vertices.detach().double().numpy(), "y_up")
    j = from_body(t.bind_joints.detach().double().numpy(), "y_up")
    out = limit_limb_depth(v, j)
    # its arms are round already: nothing, or next to nothing, moves
    assert np.abs(out - v).max() < 0.01
    assert np.abs(out - v).mean() < 1e-4


@pytest.mark.parametrize("kwargs, match", [
    ({"vertices": np.zeros((4, 2))}, "vertices"),
    ({"joints": np.zeros((15, 3))}, "joints"),
    ({"vertices": np.full((4, 3), np.nan)}, "finite"),
    ({"up": np.zeros(3)}, "up"),
    ({"up": np.ones(2)}, "up"),
    ({"max_aspect": 0.9}, "max_aspect"),
    ({"max_aspect": float("nan")}, "max_aspect"),
])
def test_bad_input_is_refused(kwargs: dict, match: str) -> None:
    args = {"vertices": np.zeros((4, 3)), "joints": np.zeros((16, 3)), **kwargs}
    with pytest.raises(ShapeError, match=match):
        limit_limb_depth(args.pop("vertices"), args.pop("joints"), **args)


def test_no_vertices_give_no_vertices() -> None:
    assert limit_limb_depth(np.zeros((0, 3)), np.zeros((16, 3))).shape == (0, 3)
