"""Rasteriser tests: cross-checked against trimesh ray casting."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import trimesh
from trimesh.ray.ray_triangle import ray_triangle_id

from torchcap.camera import Camera
from torchcap.errors import ShapeError
from torchcap.render.rasterize import Fragments, rasterize

SIZE = 64
FOV_DEG = 60.0
AGREEMENT = 0.995  # fraction of pixels where face index must match trimesh
DEPTH_TOL = 1e-4  # metres
EDGE_BARY = 0.05  # disagreements must lie this close (in barycentric units) to an edge


def _camera() -> Camera:
    return Camera.from_fov(SIZE, SIZE, FOV_DEG)


def _rotation(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return q * np.sign(np.linalg.det(q))


def _icosphere() -> trimesh.Trimesh:
    m = trimesh.creation.icosphere(subdivisions=2, radius=0.8)
    m.apply_translation([0.1, -0.05, 2.5])
    return m


def _box() -> trimesh.Trimesh:
    m = trimesh.creation.box(extents=[1.4, 1.1, 0.8])
    m.vertices = m.vertices @ _rotation(1).T
    m.apply_translation([0.0, 0.1, 2.2])
    return m


def _two_boxes() -> trimesh.Trimesh:
    a = trimesh.creation.box(extents=[1.0, 1.0, 1.0])
    a.vertices = a.vertices @ _rotation(2).T
    a.apply_translation([-0.2, 0.0, 2.4])
    b = trimesh.creation.box(extents=[0.9, 0.5, 1.2])
    b.vertices = b.vertices @ _rotation(3).T
    b.apply_translation([0.3, 0.2, 2.2])  # interpenetrates box a
    return trimesh.util.concatenate([a, b])


def _rays(cam: Camera) -> tuple[np.ndarray, np.ndarray]:
    k = cam.K.double().numpy()
    vv, uu = np.meshgrid(np.arange(cam.height), np.arange(cam.width), indexing="ij")
    d = np.stack([(uu - k[0, 2]) / k[0, 0], (vv - k[1, 2]) / k[1, 1], np.ones_like(uu, float)], -1)
    return np.zeros((d.size // 3, 3)), d.reshape(-1, 3)


class _BruteForceTree:
    """Stands in for the optional rtree index trimesh uses for its broad phase."""

    def __init__(self, triangles: np.ndarray) -> None:
        self._lo, self._hi = triangles.min(1), triangles.max(1)
        self.bounds = np.concatenate([self._lo.min(0), self._hi.max(0)])

    def intersection(self, box: np.ndarray) -> np.ndarray:
        lo, hi = box[:3], box[3:]
        return np.nonzero(((self._lo <= hi) & (self._hi >= lo)).all(1))[0]


def _trimesh_reference(mesh: trimesh.Trimesh, cam: Camera) -> tuple[np.ndarray, np.ndarray]:
    """Face index and depth per pixel from trimesh's (numpy) ray-triangle intersection."""
    origins, dirs = _rays(cam)
    triangles = np.asarray(mesh.triangles)
    tri_idx, ray_idx, locs = ray_triangle_id(triangles, origins, dirs,
                                             tree=_BruteForceTree(triangles), multiple_hits=False)
    face = np.full(origins.shape[0], -1)
    depth = np.full(origins.shape[0], np.inf)
    face[ray_idx] = tri_idx
    depth[ray_idx] = locs[:, 2]
    return face.reshape(cam.height, cam.width), depth.reshape(cam.height, cam.width)


def _rasterize_mesh(mesh: trimesh.Trimesh, cam: Camera, **kw: object) -> Fragments:
    return rasterize(torch.tensor(mesh.vertices), torch.tensor(mesh.faces), cam, **kw)  # type: ignore[arg-type]


@pytest.mark.parametrize("scene", [_icosphere, _box, _two_boxes],
                         ids=["sphere", "box", "two_boxes"])
def test_matches_trimesh_ray_casting(scene):
    mesh, cam = scene(), _camera()
    frags = _rasterize_mesh(mesh, cam)
    ref_face, ref_depth = _trimesh_reference(mesh, cam)
    face = frags.face_index.numpy()
    agree = face == ref_face
    assert agree.mean() >= AGREEMENT
    assert (ref_face >= 0).sum() > SIZE * SIZE // 10  # the scene really covers the image
    # Where both hit, the visible surface has the same depth (even at a shared edge).
    both = (face >= 0) & (ref_face >= 0)
    np.testing.assert_allclose(frags.depth.numpy()[both], ref_depth[both], atol=DEPTH_TOL)
    # Any disagreement is at an edge of our face or at a silhouette.
    bad = ~agree & (face >= 0)
    if bad.any():
        assert frags.bary.numpy()[bad].min(-1).max() < EDGE_BARY
    assert not np.isfinite(frags.depth.numpy()[face < 0]).any()


