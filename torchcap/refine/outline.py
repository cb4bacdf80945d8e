"""The model side of silhouette ICP: the posed template's outline vertices, batched over frames.

A vertex is on the model's outline in a frame when all three hold:

* it is on the **contour generator**: an edge of it joins a face turned towards
  the camera and one turned away (:class:`OutlineMesh` lists each mesh edge's
  two faces once per template);
* it is **visible**: its depth is at most ``depth_tolerance`` behind the
  rasterised surface at its pixel;
* it has a **background pixel beside** its projection in the rasterised
  coverage (within ``radius_px``), so that interior folds and contours seen
  against the body are dropped.

Every test runs on ``(B, V)`` tensors at once, and the z-buffers of all the
frames are filled in one scan by the project's rasteriser
(:func:`~torchcap.render.rasterize.coverage_depth`): no loop over frames. The coverage is rasterised
at ``scale`` of the camera's resolution: the outline's vertices keep their
exact projections, only the choice of which vertices are on it is made on the
coarser grid, and at ``scale = 0.5`` it costs a quarter of the pixels. It is
also rasterised from a decimated copy of the mesh over the same vertices
(:data:`COVERAGE_FACES` faces, :class:`OutlineMesh`), whose outline lies
within a fraction of a pixel of the full mesh's at that scale.

Each outline vertex also gets its 2D outward normal: the image direction of a
small step along its 3D vertex normal.

**The model's own edge.** A vertex that passes these tests need not project onto
the edge of the model's silhouette: the coverage's coarse pixels and the
``radius_px`` test let through vertices up to a few pixels inside it (on the
MakeHuman template at the true pose of a walk, a quarter of them lie more than
1 px inside, 0.9 px on average). Matched to the silhouette's edge as they are,
they pull the model outwards even at the true pose, and the fit moves away from
it. So, with ``edge_px > 0``:

* each vertex gets its **offset** ``d`` to the outline around it
  (:attr:`Outline.offsets`): ``d = -max(0, max_j m . (p_j - p))`` over the outline
  vertices ``j`` (before thinning) within ``edge_px`` of its projection ``p``, at
  most :data:`EDGE_BAND_PX` across its normal ``m``, whose normals lie within
  :data:`EDGE_ANGLE_DEG` of ``m``. The silhouette of a mesh is a polygon whose
  corners are projected outline vertices, so this is the vertex's distance inside
  it, at full resolution. :func:`~torchcap.refine.match.match_outline` matches the
  edge point ``p - d m`` and moves the target by ``d``. (Without the band, a
  normal tilted by a few degrees against the edge counts its neighbours along the
  edge as farther out: the mean residual then comes out +0.1 px instead of -0.3);
* a vertex farther than ``edge_px`` from the contour of the coverage itself
  (:func:`~torchcap.refine.contour.silhouette_contours`, same normal gate) is not
  on the outline: no neighbour reaches the edge from there.

Matched to the template's own rendered silhouettes at the true poses of the
MakeHuman walk of BENCHMARKS.md, the mean signed distance goes from -0.93 px
(vertices as projected) to +0.07 px, and from -0.32 to -0.01 px on the default
template at 854x480; ``tests/refine/test_outline.py`` checks the latter.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import torch

from torchcap.camera.camera import Camera
from torchcap.errors import ShapeError
from torchcap.geometry.mesh import face_normals_and_corners
from torchcap.refine.contour import silhouette_contours
from torchcap.refine.match import FRAME_SPACING_PX, match_outline
from torchcap.render.rasterize import DEFAULT_NEAR, coverage_depth
from torchcap.render.silhouette import (
    contour_generator,
    edge_face_pairs,
    front_facing,
    projection_normals,
)

DEFAULT_SCALE = 0.5
"""Resolution of the coverage used to pick the outline, relative to the camera's."""

DEFAULT_DEPTH_TOLERANCE_M = 0.02
"""An outline vertex may lie this far behind the visible surface at its pixel."""

DEFAULT_RADIUS_PX = 1.5
"""An outline vertex projects within this many (full-resolution) pixels of the background."""

DEFAULT_EDGE_PX = 4.0
"""Reach of an outline vertex's own edge, full-resolution pixels (module doc)."""

