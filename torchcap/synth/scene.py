"""Scene set-up of synthetic sequences: camera placement, background, lighting.

The motion comes in the body frame (``+y`` down). :func:`place_subject` turns
it about the vertical axis by a viewing yaw, tilts it by the camera's pitch and
pushes it in front of the camera, at the smallest distance (but at least
:data:`MIN_DISTANCE_M`) that keeps every vertex of every frame inside the image
with a margin. It returns the pose parameters in the camera frame and the floor
plane there.

:func:`procedural_background` renders a room: a tiled floor on that plane and a
plastered wall behind the subject, in perspective through the same camera.
:func:`photo_background` fits a photograph to the frame instead.
"""

from __future__ import annotations

import dataclasses
import math
import os
from pathlib import Path

import cv2
import numpy as np
import torch

from torchcap.camera.camera import Camera
from torchcap.errors import ConfigError, InputFileError
from torchcap.geometry.rotations import axis_angle_to_matrix, matrix_to_axis_angle
from torchcap.motion.retarget import unwrap_axis_angle

MAX_SIZE_PX = 4096
"""Largest width or height of a synthetic video, pixels."""


def check_size(size: tuple[int, int]) -> None:
    """Raise :class:`ConfigError` unless ``(W, H)`` is 16..:data:`MAX_SIZE_PX` and even.

    The mp4 encoder rounds odd sizes down, which would leave the video a pixel narrower
    than its camera and ground truth.
    """
    w, h = size
    if not (16 <= w <= MAX_SIZE_PX and 16 <= h <= MAX_SIZE_PX):
        raise ConfigError(f"size {w}x{h} is out of range; width and height must be in "
                          f"16..{MAX_SIZE_PX} pixels")
    if w % 2 or h % 2:
        raise ConfigError(f"--size {w}x{h}: width and height must be even (the mp4 encoder "
                          f"rounds odd sizes down), e.g. {w - w % 2}x{h - h % 2}")

MIN_DISTANCE_M = 2.5
"""Nearest the subject's centre may come to the camera, metres."""

MARGIN = 0.08
"""Fraction of the half-image kept free around the subject."""

WALL_BEHIND_M = 2.5
"""Distance of the back wall behind the subject's farthest point, metres."""


@dataclasses.dataclass(frozen=True)
class Placement:
    """Where the subject sits in front of the camera.

    Attributes:
        rotation: Body-to-camera rotation, ``(3, 3)``.
        translation: Body-to-camera translation, ``(3,)``: ``p_cam = R p + t``.
        floor_normal: Unit normal of the floor in the camera frame, pointing down.
        floor_offset: The floor is ``{p : n . p = offset}`` in the camera frame.
        wall_depth: Camera-frame depth of the back wall, metres.
    """

    rotation: torch.Tensor
    translation: torch.Tensor
    floor_normal: np.ndarray
    floor_offset: float
    wall_depth: float


def _intrinsics(camera: Camera) -> tuple[float, float, float, float]:
    k = camera.K.double()
    return float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2])


def view_rotation(yaw_deg: float, pitch_deg: float, dtype: torch.dtype = torch.float64
                  ) -> torch.Tensor:
    """``R_pitch @ R_yaw``: turn about the vertical (``y``) axis, then look down by ``pitch``.

    A positive pitch means the camera looks down on the subject (it sits higher).
    """
    yaw = axis_angle_to_matrix(torch.tensor([0.0, math.radians(yaw_deg), 0.0], dtype=dtype))
    pitch = axis_angle_to_matrix(torch.tensor([math.radians(pitch_deg), 0.0, 0.0], dtype=dtype))
    return pitch @ yaw


