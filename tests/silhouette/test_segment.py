"""torchcap's own GrabCut with the motion cue (torchcap.silhouette.segment)."""

from dataclasses import replace

import cv2
import numpy as np
import pytest
from helpers import require_shared

from torchcap.config import SilhouetteConfig
from torchcap.errors import ConfigError, ShapeError
from torchcap.silhouette.segment import (
    NEIGHBOUR_OFFSETS,
    _band_graph,
    _edge_weights,
    pairwise_weights,
    segment_frame,
    temporal_gradient,
)
from torchcap.silhouette.trimap import BG, FG, PROB_BG, crop_box, make_trimap, radii_for

DAVIS_TEST_FRAMES = (0, 20, 40, 60, 80)
RED = np.array([30.0, 30.0, 200.0])  # BGR


def disc(h: int, w: int, cy: float, cx: float, r: float) -> np.ndarray:
    yy, xx = np.mgrid[:h, :w]
    return (yy - cy) ** 2 + (xx - cx) ** 2 <= r * r


def iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / max(1, (a | b).sum()))


def to_u8(a: np.ndarray) -> np.ndarray:
    return np.clip(a, 0, 255).astype(np.uint8)


def textured_background(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    tiles = rng.integers(0, 3, size=(h // 8 + 1, w // 8 + 1))
    palette = np.array([[40, 160, 60], [180, 90, 30], [120, 120, 120]], np.float64)  # BGR
    bg = palette[np.kron(tiles, np.ones((8, 8), int))[:h, :w]]
    return bg + rng.normal(0.0, 12.0, size=(h, w, 3))


def red_disc_scene(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A noisy red disc on a textured green/blue/grey background, BGR uint8."""
    rng = np.random.default_rng(seed)
    h, w = 96, 112
    truth = disc(h, w, 48, 56, 25)
    bg = textured_background(rng, h, w)
    fg = RED + rng.normal(0.0, 12.0, size=(h, w, 3))
    return to_u8(np.where(truth[..., None], fg, bg)), truth


def moving_disc_with_static_bump() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Two frames: a red disc moving 4 px right over a static background holding a static red
    bump (3x7 px) that touches the disc's right edge; returns (current, previous, truth, bump)."""
    rng = np.random.default_rng(0)
    h, w = 96, 112
    bg = textured_background(rng, h, w)
    truth = disc(h, w, 48, 56, 25)
    prev_disc = disc(h, w, 48, 52, 25)
    cur = np.where(truth[..., None], RED + rng.normal(0, 12, (h, w, 3)), bg)
    prev = np.where(prev_disc[..., None], RED + rng.normal(0, 12, (h, w, 3)), bg)
    bump = np.zeros((h, w), bool)
    bump[47:50, 81:88] = True
    bump &= ~truth
    bump_colour = RED + rng.normal(0, 12, (h, w, 3))
    cur = np.where(bump[..., None], bump_colour, cur)
    prev = np.where(bump[..., None], bump_colour, prev)
    return to_u8(cur), to_u8(prev), truth, bump


def test_segment_recovers_disc_from_wrong_trimap():
    img, truth = red_disc_scene()
    m = disc(*truth.shape, 50, 58, 27)  # the "model": 2 px off in x and y, 2 px too big
    tri = make_trimap(m, np.zeros_like(m), erode_px=4, dilate_px=8)
    out = segment_frame(img, tri)
    assert out.dtype == bool and out.shape == truth.shape
    assert iou(out, truth) > 0.9
    assert iou(m, truth) < iou(out, truth)


def test_segment_is_repeatable_with_seed():
    img, truth = red_disc_scene(1)
    tri = make_trimap(disc(*truth.shape, 47, 55, 26), np.zeros_like(truth), 3, 8)
    np.testing.assert_array_equal(segment_frame(img, tri, seed=3), segment_frame(img, tri, seed=3))


def test_segment_respects_hard_constraints():
    # Hard regions whose colours contradict them: a red T_b patch and a green T_f patch.
    img, truth = red_disc_scene(2)
    tri = make_trimap(truth, np.zeros_like(truth), 4, 8)
    tri[44:52, 52:60] = BG  # inside the red disc
    tri[10:14, 20:90] = PROB_BG
    tri[2:6, 2:8] = FG  # far out on the textured background, with PROB_BG around it
    tri[1:7, 1:9][tri[1:7, 1:9] == BG] = PROB_BG
    out = segment_frame(img, tri)
    assert out[tri == FG].all()
    assert not out[tri == BG].any()
    # Nothing outside the crop box (the non-BG pixels plus the margin) is foreground.
    assert not segment_frame(img, tri, margin_px=0)[tri == BG].any()


def test_pairwise_weights_match_grabcut_formula():
    img = np.zeros((3, 4, 3), np.uint8)
    img[:, 2:] = (0, 0, 30)  # a vertical edge between columns 1 and 2
    w = pairwise_weights(img, 50.0)
    assert w.shape == (4, 3, 4)
    # Squared colour differences of all 8-neighbour pairs: only pairs crossing the edge differ.
    sq = []
    for dy, dx in NEIGHBOUR_OFFSETS:
        for y in range(3):
            for x in range(4):
                yy, xx = y + dy, x + dx
                if 0 <= yy < 3 and 0 <= xx < 4:
                    d = img[y, x].astype(float) - img[yy, xx].astype(float)
                    sq.append(float(d @ d))
    beta = 1.0 / (2.0 * np.mean(sq))
    k_right, k_down, k_dr, k_dl = range(4)
    assert w[k_right, 0, 0] == pytest.approx(50.0)
    assert w[k_right, 0, 1] == pytest.approx(50.0 * np.exp(-beta * 900.0))
    assert w[k_down, 1, 2] == pytest.approx(50.0)
    assert w[k_dr, 0, 1] == pytest.approx(50.0 * np.exp(-beta * 900.0) / np.sqrt(2.0))
    assert w[k_dl, 0, 2] == pytest.approx(50.0 * np.exp(-beta * 900.0) / np.sqrt(2.0))
    assert w[k_dl, 0, 1] == pytest.approx(50.0 / np.sqrt(2.0))
    # Edges leaving the image have weight 0.
    assert (w[k_right, :, -1] == 0).all() and (w[k_down, -1] == 0).all()
    assert (w[k_dr, :, -1] == 0).all() and (w[k_dl, :, 0] == 0).all()


def test_pairwise_weights_motion_term_adds_to_static_pairs_only():
    cur, prev, _, _ = moving_disc_with_static_bump()
    g = temporal_gradient(cur, prev)
    assert g.shape == cur.shape[:2] and g.min() >= 0 and g.max() <= 255
    base = pairwise_weights(cur, 50.0)
    moved = pairwise_weights(cur, 50.0, gradient=g, motion_weight=25.0, motion_threshold=8.0)
    static = g < 8.0
    assert (moved >= base).all() and (moved > base).any()
    for k, (dy, dx) in enumerate(NEIGHBOUR_OFFSETS):
        h, w = static.shape
        both = np.zeros_like(static)
        both[: h - dy, max(0, -dx) : w - max(0, dx)] = (
            static[: h - dy, max(0, -dx) : w - max(0, dx)]
            & static[dy:, max(0, dx) : w - max(0, -dx)]
        )
        np.testing.assert_allclose(moved[k] - base[k], np.where(both, 25.0, 0.0))
    # No gradient or zero motion weight: no motion term.
    np.testing.assert_array_equal(pairwise_weights(cur, 50.0, gradient=g), base)


@pytest.mark.parametrize("seed", range(3))
def test_band_graph_uses_pairwise_weights(seed: int):
    # segment_frame builds its graph without the full (4, H, W) weights: the edges between
    # uncertain pixels and the costs from their hard neighbours must still be those of
    # pairwise_weights (to float32 rounding).
    rng = np.random.default_rng(seed)
    h, w = 13, 17
    img = rng.integers(0, 256, size=(h, w, 3), dtype=np.uint8)
    prev = to_u8(img + rng.normal(0.0, 6.0, size=img.shape))
    g = temporal_gradient(img, prev)
    weights = pairwise_weights(img, 50.0, gradient=g, motion_weight=25.0, motion_threshold=8.0)
    labels = rng.choice(np.array([BG, FG, PROB_BG]), size=(h, w), p=[0.3, 0.3, 0.4])
    hard_fg, hard_bg = labels == FG, labels == BG
    planes = np.ascontiguousarray(img.transpose(2, 0, 1), dtype=np.float32)
    w32 = _edge_weights(planes, 50.0, g < 8.0, 25.0, np.float32)
    i, j, wij, extra_bg, extra_fg = _band_graph(w32, hard_fg, hard_bg)
    ids = -np.ones((h, w), int)
    band = ~(hard_fg | hard_bg)
    ids[band] = np.arange(int(band.sum()))
    edges, want_bg, want_fg = {}, np.zeros(int(band.sum())), np.zeros(int(band.sum()))
    for k, (dy, dx) in enumerate(NEIGHBOUR_OFFSETS):
        for y in range(h - dy):
            for x in range(max(0, -dx), w - max(0, dx)):
                p, q, wk = ids[y, x], ids[y + dy, x + dx], weights[k, y, x]
                if p >= 0 and q >= 0:
                    edges[(p, q)] = wk
                # An uncertain end next to a hard one: a cost of disagreeing with it.
                for node, (yo, xo) in ((p, (y + dy, x + dx)), (q, (y, x))):
                    if node >= 0 and hard_fg[yo, xo]:
                        want_bg[node] += wk
                    if node >= 0 and hard_bg[yo, xo]:
                        want_fg[node] += wk
    assert sorted(edges) == sorted(zip(i.tolist(), j.tolist(), strict=True))
    got = dict(zip(zip(i.tolist(), j.tolist(), strict=True), wij.tolist(), strict=True))
    np.testing.assert_allclose([got[e] for e in edges], list(edges.values()), rtol=1e-5)
    np.testing.assert_allclose(extra_bg, want_bg, rtol=1e-5)
    np.testing.assert_allclose(extra_fg, want_fg, rtol=1e-5)


def test_motion_cue_keeps_static_lookalike_background():
    cur, prev, truth, bump = moving_disc_with_static_bump()
    tri = make_trimap(truth, np.zeros_like(truth), 4, 9)
    assert (tri[bump] == PROB_BG).all()
    still = segment_frame(cur, tri)  # colour alone: the red bump joins the disc
    moving = segment_frame(cur, tri, prev_image=prev)
    assert still[bump].mean() > 0.9
    assert not moving[bump].any()
    assert iou(moving, truth) > 0.98 and iou(moving, truth) > iou(still, truth)
    # With the motion weight switched off the previous frame makes no difference.
    off = replace(SilhouetteConfig(), motion_weight=0.0)
    np.testing.assert_array_equal(segment_frame(cur, tri, prev_image=prev, config=off), still)


def test_person_prob_weight_changes_borderline_pixels():
    img, truth = red_disc_scene()
    tri = make_trimap(truth, np.zeros_like(truth), 4, 8)
    patch = np.zeros_like(truth)
    patch[40:56, 82:90] = True  # textured background next to the disc's right edge
    patch &= tri == PROB_BG
    prob = np.where(patch, 1.0, 0.5)
    off = replace(SilhouetteConfig(), person_prob_weight=0.0)
    base = segment_frame(img, tri, prob=prob, config=off)  # weight 0: prob is ignored
    np.testing.assert_array_equal(base, segment_frame(img, tri))
    assert not base[patch].any()
    weak = replace(SilhouetteConfig(), person_prob_weight=1.0)  # too weak against the colours
    np.testing.assert_array_equal(segment_frame(img, tri, prob=prob, config=weak), base)
    out = segment_frame(img, tri, prob=prob)  # the default weight, 30
    assert SilhouetteConfig().person_prob_weight == 30.0
    assert out[patch].all()
    assert (out & ~patch & ~base).sum() < 0.2 * patch.sum()  # the change stays at the patch
    assert not out[tri == BG].any() and out[tri == FG].all()


def test_segment_without_foreground_is_empty():
    img, _ = red_disc_scene()
    tri = np.full(img.shape[:2], BG, np.uint8)
    assert not segment_frame(img, tri).any()
    tri[10:20, 10:20] = PROB_BG
    out = segment_frame(img, tri, prev_image=img)
    assert out.dtype == bool and not out.any()


def test_segment_too_few_samples_returns_trimap_foreground():
    img, _ = red_disc_scene()
    tri = np.full(img.shape[:2], FG, np.uint8)  # no background to model
    tri[0, 0] = BG
    np.testing.assert_array_equal(segment_frame(img, tri), tri == FG)


def test_prob_is_read_only_around_the_person():
    img, truth = red_disc_scene()
    tri = make_trimap(truth, np.zeros_like(truth), 2, 4)
    x0, y0, x1, y1 = crop_box(tri, 16)
    assert x0 > 0 or y0 > 0 or x1 < tri.shape[1] or y1 < tri.shape[0]
    prob = np.full(tri.shape, 0.5)
    far = prob.copy()
    far[:y0] = np.nan  # never read: outside the crop around dilate(M)
    far[:, :x0] = np.nan
    np.testing.assert_array_equal(segment_frame(img, tri, prob=far),
                                  segment_frame(img, tri, prob=prob))
    near = prob.copy()
    near[(y0 + y1) // 2, (x0 + x1) // 2] = np.nan
    with pytest.raises(ShapeError, match="around the person"):
        segment_frame(img, tri, prob=near)


def test_segment_shape_and_config_errors():
    img, truth = red_disc_scene()
    tri = make_trimap(truth, np.zeros_like(truth), 2, 4)
    cases = [
        (ShapeError, "same", dict(image_bgr=img, trimap=tri[:-1])),
        (ShapeError, r"\(H, W, 3\)", dict(image_bgr=img[..., 0], trimap=tri)),
        (ShapeError, r"\(H, W, 3\)", dict(image_bgr=img.astype(np.float32), trimap=tri)),
        (ShapeError, "uint8", dict(image_bgr=img, trimap=tri.astype(np.int64))),
        (ShapeError, "prev_image", dict(image_bgr=img, trimap=tri, prev_image=img[:-1])),
        (ShapeError, "prob", dict(image_bgr=img, trimap=tri, prob=np.zeros((3, 3)))),
        (ShapeError, "prob", dict(image_bgr=img, trimap=tri, prob=np.full(tri.shape, 1.5))),
        (
            ConfigError,
            "iterations",
            dict(image_bgr=img, trimap=tri, config=replace(SilhouetteConfig(), iterations=0)),
        ),
        (
            ConfigError,
            "gmm_components",
            dict(image_bgr=img, trimap=tri, config=replace(SilhouetteConfig(), gmm_components=0)),
        ),
        (
            ConfigError,
            "smoothness",
            dict(image_bgr=img, trimap=tri, config=replace(SilhouetteConfig(), smoothness=-1.0)),
        ),
    ]
    for error, match, kwargs in cases:
        with pytest.raises(error, match=match) as info:
            segment_frame(**kwargs)  # type: ignore[arg-type]
        assert "\n" not in str(info.value)
    with pytest.raises(ShapeError, match="gradient"):
        pairwise_weights(img, 50.0, gradient=np.zeros((2, 2)))
    with pytest.raises(ConfigError, match="smoothness"):
        pairwise_weights(img, -1.0)


@pytest.mark.slow
def test_davis_dance_twirl_ground_truth_trimap_with_motion():
    root = require_shared("davis", "dance-twirl")

    def load(i: int) -> np.ndarray:
        return cv2.imread(str(root / "JPEGImages" / f"{i:05d}.jpg"))

    scores = []
    for i in DAVIS_TEST_FRAMES:
        img = load(i)
        prev = load(i - 1) if i > 0 else None
        gt = cv2.imread(str(root / "Annotations" / f"{i:05d}.png"), cv2.IMREAD_GRAYSCALE) > 127
        _, erode_px, dilate_px = radii_for(gt, SilhouetteConfig())
        tri = make_trimap(gt, np.zeros_like(gt), erode_px, dilate_px)
        scores.append(iou(segment_frame(img, tri, prev_image=prev), gt))
    # Measured with the defaults (dilate 0.08, margin 16 px, seed 0) and no person-probability
    # map: mean 0.768 on these frames, against 0.759 for grabcut_opencv (5 iterations) on the
    # same trimaps; 0.771 without the motion cue. (With the detector's map: test_stage/bench.)
    assert np.mean(scores) > 0.75, scores


def test_tall_crops_are_segmented_at_max_crop_px_rows() -> None:
    img, truth = red_disc_scene()
    m = disc(*truth.shape, 50, 58, 27)  # the "model": 2 px off, 2 px too big
    tri = make_trimap(m, np.zeros_like(m), erode_px=4, dilate_px=8)
    full = segment_frame(img, tri, config=replace(SilhouetteConfig(), max_crop_px=0))
    parts: dict[str, float] = {}
    small = segment_frame(img, tri, config=replace(SilhouetteConfig(), max_crop_px=40),
                          timings=parts)
    assert set(parts) == {"graph", "gmm", "maxflow", "post"}
    assert iou(small, truth) > 0.9 and iou(small, full) > 0.93
    assert small[tri == FG].all() and not small[tri == BG].any()  # hard labels at full size
    # The default (540 rows) leaves crops this small at full resolution.
    np.testing.assert_array_equal(segment_frame(img, tri), full)
    for bad in (-1, 2.5):
        with pytest.raises(ConfigError, match="max_crop_px"):
            segment_frame(img, tri, config=replace(SilhouetteConfig(), max_crop_px=bad))


def test_colour_labels_fix_the_colour_models():
    img, truth = red_disc_scene(3)
    m = disc(*truth.shape, 50, 58, 29)  # the "model": 2 px off and 4 px too big
    tri = make_trimap(m, np.zeros_like(m), erode_px=6, dilate_px=8)
    known = segment_frame(img, tri, colour_labels=truth)
    assert iou(known, truth) > 0.95
    assert known[tri == FG].all() and not known[tri == BG].any()
    # Models fitted on the inverted labels call the red band background and the
    # textured band foreground: the labels, not the trimap, set the colour term.
    inverted = segment_frame(img, tri, colour_labels=~truth)
    assert iou(inverted, truth) < iou(known, truth) - 0.15
    # The same labels give the same cut at a reduced crop size (nearest-resized labels).
    small = segment_frame(img, tri, colour_labels=truth,
                          config=replace(SilhouetteConfig(), max_crop_px=40))
    assert iou(small, truth) > 0.9


def test_colour_labels_errors():
    img, truth = red_disc_scene()
    tri = make_trimap(truth, np.zeros_like(truth), 2, 4)
    few = np.zeros_like(truth)
    few[48, 50:54] = True
    for labels, match in ((truth[:-1], "colour_labels must be a bool mask"),
                          (truth.astype(np.uint8), "colour_labels must be a bool mask"),
                          (few, "4 foreground"),
                          (np.ones_like(truth), "0 background")):
        with pytest.raises(ShapeError, match=match) as info:
            segment_frame(img, tri, colour_labels=labels)
        assert "\n" not in str(info.value)


def test_a_reduced_crop_is_cut_again_at_full_size_along_its_outline(monkeypatch) -> None:
    """A red blob with a wavy outline (6 px waves, 40 px apart) segmented at 100 of its 400
    rows: the upsampled cut alone rounds the waves off; cut again in a band about it at full
    size, the outline comes back to what the full-size cut finds."""
    import torchcap.silhouette.segment as seg

    rng = np.random.default_rng(4)
    h = w = 400
    yy, xx = np.mgrid[:h, :w]
    angle = np.arctan2(yy - 200, xx - 200)
    truth = np.hypot(yy - 200, xx - 200) <= 150 + 6 * np.sin(24 * angle)
    img = to_u8(np.where(truth[..., None], RED + rng.normal(0.0, 12.0, (h, w, 3)),
                         textured_background(rng, h, w)))
    model = disc(h, w, 202, 198, 152)
    tri = make_trimap(model, np.zeros_like(model), erode_px=14, dilate_px=14)
    full = segment_frame(img, tri, config=replace(SilhouetteConfig(), max_crop_px=0))
    reduced = replace(SilhouetteConfig(), max_crop_px=100)
    parts: dict[str, float] = {}
    banded = segment_frame(img, tri, config=reduced, timings=parts)
    assert set(parts) == {"graph", "gmm", "maxflow", "post"}
    monkeypatch.setattr(seg, "FINE_BAND", 0.0)  # the upsampled cut only
    upsampled = segment_frame(img, tri, config=reduced)
    assert iou(full, truth) > 0.99
    assert iou(banded, truth) > iou(full, truth) - 0.003
    assert iou(banded, truth) > iou(upsampled, truth) + 0.008
    assert banded[tri == FG].all() and not banded[tri == BG].any()
