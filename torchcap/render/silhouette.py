"""Model silhouettes for silhouette ICP and trimaps: boundary vertices and the skeleton mask.

* :func:`boundary_vertices`: mesh vertices on the visible outer silhouette of the
  posed model, their pixels and their 2D outward normals (the model side of
  silhouette ICP).
* :func:`skeleton_mask`: bones drawn as capsules of a given pixel radius (mask
  ``R`` of the GrabCut trimap).

Pixel conventions as in docs/conventions.md (pixel centres at integer coordinates).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import cv2
import numpy as np
import torch

from torchcap._checks import check_last_dims
from torchcap.camera import Camera
from torchcap.errors import ShapeError
from torchcap.geometry.mesh import face_normals_and_corners, vertex_normals
from torchcap.render.rasterize import Fragments, rasterize
from torchcap.rig.joints import PARENTS

DEFAULT_DEPTH_TOLERANCE_M = 0.02
"""A boundary vertex may lie this far behind the visible surface at its pixel."""

DEFAULT_BOUNDARY_RADIUS_PX = 1.5
"""A boundary vertex projects within this distance of a background pixel."""


class BoundaryVertices(NamedTuple):
    """Visible silhouette vertices of a posed mesh.

    Attributes:
        indices: Vertex indices, shape ``(M,)``, int64.
        pixels: Their projections, shape ``(M, 2)``.
        normals: Unit 2D outward normals of the silhouette there, shape ``(M, 2)``.
    """

    indices: torch.Tensor
    pixels: torch.Tensor
    normals: torch.Tensor


def edge_face_pairs(faces: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The faces that meet at each mesh edge, paired: what :func:`contour_generator` compares.

    Args:
        faces: Triangles, shape ``(F, 3)``.

    Returns:
        ``edges (E, 2)`` (vertex indices, sorted) and ``faces (E, 2)``: two faces
        sharing that edge. An edge of ``k`` faces gives ``k - 1`` pairs, of faces
        adjacent in index order; a border edge gives none.

    Example:
        >>> e, f = edge_face_pairs(torch.tensor([[0, 1, 2], [2, 1, 3]]))
        >>> e.tolist(), f.tolist()
        ([[1, 2]], [[1, 0]])
    """
    f = torch.as_tensor(faces).long()
    if f.dim() != 2 or f.shape[1] != 3:
        raise ShapeError(f"faces must have shape (F, 3), got {tuple(f.shape)}")
    edges = torch.cat([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]).sort(dim=1).values  # (3F, 2)
    owner = torch.arange(f.shape[0], device=f.device).repeat(3)
    key = edges[:, 0] * (int(f.max()) + 1 if f.numel() else 1) + edges[:, 1]
    order = torch.argsort(key, stable=True)
    key, edges, owner = key[order], edges[order], owner[order]
    same = key[1:] == key[:-1]
    return edges[1:][same], torch.stack([owner[:-1][same], owner[1:][same]], -1)


def front_facing(vertices: torch.Tensor, faces: torch.Tensor, *,
                 normals: torch.Tensor | None = None,
                 corners: torch.Tensor | None = None) -> torch.Tensor:
    """Faces whose normal points back at the camera centre, ``(..., F)`` bool.

    Args:
        vertices: Camera-frame vertices, ``(..., V, 3)``.
        faces: ``(F, 3)``, counter-clockwise from outside.
        normals: Their :func:`~torchcap.geometry.mesh.face_normals`, when computed already.
        corners: Each face's first corner ``(..., F, 3)``, when gathered already
            (:func:`~torchcap.geometry.mesh.face_normals_and_corners`, with ``normals``).
    """
    if normals is None:
        normals, corners = face_normals_and_corners(vertices, faces)
    elif corners is None:
        corners = vertices.index_select(-2, faces[:, 0])
    return (normals * corners).sum(-1) < 0  # any point of the face's plane


