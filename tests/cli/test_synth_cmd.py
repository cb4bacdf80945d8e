"""``torchcap synth`` bad input: each a one-line error with exit status 2."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from helpers import require_shared

from torchcap.cli.main import main

BVH_OTHER_NAMES = """HIERARCHY
ROOT Root
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation
  JOINT Thigh
  {
    OFFSET 0 -1 0
    CHANNELS 3 Zrotation Yrotation Xrotation
    End Site
    {
      OFFSET 0 -1 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.033333
0 0 0 0 0 0 0 0 0
0 0 0 0 0 0 10 0 0
"""


def _error(capsys: pytest.CaptureFixture[str], argv: list[str]) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("torchcap: error: ") and "\n" not in err
    assert "Traceback" not in err
    return err


@pytest.mark.parametrize("size", ["854", "854x", "x480", "854*480", "-1x480", "8.5x4"])
def test_size_not_wxh(tmp_path: Path, capsys: pytest.CaptureFixture[str], size: str) -> None:
    err = _error(capsys, ["synth", "--out", str(tmp_path), f"--size={size}"])
    assert "--size must be WxH in pixels, e.g. 854x480" in err


def test_size_out_of_range(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    err = _error(capsys, ["synth", "--out", str(tmp_path), "--size", "8x8"])
    assert "size 8x8 is out of range" in err


def test_frames_out_of_range(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert "--frames 0 is out of range" in _error(
        capsys, ["synth", "--out", str(tmp_path), "--frames", "0"])
    bvh = require_shared("bvh", "cmu_131_01_walk.bvh")
    err = _error(capsys, ["synth", "--out", str(tmp_path), "--bvh", str(bvh), "--frames", "500"])
    assert "--frames 500 is out of range" in err and "1 to 249 frames at 30 fps" in err


def test_bvh_that_does_not_parse(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.bvh"
    bad.write_text("HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0\n}\n")
    err = _error(capsys, ["synth", "--out", str(tmp_path / "o"), "--bvh", str(bad)])
    assert "bad.bvh: not a valid BVH file (line" in err
    err = _error(capsys, ["synth", "--out", str(tmp_path / "o"), "--bvh", str(tmp_path / "x.bvh")])
    assert "no such BVH file" in err


def test_bvh_whose_joints_cannot_be_mapped(tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    other = tmp_path / "other.bvh"
    other.write_text(BVH_OTHER_NAMES)
    err = _error(capsys, ["synth", "--out", str(tmp_path / "o"), "--bvh", str(other)])
    assert "other.bvh: its joints cannot be mapped with bvh_cmu.yaml" in err
    assert "'Hips' (for pelvis)" in err and "the clip has Root, Thigh" in err
    assert "--bvh-map FILE" in err


def test_other_bad_options(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = str(tmp_path / "o")
    assert "--cloth 'wet' is unknown" in _error(capsys, ["synth", "--out", out, "--cloth", "wet"])
    assert "--fps 0 is out of range" in _error(capsys, ["synth", "--out", out, "--fps", "0"])
    assert "--noise" in _error(capsys, ["synth", "--out", out, "--noise", "2"])
    assert "--motion-blur" in _error(capsys, ["synth", "--out", out, "--motion-blur", "0"])
    assert "no such background image" in _error(
        capsys, ["synth", "--out", out, "--background", str(tmp_path / "none.jpg"),
                 "--frames", "1", "--size", "32x32"])
    a_file = tmp_path / "file"
    a_file.write_text("x")
    assert "exists and is not a folder" in _error(
        capsys, ["synth", "--out", str(a_file), "--frames", "1", "--size", "32x32"])


def test_bad_bystanders_and_root_rotation(tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    out = str(tmp_path / "o")
    for n in ("9", "-1"):
        err = _error(capsys, ["synth", "--out", out, "--bystanders", n])
        assert f"--bystanders {n} is out of range; use an integer 0..8" in err
    for text in ("1,2", "a,b,c", "0,nan,0"):
        err = _error(capsys, ["synth", "--out", out, f"--root-rotation={text}"])
        assert "--root-rotation must be three finite numbers RX,RY,RZ in degrees" in err
        assert "e.g. 0,0,180" in err
    assert not (tmp_path / "o").exists()


def test_bystanders_and_root_rotation_run(tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "crowd"
    assert main(["synth", "--out", str(out), "--frames", "2", "--size", "64x48", "--quiet",
                 "--bystanders", "1", "--root-rotation=-10,0,180", "--cloth", "none"]) == 0
    printed = capsys.readouterr().out
    assert "cloth none (RMS 0.0 mm), 1 bystander, camera" in printed
    with np.load(out / "gt.npz") as gt:
        assert gt["bystander_params"].shape == (1, 2, 33)
        head, ankle = gt["joints2d"][:, 3, 1], gt["joints2d"][:, 12, 1]
        assert bool((head > ankle).all())  # upside down
