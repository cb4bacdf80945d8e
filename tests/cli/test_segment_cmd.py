"""``torchcap segment`` and ``torchcap fit --stages pose,silhouette``: one-line errors for every
bad input, end to end on DAVIS (ground-truth model masks) and on a synthetic clip."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from helpers import read_video_frames, require_default_models, require_shared

from torchcap.cli.main import main
from torchcap.fit.outdir import MANIFEST_NAME
from torchcap.io.masks import pack_masks, unpack_masks

DAVIS = ("davis", "dance-twirl")
SEG_FILES = ("silhouettes.npz", "silhouettes.mp4")


def _error(capsys: pytest.CaptureFixture[str], argv: list[str]) -> str:
    assert main(["segment", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("torchcap: error: ") and "\n" not in err, err
    assert "Traceback" not in err
    return err


def _disc(h: int, w: int, cy: float, cx: float, r: float) -> np.ndarray:
    yy, xx = np.mgrid[:h, :w]
    return (yy - cy) ** 2 + (xx - cx) ** 2 <= r * r


@pytest.fixture
def shots(tmp_path: Path) -> tuple[Path, np.ndarray]:
    """Three 64x48 images of a red disc on green, and the disc masks."""
    d = tmp_path / "shots"
    d.mkdir()
    truth = np.stack([_disc(48, 64, 24, 24 + 4 * i, 10) for i in range(3)])
    rng = np.random.default_rng(0)
    for i, t in enumerate(truth):
        img = np.where(t[..., None], np.array([30, 30, 200.0]), np.array([40, 170, 50.0]))
        img = np.clip(img + rng.normal(0, 5, img.shape), 0, 255).astype(np.uint8)
        cv2.imwrite(str(d / f"f{i:02d}.png"), img)
    return d, truth


def _mask_folder(folder: Path, masks: np.ndarray) -> Path:
    folder.mkdir()
    for i, m in enumerate(masks):
        cv2.imwrite(str(folder / f"{i:05d}.png"), m.astype(np.uint8) * 255)
    return folder


def test_model_masks_on_images_round_trip(tmp_path: Path, shots: tuple[Path, np.ndarray],
                                          capsys: pytest.CaptureFixture[str]) -> None:
    d, truth = shots
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))
    model = np.stack([cv2.dilate(t.astype(np.uint8), k).astype(bool) for t in truth])
    np.savez(tmp_path / "model.npz", **pack_masks(model))  # type: ignore[arg-type]
    gt = _mask_folder(tmp_path / "gt", truth)
    out = tmp_path / "out"
    for seg in ("torchcap", "opencv"):
        assert main(["segment", "--images", str(d), "--model-masks", str(tmp_path / "model.npz"),
                     "--gt-masks", str(gt), "--out", str(out), "--segmenter", seg,
                     "--quiet"]) == 0
        cap = capsys.readouterr()
        assert cap.err == "" and "3 frames 64x48" in cap.out and f"segmenter {seg}" in cap.out
        assert "IoU vs --gt-masks: mean" in cap.out and "model masks from model-masks" in cap.out
        report = json.loads((out / "segment.json").read_text())
        assert report["segmenter"] == seg and len(report["per_frame_iou"]) == 3
        assert report["mean_iou"] > 0.7
        with np.load(out / "silhouettes.npz") as z:
            masks = unpack_masks(z)
            assert masks.shape == (3, 48, 64) and str(z["segmenter"]) == seg
            assert z["image_size"].tolist() == [64, 48] and z["status"].tolist() == [0, 0, 0]
            assert float(z["fps"]) == 30.0 and z["model_iou"].shape == (3,)
        assert len(read_video_frames(out / "silhouettes.mp4")) == 3
    manifest = json.loads((out / MANIFEST_NAME).read_text())
    assert {*SEG_FILES, "segment.json"} <= set(manifest["files"])
    assert not [p for p in out.iterdir() if ".tmp" in p.name]


def test_bad_inputs(tmp_path: Path, shots: tuple[Path, np.ndarray],
                    capsys: pytest.CaptureFixture[str]) -> None:
    d, truth = shots
    out = ["--out", str(tmp_path / "o")]
    img = ["--images", str(d)]
    # given only the frames, segment detects the person itself (tests/fit/test_input_truth.py)
    err = _error(capsys, [*img, *out, "--subject", "auto", "--model-masks", str(d)])
    assert "--subject picks the person to detect; it cannot change --motion" in err
    assert "--subject 'x' is not understood" in _error(capsys, [*img, *out, "--subject", "x"])
    two = _mask_folder(tmp_path / "two", truth[:2])
    assert "--model-masks" in (err := _error(capsys, [*img, *out, "--model-masks", str(two)]))
    assert "has 2 frames but" in err and "has 3" in err
    err = _error(capsys, [*img, *out, "--model-masks", str(tmp_path / "m.npz")])
    assert "m.npz: no such .npz file or folder of mask images" in err
    empty = tmp_path / "empty"
    empty.mkdir()
    assert "no mask images" in _error(capsys, [*img, *out, "--model-masks", str(empty)])
    big = _mask_folder(tmp_path / "big", np.zeros((3, 20, 30), bool))
    assert "are 30x20 but" in _error(capsys, [*img, *out, "--model-masks", str(big)])
    three = _mask_folder(tmp_path / "three", truth)
    err = _error(capsys, [*img, *out, "--model-masks", str(three), "--gt-masks", str(two)])
    assert "--gt-masks" in err and "has 2 frames but" in err and "has 3" in err
    err = _error(capsys, [*img, *out, "--model-masks", str(three), "--segmenter", "magic"])
    assert "unknown segmenter 'magic'; valid segmenters: torchcap, opencv" in err
    np.savez(tmp_path / "motion.npz", params=np.zeros((3, 33)))
    err = _error(capsys, [*img, *out, "--model-masks", str(three), "--motion",
                          str(tmp_path / "motion.npz")])
    assert "pass --model-masks or --motion, not both" in err
    err = _error(capsys, [*img, *out, "--motion", str(tmp_path / "none.npz")])
    assert "none.npz: no such file" in err
    np.savez(tmp_path / "bad.npz", joints3d=np.zeros((3, 16, 3)))
    assert "no 'params' array" in _error(capsys, [*img, *out, "--motion",
                                                    str(tmp_path / "bad.npz")])
    np.savez(tmp_path / "body.npz", params=np.zeros((3, 33)), frame=np.asarray("body"))
    assert "in the 'body' frame" in _error(capsys, [*img, *out, "--motion",
                                                      str(tmp_path / "body.npz")])
    err = _error(capsys, [*img, *out, "--motion", str(tmp_path / "motion.npz")])
    assert "has no joints3d to size the default template from; pass --template" in err
    np.savez(tmp_path / "m4.npz", params=np.zeros((4, 33)), joints3d=np.zeros((4, 16, 3)))
    err = _error(capsys, [*img, *out, "--motion", str(tmp_path / "m4.npz"), "--fov", "50",
                          "--template", str(tmp_path / "none.npz")])
    assert "none.npz" in err
    err = _error(capsys, [*img, *out, "--model-masks", str(three), "--fov", "50",
                          "--intrinsics", str(tmp_path / "K.json")])
    assert "pass --intrinsics or --fov, not both" in err
    assert "no such detection file" in _error(
        capsys, [*img, *out, "--detections", str(tmp_path / "det.npz")])
    assert "no such folder of images" in _error(
        capsys, ["--images", str(tmp_path / "nope"), *out, "--model-masks", str(three)])
    assert not (tmp_path / "o" / "silhouettes.npz").exists()


def test_fit_stage_names(capsys: pytest.CaptureFixture[str]) -> None:
    from torchcap.fit.stages import parse_stages, parse_stages_raw

    assert parse_stages("silhouette") == ("detect", "pose", "silhouette")
    assert parse_stages("silhouette,pose") == ("detect", "pose", "silhouette")
    assert parse_stages_raw("silhouette") == ("silhouette",)
    err_argv = ["fit", "--video", "none.mp4", "--stages", "pose,silhouette", "--segmenter", "x"]
    assert main(err_argv) == 2
    err = capsys.readouterr().err
    assert "unknown segmenter 'x'; valid segmenters: torchcap, opencv" in err


# --------------------------------------------------------------- end to end


def _davis_frames(tmp_path: Path, n: int) -> tuple[Path, Path]:
    """Folders linking DAVIS dance-twirl's first ``n`` images and their ground-truth masks."""
    davis = require_shared(*DAVIS)
    imgs, anns = tmp_path / "img", tmp_path / "ann"
    imgs.mkdir()
    anns.mkdir()
    for i in range(n):
        (imgs / f"{i:05d}.jpg").symlink_to(davis / "JPEGImages" / f"{i:05d}.jpg")
        (anns / f"{i:05d}.png").symlink_to(davis / "Annotations" / f"{i:05d}.png")
    return imgs, anns


