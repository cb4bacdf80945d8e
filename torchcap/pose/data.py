"""Detections prepared for the batch pose energy.

* 2D joints keep their confidences, zeroed below ``min_confidence`` and in
  frames without a person, so those joints carry no data term.
* The detector's root-relative 3D joints are normalised to an average body;
  :func:`rescale_to_bones` gives them the actor's bone lengths, bone by bone
  from the pelvis, keeping every bone's direction.
* :func:`root_translation` is the closed-form translation that puts a
  root-relative skeleton onto the 2D joints through the camera (linear least
  squares in ``t``).
* ``use3d`` (``w_f``) keeps a frame's 3D detection only when it agrees with its
  2D one: PCK of the 2D joints against the projected 3D joints (placed by
  :func:`root_translation`) at a radius of ``pck_radius`` times the 2D
  bounding-box height must be **at least** ``pck_threshold`` (passing frames use
  E3d; failing frames do not).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from torchcap.camera.camera import Camera
from torchcap.errors import ShapeError
from torchcap.functional.kinematics import bone_lengths, rescale_bones
from torchcap.rig.joints import NUM_JOINTS, PARENTS

MIN_JOINTS_FOR_TRANSLATION = 3
"""A frame needs this many confident joints for a closed-form root translation."""


@dataclasses.dataclass(frozen=True)
class PoseData:
    """Per-frame data terms of the batch stage (float64 tensors).

    Attributes:
        joints2d: ``(N, 16, 2)`` pixels (zeros where unusable).
        conf2d: ``(N, 16)`` weights of the 2D joints (0 = no term).
        joints3d: ``(N, 16, 3)`` root-relative 3D joints with the actor's bone
            lengths, camera axes, metres (zeros where unusable).
        use3d: ``(N,)`` bool, ``w_f``: the frame's 3D detection is used.
        valid: ``(N,)`` bool, a person was detected.
        pck: ``(N,)`` the PCK of 2D against projected 3D detections (NaN where invalid).
    """

    joints2d: torch.Tensor
    conf2d: torch.Tensor
    joints3d: torch.Tensor
    use3d: torch.Tensor
    valid: torch.Tensor
    pck: torch.Tensor

    @property
    def num_frames(self) -> int:
        """``N``."""
        return int(self.joints2d.shape[0])


def rescale_to_bones(joints: torch.Tensor, bone_lengths: torch.Tensor) -> torch.Tensor:
    """Give a 16-joint skeleton other bone lengths, keeping each bone's direction.

    Args:
        joints: ``(..., 16, 3)`` joints (root-relative or not).
        bone_lengths: ``(16,)`` length of the bone from each joint's parent
            (entry 0, the root, is unused).

    Returns:
        ``(..., 16, 3)``, the root where it was.
    """
    return rescale_bones(joints, bone_lengths, PARENTS)


def bone_lengths_of(joints: torch.Tensor) -> torch.Tensor:
    """Length of the bone from each joint's parent, ``(..., 16)`` (0 for the root)."""
    return bone_lengths(joints, PARENTS)


def normalized_rays(camera: Camera, pixels: torch.Tensor) -> torch.Tensor:
    """``(x/z, y/z)`` of the rays through ``pixels (..., 2)`` (distortion undone)."""
    one = torch.ones(pixels.shape[:-1], dtype=pixels.dtype)
    return camera.unproject(pixels, one)[..., :2]


def root_translation(relative: torch.Tensor, pixels: torch.Tensor, weights: torch.Tensor,
                     camera: Camera) -> tuple[torch.Tensor, torch.Tensor]:
    """Closed-form translation putting root-relative joints onto their 2D detections.

    Solves, per frame, the weighted linear least squares
    ``(X_i + t_x) - x_i (Z_i + t_z) = 0``, ``(Y_i + t_y) - y_i (Z_i + t_z) = 0``
    with ``(x_i, y_i)`` the normalised rays of the pixels.

    Args:
        relative: ``(N, J, 3)`` root-relative joints, camera axes, metres.
        pixels: ``(N, J, 2)`` detections.
        weights: ``(N, J)`` non-negative weights (0 = ignore).
        camera: The camera.

    Returns:
        ``(t (N, 3), ok (N,))``; ``ok`` is False (and ``t`` NaN) for frames with
        fewer than :data:`MIN_JOINTS_FOR_TRANSLATION` weighted joints or a
        solution behind the camera.
    """
    if relative.shape[:-1] != pixels.shape[:-1] or relative.shape[:-1] != weights.shape:
        raise ShapeError(f"root_translation: shapes {tuple(relative.shape)}, "
                         f"{tuple(pixels.shape)} and {tuple(weights.shape)} disagree")
    dt = torch.float64
    rel, w = relative.to(dt), weights.to(dt)
    ray = normalized_rays(camera, pixels.to(dt).nan_to_num(0.0))
    x, y = ray[..., 0], ray[..., 1]
    zeros, ones = torch.zeros_like(x), torch.ones_like(x)
    # rows (N, J, 2, 3) and right-hand sides (N, J, 2)
    a = torch.stack([torch.stack([ones, zeros, -x], -1), torch.stack([zeros, ones, -y], -1)], -2)
    b = torch.stack([x * rel[..., 2] - rel[..., 0], y * rel[..., 2] - rel[..., 1]], -1)
    aw = a * w[..., None, None]
    ata = torch.einsum("njki,njkl->nil", aw, a)
    atb = torch.einsum("njki,njk->ni", aw, b)
    enough = (w > 0).sum(-1) >= MIN_JOINTS_FOR_TRANSLATION
    eye = torch.eye(3, dtype=dt)
    t = torch.linalg.solve(torch.where(enough[:, None, None], ata, eye), atb)
    ok = enough & torch.isfinite(t).all(-1) & (t[:, 2] > 0)
    return torch.where(ok[:, None], t, torch.full_like(t, float("nan"))), ok


