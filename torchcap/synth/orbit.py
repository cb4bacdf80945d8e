"""Synthetic orbit videos: a still actor, a handheld camera circling them once.

MonoPerfCap builds the actor's template from a video in which the actor stands
still in a T-pose (or an A-pose) while a handheld camera goes once around them.
:func:`synthesize_orbit` (``torchcap synth --orbit``) renders such a video with
its ground truth, for developing and scoring template acquisition (structure
from motion, visual hull, rigging). It writes into a folder (formats in
docs/formats.md): ``video.mp4`` (mp4v), ``template.npz`` (``Template.save``),
``camera.json`` (the intrinsics, ``Camera.save``) and ``orbit_gt.npz`` (the
posed mesh, joints and pose, the camera of every frame and the silhouettes).

**World frame** (as the exports' and glTF's): metres, right-handed, ``+y`` up,
the floor at ``y = 0``; the actor stands at the origin (the pelvis joint
straight above it, the soles on the floor) facing ``+z``, their left towards
``+x``. The pose parameters are in this frame: ``Template.pose(params)`` is
the posed mesh and ``Template.skeleton(params).joints`` the joints, in world
coordinates (the root rotation is the body frame turned upright,
``(x, y, z) -> (x, -y, -z)``, i.e. axis-angle ``(pi, 0, 0)``).

**Pose**: ``tpose`` is the canonical T-pose (every joint angle zero: arms
horizontal out to the sides, legs straight); ``apose`` lowers both arms by
:data:`APOSE_ARM_DEG` in the frontal plane (``shoulder_raise``). Both lie within
the joint limits (checked).

**Camera** (:func:`orbit_cameras`): the orbit angle about the vertical axis is
measured from ``+z`` (in front of the actor) towards ``+x`` (right-hand rule
about ``+y``, counter-clockwise seen from above). Frame ``f`` of ``N`` sits at
``s = f / N`` of one loop, from a start angle and in a direction drawn from the
seed, at a speed that varies smoothly (the loop closes between the last frame
and the first). The camera stands at about ``radius`` metres from the vertical
axis, at a height drawn in :data:`CAMERA_HEIGHT_RANGE_M`, with a handheld
wobble of radius, height, pan, tilt and roll (sums of a few low-frequency sines
with random phases; amplitudes :data:`WOBBLE_RADIUS_M` ...). It aims at the
middle of the actor as seen from the camera (the centre of the range of
directions to the actor's vertices, horizontally and vertically), plus the
wobble. The intrinsics
are a phone's main camera in landscape video (:data:`DEFAULT_ORBIT_FOV_DEG`,
square pixels, principal point at the image centre).

**Scene**: the actor in the textured clothing of :mod:`torchcap.synth.appearance`
(lit by a directional light fixed in the world, so every view agrees), inside
a closed room (:class:`Room`: a tiled floor, four plastered walls hung with
patterned posters, a ceiling with lamps), ray-cast per pixel from a texture
atlas fixed in the world, with baked soft lighting and a contact shadow under
the actor. Mild Gaussian sensor noise as in :func:`~torchcap.synth.synthesize`.
Everything is deterministic for a given seed.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import math
import os
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch

from torchcap.atomic import atomic_path
from torchcap.camera.camera import Camera
from torchcap.errors import ConfigError, InputFileError, RigError
from torchcap.geometry.mesh import vertex_normals
from torchcap.io.masks import pack_masks
from torchcap.io.video import open_video_writer
from torchcap.render.rasterize import rasterize
from torchcap.render.shading import shade
from torchcap.rig.joints import JOINT_NAMES, NUM_PARAMS, PARAM_NAMES
from torchcap.rig.template import Template
from torchcap.synth.appearance import clothing_appearance
from torchcap.synth.scene import check_size, transform_params

__all__ = [
    "APOSE_ARM_DEG",
    "ORBIT_POSES",
    "OrbitCameras",
    "OrbitOptions",
    "Room",
    "make_room",
    "orbit_cameras",
    "orbit_pose_params",
    "pixel_rays",
    "synthesize_orbit",
]

ORBIT_POSES = ("tpose", "apose")
"""The actor's still poses: arms horizontal (``tpose``) or lowered (``apose``)."""

APOSE_ARM_DEG = 45.0
"""How far the A-pose lowers each arm from the horizontal, degrees (``shoulder_raise``)."""

DEFAULT_ORBIT_SIZE = (1920, 1080)
DEFAULT_ORBIT_FRAMES = 300
DEFAULT_ORBIT_FPS = 30.0
DEFAULT_RADIUS_M = 2.5
DEFAULT_ORBIT_FOV_DEG = 72.0
"""Horizontal field of view: a phone's main camera (24 mm equivalent) in landscape video.

At 2.5 m a landscape 60 degrees sees only 1.6 m from top to bottom, less than a
1.75 m actor; 72 degrees frames actors up to about 1.8 m tall."""

DEFAULT_ORBIT_NOISE = 0.01
"""Sensor noise: standard deviation of Gaussian noise on ``[0, 1]`` intensities."""

MIN_ORBIT_FRAMES = 8
MAX_ORBIT_FRAMES = 10000
MAX_RADIUS_M = 50.0

