"""SSD decoding of BlazePose's person detector against the documented spec.

The expected values come from ../shared/docs/joint-detector.md ("Detector I/O"): input 224,
2254 fixed-size anchors from strides 8, 16, 32, 32, 32 (2 anchors per cell on 28x28 and
14x14, 6 on 7x7), anchor centre ((x + 0.5) / fm, (y + 0.5) / fm); score
sigmoid(clip(logit, -100, 100)) kept when >= 0.5; box and keypoints reg / 224 + anchor
(reg[0:4] = cx, cy, w, h; keypoint k at reg[4 + 2k : 6 + 2k]); weighted NMS at IoU 0.3.
They are re-derived here with plain loops, and hard NMS's selection is cross-checked with
OpenCV's ``cv2.dnn.NMSBoxes``.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from torchcap.detect.person import (
    Detection,
    Letterbox,
    PersonDetector,
    letterbox,
    select_person,
)
from torchcap.detect.spec import load_spec
from torchcap.detect.ssd import Candidates, box_iou, decode_candidates, ssd_anchors, weighted_nms
from torchcap.errors import ConfigError, ShapeError, TorchcapError

SIZE = 224
STRIDES = (8, 16, 32, 32, 32)
NUM_KP = 4  # BlazePose's detector: 4 keypoints, 12 regressors per anchor
# (feature map side, anchors per cell) of the documented layout, in order
LAYERS = ((28, 2), (14, 2), (7, 6))
LAYER_START = (0, 28 * 28 * 2, 28 * 28 * 2 + 14 * 14 * 2)  # 0, 1568, 1960


def _sigmoid(x: float) -> float:
    return 1.0 / (1.0 + math.exp(-x))


def _anchor_index(layer: int, x: int, y: int, k: int) -> int:
    fm, per_cell = LAYERS[layer]
    return LAYER_START[layer] + (y * fm + x) * per_cell + k


def _reference_anchors() -> np.ndarray:
    """The documented anchors, MediaPipe's order: layer, row y, column x, anchor."""
    out = []
    for fm, per_cell in LAYERS:
        for y in range(fm):
            for x in range(fm):
                out.extend([((x + 0.5) / fm, (y + 0.5) / fm)] * per_cell)
    return np.array(out)


# ------------------------------------------------------------------------------ anchors


def test_blazepose_anchors_match_the_documented_layout() -> None:
    a = ssd_anchors(SIZE, STRIDES, 2)
    assert a.shape == (2254, 2)
    np.testing.assert_allclose(a, _reference_anchors(), rtol=0, atol=1e-15)


def test_anchor_layers_cells_and_order() -> None:
    a = ssd_anchors(SIZE, STRIDES, 2)
    # first layer, 28x28: row-major cells, x fastest, 2 anchors per cell at the centre
    np.testing.assert_array_equal(a[0], a[1])
    np.testing.assert_allclose(a[_anchor_index(0, 1, 0, 0)], [1.5 / 28, 0.5 / 28])
    np.testing.assert_allclose(a[_anchor_index(0, 0, 1, 0)], [0.5 / 28, 1.5 / 28])
    np.testing.assert_allclose(a[LAYER_START[1] - 1], [27.5 / 28, 27.5 / 28])
    # second layer starts at 1568 with 14x14 cells
    np.testing.assert_allclose(a[LAYER_START[1]], [0.5 / 14, 0.5 / 14])
    np.testing.assert_allclose(a[_anchor_index(1, 13, 2, 1)], [13.5 / 14, 2.5 / 14])
    # the three stride-32 layers share one 7x7 map: 6 anchors per cell, not 3 maps of 2
    last = a[LAYER_START[2]:]
    assert len(last) == 7 * 7 * 6
    np.testing.assert_allclose(last[:6], [[0.5 / 7, 0.5 / 7]] * 6)
    np.testing.assert_allclose(last[6], [1.5 / 7, 0.5 / 7])
    np.testing.assert_allclose(a[_anchor_index(2, 3, 5, 4)], [3.5 / 7, 5.5 / 7])
    np.testing.assert_allclose(a[-1], [6.5 / 7, 6.5 / 7])
    assert bool(((a > 0) & (a < 1)).all())