EDGE_ANGLE_DEG = 45.0
"""Outline vertices whose normals differ by less than this share an edge (module doc)."""

EDGE_BAND_PX = 2.0
"""Half-width (full-resolution pixels, across its normal) of the band where a vertex's own
edge is sought: a neighbour farther along the edge would count a normal tilted by a few
degrees as depth inside it (module doc)."""

EDGE_NEIGHBOURS = 64
"""Nearest outline vertices searched for a vertex's own edge."""


COVERAGE_FACES = 6000
"""Faces of the decimated copy of the mesh whose rasterisation picks the outline."""


class OutlineMesh(NamedTuple):
    """What :func:`model_outline` needs of a mesh, computed once per template.

    Attributes:
        faces: ``(F, 3)`` the triangles.
        edges: ``(E, 2)`` the mesh edges, once per pair of faces meeting there
            (:func:`~torchcap.render.silhouette.edge_face_pairs`).
        edge_faces: ``(E, 2)`` those two faces.
        vertex_faces: ``(V, D)`` the faces around each vertex, padded with ``F``.
        coverage_faces: ``(F', 3)`` triangles over the same vertices whose
            coverage and depth stand in for the mesh's: the mesh decimated
            (fast-simplification) with its corners snapped to the nearest
            original vertices, or ``faces`` itself when the mesh is small.
    """

    faces: torch.Tensor
    edges: torch.Tensor
    edge_faces: torch.Tensor
    vertex_faces: torch.Tensor
    coverage_faces: torch.Tensor


def _vertex_faces(f: torch.Tensor, num_vertices: int) -> torch.Tensor:
    corner = f.reshape(-1)
    face = torch.arange(f.shape[0]).repeat_interleave(3)
    order = torch.argsort(corner, stable=True)
    corner, face = corner[order], face[order]
    count = torch.bincount(corner, minlength=num_vertices)
    start = torch.cumsum(count, 0) - count
    slot = torch.arange(corner.shape[0]) - start[corner]
    out = torch.full((num_vertices, max(1, int(count.max()))), f.shape[0], dtype=torch.long)
    out[corner, slot] = face
    return out


def _coverage_faces(vertices: torch.Tensor, f: torch.Tensor, target: int) -> torch.Tensor:
    if f.shape[0] <= target:
        return f
    import fast_simplification
    from scipy.spatial import cKDTree

    pts = vertices.detach().double().cpu().numpy()
    small_v, small_f = fast_simplification.simplify(
        pts, f.cpu().numpy().astype(np.int64), target_reduction=1.0 - target / f.shape[0])
    snap = cKDTree(pts).query(small_v)[1]
    g = torch.from_numpy(snap[small_f].astype(np.int64))
    keep = (g[:, 0] != g[:, 1]) & (g[:, 1] != g[:, 2]) & (g[:, 2] != g[:, 0])
    return g[keep] if bool(keep.any()) else f


def outline_mesh(vertices: torch.Tensor, faces: torch.Tensor, *,
                 coverage_faces: int = COVERAGE_FACES) -> OutlineMesh:
    """The :class:`OutlineMesh` of a mesh ``vertices (V, 3)`` (any pose), ``faces (F, 3)``.

    Example:
        >>> m = outline_mesh(torch.rand(4, 3), torch.tensor([[0, 1, 2], [2, 1, 3]]))
        >>> m.edges.tolist(), m.edge_faces.tolist(), m.vertex_faces.tolist()
        ([[1, 2]], [[1, 0]], [[0, 2], [0, 1], [0, 1], [1, 2]])
    """
    f = torch.as_tensor(faces).long()
    if f.dim() != 2 or f.shape[1] != 3 or f.shape[0] == 0:
        raise ShapeError(f"faces must have shape (F, 3) with F > 0, got {tuple(f.shape)}")
    v = torch.as_tensor(vertices)
    if v.dim() != 2 or v.shape[1] != 3 or int(f.max()) >= v.shape[0] or int(f.min()) < 0:
        raise ShapeError(f"vertices must have shape (V, 3) and cover the faces' indices, got "
                         f"{tuple(v.shape)}")
    edges, owners = edge_face_pairs(f)
    return OutlineMesh(f, edges, owners, _vertex_faces(f, v.shape[0]),
                       _coverage_faces(v, f, int(coverage_faces)))


