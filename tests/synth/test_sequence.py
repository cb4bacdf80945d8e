"""``synthesize``: outputs, their consistency, determinism; real BVH and MakeHuman end to end."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from helpers import read_video_frames, require_shared

from torchcap.camera.camera import Camera
from torchcap.cli.main import main
from torchcap.errors import ConfigError
from torchcap.io.masks import pack_masks, unpack_masks
from torchcap.render.rasterize import rasterize
from torchcap.rig.joints import JOINT_NAMES, PARAM_NAMES
from torchcap.rig.template import Template
from torchcap.synth.cloth import cloth_offsets
from torchcap.synth.sequence import SynthOptions, parse_root_rotation, synthesize

SMALL = SynthOptions(frames=6, size=(128, 96), motion="jumping_jack", cloth="loose", seed=7)


@pytest.fixture(scope="module")
def small(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("synth") / "seq"
    return out, synthesize(out, None, SMALL)


def test_outputs_and_ground_truth_agree(small: tuple[Path, dict]) -> None:
    out, summary = small
    assert sorted(p.name for p in out.iterdir()) == ["camera.json", "gt.npz", "template.npz",
                                                     "video.mp4"]
    assert summary["num_frames"] == 6 and summary["size"] == (128, 96)
    frames = read_video_frames(out / "video.mp4")
    assert len(frames) == 6 and frames[0].shape == (96, 128, 3)
    cam = Camera.from_file(out / "camera.json")
    template = Template.load(out / "template.npz")
    with np.load(out / "gt.npz") as gt:
        n, v = 6, template.num_vertices
        assert gt["params"].shape == (n, 33) and gt["joints3d"].shape == (n, 16, 3)
        assert gt["joints2d"].shape == (n, 16, 2) and gt["vertices"].shape == (n, v, 3)
        assert gt["vertices"].dtype == np.float32
        assert gt["faces"].shape == (template.faces.shape[0], 3)
        assert tuple(gt["joint_names"]) == JOINT_NAMES and tuple(gt["param_names"]) == PARAM_NAMES
        assert tuple(gt["image_size"]) == (128, 96) and float(gt["fps"]) == 30.0
        assert str(gt["cloth"]) == "loose" and str(gt["motion"]) == "procedural:jumping_jack"
        np.testing.assert_allclose(gt["K"], cam.K.numpy(), atol=1e-6)
        params = torch.from_numpy(gt["params"])
        # joints: FK of the template's skeleton, camera frame, and their projection
        np.testing.assert_allclose(gt["joints3d"], template.skeleton(params).joints.numpy(),
                                   atol=1e-6)
        np.testing.assert_allclose(gt["joints2d"], cam.project(torch.from_numpy(
            gt["joints3d"]).float()).numpy(), atol=1e-3)
        assert float(gt["joints3d"][..., 2].min()) > 2.0  # metres in front of the camera
        # vertices: skinning plus the known cloth motion
        skinned = template.pose(params.float())
        cloth = cloth_offsets(template, params.float(), 30.0, "loose", 7)
        np.testing.assert_allclose(gt["vertices"], (skinned + cloth).numpy(), atol=1e-5)
        rms = cloth.norm(dim=-1).pow(2).mean(-1).sqrt().numpy() * 1000
        np.testing.assert_allclose(gt["cloth_rms_mm"], rms, rtol=1e-4)
        assert float(gt["cloth_rms_mm"].min()) > 1.0
        # masks: the silhouettes of those vertices
        masks = unpack_masks(gt)
        assert masks.shape == (n, 96, 128)
        for f in (0, 5):
            frags = rasterize(torch.from_numpy(gt["vertices"][f]), template.faces, cam)
            assert np.array_equal(masks[f], frags.mask.numpy())
        assert 0.02 < masks.mean() < 0.5
        # the person is drawn where the mask says: the frame differs from the background there
        inside = frames[0][masks[0]].astype(float).mean(0)
        outside = frames[0][~masks[0]].astype(float).mean(0)
        assert np.abs(inside - outside).max() > 10
        j2d = gt["joints2d"][0].round().astype(int)
        assert masks[0][j2d[:, 1].clip(0, 95), j2d[:, 0].clip(0, 127)].mean() > 0.8
    assert not any(".tmp" in p.name for p in out.iterdir())


def test_deterministic_for_a_seed(small: tuple[Path, dict], tmp_path: Path) -> None:
    out, _ = small
    again = tmp_path / "again"
    synthesize(again, None, SMALL)
    with np.load(out / "gt.npz") as a, np.load(again / "gt.npz") as b:
        for key in a.files:
            assert np.array_equal(a[key], b[key]), key
    first, second = read_video_frames(out / "video.mp4"), read_video_frames(again / "video.mp4")
    for fa, fb in zip(first, second, strict=True):
        assert np.array_equal(fa, fb)
    other = tmp_path / "other"
    synthesize(other, None, SynthOptions(frames=6, size=(128, 96), motion="jumping_jack", seed=8))
    with np.load(out / "gt.npz") as a, np.load(other / "gt.npz") as b:
        assert not np.allclose(a["joints2d"], b["joints2d"])


def test_motion_blur_and_no_noise(tmp_path: Path) -> None:
    opts = SynthOptions(frames=3, size=(96, 64), motion="wave", cloth="none", noise=0.0,
                        motion_blur=3, yaw_deg=0.0, pitch_deg=0.0)
    synthesize(tmp_path / "blur", None, opts)
    with np.load(tmp_path / "blur" / "gt.npz") as gt:
        assert float(np.abs(gt["cloth_rms_mm"]).max()) == 0.0
        template = Template.load(tmp_path / "blur" / "template.npz")
        torch.testing.assert_close(torch.from_numpy(gt["vertices"]),
                                   template.pose(torch.from_numpy(gt["params"]).float()),
                                   atol=1e-5, rtol=0)
        cam = Camera.from_file(tmp_path / "blur" / "camera.json")
        frags = rasterize(torch.from_numpy(gt["vertices"][1]), template.faces, cam)
        assert np.array_equal(unpack_masks(gt)[1], frags.mask.numpy())


def test_bvh_and_makehuman_end_to_end(tmp_path: Path, makehuman_dir: Path,
                                      capsys: pytest.CaptureFixture[str]) -> None:
    bvh = require_shared("bvh", "cmu_131_01_walk.bvh")
    photo = require_shared("davis", "dance-twirl", "JPEGImages", "00000.jpg")
    out = tmp_path / "mh"
    code = main(["synth", "--out", str(out), "--template", str(makehuman_dir), "--bvh", str(bvh),
                 "--frames", "8", "--fps", "15", "--size", "160x120", "--cloth", "skirt",
                 "--background", str(photo), "--seed", "2", "--quiet"])
    assert code == 0
    printed = capsys.readouterr().out
    assert "8 frames 160x120 at 15 fps, motion cmu_131_01_walk.bvh, cloth skirt" in printed
    template = Template.load(out / "template.npz")
    assert template.num_vertices > 10000  # the MakeHuman body, not the default template
    with np.load(out / "gt.npz") as gt:
        assert gt["params"].shape == (8, 33) and str(gt["motion"]) == "cmu_131_01_walk.bvh"
        params = torch.from_numpy(gt["params"])
        lo, hi = template.skeleton.lower.double(), template.skeleton.upper.double()
        assert bool(((params[:, 6:] >= lo[6:] - 1e-6) & (params[:, 6:] <= hi[6:] + 1e-6)).all())
        # the clip walks: the pelvis moves between the first and last frame
        step = np.linalg.norm(gt["joints3d"][-1, 0] - gt["joints3d"][0, 0])
        assert step > 0.05
        assert unpack_masks(gt).any((1, 2)).all()  # the person is in every frame
    assert len(read_video_frames(out / "video.mp4")) == 8


def test_eval_scores_synthetic_ground_truth(small: tuple[Path, dict], tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    """A prediction made from the ground truth plus a known error scores that error."""
    gt_dir, _ = small
    pred = tmp_path / "pred"
    pred.mkdir()
    with np.load(gt_dir / "gt.npz") as gt:
        offset = np.array([0.0, 0.0, 0.02])  # 20 mm along the optical axis
        np.savez(pred / "motion.npz", params=gt["params"], joints3d=gt["joints3d"] + offset,
                 joints2d=gt["joints2d"] + np.array([3.0, 4.0]), K=gt["K"],
                 joint_names=gt["joint_names"], fps=gt["fps"], frame=np.array("camera"))
        np.savez(pred / "surface.npz", vertices=gt["vertices"], faces=gt["faces"])
        np.savez(pred / "silhouettes.npz", **pack_masks(unpack_masks(gt)))
    report = tmp_path / "report.json"
    assert main(["eval", "--pred", str(pred), "--gt", str(gt_dir), "--json", str(report)]) == 0
    import json

    metrics = json.loads(report.read_text())["metrics"]
    assert metrics["mpjpe"]["mean"] == pytest.approx(20.0, abs=1e-3)
    assert metrics["rr_mpjpe"]["mean"] == pytest.approx(0.0, abs=1e-3)
    assert metrics["err2d"]["mean"] == pytest.approx(5.0, abs=1e-6)
    assert metrics["iou"]["mean"] == pytest.approx(1.0)
    assert metrics["v2v"]["mean"] == pytest.approx(0.0, abs=1e-6)
    assert "mpjpe" in capsys.readouterr().out


def _joints2d(out: Path, opts: SynthOptions) -> np.ndarray:
    synthesize(out, None, opts)
    with np.load(out / "gt.npz") as gt:
        return gt["joints2d"]


def test_root_rotation_turns_the_motion(tmp_path: Path) -> None:
    base = dict(frames=3, size=(96, 64), motion="walk", cloth="none", noise=0.0, yaw_deg=0.0,
                pitch_deg=0.0)
    upright = _joints2d(tmp_path / "up", SynthOptions(**base))
    # 180 degrees about the front-back axis: upside down (image y down), still facing us
    flipped = _joints2d(tmp_path / "flip", SynthOptions(**base, root_rotation_deg=(0, 0, 180)))
    head, ankles = JOINT_NAMES.index("head"), [JOINT_NAMES.index(n) for n in ("left_ankle",
                                                                              "right_ankle")]
    lh, rh = JOINT_NAMES.index("left_hip"), JOINT_NAMES.index("right_hip")
    assert bool((upright[:, head, 1] < upright[:, ankles, 1].min(1)).all())
    assert bool((flipped[:, head, 1] > flipped[:, ankles, 1].max(1)).all())
    # the yaw counts from the front before the turn: 90 degrees about the vertical shows the
    # actor side-on, the hips one behind the other
    side = _joints2d(tmp_path / "side", SynthOptions(**base, root_rotation_deg=(0.0, 90.0, 0.0)))
    hips_up = np.abs(upright[:, lh, 0] - upright[:, rh, 0])
    assert bool((np.abs(side[:, lh, 0] - side[:, rh, 0]) < 0.2 * hips_up).all())
    with np.load(tmp_path / "flip" / "gt.npz") as gt:  # inside the image
        assert bool((gt["joints2d"] > 0).all() and (gt["joints2d"][..., 0] < 96).all())


@pytest.mark.parametrize("bad", [(1.0, 2.0), (0.0, float("nan"), 0.0), "0,0,180",
                                 (0.0, float("inf"), 1.0), (1, 2, True)])
def test_bad_root_rotation(bad: object) -> None:
    with pytest.raises(ConfigError, match=r"--root-rotation must be three finite numbers"):
        SynthOptions(root_rotation_deg=bad).check()  # type: ignore[arg-type]


@pytest.mark.parametrize("text", ["1,2", "a,b,c", "1,2,nan", "", "1,,2"])
def test_parse_root_rotation_rejects(text: str) -> None:
    with pytest.raises(ConfigError, match=r"--root-rotation must be three finite numbers RX,RY,RZ"):
        parse_root_rotation(text)
    assert parse_root_rotation(" -90, 0,1.5 ") == (-90.0, 0.0, 1.5)


@pytest.mark.parametrize("motion", ["handstand", "cartwheel", "floor_spin"])
def test_turned_motions_in_view_and_on_the_floor(tmp_path: Path, motion: str) -> None:
    synthesize(tmp_path / motion, None, SynthOptions(frames=8, size=(96, 64), motion=motion,
                                                     cloth="none", noise=0.0, seed=1))
    with np.load(tmp_path / motion / "gt.npz") as gt:
        masks = unpack_masks(gt)
        j2d, j3d = gt["joints2d"], gt["joints3d"]
    assert masks.any((1, 2)).all() and not masks[:, :, [0, -1]].any()  # inside the frame
    head, pelvis = JOINT_NAMES.index("head"), JOINT_NAMES.index("pelvis")
    if motion == "handstand":  # upside down in the image: the camera stays upright
        ankle = JOINT_NAMES.index("left_ankle")
        assert bool((j2d[:, head, 1] > j2d[:, ankle, 1]).all())
    if motion == "floor_spin":  # lying: the head is hardly higher than the pelvis
        rise = j3d[:, pelvis, 1] - j3d[:, head, 1]  # camera y is down
        length = np.linalg.norm(j3d[:, head] - j3d[:, pelvis], axis=-1)
        assert bool((rise < 0.5 * length).all())


@pytest.mark.parametrize(("size", "message"), [
    ((427, 240), r"--size 427x240: width and height must be even .* e\.g\. 426x240"),
    ((96, 63), r"--size 96x63: width and height must be even .* e\.g\. 96x62"),
    ((8, 64), r"size 8x64 is out of range; width and height must be in 16\.\."),
])
def test_bad_size(size: tuple[int, int], message: str) -> None:
    """An odd size would give a video one pixel narrower than its camera and ground truth."""
    with pytest.raises(ConfigError, match=message):
        SynthOptions(size=size).check()
    SynthOptions(size=(size[0] - size[0] % 2 + 16, size[1] - size[1] % 2 + 16)).check()
