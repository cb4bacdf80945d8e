"""The :class:`Skeleton` module: a 16-joint kinematic tree holding only buffers."""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn

from torchcap._checks import check_finite
from torchcap.errors import RigError, ShapeError
from torchcap.functional.kinematics import FKResult, bone_lengths, forward_kinematics, rescale_bones
from torchcap.rig import joints as J


class Skeleton(nn.Module):
    """Kinematic skeleton: rest joints, parents, hinge axes and joint limits.

    Stateless about the pose: parameters come in through :meth:`forward`, so
    the module can sit inside any model. Buffers only; ``.to(device)`` moves
    them.

    Pose parameters ``params (..., 33)``: ``[0:3]`` root translation (metres,
    camera frame), ``[3:6]`` root rotation (axis-angle), ``[6:33]`` the 27
    joint angles in :data:`torchcap.rig.joints.DOFS` order (radians).

    Args:
        rest_joints: Rest joint positions, shape ``(16, 3)``, metres, body frame,
            pelvis at the origin.

    Example:
        >>> import torch
        >>> sk = Skeleton.default()
        >>> fk = sk(torch.zeros(2, 33))
        >>> tuple(fk.joints.shape), tuple(fk.transforms.shape)
        ((2, 16, 3), (2, 16, 4, 4))
    """

    rest_joints: torch.Tensor
    parents: torch.Tensor
    dof_axes: torch.Tensor
    dof_joint: torch.Tensor
    lower: torch.Tensor
    upper: torch.Tensor

    joint_names: tuple[str, ...] = J.JOINT_NAMES
    param_names: tuple[str, ...] = J.PARAM_NAMES

    def __init__(self, rest_joints: torch.Tensor) -> None:
        super().__init__()
        rest = torch.as_tensor(rest_joints)
        if rest.shape != (J.NUM_JOINTS, 3):
            raise ShapeError(
                f"rest_joints must have shape ({J.NUM_JOINTS}, 3), got {tuple(rest.shape)}"
            )
        if not rest.is_floating_point():
            rest = rest.to(torch.get_default_dtype())
        check_finite(rest, "rest_joints")
        rest = rest - rest[0]
        dtype = rest.dtype
        inf = math.inf
        lower = [-inf] * J.NUM_ROOT_PARAMS + [math.radians(d.lower_deg) for d in J.DOFS]
        upper = [inf] * J.NUM_ROOT_PARAMS + [math.radians(d.upper_deg) for d in J.DOFS]
        self.register_buffer("rest_joints", rest.clone())
        self.register_buffer("parents", torch.tensor(J.PARENTS, dtype=torch.long))
        self.register_buffer("dof_axes", torch.tensor([d.axis for d in J.DOFS], dtype=dtype))
        self.register_buffer(
            "dof_joint", torch.tensor([J.JOINT_INDEX[d.joint] for d in J.DOFS], dtype=torch.long)
        )
        self.register_buffer("lower", torch.tensor(lower, dtype=dtype))
        self.register_buffer("upper", torch.tensor(upper, dtype=dtype))
        # Python copies of the integer tables keep the FK loop free of tensor reads.
        self._parents: tuple[int, ...] = J.PARENTS
        self._dof_joint: tuple[int, ...] = tuple(J.JOINT_INDEX[d.joint] for d in J.DOFS)

    @classmethod
    def default(cls, height: float = 1.75, dtype: torch.dtype | None = None) -> Skeleton:
        """The default T-pose skeleton with standard proportions.

        Args:
            height: Body height in metres (floor to top of head).
            dtype: Floating dtype of the buffers (default: torch's default dtype).

        Returns:
            A new :class:`Skeleton`.

        Raises:
            RigError: If ``height`` is not a positive finite number.
        """
        if not (isinstance(height, (int, float)) and math.isfinite(height) and height > 0):
            raise RigError(f"height must be a positive number of metres, got {height!r}")
        rest = torch.tensor(
            J.rest_joints_for_height(float(height)), dtype=dtype or torch.get_default_dtype()
        )
        return cls(rest)

    @property
    def num_joints(self) -> int:
        """Number of joints, 16."""
        return J.NUM_JOINTS

    @property
    def num_params(self) -> int:
        """Number of pose parameters, 33."""
        return J.NUM_PARAMS

    @property
    def bone_lengths(self) -> torch.Tensor:
        """Length of the bone from each joint's parent to it, shape ``(16,)``; 0 for the root."""
        return bone_lengths(self.rest_joints, self._parents)

    def scaled(self, bone_lengths: torch.Tensor | Sequence[float]) -> Skeleton:
        """A copy with other bone lengths and the same bone directions.

        Args:
            bone_lengths: New lengths, shape ``(16,)`` as :attr:`bone_lengths`;
                entry 0 (the root) is ignored.

        Returns:
            A new :class:`Skeleton`.

        Raises:
            ShapeError: If the shape is wrong or a length is negative or non-finite.
        """
        lengths = torch.as_tensor(
            bone_lengths, dtype=self.rest_joints.dtype, device=self.rest_joints.device
        )
        if lengths.shape != (J.NUM_JOINTS,):
            raise ShapeError(
                f"bone_lengths must have shape ({J.NUM_JOINTS},), got {tuple(lengths.shape)}"
            )
        check_finite(lengths, "bone_lengths")
        if bool((lengths[1:] < 0).any()):
            raise ShapeError("bone_lengths must be non-negative")
        return Skeleton(rescale_bones(self.rest_joints, lengths, self._parents))

    def forward_kinematics(self, params: torch.Tensor, *, check: bool = True) -> FKResult:
        """Pose the skeleton.

        Args:
            params: Pose parameters, shape ``(..., 33)``, any float dtype and device.
            check: Validate shape and finiteness of ``params``.

        Returns:
            :class:`~torchcap.functional.FKResult` with ``joints (..., 16, 3)``
            and ``transforms (..., 16, 4, 4)`` (world from joint).
        """
        return forward_kinematics(
            params, self.rest_joints, self._parents, self.dof_axes, self._dof_joint, check=check
        )

    def forward(self, params: torch.Tensor) -> FKResult:
        """Same as :meth:`forward_kinematics`."""
        return self.forward_kinematics(params)

    def rest_transforms(self) -> torch.Tensor:
        """World-from-joint transforms of the rest pose, shape ``(16, 4, 4)``."""
        zero = torch.zeros(
            J.NUM_PARAMS, dtype=self.rest_joints.dtype, device=self.rest_joints.device
        )
        return self.forward_kinematics(zero).transforms

    def clamp(self, params: torch.Tensor) -> torch.Tensor:
        """Clamp joint angles into ``[lower, upper]``; ``params (..., 33)``."""
        return torch.maximum(torch.minimum(params, self.upper.to(params)), self.lower.to(params))

    def joint_index(self, name: str) -> int:
        """Index of a joint by name.

        Raises:
            RigError: If the name is unknown, listing the valid ones.
        """
        try:
            return J.JOINT_INDEX[name]
        except KeyError:
            raise RigError(
                f"unknown joint {name!r}; valid joints: {', '.join(J.JOINT_NAMES)}"
            ) from None
