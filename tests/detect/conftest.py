"""Fixtures of the detection tests: the tiny heatmap model, synthetic videos, and the real
BlazePose models when they are installed (or installable)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from detect.tiny import dot_track, draw_dots, write_tiny_spec, write_video
from helpers import require_default_models


@pytest.fixture(scope="session")
def tiny_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("tiny")
    write_tiny_spec(folder, "argmax")
    write_tiny_spec(folder, "soft_argmax")
    return folder


@pytest.fixture(scope="session")
def tiny_spec(tiny_dir: Path) -> Path:
    return tiny_dir / "tiny_argmax.yaml"


@pytest.fixture(scope="session")
def dot_video(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, np.ndarray]:
    """A 24-frame 96x96 video of three dots (frames 10-12 black), and the dot centres."""
    n = 24
    centres = dot_track(n)
    frames = []
    for i in range(n):
        img = np.zeros((96, 96, 3), np.uint8)
        if not 10 <= i <= 12:
            img = draw_dots(img, centres[i])
        frames.append(img)
    path = write_video(tmp_path_factory.mktemp("video") / "dots.mp4", frames)
    return path, centres


@pytest.fixture(scope="session")
def real_models() -> Path | None:
    """Folder of the installed default models; skip when they cannot be had."""
    return require_default_models()


@pytest.fixture(scope="session")
def blazepose(real_models: Path):
    from torchcap.detect import JointDetector

    return JointDetector.from_spec(None, real_models, log=lambda _m: None)