def prepare(
    joints2d: np.ndarray | torch.Tensor,
    conf2d: np.ndarray | torch.Tensor,
    joints3d: np.ndarray | torch.Tensor,
    valid: np.ndarray | torch.Tensor,
    bone_lengths: torch.Tensor,
    camera: Camera,
    *,
    min_confidence: float,
    pck_threshold: float,
    pck_radius: float,
) -> PoseData:
    """Build the :class:`PoseData` of a clip from detector output.

    Args:
        joints2d: ``(N, 16, 2)`` pixels (NaN where missing).
        conf2d: ``(N, 16)`` confidences in ``[0, 1]``.
        joints3d: ``(N, 16, 3)`` root-relative 3D joints, metres, camera axes.
        valid: ``(N,)`` whether a person was found.
        bone_lengths: ``(16,)`` the actor's bone lengths (see :func:`rescale_to_bones`).
        camera: The camera.
        min_confidence: 2D joints below this confidence get no term.
        pck_threshold: ``w_f = 1`` when the frame's PCK is at least this.
        pck_radius: PCK radius as a fraction of the 2D bounding-box height.

    Returns:
        The :class:`PoseData`.
    """
    dt = torch.float64
    j2 = torch.as_tensor(np.asarray(joints2d), dtype=dt)
    c2 = torch.as_tensor(np.asarray(conf2d), dtype=dt)
    j3 = torch.as_tensor(np.asarray(joints3d), dtype=dt)
    ok = torch.as_tensor(np.asarray(valid), dtype=torch.bool)
    n = j2.shape[0]
    if j2.shape != (n, NUM_JOINTS, 2) or c2.shape != (n, NUM_JOINTS) \
            or j3.shape != (n, NUM_JOINTS, 3) or ok.shape != (n,):
        raise ShapeError(f"detections must be joints2d (N, 16, 2), conf2d (N, 16), joints3d "
                         f"(N, 16, 3), valid (N,); got {tuple(j2.shape)}, {tuple(c2.shape)}, "
                         f"{tuple(j3.shape)}, {tuple(ok.shape)}")
    finite2 = torch.isfinite(j2).all(-1)
    conf = torch.where(ok[:, None] & finite2 & (c2 >= min_confidence), c2,
                       torch.zeros_like(c2)).clamp(0.0, 1.0)
    j2 = torch.where(conf[..., None] > 0, j2, torch.zeros_like(j2))
    finite3 = torch.isfinite(j3).all(-1).all(-1) & ok
    j3 = torch.where(finite3[:, None, None], j3, torch.zeros_like(j3))
    j3 = rescale_to_bones(j3 - j3[:, :1], bone_lengths.to(dt))
    # w_f: does the 3D detection, placed by the closed-form translation, match the 2D one?
    t, t_ok = root_translation(j3, j2, conf, camera)
    projected = camera.project(j3 + t.nan_to_num(0.0)[:, None])
    dist = (projected - j2).norm(dim=-1)
    used = conf > 0
    big = torch.finfo(dt).max
    lo = torch.where(used[..., None], j2, torch.full_like(j2, big)).amin(1)
    hi = torch.where(used[..., None], j2, torch.full_like(j2, -big)).amax(1)
    height = (hi[:, 1] - lo[:, 1]).clamp_min(1.0)
    hits = ((dist <= pck_radius * height[:, None]) & used).sum(-1).to(dt)
    pck = torch.where(t_ok & finite3, hits / used.sum(-1).clamp_min(1).to(dt),
                      torch.full((n,), float("nan"), dtype=dt))
    use3d = t_ok & finite3 & (pck >= pck_threshold)
    return PoseData(joints2d=j2, conf2d=conf, joints3d=j3, use3d=use3d, valid=ok, pck=pck)
