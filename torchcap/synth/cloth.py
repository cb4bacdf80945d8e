"""Known non-rigid clothing motion on top of skinning, for synthetic ground truth.

Skinning alone moves a template rigidly per bone; real clothing lags, sways and
wrinkles. :func:`cloth_offsets` adds a deformation of the size real cloth shows
(centimetres), smooth in time, that the surface stage has to recover:

``loose`` (a loose shirt)
    * the shirt stands off the body by :data:`LOOSE_INFLATE_M` along the normals;
    * its lower part lags the thorax: a damped spring (:func:`spring_lag`)
      driven by the thorax trajectory, growing towards the hem;
    * pose-dependent wrinkles: folds across the trunk when it bends or twists,
      rings along the upper arms when the elbows bend.

``skirt``
    * the thighs' surface flares outwards from the pelvis axis, more towards
      the hem;
    * it follows the mean of both legs rather than each leg (it bridges them);
    * it swings: a damped spring driven by the pelvis trajectory.

``none``
    no deformation.

Regions come from the skin weights (shirt: thorax and upper arms, plus the
pelvis above the hip line; skirt: thighs and the pelvis below it) and from
heights in the bind pose, so they work for any template rigged to the 16 joints.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from torchcap.errors import ConfigError
from torchcap.geometry.mesh import vertex_normals
from torchcap.rig.joints import JOINT_INDEX, NUM_JOINTS, PARAM_NAMES
from torchcap.rig.template import Template

CLOTH_LEVELS = ("none", "loose", "skirt")

LOOSE_INFLATE_M = 0.012
"""Stand-off of the loose shirt from the body, metres."""

LAG_LIMIT_M = 0.04
"""Largest lag of the shirt hem (soft saturation), metres."""

TRUNK_WRINKLE_M = 0.006
SLEEVE_WRINKLE_M = 0.005
WRINKLE_PERIOD_M = 0.05
"""Amplitude and wavelength of the wrinkles, metres."""

SKIRT_FLARE_M = 0.06
SKIRT_SWING_LIMIT_M = 0.07
SKIRT_BRIDGE = 0.6
SKIRT_LENGTH = 0.8
"""Skirt: flare at the hem, swing limit (metres), how far the hem follows the mean
of both legs (0..1), and its length as a fraction of the hip-to-knee height."""

SPRING_HZ = 1.3
SPRING_DAMPING = 0.25
SUBSTEPS = 8
"""The damped spring of the lag and swing: natural frequency, damping ratio,
integration sub-steps per frame."""


def spring_lag(target: torch.Tensor, fps: float, hz: float = SPRING_HZ,
               damping: float = SPRING_DAMPING) -> torch.Tensor:
    """How far a point on a damped spring lags a moving anchor.

    Integrates ``x'' = w^2 (a - x) + 2 zeta w (a' - x')`` (semi-implicit
    Euler, :data:`SUBSTEPS` per frame, anchor linear between frames), starting
    on the anchor with its velocity. The point follows an anchor moving at
    constant velocity exactly and lags when it accelerates: a constant
    acceleration ``alpha`` settles to a lag of ``-alpha / w^2``.

    Args:
        target: Anchor trajectory, shape ``(N, 3)``.
        fps: Frames per second.
        hz: Natural frequency of the spring.
        damping: Damping ratio ``zeta``.

    Returns:
        Lag ``x - a`` per frame, shape ``(N, 3)``.
    """
    a = target.double()
    n = a.shape[0]
    out = torch.zeros_like(a)
    if n < 2:
        return out.to(target.dtype)
    w = 2.0 * math.pi * hz
    h = 1.0 / (fps * SUBSTEPS)
    x = a[0].clone()
    v = (a[1] - a[0]) * fps
    for f in range(1, n):
        anchor_v = (a[f] - a[f - 1]) * fps
        for s in range(SUBSTEPS):
            anchor = a[f - 1] + (a[f] - a[f - 1]) * (s / SUBSTEPS)
            acc = w * w * (anchor - x) + 2.0 * damping * w * (anchor_v - v)
            v = v + h * acc
            x = x + h * v
        out[f] = x - a[f]
    return out.to(target.dtype)


def saturate(offset: torch.Tensor, limit: float) -> torch.Tensor:
    """Soft limit of vector lengths: ``o * L / sqrt(L^2 + |o|^2)`` (about ``o`` when small)."""
    norm2 = (offset * offset).sum(-1, keepdim=True)
    return offset * (limit / torch.sqrt(limit * limit + norm2))


def _smoothstep(x: torch.Tensor) -> torch.Tensor:
    t = x.clamp(0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def _regions(template: Template) -> dict[str, torch.Tensor]:
    """Per-vertex region weights and coordinates in the bind pose."""
    dense = template.skin_weights.to_dense(NUM_JOINTS)
    w = {name: dense[:, i] for name, i in JOINT_INDEX.items()}
    v = template.vertices
    joints = template.bind_joints.to(v)
    y = v[:, 1]  # +y down in the body frame
    pelvis_y = joints[JOINT_INDEX["pelvis"], 1]
    spine_y = joints[JOINT_INDEX["spine"], 1]
    knee_y = 0.5 * (joints[JOINT_INDEX["left_knee"], 1] + joints[JOINT_INDEX["right_knee"], 1])
    above_hips = _smoothstep((pelvis_y + 0.02 - y) / 0.04 + 0.5)
    shirt = (w["spine"] + w["left_shoulder"] + w["right_shoulder"] + w["pelvis"] * above_hips)
    hem = ((y - spine_y) / (pelvis_y + 0.02 - spine_y)).clamp(0.0, 1.0)
    sleeve = w["left_shoulder"] + w["right_shoulder"]
    along = torch.zeros_like(y)
    for side in ("left", "right"):
        s = joints[JOINT_INDEX[f"{side}_shoulder"]]
        e = joints[JOINT_INDEX[f"{side}_elbow"]]
        axis = (e - s) / (e - s).norm()
        along = along + w[f"{side}_shoulder"] * ((v - s) @ axis)
    depth = ((y - pelvis_y) / (knee_y - pelvis_y)).clamp(min=0.0) / SKIRT_LENGTH
    legs = w["left_hip"] + w["right_hip"] + w["pelvis"] * (1.0 - above_hips)
    skirt = legs * (1.0 - _smoothstep((depth - 1.0) / 0.15))
    return {"shirt": shirt.clamp(0.0, 1.0), "hem": hem, "sleeve": sleeve, "along": along,
            "left_sleeve": w["left_shoulder"], "right_sleeve": w["right_shoulder"],
            "skirt": skirt.clamp(0.0, 1.0), "depth": depth.clamp(0.0, 1.0), "y": y}


def _param(params: torch.Tensor, name: str) -> torch.Tensor:
    return params[:, PARAM_NAMES.index(name)]


def _mean_legs(params: torch.Tensor) -> torch.Tensor:
    """Pose with both thighs at the mean of the two and straight knees (a skirt's drape)."""
    out = params.clone()
    for dof in ("hip_flex", "hip_abduct", "hip_twist"):
        i, j = PARAM_NAMES.index(f"left_{dof}"), PARAM_NAMES.index(f"right_{dof}")
        mean = 0.5 * (params[:, i] + params[:, j])
        out[:, i] = mean
        out[:, j] = mean
    for side in ("left", "right"):
        out[:, PARAM_NAMES.index(f"{side}_knee_flex")] = 0.0
    return out


def cloth_offsets(
    template: Template,
    params: torch.Tensor,
    fps: float,
    level: str = "loose",
    seed: int = 0,
) -> torch.Tensor:
    """Per-frame cloth displacement of the posed template.

    Args:
        template: The template (its skin weights and bind pose define the regions).
        params: Pose parameters, shape ``(N, 33)``, in the frame the result is
            wanted in (the camera frame for synthetic sequences).
        fps: Frames per second (for the dynamics).
        level: One of :data:`CLOTH_LEVELS`.
        seed: Seeds the wrinkle phases.

    Returns:
        Displacements, shape ``(N, V, 3)``, to add to ``template.pose(params)``.

    Raises:
        ConfigError: If ``level`` is unknown.
    """
    if level not in CLOTH_LEVELS:
        raise ConfigError(f"unknown cloth level {level!r}; choose one of {', '.join(CLOTH_LEVELS)}")
    params = params.to(template.vertices.dtype)
    n, v = params.shape[0], template.num_vertices
    if level == "none":
        return params.new_zeros(n, v, 3)
    reg = _regions(template)
    fk = template.skeleton(params)
    posed = template.skinning(fk.transforms)
    normals = vertex_normals(posed, template.faces)
    rng = np.random.default_rng(seed)
    phase = float(rng.uniform(0.0, 2.0 * math.pi))
    if level == "loose":
        shirt = reg["shirt"][None, :, None]
        offset = normals * (LOOSE_INFLATE_M * shirt)
        lag = saturate(spring_lag(fk.joints[:, JOINT_INDEX["spine"]], fps), LAG_LIMIT_M)
        offset = offset + lag[:, None, :] * (shirt * reg["hem"][None, :, None] ** 1.5)
        bend = (_param(params, "spine_flex").abs() / 0.5 + _param(params, "spine_twist").abs()
                / 0.6 + _param(params, "spine_bend").abs() / 0.5).clamp(max=1.5)
        folds = torch.sin(2.0 * math.pi * reg["y"] / WRINKLE_PERIOD_M + phase)
        trunk = (reg["shirt"] - reg["sleeve"]).clamp(min=0.0) * folds
        offset = offset + normals * (TRUNK_WRINKLE_M * bend[:, None, None] * trunk[None, :, None])
        rings = torch.sin(2.0 * math.pi * reg["along"] / (0.8 * WRINKLE_PERIOD_M) + phase)
        elbow = torch.zeros(n, v, dtype=params.dtype)
        for side in ("left", "right"):
            flex = (_param(params, f"{side}_elbow_flex") / math.radians(120.0)).clamp(0.0, 1.0)
            elbow = elbow + flex[:, None] * reg[f"{side}_sleeve"][None, :]
        return offset + normals * (SLEEVE_WRINKLE_M * elbow * rings[None, :])[..., None]
    # skirt
    skirt = reg["skirt"][None, :, None]
    depth = reg["depth"][None, :, None]
    pelvis_rot = fk.transforms[:, JOINT_INDEX["pelvis"], :3, :3]
    up = -pelvis_rot[:, :, 1]  # the pelvis's -y axis
    rel = posed - fk.joints[:, None, JOINT_INDEX["pelvis"]]
    radial = rel - (rel * up[:, None]).sum(-1, keepdim=True) * up[:, None]
    radial = radial / radial.norm(dim=-1, keepdim=True).clamp_min(0.03)
    offset = radial * (SKIRT_FLARE_M * skirt * depth ** 1.5)
    mean_legs = template.pose(_mean_legs(params))
    offset = offset + (mean_legs - posed) * (SKIRT_BRIDGE * skirt * depth ** 2)
    swing = saturate(spring_lag(fk.joints[:, JOINT_INDEX["pelvis"]], fps), SKIRT_SWING_LIMIT_M)
    return offset + swing[:, None, :] * (skirt * depth ** 2)
