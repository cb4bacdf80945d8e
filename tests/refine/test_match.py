"""Outline-to-silhouette correspondences (torchcap.refine.match)."""

from __future__ import annotations

import math

import pytest
import torch

from torchcap.errors import ShapeError
from torchcap.refine import Contours, Outline, match_outline
from torchcap.refine.match import ContourIndex


def _outline(pixels: torch.Tensor, normals: torch.Tensor) -> Outline:
    b, m = pixels.shape[:2]
    return Outline(torch.zeros(b, m, dtype=torch.long), pixels, normals,
                   torch.ones(b, m, dtype=torch.bool), torch.ones(b, dtype=torch.bool))


def _circle(n: int, radius: float, b: int = 1, phase: float = 0.0) -> tuple[torch.Tensor, ...]:
    a = torch.linspace(0, 2 * math.pi, n + 1, dtype=torch.float64)[:-1] + phase
    d = torch.stack([a.cos(), a.sin()], -1)
    return (d * radius + 50.0).expand(b, n, 2).clone(), d.expand(b, n, 2).clone()


def test_kdtree_agrees_with_brute_force() -> None:
    g = torch.Generator().manual_seed(0)
    p, n = _circle(200, 30.0, b=3)
    p = p + torch.randn(p.shape, generator=g, dtype=torch.float64)
    q, qn = _circle(900, 32.0, b=3, phase=0.01)
    contours = Contours(q, qn, torch.ones(3, 900, dtype=torch.bool))
    brute = match_outline(_outline(p, n), contours, max_distance_px=10.0)
    tree = match_outline(_outline(p, n), contours, max_distance_px=10.0, method="kdtree")
    assert bool(brute.matched.all()) and bool(tree.matched.all())
    torch.testing.assert_close(tree.targets, brute.targets)
    torch.testing.assert_close(tree.distance, brute.distance)


def test_one_index_for_every_frame_and_round_never_mixes_frames() -> None:
    # frame 0: a full contour; frame 1: 3 points only (fewer than the tree's 8
    # candidates, the others would come from frame 0); frame 2: none at all
    p, n = _circle(40, 30.0, b=3)
    q, qn = _circle(300, 31.0, b=3, phase=0.003)  # no ties between two points
    valid = torch.zeros(3, 300, dtype=torch.bool)
    valid[0] = True
    valid[1, [0, 100, 200]] = True
    contours = Contours(q, qn, valid)
    index = ContourIndex(contours)
    brute = match_outline(_outline(p, n), contours, max_distance_px=100.0)
    for _ in range(2):  # an ICP round each: the index is reused
        tree = match_outline(_outline(p, n), contours, max_distance_px=100.0,
                             method="kdtree", index=index)
        torch.testing.assert_close(tree.targets[0], brute.targets[0])
        assert bool(tree.matched[0].all()) and not bool(tree.matched[2].any())
        on1 = tree.targets[1][tree.matched[1]]
        allowed = q[1, valid[1]]
        assert bool(((on1[:, None] - allowed[None]).abs().sum(-1) == 0).any(-1).all())
        torch.testing.assert_close(tree.matched, brute.matched)
    with pytest.raises(ShapeError, match="index has 3 frames"):
        match_outline(_outline(p[:1], n[:1]), Contours(q[:1], qn[:1], valid[:1]),
                      method="kdtree", index=index)
    empty = ContourIndex(Contours(q, qn, torch.zeros(3, 300, dtype=torch.bool)))
    m = match_outline(_outline(p, n), contours._replace(valid=torch.zeros_like(valid)),
                      method="kdtree", index=empty)
    assert not bool(m.matched.any())


