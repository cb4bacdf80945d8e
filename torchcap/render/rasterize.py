"""A vectorised z-buffer triangle rasteriser in torch (no per-pixel Python loops).

Conventions follow :class:`~torchcap.camera.Camera`: vertices are in the camera
frame (``x`` right, ``y`` down, ``z`` forward, metres) and pixel ``(u, v)`` has
its centre at integer coordinates (OpenCV), so a pixel is covered when its
centre lies inside the projected triangle.

Algorithm, per image:

1. Faces with a vertex at ``z <= near`` are clipped against the near plane
   ``z = near`` (a triangle becomes one or two triangles that keep the index of
   the original face); faces entirely at ``z <= near`` are dropped.
2. Every face is projected with the pinhole intrinsics and its pixel bounding
   box, clipped to the image, is enumerated for all faces at once
   (``repeat_interleave`` over the box areas, in chunks of at most
   ``max_candidates`` candidate pixels).
3. Screen-space barycentrics (edge functions, inclusive with a tiny epsilon so
   adjacent triangles leave no holes) keep the covered pixels; their depth is
   interpolated perspective-correctly.
4. A flat z-buffer is resolved with ``scatter_reduce(amin)``; among fragments
   at the minimum depth the smallest face index wins.
5. For the winning face of each pixel, depth and barycentrics are recomputed
   exactly by intersecting the pixel's ray with the 3-D triangle
   (Moller-Trumbore). This last step is differentiable with respect to the
   vertices; the visibility (``face_index``, ``mask``) is not.

Degenerate faces (zero projected area, including faces seen exactly edge-on)
cover no pixels. Lens distortion of the camera is ignored: the rasteriser uses
the pinhole matrix ``K`` only, so render over undistorted images.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch

from torchcap._checks import check_finite, check_floating
from torchcap.camera.camera import Camera
from torchcap.errors import ShapeError

DEFAULT_NEAR = 1e-3
"""Near-plane depth in metres; geometry at ``z <= near`` is clipped away."""

DEFAULT_MAX_CANDIDATES = 1 << 20
"""Candidate pixels (bounding-box pixels summed over faces) processed per chunk."""

EDGE_EPS = 1e-9
"""Inclusive tolerance of the edge test, in barycentric units (float64 internals)."""

MIN_AREA_PX2 = 1e-12
"""Faces whose doubled projected area (square pixels) is below this are degenerate."""

_INTERNAL_DTYPE = torch.float64  # projection and edge tests; cheap on CPU, avoids seams


class Fragments(NamedTuple):
    """Per-pixel rasterisation output; leading ``(B,)`` when the input was batched.

    Attributes:
        face_index: Index into ``faces`` of the visible face, shape ``(H, W)``,
            int64, ``-1`` for background.
        depth: Camera ``z`` of the visible surface, shape ``(H, W)``, ``+inf``
            for background.
        bary: Perspective-correct barycentrics of the pixel centre in the
            visible face (weights of ``faces[f, 0]``, ``faces[f, 1]``,
            ``faces[f, 2]``), shape ``(H, W, 3)``, zero for background.
        mask: Foreground, shape ``(H, W)``, bool.
    """

    face_index: torch.Tensor
    depth: torch.Tensor
    bary: torch.Tensor
    mask: torch.Tensor


def rasterize(
    vertices_cam: torch.Tensor,
    faces: torch.Tensor,
    camera: Camera,
    *,
    near: float = DEFAULT_NEAR,
    cull_backfaces: bool = False,
    max_candidates: int = DEFAULT_MAX_CANDIDATES,
) -> Fragments:
    """Rasterise a triangle mesh seen by a pinhole camera.

    Args:
        vertices_cam: Camera-frame vertices, shape ``(V, 3)`` or ``(B, V, 3)``,
            metres, floating point.
        faces: Triangles, shape ``(F, 3)``, integer indices into the vertices;
            ``F`` may be zero (an empty image).
        camera: The :class:`~torchcap.camera.Camera` (its ``K``, ``width`` and
            ``height``; distortion is ignored).
        near: Near-plane depth in metres, ``> 0``; faces are clipped at it.
        cull_backfaces: Drop faces whose normal (counter-clockwise winding)
            points away from the camera.
        max_candidates: Chunk size in candidate pixels; bounds peak memory.

    Returns:
        :class:`Fragments` with ``(H, W)`` maps (``(B, H, W)`` when batched);
        ``depth`` and ``bary`` have the dtype of ``vertices_cam``.

    Raises:
        ShapeError: If a shape, dtype or value is invalid.

    Example:
        >>> import torch
        >>> from torchcap.camera import Camera
        >>> cam = Camera.from_fov(8, 8, 90.0)
        >>> verts = torch.tensor([[-1.0, -1.0, 1.0], [1.0, -1.0, 1.0], [0.0, 1.0, 1.0]])
        >>> frags = rasterize(verts, torch.tensor([[0, 1, 2]]), cam)
        >>> int(frags.mask.sum()), float(frags.depth[4, 4])
        (32, 1.0)
    """
    faces = _checked_inputs(vertices_cam, faces, camera, near, max_candidates, (2, 3))
    if vertices_cam.dim() == 2:
        return _rasterize_one(vertices_cam, faces, camera, float(near), cull_backfaces,
                              max_candidates)
    outs = [_rasterize_one(v, faces, camera, float(near), cull_backfaces, max_candidates)
            for v in vertices_cam]
    if not outs:
        h, w = camera.height, camera.width
        dev, dt = vertices_cam.device, vertices_cam.dtype
        return Fragments(torch.empty(0, h, w, dtype=torch.long, device=dev),
                         torch.empty(0, h, w, dtype=dt, device=dev),
                         torch.empty(0, h, w, 3, dtype=dt, device=dev),
                         torch.empty(0, h, w, dtype=torch.bool, device=dev))
    return Fragments(*(torch.stack(parts) for parts in zip(*outs, strict=True)))


def coverage_depth(
    vertices_cam: torch.Tensor,
    faces: torch.Tensor,
    camera: Camera,
    *,
    near: float = DEFAULT_NEAR,
    cull_backfaces: bool = False,
    max_candidates: int = DEFAULT_MAX_CANDIDATES,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Coverage and nearest depth of ``B`` posed copies of a mesh, in one scan for all images.

    The same coverage test and perspective-correct depth as :func:`rasterize`,
    without face indices or barycentrics, and with the triangles of every image
    scanned together (no loop over images): for consumers that need only which
    pixels a mesh covers and how near it is (silhouette outlines), where the
    per-image overhead of :func:`rasterize` would dominate at low resolution.

    Args:
        vertices_cam: Camera-frame vertices ``(B, V, 3)``.
        faces: Triangles ``(F, 3)``.
        camera: The camera (pinhole ``K`` and size).
        near: Near-plane depth, metres; faces are clipped at it.
        cull_backfaces: Drop faces turned away from the camera.
        max_candidates: Chunk size in candidate pixels.

    Returns:
        ``mask (B, H, W)`` bool and ``depth (B, H, W)`` (``+inf`` for background,
        the dtype of ``vertices_cam``).

    Raises:
        ShapeError: If a shape, dtype or value is invalid.
    """
    faces = _checked_inputs(vertices_cam, faces, camera, near, max_candidates, (3,))
    b, h, w = vertices_cam.shape[0], camera.height, camera.width
    dev = vertices_cam.device
    depth = torch.full((b * h * w,), torch.inf, dtype=_INTERNAL_DTYPE, device=dev)
    if b and faces.shape[0]:
        verts = vertices_cam.detach().to(_INTERNAL_DTYPE)
        corner_z = verts[..., 2].index_select(1, faces.reshape(-1)).reshape(-1, 3)
        if bool((corner_z > near).all()):  # nothing to clip: project the vertices, not corners
            u, v, z, ids = _projected_vertices(verts, faces, corner_z, camera, cull_backfaces)
        else:
            tri = verts.index_select(1, faces.reshape(-1)).reshape(-1, 3, 3)
            u, v, z, ids, _ = _projected(tri, camera, float(near), cull_backfaces)
        pix, frag_z, frag_tri, _ = _scan(u, v, z, h, w, max_candidates, bary=False)
        image = torch.div(ids.index_select(0, frag_tri), faces.shape[0], rounding_mode="floor")
        depth.scatter_reduce_(0, image * (h * w) + pix, frag_z, reduce="amin")
    depth = depth.view(b, h, w)
    return torch.isfinite(depth), depth.to(vertices_cam.dtype)


