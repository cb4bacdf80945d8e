"""``synthesize`` with bystanders: z-buffered occlusion, visibility, their ground truth."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from helpers import read_video_frames

from torchcap.camera.camera import Camera
from torchcap.errors import ConfigError
from torchcap.io.masks import unpack_masks
from torchcap.render.rasterize import rasterize
from torchcap.rig.template import Template
from torchcap.synth.bystanders import scale_template
from torchcap.synth.sequence import SynthOptions, synthesize

FRAMES = 16
CROWD = SynthOptions(frames=FRAMES, size=(160, 90), noise=0.0, bystanders=2, seed=0)
SUBJECT_KEYS = ("params", "joints3d", "joints2d", "vertices", "faces", "K", "cloth_rms_mm")


@pytest.fixture(scope="module")
def crowd(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("crowd") / "seq"
    return out, synthesize(out, None, CROWD)


def _scene(out: Path) -> tuple[dict[str, np.ndarray], Camera, Template, list[Template]]:
    with np.load(out / "gt.npz") as data:
        gt = {k: data[k] for k in data.files}
    template = Template.load(out / "template.npz")
    people = [scale_template(template, float(s)) for s in gt["bystander_scale"]]
    return gt, Camera.from_file(out / "camera.json"), template, people


def _owners(gt: dict[str, np.ndarray], f: int, cam: Camera, template: Template,
            people: list[Template]) -> tuple[np.ndarray, list[np.ndarray]]:
    """Whose surface each pixel of frame ``f`` shows (-1 none, 0 subject, 1 + b), rasterising
    the concatenated meshes; and each person's pixels when rendered alone."""
    meshes = [torch.from_numpy(gt["vertices"][f])] + [
        p.pose(torch.from_numpy(gt["bystander_params"][b, f]).float()) for b, p in
        enumerate(people)]
    nv, nf = meshes[0].shape[0], template.faces.shape[0]
    faces = torch.cat([template.faces + m * nv for m in range(len(meshes))])
    frags = rasterize(torch.cat(meshes), faces, cam)
    owner = torch.where(frags.mask, torch.div(frags.face_index, nf, rounding_mode="floor"), -1)
    alone = [rasterize(m, template.faces, cam).mask.numpy() for m in meshes]
    return owner.numpy(), alone


def test_keys_shapes_and_summary(crowd: tuple[Path, dict]) -> None:
    out, summary = crowd
    assert summary["bystanders"] == 2
    with np.load(out / "gt.npz") as gt:
        n, b = FRAMES, 2
        shapes = {"visible_fraction": (n,), "bystander_joints2d": (b, n, 16, 2),
                  "bystander_joints3d": (b, n, 16, 3), "bystander_params": (b, n, 33),
                  "bystander_visible_fraction": (b, n), "bystander_front": (b,),
                  "bystander_scale": (b,)}
        for key, shape in shapes.items():
            assert gt[key].shape == shape, key
        for key in ("visible_fraction", "bystander_joints2d", "bystander_joints3d",
                    "bystander_params", "bystander_visible_fraction", "bystander_scale"):
            assert gt[key].dtype == np.float64, key
        assert gt["bystander_front"].dtype == bool and list(gt["bystander_front"]) == [True, False]
        assert bool(((gt["bystander_scale"] >= 0.9) & (gt["bystander_scale"] <= 1.1)).all())
        cam = Camera.from_file(out / "camera.json")
        np.testing.assert_allclose(gt["bystander_joints2d"], cam.project(torch.from_numpy(
            gt["bystander_joints3d"]).float()).numpy(), atol=1e-3)
        # nearer or farther than the subject, as flagged
        subject_z = gt["joints3d"][..., 2]
        front_z, behind_z = gt["bystander_joints3d"][0, ..., 2], gt["bystander_joints3d"][1, ..., 2]
        assert front_z.max() < subject_z.min() and behind_z.min() > subject_z.max()


