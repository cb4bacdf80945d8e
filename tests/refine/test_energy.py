"""E_con and E_stab residual rows and their Jacobians (torchcap.refine.energy)."""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch.autograd import gradcheck

from torchcap.camera import Camera
from torchcap.refine.energy import (
    LEG_JOINTS,
    TORSO_JOINTS,
    con_jacobian,
    con_residual,
    dense_bags,
    skinning_table,
    skinning_table_jacobian,
    stab_residual,
)
from torchcap.rig.joints import JOINT_INDEX
from torchcap.rig.skeleton import Skeleton
from torchcap.rig.template import Template
from torchcap.solve.jacobians import block_jacobian


def _setup(b: int = 2, r: int = 2, m: int = 5) -> tuple:
    t = Template.default().double()
    sk = Skeleton(t.skeleton.rest_joints)
    cam = Camera.from_fov(320, 240, 60.0)
    g = torch.Generator().manual_seed(0)
    y = torch.randn(b, r, 33, dtype=torch.float64, generator=g) * 0.2
    y[..., 2] = 9.0
    bags = dense_bags(t)[torch.randint(0, t.num_vertices, (b, r, m), generator=g)]
    targets = torch.randn(b, r, m, 2, dtype=torch.float64, generator=g) * 40 + 160
    normals = torch.nn.functional.normalize(torch.randn(b, r, m, 2, dtype=torch.float64,
                                                        generator=g), dim=-1)
    weight = torch.rand(b, r, m, dtype=torch.float64, generator=g)
    ref = torch.randn(b, r, 16, 3, dtype=torch.float64, generator=g) * 0.1
    ref[..., 2] += 3.0
    inv = torch.full((33,), 1.0 / 3.0, dtype=torch.float64)
    return t, sk, cam, y, (bags, targets, normals, weight, ref), inv


def test_skinned_subset_equals_the_rigs_lbs() -> None:
    t = Template.default().double()
    params = torch.randn(3, 33, dtype=torch.float64) * 0.3
    params[:, 2] = 3.0
    table = skinning_table(t.skeleton(params).transforms, t.skinning.inv_rest_transforms)
    ours = dense_bags(t) @ table  # (3, V, 3)
    torch.testing.assert_close(ours, t.pose(params), rtol=0, atol=1e-12)


def test_con_residual_is_a_point_to_line_distance() -> None:
    t, sk, cam, y, args, inv = _setup(1, 1, 3)
    bags, targets, normals, weight, ref = args
    fn = con_residual(sk, t.skinning.inv_rest_transforms, cam, inv)
    r = fn(y, *args)
    verts = bags @ skinning_table(sk(y * inv).transforms, t.skinning.inv_rest_transforms)
    expect = ((cam.project(verts) - targets) * normals).sum(-1) * weight
    torch.testing.assert_close(r, expect)


def test_con_gradcheck_and_chain_rule_jacobian() -> None:
    t, sk, cam, y, args, inv = _setup()
    inv_rest = t.skinning.inv_rest_transforms
    fn = con_residual(sk, inv_rest, cam, inv)
    assert gradcheck(lambda z: fn(z, *args), (y[:1, :1].clone().requires_grad_(),),
                     atol=1e-6, rtol=1e-5)
    _, auto = block_jacobian(lambda z: fn(z, *args), y, "forward")
    jac = con_jacobian(sk, inv_rest, cam, inv)
    assert jac is not None
    torch.testing.assert_close(jac(y, *args), auto, rtol=1e-10, atol=1e-10)


def test_skinning_table_jacobian_equals_forward_mode_autograd() -> None:
    t, sk, _, y, _, _ = _setup(2, 3)
    inv_rest = t.skinning.inv_rest_transforms
    y = y.clone()
    y[0, 0, 3:6] = 0.0  # the root's axis-angle at the identity

    def table(s: torch.Tensor) -> torch.Tensor:
        return skinning_table(sk.forward_kinematics(s, check=False).transforms,
                              inv_rest).flatten(-2)

    tab, auto = block_jacobian(table, y, "forward")
    ours_tab, ours = skinning_table_jacobian(sk, y, inv_rest)
    assert ours.shape == (2, 3, 64, 33, 3)
    torch.testing.assert_close(ours_tab.flatten(-2), tab, rtol=0, atol=1e-12)
    torch.testing.assert_close(ours.transpose(-1, -2).flatten(-3, -2), auto, rtol=1e-10,
                               atol=1e-10)


