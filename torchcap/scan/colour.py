"""Vertex colours of a scanned mesh from the calibrated images that saw it.

:func:`vertex_colours` works view by view: memory holds one view's z-buffer and
the samples (12 bytes per vertex and view), and reads one image at a time (a
memory-mapped ``(N, H, W, 3)`` stack stays on disk):

1. **Visibility.** The mesh, in the view's camera frame, is rasterised with
   :func:`torchcap.render.rasterize.rasterize` (back faces culled: on a closed,
   outward-facing mesh the nearest surface faces the camera), at most
   ``max_render_side`` pixels on the long side, cropped to the mesh's projection.
   A vertex is visible when it projects inside the image and in front of the
   camera, faces it (``cos(normal, direction to the camera) > min_cos``), the
   face covering its nearest z-buffer pixel is one of its own faces or its depth
   is within a tolerance of the z-buffer there, and the four pixels of its
   bilinear footprint all lie on the mesh within that tolerance of its depth (no
   background or occluding edge mixed into its colour). The tolerance is the
   surface's depth change over ``1 + 2 tan(angle)`` z-buffer pixels at the
   vertex's slant, plus a quarter of the median edge length.
2. **Sampling.** The image colour at the vertex's projection, bilinear (pixel
   centres at integer coordinates), in ``[0, 1]``.
3. **Robust mean.** Per vertex, the samples farther than ``max(0.1, 3 MAD)``
   (largest channel difference) from their per-channel median are dropped: a
   passer-by in one frame, a specular highlight. MAD is the median over the
   vertices of each vertex's median absolute deviation (scaled by 1.4826): the
   colour spread between views on this capture. The others are averaged with the
   cosine as weight.
4. **Unseen vertices** take the mean colour of their already coloured neighbours
   along mesh edges, ring by ring outward from the seen ones; a component that no
   view saw takes the mean colour of the seen vertices (grey when none was seen).
"""

from __future__ import annotations

import math

import numpy as np
import torch

from torchcap.camera.camera import Camera
from torchcap.errors import ShapeError
from torchcap.geometry.mesh import vertex_normals
from torchcap.render.rasterize import projected_box, rasterize
from torchcap.scan.hull import _as_float64, _checked_cameras, _readonly_tensor

__all__ = ["DEFAULT_MAX_RENDER_SIDE", "vertex_colours"]

DEFAULT_MAX_RENDER_SIDE = 1024
"""Long side, pixels, of the z-buffer behind the visibility test (1080p renders at ~0.53)."""

OUTLIER_FLOOR = 0.1
"""Samples within this colour difference (0-1 scale) of the median are never outliers."""

OUTLIER_MADS = 3.0
"""Samples beyond this many (scaled) median absolute deviations from the median are dropped."""

UNSEEN_GREY = 0.5
"""Colour of a mesh whose vertices no view saw."""


