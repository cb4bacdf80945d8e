"""Test-time augmentation of a regressor's person-probability map.

The map of the tracked crop is averaged with the maps of extra views of the same
person (:attr:`~torchcap.detect.spec.SegmentationSpec.scales` and ``flip``): crops
of other sizes about the same centre and angle, and mirror images. Every view is
resampled into the tracked crop's frame before averaging, and each pixel is the
mean over the views that cover it (a smaller crop does not see the tracked crop's
border).

Example:
    >>> views = augmentation_views((1.0, 0.85), flip=True)
    >>> views
    [(1.0, True), (0.85, False), (0.85, True)]
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from torchcap.detect.roi import Roi, crop_matrix
from torchcap.errors import ShapeError


def augmentation_views(scales: Sequence[float], flip: bool) -> list[tuple[float, bool]]:
    """The ``(scale, mirrored)`` views to run besides the tracked crop ``(1.0, False)``."""
    views = [(float(s), m) for s in dict.fromkeys(scales) for m in ((False, True) if flip
                                                                    else (False,))]
    return [v for v in views if v != (1.0, False)]


def scaled_roi(roi: Roi, scale: float) -> Roi:
    """``roi`` with its side multiplied by ``scale`` (same centre, angle and aspect)."""
    return roi._replace(size=roi.size * scale)


def to_tracked_frame(seg: np.ndarray, roi: Roi, scale: float,
                     mirrored: bool) -> tuple[np.ndarray, np.ndarray]:
    """Resample the map of one view into the tracked crop's frame.

    Args:
        seg: ``(h, w)`` map of the view (of the mirrored crop when ``mirrored``).
        roi: The tracked ROI.
        scale: The view's crop size relative to ``roi``.
        mirrored: Whether the view's crop was mirrored left to right.

    Returns:
        ``(map, coverage)``, both ``(h, w)`` float32: the map in the tracked
        crop's pixels (0 where the view does not reach) and the fraction of each
        pixel the view covers.
    """
    if seg.ndim != 2:
        raise ShapeError(f"a segmentation map must be (h, w), got {seg.shape}")
    h, w = seg.shape
    m = np.ascontiguousarray(seg[:, ::-1] if mirrored else seg, dtype=np.float32)
    if scale == 1.0:
        return m, np.ones((h, w), dtype=np.float32)
    # view pixels -> image -> tracked-crop pixels
    to_image = np.vstack([crop_matrix(scaled_roi(roi, scale), w, h), [0.0, 0.0, 1.0]])
    from_image = np.linalg.inv(np.vstack([crop_matrix(roi, w, h), [0.0, 0.0, 1.0]]))
    forward = (from_image @ to_image)[:2]

    def warp(src: np.ndarray) -> np.ndarray:
        return np.asarray(cv2.warpAffine(src, forward, (w, h), flags=cv2.INTER_LINEAR,
                                         borderMode=cv2.BORDER_CONSTANT, borderValue=0.0))

    return warp(m), warp(np.ones((h, w), dtype=np.float32))


def combine_views(base: np.ndarray, maps: Sequence[np.ndarray], roi: Roi,
                  views: Sequence[tuple[float, bool]]) -> np.ndarray:
    """Coverage-weighted mean of the tracked crop's map and the views' maps.

    Args:
        base: ``(h, w)`` map of the tracked crop.
        maps: One ``(h, w)`` map per view, as the model returned it.
        roi: The tracked ROI.
        views: ``(scale, mirrored)`` of each map (see :func:`augmentation_views`).

    Returns:
        ``(h, w)`` float32 map in the tracked crop's frame.
    """
    if len(maps) != len(views):
        raise ShapeError(f"{len(maps)} maps for {len(views)} views")
    total = np.asarray(base, dtype=np.float32).copy()
    weight = np.ones_like(total)
    for seg, (scale, mirrored) in zip(maps, views, strict=True):
        if seg.shape != base.shape:
            raise ShapeError(f"view map of shape {seg.shape}, tracked map {base.shape}")
        m, cover = to_tracked_frame(seg, roi, scale, mirrored)
        total += m
        weight += cover
    return total / weight