def _checked_inputs(vertices_cam: torch.Tensor, faces: torch.Tensor, camera: Camera, near: float,
                    max_candidates: int, dims: tuple[int, ...]) -> torch.Tensor:
    """Check the arguments of :func:`rasterize` / :func:`coverage_depth`; the faces, as long."""
    if not isinstance(camera, Camera):
        raise ShapeError(f"camera must be a torchcap Camera, got {type(camera).__name__}")
    if not isinstance(vertices_cam, torch.Tensor):
        raise ShapeError(f"vertices_cam must be a torch.Tensor, got {type(vertices_cam).__name__}")
    if vertices_cam.dim() not in dims or vertices_cam.shape[-1] != 3:
        want = " or ".join({2: "(V, 3)", 3: "(B, V, 3)"}[d] for d in dims)
        raise ShapeError(f"vertices_cam must have shape {want}, got {tuple(vertices_cam.shape)}")
    check_floating(vertices_cam, "vertices_cam")
    check_finite(vertices_cam, "vertices_cam")
    checked = _checked_faces(faces, vertices_cam.shape[-2], vertices_cam.device)
    if not (isinstance(near, (int, float)) and near > 0):
        raise ShapeError(f"near must be a positive number of metres, got {near!r}")
    if not (isinstance(max_candidates, int) and max_candidates > 0):
        raise ShapeError(f"max_candidates must be a positive int, got {max_candidates!r}")
    return checked