def test_barycentrics_are_perspective_correct():
    mesh, cam = _icosphere(), _camera()
    frags = _rasterize_mesh(mesh, cam)
    m = frags.mask
    verts = torch.tensor(mesh.vertices)[torch.tensor(mesh.faces)[frags.face_index[m]]]
    points = (frags.bary[m][..., None] * verts).sum(-2)
    vv, uu = torch.nonzero(m, as_tuple=True)
    pix = torch.stack([uu, vv], -1).double()
    np.testing.assert_allclose(cam.project(points).numpy(), pix.numpy(), atol=1e-6)
    np.testing.assert_allclose(points[:, 2].numpy(), frags.depth[m].numpy(), atol=1e-9)
    assert bool((frags.bary[m] >= -1e-6).all())
    assert float((frags.bary[m].sum(-1) - 1).abs().max()) < 1e-9


def test_no_holes_between_adjacent_triangles():
    # A jittered grid of 2 x 40 x 40 triangles covering the whole view.
    n = 41
    g = torch.linspace(-2.0, 2.0, n, dtype=torch.float64)
    yy, xx = torch.meshgrid(g, g, indexing="ij")
    jitter = (torch.rand(n, n, 2, dtype=torch.float64) - 0.5) * 0.05
    verts = torch.stack([xx + jitter[..., 0], yy + jitter[..., 1],
                         2.0 + 0.3 * torch.rand(n, n, dtype=torch.float64)], -1).reshape(-1, 3)
    idx = torch.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, :-1], idx[1:, 1:]
    faces = torch.cat([torch.stack([a, b, d], -1).reshape(-1, 3),
                       torch.stack([a, d, c], -1).reshape(-1, 3)])
    for dtype in (torch.float32, torch.float64):
        frags = rasterize(verts.to(dtype), faces, _camera())
        assert bool(frags.mask.all())
        assert frags.depth.dtype == dtype and frags.bary.dtype == dtype


def test_faces_crossing_the_image_border():
    cam = _camera()
    big = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
    big.apply_translation([1.0, 0.6, 2.0])  # spills over the right and bottom edges
    frags = _rasterize_mesh(big, cam)
    ref_face, ref_depth = _trimesh_reference(big, cam)
    assert (frags.face_index.numpy() == ref_face).mean() >= AGREEMENT
    assert bool(frags.mask[-1, -1]) and not bool(frags.mask[0, 0])
    # A triangle much larger than the view covers every pixel.
    tri = torch.tensor([[-50.0, -50.0, 3.0], [50.0, -50.0, 3.0], [0.0, 80.0, 3.0]])
    frags = rasterize(tri, torch.tensor([[0, 1, 2]]), cam)
    assert bool(frags.mask.all())
    torch.testing.assert_close(frags.depth, torch.full((SIZE, SIZE), 3.0))


def test_face_behind_camera_and_near_plane_clipping():
    cam = _camera()
    behind = torch.tensor([[-1.0, -1.0, -2.0], [1.0, -1.0, -2.0], [0.0, 1.0, -2.0]])
    assert not bool(rasterize(behind, torch.tensor([[0, 1, 2]]), cam).mask.any())
    # A floor 1 m below the camera, running from behind it to far ahead: clipped, not dropped.
    floor = torch.tensor([[-20.0, 1.0, -2.0], [20.0, 1.0, -2.0], [0.0, 1.0, 400.0]],
                         dtype=torch.float64)
    frags = rasterize(floor, torch.tensor([[0, 1, 2]]), cam)
    k = cam.K.double()
    v = torch.arange(SIZE, dtype=torch.float64)
    below = v > k[1, 2]
    expected = k[1, 1] / (v - k[1, 2])  # z where the pixel row's ray meets y = 1
    centre_col = SIZE // 2
    assert bool(frags.mask[below, centre_col].all()) and not bool(frags.mask[~below].any())
    torch.testing.assert_close(frags.depth[below, centre_col], expected[below])
    # Both clipping cases (one or two vertices behind) against ray casting.
    mesh = trimesh.Trimesh(vertices=[[-1.0, -1.0, 2.0], [1.0, -1.0, 2.0], [0.0, 1.0, -1.0],
                                     [-1.0, 0.5, -1.0], [1.0, 0.5, -1.0], [0.0, 0.8, 3.0]],
                           faces=[[0, 1, 2], [3, 4, 5]], process=False)
    frags = _rasterize_mesh(mesh, cam)
    ref_face, ref_depth = _trimesh_reference(mesh, cam)
    assert (frags.face_index.numpy() == ref_face).mean() >= AGREEMENT
    both = (frags.face_index.numpy() >= 0) & (ref_face >= 0)
    assert both.sum() > 100
    np.testing.assert_allclose(frags.depth.numpy()[both], ref_depth[both], atol=DEPTH_TOL)