def transform_params(params: torch.Tensor, rotation: torch.Tensor,
                     translation: torch.Tensor) -> torch.Tensor:
    """Pose parameters ``(N, 33)`` after a rigid motion ``p -> R p + t`` of the whole body.

    The root rotations come out as a continuous axis-angle sequence
    (:func:`~torchcap.motion.retarget.unwrap_axis_angle`: no 2 pi jumps from frame
    to frame, so a norm may exceed pi).
    """
    out = params.clone()
    r = rotation.to(params)
    root = axis_angle_to_matrix(params[:, 3:6])
    out[:, 0:3] = params[:, 0:3] @ r.T + translation.to(params)
    out[:, 3:6] = unwrap_axis_angle(matrix_to_axis_angle(r @ root))
    return out


def place_subject(vertices: torch.Tensor, camera: Camera, yaw_deg: float = 0.0,
                  pitch_deg: float = 0.0) -> Placement:
    """Place a body-frame vertex sequence ``(N, V, 3)`` in front of ``camera``.

    Args:
        vertices: Posed vertices of every frame, body frame (``+y`` down), metres.
        camera: The camera (its field of view sets the distance).
        yaw_deg: Viewing direction about the vertical axis: 0 sees the actor's
            front when their root rotation is zero.
        pitch_deg: Downward tilt of the camera, degrees.

    Returns:
        The :class:`Placement`.
    """
    pts = vertices.reshape(-1, 3).double()
    lo, hi = pts.amin(0), pts.amax(0)
    centre = 0.5 * (lo + hi)
    rot = view_rotation(yaw_deg, pitch_deg)
    local = (pts - centre) @ rot.T
    fx, fy, _, _ = _intrinsics(camera)
    tx = (1.0 - MARGIN) * 0.5 * camera.width / fx
    ty = (1.0 - MARGIN) * 0.5 * camera.height / fy
    need = torch.maximum(local[:, 0].abs() / tx, local[:, 1].abs() / ty) - local[:, 2]
    distance = max(float(need.max()), MIN_DISTANCE_M)
    translation = torch.tensor([0.0, 0.0, distance], dtype=torch.float64) - rot @ centre
    floor_y = float(hi[1])  # the lowest point of the motion: the soles
    normal = (rot @ torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64)).numpy()
    point = (rot @ torch.tensor([0.0, floor_y, 0.0], dtype=torch.float64) + translation).numpy()
    wall = float(local[:, 2].max()) + distance + WALL_BEHIND_M
    return Placement(rotation=rot, translation=translation, floor_normal=normal,
                     floor_offset=float(normal @ point), wall_depth=wall)


