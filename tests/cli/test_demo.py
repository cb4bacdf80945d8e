"""``torchcap demo`` end to end on a few small frames."""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np
import pytest
import trimesh

from torchcap.cli.demo import (
    SHEET_MOTION_FRAMES,
    add_demo_parser,
    parse_size,
    run_demo,
    sheet_frame_indices,
)
from torchcap.cli.main import main
from torchcap.errors import ConfigError
from torchcap.rig.joints import JOINT_NAMES, PARAM_NAMES
from torchcap.rig.template import Template

FRAMES = 5
TILE = (40, 56)  # (W, H)
GAP = 4  # contact_sheet's default gap
SHEET_ROWS = 3  # rest views, motion front, motion side


def test_run_demo_writes_meshes_motion_and_sheet(tmp_path):
    summary = run_demo(tmp_path / "out", frames=FRAMES, size=TILE, motion="wave", height=1.6)
    template = Template.default(1.6)
    meshes = sorted((tmp_path / "out" / "meshes").iterdir())
    assert [p.name for p in meshes] == [f"frame_{i:04d}.ply" for i in range(FRAMES)]
    assert summary["meshes"] == meshes
    mesh = trimesh.load(meshes[-1], process=False)
    assert len(mesh.vertices) == template.num_vertices == summary["num_vertices"]
    assert len(mesh.faces) == summary["num_faces"]
    colors = mesh.visual.vertex_colors
    assert colors.shape[0] == template.num_vertices and len(np.unique(colors[:, :3], axis=0)) > 1

    with np.load(summary["motion"]) as data:
        assert data["params"].shape == (FRAMES, 33)
        assert data["joints3d"].shape == (FRAMES, 16, 3)
        assert str(data["frame"]) == "body"
        assert tuple(data["param_names"]) == PARAM_NAMES
        assert tuple(data["joint_names"]) == JOINT_NAMES
        assert float(data["fps"]) == summary["fps"] > 0
        np.testing.assert_allclose(mesh.vertices, _posed_last_frame(template, data["params"]),
                                   atol=1e-5)

    sheet = cv2.imread(str(summary["contact_sheet"]), cv2.IMREAD_COLOR)
    cols = max(3, min(SHEET_MOTION_FRAMES, FRAMES))
    expected_hw = (SHEET_ROWS * TILE[1] + (SHEET_ROWS + 1) * GAP, cols * TILE[0] + (cols + 1) * GAP)
    assert sheet.shape == (*expected_hw, 3)
    assert summary["sheet_size"] == (expected_hw[1], expected_hw[0])
    assert (sheet != 255).any(-1).mean() > 0.05  # the renders are not blank
    assert set(summary["timings"]) >= {"template", "pose", "write", "render", "total"}
    leftovers = [p for p in (tmp_path / "out").rglob("*") if ".tmp" in p.name]
    assert leftovers == []


def _posed_last_frame(template: Template, params: np.ndarray) -> np.ndarray:
    import torch

    with torch.no_grad():
        return template.pose(torch.as_tensor(params[-1]).to(template.vertices.dtype)).numpy()


def test_cli_demo_prints_summary(tmp_path, capsys):
    out = tmp_path / "cli"
    assert main(["demo", "--rig", "--out", str(out), "--frames", "2", "--size", "32x40"]) == 0
    text = capsys.readouterr().out
    assert "2 frames of walk" in text and "contact_sheet.png" in text
    sheet = cv2.imread(str(out / "contact_sheet.png"))
    assert sheet.shape[:2] == (3 * 40 + 4 * GAP, 3 * 32 + 4 * GAP)


@pytest.mark.parametrize("args", [
    ["--size", "512"], ["--size", "axb"], ["--size", "0x10"], ["--size", "99999x10"],
    ["--frames", "0"], ["--frames", "ten"], ["--height", "9"], ["--height", "tall"],
])
def test_cli_bad_values_give_one_line_error(tmp_path, capsys, args):
    assert main(["demo", "--rig", "--out", str(tmp_path / "bad"), *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("torchcap: error: ")
    assert not (tmp_path / "bad").exists()


def test_parser_registration_and_helpers():
    parser = argparse.ArgumentParser()
    add_demo_parser(parser.add_subparsers())
    args = parser.parse_args(["demo"])
    got = (args.out, args.frames, args.size, args.motion, args.rig)
    assert got == ("torchcap_demo", None, None, "walk", False)
    assert callable(args.func)
    assert parse_size("640X480") == (640, 480)
    assert sheet_frame_indices(1) == [0] and sheet_frame_indices(30)[-1] == 29
    with pytest.raises(ConfigError):
        run_demo(Path("unused"), frames=3, size=(10,))  # type: ignore[arg-type]
    with pytest.raises(ConfigError):
        run_demo(Path("unused"), motion="dance")


@pytest.mark.e2e
@pytest.mark.slow
def test_capture_demo_runs_the_real_job(tmp_path, capsys):
    from helpers import require_default_models

    require_default_models()
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--frames", "12", "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "scores against the synthetic ground truth: mpjpe" in text and "v2v" in text
    assert str(out / "fit" / "report.html") in text
    for name in ("video.mp4", "template.npz", "camera.json", "gt.npz"):
        assert (out / "clip" / name).is_file()
    fit = out / "fit"
    for name in ("capture.glb", "motion.npz", "surface.npz", "scores.json", "fit.json"):
        assert (fit / name).is_file(), name
    page = (fit / "report.html").read_text(encoding="utf-8")
    assert "Scores against ground truth" in page and "<svg" in page
    with np.load(fit / "surface.npz") as s:
        assert s["vertices"].shape[0] == 12
    import json

    info = json.loads((fit / "fit.json").read_text())
    assert info["stages"] == ["detect", "pose", "silhouette", "refine", "surface"]
    assert info["size"] == [854, 480] and info["scores"]["iou"]["mean"] > 0.8


@pytest.mark.parametrize("args", [["--size", "32x40"], ["--height", "1.7"], ["--frames", "0"],
                                  ["--out", "/sys/torchcap-demo-test"]])
def test_capture_demo_bad_values_give_one_line_error(tmp_path, capsys, args):
    argv = ["demo", "--out", str(tmp_path / "bad"), *args]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("torchcap: error: ")
    assert not (tmp_path / "bad").exists() and not Path("/sys/torchcap-demo-test").exists()
