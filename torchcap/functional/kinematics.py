"""Forward kinematics of a tree skeleton, functional form.

Shapes use ``...`` for any leading (batch) dimensions, ``J`` for joints and
``D`` for joint angles (27 for the default skeleton).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import torch

from torchcap._checks import check_finite, check_floating, check_last_dims
from torchcap.geometry.rotations import axis_angle_to_matrix, axis_rotation_matrix
from torchcap.geometry.transforms import make_rigid

NUM_ROOT_PARAMS = 6
"""Leading pose parameters of the root: translation ``[0:3]`` (m), axis-angle ``[3:6]`` (rad)."""


class FKResult(NamedTuple):
    """Output of forward kinematics.

    Attributes:
        joints: World joint positions, shape ``(..., J, 3)``.
        transforms: World-from-joint rigid transforms, shape ``(..., J, 4, 4)``;
            ``transforms[..., j, :3, 3] == joints[..., j]``.
    """

    joints: torch.Tensor
    transforms: torch.Tensor


def local_rotations(
    angles: torch.Tensor,
    dof_axes: torch.Tensor,
    dof_joint: Sequence[int],
    num_joints: int,
) -> list[torch.Tensor | None]:
    """Compose each joint's local rotation from its hinge angles.

    Args:
        angles: Joint angles, shape ``(..., D)``, radians.
        dof_axes: Unit axis of each angle in its joint frame, shape ``(D, 3)``.
        dof_joint: Joint index of each angle, length ``D``; a joint's angles
            compose in order, the first outermost.
        num_joints: ``J``.

    Returns:
        A list of length ``J`` with rotations ``(..., 3, 3)``, or ``None`` for
        joints without angles.
    """
    hinge = axis_rotation_matrix(dof_axes.to(angles.dtype), angles)  # (..., D, 3, 3)
    out: list[torch.Tensor | None] = [None] * num_joints
    for d, j in enumerate(dof_joint):
        r = hinge[..., d, :, :]
        prev = out[j]
        out[j] = r if prev is None else prev @ r
    return out


def forward_kinematics(
    params: torch.Tensor,
    rest_joints: torch.Tensor,
    parents: Sequence[int],
    dof_axes: torch.Tensor,
    dof_joint: Sequence[int],
    *,
    check: bool = True,
) -> FKResult:
    """Pose a skeleton: world joint positions and world-from-joint transforms.

    The root (joint 0) sits at ``params[..., 0:3]`` with rotation
    ``axis_angle_to_matrix(params[..., 3:6])``. Every other joint ``j`` sits at
    ``parent_transform @ (rest_joints[j] - rest_joints[parent])`` and adds its
    local rotation from the hinge angles ``params[..., 6:]``. At ``params == 0``
    the transforms are pure translations to ``rest_joints - rest_joints[0]``.

    Args:
        params: Pose parameters, shape ``(..., 6 + D)``.
        rest_joints: Rest joint positions, shape ``(J, 3)``.
        parents: Parent index per joint, ``-1`` for the root; parents precede children.
        dof_axes: Unit hinge axes, shape ``(D, 3)``.
        dof_joint: Joint index of each hinge angle, length ``D``.
        check: Validate shape and finiteness of ``params``.

    Returns:
        :class:`FKResult` with ``joints (..., J, 3)`` and ``transforms (..., J, 4, 4)``.

    Raises:
        ShapeError: If ``params`` has the wrong last dimension, is not floating
            point, or holds NaN/inf (when ``check``).
    """
    num_dofs = len(dof_joint)
    if check:
        check_last_dims(params, (NUM_ROOT_PARAMS + num_dofs,), "params")
        check_floating(params, "params")
        check_finite(params, "params")
    rest = rest_joints.to(dtype=params.dtype, device=params.device)
    num_joints = rest.shape[0]
    local = local_rotations(
        params[..., NUM_ROOT_PARAMS:], dof_axes.to(rest.device), dof_joint, num_joints
    )

    root_rot = axis_angle_to_matrix(params[..., 3:6])
    rot: list[torch.Tensor] = []
    pos: list[torch.Tensor] = []
    for j in range(num_joints):
        p = parents[j]
        lr = local[j]
        if p < 0:
            r = root_rot if lr is None else root_rot @ lr
            x = params[..., 0:3]
        else:
            offset = rest[j] - rest[p]
            x = pos[p] + (rot[p] @ offset)
            r = rot[p] if lr is None else rot[p] @ lr
        rot.append(r)
        pos.append(x)
    joints = torch.stack(pos, dim=-2)
    transforms = make_rigid(torch.stack(rot, dim=-3), joints)
    return FKResult(joints=joints, transforms=transforms)


def bone_lengths(joints: torch.Tensor, parents: Sequence[int]) -> torch.Tensor:
    """Length of the bone from each joint's parent to it, ``(..., J)``; 0 for the root.

    Args:
        joints: ``(..., J, 3)``.
        parents: Parent per joint, ``-1`` for the root.
    """
    index = torch.tensor([max(p, 0) for p in parents], device=joints.device)
    return (joints - joints[..., index, :]).norm(dim=-1)


def rescale_bones(joints: torch.Tensor, lengths: torch.Tensor, parents: Sequence[int]
                  ) -> torch.Tensor:
    """Give a skeleton other bone lengths, keeping each bone's direction.

    Args:
        joints: ``(..., J, 3)`` joints.
        lengths: ``(J,)`` length of the bone from each joint's parent (entry of the
            root unused).
        parents: Parent per joint, ``-1`` for the root; parents precede children.

    Returns:
        ``(..., J, 3)``, the root where it was; a zero-length bone stays zero.
    """
    out = [joints[..., 0, :]]
    for j in range(1, joints.shape[-2]):
        p = parents[j]
        d = joints[..., j, :] - joints[..., p, :]
        unit = d / d.norm(dim=-1, keepdim=True).clamp_min(1e-9)
        out.append(out[p] + lengths[j].to(joints) * unit)
    return torch.stack(out, dim=-2)

