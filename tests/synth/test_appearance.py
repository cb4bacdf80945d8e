"""Clothing colours and the fabric texture."""

from __future__ import annotations

import pytest
import torch

from torchcap.camera.camera import Camera
from torchcap.errors import ShapeError
from torchcap.render.rasterize import rasterize
from torchcap.render.shading import shade
from torchcap.rig.joints import JOINT_INDEX, NUM_JOINTS
from torchcap.rig.template import Template
from torchcap.synth.appearance import clothing_appearance, fabric_texture


def test_template_colours_are_kept() -> None:
    t = Template.default()
    look = clothing_appearance(t, seed=0)
    assert torch.equal(look.colors, t.vertex_colors.float())
    assert look.texcoords.shape == (t.num_vertices, 5)


def test_colourless_template_is_dressed_by_region() -> None:
    t = Template.default()
    bare = Template(t.vertices, t.faces, t.skeleton, t.skin_weights)
    look = clothing_appearance(bare, seed=4)
    top = bare.skin_weights.to_dense(NUM_JOINTS).argmax(1)
    head = look.colors[top == JOINT_INDEX["head"]].mean(0)
    chest = look.colors[top == JOINT_INDEX["spine"]].mean(0)
    assert float((head - chest).abs().max()) > 0.05
    assert not torch.equal(look.colors, clothing_appearance(bare, seed=5).colors)
    assert torch.equal(look.colors, clothing_appearance(bare, seed=4).colors)


def test_fabric_texture_only_touches_clothes() -> None:
    coords = torch.zeros(50, 5)
    coords[:, 1] = torch.linspace(0.0, 0.2, 50)
    albedo = torch.full((50, 3), 0.5)
    assert torch.equal(fabric_texture(coords, albedo), albedo)  # skin: unchanged
    coords[:, 3] = 1.0  # shirt: stripes along the height
    striped = fabric_texture(coords, albedo)
    assert float(striped.min()) < 0.42 and float(striped.max()) > 0.49


def test_shade_texture_needs_texcoords() -> None:
    verts = torch.tensor([[-1.0, -1.0, 3.0], [1.0, -1.0, 3.0], [0.0, 1.0, 3.0]])
    faces = torch.tensor([[0, 1, 2]])
    cam = Camera.from_fov(16, 16, 60.0)
    frags = rasterize(verts, faces, cam)
    with pytest.raises(ShapeError, match="texture needs texcoords"):
        shade(frags, verts, faces, texture=fabric_texture)
    dark = shade(frags, verts, faces, (1.0, 1.0, 1.0), texcoords=torch.zeros(3, 5),
                 texture=lambda c, a: a * 0.5)
    light = shade(frags, verts, faces, (1.0, 1.0, 1.0))
    m = frags.mask
    torch.testing.assert_close(dark[m], light[m] * 0.5)
