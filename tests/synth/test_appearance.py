"""Clothing colours and the fabric texture."""

from __future__ import annotations

import colorsys

import numpy as np
import pytest
import torch

from torchcap.camera.camera import Camera
from torchcap.errors import ShapeError
from torchcap.render.rasterize import rasterize
from torchcap.render.shading import shade
from torchcap.rig.joints import JOINT_INDEX, NUM_JOINTS
from torchcap.rig.template import Template
from torchcap.synth.appearance import (
    bystander_appearance,
    clothing_appearance,
    distinct_colors,
    fabric_texture,
    region_colors,
)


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


def _hsv(rgb) -> tuple[float, float, float]:
    return colorsys.rgb_to_hsv(*(float(c) for c in rgb))


def _clearly_different(a, b) -> bool:
    """Hue 60 degrees apart (both coloured) or value 0.25 apart, or a grey against a colour."""
    (h1, s1, v1), (h2, s2, v2) = _hsv(a), _hsv(b)
    hue = min(abs(h1 - h2), 1 - abs(h1 - h2)) >= 1 / 6 and min(s1, s2) >= 0.25
    return hue or abs(v1 - v2) >= 0.25 or abs(s1 - s2) >= 0.4


@pytest.mark.parametrize("seed", range(6))
def test_bystander_colours_differ_from_the_subject(seed: int) -> None:
    t = Template.default()
    subject = clothing_appearance(t, seed=0)
    avoid = np.stack(region_colors(t, subject.colors))
    look = bystander_appearance(t, seed, avoid)
    bare = Template(t.vertices, t.faces, t.skeleton, t.skin_weights)
    # the template's own colours are ignored: dressed by region like a colourless template
    torch.testing.assert_close(look.colors, bystander_appearance(bare, seed, avoid).colors)
    assert torch.equal(look.texcoords, subject.texcoords)
    for mine, theirs in zip(region_colors(t, look.colors), avoid, strict=True):
        assert _clearly_different(mine, theirs)
        assert distinct_colors(mine, theirs)
    assert not torch.equal(look.colors, bystander_appearance(t, seed + 10, avoid).colors)


def test_distinct_colors() -> None:
    assert distinct_colors((0.8, 0.2, 0.2), (0.2, 0.8, 0.2))  # hue
    assert distinct_colors((0.2, 0.2, 0.6), (0.5, 0.5, 0.9))  # value
    assert distinct_colors((0.5, 0.5, 0.5), (0.9, 0.3, 0.3))  # grey against red
    assert not distinct_colors((0.5, 0.5, 0.5), (0.55, 0.5, 0.5))
    assert not distinct_colors((0.8, 0.2, 0.2), (0.85, 0.3, 0.2))
