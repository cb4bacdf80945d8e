"""Trimap regions, radii and crop box (torchcap.silhouette.trimap)."""

import cv2
import numpy as np
import pytest

from torchcap.config import SilhouetteConfig
from torchcap.errors import ShapeError
from torchcap.silhouette.trimap import (
    BG,
    FG,
    PROB_BG,
    PROB_FG,
    check_trimap,
    crop_box,
    has_foreground,
    make_trimap,
    person_height_px,
    radii_for,
)


def disc(h: int, w: int, cy: float, cx: float, r: float) -> np.ndarray:
    yy, xx = np.mgrid[:h, :w]
    return (yy - cy) ** 2 + (xx - cx) ** 2 <= r * r


def brute_morphology(m: np.ndarray, erode_px: int, dilate_px: int
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Erosion and dilation by Euclidean discs, by brute force: a pixel of M stays when every
    non-M pixel is farther than erode_px; a pixel joins when some M pixel is within dilate_px."""
    h, w = m.shape
    yy, xx = np.mgrid[:h, :w]
    pts = np.stack([yy.ravel(), xx.ravel()], 1).astype(float)
    d = np.sqrt(((pts[:, None] - pts[None]) ** 2).sum(-1))  # (HW, HW), tiny images only
    mf = m.ravel()
    to_out = np.where(~mf[None], d, np.inf).min(1)
    to_in = np.where(mf[None], d, np.inf).min(1)
    eroded = mf & (to_out > erode_px) if erode_px else mf
    dilated = to_in <= dilate_px if dilate_px else mf
    return eroded.reshape(h, w), dilated.reshape(h, w)


def test_labels_are_opencv_values():
    assert (BG, FG, PROB_BG, PROB_FG) == (cv2.GC_BGD, cv2.GC_FGD, cv2.GC_PR_BGD, cv2.GC_PR_FGD)


def test_regions_exactly_per_table():
    m = disc(41, 41, 20, 20, 10)
    r = np.zeros_like(m)
    r[20, 5:36] = True  # a horizontal bone, poking 5 px out of M on both sides
    t = make_trimap(m, r, erode_px=2, dilate_px=3)
    assert t.dtype == np.uint8 and t.shape == m.shape
    eroded, dilated = brute_morphology(m, 2, 3)
    tf = r | eroded
    np.testing.assert_array_equal(t == FG, tf)
    np.testing.assert_array_equal(t == PROB_FG, m & ~tf)
    np.testing.assert_array_equal(t == PROB_BG, dilated & ~m & ~tf)
    np.testing.assert_array_equal(t == BG, ~dilated & ~tf)
    # hand-checked pixels: centre, rim of the disc, ring, far away, bone tip outside M
    assert t[20, 20] == FG and t[10, 20] == PROB_FG and t[8, 20] == PROB_BG
    assert t[0, 0] == BG and t[20, 5] == FG and t[20, 36] == BG


@pytest.mark.parametrize("seed", range(6))
def test_morphology_equals_brute_force_discs(seed: int) -> None:
    """Random blobs, some cut by the image border (which must not erode), random radii."""
    rng = np.random.default_rng(seed)
    h, w = 26, 34
    m = np.zeros((h, w), bool)
    for _ in range(3):
        m |= disc(h, w, rng.uniform(-3, h + 3), rng.uniform(-3, w + 3), rng.uniform(2, 7))
    r = rng.random((h, w)) > 0.99
    e, d = int(rng.integers(0, 4)), int(rng.integers(0, 6))
    t = make_trimap(m, r, erode_px=e, dilate_px=d)
    ref = np.full((h, w), BG, np.uint8)
    if m.any():
        eroded, dilated = brute_morphology(m, e, d)
        ref[dilated] = PROB_BG
        ref[m] = PROB_FG
        ref[eroded | r] = FG
    np.testing.assert_array_equal(t, ref)


def test_morphology_close_to_opencv_ellipse_kernels() -> None:
    """The disc is the one OpenCV's MORPH_ELLIPSE kernels approximate: < 1 % of pixels differ."""
    m = np.zeros((240, 320), bool)
    m[40:200, 140:180] = True
    m |= disc(240, 320, 60, 160, 30)
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * 20 + 1,) * 2)
    ref = cv2.dilate(m.astype(np.uint8), k).astype(bool)
    t = make_trimap(m, np.zeros_like(m), erode_px=0, dilate_px=20)
    assert np.count_nonzero((t != BG) != ref) < 0.01 * np.count_nonzero(ref)


