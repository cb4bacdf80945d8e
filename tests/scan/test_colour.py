"""Vertex colours from calibrated images: sides, unseen vertices, occluders, bad input."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

from torchcap.camera import Camera
from torchcap.errors import ShapeError
from torchcap.render.rasterize import rasterize
from torchcap.scan import vertex_colours

W, H = 96, 72
F = 80.0
K = np.array([[F, 0.0, (W - 1) / 2], [0.0, F, (H - 1) / 2], [0.0, 0.0, 1.0]])
RED, BLUE, GREEN, GREY = (230, 20, 20), (20, 20, 230), (20, 230, 20), (128, 128, 128)


def orbit(n: int, dist: float) -> tuple[np.ndarray, np.ndarray]:
    """``n`` OpenCV cameras on the horizontal circle (y is down) looking at the origin."""
    rs, ts = [], []
    for i in range(n):
        a = 2 * np.pi * i / n
        eye = dist * np.array([np.sin(a), 0.0, np.cos(a)])
        z = -eye / np.linalg.norm(eye)
        x = np.cross(z, [0.0, -1.0, 0.0])
        x /= np.linalg.norm(x)
        rot = np.stack([x, np.cross(z, x), z])
        rs.append(rot)
        ts.append(-rot @ eye)
    return np.array(rs), np.array(ts)


def render(vertices: np.ndarray, faces: np.ndarray, face_rgb: np.ndarray, rs: np.ndarray,
           ts: np.ndarray) -> np.ndarray:
    """Flat-coloured images ``(N, H, W, 3)`` uint8 of a mesh, with the project's rasteriser."""
    cam = Camera(F, F, K[0, 2], K[1, 2], W, H)
    out = np.empty((len(rs), H, W, 3), dtype=np.uint8)
    for i, (r, t) in enumerate(zip(rs, ts, strict=True)):
        frags = rasterize(torch.from_numpy(vertices @ r.T + t), torch.from_numpy(faces), cam)
        fi = frags.face_index.numpy()
        out[i] = np.where((fi >= 0)[..., None], face_rgb[np.maximum(fi, 0)], GREY)
    return out


def sided(vertices: np.ndarray, faces: np.ndarray, axis: int) -> np.ndarray:
    """Face colours: red where the face centroid's coordinate ``axis`` is negative, else blue."""
    centroid = vertices[faces].mean(1)
    return np.where((centroid[:, axis] < 0)[:, None], RED, BLUE).astype(np.uint8)


def is_colour(rgb: np.ndarray, ref: tuple[int, int, int], tol: float = 0.1) -> np.ndarray:
    return np.abs(rgb - np.asarray(ref) / 255.0).max(-1) < tol


@pytest.fixture(scope="module")
def cameras() -> tuple[np.ndarray, np.ndarray]:
    return orbit(24, 4.0)


@pytest.fixture(scope="module")
def spheres() -> tuple[trimesh.Trimesh, trimesh.Trimesh]:
    """A fine sphere to render the images and a coarser one to colour."""
    return (trimesh.creation.icosphere(subdivisions=4), trimesh.creation.icosphere(subdivisions=3))


def test_left_red_right_blue(cameras, spheres) -> None:
    rs, ts = cameras
    fine, mesh = spheres
    images = render(fine.vertices, fine.faces, sided(fine.vertices, fine.faces, 0), rs, ts)
    rgb, seen = vertex_colours(mesh.vertices, mesh.faces, images, K, rs, ts)
    assert rgb.shape == (len(mesh.vertices), 3) and rgb.dtype == np.float32
    assert seen.shape == (len(mesh.vertices),) and seen.dtype == np.int64
    assert rgb.min() >= 0.0 and rgb.max() <= 1.0
    x, y = mesh.vertices[:, 0], mesh.vertices[:, 1]
    side = np.abs(y) < 0.9  # away from the poles (never seen by these cameras)
    assert is_colour(rgb[(x < -0.15) & side], RED).all()
    assert is_colour(rgb[(x > 0.15) & side], BLUE).all()
    # the equator is seen by about 2 * acos(0.2) / 15 degrees = 10 views
    equator = np.abs(y) < 0.1
    assert seen[equator].min() >= 8 and seen[equator].max() <= 12
    # torch inputs and one K per view give the same
    rgb2, seen2 = vertex_colours(torch.from_numpy(mesh.vertices), torch.from_numpy(mesh.faces),
                                 torch.from_numpy(images), torch.from_numpy(np.tile(K, (24, 1, 1))),
                                 torch.from_numpy(rs), torch.from_numpy(ts))
    np.testing.assert_allclose(rgb2, rgb, atol=1e-6)
    np.testing.assert_array_equal(seen2, seen)


def test_full_resolution_visibility_agrees(cameras, spheres) -> None:
    rs, ts = cameras
    fine, mesh = spheres
    images = render(fine.vertices, fine.faces, sided(fine.vertices, fine.faces, 0), rs, ts)
    a, seen_a = vertex_colours(mesh.vertices, mesh.faces, images, K, rs, ts, max_render_side=None)
    b, seen_b = vertex_colours(mesh.vertices, mesh.faces, images, K, rs, ts, max_render_side=64)
    assert np.abs(seen_a - seen_b).mean() < 1.0  # grazing views drop out on a coarser buffer
    assert np.abs(a - b).max(-1).mean() < 0.02