def vertex_colours(
    vertices: np.ndarray | torch.Tensor,
    faces: np.ndarray | torch.Tensor,
    images: np.ndarray | torch.Tensor,
    K: np.ndarray | torch.Tensor,
    R: np.ndarray | torch.Tensor,
    t: np.ndarray | torch.Tensor,
    *,
    min_cos: float = 0.2,
    max_render_side: int | None = DEFAULT_MAX_RENDER_SIDE,
) -> tuple[np.ndarray, np.ndarray]:
    """Colour every vertex of a closed mesh from ``N`` calibrated RGB images.

    Args:
        vertices: World vertices, shape ``(V, 3)``.
        faces: Triangles, shape ``(F, 3)``, counter-clockwise seen from outside
            (as :func:`~torchcap.scan.mesh.hull_mesh` gives them).
        images: The views, shape ``(N, H, W, 3)``, uint8 **RGB** (convert OpenCV's
            BGR frames first).
        K: Intrinsics, shape ``(N, 3, 3)`` or ``(3, 3)``, zero skew, pixels.
        R: World-to-camera rotations, shape ``(N, 3, 3)``.
        t: World-to-camera translations, shape ``(N, 3)``: ``p_cam = R p + t``.
        min_cos: A vertex counts as seen only where the cosine between its normal
            and its direction to the camera exceeds this, in ``[0, 1)``.
        max_render_side: Long side of the visibility z-buffer in pixels (``None``:
            the image's size); smaller is faster, ``>= 16``.

    Returns:
        ``colours (V, 3)`` float32 RGB in ``[0, 1]`` and ``seen (V,)`` int64, the
        number of views each vertex's colour came from (0: filled in from its
        neighbours).

    Raises:
        ShapeError: If a shape, dtype or value is invalid.

    Example:
        >>> import numpy as np, trimesh
        >>> s = trimesh.creation.icosphere(subdivisions=1)
        >>> images = np.full((1, 32, 32, 3), (255, 0, 0), dtype=np.uint8)
        >>> K = np.array([[30.0, 0, 15.5], [0, 30, 15.5], [0, 0, 1]])
        >>> rgb, seen = vertex_colours(s.vertices, s.faces, images, K, np.eye(3)[None],
        ...                            np.array([[0.0, 0.0, 5.0]]))
        >>> rgb[seen > 0].min(0).round(3).tolist(), bool((seen == 0).any())
        ([1.0, 0.0, 0.0], True)
    """
    v, f = _checked_mesh(vertices, faces)
    imgs = _checked_images(images)
    n, h, w = (int(d) for d in imgs.shape[:3])
    k, r, tt = _checked_cameras(K, R, t, n)
    if np.abs(k[:, 0, 1]).max() > 1e-9 * float(k[:, 0, 0].min()):
        raise ShapeError("K has a non-zero skew K[0, 1]; vertex_colours needs zero-skew "
                         "intrinsics (the rasteriser's pinhole)")
    if not (isinstance(min_cos, (int, float)) and 0.0 <= min_cos < 1.0):
        raise ShapeError(f"min_cos must be in [0, 1), got {min_cos!r}")
    if max_render_side is not None and (not isinstance(max_render_side, (int, np.integer))
                                        or max_render_side < 16):
        raise ShapeError(f"max_render_side must be an integer >= 16 or None, "
                         f"got {max_render_side!r}")
    scale = 1.0 if max_render_side is None else min(1.0, int(max_render_side) / max(h, w))

    vt = torch.as_tensor(v)
    ft = torch.as_tensor(f)
    normals = vertex_normals(vt, ft)
    edge = _median_edge(v, f)
    nv = v.shape[0]
    samples = torch.full((n, nv, 3), math.nan, dtype=torch.float32)
    weights = torch.zeros((n, nv), dtype=torch.float32)
    arange = torch.arange(nv)
    for i in range(n):
        rot = torch.as_tensor(r[i])
        cam_v = vt @ rot.T + torch.as_tensor(tt[i])
        vis, cos, uv = _visible(cam_v, normals @ rot.T, ft, k[i], w, h, scale, edge,
                                float(min_cos), arange)
        if not bool(vis.any()):
            continue
        idx = torch.nonzero(vis).squeeze(1)
        samples[i, idx] = _bilinear(imgs[i], uv[idx])
        weights[i, idx] = cos[idx].to(torch.float32)

    seen = torch.isfinite(samples[..., 0]).sum(0)
    colours = _robust_mean(samples, weights)
    known = seen.numpy() > 0
    out = _fill_unseen(colours.numpy().astype(np.float64), known, f)
    return np.clip(out, 0.0, 1.0).astype(np.float32), seen.numpy().astype(np.int64)


# ----------------------------------------------------------------------- internals
def _checked_mesh(vertices: object, faces: object) -> tuple[np.ndarray, np.ndarray]:
    v = _as_float64(vertices, "vertices")
    if v.ndim != 2 or v.shape[1] != 3 or v.shape[0] < 3:
        raise ShapeError(f"vertices must have shape (V, 3) with V >= 3, got {v.shape}")
    if isinstance(faces, torch.Tensor):
        fa = faces.detach().cpu().numpy()
    elif isinstance(faces, np.ndarray):
        fa = faces
    else:
        raise ShapeError(f"faces must be a numpy array or torch.Tensor, got {type(faces).__name__}")
    if fa.ndim != 2 or fa.shape[1] != 3 or fa.shape[0] < 1 or not np.issubdtype(fa.dtype,
                                                                                  np.integer):
        raise ShapeError(f"faces must be an integer array of shape (F, 3) with F > 0, "
                         f"got {fa.shape} {fa.dtype}")
    if int(fa.min()) < 0 or int(fa.max()) >= v.shape[0]:
        raise ShapeError(f"faces index vertices outside [0, {v.shape[0]})")
    return v, fa.astype(np.int64)