def test_degenerate_faces_and_empty_regions():
    cam = _camera()
    verts = torch.tensor([[0.0, 0.0, 2.0], [0.5, 0.5, 2.0], [1.0, 1.0, 2.0],  # collinear
                          [0.0, 0.0, 3.0], [0.0, 0.0, 3.0], [0.2, 0.0, 3.0],  # repeated vertex
                          [0.0, -1.0, 2.0], [0.0, 1.0, 2.0], [0.0, 0.0, 4.0]])  # edge-on
    frags = rasterize(verts, torch.tensor([[0, 1, 2], [3, 4, 5], [6, 7, 8]]), cam)
    assert not bool(frags.mask.any())
    # A small triangle in one corner: everything else is background.
    tri = torch.tensor([[-1.0, -1.0, 2.0], [-0.8, -1.0, 2.0], [-1.0, -0.8, 2.0]])
    frags = rasterize(tri, torch.tensor([[0, 1, 2]]), cam)
    assert 0 < int(frags.mask.sum()) < 30 and bool(frags.mask[:SIZE // 4, :SIZE // 4].any())
    bg = ~frags.mask
    assert bool((frags.face_index[bg] == -1).all()) and bool(torch.isinf(frags.depth[bg]).all())
    assert bool((frags.bary[bg] == 0).all())
    empty = rasterize(tri, torch.zeros(0, 3, dtype=torch.long), cam)
    assert not bool(empty.mask.any()) and empty.face_index.shape == (SIZE, SIZE)


def test_chunking_batching_culling_and_gradients():
    mesh, cam = _two_boxes(), _camera()
    verts, faces = torch.tensor(mesh.vertices), torch.tensor(mesh.faces)
    ref = rasterize(verts, faces, cam)
    small = rasterize(verts, faces, cam, max_candidates=64)
    for a, b in zip(ref, small, strict=True):
        torch.testing.assert_close(a, b)
    batch = rasterize(torch.stack([verts, verts + torch.tensor([0.0, 0.0, 1.0])]), faces, cam)
    assert batch.face_index.shape == (2, SIZE, SIZE) and batch.bary.shape == (2, SIZE, SIZE, 3)
    torch.testing.assert_close(batch.depth[0], ref.depth)
    # Closed meshes with outward normals look the same with back-face culling.
    culled = rasterize(verts, faces, cam, cull_backfaces=True)
    assert (culled.face_index == ref.face_index).double().mean() > AGREEMENT
    flipped = rasterize(verts, faces.flip(1), cam, cull_backfaces=True)
    assert not bool((flipped.mask & ref.mask & (flipped.depth < ref.depth - 1e-6)).any())
    v = verts.clone().requires_grad_(True)
    out = rasterize(v, faces, cam)
    out.depth[out.mask].sum().backward()
    assert v.grad is not None and bool(v.grad.abs().sum() > 0)


@pytest.mark.parametrize(("verts", "faces"), [
    (torch.zeros(4, 2), torch.tensor([[0, 1, 2]])),
    (torch.zeros(4), torch.tensor([[0, 1, 2]])),
    (torch.zeros(1, 1, 4, 3), torch.tensor([[0, 1, 2]])),
    (torch.zeros(4, 3), torch.tensor([[0, 1, 2, 3]])),
    (torch.zeros(4, 3), torch.tensor([0, 1, 2])),
    (torch.zeros(4, 3), torch.tensor([[0.0, 1.0, 2.0]])),
    (torch.zeros(4, 3), torch.tensor([[0, 1, 4]])),
    (torch.zeros(4, 3, dtype=torch.long), torch.tensor([[0, 1, 2]])),
    (torch.full((4, 3), math.nan), torch.tensor([[0, 1, 2]])),
    (np.zeros((4, 3)), torch.tensor([[0, 1, 2]])),
])
def test_bad_inputs_raise_shape_error(verts, faces):
    with pytest.raises(ShapeError):
        rasterize(verts, faces, _camera())


def test_bad_options_raise_shape_error():
    verts, faces = torch.zeros(3, 3), torch.tensor([[0, 1, 2]])
    with pytest.raises(ShapeError):
        rasterize(verts, faces, "camera")  # type: ignore[arg-type]
    with pytest.raises(ShapeError):
        rasterize(verts, faces, _camera(), near=0.0)
    with pytest.raises(ShapeError):
        rasterize(verts, faces, _camera(), max_candidates=0)


def test_projected_box_bounds_the_rasterised_mask():
    from torchcap.render import projected_box

    cam = Camera.from_fov(160, 120, 60.0)
    verts = torch.tensor([[-0.2, -0.1, 2.0], [0.3, -0.15, 2.2], [0.0, 0.25, 1.8]],
                         dtype=torch.float64)
    faces = torch.tensor([[0, 1, 2]])
    box = projected_box(verts, cam, margin=0)
    assert box is not None
    x0, y0, x1, y1 = box
    mask = rasterize(verts, faces, cam.double()).mask
    ys, xs = torch.nonzero(mask, as_tuple=True)
    assert x0 <= int(xs.min()) and int(xs.max()) < x1 and y0 <= int(ys.min()) and int(ys.max()) < y1
    # The crop camera rasterises the same pixels.
    sub = rasterize(verts, faces, cam.crop(box).double()).mask
    assert torch.equal(sub, mask[y0:y1, x0:x1])
    assert projected_box(verts * torch.tensor([1.0, 1.0, -1.0], dtype=torch.float64), cam) is None
    behind = verts.clone()
    behind[0, 2] = -1.0  # one vertex behind: the whole image
    assert projected_box(behind, cam) == (0, 0, 160, 120)
    assert projected_box(verts + torch.tensor([50.0, 0.0, 0.0], dtype=torch.float64), cam) is None


@pytest.mark.parametrize("cull", [False, True])
def test_coverage_depth_equals_rasterize_per_image(cull: bool) -> None:
    from torchcap.render.rasterize import coverage_depth
    from torchcap.rig.template import Template

    t = Template.default().double()
    cam = Camera.from_fov(96, 72, 60.0)
    params = torch.zeros(3, 33, dtype=torch.float64)
    params[:, 2] = torch.tensor([3.0, 4.0, 0.4])  # the last is cut by the near plane
    params[1, 3:6] = torch.tensor([0.3, 1.0, 0.0])
    verts = t.pose(params)
    # all three: the near-plane clipping path; the first two alone: nothing to clip, the
    # vertices are projected once and back faces culled by their projected area
    for frames in (3, 2):
        mask, depth = coverage_depth(verts[:frames], t.faces, cam, cull_backfaces=cull,
                                     max_candidates=5000)
        for b in range(frames):
            ref = rasterize(verts[b], t.faces, cam, cull_backfaces=cull)
            assert torch.equal(mask[b], ref.mask)
            torch.testing.assert_close(depth[b][ref.mask], ref.depth[ref.mask], rtol=0,
                                       atol=1e-9)
            assert bool(torch.isinf(depth[b][~ref.mask]).all())


def test_coverage_depth_bad_inputs() -> None:
    from torchcap.render.rasterize import coverage_depth

    cam = Camera.from_fov(8, 8, 90.0)
    tri = torch.tensor([[[-1.0, -1.0, 1.0], [1.0, -1.0, 1.0], [0.0, 1.0, 1.0]]])
    with pytest.raises(ShapeError, match=r"\(B, V, 3\)"):
        coverage_depth(tri[0], torch.tensor([[0, 1, 2]]), cam)
    with pytest.raises(ShapeError, match="near"):
        coverage_depth(tri, torch.tensor([[0, 1, 2]]), cam, near=0.0)
    with pytest.raises(ShapeError):
        coverage_depth(tri, torch.tensor([[0, 1, 5]]), cam)
    m, d = coverage_depth(tri[:0], torch.tensor([[0, 1, 2]]), cam)
    assert m.shape == (0, 8, 8) and d.shape == (0, 8, 8)