def test_distorted_camera_falls_back_to_autograd() -> None:
    t, sk, _, _, _, inv = _setup()
    cam = Camera(300.0, 300.0, 160.0, 120.0, 320, 240, distortion=[0.1, 0, 0, 0, 0])
    assert con_jacobian(sk, t.skinning.inv_rest_transforms, cam, inv) is None


def _check_derivatives(fn: Callable[..., torch.Tensor], jac: Callable[..., torch.Tensor],
                       y: torch.Tensor, args: tuple) -> None:
    """``jac`` against autograd's Jacobian of ``fn``, and gradcheck of ``fn`` (float64)."""
    _, auto = block_jacobian(lambda z: fn(z, *args), y, "forward")
    torch.testing.assert_close(jac(y, *args), auto, rtol=1e-10, atol=1e-10)
    assert gradcheck(lambda z: fn(z, *args), (y[:1, :1].clone().requires_grad_(),))


def test_stab_jacobian_and_depth_discount() -> None:
    _, sk, _, y, args, inv = _setup()
    for depth in (1.0, 0.3, 0.0):
        fn, jac = stab_residual(sk, inv, 2.0, depth=depth)
        _, auto = block_jacobian(lambda z, f=fn: f(z, *args), y, "forward")
        torch.testing.assert_close(jac(y, *args), auto, rtol=1e-10, atol=1e-10)
    ref = args[-1]
    fn1, _ = stab_residual(sk, inv, 1.0, depth=1.0)
    joints = sk(y * inv).joints
    torch.testing.assert_close(fn1(y, *args), (joints - ref).flatten(-2))
    # with depth = 0 a shift of the whole body along z costs nothing
    fn0, _ = stab_residual(sk, inv, 1.0, depth=0.0)
    moved = y.clone()
    moved[..., 2] += 0.5 / inv[2]
    here = list(args)
    here[-1] = joints
    assert float(fn0(moved, *here).abs().max()) < 1e-12
    assert float(fn1(moved, *here).abs().max()) > 0.4
    assert gradcheck(lambda z: fn0(z, *args), (y[:1, :1].clone().requires_grad_(),))


def test_stab_relative_depth_weighs_each_joints_depth_about_the_root() -> None:
    _, sk, _, y, args, inv = _setup()
    for depth, rel in ((1.0, 3.0), (0.4, 0.5), (0.0, 10.0)):
        fn, jac = stab_residual(sk, inv, 2.0, depth=depth, relative_depth=rel)
        _check_derivatives(fn, jac, y, args)
    ref = args[-1]
    d = sk(y * inv).joints - ref
    z = d[..., 2]
    fn, _ = stab_residual(sk, inv, 1.0, depth=0.4, relative_depth=3.0)
    r = fn(y, *args).unflatten(-1, (-1, 3))
    torch.testing.assert_close(r[..., :2], d[..., :2])  # the image-plane rows as they are
    torch.testing.assert_close(r[..., 2], 3.0 * (z - z[..., :1]) + 0.4 * z[..., :1])
    # relative_depth 1 is the plain depth discount, bit for bit
    plain, _ = stab_residual(sk, inv, 1.0, depth=0.4)
    same, _ = stab_residual(sk, inv, 1.0, depth=0.4, relative_depth=1.0)
    assert torch.equal(plain(y, *args), same(y, *args))


