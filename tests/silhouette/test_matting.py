"""Closed-form matting of the uncertain band (torchcap.silhouette.matting)."""

from dataclasses import replace

import cv2
import numpy as np
import pytest
from helpers import require_shared

from torchcap.config import SilhouetteConfig
from torchcap.errors import ConfigError, ShapeError
from torchcap.silhouette import (
    BG,
    FG,
    make_trimap,
    matting_laplacian,
    radii_for,
    refine_alpha,
    segment_frame,
)

DAVIS_TEST_FRAMES = (0, 20, 40, 60, 80)


def naive_laplacian(img: np.ndarray, eps: float) -> np.ndarray:
    """Levin et al.'s Laplacian by explicit loops over the 3x3 windows (dense)."""
    h, w, _ = img.shape
    out = np.zeros((h * w, h * w))
    for cy in range(1, h - 1):
        for cx in range(1, w - 1):
            idx = [(cy + dy) * w + cx + dx for dy in (-1, 0, 1) for dx in (-1, 0, 1)]
            cols = img.reshape(-1, 3)[idx]
            mu = cols.mean(0)
            cov = (cols - mu).T @ (cols - mu) / 9 + eps / 9 * np.eye(3)
            inv = np.linalg.inv(cov)
            for a, i in enumerate(idx):
                for b, j in enumerate(idx):
                    g = (1 + (cols[a] - mu) @ inv @ (cols[b] - mu)) / 9
                    out[i, j] += (a == b) - g
    return out


def test_laplacian_matches_the_formula_and_its_properties():
    rng = np.random.default_rng(0)
    img = rng.uniform(0, 1, (5, 6, 3))
    lap = matting_laplacian(img, eps=1e-3).toarray()
    np.testing.assert_allclose(lap, naive_laplacian(img, 1e-3), atol=1e-10)
    np.testing.assert_allclose(lap, lap.T, atol=1e-12)
    np.testing.assert_allclose(lap @ np.ones(30), 0.0, atol=1e-10)  # constants are free
    assert np.linalg.eigvalsh(lap).min() > -1e-9  # positive semi-definite
    # A matte affine in the colour costs (almost) nothing when eps is small.
    affine = img.reshape(-1, 3) @ np.array([0.3, -0.2, 0.5]) + 0.1
    small = matting_laplacian(img, eps=1e-9).toarray()
    assert affine @ small @ affine < 1e-6 * (affine @ affine)


def test_refine_alpha_is_the_constrained_minimiser():
    rng = np.random.default_rng(1)
    h, w = 9, 11
    img = rng.uniform(0, 1, (h, w, 3))
    unknown = np.zeros((h, w), bool)
    unknown[2:7, 3:9] = True
    alpha0 = (np.arange(w)[None, :] >= 6).astype(float) * np.ones((h, 1))
    prior = rng.uniform(0, 1, (h, w))
    weight = 0.05
    got = refine_alpha(img, unknown, alpha0, prior, weight, eps=1e-4)
    # Direct solve of d/d alpha_u [alpha^T L alpha + w |alpha_u - prior_u|^2] = 0.
    lap = naive_laplacian(img, 1e-4)
    u, k = np.flatnonzero(unknown.ravel()), np.flatnonzero(~unknown.ravel())
    lhs = lap[np.ix_(u, u)] + weight * np.eye(u.size)
    rhs = weight * prior.ravel()[u] - lap[np.ix_(u, k)] @ alpha0.ravel()[k]
    want = alpha0.ravel().copy()
    want[u] = np.linalg.solve(lhs, rhs)
    np.testing.assert_allclose(got.ravel(), want, atol=1e-5)
    # Nothing to solve: the matte is returned unchanged (and the border is never solved).
    border = np.zeros((h, w), bool)
    border[0, :] = True
    np.testing.assert_array_equal(refine_alpha(img, border, alpha0, prior, weight), alpha0)


def test_matte_follows_the_colour_edge_against_a_flat_prior():
    # Two noisy colours split at column 13; the band spans columns 6-20 and the prior is 0.5.
    rng = np.random.default_rng(2)
    h, w = 24, 28
    truth = np.zeros((h, w), bool)
    truth[:, 13:] = True
    img = np.where(truth[..., None], [0.8, 0.3, 0.2], [0.2, 0.5, 0.7])
    img = np.clip(img + rng.normal(0, 0.03, img.shape), 0, 1)
    unknown = np.zeros((h, w), bool)
    unknown[1:-1, 6:21] = True
    alpha = refine_alpha(img, unknown, truth.astype(float) * ~unknown, np.full((h, w), 0.5),
                         1e-3)
    np.testing.assert_array_equal(alpha[1:-1] > 0.5, truth[1:-1])


