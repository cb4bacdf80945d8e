"""The visual hull: voxel occupancy carved by calibrated silhouettes, coarse to fine.

:func:`carve` turns ``N`` person silhouettes and their cameras (from structure
from motion, so world units are whatever the cameras use) into an occupancy grid
over a world box:

1. **Grid.** Cubic voxels of size ``s = longest side of the box / resolution``.
   The finest grid is ``2^L`` times the coarse one along every axis, with
   ``L = round(log2(resolution / coarse))``; its shape is the box's extent in
   coarse voxels, rounded up, times ``2^L``, centred on the box (so it may reach a
   little past the box on the shorter sides).
2. **Votes.** A voxel's centre is projected into every view at once (OpenCV
   pinhole ``p_cam = R p + t``, ``u = fx x / z + cx + skew y / z``,
   ``v = fy y / z + cy``) and looked up in the mask at its nearest pixel (pixel
   centres at integer coordinates). A view *sees* the voxel when the centre is in
   front of the camera and inside the image; it votes *outside* when it sees the
   voxel and the pixel is background. Views that do not see a voxel do not carve
   it. A voxel is **inside** when at most ``tolerance`` views vote outside and at
   least one view sees it inside the silhouette.
3. **Coarse to fine.** The coarse grid is evaluated densely. Each finer level
   evaluates only the voxels whose parent lies in the *band*: the coarse cells
   whose 3x3x3 neighbourhood holds both inside and outside cells (for the
   requested tolerance or the consensus one); the other voxels inherit their
   parent's votes. A part thinner than a cell can fall between cell centres and be
   carved away with its whole neighbourhood, so (``keep_thin``, off by default) the
   cells whose centre is carved away are voted again against the silhouettes
   grown by the cell's projected radius (its circumscribed sphere at the nearest
   depth of the box, per view): a cell that every view may still see inside is
   refined too, down to the finest level, where its voxels are voted as usual.
4. **Disagreement.** The *consensus hull* is carved with ``consensus_tolerance``
   (a few views) from the same votes. Per view, its disagreement is the share of
   the consensus hull's voxels it sees that its silhouette cuts away. Good views
   cut only a thin shell (a few per cent at most); a view where the actor moved or
   the segmentation failed cuts much more. :func:`flag_inconsistent` picks those
   views with a robust threshold (median + ``k`` MADs, and an absolute minimum).

Memory is bounded by evaluating ``chunk`` voxels at a time: a chunk costs about
``40 * N * chunk`` bytes (80 MiB by default), besides the grid's 3 bytes per voxel.
Measured on 2 CPU cores: 60 views of 1920x1080 masks of a T-posed body at resolution
256 (a 256 x 256 x 72 grid) carve in 0.6-1.1 s, peak memory about 0.5 GiB with the masks.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as tnf

from torchcap.errors import ShapeError

__all__ = ["Hull", "carve", "consensus_tolerance_for", "flag_inconsistent"]

DEFAULT_CHUNK_ELEMENTS = 1 << 21
"""Voxel-view pairs evaluated at a time when ``chunk`` is not given (``chunk = this / N``)."""

MAX_DISAGREEMENT_SAMPLES = 262_144
"""At most this many consensus voxels (evenly strided) measure the disagreement."""

MAX_VIEWS = 32767
"""Most views carved together (votes are counted in int16)."""

DEFAULT_FLAG_THRESHOLD = 0.025
"""Absolute minimum disagreement of a flagged view: 2.5 % of the consensus hull (good views of
a T-posed body seen edge-on measured up to 1.7 % at 60 views, one with part of an arm cut 3.9 %)."""

DEFAULT_FLAG_K = 5.0
"""A view is flagged above the median disagreement plus this many (scaled) MADs."""


@dataclass(frozen=True)
class Hull:
    """A carved visual hull on a regular grid of cubic voxels.

    Voxel ``[i, j, k]`` has its centre at ``origin + voxel_size * (i, j, k)`` in
    world coordinates: the array's axes are world ``x``, ``y``, ``z``.

    Attributes:
        occupancy: Inside voxels, shape ``(X, Y, Z)``, bool.
        origin: World position of the centre of voxel ``[0, 0, 0]``, shape ``(3,)``, float64.
        voxel_size: Edge length of a voxel, world units.
        views_seen: Per view, the share of the consensus hull's voxels that project
            inside its image and in front of it, shape ``(N,)``, float64 in ``[0, 1]``
            (0 for every view when the consensus hull is empty).
        disagreement: Per view, the share of the consensus hull's voxels it sees that
            its silhouette cuts away, shape ``(N,)``, float64 in ``[0, 1]``.
        tolerance: The ``tolerance`` the occupancy was carved with.
        consensus_tolerance: The tolerance of the consensus hull behind ``disagreement``.
    """

    occupancy: np.ndarray
    origin: np.ndarray
    voxel_size: float
    views_seen: np.ndarray
    disagreement: np.ndarray
    tolerance: int
    consensus_tolerance: int

    @property
    def shape(self) -> tuple[int, int, int]:
        """The grid's shape ``(X, Y, Z)``."""
        x, y, z = self.occupancy.shape
        return int(x), int(y), int(z)

    def centres(self, index: np.ndarray) -> np.ndarray:
        """World positions of voxel centres.

        Args:
            index: Voxel indices, shape ``(..., 3)``, integers (or fractional grid
                coordinates, e.g. marching-cubes vertices).

        Returns:
            World points, shape ``(..., 3)``, float64.
        """
        return self.origin + self.voxel_size * np.asarray(index, dtype=np.float64)