def contour_generator(vertices: torch.Tensor, faces: torch.Tensor, *,
                      pairs: tuple[torch.Tensor, torch.Tensor] | None = None,
                      normals: torch.Tensor | None = None,
                      front: torch.Tensor | None = None) -> torch.Tensor:
    """Vertices on mesh edges between a front-facing and a back-facing face.

    Facing is seen from the camera centre (the origin of the camera frame): a
    face is front-facing when its normal points back at the origin.

    Args:
        vertices: Camera-frame vertices, shape ``(..., V, 3)``.
        faces: Triangles, shape ``(F, 3)``, counter-clockwise from outside.
        pairs: :func:`edge_face_pairs` of ``faces``, when computed already.
        normals: :func:`~torchcap.geometry.mesh.face_normals` of ``vertices``,
            ``(..., F, 3)``, when computed already.
        front: Which faces are front-facing, ``(..., F)`` bool, when computed
            already (:func:`front_facing`); ``normals`` is then not used.

    Returns:
        Boolean mask over vertices, shape ``(..., V)``.
    """
    check_last_dims(vertices, (3,), "vertices")
    edges, owners = pairs if pairs is not None else edge_face_pairs(faces)
    if front is None:
        front = front_facing(vertices, faces, normals=normals)
    flip = front[..., owners[:, 0]] != front[..., owners[:, 1]]  # (..., E)
    lead = flip.shape[:-1]
    flat = flip.reshape(-1, flip.shape[-1])
    out = torch.zeros(flat.shape[0], vertices.shape[-2], dtype=torch.bool, device=vertices.device)
    rows = torch.arange(flat.shape[0], device=flat.device)[:, None].expand_as(flat)
    for side in (0, 1):
        out[rows[flat], edges[:, side].expand_as(flat)[flat]] = True
    return out.reshape(*lead, vertices.shape[-2])


def projection_normals(
    points: torch.Tensor, normals: torch.Tensor, camera: Camera
) -> torch.Tensor:
    """Unit image direction ``(..., 2)`` of a small step along ``normals`` at ``points (..., 3)``.

    ``J_proj @ n`` (pinhole), normalised: the 2D outward normal of a silhouette vertex.
    """
    k = camera.K.to(points)
    x, y, z = points.unbind(-1)
    nx, ny, nz = normals.unbind(-1)
    du = k[0, 0] * (nx / z - x * nz / (z * z))
    dv = k[1, 1] * (ny / z - y * nz / (z * z))
    d = torch.stack([du, dv], -1)
    return d / d.norm(dim=-1, keepdim=True).clamp_min(torch.finfo(d.dtype).tiny)


