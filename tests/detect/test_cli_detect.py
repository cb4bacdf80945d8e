from pathlib import Path

import cv2
import numpy as np
import pytest
from detect.tiny import write_video

from torchcap.cli.main import main
from torchcap.detect.result import KEYS

TABLE_KEYS = {"joints2d", "conf2d", "joints3d", "joint_names", "keypoints2d", "world33",
              "pose_score", "valid", "fps", "width", "height"}


def test_key_table_is_the_issue_table():
    assert set(KEYS) == TABLE_KEYS


def test_detect_writes_npz_and_overlay(tiny_spec: Path, dot_video, tmp_path: Path, capsys):
    video, centres = dot_video
    out, ov = tmp_path / "det.npz", tmp_path / "det.mp4"
    rc = main(["detect", "--video", str(video), "--out", str(out), "--overlay", str(ov),
               "--detector", str(tiny_spec)])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    assert "24 frames, person found in 21" in cap.out
    assert "detect [" in cap.err  # progress bar on stderr
    with np.load(out) as z:
        assert set(z.files) == TABLE_KEYS | {"reason"}  # no person detector: no subject keys
        n = len(centres)
        assert set(z["reason"][~z["valid"]]) <= {"not_found"}
        assert set(z["reason"][z["valid"]]) == {"tracked"}
        assert z["joints2d"].shape == (n, 16, 2) and z["conf2d"].shape == (n, 16)
        assert z["joints3d"].shape == (n, 16, 3) and z["joint_names"].shape == (16,)
        assert z["keypoints2d"].shape == (n, 3, 3) and z["world33"].shape == (n, 3, 3)
        assert z["pose_score"].shape == (n,) and z["valid"].dtype == bool
        assert float(z["fps"]) == 25.0 and int(z["width"]) == 96 and int(z["height"]) == 96
        assert z["joint_names"][0] == "pelvis"
    vc = cv2.VideoCapture(str(ov))
    assert vc.isOpened() and int(vc.get(cv2.CAP_PROP_FRAME_COUNT)) == n
    vc.release()
    assert not [p for p in tmp_path.iterdir() if ".tmp" in p.name]  # atomic writes


def test_detect_images_folder_and_segmentation_flag(tiny_spec: Path, tmp_path: Path):
    d = tmp_path / "imgs"
    d.mkdir()
    for i in range(3):
        cv2.imwrite(str(d / f"{i:03d}.png"), np.zeros((40, 50, 3), np.uint8))
    out = tmp_path / "d.npz"
    rc = main(["detect", "--images", str(d), "--out", str(out), "--detector", str(tiny_spec),
               "--fps", "10", "--quiet"])
    assert rc == 1  # black images: nobody
    with np.load(out) as z:
        assert float(z["fps"]) == 10.0 and not z["valid"].any()


