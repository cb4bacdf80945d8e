"""reference_scale: image pixels to reference pixels (torchcap.camera.scale)."""

from __future__ import annotations

import math

import pytest
import torch

from torchcap.camera.camera import Camera
from torchcap.camera.scale import REFERENCE_PX_PER_M, reference_scale
from torchcap.errors import ShapeError


def test_a_view_finer_than_the_reference_is_scaled_to_it() -> None:
    cam = Camera(1600.0, 1600.0, 959.5, 539.5, 1920, 1080)  # 400 px/m at 4 m, 800 at 2 m
    s = reference_scale(cam, torch.tensor([4.0, 2.0, 16.0]))
    assert s.dtype == torch.float64 and REFERENCE_PX_PER_M == 270.0
    torch.testing.assert_close(s, torch.tensor([270 / 400, 270 / 800, 1.0], dtype=torch.float64))
    torch.testing.assert_close(reference_scale(cam, torch.tensor([4.0]), 200.0),
                               torch.tensor([0.5], dtype=torch.float64))
    # an actor seen at exactly REFERENCE_PX_PER_M keeps its pixels
    z = 1600.0 / REFERENCE_PX_PER_M
    assert float(reference_scale(cam, torch.tensor([z]))) == pytest.approx(1.0)


def test_the_focal_length_is_the_mean_of_fx_and_fy() -> None:
    cam = Camera(1200.0, 2000.0, 100.0, 100.0, 200, 200)
    torch.testing.assert_close(reference_scale(cam, torch.tensor([4.0])),
                               torch.tensor([270.0 * 4.0 / 1600.0], dtype=torch.float64))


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
