"""The silhouette stage over a clip (torchcap.silhouette.stage): tiny synthetic scenes."""

from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from helpers import read_video_frames

from torchcap.camera.camera import Camera
from torchcap.config import SilhouetteConfig
from torchcap.errors import ConfigError, InputFileError, ShapeError
from torchcap.eval.metrics import mask_iou
from torchcap.io.masks import unpack_masks
from torchcap.render.rasterize import rasterize
from torchcap.rig.template import Template
from torchcap.silhouette.stage import (
    SEGMENTERS,
    STATUS_EMPTY,
    STATUS_REUSED,
    STATUS_SEGMENTED,
    SilhouetteResult,
    check_segmenter,
    concat_results,
    draw_contour,
    extract_silhouettes,
    model_masks,
    resize_prob,
    result_from_arrays,
    silhouette_arrays,
    write_silhouette_video,
)

H, W = 60, 80


def blob(cy: float, cx: float, r: float = 14.0) -> np.ndarray:
    yy, xx = np.mgrid[:H, :W]
    return (yy - cy) ** 2 + (xx - cx) ** 2 <= r * r


def scene(truth: np.ndarray, seed: int = 0) -> np.ndarray:
    """A noisy red blob on a noisy green background, BGR uint8."""
    rng = np.random.default_rng(seed)
    img = np.where(truth[..., None], np.array([30, 30, 200.0]), np.array([40, 170, 50.0]))
    img = img + rng.normal(0.0, 6.0, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


def grown(mask: np.ndarray, px: int) -> np.ndarray:
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * px + 1, 2 * px + 1))
    return cv2.dilate(mask.astype(np.uint8), k).astype(bool)


def clip(n: int = 3) -> tuple[list[np.ndarray], list[np.ndarray], list[tuple]]:
    """Frames of a moving blob, the truth, and (M, R) pairs with M slightly too large."""
    truths = [blob(30, 30 + 4 * i) for i in range(n)]
    frames = [scene(t, i) for i, t in enumerate(truths)]
    masks = [(grown(t, 2), None) for t in truths]
    return frames, truths, masks


def iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / max(1, (a | b).sum()))