def test_anchor_feature_maps_round_up_and_only_consecutive_strides_merge() -> None:
    # 100 / 8 = 12.5: the feature map is ceil(12.5) = 13 cells wide
    a = ssd_anchors(100, (8,), 1)
    assert a.shape == (169, 2)
    np.testing.assert_allclose(a[0], [0.5 / 13, 0.5 / 13])
    np.testing.assert_allclose(a[-1], [12.5 / 13, 12.5 / 13])
    # (8, 16, 8): the two stride-8 layers are not adjacent, so they are two 4x4 maps
    b = ssd_anchors(32, (8, 16, 8), 1)
    assert b.shape == (16 + 4 + 16, 2)
    np.testing.assert_allclose(b[16:20], [[0.25, 0.25], [0.75, 0.25], [0.25, 0.75],
                                          [0.75, 0.75]])
    np.testing.assert_array_equal(b[:16], b[20:])
    # anchors_per_layer multiplies each cell's anchors
    assert ssd_anchors(32, (8, 8), 3).shape == (4 * 4 * 6, 2)


def test_default_spec_is_the_documented_detector() -> None:
    p = load_spec(None).person_detector
    assert p is not None
    assert (p.input_size, p.strides, p.anchors_per_layer) == (SIZE, STRIDES, 2)
    assert (p.min_score, p.iou, p.score_clip, p.num_keypoints) == (0.5, 0.3, 100.0, NUM_KP)
    assert (p.value_range, p.roi_scale) == ((-1.0, 1.0), 1.25)


# ------------------------------------------------------------------------------ decoding


def _raw_outputs(fill_logit: float = -10.0) -> tuple[np.ndarray, np.ndarray]:
    """The detector's raw outputs for one image: ``(2254, 1)`` logits, ``(2254, 12)``."""
    return np.full((2254, 1), fill_logit), np.zeros((2254, 4 + 2 * NUM_KP))


def test_decode_hand_made_detection() -> None:
    anchors = ssd_anchors(SIZE, STRIDES, 2)
    logits, reg = _raw_outputs()
    i = _anchor_index(2, 3, 5, 4)  # 7x7 map, cell x=3, y=5: anchor (0.5, 5.5 / 7)
    logits[i] = 2.0
    # box centre +11.2 px, -22.4 px; size 56 x 89.6 px; keypoints relative to the anchor
    reg[i] = [11.2, -22.4, 56.0, 89.6, 0.0, 0.0, 22.4, -44.8, -11.2, 0.0, 0.0, 11.2]
    c = decode_candidates(logits, reg, anchors, SIZE, min_score=0.5, score_clip=100.0)
    ay = 5.5 / 7
    assert c.scores.shape == (1,) and c.boxes.shape == (1, 4) and c.keypoints.shape == (1, 4, 2)
    np.testing.assert_allclose(c.scores, [_sigmoid(2.0)])
    # centre (0.5 + 0.05, ay - 0.1), half sizes 0.125 and 0.2
    np.testing.assert_allclose(c.boxes[0], [0.425, ay - 0.3, 0.675, ay + 0.1], atol=1e-12)
    np.testing.assert_allclose(c.keypoints[0], [[0.5, ay], [0.6, ay - 0.2], [0.45, ay],
                                                [0.5, ay + 0.05]], atol=1e-12)
    # the model's batch axis (1, A, .) decodes the same
    c1 = decode_candidates(logits[None], reg[None], anchors, SIZE, min_score=0.5,
                           score_clip=100.0)
    np.testing.assert_array_equal(c1.boxes, c.boxes)


def test_anchors_have_fixed_size() -> None:
    # the regressed w, h are the box size whatever the anchor: only the centre moves
    anchors = ssd_anchors(SIZE, STRIDES, 2)
    logits, reg = _raw_outputs()
    first, last = _anchor_index(0, 0, 0, 0), _anchor_index(2, 6, 6, 5)
    logits[[first, last]] = 5.0
    reg[[first, last], :4] = [0.0, 0.0, 44.8, 22.4]
    c = decode_candidates(logits, reg, anchors, SIZE, min_score=0.5, score_clip=100.0)
    size = c.boxes[:, 2:] - c.boxes[:, :2]
    np.testing.assert_allclose(size, [[0.2, 0.1], [0.2, 0.1]], atol=1e-12)
    np.testing.assert_allclose((c.boxes[:, :2] + c.boxes[:, 2:]) / 2, anchors[[first, last]])