def test_refine_alpha_errors():
    img = np.zeros((6, 7, 3))
    m = np.zeros((6, 7), bool)
    a = np.zeros((6, 7))
    cases = [
        (ShapeError, "float", dict(image=img.astype(np.uint8))),
        (ShapeError, "float", dict(image=img[..., 0])),
        (ShapeError, "finite", dict(image=np.full((6, 7, 3), np.nan))),
        (ShapeError, "unknown must have", dict(unknown=m[:-1])),
        (ShapeError, "bool", dict(unknown=m.astype(np.uint8))),
        (ShapeError, "prior must hold", dict(prior=np.full((6, 7), 1.5))),
        (ShapeError, "alpha must hold", dict(alpha=np.full((6, 7), np.nan))),
        (ConfigError, "weight", dict(weight=0.0)),
        (ConfigError, "weight", dict(weight=True)),
        (ConfigError, "eps", dict(eps=0.0)),
    ]
    for error, match, bad in cases:
        kwargs = dict(image=img, unknown=m, alpha=a, prior=a, weight=0.1) | bad
        with pytest.raises(error, match=match) as info:
            refine_alpha(**kwargs)  # type: ignore[arg-type]
        assert "\n" not in str(info.value)
    with pytest.raises(ShapeError, match="at least 3x3"):
        matting_laplacian(np.zeros((2, 5, 3)))
    with pytest.raises(ConfigError, match="eps"):
        matting_laplacian(img, eps=-1.0)


def camera_like_disc(seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A red disc over a smooth two-colour background, blurred and with mild noise (BGR)."""
    rng = np.random.default_rng(seed)
    h, w = 96, 112
    yy, xx = np.mgrid[:h, :w]
    truth = (yy - 48) ** 2 + (xx - 56) ** 2 <= 25 ** 2
    t = (xx / w)[..., None]
    bg = (1 - t) * np.array([60.0, 150.0, 70.0]) + t * np.array([170.0, 100.0, 40.0])
    img = np.where(truth[..., None], np.array([40.0, 40.0, 190.0]), bg)
    img = cv2.GaussianBlur(img, (0, 0), 1.0) + rng.normal(0, 2.0, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8), truth


def test_segment_frame_with_matting():
    img, truth = camera_like_disc(4)
    yy, xx = np.mgrid[:96, :112]
    model = (yy - 50) ** 2 + (xx - 58) ** 2 <= 28 ** 2  # 2 px off, 3 px too big
    tri = make_trimap(model, np.zeros_like(model), erode_px=5, dilate_px=8)
    on = replace(SilhouetteConfig(), matting_weight=0.01)
    parts: dict[str, float] = {}
    out = segment_frame(img, tri, config=on, timings=parts)
    assert "matting" in parts

    def iou(m: np.ndarray) -> float:
        return float((m & truth).sum() / (m | truth).sum())

    # The blurred rim's mixed colours fool the colour models (measured: 0.932 without,
    # 0.941 with the matte, whose colour lines follow the edge).
    plain = segment_frame(img, tri)
    assert iou(out) > iou(plain) + 0.005 and iou(out) > 0.935
    assert out[tri == FG].all() and not out[tri == BG].any()
    # With a person probability the matte's prior is the map: a map that calls the
    # whole band background, weighted heavily, empties the band.
    prob = np.where(tri == FG, 1.0, 0.0)
    heavy = replace(on, matting_weight=1e4)
    band = (tri != FG) & (tri != BG)
    assert not segment_frame(img, tri, prob=prob, config=heavy)[band].any()
    for bad, match in ((dict(matting_weight=-1.0), "matting_weight"),
                       (dict(matting_eps=0.0), "matting_eps")):
        with pytest.raises(ConfigError, match=match):
            segment_frame(img, tri, config=replace(SilhouetteConfig(), **bad))


@pytest.mark.slow
def test_davis_ground_truth_trimaps_with_matting():
    root = require_shared("davis", "dance-twirl")

    def load(i: int) -> np.ndarray:
        return cv2.imread(str(root / "JPEGImages" / f"{i:05d}.jpg"))

    base = SilhouetteConfig()
    on = replace(base, matting_weight=0.01)
    plain, matted = [], []
    for i in DAVIS_TEST_FRAMES:
        img, prev = load(i), (load(i - 1) if i > 0 else None)
        gt = cv2.imread(str(root / "Annotations" / f"{i:05d}.png"), cv2.IMREAD_GRAYSCALE) > 127
        _, erode_px, dilate_px = radii_for(gt, base)
        tri = make_trimap(gt, np.zeros_like(gt), erode_px, dilate_px)
        for cfg, out in ((base, plain), (on, matted)):
            m = segment_frame(img, tri, prev_image=prev, config=cfg)
            out.append((m & gt).sum() / (m | gt).sum())
    # Measured without the person-probability map (the prior is GrabCut's labels):
    # 0.771 without the matte, 0.784 with it.
    assert np.mean(matted) > np.mean(plain) + 0.008, (plain, matted)
