"""Outline vertices that face a narrow gap of the model's own silhouette.

Where two parts of the body come close in the image (an arm hanging beside the
torso, an armpit, the legs in a stride), the background between them is a gap a
few pixels wide, and the model's outline has two edges there that face each
other. Segmentation fills such gaps more often than it keeps them: GrabCut's
smoothness term and its unknown band close them, and so does motion blur. The
silhouette then has no edge where the model has two, and the vertices on them
are matched to whatever edge lies within the gates, which pulls the model the
wrong way. On the walk of BENCHMARKS.md's template acquisition, with the chain's
silhouettes filling the gaps beside the armpits, they leaned the built
template's torso about 90 mm towards the camera.

Vertex ``k`` (pixel ``p_k``, outward normal ``m_k``) **faces a gap** when another
outline vertex ``j`` of the same frame lies ahead of it, across the gap:

* ``a = (p_j - p_k) . m_k`` is in ``(MIN_AHEAD_PX, max_gap_px]``;
* ``j`` is within a cone about the normal, ``|(p_j - p_k) x m_k| <= a / 2 + 1`` px;
* ``j`` faces back: ``m_j . m_k <= FACING_COS``.

:func:`narrow_gaps` finds them, batched over frames with one KD-tree for all of
them (frames lie :data:`~torchcap.refine.match.FRAME_SPACING_PX` apart, as in
:class:`~torchcap.refine.match.ContourIndex`). The refinement gives them no
match (``refine.max_gap``, a fraction of the person's height; :func:`drop_matches`),
so ``E_con`` leaves them out.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
import torch

from torchcap.errors import ShapeError
from torchcap.refine.match import FRAME_SPACING_PX, Matches

if TYPE_CHECKING:
    from torchcap.refine.outline import Outline

MIN_AHEAD_PX = 1.0
"""A vertex across a gap lies at least this far ahead along the normal (pixels)."""

FACING_COS = -0.5
"""The vertex across a gap has its normal within 60 degrees of the opposite direction."""


def narrow_gaps(outline: Outline, max_gap_px: torch.Tensor | float) -> torch.Tensor:
    """Which outline vertices face a gap of the model's own silhouette (module doc).

    Args:
        outline: The model's outline of ``B`` frames, ``(B, M)`` vertices.
        max_gap_px: The widest gap, pixels: a number or one per frame ``(B,)``;
            0 finds none.

    Returns:
        ``(B, M)`` bool, ``False`` where padded.

    Raises:
        ShapeError: If ``max_gap_px`` is negative, not finite or not ``(B,)``.
    """
    b, m = outline.valid.shape
    limit = torch.as_tensor(max_gap_px, dtype=torch.float64).detach().cpu()
    if limit.dim() == 0:
        limit = limit.expand(b)
    if limit.shape != (b,):
        raise ShapeError(f"max_gap_px must be a number or have shape ({b},), "
                         f"got {tuple(limit.shape)}")
    if not bool(torch.isfinite(limit).all()) or bool((limit < 0).any()):
        raise ShapeError("max_gap_px must be finite and >= 0 (0: no gaps)")
    out = np.zeros((b, m), dtype=bool)
    frame, slot = np.nonzero(outline.valid.cpu().numpy())
    reach = float(limit.max()) if b else 0.0
    if len(frame) < 2 or reach <= MIN_AHEAD_PX:
        return torch.from_numpy(out)
    from scipy.spatial import cKDTree

    p = outline.pixels.detach().cpu().double().numpy()[frame, slot]  # (P, 2)
    n = outline.normals.detach().cpu().double().numpy()[frame, slot]
    keys = np.concatenate([p, FRAME_SPACING_PX * frame[:, None].astype(np.float64)], 1)
    pairs = cKDTree(keys).query_pairs(reach, output_type="ndarray")  # (Q, 2), i < j
    if len(pairs) == 0:
        return torch.from_numpy(out)
    lim = limit.numpy()
    both = np.concatenate([pairs, pairs[:, ::-1]])  # each vertex looks at the other
    k, j = both[:, 0], both[:, 1]
    d = p[j] - p[k]
    ahead = (d * n[k]).sum(1)
    side = np.abs(d[:, 0] * n[k, 1] - d[:, 1] * n[k, 0])
    hit = ((frame[j] == frame[k]) & (ahead > MIN_AHEAD_PX) & (ahead <= lim[frame[k]])
           & (side <= 0.5 * ahead + 1.0) & ((n[j] * n[k]).sum(1) <= FACING_COS))
    out[frame[k[hit]], slot[k[hit]]] = True
    return torch.from_numpy(out)


def drop_matches(matches: Matches, drop: torch.Tensor) -> Matches:
    """``matches`` with the vertices ``drop (B, M)`` unmatched (distance ``inf``)."""
    if drop.shape != matches.matched.shape:
        raise ShapeError(f"drop must have shape {tuple(matches.matched.shape)}, "
                         f"got {tuple(drop.shape)}")
    return matches._replace(matched=matches.matched & ~drop,
                            distance=matches.distance.masked_fill(drop, math.inf))


__all__ = ["FACING_COS", "MIN_AHEAD_PX", "drop_matches", "narrow_gaps"]
