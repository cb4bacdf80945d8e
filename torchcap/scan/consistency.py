"""Did the actor hold still? Each view's silhouette against the shape most views agree on.

A visual hull contains every silhouette's cone, so for a still actor and good
segmentation the carved shape, rasterised into any view, covers that view's
silhouette. Where the actor moved in a frame (an arm lowered), its silhouette
holds pixels that the other views carve away. :func:`check_views`:

1. carves a *consensus* hull that keeps a voxel unless more than
   :data:`CONSENSUS_SHARE` of the views carve it (a few moved views cannot cut
   the shape the others agree on), coarsely (:data:`CONSENSUS_RESOLUTION`);
2. measures per view the share of its silhouette's pixels that the consensus
   shape's projection leaves uncovered (:func:`uncovered_share`);
3. reports the views above :data:`MOVED_SHARE` (:func:`moved_views`); the caller
   carves the final hull without them.

The views are rasterised at :data:`WORK_SIDE` pixels on their longest side.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch

from torchcap.camera.camera import Camera
from torchcap.errors import ShapeError
from torchcap.render.rasterize import coverage_depth

WORK_SIDE = 480
"""Longest side of the views as rasterised for the check, pixels."""

MOVED_SHARE = 0.12
"""Share of a silhouette uncovered by the shape above which the view is reported.
Segmentation noise of a still actor leaves about 1-3 % of a view at 1080p and up to about
8 % at 640x360 (synthetic orbits); a view where an arm moved leaves 15-30 %."""

CONSENSUS_SHARE = 0.3
"""A consensus voxel goes only when more than this share of the views carve it."""

CONSENSUS_RESOLUTION = 128
"""Voxels along the longest side of the consensus hull's box."""

CONSENSUS_VERTICES = 4000
"""Vertices of the consensus shape's mesh."""


def uncovered_share(vertices: np.ndarray, faces: np.ndarray, masks: np.ndarray, K: np.ndarray,
                    R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Per view, the share of the silhouette's pixels the mesh's projection does not cover.

    Args:
        vertices: The carved shape ``(V, 3)``, world.
        faces: ``(F, 3)``.
        masks: Silhouettes ``(N, H, W)`` bool.
        K: ``(3, 3)`` shared intrinsics.
        R: ``(N, 3, 3)`` world-to-camera rotations.
        t: ``(N, 3)``.

    Returns:
        ``(N,)`` in ``[0, 1]`` (0 for an empty silhouette).

    Raises:
        ShapeError: If the shapes disagree.
    """
    m = np.asarray(masks, dtype=bool)
    n, h, w = m.shape
    if R.shape != (n, 3, 3) or t.shape != (n, 3) or K.shape != (3, 3):
        raise ShapeError(f"masks {m.shape}, R {R.shape}, t {t.shape}, K {K.shape} do not agree")
    s = min(1.0, WORK_SIDE / max(h, w))
    ws, hs = max(1, round(w * s)), max(1, round(h * s))
    sx, sy = ws / w, hs / h
    cam = Camera(float(K[0, 0] * sx), float(K[1, 1] * sy), float((K[0, 2] + 0.5) * sx - 0.5),
                 float((K[1, 2] + 0.5) * sy - 0.5), ws, hs)
    v = torch.as_tensor(np.asarray(vertices), dtype=torch.float64)
    f = torch.as_tensor(np.asarray(faces), dtype=torch.int64)
    out = np.zeros(n)
    for i in range(n):
        sil = cv2.resize(m[i].astype(np.uint8), (ws, hs), interpolation=cv2.INTER_NEAREST) > 0
        total = int(sil.sum())
        if total == 0:
            continue
        vc = v @ torch.as_tensor(R[i]).T + torch.as_tensor(t[i])
        cover, _ = coverage_depth(vc[None], f, cam)
        covered = cover[0].cpu().numpy().astype(bool)
        covered = cv2.dilate(covered.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
        out[i] = float((sil & ~covered).sum()) / total
    return out


def moved_views(share: np.ndarray, threshold: float = MOVED_SHARE) -> np.ndarray:
    """Indices of the views whose silhouette the consensus leaves uncovered above ``threshold``.

    Example:
        >>> moved_views(np.array([0.01, 0.02, 0.015, 0.2, 0.01])).tolist()
        [3]
    """
    return np.flatnonzero(np.asarray(share, dtype=np.float64) > threshold)


def check_views(masks: np.ndarray, K: np.ndarray, R: np.ndarray, t: np.ndarray,
                bounds: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The consensus check of the module doc: ``(uncovered share (N,), reported views)``."""
    from torchcap.scan.hull import carve
    from torchcap.scan.mesh import hull_mesh

    n = len(masks)
    consensus = carve(masks, K, R, t, bounds, resolution=CONSENSUS_RESOLUTION,
                      tolerance=max(1, int(np.ceil(CONSENSUS_SHARE * n))))
    verts, faces = hull_mesh(consensus, target_vertices=CONSENSUS_VERTICES, smooth_sigma=0.5)
    share = uncovered_share(verts, faces, masks, K, R, t)
    return share, moved_views(share)


__all__ = ["CONSENSUS_RESOLUTION", "CONSENSUS_SHARE", "CONSENSUS_VERTICES", "MOVED_SHARE",
           "WORK_SIDE", "check_views", "moved_views", "uncovered_share"]