@pytest.mark.parametrize("segmenter", SEGMENTERS)
def test_both_segmenters_find_the_blob(segmenter: str) -> None:
    frames, truths, masks = clip()
    seen: list[tuple[int, int | None]] = []
    r = extract_silhouettes(frames, masks, SilhouetteConfig(), segmenter,
                            progress=lambda d, t: seen.append((d, t)))
    assert r.masks.shape == (3, H, W) and r.masks.dtype == bool
    # Kept bit-packed: 8 pixels a byte; frame by frame or all at once give the same masks.
    assert r.packed.shape == (3, H, (W + 7) // 8) and (r.height, r.width) == (H, W)
    assert all((r.mask(i) == r.masks[i]).all() for i in range(3))
    assert r.segmenter == segmenter and r.num_frames == 3
    assert r.status.dtype == np.int8 and (r.status == STATUS_SEGMENTED).all()
    for s, t, (m, _) in zip(r.masks, truths, masks, strict=True):
        assert iou(s, t) > max(0.8, iou(m, t))  # better than the (too large) model mask
    assert np.allclose(r.fg_fraction, r.masks.mean(axis=(1, 2)))
    assert np.allclose(r.model_iou, [iou(m, s) for (m, _), s in zip(masks, r.masks, strict=True)])
    assert seen == [(1, 3), (2, 3), (3, 3)]


def test_empty_model_mask_reuses_the_previous_silhouette_or_marks_the_frame() -> None:
    frames, _, masks = clip(4)
    empty = (np.zeros((H, W), bool), None)
    masks = [empty, masks[1], empty, masks[3]]
    r = extract_silhouettes(frames, masks, SilhouetteConfig(), "opencv")
    assert r.status.tolist() == [STATUS_EMPTY, STATUS_SEGMENTED, STATUS_REUSED, STATUS_SEGMENTED]
    assert not r.masks[0].any() and r.fg_fraction[0] == 0.0 and r.model_iou[0] == 1.0
    assert (r.masks[2] == r.masks[1]).all() and r.model_iou[2] == 0.0
    assert np.isfinite(r.model_iou).all()


def test_single_frame_has_no_motion_cue() -> None:
    frames, truths, masks = clip(1)
    r = extract_silhouettes(frames, masks, SilhouetteConfig(), "torchcap")
    assert r.masks.shape == (1, H, W) and iou(r.masks[0], truths[0]) > 0.8


def test_person_partly_outside_the_image() -> None:
    truth = blob(30, 4, r=16)  # cut by the left border
    frames = [scene(truth)]
    for segmenter in SEGMENTERS:
        r = extract_silhouettes(frames, [(grown(truth, 2), np.zeros((H, W), bool))],
                                SilhouetteConfig(), segmenter)
        assert iou(r.masks[0], truth) > 0.8


def test_skeleton_mask_is_certain_foreground() -> None:
    frames, truths, masks = clip(1)
    r_mask = np.zeros((H, W), bool)
    r_mask[28:33, 20:41] = True
    r = extract_silhouettes(frames, [(masks[0][0], r_mask)], SilhouetteConfig(), "opencv")
    assert r.masks[0][r_mask].all()


def test_person_probability_maps_are_resized_and_used() -> None:
    frames, truths, masks = clip(2)
    prob = np.stack([cv2.resize(t.astype(np.uint8) * 255, (20, 15)) for t in truths])
    cfg = SilhouetteConfig(person_prob_weight=1.0)
    r = extract_silhouettes(frames, masks, cfg, "torchcap", prob=prob)
    assert all(iou(s, t) > 0.8 for s, t in zip(r.masks, truths, strict=True))
    with pytest.raises(ShapeError, match="2 frames but 3 person-probability maps"):
        extract_silhouettes(frames, masks, cfg, "torchcap", prob=np.zeros((3, 15, 20), np.uint8))
    with pytest.raises(ShapeError, match=r"prob must be \(N, H', W'\)"):
        extract_silhouettes(frames, masks, cfg, "torchcap", prob=np.zeros((15, 20), np.uint8))


def test_count_mismatch_names_both_counts() -> None:
    frames, _, masks = clip(3)
    with pytest.raises(ShapeError, match="3 frames but 2 model masks"):
        extract_silhouettes(frames, masks[:2])
    with pytest.raises(ShapeError, match="2 frames but 3 model masks"):
        extract_silhouettes(iter(frames[:2]), iter(masks))
    with pytest.raises(ShapeError, match="3 frames but 1 model masks"):
        extract_silhouettes(iter(frames), iter(masks[:1]))
    with pytest.raises(ShapeError, match="no frames to segment"):
        extract_silhouettes([], [])


def test_bad_inputs() -> None:
    frames, _, masks = clip(2)
    with pytest.raises(ConfigError, match="unknown segmenter 'grabcut'; valid segmenters: "
                                          "torchcap, opencv"):
        extract_silhouettes(frames, masks, SilhouetteConfig(), "grabcut")
    assert check_segmenter(" TorchCap ") == "torchcap"
    with pytest.raises(ShapeError, match="frame 0 is 80x60 but its model mask is 40x30"):
        extract_silhouettes(frames, [(np.ones((30, 40), bool), None)] * 2)
    with pytest.raises(ShapeError, match=r"frame 1 must be a uint8 \(H, W, 3\)"):
        extract_silhouettes([frames[0], frames[1][..., 0]], masks)
    small = scene(blob(10, 10, 5))[:30, :40]
    with pytest.raises(ShapeError, match="every frame must have one size"):
        extract_silhouettes([frames[0], small], [masks[0], (np.ones((30, 40), bool), None)])
    with pytest.raises(ConfigError, match="iterations must be >= 1"):
        extract_silhouettes(frames, masks, SilhouetteConfig(iterations=0), "torchcap")


def test_arrays_round_trip_and_video(tmp_path: Path) -> None:
    frames, truths, masks = clip(3)
    r = extract_silhouettes(frames, masks, SilhouetteConfig(), "opencv")
    arrays = silhouette_arrays(r, 24.0)
    np.savez(tmp_path / "s.npz", **arrays)  # type: ignore[arg-type]
    with np.load(tmp_path / "s.npz") as z:
        assert (unpack_masks(z) == r.masks).all()
        assert z["image_size"].tolist() == [W, H] and float(z["fps"]) == 24.0
        assert str(z["segmenter"]) == "opencv" and z["status"].dtype == np.int8
        assert np.allclose(z["model_iou"], r.model_iou)
    r.model_iou[1] = np.nan
    with pytest.raises(ShapeError, match="model_iou of frame 1 is not finite"):
        silhouette_arrays(r, 24.0)
    path = tmp_path / "s.mp4"
    assert write_silhouette_video(path, frames, r.masks, 24.0) == 3
    video = read_video_frames(path)
    assert len(video) == 3 and video[0].shape == (H, W, 3)
    drawn = draw_contour(np.zeros((H, W, 3), np.uint8), truths[0])
    assert drawn[..., 2].max() > 200 and not drawn[30, 30].any()  # yellow ring, empty inside
    with pytest.raises(ShapeError, match="masks must have shape"):
        write_silhouette_video(path, frames, r.masks[0], 24.0)


def test_mask_iou() -> None:
    a = np.zeros((2, 4, 4), bool)
    b = a.copy()
    a[0, :2] = True
    b[0, :1] = True
    assert mask_iou(a, b).tolist() == [0.5, 1.0]
    with pytest.raises(ShapeError, match="must share an"):
        mask_iou(a, b[:1])


def test_model_masks_of_the_default_template() -> None:
    template = Template.default(1.75)
    camera = Camera.from_fov(W, H, 60.0)
    params = torch.zeros(3, 33, dtype=torch.float64)
    params[:, 2] = 4.0  # 4 m in front of the camera
    params[1, 0] = 2.3  # at the right border: partly outside the image
    params[2, 2] = -1.0  # behind the camera
    out = list(model_masks(template, params, camera, SilhouetteConfig()))
    assert len(out) == 3
    (m0, r0), (m1, r1), (m2, r2) = out
    assert m0.shape == (H, W) and m0.dtype == bool and r0.dtype == bool
    assert 0.02 < m0.mean() < 0.5 and r0.any()
    assert (r0 & ~grown(m0, 3)).sum() == 0  # the bones lie inside the body
    assert m1.any() and m1.sum() < m0.sum()
    assert not m2.any() and not r2.any()
    with torch.no_grad():
        verts = template.pose(params[:1].to(template.vertices.dtype))[0]
    full = rasterize(verts, template.faces, camera).mask.numpy()  # the whole frame at once
    assert (full == m0).all()
    with pytest.raises(ShapeError, match=r"params must have shape \(N, 33\)"):
        next(model_masks(template, params[:, :30], camera))
    bad = params.clone()
    bad[1, 5] = float("nan")
    with pytest.raises(ShapeError, match="params of frame 1 are not finite"):
        next(model_masks(template, bad, camera))


def test_checkpoints_join_and_resume_to_the_same_result() -> None:
    frames, truths, masks = clip(5)
    full = extract_silhouettes(frames, masks, SilhouetteConfig(), "torchcap")
    parts: list[tuple[int, SilhouetteResult]] = []
    again = extract_silhouettes(frames, masks, SilhouetteConfig(), "torchcap",
                                on_chunk=lambda s, p: parts.append((s, p)), chunk=2)
    assert [s for s, _ in parts] == [0, 2, 4] and [p.num_frames for _, p in parts] == [2, 2, 1]
    joined = concat_results([p for _, p in parts])
    for a in (again, joined):
        assert (a.packed == full.packed).all() and (a.status == full.status).all()
        np.testing.assert_array_equal(a.model_iou, full.model_iou)
    # Resume after the first two chunks: frames 0-3 reused, frame 4 segmented (its motion cue
    # from frame 3, which is still read); only the new chunk is reported.
    later: list[int] = []
    resumed = extract_silhouettes(frames, masks, SilhouetteConfig(), "torchcap",
                                  done=concat_results([p for _, p in parts[:2]]),
                                  on_chunk=lambda s, p: later.append(s), chunk=2)
    assert later == [4] and (resumed.packed == full.packed).all()
    np.testing.assert_array_equal(resumed.fg_fraction, full.fg_fraction)
    with pytest.raises(ConfigError, match="cannot resume torchcap silhouettes with the opencv"):
        extract_silhouettes(frames, masks, SilhouetteConfig(), "opencv", done=joined)
    with pytest.raises(ConfigError, match="chunk must be >= 1"):
        extract_silhouettes(frames, masks, SilhouetteConfig(), "torchcap", chunk=0)
    small = [(cv2.resize(f, (W // 2, H // 2)), None) for f in frames]
    with pytest.raises(ShapeError, match="resume from are"):
        extract_silhouettes([f for f, _ in small],
                            [(np.ones((H // 2, W // 2), bool), None)] * 5,
                            SilhouetteConfig(), "torchcap", done=joined)
    # Round trip through the silhouettes.npz arrays.
    back = result_from_arrays(silhouette_arrays(full, 24.0))
    assert (back.packed == full.packed).all() and back.segmenter == "torchcap"
    with pytest.raises(InputFileError, match="missing or malformed"):
        result_from_arrays({"masks": full.packed})
    with pytest.raises(ShapeError, match="no silhouette parts"):
        concat_results([])


def test_resize_prob_is_bilinear_on_the_stored_bytes():
    stored = np.array([[0, 255], [255, 0]], dtype=np.uint8)
    p = resize_prob(stored, 6, 4)
    assert p.shape == (4, 6) and p.dtype == np.float64
    want = cv2.resize(stored, (6, 4), interpolation=cv2.INTER_LINEAR) / 255.0
    np.testing.assert_array_equal(p, want)
    assert 0.0 <= p.min() and p.max() <= 1.0 and 0.0 < p[1, 2] < 1.0
