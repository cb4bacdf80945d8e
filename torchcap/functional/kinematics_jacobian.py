"""Analytic Jacobian of the joint positions with respect to the pose parameters.

For ``x_k`` the world position of joint ``k`` (:func:`forward_kinematics`):

* root translation ``t``: ``dx_k / dt = I``;
* root axis-angle ``a``: ``R(a + da) = Exp(J_l(a) da) R(a)``, so
  ``dx_k = (J_l(a) da) x (x_k - t)``, ``J_l`` the left Jacobian of SO(3);
* hinge ``d`` of joint ``j`` (axis ``a_d`` in the joint frame, the ``i``-th of
  the joint's hinges): its world axis is ``w_d = R_parent(j) H_1 .. H_{i-1} a_d``
  and ``dx_k / dtheta_d = w_d x (x_k - x_j)`` for every joint ``k`` below ``j``
  (``x_j`` itself does not move).

One pass over the joints, no autograd: about ten times cheaper than
forward-mode differentiation of the FK for the pose stage's per-frame blocks.
:func:`joint_twists` gives the same derivatives for the joints' whole frames
(rotations too), as one world twist per parameter.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from torchcap.functional.kinematics import NUM_ROOT_PARAMS, forward_kinematics
from torchcap.geometry.rotations import axis_angle_to_matrix, axis_rotation_matrix, skew


def so3_left_jacobian(axis_angle: torch.Tensor) -> torch.Tensor:
    """``J_l(a) = I + (1 - cos t)/t^2 [a]x + (t - sin t)/t^3 [a]x^2``, shape ``(..., 3, 3)``.

    A series is used below ``t = 1e-4`` (``I + [a]x / 2 + [a]x^2 / 6``).
    """
    theta2 = (axis_angle * axis_angle).sum(-1)[..., None, None]
    theta = theta2.sqrt()
    small = theta < 1e-4
    safe = torch.where(small, torch.ones_like(theta), theta)
    c1 = torch.where(small, 0.5 - theta2 / 24.0, (1.0 - torch.cos(safe)) / (safe * safe))
    c2 = torch.where(small, 1.0 / 6.0 - theta2 / 120.0, (safe - torch.sin(safe)) / safe**3)
    k = skew(axis_angle)
    eye = torch.eye(3, dtype=axis_angle.dtype, device=axis_angle.device)
    return eye + c1 * k + c2 * (k @ k)


def descendants(parents: Sequence[int]) -> torch.Tensor:
    """``below[j, k]``: joint ``k`` is a strict descendant of ``j``, ``(J, J)`` bool."""
    n = len(parents)
    below = torch.zeros(n, n, dtype=torch.bool)
    for k in range(n):
        p = parents[k]
        while p >= 0:
            below[p, k] = True
            p = parents[p]
    return below


def hinge_world_axes(
    params: torch.Tensor,
    rotations: torch.Tensor,
    parents: Sequence[int],
    dof_axes: torch.Tensor,
    dof_joint: Sequence[int],
) -> torch.Tensor:
    """World axis of every hinge, ``(..., D, 3)``: ``R_parent(j) H_1 .. H_{i-1} a_d``.

    Args:
        params: ``(..., 6 + D)`` pose parameters.
        rotations: The posed joints' world rotations ``(..., J, 3, 3)``.
        parents: Parent per joint (``-1`` for the root).
        dof_axes: ``(D, 3)`` hinge axes in their joint frames.
        dof_joint: Joint of each hinge; a joint's hinges compose in order.
    """
    axes = dof_axes.to(rotations)
    hinge = axis_rotation_matrix(axes, params[..., NUM_ROOT_PARAMS:])  # (..., D, 3, 3)
    prefix: dict[int, torch.Tensor] = {}
    cols = []
    for d, j in enumerate(dof_joint):
        p = parents[j]
        base = rotations[..., p, :, :] if p >= 0 else axis_angle_to_matrix(params[..., 3:6])
        before = prefix.get(j)
        frame = base if before is None else base @ before
        cols.append(frame @ axes[d])
        prefix[j] = hinge[..., d, :, :] if before is None else before @ hinge[..., d, :, :]
    if not cols:
        return rotations.new_zeros(*params.shape[:-1], 0, 3)
    return torch.stack(cols, -2)


def joints_jacobian(
    params: torch.Tensor,
    rest_joints: torch.Tensor,
    parents: Sequence[int],
    dof_axes: torch.Tensor,
    dof_joint: Sequence[int],
) -> tuple[torch.Tensor, torch.Tensor]:
    """Joint positions and their Jacobian.

    Args:
        params: ``(..., 6 + D)`` pose parameters.
        rest_joints: ``(J, 3)``.
        parents: Parent per joint (``-1`` for the root).
        dof_axes: ``(D, 3)`` hinge axes.
        dof_joint: Joint of each hinge.

    Returns:
        ``(joints (..., J, 3), jacobian (..., J, 3, 6 + D))``.
    """
    fk = forward_kinematics(params, rest_joints, parents, dof_axes, dof_joint, check=False)
    x = fk.joints
    rot = fk.transforms[..., :3, :3]
    num_j = x.shape[-2]
    num_p = params.shape[-1]
    lead = params.shape[:-1]
    jac = x.new_zeros(*lead, num_j, 3, num_p)
    eye = torch.eye(3, dtype=x.dtype, device=x.device)
    jac[..., 0:3] = eye
    rel_root = x - x[..., :1, :]
    jl = so3_left_jacobian(params[..., 3:6])  # (..., 3, 3)
    # d x_k = (J_l da) x r_k = -[r_k]x J_l da
    jac[..., 3:6] = -skew(rel_root) @ jl[..., None, :, :]
    # hinge world axes: parent rotation times the earlier hinges of the same joint
    below = descendants(parents).to(x.device)
    world_axes = hinge_world_axes(params, rot, parents, dof_axes, dof_joint)  # (..., D, 3)
    jidx = torch.tensor(list(dof_joint), device=x.device)
    origin = x[..., jidx, :]  # (..., D, 3): the joint each hinge turns about
    lever = x[..., None, :, :] - origin[..., :, None, :]  # (..., D, J, 3)
    cross = torch.linalg.cross(world_axes[..., :, None, :].expand_as(lever), lever, dim=-1)
    mask = below[jidx].to(x.dtype)[..., None]  # (D, J, 1)
    # (..., D, J, 3) -> (..., J, 3, D)
    jac[..., NUM_ROOT_PARAMS:] = (cross * mask).permute(*range(len(lead)), -2, -1, -3)
    return x, jac


def joint_twists(
    params: torch.Tensor,
    rest_joints: torch.Tensor,
    parents: Sequence[int],
    dof_axes: torch.Tensor,
    dof_joint: Sequence[int],
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """World transforms and, per pose parameter, the world twist it moves them by.

    Each parameter ``p`` moves every joint frame it affects by one infinitesimal
    rigid motion of the world, ``dT_k / dp = [[ [w_p]x, v_p ], [0, 0]] T_k``:

    * root translation: ``w = 0``, ``v = e_p``;
    * root axis-angle: ``w`` the column of ``J_l(a)``, ``v = -w x t`` (a turn about
      the root);
    * hinge ``d`` of joint ``j``: ``w = w_d`` its world axis, ``v = -w_d x x_j``,
      for joint ``j`` itself (its frame turns) and every joint below it.

    The same twist moves anything rigidly attached to those frames, such as
    the skinning matrices ``T_k M_k``: ``d(T_k M_k) = Xi_p T_k M_k``.

    Args:
        params: ``(..., 6 + D)`` pose parameters.
        rest_joints: ``(J, 3)``.
        parents: Parent per joint (``-1`` for the root).
        dof_axes: ``(D, 3)`` hinge axes.
        dof_joint: Joint of each hinge.

    Returns:
        ``(transforms (..., J, 4, 4), w (..., 6 + D, 3), v (..., 6 + D, 3),
        moves (6 + D, J) bool)``: ``moves[p, k]`` when parameter ``p`` moves joint ``k``'s frame.
    """
    fk = forward_kinematics(params, rest_joints, parents, dof_axes, dof_joint, check=False)
    x = fk.joints
    rot = fk.transforms[..., :3, :3]
    num_j = x.shape[-2]
    num_p = params.shape[-1]
    lead = params.shape[:-1]
    eye = torch.eye(3, dtype=x.dtype, device=x.device)
    root_w = so3_left_jacobian(params[..., 3:6]).transpose(-1, -2)  # rows: the columns of J_l
    jidx = torch.tensor(list(dof_joint), device=x.device, dtype=torch.long)
    hinge_w = hinge_world_axes(params, rot, parents, dof_axes, dof_joint)  # (..., D, 3)
    w = torch.cat([x.new_zeros(*lead, 3, 3), root_w, hinge_w], -2)  # (..., P, 3)
    origin = torch.cat([x[..., :1, :].expand(*lead, 6, 3), x[..., jidx, :]], -2)
    v = -torch.linalg.cross(w, origin, dim=-1)
    v[..., 0:3, :] = eye
    below = descendants(parents).to(x.device)
    own = below | torch.eye(num_j, dtype=torch.bool, device=x.device)
    moves = torch.cat([torch.ones(6, num_j, dtype=torch.bool, device=x.device), own[jidx]], 0)
    assert moves.shape[0] == num_p
    return fk.transforms, w, v, moves
