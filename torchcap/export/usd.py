"""``capture.usdc``: the capture as a UsdSkel skeleton and a point cache, written with usd-core.

The stage (docs/formats.md, ``capture.usdc``): metres (``metersPerUnit`` 1),
``upAxis`` ``Y``, ``timeCodesPerSecond`` and ``framesPerSecond`` the clip's
rate, time codes ``0 .. N-1`` (one per frame), default prim ``/Capture``:

* ``/Capture/Rig`` (``SkelRoot``): ``Skeleton`` (the 16 joints, their bind and
  rest transforms), ``Motion`` (``SkelAnimation``: per frame every joint's
  local rotation and translation, the skeleton's animation source) and
  ``Body``, the template's mesh bound to the skeleton (joint indices and
  weights), invisible by default so that the surface below is what shows;
* ``/Capture/Surface``: the surface of every frame as time-sampled points
  (the deformed surface when the surface stage ran, else the skinned
  template), with its extent per frame and the template's vertex colours as
  ``displayColor``, for tools that read point caches.

Everything is in the world frame (:mod:`torchcap.export.world`); the layer's
``customLayerData["torchcap"]`` records ``world_from_camera`` (row-major),
``fps`` and ``frames``. usd-core is an optional dependency
(``pip install torchcap[usd]``): :func:`have_usd` says whether it is there.
"""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path
from typing import Any

import numpy as np

from torchcap.atomic import atomic_path
from torchcap.errors import ConfigError, ShapeError
from torchcap.export.animation import JointAnimation
from torchcap.export.world import WorldFrame
from torchcap.rig.joints import JOINT_NAMES, NUM_JOINTS, PARENTS

ROOT_PATH = "/Capture"
RIG_PATH = "/Capture/Rig"
SKELETON_PATH = "/Capture/Rig/Skeleton"
ANIMATION_PATH = "/Capture/Rig/Motion"
BODY_PATH = "/Capture/Rig/Body"
SURFACE_PATH = "/Capture/Surface"

USD_HINT = "install usd-core (pip install 'torchcap[usd]') or set export.usd=false"


def have_usd() -> bool:
    """Whether usd-core (the ``pxr`` module) can be imported."""
    return importlib.util.find_spec("pxr") is not None


def joint_paths() -> list[str]:
    """The 16 joints as UsdSkel joint paths (``pelvis``, ``pelvis/spine``, ...).

    Example:
        >>> joint_paths()[:2]
        ['pelvis', 'pelvis/spine']
    """
    paths: list[str] = []
    for j in range(NUM_JOINTS):
        p = PARENTS[j]
        paths.append(JOINT_NAMES[j] if p < 0 else f"{paths[p]}/{JOINT_NAMES[j]}")
    return paths


def _matrix(m: np.ndarray) -> Any:
    from pxr import Gf

    return Gf.Matrix4d(np.asarray(m, dtype=np.float64).T.tolist())  # USD: row vectors


