"""A fitted capture ready for export: world frame, joint animation, surface, morph targets.

:func:`build_capture` turns what ``fit`` produced (the camera-frame poses, and
the deformed surface when the surface stage ran) into a :class:`Capture`; the
writers put it into files:

* :func:`write_gltf` -- ``capture.glb`` (:mod:`torchcap.export.gltf`);
* :func:`write_usd` -- ``capture.usdc`` (:mod:`torchcap.export.usd`);
* :func:`write_frame_mesh` -- one frame of the mesh sequence (``meshes/``),
  with :func:`mesh_sequence_info` the folder's ``world.json`` sidecar.

All of them are in the world frame of :mod:`torchcap.export.world`.

Example:
    >>> import torch
    >>> from torchcap.rig.template import Template
    >>> t = Template.default()
    >>> params = torch.zeros(3, 33, dtype=torch.float64)
    >>> params[:, 2] = 3.0
    >>> cap = build_capture(t, params, 30.0)
    >>> cap.num_frames, cap.morph is None, cap.world.floor
    (3, True, False)
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from torchcap.atomic import atomic_write_bytes
from torchcap.errors import ConfigError, RigError, ShapeError
from torchcap.export.animation import BODY_TO_YUP, JointAnimation, joint_animation
from torchcap.export.morph import SurfaceMorph, surface_morph
from torchcap.export.world import WorldFrame, apply, estimate_floor, lowest_points, upright
from torchcap.io.mesh import save_obj, save_ply
from torchcap.rig.template import Template

MESH_FORMATS = ("ply", "obj")
"""Formats of the mesh sequence (``--mesh-sequence``; ``none`` writes none)."""

MESHES_DIR = "meshes"
"""The mesh sequence's folder in the output folder."""

MESH_INFO_NAME = "world.json"
"""The mesh sequence's sidecar: its frame and ``world_from_camera``."""

POSE_CHUNK = 64
"""Frames skinned at once when there is no surface."""


@dataclass(frozen=True)
class Capture:
    """A capture in the world frame (module doc).

    Attributes:
        template: The actor's template.
        fps: Frame rate.
        world: The world frame.
        animation: The joints' animation.
        rest_vertices: The exported mesh in its bind pose, ``(V, 3)`` (``y`` up).
        surface: World-frame vertices per frame, ``(N, V, 3)`` float32: the
            deformed surface, else the skinned template.
        deformed: Whether ``surface`` is the surface stage's (else only skinned).
        morph: The surface as morph targets (``None`` without the surface stage).
    """

    template: Template
    fps: float
    world: WorldFrame
    animation: JointAnimation
    rest_vertices: np.ndarray
    surface: np.ndarray
    deformed: bool
    morph: SurfaceMorph | None

    @property
    def num_frames(self) -> int:
        """``N``."""
        return self.animation.num_frames

    @property
    def skin_indices(self) -> np.ndarray:
        """``(V, I)`` int64."""
        return self.template.skinning.skin_indices.detach().cpu().numpy().astype(np.int64)

    @property
    def skin_weights(self) -> np.ndarray:
        """``(V, I)`` float64."""
        return self.template.skinning.skin_weights.detach().cpu().double().numpy()

    @property
    def faces(self) -> np.ndarray:
        """``(F, 3)`` int64."""
        return self.template.faces.detach().cpu().numpy().astype(np.int64)

    @property
    def colors(self) -> np.ndarray | None:
        """``(V, 3)`` in ``[0, 1]``, or ``None``."""
        c = self.template.vertex_colors
        return None if c is None else c.detach().cpu().double().numpy()


def posed_vertices(template: Template, params: torch.Tensor) -> np.ndarray:
    """The skinned template per frame, camera frame, ``(N, V, 3)`` float32."""
    out = []
    with torch.no_grad():
        for s in range(0, len(params), POSE_CHUNK):
            p = params[s:s + POSE_CHUNK].to(template.vertices.dtype)
            out.append(template.pose(p).detach().cpu().numpy().astype(np.float32))
    return np.concatenate(out) if out else np.zeros((0, template.num_vertices, 3), np.float32)


