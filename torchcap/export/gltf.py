"""``capture.glb``: the actor's template, skinned and animated over the clip, in glTF 2.0.

The file holds (docs/formats.md, ``capture.glb``):

* the template's mesh (its vertex colours as ``COLOR_0``), skinned to the
  16-joint skeleton (:func:`torchcap.io.gltf.rigged_gltf`, nodes ``0..15`` the
  joints, node 16 the mesh);
* one animation, ``capture``: every joint's rotation and the root's translation
  per frame (key times ``i / fps``, linear), in the world frame
  (:mod:`torchcap.export.world`);
* with a surface, its per-frame offsets from the skinned mesh as morph targets
  (:mod:`torchcap.export.morph`) with animated weights, named in the mesh's
  ``extras.targetNames``;
* ``scene.extras.torchcap``: ``world_from_camera`` (row-major 4x4),
  ``fps``, ``frames``, the floor, and the morph targets' compression error.

The skinned mesh's joints in frame ``i`` are ``world_from_camera`` applied to
``motion.npz``'s ``joints3d[i]``, and its vertices the surface's.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from torchcap.export.animation import JointAnimation
from torchcap.export.morph import SurfaceMorph
from torchcap.export.world import WorldFrame
from torchcap.io.gltf import ARRAY_BUFFER, rigged_gltf, write_gltf
from torchcap.rig.joints import NUM_JOINTS
from torchcap.rig.template import Template

ANIMATION_NAME = "capture"
"""The name of the glTF animation."""

MESH_NODE = NUM_JOINTS
"""The node index of the skinned mesh."""


def capture_gltf(template: Template, animation: JointAnimation, fps: float, world: WorldFrame,
                 surface: SurfaceMorph | None = None) -> tuple[dict[str, Any], bytes]:
    """The glTF JSON and binary buffer of a capture (module doc).

    Args:
        template: The actor's template.
        animation: The joints' world-frame animation
            (:func:`~torchcap.export.animation.joint_animation`).
        fps: Frame rate; key ``i`` is at ``i / fps`` seconds.
        world: The world frame (recorded in the scene's extras).
        surface: The surface as morph targets (``None``: none, pose only).

    Returns:
        ``(gltf, buffer)`` for :func:`torchcap.io.gltf.write_gltf`.
    """
    gltf, builder = rigged_gltf(template, lift_to_floor=False)
    n = animation.num_frames
    prim = gltf["meshes"][0]["primitives"][0]
    gltf["materials"] = [{"name": "actor", "doubleSided": True,
                          "pbrMetallicRoughness": {"baseColorFactor": [1.0, 1.0, 1.0, 1.0],
                                                   "metallicFactor": 0.0,
                                                   "roughnessFactor": 0.8}}]
    prim["material"] = 0
    times = builder.add((np.arange(n, dtype=np.float64) / fps).astype(np.float32), minmax=True)
    samplers: list[dict[str, Any]] = []
    channels: list[dict[str, Any]] = []

    def channel(node: int, path: str, values: np.ndarray) -> None:
        out = builder.add(np.ascontiguousarray(values, dtype=np.float32))
        samplers.append({"input": times, "output": out, "interpolation": "LINEAR"})
        channels.append({"sampler": len(samplers) - 1, "target": {"node": node, "path": path}})

    channel(0, "translation", animation.translations[:, 0])
    for j in range(NUM_JOINTS):
        channel(j, "rotation", animation.rotations[:, j])
    extras: dict[str, Any] = {
        "world_from_camera": [float(x) for x in world.matrix.reshape(-1)],
        "fps": float(fps), "frames": n, "floor": bool(world.floor),
        "camera_height_m": float(world.height), "floor_tilt_deg": float(world.tilt_deg),
    }
    if surface is not None:
        m = surface.morph
        prim["targets"] = [{"POSITION": builder.add(t.astype(np.float32), target=ARRAY_BUFFER,
                                                    minmax=True)} for t in m.targets]
        mesh = gltf["meshes"][0]
        mesh["weights"] = [float(w) for w in m.weights[0]]
        mesh["extras"] = {"targetNames": list(m.names)}
        channel(MESH_NODE, "weights", m.weights.reshape(-1))
        extras.update({"morph_targets": m.count,
                       "morph_error_mean_mm": float(surface.error_mean_mm),
                       "morph_error_max_mm": float(surface.error_max_mm)})
    gltf["animations"] = [{"name": ANIMATION_NAME, "samplers": samplers, "channels": channels}]
    gltf["scenes"][0]["extras"] = {"torchcap": extras}
    return gltf, bytes(builder.data)


def save_capture_gltf(path: str | os.PathLike[str], template: Template,
                      animation: JointAnimation, fps: float, world: WorldFrame,
                      surface: SurfaceMorph | None = None) -> Path:
    """Write :func:`capture_gltf` atomically (``.glb``, or ``.gltf`` with base64 data).

    Returns:
        The path written.
    """
    gltf, data = capture_gltf(template, animation, fps, world, surface)
    return write_gltf(path, gltf, data)


__all__ = ["ANIMATION_NAME", "MESH_NODE", "capture_gltf", "save_capture_gltf"]
