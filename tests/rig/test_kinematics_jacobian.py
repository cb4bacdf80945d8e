"""Analytic FK Jacobian against autograd, the SO(3) left Jacobian, descendant table."""

from __future__ import annotations

import pytest
import torch

from torchcap.functional.kinematics_jacobian import (
    descendants,
    joint_twists,
    joints_jacobian,
    so3_left_jacobian,
)
from torchcap.geometry.rotations import axis_angle_to_matrix, skew
from torchcap.rig.joints import JOINT_INDEX, PARENTS
from torchcap.rig.skeleton import Skeleton


def _autograd(sk: Skeleton, params: torch.Tensor) -> torch.Tensor:
    fk = torch.func.jacfwd(lambda q: sk.forward_kinematics(q, check=False).joints)
    return torch.func.vmap(fk)(params)


@pytest.mark.parametrize("root", [(0.0, 0.0, 0.0), (1e-7, -2e-7, 0.0), (0.4, -1.1, 0.3),
                                  (3.0, 0.2, -0.4)])
def test_matches_autograd(root: tuple[float, float, float]) -> None:
    gen = torch.Generator().manual_seed(0)
    sk = Skeleton.default(dtype=torch.float64)
    params = 0.6 * torch.randn(3, 33, generator=gen, dtype=torch.float64)
    params[:, 3:6] = torch.tensor(root, dtype=torch.float64)
    joints, jac = joints_jacobian(params, sk.rest_joints, sk._parents, sk.dof_axes,
                                  sk._dof_joint)
    torch.testing.assert_close(joints, sk(params).joints)
    torch.testing.assert_close(jac, _autograd(sk, params), atol=1e-9, rtol=1e-9)
    assert jac.shape == (3, 16, 3, 33)


def test_leading_dims() -> None:
    sk = Skeleton.default(dtype=torch.float64)
    params = 0.3 * torch.randn(2, 4, 33, dtype=torch.float64)
    _, jac = joints_jacobian(params, sk.rest_joints, sk._parents, sk.dof_axes, sk._dof_joint)
    _, flat = joints_jacobian(params.reshape(8, 33), sk.rest_joints, sk._parents, sk.dof_axes,
                              sk._dof_joint)
    torch.testing.assert_close(jac.reshape(8, 16, 3, 33), flat)


@pytest.mark.parametrize("aa", [(0.0, 0.0, 0.0), (2e-5, 0.0, 1e-5), (0.7, -0.2, 1.3)])
def test_so3_left_jacobian(aa: tuple[float, float, float]) -> None:
    a = torch.tensor(aa, dtype=torch.float64)
    jl = so3_left_jacobian(a)
    # Exp(a + d) R(a)^T ~ Exp(J_l d): compare the small rotation for a tiny d
    eps = 1e-6
    for i in range(3):
        d = torch.zeros(3, dtype=torch.float64)
        d[i] = eps
        delta = axis_angle_to_matrix(a + d) @ axis_angle_to_matrix(a).T
        w = torch.stack([delta[2, 1], delta[0, 2], delta[1, 0]]) / eps
        torch.testing.assert_close(w, jl[:, i], atol=1e-5, rtol=0)
    assert torch.allclose(so3_left_jacobian(torch.zeros(3, dtype=torch.float64)),
                          torch.eye(3, dtype=torch.float64))
    assert skew(a).shape == (3, 3)


def test_descendants() -> None:
    below = descendants(PARENTS)
    pelvis, spine, wrist = JOINT_INDEX["pelvis"], JOINT_INDEX["spine"], JOINT_INDEX["left_wrist"]
    assert below[pelvis].sum() == 15 and not below[pelvis, pelvis]
    assert below[spine, wrist] and not below[wrist].any()
    assert not below[JOINT_INDEX["left_hip"], JOINT_INDEX["right_knee"]]


@pytest.mark.parametrize("root", [(0.0, 0.0, 0.0), (1e-7, -2e-7, 0.0), (0.4, -1.1, 0.3)])
def test_joint_twists_move_the_whole_frames_as_autograd_does(
        root: tuple[float, float, float]) -> None:
    gen = torch.Generator().manual_seed(3)
    sk = Skeleton.default(dtype=torch.float64)
    params = 0.6 * torch.randn(2, 3, 33, generator=gen, dtype=torch.float64)
    params[..., 3:6] = torch.tensor(root, dtype=torch.float64)
    transforms, w, v, moves = joint_twists(params, sk.rest_joints, sk._parents, sk.dof_axes,
                                           sk._dof_joint)
    torch.testing.assert_close(transforms, sk(params).transforms)
    assert w.shape == v.shape == (2, 3, 33, 3) and moves.shape == (33, 16)
    # dT_k / dp = Xi_p T_k where p moves k, else 0
    xi = torch.zeros(2, 3, 33, 4, 4, dtype=torch.float64)
    xi[..., :3, :3] = skew(w)
    xi[..., :3, 3] = v
    ours = (xi[..., :, None, :, :] @ transforms[..., None, :, :, :])  # (2, 3, 33, 16, 4, 4)
    ours = ours * moves[..., None, None].to(ours.dtype)
    fk = torch.func.jacfwd(lambda q: sk.forward_kinematics(q, check=False).transforms)
    auto = torch.func.vmap(torch.func.vmap(fk))(params)  # (2, 3, 16, 4, 4, 33)
    torch.testing.assert_close(ours.permute(0, 1, 3, 4, 5, 2), auto, atol=1e-9, rtol=1e-9)
    # a hinge moves its own joint's frame and those below it, never its parent's
    knee = JOINT_INDEX["left_knee"]
    col = 6 + list(sk._dof_joint).index(knee)
    assert bool(moves[col, knee]) and not bool(moves[col, PARENTS[knee]])
    assert bool(moves[col, JOINT_INDEX["left_ankle"]]) and not bool(moves[col, 0])
