"""A fitted motion as a skinned skeleton's animation in the world frame (glTF and USD).

The exported skeleton is :func:`torchcap.io.gltf.rigged_gltf`'s: joint ``j`` is
a node whose rest (bind) transform is the translation to its bind position
``F b_j`` (``F = diag(1, -1, -1)`` turns the body frame ``y`` up), with the
identity rotation, and the mesh is ``F v`` of the template's rest vertices.
A frame's world transform of joint ``j`` must skin the mesh as torchcap's LBS
does, then move it into the world frame ``A`` (:mod:`torchcap.export.world`)::

    W_j = A  G_j(params)  G_j(bind)^-1  F^-1  T(F b_j)

with ``G`` the skeleton's world-from-joint transforms. Its local transform
``L_j = W_parent^-1 W_j`` has the constant translation of the rest skeleton
for every joint but the root, so an animation holds the root's translation
and every joint's rotation (:class:`JointAnimation`).

Example:
    >>> import torch
    >>> from torchcap.rig.template import Template
    >>> t = Template.default()
    >>> anim = joint_animation(t, torch.zeros(2, 33, dtype=torch.float64), np.eye(4))
    >>> anim.rotations.shape, anim.translations.shape
    ((2, 16, 4), (2, 16, 3))
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np
import torch

from torchcap.errors import RigError, ShapeError
from torchcap.rig.joints import NUM_JOINTS, NUM_PARAMS, PARENTS
from torchcap.rig.template import Template

BODY_TO_YUP = np.diag([1.0, -1.0, -1.0])
"""``F``: the body frame (``y`` down, facing ``-z``) turned to glTF's (``y`` up, facing ``+z``)."""


@dataclass(frozen=True)
class JointAnimation:
    """The world-frame animation of the 16 joints over ``N`` frames.

    Attributes:
        world: Joint world transforms ``W_j`` per frame, ``(N, 16, 4, 4)`` float64.
        translations: Local translations ``(N, 16, 3)`` (constant but for the root).
        rotations: Local rotations as unit quaternions ``(x, y, z, w)`` (glTF order),
            ``(N, 16, 4)``, sign-continuous over frames.
        bind_positions: The joints' bind positions in the exported mesh space
            (``F b_j``), ``(16, 3)``.
        rest_offsets: Local rest translations (``F (b_j - b_parent)``, the root's
            ``F b_0``), ``(16, 3)``.
    """

    world: np.ndarray
    translations: np.ndarray
    rotations: np.ndarray
    bind_positions: np.ndarray
    rest_offsets: np.ndarray

    @property
    def num_frames(self) -> int:
        """``N``."""
        return int(self.world.shape[0])

    def skinning_matrices(self) -> np.ndarray:
        """``W_j T(-F b_j)`` per frame and joint, ``(N, 16, 4, 4)``: mesh space to world."""
        ibm = np.tile(np.eye(4), (NUM_JOINTS, 1, 1))
        ibm[:, :3, 3] = -self.bind_positions
        return self.world @ ibm


