"""The surface energy of a window of frames, as a :class:`~torchcap.solve.Problem`.

``E_surf(D) = E_con(D) + w_arap E_arap(D) + w_temporal E_temporal(D) + w_anchor E_anchor(D)``
per window of ``W`` frames, the unknowns ``D`` being the graph's node parameters of every
frame, ``x (B, W * M * 6)`` (frame-major, then node, then ``[axis-angle, translation]``):

* ``E_con = sum_f (1/K) sum_k rho([n_k^T (Pi(v_k(D_f)) - s_k)]^2)``: point-to-line
  distances (pixels) of the deformed surface's matched outline vertices to their
  silhouette points, under a Huber kernel; ``K`` is the window's mean match count.
  ``v_k(D) = sum_i b_ki (R_i (v_hat_k - g_hat_i) + g_hat_i + t_i)``.
* ``E_arap = sum_f (1/M) sum_i sum_{j in N(i)} |(g_i - g_j) - R_i (g_hat_i - g_hat_j)|^2``
  (metres^2), with ``g = g_hat + t``.
* ``E_temporal = sum_f (1/M) sum_i |D_{f,i} - D_{f-1,i}|^2``: node parameters change
  smoothly; the first frame's previous parameters are the last solved frame's (none in
  the clip's first window).
  The rotation part is a residual block (rotations are retracted); the translation part
  a sparse linear term.
* ``E_anchor = sum_f (1/M) sum_i |t_{f,i}|^2``: a weak pull to the pose-refined surface
  where the silhouette says nothing (depth, the interior); a sparse linear term.

Rotations are updated by the solver's SO(3) retraction (``R <- R exp(delta)``); every
block has an analytic Jacobian in axis-angle, checked against autograd in the tests.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import torch

from torchcap.camera.camera import Camera
from torchcap.functional.deformation import NODE_DOF
from torchcap.geometry.rotations import axis_angle_to_matrix, skew
from torchcap.solve import (
    Problem,
    ResidualBlock,
    SparseLinearResidual,
    so3_retraction,
)
from torchcap.solve.manifold import so3_right_jacobian


class Weights(NamedTuple):
    """Term weights of :func:`window_problem` (see the module docstring)."""

    w_arap: float
    w_temporal: float
    w_anchor: float
    huber_px: float


class ConData(NamedTuple):
    """The matched outline vertices of a window, padded to ``K`` per frame.

    Attributes:
        vertex: ``(W, K)`` vertex index of each match (any where unused).
        canonical: ``(W, K, 3)`` its canonical position ``v_hat``.
        targets: ``(W, K, 2)`` silhouette points; normals: ``(W, K, 2)`` their normals.
        use: ``(W, K)`` bool, the real matches.
    """

    vertex: torch.Tensor
    canonical: torch.Tensor
    targets: torch.Tensor
    normals: torch.Tensor
    use: torch.Tensor


def _node_vars(frame: torch.Tensor, node: torch.Tensor, m: int, part: slice = slice(0, 6)
               ) -> torch.Tensor:
    """Variable indices ``(..., n)`` of nodes ``node (...)`` in frames ``frame (...)``."""
    cols = torch.arange(NODE_DOF)[part]
    return (frame * m + node)[..., None] * NODE_DOF + cols


def con_block(camera: Camera) -> tuple[Callable[..., torch.Tensor],
                                       Callable[..., torch.Tensor] | None]:
    """The ``E_con`` row function and its Jacobian, over ``xg (B, R, 6 K)``.

    Args of both (the solver's ``args``): ``canonical (B, R, 3)``, ``nodes (B, R, K, 3)``
    (``g_hat`` of the row's nodes), ``weights (B, R, K)`` (blend weights),
    ``targets (B, R, 2)``, ``normals (B, R, 2)``, ``sqrt_w (B, R)``, then the other
    blocks' data (ignored). The Jacobian is ``None`` for a distorted camera (autograd).
    """

    def warp(xg: torch.Tensor, canonical: torch.Tensor, nodes: torch.Tensor,
             weights: torch.Tensor) -> torch.Tensor:
        p = xg.unflatten(-1, (-1, NODE_DOF))  # (B, R, K, 6)
        rot = axis_angle_to_matrix(p[..., :3])
        d = canonical[..., None, :] - nodes
        moved = (rot @ d[..., None])[..., 0] + nodes + p[..., 3:]
        return (weights[..., None] * moved).sum(-2)  # (B, R, 3)

    def fn(xg: torch.Tensor, canonical: torch.Tensor, nodes: torch.Tensor,
           weights: torch.Tensor, targets: torch.Tensor, normals: torch.Tensor,
           sqrt_w: torch.Tensor, *_: torch.Tensor) -> torch.Tensor:
        v = warp(xg, canonical, nodes, weights)
        e = ((camera.project(v) - targets) * normals).sum(-1) * sqrt_w
        return e[..., None]

    if camera.has_distortion:
        return fn, None
    k = camera.K.double()
    fx, fy = float(k[0, 0]), float(k[1, 1])

    def jac(xg: torch.Tensor, canonical: torch.Tensor, nodes: torch.Tensor,
            weights: torch.Tensor, targets: torch.Tensor, normals: torch.Tensor,
            sqrt_w: torch.Tensor, *_: torch.Tensor) -> torch.Tensor:
        v = warp(xg, canonical, nodes, weights)
        x, y, z = v.unbind(-1)
        iz = sqrt_w / z
        au, av = fx * normals[..., 0] * iz, fy * normals[..., 1] * iz
        a = torch.stack([au, av, -(au * x + av * y) / z], -1)  # (B, R, 3): d e / d v
        p = xg.unflatten(-1, (-1, NODE_DOF))
        rot = axis_angle_to_matrix(p[..., :3])  # (B, R, K, 3, 3)
        d = canonical[..., None, :] - nodes
        # d v / d aa_k = -b_k R_k [d_k] J_r(aa_k);  d v / d t_k = b_k I
        dv_da = -(rot @ skew(d) @ so3_right_jacobian(p[..., :3]))
        ga = (a[..., None, None, :] @ dv_da)[..., 0, :] * weights[..., None]  # (B, R, K, 3)
        gt = a[..., None, :] * weights[..., None]
        return torch.cat([ga, gt], -1).flatten(-2)[..., None, :]  # (B, R, 1, 6 K)

    return fn, jac


def arap_block(sqrt_w: float, rest_arg: int) -> tuple[Callable[..., torch.Tensor],
                                                      Callable[..., torch.Tensor]]:
    """ARAP rows over ``xg (B, R, 12)`` (node ``i`` whole, then node ``j`` whole).

    ``args[rest_arg]`` is ``g_hat_i - g_hat_j``, ``(B, R, 3)``.
    """

    def fn(xg: torch.Tensor, *args: torch.Tensor) -> torch.Tensor:
        rest = args[rest_arg]
        rot = axis_angle_to_matrix(xg[..., :3])
        return sqrt_w * (rest + xg[..., 3:6] - xg[..., 9:12] - (rot @ rest[..., None])[..., 0])

    def jac(xg: torch.Tensor, *args: torch.Tensor) -> torch.Tensor:
        rest = args[rest_arg]
        rot = axis_angle_to_matrix(xg[..., :3])
        eye = torch.eye(3, dtype=xg.dtype, device=xg.device).expand(*xg.shape[:-1], 3, 3)
        d_rot = rot @ skew(rest) @ so3_right_jacobian(xg[..., :3])
        zero = torch.zeros_like(eye)
        return sqrt_w * torch.cat([d_rot, eye, zero, -eye], -1)

    return fn, jac


def rotation_step_block(sqrt_w: float) -> tuple[Callable[..., torch.Tensor],
                                                Callable[..., torch.Tensor]]:
    """Rotation changes between frames over ``xg (B, R, 6)``: ``sqrt_w (x_f - x_{f-1})``."""

    def fn(xg: torch.Tensor, *_: torch.Tensor) -> torch.Tensor:
        return sqrt_w * (xg[..., :3] - xg[..., 3:])

    def jac(xg: torch.Tensor, *_: torch.Tensor) -> torch.Tensor:
        eye = torch.eye(3, dtype=xg.dtype, device=xg.device).expand(*xg.shape[:-1], 3, 3)
        return sqrt_w * torch.cat([eye, -eye], -1)

    return fn, jac


def rotation_first_block(sqrt_w: float, prev_arg: int) -> tuple[Callable[..., torch.Tensor],
                                                                Callable[..., torch.Tensor]]:
    """The first frame's rotations against the previous frame's, ``args[prev_arg] (B, M, 3)``."""

    def fn(xg: torch.Tensor, *args: torch.Tensor) -> torch.Tensor:
        return sqrt_w * (xg - args[prev_arg])

    def jac(xg: torch.Tensor, *_: torch.Tensor) -> torch.Tensor:
        eye = torch.eye(3, dtype=xg.dtype, device=xg.device)
        return (sqrt_w * eye).expand(*xg.shape[:-1], 3, 3)

    return fn, jac


def _translation_terms(w: int, m: int, prev: torch.Tensor | None, weights: Weights,
                       dtype: torch.dtype) -> list[SparseLinearResidual]:
    """Temporal differences and the anchor of the translations, as sparse linear terms.

    Without ``prev`` (the clip's first window) the first frame has no difference row.
    """
    n = w * m * NODE_DOF
    frames = torch.arange(w).repeat_interleave(m * 3)
    nodes = torch.arange(m).repeat_interleave(3).repeat(w)
    comp = torch.arange(3).repeat(w * m)
    col = (frames * m + nodes) * NODE_DOF + 3 + comp  # (W M 3,)
    rows = torch.arange(col.numel())
    terms = []
    start = 0 if prev is not None else m * 3
    if weights.w_temporal > 0 and col.numel() > start:
        c = col[start:]
        r = torch.arange(c.numel())
        later = frames[start:] > 0
        prev_col = c - m * NODE_DOF
        idx = torch.cat([torch.stack([r, c]), torch.stack([r[later], prev_col[later]])], 1)
        vals = torch.cat([torch.ones(c.numel()), -torch.ones(int(later.sum()))]).to(dtype)
        a = torch.sparse_coo_tensor(idx, vals, (c.numel(), n), check_invariants=True)
        target = None
        if prev is not None:
            target = torch.zeros(prev.shape[0], c.numel(), dtype=dtype)
            target[:, : m * 3] = prev[..., 3:].reshape(prev.shape[0], -1)
        terms.append(SparseLinearResidual(a, target=target,
                                          sqrt_weight=math.sqrt(weights.w_temporal / m),
                                          name="e_temporal_t"))
    if weights.w_anchor > 0:
        a = torch.sparse_coo_tensor(torch.stack([rows, col]), torch.ones(col.numel(), dtype=dtype),
                                    (col.numel(), n), check_invariants=True)
        terms.append(SparseLinearResidual(a, sqrt_weight=math.sqrt(weights.w_anchor / m),
                                          name="e_anchor"))
    return terms


def window_problem(camera: Camera, graph_edges: torch.Tensor, neighbours: torch.Tensor,
                   blend: torch.Tensor, node_positions: torch.Tensor, con: ConData,
                   prev: torch.Tensor | None, weights: Weights, active: torch.Tensor,
                   px_scale: torch.Tensor | None = None
                   ) -> tuple[Problem, tuple[torch.Tensor, ...]]:
    """The problem of one window (``B = 1``) and its ``args``.

    Args:
        camera: The camera.
        graph_edges: ``(E, 2)`` directed edges.
        neighbours: ``(V, K)`` nodes of each vertex.
        blend: ``(V, K)`` their weights.
        node_positions: ``(W, M, 3)`` canonical node positions of the window's frames.
        con: The window's matches (:class:`ConData`).
        prev: ``(1, M, 6)`` node parameters of the frame before the window; ``None`` for
            the clip's first window (its first frame then has no temporal term).
        weights: Term weights.
        active: ``(W,)`` bool, frames whose matches count.
        px_scale: ``(W,)`` factors from image pixels to reference pixels
            (:func:`torchcap.camera.scale.reference_scale`); ``None``: image pixels.

    Returns:
        ``(problem, args)``; variables ``(1, W M 6)``.
    """
    w, m = node_positions.shape[:2]
    dt = node_positions.dtype
    kk = neighbours.shape[1]
    use = con.use & active[:, None]
    count = use.sum(-1)
    m_ref = float(count[count > 0].double().mean()) if bool((count > 0).any()) else 1.0
    sq = 1.0 / math.sqrt(max(m_ref, 1.0))
    per_frame = (torch.ones(w, dtype=dt) if px_scale is None
                 else torch.as_tensor(px_scale, dtype=dt).reshape(w))
    frame = torch.arange(w)[:, None].expand_as(con.vertex)
    nb = neighbours[con.vertex]  # (W, Kc, K)
    con_idx = _node_vars(frame[..., None].expand_as(nb), nb, m).reshape(-1, kk * NODE_DOF)
    nodes_of = node_positions[frame[..., None].expand_as(nb), nb]  # (W, Kc, K, 3)
    con_fn, con_jac = con_block(camera)
    blocks = [ResidualBlock(con_fn, con_idx, kernel="huber", kernel_scale=weights.huber_px * sq,
                            kernel_group=1, jacobian=con_jac, name="e_con")]
    e = graph_edges.shape[0]
    ef = torch.arange(w).repeat_interleave(e)
    ei, ej = graph_edges[:, 0].repeat(w), graph_edges[:, 1].repeat(w)
    rest = node_positions[ef, ei] - node_positions[ef, ej]  # (W E, 3)
    args = (con.canonical.reshape(1, -1, 3), nodes_of.reshape(1, -1, kk, 3),
            blend[con.vertex].reshape(1, -1, kk).to(dt), con.targets.reshape(1, -1, 2),
            con.normals.reshape(1, -1, 2), (use.to(dt) * sq * per_frame[:, None]).reshape(1, -1),
            rest[None], (prev if prev is not None else torch.zeros(1, m, NODE_DOF, dtype=dt)
                         )[..., :3])
    if e:
        fn, jac = arap_block(math.sqrt(weights.w_arap / m), rest_arg=6)
        idx = torch.cat([_node_vars(ef, ei, m), _node_vars(ef, ej, m)], -1)
        blocks.append(ResidualBlock(fn, idx, jacobian=jac, name="e_arap"))
    if weights.w_temporal > 0:
        s = math.sqrt(weights.w_temporal / m)
        if prev is not None:
            fn, jac = rotation_first_block(s, prev_arg=7)
            blocks.append(ResidualBlock(fn, _node_vars(torch.zeros(m, dtype=torch.long),
                                                       torch.arange(m), m, slice(0, 3)),
                                        jacobian=jac, name="e_temporal_r0"))
        if w > 1:
            tf = torch.arange(1, w).repeat_interleave(m)
            tn = torch.arange(m).repeat(w - 1)
            idx = torch.cat([_node_vars(tf, tn, m, slice(0, 3)),
                             _node_vars(tf - 1, tn, m, slice(0, 3))], -1)
            fn, jac = rotation_step_block(s)
            blocks.append(ResidualBlock(fn, idx, jacobian=jac, name="e_temporal_r"))
    rot_vars = (torch.arange(w * m)[:, None] * NODE_DOF + torch.arange(3))
    problem = Problem(w * m * NODE_DOF, blocks=blocks,
                      linear=_translation_terms(w, m, prev, weights, dt),
                      block_size=NODE_DOF, retractions=[so3_retraction(rot_vars)])
    return problem, args


__all__ = ["ConData", "Weights", "arap_block", "con_block", "rotation_first_block",
           "rotation_step_block", "window_problem"]
