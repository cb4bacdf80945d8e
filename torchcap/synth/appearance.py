"""How a synthetic actor looks: clothing colours and fabric textures.

A template with vertex colours keeps them. One without (an imported body mesh)
is dressed by region, from its skin weights: a shirt on the thorax and upper
arms, trousers on the pelvis and legs, shoes on the feet, skin elsewhere, in
colours drawn from the seed.

On top, a solid texture evaluated per pixel at the bind-pose position of the
surface point (so it moves with the cloth): horizontal stripes on the shirt and
a fine twill on the trousers. The texture gives the later stages image detail to
track, and makes non-rigid motion visible.

Bystanders (:func:`bystander_appearance`) are always dressed by region, in
shirt and trousers colours drawn to differ clearly (:func:`distinct_colors`)
from the subject's.
"""

from __future__ import annotations

import colorsys
import dataclasses
import math
from collections.abc import Sequence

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

SHIRT_RANGE = (0.15, 0.9)
TROUSERS_RANGE = (0.1, 0.45)
BYSTANDER_SHIRT_RANGE = (0.08, 0.95)
BYSTANDER_TROUSERS_RANGE = (0.06, 0.7)
SHOES_RGB = (0.12, 0.1, 0.09)

MIN_HUE_DIFF = 1.0 / 6.0
"""Clearly different hues: 60 degrees apart (fraction of the colour circle)..."""
MIN_HUE_SATURATION = 0.25
"""...when both colours are at least this saturated (HSV); hue means little below."""
MIN_VALUE_DIFF = 0.25
"""Clearly different brightness: HSV values this far apart."""
MIN_SATURATION_DIFF = 0.4
"""Clearly different colourfulness: a grey against a saturated colour."""
COLOR_TRIES = 200
"""Draws of a bystander's colour before the most distinct one is taken."""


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
        shirt_rgb = torch.tensor(rng.uniform(*SHIRT_RANGE, 3), dtype=torch.float32)
        trousers_rgb = torch.tensor(rng.uniform(*TROUSERS_RANGE, 3), dtype=torch.float32)
        colors = _dress(template, skin, shirt_rgb, trousers_rgb)
    texcoords = torch.cat([template.vertices.float(), shirt[:, None], trousers[:, None]], -1)
    return Appearance(colors=colors, texcoords=texcoords, texture=fabric_texture)


def _dress(template: Template, skin: torch.Tensor, shirt_rgb: torch.Tensor,
           trousers_rgb: torch.Tensor) -> torch.Tensor:
    """Per-vertex albedo ``(V, 3)``: region weights times the region colours."""
    shirt, trousers, shoes = _regions(template)
    rest = (1.0 - shirt - trousers - shoes).clamp(min=0.0)
    return (shirt[:, None] * shirt_rgb + trousers[:, None] * trousers_rgb
            + shoes[:, None] * torch.tensor(SHOES_RGB) + rest[:, None] * skin).clamp(0.0, 1.0)


