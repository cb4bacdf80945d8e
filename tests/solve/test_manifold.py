"""Retractions in the LM engine: rotations updated by R <- R exp(delta)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from torchcap.errors import ConfigError, ShapeError
from torchcap.geometry.rotations import axis_angle_to_matrix, skew
from torchcap.solve import (
    LinearResidual,
    Problem,
    ResidualBlock,
    SubspaceResidual,
    levenberg_marquardt,
    so3_retraction,
    so3_right_jacobian_inverse,
)
from torchcap.solve.manifold import Retraction

F64 = torch.float64


@pytest.mark.parametrize("angle", [0.0, 1e-5, 0.3, 1.5, 2.9])
def test_tangent_is_the_derivative_of_the_retraction(angle: float) -> None:
    ret = so3_retraction(torch.tensor([[0, 1, 2]]))
    axis = torch.tensor([0.3, -0.5, 0.8], dtype=F64)
    x = (angle * axis / axis.norm()).reshape(1, 1, 3)
    jac = torch.autograd.functional.jacobian(
        lambda d: ret.retract(x, d.reshape(1, 1, 3)).reshape(3), torch.zeros(3, dtype=F64))
    torch.testing.assert_close(ret.tangent(x)[0, 0], jac, atol=1e-7, rtol=1e-7)
    # The retraction is R exp(delta), checked against scipy.
    delta = torch.tensor([[[0.1, 0.2, -0.05]]], dtype=F64)
    want = (Rotation.from_rotvec(x[0, 0].numpy()) * Rotation.from_rotvec(delta[0, 0].numpy()))
    got = axis_angle_to_matrix(ret.retract(x, delta))[0, 0].numpy()
    np.testing.assert_allclose(got, want.as_matrix(), atol=1e-12)


@pytest.mark.parametrize("angle", [0.0, 1e-4, 0.8, 2.5])
def test_right_jacobian_is_the_derivative_of_rotating_a_vector(angle: float) -> None:
    from torchcap.solve.manifold import so3_right_jacobian

    axis = torch.tensor([-0.2, 0.9, 0.4], dtype=F64)
    x = angle * axis / axis.norm()
    v = torch.tensor([0.3, -1.0, 2.0], dtype=F64)
    jac = torch.autograd.functional.jacobian(lambda z: axis_angle_to_matrix(z) @ v, x)
    want = -axis_angle_to_matrix(x) @ skew(v) @ so3_right_jacobian(x)
    torch.testing.assert_close(jac, want, atol=1e-9, rtol=1e-9)
    torch.testing.assert_close(so3_right_jacobian(x) @ so3_right_jacobian_inverse(x),
                               torch.eye(3, dtype=F64), atol=1e-9, rtol=0)


def test_right_jacobian_inverse_gradcheck_and_zero() -> None:
    x = (0.7 * torch.randn(5, 3, dtype=F64)).requires_grad_(True)
    assert torch.autograd.gradcheck(so3_right_jacobian_inverse, (x,))
    torch.testing.assert_close(so3_right_jacobian_inverse(torch.zeros(3, dtype=F64)),
                               torch.eye(3, dtype=F64))


def _kabsch_problem(b: int, k: int, gen: torch.Generator):
    """``b`` problems of ``k`` rotations, each aligning 6 points to rotated copies."""
    pts = torch.randn(b, k, 6, 3, generator=gen, dtype=F64)
    truth = torch.from_numpy(Rotation.random(b * k, random_state=1).as_rotvec()).reshape(b, k, 3)
    target = pts @ axis_angle_to_matrix(truth).transpose(-1, -2)
    target = target + 0.01 * torch.randn(target.shape, generator=gen, dtype=F64)

    def fn(xg: torch.Tensor, p: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
        rot = axis_angle_to_matrix(xg)  # (B, K, 3, 3)
        return (p @ rot.transpose(-1, -2) - q).reshape(*xg.shape[:2], -1)

    idx = torch.arange(3 * k).reshape(k, 3)
    return fn, idx, pts, target


def _kabsch_reference(pts: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    out = np.zeros((*pts.shape[:2], 3, 3))
    for b in range(pts.shape[0]):
        for k in range(pts.shape[1]):
            r, _ = Rotation.align_vectors(target[b, k].numpy(), pts[b, k].numpy())
            out[b, k] = r.as_matrix()
    return torch.from_numpy(out)


@pytest.mark.parametrize("solver", ["cholesky", "block", "pcg", "pcg_autograd"])
@pytest.mark.parametrize("analytic", [False, True])
def test_lm_with_so3_retraction_matches_kabsch(solver: str, analytic: bool) -> None:
    gen = torch.Generator().manual_seed(3)
    b, k = 3, 4
    fn, idx, pts, target = _kabsch_problem(b, k, gen)
    jacobian = None
    if analytic:
        def jacobian(xg: torch.Tensor, p: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
            return torch.func.vmap(torch.func.jacrev(
                lambda z, pp, qq: fn(z[None, None], pp[None, None], qq[None, None])[0, 0]))(
                    xg.reshape(-1, 3), p.reshape(-1, 6, 3), q.reshape(-1, 6, 3)
                ).reshape(*xg.shape[:2], 18, 3)
    block = ResidualBlock(fn, idx, jacobian=jacobian, name="align")
    problem = Problem(3 * k, blocks=[block], block_size=3, retractions=[so3_retraction(idx)])
    options = {"linear_solver": "pcg" if solver.startswith("pcg") else solver,
               "max_iterations": 50, "ftol": 1e-14, "xtol": 1e-14, "gtol": 1e-12,
               "pcg_tol": 1e-10}
    if solver == "pcg_autograd":
        options["pcg_products"] = "autograd"
    res = levenberg_marquardt(problem, torch.zeros(b, 3 * k, dtype=F64),
                              args=(pts, target), config=options)
    assert all(s.value == "converged" for s in res.status), res.reason
    got = axis_angle_to_matrix(res.x.reshape(b, k, 3))
    torch.testing.assert_close(got, _kabsch_reference(pts, target), atol=1e-7, rtol=0)


def test_retraction_converges_where_far_from_the_start() -> None:
    """From 2.8 rad away: the retraction steps in the body frame and keeps |x| <= pi."""
    gen = torch.Generator().manual_seed(5)
    fn, idx, pts, target = _kabsch_problem(4, 2, gen)
    block = ResidualBlock(fn, idx)
    options = {"max_iterations": 60, "ftol": 1e-14, "xtol": 1e-14, "gtol": 1e-12}
    plain = levenberg_marquardt(Problem(6, blocks=[block]), torch.zeros(4, 6, dtype=F64),
                                args=(pts, target), config=options)
    ret = levenberg_marquardt(Problem(6, blocks=[block], retractions=[so3_retraction(idx)]),
                              torch.zeros(4, 6, dtype=F64), args=(pts, target), config=options)
    ref = _kabsch_reference(pts, target)
    torch.testing.assert_close(axis_angle_to_matrix(ret.x.reshape(4, 2, 3)), ref, atol=1e-7,
                               rtol=0)
    assert float(ret.x.reshape(-1, 3).norm(dim=-1).max()) <= math.pi + 1e-9
    assert float(ret.cost.max()) <= float(plain.cost.max()) + 1e-12


def test_euclidean_variables_beside_retracted_ones() -> None:
    """A rigid fit, rotation retracted and translation bounded: both found."""
    gen = torch.Generator().manual_seed(2)
    p = torch.randn(2, 1, 8, 3, generator=gen, dtype=F64)
    rot = torch.tensor([[0.4, -0.2, 0.9], [-1.0, 0.5, 0.3]], dtype=F64)
    shift = torch.tensor([[0.1, -0.2, 0.3], [0.5, 0.0, -0.1]], dtype=F64)
    q = p @ axis_angle_to_matrix(rot)[:, None].transpose(-1, -2) + shift[:, None, None]

    def fn(xg: torch.Tensor, pp: torch.Tensor, qq: torch.Tensor) -> torch.Tensor:
        r = axis_angle_to_matrix(xg[..., :3])
        return (pp @ r.transpose(-1, -2) + xg[..., None, 3:] - qq).reshape(*xg.shape[:2], -1)

    block = ResidualBlock(fn, torch.arange(6)[None])
    problem = Problem(6, blocks=[block], retractions=[so3_retraction(torch.tensor([[0, 1, 2]]))])
    lower = torch.tensor([-math.inf] * 3 + [-1.0] * 3, dtype=F64)
    res = levenberg_marquardt(problem, torch.zeros(2, 6, dtype=F64), lower=lower,
                              args=(p, q), config={"ftol": 1e-14, "xtol": 1e-14})
    torch.testing.assert_close(res.x[:, 3:], shift, atol=1e-8, rtol=0)
    torch.testing.assert_close(axis_angle_to_matrix(res.x[:, :3]), axis_angle_to_matrix(rot),
                               atol=1e-8, rtol=0)


def test_bad_retractions_are_refused() -> None:
    idx = torch.tensor([[0, 1, 2]])
    whole = ResidualBlock(lambda xg: xg, torch.tensor([[0, 1, 2, 3]]))
    part = ResidualBlock(lambda xg: xg, torch.tensor([[0, 1]]))
    with pytest.raises(ShapeError, match="part of"):
        Problem(4, blocks=[part], retractions=[so3_retraction(idx)])
    with pytest.raises(ShapeError, match="two retractions"):
        Problem(4, blocks=[whole], retractions=[so3_retraction(idx),
                                                so3_retraction(torch.tensor([[1, 2, 3]]))])
    with pytest.raises(ShapeError, match="lie in"):
        Problem(4, blocks=[whole], retractions=[so3_retraction(torch.tensor([[2, 3, 4]]))])
    with pytest.raises(ShapeError):
        so3_retraction(torch.tensor([[0, 1]]))
    with pytest.raises(ShapeError, match="repeat"):
        Retraction(torch.tensor([[0, 0, 1]]), lambda x, d: x, lambda x: x)
    touching = LinearResidual(torch.eye(4, dtype=F64))
    with pytest.raises(ConfigError, match="retracted"):
        Problem(4, blocks=[whole], linear=[touching], retractions=[so3_retraction(idx)])
    sub = SubspaceResidual(torch.eye(4, 1, dtype=F64))
    with pytest.raises(ConfigError, match="SubspaceResidual"):
        Problem(4, blocks=[whole], linear=[sub], retractions=[so3_retraction(idx)])
    ok = Problem(4, blocks=[whole], retractions=[so3_retraction(idx)],
                 linear=[LinearResidual(torch.tensor([[0.0, 0.0, 0.0, 1.0]], dtype=F64))])
    with pytest.raises(ConfigError, match="infinite"):
        levenberg_marquardt(ok, torch.zeros(1, 4, dtype=F64), lower=-1.0)
