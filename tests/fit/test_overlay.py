"""The fit overlay video: frame count, and pixels change where the mesh projects."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from helpers import read_video_frames

from torchcap.camera.camera import Camera
from torchcap.errors import ShapeError
from torchcap.fit.overlay import draw_skeleton, render_template_over, write_fit_overlay
from torchcap.media.sources import VideoFrames
from torchcap.render import rasterize
from torchcap.rig.template import Template

W, H = 64, 48
GREY = 100


def write_video(path: Path, frames: int = 3) -> Path:
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"mp4v"), 30.0, (W, H))
    assert vw.isOpened()
    for _ in range(frames):
        vw.write(np.full((H, W, 3), GREY, np.uint8))
    vw.release()
    return path


def facing_params(n: int, z: float = 4.0) -> torch.Tensor:
    """The actor ``z`` metres in front of the camera, facing it, walking sideways a little."""
    p = torch.zeros(n, 33, dtype=torch.float64)
    p[:, 0] = torch.linspace(-0.2, 0.2, n)
    p[:, 2] = z
    p[:, 4] = math.pi  # half turn about y: the actor faces the camera (-z)
    return p


@pytest.fixture(scope="module")
def template() -> Template:
    return Template.default()


def test_overlay_video(tmp_path: Path, template: Template) -> None:
    video = write_video(tmp_path / "in.mp4")
    cam = Camera.from_fov(W, H, 55.0)
    params = facing_params(3)
    calls: list[tuple[int, int]] = []
    frames = VideoFrames(video)
    try:
        n = write_fit_overlay(tmp_path / "overlay.mp4", frames, template, params, cam, 30.0,
                              lambda d, t: calls.append((d, t)))
    finally:
        frames.close()
    assert n == 3 and calls == [(1, 3), (2, 3), (3, 3)]
    out = read_video_frames(tmp_path / "overlay.mp4")
    assert len(out) == 3
    inputs = read_video_frames(video)  # the decoded input (the codec shifts the grey a little)
    assert [p.name for p in tmp_path.iterdir() if ".tmp" in p.name] == []
    for i, frame in enumerate(out):
        with torch.no_grad():
            verts = template.pose(params[i].to(template.vertices.dtype))
        mask = rasterize(verts, template.faces, cam).mask.numpy()
        assert mask.sum() > 20
        diff = np.abs(frame.astype(int) - inputs[i].astype(int)).sum(-1)
        inner = cv2.erode(mask.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
        far = ~cv2.dilate(mask.astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)
        far[:14] = False  # the header text
        assert np.median(diff[inner]) > 20  # the template is blended in
        assert np.median(diff[far]) < 12  # the background is (codec noise aside) unchanged


def test_render_template_over_blends_inside_mask_only(template: Template) -> None:
    cam = Camera.from_fov(160, 120, 55.0)
    params = facing_params(1)[0].to(template.vertices.dtype)
    with torch.no_grad():
        verts = template.pose(params)
    frame = np.full((120, 160, 3), GREY, np.uint8)
    out = render_template_over(frame.copy(), verts, template.faces, cam)
    mask = rasterize(verts, template.faces, cam).mask.numpy()
    assert (out[~mask] == GREY).all()
    assert (np.abs(out[mask].astype(int) - GREY).sum(-1) > 0).mean() > 0.9
    # Alpha ~0.5 over grey: a half-way blend, never the raw render nor the frame.
    assert out[mask].max() < 200


def test_mesh_behind_camera_draws_nothing(template: Template) -> None:
    cam = Camera.from_fov(32, 24, 55.0)
    p = facing_params(1, z=-3.0)[0].to(template.vertices.dtype)
    with torch.no_grad():
        verts = template.pose(p)
    frame = np.full((24, 32, 3), GREY, np.uint8)
    assert (render_template_over(frame, verts, template.faces, cam) == GREY).all()


def test_draw_skeleton_skips_non_finite_joints() -> None:
    frame = np.zeros((48, 64, 3), np.uint8)
    joints = np.full((16, 2), np.nan)
    draw_skeleton(frame, joints)
    assert frame.max() == 0
    cam = Camera.from_fov(320, 240, 55.0)
    with torch.no_grad():
        joints3d = Template.default().skeleton(facing_params(1)[0].float()).joints
    frame = np.zeros((240, 320, 3), np.uint8)
    draw_skeleton(frame, cam.project(joints3d).numpy(), "frame 0")
    # Bones in the side colours of torchcap detect: orange (left), blue (right).
    b, r = frame[..., 0].astype(int), frame[..., 2].astype(int)
    assert ((r > 200) & (b < 40)).any() and ((b > 200) & (r < 40)).any()


def test_bad_inputs(tmp_path: Path, template: Template) -> None:
    video = write_video(tmp_path / "in.mp4")
    frames = VideoFrames(video)
    try:
        with pytest.raises(ShapeError, match="params must have shape"):
            write_fit_overlay(tmp_path / "o.mp4", frames, template, torch.zeros(3, 30),
                              Camera.from_fov(W, H, 55.0), 30.0)
        with pytest.raises(ShapeError, match="frames are 64x48 but the camera is 32x24"):
            write_fit_overlay(tmp_path / "o.mp4", frames, template, facing_params(3),
                              Camera.from_fov(32, 24, 55.0), 30.0)
    finally:
        frames.close()
    assert not (tmp_path / "o.mp4").exists()


def test_overlay_keeps_the_model_masks_of_the_silhouette_stage(tmp_path: Path,
                                                                template: Template) -> None:
    """The coverage the overlay rasterises is the silhouette stage's M, bit for bit."""
    from torchcap.silhouette.masks import CroppedMasks
    from torchcap.silhouette.stage import model_masks

    video = write_video(tmp_path / "in.mp4", frames=4)
    cam = Camera.from_fov(W, H, 55.0)
    params = facing_params(4)
    params[2, 2] = -3.0  # frame 2 behind the camera: an empty M
    params[3, 0] = 2.2  # frame 3 partly out of view
    coverage = CroppedMasks(W, H)
    frames = VideoFrames(video)
    try:
        write_fit_overlay(tmp_path / "overlay.mp4", frames, template, params, cam, 30.0,
                          coverage=coverage)
    finally:
        frames.close()
    assert len(coverage) == 4
    plain = list(model_masks(template, params, cam))
    kept = list(model_masks(template, params, cam, given=coverage))
    for i, ((m, r), (mk, rk)) in enumerate(zip(plain, kept, strict=True)):
        np.testing.assert_array_equal(coverage.full(i), m)
        np.testing.assert_array_equal(mk, m)
        np.testing.assert_array_equal(rk, r)
    assert plain[0][0].sum() > 20 and not plain[2][0].any() and 0 < plain[3][0].sum()
    # Fewer kept masks than frames: the rest are rasterised.
    short = CroppedMasks(W, H)
    short.add(*_box_and_crop(plain[0][0]))
    tail = list(model_masks(template, params, cam, given=short))
    for (m, _), (mt, _) in zip(plain, tail, strict=True):
        np.testing.assert_array_equal(mt, m)
    with pytest.raises(ShapeError, match="given model masks are 32x24"):
        list(model_masks(template, params, cam, given=CroppedMasks(32, 24)))


def _box_and_crop(mask: np.ndarray) -> tuple[tuple[int, int, int, int], np.ndarray]:
    ys, xs = np.nonzero(mask)
    box = (int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1)
    return box, mask[box[1]:box[3], box[0]:box[2]]