def boundary_vertices(
    vertices: torch.Tensor,
    faces: torch.Tensor,
    camera: Camera,
    *,
    fragments: Fragments | None = None,
    depth_tolerance: float = DEFAULT_DEPTH_TOLERANCE_M,
    radius_px: float = DEFAULT_BOUNDARY_RADIUS_PX,
) -> BoundaryVertices:
    """Vertices of the posed mesh that lie on its visible outer silhouette.

    A vertex qualifies when it is on the contour generator (:func:`contour_generator`),
    passes the depth test at its pixel (no closer surface hides it by more than
    ``depth_tolerance``) and projects within ``radius_px`` of the background, so
    interior folds and hidden contours are dropped. Its normal is the image
    direction of its 3D vertex normal, which points out of the silhouette.

    Args:
        vertices: Camera-frame vertices, shape ``(V, 3)``, in front of the camera.
        faces: Triangles, shape ``(F, 3)``.
        camera: The camera.
        fragments: The mesh's rasterisation, if already computed.
        depth_tolerance: Metres.
        radius_px: Pixels.

    Returns:
        :class:`BoundaryVertices`.
    """
    check_last_dims(vertices, (3,), "vertices")
    if vertices.dim() != 2:
        raise ShapeError(f"vertices must have shape (V, 3), got {tuple(vertices.shape)}")
    frags = fragments if fragments is not None else rasterize(vertices, faces, camera)
    cand = torch.nonzero(contour_generator(vertices, faces) & (vertices[:, 2] > 0))[:, 0]
    pix = camera.project(vertices[cand])
    col = pix[:, 0].round().long()
    row = pix[:, 1].round().long()
    inside = (col >= 0) & (col < camera.width) & (row >= 0) & (row < camera.height)
    cand, pix, col, row = cand[inside], pix[inside], col[inside], row[inside]
    depth = frags.depth.to(vertices.dtype)[row, col]
    visible = vertices[cand, 2] <= depth + depth_tolerance
    mask = frags.mask.detach().cpu().numpy().astype(np.uint8)
    # distance of each foreground pixel to the nearest background pixel centre
    dist = cv2.distanceTransform(mask, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    near_edge = torch.as_tensor(dist, device=vertices.device)[row, col] <= radius_px
    keep = visible & near_edge
    idx = cand[keep]
    normals3d = vertex_normals(vertices, faces)[idx]
    normals2d = projection_normals(vertices[idx], normals3d, camera)
    return BoundaryVertices(indices=idx, pixels=pix[keep], normals=normals2d)


def skeleton_mask(
    joints2d: torch.Tensor,
    size: tuple[int, int],
    radius_px: float,
    *,
    parents: Sequence[int] = PARENTS,
    valid: torch.Tensor | None = None,
) -> torch.Tensor:
    """Rasterise bones as capsules: pixels within ``radius_px`` of a bone segment.

    Args:
        joints2d: Joint pixels, shape ``(J, 2)``.
        size: ``(W, H)`` of the mask.
        radius_px: Capsule radius in pixels, positive.
        parents: Parent index per joint (``-1`` for the root); one bone per child.
        valid: Optional ``(J,)`` bool; bones touching an invalid joint are skipped.

    Returns:
        Mask, shape ``(H, W)``, bool.
    """
    check_last_dims(joints2d, (2,), "joints2d")
    if joints2d.dim() != 2 or joints2d.shape[0] != len(parents):
        raise ShapeError(
            f"joints2d must have shape ({len(parents)}, 2), got {tuple(joints2d.shape)}"
        )
    w, h = int(size[0]), int(size[1])
    if w <= 0 or h <= 0:
        raise ShapeError(f"size must be a positive (W, H), got {size}")
    if not radius_px > 0:
        raise ShapeError(f"radius_px must be positive, got {radius_px}")
    j = joints2d.detach().double().cpu()
    ok = torch.ones(len(parents), dtype=torch.bool) if valid is None else valid.bool().cpu()
    out = torch.zeros(h, w, dtype=torch.bool)
    r = float(radius_px)
    for child, parent in enumerate(parents):
        if parent < 0 or not bool(ok[child] and ok[parent]):
            continue
        a, b = j[parent], j[child]
        if not bool(torch.isfinite(a).all() and torch.isfinite(b).all()):
            continue
        (ax, ay), (bx, by) = a.tolist(), b.tolist()
        x0 = max(math.floor(min(ax, bx) - r), 0)
        x1 = min(math.ceil(max(ax, bx) + r), w - 1)
        y0 = max(math.floor(min(ay, by) - r), 0)
        y1 = min(math.ceil(max(ay, by) + r), h - 1)
        if x0 > x1 or y0 > y1:
            continue
        ys, xs = torch.meshgrid(
            torch.arange(y0, y1 + 1, dtype=torch.float64),
            torch.arange(x0, x1 + 1, dtype=torch.float64),
            indexing="ij",
        )
        p = torch.stack([xs, ys], -1)
        ab = b - a
        t = ((p - a) @ ab / (ab @ ab).clamp_min(1e-12)).clamp(0.0, 1.0)
        d = (p - a - t[..., None] * ab).norm(dim=-1)
        out[y0 : y1 + 1, x0 : x1 + 1] |= d <= r
    return out.to(joints2d.device)