class Outline(NamedTuple):
    """Outline vertices of ``B`` posed frames, padded to the longest.

    Attributes:
        indices: ``(B, M)`` int64 vertex indices (0 where padded).
        pixels: ``(B, M, 2)`` their projections, full-resolution pixels.
        normals: ``(B, M, 2)`` unit 2D outward normals.
        valid: ``(B, M)`` bool: real outline vertices.
        covered: ``(B,)`` bool: frames where the model covers any pixel.
        offsets: ``(B, M)`` signed pixels from each vertex's projection to the
            model's own edge along its normal (negative: inside it; 0 where
            padded; module doc), or ``None``: the vertices are taken as on the edge.
    """

    indices: torch.Tensor
    pixels: torch.Tensor
    normals: torch.Tensor
    valid: torch.Tensor
    covered: torch.Tensor
    offsets: torch.Tensor | None = None

    @property
    def counts(self) -> torch.Tensor:
        """``(B,)`` int64: outline vertices per frame."""
        return self.valid.sum(-1)


def scaled_camera(camera: Camera, scale: float) -> Camera:
    """The pinhole camera of the image resized by ``scale`` (pixel centres kept consistent)."""
    k = camera.K.detach().double().cpu()
    w = max(1, round(camera.width * scale))
    h = max(1, round(camera.height * scale))
    sx, sy = w / camera.width, h / camera.height
    return Camera(float(k[0, 0]) * sx, float(k[1, 1]) * sy, (float(k[0, 2]) + 0.5) * sx - 0.5,
                  (float(k[1, 2]) + 0.5) * sy - 0.5, w, h)


def _vertex_normals(fn: torch.Tensor, vertex_faces: torch.Tensor, frame: torch.Tensor,
                    vertex: torch.Tensor) -> torch.Tensor:
    """Area-weighted unit normals ``(..., 3)`` of ``vertex (...)`` in frames ``frame (...)``.

    ``fn (B, F, 3)`` are the frames' face normals; ``frame`` and ``vertex`` have one shape.
    """
    padded = torch.cat([fn, fn.new_zeros(fn.shape[0], 1, 3)], 1).reshape(-1, 3)
    at = frame[..., None] * (fn.shape[1] + 1) + vertex_faces[vertex]  # (..., D) rows of padded
    out = padded.gather(0, at.reshape(-1, 1).expand(-1, 3)).reshape(*at.shape, 3).sum(-2)
    return out / out.norm(dim=-1, keepdim=True).clamp_min(torch.finfo(fn.dtype).tiny)


