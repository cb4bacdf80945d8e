"""Bystanders: scaled templates, paths across the image on the floor, front and behind."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchcap.camera.camera import Camera
from torchcap.geometry.rotations import axis_angle_to_matrix
from torchcap.motion.procedural import procedural_motion
from torchcap.render.rasterize import projected_box
from torchcap.rig.template import Template
from torchcap.synth.bystanders import (
    BEHIND_GAP_M,
    FRONT_GAP_M,
    MIN_DEPTH_M,
    SCALE_RANGE,
    SPEED_RANGE_MPS,
    Bystander,
    make_bystanders,
    scale_template,
)
from torchcap.synth.scene import Placement, place_subject, transform_params

FPS = 30.0
SUBJECT_COLORS = np.array([[0.2, 0.35, 0.8], [0.1, 0.12, 0.25]])


@pytest.fixture(scope="module")
def template() -> Template:
    return Template.default()


def _scene(template: Template, frames: int, pitch: float = 6.0
           ) -> tuple[Camera, Placement, torch.Tensor, tuple[float, float]]:
    cam = Camera.from_fov(160, 90, 50.0)
    params = procedural_motion(frames, FPS, "walk", dtype=torch.float64)
    pl = place_subject(template.pose(params.float()), cam, 10.0, pitch)
    moved = transform_params(params, pl.rotation, pl.translation)
    verts = template.pose(moved.float())
    depths = (float(verts[..., 2].min()), float(verts[..., 2].max()))
    return cam, pl, template.skeleton(moved).joints, depths


def _crowd(template: Template, frames: int, count: int, seed: int = 3, pitch: float = 6.0
           ) -> tuple[Camera, Placement, torch.Tensor, tuple[float, float], list[Bystander]]:
    cam, pl, joints, depths = _scene(template, frames, pitch)
    crowd = make_bystanders(template, count, cam, pl, pitch, joints, depths, FPS, seed,
                            SUBJECT_COLORS)
    return cam, pl, joints, depths, crowd


def test_scale_template_scales_mesh_and_skeleton(template: Template) -> None:
    big = scale_template(template, 1.08)
    torch.testing.assert_close(big.vertices, template.vertices * 1.08)
    torch.testing.assert_close(big.skeleton.rest_joints, template.skeleton.rest_joints * 1.08)
    assert torch.equal(big.faces, template.faces) and big.vertex_colors is None
    params = procedural_motion(3, FPS, "wave")  # zero root: the pose scales about the pelvis
    torch.testing.assert_close(big.pose(params), template.pose(params) * 1.08, atol=1e-5,
                               rtol=0)


def test_paths_cross_the_image_on_the_floor(template: Template) -> None:
    frames = 600  # 20 s: every bystander walks out of view and comes back
    cam, pl, joints, depths, crowd = _crowd(template, frames, 4)
    assert len(crowd) == 4 and [p.front for p in crowd] == [True, False, True, False]
    pelvis = joints[:, 0].double()
    for p in crowd:
        assert p.params.shape == (frames, 33) and p.params.dtype == torch.float64
        assert SCALE_RANGE[0] <= p.scale <= SCALE_RANGE[1]
        root = p.params[:, :3]
        # straight at one depth (but for the walk's bob, tilted by the pitch); walking speed;
        # in and out of view on both sides
        assert float((root[:, 2] - p.depth).abs().max()) < 0.01
        speed = root[:, 0].diff().abs() * FPS
        assert SPEED_RANGE_MPS[0] - 1e-6 <= float(speed.median()) <= SPEED_RANGE_MPS[1] + 1e-6
        u = cam.project(root.float())[:, 0]
        assert bool(((u > 0) & (u < 160)).any())
        for turn in (int(u.argmin()), int(u.argmax())):  # wholly out of view where it turns
            assert projected_box(p.vertices(turn), cam, margin=0) is None
        # facing where it goes (away from the turning points)
        front = (axis_angle_to_matrix(p.params[:, 3:6]) @ torch.tensor(
            [0.0, 0.0, -1.0], dtype=torch.float64))[1:-1, 0]
        step = root[:, 0].diff().sign()
        steady = step[1:] == step[:-1]  # not at a turning point
        assert bool((front[steady] * step[1:][steady] > 0.95).all())
        # in front of or behind the subject, clear of it, in the room
        if p.front:
            assert MIN_DEPTH_M <= p.depth < depths[0]
            assert p.depth <= float(pelvis[:, 2].max()) - FRONT_GAP_M[0] + 1e-9
        else:
            assert depths[1] < p.depth < pl.wall_depth
            assert p.depth >= float(pelvis[:, 2].min()) + BEHIND_GAP_M[0] - 1e-9
        # the soles touch the floor: the lowest point of a stride lies on the floor plane
        verts = p.vertices(slice(0, 40)).double().numpy()
        heights = verts @ pl.floor_normal - pl.floor_offset
        assert abs(float(heights.max())) < 2e-3 and float(heights.min()) < -1.4


def test_crossings_are_staggered_through_the_clip(template: Template) -> None:
    frames = 40  # a short clip: each bystander still passes the subject in it
    cam, _, joints, _, crowd = _crowd(template, frames, 3, seed=11)
    subject_u = cam.project(joints[:, 0].float())[:, 0]
    times = []
    for p in crowd:
        offset = cam.project(p.params[:, :3].float())[:, 0] - subject_u
        crossing = torch.nonzero(offset.sign().diff() != 0).flatten()
        assert crossing.numel() >= 1  # the pelvis passes the subject's in the image
        times.append(int(crossing[0]))
    assert len(set(times)) == 3


def test_seeded_and_independent_of_the_subjects_draws(template: Template) -> None:
    *_, a = _crowd(template, 20, 2, seed=5)
    *_, b = _crowd(template, 20, 2, seed=5)
    *_, c = _crowd(template, 20, 2, seed=6)
    for pa, pb in zip(a, b, strict=True):
        assert torch.equal(pa.params, pb.params) and pa.scale == pb.scale
        assert torch.equal(pa.look.colors, pb.look.colors)
    assert not torch.equal(a[0].params, c[0].params)
    *_, none = _crowd(template, 20, 0)
    assert none == []
