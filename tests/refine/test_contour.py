"""Silhouette contour points and normals (torchcap.refine.contour)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from torchcap.errors import ShapeError
from torchcap.refine import silhouette_contours


def _disc(h: int = 60, w: int = 80, c: tuple[int, int] = (40, 30), r: int = 15) -> np.ndarray:
    m = np.zeros((h, w), np.uint8)
    cv2.circle(m, c, r, 1, -1)
    return m.astype(bool)


def test_disc_points_lie_on_the_edge_with_outward_normals() -> None:
    c = silhouette_contours(_disc()[None])
    p, n = c.points[0][c.valid[0]], c.normals[0][c.valid[0]]
    centre = torch.tensor([40.0, 30.0], dtype=torch.float64)
    radius = (p - centre).norm(dim=-1)
    # pixel centres of the boundary sit within a pixel of r; the edge half a pixel out
    assert float((radius - 15.5).abs().max()) < 1.0
    radial = (p - centre) / radius[:, None]
    assert float((radial * n).sum(-1).min()) > 0.8  # outward
    np.testing.assert_allclose(n.norm(dim=-1).numpy(), 1.0, atol=1e-12)


def test_hole_normals_point_into_the_hole() -> None:
    m = _disc(r=20)
    m[25:36, 35:46] = False  # a hole at the centre
    c = silhouette_contours(m[None])
    p, n = c.points[0][c.valid[0]], c.normals[0][c.valid[0]]
    centre = torch.tensor([40.0, 30.0], dtype=torch.float64)
    inner = (p - centre).norm(dim=-1) < 10
    assert int(inner.sum()) > 20
    towards = ((centre - p[inner]) * n[inner]).sum(-1)
    assert float((towards > 0).double().mean()) > 0.95


def test_points_at_the_border_are_dropped() -> None:
    m = np.zeros((40, 40), bool)
    m[10:30, 0:20] = True  # touches the left border
    c = silhouette_contours(m[None], border_px=2)
    p = c.points[0][c.valid[0]]
    assert float(p[:, 0].min()) >= 2.0 - 0.5  # edge points shifted by half a pixel at most
    every = silhouette_contours(m[None], border_px=0)
    assert int(every.counts[0]) > int(c.counts[0])


def test_empty_mask_and_padding() -> None:
    masks = np.zeros((2, 30, 30), bool)
    masks[1] = _disc(30, 30, (15, 15), 8)
    c = silhouette_contours(masks)
    assert int(c.counts[0]) == 0 and int(c.counts[1]) > 0
    assert c.points.shape == (2, int(c.counts[1]), 2)
    assert not bool(c.valid[0].any())


def test_specks_are_dropped() -> None:
    m = np.zeros((30, 30), bool)
    m[5, 5] = True
    assert int(silhouette_contours(m[None]).counts[0]) == 0


@pytest.mark.parametrize("bad", [np.zeros((5, 5), bool), np.zeros((1, 0, 4), bool)])
def test_bad_shapes(bad: np.ndarray) -> None:
    with pytest.raises(ShapeError, match="masks must have shape"):
        silhouette_contours(bad)


def test_bad_options() -> None:
    with pytest.raises(ShapeError, match="border_px"):
        silhouette_contours(np.zeros((1, 4, 4), bool), border_px=-1)
