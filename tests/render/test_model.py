"""The model render service: one rasterisation per view, the same pixels as a full-frame render."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchcap.camera.camera import Camera
from torchcap.errors import ShapeError
from torchcap.render.model import POSE_CHUNK, ModelRenderer
from torchcap.render.rasterize import rasterize
from torchcap.render.silhouette import boundary_vertices
from torchcap.rig.template import Template

W, H = 96, 72


@pytest.fixture(scope="module")
def template() -> Template:
    return Template.default(1.75)


def _params(n: int) -> torch.Tensor:
    p = torch.zeros(n, 33, dtype=torch.float64)
    p[:, 2] = 4.0
    return p


def test_views_match_a_full_frame_render_and_rasterise_once(template: Template) -> None:
    cam = Camera.from_fov(W, H, 60.0)
    params = _params(3)
    params[1, 0] = 1.6  # partly outside the image
    params[2, 2] = -1.0  # behind the camera
    renderer = ModelRenderer(template, cam, params)
    for i in range(3):
        view = renderer.view(i)
        with torch.no_grad():
            verts = template.pose(params[i : i + 1].to(template.vertices.dtype))[0]
        np.testing.assert_array_equal(view.mask(), rasterize(verts, template.faces, cam).mask)
        assert renderer.view(i) is view  # the chunk's views are kept
        view.mask()
        _ = view.fragments
    assert renderer.view(2).box is None and renderer.view(2).fragments is None
    assert renderer.rasterised == 2  # once per visible frame, however often it is read
    joints = template.skeleton(params[:1].to(template.vertices.dtype)).joints[0]
    torch.testing.assert_close(renderer.view(0).joints2d, cam.project(joints.to(cam.K.dtype)))


def test_boundary_equals_the_full_frame_outline(template: Template) -> None:
    cam = Camera.from_fov(W, H, 60.0)
    params = _params(1)
    view = ModelRenderer(template, cam, params).view(0)
    with torch.no_grad():
        verts = template.pose(params.to(template.vertices.dtype))[0]
    full = boundary_vertices(verts, template.faces, cam)
    got = view.boundary()
    assert got is not None and got.indices.numel() > 20
    torch.testing.assert_close(got.indices, full.indices)
    torch.testing.assert_close(got.pixels, full.pixels)
    torch.testing.assert_close(got.normals, full.normals)
    behind = params.clone()
    behind[0, 2] = -2.0
    assert ModelRenderer(template, cam, behind).view(0).boundary() is None


def test_chunks_and_bad_input(template: Template) -> None:
    cam = Camera.from_fov(W, H, 60.0)
    renderer = ModelRenderer(template, cam, _params(POSE_CHUNK + 2).numpy())
    assert len(renderer) == POSE_CHUNK + 2
    last = renderer.view(POSE_CHUNK + 1)
    assert last.index == POSE_CHUNK + 1 and renderer.view(0).index == 0
    with pytest.raises(IndexError, match="outside the 34 posed frames"):
        renderer.view(POSE_CHUNK + 2)
    with pytest.raises(IndexError):
        renderer.view(-1)
    with pytest.raises(ShapeError, match=r"params must have shape \(N, 33\)"):
        ModelRenderer(template, cam, torch.zeros(2, 30))
    bad = _params(3)
    bad[1, 4] = float("inf")
    with pytest.raises(ShapeError, match="params of frame 1 are not finite"):
        ModelRenderer(template, cam, bad)


def test_views_without_normals_cover_the_same_pixels(template: Template) -> None:
    cam = Camera.from_fov(W, H, 60.0)
    params = _params(2)
    params[1, 5] = 0.4
    shaded = ModelRenderer(template, cam, params)
    plain = ModelRenderer(template, cam, params, normals=False)
    for i in range(2):
        a, b = shaded.view(i), plain.view(i)
        assert a.normals is not None and a.normals.shape == a.vertices.shape
        assert b.normals is None
        torch.testing.assert_close(b.vertices, a.vertices, rtol=0, atol=0)
        np.testing.assert_array_equal(b.mask(), a.mask())


def test_only_the_latest_view_keeps_its_rasterisation(template: Template) -> None:
    cam = Camera.from_fov(W, H, 60.0)
    renderer = ModelRenderer(template, cam, _params(2))
    first = renderer.view(0)
    m0 = first.mask()
    assert first.fragments is not None and renderer.rasterised == 1
    renderer.view(1).mask()
    assert renderer.rasterised == 2
    assert first._frags is None  # released when the pass moved on
    np.testing.assert_array_equal(renderer.view(0).mask(), m0)  # made again, and counted
    assert renderer.rasterised == 3


def test_given_vertices_replace_the_skinned_template(template: Template) -> None:
    """The surface stage's deformed vertices: views draw them, joints still follow params."""
    from torchcap.geometry.mesh import vertex_normals

    cam = Camera.from_fov(W, H, 60.0)
    params = _params(3)
    with torch.no_grad():
        skinned = template.pose(params.float())
    moved = skinned + torch.tensor([0.2, 0.0, 0.0])  # 20 cm to the right
    r = ModelRenderer(template, cam, params, vertices=moved.numpy())
    plain = ModelRenderer(template, cam, params)
    for i in range(3):
        v = r.view(i)
        torch.testing.assert_close(v.vertices, moved[i])
        torch.testing.assert_close(v.normals, vertex_normals(moved[i], template.faces))
        torch.testing.assert_close(v.joints2d, plain.view(i).joints2d)
        cols = np.nonzero(v.mask().any(0))[0]
        ref = np.nonzero(plain.view(i).mask().any(0))[0]
        assert cols.mean() > ref.mean() + 2  # drawn where the vertices are
    with pytest.raises(ShapeError, match="vertices must have shape"):
        ModelRenderer(template, cam, params, vertices=moved[:2].numpy())