def _err(rc: int, capsys) -> str:
    cap = capsys.readouterr()
    assert rc == 2, cap.err
    lines = [ln for ln in cap.err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("torchcap: error: "), cap.err
    return lines[0]


def test_missing_video(tmp_path: Path, tiny_spec: Path, capsys):
    rc = main(["detect", "--video", str(tmp_path / "nope.mp4"), "--out", str(tmp_path / "o.npz"),
               "--detector", str(tiny_spec)])
    assert "no such video file" in _err(rc, capsys)
    assert not (tmp_path / "o.npz").exists()


def test_not_a_video(tmp_path: Path, tiny_spec: Path, capsys):
    bad = tmp_path / "clip.mp4"
    bad.write_text("this is text, not a video\n")
    rc = main(["detect", "--video", str(bad), "--out", str(tmp_path / "o.npz"),
               "--detector", str(tiny_spec)])
    assert "not a video OpenCV/FFmpeg can decode" in _err(rc, capsys)


def test_zero_frame_video(tmp_path: Path, tiny_spec: Path, capsys):
    empty = tmp_path / "empty.mp4"
    vw = cv2.VideoWriter(str(empty), cv2.VideoWriter.fourcc(*"mp4v"), 25.0, (64, 48))
    vw.release()
    rc = main(["detect", "--video", str(empty), "--out", str(tmp_path / "o.npz"),
               "--detector", str(tiny_spec)])
    assert "no decodable frames" in _err(rc, capsys)


def test_folder_without_images(tmp_path: Path, tiny_spec: Path, capsys):
    (tmp_path / "empty").mkdir()
    rc = main(["detect", "--images", str(tmp_path / "empty"), "--out", str(tmp_path / "o.npz"),
               "--detector", str(tiny_spec)])
    assert "no images" in _err(rc, capsys)


def test_nobody_in_the_video(tmp_path: Path, tiny_spec: Path, capsys):
    plain = [np.full((48, 64, 3), 0, np.uint8) for _ in range(5)]
    video = write_video(tmp_path / "plain.mp4", plain)
    out = tmp_path / "o.npz"
    rc = main(["detect", "--video", str(video), "--out", str(out), "--detector", str(tiny_spec),
               "--quiet"])
    cap = capsys.readouterr()
    assert rc == 1
    assert "nobody was found in any of the 5 frames" in cap.err
    with np.load(out) as z:
        assert z["valid"].shape == (5,) and not z["valid"].any()
        assert np.isnan(z["joints2d"]).all() and (z["conf2d"] == 0).all()


@pytest.mark.parametrize(
    ("extra", "match"),
    [
        (["--person", "ten,20"], "--person expects X,Y"),
        (["--person", "500,20"], "outside the 96x96 frame"),
        (["--threads", "0"], "--threads must be at least 1"),
        (["--subject", "1,2"], "--subject '1,2' needs four finite numbers"),
        (["--subject", "500,20,10,10"], "the box lies outside the 96x96 frame"),
        (["--subject", "5,5,10,10@99"], "frame 99 is past the clip's 24 frames"),
        (["--person", "20,20", "--subject", "5,5,10,10"], "give --person or --subject, not both"),
    ],
)
def test_bad_options(tiny_spec: Path, dot_video, tmp_path: Path, capsys, extra, match):
    video, _ = dot_video
    rc = main(["detect", "--video", str(video), "--out", str(tmp_path / "o.npz"),
               "--detector", str(tiny_spec), *extra])
    assert match in _err(rc, capsys)


def test_out_must_be_npz(tiny_spec: Path, dot_video, tmp_path: Path, capsys):
    video, _ = dot_video
    rc = main(["detect", "--video", str(video), "--out", str(tmp_path / "o.csv"),
               "--detector", str(tiny_spec)])
    assert ".npz" in _err(rc, capsys)


def test_video_and_images_are_exclusive(tmp_path: Path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["detect", "--video", "a.mp4", "--images", str(tmp_path), "--out", "o.npz"])
    assert exc.value.code == 2


def test_bad_spec_file(tmp_path: Path, dot_video, capsys):
    video, _ = dot_video
    spec = tmp_path / "s.yaml"
    spec.write_text("format: torchcap-detector\nversion: 1\nbogus: 3\n")
    rc = main(["detect", "--video", str(video), "--out", str(tmp_path / "o.npz"),
               "--detector", str(spec)])
    assert "unknown key 'bogus'" in _err(rc, capsys)


def test_model_install_errors_reach_the_user(monkeypatch, dot_video, tmp_path: Path, capsys):
    """Offline or corrupt-cache failures of the model installer surface as one line."""
    import torchcap.models
    from torchcap.models import ModelInstallError

    def offline(name, models_dir=None, *, log=print):
        raise ModelInstallError("cannot download mediapipe 0.10.21 (no network); fetch the "
                                "models elsewhere and pass --models-dir DIR")

    monkeypatch.setattr(torchcap.models, "ensure_model", offline)
    video, _ = dot_video
    rc = main(["detect", "--video", str(video), "--out", str(tmp_path / "o.npz"),
               "--models-dir", str(tmp_path / "models")])
    assert "--models-dir" in _err(rc, capsys)


def test_no_tracking_mode(tiny_spec: Path, dot_video, tmp_path: Path, capsys):
    video, centres = dot_video
    out = tmp_path / "d.npz"
    rc = main(["detect", "--video", str(video), "--out", str(out), "--detector", str(tiny_spec),
               "--no-tracking", "--batch", "5", "--overlay", str(tmp_path / "o.mp4"), "--quiet"])
    assert rc == 0, capsys.readouterr().err
    with np.load(out) as z:
        assert z["valid"].sum() == len(centres) - 3
    rc = main(["detect", "--video", str(video), "--out", str(out), "--detector", str(tiny_spec),
               "--batch", "0"])
    assert "--batch must be at least 1" in _err(rc, capsys)