def test_occlusion_and_visible_fractions(crowd: tuple[Path, dict]) -> None:
    out, _ = crowd
    gt, cam, template, people = _scene(out)
    masks = unpack_masks(gt)
    front = gt["bystander_front"]
    vf, bvf = gt["visible_fraction"], gt["bystander_visible_fraction"]
    assert bool(((vf >= 0) & (vf <= 1)).all()) and bool(((bvf >= 0) & (bvf <= 1)).all())
    for f in range(FRAMES):
        owner, alone = _owners(gt, f, cam, template, people)
        # the mask is the subject's visible part: the z-buffer of everyone together
        assert np.array_equal(masks[f], owner == 0)
        assert vf[f] == pytest.approx((owner == 0).sum() / alone[0].sum(), abs=1e-12)
        for b in range(len(people)):
            want = (owner == b + 1).sum() / alone[b + 1].sum() if alone[b + 1].any() else 0.0
            assert bvf[b, f] == pytest.approx(want, abs=1e-12)
        # only a bystander in front hides the subject
        hidden = alone[0] & (owner != 0)
        assert bool(np.isin(owner[hidden], 1 + np.flatnonzero(front)).all())
    assert vf.min() < 0.9  # the front bystander crosses the subject in this clip
    assert (bvf[~front] < 0.999).any()  # and the subject hides the one behind at times


def test_bystanders_look_different(crowd: tuple[Path, dict]) -> None:
    out, _ = crowd
    gt, cam, template, people = _scene(out)
    frames = read_video_frames(out / "video.mp4")
    subject_px, other_px = [], []
    for f in range(0, FRAMES, 3):
        owner, _ = _owners(gt, f, cam, template, people)
        subject_px.append(frames[f][owner == 0])
        other_px.append(frames[f][owner >= 1])
    mine, theirs = np.concatenate(subject_px).mean(0), np.concatenate(other_px).mean(0)
    assert np.abs(mine - theirs).max() > 25  # RGB levels


def test_no_bystanders_changes_nothing(crowd: tuple[Path, dict], tmp_path: Path) -> None:
    out, _ = crowd
    plain = tmp_path / "plain"
    opts = SynthOptions(frames=FRAMES, size=(160, 90), noise=0.0, seed=0)
    synthesize(plain, None, opts)
    zero = tmp_path / "zero"
    synthesize(zero, None, SynthOptions(frames=FRAMES, size=(160, 90), noise=0.0, seed=0,
                                        bystanders=0))
    with np.load(plain / "gt.npz") as a, np.load(zero / "gt.npz") as b, \
            np.load(out / "gt.npz") as c:
        assert a.files == b.files and not any("bystander" in k for k in a.files)
        for key in a.files:
            assert np.array_equal(a[key], b[key]), key
        assert bool((a["visible_fraction"] == 1.0).all())
        # the bystanders draw from their own generator: the subject is the same with them
        for key in SUBJECT_KEYS:
            assert np.array_equal(a[key], c[key]), key
    for fa, fb in zip(read_video_frames(plain / "video.mp4"), read_video_frames(zero / "video.mp4"),
                      strict=True):
        assert np.array_equal(fa, fb)


def test_motion_blur_with_bystanders(tmp_path: Path) -> None:
    opts = SynthOptions(frames=4, size=(96, 64), cloth="none", noise=0.0, motion_blur=2,
                        bystanders=1, seed=4)
    synthesize(tmp_path / "blur", None, opts)
    gt, cam, template, people = _scene(tmp_path / "blur")
    masks = unpack_masks(gt)
    for f in range(4):
        owner, _ = _owners(gt, f, cam, template, people)
        assert np.array_equal(masks[f], owner == 0)


@pytest.mark.parametrize("bad", [-1, 9, 2.5, True, "3"])
def test_bad_bystanders(bad: object) -> None:
    with pytest.raises(ConfigError, match=r"--bystanders .* out of range; use an integer 0\.\.8"):
        SynthOptions(bystanders=bad).check()  # type: ignore[arg-type]