CAMERA_HEIGHT_RANGE_M = (1.2, 1.7)
"""The camera's mean height above the floor is drawn in this range, metres."""

WOBBLE_RADIUS_M = 0.04
WOBBLE_HEIGHT_M = 0.03
WOBBLE_PAN_DEG = 1.5
WOBBLE_TILT_DEG = 1.0
WOBBLE_ROLL_DEG = 1.0
"""Peak handheld wobble of the camera's distance, height and aim."""

WOBBLE_POSITION_HZ = (0.1, 0.5)
WOBBLE_AIM_HZ = (0.2, 1.0)
"""Frequency ranges of the wobble's sines (the position sways slower than the aim)."""

SPEED_VARIATION = ((0.15, 0.3), (0.05, 0.15))
"""Ranges of the two harmonics' amplitudes of the orbit speed relative to its mean."""

ROOM_MARGIN_M = 2.0
"""The walls stand this far beyond the orbit's radius (the room is a square box)."""

ROOM_HEIGHT_M = 3.0
"""Floor to ceiling, metres."""

MAX_ATLAS_TEXELS = 2400
"""Texels across the floor at most (bounds the texture atlas for large rooms)."""

RENDER_THREADS = 1
"""torch threads while rendering (restored afterwards). The per-frame tensors are small, and
two threads on 2 cores shared with other processes spin: at a load of 4-5, 1.4-1.6 s per
1080p frame with two threads against 0.33-0.42 s with one (measured)."""

MAX_FRAMING_POINTS = 2000
"""At most this many of the actor's points (evenly thinned) set each frame's aim."""

_NEAR_M = 0.05


