"""The exports' world frame: the floor from the feet."""

from __future__ import annotations

import numpy as np
import pytest

from torchcap.errors import ShapeError
from torchcap.export.world import (
    MIN_FLOOR_FRAMES,
    UPRIGHT,
    apply,
    estimate_floor,
    lowest_points,
    upright,
)


def _tilted_feet(tilt_deg: float, height: float, n: int = 60, flight: int = 0,
                 seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame points on a floor ``height`` below the camera, tilted about camera x."""
    rng = np.random.default_rng(seed)
    a = np.radians(tilt_deg)
    # floor normal (pointing up) in the camera frame: -y turned about x
    up = np.array([0.0, -np.cos(a), np.sin(a)])
    e1 = np.array([1.0, 0.0, 0.0])
    e2 = -np.cross(e1, up)  # in the floor, away from the camera
    pts = (-height * up + rng.uniform(-1.0, 1.0, (n, 1)) * e1
           + rng.uniform(2.0, 5.0, (n, 1)) * e2)
    pts[:flight] += 0.2 * up  # frames in flight: above the floor
    return pts, up


def test_recovers_a_tilted_floor_and_ignores_frames_in_flight() -> None:
    pts, up = _tilted_feet(8.0, 1.4, flight=10)
    w = estimate_floor(pts)
    assert w.floor and w.frames_used == 50
    assert w.height == pytest.approx(1.4, abs=0.01)
    assert w.tilt_deg == pytest.approx(8.0, abs=0.5)
    np.testing.assert_allclose(w.rotation @ up, [0.0, 1.0, 0.0], atol=1e-2)
    on_floor = apply(w.matrix, pts[10:])
    np.testing.assert_allclose(on_floor[:, 1], 0.0, atol=0.01)
    cam = apply(w.matrix, np.zeros((1, 3)))[0]
    np.testing.assert_allclose(cam, [0.0, 1.4, 0.0], atol=0.01)  # camera above the origin
    np.testing.assert_allclose(w.rotation @ w.rotation.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(w.rotation) == pytest.approx(1.0)
    assert "floor at y = 0" in w.describe()


def test_points_along_a_line_fall_back_to_the_camera_horizon_across_it() -> None:
    # walking straight away from the camera: no spread in x, the ridge keeps roll at 0
    z = np.linspace(2.0, 6.0, 40)
    pts = np.stack([np.zeros_like(z), np.full_like(z, 1.2), z], 1)
    w = estimate_floor(pts)
    assert w.floor and w.tilt_deg == pytest.approx(0.0, abs=1e-6)
    np.testing.assert_allclose(w.rotation, UPRIGHT, atol=1e-9)


def test_no_floor_with_too_few_frames_or_a_steep_fit() -> None:
    pts, _ = _tilted_feet(0.0, 1.5, n=MIN_FLOOR_FRAMES - 1)
    few = estimate_floor(pts)
    assert not few.floor
    np.testing.assert_array_equal(few.matrix, upright().matrix)
    steep, _ = _tilted_feet(50.0, 1.5)
    w = estimate_floor(steep)
    assert not w.floor and w.height == 0.0
    np.testing.assert_array_equal(w.matrix[:3, :3], UPRIGHT)
    assert "no floor" in w.describe()


def test_lowest_points_pick_the_largest_camera_y() -> None:
    v = np.zeros((3, 4, 3))
    v[:, 2, 1] = [1.0, 2.0, 3.0]
    low = lowest_points(v, np.array([True, False, True]))
    np.testing.assert_array_equal(low[:, 1], [1.0, 3.0])


@pytest.mark.parametrize("bad", [np.zeros((5, 2)), np.full((20, 3), np.nan), np.zeros(3)])
def test_bad_feet_raise(bad: np.ndarray) -> None:
    with pytest.raises(ShapeError):
        estimate_floor(bad)


def test_bad_vertices_raise() -> None:
    with pytest.raises(ShapeError, match=r"\(N, V, 3\)"):
        lowest_points(np.zeros((4, 3)))
