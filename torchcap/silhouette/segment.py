"""torchcap's own GrabCut on a trimap, with MonoPerfCap's motion cue.

:func:`segment_frame` segments the person in one frame, inside the trimap's
crop box (:func:`~torchcap.silhouette.trimap.crop_box`); everything outside the
crop is background. It follows GrabCut (Rother et al. 2004) with:

* **Colour models.** A foreground and a background Gaussian mixture
  (``config.gmm_components`` components each, full covariances with a small
  ridge) over the pixel colours, initialised by k-means (:func:`cv2.kmeans`,
  seeded) on ``T_f ∪ T_uf`` (foreground) and ``T_b ∪ T_ub`` (background) of the
  crop, then refitted before every cut from the current labelling, each pixel
  assigned to its most likely component.
* **Unary.** ``-log p(colour | GMM)`` for the uncertain regions ``T_uf`` and
  ``T_ub``; hard constraints for ``T_f`` (foreground) and ``T_b`` (background).
  Optionally a person-probability term ``-w·log(p)`` / ``-w·log(1 - p)``
  with ``w = config.person_prob_weight``.
* **Pairwise.** GrabCut's contrast-sensitive 8-neighbour Potts weights
  ``gamma·exp(-beta·|c_p - c_q|²)/dist`` (:func:`pairwise_weights`) with
  ``gamma = config.smoothness`` plus the **motion cue**: given the previous
  frame, neighbours whose temporal colour gradients (:func:`temporal_gradient`)
  are both below ``config.motion_threshold`` get ``config.motion_weight`` more,
  so static regions keep one label (the static background stays background
  where its colour resembles the person's).
* **Min-cut** with PyMaxflow over the uncertain pixels only (hard-constrained
  neighbours become terminal costs, :func:`_band_graph`), ``config.iterations``
  rounds of (refit the mixtures, cut) on one graph whose search trees are
  reused (:class:`_BandCut`), then :func:`~torchcap.silhouette.grabcut.postprocess`.

``colour_labels`` replaces the colour models' estimation by known labels: both
mixtures are fitted once on them and kept fixed, so the cut is GrabCut's energy
with the best colour models it could learn. It is an evaluation device
(``tools/bench_segment.py`` fits them on ground-truth masks to bound what the
colour term can reach), not a segmentation mode.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import cv2
import maxflow
import numpy as np

from torchcap.config import SilhouetteConfig
from torchcap.errors import ConfigError, ShapeError
from torchcap.silhouette.grabcut import DEFAULT_MARGIN_PX, MIN_SAMPLES, postprocess
from torchcap.silhouette.trimap import BG, FG, PROB_BG, PROB_FG, check_trimap, crop_box
from torchcap.timing import LapClock

NEIGHBOUR_OFFSETS: tuple[tuple[int, int], ...] = ((0, 1), (1, 0), (1, 1), (1, -1))
"""``(dy, dx)`` of the four edge directions of an 8-neighbourhood (each edge once)."""

COV_RIDGE = 0.01
"""Added to the diagonal of every GMM covariance (colour units², 0-255 scale)."""

MAX_GMM_SAMPLES = 4000
"""Colour samples per side the mixtures are fitted to (a random subset of larger regions)."""

PROB_EPS = 1e-4
"""Person probabilities are clipped to ``[PROB_EPS, 1 - PROB_EPS]`` before the log."""

FINE_BAND = 1.5
"""A crop segmented at reduced size is cut again at full size within this many reduced
pixels of its upsampled outline (``max_crop_px``; at least 1 full-size pixel; 0: no second
cut, the upsampled labelling is kept)."""


def _check_image(image: np.ndarray, name: str) -> np.ndarray:
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise ShapeError(f"{name} must be a uint8 (H, W, 3) array, got {img.dtype} {img.shape}")
    return img


def temporal_gradient(image_bgr: np.ndarray, prev_image: np.ndarray) -> np.ndarray:
    """Per-pixel temporal colour gradient ``g = max_c |I_t - I_{t-1}|`` (0-255 scale).

    Args:
        image_bgr: ``uint8 (H, W, 3)`` current frame.
        prev_image: ``uint8 (H, W, 3)`` previous frame.

    Returns:
        ``float64 (H, W)``.

    Raises:
        ShapeError: If an image has a wrong shape or dtype, or they differ in size.
    """
    img = _check_image(image_bgr, "image_bgr")
    prev = _check_image(prev_image, "prev_image")
    if prev.shape != img.shape:
        raise ShapeError(f"prev_image {prev.shape} and image {img.shape} must have the same shape")
    d = cv2.absdiff(img, prev)
    return np.maximum(np.maximum(d[..., 0], d[..., 1]), d[..., 2]).astype(np.float64)


def _shifted_pairs(a: np.ndarray, dy: int, dx: int) -> tuple[tuple[slice, slice], np.ndarray]:
    """Slice of the pixels ``p`` whose neighbour ``p + (dy, dx)`` exists, and those neighbours."""
    h, w = a.shape[:2]
    ys = slice(0, h - dy)
    xs = slice(max(0, -dx), w - max(0, dx))
    q = a[dy:h, max(0, dx) : w - max(0, -dx)]
    return (ys, xs), q


def _edge_weights(
    planes: np.ndarray,
    smoothness: float,
    static: np.ndarray | None,
    motion_weight: float,
    dtype: type[np.floating[Any]],
) -> list[np.ndarray]:
    """The pairwise weights of :func:`pairwise_weights`, one array per direction.

    Args:
        planes: ``(3, H, W)`` image, one colour channel per plane (integer values).
        smoothness: GrabCut's ``gamma``.
        static: Bool ``(H, W)``, pixels whose temporal gradient is below the
            threshold, or ``None`` for no motion term.
        motion_weight: Weight added between two static neighbours.
        dtype: ``np.float32`` or ``np.float64``, the precision of the weights.

    Returns:
        For each ``(dy, dx)`` of :data:`NEIGHBOUR_OFFSETS`, the weights of the
        edges from the pixels ``sl`` of :func:`_shifted_pairs` to their
        neighbours, shape of ``planes[0][sl]``.
    """
    sqs = []
    total = 0.0
    for dy, dx in NEIGHBOUR_OFFSETS:
        sl, q = _shifted_pairs(planes[0], dy, dx)
        sq = np.subtract(planes[0][sl], q, dtype=dtype)
        sq *= sq
        d = np.empty_like(sq)
        for c in (1, 2):
            sl, q = _shifted_pairs(planes[c], dy, dx)
            np.subtract(planes[c][sl], q, out=d)
            d *= d
            sq += d  # exact: integers below 2**24
        sqs.append(sq)
        total += float(sq.sum(dtype=np.float64))  # exact
    n_pairs = sum(sq.size for sq in sqs)
    mean_sq = total / n_pairs if n_pairs else 0.0
    beta = 1.0 / (2.0 * mean_sq) if mean_sq > 0 else 0.0
    for (dy, dx), wk in zip(NEIGHBOUR_OFFSETS, sqs, strict=True):  # in place: sq -> weight
        wk *= dtype(-beta)
        np.exp(wk, out=wk)
        wk *= dtype(smoothness / float(np.hypot(dy, dx)))
        if static is not None and motion_weight > 0:
            sl, q_static = _shifted_pairs(static, dy, dx)
            np.add(wk, dtype(motion_weight), out=wk, where=static[sl] & q_static)
    return sqs


def pairwise_weights(
    image_bgr: np.ndarray,
    smoothness: float,
    *,
    gradient: np.ndarray | None = None,
    motion_weight: float = 0.0,
    motion_threshold: float = 8.0,
) -> np.ndarray:
    """Pairwise (Potts) weights of the 8-neighbourhood, with the optional motion cue.

    For each direction ``(dy, dx)`` of :data:`NEIGHBOUR_OFFSETS` and pixel ``p``,
    the weight of the edge ``p — q`` with ``q = p + (dy, dx)`` is
    ``smoothness·exp(-beta·|c_p - c_q|²)/|(dy, dx)|`` with
    ``beta = 1/(2·mean |c_p - c_q|²)`` over all neighbour pairs of the image,
    plus ``motion_weight`` when ``gradient`` is given and both ``gradient[p]``
    and ``gradient[q]`` are below ``motion_threshold``. Edges leaving the image
    have weight 0.

    Args:
        image_bgr: ``uint8 (H, W, 3)`` image (or crop).
        smoothness: GrabCut's ``gamma`` (``>= 0``).
        gradient: ``(H, W)`` temporal gradient (:func:`temporal_gradient`), or
            ``None`` for no motion term.
        motion_weight: Weight added between two static neighbours (``>= 0``).
        motion_threshold: Gradient below which a pixel is static (0-255 scale).

    Returns:
        ``float64 (4, H, W)``: entry ``[k, y, x]`` is the weight of the edge from
        ``(y, x)`` to ``(y, x) + NEIGHBOUR_OFFSETS[k]``.

    Raises:
        ShapeError: If the image or gradient has a wrong shape.
        ConfigError: If ``smoothness`` or ``motion_weight`` is negative.
    """
    img = _check_image(image_bgr, "image_bgr")
    if smoothness < 0 or motion_weight < 0:
        raise ConfigError(
            f"smoothness and motion_weight must be >= 0, got {smoothness}, {motion_weight}"
        )
    h, w = img.shape[:2]
    static = None
    if gradient is not None:
        g = np.asarray(gradient)
        if g.shape != (h, w):
            raise ShapeError(f"gradient {g.shape} must have the image's (H, W) {(h, w)}")
        static = g < motion_threshold
    planes = img.transpose(2, 0, 1).astype(np.float64)
    out = np.zeros((len(NEIGHBOUR_OFFSETS), h, w))
    weights = _edge_weights(planes, smoothness, static, motion_weight, np.float64)
    for k, ((dy, dx), wk) in enumerate(zip(NEIGHBOUR_OFFSETS, weights, strict=True)):
        sl, _ = _shifted_pairs(out[k], dy, dx)
        out[k][sl] = wk
    return out


class _GMM:
    """Gaussian mixture over colours: weights ``(K,)``, means ``(K, 3)``, covariances ``(K, 3, 3)``.

    Fitted from hard component assignments, as GrabCut does.
    """

    def __init__(self, x: np.ndarray, labels: np.ndarray, k: int) -> None:
        self.fit(x, labels, k)

    def fit(self, x: np.ndarray, labels: np.ndarray, k: int) -> None:
        """Refit from samples ``x (N, 3)`` and their component ``labels (N,)``; drops empty ones."""
        counts = np.bincount(labels, minlength=k)
        used = np.flatnonzero(counts > 0)
        means = np.empty((used.size, 3))
        cov = np.empty((used.size, 3, 3))
        for j, c in enumerate(used):  # over the K components, not pixels
            xk = x[labels == c].astype(np.float64)
            means[j] = xk.mean(axis=0)
            xc = xk - means[j]
            cov[j] = np.einsum("ni,nj->ij", xc, xc) / xk.shape[0] + COV_RIDGE * np.eye(3)
        counts = counts[used].astype(np.float64)
        self.weights = counts / counts.sum()
        self.means = means
        # Mahalanobis distances: with inv(Sigma_k) = L_k L_k^T (L_k lower triangular),
        # |(x - mu_k) L_k|^2 = |x L_k - mu_k L_k|^2, in float32 (colours are 0-255).
        chol = np.linalg.cholesky(np.linalg.inv(cov))  # (K, 3, 3), lower
        self.chol = chol.astype(np.float32)
        self.offset = np.einsum("ki,kij->kj", means, chol).astype(np.float32)  # (K, 3)
        log_norm = -0.5 * (np.linalg.slogdet(cov)[1] + 3.0 * np.log(2.0 * np.pi))
        self.const = (np.log(self.weights) + log_norm).astype(np.float32)

    def component_log_likelihood(self, xt: np.ndarray) -> np.ndarray:
        """``log(w_k · N(x; mu_k, Sigma_k))`` of every component and sample, ``(K, N)`` float32.

        Args:
            xt: ``float32 (3, N)`` samples, one colour channel per row (C-contiguous).
        """
        # Elementwise products on contiguous rows, not matmul: (N, 3) products are too thin
        # for BLAS, whose threads slow them down tenfold when they compete with torch's
        # OpenMP threads. Row j of x·L_k only involves channels i >= j (L_k is lower).
        n = xt.shape[1]
        out = np.empty((self.const.size, n), dtype=np.float32)
        y = np.empty(n, dtype=np.float32)
        tmp = np.empty(n, dtype=np.float32)
        for k in range(self.const.size):
            chol, off, acc = self.chol[k], self.offset[k], out[k]
            for j in range(3):
                np.multiply(xt[j], chol[j, j], out=y)
                for i in range(j + 1, 3):
                    np.multiply(xt[i], chol[i, j], out=tmp)
                    y += tmp
                y -= off[j]
                if j == 0:
                    np.multiply(y, y, out=acc)
                else:
                    y *= y
                    acc += y
            acc *= np.float32(-0.5)
            acc += self.const[k]
        return out

    def log_likelihood(self, xt: np.ndarray) -> np.ndarray:
        """``log p(x)`` of the mixture, ``(N,)`` float64 (``xt`` ``float32 (3, N)``)."""
        c = self.component_log_likelihood(xt)
        m = c.max(axis=0)
        c -= m
        np.exp(c, out=c)
        e = c.sum(axis=0)
        np.log(e, out=e)
        e += m
        return e.astype(np.float64)

    def assign(self, xt: np.ndarray) -> np.ndarray:
        """Most likely component of each sample, ``(N,)`` (``xt`` ``float32 (3, N)``)."""
        return np.asarray(self.component_log_likelihood(xt).argmax(axis=0))


def _kmeans_gmm(xt: np.ndarray, k: int) -> _GMM:
    """Mixture initialised by k-means on the samples ``xt`` (``float32 (3, N)``)."""
    k = max(1, min(k, xt.shape[1]))
    criteria = (cv2.TERM_CRITERIA_MAX_ITER | cv2.TERM_CRITERIA_EPS, 10, 0.0)
    x = np.ascontiguousarray(xt.T)
    _, labels, _ = cv2.kmeans(x, k, None, criteria, 1, cv2.KMEANS_PP_CENTERS)
    return _GMM(x, np.asarray(labels).ravel().astype(np.int64), k)


def _sample(xt: np.ndarray, where: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """At most :data:`MAX_GMM_SAMPLES` columns of ``xt[:, where]``, drawn without replacement.

    Args:
        xt: ``(3, N)`` colours, one channel per row.
        where: Bool ``(N,)``, the candidate samples.
        rng: Random generator the subset is drawn from.

    Returns:
        ``(3, M)``, C-contiguous.
    """
    idx = np.flatnonzero(where)
    if idx.size > MAX_GMM_SAMPLES:
        idx = idx[rng.choice(idx.size, MAX_GMM_SAMPLES, replace=False)]
    return np.ascontiguousarray(xt[:, idx])


def _check_config(config: SilhouetteConfig) -> None:
    if config.gmm_components < 1 or config.iterations < 1:
        raise ConfigError(
            "silhouette gmm_components and iterations must be >= 1, got "
            f"{config.gmm_components}, {config.iterations}"
        )
    if config.max_crop_px < 0 or int(config.max_crop_px) != config.max_crop_px:
        raise ConfigError(f"silhouette max_crop_px must be an integer >= 0, got "
                          f"{config.max_crop_px}")
    for name in ("smoothness", "motion_weight", "motion_threshold", "person_prob_weight"):
        value = float(getattr(config, name))
        if not np.isfinite(value) or value < 0:
            raise ConfigError(f"silhouette {name} must be finite and >= 0, got {value}")


def segment_frame(
    image_bgr: np.ndarray,
    trimap: np.ndarray,
    *,
    prev_image: np.ndarray | None = None,
    prob: np.ndarray | None = None,
    config: SilhouetteConfig = SilhouetteConfig(),  # noqa: B008 (frozen dataclass)
    seed: int = 0,
    margin_px: int = DEFAULT_MARGIN_PX,
    timings: dict[str, float] | None = None,
    colour_labels: np.ndarray | None = None,
) -> np.ndarray:
    """Segment the person with torchcap's GrabCut and the motion cue (module doc).

    Without ``FG``/``PROB_FG`` pixels the result is all ``False``. When the crop
    has fewer than :data:`~torchcap.silhouette.grabcut.MIN_SAMPLES` foreground
    or background pixels, the colour models cannot be fitted and the trimap's
    foreground (``FG`` or ``PROB_FG``) is used as the segmentation.

    Args:
        image_bgr: ``uint8 (H, W, 3)`` frame, BGR.
        trimap: ``uint8 (H, W)`` trimap (:mod:`torchcap.silhouette.trimap`).
        prev_image: ``uint8 (H, W, 3)`` previous frame for the motion cue;
            ``None`` (first frame, single image): no motion term.
        prob: ``(H, W)`` person probability in ``[0, 1]`` for the unary
            (``config.person_prob_weight``); ignored when the weight is 0.
        config: GMM components, iterations, smoothness and motion parameters.
        seed: Seed of OpenCV's RNG for the k-means initialisation.
        margin_px: Margin of the crop box in pixels (``>= 0``).
        timings: When given, seconds spent are added to its keys ``"gmm"``
            (colour models and unaries), ``"graph"`` (pairwise weights, motion
            cue and graph construction), ``"maxflow"`` and ``"post"``
            (post-processing).
        colour_labels: Optional bool ``(H, W)`` labels (foreground where True) to
            fit both colour models on, once, over the crop; they are then kept
            fixed and one cut is made (module doc). For ceiling experiments with
            ground-truth masks.

    Returns:
        Foreground mask, bool ``(H, W)``, after
        :func:`~torchcap.silhouette.grabcut.postprocess`.

    Raises:
        ShapeError: If an input has a wrong shape, dtype or range, or sizes
            differ, or ``colour_labels`` marks fewer than
            :data:`~torchcap.silhouette.grabcut.MIN_SAMPLES` foreground or
            background pixels in the crop.
        ConfigError: If a config value is out of range.
    """
    img = _check_image(image_bgr, "image_bgr")
    t = check_trimap(trimap)
    if t.shape != img.shape[:2]:
        raise ShapeError(f"trimap {t.shape} and image {img.shape[:2]} must have the same (H, W)")
    _check_config(config)
    if prev_image is not None:
        prev = _check_image(prev_image, "prev_image")
        if prev.shape != img.shape:
            raise ShapeError(
                f"prev_image {prev.shape} and image {img.shape} must have the same shape"
            )
    use_prob = prob is not None and config.person_prob_weight > 0
    if prob is not None and np.shape(prob) != t.shape:
        raise ShapeError(f"prob {np.shape(prob)} and trimap {t.shape} must have the same (H, W)")
    labels = None
    if colour_labels is not None:
        labels = np.asarray(colour_labels)
        if labels.shape != t.shape or labels.dtype != np.bool_:
            raise ShapeError(f"colour_labels must be a bool mask of shape {t.shape}, got "
                             f"{labels.dtype} {labels.shape}")

    out = np.zeros(t.shape, dtype=bool)
    x0, y0, x1, y1 = crop_box(t, margin_px)
    if x1 <= x0:
        return out
    if labels is not None:
        labels = labels[y0:y1, x0:x1]
        n_lab = int(np.count_nonzero(labels))
        if n_lab < MIN_SAMPLES or labels.size - n_lab < MIN_SAMPLES:
            raise ShapeError(f"colour_labels marks {n_lab} foreground and "
                             f"{labels.size - n_lab} background pixels around the person; "
                             f"each needs at least {MIN_SAMPLES}")
    p_crop = None  # only the crop is read (and checked): full frames need not be converted
    if prob is not None:
        p_crop = np.asarray(np.asarray(prob)[y0:y1, x0:x1], dtype=np.float64)
        if not np.isfinite(p_crop).all() or p_crop.min() < 0 or p_crop.max() > 1:
            raise ShapeError("prob must hold finite person probabilities in [0, 1] around "
                             "the person")
    sub = t[y0:y1, x0:x1]
    fg0 = (sub == FG) | (sub == PROB_FG)
    n_fg = int(fg0.sum())
    if n_fg == 0:
        return out
    if n_fg < MIN_SAMPLES or fg0.size - n_fg < MIN_SAMPLES:
        out[y0:y1, x0:x1] = fg0
        return postprocess(out, t)

    if config.max_crop_px and y1 - y0 > config.max_crop_px:
        out[y0:y1, x0:x1] = _segment_reduced(img, t, prev_image, p_crop if use_prob else None,
                                             (x0, y0, x1, y1), config, seed, timings, labels)
        return out

    crop = np.ascontiguousarray(img[y0:y1, x0:x1])
    h, w = sub.shape
    xt = np.empty((3, h * w), dtype=np.float32)  # colours, one channel per row
    for c, plane in enumerate(cv2.split(crop)):
        xt[c] = plane.ravel()
    hard_fg = sub == FG
    uncertain = (sub == PROB_FG) | (sub == PROB_BG)
    unc = uncertain.ravel()

    clock = LapClock(timings)
    static = None
    if prev_image is not None and config.motion_weight > 0:
        grad = temporal_gradient(crop, np.ascontiguousarray(prev[y0:y1, x0:x1]))
        static = grad < config.motion_threshold
    n = int(unc.sum())
    prior_fg = np.zeros(n)
    prior_bg = np.zeros(n)
    if use_prob and p_crop is not None:
        p = np.clip(p_crop[uncertain], PROB_EPS, 1.0 - PROB_EPS)
        prior_fg = -config.person_prob_weight * np.log(p)
        prior_bg = -config.person_prob_weight * np.log(1.0 - p)

    weights = _edge_weights(
        xt.reshape(3, h, w), config.smoothness, static, config.motion_weight, np.float32
    )
    ei, ej, ew, extra_bg, extra_fg = _band_graph(weights, hard_fg, sub == BG)
    graph = _BandCut(n, ei, ej, ew)
    clock.lap("graph")

    k = int(config.gmm_components)
    cv2.setRNGSeed(int(seed))
    rng = np.random.default_rng(seed)
    fg = fg0.ravel() if labels is None else labels.ravel()
    fg_gmm = _kmeans_gmm(_sample(xt, fg, rng), k)
    bg_gmm = _kmeans_gmm(_sample(xt, ~fg, rng), k)
    xu = np.ascontiguousarray(xt[:, unc])
    hard_fg_flat = hard_fg.ravel()
    # Known colour models stay fixed, so a second cut would repeat the first.
    for _ in range(int(config.iterations) if labels is None else 1):
        n_fg = int(np.count_nonzero(fg))
        if labels is None and 1 <= n_fg < fg.size:
            xf, xb = _sample(xt, fg, rng), _sample(xt, ~fg, rng)
            fg_gmm.fit(xf.T, fg_gmm.assign(xf), fg_gmm.weights.size)
            bg_gmm.fit(xb.T, bg_gmm.assign(xb), bg_gmm.weights.size)
        d_fg = prior_fg - fg_gmm.log_likelihood(xu) + extra_fg
        d_bg = prior_bg - bg_gmm.log_likelihood(xu) + extra_bg
        clock.lap("gmm")
        fg = hard_fg_flat.copy()
        fg[unc] = graph.cut(d_fg, d_bg)
        clock.lap("maxflow")

    # Everything outside the crop is background, so post-processing the crop alone gives the
    # full frame's result (see postprocess: the outside is one background region joined to
    # the image border, like the crop's 1-px padding).
    out[y0:y1, x0:x1] = postprocess(fg.reshape(h, w), sub)
    clock.lap("post")
    return out


def _segment_reduced(
    img: np.ndarray,
    t: np.ndarray,
    prev_image: np.ndarray | None,
    prob_crop: np.ndarray | None,
    box: tuple[int, int, int, int],
    config: SilhouetteConfig,
    seed: int,
    timings: dict[str, float] | None,
    labels_crop: np.ndarray | None = None,
) -> np.ndarray:
    """Segment the crop ``box`` at ``config.max_crop_px`` rows, return its mask at full size.

    ``prob_crop`` is the probability map of the crop only (float64), and
    ``labels_crop`` the crop's ``colour_labels`` (bool, nearest-neighbour resized).

    The crop's image, previous image and probabilities are resized with area
    averaging and its trimap with nearest neighbours; the reduced labelling is
    upsampled bilinearly (threshold 0.5) and the full-size trimap's hard labels are
    put back. Its outline is then cut again at full size: the uncertain pixels
    within :data:`FINE_BAND` reduced pixels of it stay uncertain, the others take
    the upsampled label, and one cut with colour models fitted on the upsampled
    labelling (or on ``labels_crop``) decides the band. The crop is post-processed
    at full size.
    """
    x0, y0, x1, y1 = box
    h, w = y1 - y0, x1 - x0
    scale = config.max_crop_px / h
    size = (max(1, round(w * scale)), max(1, round(h * scale)))

    def small(a: np.ndarray, nearest: bool = False, cropped: bool = False) -> np.ndarray:
        interp = cv2.INTER_NEAREST if nearest else cv2.INTER_AREA
        part = a if cropped else a[y0:y1, x0:x1]
        return cv2.resize(np.ascontiguousarray(part), size, interpolation=interp)

    sub = t[y0:y1, x0:x1]
    reduced = segment_frame(
        small(img), small(t, nearest=True),
        prev_image=None if prev_image is None else small(prev_image),
        prob=None if prob_crop is None else np.clip(small(prob_crop, cropped=True), 0.0, 1.0),
        config=replace(config, max_crop_px=0), seed=seed, margin_px=0, timings=timings,
        colour_labels=None if labels_crop is None
        else small(labels_crop.astype(np.uint8), nearest=True, cropped=True) > 0)
    clock = LapClock(timings)
    up = cv2.resize(reduced.astype(np.float32), (w, h), interpolation=cv2.INTER_LINEAR) > 0.5
    up = (up | (sub == FG)) & (sub != BG)
    # the outline again at full size, in a band about the upsampled one
    r = max(1, math.ceil(FINE_BAND / scale))
    disk = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    u8 = up.astype(np.uint8)
    band = (cv2.dilate(u8, disk) > 0) & ~(cv2.erode(u8, disk, borderValue=1) > 0)
    uncertain = (sub == PROB_FG) | (sub == PROB_BG)
    fine_t = sub.copy()
    fine_t[uncertain & ~band & up] = FG
    fine_t[uncertain & ~band & ~up] = BG
    clock.lap("post")
    labels = labels_crop if labels_crop is not None else up
    bx0, by0, bx1, by1 = crop_box(fine_t, 0)  # where segment_frame fits the colour models
    n_lab = int(np.count_nonzero(labels[by0:by1, bx0:bx1]))
    if FINE_BAND > 0 and bool((uncertain & band).any()) and MIN_SAMPLES <= n_lab <= (
            (by1 - by0) * (bx1 - bx0) - MIN_SAMPLES):
        up = segment_frame(
            np.ascontiguousarray(img[y0:y1, x0:x1]), fine_t,
            prev_image=None if prev_image is None
            else np.ascontiguousarray(prev_image[y0:y1, x0:x1]),
            prob=prob_crop, config=replace(config, max_crop_px=0), seed=seed, margin_px=0,
            timings=timings, colour_labels=labels)
        clock = LapClock(timings)
    out = postprocess((up | (sub == FG)) & (sub != BG), sub)
    clock.lap("post")
    return out


def _band_graph(
    weights: list[np.ndarray], hard_fg: np.ndarray, hard_bg: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The min-cut graph restricted to the uncertain pixels.

    Hard-constrained pixels are not nodes: an edge from an uncertain pixel ``p``
    to a hard foreground pixel becomes part of ``p``'s cost of being background
    (and to a hard background pixel, of being foreground), which leaves the
    minimum cut of the full grid unchanged.

    Args:
        weights: The pairwise weights per direction (:func:`_edge_weights`).
        hard_fg: Bool ``(H, W)``, pixels fixed to foreground.
        hard_bg: Bool ``(H, W)``, pixels fixed to background.

    Returns:
        ``(i, j, w, extra_bg, extra_fg)``: the node pairs ``i, j (E,)`` and
        weights ``w (E,)`` of the edges between uncertain pixels (node ids in
        row-major order of the uncertain pixels), and per node ``(n,)`` the
        extra costs ``extra_bg`` and ``extra_fg`` of labelling it background and
        foreground.
    """
    h, w = hard_fg.shape
    band = ~(hard_fg | hard_bg)
    index = np.full((h, w), -1, dtype=np.int32)
    n = int(band.sum())
    index[band] = np.arange(n, dtype=np.int32)
    ii: list[np.ndarray] = []
    jj: list[np.ndarray] = []
    ww: list[np.ndarray] = []
    bg_at: list[np.ndarray] = []  # node ids, and the weights added to their background cost
    bg_w: list[np.ndarray] = []
    fg_at: list[np.ndarray] = []  # node ids, and the weights added to their foreground cost
    fg_w: list[np.ndarray] = []
    for (dy, dx), wk in zip(NEIGHBOUR_OFFSETS, weights, strict=True):
        sl, q_index = _shifted_pairs(index, dy, dx)
        p_index = index[sl]
        pb, qb = p_index >= 0, q_index >= 0
        if not (pb.any() or qb.any()):
            continue
        _, q_fg = _shifted_pairs(hard_fg, dy, dx)
        _, q_bg = _shifted_pairs(hard_bg, dy, dx)
        p_fg, p_bg = hard_fg[sl], hard_bg[sl]
        both = pb & qb & (wk > 0)
        ii.append(p_index[both])
        jj.append(q_index[both])
        ww.append(wk[both])
        # One end uncertain, the other fixed: a unary cost of disagreeing with it.
        for at, costs, sel in (
            (bg_at, bg_w, pb & q_fg),
            (fg_at, fg_w, pb & q_bg),
        ):
            at.append(p_index[sel])
            costs.append(wk[sel])
        for at, costs, sel in (
            (bg_at, bg_w, qb & p_fg),
            (fg_at, fg_w, qb & p_bg),
        ):
            at.append(q_index[sel])
            costs.append(wk[sel])

    def gather(parts: list[np.ndarray], dtype: type) -> np.ndarray:
        return np.concatenate(parts) if parts else np.zeros(0, dtype=dtype)

    def total_at(at: list[np.ndarray], cost: list[np.ndarray]) -> np.ndarray:
        return np.bincount(gather(at, np.int32), weights=gather(cost, np.float32), minlength=n)

    return (
        gather(ii, np.int32),
        gather(jj, np.int32),
        gather(ww, np.float32),
        total_at(bg_at, bg_w),
        total_at(fg_at, fg_w),
    )


