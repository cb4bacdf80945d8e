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


def test_one_frame_pass_rasterises_each_frame_once_for_overlay_and_silhouettes(
        tmp_path: Path, template: Template) -> None:
    """Overlay and silhouette stage read the same views: one rasterisation per frame."""
    from torchcap.config import Config
    from torchcap.fit.outdir import OutputDir
    from torchcap.fit.overlay import OverlayConsumer
    from torchcap.fit.silhouette_stage import SilhouetteConsumer
    from torchcap.fit.state import FitState, frame_pass
    from torchcap.media.reader import FrameReader
    from torchcap.silhouette.stage import extract_silhouettes, model_masks

    video = write_video(tmp_path / "in.mp4", frames=4)
    cam = Camera.from_fov(W, H, 55.0)
    params = facing_params(4).double()
    params[2, 2] = -3.0  # frame 2 behind the camera: an empty M, nothing rasterised
    params[3, 0] = 2.2  # frame 3 partly out of view
    reader = FrameReader(lambda: VideoFrames(video), budget_bytes=1 << 24)
    out = OutputDir.open(tmp_path / "out")
    state = FitState(reader=reader, camera=cam, config=Config(), out=out, say=lambda _m: None,
                     quiet=True, fps=30.0, template=template, params=params,
                     valid=np.ones(4, dtype=bool))
    consumers = [SilhouetteConsumer(state, None), OverlayConsumer(state)]
    assert frame_pass(state, consumers, "test") == 4
    assert state.rasterised == 3  # frames 0, 1, 3; frame 2 is behind the camera
    assert reader.decodes == 1
    # the same silhouettes as the library on the separately rendered masks
    masks = list(model_masks(template, params, cam))
    assert masks[0][0].sum() > 20 and not masks[2][0].any() and 0 < masks[3][0].sum()
    ref = extract_silhouettes(read_video_frames(video), masks)
    assert state.silhouettes is not None
    np.testing.assert_array_equal(state.silhouettes.packed, ref.packed)
    np.testing.assert_array_equal(state.silhouettes.status, ref.status)
    # and the same overlay frames as write_fit_overlay
    frames = VideoFrames(video)
    try:
        write_fit_overlay(tmp_path / "ref.mp4", frames, template, params, cam, 30.0,
                          valid=np.ones(4, dtype=bool))
    finally:
        frames.close()
    for a, b in zip(read_video_frames(tmp_path / "out" / "overlay.mp4"),
                    read_video_frames(tmp_path / "ref.mp4"), strict=True):
        np.testing.assert_array_equal(a, b)
    # a second pass reads the kept frames, not the file
    state.files.clear()
    frame_pass(state, [OverlayConsumer(state)], "again")
    assert reader.decodes == 1


def test_frame_label_says_why_the_subject_is_missing() -> None:
    from torchcap.fit.overlay import frame_label

    valid = np.array([True, False, False, False])
    reasons = np.array(["tracked", "not_found", "occluded", "rejected_identity"])
    assert [frame_label(i, valid, reasons) for i in range(4)] == [
        "frame 0", "frame 1  no detection", "frame 2  occluded", "frame 3  rejected identity"]
    assert frame_label(2, valid) == "frame 2  no detection" and frame_label(2, None) == "frame 2"
