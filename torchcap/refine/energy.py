"""The refinement energy of one frame, as residual rows for the LM engine.

``E_ref(S_f) = E_con(S_f) + w_stab E_stab(S_f)`` (MonoPerfCap), per frame ``f``:

* ``E_con = (1 / M) sum_k rho([n_k^T (Pi(v_k(S_f)) - s_k)]^2)``: point-to-line
  distances (pixels) of the matched outline vertices ``v_k`` to the tangent
  lines of their silhouette points ``s_k`` (normal ``n_k``), under a Huber
  kernel ``rho``; ``M`` is the mean match count of the frames solved together
  (one number, so that one kernel threshold in pixels holds for all of them).
  ``v_k`` is the template's vertex skinned by ``S_f`` with the rig's own
  linear-blend skinning, evaluated for the matched vertices only
  (the rows of :func:`dense_bags`), and differentiated by autograd. Distances of vertices
  inside the silhouette can weigh less (``inside``, :func:`con_residual`).
* ``E_stab = (1 / 16) sum_i |J_i(S_f) - J_i(S_f^*)|^2`` (metres^2): the joints
  stay near the batch pose ``S_f^*``; a common depth shift can weigh less
  (``depth``, :func:`stab_residual`).

Rows are frames: the residual functions map ``y (B, R, 33)`` (scaled
parameters ``y = Lambda s`` as in the batch stage) to ``(B, R, m)``.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from torchcap.camera.camera import Camera
from torchcap.functional.kinematics_jacobian import joint_twists, joints_jacobian
from torchcap.geometry.rotations import skew
from torchcap.rig.joints import JOINT_INDEX, NUM_JOINTS
from torchcap.rig.skeleton import Skeleton
from torchcap.rig.template import Template


def dense_bags(template: Template, dtype: torch.dtype = torch.float64) -> torch.Tensor:
    """Every vertex's skinning weights folded with its rest position, dense ``(V, 64)``.

    Column ``4 j + c`` holds ``w_vj [x, y, z, 1]_c``, so that the posed vertex is
    ``bags @ A`` with ``A (64, 3)`` the joints' affine skinning matrices
    (:func:`skinning_table`).
    """
    sk = template.skinning
    out = torch.zeros(template.num_vertices, 4 * NUM_JOINTS, dtype=dtype)
    return out.scatter_add_(1, sk.bag_indices, sk.bag_weights.to(dtype))


def skinning_table(transforms: torch.Tensor, inv_rest: torch.Tensor) -> torch.Tensor:
    """``(..., 16, 4, 4)`` posed transforms to the ``(..., 64, 3)`` table of :func:`dense_bags`."""
    a = (transforms @ inv_rest.to(transforms))[..., :3, :]  # (..., 16, 3, 4)
    return a.transpose(-1, -2).reshape(*a.shape[:-3], 4 * NUM_JOINTS, 3)


def skinning_table_jacobian(skeleton: Skeleton, params: torch.Tensor, inv_rest: torch.Tensor
                            ) -> tuple[torch.Tensor, torch.Tensor]:
    """The :func:`skinning_table` at ``params (..., 33)`` and its Jacobian, in closed form.

    Parameter ``p`` moves joint ``k``'s skinning matrix ``A_k = (T_k M_k)[:3]`` by its
    world twist (:func:`~torchcap.functional.kinematics_jacobian.joint_twists`):
    ``dA_k / dp = [w_p]x A_k + v_p e_4^T`` where it moves the joint, else 0. The
    cross products of all 33 parameters are one product with the stacked
    ``[w_p]x^T`` (``(64, 3) @ (3, 99)`` per frame).

    Returns:
        ``(table (..., 64, 3), jacobian (..., 64, 33, 3))`` with
        ``jacobian[..., q, p, :] = d table[..., q, :] / d params[..., p]``.
    """
    transforms, w, v, moves = joint_twists(params, skeleton.rest_joints.to(params),
                                           skeleton._parents, skeleton.dof_axes,
                                           skeleton._dof_joint)
    table = skinning_table(transforms, inv_rest)  # (..., 64, 3): row 4 k + c is column c of A_k
    lead, num_p = params.shape[:-1], params.shape[-1]
    stacked = skew(w).transpose(-1, -2).transpose(-3, -2).reshape(*lead, 3, num_p * 3)
    d = (table @ stacked).reshape(*lead, NUM_JOINTS, 4, num_p, 3)
    d[..., 3, :, :] += v[..., None, :, :]  # the translation column
    d = d * moves.T.to(d.dtype)[:, None, :, None]
    return table, d.reshape(*lead, 4 * NUM_JOINTS, num_p, 3)


def con_residual(skeleton: Skeleton, inv_rest: torch.Tensor, camera: Camera,
                 inv_scale: torch.Tensor, inside: float = 1.0) -> Callable[..., torch.Tensor]:
    """The ``E_con`` rows ``(B, R, M)``: weighted point-to-line distances of each frame.

    The returned function takes ``y (B, R, 33)`` and the solver's ``args``:
    ``bags (B, R, M, 64)``, ``targets (B, R, M, 2)``, ``normals (B, R, M, 2)``,
    ``weight (B, R, M)`` (square-root weights, 0 where unmatched) and the
    ``E_stab`` reference joints (unused here).

    ``inside`` scales the distances of vertices that lie inside the silhouette
    (``n . (Pi(v) - s) < 0``: the silhouette reaches beyond the model there, as
    clothing the template lacks does); those outside it keep weight 1.
    """

    def fn(y: torch.Tensor, bags: torch.Tensor, targets: torch.Tensor, normals: torch.Tensor,
           weight: torch.Tensor, ref: torch.Tensor) -> torch.Tensor:
        s = y * inv_scale.to(y)
        transforms = skeleton.forward_kinematics(s, check=False).transforms
        verts = bags @ skinning_table(transforms, inv_rest)  # (B, R, M, 3)
        pix = camera.project(verts)
        e = ((pix - targets) * normals).sum(-1) * weight
        return e if inside == 1.0 else torch.where(e < 0, inside * e, e)

    return fn


def con_jacobian(skeleton: Skeleton, inv_rest: torch.Tensor, camera: Camera,
                 inv_scale: torch.Tensor, inside: float = 1.0
                 ) -> Callable[..., torch.Tensor] | None:
    """The Jacobian ``(B, R, M, 33)`` of :func:`con_residual`, by the chain rule through LBS.

    Everything is in closed form: each parameter moves the joints' skinning
    matrices by one world twist (:func:`skinning_table_jacobian`), each vertex
    is linear in those matrices (``bags @ A``), and the pinhole projection and
    the point-to-line distance have simple derivatives. ``None`` for a camera
    with lens distortion (autograd then differentiates :func:`con_residual` whole).
    """
    if camera.has_distortion:
        return None
    k = camera.K.double()
    fx, fy, cx, cy = float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2])

    def jac(y: torch.Tensor, bags: torch.Tensor, targets: torch.Tensor, normals: torch.Tensor,
            weight: torch.Tensor, ref: torch.Tensor) -> torch.Tensor:
        inv = inv_scale.to(y)
        tab, dtab = skinning_table_jacobian(skeleton, y * inv, inv_rest)
        verts = bags @ tab  # (B, R, M, 3)
        x, yy, z = verts.unbind(-1)
        # d e / d v = (fx n_u / z, fy n_v / z, -(fx n_u x + fy n_v y) / z^2), times the weight
        iz = weight / z
        if inside != 1.0:  # the residual's side of the silhouette scales it (con_residual)
            e = (fx * x / z + cx - targets[..., 0]) * normals[..., 0] \
                + (fy * yy / z + cy - targets[..., 1]) * normals[..., 1]
            iz = torch.where(e * weight < 0, inside * iz, iz)
        au = fx * normals[..., 0] * iz
        av = fy * normals[..., 1] * iz
        a = torch.stack([au, av, -(au * x + av * yy) / z], -1)  # (B, R, M, 3)
        # e is linear in the table (v = bags @ table): d e / d p = a . (bags @ d table / d p)
        moved = bags @ dtab.flatten(-2)  # (B, R, M, 33 * 3)
        return (moved.reshape(*moved.shape[:-1], -1, 3) @ a[..., None])[..., 0] * inv

    return jac


TORSO_JOINTS: tuple[int, ...] = tuple(JOINT_INDEX[n] for n in (
    "spine", "neck", "head", "left_shoulder", "right_shoulder"))
"""The joints whose depth about the root ``stab_residual``'s ``torso_depth`` weighs."""