def _checked_faces(faces: torch.Tensor, num_vertices: int, device: torch.device) -> torch.Tensor:
    if not isinstance(faces, torch.Tensor):
        raise ShapeError(f"faces must be a torch.Tensor, got {type(faces).__name__}")
    if faces.dim() != 2 or faces.shape[1] != 3:
        raise ShapeError(f"faces must have shape (F, 3), got {tuple(faces.shape)}")
    if faces.is_floating_point() or faces.dtype == torch.bool or faces.is_complex():
        raise ShapeError(f"faces must be an integer tensor, got {faces.dtype}")
    if faces.numel() and (int(faces.min()) < 0 or int(faces.max()) >= num_vertices):
        raise ShapeError(f"faces index vertices outside [0, {num_vertices})")
    return faces.to(device=device, dtype=torch.long)


def _rasterize_one(
    verts: torch.Tensor,
    faces: torch.Tensor,
    camera: Camera,
    near: float,
    cull_backfaces: bool,
    max_candidates: int,
) -> Fragments:
    h, w = camera.height, camera.width
    dev = verts.device
    k = camera.K.detach().to(device=dev, dtype=_INTERNAL_DTYPE)
    fx, fy, cx, cy = (float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2]))

    tri = verts.detach().to(_INTERNAL_DTYPE)[faces]  # (F, 3, 3)
    u, v, z, ids, num_whole = _projected(tri, camera, near, cull_backfaces)
    whole = torch.arange(ids.shape[0], device=dev) < num_whole  # not a clipped piece
    pix, frag_z, frag_tri, frag_bary = _scan(u, v, z, h, w, max_candidates)

    # Z-buffer in one pass: the key packs the depth (float32 bits, monotonic for
    # positive floats) above the fragment index, so the minimum is the nearest
    # fragment, ties going to the earlier fragment (the smaller face index).
    bits = frag_z.to(torch.float32).view(torch.int32).to(torch.long)
    key = (bits << 32) | torch.arange(pix.shape[0], device=dev)
    none = torch.iinfo(torch.long).max
    buf = torch.full((h * w,), none, dtype=torch.long, device=dev)
    buf.scatter_reduce_(0, pix, key, reduce="amin")
    mask = buf != none
    fg = torch.nonzero(mask).squeeze(1)
    win = buf.index_select(0, fg) & 0xFFFFFFFF  # winning fragment of each covered pixel
    win_tri = frag_tri.index_select(0, win)
    face_index = torch.full((h * w,), -1, dtype=torch.long, device=dev)
    face_index.index_put_((fg,), ids.index_select(0, win_tri))

    depth = torch.full((h * w,), torch.inf, dtype=verts.dtype, device=dev)
    bary = torch.zeros((h * w, 3), dtype=verts.dtype, device=dev)
    if fg.numel():
        # The scan's perspective-correct barycentrics and depths are exact for whole
        # faces; rays are intersected again where gradients must flow to the vertices,
        # and for pieces of faces clipped at the near plane (their weights refer to the piece).
        grad = verts.requires_grad and torch.is_grad_enabled()
        exact = whole.index_select(0, win_tri) & (not grad)
        if bool(exact.all()):
            depth.index_put_((fg,), frag_z.index_select(0, win).to(verts.dtype))
            bary.index_put_((fg,), frag_bary.index_select(0, win).to(verts.dtype))
        else:
            redo = torch.nonzero(~exact).squeeze(1)
            keep = torch.nonzero(exact).squeeze(1)
            if keep.numel():
                kw = win.index_select(0, keep)
                depth.index_put_((fg[keep],), frag_z.index_select(0, kw).to(verts.dtype))
                bary.index_put_((fg[keep],), frag_bary.index_select(0, kw).to(verts.dtype))
            px = fg.index_select(0, redo)
            ray_x = ((px % w).to(_INTERNAL_DTYPE) - cx) / fx
            ray_y = (torch.div(px, w, rounding_mode="floor").to(_INTERNAL_DTYPE) - cy) / fy
            corner_ids = faces.index_select(0, face_index.index_select(0, px)).reshape(-1)
            corners = verts.to(_INTERNAL_DTYPE).index_select(0, corner_ids).view(-1, 3, 3)
            t, b = _ray_triangle(ray_x, ray_y, corners)  # differentiable in the vertices
            # In place (autograd records it): out-of-place puts copy the full frame.
            depth.index_put_((px,), t.to(verts.dtype))  # rays have unit z: t is the depth
            bary.index_put_((px,), b.to(verts.dtype))
    return Fragments(face_index.view(h, w), depth.view(h, w), bary.view(h, w, 3), mask.view(h, w))


