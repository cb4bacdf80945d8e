"""Fixtures for the model tests: one install per test session, real person images."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from helpers import require_shared, skip_or_fail

from torchcap.models import MODEL_NAMES, ModelInstallError, ensure_model, models_dir


@pytest.fixture(scope="session")
def installed_models() -> Path:
    """A models folder with all models installed (``$TORCHCAP_MODELS`` or the default cache).

    Installed once per test session (later runs reuse the cache). Without network and without
    cached models the dependent tests are skipped, or fail when ``CI=true``.
    """
    root = models_dir()
    lines: list[str] = []
    try:
        for name in MODEL_NAMES:
            ensure_model(name, root, log=lines.append)
    except ModelInstallError as exc:
        skip_or_fail(f"BlazePose models are not installed in {root} and cannot be installed: "
                     f"{exc}")
    return root


def _crop(image: np.ndarray, centre: np.ndarray, side: float, size: int) -> np.ndarray:
    """Axis-aligned square crop (bilinear, border replicate), ``(size, size, 3)`` uint8."""
    s = side / size
    m = np.array([[s, 0.0, centre[0] - side / 2], [0.0, s, centre[1] - side / 2]])
    return cv2.warpAffine(
        image,
        m,
        (size, size),
        flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_REPLICATE,
    )


@pytest.fixture(scope="session")
def person_frames() -> list[tuple[np.ndarray, np.ndarray, float]]:
    """Real frames with one person: the 4 Human3.6M frames and one jumping-jacks frame.

    Returns:
        ``(rgb image (H, W, 3) uint8, person centre (2,) px, square side px)`` per frame.
    """
    h36m = require_shared("h36m")
    video = require_shared("video", "jumping_jacks.mp4")
    meta = np.load(h36m / "test_h36m_body3d.npz")
    frames = []
    for name, centre, scale in zip(meta["imgname"], meta["center"], meta["scale"], strict=True):
        bgr = cv2.imread(str(h36m / str(name)))
        assert bgr is not None, name
        # mmpose's scale is the box side / 200 px; 1.25 leaves a margin like BlazePose's ROI
        frames.append((cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), centre, float(scale) * 200 * 1.25))
    cap = cv2.VideoCapture(str(video))
    cap.set(cv2.CAP_PROP_POS_FRAMES, 100)
    ok, bgr = cap.read()
    cap.release()
    assert ok
    h, w = bgr.shape[:2]
    frames.append((cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), np.array([w / 2, h / 2]), 0.93 * h))
    return frames


@pytest.fixture(scope="session")
def landmark_inputs(person_frames) -> np.ndarray:
    """Person crops for the landmark model, ``(F, 256, 256, 3)`` float32 RGB in [0, 1] (NHWC)."""
    crops = [_crop(im, c, side, 256) for im, c, side in person_frames]
    return np.stack(crops).astype(np.float32) / 255.0


@pytest.fixture(scope="session")
def detector_inputs(person_frames) -> np.ndarray:
    """Letterboxed full frames, ``(F, 224, 224, 3)`` float32 RGB in [-1, 1] (NHWC)."""
    out = []
    for im, _, _ in person_frames:
        h, w = im.shape[:2]
        out.append(_crop(im, np.array([w / 2, h / 2]), max(h, w), 224))
    return np.stack(out).astype(np.float32) / 127.5 - 1.0