def model_outline(vertices: torch.Tensor, mesh: OutlineMesh, camera: Camera, *,
                  scale: float = DEFAULT_SCALE,
                  depth_tolerance: float = DEFAULT_DEPTH_TOLERANCE_M,
                  radius_px: float = DEFAULT_RADIUS_PX,
                  max_vertices: int | None = None,
                  edge_px: float = DEFAULT_EDGE_PX) -> Outline:
    """The outline vertices of ``B`` posed copies of a mesh (module doc).

    Args:
        vertices: Camera-frame vertices ``(B, V, 3)``.
        mesh: :func:`outline_mesh` of the mesh (triangles counter-clockwise
            from outside).
        camera: The camera.
        scale: Resolution of the coverage, ``(0, 1]`` of the camera's.
        depth_tolerance: Metres.
        radius_px: Full-resolution pixels.
        max_vertices: Thin a frame's outline evenly (every ``k``-th vertex in
            index order) to at most this many vertices; ``None``: all.
        edge_px: Full-resolution pixels: the reach of each vertex's own edge
            (module doc); 0 takes every vertex as on it (``offsets`` ``None``).

    Returns:
        :class:`Outline`. Vertices behind the camera or outside the image are
        never on it; a frame whose model is entirely outside has none.

    Raises:
        ShapeError: On bad shapes or options.
    """
    if vertices.dim() != 3 or vertices.shape[-1] != 3:
        raise ShapeError(f"vertices must have shape (B, V, 3), got {tuple(vertices.shape)}")
    if not 0.0 < float(scale) <= 1.0:
        raise ShapeError(f"scale must be in (0, 1], got {scale}")
    if max_vertices is not None and int(max_vertices) < 1:
        raise ShapeError(f"max_vertices must be at least 1, got {max_vertices}")
    if not float(edge_px) >= 0.0:
        raise ShapeError(f"edge_px must be >= 0 (0: no offsets), got {edge_px}")
    v = vertices.detach()
    b, nv = v.shape[:2]
    faces = mesh.faces
    fn, corner = face_normals_and_corners(v, faces)  # (B, F, 3), for the outline's normals too
    gen = contour_generator(v, faces, pairs=(mesh.edges, mesh.edge_faces),
                            front=front_facing(v, faces, normals=fn, corners=corner))

    small = scaled_camera(camera, float(scale))
    # the front faces of a closed mesh cover its whole projection, and are the visible ones
    covered_px, zbuf = coverage_depth(v, mesh.coverage_faces, small, near=DEFAULT_NEAR,
                                      cull_backfaces=True)  # (B, h, w) each
    sk = small.K.to(v)
    z = v[..., 2]
    ahead = z > DEFAULT_NEAR
    zs = torch.where(ahead, z, torch.ones_like(z))
    pix = camera.project(torch.where(ahead[..., None], v, torch.ones_like(v)))
    us = sk[0, 0] * v[..., 0] / zs + sk[0, 2]
    vs = sk[1, 1] * v[..., 1] / zs + sk[1, 2]
    col, row = us.round().long(), vs.round().long()
    inside = ahead & (col >= 0) & (col < small.width) & (row >= 0) & (row < small.height)
    col, row = col.clamp(0, small.width - 1), row.clamp(0, small.height - 1)
    fi, vi = torch.nonzero(gen & inside, as_tuple=True)  # candidates: (frame, vertex)
    r0, c0 = row[fi, vi], col[fi, vi]
    zb = zbuf.reshape(-1)
    hw = small.height * small.width
    visible = z[fi, vi] <= zb[fi * hw + r0 * small.width + c0] + depth_tolerance
    reach = max(1, math.ceil(radius_px * float(scale)))
    bg = ~covered_px.reshape(-1)
    beside = torch.zeros_like(visible)
    for dy in range(-reach, reach + 1):  # a background pixel (or the border) nearby
        for dx in range(-reach, reach + 1):
            rr, cc = r0 + dy, c0 + dx
            off = (rr < 0) | (rr >= small.height) | (cc < 0) | (cc >= small.width)
            at = fi * hw + rr.clamp(0, small.height - 1) * small.width \
                + cc.clamp(0, small.width - 1)
            beside |= off | bg[at]
    keep = torch.zeros_like(gen)
    ok = visible & beside
    keep[fi[ok], vi[ok]] = True
    every = keep.clone() if float(edge_px) > 0.0 else None  # before thinning, for the offsets
    if max_vertices is not None:  # thin evenly (every k-th in vertex order) to at most this
        total = keep.sum(1, keepdim=True)
        stride = torch.div(total + max_vertices - 1, max_vertices, rounding_mode="floor")
        rank = torch.cumsum(keep, 1) - 1
        keep &= (rank % stride.clamp_min(1)) == 0
    counts = keep.sum(1)
    m = max(1, int(counts.max()))
    order = torch.argsort(keep.to(torch.int8), dim=1, descending=True, stable=True)[:, :m]
    valid = torch.arange(m)[None] < counts[:, None]
    idx = torch.where(valid, order, torch.zeros_like(order))
    pts = v.gather(1, idx[..., None].expand(b, m, 3))
    nrm3 = _vertex_normals(fn, mesh.vertex_faces, torch.arange(b)[:, None].expand_as(idx), idx)
    n2 = projection_normals(torch.where(valid[..., None], pts, torch.ones_like(pts)), nrm3, camera)
    px = pix.gather(1, idx[..., None].expand(b, m, 2))
    covered = covered_px.reshape(b, -1).any(1)
    outline = Outline(idx, torch.where(valid[..., None], px, 0.0),
                      torch.where(valid[..., None], n2, 0.0), valid, covered)
    if every is not None:
        ef, ev = torch.nonzero(every, as_tuple=True)
        en = projection_normals(v[ef, ev], _vertex_normals(fn, mesh.vertex_faces, ef, ev),
                                camera)
        offsets = _edge_offsets(outline, ef, pix[ef, ev], en, float(edge_px))
        outline = _near_coverage_edge(outline._replace(offsets=offsets), covered_px, small,
                                      camera, float(edge_px))
    return outline


