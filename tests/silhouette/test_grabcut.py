"""OpenCV GrabCut baseline and post-processing (torchcap.silhouette.grabcut)."""

import cv2
import numpy as np
import pytest
from helpers import require_shared

from torchcap.config import SilhouetteConfig
from torchcap.errors import ConfigError, ShapeError
from torchcap.silhouette.grabcut import grabcut_opencv, postprocess
from torchcap.silhouette.trimap import BG, FG, PROB_BG, PROB_FG, make_trimap, radii_for

DAVIS_TEST_FRAMES = (0, 20, 40, 60, 80)


def disc(h: int, w: int, cy: float, cx: float, r: float) -> np.ndarray:
    yy, xx = np.mgrid[:h, :w]
    return (yy - cy) ** 2 + (xx - cx) ** 2 <= r * r


def iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / max(1, (a | b).sum()))


def red_disc_scene(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A noisy red disc on a textured green/blue/grey background, BGR uint8."""
    rng = np.random.default_rng(seed)
    h, w = 96, 112
    truth = disc(h, w, 48, 56, 25)
    tiles = rng.integers(0, 3, size=(h // 8 + 1, w // 8 + 1))
    palette = np.array([[40, 160, 60], [180, 90, 30], [120, 120, 120]], np.float64)  # BGR
    bg = palette[np.kron(tiles, np.ones((8, 8), int))[:h, :w]]
    img = np.where(truth[..., None], np.array([30.0, 30.0, 200.0]), bg)
    img = img + rng.normal(0.0, 12.0, size=img.shape)
    return np.clip(img, 0, 255).astype(np.uint8), truth


def test_grabcut_recovers_disc_from_wrong_trimap():
    img, truth = red_disc_scene()
    m = disc(*truth.shape, 50, 58, 27)  # the "model": 2 px off in x and y, 2 px too big
    tri = make_trimap(m, np.zeros_like(m), erode_px=4, dilate_px=8)
    raw = grabcut_opencv(img, tri, iterations=5)
    assert raw.dtype == bool and raw.shape == truth.shape
    assert not raw[tri == BG].any() and raw[tri == FG].all()
    out = postprocess(raw, tri)
    assert iou(out, truth) > 0.9
    assert iou(m, truth) < iou(out, truth)


def test_grabcut_is_repeatable_with_seed():
    img, truth = red_disc_scene(1)
    tri = make_trimap(disc(*truth.shape, 47, 55, 26), np.zeros_like(truth), 3, 8)
    np.testing.assert_array_equal(grabcut_opencv(img, tri), grabcut_opencv(img, tri))


def test_grabcut_without_foreground_is_empty():
    img, _ = red_disc_scene()
    tri = np.full(img.shape[:2], BG, np.uint8)
    tri[10:20, 10:20] = PROB_BG
    assert not grabcut_opencv(img, tri).any()
    assert not grabcut_opencv(img, np.zeros(img.shape[:2], np.uint8)).any()


def test_grabcut_too_few_samples_returns_trimap_foreground():
    img, _ = red_disc_scene()
    tri = np.full(img.shape[:2], FG, np.uint8)  # no background to model
    tri[0, 0] = BG
    out = grabcut_opencv(img, tri)
    np.testing.assert_array_equal(out, tri == FG)


def test_grabcut_shape_errors():
    img, truth = red_disc_scene()
    tri = make_trimap(truth, np.zeros_like(truth), 2, 4)
    with pytest.raises(ShapeError, match="same"):
        grabcut_opencv(img, tri[:-1])
    with pytest.raises(ShapeError, match=r"\(H, W, 3\)"):
        grabcut_opencv(img[..., 0], tri)
    with pytest.raises(ShapeError, match=r"\(H, W, 3\)"):
        grabcut_opencv(img.astype(np.float32), tri)
    with pytest.raises(ShapeError, match="uint8"):
        grabcut_opencv(img, tri.astype(np.int64))
    with pytest.raises(ConfigError, match="iterations"):
        grabcut_opencv(img, tri, iterations=0)
    with pytest.raises(ShapeError, match="same"):
        postprocess(np.zeros((3, 3), bool), tri)
    with pytest.raises(ShapeError) as info:
        grabcut_opencv(img, tri[:-1])
    assert "\n" not in str(info.value)


def test_postprocess_drops_detached_blob_and_fills_holes():
    tri = np.full((40, 60), BG, np.uint8)
    tri[5:35, 5:35] = PROB_BG
    tri[8:32, 8:32] = PROB_FG
    tri[14:26, 14:26] = FG
    tri[5:35, 40:55] = PROB_BG  # a probable-background area away from the body
    mask = np.zeros((40, 60), bool)
    mask[10:30, 10:30] = True
    mask[18:21, 18:21] = False  # a hole inside the body (FG/PROB_FG only): filled
    mask[10:13, 10:13] = False  # a notch open to the outside: not a hole, stays
    mask[10:20, 42:50] = True  # a blob not touching T_f: dropped
    out = postprocess(mask, tri)
    expected = np.zeros_like(mask)
    expected[10:30, 10:30] = True
    expected[10:13, 10:13] = False
    np.testing.assert_array_equal(out, expected)


def test_postprocess_keeps_holes_holding_certain_background():
    tri = np.full((40, 40), PROB_FG, np.uint8)
    tri[:5] = FG
    tri[15:25, 15:25] = BG  # the model sees a real gap here
    tri[17:23, 17:23] = BG
    mask = np.ones((40, 40), bool)
    mask[14:26, 14:26] = False  # hole of 12x12, holds T_b: stays open
    out = postprocess(mask, tri)
    np.testing.assert_array_equal(out, mask)
    assert not postprocess(np.zeros((40, 40), bool), tri).any()


def test_postprocess_without_tf_uses_prob_fg():
    tri = np.full((20, 20), BG, np.uint8)
    tri[2:10, 2:10] = PROB_FG
    tri[12:18, 12:18] = PROB_BG
    mask = np.zeros((20, 20), bool)
    mask[3:8, 3:8] = True
    mask[13:16, 13:16] = True
    out = postprocess(mask, tri)
    assert out[3:8, 3:8].all() and not out[13:16, 13:16].any()


@pytest.mark.slow
def test_davis_dance_twirl_ground_truth_trimap():
    root = require_shared("davis", "dance-twirl")
    scores = []
    for i in DAVIS_TEST_FRAMES:
        img = cv2.imread(str(root / "JPEGImages" / f"{i:05d}.jpg"))
        gt = cv2.imread(str(root / "Annotations" / f"{i:05d}.png"), cv2.IMREAD_GRAYSCALE) > 127
        _, erode_px, dilate_px = radii_for(gt, SilhouetteConfig())
        tri = make_trimap(gt, np.zeros_like(gt), erode_px, dilate_px)
        out = postprocess(grabcut_opencv(img, tri, iterations=5), tri)
        scores.append(iou(out, gt))
    # Measured with the defaults (erode 0.02, dilate 0.08 of the height, margin 16 px, seed 0):
    # mean 0.759 on these frames (0.820 with the narrower dilate 0.04). Without a skeleton mask R
    # the erosion removes the thin arms and the ribbon from T_f and GrabCut drops them, and the
    # crowd behind shares the dancer's colours; the bound sits just below the measure.
    assert np.mean(scores) > 0.74, scores


@pytest.mark.parametrize("seed", range(6))
def test_postprocess_on_the_crop_equals_the_full_frame(seed: int):
    # segment_frame post-processes only the trimap's crop box: everything outside it is
    # BG and background, so the result must be that of the full frame (components and
    # holes touching the crop border or the image border included).
    rng = np.random.default_rng(seed)
    h, w = 48, 64
    for _ in range(10):
        y0, x0 = (int(v) for v in rng.integers(0, 12, 2) * rng.integers(0, 2, 2))
        y1, x1 = h - int(rng.integers(0, 12) * rng.integers(0, 2)), w - int(rng.integers(0, 12))
        noise = cv2.GaussianBlur(rng.random((h, w)), (0, 0), float(rng.uniform(1.0, 3.0)))
        tri = np.full((h, w), BG, np.uint8)
        labels = np.array([BG, PROB_BG, PROB_FG, FG], np.uint8)
        tri[y0:y1, x0:x1] = labels[np.digitize(noise, np.quantile(noise, [0.15, 0.4, 0.7]))][
            y0:y1, x0:x1
        ]
        mask = np.zeros((h, w), bool)
        mask[y0:y1, x0:x1] = (noise > np.quantile(noise, rng.uniform(0.3, 0.7)))[y0:y1, x0:x1]
        mask[y0:y1, x0:x1] ^= rng.random((y1 - y0, x1 - x0)) < 0.05  # pinholes, specks
        expected = postprocess(mask, tri)
        out = np.zeros_like(mask)
        out[y0:y1, x0:x1] = postprocess(mask[y0:y1, x0:x1], tri[y0:y1, x0:x1])
        np.testing.assert_array_equal(out, expected)
