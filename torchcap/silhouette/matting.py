"""Closed-form matting over a trimap's uncertain band (optional silhouette refinement).

GrabCut labels every uncertain pixel from global colour models, so its outline
wanders by a few pixels wherever the person's and the background's colours
overlap. Closed-form matting (Levin, Lischinski and Weiss, PAMI 2008) instead
assumes that in every small window the alpha matte is an affine function of the
colour, which ties each pixel to its neighbours along colour edges. The matte
minimises

``alpha^T L alpha + sum_u w (alpha_u - prior_u)^2``

with ``alpha`` fixed at the trimap's hard labels (1 on ``T_f``, 0 on ``T_b``)
and free on the uncertain pixels ``u``. ``L`` is the matting Laplacian of
:func:`matting_laplacian` (3x3 windows, colours in ``[0, 1]``); ``prior`` is a
weak per-pixel cue (the detector's person probability, or the GrabCut labels)
that settles pixels the colours leave undetermined. The silhouette is
``alpha > 0.5``. Only the equations of the uncertain pixels are built, from the
windows that touch them, and solved by conjugate gradients (Jacobi
preconditioner, started from the prior): the system is symmetric positive
definite, and the labels ``alpha > 0.5`` settle long before the matte does
(on a DAVIS frame with 78k uncertain pixels, 100 iterations left 8e-5 of the
labels different from a direct solve's, 200 none).

This is ``SilhouetteConfig.matting_weight`` (``w``; 0 turns it off) of
:func:`~torchcap.silhouette.segment.segment_frame`.
"""

from __future__ import annotations

import cv2
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as sla

from torchcap.errors import ConfigError, ShapeError

WINDOW = 3
"""Side of the square windows of the colour-line model."""

CG_ITERATIONS = 200
"""Conjugate-gradient iterations of :func:`refine_alpha` (at most)."""

CG_RTOL = 1e-6
"""Relative residual at which :func:`refine_alpha` stops earlier."""

_OFFSETS = tuple((dy, dx) for dy in (-1, 0, 1) for dx in (-1, 0, 1))


def _check_image(image: np.ndarray) -> np.ndarray:
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] != 3 or not np.issubdtype(img.dtype, np.floating):
        raise ShapeError(f"image must be a float (H, W, 3) array with colours in [0, 1], got "
                         f"{img.dtype} {img.shape}")
    if not np.isfinite(img).all():
        raise ShapeError("image must be finite")
    return img.astype(np.float64, copy=False)


def _check_eps(eps: float) -> None:
    if isinstance(eps, bool) or not isinstance(eps, (int, float)) or not eps > 0 \
            or not np.isfinite(eps):
        raise ConfigError(f"matting eps must be a positive number, got {eps!r}")


