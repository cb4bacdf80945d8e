import numpy as np
import pytest
import torch
import trimesh

from torchcap import PARENTS, Camera, Template
from torchcap.errors import ShapeError
from torchcap.geometry.mesh import face_normals, face_normals_and_corners
from torchcap.render import rasterize
from torchcap.render.silhouette import (
    boundary_vertices,
    contour_generator,
    front_facing,
    skeleton_mask,
)

CAM = Camera.from_fov(128, 96, 50.0)


def sphere(centre, radius=0.3, subdiv=3):
    s = trimesh.creation.icosphere(subdivisions=subdiv, radius=radius)
    v = torch.tensor(s.vertices + np.asarray(centre), dtype=torch.float64)
    return v, torch.tensor(s.faces, dtype=torch.long)


def test_contour_generator_of_a_sphere_is_its_limb():
    v, f = sphere((0.0, 0.0, 3.0))
    on = contour_generator(v, f)
    # a limb vertex has its view ray nearly tangent: normal perpendicular to the ray
    n = torch.nn.functional.normalize(v - torch.tensor([0.0, 0.0, 3.0], dtype=v.dtype), dim=-1)
    ray = torch.nn.functional.normalize(v, dim=-1)
    cos = (n * ray).sum(-1).abs()
    assert int(on.sum()) > 20
    assert float(cos[on].max()) < 0.15 and float(cos[~on].min()) < 0.5


def test_front_facing_and_face_normals_agree_with_trimesh():
    s = trimesh.creation.icosphere(subdivisions=2, radius=0.3)
    s.apply_translation([0.2, -0.1, 2.0])
    v = torch.tensor(np.stack([s.vertices, s.vertices + [0.0, 0.0, 1.0]]), dtype=torch.float64)
    f = torch.tensor(s.faces, dtype=torch.long)
    normals, corners = face_normals_and_corners(v, f)
    torch.testing.assert_close(normals, face_normals(v, f))
    torch.testing.assert_close(corners, v[:, f[:, 0]])
    unit = torch.nn.functional.normalize(normals, dim=-1)
    torch.testing.assert_close(unit[0], torch.tensor(s.face_normals, dtype=torch.float64))
    torch.testing.assert_close(normals.norm(dim=-1)[0] / 2,
                               torch.tensor(s.area_faces, dtype=torch.float64))
    # trimesh's normals against the ray to each face's centre
    expect = (np.einsum("fi,fi->f", s.face_normals, s.triangles_center) < 0)
    front = front_facing(v, f)
    assert front.shape == (2, len(f))
    assert front[0].numpy().tolist() == expect.tolist()
    torch.testing.assert_close(front, front_facing(v, f, normals=normals), rtol=0, atol=0)
    # the precomputed facing gives the same contour generator
    torch.testing.assert_close(contour_generator(v, f, front=front), contour_generator(v, f))


def test_sphere_boundary_on_the_mask_edge_with_outward_normals():
    v, f = sphere((0.1, -0.05, 3.0))
    frags = rasterize(v, f, CAM)
    b = boundary_vertices(v, f, CAM, fragments=frags)
    assert len(b.indices) > 20
    centre = CAM.project(torch.tensor([0.1, -0.05, 3.0], dtype=torch.float64))
    radial = torch.nn.functional.normalize(b.pixels - centre, dim=-1)
    assert float((b.normals * radial).sum(-1).min()) > 0.9  # outward
    torch.testing.assert_close(b.normals.norm(dim=-1), torch.ones(len(b.indices), dtype=v.dtype))
    # every boundary pixel lies within ~1.5 px of the background
    mask = frags.mask
    for u, w in b.pixels.round().long().tolist():
        window = mask[max(w - 2, 0) : w + 3, max(u - 2, 0) : u + 3]
        assert not bool(window.all())


def test_hidden_contour_is_dropped():
    front_v, front_f = sphere((0.0, 0.0, 2.0), radius=0.4)
    back_v, back_f = sphere((0.05, 0.0, 4.0), radius=0.2)  # entirely behind the front sphere
    v = torch.cat([front_v, back_v])
    f = torch.cat([front_f, back_f + len(front_v)])
    b = boundary_vertices(v, f, CAM)
    assert len(b.indices) > 0
    assert int((b.indices >= len(front_v)).sum()) == 0


def test_default_template_boundary():
    t = Template.default()
    p = torch.zeros(33)
    p[2] = 4.0
    verts = t.pose(p)
    cam = Camera.from_fov(320, 240, 55.0)
    b = boundary_vertices(verts, t.faces, cam)
    assert 100 < len(b.indices) < t.num_vertices // 4
    assert torch.isfinite(b.normals).all()


def brute_capsules(joints, parents, size, r):
    w, h = size
    ys, xs = np.mgrid[0:h, 0:w]
    p = np.stack([xs, ys], -1).astype(float)
    out = np.zeros((h, w), bool)
    for c, par in enumerate(parents):
        if par < 0:
            continue
        a, b = joints[par], joints[c]
        ab = b - a
        t = np.clip(((p - a) @ ab) / max(ab @ ab, 1e-12), 0, 1)
        out |= np.linalg.norm(p - a - t[..., None] * ab, axis=-1) <= r
    return out


def test_skeleton_mask_matches_brute_force():
    g = np.random.default_rng(0)
    joints = g.uniform(-10, 70, size=(16, 2))  # some outside the image
    got = skeleton_mask(torch.tensor(joints), (64, 48), 3.5)
    ref = brute_capsules(joints, PARENTS, (64, 48), 3.5)
    assert got.shape == (48, 64)
    np.testing.assert_array_equal(got.numpy(), ref)


def test_skeleton_mask_valid_and_bad_inputs():
    joints = torch.zeros(16, 2)
    joints[:, 0] = torch.arange(16.0) * 3
    valid = torch.zeros(16, dtype=torch.bool)
    assert not bool(skeleton_mask(joints, (64, 48), 2.0, valid=valid).any())
    with pytest.raises(ShapeError, match=r"\(16, 2\)"):
        skeleton_mask(torch.zeros(15, 2), (64, 48), 2.0)
    with pytest.raises(ShapeError, match="radius_px"):
        skeleton_mask(joints, (64, 48), 0.0)
    with pytest.raises(ShapeError, match="size"):
        skeleton_mask(joints, (0, 48), 1.0)
    with pytest.raises(ShapeError, match=r"\(V, 3\)"):
        boundary_vertices(torch.zeros(2, 5, 3), torch.zeros(1, 3, dtype=torch.long), CAM)
