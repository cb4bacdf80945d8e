"""GrabCut trimaps from the fitted model's silhouette and skeleton.

A trimap is a plain ``numpy`` array, ``uint8`` of shape ``(H, W)``, whose values
are OpenCV's GrabCut labels, so it can be handed to :func:`cv2.grabCut` as it is:

* ``FG`` (1): ``T_f = R ∪ erode(M)``, certain foreground (hard constraint);
* ``PROB_FG`` (3): ``T_uf = M − T_f``, probable foreground;
* ``PROB_BG`` (2): ``T_ub = dilate(M) − M``, probable background;
* ``BG`` (0): ``T_b``, everything outside ``dilate(M)``, certain background (hard).

``M`` is the model mask (the rasterised posed template) and ``R`` the skeleton
mask (bones drawn as capsules, :func:`torchcap.render.skeleton_mask`). The four
regions are disjoint; ``T_f`` takes precedence, so skeleton pixels that poke
out of ``M`` are foreground too. Erosion and dilation are by Euclidean discs
of the given radii, computed with exact distance transforms
(:func:`cv2.distanceTransform`, ``DIST_MASK_PRECISE``), whose cost does not
grow with the radius: ``erode(M)`` holds the pixels of ``M`` farther than
``r`` from every pixel outside ``M`` (the image border does not erode),
``dilate(M)`` the pixels within ``r`` of ``M``.

An empty ``M`` (a bad pose, or the person out of view) gives an all-``BG``
trimap; callers must check for that (:func:`has_foreground`) and skip the
frame: GrabCut cannot run without foreground samples.
"""

from __future__ import annotations

import cv2
import numpy as np

from torchcap.config import SilhouetteConfig
from torchcap.errors import ShapeError

BG, PROB_BG, PROB_FG, FG = 0, 2, 3, 1
"""Trimap labels, equal to ``cv2.GC_BGD, cv2.GC_PR_BGD, cv2.GC_PR_FGD, cv2.GC_FGD``."""

Box = tuple[int, int, int, int]
"""``(x0, y0, x1, y1)``, half-open: the pixels ``[y0:y1, x0:x1]``."""


def _check_mask(mask: np.ndarray, name: str) -> np.ndarray:
    m = np.asarray(mask)
    if m.ndim != 2:
        raise ShapeError(f"{name} must be a 2D (H, W) mask, got shape {m.shape}")
    return m.astype(bool, copy=False)


def check_trimap(trimap: np.ndarray, where: str = "trimap") -> np.ndarray:
    """Validate a trimap: ``uint8``, ``(H, W)``, values in ``{BG, FG, PROB_BG, PROB_FG}``.

    Args:
        trimap: Array to check.
        where: Name for error messages.

    Returns:
        The trimap as a ``numpy`` array.

    Raises:
        ShapeError: On a wrong shape, dtype or label.
    """
    t = np.asarray(trimap)
    if t.ndim != 2 or t.dtype != np.uint8:
        raise ShapeError(
            f"{where} must be a uint8 (H, W) array of GrabCut labels, got {t.dtype} {t.shape}"
        )
    if t.size and int(t.max()) > 3:
        raise ShapeError(f"{where} has label {int(t.max())}; labels must be 0..3 (cv2.GC_*)")
    return t