def _value_noise(h: int, w: int, cell: int, rng: np.random.Generator) -> np.ndarray:
    """Smooth noise in ``[0, 1]``: a random grid upsampled bicubically."""
    grid = rng.random((h // cell + 3, w // cell + 3)).astype(np.float32)
    big = cv2.resize(grid, (grid.shape[1] * cell, grid.shape[0] * cell),
                     interpolation=cv2.INTER_CUBIC)
    return np.clip(big[cell:cell + h, cell:cell + w], 0.0, 1.0)


def procedural_background(camera: Camera, placement: Placement, seed: int = 0,
                          supersample: int = 2) -> np.ndarray:
    """A room behind the subject: tiled floor, plastered wall, as seen by ``camera``.

    Args:
        camera: The camera.
        placement: From :func:`place_subject` (floor plane, wall depth).
        seed: Seeds the colours and textures.
        supersample: Render at this factor and area-average (anti-aliasing).

    Returns:
        RGB image ``(H, W, 3)``, float32 in ``[0, 1]``.
    """
    rng = np.random.default_rng(seed)
    s = max(1, int(supersample))
    w, h = camera.width * s, camera.height * s
    u = (np.arange(w, dtype=np.float64) + 0.5) / s - 0.5
    v = (np.arange(h, dtype=np.float64) + 0.5) / s - 0.5
    uu, vv = np.meshgrid(u, v)
    fx, fy, cx, cy = _intrinsics(camera)
    rays = np.stack([(uu - cx) / fx, (vv - cy) / fy,
                     np.ones_like(uu)], -1)
    n = placement.floor_normal
    denom = rays @ n
    with np.errstate(divide="ignore", invalid="ignore"):
        t_floor = np.where(denom > 1e-6, placement.floor_offset / denom, np.inf)
    t_wall = np.full_like(t_floor, placement.wall_depth)  # rays have z = 1
    floor = t_floor < t_wall
    hit = rays * np.where(floor, t_floor, t_wall)[..., None]

    wall_rgb = rng.uniform(0.55, 0.85, 3) * np.array([1.0, 0.97, 0.9])
    plaster = _value_noise(h, w, 24 * s, rng)[..., None]
    fine = _value_noise(h, w, 3 * s, rng)[..., None]
    image = wall_rgb * (0.85 + 0.1 * plaster + 0.05 * fine)

    # Floor tiles in the floor plane's own coordinates (two in-plane axes).
    a1 = np.cross(n, [0.0, 0.0, 1.0])
    a1 /= np.linalg.norm(a1)
    a2 = np.cross(n, a1)
    tile = float(rng.uniform(0.4, 0.7))
    p1, p2 = hit @ a1 / tile, hit @ a2 / tile
    checker = (np.floor(p1) + np.floor(p2)) % 2
    grout = np.minimum(np.abs(p1 - np.round(p1)), np.abs(p2 - np.round(p2))) < 0.02
    base = rng.uniform(0.3, 0.6, 3)
    floor_rgb = base[None, None, :] * (0.8 + 0.25 * checker[..., None]) * (
        0.9 + 0.1 * fine)
    floor_rgb = np.where(grout[..., None], base * 0.5, floor_rgb)
    image = np.where(floor[..., None], floor_rgb, image)
    # The skirting board where the wall meets the floor.
    board = (~floor) & (t_floor < t_wall * 1.06)
    image = np.where(board[..., None], wall_rgb * 0.55, image)
    image = np.clip(image, 0.0, 1.0).astype(np.float32)
    if s > 1:
        image = cv2.resize(image, (camera.width, camera.height), interpolation=cv2.INTER_AREA)
    return image


def photo_background(path: str | os.PathLike[str], width: int, height: int) -> np.ndarray:
    """A photograph scaled and centre-cropped to cover ``width x height``.

    Returns:
        RGB image ``(H, W, 3)``, float32 in ``[0, 1]``.

    Raises:
        InputFileError: If the file is missing or not an image OpenCV reads.
    """
    p = Path(path)
    if not p.is_file():
        raise InputFileError(f"{p}: no such background image; check the path")
    bgr = cv2.imread(str(p), cv2.IMREAD_COLOR)
    if bgr is None:
        raise InputFileError(f"{p}: OpenCV cannot read this image; use a PNG or JPEG")
    ih, iw = bgr.shape[:2]
    scale = max(width / iw, height / ih)
    nw, nh = max(width, round(iw * scale)), max(height, round(ih * scale))
    resized = cv2.resize(bgr, (nw, nh), interpolation=cv2.INTER_AREA if scale < 1
                         else cv2.INTER_CUBIC)
    x0, y0 = (nw - width) // 2, (nh - height) // 2
    crop = resized[y0:y0 + height, x0:x0 + width]
    return (cv2.cvtColor(crop, cv2.COLOR_BGR2RGB).astype(np.float32) / 255.0)


@dataclasses.dataclass(frozen=True)
class Lighting:
    """Directional light plus ambient, camera frame (direction towards the light)."""

    direction: tuple[float, float, float]
    ambient: float
    diffuse: float


def random_lighting(seed: int) -> Lighting:
    """Light from above and in front, its side, height and strength varied by ``seed``."""
    rng = np.random.default_rng([seed, 1])
    d = np.array([rng.uniform(-0.6, 0.6), rng.uniform(-0.9, -0.4), -1.0])
    d /= np.linalg.norm(d)
    ambient = float(rng.uniform(0.3, 0.45))
    return Lighting(direction=(float(d[0]), float(d[1]), float(d[2])), ambient=ambient,
                    diffuse=1.0 - ambient + float(rng.uniform(0.0, 0.1)))
