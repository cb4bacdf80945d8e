"""The identity: torso histograms (cv2 cross-check), Bhattacharyya distances and the gates."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from torchcap.detect.identity import (
    HIST_BINS,
    Identity,
    IdentityOptions,
    appearance_distance,
    torso_histogram,
    torso_quad,
)
from torchcap.errors import ShapeError

QUAD = np.array([[4.0, 4.0], [35.0, 4.0], [35.0, 35.0], [4.0, 35.0]])


def _solid(bgr):
    img = np.zeros((40, 40, 3), np.uint8)
    img[:] = bgr
    return img


def test_histogram_of_a_solid_colour_is_one_bin():
    h = torso_histogram(_solid((0, 0, 200)), QUAD)
    assert h.shape == (int(np.prod(HIST_BINS)),) and h.dtype == np.float32
    assert abs(float(h.sum()) - 1.0) < 1e-6
    assert int(np.argmax(h)) == int(np.argmax(_raw(_solid((0, 0, 200)))))  # softened round it


def _raw(img):
    hsv = cv2.cvtColor(img[4:36, 4:36], cv2.COLOR_BGR2HSV)
    return cv2.calcHist([hsv], [0, 1, 2], None, list(HIST_BINS), [0, 180, 0, 256, 0, 256])


def test_distance_matches_opencv_and_orders_colours():
    rng = np.random.default_rng(0)
    img = rng.integers(0, 255, (40, 40, 3), dtype=np.uint8)
    a = torso_histogram(img, QUAD)
    b = torso_histogram(cv2.GaussianBlur(img, (5, 5), 2.0), QUAD)
    ref = cv2.compareHist(a, b, cv2.HISTCMP_BHATTACHARYYA)
    assert appearance_distance(a, b) == pytest.approx(ref, abs=1e-6)
    red, red2, blue = (torso_histogram(_solid(c), QUAD) for c in
                       ((0, 0, 200), (0, 0, 190), (200, 0, 0)))
    assert appearance_distance(red, red2) < 0.5 < 0.99 < appearance_distance(red, blue)


def test_torso_quad_needs_finite_landmarks_and_an_area():
    pts = np.array([[10.0, 10.0], [30.0, 10.0], [30.0, 40.0], [10.0, 40.0]])
    q = torso_quad(pts, [0, 1, 2, 3])
    assert q is not None and q.shape == (4, 2)
    assert torso_quad(pts, None) is None
    bad = pts.copy()
    bad[2] = np.nan
    assert torso_quad(bad, [0, 1, 2, 3]) is None
    assert torso_quad(np.zeros((4, 2)), [0, 1, 2, 3]) is None


def test_histogram_shape_errors():
    with pytest.raises(ShapeError, match=r"\(H, W, 3\)"):
        torso_histogram(np.zeros((4, 4), np.uint8), QUAD)
    with pytest.raises(ShapeError, match=r"\(4, 2\)"):
        torso_histogram(_solid((1, 2, 3)), QUAD[:3])


def _ident(**kw):
    red = torso_histogram(_solid((0, 0, 200)), QUAD)
    return Identity(red, (100.0, 100.0), 50.0, 10, IdentityOptions(**kw)), red


def test_gates_appearance_and_motion():
    ident, red = _ident(reacquire_after=15)
    blue = torso_histogram(_solid((200, 0, 0)), QUAD)
    assert ident.accepts(red, (110.0, 100.0), 11)  # looks like it, near
    assert not ident.accepts(blue, (110.0, 100.0), 11)  # near, other colours
    assert not ident.accepts(red, (400.0, 100.0), 11)  # far, too soon
    assert ident.accepts(red, (400.0, 100.0), 25)  # far, after reacquire_after frames
    assert not ident.accepts(blue, (400.0, 100.0), 40)  # fails both: never
    assert not ident.accepts(None, (100.0, 100.0), 11)  # no torso to compare
    assert ident.gate(10) == pytest.approx(25.0) and ident.gate(20) == pytest.approx(50.0)
    assert ident.unseen(4) == 6  # a subject chosen later is looked for before it


def test_prediction_and_slow_update():
    ident, red = _ident(appearance_rate=0.1)
    blue = torso_histogram(_solid((200, 0, 0)), QUAD)
    ident.update(None, (110.0, 100.0), 50.0, 11)
    np.testing.assert_allclose(ident.velocity, [10.0, 0.0])
    np.testing.assert_allclose(ident.predict(13), [110.0 + 10.0 * 1.5, 100.0])  # damped
    ident.update(blue, (120.0, 100.0), 50.0, 12)
    assert ident.distance(red) < ident.distance(blue)  # one frame moves the model by 10 %
    assert abs(float(ident.histogram.sum()) - 1.0) < 1e-6


def test_a_model_without_a_histogram_takes_the_first_one():
    ident = Identity(None, (0.0, 0.0), 10.0, 0)
    assert ident.looks_like(None) and ident.distance(None) == 0.0
    red = torso_histogram(_solid((0, 0, 200)), QUAD)
    ident.update(red, (1.0, 0.0), 10.0, 1)
    assert ident.distance(red) == pytest.approx(0.0, abs=1e-6)


def test_no_velocity_from_a_frame_before_the_model_or_after_a_gap():
    ident, red = _ident()
    ident.update(red, (80.0, 100.0), 50.0, 4)  # before the frame the subject was chosen at
    np.testing.assert_allclose(ident.velocity, [0.0, 0.0])
    ident.update(red, (90.0, 100.0), 50.0, 5)
    np.testing.assert_allclose(ident.velocity, [10.0, 0.0])
    ident.update(red, (200.0, 100.0), 50.0, 12)  # back after 7 frames: no velocity
    np.testing.assert_allclose(ident.velocity, [0.0, 0.0])