class _BandCut:
    """Min-cut over a fixed graph whose terminal costs change between GrabCut iterations.

    The graph (nodes and pairwise edges) is built once; every later cut only
    adds the change of each node's terminal costs and reuses the search trees
    and the flow of the previous cut (Kohli and Torr, ICCV 2005), which is
    exact and several times faster than cutting a new graph.

    Args:
        n: Number of nodes.
        i, j: Node pairs of the (undirected) edges, ``(E,)`` each.
        w: Edge weights ``(E,)``.
    """

    def __init__(self, n: int, i: np.ndarray, j: np.ndarray, w: np.ndarray) -> None:
        self.graph = maxflow.Graph[float](n, i.size)
        self.nodes = self.graph.add_nodes(n)  # 0 .. n - 1: the graph is new
        self.graph.add_edges(i, j, w, w)
        self.margin: np.ndarray | None = None

    def cut(self, cost_fg: np.ndarray, cost_bg: np.ndarray) -> np.ndarray:
        """Labelling minimising the energy, ``True`` = foreground, ``(n,)``.

        Args:
            cost_fg: ``(n,)`` cost of labelling each node foreground.
            cost_bg: ``(n,)`` cost of labelling each node background.
        """
        # Only the difference of a node's two terminal costs matters for the cut. Source =
        # foreground: a node that ends on the sink (background) side cuts its source edge.
        margin = cost_bg - cost_fg
        reuse = self.margin is not None
        delta = margin if self.margin is None else margin - self.margin
        self.margin = margin
        self.graph.add_grid_tedges(self.nodes, np.maximum(delta, 0.0), np.maximum(-delta, 0.0))
        if reuse:
            self.graph.mark_grid_nodes(self.nodes)
        self.graph.maxflow(reuse_trees=reuse)
        return ~np.asarray(self.graph.get_grid_segments(self.nodes), dtype=bool)