LEG_JOINTS: tuple[int, ...] = tuple(JOINT_INDEX[n] for n in (
    "left_knee", "left_ankle", "right_knee", "right_ankle"))
"""The joints whose depth about the root ``stab_residual``'s ``leg_depth`` weighs."""


def stab_residual(skeleton: Skeleton, inv_scale: torch.Tensor, sqrt_weight: torch.Tensor | float,
                  depth: float = 1.0, relative_depth: float = 1.0,
                  torso_depth: float | None = None, leg_depth: float | None = None
                  ) -> tuple[Callable[..., torch.Tensor], Callable[..., torch.Tensor]]:
    """The ``E_stab`` rows ``(B, R, 48)`` and their analytic Jacobian ``(B, R, 48, 33)``.

    Row ``i`` is ``sqrt_weight (d_i - (1 - depth) e_z (d_root . e_z))`` with
    ``d_i = J_i(S_f) - ref_i`` (``ref (B, R, 16, 3)``, the last arg): with
    ``depth = 1`` the paper's ``J_i(S_f) - J_i(S_f^*)``; below 1 a shift of the
    whole body along the camera's ``z`` costs ``depth^2`` times as much, so the
    silhouette's size can correct the batch stage's depth while the joints'
    depths relative to the root (which a silhouette barely sees) stay held.

    Each joint's depth relative to the root, ``(d_i - d_root) . e_z``, is
    weighted by ``relative_depth``, except on the ``TORSO_JOINTS`` (spine, neck,
    head, shoulders), which take ``torso_depth``, and the ``LEG_JOINTS`` (knees,
    ankles), which take ``leg_depth`` (``None``: ``relative_depth`` for either).
    A torso that leans towards or away from the camera changes its outline (its
    foreshortened length, the head over the hips), so the torso's can be held
    more loosely. So can the legs' where the outline is theirs: it fixes where
    a knee and an ankle are in the image, and with the bones' lengths how far
    each bone reaches in depth, while the batch stage's depth swing of a walking
    leg is about half the true one (the CMU walk: 0.41-0.50 of it at the knees).
    The sign of that depth, which the outline cannot tell, stays the batch
    pose's wherever a bone reaches well out of the image plane. Under a skirt
    the outline is the skirt's, and loosely held legs follow it
    (docs/conventions.md).
    """
    common = float(depth)
    rel_t = torch.full((NUM_JOINTS,), float(relative_depth), dtype=torch.float64)
    if torso_depth is not None:
        rel_t[list(TORSO_JOINTS)] = float(torso_depth)
    if leg_depth is not None:
        rel_t[list(LEG_JOINTS)] = float(leg_depth)
    plain = bool((rel_t == 1.0).all()) and common == 1.0

    def fn(y: torch.Tensor, bags: torch.Tensor, targets: torch.Tensor, normals: torch.Tensor,
           weight: torch.Tensor, ref: torch.Tensor) -> torch.Tensor:
        joints = skeleton.forward_kinematics(y * inv_scale.to(y), check=False).joints
        d = joints - ref
        if not plain:
            z = d[..., 2]
            d = torch.cat([d[..., :2],
                           (rel_t.to(y) * (z - z[..., :1]) + common * z[..., :1])[..., None]], -1)
        return (d * sqrt_weight).flatten(-2)

    def jac(y: torch.Tensor, bags: torch.Tensor, targets: torch.Tensor, normals: torch.Tensor,
            weight: torch.Tensor, ref: torch.Tensor) -> torch.Tensor:
        inv = inv_scale.to(y)
        _, dj = joints_jacobian(y * inv, skeleton.rest_joints.to(y), skeleton._parents,
                                skeleton.dof_axes, skeleton._dof_joint)  # (B, R, 16, 3, 33)
        if not plain:
            dz = dj[..., 2, :]
            dz = rel_t.to(y)[:, None] * (dz - dz[..., :1, :]) + common * dz[..., :1, :]
            dj = torch.cat([dj[..., :2, :], dz[..., None, :]], -2)
        return dj.flatten(-3, -2) * (inv * sqrt_weight)

    return fn, jac


__all__ = ["LEG_JOINTS", "TORSO_JOINTS", "con_jacobian", "con_residual", "dense_bags",
           "skinning_table", "skinning_table_jacobian", "stab_residual"]