def test_disc_radii_of_regions():
    m = disc(61, 61, 30, 30, 15)
    t = make_trimap(m, np.zeros_like(m), erode_px=4, dilate_px=6)
    ray = list(t[30, 30:])  # centre to the right edge: FG .. PROB_FG .. PROB_BG .. BG
    n_fg, n_ufg, n_ubg = ray.count(FG), ray.count(PROB_FG), ray.count(PROB_BG)
    assert ray == [FG] * n_fg + [PROB_FG] * n_ufg + [PROB_BG] * n_ubg + [BG] * (31 - 22)
    # OpenCV's discrete ellipse is not a perfect disc: erosion by 4 eats 4 or 5 px of the rim
    assert n_fg in (11, 12) and n_fg + n_ufg == 16  # M spans x = 0..15 from the centre
    assert n_ubg == 6  # dilation by 6 along a row is exact


def test_radius_effect_is_monotone():
    m = disc(61, 61, 30, 30, 15)
    z = np.zeros_like(m)
    fg = [int((make_trimap(m, z, e, 3) == FG).sum()) for e in (0, 2, 5)]
    ring = [int((make_trimap(m, z, 2, d) == PROB_BG).sum()) for d in (0, 2, 5)]
    assert fg[0] == m.sum() and fg[0] > fg[1] > fg[2] > 0
    assert ring[0] == 0 and 0 < ring[1] < ring[2]


def test_empty_model_mask_gives_all_bg():
    m = np.zeros((8, 9), bool)
    r = np.zeros_like(m)
    r[4, 2:6] = True
    t = make_trimap(m, r, 1, 2)
    assert (t == BG).all() and not has_foreground(t)
    assert crop_box(t, 3) == (0, 0, 0, 0)
    assert radii_for(m, SilhouetteConfig()) == (1, 1, 1)


def test_radii_for_scales_with_height():
    m = np.zeros((300, 100), bool)
    m[50:250, 40:60] = True  # 200 px tall
    assert person_height_px(m) == 200
    assert radii_for(m, SilhouetteConfig(bone_radius=0.025, erode=0.02, dilate=0.04)) == (5, 4, 8)
    m2 = np.zeros((300, 100), bool)
    m2[0:10, 0:3] = True  # tiny: clamped to 1 px
    assert radii_for(m2, SilhouetteConfig()) == (1, 1, 1)


def test_crop_box_clamped_and_half_open():
    t = np.zeros((20, 30), np.uint8)
    t[5:8, 10:12] = PROB_FG
    t[9, 14] = PROB_BG
    assert crop_box(t, 0) == (10, 5, 15, 10)
    assert crop_box(t, 2) == (8, 3, 17, 12)
    assert crop_box(t, 100) == (0, 0, 30, 20)
    x0, y0, x1, y1 = crop_box(t, 0)
    assert (t[y0:y1, x0:x1] != BG).sum() == (t != BG).sum()


def test_shape_errors():
    with pytest.raises(ShapeError, match="same"):
        make_trimap(np.zeros((4, 5), bool), np.zeros((5, 4), bool), 1, 1)
    with pytest.raises(ShapeError, match="2D"):
        make_trimap(np.zeros((4, 5, 1), bool), np.zeros((4, 5, 1), bool), 1, 1)
    with pytest.raises(ShapeError, match=">= 0"):
        make_trimap(np.zeros((4, 5), bool), np.zeros((4, 5), bool), -1, 1)
    with pytest.raises(ShapeError, match="uint8"):
        check_trimap(np.zeros((4, 5), np.int32))
    with pytest.raises(ShapeError, match="label 7"):
        check_trimap(np.full((4, 5), 7, np.uint8))
    with pytest.raises(ShapeError, match="margin"):
        crop_box(np.zeros((4, 5), np.uint8), -1)
    for exc in (ShapeError,):
        try:
            make_trimap(np.zeros((4, 5), bool), np.zeros((5, 4), bool), 1, 1)
        except exc as e:
            assert "\n" not in str(e)