def region_colors(template: Template, colors: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
    """Mean shirt and trousers colours ``(3,)`` of per-vertex ``colors (V, 3)``.

    Each is the mean over the vertices weighted by that region's skin weight.
    """
    shirt, trousers, _ = _regions(template)
    c = colors.detach().double().cpu()

    def mean(w: torch.Tensor) -> np.ndarray:
        w = w.double()
        return ((w[:, None] * c).sum(0) / w.sum().clamp_min(1e-12)).numpy()

    return mean(shirt), mean(trousers)


def _hsv(rgb: Sequence[float] | np.ndarray) -> tuple[float, float, float]:
    r, g, b = (float(x) for x in np.clip(np.asarray(rgb, dtype=np.float64), 0.0, 1.0))
    return colorsys.rgb_to_hsv(r, g, b)


def _distinctness(rgb: np.ndarray, other: np.ndarray) -> float:
    """How clearly two colours differ, as a multiple of the thresholds (``>= 1``: clearly)."""
    h1, s1, v1 = _hsv(rgb)
    h2, s2, v2 = _hsv(other)
    hue = min(abs(h1 - h2), 1.0 - abs(h1 - h2)) / MIN_HUE_DIFF
    if min(s1, s2) < MIN_HUE_SATURATION:
        hue = 0.0
    return max(hue, abs(v1 - v2) / MIN_VALUE_DIFF, abs(s1 - s2) / MIN_SATURATION_DIFF)


def distinct_colors(rgb: Sequence[float] | np.ndarray, other: Sequence[float] | np.ndarray
                    ) -> bool:
    """Whether two RGB colours in ``[0, 1]`` differ clearly.

    Clearly: hues at least :data:`MIN_HUE_DIFF` apart (both saturated), values
    at least :data:`MIN_VALUE_DIFF` apart, or saturations :data:`MIN_SATURATION_DIFF`.

    Example:
        >>> distinct_colors((0.8, 0.1, 0.1), (0.1, 0.1, 0.8))
        True
        >>> distinct_colors((0.5, 0.5, 0.5), (0.52, 0.52, 0.52))
        False
    """
    return _distinctness(np.asarray(rgb, dtype=np.float64), np.asarray(other)) >= 1.0


def _mixing(template: Template) -> np.ndarray:
    """Weights ``(2, 4)`` of :func:`_dress`'s shirt, trousers, shoes and skin colours.

    Row 0 gives the mean shirt colour (:func:`region_colors`), row 1 the trousers'.
    """
    shirt, trousers, shoes = _regions(template)
    parts = torch.stack([shirt, trousers, shoes, (1.0 - shirt - trousers - shoes).clamp(min=0.0)])
    regions = torch.stack([shirt, trousers]).double()
    mix = regions @ parts.double().T / regions.sum(1, keepdim=True).clamp_min(1e-12)
    return mix.numpy()


def _distinct_draw(rng: np.random.Generator, mixing: np.ndarray, skin: np.ndarray,
                   avoid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Shirt and trousers colours whose region means differ clearly from ``avoid (K, 3)``.

    The most distinct of :data:`COLOR_TRIES` draws when none does.
    """
    best, best_score = (np.zeros(3), np.zeros(3)), -1.0
    for _ in range(COLOR_TRIES):
        shirt = rng.uniform(*BYSTANDER_SHIRT_RANGE, 3)
        trousers = rng.uniform(*BYSTANDER_TROUSERS_RANGE, 3)
        seen = mixing @ np.stack([shirt, trousers, np.asarray(SHOES_RGB), skin])  # (2, 3)
        score = min((_distinctness(c, a) for c in seen for a in avoid), default=math.inf)
        if score >= 1.0:
            return shirt, trousers
        if score > best_score:
            best, best_score = (shirt, trousers), score
    return best


def bystander_appearance(template: Template, seed: int,
                         avoid: Sequence[Sequence[float]] | np.ndarray = ()) -> Appearance:
    """A bystander's look: ``template`` dressed by region in colours unlike ``avoid``.

    The template's own vertex colours are ignored. The shirt and trousers
    colours are drawn (from ``seed``) until the mean colour of each region
    (:func:`region_colors`, where the regions blend) differs clearly
    (:func:`distinct_colors`) from every colour in ``avoid``, typically the
    subject's mean shirt and trousers colours.

    Args:
        template: The bystander's template.
        seed: Seeds the colours and skin tone.
        avoid: RGB colours ``(K, 3)`` in ``[0, 1]`` to stay clear of.

    Returns:
        The :class:`Appearance` (same texture and texture coordinates as
        :func:`clothing_appearance`).
    """
    shirt, trousers, _ = _regions(template)
    rng = np.random.default_rng([seed, 3])
    away = np.asarray(avoid, dtype=np.float64).reshape(-1, 3)
    skin = torch.tensor(SKIN_TONES[int(rng.integers(len(SKIN_TONES)))])
    shirt_rgb, trousers_rgb = _distinct_draw(rng, _mixing(template), skin.double().numpy(), away)
    colors = _dress(template, skin, torch.tensor(shirt_rgb, dtype=torch.float32),
                    torch.tensor(trousers_rgb, dtype=torch.float32))
    texcoords = torch.cat([template.vertices.float(), shirt[:, None], trousers[:, None]], -1)
    return Appearance(colors=colors, texcoords=texcoords, texture=fabric_texture)
