"""The surface energy's residual blocks: analytic Jacobians against autograd, gradcheck."""

from __future__ import annotations

import torch

from torchcap.camera.camera import Camera
from torchcap.functional.deformation import arap_residual
from torchcap.solve import levenberg_marquardt
from torchcap.solve.jacobians import block_jacobian
from torchcap.surface.energy import (
    ConData,
    Weights,
    arap_block,
    con_block,
    rotation_first_block,
    rotation_step_block,
    window_problem,
)

F64 = torch.float64
CAM = Camera(300.0, 310.0, 80.0, 60.0, 160, 120)


def _con_args(b: int = 2, r: int = 5, k: int = 3):
    gen = torch.Generator().manual_seed(0)
    canonical = torch.randn(b, r, 3, generator=gen, dtype=F64) * 0.2 + torch.tensor([0, 0, 3.0])
    nodes = canonical[..., None, :] + 0.05 * torch.randn(b, r, k, 3, generator=gen, dtype=F64)
    weights = torch.rand(b, r, k, generator=gen, dtype=F64)
    weights = weights / weights.sum(-1, keepdim=True)
    targets = torch.rand(b, r, 2, generator=gen, dtype=F64) * 100
    normals = torch.nn.functional.normalize(torch.randn(b, r, 2, generator=gen, dtype=F64), dim=-1)
    sqrt_w = torch.rand(b, r, generator=gen, dtype=F64)
    xg = 0.3 * torch.randn(b, r, 6 * k, generator=gen, dtype=F64)
    return xg, (canonical, nodes, weights, targets, normals, sqrt_w)


def test_con_jacobian_equals_autograd() -> None:
    fn, jac = con_block(CAM)
    assert jac is not None
    xg, args = _con_args()
    r, auto = block_jacobian(lambda z: fn(z, *args), xg, "forward")
    torch.testing.assert_close(jac(xg, *args), auto, atol=1e-9, rtol=1e-9)
    # at the identity too
    zero = torch.zeros_like(xg)
    torch.testing.assert_close(jac(zero, *args), block_jacobian(lambda z: fn(z, *args), zero,
                                                                "forward")[1])
    assert torch.autograd.gradcheck(lambda z: fn(z, *args), (xg.clone().requires_grad_(True),))


def test_con_residual_is_the_point_to_line_distance_of_the_warped_vertex() -> None:
    fn, _ = con_block(CAM)
    xg, (canonical, nodes, weights, targets, normals, sqrt_w) = _con_args(b=1, r=1, k=1)
    xg = torch.zeros_like(xg)
    xg[..., 3:] = torch.tensor([0.01, -0.02, 0.03], dtype=F64)  # a pure translation
    moved = canonical + xg[..., 3:]
    want = ((CAM.project(moved) - targets) * normals).sum(-1) * sqrt_w
    torch.testing.assert_close(fn(xg, canonical, nodes, weights, targets, normals, sqrt_w)[..., 0],
                               want)


def test_arap_and_temporal_jacobians_equal_autograd() -> None:
    gen = torch.Generator().manual_seed(1)
    rest = torch.randn(2, 7, 3, generator=gen, dtype=F64)
    xg = 0.4 * torch.randn(2, 7, 12, generator=gen, dtype=F64)
    args = (None,) * 6 + (rest,)
    fn, jac = arap_block(2.0, rest_arg=6)
    r, auto = block_jacobian(lambda z: fn(z, *args), xg, "forward")
    torch.testing.assert_close(jac(xg, *args), auto, atol=1e-9, rtol=1e-9)
    # the residual is the functional E_arap residual of an edge (i=0, j=1)
    nodes = torch.zeros(2, 2, 3, dtype=F64)
    nodes[:, 0] = rest[:, 0]
    params = xg[:, :1].reshape(2, 2, 6)
    expected = arap_residual(nodes, params, torch.tensor([[0, 1]]))[:, 0]
    torch.testing.assert_close(r[:, 0] / 2.0, expected)
    fn, jac = rotation_step_block(3.0)
    x6 = xg[..., :6]
    torch.testing.assert_close(jac(x6), block_jacobian(fn, x6, "forward")[1])
    prev = torch.randn(2, 7, 3, generator=gen, dtype=F64)
    fn, jac = rotation_first_block(3.0, prev_arg=0)
    x3 = xg[..., :3]
    torch.testing.assert_close(jac(x3, prev),
                               block_jacobian(lambda z: fn(z, prev), x3, "forward")[1])


def test_window_problem_pulls_a_point_onto_its_silhouette_line() -> None:
    """Two frames, three nodes, one matched vertex per frame: LM moves it onto the line."""
    nodes = torch.tensor([[0.0, 0.0, 3.0], [0.1, 0.0, 3.0], [0.0, 0.1, 3.0]], dtype=F64)
    node_positions = nodes.expand(2, 3, 3).clone()
    edges = torch.tensor([[0, 1], [1, 0], [0, 2], [2, 0], [1, 2], [2, 1]])
    neighbours = torch.tensor([[0, 1, 2]] * 4)
    blend = torch.full((4, 3), 1.0 / 3.0, dtype=F64)
    canonical = nodes.mean(0).expand(2, 1, 3).clone()
    pix = CAM.project(canonical)
    target = pix + torch.tensor([6.0, 0.0], dtype=F64)  # 6 px to the right
    con = ConData(torch.zeros(2, 1, dtype=torch.long), canonical, target,
                  torch.tensor([[[1.0, 0.0]]], dtype=F64).expand(2, 1, 2),
                  torch.ones(2, 1, dtype=torch.bool))
    weights = Weights(w_arap=100.0, w_temporal=1.0, w_anchor=0.0, huber_px=100.0)
    prev = torch.zeros(1, 3, 6, dtype=F64)
    problem, args = window_problem(CAM, edges, neighbours, blend, node_positions, con, prev,
                                   weights, torch.ones(2, dtype=torch.bool))
    assert problem.num_variables == 2 * 3 * 6 and problem.retractions
    x0 = torch.zeros(1, problem.num_variables, dtype=F64)
    res = levenberg_marquardt(problem, x0, args=args,
                              config={"linear_solver": "pcg", "max_iterations": 30,
                                      "pcg_tol": 1e-10, "ftol": 1e-12})
    x = res.x.reshape(2, 3, 6)
    moved = canonical[:, 0] + x[..., 3:].mean(1)  # equal weights; small rotations
    err = (CAM.project(moved) - target[:, 0])[:, 0]
    assert float(err.abs().max()) < 0.5 and float(res.cost[0]) < 1e-2
    # ARAP prefers a rigid shift: the three nodes move together
    spread = x[..., 3:].std(1).max()
    assert float(spread) < 1e-3
