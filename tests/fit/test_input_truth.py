"""What a run is told and what it says: truncated input, the template it used, segment alone.

End to end on the real 16-frame synthetic capture (``small_capture``: ``torchcap synth``
then ``torchcap fit`` with the real detector), with mp4s cut from its clip.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from helpers import SMALL_CAPTURE_FRAMES, truncate_mp4

from torchcap.cli.main import main

pytestmark = [pytest.mark.e2e, pytest.mark.slow]


def _fit(video: Path, clip: Path, out: Path, *extra: str) -> int:
    return main(["fit", "--video", str(video), "--intrinsics", str(clip / "camera.json"),
                 "--template", str(clip / "template.npz"), "--out", str(out), "--quiet",
                 *extra])


def _error(capsys: pytest.CaptureFixture[str]) -> str:
    err = [line for line in capsys.readouterr().err.strip().splitlines()
           if line.startswith("torchcap: error: ")]
    assert len(err) == 1, err
    return err[0]


def test_a_truncated_clip_warns_records_or_stops(small_capture: tuple[Path, Path],
                                                 tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    clip, _ = small_capture
    mostly = truncate_mp4(clip / "video.mp4", tmp_path / "mostly.mp4", 0.9)
    assert _fit(mostly, clip, tmp_path / "fit_mostly") == 0
    info = json.loads((tmp_path / "fit_mostly" / "fit.json").read_text())
    got = info["input_frames"]
    n = got["decoded"]
    assert got["declared"] == SMALL_CAPTURE_FRAMES and SMALL_CAPTURE_FRAMES / 2 <= n
    assert n < SMALL_CAPTURE_FRAMES and got["partial"] and info["num_frames"] == n
    warning = (f"the container says {SMALL_CAPTURE_FRAMES} frames but only {n} decode "
               "(truncated or corrupt)")
    assert any(warning in m for m in info["messages"])
    assert warning in capsys.readouterr().err  # a warning is said even with --quiet
    report = (tmp_path / "fit_mostly" / "report.html").read_text()
    assert f"{n} decoded of {SMALL_CAPTURE_FRAMES}" in report

    little = truncate_mp4(clip / "video.mp4", tmp_path / "little.mp4", 0.25)
    assert _fit(little, clip, tmp_path / "fit_little") == 2
    msg = _error(capsys)
    assert f"the container says {SMALL_CAPTURE_FRAMES} frames but only" in msg
    assert "--allow-partial" in msg
    assert not (tmp_path / "fit_little" / "motion.npz").exists()
    assert _fit(little, clip, tmp_path / "fit_little", "--allow-partial") == 0
    got = json.loads((tmp_path / "fit_little" / "fit.json").read_text())["input_frames"]
    assert got["partial"] and 2 <= got["decoded"] < SMALL_CAPTURE_FRAMES / 2
    with np.load(tmp_path / "fit_little" / "motion.npz") as z:
        assert len(z["params"]) == got["decoded"]


def test_unreadable_images_of_a_folder(small_capture: tuple[Path, Path], tmp_path: Path) -> None:
    from helpers import read_video_frames

    clip, _ = small_capture
    import cv2

    images = tmp_path / "images"
    images.mkdir()
    for k, frame in enumerate(read_video_frames(clip / "video.mp4")):
        cv2.imwrite(str(images / f"{k:03d}.png"), frame)
    (images / "005.png").write_bytes(b"")  # a failed copy
    out = tmp_path / "fit"
    assert main(["fit", "--images", str(images), "--intrinsics", str(clip / "camera.json"),
                 "--template", str(clip / "template.npz"), "--out", str(out), "--quiet"]) == 0
    info = json.loads((out / "fit.json").read_text())
    assert info["input_frames"] == {"declared": SMALL_CAPTURE_FRAMES,
                                    "decoded": SMALL_CAPTURE_FRAMES - 1,
                                    "unreadable": ["005.png"], "partial": True}
    assert info["num_frames"] == SMALL_CAPTURE_FRAMES - 1


def test_the_template_used_is_written_and_read_back(small_capture: tuple[Path, Path],
                                                    tmp_path: Path) -> None:
    from torchcap.eval.sequence import evaluate, load_ground_truth, load_prediction
    from torchcap.rig.template import Template

    clip, fit = small_capture
    with np.load(fit / "motion.npz") as z:
        assert str(z["template"]) == "template.npz"
        params = z["params"]
    used = Template.load(fit / "template.npz")
    given = Template.load(clip / "template.npz")
    assert used.num_vertices == given.num_vertices
    # the default template, sized for the actor, is written when no --template is given
    out = tmp_path / "fit_default"
    assert main(["fit", "--video", str(clip / "video.mp4"), "--intrinsics",
                 str(clip / "camera.json"), "--out", str(out), "--quiet"]) == 0
    sized = Template.load(out / "template.npz")
    assert sized.name == json.loads((out / "fit.json").read_text())["template"]
    # motion.npz + template.npz alone give torchcap eval the surface
    only = tmp_path / "only_motion"
    only.mkdir()
    for name in ("motion.npz", "template.npz"):
        shutil.copy(out / name, only / name)
    pred = load_prediction(only)
    assert "template.npz" in pred.frames
    assert pred.vertices is not None and pred.vertices.shape[0] == len(params)
    report = evaluate(pred, load_ground_truth(clip))
    assert "v2v" in report.summary or "chamfer" in report.summary
    # beside surface.npz the fitted surface is scored, not the posed template
    full = load_prediction(fit)
    assert "surface.npz" in full.frames and "template.npz" not in full.frames


def test_segment_alone_estimates_the_pose_itself(small_capture: tuple[Path, Path],
                                                 tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    clip, _ = small_capture
    out = tmp_path / "seg"
    assert main(["segment", "--video", str(clip / "video.mp4"), "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "estimating the pose first, as fit --stages pose,silhouette does" in err
    assert (out / "silhouettes.npz").is_file() and (out / "detections.npz").is_file()
    assert main(["eval", "--pred", str(out), "--gt", str(clip)]) == 0
    assert "iou" in capsys.readouterr().out


def test_detect_holds_the_same_rule(small_capture: tuple[Path, Path], tmp_path: Path,
                                    capsys: pytest.CaptureFixture[str]) -> None:
    clip, _ = small_capture
    little = truncate_mp4(clip / "video.mp4", tmp_path / "little.mp4", 0.25)
    out = tmp_path / "det.npz"
    assert main(["detect", "--video", str(little), "--out", str(out), "--quiet"]) == 2
    assert "--allow-partial" in _error(capsys) and not out.exists()
    assert main(["detect", "--video", str(little), "--out", str(out), "--quiet",
                 "--allow-partial"]) == 0
    err = capsys.readouterr().err
    assert f"the container says {SMALL_CAPTURE_FRAMES} frames but only" in err
    with np.load(out) as z:
        assert 2 <= len(z["joints2d"]) < SMALL_CAPTURE_FRAMES / 2
