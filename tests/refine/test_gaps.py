"""Outline vertices facing a narrow gap of the model's own silhouette (torchcap.refine.gaps)."""

from __future__ import annotations

import math

import pytest
import torch
import trimesh

from torchcap.camera import Camera
from torchcap.errors import ShapeError
from torchcap.refine import Contours, Outline, match_outline, model_outline, outline_mesh
from torchcap.refine.gaps import drop_matches, narrow_gaps


def _outline(pixels: torch.Tensor, normals: torch.Tensor,
             valid: torch.Tensor | None = None) -> Outline:
    b, m = pixels.shape[:2]
    if valid is None:
        valid = torch.ones(b, m, dtype=torch.bool)
    return Outline(torch.zeros(b, m, dtype=torch.long), pixels, normals, valid,
                   torch.ones(b, dtype=torch.bool))


def _two_blocks(gap: float, n: int = 40) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The outline of two 20x40 px rectangles side by side, ``gap`` px apart.

    Returns pixels and normals ``(1, 6 n, 2)`` (``n`` even) and which vertices lie
    on the two inner edges (those facing the gap), ``(1, 6 n)``.
    """
    pts, nrm, inner = [], [], []
    for x0 in (0.0, 20.0 + gap):
        x1 = x0 + 20.0
        ys = torch.linspace(1.0, 39.0, n, dtype=torch.float64)
        xs = torch.linspace(1.0, 19.0, n // 2, dtype=torch.float64) + x0
        for xe, nx, facing in ((x0, -1.0, x0 > 0), (x1, 1.0, x0 == 0)):
            pts.append(torch.stack([torch.full_like(ys, xe), ys], -1))
            nrm.append(torch.tensor([nx, 0.0], dtype=torch.float64).expand(n, 2))
            inner.append(torch.full((n,), bool(facing)))
        for ye, ny in ((0.0, -1.0), (40.0, 1.0)):
            pts.append(torch.stack([xs, torch.full_like(xs, ye)], -1))
            nrm.append(torch.tensor([0.0, ny], dtype=torch.float64).expand(n // 2, 2))
            inner.append(torch.zeros(n // 2, dtype=torch.bool))
    return torch.cat(pts)[None], torch.cat(nrm)[None], torch.cat(inner)[None]


def test_the_facing_edges_of_a_narrow_gap_are_found_and_nothing_else() -> None:
    p, n, inner = _two_blocks(gap=6.0)
    found = narrow_gaps(_outline(p, n), 10.0)
    assert torch.equal(found, inner)
    # a gap wider than the limit is a gap the silhouette keeps
    assert not bool(narrow_gaps(_outline(p, n), 5.0).any())
    assert not bool(narrow_gaps(_outline(p, n), 0.0).any())
    p, n, _ = _two_blocks(gap=14.0)
    assert not bool(narrow_gaps(_outline(p, n), 10.0).any())


def test_a_convex_outline_has_no_gap() -> None:
    a = torch.linspace(0, 2 * math.pi, 301, dtype=torch.float64)[:-1]
    d = torch.stack([a.cos(), a.sin()], -1)
    # a circle of radius 4 px: its far side is 8 px ahead, but it faces the same way
    for radius in (4.0, 30.0):
        assert not bool(narrow_gaps(_outline((d * radius + 50.0)[None], d[None]), 10.0).any())


def test_frames_are_kept_apart_padding_is_never_found_and_limits_are_per_frame() -> None:
    p, n, inner = _two_blocks(gap=6.0)
    m = p.shape[1]
    # frame 1 holds only the left block: its inner edge faces nothing in frame 1
    left = torch.arange(m) < m // 2
    valid = torch.stack([torch.ones(m, dtype=torch.bool), left])
    out = _outline(p.expand(2, m, 2).clone(), n.expand(2, m, 2).clone(), valid)
    found = narrow_gaps(out, torch.tensor([10.0, 10.0]))
    assert torch.equal(found[0], inner[0])
    assert not bool(found[1].any())
    full = _outline(p.expand(2, m, 2).clone(), n.expand(2, m, 2).clone())
    per_frame = narrow_gaps(full, torch.tensor([10.0, 4.0]))
    assert torch.equal(per_frame[0], inner[0]) and not bool(per_frame[1].any())


def test_the_gap_between_two_rendered_spheres_is_found_on_the_model_outline() -> None:
    cam = Camera.from_fov(320, 240, 50.0)
    meshes = []
    for x in (-0.32, 0.32):  # radius 0.3: a 0.04 m gap at 3 m, about 4.6 px
        s = trimesh.creation.icosphere(subdivisions=4, radius=0.3)
        meshes.append((torch.tensor(s.vertices) + torch.tensor([x, 0.0, 3.0]),
                       torch.tensor(s.faces) + sum(len(v) for v, _ in meshes)))
    v = torch.cat([a for a, _ in meshes]).double()
    f = torch.cat([b for _, b in meshes]).long()
    o = model_outline(v[None], outline_mesh(v, f), cam, scale=1.0)
    found = narrow_gaps(o, 12.0)[0][o.valid[0]]
    px = o.pixels[0][o.valid[0]]
    assert int(found.sum()) >= 4
    centre = float(cam.K[0, 2])
    # every vertex found faces the gap: near the image centre, level with the spheres' middles
    assert float((px[found, 0] - centre).abs().max()) < 8.0
    assert float((px[found, 1] - float(cam.K[1, 2])).abs().max()) < 30.0


def test_drop_matches_unmatches_the_vertices_it_is_given() -> None:
    p, n, inner = _two_blocks(gap=6.0)
    contours = Contours(p, n, torch.ones(p.shape[:2], dtype=torch.bool))
    matches = match_outline(_outline(p, n), contours, max_distance_px=5.0)
    assert bool(matches.matched.all())
    kept = drop_matches(matches, inner)
    assert torch.equal(kept.matched, ~inner[0][None])
    assert bool(torch.isinf(kept.distance[inner]).all())
    assert torch.equal(kept.targets, matches.targets)
    torch.testing.assert_close(kept.distance[~inner], matches.distance[~inner])
    assert torch.equal(kept.counts, matches.counts - int(inner.sum()))


def test_bad_inputs() -> None:
    p, n, inner = _two_blocks(gap=6.0)
    out = _outline(p, n)
    with pytest.raises(ShapeError, match=">= 0"):
        narrow_gaps(out, -1.0)
    with pytest.raises(ShapeError, match=">= 0"):
        narrow_gaps(out, float("nan"))
    with pytest.raises(ShapeError, match="shape"):
        narrow_gaps(out, torch.tensor([1.0, 2.0]))
    matches = match_outline(out, Contours(p, n, torch.ones(p.shape[:2], dtype=torch.bool)),
                            max_distance_px=5.0)
    with pytest.raises(ShapeError, match="shape"):
        drop_matches(matches, inner[0])
