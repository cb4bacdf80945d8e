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
  Optionally a weak person-probability term ``-w·log(p)`` / ``-w·log(1 - p)``
  with ``w = config.person_prob_weight``.
* **Pairwise.** GrabCut's contrast-sensitive 8-neighbour Potts weights
  ``gamma·exp(-beta·|c_p - c_q|²)/dist`` (:func:`pairwise_weights`) with
  ``gamma = config.smoothness`` plus the **motion cue**: given the previous
  frame, neighbours whose temporal colour gradients (:func:`temporal_gradient`)
  are both below ``config.motion_threshold`` get ``config.motion_weight`` more,
  so static regions keep one label (the static background stays background
  where its colour resembles the person's).
* **Min-cut** with PyMaxflow's grid graph, ``config.iterations`` rounds of
  (refit the mixtures, cut), then :func:`~torchcap.silhouette.grabcut.postprocess`.
"""

from __future__ import annotations

import time

import cv2
import maxflow
import numpy as np

from torchcap.config import SilhouetteConfig
from torchcap.errors import ConfigError, ShapeError
from torchcap.silhouette.grabcut import DEFAULT_MARGIN_PX, MIN_SAMPLES, postprocess
from torchcap.silhouette.trimap import BG, FG, PROB_BG, PROB_FG, check_trimap, crop_box

NEIGHBOUR_OFFSETS: tuple[tuple[int, int], ...] = ((0, 1), (1, 0), (1, 1), (1, -1))
"""``(dy, dx)`` of the four edge directions of an 8-neighbourhood (each edge once)."""

COV_RIDGE = 0.01
"""Added to the diagonal of every GMM covariance (colour units², 0-255 scale)."""

HARD = 1e9
"""Terminal capacity of the hard constraints (``T_f``, ``T_b``): never cut in practice."""

MAX_GMM_SAMPLES = 4000
"""Colour samples per side the mixtures are fitted to (a random subset of larger regions)."""

PROB_EPS = 1e-4
"""Person probabilities are clipped to ``[PROB_EPS, 1 - PROB_EPS]`` before the log."""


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
    diff = np.abs(img.astype(np.int16) - prev.astype(np.int16))
    return diff.max(axis=2).astype(np.float64)


def _shifted_pairs(a: np.ndarray, dy: int, dx: int) -> tuple[tuple[slice, slice], np.ndarray]:
    """Slice of the pixels ``p`` whose neighbour ``p + (dy, dx)`` exists, and those neighbours."""
    h, w = a.shape[:2]
    ys = slice(0, h - dy)
    xs = slice(max(0, -dx), w - max(0, dx))
    q = a[dy:h, max(0, dx) : w - max(0, -dx)]
    return (ys, xs), q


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
    img = _check_image(image_bgr, "image_bgr").astype(np.float64)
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
    sq = np.zeros((len(NEIGHBOUR_OFFSETS), h, w))
    valid = np.zeros((len(NEIGHBOUR_OFFSETS), h, w), dtype=bool)
    for k, (dy, dx) in enumerate(NEIGHBOUR_OFFSETS):
        sl, q = _shifted_pairs(img, dy, dx)
        d = img[sl] - q
        sq[k][sl] = np.einsum("yxc,yxc->yx", d, d)
        valid[k][sl] = True
    n_pairs = int(valid.sum())
    mean_sq = float(sq[valid].sum() / n_pairs) if n_pairs else 0.0
    beta = 1.0 / (2.0 * mean_sq) if mean_sq > 0 else 0.0
    out = np.zeros_like(sq)
    for k, (dy, dx) in enumerate(NEIGHBOUR_OFFSETS):
        dist = float(np.hypot(dy, dx))
        out[k] = np.where(valid[k], smoothness * np.exp(-beta * sq[k]) / dist, 0.0)
        if static is not None and motion_weight > 0:
            sl, q_static = _shifted_pairs(static, dy, dx)
            both = np.zeros((h, w), dtype=bool)
            both[sl] = static[sl] & q_static
            out[k] += np.where(both, motion_weight, 0.0)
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
        # Mahalanobis distances of all components at once: with inv(Sigma_k) = L_k L_k^T,
        # |(x - mu_k) L_k|^2 = |x L_k - mu_k L_k|^2, in float32 (colours are 0-255).
        chol = np.linalg.cholesky(np.linalg.inv(cov))  # (K, 3, 3), lower
        self.proj = np.concatenate(list(chol), axis=1).astype(np.float32)  # (3, 3K)
        self.offset = np.einsum("ki,kij->kj", means, chol).reshape(-1).astype(np.float32)
        log_norm = -0.5 * (np.linalg.slogdet(cov)[1] + 3.0 * np.log(2.0 * np.pi))
        self.const = (np.log(self.weights) + log_norm).astype(np.float32)

    def component_log_likelihood(self, x: np.ndarray) -> np.ndarray:
        """``log(w_k · N(x; mu_k, Sigma_k))`` for every sample and component, ``(N, K)`` float32."""
        # Broadcast products, not matmul: (N, 3) products are too thin for BLAS, whose
        # threads slow them down tenfold when they compete with torch's OpenMP threads.
        x32 = np.asarray(x, dtype=np.float32)
        p = self.proj
        y = x32[:, 0:1] * p[0] + x32[:, 1:2] * p[1] + x32[:, 2:3] * p[2] - self.offset
        y *= y
        z = y.reshape(x32.shape[0], -1, 3)
        return np.asarray(self.const[None] - 0.5 * (z[:, :, 0] + z[:, :, 1] + z[:, :, 2]))

    def log_likelihood(self, x: np.ndarray) -> np.ndarray:
        """``log p(x)`` of the mixture, ``(N,)``."""
        c = self.component_log_likelihood(x)
        m = c.max(axis=1)
        e = np.exp(c - m[:, None])
        return np.asarray(m + np.log(e.sum(axis=1)), dtype=np.float64)

    def assign(self, x: np.ndarray) -> np.ndarray:
        """Most likely component of each sample, ``(N,)``."""
        return np.asarray(self.component_log_likelihood(x).argmax(axis=1))


def _kmeans_gmm(x: np.ndarray, k: int) -> _GMM:
    k = max(1, min(k, x.shape[0]))
    criteria = (cv2.TERM_CRITERIA_MAX_ITER | cv2.TERM_CRITERIA_EPS, 10, 0.0)
    _, labels, _ = cv2.kmeans(x.astype(np.float32), k, None, criteria, 1, cv2.KMEANS_PP_CENTERS)
    return _GMM(x, np.asarray(labels).ravel().astype(np.int64), k)


def _sample(x: np.ndarray, where: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """At most :data:`MAX_GMM_SAMPLES` rows of ``x[where]``, drawn without replacement."""
    idx = np.flatnonzero(where)
    if idx.size > MAX_GMM_SAMPLES:
        idx = idx[rng.choice(idx.size, MAX_GMM_SAMPLES, replace=False)]
    return x[idx]


def _check_config(config: SilhouetteConfig) -> None:
    if config.gmm_components < 1 or config.iterations < 1:
        raise ConfigError(
            "silhouette gmm_components and iterations must be >= 1, got "
            f"{config.gmm_components}, {config.iterations}"
        )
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
        prob: ``(H, W)`` person probability in ``[0, 1]`` for the weak unary
            (``config.person_prob_weight``); ignored when the weight is 0.
        config: GMM components, iterations, smoothness and motion parameters.
        seed: Seed of OpenCV's RNG for the k-means initialisation.
        margin_px: Margin of the crop box in pixels (``>= 0``).
        timings: When given, seconds spent are added to its keys ``"gmm"``
            (colour models and unaries), ``"graph"`` (pairwise weights, motion
            cue and graph construction), ``"maxflow"`` and ``"post"``
            (post-processing).

    Returns:
        Foreground mask, bool ``(H, W)``, after
        :func:`~torchcap.silhouette.grabcut.postprocess`.

    Raises:
        ShapeError: If an input has a wrong shape, dtype or range, or sizes differ.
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
    p_full = None
    if prob is not None:
        p_full = np.asarray(prob, dtype=np.float64)
        if p_full.shape != t.shape:
            raise ShapeError(f"prob {p_full.shape} and trimap {t.shape} must have the same (H, W)")
        if not np.isfinite(p_full).all() or p_full.min() < 0 or p_full.max() > 1:
            raise ShapeError("prob must hold finite person probabilities in [0, 1]")

    out = np.zeros(t.shape, dtype=bool)
    x0, y0, x1, y1 = crop_box(t, margin_px)
    if x1 <= x0:
        return out
    sub = t[y0:y1, x0:x1]
    fg0 = (sub == FG) | (sub == PROB_FG)
    n_fg = int(fg0.sum())
    if n_fg == 0:
        return out
    if n_fg < MIN_SAMPLES or fg0.size - n_fg < MIN_SAMPLES:
        out[y0:y1, x0:x1] = fg0
        return postprocess(out, t)

    crop = np.ascontiguousarray(img[y0:y1, x0:x1])
    h, w = sub.shape
    x = crop.reshape(-1, 3).astype(np.float32)
    hard_fg = (sub == FG).ravel()
    uncertain = (sub == PROB_FG) | (sub == PROB_BG)
    unc = uncertain.ravel()

    clock = _Clock(timings)
    grad = None
    if prev_image is not None:
        grad = temporal_gradient(crop, np.ascontiguousarray(prev[y0:y1, x0:x1]))
    weights = pairwise_weights(
        crop,
        config.smoothness,
        gradient=grad,
        motion_weight=config.motion_weight,
        motion_threshold=config.motion_threshold,
    )
    prior_fg = np.zeros(h * w)
    prior_bg = np.zeros(h * w)
    if use_prob and p_full is not None:
        p = np.clip(p_full[y0:y1, x0:x1].ravel(), PROB_EPS, 1.0 - PROB_EPS)
        prior_fg = -config.person_prob_weight * np.log(p)
        prior_bg = -config.person_prob_weight * np.log(1.0 - p)

    _, ei, ej, ew, extra_bg, extra_fg = _band_graph(weights, sub == FG, sub == BG)
    graph = _BandCut(int(unc.sum()), ei, ej, ew)
    clock.lap("graph")

    k = int(config.gmm_components)
    cv2.setRNGSeed(int(seed))
    rng = np.random.default_rng(seed)
    fg = fg0.ravel()
    fg_gmm = _kmeans_gmm(_sample(x, fg, rng), k)
    bg_gmm = _kmeans_gmm(_sample(x, ~fg, rng), k)
    xu = x[unc]
    for _ in range(int(config.iterations)):
        if fg.sum() >= 1 and (~fg).sum() >= 1:
            xf, xb = _sample(x, fg, rng), _sample(x, ~fg, rng)
            fg_gmm.fit(xf, fg_gmm.assign(xf), fg_gmm.weights.size)
            bg_gmm.fit(xb, bg_gmm.assign(xb), bg_gmm.weights.size)
        d_fg = prior_fg[unc] - fg_gmm.log_likelihood(xu) + extra_fg
        d_bg = prior_bg[unc] - bg_gmm.log_likelihood(xu) + extra_bg
        clock.lap("gmm")
        fg = hard_fg.copy()
        fg[unc] = graph.cut(d_fg, d_bg)
        clock.lap("maxflow")

    mask = fg.reshape(h, w)
    mask = np.where(uncertain, mask, sub == FG)
    out[y0:y1, x0:x1] = mask
    out = postprocess(out, t)
    clock.lap("post")
    return out


class _Clock:
    """Adds the seconds since the previous lap to ``timings[name]`` (a no-op without a dict)."""

    def __init__(self, timings: dict[str, float] | None) -> None:
        self.timings = timings
        self.last = time.perf_counter()

    def lap(self, name: str) -> None:
        if self.timings is None:
            return
        now = time.perf_counter()
        self.timings[name] = self.timings.get(name, 0.0) + now - self.last
        self.last = now


def _band_graph(
    weights: np.ndarray, hard_fg: np.ndarray, hard_bg: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The min-cut graph restricted to the uncertain pixels.

    Hard-constrained pixels are not nodes: an edge from an uncertain pixel ``p``
    to a hard foreground pixel becomes part of ``p``'s cost of being background
    (and to a hard background pixel, of being foreground), which leaves the
    minimum cut of the full grid unchanged.

    Args:
        weights: ``(4, H, W)`` pairwise weights (:func:`pairwise_weights`).
        hard_fg: Bool ``(H, W)``, pixels fixed to foreground.
        hard_bg: Bool ``(H, W)``, pixels fixed to background.

    Returns:
        ``(index, i, j, w, extra_bg, extra_fg)``: ``index (H, W)`` the node id
        of each uncertain pixel (``-1`` elsewhere, ids in row-major order), the
        node pairs ``i, j (E,)`` and weights ``w (E,)`` of the edges between
        uncertain pixels, and per node ``(n,)`` the extra costs ``extra_bg``
        and ``extra_fg`` of labelling it background and foreground.
    """
    h, w = hard_fg.shape
    band = ~(hard_fg | hard_bg)
    index = np.full((h, w), -1, dtype=np.int64)
    n = int(band.sum())
    index[band] = np.arange(n)
    extra_bg = np.zeros(n)
    extra_fg = np.zeros(n)
    ii, jj, ww = [], [], []
    for k, (dy, dx) in enumerate(NEIGHBOUR_OFFSETS):
        sl, q_index = _shifted_pairs(index, dy, dx)
        p_index = index[sl]
        wk = weights[k][sl]
        _, q_fg = _shifted_pairs(hard_fg, dy, dx)
        _, q_bg = _shifted_pairs(hard_bg, dy, dx)
        p_fg, p_bg = hard_fg[sl], hard_bg[sl]
        pb, qb = p_index >= 0, q_index >= 0
        both = pb & qb & (wk > 0)
        ii.append(p_index[both])
        jj.append(q_index[both])
        ww.append(wk[both])
        # One end uncertain, the other fixed: a unary cost of disagreeing with it.
        np.add.at(extra_bg, p_index[pb & q_fg], wk[pb & q_fg])
        np.add.at(extra_fg, p_index[pb & q_bg], wk[pb & q_bg])
        np.add.at(extra_bg, q_index[qb & p_fg], wk[qb & p_fg])
        np.add.at(extra_fg, q_index[qb & p_bg], wk[qb & p_bg])
    return index, np.concatenate(ii), np.concatenate(jj), np.concatenate(ww), extra_bg, extra_fg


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
        self.nodes = self.graph.add_nodes(n)
        self.graph.add_edges(self.nodes[i], self.nodes[j], w, w)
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