def test_unseen_vertices_take_their_neighbours_colour(cameras, spheres) -> None:
    rs, ts = cameras
    fine, mesh = spheres
    # top (y < 0: y points down) red, bottom blue; the poles face away from every camera
    images = render(fine.vertices, fine.faces, sided(fine.vertices, fine.faces, 1), rs, ts)
    rgb, seen = vertex_colours(mesh.vertices, mesh.faces, images, K, rs, ts)
    y = mesh.vertices[:, 1]
    hidden = seen == 0
    assert hidden[y < -0.99].all() and hidden[y > 0.99].all()
    assert not hidden[np.abs(y) < 0.9].any()
    assert is_colour(rgb[hidden & (y < 0)], RED).all()
    assert is_colour(rgb[hidden & (y > 0)], BLUE).all()


def test_occluding_geometry_is_not_painted_on(cameras, spheres) -> None:
    rs, ts = cameras
    fine, mesh = spheres
    # a green box between camera 0 (at z = 4) and the sphere, in the scene and in the mesh
    box = trimesh.creation.box(extents=(0.5, 0.5, 0.2))
    for _ in range(3):  # vertices inside its faces, not only on its edges
        box = box.subdivide()
    box.apply_translation([0.0, 0.0, 1.6])
    scene = trimesh.util.concatenate([fine, box])
    face_rgb = np.concatenate([sided(fine.vertices, fine.faces, 0),
                               np.tile(np.uint8(GREEN), (len(box.faces), 1))])
    images = render(np.asarray(scene.vertices), np.asarray(scene.faces), face_rgb, rs, ts)
    both = trimesh.util.concatenate([mesh, box])
    rgb, seen = vertex_colours(both.vertices, both.faces, images, K, rs, ts)
    on_sphere = np.arange(len(both.vertices)) < len(mesh.vertices)
    assert not is_colour(rgb[on_sphere], GREEN, tol=0.4).any()
    assert is_colour(rgb[~on_sphere][seen[~on_sphere] > 0], GREEN).all()
    # the box hides the front of the sphere from camera 0 (and its neighbours)
    front = on_sphere & (both.vertices[:, 2] > 0.97)
    _, seen_alone = vertex_colours(mesh.vertices, mesh.faces, images, K, rs, ts)
    assert (seen[front] < seen_alone[front[on_sphere]]).all() and (seen[front] > 0).all()


def test_a_passer_by_in_one_frame_is_voted_out(cameras, spheres) -> None:
    rs, ts = cameras
    fine, mesh = spheres
    images = render(fine.vertices, fine.faces, sided(fine.vertices, fine.faces, 0), rs, ts)
    images[0, 16:56, 28:68] = GREEN  # something in front of the sphere in view 0, not in the mesh
    rgb, _seen = vertex_colours(mesh.vertices, mesh.faces, images, K, rs, ts)
    assert not is_colour(rgb, GREEN, tol=0.4).any()
    assert (rgb[:, 1] < 0.2).all()
    x, y = mesh.vertices[:, 0], mesh.vertices[:, 1]
    assert is_colour(rgb[(x < -0.15) & (np.abs(y) < 0.9)], RED).all()


def test_mesh_seen_by_no_view_is_grey(cameras, spheres) -> None:
    rs, ts = cameras
    _fine, mesh = spheres
    images = np.zeros((24, H, W, 3), dtype=np.uint8)
    far = mesh.vertices + np.array([0.0, 100.0, 0.0])  # outside every image
    rgb, seen = vertex_colours(far, mesh.faces, images, K, rs, ts)
    assert (seen == 0).all()
    np.testing.assert_allclose(rgb, 0.5)


def test_bad_inputs(cameras, spheres) -> None:
    rs, ts = cameras
    _fine, mesh = spheres
    v, f = mesh.vertices, mesh.faces
    images = np.zeros((24, H, W, 3), dtype=np.uint8)
    with pytest.raises(ShapeError, match=r"images must have shape \(N, H, W, 3\)"):
        vertex_colours(v, f, images[..., 0], K, rs, ts)
    with pytest.raises(ShapeError, match="uint8"):
        vertex_colours(v, f, images.astype(np.float32), K, rs, ts)
    with pytest.raises(ShapeError, match=r"R must have shape \(N, 3, 3\) with N = 24"):
        vertex_colours(v, f, images, K, rs[:5], ts)
    with pytest.raises(ShapeError, match="t contains non-finite"):
        vertex_colours(v, f, images, K, rs, ts * np.nan)
    skewed = K.copy()
    skewed[0, 1] = 0.5
    with pytest.raises(ShapeError, match="skew"):
        vertex_colours(v, f, images, skewed, rs, ts)
    with pytest.raises(ShapeError, match=r"vertices must have shape \(V, 3\)"):
        vertex_colours(v[:, :2], f, images, K, rs, ts)
    with pytest.raises(ShapeError, match="vertices contains non-finite"):
        vertex_colours(v * np.nan, f, images, K, rs, ts)
    with pytest.raises(ShapeError, match="faces index vertices outside"):
        vertex_colours(v, f + len(v), images, K, rs, ts)
    with pytest.raises(ShapeError, match="faces must be an integer"):
        vertex_colours(v, f.astype(float), images, K, rs, ts)
    with pytest.raises(ShapeError, match="min_cos"):
        vertex_colours(v, f, images, K, rs, ts, min_cos=1.0)
    with pytest.raises(ShapeError, match="max_render_side"):
        vertex_colours(v, f, images, K, rs, ts, max_render_side=4)