def consensus_tolerance_for(num_views: int, tolerance: int = 0) -> int:
    """The default tolerance of the consensus hull: a few views, never below ``tolerance``.

    ``min(3, max(1, N // 8))`` views for ``N >= 3`` (0 below), and at least ``tolerance``.

    Example:
        >>> [consensus_tolerance_for(n) for n in (2, 8, 20, 60)]
        [0, 1, 2, 3]
    """
    base = min(3, max(1, num_views // 8)) if num_views >= 3 else 0
    return max(base, int(tolerance))


def carve(
    masks: np.ndarray | torch.Tensor,
    K: np.ndarray | torch.Tensor,
    R: np.ndarray | torch.Tensor,
    t: np.ndarray | torch.Tensor,
    bounds: np.ndarray | torch.Tensor,
    *,
    resolution: int = 256,
    coarse: int = 32,
    tolerance: int = 0,
    consensus_tolerance: int | None = None,
    chunk: int | None = None,
    keep_thin: bool = False,
) -> Hull:
    """Carve the visual hull of ``N`` silhouettes inside a world box.

    Args:
        masks: Silhouettes, shape ``(N, H, W)``, bool (integer masks count non-zero
            as the person).
        K: Intrinsics, shape ``(N, 3, 3)`` or ``(3, 3)`` for every view
            (``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]``, pixels).
        R: World-to-camera rotations, shape ``(N, 3, 3)``.
        t: World-to-camera translations, shape ``(N, 3)``: ``p_cam = R p + t``.
        bounds: The box to carve, shape ``(2, 3)``: its min and max corners, world units.
        resolution: Voxels along the longest side of the box at the finest level, ``>= 2``.
        coarse: Voxels along the longest side at the coarse level, ``2 <= coarse``
            (the number of levels is ``round(log2(resolution / coarse))``; equal
            values evaluate the finest grid densely).
        tolerance: Views that may vote a voxel outside and still leave it inside,
            ``0 <= tolerance < N``.
        consensus_tolerance: Tolerance of the consensus hull behind the
            disagreement; default :func:`consensus_tolerance_for` ``(N, tolerance)``.
        chunk: Voxels evaluated at a time (bounds memory); default
            ``DEFAULT_CHUNK_ELEMENTS // N``.
        keep_thin: Also refine the cells whose centre is carved away but whose cube
            may still meet every silhouette (step 3), so parts thinner than a coarse
            cell survive; ``False`` (the default): only the boundary band. It costs
            much more at 1080p (growing 60 masks by a coarse cell's radius, tens of
            pixels) and gave no measurable gain on the template build's orbits.

    Returns:
        The :class:`Hull`.

    Raises:
        ShapeError: If a shape, dtype or value is invalid (mismatched view counts,
            non-finite or degenerate cameras, an empty box).

    Example:
        >>> import numpy as np
        >>> masks = np.zeros((1, 9, 9), dtype=bool)
        >>> masks[0, 3:6, 3:6] = True
        >>> K = np.array([[4.0, 0, 4], [0, 4, 4], [0, 0, 1]])
        >>> hull = carve(masks, K, np.eye(3)[None], np.array([[0.0, 0.0, 4.0]]),
        ...              np.array([[-2.0, -2, -2], [2, 2, 2]]), resolution=8, coarse=8)
        >>> hull.shape, hull.voxel_size  # one view carves a pyramid through the box
        ((8, 8, 8), 0.5)
        >>> hull.occupancy.sum(axis=(0, 1)).tolist()  # its cross-sections grow with depth
        [16, 16, 16, 36, 36, 64, 64, 64]
    """
    mask_t = _checked_masks(masks)
    n, h, w = (int(d) for d in mask_t.shape)
    k64, r64, t64 = _checked_cameras(K, R, t, n)
    lo, hi = _checked_bounds(bounds)
    for name, value in (("resolution", resolution), ("coarse", coarse)):
        if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < 2:
            raise ShapeError(f"{name} must be an integer >= 2, got {value!r}")
    if not isinstance(tolerance, (int, np.integer)) or not 0 <= tolerance < n:
        raise ShapeError(f"tolerance must be an integer in [0, {n}) views, got {tolerance!r}")
    ctol = consensus_tolerance_for(n, int(tolerance)) if consensus_tolerance is None \
        else consensus_tolerance
    if not isinstance(ctol, (int, np.integer)) or not 0 <= ctol < max(n, 1):
        raise ShapeError(f"consensus_tolerance must be an integer in [0, {n}) views, got {ctol!r}")
    if chunk is None:
        chunk = max(1024, DEFAULT_CHUNK_ELEMENTS // n)
    if not isinstance(chunk, (int, np.integer)) or isinstance(chunk, bool) or chunk < 1:
        raise ShapeError(f"chunk must be a positive number of voxels, got {chunk!r}")
    tol, ctol, chunk = int(tolerance), int(ctol), int(chunk)

    # Grid: cubic voxels, 2^levels fine voxels per coarse one, centred on the box.
    extent = hi - lo
    size = float(extent.max()) / int(resolution)
    levels = max(0, round(math.log2(int(resolution) / int(coarse))))
    coarse_size = size * 2**levels
    coarse_shape = [max(1, math.ceil(e / coarse_size - 1e-9)) for e in extent]
    centre = 0.5 * (lo + hi)
    fine_shape = np.asarray(coarse_shape) * 2**levels
    corner = centre - 0.5 * size * fine_shape  # min corner of the grid, world
    origin = corner + 0.5 * size

    # Projection in coordinates local to the box centre (float32 stays exact far from 0).
    proj = _projections(k64, r64, t64, centre)
    flat_masks = mask_t.reshape(-1)
    local_corner = torch.as_tensor(corner - centre, dtype=torch.float32)

    def votes(index: torch.Tensor, voxel: float) -> tuple[torch.Tensor, torch.Tensor]:
        q = local_corner + (index.to(torch.float32) + 0.5) * voxel
        return _votes(q, proj, flat_masks, h, w, chunk)

    shape = tuple(int(s) for s in coarse_shape)
    index = _grid_index(shape)
    outside, inside_any = votes(index, coarse_size)
    outside, inside_any = outside.reshape(shape), inside_any.reshape(shape)
    # Cells whose centre is carved away but whose whole cube may still meet every
    # silhouette (votes against masks grown by the cube's projected radius): a limb
    # thinner than the cell may pass through them, so their children are evaluated.
    maybe = torch.zeros(shape, dtype=torch.bool)
    if keep_thin and levels:
        maybe = _maybe_inside(index, coarse_size, shape, ~(inside_any & (outside <= tol)),
                              mask_t, k64, r64, t64, lo, hi, centre, local_corner, chunk, tol)
    for level in range(1, levels + 1):
        band = _band(outside, inside_any, tol) | _band(outside, inside_any, ctol) | maybe
        outside, inside_any, band = (_upsample(x) for x in (outside, inside_any, band))
        index = torch.nonzero(band)
        if index.shape[0]:
            o, a = votes(index, size * 2 ** (levels - level))
            flat = _flat(index, band.shape)
            outside.view(-1).index_copy_(0, flat, o)
            inside_any.view(-1).index_copy_(0, flat, a)
        maybe = torch.zeros_like(band)
        if keep_thin and level < levels and index.shape[0]:
            carved = band & ~(inside_any & (outside <= tol))
            maybe = _maybe_inside(torch.nonzero(carved), size * 2 ** (levels - level),
                                  tuple(band.shape), None, mask_t, k64, r64, t64, lo, hi,
                                  centre, local_corner, chunk, tol)

    occupancy = inside_any & (outside <= tol)
    consensus = inside_any & (outside <= ctol)
    seen, disagreement = _disagreement(consensus, proj, flat_masks, h, w, chunk,
                                       local_corner, size)
    return Hull(
        occupancy=occupancy.numpy(),
        origin=np.asarray(origin, dtype=np.float64),
        voxel_size=size,
        views_seen=seen,
        disagreement=disagreement,
        tolerance=tol,
        consensus_tolerance=ctol,
    )


def flag_inconsistent(hull: Hull, threshold: float = DEFAULT_FLAG_THRESHOLD, *,
                      k: float = DEFAULT_FLAG_K) -> np.ndarray:
    """Views whose silhouette disagrees with the others: the actor moved or segmentation failed.

    A view is flagged when its :attr:`Hull.disagreement` exceeds both
    ``threshold`` and ``median + k * 1.4826 * MAD`` over the views that see the
    consensus hull (``views_seen > 0``).

    Args:
        hull: A carved :class:`Hull`.
        threshold: Absolute minimum disagreement of a flagged view, in ``[0, 1]``.
        k: Robust multiplier of the scaled median absolute deviation, ``>= 0``.

    Returns:
        The flagged view indices, ascending, shape ``(M,)``, int64.

    Raises:
        ShapeError: If ``threshold`` or ``k`` is out of range.

    Example:
        >>> hull = Hull(np.ones((1, 1, 1), bool), np.zeros(3), 1.0, np.ones(5),
        ...             np.array([0.01, 0.02, 0.5, 0.015, 0.01]), 0, 1)
        >>> flag_inconsistent(hull).tolist()
        [2]
    """
    if not (isinstance(threshold, (int, float)) and 0.0 <= threshold <= 1.0):
        raise ShapeError(f"threshold must be a share in [0, 1], got {threshold!r}")
    if not (isinstance(k, (int, float)) and k >= 0.0):
        raise ShapeError(f"k must be a non-negative number, got {k!r}")
    d = np.asarray(hull.disagreement, dtype=np.float64)
    considered = np.asarray(hull.views_seen) > 0
    if not considered.any():
        return np.zeros(0, dtype=np.int64)
    med = float(np.median(d[considered]))
    mad = 1.4826 * float(np.median(np.abs(d[considered] - med)))
    limit = max(float(threshold), med + float(k) * mad)
    return np.flatnonzero(considered & (d > limit)).astype(np.int64)


# ----------------------------------------------------------------------- internals
def _readonly_tensor(array: np.ndarray) -> torch.Tensor:
    """``torch.from_numpy`` without copying, also of read-only arrays (``np.load(mmap_mode="r")``).

    The tensor shares the array's memory; callers only read it.
    """
    array = np.ascontiguousarray(array)
    if array.flags.writeable:
        return torch.from_numpy(array)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="The given NumPy array is not writable")
        return torch.from_numpy(array)


def _checked_masks(masks: np.ndarray | torch.Tensor) -> torch.Tensor:
    if isinstance(masks, np.ndarray):
        m = _readonly_tensor(masks)
    elif isinstance(masks, torch.Tensor):
        m = masks.detach().cpu().contiguous()
    else:
        raise ShapeError(f"masks must be a numpy array or torch.Tensor, got {type(masks).__name__}")
    if m.dim() != 3 or min(m.shape) < 1:
        raise ShapeError(f"masks must have shape (N, H, W) with N, H, W > 0, got {tuple(m.shape)}")
    if m.shape[0] > MAX_VIEWS:
        raise ShapeError(f"at most {MAX_VIEWS} views can be carved together, got {m.shape[0]}; "
                         "subsample the frames")
    if m.dtype != torch.bool:
        if m.is_floating_point() or m.is_complex():
            raise ShapeError(f"masks must be bool (or integer), got {m.dtype}")
        m = m != 0
    return m


def _as_float64(x: object, name: str) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        arr = x.detach().cpu().double().numpy()
    elif isinstance(x, np.ndarray):
        if not (np.issubdtype(x.dtype, np.floating) or np.issubdtype(x.dtype, np.integer)):
            raise ShapeError(f"{name} must be a real-valued array, got dtype {x.dtype}")
        arr = x.astype(np.float64)
    else:
        raise ShapeError(f"{name} must be a numpy array or torch.Tensor, got {type(x).__name__}")
    if not np.isfinite(arr).all():
        bad = tuple(int(i) for i in np.argwhere(~np.isfinite(arr))[0])
        raise ShapeError(f"{name} contains non-finite values (first at index {bad}); "
                         "check the structure-from-motion cameras")
    return arr


def _checked_cameras(K: object, R: object, t: object, n: int
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``K (N, 3, 3)``, ``R (N, 3, 3)``, ``t (N, 3)`` as float64, checked against ``n`` views."""
    k = _as_float64(K, "K")
    r = _as_float64(R, "R")
    tt = _as_float64(t, "t")
    if k.shape == (3, 3):
        k = np.broadcast_to(k, (n, 3, 3))
    if k.shape != (n, 3, 3):
        raise ShapeError(f"K must have shape (3, 3) or (N, 3, 3) with N = {n} views (the masks), "
                         f"got {k.shape}")
    if r.shape != (n, 3, 3):
        raise ShapeError(f"R must have shape (N, 3, 3) with N = {n} views (the masks), "
                         f"got {r.shape}")
    if tt.shape != (n, 3):
        raise ShapeError(f"t must have shape (N, 3) with N = {n} views (the masks), got {tt.shape}")
    if (k[:, 0, 0] <= 0).any() or (k[:, 1, 1] <= 0).any():
        bad = int(np.flatnonzero((k[:, 0, 0] <= 0) | (k[:, 1, 1] <= 0))[0])
        raise ShapeError(f"K[{bad}] has a non-positive focal length; give fx, fy > 0 in pixels")
    if np.abs(k[:, 1, 0]).max() > 0 or np.abs(k[:, 2] - [0.0, 0.0, 1.0]).max() > 1e-9:
        raise ShapeError("K must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]]; "
                         "its last two rows are not of that form")
    err = np.abs(r @ np.swapaxes(r, 1, 2) - np.eye(3)).max(axis=(1, 2))
    det = np.linalg.det(r)
    bad_r = (err > 1e-4) | (det < 0)
    if bad_r.any():
        i = int(np.flatnonzero(bad_r)[0])
        raise ShapeError(f"R[{i}] is not a rotation (|R R^T - I| = {err[i]:.2g}, det {det[i]:.3f});"
                         " give world-to-camera rotation matrices")
    return np.ascontiguousarray(k), r, tt


def _checked_bounds(bounds: object) -> tuple[np.ndarray, np.ndarray]:
    b = _as_float64(bounds, "bounds")
    if b.shape != (2, 3):
        raise ShapeError(f"bounds must have shape (2, 3) (min and max corner), got {b.shape}")
    if (b[1] <= b[0]).any():
        raise ShapeError(f"bounds must have max > min on every axis, got min {b[0].tolist()} "
                         f"and max {b[1].tolist()}")
    return b[0], b[1]


def _projections(k: np.ndarray, r: np.ndarray, t: np.ndarray, centre: np.ndarray) -> torch.Tensor:
    """``K [R | R c + t]``, ``(N, 3, 4)`` float32: projects points relative to ``c``."""
    rt = np.concatenate([r, (r @ centre + t)[:, :, None]], axis=2)
    return torch.as_tensor(k @ rt, dtype=torch.float32)


def _grid_index(shape: tuple[int, ...]) -> torch.Tensor:
    axes = [torch.arange(s) for s in shape]
    return torch.stack(torch.meshgrid(*axes, indexing="ij"), dim=-1).reshape(-1, 3)


def _sees(q: torch.Tensor, proj: torch.Tensor, flat_masks: torch.Tensor, h: int, w: int
          ) -> tuple[torch.Tensor, torch.Tensor]:
    """For local points ``q (M, 3)``: ``seen (N, M)`` and ``in_mask (N, M)`` (False when unseen)."""
    n = proj.shape[0]
    x = torch.matmul(q, proj[:, :, :3].transpose(1, 2)).add_(proj[:, None, :, 3])  # (N, M, 3)
    z = x[..., 2]
    front = z > 0
    inv = z.reciprocal_()
    u = (x[..., 0] * inv).add_(0.5).floor_()
    v = (x[..., 1] * inv).add_(0.5).floor_()
    seen = front & (u >= 0) & (u < w) & (v >= 0) & (v < h)  # NaN compares False
    pix = (v.mul_(w).add_(u)).masked_fill_(~seen, 0).to(torch.long)
    pix += (torch.arange(n, dtype=torch.long) * (h * w))[:, None]
    in_mask = flat_masks.index_select(0, pix.view(-1)).view(pix.shape) & seen
    return seen, in_mask


def _votes(q: torch.Tensor, proj: torch.Tensor, flat_masks: torch.Tensor, h: int, w: int,
           chunk: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Outside votes ``(M,)`` int16 and "some view sees it inside" ``(M,)`` bool."""
    outside = torch.empty(q.shape[0], dtype=torch.int16)
    inside_any = torch.empty(q.shape[0], dtype=torch.bool)
    for start in range(0, q.shape[0], chunk):
        seen, in_mask = _sees(q[start:start + chunk], proj, flat_masks, h, w)
        outside[start:start + chunk] = (seen & ~in_mask).sum(0, dtype=torch.int16)
        inside_any[start:start + chunk] = in_mask.any(0)
    return outside, inside_any


def _band(outside: torch.Tensor, inside_any: torch.Tensor, tol: int) -> torch.Tensor:
    """Cells whose 3x3x3 neighbourhood holds both inside and outside cells."""
    occ = (inside_any & (outside <= tol)).to(torch.float32)[None, None]
    hi = tnf.max_pool3d(occ, 3, stride=1, padding=1)
    lo = -tnf.max_pool3d(-occ, 3, stride=1, padding=1)
    return (hi != lo)[0, 0]


def _flat(index: torch.Tensor, shape: tuple[int, ...] | torch.Size) -> torch.Tensor:
    """Flat offsets of the cells ``index (M, 3)`` in a C-ordered grid of ``shape``."""
    return (index[:, 0] * shape[1] + index[:, 1]) * shape[2] + index[:, 2]


def _grown_masks(masks: torch.Tensor, radius: np.ndarray) -> torch.Tensor:
    """Each view's mask grown by a disc of ``radius[i]`` pixels (OpenCV dilation), flat."""
    import cv2

    out = np.empty(tuple(masks.shape), dtype=bool)
    src = masks.numpy()
    for i, r in enumerate(radius):
        r = int(r)
        if r <= 0:
            out[i] = src[i]
            continue
        disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
        out[i] = cv2.dilate(src[i].view(np.uint8), disc).astype(bool)
    return torch.from_numpy(out).reshape(-1)


def _cell_radius_px(k: np.ndarray, r: np.ndarray, t: np.ndarray, lo: np.ndarray,
                    hi: np.ndarray, cell: float, height: int, width: int) -> np.ndarray:
    """Per view, the largest projected radius (pixels) of a cell's circumscribed sphere.

    At the box's nearest depth in front of the camera (the box's corners and centre);
    a view that has the box at or behind its centre gets the image's diagonal.
    """
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                        for z in (lo[2], hi[2])] + [0.5 * (lo + hi)])
    depth = np.einsum("nij,mj->nmi", r, corners)[..., 2] + t[:, None, 2]  # (N, 9)
    near = depth.min(1)
    focal = np.maximum(np.abs(k[:, 0, 0]), np.abs(k[:, 1, 1]))
    half = 0.5 * math.sqrt(3.0) * cell
    # a sphere of radius h at depth d spans at most f h / (d - h) pixels from its centre
    big = float(math.hypot(height, width))
    gap = near - half
    px = np.where(gap > 1e-6, focal * half / np.maximum(gap, 1e-6) + 1.0, big)
    return np.ceil(np.minimum(px, big)).astype(np.int64)


def _maybe_inside(index: torch.Tensor, cell: float, shape: tuple[int, ...],
                  only: torch.Tensor | None, masks: torch.Tensor, k: np.ndarray,
                  r: np.ndarray, t: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                  centre: np.ndarray, local_corner: torch.Tensor, chunk: int, tol: int
                  ) -> torch.Tensor:
    """``shape`` bool: the cells ``index`` (where ``only``) that every view may see inside.

    Voted against the masks grown by the cell's projected radius: a cell at most
    ``tol`` views see wholly outside their silhouette may hold part of the body.
    """
    if only is not None:
        index = index[only.reshape(-1)[_flat(index, shape)]]
    out = torch.zeros(shape, dtype=torch.bool)
    if index.shape[0] == 0:
        return out
    _, h, w = (int(d) for d in masks.shape)
    grown = _grown_masks(masks, _cell_radius_px(k, r, t, lo, hi, cell, h, w))
    proj = _projections(k, r, t, centre)
    q = local_corner + (index.to(torch.float32) + 0.5) * cell
    o, a = _votes(q, proj, grown, h, w, chunk)
    out.view(-1)[_flat(index, shape)] = a & (o <= tol)
    return out


def _upsample(x: torch.Tensor) -> torch.Tensor:
    """Each cell of ``(A, B, C)`` repeated into 2x2x2 cells: ``(2A, 2B, 2C)``."""
    a, b, c = x.shape
    return x[:, None, :, None, :, None].expand(a, 2, b, 2, c, 2).reshape(2 * a, 2 * b, 2 * c)


def _disagreement(consensus: torch.Tensor, proj: torch.Tensor, flat_masks: torch.Tensor,
                  h: int, w: int, chunk: int, local_corner: torch.Tensor, size: float
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Per view: share of the consensus voxels seen, share of those seen that it cuts away."""
    n = proj.shape[0]
    index = torch.nonzero(consensus)
    total = index.shape[0]
    if total == 0:
        return np.zeros(n), np.zeros(n)
    stride = max(1, math.ceil(total / MAX_DISAGREEMENT_SAMPLES))
    index = index[::stride]
    q = local_corner + (index.to(torch.float32) + 0.5) * size
    seen_count = torch.zeros(n, dtype=torch.float64)
    cut_count = torch.zeros(n, dtype=torch.float64)
    for start in range(0, q.shape[0], chunk):
        seen, in_mask = _sees(q[start:start + chunk], proj, flat_masks, h, w)
        seen_count += seen.sum(1)
        cut_count += (seen & ~in_mask).sum(1)
    views_seen = (seen_count / q.shape[0]).numpy()
    disagreement = (cut_count / seen_count.clamp_min(1.0)).numpy()
    return views_seen, disagreement
