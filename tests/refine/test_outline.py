"""The posed template's outline vertices, batched (torchcap.refine.outline)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import trimesh

from torchcap.camera import Camera
from torchcap.errors import ShapeError
from torchcap.refine import match_outline, model_outline, outline_mesh
from torchcap.refine.contour import silhouette_contours
from torchcap.refine.outline import EDGE_ANGLE_DEG, EDGE_BAND_PX
from torchcap.render.model import ModelRenderer
from torchcap.render.silhouette import boundary_vertices
from torchcap.rig.template import Template


def _sphere(distance: float = 3.0, radius: float = 0.5) -> tuple[torch.Tensor, torch.Tensor]:
    s = trimesh.creation.icosphere(subdivisions=4, radius=radius)
    v = torch.tensor(s.vertices, dtype=torch.float64) + torch.tensor([0.0, 0.0, distance],
                                                                     dtype=torch.float64)
    return v, torch.tensor(s.faces, dtype=torch.long)


def test_sphere_outline_is_its_rim() -> None:
    v, f = _sphere()
    cam = Camera.from_fov(160, 120, 60.0)
    o = model_outline(v[None], outline_mesh(v, f), cam, scale=0.5)
    assert bool(o.covered[0]) and int(o.counts[0]) > 30
    idx = o.indices[0][o.valid[0]]
    pts = v[idx] - torch.tensor([0.0, 0.0, 3.0], dtype=torch.float64)
    ray = v[idx] / v[idx].norm(dim=-1, keepdim=True)
    normal = pts / pts.norm(dim=-1, keepdim=True)
    assert float((normal * ray).sum(-1).abs().max()) < 0.2  # grazing the view rays
    fx = float(cam.K[0, 0])
    expected = fx * 0.5 / math.sqrt(3.0**2 - 0.5**2)  # the rim's projected radius
    centre = cam.project(torch.tensor([0.0, 0.0, 3.0], dtype=torch.float64))
    px = o.pixels[0][o.valid[0]]
    r = (px - centre).norm(dim=-1)
    assert float((r - expected).abs().max()) < 1.5
    radial = (px - centre) / r[:, None]
    assert float((radial * o.normals[0][o.valid[0]]).sum(-1).min()) > 0.9


def test_batched_equals_one_frame_at_a_time() -> None:
    t = Template.default()
    cam = Camera.from_fov(200, 150, 55.0)
    params = torch.zeros(2, 33)
    params[:, 2] = 4.0
    params[1, 3:6] = torch.tensor([0.2, 0.6, 0.1])
    params[1, 10] = 0.5
    verts = t.pose(params)
    mesh = outline_mesh(t.vertices, t.faces)
    both = model_outline(verts, mesh, cam)
    for b in range(2):
        one = model_outline(verts[b : b + 1], mesh, cam)
        got = set(both.indices[b][both.valid[b]].tolist())
        assert got == set(one.indices[0][one.valid[0]].tolist())


def test_agrees_with_the_full_resolution_boundary() -> None:
    t = Template.default()
    cam = Camera.from_fov(320, 240, 55.0)
    params = torch.zeros(1, 33)
    params[0, 2] = 3.5
    verts = t.pose(params)
    mesh = outline_mesh(t.vertices, t.faces)  # the coverage of a decimated copy
    ref = set(boundary_vertices(verts[0], t.faces, cam).indices.tolist())
    # at full resolution: the same vertices (a few more within the coarser radius test)
    o = model_outline(verts, mesh, cam, scale=1.0)
    ours = set(o.indices[0][o.valid[0]].tolist())
    assert len(ours & ref) / len(ref) > 0.97 and len(ours & ref) / len(ours) > 0.85
    # at half resolution the choice is coarser, the vertices still on the outline
    o = model_outline(verts, mesh, cam, scale=0.5)
    ours = set(o.indices[0][o.valid[0]].tolist())
    assert len(ours & ref) / len(ref) > 0.75 and len(ours & ref) / len(ours) > 0.7


def test_thinning_keeps_a_subset() -> None:
    t = Template.default()
    cam = Camera.from_fov(320, 240, 55.0)
    params = torch.zeros(1, 33)
    params[0, 2] = 3.5
    verts = t.pose(params)
    mesh = outline_mesh(t.vertices, t.faces)
    every = model_outline(verts, mesh, cam)
    few = model_outline(verts, mesh, cam, max_vertices=50)
    assert 25 <= int(few.counts[0]) <= 50 < int(every.counts[0])
    assert set(few.indices[0][few.valid[0]].tolist()) <= set(every.indices[0].tolist())


def _poses(t: Template) -> torch.Tensor:
    p = torch.zeros(3, 33)
    p[:, 2] = 3.5
    p[1, 3:6] = torch.tensor([0.1, 0.7, 0.0])  # turned
    p[2, 4] = 1.5  # side on
    p[:, 6 + 14] = -0.6  # an arm out
    return t.skeleton.clamp(p)


def _signed(outline, contours) -> torch.Tensor:  # type: ignore[no-untyped-def]
    m = match_outline(outline, contours, max_distance_px=20.0, method="kdtree")
    return ((outline.pixels.double() - m.targets) * m.normals).sum(-1)[m.matched]


def test_own_edge_offsets_put_the_matches_on_the_models_silhouette() -> None:
    # matched to the template's own rendered silhouettes, vertices as projected sit inside
    # them on average (measured -0.31 px); with their offsets the matches are unbiased
    t = Template.default()
    cam = Camera.from_fov(640, 480, 55.0)
    p = _poses(t)
    r = ModelRenderer(t, cam, p.double(), normals=False)
    contours = silhouette_contours(np.stack([r.view(i).mask() for i in range(3)]))
    mesh, verts = outline_mesh(t.vertices, t.faces), t.pose(p)
    plain = model_outline(verts, mesh, cam, scale=0.35, max_vertices=300, edge_px=0.0)
    own = model_outline(verts, mesh, cam, scale=0.35, max_vertices=300, edge_px=4.0)
    assert plain.offsets is None and own.offsets is not None
    e_plain, e_own = _signed(plain, contours), _signed(own, contours)
    assert float(e_plain.mean()) < -0.2
    assert abs(float(e_own.mean())) < 0.1
    assert float(e_own.abs().mean()) < float(e_plain.abs().mean()) - 0.1
    off = own.offsets[own.valid]
    assert float(off.max()) <= 0.0 and float(off.min()) >= -4.0 and float(off.min()) < -1.0
    assert bool((own.offsets[~own.valid] == 0).all())
    for b in range(3):  # the same thinning, less the vertices far from the coverage's edge
        kept = set(own.indices[b][own.valid[b]].tolist())
        assert kept <= set(plain.indices[b][plain.valid[b]].tolist())
        assert len(kept) > 0.8 * int(plain.counts[b])


def test_own_edge_offsets_agree_with_brute_force() -> None:
    t = Template.default()
    cam = Camera.from_fov(320, 240, 55.0)
    mesh, verts = outline_mesh(t.vertices, t.faces), t.pose(_poses(t))
    every = model_outline(verts, mesh, cam, scale=0.35, edge_px=0.0)  # before thinning
    own = model_outline(verts, mesh, cam, scale=0.35, max_vertices=80, edge_px=4.0)
    gate = math.cos(math.radians(EDGE_ANGLE_DEG))
    for b in range(3):
        ap, an = every.pixels[b][every.valid[b]].double(), every.normals[b][every.valid[b]].double()
        for k in torch.nonzero(own.valid[b])[:, 0].tolist():
            p, m = own.pixels[b, k].double(), own.normals[b, k].double()
            d = ap - p
            along = d @ m
            across = (d @ torch.stack([-m[1], m[0]])).abs()
            near = (d.norm(dim=-1) <= 4.0) & (across <= EDGE_BAND_PX) & (an @ m >= gate)
            want = -float(torch.where(near, along, torch.zeros_like(along)).max().clamp_min(0.0))
            assert abs(float(own.offsets[b, k]) - want) < 1e-5  # float32 pixels


def test_outside_or_behind_the_camera_has_no_outline() -> None:
    v, f = _sphere()
    cam = Camera.from_fov(160, 120, 60.0)
    mesh = outline_mesh(v, f)
    away = torch.stack([v + torch.tensor([50.0, 0.0, 0.0], dtype=torch.float64),
                        v - torch.tensor([0.0, 0.0, 6.0], dtype=torch.float64), v])
    o = model_outline(away, mesh, cam)
    assert o.counts.tolist()[:2] == [0, 0] and int(o.counts[2]) > 0
    assert o.covered.tolist() == [False, False, True]


def test_outline_mesh_decimates_over_the_same_vertices() -> None:
    t = Template.default()
    mesh = outline_mesh(t.vertices, t.faces, coverage_faces=3000)
    assert 2000 < mesh.coverage_faces.shape[0] <= 3100
    assert int(mesh.coverage_faces.max()) < t.num_vertices
    v, f = _sphere()
    small = outline_mesh(v, f, coverage_faces=100000)
    assert torch.equal(small.coverage_faces, f)
    assert mesh.vertex_faces.shape[0] == t.num_vertices


def test_bad_inputs() -> None:
    v, f = _sphere()
    mesh = outline_mesh(v, f)
    cam = Camera.from_fov(16, 12, 60.0)
    with pytest.raises(ShapeError, match="vertices must have shape"):
        model_outline(v, mesh, cam)
    with pytest.raises(ShapeError, match="scale"):
        model_outline(v[None], mesh, cam, scale=0.0)
    with pytest.raises(ShapeError, match="max_vertices"):
        model_outline(v[None], mesh, cam, max_vertices=0)
    for bad in (-1.0, float("nan")):
        with pytest.raises(ShapeError, match="edge_px must be >= 0"):
            model_outline(v[None], mesh, cam, edge_px=bad)
    with pytest.raises(ShapeError, match="faces must have shape"):
        outline_mesh(v, f[:, :2])
    with pytest.raises(ShapeError, match="vertices must have shape"):
        outline_mesh(v[:10], f)
