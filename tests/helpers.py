"""Test helpers importable from any test module (``tests/`` is on ``pythonpath``)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import NoReturn

import pytest
import torch

from torchcap.paths import shared_data_dir

# Named per-dtype tolerances (absolute) for value comparisons.
TOL = {torch.float32: 1e-5, torch.float64: 1e-10}


# --------------------------------------------------------------------------- skips
#
# Every skip of the test suite goes through ``skip_or_fail`` (directly or through
# ``skip_unless``, ``require_shared`` or ``require_default_models``): a test whose
# inputs (the real data in ../shared/data, installed models, an optional dev package)
# are missing is skipped on a developer's machine but FAILS when ``CI=true``, so that
# a CI run can never pass by skipping. tests/test_skips.py rejects any other
# ``pytest.skip(...)``, ``skipif`` or ``importorskip`` under tests/. A platform condition
# (no CUDA device, say) is not a missing requirement: parametrise over what the machine has
# instead of skipping (see the ``device`` fixture in tests/conftest.py).


def under_ci() -> bool:
    """Whether the tests run under CI (the environment variable ``CI`` is ``true``, any case)."""
    return os.environ.get("CI", "").lower() == "true"


def skip_or_fail(reason: str) -> NoReturn:
    """Skip the running test with ``reason``; fail it instead when ``CI=true``."""
    if under_ci():
        pytest.fail(f"{reason} (CI=true: a missing requirement fails instead of skipping)")
    pytest.skip(reason)


def skip_unless(condition: object, reason: str) -> None:
    """Return when ``condition`` is true; else skip the test (fail it when ``CI=true``).

    Call it inside a test or fixture, not at import time::

        skip_unless(find_spec("ai_edge_litert") is not None, "ai-edge-litert is not installed")
    """
    if not condition:
        skip_or_fail(reason)


def require_shared(*parts: str) -> Path:
    """Path to an item of ../shared/data; skip when absent, fail when CI=true."""
    path = shared_data_dir().joinpath(*parts)
    skip_unless(
        path.exists(),
        f"shared test data {path} is absent; set TORCHCAP_SHARED_DATA to the folder "
        "holding ../shared/data",
    )
    return path


def read_video_frames(path: Path) -> list:
    """Every decoded frame of a video, BGR ``uint8`` arrays (OpenCV)."""
    import cv2

    cap = cv2.VideoCapture(str(path))
    out = []
    try:
        while True:
            ok, frame = cap.read()
            if not ok:
                break
            out.append(frame)
    finally:
        cap.release()
    return out


def write_npz(folder: Path, name: str, **arrays: object) -> Path:
    """Write ``arrays`` to ``folder/name`` (created), uncompressed; returns the path."""
    import numpy as np

    folder.mkdir(parents=True, exist_ok=True)
    np.savez(folder / name, **arrays)  # type: ignore[arg-type]
    return folder / name


def require_default_models() -> Path:
    """Folder of the installed default models; skip (fail when CI=true) if they cannot be had."""
    from torchcap.errors import TorchcapError
    from torchcap.models import ensure_model, models_dir

    try:
        for name in ("pose_landmark_full", "pose_detection"):
            ensure_model(name, log=lambda _m: None)
    except TorchcapError as exc:
        skip_or_fail(f"default models are not installed and cannot be installed here: {exc}")
    return models_dir()


def detect_video(path: Path) -> object:
    """The default detector run on every frame of a video (a ``DetectionResult``)."""
    from torchcap.detect.pipeline import JointDetector
    from torchcap.media.sources import VideoFrames

    frames = VideoFrames(path)
    try:
        return JointDetector.from_spec(None).run(frames)
    finally:
        frames.close()


def interrupt_refinement(monkeypatch: pytest.MonkeyPatch, after: int) -> None:
    """Make torchcap's refinement raise KeyboardInterrupt once ``after`` groups are solved.

    ``torchcap.refine.refine.GROUP_FRAMES`` is set to one 6-frame window per group; undo with
    ``monkeypatch.undo()``.
    """
    import torchcap.refine.refine as module

    monkeypatch.setattr(module, "GROUP_FRAMES", 6)
    real = module._Solver.solve
    solved = []

    def solve(self: object, *args: object) -> object:
        if len(solved) == after:
            raise KeyboardInterrupt
        solved.append(1)
        return real(self, *args)  # type: ignore[arg-type]

    monkeypatch.setattr(module._Solver, "solve", solve)


def usd_validation_errors(stage: object) -> list[str]:
    """Every error usd-core's checkers report on ``stage`` (empty: compliant).

    usd-core 24.x and earlier have ``UsdUtils.ComplianceChecker`` (usdchecker); later
    versions replace it by the validation framework (``UsdValidation``), whose registry
    holds the same rules. Whichever of the two is installed is run, both where both are.
    """
    from pxr import UsdUtils

    errors: list[str] = []
    checker_type = getattr(UsdUtils, "ComplianceChecker", None)
    if checker_type is not None:
        checker = checker_type(arkit=False, skipARKitRootLayerCheck=False, rootPackageOnly=False,
                               skipVariants=False, verbose=False)
        checker.CheckCompliance(stage.GetRootLayer().realPath)  # type: ignore[attr-defined]
        errors += [str(e) for e in checker.GetErrors()]
        errors += [str(e) for e in checker.GetFailedChecks()]
    try:
        from pxr import UsdValidation
    except ImportError:
        UsdValidation = None  # noqa: N806
    if UsdValidation is not None:
        validators = UsdValidation.ValidationRegistry().GetOrLoadAllValidators()
        context = UsdValidation.ValidationContext(validators)
        errors += [f"{e.GetName()}: {e.GetMessage()}" for e in context.Validate(stage)]
    if checker_type is None and UsdValidation is None:
        raise AssertionError("usd-core has neither UsdUtils.ComplianceChecker nor UsdValidation")
    return errors


SMALL_CAPTURE_FRAMES = 16
"""Frames of :func:`make_small_capture`'s clip."""


