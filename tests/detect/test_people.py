"""Turned searches: exact pixel maps (against cv2.rotate), merging, and mapping detections back."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from torchcap.detect.people import (
    TURNS,
    describe,
    find_people,
    merge_people,
    turn_image,
    turn_points,
    unturn_points,
)
from torchcap.detect.person import Detection
from torchcap.detect.roi import roi_from_points
from torchcap.errors import ConfigError


@pytest.mark.parametrize("turn", TURNS)
def test_turn_points_match_cv2_rotate(turn):
    rng = np.random.default_rng(turn)
    w, h = 37, 23
    img = np.zeros((h, w, 3), np.uint8)
    pts = np.stack([rng.integers(0, w, 6), rng.integers(0, h, 6)], axis=1).astype(float)
    for k, (x, y) in enumerate(pts):
        img[int(y), int(x)] = (k + 1) * 30
    turned = turn_image(img, turn)
    mapped = turn_points(pts, turn, w, h)
    for k, (u, v) in enumerate(mapped):
        assert turned[int(v), int(u), 0] == (k + 1) * 30
    np.testing.assert_array_equal(unturn_points(mapped, turn, w, h), pts)
    assert turned.shape[:2] == ((h, w) if turn in (0, 180) else (w, h))


def test_bad_turn_is_rejected():
    with pytest.raises(ConfigError, match="not one of 0, 90, 180, 270"):
        turn_points(np.zeros((1, 2)), 45, 10, 10)
    with pytest.raises(ConfigError, match="turn"):
        turn_image(np.zeros((4, 4, 3), np.uint8), 30)


def _det(score, box, turn=0):
    x0, y0, x1, y1 = box
    kps = np.array([[(x0 + x1) / 2, y1], [(x0 + x1) / 2, y0], [(x0 + x1) / 2, y0 + 5.0],
                    [(x0 + x1) / 2, y0]], dtype=float)
    return Detection(score, box, kps, box, turn=turn)


def test_merge_keeps_the_upright_one_of_a_person_and_every_other_person():
    a_turned = _det(0.99, (10.0, 10.0, 50.0, 90.0), turn=180)
    a_upright = _det(0.80, (12.0, 11.0, 51.0, 88.0))
    b = _det(0.90, (200.0, 10.0, 240.0, 90.0), turn=90)
    kept = merge_people([a_turned, b, a_upright])
    assert kept == [a_upright, b]
    assert "turned 90 deg" in describe(kept) and describe([]) == "nobody"


class _UprightOnly:
    """A fake person detector that finds a person only where a bright bar stands upright."""

    class spec:  # noqa: N801 - mimics PersonDetectorSpec's fields the ROI needs
        center, scale_point, roi_scale = 0, 1, 1.25

    def __init__(self):
        self.calls = 0

    def __call__(self, image):
        self.calls += 1
        ys, xs = np.nonzero(image[..., 0] > 128)
        if len(xs) == 0 or np.ptp(ys) <= np.ptp(xs):  # no bar, or lying: nobody
            return []
        x0, x1, y0, y1 = float(xs.min()), float(xs.max()), float(ys.min()), float(ys.max())
        kps = np.array([[(x0 + x1) / 2, (y0 + y1) / 2], [(x0 + x1) / 2, y0],
                        [(x0 + x1) / 2, y0 + 2], [(x0 + x1) / 2, y0]])
        return [Detection(0.9, (x0, y0, x1, y1), kps, self.roi_box(kps))]

    def roi_box(self, kps):
        return roi_from_points(kps[0], kps[1], 1.25).box()

    def roi(self, det, aspect=1.0):
        return roi_from_points(det.keypoints[0], det.keypoints[1], 1.25, aspect)


def test_find_people_maps_a_turned_detection_back():
    img = np.zeros((60, 100, 3), np.uint8)
    img[30:34, 20:70] = 255  # a lying bar: the upright detector finds nobody
    fake = _UprightOnly()
    assert find_people(fake, img, (0,)) == []
    found = find_people(fake, img, TURNS)
    assert fake.calls == 5 and len(found) == 1
    d = found[0]
    assert d.turn in (90, 270)
    x0, y0, x1, y1 = d.box
    assert (x0, y0, x1, y1) == (20.0, 30.0, 69.0, 33.0)
    # The ROI from the mapped keypoints is turned a quarter: the bar stands upright in the crop.
    roi = fake.roi(d)
    assert abs(abs(roi.theta) - np.pi / 2) < 1e-9
    assert abs(roi.cx - 44.5) < 1e-9 and abs(roi.cy - 31.5) < 1e-9


def test_turned_search_costs_one_detector_run_per_turn():
    img = np.zeros((40, 40, 3), np.uint8)
    img[5:35, 18:21] = 255
    fake = _UprightOnly()
    assert len(find_people(fake, img, (0,))) == 1 and fake.calls == 1
    assert cv2.countNonZero(img[..., 0]) > 0
