"""``fit``'s exports: bad options refused before any stage, atomic files, resuming after them."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import pytest
from helpers import SMALL_CAPTURE_FRAMES, require_default_models

import torchcap.fit.exports as exports
import torchcap.fit.pose_stage as pose_stage
from torchcap.cli.main import main
from torchcap.errors import ConfigError, InputFileError
from torchcap.fit.outdir import OutputDir, check_writable
from torchcap.fit.pipeline import run_fit

PARTS = ("pose.parts", "silhouettes.parts", "refine.parts", "silhouettes_refined.parts",
         "surface.parts")


@pytest.fixture
def clip(small_capture: tuple[Path, Path]) -> Path:
    return small_capture[0]


def _fit_args(clip: Path, out: Path, *extra: str) -> list[str]:
    return ["fit", "--video", str(clip / "video.mp4"), "--template", str(clip / "template.npz"),
            "--intrinsics", str(clip / "camera.json"), "--out", str(out), "--quiet", *extra]


def _no_stage(monkeypatch: pytest.MonkeyPatch) -> None:
    """Make any stage fail loudly: the checks must come first."""
    import torchcap.fit.stages as stages

    def boom(*args: object, **kwargs: object) -> None:
        raise AssertionError("a stage ran before the options were checked")

    monkeypatch.setattr(stages, "run_stages", boom)
    import torchcap.fit.pipeline as pipeline

    monkeypatch.setattr(pipeline, "run_stages", boom)


def _one_line_error(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("torchcap: error: "), err
    return err[0]


def test_read_only_output_folder_is_refused_before_any_stage(
        clip: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    _no_stage(monkeypatch)
    # /sys refuses new entries even to root; a 0o555 folder does for anybody else
    targets = [Path("/sys/torchcap-test-out")]
    if hasattr(os, "geteuid") and os.geteuid() != 0:
        locked = tmp_path / "locked"
        locked.mkdir()
        locked.chmod(0o555)
        targets.append(locked / "out")
    for target in targets:
        assert main(_fit_args(clip, target)) == 2
        line = _one_line_error(capsys)
        assert "cannot write to" in line and "--out" in line
        assert not target.exists()


def test_check_writable_leaves_nothing_behind(tmp_path: Path) -> None:
    check_writable(tmp_path)
    check_writable(tmp_path / "a" / "b")
    assert list(tmp_path.iterdir()) == []
    (tmp_path / "file").write_text("x")
    with pytest.raises(InputFileError, match="cannot write"):
        check_writable(tmp_path / "file" / "sub")


@pytest.mark.parametrize("extra, match", [
    (["--mesh-sequence", "stl"], "unknown mesh sequence format 'stl'"),
    (["--set", "export.mesh_sequence=fbx"], "export.mesh_sequence must be one of"),
    (["--set", "export.morph_targets=0"], "export.morph_targets must be at least 1"),
    (["--set", "export.usd=maybe"], "export.usd must be one of"),
])
def test_bad_export_options_are_one_line_errors_before_any_stage(
        clip: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str], extra: list[str], match: str) -> None:
    _no_stage(monkeypatch)
    assert main(_fit_args(clip, tmp_path / "out", *extra)) == 2
    assert match in _one_line_error(capsys)
    assert not (tmp_path / "out").exists()


def test_usd_true_without_usd_core_is_refused(clip: Path, tmp_path: Path,
                                              monkeypatch: pytest.MonkeyPatch) -> None:
    _no_stage(monkeypatch)
    monkeypatch.setattr(exports, "have_usd", lambda: False)
    with pytest.raises(ConfigError, match="usd-core is not installed"):
        run_fit(clip / "video.mp4", out=tmp_path / "out", overrides=["export.usd=true"],
                quiet=True)


def test_a_template_without_a_rig_is_refused(clip: Path, tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    import trimesh

    mesh = tmp_path / "actor.obj"
    trimesh.creation.box().export(mesh)
    args = _fit_args(clip, tmp_path / "out")
    args[args.index("--template") + 1] = str(mesh)
    assert main(args) == 2
    assert "rig" in _one_line_error(capsys)


def test_interrupted_export_leaves_no_half_file_and_resumes_every_stage(
        clip: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    require_default_models()
    out = tmp_path / "fit"
    shutil.copytree(clip, tmp_path / "clip")

    def half_usd(capture: object, path: Path) -> None:
        Path(path).write_bytes(b"PXR-USDC half")  # a write cut short ...
        raise KeyboardInterrupt  # ... by Ctrl-C

    monkeypatch.setattr(exports, "write_usd", half_usd)
    monkeypatch.setattr(exports, "have_usd", lambda: True)
    with pytest.raises(KeyboardInterrupt):
        run_fit(tmp_path / "clip" / "video.mp4", template=tmp_path / "clip" / "template.npz",
                intrinsics=tmp_path / "clip" / "camera.json", out=out, stages="surface",
                quiet=True, overrides=["export.usd=true"])
    assert (out / "capture.glb").is_file()  # written whole before the USD
    assert not (out / "capture.usdc").exists()
    assert [p.name for p in out.rglob("*") if ".tmp" in p.name] == []
    for folder in PARTS:
        assert any((out / folder).iterdir()), f"{folder} was dropped before the run was done"
    monkeypatch.undo()

    def no_pose(*args: object, **kwargs: object) -> None:
        raise AssertionError("the batch pose was solved again")

    monkeypatch.setattr(pose_stage, "estimate_pose", no_pose)
    messages: list[str] = []
    summary = run_fit(tmp_path / "clip" / "video.mp4",
                      template=tmp_path / "clip" / "template.npz",
                      intrinsics=tmp_path / "clip" / "camera.json", out=out, stages="surface",
                      log=messages.append)
    n = SMALL_CAPTURE_FRAMES
    text = "\n".join(messages)
    assert "pose: resumed" in text
    assert f"silhouette: resuming after {n} frames" in text
    assert f"refine: resumed {n} window frames" in text
    assert f"surface: resumed {n} frames" in text
    assert summary.cache_used
    for folder in PARTS:
        assert not (out / folder).exists()
    names = {f.name for f in summary.files}
    assert {"capture.glb", "report.html", "fit.json", "surface.npz"} <= names
    if exports.have_usd():
        assert (out / "capture.usdc").read_bytes()[:8] == b"PXR-USDC"
        assert (out / "capture.usdc").stat().st_size > 1000
    manifest = OutputDir.open(out).owned
    assert not any(name.startswith(PARTS) for name in manifest)


def test_stale_meshes_are_removed_when_the_sequence_is_turned_off(
        small_capture: tuple[Path, Path], tmp_path: Path) -> None:
    clip, fit = small_capture
    out = tmp_path / "fit"
    shutil.copytree(fit, out)
    assert len(list((out / "meshes").glob("*.ply"))) == SMALL_CAPTURE_FRAMES
    run_fit(clip / "video.mp4", template=clip / "template.npz",
            intrinsics=clip / "camera.json", out=out, stages="pose", quiet=True)
    assert not any((out / "meshes").glob("*.ply"))
    with np.load(out / "motion.npz") as m:
        assert str(m["frame"]) == "camera"  # motion.npz stays in the camera frame
