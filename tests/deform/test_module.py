"""``torchcap.deform.DeformationGraph``: a module of buffers that warps any point set."""

from __future__ import annotations

import pytest
import torch
import trimesh

from torchcap.deform import DeformationGraph, build_graph
from torchcap.errors import ShapeError
from torchcap.functional.deformation import deform_points


@pytest.fixture(scope="module")
def sphere_graph() -> tuple[DeformationGraph, torch.Tensor]:
    s = trimesh.creation.icosphere(subdivisions=3, radius=0.5)
    v = torch.tensor(s.vertices, dtype=torch.float64)
    return DeformationGraph.from_mesh(v, torch.tensor(s.faces), num_nodes=60), v


def test_holds_only_buffers_and_moves_with_to(sphere_graph) -> None:
    g, v = sphere_graph
    assert list(g.parameters()) == []
    names = {n for n, _ in g.named_buffers()}
    assert names == {"vertices", "node_vertex", "edges", "radius", "neighbours", "weights"}
    g32 = DeformationGraph(build_graph(v, trimesh.creation.icosphere(3).faces, 60),
                           v.float()).double()
    assert g32.weights.dtype == torch.float64 and g32.node_vertex.dtype == torch.long
    assert g.num_vertices == v.shape[0] and g.num_nodes == g.node_vertex.shape[0]


def test_forward_identity_batched_and_equal_to_the_functional(sphere_graph) -> None:
    g, v = sphere_graph
    surf = v + 0.01 * torch.randn(3, *v.shape, dtype=v.dtype)
    torch.testing.assert_close(g(surf, g.identity(3)), surf)
    p = 0.1 * torch.randn(3, g.num_nodes, 6, dtype=v.dtype)
    out = g(surf, p)
    for b in range(3):
        torch.testing.assert_close(out[b:b + 1], g(surf[b], p[b:b + 1]))
    ref = deform_points(surf, surf[:, g.node_vertex], p, g.neighbours, g.weights)
    torch.testing.assert_close(out, ref)
    assert g.arap(surf, p).shape == (3, g.edges.shape[0], 3)
    assert g.arap_energy(surf, p).shape == (3,)


def test_any_point_set_moves_with_the_surface(sphere_graph) -> None:
    g, v = sphere_graph
    p = 0.1 * torch.randn(1, g.num_nodes, 6, dtype=v.dtype)
    # The template's own vertices, asked for as points, move exactly as the surface.
    infl = g.influences(v)
    torch.testing.assert_close(g.deform(v, v, p, infl), g(v, p))
    # Points just off the surface move like their nearest vertex (within the warp's smoothness).
    off = v[:50] * 1.01
    moved = g.deform(off, v, p, g.influences(off))
    assert float((moved - off[None] - (g(v, p)[:, :50] - v[:50])).norm(dim=-1).max()) < 0.02


def test_gradcheck_through_the_module(sphere_graph) -> None:
    g, v = sphere_graph
    p = (0.1 * torch.randn(1, g.num_nodes, 6, dtype=torch.float64)).requires_grad_(True)
    surf = v[None].clone().requires_grad_(True)
    assert torch.autograd.gradcheck(lambda x, s: g(s, x)[:, :40], (p, surf))
    assert torch.autograd.gradcheck(lambda x: g.arap(v, x), (p,))


def test_bad_shapes(sphere_graph) -> None:
    g, v = sphere_graph
    with pytest.raises(ShapeError):
        g(v[:10], g.identity(1, torch.float64))
    with pytest.raises(ShapeError):
        g(v, torch.zeros(1, g.num_nodes + 1, 6, dtype=v.dtype))
    with pytest.raises(ShapeError):
        g.influences(v[None])
    with pytest.raises(ShapeError):
        DeformationGraph(build_graph(v, trimesh.creation.icosphere(3).faces, 60), v[:5])
