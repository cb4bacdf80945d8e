"""``DeformationGraph``: the embedded deformation graph as a thin ``nn.Module`` of buffers.

Its nodes sit on vertices of a template (``node_vertex``), so in any frame the
canonical node positions ``g_hat`` are those vertices of the canonical surface
``v_hat`` (the template skinned by that frame's pose). The module warps that surface,
or any point set, by per-node parameters ``(B, M, 6)`` (axis-angle, translation; see
:mod:`torchcap.functional.deformation`) and gives the ARAP residuals of the graph.
"""

from __future__ import annotations

import torch
from torch import nn

from torchcap.deform.graph import GraphData, build_graph
from torchcap.errors import ShapeError
from torchcap.functional.deformation import NODE_DOF, arap_energy, arap_residual, deform_points


class DeformationGraph(nn.Module):
    """An embedded deformation graph over a template of ``V`` vertices with ``M`` nodes.

    Args:
        graph: The graph (:func:`~torchcap.deform.graph.build_graph`).
        vertices: ``(V, 3)`` the template positions it was built on.

    Buffers (all moved by ``.to()``):
        vertices: ``(V, 3)`` the template positions it was built on (metres).
        node_vertex: ``(M,)`` the vertex each node sits on.
        edges: ``(E, 2)`` directed graph edges.
        radius: ``(M,)`` geodesic radius of influence (metres).
        neighbours: ``(V, K)`` the nodes of each vertex; weights: ``(V, K)``, rows sum to 1.

    Example:
        >>> import torch
        >>> from torchcap.rig import Template
        >>> t = Template.default()
        >>> g = DeformationGraph.from_mesh(t.vertices, t.faces, num_nodes=200)
        >>> p = g.identity(2)
        >>> out = g(t.vertices.expand(2, -1, -1), p)
        >>> out.shape == (2, t.vertices.shape[0], 3), bool(torch.allclose(out[0], t.vertices))
        (True, True)
    """

    vertices: torch.Tensor
    node_vertex: torch.Tensor
    edges: torch.Tensor
    radius: torch.Tensor
    neighbours: torch.Tensor
    weights: torch.Tensor

    def __init__(self, graph: GraphData, vertices: torch.Tensor) -> None:
        super().__init__()
        dtype = vertices.dtype if vertices.is_floating_point() else torch.float32
        if vertices.shape != (graph.neighbours.shape[0], 3):
            raise ShapeError(f"vertices must have shape ({graph.neighbours.shape[0]}, 3) for "
                             f"this graph, got {tuple(vertices.shape)}")
        self.register_buffer("node_vertex", torch.as_tensor(graph.node_vertex, dtype=torch.long))
        self.register_buffer("vertices", vertices.detach().to(dtype).clone())
        self.register_buffer("edges", torch.as_tensor(graph.edges, dtype=torch.long).reshape(-1, 2))
        self.register_buffer("radius", torch.as_tensor(graph.radius, dtype=dtype))
        self.register_buffer("neighbours", torch.as_tensor(graph.neighbours, dtype=torch.long))
        self.register_buffer("weights", torch.as_tensor(graph.weights, dtype=dtype))

    @classmethod
    def from_mesh(cls, vertices: torch.Tensor, faces: torch.Tensor, num_nodes: int = 1000,
                  max_influences: int = 4, placement: str = "sample") -> DeformationGraph:
        """Build the graph of a mesh (:func:`~torchcap.deform.graph.build_graph`).

        Args:
            vertices: ``(V, 3)`` template positions, metres.
            faces: ``(F, 3)`` triangles.
            num_nodes: About how many nodes.
            max_influences: Nodes per vertex.
            placement: ``"sample"`` (even) or ``"decimate"`` (fast-simplification).
        """
        graph = build_graph(vertices, faces, num_nodes=num_nodes, max_influences=max_influences,
                            placement=placement)
        return cls(graph, torch.as_tensor(vertices))

    @property
    def num_nodes(self) -> int:
        """``M``."""
        return int(self.node_vertex.shape[0])

    @property
    def num_vertices(self) -> int:
        """``V``."""
        return int(self.neighbours.shape[0])

    def identity(self, batch: int, dtype: torch.dtype | None = None) -> torch.Tensor:
        """Node parameters of the identity warp, ``(batch, M, 6)`` zeros."""
        return torch.zeros(batch, self.num_nodes, NODE_DOF, dtype=dtype or self.weights.dtype,
                           device=self.weights.device)

    def _surface(self, surface: torch.Tensor) -> torch.Tensor:
        if surface.dim() == 2:
            surface = surface.unsqueeze(0)
        if surface.dim() != 3 or surface.shape[1:] != (self.num_vertices, 3):
            raise ShapeError(f"the canonical surface must have shape (B, {self.num_vertices}, 3) "
                             f"or ({self.num_vertices}, 3), got {tuple(surface.shape)}")
        return surface

    def node_positions(self, surface: torch.Tensor) -> torch.Tensor:
        """Canonical node positions ``(B, M, 3)`` on a canonical surface ``(B, V, 3)``."""
        return self._surface(surface)[:, self.node_vertex]

    def forward(self, surface: torch.Tensor, params: torch.Tensor) -> torch.Tensor:
        """Deform the canonical surface ``(B, V, 3)`` (or ``(V, 3)``) by ``params (B, M, 6)``.

        Returns:
            The deformed surface ``(B, V, 3)``.
        """
        s = self._surface(surface)
        return deform_points(s, s[:, self.node_vertex], params, self.neighbours,
                             self.weights.to(s.dtype))

    def influences(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Nodes and weights ``(P, K)`` for points ``(P, 3)`` given in the template's rest frame.

        Each point takes the influences of its nearest template vertex, so a point on
        or near the surface moves with it.
        """
        if points.dim() != 2 or points.shape[1] != 3:
            raise ShapeError(f"points must have shape (P, 3), got {tuple(points.shape)}")
        d = torch.cdist(points.to(self.vertices), self.vertices)
        near = d.argmin(1)
        return self.neighbours[near], self.weights[near]

    def deform(self, points: torch.Tensor, surface: torch.Tensor, params: torch.Tensor,
               influences: tuple[torch.Tensor, torch.Tensor]) -> torch.Tensor:
        """Deform any points ``(B, P, 3)`` that move with the canonical ``surface (B, V, 3)``.

        Args:
            points: Canonical positions of the points, ``(B, P, 3)`` or ``(P, 3)``.
            surface: The canonical surface of the same frames, for the node positions.
            params: ``(B, M, 6)``.
            influences: ``(neighbours, weights)``, both ``(P, K)``
                (:meth:`influences`).
        """
        nb, w = influences
        return deform_points(points, self.node_positions(surface), params, nb, w.to(points.dtype))

    def arap(self, surface: torch.Tensor, params: torch.Tensor) -> torch.Tensor:
        """ARAP residuals ``(B, E, 3)`` of the graph on the canonical surface."""
        return arap_residual(self.node_positions(surface), params, self.edges)

    def arap_energy(self, surface: torch.Tensor, params: torch.Tensor) -> torch.Tensor:
        """``E_arap`` per frame, ``(B,)`` (m^2)."""
        return arap_energy(self.node_positions(surface), params, self.edges)


__all__ = ["DeformationGraph"]