def _projected(tri: torch.Tensor, camera: Camera, near: float, cull_backfaces: bool
               ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, int]:
    """Cull (optionally) and near-clip triangles ``(T, 3, 3)``, then project them (pinhole).

    Returns ``u, v, z`` ``(T', 3)``, the index of each remaining triangle into ``tri``
    ``(T',)`` and the number ``W`` of unclipped ones, first (:func:`_clip_near`).
    """
    ids = torch.arange(tri.shape[0], device=tri.device)
    if cull_backfaces and tri.shape[0]:
        normal = torch.linalg.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        front = (normal * tri[:, 0]).sum(-1) < 0  # normal points back towards the origin
        tri, ids = tri[front], ids[front]
    tri, ids, num_whole = _clip_near(tri, ids, near)
    k = camera.K.detach().to(device=tri.device, dtype=_INTERNAL_DTYPE)
    z = tri[..., 2]
    u = float(k[0, 0]) * tri[..., 0] / z + float(k[0, 2])
    v = float(k[1, 1]) * tri[..., 1] / z + float(k[1, 2])
    return u, v, z, ids, num_whole


def _projected_vertices(verts: torch.Tensor, faces: torch.Tensor, corner_z: torch.Tensor,
                        camera: Camera, cull_backfaces: bool
                        ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """:func:`_projected` of ``B`` meshes wholly in front of the near plane, ``(B, V, 3)``.

    Each vertex is projected once and its corners gathered, and back faces are
    culled in the image: with every corner at ``z > 0`` the projected doubled area
    is ``fx fy det[a, b, c] / (z_a z_b z_c)``, so it is negative exactly when the
    face's normal points back at the camera (``n . a = det[a, b, c] < 0``).
    Returns ``u, v, z`` ``(T, 3)`` and each triangle's index into the ``B F`` faces.
    """
    k = camera.K.detach().to(device=verts.device, dtype=_INTERNAL_DTYPE)
    z = verts[..., 2]
    flat = faces.reshape(-1)
    u = (float(k[0, 0]) * verts[..., 0] / z + float(k[0, 2])).index_select(1, flat).reshape(-1, 3)
    v = (float(k[1, 1]) * verts[..., 1] / z + float(k[1, 2])).index_select(1, flat).reshape(-1, 3)
    if cull_backfaces:
        area = ((u[:, 1] - u[:, 0]) * (v[:, 2] - v[:, 0])
                - (v[:, 1] - v[:, 0]) * (u[:, 2] - u[:, 0]))
        front = torch.nonzero(area * math.copysign(1.0, float(k[0, 0] * k[1, 1])) < 0).squeeze(1)
        return u[front], v[front], corner_z[front], front
    return u, v, corner_z, torch.arange(u.shape[0], device=u.device)


def _clip_near(
    tri: torch.Tensor, ids: torch.Tensor, near: float
) -> tuple[torch.Tensor, torch.Tensor, int]:
    """Clip triangles ``(F, 3, 3)`` to ``z > near``; sub-triangles keep their face id.

    Returns ``(triangles, face ids, W)``: the ``W`` unclipped faces first, in order,
    then the pieces of clipped ones.
    """
    inside = tri[..., 2] > near
    n_in = inside.sum(1)
    whole = n_in == 3
    one, two = n_in == 1, n_in == 2
    if not bool((one | two).any()):
        return tri[whole], ids[whole], int(whole.sum())
    pieces, piece_ids = [tri[whole]], [ids[whole]]
    offsets = torch.arange(3, device=tri.device)
    for sel, special_is_inside in ((one, True), (two, False)):
        if not bool(sel.any()):
            continue
        t, flags = tri[sel], inside[sel]
        special = torch.argmax((flags if special_is_inside else ~flags).to(torch.int8), dim=1)
        order = (special[:, None] + offsets) % 3  # cyclic roll keeps the winding
        t = t.gather(1, order[..., None].expand(-1, -1, 3))
        a, b, c = t[:, 0], t[:, 1], t[:, 2]
        ab, ac = _cut(a, b, near), _cut(a, c, near)
        if special_is_inside:  # keep the corner at A: triangle (A, AB, AC)
            pieces.append(torch.stack([a, ab, ac], dim=1))
            piece_ids.append(ids[sel])
        else:  # cut the corner at A off: quad (AB, B, C, AC) as two triangles
            pieces.append(torch.stack([ab, b, c], dim=1))
            pieces.append(torch.stack([ab, c, ac], dim=1))
            piece_ids += [ids[sel], ids[sel]]
    return torch.cat(pieces), torch.cat(piece_ids), int(whole.sum())


def _cut(p: torch.Tensor, q: torch.Tensor, near: float) -> torch.Tensor:
    """Point where segment ``p -> q`` (``(N, 3)``, one end on each side) crosses ``z = near``."""
    s = (near - p[:, 2:3]) / (q[:, 2:3] - p[:, 2:3])
    out = p + s * (q - p)
    out[:, 2] = near  # exact, and keeps the point strictly in front of the camera
    return out


def _scan(
    u: torch.Tensor,
    v: torch.Tensor,
    z: torch.Tensor,
    h: int,
    w: int,
    max_candidates: int,
    bary: bool = True,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Covered pixels of projected triangles ``(T, 3)``.

    Returns, per fragment: flat pixel index, depth, triangle index (into ``T``)
    and perspective-correct barycentrics ``(M, 3)`` (``(0, 3)`` when not ``bary``).
    """
    dev = u.device
    empty = (torch.empty(0, dtype=torch.long, device=dev),
             torch.empty(0, dtype=_INTERNAL_DTYPE, device=dev),
             torch.empty(0, dtype=torch.long, device=dev),
             torch.empty(0, 3, dtype=_INTERNAL_DTYPE, device=dev))
    if u.shape[0] == 0:
        return empty
    # Pixel bounding boxes, clamped to the image before the integer conversion.
    lo_u = torch.ceil(u.min(1).values.clamp(-1.0, w)).long().clamp_min(0)
    hi_u = torch.floor(u.max(1).values.clamp(-1.0, w)).long().clamp_max(w - 1)
    lo_v = torch.ceil(v.min(1).values.clamp(-1.0, h)).long().clamp_min(0)
    hi_v = torch.floor(v.max(1).values.clamp(-1.0, h)).long().clamp_max(h - 1)
    e1u, e1v = u[:, 1] - u[:, 0], v[:, 1] - v[:, 0]
    e2u, e2v = u[:, 2] - u[:, 0], v[:, 2] - v[:, 0]
    area = e1u * e2v - e1v * e2u  # doubled signed area, square pixels
    keep = (hi_u >= lo_u) & (hi_v >= lo_v) & (area.abs() > MIN_AREA_PX2)
    if not bool(keep.any()):
        return empty
    sel = torch.nonzero(keep).squeeze(1)
    inv = 1.0 / area[sel]
    bw = (hi_u - lo_u + 1)[sel]
    counts = bw * (hi_v - lo_v + 1)[sel]
    # Per-face coefficients, gathered once per candidate pixel (index_select is the fast
    # gather): w1 = a1 du + b1 dv, w2 = a2 du + b2 dv, with (du, dv) = (col + ou, row + ov)
    # the pixel centre relative to vertex 0.
    ou, ov = lo_u[sel] - u[sel, 0], lo_v[sel] - v[sel, 0]
    a1, b1 = e2v[sel] * inv, -e2u[sel] * inv
    a2, b2 = -e1v[sel] * inv, e1u[sel] * inv
    inv_z = (1.0 / z[sel]).unbind(1)
    base = lo_v[sel] * w + lo_u[sel]

    cum = torch.cumsum(counts, 0)
    first = cum - counts  # global index of each face's first candidate
    cum_list = cum.tolist()
    out_pix, out_z, out_face, out_bary = [], [], [], []
    start = 0
    num = int(sel.shape[0])
    while start < num:
        before = cum_list[start - 1] if start else 0
        end = int(torch.searchsorted(cum, before + max_candidates, right=True))
        end = min(max(end, start + 1), num)
        c = counts[start:end]
        total = int(cum_list[end - 1] - before)
        lf = torch.repeat_interleave(torch.arange(start, end, device=dev), c, output_size=total)
        # Position of each candidate inside its face's box, row-major.
        local = torch.arange(before, before + total, device=dev) - first.index_select(0, lf)
        width = bw.index_select(0, lf)
        row = torch.div(local, width, rounding_mode="floor")
        col = local.sub_(row * width)
        del width
        du = col.to(_INTERNAL_DTYPE).add_(ou.index_select(0, lf))
        dv = row.to(_INTERNAL_DTYPE).add_(ov.index_select(0, lf))
        w1 = a1.index_select(0, lf).mul_(du).add_(b1.index_select(0, lf).mul_(dv))
        w2 = a2.index_select(0, lf).mul_(du).add_(b2.index_select(0, lf).mul_(dv))
        del du, dv
        w0 = 1.0 - w1 - w2
        inside = (w0 >= -EDGE_EPS).logical_and_(w1 >= -EDGE_EPS).logical_and_(w2 >= -EDGE_EPS)
        hit = torch.nonzero(inside).squeeze(1)
        f_hit = lf.index_select(0, hit)
        w0, w1, w2 = w0.index_select(0, hit), w1.index_select(0, hit), w2.index_select(0, hit)
        q0 = w0.mul_(inv_z[0].index_select(0, f_hit))
        q1 = w1.mul_(inv_z[1].index_select(0, f_hit))
        q2 = w2.mul_(inv_z[2].index_select(0, f_hit))
        depth = (q0 + q1 + q2).reciprocal_()
        out_z.append(depth)
        if bary:
            out_bary.append(torch.stack([q0, q1, q2], -1).mul_(depth[:, None]))
        out_pix.append(base.index_select(0, f_hit) + row.index_select(0, hit) * w
                       + col.index_select(0, hit))
        out_face.append(sel.index_select(0, f_hit))
        start = end
    return (torch.cat(out_pix), torch.cat(out_z), torch.cat(out_face),
            torch.cat(out_bary) if bary else empty[3])


def _ray_triangle(
    dx: torch.Tensor, dy: torch.Tensor, corners: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Intersect rays ``(dx, dy, 1)`` from the origin with triangles ``(M, 3, 3)``.

    ``dx`` and ``dy`` have shape ``(M,)``. Returns the ray parameter ``t``
    ``(M,)`` and barycentrics ``(M, 3)`` (Moller-Trumbore); the triangles are
    known not to be edge-on to their ray.
    """
    ax, ay, az = corners[:, 0].unbind(1)
    e1x, e1y, e1z = (corners[:, 1] - corners[:, 0]).unbind(1)
    e2x, e2y, e2z = (corners[:, 2] - corners[:, 0]).unbind(1)
    dz = torch.ones_like(dx)
    # Component-wise: much faster than (N, 3) cross products and reductions on CPU.
    px, py, pz = dy * e2z - dz * e2y, dz * e2x - dx * e2z, dx * e2y - dy * e2x  # d x e2
    inv_det = 1.0 / (e1x * px + e1y * py + e1z * pz)
    tx, ty, tz = -ax, -ay, -az  # origin - a
    qx, qy, qz = ty * e1z - tz * e1y, tz * e1x - tx * e1z, tx * e1y - ty * e1x  # t x e1
    b1 = (tx * px + ty * py + tz * pz) * inv_det
    b2 = (dx * qx + dy * qy + dz * qz) * inv_det
    t = (e2x * qx + e2y * qy + e2z * qz) * inv_det
    return t, torch.stack([1.0 - b1 - b2, b1, b2], dim=-1)


def projected_box(vertices: torch.Tensor, camera: Camera, margin: int = 2,
                  near: float = DEFAULT_NEAR) -> tuple[int, int, int, int] | None:
    """Pixel box ``(x0, y0, x1, y1)`` (end exclusive) of a mesh's projection, clipped to the image.

    For rasterising only the part of the image a mesh covers (with
    :meth:`~torchcap.camera.Camera.crop`); pinhole projection, ``margin`` pixels added.

    Args:
        vertices: Camera-frame vertices ``(V, 3)``.
        camera: The camera.
        margin: Pixels added on every side (``>= 0``).
        near: Vertices with ``z <= near`` count as behind the camera.

    Returns:
        The box; the whole image when some vertices are behind the camera and some
        in front (geometry cut at the near plane may reach anywhere); ``None`` when
        every vertex is behind the camera or the box misses the image.
    """
    in_front = vertices[:, 2] > near
    if not bool(in_front.any()):
        return None
    if not bool(in_front.all()):
        return 0, 0, camera.width, camera.height
    k = camera.K.detach().to(vertices)
    u = k[0, 0] * vertices[:, 0] / vertices[:, 2] + k[0, 2]
    v = k[1, 1] * vertices[:, 1] / vertices[:, 2] + k[1, 2]
    x0 = max(0, math.floor(float(u.min())) - margin)
    y0 = max(0, math.floor(float(v.min())) - margin)
    x1 = min(camera.width, math.ceil(float(u.max())) + margin + 1)
    y1 = min(camera.height, math.ceil(float(v.max())) + margin + 1)
    if x1 <= x0 or y1 <= y0:
        return None
    return x0, y0, x1, y1