def matrix_to_quaternion_xyzw(rot: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` to unit quaternions ``(x, y, z, w)``, ``w >= 0``.

    Shepperd's method (the best-conditioned of four candidates per matrix).

    Example:
        >>> matrix_to_quaternion_xyzw(np.eye(3)).tolist()
        [0.0, 0.0, 0.0, 1.0]
    """
    m = np.asarray(rot, dtype=np.float64)
    tr = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]
    cands = np.stack([
        np.stack([m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0],
                  m[..., 1, 0] - m[..., 0, 1], 1.0 + tr], -1),
        np.stack([1.0 + m[..., 0, 0] - m[..., 1, 1] - m[..., 2, 2], m[..., 0, 1] + m[..., 1, 0],
                  m[..., 0, 2] + m[..., 2, 0], m[..., 2, 1] - m[..., 1, 2]], -1),
        np.stack([m[..., 0, 1] + m[..., 1, 0], 1.0 - m[..., 0, 0] + m[..., 1, 1] - m[..., 2, 2],
                  m[..., 1, 2] + m[..., 2, 1], m[..., 0, 2] - m[..., 2, 0]], -1),
        np.stack([m[..., 0, 2] + m[..., 2, 0], m[..., 1, 2] + m[..., 2, 1],
                  1.0 - m[..., 0, 0] - m[..., 1, 1] + m[..., 2, 2], m[..., 1, 0] - m[..., 0, 1]],
                 -1),
    ], -2)  # (..., 4, 4): candidate k is largest in component (3, 0, 1, 2)[k]
    pick = np.argmax(np.stack([tr, m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]], -1), axis=-1)
    q = np.take_along_axis(cands, pick[..., None, None], axis=-2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., 3:4] < 0.0, -q, q)


def continuous_quaternions(q: np.ndarray) -> np.ndarray:
    """Flip signs along axis 0 so consecutive quaternions ``(N, ..., 4)`` have a positive dot."""
    out = np.array(q, dtype=np.float64)
    for i in range(1, len(out)):
        flip = (out[i] * out[i - 1]).sum(-1) < 0.0
        out[i][flip] = -out[i][flip]
    return out


def _invert(m: np.ndarray) -> np.ndarray:
    out = np.zeros_like(m)
    rt = np.swapaxes(m[..., :3, :3], -1, -2)
    out[..., :3, :3] = rt
    out[..., :3, 3] = -(rt @ m[..., :3, 3:4])[..., 0]
    out[..., 3, 3] = 1.0
    return out


def joint_animation(template: Template, params: torch.Tensor | np.ndarray,
                    world_from_camera: np.ndarray) -> JointAnimation:
    """The world-frame animation of a fitted motion (module doc).

    Args:
        template: The actor's template (its skeleton and bind pose).
        params: Camera-frame pose per frame, ``(N, 33)``.
        world_from_camera: ``A``, ``(4, 4)`` (:class:`~torchcap.export.world.WorldFrame`).

    Returns:
        The :class:`JointAnimation`.

    Raises:
        RigError: If ``template`` has no skeleton.
        ShapeError: If ``params`` is not ``(N, 33)`` with ``N >= 1`` or not finite.
    """
    if getattr(template, "skeleton", None) is None:
        raise RigError("the template has no rig; export needs a rigged template")
    p = torch.as_tensor(np.asarray(params) if not isinstance(params, torch.Tensor) else params)
    if p.dim() != 2 or p.shape[1] != NUM_PARAMS or p.shape[0] < 1:
        raise ShapeError(f"params must have shape (N, {NUM_PARAMS}) with N >= 1, got "
                         f"{tuple(p.shape)}")
    if not bool(torch.isfinite(p).all()):
        raise ShapeError("params holds NaN or inf; nothing to export")
    a = np.asarray(world_from_camera, dtype=np.float64)
    if a.shape != (4, 4):
        raise ShapeError(f"world_from_camera must have shape (4, 4), got {a.shape}")
    skel = copy.deepcopy(template.skeleton).double()  # Module.double() is in place
    with torch.no_grad():
        g = skel(p.detach().double().cpu()).transforms.numpy()
        g_bind = skel(template.bind_params.detach().double().cpu()).transforms.numpy()
        bind = template.bind_joints.detach().double().cpu().numpy()
    f4 = np.eye(4)
    f4[:3, :3] = BODY_TO_YUP
    bind_pos = bind @ BODY_TO_YUP.T
    to_bind = np.tile(np.eye(4), (NUM_JOINTS, 1, 1))
    to_bind[:, :3, 3] = bind_pos
    # W_j = A G_j G_j(bind)^-1 F^-1 T(F b_j); F^-1 = F
    world = a @ g @ _invert(g_bind) @ f4 @ to_bind
    local = world.copy()
    parents = np.asarray(PARENTS)
    child = np.flatnonzero(parents >= 0)
    local[:, child] = _invert(world[:, parents[child]]) @ world[:, child]
    rest = bind_pos.copy()
    rest[child] = bind_pos[child] - bind_pos[parents[child]]
    quats = continuous_quaternions(matrix_to_quaternion_xyzw(local[..., :3, :3]))
    return JointAnimation(world=world, translations=local[..., :3, 3], rotations=quats,
                          bind_positions=bind_pos, rest_offsets=rest)


__all__ = ["BODY_TO_YUP", "JointAnimation", "continuous_quaternions", "joint_animation",
           "matrix_to_quaternion_xyzw"]
