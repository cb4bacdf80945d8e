"""Pose-stage pieces: windows, DCT bases, bone rescaling, closed-form root, data terms."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchcap.camera.camera import Camera
from torchcap.config import PoseConfig
from torchcap.errors import ConfigError, ShapeError
from torchcap.motion.procedural import procedural_motion
from torchcap.pose import dct_basis, dct_null_space, window_spans
from torchcap.pose.data import bone_lengths_of, prepare, rescale_to_bones, root_translation
from torchcap.pose.estimate import param_scales
from torchcap.pose.windows import blend_weights
from torchcap.rig.skeleton import Skeleton

CAM = Camera.from_fov(640, 480, 55.0)


def _clip(n: int = 8, seed: int = 0) -> tuple[Skeleton, torch.Tensor, torch.Tensor]:
    torch.manual_seed(seed)
    sk = Skeleton.default(dtype=torch.float64)
    params = procedural_motion(n, 30.0, "jumping_jack", dtype=torch.float64)
    params[:, 0:3] = torch.tensor([0.2, -0.1, 4.0], dtype=torch.float64)
    params[:, 4] = 0.3  # turned a little
    return sk, params, sk(params).joints


@pytest.mark.parametrize("n, spans", [
    (1, [(0, 1)]), (50, [(0, 50)]), (51, [(0, 50), (40, 51)]),
    (130, [(0, 50), (40, 90), (80, 130)]), (131, [(0, 50), (40, 90), (80, 130), (120, 131)]),
])
def test_window_spans(n: int, spans: list[tuple[int, int]]) -> None:
    assert window_spans(n, 50, 10) == spans


def test_window_spans_bad() -> None:
    with pytest.raises(ConfigError, match="pose.window"):
        window_spans(10, 5, 5)
    with pytest.raises(ConfigError, match="at least 1 frame"):
        window_spans(0, 50, 10)


def test_blend_weights_sum_to_one_and_ramp() -> None:
    spans = window_spans(130, 50, 10)
    w = blend_weights(spans, 130)
    np.testing.assert_allclose(w.sum(0), 1.0)
    assert np.all(np.diff(w[1, 40:50]) > 0) and w[1, 40] > 0 and w[0, 49] > 0
    assert np.all(w[0, 50:] == 0) and np.all(w[1, :40] == 0)


def test_dct_bases_are_orthonormal_complements() -> None:
    v, null = dct_basis(20, 8), dct_null_space(20, 8)
    assert v.shape == (20, 8) and null.shape == (20, 12)
    full = torch.cat([v, null], 1)
    torch.testing.assert_close(full.T @ full, torch.eye(20, dtype=torch.float64))
    assert torch.allclose(v[:, 0], v[0, 0].expand(20))  # the constant
    # a smooth (low-frequency) trajectory has no null-space part
    t = torch.linspace(0, 1, 20, dtype=torch.float64)
    traj = v @ torch.randn(8, dtype=torch.float64)
    assert float((null.T @ traj).abs().max()) < 1e-12
    assert float((null.T @ torch.sin(40 * t)).norm()) > 0.1
    with pytest.raises(ConfigError):
        dct_basis(0, 3)


def test_param_scales() -> None:
    lam = param_scales(PoseConfig(lambda_t=3.0, lambda_r=2.0, lambda_theta=0.5))
    assert lam[:3].tolist() == [3.0] * 3 and lam[3:6].tolist() == [2.0] * 3
    assert lam[6:].eq(0.5).all()


def test_rescale_to_bones_keeps_directions() -> None:
    sk, _, joints = _clip()
    target = bone_lengths_of(sk.rest_joints) * 1.2
    out = rescale_to_bones(joints, target)
    torch.testing.assert_close(bone_lengths_of(out)[..., 1:], target[1:].expand(8, 15))
    torch.testing.assert_close(out[:, 0], joints[:, 0])
    from torchcap.rig.joints import PARENTS
    for j in (5, 12):
        p = PARENTS[j]
        a = joints[:, j] - joints[:, p]
        b = out[:, j] - out[:, p]
        torch.testing.assert_close(a / a.norm(dim=-1, keepdim=True),
                                   b / b.norm(dim=-1, keepdim=True))
    x = joints[:2].clone().requires_grad_(True)
    assert torch.autograd.gradcheck(lambda z: rescale_to_bones(z, target), (x,))


def test_root_translation_recovers_the_placement() -> None:
    _, params, joints = _clip()
    pix = CAM.project(joints)
    rel = joints - joints[:, :1]
    t, ok = root_translation(rel, pix, torch.ones(8, 16, dtype=torch.float64), CAM)
    assert bool(ok.all())
    torch.testing.assert_close(t, params[:, 0:3], atol=1e-6, rtol=0)
    # too few joints: not solved
    w = torch.zeros(8, 16, dtype=torch.float64)
    w[:, :2] = 1.0
    t, ok = root_translation(rel, pix, w, CAM)
    assert not bool(ok.any()) and bool(torch.isnan(t).all())
    x = rel[:1].clone().requires_grad_(True)
    assert torch.autograd.gradcheck(
        lambda r: root_translation(r, pix[:1], torch.ones(1, 16, dtype=torch.float64), CAM)[0],
        (x,))
    with pytest.raises(ShapeError, match="disagree"):
        root_translation(rel, pix[:, :3], w, CAM)


def test_prepare_weights_and_pck_sense() -> None:
    sk, _, joints = _clip()
    pix = CAM.project(joints)
    conf = torch.full((8, 16), 0.9, dtype=torch.float64)
    conf[0, 3] = 0.1  # below min_confidence
    rel = (joints - joints[:, :1]).clone()
    rel[5] = rel[5].flip(0)  # frame 5: 3D joints in the wrong order, so 3D disagrees with 2D
    valid = torch.ones(8, dtype=torch.bool)
    valid[6] = False
    pix[7, 2] = float("nan")
    data = prepare(pix, conf, rel, valid, bone_lengths_of(sk.rest_joints), CAM,
                   min_confidence=0.3, pck_threshold=0.5, pck_radius=0.1)
    assert float(data.conf2d[0, 3]) == 0.0 and float(data.conf2d[1, 3]) == pytest.approx(0.9)
    assert bool((data.conf2d[6] == 0).all()) and float(data.conf2d[7, 2]) == 0.0
    assert float(data.joints2d[7, 2].abs().sum()) == 0.0  # no NaN reaches the terms
    assert data.use3d.tolist() == [True, True, True, True, True, False, False, True]
    assert float(data.pck[0]) == pytest.approx(1.0) and float(data.pck[5]) < 0.5
    assert bool(torch.isnan(data.pck[6]))
    with pytest.raises(ShapeError, match="detections must be"):
        prepare(pix[:, :3], conf, rel, valid, bone_lengths_of(sk.rest_joints), CAM,
                min_confidence=0.3, pck_threshold=0.5, pck_radius=0.1)


@pytest.mark.parametrize("alignment", ["global", "parts"])
def test_frame_jacobian_matches_autograd(alignment: str) -> None:
    from torchcap.pose import estimate as est
    from torchcap.pose.alignment import e3d_operator
    from torchcap.solve.jacobians import block_jacobian

    sk = Skeleton.default(dtype=torch.float64)
    lam = param_scales(PoseConfig())
    model = torch.eye(16, dtype=torch.float64)
    model[0] = 0.0
    model[0, 10] = model[0, 13] = 0.5  # a detector pelvis between the hips
    align = e3d_operator(alignment)
    fn = est._frame_residual(sk, CAM, 1.0 / lam, model, align)
    jac = est._frame_jacobian(sk, CAM, 1.0 / lam, model, align)
    assert jac is not None
    gen = torch.Generator().manual_seed(2)
    y = 0.3 * torch.randn(2, 5, 33, generator=gen, dtype=torch.float64) * lam
    y[..., 2] = 4.0 * lam[2]
    args = (300 + 50 * torch.randn(2, 5, 16, 2, generator=gen, dtype=torch.float64),
            torch.rand(2, 5, 16, generator=gen, dtype=torch.float64),
            0.2 * torch.randn(2, 5, 16, 3, generator=gen, dtype=torch.float64),
            torch.rand(2, 5, generator=gen, dtype=torch.float64))
    ref = block_jacobian(lambda z: fn(z, *args), y, "forward")[1]
    torch.testing.assert_close(jac(y, *args), ref, atol=1e-9, rtol=1e-9)
    distorted = Camera(500.0, 500.0, 320.0, 240.0, 640, 480, distortion=[0.1, 0, 0, 0, 0])
    assert est._frame_jacobian(sk, distorted, 1.0 / lam, None, align) is None  # autograd then
