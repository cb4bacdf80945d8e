"""Test helpers importable from any test module (``tests/`` is on ``pythonpath``)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch

from torchcap.paths import shared_data_dir

# Named per-dtype tolerances (absolute) for value comparisons.
TOL = {torch.float32: 1e-5, torch.float64: 1e-10}


def require_shared(*parts: str) -> Path:
    """Path to an item of ../shared/data; skip when absent, fail when CI=true."""
    path = shared_data_dir().joinpath(*parts)
    if not path.exists():
        msg = (
            f"shared test data {path} is absent; set TORCHCAP_SHARED_DATA to the folder "
            "holding ../shared/data"
        )
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(msg)
        pytest.skip(msg)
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
        msg = f"default models are not installed and cannot be installed here: {exc}"
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(msg)
        pytest.skip(msg)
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
