"""reference_scale: image pixels to reference pixels (torchcap.camera.scale)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from torchcap.camera.camera import Camera
from torchcap.camera.scale import (
    DEPTH_WINDOW,
    REFERENCE_PX_PER_M,
    reference_scale,
    rolling_median,
)
from torchcap.errors import ShapeError


def test_a_view_finer_than_the_reference_is_scaled_to_it() -> None:
    cam = Camera(1600.0, 1600.0, 959.5, 539.5, 1920, 1080)  # 400 px/m at 4 m, 800 at 2 m
    s = reference_scale(cam, torch.tensor([4.0, 2.0, 16.0]))
    assert s.dtype == torch.float64 and REFERENCE_PX_PER_M == 200.0
    torch.testing.assert_close(s, torch.tensor([200 / 400, 200 / 800, 1.0], dtype=torch.float64))
    torch.testing.assert_close(reference_scale(cam, torch.tensor([4.0]), 300.0),
                               torch.tensor([0.75], dtype=torch.float64))
    # an actor seen at exactly REFERENCE_PX_PER_M keeps its pixels
    z = 1600.0 / REFERENCE_PX_PER_M
    assert float(reference_scale(cam, torch.tensor([z]))) == pytest.approx(1.0)


def test_the_focal_length_is_the_mean_of_fx_and_fy() -> None:
    cam = Camera(1200.0, 2000.0, 100.0, 100.0, 200, 200)
    torch.testing.assert_close(reference_scale(cam, torch.tensor([4.0])),
                               torch.tensor([200.0 * 4.0 / 1600.0], dtype=torch.float64))


def test_scaled_residuals_do_not_depend_on_the_resolution() -> None:
    """The same point, the same offset in metres: the same weighted residual at 2x and 4x."""
    point = torch.tensor([[0.3, -0.2, 5.0]], dtype=torch.float64)
    moved = point + torch.tensor([[0.01, 0.02, 0.0]], dtype=torch.float64)
    got = []
    for k in (2, 4, 8):
        cam = Camera.from_fov(854 * k, 480 * k, 55.0)
        r = (cam.project(moved) - cam.project(point)).double()
        got.append(r * reference_scale(cam, point[:, 2])[:, None])
    torch.testing.assert_close(got[0], got[1])
    torch.testing.assert_close(got[0], got[2])


def test_off_and_bad_depths() -> None:
    cam = Camera.from_fov(1708, 960, 55.0)
    assert bool((reference_scale(cam, torch.tensor([3.0, 5.0]), 0.0) == 1.0).all())
    s = reference_scale(cam, torch.tensor([4.0, math.nan, -1.0, 0.0, math.inf, 6.0]))
    assert bool(torch.isfinite(s).all()) and float(s[1]) == float(s[2]) == float(s[0])
    assert float(s[5]) > float(s[0])
    # no usable depth at all: a factor of 1, the video's own pixels
    assert bool((reference_scale(cam, torch.tensor([math.nan, -2.0])) == 1.0).all())


@pytest.mark.parametrize(("depth", "px", "message"), [
    (torch.ones(2, 3), 200.0, r"depth must have shape \(N,\), got \(2, 3\)"),
    (torch.ones(3), -1.0, "px_per_m must be a finite number >= 0"),
    (torch.ones(3), math.nan, "px_per_m must be a finite number >= 0"),
])
def test_bad_input(depth: torch.Tensor, px: float, message: str) -> None:
    with pytest.raises(ShapeError, match=message):
        reference_scale(Camera.from_fov(64, 48, 55.0), depth, px)


def _lower_median_windows(z: np.ndarray, window: int) -> np.ndarray:
    """Reference: the lower middle of the finite, positive values of each centred window."""
    h, out = window // 2, z.copy()
    for i in range(len(z)):
        part = z[max(0, i - h):i + h + 1]
        part = np.sort(part[np.isfinite(part) & (part > 0)])
        if len(part):
            out[i] = part[(len(part) - 1) // 2]
    return out


@pytest.mark.parametrize("window", [1, 3, 7, DEPTH_WINDOW])
def test_the_rolling_median_matches_a_sorted_reference(window: int) -> None:
    rng = np.random.default_rng(3)
    z = 4.0 + rng.normal(0.0, 0.2, size=40)
    z[[5, 17]] = [math.nan, -1.0]
    got = rolling_median(torch.from_numpy(z), window)
    assert got.dtype == torch.float64
    np.testing.assert_allclose(got.numpy(), _lower_median_windows(z, window), equal_nan=True)
    if window == 1:  # each frame alone: itself, non-finite frames kept for reference_scale
        np.testing.assert_array_equal(got.numpy(), z)
    assert rolling_median(torch.zeros(0, dtype=torch.float64), window).shape == (0,)
    short = torch.tensor([4.0, math.nan, 6.0, 5.0], dtype=torch.float64)  # shorter than a window
    np.testing.assert_allclose(rolling_median(short, window).numpy(),
                               _lower_median_windows(short.numpy(), window), equal_nan=True)


def test_the_rolling_median_ignores_one_frame_and_follows_a_walk() -> None:
    walk = torch.linspace(6.0, 3.0, 60, dtype=torch.float64)  # towards the camera
    noisy = walk.clone()
    noisy[30] = 2.0  # one frame that starts much nearer
    got = rolling_median(noisy)
    torch.testing.assert_close(got[30], walk[30], atol=0.06, rtol=0.0)
    assert float((got[7:-7] - walk[7:-7]).abs().max()) < 0.06
    cam = Camera.from_fov(1708, 960, 55.0)
    s = reference_scale(cam, got)
    assert float(s[30]) == pytest.approx(float(reference_scale(cam, walk[30:31])), rel=0.02)


@pytest.mark.parametrize(("depth", "window", "message"), [
    (torch.ones(2, 3), 3, r"depth must have shape \(N,\), got \(2, 3\)"),
    (torch.ones(3), 4, "window must be a positive odd number of frames, got 4"),
    (torch.ones(3), 0, "window must be a positive odd number of frames, got 0"),
    (torch.ones(3), True, "window must be a positive odd number of frames, got True"),
])
def test_rolling_median_bad_input(depth: torch.Tensor, window: int, message: str) -> None:
    with pytest.raises(ShapeError, match=message):
        rolling_median(depth, window)