def build_capture(template: Template, params: torch.Tensor | np.ndarray, fps: float, *,
                  valid: np.ndarray | None = None, surface: np.ndarray | None = None,
                  morph_targets: int = 32, floor: bool = True) -> Capture:
    """The :class:`Capture` of a fit.

    Args:
        template: The actor's template (rigged).
        params: Camera-frame poses ``(N, 33)``.
        fps: Frame rate, positive.
        valid: ``(N,)`` bool, the frames with a detected person (the floor uses
            only those; default all).
        surface: The surface stage's vertices ``(N, V, 3)``, camera frame
            (``None``: only the skeleton, the skinned template as the surface).
        morph_targets: ``K`` targets for the surface (``export.morph_targets``).
        floor: Estimate the floor (``export.floor``; else the world is only turned upright).

    Returns:
        The capture.

    Raises:
        RigError: If the template has no rig.
        ShapeError: If a shape disagrees or a value is not finite.
        ConfigError: If ``fps`` is not positive or ``morph_targets < 1``.
    """
    if getattr(template, "skinning", None) is None or getattr(template, "skeleton", None) is None:
        raise RigError("the template has no rig (skeleton and skin weights); export needs a "
                       "rigged template: rig it with torchcap template rig")
    if not (np.isfinite(fps) and fps > 0):
        raise ConfigError(f"fps must be positive, got {fps}")
    p = torch.as_tensor(params).detach().double().cpu()
    n = int(p.shape[0]) if p.dim() == 2 else 0
    if surface is not None:
        cam = np.asarray(surface, dtype=np.float32)
        if cam.shape != (n, template.num_vertices, 3):
            raise ShapeError(f"the surface has shape {cam.shape}, expected "
                             f"({n}, {template.num_vertices}, 3)")
        if not np.isfinite(cam).all():
            raise ShapeError("the surface holds NaN or inf; nothing to export")
    else:
        joint_animation(template, p[:1], np.eye(4))  # checks the shape of params first
        cam = posed_vertices(template, p)
    use = np.ones(n, dtype=bool) if valid is None else np.asarray(valid, dtype=bool)
    if use.shape != (n,):
        raise ShapeError(f"valid has shape {use.shape}, expected ({n},)")
    world = estimate_floor(lowest_points(cam, use)) if floor else upright()
    anim = joint_animation(template, p, world.matrix)
    rest = template.vertices.detach().cpu().double().numpy() @ BODY_TO_YUP.T
    surf = apply(world.matrix, cam).astype(np.float32)
    cap_morph = None
    if surface is not None:
        skin = template.skinning
        cap_morph = surface_morph(anim, rest, skin.skin_indices.detach().cpu().numpy(),
                                  skin.skin_weights.detach().cpu().double().numpy(), surf,
                                  morph_targets)
    return Capture(template, float(fps), world, anim, rest, surf, surface is not None, cap_morph)


def write_gltf(capture: Capture, path: str | os.PathLike[str]) -> Path:
    """Write ``capture.glb`` atomically (:mod:`torchcap.export.gltf`)."""
    from torchcap.export.gltf import save_capture_gltf

    return save_capture_gltf(path, capture.template, capture.animation, capture.fps,
                             capture.world, capture.morph)


def write_usd(capture: Capture, path: str | os.PathLike[str]) -> Path:
    """Write ``capture.usdc`` atomically (:mod:`torchcap.export.usd`; needs usd-core)."""
    from torchcap.export.usd import capture_stage, save_capture_usd

    stage = capture_stage(capture.rest_vertices, capture.faces, capture.skin_indices,
                          capture.skin_weights, capture.animation, capture.surface, capture.fps,
                          capture.world, capture.colors)
    return save_capture_usd(path, stage)


def check_mesh_format(fmt: str) -> str:
    """``--mesh-sequence``: ``ply``, ``obj`` or ``none`` (lower case).

    Raises:
        ConfigError: For anything else, naming the valid ones.

    Example:
        >>> check_mesh_format("PLY")
        'ply'
    """
    key = str(fmt).strip().lower()
    if key not in (*MESH_FORMATS, "none"):
        raise ConfigError(f"unknown mesh sequence format {fmt!r}; use --mesh-sequence "
                          f"{' | '.join((*MESH_FORMATS, 'none'))}")
    return key


def frame_mesh_name(i: int, fmt: str) -> str:
    """The mesh sequence file of frame ``i`` inside the output folder.

    Example:
        >>> frame_mesh_name(7, "ply")
        'meshes/frame_000007.ply'
    """
    return f"{MESHES_DIR}/frame_{i:06d}.{check_mesh_format(fmt)}"


def write_frame_mesh(capture: Capture, i: int, path: str | os.PathLike[str], fmt: str) -> Path:
    """Write frame ``i``'s world-frame surface atomically as PLY (with colours) or OBJ."""
    key = check_mesh_format(fmt)
    if key == "ply":
        return save_ply(path, capture.surface[i], capture.faces, capture.colors)
    if key == "obj":
        return save_obj(path, capture.surface[i], capture.faces)
    raise ConfigError("--mesh-sequence none writes no meshes")


def mesh_sequence_info(capture: Capture) -> dict[str, Any]:
    """The mesh sequence's ``world.json``: frame, ``world_from_camera`` (row-major), fps, frames."""
    return {"frame": "world", "world_from_camera": [float(x) for x in
                                                     capture.world.matrix.reshape(-1)],
            "fps": capture.fps, "frames": capture.num_frames,
            "deformed": capture.deformed}


def write_mesh_info(capture: Capture, path: str | os.PathLike[str]) -> Path:
    """Write :func:`mesh_sequence_info` as JSON atomically."""
    text = json.dumps(mesh_sequence_info(capture), indent=1) + "\n"
    atomic_write_bytes(path, text.encode("utf-8"))
    return Path(path)


__all__ = ["MESHES_DIR", "MESH_FORMATS", "MESH_INFO_NAME", "Capture", "build_capture",
           "check_mesh_format", "frame_mesh_name", "mesh_sequence_info", "posed_vertices",
           "write_frame_mesh", "write_gltf", "write_mesh_info", "write_usd"]