def _edge_offsets(out: Outline, frame: torch.Tensor, pixels: torch.Tensor, normals: torch.Tensor,
                  radius: float) -> torch.Tensor:
    """``(B, M)`` offsets of ``out``'s vertices to the outline around them (module doc).

    ``frame (P,)``, ``pixels (P, 2)`` and ``normals (P, 2)`` are every outline vertex
    before thinning. The offset of vertex ``k`` is ``-max(0, max_j m_k . (p_j - p_k))``
    over those ``j`` of its frame within ``radius`` pixels, at most :data:`EDGE_BAND_PX`
    across ``m_k``, whose normal lies within :data:`EDGE_ANGLE_DEG` of ``m_k``.
    """
    from scipy.spatial import cKDTree

    fr, sl = torch.nonzero(out.valid, as_tuple=True)
    offsets = torch.zeros(out.valid.shape, dtype=out.pixels.dtype)
    if len(fr) == 0:
        return offsets

    def key(f: torch.Tensor, p: np.ndarray) -> np.ndarray:  # frames apart, as ContourIndex's
        return np.concatenate([p, FRAME_SPACING_PX * f.double().numpy()[:, None]], 1)

    every = pixels.double().numpy()
    q = out.pixels[fr, sl].double().numpy()
    qn = out.normals[fr, sl].double().numpy()
    k = min(EDGE_NEIGHBOURS, len(every))
    dist, at = cKDTree(key(frame, every)).query(key(fr, q), k=k, distance_upper_bound=radius,
                                                workers=torch.get_num_threads())
    row, col = np.nonzero(np.isfinite(dist.reshape(len(q), k)))  # the neighbours found
    j = at.reshape(len(q), k)[row, col]
    m = qn[row]
    step = every[j] - q[row]
    reach = (step * m).sum(-1)  # along m_k
    across = np.abs(step[:, 1] * m[:, 0] - step[:, 0] * m[:, 1])
    ok = (reach > 0.0) & (across <= EDGE_BAND_PX) \
        & ((normals.double().numpy()[j] * m).sum(-1) >= math.cos(math.radians(EDGE_ANGLE_DEG)))
    out_most = np.zeros(len(q))
    np.maximum.at(out_most, row[ok], reach[ok])
    offsets[fr, sl] = torch.from_numpy(-out_most).to(offsets)
    return offsets


def _near_coverage_edge(out: Outline, covered_px: torch.Tensor, small: Camera, camera: Camera,
                        limit: float) -> Outline:
    """``out`` less the vertices farther than ``limit`` pixels from the coverage's own edge."""
    own = silhouette_contours(covered_px.numpy(), border_px=0)
    sx, sy = camera.width / small.width, camera.height / small.height
    pts = own.points.clone()  # coarse pixel centres to full-resolution ones (scaled_camera)
    pts[..., 0] = (pts[..., 0] + 0.5) * sx - 0.5
    pts[..., 1] = (pts[..., 1] + 0.5) * sy - 0.5
    edge = match_outline(out._replace(offsets=None), own._replace(points=pts),
                         normal_angle_deg=EDGE_ANGLE_DEG, max_distance_px=limit, method="kdtree")
    keep = out.valid & edge.matched
    order = torch.argsort(keep.to(torch.int8), dim=1, descending=True, stable=True)
    order = order[:, :max(1, int(keep.sum(1).max()))]  # the kept first, in their order
    valid = keep.gather(1, order)
    pick = order[..., None].expand(*order.shape, 2)
    offsets = out.offsets if out.offsets is not None else out.pixels.new_zeros(out.valid.shape)
    return Outline(torch.where(valid, out.indices.gather(1, order), 0),
                   torch.where(valid[..., None], out.pixels.gather(1, pick), 0.0),
                   torch.where(valid[..., None], out.normals.gather(1, pick), 0.0),
                   valid, out.covered, torch.where(valid, offsets.gather(1, order), 0.0))


__all__ = ["COVERAGE_FACES", "DEFAULT_EDGE_PX", "Outline", "OutlineMesh", "model_outline",
           "outline_mesh", "scaled_camera"]
