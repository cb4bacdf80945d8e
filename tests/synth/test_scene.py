"""Scene set-up: rigid re-posing, camera placement, floor, backgrounds, lighting."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch
from helpers import require_shared

from torchcap.camera.camera import Camera
from torchcap.errors import InputFileError
from torchcap.geometry.rotations import axis_angle_to_matrix
from torchcap.motion.procedural import procedural_motion
from torchcap.rig.joints import JOINT_INDEX
from torchcap.rig.skeleton import Skeleton
from torchcap.rig.template import Template
from torchcap.synth.scene import (
    MARGIN,
    MIN_DISTANCE_M,
    photo_background,
    place_subject,
    procedural_background,
    random_lighting,
    transform_params,
    view_rotation,
)


@pytest.fixture(scope="module")
def template() -> Template:
    return Template.default()


def test_transform_params_moves_the_whole_body_rigidly() -> None:
    torch.manual_seed(0)
    sk = Skeleton.default(dtype=torch.float64)
    params = procedural_motion(5, 30.0, "wave", dtype=torch.float64)
    params[:, :6] = 0.3 * torch.randn(5, 6, dtype=torch.float64)
    rot = axis_angle_to_matrix(torch.tensor([0.4, -1.1, 0.7], dtype=torch.float64))
    t = torch.tensor([0.2, -0.5, 3.0], dtype=torch.float64)
    moved = sk(transform_params(params, rot, t)).joints
    torch.testing.assert_close(moved, sk(params).joints @ rot.T + t, atol=1e-10, rtol=0)


def test_transform_params_keeps_a_spin_continuous() -> None:
    sk = Skeleton.default(dtype=torch.float64)
    params = procedural_motion(480, 240.0, "cartwheel", dtype=torch.float64)  # 1.3 turns
    rot = view_rotation(25.0, 8.0)
    moved = transform_params(params, rot, torch.tensor([0.0, 0.0, 4.0], dtype=torch.float64))
    # no 2 pi jumps: the axis-angle moves little per frame, its norm grows past pi
    assert float(moved[:, 3:6].diff(dim=0).norm(dim=-1).max()) < 0.3
    assert float(moved[:, 3:6].norm(dim=-1).max()) > 4.0
    # and the rotations are R @ root
    torch.testing.assert_close(axis_angle_to_matrix(moved[:, 3:6]),
                               rot @ axis_angle_to_matrix(params[:, 3:6]), atol=1e-9, rtol=0)
    torch.testing.assert_close(sk(moved).joints, sk(params).joints @ rot.T + moved[:1, :3]
                               - params[:1, :3] @ rot.T, atol=1e-9, rtol=0)


def test_view_rotation_yaw_and_pitch() -> None:
    ahead = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
    assert abs(float((view_rotation(0.0, 0.0) - torch.eye(3, dtype=torch.float64)).abs().max())) \
        < 1e-12
    # looking down: a point straight ahead moves up in the image (-y)
    assert float((view_rotation(0.0, 10.0) @ ahead)[1]) < 0
    # yaw turns about the vertical axis only
    up = torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64)
    assert abs(float((view_rotation(30.0, 0.0) @ up)[1]) - 1) < 1e-12


@pytest.mark.parametrize("yaw, pitch", [(0.0, 0.0), (35.0, 8.0)])
def test_subject_fits_in_the_image(template: Template, yaw: float, pitch: float) -> None:
    cam = Camera.from_fov(320, 240, 50.0)
    params = procedural_motion(12, 30.0, "jumping_jack")
    params[:, 2] = torch.linspace(0.0, -1.5, 12)  # moves towards the camera
    verts = template.pose(params)
    pl = place_subject(verts, cam, yaw, pitch)
    cam_verts = verts.double() @ pl.rotation.T + pl.translation
    assert float(pl.translation.norm()) >= MIN_DISTANCE_M * 0.99
    px = cam.project(cam_verts.float())
    # every vertex inside the image, keeping the margin; the tightest one at the margin
    extent = ((px - torch.tensor([159.5, 119.5])).abs() / torch.tensor([160.0, 120.0])).amax()
    if float(pl.translation.norm()) > MIN_DISTANCE_M * 1.01:
        assert abs(float(extent) - (1 - MARGIN)) < 0.05
    assert float(extent) <= 1 - MARGIN + 0.01
    # the soles touch the floor plane
    heights = cam_verts.reshape(-1, 3).numpy() @ pl.floor_normal - pl.floor_offset
    assert abs(float(heights.max())) < 1e-6
    assert float(heights.min()) < -1.0  # the rest of the body is above it
    assert pl.wall_depth > float(cam_verts[..., 2].max())


def test_yaw_zero_faces_the_camera(template: Template) -> None:
    cam = Camera.from_fov(320, 240, 50.0)
    params = procedural_motion(1, 30.0, "walk")
    pl = place_subject(template.pose(params), cam, 0.0, 0.0)
    joints = template.skeleton(transform_params(params.double(), pl.rotation,
                                                pl.translation)).joints[0]
    px = cam.project(joints.float())
    # facing the camera, the actor's left hip appears on the image's right
    assert float(px[JOINT_INDEX["left_hip"], 0]) > float(px[JOINT_INDEX["right_hip"], 0])
    assert float(px[JOINT_INDEX["head"], 1]) < float(px[JOINT_INDEX["left_ankle"], 1])


def test_procedural_background(template: Template) -> None:
    cam = Camera.from_fov(160, 120, 50.0)
    pl = place_subject(template.pose(procedural_motion(2, 30.0, "walk")), cam, 0.0, 5.0)
    a = procedural_background(cam, pl, seed=1)
    b = procedural_background(cam, pl, seed=1)
    c = procedural_background(cam, pl, seed=2)
    assert a.shape == (120, 160, 3) and a.dtype == np.float32
    assert 0.0 <= float(a.min()) and float(a.max()) <= 1.0
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    # floor below, wall above: the bottom rows differ in colour from the top rows
    assert np.abs(a[:10].mean((0, 1)) - a[-10:].mean((0, 1))).max() > 0.05
    assert a.std() > 0.02  # textured, not flat


def test_photo_background(tmp_path) -> None:
    photo = require_shared("davis", "dance-twirl", "JPEGImages", "00000.jpg")
    img = photo_background(photo, 300, 100)
    assert img.shape == (100, 300, 3) and img.dtype == np.float32
    src = cv2.cvtColor(cv2.imread(str(photo)), cv2.COLOR_BGR2RGB)
    assert abs(float(img.mean()) - float(src.mean()) / 255) < 0.1
    with pytest.raises(InputFileError, match="no such background image"):
        photo_background(tmp_path / "missing.png", 10, 10)
    bad = tmp_path / "bad.png"
    bad.write_text("not an image")
    with pytest.raises(InputFileError, match="OpenCV cannot read this image"):
        photo_background(bad, 10, 10)


def test_random_lighting_is_seeded() -> None:
    a, b, c = random_lighting(3), random_lighting(3), random_lighting(4)
    assert a == b and a != c
    d = np.asarray(a.direction)
    assert abs(np.linalg.norm(d) - 1) < 1e-9 and d[1] < 0 and d[2] < 0  # above, in front
    assert 0 < a.ambient < 1 and a.diffuse > 0
