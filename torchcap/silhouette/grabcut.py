"""OpenCV GrabCut baseline segmenter on a trimap, and mask post-processing.

:func:`grabcut_opencv` runs :func:`cv2.grabCut` initialised with the trimap
(``cv2.GC_INIT_WITH_MASK``) on the trimap's crop box only (the non-``BG``
pixels plus a margin) and pastes the result back into a full-frame mask.
:func:`postprocess` then cleans the mask (rules in its docstring).
"""

from __future__ import annotations

import cv2
import numpy as np

from torchcap.errors import ConfigError, ShapeError
from torchcap.silhouette.trimap import BG, FG, PROB_FG, check_trimap, crop_box

DEFAULT_MARGIN_PX = 16
"""Pixels of certain background kept around the trimap's non-``BG`` region."""

MIN_SAMPLES = 5
"""GrabCut fits 5-component colour GMMs: each side needs at least this many pixels."""


def grabcut_opencv(
    image_bgr: np.ndarray,
    trimap: np.ndarray,
    iterations: int = 5,
    margin_px: int = DEFAULT_MARGIN_PX,
    seed: int | None = 0,
) -> np.ndarray:
    """Segment the person with OpenCV's GrabCut, initialised from a trimap.

    ``FG`` and ``BG`` pixels stay fixed; ``PROB_FG`` and ``PROB_BG`` pixels are
    decided by GrabCut. Only the crop box (:func:`crop_box` with ``margin_px``)
    is processed; everything outside it is background. Without ``FG``/``PROB_FG``
    pixels the result is all ``False`` (OpenCV is not called). When the crop has
    fewer than :data:`MIN_SAMPLES` background (``BG``/``PROB_BG``) or foreground
    pixels, GrabCut cannot fit its colour models and the result is the trimap's
    foreground (``FG`` or ``PROB_FG``) as it is.

    Args:
        image_bgr: ``uint8 (H, W, 3)`` image, BGR (OpenCV order).
        trimap: ``uint8 (H, W)`` trimap (:mod:`torchcap.silhouette.trimap`).
        iterations: GrabCut iterations (``>= 1``).
        margin_px: Margin of the crop box in pixels (``>= 0``).
        seed: Seed of OpenCV's global RNG (``cv2.setRNGSeed``), which GrabCut's
            k-means initialisation draws from, for repeatable results; ``None``
            leaves the RNG as it is.

    Returns:
        Foreground mask, bool ``(H, W)``.

    Raises:
        ShapeError: If the image or trimap has a wrong shape or dtype, or they differ in size.
        ConfigError: If ``iterations < 1``.
    """
    img = np.asarray(image_bgr)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise ShapeError(f"image_bgr must be a uint8 (H, W, 3) array, got {img.dtype} {img.shape}")
    t = check_trimap(trimap)
    if t.shape != img.shape[:2]:
        raise ShapeError(f"trimap {t.shape} and image {img.shape[:2]} must have the same (H, W)")
    if iterations < 1:
        raise ConfigError(f"grabcut iterations must be >= 1, got {iterations}")
    out = np.zeros(t.shape, dtype=bool)
    x0, y0, x1, y1 = crop_box(t, margin_px)
    if x1 <= x0:
        return out
    sub = t[y0:y1, x0:x1]
    fg = (sub == FG) | (sub == PROB_FG)
    n_fg = int(fg.sum())
    if n_fg == 0:
        return out
    if n_fg < MIN_SAMPLES or fg.size - n_fg < MIN_SAMPLES:
        out[y0:y1, x0:x1] = fg
        return out
    mask = np.ascontiguousarray(sub)
    crop = np.ascontiguousarray(img[y0:y1, x0:x1])
    if seed is not None:
        cv2.setRNGSeed(int(seed))
    bgd = np.zeros((1, 65), np.float64)
    fgd = np.zeros((1, 65), np.float64)
    rect = (0, 0, 0, 0)  # unused with GC_INIT_WITH_MASK
    res, _, _ = cv2.grabCut(crop, mask, rect, bgd, fgd, int(iterations), cv2.GC_INIT_WITH_MASK)
    res = np.asarray(res)
    out[y0:y1, x0:x1] = (res == FG) | (res == PROB_FG)
    return out


def postprocess(mask: np.ndarray, trimap: np.ndarray) -> np.ndarray:
    """Clean a segmentation: keep the parts attached to ``T_f``, fill holes.

    Rules, in this order:

    1. **Components.** Keep the 8-connected components of ``mask`` that contain
       at least one ``FG`` (``T_f``) pixel of the trimap; drop the rest (blobs
       GrabCut found in the probable regions, away from the body). When the
       trimap has no ``FG`` pixel at all, components touching ``PROB_FG`` are kept.
    2. **Holes.** Fill a hole, i.e. a 4-connected background component not
       connected to the image border, when it holds no ``BG`` (``T_b``) pixel
       of the trimap and at least half of its pixels lie inside the model mask
       ``M`` (``FG`` or ``PROB_FG``): certain background is never turned into
       foreground, and a real gap the model also sees as background (between
       raised arms and the head, or an arm and the body) stays open.

    Args:
        mask: Bool ``(H, W)`` segmentation.
        trimap: ``uint8 (H, W)`` trimap it came from.

    Returns:
        Cleaned mask, bool ``(H, W)``.

    Raises:
        ShapeError: If the shapes differ or are not 2D, or the trimap is invalid.
    """
    m = np.asarray(mask)
    t = check_trimap(trimap)
    if m.ndim != 2 or m.shape != t.shape:
        raise ShapeError(f"mask {m.shape} and trimap {t.shape} must have the same (H, W)")
    m = m.astype(bool)
    if not m.any():
        return m
    anchor = t == FG
    if not anchor.any():
        anchor = t == PROB_FG
    n, found = cv2.connectedComponents(m.astype(np.uint8), connectivity=8)
    labels = np.asarray(found, dtype=np.int32)
    keep = np.zeros(n, dtype=bool)
    keep[labels[anchor & m]] = True
    keep[0] = False
    kept = keep[labels]

    # Holes: background components of the 1-px padded complement not joined to the padding.
    inv = np.pad(~kept, 1, constant_values=True).astype(np.uint8)
    nb, bfound = cv2.connectedComponents(inv, connectivity=4)
    blabels = np.asarray(bfound, dtype=np.int32)
    outside = blabels[0, 0]
    blabels = blabels[1:-1, 1:-1]
    # A hole is filled when it holds no T_b pixel and lies mostly inside M (T_f or T_uf):
    # a gap the model sees as background (between raised arms and the head, say) stays open.
    inside = ((t == FG) | (t == PROB_FG)).ravel()
    area = np.bincount(blabels.ravel(), minlength=nb)
    in_model = np.bincount(blabels.ravel(), weights=inside, minlength=nb)
    fill = 2.0 * in_model >= area
    fill[0] = False  # the foreground itself
    fill[outside] = False
    fill[blabels[t == BG]] = False
    return kept | fill[blabels]