def test_decode_matches_a_loop_reference() -> None:
    rng = np.random.default_rng(0)
    anchors = rng.uniform(0, 1, (60, 2))
    logits = rng.normal(0, 3, 60)
    reg = rng.normal(0, 30, (60, 10))  # 3 keypoints
    c = decode_candidates(logits, reg, anchors, 160, min_score=0.6, score_clip=4.0)
    want_s, want_b, want_k = [], [], []
    for a in range(60):
        s = _sigmoid(min(max(logits[a], -4.0), 4.0))
        if s < 0.6:
            continue
        r = reg[a] / 160
        cx, cy = r[0] + anchors[a, 0], r[1] + anchors[a, 1]
        want_s.append(s)
        want_b.append([cx - r[2] / 2, cy - r[3] / 2, cx + r[2] / 2, cy + r[3] / 2])
        want_k.append([[r[4 + 2 * k] + anchors[a, 0], r[5 + 2 * k] + anchors[a, 1]]
                       for k in range(3)])
    assert 5 < len(want_s) < 55  # both kept and dropped candidates
    np.testing.assert_allclose(c.scores, want_s, rtol=1e-12)
    np.testing.assert_allclose(c.boxes, want_b, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(c.keypoints, want_k, rtol=1e-12, atol=1e-12)


def test_score_threshold_is_inclusive_and_logits_are_clipped() -> None:
    anchors = np.array([[0.5, 0.5], [0.25, 0.75], [0.75, 0.25]])
    reg = np.zeros((3, 4))
    # logit 0 is probability 0.5: kept at min_score 0.5
    c = decode_candidates(np.array([0.0, -1e-9, 3.0]), reg, anchors, SIZE, min_score=0.5,
                          score_clip=100.0)
    np.testing.assert_allclose(c.scores, [0.5, _sigmoid(3.0)])
    np.testing.assert_allclose(c.boxes[:, 0], [0.5, 0.75])
    # clipped to [-2, 2]: logit 5 scores sigmoid(2) = 0.881 (not 0.993) and so fails 0.9
    c = decode_candidates(np.array([5.0, -5.0, 0.0]), reg, anchors, SIZE, min_score=0.85,
                          score_clip=2.0)
    np.testing.assert_allclose(c.scores, [_sigmoid(2.0)])
    assert len(decode_candidates(np.array([5.0, -5.0, 0.0]), reg, anchors, SIZE,
                                 min_score=0.9, score_clip=2.0).scores) == 0
    # the clip keeps huge logits from overflowing exp
    with np.errstate(all="raise"):
        c = decode_candidates(np.array([1e4, -1e4, 0.0]), reg, anchors, SIZE, min_score=0.5,
                              score_clip=100.0)
    np.testing.assert_allclose(c.scores, [1.0, 0.5])


def test_decode_nothing_above_threshold() -> None:
    anchors = ssd_anchors(SIZE, STRIDES, 2)
    logits, reg = _raw_outputs()
    c = decode_candidates(logits, reg, anchors, SIZE, min_score=0.5, score_clip=100.0)
    assert c.scores.shape == (0,) and c.boxes.shape == (0, 4) and c.keypoints.shape == (0, 4, 2)
    assert weighted_nms(c, 0.3).keypoints.shape == (0, 4, 2)


@pytest.mark.parametrize(("logits_shape", "reg_shape"), [
    ((2253, 1), (2254, 12)),  # one score short
    ((2254, 1), (2255, 12)),  # one regressor row too many
    ((2, 2254, 1), (2, 2254, 12)),  # a batch of two images: decode one at a time
    ((2254, 1), (2254, 3)),  # no room for the box
    ((2254, 1), (2254, 11)),  # half a keypoint
])
def test_decode_rejects_bad_shapes(logits_shape: tuple, reg_shape: tuple) -> None:
    anchors = ssd_anchors(SIZE, STRIDES, 2)
    with pytest.raises(ShapeError, match=r"detector outputs must be \(2254, 1\) scores") as exc:
        decode_candidates(np.zeros(logits_shape), np.zeros(reg_shape), anchors, SIZE,
                          min_score=0.5, score_clip=100.0)
    assert isinstance(exc.value, TorchcapError) and "\n" not in str(exc.value)
    assert str(reg_shape) in str(exc.value)


# ------------------------------------------------------------------------------ IoU, NMS


def test_box_iou() -> None:
    box = np.array([0.0, 0.0, 2.0, 2.0])
    others = np.array([[1.0, 0.0, 3.0, 2.0],  # half overlap: 2 / 6
                       [5.0, 5.0, 6.0, 6.0],  # disjoint
                       [0.0, 0.0, 2.0, 2.0],  # itself
                       [0.5, 0.5, 1.5, 1.5],  # inside: 1 / 4
                       [2.0, 0.0, 4.0, 2.0]])  # touching edge
    np.testing.assert_allclose(box_iou(box, others), [1 / 3, 0.0, 1.0, 0.25, 0.0])
    # degenerate boxes: no division by zero, IoU 0
    flat = np.array([1.0, 1.0, 1.0, 1.0])
    with np.errstate(all="raise"):
        np.testing.assert_array_equal(box_iou(flat, flat[None]), [0.0])


def test_box_iou_is_symmetric_and_matches_a_loop_reference() -> None:
    rng = np.random.default_rng(1)
    lo = rng.uniform(0, 1, (20, 2))
    boxes = np.concatenate([lo, lo + rng.uniform(0.05, 0.6, (20, 2))], axis=1)
    m = np.stack([box_iou(b, boxes) for b in boxes])
    np.testing.assert_allclose(m, m.T, atol=1e-15)
    for i in range(20):
        for j in range(20):
            a, b = boxes[i], boxes[j]
            iw = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
            ih = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
            union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - iw * ih
            assert m[i, j] == pytest.approx(iw * ih / union, abs=1e-12)


def test_weighted_nms_merges_overlaps() -> None:
    boxes = np.array([[0.0, 0.0, 1.0, 1.0], [0.1, 0.0, 1.1, 1.0], [3.0, 3.0, 4.0, 4.0]])
    kps = np.array([[[0.0, 0.0]], [[1.0, 1.0]], [[5.0, 5.0]]])
    cands = Candidates(np.array([0.6, 0.9, 0.7]), boxes, kps)
    c = weighted_nms(cands, 0.3)
    assert len(c.scores) == 2
    np.testing.assert_allclose(c.scores, [0.9, 0.7])  # the best one's score, best first
    # score-weighted means: (0.9 * b1 + 0.6 * b0) / 1.5
    np.testing.assert_allclose(c.boxes[0], [0.06, 0.0, 1.06, 1.0])
    np.testing.assert_allclose(c.keypoints[0, 0], [0.6, 0.6])
    np.testing.assert_allclose(c.boxes[1], boxes[2])
    np.testing.assert_allclose(c.keypoints[1], kps[2])
    # "overlapping by more than iou": an IoU of exactly 1/3 is not merged at 1/3
    pair = Candidates(np.array([0.9, 0.8]), np.array([[0.0, 0, 2, 2], [1.0, 0, 3, 2]]),
                      np.zeros((2, 1, 2)))
    assert box_iou(pair.boxes[0], pair.boxes[1:])[0] == 2.0 / 6.0
    assert len(weighted_nms(pair, 2.0 / 6.0).scores) == 2
    assert len(weighted_nms(pair, 0.33).scores) == 1
    # the input is left as it was
    np.testing.assert_array_equal(cands.scores, [0.6, 0.9, 0.7])
    np.testing.assert_array_equal(cands.boxes[0], [0.0, 0.0, 1.0, 1.0])


def test_weighted_nms_threshold_bounds() -> None:
    rng = np.random.default_rng(2)
    lo = rng.uniform(0, 0.2, (6, 2))
    boxes = np.concatenate([lo, lo + 0.8], axis=1)  # all overlap (IoU > 0.35)
    scores = np.array([0.5, 0.9, 0.6, 0.8, 0.7, 0.55])
    kps = rng.uniform(0, 1, (6, 4, 2))
    c = Candidates(scores, boxes, kps)
    # nothing overlaps by more than 1: every candidate stays, sorted by score, unchanged
    kept = weighted_nms(c, 1.0)
    order = np.argsort(-scores)
    np.testing.assert_array_equal(kept.scores, scores[order])
    np.testing.assert_allclose(kept.boxes, boxes[order], rtol=1e-15, atol=1e-15)
    np.testing.assert_allclose(kept.keypoints, kps[order], rtol=1e-15, atol=1e-15)
    # everything overlaps by more than 0: one candidate, the score-weighted mean of all
    one = weighted_nms(c, 0.0)
    assert one.scores.tolist() == [0.9]
    w = scores / scores.sum()
    np.testing.assert_allclose(one.boxes[0], w @ boxes)
    np.testing.assert_allclose(one.keypoints[0], np.einsum("m,mpk->pk", w, kps))
    # equal scores keep their input order (a stable sort)
    x0 = 2.0 * np.arange(60)
    apart = np.stack([x0, np.zeros(60), x0 + 1, np.ones(60)], axis=1)  # disjoint boxes
    tie = Candidates(np.tile([0.7, 0.9], 30), apart, np.zeros((60, 1, 2)))
    np.testing.assert_allclose(weighted_nms(tie, 0.3).boxes[:, 0],
                               np.concatenate([x0[1::2], x0[::2]]), rtol=1e-12)


def test_weighted_nms_selects_what_opencv_nms_keeps() -> None:
    rng = np.random.default_rng(3)
    centres = rng.uniform(0.2, 0.8, (5, 2))
    m = 60
    c = centres[rng.integers(0, 5, m)] + rng.normal(0, 0.04, (m, 2))
    half = rng.uniform(0.04, 0.12, (m, 2))
    boxes = np.concatenate([c - half, c + half], axis=1)
    scores = rng.permutation(np.linspace(0.5, 0.99, m))  # distinct
    kps = rng.uniform(0, 1, (m, 4, 2))
    ious = np.stack([box_iou(b, boxes) for b in boxes])
    assert np.abs(ious - 0.3).min() > 1e-6  # no pair sits on the threshold
    got = weighted_nms(Candidates(scores, boxes, kps), 0.3)
    xywh = np.concatenate([boxes[:, :2], boxes[:, 2:] - boxes[:, :2]], axis=1)
    keep = np.asarray(cv2.dnn.NMSBoxes(xywh.tolist(), scores.tolist(), 0.0, 0.3)).reshape(-1)
    assert 5 <= len(keep) < m  # some merging, several groups
    np.testing.assert_array_equal(got.scores, scores[keep])
    # each kept box absorbed the not yet absorbed boxes overlapping it by more than 0.3
    absorbed = np.zeros(m, bool)
    for out, top in enumerate(keep):
        group = ~absorbed & (ious[top] > 0.3)
        group[top] = True
        absorbed |= group
        w = scores[group] / scores[group].sum()
        np.testing.assert_allclose(got.boxes[out], w @ boxes[group], atol=1e-12)
        np.testing.assert_allclose(got.keypoints[out], np.einsum("m,mpk->pk", w, kps[group]),
                                   atol=1e-12)
    assert absorbed.all()


# ------------------------------------------------------------------- the person detector


class _FakeSession:
    """An onnxruntime-like session returning fixed detector outputs; it records its input."""

    def __init__(self, logits: np.ndarray, reg: np.ndarray, reg_width: int | None = None):
        self.outputs = [logits[None].astype(np.float32), reg[None].astype(np.float32)]
        self.width = reg.shape[1] if reg_width is None else reg_width
        self.fed: dict[str, np.ndarray] = {}

    def get_inputs(self) -> list:
        return [SimpleNamespace(name="input_1", shape=[1, 3, SIZE, SIZE])]

    def get_outputs(self) -> list:
        return [SimpleNamespace(name="Identity_1", shape=[1, 2254, 1]),
                SimpleNamespace(name="Identity", shape=[1, 2254, self.width])]

    def run(self, names: object, feed: dict[str, np.ndarray]) -> list[np.ndarray]:
        self.fed = feed
        return self.outputs


def test_person_detector_decodes_merges_and_maps_to_image_pixels() -> None:
    spec = load_spec(None).person_detector
    assert spec is not None
    logits, reg = _raw_outputs()
    # a person at anchor (0.5, 0.5) (7x7 map, cell 3, 3): 56 x 56 px box, scale point 28 px up
    a, b = _anchor_index(2, 3, 3, 0), _anchor_index(2, 3, 3, 1)
    logits[a], reg[a] = math.log(3.0), [0, 0, 56, 56, 0, 0, 0, -28, 0, 0, 0, 0]  # p = 0.75
    # the same person again, box 11.2 px to the right, p = 0.5: merged into the first
    logits[b], reg[b] = 0.0, [11.2, 0, 56, 56, 0, 0, 0, -28, 0, 0, 0, 0]
    # a better-scored, small, separate detection on the 28x28 map (cell 2, 3)
    c = _anchor_index(0, 2, 3, 1)
    logits[c], reg[c] = math.log(9.0), [0, 0, 8, 8, 0, 0, 0, -4, 0, 0, 0, 0]  # p = 0.9
    session = _FakeSession(logits, reg)
    det = PersonDetector(spec, session)
    image = np.zeros((108, 192, 3), np.uint8)
    image[..., 0] = 255  # blue, BGR
    found = det(image)

    # input: letterboxed 192 x 108 -> 224 x 126 at top 49, RGB in [-1, 1], black border -1
    x = session.fed["input_1"]
    assert x.shape == (1, 3, SIZE, SIZE) and x.dtype == np.float32
    np.testing.assert_array_equal(x[0, 2, 49:175], 1.0)  # B inside the image
    np.testing.assert_array_equal(x[0, 0, 49:175], -1.0)  # R
    np.testing.assert_array_equal(x[0, :, :49], -1.0)
    np.testing.assert_array_equal(x[0, :, 175:], -1.0)

    assert [d.score for d in found] == pytest.approx([0.9, 0.75])
    # image px = (normalised * 224 - pad) / (7 / 6) - 0.5: anchor (0.5, 0.5) -> (95.5, 53.5),
    # 56 input px -> 48 image px; the merged box is shifted by 9.6 * 0.5 / 1.25 = 3.84 px
    person = found[1]
    np.testing.assert_allclose(person.box, [71.5 + 3.84, 29.5, 119.5 + 3.84, 77.5], atol=1e-4)
    np.testing.assert_allclose(person.keypoints[:2], [[95.5, 53.5], [95.5, 29.5]], atol=1e-4)
    # the region: the upright ROI of keypoints 0 (C) and 1 (S), side 2 * 24 * 1.25 = 60 px
    np.testing.assert_allclose(person.region, [65.5, 23.5, 125.5, 83.5], atol=1e-4)
    roi = det.roi(person)
    assert (roi.cx, roi.cy, roi.size, roi.theta) == pytest.approx((95.5, 53.5, 60.0, 0.0),
                                                                  abs=1e-4)
    # the small one: anchor (2.5 / 28, 3.5 / 28), an 8 x 8 px box -> 48 / 7 image px
    small = found[0]
    cx, cy = 2.5 / 28 * SIZE / (7 / 6) - 0.5, (3.5 / 28 * SIZE - 49) / (7 / 6) - 0.5
    np.testing.assert_allclose(small.box, [cx - 24 / 7, cy - 24 / 7, cx + 24 / 7, cy + 24 / 7],
                               atol=1e-4)
    assert select_person(found) is person  # the largest extent


def test_person_detector_rejects_bad_models_and_images() -> None:
    spec = load_spec(None).person_detector
    assert spec is not None
    logits, reg = _raw_outputs()
    want = (r"expected outputs \(N, A, 1\) scores and \(N, A, 12\) regressors, "
            r"got .*Identity \[1, 2254, 10\]")
    with pytest.raises(ConfigError, match=want):
        PersonDetector(spec, _FakeSession(logits, reg, reg_width=10))
    det = PersonDetector(spec, _FakeSession(logits, reg))
    with pytest.raises(ShapeError, match=r"image must have shape \(H, W, 3\)"):
        det(np.zeros((108, 192), np.uint8))
    assert det(np.zeros((108, 192, 3), np.uint8)) == []


# ------------------------------------------------------------------- letterbox, selection


def test_letterbox_round_trip() -> None:
    img = np.zeros((108, 192, 3), np.uint8)
    img[54, 96] = 255
    sq, lb = letterbox(img, 224)
    assert isinstance(lb, Letterbox)
    assert sq.shape == (224, 224, 3) and lb.left == 0 and lb.top == 49
    assert sq[:49].max() == 0 and sq[175:].max() == 0 and sq[49:175].max() > 0
    # centre of input pixel (i, j) is at normalised ((j + 0.5) / 224, (i + 0.5) / 224)
    pts = lb.to_image(np.array([[0.5 / 224, 49.5 / 224], [223.5 / 224, 174.5 / 224]]))
    s = 224 / 192
    np.testing.assert_allclose(pts, [[0.5 / s - 0.5, 0.5 / s - 0.5],
                                     [223.5 / s - 0.5, 125.5 / s - 0.5]])


def test_select_person() -> None:
    small = Detection(0.9, (0.0, 0.0, 10.0, 10.0), np.zeros((4, 2)))
    big = Detection(0.6, (20.0, 0.0, 60.0, 50.0), np.zeros((4, 2)))
    assert select_person([small, big]) is big
    assert select_person([small, big], (5.0, 5.0)) is small
    assert select_person([small, big], (15.0, 3.0)) is small  # nearest centre when outside
    assert select_person([]) is None
