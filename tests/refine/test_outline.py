"""The posed template's outline vertices, batched (torchcap.refine.outline)."""

from __future__ import annotations

import math

import pytest
import torch
import trimesh

from torchcap.camera import Camera
from torchcap.errors import ShapeError
from torchcap.refine import model_outline, outline_mesh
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
    with pytest.raises(ShapeError, match="faces must have shape"):
        outline_mesh(v, f[:, :2])
    with pytest.raises(ShapeError, match="vertices must have shape"):
        outline_mesh(v[:10], f)