def test_normal_gate_skips_a_nearer_point_facing_away() -> None:
    o = _outline(torch.tensor([[[0.0, 0.0]]], dtype=torch.float64),
                 torch.tensor([[[1.0, 0.0]]], dtype=torch.float64))
    c = Contours(torch.tensor([[[1.0, 0.0], [4.0, 0.0], [2.0, 0.0]]], dtype=torch.float64),
                 torch.tensor([[[-1.0, 0.0], [1.0, 0.0], [0.0, 1.0]]], dtype=torch.float64),
                 torch.ones(1, 3, dtype=torch.bool))
    for method in ("brute", "kdtree"):
        m = match_outline(o, c, normal_angle_deg=45.0, method=method)
        assert m.targets[0, 0].tolist() == [4.0, 0.0]
        wide = match_outline(o, c, normal_angle_deg=95.0, method=method)
        assert wide.targets[0, 0].tolist() == [2.0, 0.0]  # 90 degrees passes a 95 gate


def test_offsets_match_the_edge_point_and_move_the_target() -> None:
    # a vertex 2 px inside its model's edge: its edge point (2, 0) is matched, and the target
    # moves back by the offset, so the vertex's residual is the edge point's
    o = _outline(torch.tensor([[[0.0, 0.0]]], dtype=torch.float64),
                 torch.tensor([[[1.0, 0.0]]], dtype=torch.float64))
    o = o._replace(offsets=torch.tensor([[-2.0]], dtype=torch.float64))
    c = Contours(torch.tensor([[[-0.5, 0.0], [3.0, 0.0]]], dtype=torch.float64),
                 torch.tensor([[[1.0, 0.0], [1.0, 0.0]]], dtype=torch.float64),
                 torch.ones(1, 2, dtype=torch.bool))
    plain = match_outline(o._replace(offsets=None), c)
    assert plain.targets[0, 0].tolist() == [-0.5, 0.0]  # the vertex itself is nearer that one
    for method in ("brute", "kdtree"):
        m = match_outline(o, c, method=method)
        assert m.targets[0, 0].tolist() == [1.0, 0.0]
        assert float(m.distance[0, 0]) == 1.0  # from the edge point
        residual = float(((o.pixels - m.targets) * m.normals).sum(-1)[0, 0])
        assert residual == -1.0  # the edge point (2, 0) against the tangent at x = 3


def test_far_matches_are_rejected_per_frame() -> None:
    p, n = _circle(50, 30.0, b=2)
    q, qn = _circle(400, 38.0, b=2)
    c = Contours(q, qn, torch.ones(2, 400, dtype=torch.bool))
    m = match_outline(_outline(p, n), c, max_distance_px=torch.tensor([5.0, 10.0],
                                                                      dtype=torch.float64))
    assert not bool(m.matched[0].any()) and bool(m.matched[1].all())
    assert bool(torch.isinf(m.distance[0]).all())
    assert m.counts.tolist() == [0, 50]


def test_padding_is_never_matched() -> None:
    p, n = _circle(20, 30.0)
    q, qn = _circle(100, 31.0)
    valid = torch.zeros(1, 100, dtype=torch.bool)
    assert not bool(match_outline(_outline(p, n), Contours(q, qn, valid)).matched.any())
    o = _outline(p, n)._replace(valid=torch.zeros(1, 20, dtype=torch.bool))
    c = Contours(q, qn, torch.ones(1, 100, dtype=torch.bool))
    for method in ("brute", "kdtree"):
        assert not bool(match_outline(o, c, method=method).matched.any())


def test_bad_inputs() -> None:
    p, n = _circle(5, 3.0)
    o = _outline(p, n)
    c = Contours(*_circle(7, 3.0, b=2), torch.ones(2, 7, dtype=torch.bool))
    with pytest.raises(ShapeError, match="frames"):
        match_outline(o, c)
    c1 = Contours(*_circle(7, 3.0), torch.ones(1, 7, dtype=torch.bool))
    with pytest.raises(ShapeError, match="normal_angle_deg"):
        match_outline(o, c1, normal_angle_deg=181.0)
    with pytest.raises(ShapeError, match="max_distance_px must be positive"):
        match_outline(o, c1, max_distance_px=0.0)
    with pytest.raises(ShapeError, match="max_distance_px must be a number"):
        match_outline(o, c1, max_distance_px=torch.ones(3))
    with pytest.raises(ShapeError, match="method"):
        match_outline(o, c1, method="octree")
