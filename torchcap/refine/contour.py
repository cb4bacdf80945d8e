"""The image side of silhouette ICP: contour points of the silhouettes and their 2D normals.

:func:`silhouette_contours` traces every silhouette's outer and inner
contours (:func:`cv2.findContours`, every boundary pixel), estimates the
outward normal of each contour point from its neighbours along the contour
and returns them padded to one batch, ``(B, C, ...)``.

Pixel conventions as in docs/conventions.md: pixel centres at integer
coordinates. A contour pixel is a foreground pixel with a background
neighbour, so the silhouette's edge lies half a pixel further out along the
normal; the returned points are moved there.

Points within ``border_px`` of the image border are dropped: there the
silhouette is cut by the frame, not by the person's outline, and matching the
model to it would pull the model towards the border.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, NamedTuple

import cv2
import numpy as np
import torch

from torchcap.camera.camera import Camera
from torchcap.errors import ShapeError


class MaskSource:
    """A clip's silhouettes: an ``(N, H, W)`` array, a sequence of masks or a SilhouetteResult.

    Args:
        masks: The silhouettes.
        n: The clip's frame count, which they must match.
        camera: The camera, whose size they must have.

    Raises:
        ShapeError: On a wrong count or size.
    """

    def __init__(self, masks: Any, n: int, camera: Camera) -> None:
        self.source = masks
        if hasattr(masks, "mask") and hasattr(masks, "num_frames"):
            count = int(masks.num_frames)
            shape = (int(masks.height), int(masks.width))
        else:
            if not isinstance(masks, np.ndarray):
                masks = np.stack([np.asarray(m) for m in masks]) if len(masks) else np.zeros(0)
            if masks.ndim != 3:
                raise ShapeError(f"frames_masks must have shape (N, H, W), got {masks.shape}")
            self.source = masks
            count, shape = masks.shape[0], masks.shape[1:]
        if count != n:
            raise ShapeError(f"frames_masks has {count} frames but params has {n}; give one "
                             "silhouette per frame")
        if tuple(shape) != (camera.height, camera.width):
            raise ShapeError(f"the silhouettes are {shape[1]}x{shape[0]} but the camera is "
                             f"{camera.width}x{camera.height}; use the camera of the video")

    def take(self, frames: Sequence[int] | np.ndarray) -> np.ndarray:
        """The masks of ``frames``, ``(F, H, W)`` bool."""
        if isinstance(self.source, np.ndarray):
            return self.source[list(frames)].astype(bool)
        return np.stack([np.asarray(self.source.mask(int(f)), dtype=bool) for f in frames])

DEFAULT_BORDER_PX = 2
"""Contour points this close to the image border (pixels) are dropped."""

NORMAL_SPAN = 3
"""The tangent at a contour point joins the points this many steps before and after it."""

MIN_CONTOUR_POINTS = 8
"""Contours with fewer points (specks of noise) are dropped."""


class Contours(NamedTuple):
    """Contour points of a batch of silhouettes, padded to the longest.

    Attributes:
        points: ``(B, C, 2)`` float64 pixels ``(u, v)`` on the silhouette's edge.
        normals: ``(B, C, 2)`` float64 unit outward normals (zero where padded).
        valid: ``(B, C)`` bool: real points (``False`` for padding and dropped points).
    """

    points: torch.Tensor
    normals: torch.Tensor
    valid: torch.Tensor

    @property
    def counts(self) -> torch.Tensor:
        """``(B,)`` int64: the valid points of each frame."""
        return self.valid.sum(-1)


def _frame_contours(mask: np.ndarray, border_px: int, span: int, min_points: int
                    ) -> tuple[np.ndarray, np.ndarray]:
    """``(P, 2)`` edge points and ``(P, 2)`` outward normals of one bool mask."""
    h, w = mask.shape
    found, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
    pts, nrm = [], []
    for c in found:
        p = c[:, 0, :].astype(np.float64)  # (P, 2) pixel centres, in contour order
        if len(p) < min_points:
            continue
        t = np.roll(p, -span, axis=0) - np.roll(p, span, axis=0)
        n = np.stack([t[:, 1], -t[:, 0]], -1)
        length = np.linalg.norm(n, axis=-1, keepdims=True)
        ok = length[:, 0] > 0
        n = np.where(ok[:, None], n / np.maximum(length, 1e-12), 0.0)
        # orient outwards: a step of 2 px along an outward normal leaves the silhouette
        probe = np.rint(p + 2.0 * n).astype(np.int64)
        px = np.clip(probe[:, 0], 0, w - 1)
        py = np.clip(probe[:, 1], 0, h - 1)
        inside = mask[py, px] & (probe[:, 0] == px) & (probe[:, 1] == py)
        n = np.where(inside[:, None], -n, n)
        keep = ok & (p[:, 0] >= border_px) & (p[:, 0] <= w - 1 - border_px) \
            & (p[:, 1] >= border_px) & (p[:, 1] <= h - 1 - border_px)
        pts.append(p[keep] + 0.5 * n[keep])
        nrm.append(n[keep])
    if not pts:
        return np.zeros((0, 2)), np.zeros((0, 2))
    return np.concatenate(pts), np.concatenate(nrm)


def clip_inputs(frames_masks: Any, camera: Camera, params: Any, valid: Any,
                what: str = "pose") -> tuple[torch.Tensor, MaskSource, np.ndarray]:
    """The checked inputs of a stage that fits a clip's poses to its silhouettes.

    Args:
        frames_masks: The silhouettes (any form :class:`MaskSource` takes).
        camera: The camera of the video.
        params: Poses ``(N, 33)`` (tensor or array).
        valid: ``(N,)`` bool frames with a detected person, or ``None`` (all).
        what: What the poses are, for the message about a non-finite frame.

    Returns:
        ``(poses (N, 33) float64 on the CPU, masks, valid (N,) bool)``.

    Raises:
        ShapeError: If the shapes disagree, or a pose is not finite.
    """
    from torchcap.rig.joints import NUM_PARAMS

    p = params if isinstance(params, torch.Tensor) else torch.as_tensor(np.asarray(params))
    if p.dim() != 2 or p.shape[1] != NUM_PARAMS or p.shape[0] < 1:
        raise ShapeError(f"params must have shape (N, {NUM_PARAMS}), got {tuple(p.shape)}")
    poses = p.detach().to(torch.float64).cpu()
    if not bool(torch.isfinite(poses).all()):
        frame = int(torch.nonzero(~torch.isfinite(poses).all(1))[0, 0])
        raise ShapeError(f"the {what} of frame {frame} is not finite; fix the motion first")
    n = poses.shape[0]
    masks = MaskSource(frames_masks, n, camera)
    ok = np.ones(n, bool) if valid is None else np.asarray(valid, dtype=bool).reshape(-1)
    if ok.shape != (n,):
        raise ShapeError(f"valid must have shape ({n},), got {ok.shape}")
    return poses, masks, ok


def silhouette_contours(masks: np.ndarray, *, border_px: int = DEFAULT_BORDER_PX,
                        span: int = NORMAL_SPAN, min_points: int = MIN_CONTOUR_POINTS
                        ) -> Contours:
    """Contour points and outward normals of every silhouette in ``masks``.

    Args:
        masks: Silhouettes ``(B, H, W)``, bool (or 0/1).
        border_px: Drop points within this many pixels of the image border.
        span: Tangent estimate over ``+-span`` contour steps (smooths pixel steps).
        min_points: Drop contours with fewer points.

    Returns:
        :class:`Contours`; a frame with an empty silhouette has no valid point.

    Raises:
        ShapeError: If ``masks`` is not ``(B, H, W)``.

    Example:
        >>> m = np.zeros((1, 20, 20), bool); m[0, 5:15, 5:15] = True
        >>> c = silhouette_contours(m)
        >>> int(c.counts[0]), [round(v, 1) for v in c.points[0, 0].tolist()]
        (36, [4.6, 4.6])
    """
    a = np.asarray(masks)
    if a.ndim != 3 or a.shape[1] < 1 or a.shape[2] < 1:
        raise ShapeError(f"masks must have shape (B, H, W), got {a.shape}")
    if int(border_px) < 0 or int(span) < 1:
        raise ShapeError(f"border_px must be >= 0 and span >= 1, got {border_px}, {span}")
    per = [_frame_contours(a[b].astype(bool), int(border_px), int(span), int(min_points))
           for b in range(a.shape[0])]
    size = max([1] + [len(p) for p, _ in per])
    points = np.zeros((a.shape[0], size, 2))
    normals = np.zeros((a.shape[0], size, 2))
    valid = np.zeros((a.shape[0], size), dtype=bool)
    for b, (p, n) in enumerate(per):
        points[b, : len(p)], normals[b, : len(p)], valid[b, : len(p)] = p, n, True
    return Contours(torch.from_numpy(points), torch.from_numpy(normals), torch.from_numpy(valid))


__all__ = ["DEFAULT_BORDER_PX", "Contours", "MaskSource", "clip_inputs", "silhouette_contours"]
