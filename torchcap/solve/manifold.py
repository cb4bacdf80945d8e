"""Retractions: updating groups of variables on a manifold instead of by addition.

A :class:`Retraction` covers ``K`` groups of ``d`` variables (``indices (K, d)``).
For those the solver works in the tangent space: the Jacobian columns of a group
are taken with respect to a local step ``delta`` at ``delta = 0``, and an accepted
step moves the group by ``x <- retract(x, delta)`` rather than ``x + delta``.

:func:`so3_retraction` is the one rotations need: the variables are axis-angle
vectors ``x`` (radians) and ``retract(x, delta) = log(exp(x) exp(delta))``, a
rotation by ``delta`` in the rotated (body) frame, ``R <- R exp(delta)``. Its
tangent map, ``d retract / d delta`` at 0, is the inverse right Jacobian of SO(3),
:func:`so3_right_jacobian_inverse`; the Jacobian in tangent coordinates is the
Jacobian in axis-angle times it, so analytic and autograd Jacobians both work.

Shapes: ``B`` problems, ``K`` groups, ``d`` variables per group.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import torch

from torchcap.errors import ConfigError, ShapeError
from torchcap.geometry.rotations import axis_angle_to_matrix, matrix_to_axis_angle, skew

# Below this squared angle (rad^2) the series of the Jacobian coefficient is used.
_SMALL_ANGLE_SQ = 1e-6


@dataclass(frozen=True, eq=False)
class Retraction:
    """A manifold update for ``K`` groups of ``d`` variables of every problem.

    Attributes:
        indices: ``(K, d)`` the variables of each group, disjoint, in ``[0, N)``.
        retract: ``retract(xg (B, K, d), delta (B, K, d)) -> (B, K, d)``, with
            ``retract(x, 0) = x``.
        tangent: ``tangent(xg (B, K, d)) -> (B, K, d, d)``, the derivative of
            ``retract(xg, delta)`` in ``delta`` at ``delta = 0``.
        name: Name used in messages.
    """

    indices: torch.Tensor
    retract: Callable[[torch.Tensor, torch.Tensor], torch.Tensor]
    tangent: Callable[[torch.Tensor], torch.Tensor]
    name: str = "retraction"

    def __post_init__(self) -> None:
        idx = torch.as_tensor(self.indices)
        if idx.dim() != 2 or idx.shape[0] < 1 or idx.shape[1] < 1 or \
                idx.dtype not in (torch.int32, torch.int64):
            raise ShapeError(f"{self.name}.indices must be an integer tensor of shape (K, d), "
                             f"got {tuple(idx.shape)} {idx.dtype}")
        if idx.unique().numel() != idx.numel():
            raise ShapeError(f"{self.name}.indices must not repeat a variable")
        if not callable(self.retract) or not callable(self.tangent):
            raise ConfigError(f"{self.name}.retract and .tangent must be callable")
        object.__setattr__(self, "indices", idx.long())

    @property
    def group_size(self) -> int:
        """``d``."""
        return int(self.indices.shape[1])


def so3_right_jacobian_inverse(axis_angle: torch.Tensor) -> torch.Tensor:
    """``J_r^-1(x) = I + [x]/2 + (1/t^2 - (1 + cos t) / (2 t sin t)) [x]^2``, ``(..., 3, 3)``.

    ``t = |x|``; the coefficient switches to its series ``1/12 + t^2/720`` near 0.
    Valid for ``t < pi`` (axis-angle vectors as :func:`matrix_to_axis_angle` gives).
    """
    t2 = axis_angle.square().sum(-1)
    small = t2 < _SMALL_ANGLE_SQ
    safe = torch.where(small, torch.ones_like(t2), t2)
    t = safe.sqrt()
    coef = 1.0 / safe - (1.0 + torch.cos(t)) / (2.0 * t * torch.sin(t))
    coef = torch.where(small, 1.0 / 12.0 + t2 / 720.0, coef)
    k = skew(axis_angle)
    eye = torch.eye(3, dtype=axis_angle.dtype, device=axis_angle.device)
    return eye + 0.5 * k + coef[..., None, None] * (k @ k)


def so3_right_jacobian(axis_angle: torch.Tensor) -> torch.Tensor:
    """``J_r(x) = I - (1 - cos t)/t^2 [x] + (t - sin t)/t^3 [x]^2``, ``(..., 3, 3)``.

    ``d (R(x) v) / d x = -R(x) [v] J_r(x)``: with it an analytic Jacobian in
    axis-angle is one product away from the rotation's local derivative.
    """
    t2 = axis_angle.square().sum(-1)
    small = t2 < _SMALL_ANGLE_SQ
    safe = torch.where(small, torch.ones_like(t2), t2)
    t = safe.sqrt()
    a = torch.where(small, 0.5 - t2 / 24.0, (1.0 - torch.cos(t)) / safe)
    b = torch.where(small, 1.0 / 6.0 - t2 / 120.0, (t - torch.sin(t)) / (safe * t))
    k = skew(axis_angle)
    eye = torch.eye(3, dtype=axis_angle.dtype, device=axis_angle.device)
    return eye - a[..., None, None] * k + b[..., None, None] * (k @ k)


def _so3_retract(x: torch.Tensor, delta: torch.Tensor) -> torch.Tensor:
    return matrix_to_axis_angle(axis_angle_to_matrix(x) @ axis_angle_to_matrix(delta))


def so3_retraction(indices: torch.Tensor | Sequence[Sequence[int]],
                   name: str = "so3") -> Retraction:
    """Axis-angle rotation variables ``indices (K, 3)`` updated by ``R <- R exp(delta)``.

    Example:
        >>> import torch
        >>> r = so3_retraction(torch.tensor([[0, 1, 2]]))
        >>> x = torch.tensor([[[0.0, 0.0, 1.0]]], dtype=torch.float64)
        >>> y = r.retract(x, torch.tensor([[[0.0, 0.0, 0.5]]], dtype=torch.float64))
        >>> [round(v, 12) for v in y[0, 0].tolist()]
        [0.0, 0.0, 1.5]
    """
    idx = torch.as_tensor(indices)
    if idx.dim() != 2 or idx.shape[1] != 3:
        raise ShapeError(f"{name}.indices must have shape (K, 3), got {tuple(idx.shape)}")
    return Retraction(idx, _so3_retract, so3_right_jacobian_inverse, name=name)


__all__ = ["Retraction", "so3_retraction", "so3_right_jacobian", "so3_right_jacobian_inverse"]