@pytest.mark.slow
def test_segment_davis_with_ground_truth_model_masks(tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    imgs, anns = _davis_frames(tmp_path, 4)
    out = tmp_path / "out"
    assert main(["segment", "--images", str(imgs), "--model-masks", str(anns), "--gt-masks",
                 str(anns), "--out", str(out), "--quiet"]) == 0
    cap = capsys.readouterr()
    assert "4 frames 854x480" in cap.out
    report = json.loads((out / "segment.json").read_text())
    assert report["mean_iou"] > 0.7 and min(report["per_frame_iou"]) > 0.7
    with np.load(out / "silhouettes.npz") as z:
        masks = unpack_masks(z)
    assert masks.shape == (4, 480, 854)
    from torchcap.eval.sequence import load_prediction  # torchcap eval reads the file

    assert load_prediction(out).frames == {"silhouettes.npz": 4}
    video = read_video_frames(out / "silhouettes.mp4")
    assert len(video) == 4 and video[0].shape == (480, 854, 3)


@pytest.mark.slow
def test_segment_davis_full_chain_from_real_detections(tmp_path: Path,
                                                        capsys: pytest.CaptureFixture[str]) -> None:
    """Real BlazePose detections (with person-probability maps) -> batch pose -> trimap ->
    torchcap's GrabCut, scored against DAVIS's masks."""
    require_default_models()
    imgs, anns = _davis_frames(tmp_path, 12)
    det = tmp_path / "det.npz"
    assert main(["detect", "--images", str(imgs), "--out", str(det), "--segmentation",
                 "--fps", "24", "--quiet"]) == 0
    capsys.readouterr()
    out = tmp_path / "out"
    scores = {}
    for seg in ("torchcap", "opencv"):
        assert main(["segment", "--images", str(imgs), "--detections", str(det), "--gt-masks",
                     str(anns), "--out", str(out), "--segmenter", seg, "--quiet",
                     "--overwrite"]) == 0
        assert "12 frames 854x480" in capsys.readouterr().out
        scores[seg] = json.loads((out / "segment.json").read_text())["mean_iou"]
    # Measured: torchcap 0.879, cv2.grabCut 0.745 on these 12 frames (BENCHMARKS.md: all 90).
    assert scores["torchcap"] > 0.86 and scores["torchcap"] > scores["opencv"] + 0.05, scores


def _motion_from_gt(syn: Path) -> Path:
    with np.load(syn / "gt.npz") as z:
        np.savez(syn / "motion.npz", params=z["params"], joints3d=z["joints3d"], K=z["K"],
                 fps=z["fps"], frame=np.asarray("camera"))
    return syn / "motion.npz"


@pytest.mark.slow
def test_segment_synthetic_motion_scores_against_gt(tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    syn = tmp_path / "S"
    assert main(["synth", "--out", str(syn), "--frames", "4", "--size", "160x120",
                 "--quiet"]) == 0
    motion = _motion_from_gt(syn)
    out = tmp_path / "seg"
    for seg in ("torchcap", "opencv"):
        argv = ["segment", "--video", str(syn / "video.mp4"), "--motion", str(motion),
                "--template", str(syn / "template.npz"), "--gt-masks", str(syn / "gt.npz"),
                "--out", str(out), "--segmenter", seg, "--quiet"]
        assert main(argv) == 0
        assert "model masks from motion" in capsys.readouterr().out
        report = json.loads((out / "segment.json").read_text())
        assert report["mean_iou"] > 0.7, report
    assert main(["eval", "--pred", str(out), "--gt", str(syn)]) == 0
    assert "iou" in capsys.readouterr().out
    four = tmp_path / "four"
    _mask_folder(four, np.zeros((5, 120, 160), bool))
    err = _error(capsys, ["--video", str(syn / "video.mp4"), "--motion", str(motion),
                          "--template", str(syn / "template.npz"), "--gt-masks", str(four),
                          "--out", str(out)])
    assert "--gt-masks" in err and "has 5 frames but" in err and "has 4" in err


@pytest.mark.slow
def test_fit_with_the_silhouette_stage(tmp_path: Path,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    require_default_models()
    syn, fit = tmp_path / "S", tmp_path / "F"
    assert main(["synth", "--out", str(syn), "--frames", "6", "--size", "320x240",
                 "--motion", "walk", "--quiet"]) == 0
    argv = ["fit", "--video", str(syn / "video.mp4"), "--intrinsics", str(syn / "camera.json"),
            "--template", str(syn / "template.npz"), "--out", str(fit), "--stages", "silhouette"]
    capsys.readouterr()
    assert main(argv) == 0
    cap = capsys.readouterr()
    assert "the silhouette stage needs pose; running pose, silhouette" in cap.err
    assert "silhouette [" in cap.err and "silhouette " in cap.out.split("time:")[1]
    for name in (*SEG_FILES, "motion.npz", "overlay.mp4"):
        assert (fit / name).is_file(), name
    with np.load(fit / "silhouettes.npz") as z:
        assert unpack_masks(z).shape == (6, 240, 320) and str(z["segmenter"]) == "torchcap"
        assert np.isfinite(z["model_iou"]).all() and z["fg_fraction"].max() > 0.01
    assert main(["eval", "--pred", str(fit), "--gt", str(syn)]) == 0
    table = capsys.readouterr().out
    iou_row = next(line for line in table.splitlines() if line.startswith("iou"))
    assert float(iou_row.split()[2]) > 0.6
    manifest = json.loads((fit / MANIFEST_NAME).read_text())
    assert set(SEG_FILES) <= set(manifest["files"])

    # torchcap segment from the cached detections: the batch pose estimation runs first.
    out = tmp_path / "seg"
    assert main(["segment", "--video", str(syn / "video.mp4"), "--detections",
                 str(fit / "detections.npz"), "--intrinsics", str(syn / "camera.json"),
                 "--template", str(syn / "template.npz"), "--gt-masks", str(syn / "gt.npz"),
                 "--out", str(out), "--segmenter", "opencv", "--quiet"]) == 0
    assert "model masks from detections" in capsys.readouterr().out
    assert json.loads((out / "segment.json").read_text())["mean_iou"] > 0.6

    # torchcap segment --subject: it detects the subject itself, then estimates the pose.
    out2 = tmp_path / "seg2"
    with np.load(fit / "detections.npz") as z:
        x, y, w, h = z["subject_box"]
        assert str(z["subject_rule"]) == "auto" and set(z["reason"]) == {"tracked"}
    box = f"{x + w / 2 - 5:.0f},{y + h / 2 - 5:.0f},10,10@3"
    assert main(["segment", "--video", str(syn / "video.mp4"), "--subject", box,
                 "--intrinsics", str(syn / "camera.json"), "--template",
                 str(syn / "template.npz"), "--gt-masks", str(syn / "gt.npz"), "--out",
                 str(out2)]) == 0
    cap = capsys.readouterr()
    assert "subject: the person overlapping --subject most of 1 found" in cap.err
    assert "detections.npz, silhouettes.npz" in cap.out
    with np.load(out2 / "detections.npz") as z:
        assert str(z["subject_rule"]) == "box" and int(z["subject_frame"]) == 3
    assert json.loads((out2 / "segment.json").read_text())["mean_iou"] > 0.6


def _interrupt_segmentation(monkeypatch: pytest.MonkeyPatch, at: int, chunk: int) -> list[int]:
    """Checkpoint every ``chunk`` frames and stop the run (Ctrl-C) at segmentation call ``at``.

    Returns the list of calls made (clear it to count again; it stops only at ``at``).
    """
    from torchcap.silhouette import stage

    monkeypatch.setattr(stage, "CHUNK_FRAMES", chunk)
    real = stage.segment_frame
    calls: list[int] = []

    def crash(*args: object, **kwargs: object) -> np.ndarray:
        calls.append(1)
        if len(calls) == at:
            raise KeyboardInterrupt  # the user stops the run
        return real(*args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(stage, "segment_frame", crash)
    return calls


@pytest.mark.slow
def test_fit_resumes_an_interrupted_silhouette_stage(tmp_path: Path,
                                                      monkeypatch: pytest.MonkeyPatch,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    require_default_models()

    syn, fit, clean = tmp_path / "S", tmp_path / "F", tmp_path / "C"
    assert main(["synth", "--out", str(syn), "--frames", "6", "--size", "240x180",
                 "--motion", "walk", "--quiet"]) == 0
    argv = ["fit", "--video", str(syn / "video.mp4"), "--intrinsics", str(syn / "camera.json"),
            "--template", str(syn / "template.npz"), "--stages", "pose,silhouette"]
    assert main([*argv, "--out", str(clean), "--quiet"]) == 0
    calls = _interrupt_segmentation(monkeypatch, at=5, chunk=2)  # during frame 4
    assert main([*argv, "--out", str(fit), "--quiet"]) == 130  # "torchcap: interrupted"
    parts = sorted(p.name for p in (fit / "silhouettes.parts").iterdir())
    assert parts == ["0000000.npz", "0000002.npz"] and not (fit / "silhouettes.npz").exists()
    calls.clear()
    capsys.readouterr()
    assert main([*argv, "--out", str(fit)]) == 0
    assert "silhouette: resuming after 4 frames" in capsys.readouterr().err
    assert len(calls) == 2  # frames 4 and 5 only
    with np.load(fit / "silhouettes.npz") as a, np.load(clean / "silhouettes.npz") as b:
        assert (unpack_masks(a) == unpack_masks(b)).all()
        np.testing.assert_array_equal(a["model_iou"], b["model_iou"])
    assert not (fit / "silhouettes.parts").exists()
    manifest = json.loads((fit / MANIFEST_NAME).read_text())
    assert not any(f.startswith("silhouettes.parts") for f in manifest["files"])
    # Other settings do not reuse them: the key differs.
    calls.clear()
    assert main([*argv, "--out", str(fit), "--quiet"]) == 130
    calls[:] = [1] * 5  # no more crashes: the counter is past five
    assert main([*argv, "--out", str(fit), "--set", "silhouette.iterations=2"]) == 0
    assert "resuming" not in capsys.readouterr().err and len(calls) == 5 + 6


def test_segment_resumes_an_interrupted_run(tmp_path: Path, shots: tuple[Path, np.ndarray],
                                            monkeypatch: pytest.MonkeyPatch,
                                            capsys: pytest.CaptureFixture[str]) -> None:

    d, truth = shots
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))
    model = np.stack([cv2.dilate(t.astype(np.uint8), k).astype(bool) for t in truth])
    np.savez(tmp_path / "model.npz", **pack_masks(model))  # type: ignore[arg-type]
    argv = ["segment", "--images", str(d), "--model-masks", str(tmp_path / "model.npz")]
    assert main([*argv, "--out", str(tmp_path / "clean"), "--quiet"]) == 0
    calls = _interrupt_segmentation(monkeypatch, at=3, chunk=1)
    out = tmp_path / "out"
    assert main([*argv, "--out", str(out), "--quiet"]) == 130
    assert sorted(p.name for p in (out / "silhouettes.parts").iterdir()) == [
        "0000000.npz", "0000001.npz"]
    calls[:] = [1] * 3  # past the crash
    capsys.readouterr()
    assert main([*argv, "--out", str(out)]) == 0
    assert "silhouette: resuming after 2 frames" in capsys.readouterr().err
    assert len(calls) == 3 + 1  # only the last frame was segmented again
    with np.load(out / "silhouettes.npz") as a, np.load(tmp_path / "clean" /
                                                         "silhouettes.npz") as b:
        assert (unpack_masks(a) == unpack_masks(b)).all()
    assert not (out / "silhouettes.parts").exists()


def test_silhouette_key_covers_the_template_and_given_masks() -> None:
    import torch

    from torchcap.camera.camera import Camera
    from torchcap.config import load_config
    from torchcap.fit.silhouette_stage import silhouette_key
    from torchcap.rig.template import Template

    cfg, cam = load_config(None, []), Camera.from_fov(64, 48, 55.0)
    params = torch.zeros(3, 33, dtype=torch.float64)
    src = {"path": "/x.mp4", "size": 1}
    a, b = Template.default(), Template.default(1.6)
    key = silhouette_key(src, params, cam, cfg, "torchcap", None, template=a)
    assert key == silhouette_key(src, params, cam, cfg, "torchcap", None,
                                 template=Template.default())
    assert key != silhouette_key(src, params, cam, cfg, "torchcap", None, template=b)
    assert key != silhouette_key(src, params, cam, cfg, "opencv", None, template=a)
    masks = np.zeros((3, 48, 64), dtype=bool)
    other = masks.copy()
    other[1, 10, 10] = True
    assert silhouette_key(src, None, None, cfg, "torchcap", None, model_masks=masks) != \
        silhouette_key(src, None, None, cfg, "torchcap", None, model_masks=other)
