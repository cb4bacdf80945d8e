"""How a synthetic actor looks: clothing colours and fabric textures.

A template with vertex colours keeps them. One without (an imported body mesh)
is dressed by region, from its skin weights: a shirt on the thorax and upper
arms, trousers on the pelvis and legs, shoes on the feet, skin elsewhere, in
colours drawn from the seed.

On top, a solid texture evaluated per pixel at the bind-pose position of the
surface point (so it moves with the cloth): horizontal stripes on the shirt and
a fine twill on the trousers. The texture gives the later stages image detail to
track, and makes non-rigid motion visible.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import torch

from torchcap.render.shading import Texture
from torchcap.rig.joints import JOINT_INDEX, NUM_JOINTS
from torchcap.rig.template import Template

STRIPE_PERIOD_M = 0.04
TWILL_PERIOD_M = 0.012
STRIPE_CONTRAST = 0.22
TWILL_CONTRAST = 0.08

SKIN_TONES = ((0.87, 0.72, 0.62), (0.76, 0.57, 0.45), (0.55, 0.38, 0.28), (0.93, 0.80, 0.71))


@dataclasses.dataclass(frozen=True)
class Appearance:
    """Inputs of :func:`torchcap.render.shading.shade` for the actor.

    Attributes:
        colors: Per-vertex albedo ``(V, 3)``.
        texcoords: ``(V, 5)``: bind-pose position, shirt weight, trousers weight.
        texture: The procedural texture over those coordinates.
    """

    colors: torch.Tensor
    texcoords: torch.Tensor
    texture: Texture


def _regions(template: Template) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    dense = template.skin_weights.to_dense(NUM_JOINTS)

    def weight(*names: str) -> torch.Tensor:
        return sum((dense[:, JOINT_INDEX[n]] for n in names), torch.zeros(dense.shape[0]))

    shirt = weight("spine", "left_shoulder", "right_shoulder")
    trousers = weight("pelvis", "left_hip", "right_hip", "left_knee", "right_knee")
    shoes = weight("left_ankle", "right_ankle")
    return shirt, trousers, shoes


def fabric_texture(coords: torch.Tensor, albedo: torch.Tensor) -> torch.Tensor:
    """Stripes where the shirt weight is high, twill where the trousers weight is.

    Args:
        coords: ``(M, 5)``: bind-pose position, shirt weight, trousers weight.
        albedo: ``(M, 3)`` albedo.

    Returns:
        Textured albedo ``(M, 3)``.
    """
    p, shirt, trousers = coords[:, :3], coords[:, 3:4], coords[:, 4:5]
    stripes = 0.5 + 0.5 * torch.tanh(4.0 * torch.sin(2.0 * math.pi * p[:, 1:2] / STRIPE_PERIOD_M))
    twill = torch.sin(2.0 * math.pi * (p[:, 0:1] + p[:, 1:2] + p[:, 2:3]) / TWILL_PERIOD_M)
    factor = (1.0 - STRIPE_CONTRAST * shirt * stripes) * (1.0 + TWILL_CONTRAST * trousers * twill)
    return albedo * factor


def clothing_appearance(template: Template, seed: int = 0) -> Appearance:
    """Colours, texture coordinates and texture of ``template`` (see the module docstring)."""
    shirt, trousers, shoes = _regions(template)
    if template.vertex_colors is not None:
        colors = template.vertex_colors.float()
    else:
        rng = np.random.default_rng([seed, 2])
        skin = torch.tensor(SKIN_TONES[int(rng.integers(len(SKIN_TONES)))])
        shirt_rgb = torch.tensor(rng.uniform(0.15, 0.9, 3), dtype=torch.float32)
        trousers_rgb = torch.tensor(rng.uniform(0.1, 0.45, 3), dtype=torch.float32)
        shoes_rgb = torch.tensor([0.12, 0.1, 0.09])
        rest = (1.0 - shirt - trousers - shoes).clamp(min=0.0)
        colors = (shirt[:, None] * shirt_rgb + trousers[:, None] * trousers_rgb
                  + shoes[:, None] * shoes_rgb + rest[:, None] * skin).clamp(0.0, 1.0)
    texcoords = torch.cat([template.vertices.float(), shirt[:, None], trousers[:, None]], -1)
    return Appearance(colors=colors, texcoords=texcoords, texture=fabric_texture)
