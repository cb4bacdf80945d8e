"""Test-time augmentation of the person-probability map: views, geometry, spec, real model."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import cv2
import numpy as np
import pytest
from helpers import require_shared

from torchcap.detect.roi import Roi, crop
from torchcap.detect.seg_tta import (
    augmentation_views,
    combine_views,
    scaled_roi,
    to_tracked_frame,
)
from torchcap.errors import ShapeError


def _pattern(h: int = 240, w: int = 320) -> np.ndarray:
    """A smooth grey image (bilinear resampling of it is nearly exact)."""
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    return (127 + 60 * np.sin(xx / 17.0) * np.cos(yy / 23.0) + 0.2 * xx).astype(np.float32)


def test_views() -> None:
    assert augmentation_views((1.0,), flip=False) == []
    assert augmentation_views((1.0,), flip=True) == [(1.0, True)]
    assert augmentation_views((1.0, 0.7, 0.7), flip=False) == [(0.7, False)]
    assert augmentation_views((0.85, 1.0), flip=True) == [(0.85, False), (0.85, True),
                                                          (1.0, True)]
    roi = Roi(10.0, 20.0, 100.0, 0.3, 1.0)
    assert scaled_roi(roi, 0.5) == Roi(10.0, 20.0, 50.0, 0.3, 1.0)


@pytest.mark.parametrize("theta", [0.0, 0.4])
@pytest.mark.parametrize("mirrored", [False, True])
def test_a_smaller_crop_lands_where_the_tracked_crop_saw_the_same_pixels(theta: float,
                                                                       mirrored: bool) -> None:
    image = _pattern()
    roi = Roi(160.0, 120.0, 150.0, theta, 1.0)
    size = 128
    base = crop(image, roi, size, size)
    view = crop(image, scaled_roi(roi, 0.7), size, size)
    if mirrored:
        view = view[:, ::-1]
    back, cover = to_tracked_frame(view, roi, 0.7, mirrored)
    inside = cover > 0.999
    assert 0.4 < inside.mean() < 0.6  # 0.7^2 of the crop, less the bilinear rim
    assert np.abs(back - base)[inside].max() < 2.0  # grey levels of a 0..255 image
    assert (cover[:5] < 1e-6).all() and (back[:5] == 0).all()  # the view does not reach here


def test_mirrored_tracked_crop_is_flipped_back() -> None:
    m = np.arange(12, dtype=np.float32).reshape(3, 4)
    back, cover = to_tracked_frame(m[:, ::-1], Roi(0.0, 0.0, 10.0, 0.0), 1.0, True)
    np.testing.assert_array_equal(back, m)
    assert (cover == 1).all()


def test_the_mean_counts_only_the_views_that_cover_a_pixel() -> None:
    roi = Roi(100.0, 100.0, 64.0, 0.0, 1.0)
    base = np.zeros((64, 64), np.float32)
    half = np.ones((64, 64), np.float32)  # a half-size view that sees the person everywhere
    out = combine_views(base, [half, np.zeros_like(half)], roi, [(0.5, False), (1.0, True)])
    assert out[32, 32] == pytest.approx(1.0 / 3.0, abs=1e-6)  # three views, one says 1
    assert out[2, 2] == pytest.approx(0.0, abs=1e-6)  # only the two full views reach here
    np.testing.assert_array_equal(combine_views(base + 0.25, [], roi, []), base + 0.25)


def test_bad_input() -> None:
    roi = Roi(0.0, 0.0, 10.0, 0.0)
    with pytest.raises(ShapeError, match="2 maps for 1 views"):
        combine_views(np.zeros((4, 4)), [np.zeros((4, 4))] * 2, roi, [(0.5, False)])
    with pytest.raises(ShapeError, match="view map of shape"):
        combine_views(np.zeros((4, 4)), [np.zeros((5, 4))], roi, [(0.5, False)])
    with pytest.raises(ShapeError, match=r"must be \(h, w\)"):
        to_tracked_frame(np.zeros((1, 4, 4)), roi, 0.5, False)


def test_default_spec_augments_the_map() -> None:
    from torchcap.detect.spec import load_spec

    seg = load_spec(None).segmentation
    assert seg is not None and seg.scales == (1.0, 0.85, 0.7) and seg.flip


@pytest.mark.e2e
def test_augmented_maps_score_higher_on_davis(tmp_path: Path, real_models: Path) -> None:
    """12 consecutive DAVIS frames, tracked: measured IoU 0.805 with the views, 0.777 without."""
    from torchcap.detect import JointDetector
    from torchcap.detect.spec import load_spec
    from torchcap.media.sources import ImageFrames
    from torchcap.timing import StageTimer

    davis = require_shared("davis", "dance-twirl")
    frames = range(40, 52)
    (tmp_path / "img").mkdir()
    for i in frames:
        (tmp_path / "img" / f"{i:05d}.jpg").symlink_to(davis / "JPEGImages" / f"{i:05d}.jpg")
    spec = load_spec(None)
    assert spec.segmentation is not None
    plain = dataclasses.replace(spec, segmentation=dataclasses.replace(
        spec.segmentation, scales=(1.0,), flip=False))
    scores = {}
    for name, sp in (("augmented", spec), ("plain", plain)):
        timer = StageTimer()
        det = JointDetector.from_spec(sp, real_models, segmentation=True, log=lambda _m: None)
        res = det.run(ImageFrames(tmp_path / "img"), segmentation=True, timer=timer)
        assert res.segmentation is not None
        assert timer.count("segmentation_views") == (len(frames) if name == "augmented" else 0)
        ious = []
        for k, i in enumerate(frames):
            gt = cv2.imread(str(davis / "Annotations" / f"{i:05d}.png"), cv2.IMREAD_GRAYSCALE) > 127
            prob = cv2.resize(res.segmentation[k], (gt.shape[1], gt.shape[0])) > 127
            ious.append(np.count_nonzero(gt & prob) / np.count_nonzero(gt | prob))
        scores[name] = float(np.mean(ious))
    assert scores["augmented"] > scores["plain"] + 0.01, scores
