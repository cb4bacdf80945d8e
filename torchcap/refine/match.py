"""Correspondences of silhouette ICP: each outline vertex's silhouette point, batched.

For outline vertex ``k`` (pixel ``p_k``, outward normal ``m_k``) the match is
the nearest contour point ``s`` of the same frame whose outward normal ``n_s``
lies within ``normal_angle_deg`` of ``m_k`` (``n_s . m_k >= cos angle``).
Where the outline carries its vertices' offsets to the model's own edge
(:attr:`~torchcap.refine.outline.Outline.offsets`, ``d_k``), ``p_k`` is that
edge point ``p_k - d_k m_k``, and the match's target is moved by ``d_k`` along
``n_s``: the point-to-line distance of the vertex's projection to the moved
target is then the edge point's distance to the silhouette's tangent, and the
vertex carries its offset as the pose moves.
Matches farther than ``max_distance_px`` are rejected: they are another body
part, a part the template does not have (a skirt, a bag) or a segmentation
error, and pulling the model there would be wrong.

Two searches answer it. ``"brute"`` is exact: padded ``(B, M, C)`` distance
tables, in chunks of frames that bound the table's size (an outline has a few
hundred vertices and a contour a few thousand points). ``"kdtree"`` (the
``refine.matcher`` default) queries scipy's cKDTree over ``(u, v, a n_u, a n_v)``
(all frames in one tree, :class:`ContourIndex`) and applies the angle gate to the
:data:`KDTREE_NEIGHBOURS` nearest; it misses a match only when all of those fail the gate, and
``tools/bench_fit.py --part refine`` measures it at about half the brute
force's time with the same accuracy.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
import torch

from torchcap.errors import ShapeError
from torchcap.refine.contour import Contours

if TYPE_CHECKING:  # outline.py matches the model's own edge with match_outline
    from torchcap.refine.outline import Outline

DEFAULT_NORMAL_ANGLE_DEG = 45.0
DEFAULT_MAX_DISTANCE_PX = 20.0

TABLE_ENTRIES = 1 << 23
"""Distances evaluated per chunk of frames (bounds the search's memory)."""

METHODS = ("brute", "kdtree")
"""Search methods of :func:`match_outline`."""

KDTREE_NEIGHBOURS = 8
"""Candidates a KD-tree query returns before the angle gate picks among them."""

KDTREE_NORMAL_PX = 10.0
"""Pixels one unit of normal difference counts for in the KD-tree's 4D points."""


class Matches(NamedTuple):
    """Silhouette points of the outline vertices, ``(B, M, ...)`` like the :class:`Outline`.

    Attributes:
        targets: ``(B, M, 2)`` the matched contour points ``s_k`` (pixels), moved by
            the outline's offsets where it has them (module doc).
        normals: ``(B, M, 2)`` their unit outward normals ``n_k``.
        matched: ``(B, M)`` bool: a match within the gates.
        distance: ``(B, M)`` pixels to the match (``inf`` where unmatched).
    """

    targets: torch.Tensor
    normals: torch.Tensor
    matched: torch.Tensor
    distance: torch.Tensor

    @property
    def counts(self) -> torch.Tensor:
        """``(B,)`` int64: matches per frame."""
        return self.matched.sum(-1)


def height_limit(outline: Outline, fraction: float) -> torch.Tensor:
    """Per-frame match distance ``(B,)``: ``fraction`` of the outline's height in pixels (>= 1)."""
    v = outline.pixels[..., 1]
    big = torch.where(outline.valid, v, torch.full_like(v, -math.inf)).amax(-1)
    small = torch.where(outline.valid, v, torch.full_like(v, math.inf)).amin(-1)
    height = torch.where(outline.counts > 0, big - small, torch.zeros_like(big))
    return (fraction * height).clamp_min(1.0)


def match_outline(outline: Outline, contours: Contours, *,
                  normal_angle_deg: float = DEFAULT_NORMAL_ANGLE_DEG,
                  max_distance_px: float | torch.Tensor = DEFAULT_MAX_DISTANCE_PX,
                  method: str = "brute", index: ContourIndex | None = None) -> Matches:
    """Match every outline vertex to its silhouette point (module doc).

    Args:
        outline: ``B`` frames' outline vertices.
        contours: The same ``B`` frames' silhouette contours.
        normal_angle_deg: Largest angle between the two outward normals, ``[0, 180]``.
        max_distance_px: Reject matches farther than this, ``> 0``: one number,
            or one per frame ``(B,)``.
        method: ``"brute"`` (exact, batched) or ``"kdtree"`` (scipy's cKDTree
            over ``(u, v, a n)`` per frame, :data:`KDTREE_NEIGHBOURS`
            candidates, the angle gate applied to them; it can miss a match
            whose nearer points all fail the gate).
        index: The ``kdtree`` method's :class:`ContourIndex` of ``contours``,
            when built already (ICP rounds reuse it); built here when ``None``.

    Returns:
        :class:`Matches`.

    Raises:
        ShapeError: If the batch sizes differ or an option is out of range.

    Example:
        >>> from torchcap.refine.outline import Outline
        >>> o = Outline(torch.zeros(1, 1, dtype=torch.long), torch.tensor([[[0.0, 0.0]]]),
        ...             torch.tensor([[[1.0, 0.0]]]), torch.ones(1, 1, dtype=torch.bool),
        ...             torch.ones(1, dtype=torch.bool))
        >>> c = Contours(torch.tensor([[[3.0, 0.0], [1.0, 0.0]]]),
        ...              torch.tensor([[[1.0, 0.0], [-1.0, 0.0]]]),
        ...              torch.ones(1, 2, dtype=torch.bool))
        >>> m = match_outline(o, c)
        >>> m.targets[0, 0].tolist(), float(m.distance[0, 0])
        ([3.0, 0.0], 3.0)
    """
    b = outline.pixels.shape[0]
    if contours.points.shape[0] != b:
        raise ShapeError(f"outline has {b} frames but contours have {contours.points.shape[0]}")
    if not 0.0 <= float(normal_angle_deg) <= 180.0:
        raise ShapeError(f"normal_angle_deg must be in [0, 180], got {normal_angle_deg}")
    limit = torch.as_tensor(max_distance_px, dtype=outline.pixels.dtype)
    if limit.dim() > 1 or (limit.dim() == 1 and limit.shape[0] != b):
        raise ShapeError(f"max_distance_px must be a number or ({b},), got {tuple(limit.shape)}")
    if not bool((limit > 0).all()):
        raise ShapeError(f"max_distance_px must be positive, got {max_distance_px}")
    limit = limit[:, None] if limit.dim() == 1 else limit
    if method not in METHODS:
        raise ShapeError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
    cos_gate = math.cos(math.radians(float(normal_angle_deg))) - 1e-12
    offsets = outline.offsets
    query = outline if offsets is None else outline._replace(
        pixels=outline.pixels - offsets[..., None].to(outline.pixels) * outline.normals)
    if method == "kdtree":
        targets, normals, dist = _kdtree(query, contours, cos_gate, index)
    else:
        targets, normals, dist = _brute(query, contours, cos_gate)
    if offsets is not None:
        targets = targets + offsets[..., None].to(targets) * normals
    matched = torch.isfinite(dist) & (dist <= limit)
    dist = torch.where(matched, dist, torch.full_like(dist, math.inf))
    return Matches(targets, normals, matched, dist)


def _brute(outline: Outline, contours: Contours, cos_gate: float
           ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    b, m, c = outline.pixels.shape[0], outline.pixels.shape[1], contours.points.shape[1]
    dt = outline.pixels.dtype
    targets = torch.zeros(b, m, 2, dtype=dt)
    normals = torch.zeros(b, m, 2, dtype=dt)
    dist = torch.full((b, m), math.inf, dtype=dt)
    step = max(1, TABLE_ENTRIES // max(1, m * c))
    for a in range(0, b, step):
        z = slice(a, min(b, a + step))
        p, q = outline.pixels[z], contours.points[z].to(dt)
        d2 = (p.square().sum(-1)[..., None] + q.square().sum(-1)[:, None, :]
              - 2.0 * p @ q.transpose(1, 2)).clamp_min(0.0)  # (b, M, C)
        ok = (outline.normals[z] @ contours.normals[z].to(dt).transpose(1, 2)) >= cos_gate
        ok &= contours.valid[z][:, None, :] & outline.valid[z][..., None]
        d2 = torch.where(ok, d2, torch.full_like(d2, math.inf))
        best, at = d2.min(-1)
        idx = at[..., None].expand(*at.shape, 2)
        targets[z] = q.gather(1, idx)
        normals[z] = contours.normals[z].to(dt).gather(1, idx)
        dist[z] = best.sqrt()
    return targets, normals, dist


class ContourIndex:
    """A KD-tree over the contour points of all ``B`` frames at once, built once per clip piece.

    The 5D points are ``(u, v, a n_u, a n_v, S f)`` with ``f`` the frame and ``S``
    (:data:`FRAME_SPACING_PX`) far larger than any distance in an image, so a
    query's nearest points are in its own frame; candidates from another frame
    (a frame with fewer than :data:`KDTREE_NEIGHBOURS` points) are discarded.
    The contours do not change between ICP rounds, so
    :func:`match_outline` can reuse the index (``index=``); every round's
    queries go to scipy in one call, on torch's threads.

    Args:
        contours: The frames' contours.
    """

    def __init__(self, contours: Contours) -> None:
        from scipy.spatial import cKDTree

        valid = contours.valid.numpy()
        frame, slot = np.nonzero(valid)
        self.num_frames = int(valid.shape[0])
        self.points = contours.points.double().numpy()[frame, slot]  # (P, 2)
        self.normals = contours.normals.double().numpy()[frame, slot]
        self.frame = frame
        self.tree = cKDTree(_keys(self.points, self.normals, frame)) if len(frame) else None


FRAME_SPACING_PX = 1.0e6
"""Offset between frames along the :class:`ContourIndex`'s fifth axis, pixels."""


def _keys(points: np.ndarray, normals: np.ndarray, frame: np.ndarray) -> np.ndarray:
    return np.concatenate([points, KDTREE_NORMAL_PX * normals,
                           FRAME_SPACING_PX * frame[:, None].astype(np.float64)], 1)


def _kdtree(outline: Outline, contours: Contours, cos_gate: float,
            index: ContourIndex | None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    b, m = outline.pixels.shape[:2]
    if index is None:
        index = ContourIndex(contours)
    elif index.num_frames != b:
        raise ShapeError(f"index has {index.num_frames} frames but the outline has {b}")
    targets = np.zeros((b, m, 2))
    normals = np.zeros((b, m, 2))
    dist = np.full((b, m), math.inf)
    ov = outline.valid.numpy()
    frame, slot = np.nonzero(ov)
    if index.tree is not None and len(frame):
        p = outline.pixels.double().numpy()[frame, slot]
        pn = outline.normals.double().numpy()[frame, slot]
        k = min(KDTREE_NEIGHBOURS, len(index.frame))
        # as many threads as torch may use here (the stage's budget, torchcap.threads)
        _, at = index.tree.query(_keys(p, pn, frame), k=k, workers=torch.get_num_threads())
        at = at.reshape(len(p), k)
        q, qn = index.points[at], index.normals[at]  # (N, k, 2)
        d = np.linalg.norm(q - p[:, None], axis=-1)
        ok = ((qn * pn[:, None]).sum(-1) >= cos_gate) & (index.frame[at] == frame[:, None])
        d = np.where(ok, d, math.inf)
        pick = d.argmin(1)
        rows = np.arange(len(p))
        targets[frame, slot] = q[rows, pick]
        normals[frame, slot] = qn[rows, pick]
        dist[frame, slot] = d[rows, pick]
    dt = outline.pixels.dtype
    return (torch.from_numpy(targets).to(dt), torch.from_numpy(normals).to(dt),
            torch.from_numpy(dist).to(dt))


__all__ = ["DEFAULT_MAX_DISTANCE_PX", "DEFAULT_NORMAL_ANGLE_DEG", "FRAME_SPACING_PX", "METHODS",
           "ContourIndex", "Matches", "height_limit", "match_outline"]