def make_small_capture(folder: Path) -> tuple[Path, Path]:
    """A real capture end to end: a synthetic clip of the default template in a skirt, fitted.

    ``torchcap synth`` renders 16 frames at 424x240 into ``folder/clip`` and ``torchcap fit
    --stages surface --mesh-sequence ply`` (the real detector, every stage) writes into
    ``folder/fit``. Skips (fails under CI) without the default models.

    Returns:
        ``(clip folder, fit output folder)``.
    """
    require_default_models()
    from torchcap.cli.main import main

    clip, out = folder / "clip", folder / "fit"
    assert main(["synth", "--out", str(clip), "--frames", str(SMALL_CAPTURE_FRAMES), "--size",
                 "424x240", "--cloth", "skirt", "--motion", "walk", "--quiet"]) == 0
    assert main(["fit", "--video", str(clip / "video.mp4"), "--template",
                 str(clip / "template.npz"), "--intrinsics", str(clip / "camera.json"),
                 "--stages", "surface", "--mesh-sequence", "ply", "--out", str(out),
                 "--quiet"]) == 0
    return clip, out


def truncate_mp4(src: Path, dst: Path, keep: float) -> Path:
    """Copy the mp4 ``src`` to ``dst`` with only the first ``keep`` of its media data.

    The ``moov`` box (the index, which still lists every frame) is kept whole and
    the ``mdat`` box (the frames' data) is cut, as in a download that stopped
    early: the container promises every frame, and only the first ones decode.
    """
    import struct

    data = Path(src).read_bytes()
    out, pos = [], 0
    while pos + 8 <= len(data):
        size, kind = struct.unpack(">I4s", data[pos:pos + 8])
        header = 8
        if size == 1:
            size, header = struct.unpack(">Q", data[pos + 8:pos + 16])[0], 16
        elif size == 0:
            size = len(data) - pos
        box = data[pos:pos + size]
        if kind == b"mdat":
            payload = box[header:]
            cut = payload[:int(len(payload) * keep)]
            box = struct.pack(">I4s", 8 + len(cut), b"mdat") + cut
        out.append(box)
        pos += size
    assert any(b[4:8] == b"mdat" for b in out), f"{src}: no mdat box"
    Path(dst).write_bytes(b"".join(out))
    return Path(dst)