def test_stab_torso_depth_weighs_the_torso_joints_depth_about_the_root() -> None:
    _, sk, _, y, args, inv = _setup()
    for depth, rel, torso in ((1.0, 1.0, 0.1), (0.4, 3.0, 0.0), (0.0, 0.5, 2.0)):
        fn, jac = stab_residual(sk, inv, 2.0, depth=depth, relative_depth=rel, torso_depth=torso)
        _check_derivatives(fn, jac, y, args)
    d = sk(y * inv).joints - args[-1]
    rz = d[..., 2] - d[..., :1, 2]
    fn, _ = stab_residual(sk, inv, 1.0, depth=0.4, relative_depth=3.0, torso_depth=0.1)
    r = fn(y, *args).unflatten(-1, (-1, 3))
    torch.testing.assert_close(r[..., :2], d[..., :2])
    torso = [JOINT_INDEX[n] for n in ("spine", "neck", "head", "left_shoulder", "right_shoulder")]
    assert sorted(TORSO_JOINTS) == sorted(torso)
    rest = [i for i in range(1, 16) if i not in torso]
    torch.testing.assert_close(r[..., torso, 2], 0.1 * rz[..., torso] + 0.4 * d[..., :1, 2])
    torch.testing.assert_close(r[..., rest, 2], 3.0 * rz[..., rest] + 0.4 * d[..., :1, 2])
    torch.testing.assert_close(r[..., 0, 2], 0.4 * d[..., 0, 2])  # the root: the depth shift only
    # torso_depth None takes relative_depth; equal to it, the same rows bit for bit
    a, _ = stab_residual(sk, inv, 1.0, depth=0.4, relative_depth=3.0)
    b, _ = stab_residual(sk, inv, 1.0, depth=0.4, relative_depth=3.0, torso_depth=3.0)
    assert torch.equal(a(y, *args), b(y, *args))
    # the paper's E_stab with every weight 1
    plain, _ = stab_residual(sk, inv, 1.0)
    ones, _ = stab_residual(sk, inv, 1.0, depth=1.0, relative_depth=1.0, torso_depth=1.0)
    assert torch.equal(plain(y, *args), ones(y, *args))
    torch.testing.assert_close(plain(y, *args), d.flatten(-2))


def test_stab_leg_depth_weighs_the_knees_and_ankles_depth_about_the_root() -> None:
    _, sk, _, y, args, inv = _setup()
    for torso, leg in ((0.1, 0.1), (None, 0.0), (2.0, 3.0)):
        fn, jac = stab_residual(sk, inv, 2.0, depth=0.4, relative_depth=0.5, torso_depth=torso,
                                leg_depth=leg)
        _check_derivatives(fn, jac, y, args)
    d = sk(y * inv).joints - args[-1]
    rz = d[..., 2] - d[..., :1, 2]
    fn, _ = stab_residual(sk, inv, 1.0, depth=0.4, relative_depth=3.0, torso_depth=0.2,
                          leg_depth=0.1)
    r = fn(y, *args).unflatten(-1, (-1, 3))
    torch.testing.assert_close(r[..., :2], d[..., :2])
    legs = [JOINT_INDEX[n] for n in ("left_knee", "left_ankle", "right_knee", "right_ankle")]
    assert sorted(LEG_JOINTS) == sorted(legs)
    rest = [i for i in range(1, 16) if i not in legs and i not in TORSO_JOINTS]
    assert JOINT_INDEX["left_hip"] in rest and JOINT_INDEX["right_wrist"] in rest
    torch.testing.assert_close(r[..., legs, 2], 0.1 * rz[..., legs] + 0.4 * d[..., :1, 2])
    torch.testing.assert_close(r[..., list(TORSO_JOINTS), 2],
                               0.2 * rz[..., list(TORSO_JOINTS)] + 0.4 * d[..., :1, 2])
    torch.testing.assert_close(r[..., rest, 2], 3.0 * rz[..., rest] + 0.4 * d[..., :1, 2])
    # leg_depth None takes relative_depth; equal to it, the same rows bit for bit
    a, _ = stab_residual(sk, inv, 1.0, depth=0.4, relative_depth=3.0)
    b, _ = stab_residual(sk, inv, 1.0, depth=0.4, relative_depth=3.0, leg_depth=3.0)
    assert torch.equal(a(y, *args), b(y, *args))


def test_inside_weight_scales_the_distances_inside_the_silhouette() -> None:
    t, sk, cam, y, args, inv = _setup()
    inv_rest = t.skinning.inv_rest_transforms
    plain = con_residual(sk, inv_rest, cam, inv)(y, *args)
    fn = con_residual(sk, inv_rest, cam, inv, inside=0.3)
    r = fn(y, *args)
    assert bool((plain < 0).any()) and bool((plain > 0).any())
    torch.testing.assert_close(r, torch.where(plain < 0, 0.3 * plain, plain))
    jac = con_jacobian(sk, inv_rest, cam, inv, inside=0.3)
    assert jac is not None
    _, auto = block_jacobian(lambda z: fn(z, *args), y, "forward")
    torch.testing.assert_close(jac(y, *args), auto, rtol=1e-10, atol=1e-10)