def _window_entries(img: np.ndarray, centres: np.ndarray, eps: float
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Laplacian entries ``(rows, cols, values)`` of the windows centred at ``centres``.

    ``centres`` are flat indices of pixels at least one pixel inside the image.
    Each window ``k`` adds ``delta_ij - (1 + (I_i - mu_k)^T (Sigma_k + eps/9 I)^-1
    (I_j - mu_k)) / 9`` for every pair ``i, j`` of its nine pixels.
    """
    h, w, _ = img.shape
    n = WINDOW * WINDOW
    cy, cx = np.divmod(centres, w)
    win = np.stack([(cy + dy) * w + (cx + dx) for dy, dx in _OFFSETS], axis=1)  # (K, 9)
    colours = img.reshape(-1, 3)[win]  # (K, 9, 3)
    centred = colours - colours.mean(axis=1, keepdims=True)
    cov = np.einsum("kni,knj->kij", centred, centred) / n + (eps / n) * np.eye(3)
    g = (1.0 + np.einsum("kni,kij,kmj->knm", centred, np.linalg.inv(cov), centred)) / n
    values = (np.eye(n)[None] - g).ravel()
    rows = np.repeat(win, n, axis=1).ravel()
    cols = np.tile(win, (1, n)).ravel()
    return rows, cols, values


def matting_laplacian(image: np.ndarray, eps: float = 1e-5) -> sp.csr_matrix:
    """The matting Laplacian ``L`` of an image, ``(H*W, H*W)``, pixels in row-major order.

    Windows are the 3x3 neighbourhoods of the pixels at least one pixel inside
    the border. ``L`` is symmetric positive semi-definite, and every matte that
    is an affine function of the colour (a constant, for one) is in its null
    space.

    Args:
        image: ``(H, W, 3)`` float colours in ``[0, 1]``, ``H, W >= 3``.
        eps: Regulariser of the window covariances (larger: smoother mattes).

    Returns:
        ``L`` as a CSR matrix.

    Raises:
        ShapeError: If the image is not a finite float ``(H, W, 3)`` array of at
            least 3x3 pixels.
        ConfigError: If ``eps`` is not positive.
    """
    img = _check_image(image)
    _check_eps(eps)
    h, w, _ = img.shape
    if h < WINDOW or w < WINDOW:
        raise ShapeError(f"image must be at least {WINDOW}x{WINDOW} pixels, got {w}x{h}")
    yy, xx = np.mgrid[1:h - 1, 1:w - 1]
    rows, cols, values = _window_entries(img, (yy * w + xx).ravel(), eps)
    return sp.csr_matrix((values, (rows, cols)), shape=(h * w, h * w))


def refine_alpha(
    image: np.ndarray,
    unknown: np.ndarray,
    alpha: np.ndarray,
    prior: np.ndarray,
    weight: float,
    eps: float = 1e-5,
) -> np.ndarray:
    """The closed-form matte over the ``unknown`` pixels (module doc).

    Args:
        image: ``(H, W, 3)`` float colours in ``[0, 1]``.
        unknown: Bool ``(H, W)``: the pixels to solve for; the one-pixel image
            border is kept at ``alpha``.
        alpha: ``(H, W)`` matte of the other pixels (1 foreground, 0 background).
        prior: ``(H, W)`` values in ``[0, 1]`` the unknown pixels are pulled towards.
        weight: Weight ``w > 0`` of the prior (per pixel, against the Laplacian).
        eps: Regulariser of the window covariances.

    Returns:
        ``(H, W)`` float64 matte: ``alpha`` outside ``unknown``, the solution inside.

    Raises:
        ShapeError: If the arrays' shapes differ or a value is out of range.
        ConfigError: If ``weight`` or ``eps`` is not positive.
    """
    img = _check_image(image)
    _check_eps(eps)
    if isinstance(weight, bool) or not isinstance(weight, (int, float)) or not weight > 0 \
            or not np.isfinite(weight):
        raise ConfigError(f"matting weight must be a positive number, got {weight!r}")
    h, w, _ = img.shape
    unk = np.asarray(unknown)
    a0 = np.asarray(alpha, dtype=np.float64)
    pr = np.asarray(prior, dtype=np.float64)
    for name, arr in (("unknown", unk), ("alpha", a0), ("prior", pr)):
        if arr.shape != (h, w):
            raise ShapeError(f"{name} must have the image's shape {(h, w)}, got {arr.shape}")
    if unk.dtype != np.bool_:
        raise ShapeError(f"unknown must be a bool mask, got {unk.dtype}")
    for name, arr in (("alpha", a0), ("prior", pr)):
        if not np.isfinite(arr).all() or arr.min(initial=0.0) < 0 or arr.max(initial=0.0) > 1:
            raise ShapeError(f"{name} must hold finite values in [0, 1]")
    unk = unk.copy()
    unk[0, :] = unk[-1, :] = False
    unk[:, 0] = unk[:, -1] = False
    out = a0.copy()
    u = np.flatnonzero(unk)
    if u.size == 0:
        return out
    # The equations of an unknown pixel involve every window that contains it: the
    # windows centred in its 3x3 neighbourhood.
    touch = cv2.dilate(unk.astype(np.uint8), np.ones((WINDOW, WINDOW), np.uint8)) > 0
    touch[0, :] = touch[-1, :] = False
    touch[:, 0] = touch[:, -1] = False
    rows, cols, values = _window_entries(img, np.flatnonzero(touch), eps)
    pos = np.full(h * w, -1, dtype=np.int64)
    pos[u] = np.arange(u.size)
    mine = pos[rows] >= 0
    r, c, v = pos[rows[mine]], cols[mine], values[mine]
    free = pos[c] >= 0
    lhs = sp.csr_matrix((v[free], (r[free], pos[c[free]])), shape=(u.size, u.size))
    lhs = lhs + sp.diags(np.full(u.size, float(weight)))
    flat = a0.ravel()
    rhs = float(weight) * pr.ravel()[u] - np.bincount(
        r[~free], weights=v[~free] * flat[c[~free]], minlength=u.size)
    diag = lhs.diagonal()
    x, _ = sla.cg(lhs, rhs, x0=pr.ravel()[u], rtol=CG_RTOL, maxiter=CG_ITERATIONS,
                  M=sp.diags(1.0 / diag))
    out.ravel()[u] = x
    return out
