"""Meshing the visual hull: closed, outward, largest component, decimated, volumes right."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from torchcap.errors import ShapeError
from torchcap.scan import Hull, carve, hull_mesh, is_closed_mesh

W, H = 96, 72
F = 80.0
K = np.array([[F, 0.0, (W - 1) / 2], [0.0, F, (H - 1) / 2], [0.0, 0.0, 1.0]])
BOUNDS = np.array([[-1.5, -1.5, -1.5], [1.5, 1.5, 1.5]])
BLOB = np.array([1.15, -1.15, 1.0])  # a small separate sphere (segmentation noise)
BLOB_RADIUS = 0.25


def orbit(n: int, dist: float, elev_deg: float = 25.0) -> tuple[np.ndarray, np.ndarray]:
    """``n`` OpenCV cameras on a circle about the y axis looking at the origin."""
    rs, ts = [], []
    for i in range(n):
        a, e = 2 * np.pi * i / n, np.radians(elev_deg) * (-1) ** i
        eye = dist * np.array([np.cos(e) * np.sin(a), -np.sin(e), np.cos(e) * np.cos(a)])
        z = -eye / np.linalg.norm(eye)
        x = np.cross(z, [0.0, -1.0, 0.0])
        x /= np.linalg.norm(x)
        rot = np.stack([x, np.cross(z, x), z])
        rs.append(rot)
        ts.append(-rot @ eye)
    return np.array(rs), np.array(ts)


def sphere_masks(rs: np.ndarray, ts: np.ndarray, spheres: list[tuple[np.ndarray, float]]
                 ) -> np.ndarray:
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    d = np.stack([u, v, np.ones_like(u)], -1).astype(float) @ np.linalg.inv(K).T
    out = np.zeros((len(rs), H, W), dtype=bool)
    for i, (r, t) in enumerate(zip(rs, ts, strict=True)):
        for centre, radius in spheres:
            c = r @ centre + t
            cd = d @ c
            out[i] |= (c @ c - cd**2 / (d * d).sum(-1) <= radius**2) & (cd > 0)
    return out


@pytest.fixture(scope="module")
def blob_hull() -> Hull:
    rs, ts = orbit(20, 4.0)
    masks = sphere_masks(rs, ts, [(np.zeros(3), 1.0), (BLOB, BLOB_RADIUS)])
    # coarse voxels (0.19) finer than the blob, or coarse to fine would miss it
    return carve(masks, K, rs, ts, BOUNDS, resolution=64, coarse=16)


def voxel_sphere(radius: float, size: float) -> Hull:
    """A hull whose voxels are exactly those with centres inside a sphere at the origin."""
    n = int(np.ceil(2 * radius / size)) + 4
    origin = -size * (n - 1) / 2 * np.ones(3)
    idx = np.stack(np.meshgrid(*[np.arange(n)] * 3, indexing="ij"), -1)
    occ = np.linalg.norm(origin + size * idx, axis=-1) <= radius
    return Hull(occ, origin, size, np.ones(1), np.zeros(1), 0, 0)


def test_mesh_is_closed_outward_and_decimated(blob_hull: Hull) -> None:
    assert blob_hull.occupancy[tuple(np.round((BLOB - blob_hull.origin)
                                              / blob_hull.voxel_size).astype(int))]
    v, f = hull_mesh(blob_hull, target_vertices=800)
    assert v.dtype == np.float64 and f.dtype == np.int64
    assert v.shape[1] == 3 and f.shape[1] == 3
    assert 720 <= v.shape[0] <= 880  # near the target
    mesh = trimesh.Trimesh(v, f, process=False)
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert mesh.volume > 0 and is_closed_mesh(v, f)
    assert mesh.body_count == 1
    normals = np.asarray(mesh.vertex_normals)
    assert (np.sum(normals * v, axis=1) > 0).mean() > 0.99  # outward on a sphere
    # the largest component only: no vertex near the blob
    assert np.linalg.norm(v, axis=1).max() < 1.15
    assert np.linalg.norm(v - BLOB, axis=1).min() > 0.5
    # no degenerate faces, no unreferenced vertices
    assert (mesh.area_faces > 0).all()
    assert np.unique(f).size == v.shape[0]
    assert ((f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 2] != f[:, 0])).all()
    # the visual hull of a sphere from 20 views, up to half a pixel and a voxel
    r = np.linalg.norm(v, axis=1)
    assert abs(float(np.mean(r)) - 1.0) < blob_hull.voxel_size
    assert 0.95 < mesh.volume / (4 / 3 * np.pi) < 1.1


def test_volume_matches_an_analytic_mesh() -> None:
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=1.0)
    hull = voxel_sphere(1.0, 0.04)
    for sigma in (0.0, 1.0):
        v, f = hull_mesh(hull, target_vertices=4000, smooth_sigma=sigma)
        mesh = trimesh.Trimesh(v, f, process=False)
        assert is_closed_mesh(v, f)
        assert mesh.volume == pytest.approx(sphere.volume, rel=0.02)
        assert np.abs(np.linalg.norm(v, axis=1) - 1.0).max() < 0.04  # within a voxel


def test_small_mesh_is_not_decimated() -> None:
    hull = voxel_sphere(0.3, 0.1)
    v, f = hull_mesh(hull, target_vertices=10000, smooth_sigma=0.0)
    assert is_closed_mesh(v, f)
    assert v.shape[0] < 10000


def test_box_touching_hull_closes() -> None:
    occ = np.zeros((10, 10, 10), dtype=bool)
    occ[:, 2:8, 2:8] = True  # a bar through the whole box along x
    hull = Hull(occ, np.array([5.0, 6.0, 7.0]), 2.0, np.ones(1), np.zeros(1), 0, 0)
    v, f = hull_mesh(hull, target_vertices=100)
    assert is_closed_mesh(v, f)
    assert v[:, 0].min() < 5.0 and v[:, 0].max() > 5.0 + 2.0 * 9  # the ends are capped


def test_empty_and_full_hulls_raise() -> None:
    empty = Hull(np.zeros((8, 8, 8), bool), np.zeros(3), 1.0, np.ones(1), np.zeros(1), 0, 0)
    with pytest.raises(ShapeError, match="the visual hull is empty.*check that the masks"):
        hull_mesh(empty)
    full = Hull(np.ones((8, 8, 8), bool), np.zeros(3), 1.0, np.ones(1), np.zeros(1), 0, 0)
    with pytest.raises(ShapeError, match="fills 100% of its box.*give bounds around the person"):
        hull_mesh(full)
    # all-foreground masks carve nothing: the same error from real carving
    rs, ts = orbit(8, 4.0)
    hull = carve(np.ones((8, H, W), bool), K, rs, ts, np.array([[-0.5] * 3, [0.5] * 3]),
                 resolution=16, coarse=16)
    with pytest.raises(ShapeError, match="fills"):
        hull_mesh(hull)
    one = np.zeros((8, 8, 8), bool)
    one[4, 4, 4] = True
    with pytest.raises(ShapeError, match="too thin"):
        hull_mesh(Hull(one, np.zeros(3), 1.0, np.ones(1), np.zeros(1), 0, 0), smooth_sigma=2.0)


def test_bad_arguments() -> None:
    hull = voxel_sphere(0.3, 0.1)
    with pytest.raises(ShapeError, match="target_vertices"):
        hull_mesh(hull, target_vertices=3)
    with pytest.raises(ShapeError, match="smooth_sigma"):
        hull_mesh(hull, smooth_sigma=-1.0)
    with pytest.raises(ShapeError, match="max_fill"):
        hull_mesh(hull, max_fill=0.0)
    with pytest.raises(ShapeError, match="Hull"):
        hull_mesh(hull.occupancy)  # type: ignore[arg-type]
