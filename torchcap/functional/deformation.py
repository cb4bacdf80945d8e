"""Embedded deformation (Sumner et al. 2007), functional form: the blended warp and E_arap.

A deformation graph has ``M`` nodes at canonical positions ``g_hat (B, M, 3)``, each
with a rotation (axis-angle ``(B, M, 3)``) and a translation ``(B, M, 3)``; node ``k``
moves a point ``x`` to ``W_k(x) = R_k (x - g_hat_k) + g_hat_k + t_k``. A point blends
the warps of its ``K`` nodes: ``v = sum_k b_k W_k(v_hat)``.

The node parameters travel as one ``(B, M, 6)`` tensor, ``[axis-angle, translation]``
(radians, metres). Shapes: ``B`` frames, ``P`` points, ``M`` nodes, ``K`` nodes per
point, ``E`` directed edges. Every function is differentiable (gradcheck in the tests).
"""

from __future__ import annotations

import torch

from torchcap._checks import check_last_dims
from torchcap.errors import ShapeError
from torchcap.geometry.rotations import axis_angle_to_matrix

NODE_DOF = 6
"""Parameters per node: axis-angle rotation (3), then translation (3)."""


def _nodes(nodes: torch.Tensor, b: int) -> torch.Tensor:
    check_last_dims(nodes, (3,), "nodes")
    if nodes.dim() == 2:
        return nodes.unsqueeze(0).expand(b, -1, -1)
    if nodes.dim() != 3 or nodes.shape[0] not in (1, b):
        raise ShapeError(f"nodes must have shape (M, 3) or ({b}, M, 3), got {tuple(nodes.shape)}")
    return nodes.expand(b, -1, -1)


def _params(params: torch.Tensor, m: int) -> torch.Tensor:
    check_last_dims(params, (NODE_DOF,), "params")
    if params.dim() != 3 or params.shape[1] != m:
        raise ShapeError(f"params must have shape (B, {m}, 6), got {tuple(params.shape)}")
    return params


def deform_points(points: torch.Tensor, nodes: torch.Tensor, params: torch.Tensor,
                  neighbours: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """Warp points by the blended node transforms.

    Args:
        points: Canonical positions ``v_hat``, ``(B, P, 3)`` (or ``(P, 3)``, shared).
        nodes: Canonical node positions ``g_hat``, ``(B, M, 3)`` or ``(M, 3)``.
        params: Node parameters ``(B, M, 6)``: axis-angle, then translation.
        neighbours: Node index of each influence, ``(P, K)``, int64.
        weights: Blend weights ``(P, K)``, rows summing to 1 (unused slots 0).

    Returns:
        Deformed points ``(B, P, 3)``.

    Raises:
        ShapeError: On inconsistent shapes.

    Example:
        >>> import torch
        >>> v = torch.rand(5, 3)
        >>> g = torch.rand(2, 3)
        >>> nb, w = torch.tensor([[0, 1]] * 5), torch.full((5, 2), 0.5)
        >>> torch.allclose(deform_points(v, g, torch.zeros(1, 2, 6), nb, w), v[None])
        True
    """
    b = params.shape[0] if params.dim() == 3 else 1
    nd = _nodes(nodes, b)
    p6 = _params(params, nd.shape[1])
    check_last_dims(points, (3,), "points")
    pts = points.unsqueeze(0).expand(b, -1, -1) if points.dim() == 2 else points
    if pts.dim() != 3 or pts.shape[0] != b:
        raise ShapeError(f"points must have shape (P, 3) or ({b}, P, 3), got {tuple(points.shape)}")
    p = pts.shape[1]
    if neighbours.shape != weights.shape or neighbours.dim() != 2 or neighbours.shape[0] != p:
        raise ShapeError(f"neighbours and weights must both have shape ({p}, K), got "
                         f"{tuple(neighbours.shape)} and {tuple(weights.shape)}")
    rot = axis_angle_to_matrix(p6[..., :3])  # (B, M, 3, 3)
    idx = neighbours.reshape(-1)
    r = rot[:, idx].reshape(b, p, -1, 3, 3)  # (B, P, K, 3, 3)
    g = nd[:, idx].reshape(b, p, -1, 3)
    t = p6[:, idx, 3:].reshape(b, p, -1, 3)
    local = pts[:, :, None, :] - g
    moved = (r @ local[..., None])[..., 0] + g + t  # (B, P, K, 3)
    return (weights.to(moved)[None, :, :, None] * moved).sum(2)


def arap_residual(nodes: torch.Tensor, params: torch.Tensor, edges: torch.Tensor) -> torch.Tensor:
    """As-rigid-as-possible residuals of directed edges ``(i, j)``.

    ``e_ij = (g_i - g_j) - R_i (g_hat_i - g_hat_j)`` with ``g = g_hat + t``: zero for any
    rigid motion of the whole graph. ``E_arap`` is the mean squared norm over nodes.

    Args:
        nodes: Canonical node positions ``(B, M, 3)`` or ``(M, 3)``.
        params: Node parameters ``(B, M, 6)``.
        edges: Directed edges ``(E, 2)``, int64, ``(i, j)`` rows.

    Returns:
        ``(B, E, 3)`` residuals (metres).

    Example:
        >>> import torch
        >>> g = torch.rand(3, 3)
        >>> e = torch.tensor([[0, 1], [1, 2]])
        >>> p = torch.zeros(1, 3, 6); p[..., 3:] = 0.1  # a translation of the whole graph
        >>> float(arap_residual(g, p, e).abs().max()) < 1e-7
        True
    """
    b = params.shape[0] if params.dim() == 3 else 1
    nd = _nodes(nodes, b)
    p6 = _params(params, nd.shape[1])
    if edges.dim() != 2 or edges.shape[1] != 2:
        raise ShapeError(f"edges must have shape (E, 2), got {tuple(edges.shape)}")
    i, j = edges[:, 0], edges[:, 1]
    rest = nd[:, i] - nd[:, j]  # (B, E, 3)
    rot = axis_angle_to_matrix(p6[:, i, :3])
    moved = rest + p6[:, i, 3:] - p6[:, j, 3:]
    return moved - (rot @ rest[..., None])[..., 0]


def arap_energy(nodes: torch.Tensor, params: torch.Tensor, edges: torch.Tensor,
                node_weights: torch.Tensor | None = None) -> torch.Tensor:
    """``E_arap = (1/M) sum_i w_i sum_{j in N(i)} |e_ij|^2`` per frame, ``(B,)`` (m^2).

    Args:
        nodes: ``(B, M, 3)`` or ``(M, 3)``.
        params: ``(B, M, 6)``.
        edges: Directed edges ``(E, 2)``.
        node_weights: ``w_i`` ``(M,)``; ones when ``None``.
    """
    res = arap_residual(nodes, params, edges)
    m = params.shape[1]
    sq = res.square().sum(-1)  # (B, E)
    if node_weights is not None:
        sq = sq * node_weights.to(sq)[edges[:, 0]]
    return sq.sum(-1) / m


__all__ = ["NODE_DOF", "arap_energy", "arap_residual", "deform_points"]