@dataclasses.dataclass(frozen=True)
class OrbitOptions:
    """Options of :func:`synthesize_orbit` (the ``torchcap synth --orbit`` flags).

    Attributes:
        frames: Number of frames, at least :data:`MIN_ORBIT_FRAMES`.
        fps: Frame rate.
        size: ``(W, H)`` in pixels, both even (the mp4 encoder rounds odd sizes down).
        radius_m: Mean distance of the camera from the actor's vertical axis, metres.
        pose: One of :data:`ORBIT_POSES`.
        seed: Random seed.
        fov_deg: Horizontal field of view, degrees.
        noise: Sensor noise standard deviation (intensities in ``[0, 1]``).
    """

    frames: int = DEFAULT_ORBIT_FRAMES
    fps: float = DEFAULT_ORBIT_FPS
    size: tuple[int, int] = DEFAULT_ORBIT_SIZE
    radius_m: float = DEFAULT_RADIUS_M
    pose: str = "tpose"
    seed: int = 0
    fov_deg: float = DEFAULT_ORBIT_FOV_DEG
    noise: float = DEFAULT_ORBIT_NOISE

    def check(self) -> None:
        """Raise :class:`ConfigError` on an out-of-range option."""
        check_size(self.size)
        if isinstance(self.frames, bool) or not isinstance(self.frames, int) or not (
                MIN_ORBIT_FRAMES <= self.frames <= MAX_ORBIT_FRAMES):
            raise ConfigError(f"--frames {self.frames} is out of range for an orbit; use "
                              f"{MIN_ORBIT_FRAMES}..{MAX_ORBIT_FRAMES}")
        if not (isinstance(self.fps, (int, float)) and math.isfinite(self.fps)
                and 1.0 <= self.fps <= 240.0):
            raise ConfigError(f"--fps {self.fps:g} is out of range; use 1..240")
        if not (isinstance(self.radius_m, (int, float)) and math.isfinite(self.radius_m)
                and 0.0 < self.radius_m <= MAX_RADIUS_M):
            raise ConfigError(f"--radius {self.radius_m:g} is out of range; use a distance in "
                              f"(0, {MAX_RADIUS_M:g}] metres")
        if self.pose not in ORBIT_POSES:
            raise ConfigError(f"--orbit-pose {self.pose!r} is unknown; choose one of "
                              f"{', '.join(ORBIT_POSES)}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError(f"--seed must be a non-negative integer, got {self.seed!r}")
        if not (isinstance(self.fov_deg, (int, float)) and math.isfinite(self.fov_deg)
                and 10.0 <= self.fov_deg <= 120.0):
            raise ConfigError(f"--fov {self.fov_deg:g} is out of range; use 10..120 degrees")
        if not (isinstance(self.noise, (int, float)) and math.isfinite(self.noise)
                and 0.0 <= self.noise <= 0.5):
            raise ConfigError(f"--noise {self.noise:g} is out of range; use 0..0.5")


# ----------------------------------------------------------------------------- the actor

def orbit_pose_params(template: Template, pose: str = "tpose") -> torch.Tensor:
    """The actor's still pose in the orbit's world frame (module docstring).

    Args:
        template: The actor.
        pose: One of :data:`ORBIT_POSES`.

    Returns:
        ``params (33,)`` float64: the pelvis straight above the origin with the
        lowest vertex on the floor ``y = 0``, facing ``+z``, ``y`` up.

    Raises:
        ConfigError: If ``pose`` is unknown.
        RigError: If the pose lies outside the template's joint limits.

    Example:
        >>> from torchcap.rig.template import Template
        >>> params = orbit_pose_params(Template.default(), "apose")
        >>> [round(float(v), 3) for v in params[3:6]]
        [3.142, 0.0, 0.0]
    """
    if pose not in ORBIT_POSES:
        raise ConfigError(f"--orbit-pose {pose!r} is unknown; choose one of "
                          f"{', '.join(ORBIT_POSES)}")
    body = torch.zeros(1, NUM_PARAMS, dtype=torch.float64)
    if pose == "apose":
        for side in ("left", "right"):
            body[0, PARAM_NAMES.index(f"{side}_shoulder_raise")] = -math.radians(APOSE_ARM_DEG)
    skeleton = template.skeleton
    lower, upper = skeleton.lower.double(), skeleton.upper.double()
    outside = ((body[0] < lower - 1e-9) | (body[0] > upper + 1e-9)).nonzero().flatten()
    if outside.numel():
        names = ", ".join(PARAM_NAMES[int(i)] for i in outside)
        raise RigError(f"the {pose} lies outside the joint limits at {names}")
    with torch.no_grad():
        lowest = float(template.pose(body.to(template.vertices.dtype))[0, :, 1].max())
    upright = torch.diag(torch.tensor([1.0, -1.0, -1.0], dtype=torch.float64))
    params = transform_params(body, upright, torch.tensor([0.0, lowest, 0.0],
                                                          dtype=torch.float64))
    return params[0]


# ---------------------------------------------------------------------------- the camera

@dataclasses.dataclass(frozen=True)
class OrbitCameras:
    """The camera of every frame of an orbit (world frame of the module docstring).

    Attributes:
        rotation: World-to-camera rotations ``(N, 3, 3)`` (OpenCV camera axes).
        translation: ``(N, 3)``: ``p_cam = R p_world + t``.
        centres: Camera centres ``(N, 3)``, ``-R^T t``.
        angles: Orbit angle of each frame ``(N,)``, radians, unwrapped (monotonic).
        radius: Horizontal distance of each centre from the ``y`` axis ``(N,)``, metres.
        start_deg: The start angle, degrees in ``[0, 360)``.
        direction: ``+1`` counter-clockwise seen from above, ``-1`` clockwise.
    """

    rotation: np.ndarray
    translation: np.ndarray
    centres: np.ndarray
    angles: np.ndarray
    radius: np.ndarray
    start_deg: float
    direction: int


def _wobble(rng: np.random.Generator, times: np.ndarray, amplitude: float,
            hz: tuple[float, float], terms: int = 3) -> np.ndarray:
    """A smooth random signal: ``terms`` sines with random phases, peak at most ``amplitude``."""
    freqs = rng.uniform(*hz, terms)
    phases = rng.uniform(0.0, 2.0 * math.pi, terms)
    weights = rng.uniform(0.5, 1.0, terms)
    weights *= amplitude / weights.sum()
    return (weights * np.sin(2.0 * math.pi * freqs * times[:, None] + phases)).sum(-1)


def _axis_rotation(axis: int, angle: np.ndarray) -> np.ndarray:
    """Rotations ``(N, 3, 3)`` by ``angle (N,)`` radians about coordinate axis ``axis``."""
    c, s = np.cos(angle), np.sin(angle)
    out = np.zeros((angle.shape[0], 3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    out[:, axis, axis] = 1.0
    out[:, i, i], out[:, i, j], out[:, j, i], out[:, j, j] = c, -s, s, c
    return out


def orbit_cameras(num_frames: int, fps: float, radius_m: float, seed: int,
                  points: np.ndarray) -> OrbitCameras:
    """The handheld orbit of the module docstring, framing ``points``.

    Args:
        num_frames: ``N``.
        fps: Frame rate (the wobble's sines are in seconds).
        radius_m: Mean horizontal distance from the ``y`` axis, metres.
        seed: Random seed (start angle, direction, height, speed and wobble).
        points: The actor's points ``(P, 3)``, world frame (e.g. its vertices);
            each frame aims at the middle of their range of directions, horizontally
            and vertically, before the wobble.

    Returns:
        The :class:`OrbitCameras`.

    Example:
        >>> actor = np.array([[0.0, 0.0, 0.0], [0.0, 1.75, 0.0]])
        >>> cams = orbit_cameras(12, 30.0, 2.5, seed=1, points=actor)
        >>> cams.rotation.shape, bool(np.allclose(cams.radius, 2.5, atol=0.05))
        ((12, 3, 3), True)
    """
    rng = np.random.default_rng([seed, 21])
    n = int(num_frames)
    start = float(rng.uniform(0.0, 2.0 * math.pi))
    direction = 1 if rng.random() < 0.5 else -1
    height = float(rng.uniform(*CAMERA_HEIGHT_RANGE_M))
    s = np.arange(n, dtype=np.float64) / n
    g = s.copy()  # fraction of the loop: g(0) = 0, g(1) = 1, g' > 0
    for k, amp_range in enumerate(SPEED_VARIATION, start=1):
        amp = float(rng.uniform(*amp_range)) * (1.0 if rng.random() < 0.5 else -1.0)
        phase = float(rng.uniform(0.0, 2.0 * math.pi))
        g += amp * (np.sin(2.0 * math.pi * k * s + phase) - math.sin(phase)) / (2.0 * math.pi * k)
    angles = start + direction * 2.0 * math.pi * g
    times = np.arange(n, dtype=np.float64) / float(fps)
    radius = radius_m + _wobble(rng, times, WOBBLE_RADIUS_M, WOBBLE_POSITION_HZ)
    heights = height + _wobble(rng, times, WOBBLE_HEIGHT_M, WOBBLE_POSITION_HZ)
    pan = np.radians(_wobble(rng, times, WOBBLE_PAN_DEG, WOBBLE_AIM_HZ))
    tilt = np.radians(_wobble(rng, times, WOBBLE_TILT_DEG, WOBBLE_AIM_HZ))
    roll = np.radians(_wobble(rng, times, WOBBLE_ROLL_DEG, WOBBLE_AIM_HZ))

    centres = np.stack([radius * np.sin(angles), heights, radius * np.cos(angles)], -1)
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    pts = pts[::max(1, pts.shape[0] // MAX_FRAMING_POINTS)]
    rays = pts[None] - centres[:, None]  # (N, P, 3)
    # Aim at the middle of the actor's range of directions: azimuth about the
    # direction to the axis (no wrap-around: the actor is in front), then elevation.
    towards = np.arctan2(-centres[:, 0], -centres[:, 2])
    azimuth = np.angle(np.exp(1j * (np.arctan2(rays[..., 0], rays[..., 2]) - towards[:, None])))
    yaw = towards + 0.5 * (azimuth.min(1) + azimuth.max(1))
    elevation = np.arctan2(rays[..., 1], np.hypot(rays[..., 0], rays[..., 2]))
    pitch = 0.5 * (elevation.min(1) + elevation.max(1))
    forward = np.stack([np.sin(yaw) * np.cos(pitch), np.sin(pitch), np.cos(yaw) * np.cos(pitch)],
                       -1)
    down = np.array([0.0, -1.0, 0.0])
    right = np.cross(down, forward)
    right /= np.linalg.norm(right, axis=-1, keepdims=True)
    cam_down = np.cross(forward, right)
    look = np.stack([right, cam_down, forward], 1)  # rows: camera axes in world coordinates
    shake = _axis_rotation(2, roll) @ _axis_rotation(0, tilt) @ _axis_rotation(1, pan)
    rotation = shake @ look
    translation = -np.einsum("nij,nj->ni", rotation, centres)
    return OrbitCameras(rotation=rotation, translation=translation, centres=centres,
                        angles=angles, radius=radius, start_deg=math.degrees(start) % 360.0,
                        direction=direction)


# ------------------------------------------------------------------------------ the room

def _noise(rng: np.random.Generator, size_m: tuple[float, float], cell_m: float,
           texel_m: float) -> np.ndarray:
    """Smooth noise in ``[0, 1]`` over ``size_m = (h, w)`` metres at ``texel_m``.

    The random grid has one value per ``cell_m``, so the draws (and the noise in
    metres) do not depend on the texel size.
    """
    gh, gw = (int(math.ceil(d / cell_m)) + 3 for d in size_m)
    grid = rng.random((gh, gw)).astype(np.float32)
    scale = cell_m / texel_m
    big_w, big_h = max(1, round(gw * scale)), max(1, round(gh * scale))
    interp = cv2.INTER_CUBIC if scale >= 1.0 else cv2.INTER_AREA
    big = cv2.resize(grid, (big_w, big_h), interpolation=interp)
    off = max(0, round(scale))
    h, w = (max(1, round(d / texel_m)) for d in size_m)
    out = big[off:off + h, off:off + w]
    if out.shape != (h, w):
        out = cv2.resize(big, (w, h), interpolation=cv2.INTER_LINEAR)
    return np.clip(out, 0.0, 1.0)


def _octaves(rng: np.random.Generator, size_m: tuple[float, float], coarse_m: float,
             texel_m: float, octaves: int = 4) -> np.ndarray:
    """Fractal noise in ``[0, 1]``: :func:`_noise` from ``coarse_m`` cells, halving each octave."""
    total = np.zeros((max(1, round(size_m[0] / texel_m)), max(1, round(size_m[1] / texel_m))),
                     dtype=np.float32)
    weight = 0.0
    for k in range(octaves):
        w = 0.5 ** k
        total += w * _noise(rng, size_m, coarse_m * 0.5 ** k, texel_m)
        weight += w
    return total / weight


def _speckle(rng: np.random.Generator, size_m: tuple[float, float], texel_m: float
             ) -> np.ndarray:
    """Small blots about a centimetre wide (``0..1``): fine detail for feature detectors."""
    return np.clip((_noise(rng, size_m, 0.015, texel_m) - 0.62) * 8.0, 0.0, 1.0)


def _poster(rng: np.random.Generator, size_m: tuple[float, float], texel_m: float
            ) -> np.ndarray:
    """A patterned picture ``(h, w, 3)``: blotches, stripes, a checker or discs, framed."""
    h, w = (max(2, round(d / texel_m)) for d in size_m)
    c1, c2 = rng.uniform(0.05, 0.95, 3), rng.uniform(0.05, 0.95, 3)
    kind = int(rng.integers(4))
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32) * texel_m
    if kind == 0:
        mix = _octaves(rng, size_m, 0.2, texel_m)
    elif kind == 1:
        angle, period = rng.uniform(0.0, math.pi), rng.uniform(0.04, 0.15)
        phase = (xx * math.cos(angle) + yy * math.sin(angle)) / period
        mix = (np.sin(2.0 * math.pi * phase) > 0).astype(np.float32)
    elif kind == 2:
        cell = rng.uniform(0.05, 0.15)
        mix = ((np.floor(xx / cell) + np.floor(yy / cell)) % 2).astype(np.float32)
    else:
        mix = np.zeros((h, w), dtype=np.float32)
        for _ in range(int(rng.integers(6, 16))):
            cy, cx = rng.uniform(0, size_m[0]), rng.uniform(0, size_m[1])
            r = rng.uniform(0.03, 0.2)
            mix = np.where((yy - cy) ** 2 + (xx - cx) ** 2 < r * r, float(rng.random()), mix)
    img = (c1 * (1.0 - mix[..., None]) + c2 * mix[..., None]).astype(np.float32)
    img *= (0.85 + 0.3 * _noise(rng, size_m, 0.03, texel_m))[..., None]
    border = max(1, round(0.02 / texel_m))
    frame_rgb = rng.uniform(0.05, 0.4, 3)
    img[:border], img[-border:], img[:, :border], img[:, -border:] = (frame_rgb,) * 4
    return img


def _floor_texture(rng: np.random.Generator, half: float, texel_m: float) -> np.ndarray:
    size = (2.0 * half, 2.0 * half)
    n = max(1, round(size[0] / texel_m))
    coords = (np.arange(n, dtype=np.float32) + 0.5) * texel_m - half
    zz, xx = np.meshgrid(coords, coords, indexing="ij")
    tile = float(rng.uniform(0.4, 0.6))
    ti, tj = np.floor(xx / tile).astype(np.int64), np.floor(zz / tile).astype(np.int64)
    tiles = int(math.ceil(half / tile)) + 1
    shades = rng.uniform(0.75, 1.2, (2 * tiles + 1, 2 * tiles + 1)).astype(np.float32)
    tint = rng.uniform(0.9, 1.1, (2 * tiles + 1, 2 * tiles + 1, 3)).astype(np.float32)
    base = rng.uniform(0.35, 0.6, 3).astype(np.float32)
    rgb = base * shades[ti + tiles, tj + tiles, None] * tint[ti + tiles, tj + tiles]
    rgb *= (0.7 + 0.45 * _octaves(rng, size, 0.3, texel_m))[..., None]
    rgb *= (1.0 - 0.12 * _speckle(rng, size, texel_m))[..., None]
    u, v = xx / tile, zz / tile
    grout = np.minimum(np.abs(u - np.round(u)), np.abs(v - np.round(v))) * tile < 0.006
    rgb[grout] = base * 0.45
    for _ in range(int(rng.integers(2, 5))):  # rugs, away from the actor's feet
        rh, rw = rng.uniform(0.6, 1.4, 2)
        cx, cz = (rng.choice([-1.0, 1.0]) * rng.uniform(0.8, max(0.9, half - rw)),
                  rng.uniform(-half + rh, half - rh))
        rug = _poster(rng, (rh, rw), texel_m)
        i0, j0 = round((cz - rh / 2 + half) / texel_m), round((cx - rw / 2 + half) / texel_m)
        i0, j0 = max(0, i0), max(0, j0)
        part = rug[:n - i0, :n - j0]
        rgb[i0:i0 + part.shape[0], j0:j0 + part.shape[1]] = part
    r2 = xx ** 2 + zz ** 2
    light = 0.8 + 0.2 * np.exp(-r2 / (half * half))  # a lamp above the middle
    shadow = 1.0 - 0.45 * np.exp(-r2 / (2.0 * 0.3 ** 2))  # contact shadow under the actor
    return np.asarray(rgb * (light * shadow)[..., None], dtype=np.float32)


def _wall_texture(rng: np.random.Generator, half: float, height: float, texel_m: float
                  ) -> np.ndarray:
    size = (height, 2.0 * half)
    grey = rng.uniform(0.55, 0.85)
    base = (grey * (1.0 + rng.uniform(-0.15, 0.15, 3))).astype(np.float32)
    rgb = base * (0.75 + 0.35 * _octaves(rng, size, 0.5, texel_m, octaves=6))[..., None]
    rgb *= (1.0 - 0.15 * _speckle(rng, size, texel_m))[..., None]
    h, w = rgb.shape[:2]
    # Posters at random places along the wall (overlaps are fine: more structure).
    for _ in range(int(rng.integers(5, 9)) * max(1, round(half / 4.5))):
        ph, pw = rng.uniform(0.3, 1.1), rng.uniform(0.3, 1.3)
        y0 = rng.uniform(0.35, max(0.4, height - ph - 0.2))  # metres below the ceiling
        x0 = rng.uniform(0.1, max(0.2, 2.0 * half - pw - 0.1))
        img = _poster(rng, (ph, pw), texel_m)
        i0, j0 = round(y0 / texel_m), round(x0 / texel_m)
        part = img[:h - i0, :w - j0]
        rgb[i0:i0 + part.shape[0], j0:j0 + part.shape[1]] = part
    board = max(1, round(0.1 / texel_m))
    rgb[h - board:] = base * 0.45 * (0.9 + 0.2 * _noise(rng, (0.1, size[1]), 0.05, texel_m)
                                     [:board, :w, None])
    rows = (np.arange(h, dtype=np.float32) + 0.5) * texel_m  # below the ceiling
    cols = (np.arange(w, dtype=np.float32) + 0.5) * texel_m
    corner = np.minimum(cols, 2.0 * half - cols)
    light = (1.0 - 0.2 * rows / height)[:, None] * (1.0 - 0.2 * np.exp(-corner / 0.4))[None, :]
    gain = float(rng.uniform(0.85, 1.0))
    return np.asarray(rgb * (gain * light)[..., None], dtype=np.float32)


def _ceiling_texture(rng: np.random.Generator, half: float, texel_m: float) -> np.ndarray:
    size = (2.0 * half, 2.0 * half)
    base = rng.uniform(0.75, 0.9, 3).astype(np.float32)
    rgb = base * (0.85 + 0.2 * _octaves(rng, size, 0.4, texel_m))[..., None]
    n = rgb.shape[0]
    for _ in range(int(rng.integers(3, 7))):
        cx, cz = rng.uniform(0.3, 2.0 * half - 0.3, 2)
        r = max(1, round(rng.uniform(0.1, 0.25) / texel_m))
        cv2.circle(rgb, (round(cx / texel_m), round(cz / texel_m)), r, (1.0, 1.0, 0.95), -1)
        cv2.circle(rgb, (round(cx / texel_m), round(cz / texel_m)), r,
                   tuple(float(c) for c in base * 0.5), max(1, round(0.02 / texel_m)))
    return np.asarray(rgb[:n, :n], dtype=np.float32)


@dataclasses.dataclass(frozen=True)
class Room:
    """A closed box room around the actor, textured from a world-fixed atlas.

    The box spans ``[-half, half] x [0, height] x [-half, half]`` (world frame).
    Faces: 0 the floor, 1 the ceiling, 2 the wall at ``x = +half``, 3 at
    ``x = -half``, 4 at ``z = +half``, 5 at ``z = -half``; each is a block of
    rows of ``atlas`` (floor and ceiling ``S x S`` texels, walls ``Hw x S``,
    ``S = 2 half / texel``).

    Attributes:
        half: Half the side of the square floor, metres.
        height: Floor to ceiling, metres.
        texel: Texel size of the atlas, metres.
        atlas: RGB texture atlas ``(rows, S, 3)``, float32 in ``[0, 1]``, with
            the soft lighting baked in.
        row_offsets: First atlas row of each face ``(6,)``.
        row_counts: Rows of each face ``(6,)``.
    """

    half: float
    height: float
    texel: float
    atlas: np.ndarray
    row_offsets: np.ndarray
    row_counts: np.ndarray

    @property
    def box(self) -> np.ndarray:
        """``(2, 3)``: the room's minimum and maximum corners, metres."""
        return np.array([[-self.half, 0.0, -self.half], [self.half, self.height, self.half]])

    def render(self, camera: Camera, rotation: np.ndarray, translation: np.ndarray,
               rays: np.ndarray | None = None) -> np.ndarray:
        """The room seen by ``camera`` at ``p_cam = rotation p_world + translation``.

        Args:
            camera: The intrinsics (pinhole part) and image size.
            rotation: World-to-camera rotation ``(3, 3)``.
            translation: ``(3,)``.
            rays: Optional precomputed :func:`pixel_rays` of ``camera``.

        Returns:
            RGB image ``(H, W, 3)``, float32 in ``[0, 1]``. The camera must be
            inside the room.
        """
        if rays is None:
            rays = pixel_rays(camera)
        r = np.asarray(rotation, dtype=np.float32)
        o = (-r.T @ np.asarray(translation, dtype=np.float32)).astype(np.float32)
        d = r.T @ rays  # world directions (3, M)
        half, height = np.float32(self.half), np.float32(self.height)
        lo, hi = (-half, np.float32(0.0), -half), (half, height, half)
        # Leaving the box: along each axis the farther of its two planes (+inf when parallel).
        with np.errstate(divide="ignore", invalid="ignore"):
            exits = [np.maximum((hi[a] - o[a]) / d[a], (lo[a] - o[a]) / d[a]) for a in range(3)]
        t = np.minimum(np.minimum(exits[0], exits[1]), exits[2])
        on_y = exits[1] == t
        on_x = (exits[0] == t) & ~on_y
        hx, hy, hz = (o[a] + t * d[a] for a in range(3))
        face = np.where(on_y, (d[1] > 0).astype(np.int8),
                        np.where(on_x, np.where(d[0] > 0, 2, 3),
                                 np.where(d[2] > 0, 4, 5)).astype(np.int8))
        inv = np.float32(1.0 / self.texel)
        u = np.where(on_x, hz, hx)
        u += half
        u *= inv
        u -= 0.5
        v = np.where(on_y, hz + half, height - hy)
        v *= inv
        v -= 0.5
        np.clip(v, 0.0, self.row_counts.astype(np.float32)[face] - 1.0, out=v)
        v += self.row_offsets.astype(np.float32)[face]
        np.clip(u, 0.0, self.atlas.shape[1] - 1.0, out=u)
        h, w = camera.height, camera.width
        image = cv2.remap(self.atlas, u.reshape(h, w), v.reshape(h, w), cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_REPLICATE)
        return np.asarray(image, dtype=np.float32)


def pixel_rays(camera: Camera) -> np.ndarray:
    """Camera-frame rays ``(3, H * W)`` (``z = 1``) through every pixel centre, row-major, float32.

    Example:
        >>> pixel_rays(Camera.from_fov(4, 2, 90.0))[:, 0].tolist()
        [-0.75, -0.25, 1.0]
    """
    k = camera.K.double().numpy()
    u = (np.arange(camera.width) - k[0, 2]) / k[0, 0]
    v = (np.arange(camera.height) - k[1, 2]) / k[1, 1]
    uu, vv = np.meshgrid(u, v)
    return np.stack([uu.ravel(), vv.ravel(), np.ones(uu.size)]).astype(np.float32)


def make_room(radius_m: float, seed: int = 0, texel_m: float = 0.005) -> Room:
    """The room of an orbit of ``radius_m``: walls :data:`ROOM_MARGIN_M` beyond it.

    Args:
        radius_m: The orbit's radius, metres.
        seed: Seeds the colours, tiles, posters and noise (the same room at any texel size).
        texel_m: Texel size of the atlas (raised to keep at most
            :data:`MAX_ATLAS_TEXELS` texels across the floor).

    Returns:
        The :class:`Room`.
    """
    half = float(radius_m) + ROOM_MARGIN_M
    texel = max(float(texel_m), 2.0 * half / MAX_ATLAS_TEXELS)
    height = ROOM_HEIGHT_M
    side = max(1, round(2.0 * half / texel))
    texel = 2.0 * half / side  # an integer number of texels across
    rng = np.random.default_rng([seed, 23])
    faces = [_floor_texture(rng, half, texel), _ceiling_texture(rng, half, texel)]
    faces += [_wall_texture(rng, half, height, texel) for _ in range(4)]
    faces = [f[:, :side] if f.shape[1] >= side else cv2.resize(f, (side, f.shape[0]))
             for f in faces]
    counts = np.array([f.shape[0] for f in faces], dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
    atlas = np.clip(np.concatenate(faces, 0), 0.0, 1.0).astype(np.float32)
    return Room(half=half, height=height, texel=texel, atlas=atlas, row_offsets=offsets,
                row_counts=counts)


# --------------------------------------------------------------------------- rendering

def _light_direction(seed: int) -> tuple[np.ndarray, float, float]:
    """World direction towards the light (from above), ambient and diffuse intensities."""
    rng = np.random.default_rng([seed, 22])
    azimuth = rng.uniform(0.0, 2.0 * math.pi)
    elevation = math.radians(rng.uniform(45.0, 70.0))
    d = np.array([math.cos(elevation) * math.sin(azimuth), math.sin(elevation),
                  math.cos(elevation) * math.cos(azimuth)])
    ambient = float(rng.uniform(0.35, 0.45))
    return d, ambient, 1.0 - ambient + float(rng.uniform(0.0, 0.1))


def _check_framing(vertices: np.ndarray, cams: OrbitCameras, camera: Camera,
                   opts: OrbitOptions) -> None:
    """Raise :class:`ConfigError` when the actor leaves the image in some frame."""
    k = camera.K.double().numpy()
    w, h = opts.size
    for f in range(cams.rotation.shape[0]):
        p = vertices @ cams.rotation[f].T + cams.translation[f]
        z = p[:, 2]
        inside = False
        if bool((z > _NEAR_M).all()):
            u = k[0, 0] * p[:, 0] / z + k[0, 2]
            v = k[1, 1] * p[:, 1] / z + k[1, 2]
            inside = bool((u >= -0.5).all() and (u <= w - 0.5).all() and (v >= -0.5).all()
                          and (v <= h - 0.5).all())
        if not inside:
            raise ConfigError(f"the actor leaves the image in frame {f} of the orbit (--radius "
                              f"{opts.radius_m:g} m, --fov {opts.fov_deg:g} degrees, {w}x{h}); "
                              "use a larger --radius or --fov")


@contextlib.contextmanager
def _torch_threads(n: int) -> Iterator[None]:
    """Run the block with ``n`` torch intra-op threads, then restore the number."""
    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def synthesize_orbit(
    out_dir: str | os.PathLike[str],
    template: Template | None = None,
    options: OrbitOptions | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> dict[str, Any]:
    """Render a handheld orbit around a still actor, with ground truth (module docstring).

    Args:
        out_dir: Output folder (created; torchcap's files in it are replaced).
        template: The actor (default :meth:`Template.default`).
        options: :class:`OrbitOptions`.
        progress: Called as ``progress(done, total)`` after each rendered frame.

    Returns:
        Summary: ``out_dir``, ``num_frames``, ``size``, ``fps``, ``pose``,
        ``height_m`` (the actor's), ``radius_m`` (requested), ``radius_range_m``
        and ``camera_height_range_m`` (min, max over frames), ``fov_deg``,
        ``start_deg``, ``direction`` (``counter-clockwise`` or ``clockwise``
        seen from above), ``files`` and ``timings`` (seconds: ``setup``,
        ``render``, ``render_per_frame``, ``total``).

    Raises:
        ConfigError: On an out-of-range option, or when the actor does not fit
            the image at that radius and field of view.
        InputFileError: On an unusable output folder.
    """
    opts = options or OrbitOptions()
    opts.check()
    t_start = time.perf_counter()
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputFileError(f"--out {out}: exists and is not a folder; choose another path")
    template = template if template is not None else Template.default()
    if template.vertices.dtype != torch.float32:  # a float32 copy; .float() works in place
        template = copy.deepcopy(template).float()
    n, (w, h) = opts.frames, opts.size

    params = orbit_pose_params(template, opts.pose)
    with torch.no_grad():
        vertices_t = template.pose(params.float())
        joints3d = template.skeleton(params.to(template.vertices.dtype)).joints.double()
    vertices = vertices_t.double().numpy()
    lo, hi = vertices.min(0), vertices.max(0)
    cams = orbit_cameras(n, opts.fps, opts.radius_m, opts.seed, vertices)
    camera = Camera.from_fov(w, h, opts.fov_deg)
    _check_framing(vertices, cams, camera, opts)
    fx = float(camera.K[0, 0])
    room = make_room(opts.radius_m, opts.seed, texel_m=min(0.03, max(0.004, 3.0 / fx)))
    rays = pixel_rays(camera)
    light_world, ambient, diffuse = _light_direction(opts.seed)
    look = clothing_appearance(template, opts.seed)
    faces = template.faces
    normals_world = vertex_normals(vertices_t, faces)  # a rigid view turns them with the mesh
    t_setup = time.perf_counter()

    out.mkdir(parents=True, exist_ok=True)
    packed = np.zeros((n, h, (w + 7) // 8), dtype=np.uint8)
    if progress is not None:
        progress(0, n)
    t_render0 = time.perf_counter()
    with open_video_writer(out / "video.mp4", w, h, opts.fps) as video, torch.no_grad(), \
            _torch_threads(RENDER_THREADS):
        for f in range(n):
            rot = torch.from_numpy(cams.rotation[f]).float()
            verts = vertices_t @ rot.T + torch.from_numpy(cams.translation[f]).float()
            frags = rasterize(verts, faces, camera)
            background = torch.from_numpy(room.render(camera, cams.rotation[f],
                                                      cams.translation[f], rays))
            light = cams.rotation[f] @ light_world
            image = shade(frags, verts, faces, look.colors, normals=normals_world @ rot.T,
                          light_dir=torch.from_numpy(light),
                          ambient=ambient, diffuse=diffuse, background=background,
                          texcoords=look.texcoords, texture=look.texture).numpy()
            if opts.noise > 0:
                noise_rng = np.random.default_rng([opts.seed, 24, f])
                image = image + np.float32(opts.noise) * noise_rng.standard_normal(
                    image.shape, dtype=np.float32)
            rgb = np.clip(image * 255.0 + 0.5, 0, 255).astype(np.uint8)
            video.write(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
            packed[f] = pack_masks(frags.mask.numpy()[None])["masks"][0]
            if progress is not None:
                progress(f + 1, n)
    t_render = time.perf_counter() - t_render0

    template.save(out / "template.npz")
    camera.save(out / "camera.json")
    height_m = float(hi[1] - lo[1])
    gt: dict[str, Any] = {
        "vertices": vertices.astype(np.float32),
        "faces": faces.numpy().astype(np.int32),
        "joints3d": joints3d.numpy(),
        "params": params.numpy(),
        "K": camera.K.double().numpy(),
        "R": cams.rotation,
        "t": cams.translation,
        "image_size": np.array([w, h], dtype=np.int64),
        "fps": np.float64(opts.fps),
        "masks": packed,
        "masks_shape": np.array([n, h, w], dtype=np.int64),
        "pose": np.array(opts.pose),
        "height_m": np.float64(height_m),
        "radius_m": cams.radius,
        "seed": np.int64(opts.seed),
        "joint_names": np.array(JOINT_NAMES),
        "param_names": np.array(PARAM_NAMES),
        "room_box": room.box,
    }
    for key, value in gt.items():
        arr = np.asarray(value)
        if arr.dtype.kind == "f" and not np.isfinite(arr).all():
            raise InputFileError(f"synth produced non-finite {key}; report this as a bug")
    with atomic_path(out / "orbit_gt.npz") as tmp:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, **gt)
    total = time.perf_counter() - t_start
    return {
        "out_dir": out,
        "num_frames": n,
        "size": (w, h),
        "fps": opts.fps,
        "pose": opts.pose,
        "height_m": height_m,
        "radius_m": opts.radius_m,
        "radius_range_m": (float(cams.radius.min()), float(cams.radius.max())),
        "camera_height_range_m": (float(cams.centres[:, 1].min()),
                                  float(cams.centres[:, 1].max())),
        "fov_deg": opts.fov_deg,
        "start_deg": cams.start_deg,
        "direction": "counter-clockwise" if cams.direction > 0 else "clockwise",
        "files": [out / name for name in ("video.mp4", "template.npz", "camera.json",
                                          "orbit_gt.npz")],
        "timings": {"setup": t_setup - t_start, "render": t_render,
                    "render_per_frame": t_render / n, "total": total},
    }

