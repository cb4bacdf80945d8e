"""``torchcap fit``: every bad input is a one-line error with exit status 2; end to end on a
synthetic clip with the real BlazePose models."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from helpers import require_default_models

from torchcap.cli.main import main
from torchcap.fit.outdir import MANIFEST_NAME

FIVE_FILES = ("motion.npz", "motion.bvh", "overlay.mp4", "config.yaml", "detections.npz")
S = np.diag([1.0, -1.0, -1.0])


def write_video(path: Path, frames: int = 3, size: tuple[int, int] = (64, 48),
                colour: tuple[int, int, int] | None = None) -> Path:
    rng = np.random.default_rng(0)
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"mp4v"), 30.0, size)
    assert vw.isOpened()
    for _ in range(frames):
        if colour is None:
            img = rng.integers(0, 256, (size[1], size[0], 3), dtype=np.uint8)
        else:
            img = np.full((size[1], size[0], 3), colour, np.uint8)
        vw.write(img)
    vw.release()
    return path


def _error(capsys: pytest.CaptureFixture[str], argv: list[str]) -> str:
    assert main(["fit", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("torchcap: error: ") and "\n" not in err, err
    assert "Traceback" not in err
    return err


@pytest.fixture
def clip(tmp_path: Path) -> Path:
    return write_video(tmp_path / "clip.mp4")


def test_missing_video(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    err = _error(capsys, ["--video", str(tmp_path / "none.mp4")])
    assert "none.mp4: no such video file" in err
    assert not (tmp_path / "none_torchcap").exists()


def test_video_xor_images(tmp_path: Path, clip: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert "exactly one of --video FILE and --images DIR" in _error(
        capsys, ["--video", str(clip), "--images", str(tmp_path)])
    assert "exactly one of --video FILE and --images DIR" in _error(capsys, [])


def test_intrinsics_with_wrong_keys(tmp_path: Path, clip: Path,
                                    capsys: pytest.CaptureFixture[str]) -> None:
    k = tmp_path / "K.json"
    k.write_text(json.dumps({"focal": 500, "width": 64, "height": 48}))
    err = _error(capsys, ["--video", str(clip), "--intrinsics", str(k)])
    assert "K.json: camera JSON lacks key 'fx'" in err and "fx, fy, cx, cy (or K)" in err
    k.write_text(json.dumps({"fx": 50, "fy": 50, "cx": 40, "cy": 30, "width": 80, "height": 60}))
    err = _error(capsys, ["--video", str(clip), "--intrinsics", str(k)])
    assert "the camera is 80x60 but the frames are 64x48" in err


def test_fov_and_intrinsics_together(tmp_path: Path, clip: Path,
                                     capsys: pytest.CaptureFixture[str]) -> None:
    k = tmp_path / "K.json"
    k.write_text(json.dumps({"fx": 50, "fy": 50, "cx": 32, "cy": 24, "width": 64, "height": 48}))
    err = _error(capsys, ["--video", str(clip), "--intrinsics", str(k), "--fov", "50"])
    assert "pass --intrinsics or --fov, not both" in err
    assert "--fov must be in (0, 180) degrees, got 200" in _error(
        capsys, ["--video", str(clip), "--fov", "200"])
    assert "--fov expects degrees" in _error(capsys, ["--video", str(clip), "--fov", "wide"])


def test_unknown_stage(clip: Path, capsys: pytest.CaptureFixture[str]) -> None:
    err = _error(capsys, ["--video", str(clip), "--stages", "pose,dance"])
    assert "unknown stage 'dance' in --stages; valid stages: detect, pose, silhouette, " \
        "refine, surface" in err
    err = _error(capsys, ["--video", str(clip), "--stages"])
    assert "--stages needs a comma list of stages: detect:" in err and "surface:" in err
    assert "--stages needs a comma list" in _error(capsys, ["--video", str(clip), "--stages", ","])


def test_template_without_rig(tmp_path: Path, clip: Path,
                              capsys: pytest.CaptureFixture[str]) -> None:
    mesh = tmp_path / "actor.obj"
    mesh.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    err = _error(capsys, ["--video", str(clip), "--template", str(mesh)])
    assert "actor.obj: a plain mesh has no rig (no actor.rig.yaml beside it)" in err
    assert not (tmp_path / "clip_torchcap").exists()


def test_folder_with_foreign_files(tmp_path: Path, clip: Path,
                                   capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "clip_torchcap"  # the default output folder
    out.mkdir()
    (out / "holiday.jpg").write_bytes(b"\xff\xd8 mine")
    err = _error(capsys, ["--video", str(clip)])
    assert "holiday.jpg" in err and "--overwrite" in err
    (out / "config.yaml").write_text("mine too")
    err = _error(capsys, ["--video", str(clip), "--overwrite"])
    assert "config.yaml was not written by torchcap" in err
    assert (out / "config.yaml").read_text() == "mine too"
    assert (out / "holiday.jpg").read_bytes() == b"\xff\xd8 mine"
    assert not (out / MANIFEST_NAME).exists()


def test_fewer_than_two_frames(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    one = write_video(tmp_path / "one.mp4", frames=1)
    err = _error(capsys, ["--video", str(one), "--out", str(tmp_path / "o")])
    assert "one.mp4 has 1 frame; torchcap fit needs at least 2 frames" in err


def test_bad_subject(tmp_path: Path, clip: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = ["--out", str(tmp_path / "o")]
    assert "needs four finite numbers" in _error(capsys, ["--video", str(clip), *out,
                                                          "--subject", "1,2,3"])
    assert "the box lies outside the" in _error(capsys, ["--video", str(clip), *out,
                                                         "--subject", "5000,0,10,10"])


def test_unknown_set_key(clip: Path, capsys: pytest.CaptureFixture[str]) -> None:
    err = _error(capsys, ["--video", str(clip), "--set", "pose.windw=40"])
    assert "unknown config key 'pose.windw'" in err and "window" in err
    assert "must look like section.key=value" in _error(
        capsys, ["--video", str(clip), "--set", "x"])


def test_missing_images_folder(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    err = _error(capsys, ["--images", str(tmp_path / "none")])
    assert "no such folder of images" in err


# --------------------------------------------------------------- end to end


@pytest.fixture(scope="module")
def real_models() -> Path:
    """Folder of the installed default models (skip, or fail when CI=true, without them)."""
    return require_default_models()


@pytest.mark.slow
def test_fit_end_to_end_on_synth(tmp_path: Path, real_models: Path,
                                 capsys: pytest.CaptureFixture[str]) -> None:
    from torchcap.io.bvh import bvh_points, read_bvh
    from torchcap.rig.joints import JOINT_NAMES, PARAM_NAMES

    syn, fit = tmp_path / "S", tmp_path / "F"
    assert main(["synth", "--out", str(syn), "--frames", "12", "--size", "320x240",
                 "--motion", "walk", "--quiet"]) == 0
    argv = ["fit", "--video", str(syn / "video.mp4"), "--intrinsics", str(syn / "camera.json"),
            "--template", str(syn / "template.npz"), "--out", str(fit)]
    capsys.readouterr()
    assert main(argv) == 0
    cap = capsys.readouterr()
    assert "running the detector" in cap.err and "12 frames 320x240" in cap.out
    assert "subject: the largest and longest seen of 1 people in the opening scan" in cap.err
    assert "detect [" in cap.err and "pose [" in cap.err and "overlay [" in cap.err
    assert "detections detected" in cap.out and "files: " in cap.out
    # detection keeps the frames for the overlay's pass: one decode of the video
    assert "the input decoded in 1 pass(es)" in cap.out
    for name in FIVE_FILES:
        assert (fit / name).is_file(), name
    assert not [p for p in fit.iterdir() if ".tmp" in p.name]

    n = 12
    with np.load(fit / "motion.npz") as z:
        shapes = {"params": (n, 33), "joints3d": (n, 16, 3), "joints2d": (n, 16, 2),
                  "K": (3, 3), "joint_names": (16,), "param_names": (33,), "fps": (),
                  "frame": (), "valid": (n,), "e2d": (n,), "e3d": (n,), "ed": (n,),
                  "use3d": (n,), "detector_joints2d": (n, 16, 2), "sides_swapped": (n, 2),
                  "template": ()}
        assert set(z.files) == set(shapes)
        for key, shape in shapes.items():
            assert z[key].shape == shape, key
        for key in ("params", "joints3d", "joints2d", "detector_joints2d", "e2d", "e3d", "ed"):
            assert np.isfinite(z[key]).all(), key
        assert str(z["frame"]) == "camera" and float(z["fps"]) == 30.0
        assert str(z["template"]) == "template.npz" and (fit / "template.npz").is_file()
        assert z["valid"].dtype == bool and z["use3d"].dtype == bool and z["valid"].all()
        assert list(z["joint_names"]) == list(JOINT_NAMES)
        assert list(z["param_names"]) == list(PARAM_NAMES)
        cam = json.loads((syn / "camera.json").read_text())
        assert np.allclose(z["K"], [[cam["fx"], 0, cam["cx"]], [0, cam["fy"], cam["cy"]],
                                    [0, 0, 1]])
        joints3d = z["joints3d"]
    with np.load(syn / "gt.npz") as gt:  # a sanity bound, not an accuracy test
        assert np.linalg.norm(joints3d - gt["joints3d"], axis=-1).mean() < 0.5

    clip = read_bvh(fit / "motion.bvh")
    assert clip.num_frames == n
    points = bvh_points(clip)[:, [clip.names.index(j) for j in JOINT_NAMES]]
    np.testing.assert_allclose(points, joints3d @ S, atol=1e-3)

    cfg = (fit / "config.yaml").read_text()
    for section in ("camera:", "pose:", "silhouette:", "solver:", "runtime:"):
        assert section in cfg
    from torchcap.config import load_config

    assert load_config(fit / "config.yaml") == load_config()

    vc = cv2.VideoCapture(str(fit / "overlay.mp4"))
    assert int(vc.get(cv2.CAP_PROP_FRAME_COUNT)) == n
    assert (int(vc.get(cv2.CAP_PROP_FRAME_WIDTH)), int(vc.get(cv2.CAP_PROP_FRAME_HEIGHT))) \
        == (320, 240)
    vc.release()

    # Second run: the detection cache is reused, the outputs replaced.
    mtime = (fit / "detections.npz").stat().st_mtime_ns
    assert main(argv) == 0
    cap = capsys.readouterr()
    assert "reusing the cached detections" in cap.err and "detections cached" in cap.out
    assert main([*argv, "--quiet"]) == 0
    cap = capsys.readouterr()
    assert cap.err == "" and "detections cached" in cap.out
    assert (fit / "detections.npz").stat().st_mtime_ns == mtime
    manifest = json.loads((fit / MANIFEST_NAME).read_text())
    assert set(FIVE_FILES) <= set(manifest["files"])


@pytest.mark.slow
def test_fit_nobody_visible(tmp_path: Path, real_models: Path,
                            capsys: pytest.CaptureFixture[str]) -> None:
    video = write_video(tmp_path / "wall.mp4", frames=4, size=(160, 120), colour=(90, 140, 60))
    err = _error(capsys, ["--video", str(video), "--quiet"])
    assert "wall.mp4: no person was found in any of its 4 frames" in err
    out = tmp_path / "wall_torchcap"
    assert not (out / "motion.npz").exists()
    assert (out / "detections.npz").is_file()  # detections are cached even so


@pytest.mark.slow
def test_fit_images_nobody_visible(tmp_path: Path, real_models: Path,
                                   capsys: pytest.CaptureFixture[str]) -> None:
    d = tmp_path / "shots"
    d.mkdir()
    for i in range(3):
        cv2.imwrite(str(d / f"img{i}.png"), np.full((90, 120, 3), 200, np.uint8))
    err = _error(capsys, ["--images", str(d), "--quiet"])
    assert "no person was found in any of its 3 frames" in err
    assert (tmp_path / "shots_torchcap" / "detections.npz").is_file()


# ------------------------------------------------------------ pipeline helpers


def test_default_out_dir_and_stages(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from torchcap.fit.inputs import default_out_dir
    from torchcap.fit.stages import parse_stages

    assert default_out_dir(video="a/b/clip.v1.mp4") == Path("a/b/clip.v1_torchcap")
    assert default_out_dir(images="a/frames/") == Path("a/frames_torchcap")
    monkeypatch.chdir(tmp_path)
    assert default_out_dir(images=".") == tmp_path.parent / f"{tmp_path.name}_torchcap"
    assert parse_stages(" Pose ") == ("detect", "pose")
    assert parse_stages(["pose", "pose"]) == ("detect", "pose")
    assert parse_stages("silhouette") == ("detect", "pose", "silhouette")
    assert parse_stages("detect") == ("detect",)
    assert parse_stages("refine") == ("detect", "pose", "silhouette", "refine")
    assert parse_stages("surface") == ("detect", "pose", "silhouette", "refine", "surface")
    assert parse_stages("pose,surface") == parse_stages("surface")


def test_non_finite_motion_is_refused_naming_the_frame() -> None:
    import torch

    from torchcap.camera.camera import Camera
    from torchcap.errors import ShapeError
    from torchcap.fit.pose_stage import motion_arrays
    from torchcap.pose import MotionEstimate
    from torchcap.rig.skeleton import Skeleton

    n = 5

    def estimate(**bad: float) -> MotionEstimate:
        arrays = {"params": torch.zeros(n, 33, dtype=torch.float64),
                  "joints3d": torch.zeros(n, 16, 3, dtype=torch.float64),
                  "joints2d": torch.zeros(n, 16, 2, dtype=torch.float64)}
        energies = {k: np.zeros(n) for k in ("e2d", "e3d", "ed")}
        for key, frame in bad.items():
            if key in arrays:
                arrays[key][int(frame)] = float("nan")
            else:
                energies[key][int(frame)] = float("inf")
        return MotionEstimate(valid=np.ones(n, bool), energies=energies,
                              use3d=np.ones(n, bool), swapped=np.zeros((n, 2), bool),
                              init=arrays["params"].clone(),
                              detector_joints2d=arrays["joints2d"].clone(),
                              timings={}, **arrays)

    sk, cam = Skeleton.default(), Camera.from_fov(64, 48, 55.0)
    arrays = motion_arrays(estimate(), sk, cam, 30.0)
    assert str(arrays["frame"]) == "camera" and arrays["K"].shape == (3, 3)
    with pytest.raises(ShapeError, match="params of frame 3 is not finite"):
        motion_arrays(estimate(params=3), sk, cam, 30.0)
    with pytest.raises(ShapeError, match="joints2d of frame 1 is not finite"):
        motion_arrays(estimate(joints2d=1), sk, cam, 30.0)
    with pytest.raises(ShapeError, match="energy ed of frame 4 is not finite"):
        motion_arrays(estimate(ed=4), sk, cam, 30.0)
