"""The embedded-deformation warp and ARAP residuals (torchcap.functional.deformation)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from torchcap.errors import ShapeError
from torchcap.functional.deformation import arap_energy, arap_residual, deform_points


def _setup(b: int = 2, p: int = 7, m: int = 5, k: int = 3, dtype=torch.float64):
    gen = torch.Generator().manual_seed(0)
    pts = torch.rand(b, p, 3, generator=gen, dtype=dtype)
    nodes = torch.rand(b, m, 3, generator=gen, dtype=dtype)
    params = 0.3 * torch.randn(b, m, 6, generator=gen, dtype=dtype)
    nb = torch.stack([torch.randperm(m, generator=gen)[:k] for _ in range(p)])
    w = torch.rand(p, k, generator=gen, dtype=dtype)
    return pts, nodes, params, nb, w / w.sum(1, keepdim=True)


def test_warp_matches_a_reference_loop_with_scipy_rotations() -> None:
    pts, nodes, params, nb, w = _setup()
    out = deform_points(pts, nodes, params, nb, w).numpy()
    ref = np.zeros_like(out)
    for b in range(pts.shape[0]):
        for i in range(pts.shape[1]):
            for slot, node in enumerate(nb[i].tolist()):
                rot = Rotation.from_rotvec(params[b, node, :3].numpy()).as_matrix()
                g = nodes[b, node].numpy()
                moved = rot @ (pts[b, i].numpy() - g) + g + params[b, node, 3:].numpy()
                ref[b, i] += w[i, slot].item() * moved
    np.testing.assert_allclose(out, ref, atol=1e-12)


def test_identity_and_rigid_motion() -> None:
    pts, nodes, _, nb, w = _setup(b=1)
    zero = torch.zeros(1, nodes.shape[1], 6, dtype=pts.dtype)
    torch.testing.assert_close(deform_points(pts, nodes, zero, nb, w), pts)
    # One rotation R and shift T for all nodes: t_k = R g_k + T - g_k moves every point rigidly.
    aa = torch.tensor([0.3, -0.5, 0.2], dtype=pts.dtype)
    rot = torch.from_numpy(Rotation.from_rotvec(aa.numpy()).as_matrix())
    shift = torch.tensor([0.1, 0.2, -0.3], dtype=pts.dtype)
    g = nodes[0]
    t = g @ rot.T + shift - g
    params = torch.cat([aa.expand(g.shape[0], 3), t], dim=1)[None]
    torch.testing.assert_close(deform_points(pts, nodes, params, nb, w), pts @ rot.T + shift)
    edges = torch.tensor([[0, 1], [1, 0], [1, 2], [2, 3], [4, 0]])
    assert float(arap_residual(nodes, params, edges).abs().max()) < 1e-12
    assert float(arap_energy(nodes, params, edges)[0]) < 1e-24


def test_arap_is_nonzero_for_a_non_rigid_move_and_matches_its_formula() -> None:
    _, nodes, params, _, _ = _setup()
    edges = torch.tensor([[0, 1], [1, 0], [2, 3], [3, 4]])
    res = arap_residual(nodes, params, edges)
    b, e = 1, 2
    i, j = edges[e].tolist()
    rot = torch.from_numpy(Rotation.from_rotvec(params[b, i, :3].numpy()).as_matrix())
    gi, gj = nodes[b, i] + params[b, i, 3:], nodes[b, j] + params[b, j, 3:]
    torch.testing.assert_close(res[b, e], (gi - gj) - rot @ (nodes[b, i] - nodes[b, j]))
    w = torch.tensor([1.0, 2.0, 0.0, 1.0, 1.0], dtype=nodes.dtype)
    energy = arap_energy(nodes, params, edges, w)
    expected = (res.square().sum(-1) * w[edges[:, 0]]).sum(-1) / nodes.shape[1]
    torch.testing.assert_close(energy, expected)


def test_gradcheck_warp_and_arap() -> None:
    pts, nodes, params, nb, w = _setup(b=2, p=4, m=4, k=2)
    params = params.clone().requires_grad_(True)
    pts = pts.clone().requires_grad_(True)
    nodes = nodes.clone().requires_grad_(True)
    assert torch.autograd.gradcheck(lambda x, q, g: deform_points(q, g, x, nb, w),
                                    (params, pts, nodes))
    edges = torch.tensor([[0, 1], [1, 0], [2, 3], [1, 3]])
    assert torch.autograd.gradcheck(lambda x, g: arap_residual(g, x, edges), (params, nodes))
    # At the zero rotation too (the Rodrigues series).
    zero = torch.zeros_like(params).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda x: deform_points(pts, nodes, x, nb, w), (zero,))


def test_shared_points_and_nodes_broadcast_over_frames() -> None:
    pts, nodes, params, nb, w = _setup(b=3)
    out = deform_points(pts[0], nodes[0], params, nb, w)
    for b in range(3):
        torch.testing.assert_close(out[b], deform_points(pts[0], nodes[0], params[b:b + 1],
                                                         nb, w)[0])


@pytest.mark.parametrize("case", ["params", "nodes", "points", "weights", "edges"])
def test_bad_shapes_raise(case: str) -> None:
    pts, nodes, params, nb, w = _setup()
    edges = torch.tensor([[0, 1]])
    with pytest.raises(ShapeError):
        if case == "params":
            deform_points(pts, nodes, params[..., :5], nb, w)
        elif case == "nodes":
            deform_points(pts, nodes[:1, :3], params, nb, w)
        elif case == "points":
            deform_points(pts[:1], nodes, params, nb, w)
        elif case == "weights":
            deform_points(pts, nodes, params, nb, w[:, :2])
        else:
            arap_residual(nodes, params, edges.reshape(-1))