def make_trimap(
    model_mask: np.ndarray, skeleton_mask: np.ndarray, erode_px: int, dilate_px: int
) -> np.ndarray:
    """Trimap from the model mask ``M`` and the skeleton mask ``R`` (table in the module doc).

    Args:
        model_mask: ``M``, bool ``(H, W)``.
        skeleton_mask: ``R``, bool ``(H, W)``; may be all ``False``.
        erode_px: Erosion radius in pixels (``0``: no erosion).
        dilate_px: Dilation radius in pixels (``0``: no ``PROB_BG`` ring).

    Returns:
        ``uint8 (H, W)`` trimap; all ``BG`` when ``M`` is empty (callers must skip the frame).

    Raises:
        ShapeError: If the masks are not 2D or differ in shape, or a radius is negative.
    """
    m = _check_mask(model_mask, "model_mask")
    r = _check_mask(skeleton_mask, "skeleton_mask")
    if m.shape != r.shape:
        raise ShapeError(
            f"model_mask {m.shape} and skeleton_mask {r.shape} must have the same (H, W)"
        )
    if erode_px < 0 or dilate_px < 0:
        raise ShapeError(f"erode_px and dilate_px must be >= 0, got {erode_px}, {dilate_px}")
    out = np.full(m.shape, BG, dtype=np.uint8)
    rows = np.flatnonzero(m.any(axis=1))
    if rows.size == 0:
        return out
    cols = np.flatnonzero(m.any(axis=0))
    # Morphology on the box of M grown by the larger radius (+1): exact, since no disc centred
    # in M reaches the box's inner edges, and the image borders are kept.
    pad = max(int(erode_px), int(dilate_px)) + 1
    h, w = m.shape
    y0, y1 = max(0, int(rows[0]) - pad), min(h, int(rows[-1]) + 1 + pad)
    x0, x1 = max(0, int(cols[0]) - pad), min(w, int(cols[-1]) + 1 + pad)
    mc = m[y0:y1, x0:x1]
    eroded, dilated = mc, mc
    if erode_px:
        # Distance of each M pixel to the nearest non-M pixel (the image border is not one).
        inside = cv2.distanceTransform(mc.astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        eroded = inside > erode_px
    if dilate_px:
        outside = cv2.distanceTransform((~mc).astype(np.uint8), cv2.DIST_L2,
                                        cv2.DIST_MASK_PRECISE)
        dilated = outside <= dilate_px
    sub = out[y0:y1, x0:x1]
    sub[dilated] = PROB_BG
    sub[mc] = PROB_FG
    sub[eroded] = FG
    out[r] = FG
    return out


def person_height_px(model_mask: np.ndarray) -> int:
    """Vertical extent of a mask in pixels (rows from the top-most to the bottom-most, inclusive).

    Args:
        model_mask: Bool ``(H, W)``.

    Returns:
        The height, ``0`` for an empty mask.

    Raises:
        ShapeError: If the mask is not 2D.
    """
    rows = np.flatnonzero(_check_mask(model_mask, "model_mask").any(axis=1))
    return int(rows[-1] - rows[0] + 1) if rows.size else 0


def radii_for(model_mask: np.ndarray, config: SilhouetteConfig) -> tuple[int, int, int]:
    """Pixel radii from the config's fractions of the person's height in pixels.

    The height is :func:`person_height_px` of ``M``; each radius is
    ``round(fraction * height)``, at least 1 px (also for an empty ``M``).

    Args:
        model_mask: ``M``, bool ``(H, W)``.
        config: ``bone_radius``, ``erode`` and ``dilate`` fractions.

    Returns:
        ``(bone_px, erode_px, dilate_px)``.

    Raises:
        ShapeError: If the mask is not 2D.
    """
    h = person_height_px(model_mask)

    def px(fraction: float) -> int:
        return max(1, int(round(fraction * h)))

    return px(config.bone_radius), px(config.erode), px(config.dilate)


def has_foreground(trimap: np.ndarray) -> bool:
    """Whether a trimap has any ``FG`` or ``PROB_FG`` pixel (GrabCut needs some).

    Args:
        trimap: ``uint8 (H, W)`` trimap.

    Returns:
        ``True`` if there is foreground to segment.

    Raises:
        ShapeError: If ``trimap`` is not a valid trimap.
    """
    t = check_trimap(trimap)
    return bool(((t == FG) | (t == PROB_FG)).any())


def crop_box(trimap: np.ndarray, margin_px: int) -> Box:
    """Bounding box of the non-``BG`` pixels grown by a margin, clamped to the image.

    Args:
        trimap: ``uint8 (H, W)`` trimap.
        margin_px: Pixels added on every side (``>= 0``).

    Returns:
        ``(x0, y0, x1, y1)``, half-open (``trimap[y0:y1, x0:x1]``); ``(0, 0, 0, 0)``
        when the trimap is all ``BG``.

    Raises:
        ShapeError: If ``trimap`` is invalid or ``margin_px`` is negative.
    """
    t = check_trimap(trimap)
    if margin_px < 0:
        raise ShapeError(f"margin_px must be >= 0, got {margin_px}")
    fg = t != BG
    rows = np.flatnonzero(fg.any(axis=1))
    if rows.size == 0:
        return (0, 0, 0, 0)
    cols = np.flatnonzero(fg.any(axis=0))
    h, w = t.shape
    return (
        max(0, int(cols[0]) - margin_px),
        max(0, int(rows[0]) - margin_px),
        min(w, int(cols[-1]) + 1 + margin_px),
        min(h, int(rows[-1]) + 1 + margin_px),
    )