def _checked_images(images: object) -> torch.Tensor:
    if isinstance(images, np.ndarray):
        imgs = _readonly_tensor(images)  # shares memory: a memory-mapped stack stays on disk
    elif isinstance(images, torch.Tensor):
        imgs = images.detach().cpu()
    else:
        raise ShapeError(f"images must be a numpy array or torch.Tensor, "
                         f"got {type(images).__name__}")
    if imgs.dim() != 4 or imgs.shape[-1] != 3 or min(imgs.shape) < 1:
        raise ShapeError(f"images must have shape (N, H, W, 3) (RGB), got {tuple(imgs.shape)}")
    if imgs.dtype != torch.uint8:
        raise ShapeError(f"images must be uint8 RGB (0-255), got {imgs.dtype}")
    return imgs


def _median_edge(v: np.ndarray, f: np.ndarray) -> float:
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    return float(np.median(np.linalg.norm(v[e[:, 0]] - v[e[:, 1]], axis=1)))


def _visible(cam_v: torch.Tensor, cam_n: torch.Tensor, faces: torch.Tensor, k: np.ndarray,
             w: int, h: int, scale: float, edge: float, min_cos: float, arange: torch.Tensor
             ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Visible vertices ``(V,)``, their cosines ``(V,)`` and pixels ``(V, 2)`` in one view."""
    nv = cam_v.shape[0]
    z = cam_v[:, 2]
    none = torch.zeros(nv, dtype=torch.bool)
    if not bool((z > 0).any()):
        return none, torch.zeros(nv, dtype=cam_v.dtype), torch.zeros(nv, 2, dtype=cam_v.dtype)
    fx, fy, cx, cy = float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2])
    zs = torch.where(z > 0, z, torch.ones_like(z))
    uv = torch.stack([fx * cam_v[:, 0] / zs + cx, fy * cam_v[:, 1] / zs + cy], dim=1)
    to_cam = -cam_v / cam_v.norm(dim=1, keepdim=True).clamp_min(1e-300)
    cos = (cam_n * to_cam).sum(1)
    near = 1e-4 * float(z.max())
    candidate = (z > near) & (cos > min_cos)
    candidate &= (uv[:, 0] >= -0.5) & (uv[:, 0] < w - 0.5) & (uv[:, 1] >= -0.5)
    candidate &= uv[:, 1] < h - 0.5
    if not bool(candidate.any()):
        return none, cos, uv

    sw, sh = max(1, round(w * scale)), max(1, round(h * scale))
    sx, sy = sw / w, sh / h  # pixel (u, v) -> ((u + 0.5) sx - 0.5, (v + 0.5) sy - 0.5)
    cam = Camera(fx * sx, fy * sy, (cx + 0.5) * sx - 0.5, (cy + 0.5) * sy - 0.5, sw, sh)
    box = projected_box(cam_v, cam, near=near)
    if box is None:
        return none, cos, uv
    x0, y0, _x1, _y1 = box
    crop = cam.crop(box)
    frags = rasterize(cam_v, faces, crop, near=near, cull_backfaces=True)
    # Depth tolerance: the surface's depth change over a z-buffer pixel at this slant, and a
    # quarter edge for the facets between the vertex and the pixel centre.
    c = cos.clamp(min=max(min_cos, 1e-3), max=1.0)
    tol = z / min(fx * sx, fy * sy) * (1.0 + 2.0 * torch.sqrt(1.0 - c * c) / c) + 0.25 * edge

    def buffer_at(u: torch.Tensor, v: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        col = torch.floor((u + 0.5) * sx).long() - x0
        row = torch.floor((v + 0.5) * sy).long() - y0
        ok = (col >= 0) & (col < crop.width) & (row >= 0) & (row < crop.height)
        col, row = col.clamp(0, crop.width - 1), row.clamp(0, crop.height - 1)
        return torch.where(ok, frags.face_index[row, col], -1), frags.depth[row, col]

    face_at, depth_at = buffer_at(uv[:, 0], uv[:, 1])
    own = (face_at >= 0) & (faces[face_at.clamp_min(0)] == arange[:, None]).any(1)
    visible = candidate & (own | (z <= depth_at + tol))  # background (inf) passes
    # The bilinear footprint must lie on this surface: no background, no occluder mixed in.
    u0 = uv[:, 0].clamp(0, w - 1).floor()
    v0 = uv[:, 1].clamp(0, h - 1).floor()
    for du in (0.0, 1.0):
        for dv in (0.0, 1.0):
            f_c, d_c = buffer_at((u0 + du).clamp(max=w - 1), (v0 + dv).clamp(max=h - 1))
            visible &= (f_c >= 0) & ((d_c - z).abs() <= tol)
    return visible, cos, uv


def _bilinear(image: torch.Tensor, uv: torch.Tensor) -> torch.Tensor:
    """Bilinear colours ``(M, 3)`` in ``[0, 1]`` of a uint8 ``(H, W, 3)`` image at ``uv (M, 2)``."""
    h, w = image.shape[:2]
    u = uv[:, 0].clamp(0, w - 1)
    v = uv[:, 1].clamp(0, h - 1)
    u0, v0 = u.floor().long(), v.floor().long()
    u1, v1 = (u0 + 1).clamp(max=w - 1), (v0 + 1).clamp(max=h - 1)
    au = (u - u0).to(torch.float32)[:, None]
    av = (v - v0).to(torch.float32)[:, None]

    def at(rr: torch.Tensor, cc: torch.Tensor) -> torch.Tensor:
        return image[rr, cc].to(torch.float32)

    top = at(v0, u0) * (1 - au) + at(v0, u1) * au
    bottom = at(v1, u0) * (1 - au) + at(v1, u1) * au
    return (top * (1 - av) + bottom * av) / 255.0


def _robust_mean(samples: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """Cosine-weighted mean of the samples ``(N, V, 3)`` near their median: ``(V, 3)``.

    The spread that counts as agreement is global (the median over the vertices of
    their MAD): one vertex's own spread is inflated by the very outliers, and at a
    texture edge by the edge itself.
    """
    med = torch.nanmedian(samples, dim=0).values  # (V, 3); NaN where unseen
    dev = (samples - med).abs().amax(-1)  # (N, V); NaN where unseen
    mad = torch.nanmedian(dev, dim=0).values  # (V,)
    count = torch.isfinite(dev).sum(0)
    pool = mad[count >= 3] if bool((count >= 3).any()) else mad[count > 0]
    spread = float(pool.median()) if pool.numel() else 0.0
    limit = max(OUTLIER_FLOOR, OUTLIER_MADS * 1.4826 * spread)
    keep = (dev <= limit).to(torch.float32) * weights  # NaN compares False
    total = keep.sum(0)
    mean = (torch.nan_to_num(samples) * keep[..., None]).sum(0) / total.clamp_min(1e-12)[:, None]
    return torch.where((total > 0)[:, None], mean, med)


def _fill_unseen(colours: np.ndarray, known: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Colour unseen vertices from their coloured neighbours, ring by ring."""
    from scipy.sparse import coo_matrix

    out = colours.copy()
    out[~known] = 0.0
    if known.all():
        return out
    if not known.any():
        out[:] = UNSEEN_GREY
        return out
    nv = colours.shape[0]
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    rows = np.concatenate([e[:, 0], e[:, 1]])
    cols = np.concatenate([e[:, 1], e[:, 0]])
    adj = coo_matrix((np.ones(rows.size), (rows, cols)), shape=(nv, nv)).tocsr()
    adj.data[:] = 1.0  # duplicate edges count once
    done = known.copy()
    while not done.all():
        weight = done.astype(np.float64)
        count = adj @ weight
        new = ~done & (count > 0)
        if not new.any():
            break
        total = adj @ (out * weight[:, None])
        out[new] = total[new] / count[new, None]
        done |= new
    out[~done] = colours[known].mean(0)
    return out