def capture_stage(rest_vertices: np.ndarray, faces: np.ndarray, skin_indices: np.ndarray,
                  skin_weights: np.ndarray, animation: JointAnimation,
                  surface: np.ndarray, fps: float, world: WorldFrame,
                  colors: np.ndarray | None = None) -> Any:
    """The capture as an in-memory ``Usd.Stage`` (module doc).

    Args:
        rest_vertices: The mesh in its bind pose, ``(V, 3)``, the exported mesh space.
        faces: ``(F, 3)`` triangles.
        skin_indices: ``(V, I)`` joints.
        skin_weights: ``(V, I)`` weights.
        animation: The joints' world-frame animation (``N`` frames).
        surface: World-frame vertices per frame, ``(N, V, 3)``.
        fps: Frame rate.
        world: The world frame (recorded in the layer's custom data).
        colors: Optional vertex colours ``(V, 3)`` in ``[0, 1]``.

    Returns:
        The stage.

    Raises:
        ConfigError: If usd-core is not installed.
        ShapeError: If the shapes disagree.
    """
    if not have_usd():
        raise ConfigError(f"capture.usdc needs usd-core; {USD_HINT}")
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt

    n = animation.num_frames
    pts = np.asarray(surface, dtype=np.float32)
    rest = np.asarray(rest_vertices, dtype=np.float32)
    if pts.shape != (n, *rest.shape):
        raise ShapeError(f"the surface has shape {pts.shape}, expected {(n, *rest.shape)}")
    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    stage.SetTimeCodesPerSecond(float(fps))
    stage.SetFramesPerSecond(float(fps))
    stage.SetStartTimeCode(0.0)
    stage.SetEndTimeCode(float(n - 1))
    root = UsdGeom.Xform.Define(stage, ROOT_PATH)
    stage.SetDefaultPrim(root.GetPrim())
    stage.GetRootLayer().customLayerData = {"torchcap": {
        "world_from_camera": Vt.DoubleArray([float(x) for x in world.matrix.reshape(-1)]),
        "fps": float(fps), "frames": int(n), "floor": bool(world.floor)}}

    UsdSkel.Root.Define(stage, RIG_PATH)
    skel = UsdSkel.Skeleton.Define(stage, SKELETON_PATH)
    paths = joint_paths()
    skel.CreateJointsAttr(Vt.TokenArray(paths))
    skel.CreateJointNamesAttr(Vt.TokenArray(list(JOINT_NAMES)))
    bind = np.tile(np.eye(4), (NUM_JOINTS, 1, 1))
    bind[:, :3, 3] = animation.bind_positions
    local_rest = np.tile(np.eye(4), (NUM_JOINTS, 1, 1))
    local_rest[:, :3, 3] = animation.rest_offsets
    skel.CreateBindTransformsAttr(Vt.Matrix4dArray([_matrix(m) for m in bind]))
    skel.CreateRestTransformsAttr(Vt.Matrix4dArray([_matrix(m) for m in local_rest]))
    anim = UsdSkel.Animation.Define(stage, ANIMATION_PATH)
    anim.CreateJointsAttr(Vt.TokenArray(paths))
    anim.CreateScalesAttr(Vt.Vec3hArray([Gf.Vec3h(1.0, 1.0, 1.0)] * NUM_JOINTS))
    trans_attr = anim.CreateTranslationsAttr()
    rot_attr = anim.CreateRotationsAttr()
    for i in range(n):
        trans_attr.Set(Vt.Vec3fArray.FromNumpy(animation.translations[i].astype(np.float32)),
                       float(i))
        q = animation.rotations[i]
        rot_attr.Set(Vt.QuatfArray([Gf.Quatf(float(w), float(x), float(y), float(z))
                                    for x, y, z, w in q]), float(i))
    UsdSkel.BindingAPI.Apply(skel.GetPrim()).CreateAnimationSourceRel().SetTargets(
        [Sdf.Path(ANIMATION_PATH)])

    counts = Vt.IntArray([3] * len(faces))
    indices = Vt.IntArray([int(x) for x in np.asarray(faces).reshape(-1)])
    body = UsdGeom.Mesh.Define(stage, BODY_PATH)
    _mesh_topology(body, counts, indices, colors)
    body.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(rest))
    body.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(*rest.min(0).tolist()),
                                         Gf.Vec3f(*rest.max(0).tolist())]))
    body.CreateVisibilityAttr(UsdGeom.Tokens.invisible)
    binding = UsdSkel.BindingAPI.Apply(body.GetPrim())
    binding.CreateSkeletonRel().SetTargets([Sdf.Path(SKELETON_PATH)])
    influences = int(np.asarray(skin_indices).shape[1])
    binding.CreateJointIndicesPrimvar(False, influences).Set(
        Vt.IntArray([int(x) for x in np.asarray(skin_indices).reshape(-1)]))
    binding.CreateJointWeightsPrimvar(False, influences).Set(
        Vt.FloatArray.FromNumpy(np.asarray(skin_weights, dtype=np.float32).reshape(-1)))
    binding.CreateGeomBindTransformAttr(Gf.Matrix4d(1.0))

    surf = UsdGeom.Mesh.Define(stage, SURFACE_PATH)
    _mesh_topology(surf, counts, indices, colors)
    p_attr = surf.CreatePointsAttr()
    e_attr = surf.CreateExtentAttr()
    for i in range(n):
        p_attr.Set(Vt.Vec3fArray.FromNumpy(pts[i]), float(i))
        e_attr.Set(Vt.Vec3fArray([Gf.Vec3f(*pts[i].min(0).tolist()),
                                  Gf.Vec3f(*pts[i].max(0).tolist())]), float(i))
    return stage


def _mesh_topology(mesh: Any, counts: Any, indices: Any, colors: np.ndarray | None) -> None:
    from pxr import UsdGeom, Vt

    mesh.CreateFaceVertexCountsAttr(counts)
    mesh.CreateFaceVertexIndicesAttr(indices)
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreateOrientationAttr(UsdGeom.Tokens.rightHanded)
    if colors is not None:
        pv = mesh.CreateDisplayColorPrimvar(UsdGeom.Tokens.vertex)
        pv.Set(Vt.Vec3fArray.FromNumpy(np.asarray(colors, dtype=np.float32)))


def save_capture_usd(path: str | os.PathLike[str], stage: Any) -> Path:
    """Write a stage to ``path`` (``.usdc``, ``.usda`` or ``.usd``) atomically.

    Returns:
        The path written.

    Raises:
        ConfigError: If the suffix is not a USD one.
    """
    target = Path(path)
    if target.suffix.lower() not in (".usdc", ".usda", ".usd"):
        raise ConfigError(f"{target}: USD output must end in .usdc, .usda or .usd")
    with atomic_path(target) as tmp:
        if not stage.GetRootLayer().Export(str(tmp)):
            raise ConfigError(f"usd-core could not write {target}")
    return target


__all__ = ["ANIMATION_PATH", "BODY_PATH", "RIG_PATH", "ROOT_PATH", "SKELETON_PATH",
           "SURFACE_PATH", "USD_HINT", "capture_stage", "have_usd", "joint_paths",
           "save_capture_usd"]
