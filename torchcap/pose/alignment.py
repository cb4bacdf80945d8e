"""How ``E3d`` lines the fitted joints up with the root-relative 3D detections.

The 3D detections carry no camera-space position, so ``E3d`` compares the two
skeletons only up to translations, eliminated in closed form. Both sides go
through one linear operator ``A`` ``(16, 16)`` over the joint axis, and
``E3d = mean_f (w_f / 16) sum_i |(A J_f)_i - (A d3d_f)_i|^2``:

* ``"global"``: one translation per frame, the issue's and MonoPerfCap's
  ``|J_i - (d3d_i + t_f)|^2``; with ``t_f`` eliminated, ``A = I - 1 1^T / 16``
  (both skeletons centred on their joint means).
* ``"parts"`` (default): one translation for the torso and one per limb. The
  eight torso joints (:data:`TORSO_JOINTS`) are compared centred on the torso's
  mean; each limb's middle and end joint (elbow and wrist, knee and ankle) is
  compared relative to the limb's root (shoulder or hip, :data:`LIMB_ROOTS`).
  An error of the detector in the torso's 3D orientation then no longer pulls
  the limbs, which measurably lowers the root-relative error on every
  synthetic sequence of BENCHMARKS.md.

``A`` annihilates a translation common to all joints in both forms, so ``E3d``
never sees the unknown camera-space position of the 3D detections.
"""

from __future__ import annotations

import torch

from torchcap.config import check_e3d_align
from torchcap.errors import ShapeError
from torchcap.rig.joints import JOINT_INDEX, NUM_JOINTS

TORSO_JOINTS: tuple[str, ...] = (
    "pelvis", "spine", "neck", "head",
    "left_shoulder", "right_shoulder", "left_hip", "right_hip",
)
"""The joints ``"parts"`` compares centred on their own mean."""

LIMB_ROOTS: dict[str, str] = {
    "left_elbow": "left_shoulder", "left_wrist": "left_shoulder",
    "right_elbow": "right_shoulder", "right_wrist": "right_shoulder",
    "left_knee": "left_hip", "left_ankle": "left_hip",
    "right_knee": "right_hip", "right_ankle": "right_hip",
}
"""Limb joint -> the root joint ``"parts"`` measures it from."""


def e3d_operator(alignment: str, dtype: torch.dtype = torch.float64) -> torch.Tensor:
    """The operator ``A`` ``(16, 16)`` of an alignment (module doc).

    Row ``i`` of ``A J`` is joint ``i``'s residual position: ``A`` applies to
    joint arrays ``(..., 16, 3)`` as the matrix product ``A @ J``
    (:func:`align_joints`).

    Args:
        alignment: One of :data:`~torchcap.config.E3D_ALIGNMENTS`.
        dtype: Floating dtype of the result.

    Returns:
        ``(16, 16)`` tensor whose rows each sum to 0.

    Raises:
        ConfigError: If ``alignment`` is not a known name.

    Example:
        >>> a = e3d_operator("global")
        >>> bool(torch.allclose(a.sum(1), torch.zeros(16, dtype=a.dtype)))
        True
    """
    check_e3d_align(alignment)
    if alignment == "global":
        return torch.eye(NUM_JOINTS, dtype=dtype) - 1.0 / NUM_JOINTS
    a = torch.zeros(NUM_JOINTS, NUM_JOINTS, dtype=dtype)  # "parts"
    torso = [JOINT_INDEX[n] for n in TORSO_JOINTS]
    for i in torso:
        a[i, torso] = -1.0 / len(torso)
        a[i, i] += 1.0
    for joint, root in LIMB_ROOTS.items():
        a[JOINT_INDEX[joint], JOINT_INDEX[joint]] = 1.0
        a[JOINT_INDEX[joint], JOINT_INDEX[root]] = -1.0
    return a


def align_joints(joints: torch.Tensor, operator: torch.Tensor) -> torch.Tensor:
    """``A J`` over the joint axis: ``(..., 16, 3)`` -> ``(..., 16, 3)``.

    Args:
        joints: ``(..., 16, 3)`` joint positions.
        operator: ``(16, 16)`` from :func:`e3d_operator`.

    Raises:
        ShapeError: If ``joints`` is not ``(..., 16, 3)``.
    """
    if joints.dim() < 2 or tuple(joints.shape[-2:]) != (NUM_JOINTS, 3):
        raise ShapeError(f"joints must be (..., {NUM_JOINTS}, 3), got {tuple(joints.shape)}")
    return operator.to(joints) @ joints
