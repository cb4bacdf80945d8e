"""A watertight triangle mesh from a visual hull: marching cubes, cleaning, decimation.

:func:`hull_mesh` turns a :class:`~torchcap.scan.hull.Hull` into the template's
surface:

1. The occupancy, cropped to the voxels it holds, is padded by one voxel (plus the
   smoothing's reach) so the surface closes where the hull touches the box, and
   smoothed by a Gaussian of ``smooth_sigma`` voxels (softens the voxel steps).
2. Marching cubes (``skimage.measure.marching_cubes``, Lewiner) at level 0.5, in
   world coordinates (``origin + voxel_size * index``).
3. Cleaning: duplicate vertices merged, degenerate faces dropped, only the
   largest connected component kept (by faces: stray blobs of segmentation noise
   go), holes filled, winding made consistent and outward (positive volume).
4. Quadric decimation (``fast_simplification``) to about ``target_vertices``; the
   result must still be a closed oriented 2-manifold with positive volume, or the
   decimation is retried more gently (lower aggressiveness, then more faces). When
   no attempt stays closed, the undecimated mesh is returned.
"""

from __future__ import annotations

import math

import numpy as np

from torchcap.errors import ShapeError
from torchcap.rig.default_template import closed_manifold_problems
from torchcap.scan.hull import Hull

__all__ = ["DEFAULT_MAX_FILL", "hull_mesh", "is_closed_mesh"]

DEFAULT_MAX_FILL = 0.9
"""A hull filling more than this share of its grid means the box or the masks are wrong."""

_DECIMATION_ATTEMPTS = ((1.0, 7.0), (1.0, 3.0), (1.1, 3.0), (1.25, 1.0), (1.5, 1.0), (2.0, 1.0))
"""(face-count factor, aggressiveness) of the decimation attempts, in order."""


def hull_mesh(
    hull: Hull,
    *,
    target_vertices: int = 10000,
    smooth_sigma: float = 1.0,
    max_fill: float = DEFAULT_MAX_FILL,
) -> tuple[np.ndarray, np.ndarray]:
    """Mesh a visual hull: closed, outward-facing, largest component, decimated.

    Args:
        hull: The carved :class:`~torchcap.scan.hull.Hull`.
        target_vertices: About how many vertices to keep, ``>= 8``; a mesh with fewer
            is not decimated.
        smooth_sigma: Standard deviation of the Gaussian applied to the occupancy
            before marching cubes, in voxels, ``>= 0`` (0: none).
        max_fill: Largest share of the grid the hull may fill, in ``(0, 1]``.

    Returns:
        ``vertices (V, 3)`` float64, world units, and ``faces (F, 3)`` int64,
        counter-clockwise seen from outside (normals point out); the mesh is a
        closed oriented 2-manifold (``trimesh.Trimesh.is_watertight``).

    Raises:
        ShapeError: If the hull is empty or too thin to mesh, or fills more than
            ``max_fill`` of its grid (wrong bounds or all-foreground masks), or an
            argument is out of range.

    Example:
        >>> import numpy as np
        >>> occ = np.zeros((12, 12, 12), dtype=bool)
        >>> occ[3:9, 3:9, 3:9] = True
        >>> hull = Hull(occ, np.zeros(3), 0.1, np.ones(1), np.zeros(1), 0, 0)
        >>> v, f = hull_mesh(hull, target_vertices=200, smooth_sigma=0.0)
        >>> is_closed_mesh(v, f), v.min(0).round(6).tolist(), v.max(0).round(6).tolist()
        (True, [0.25, 0.25, 0.25], [0.85, 0.85, 0.85])
    """
    if not isinstance(hull, Hull):
        raise ShapeError(f"hull must be a torchcap.scan.Hull, got {type(hull).__name__}")
    if not isinstance(target_vertices, (int, np.integer)) or target_vertices < 8:
        raise ShapeError(f"target_vertices must be an integer >= 8, got {target_vertices!r}")
    if not (isinstance(smooth_sigma, (int, float)) and 0.0 <= smooth_sigma < math.inf):
        raise ShapeError(f"smooth_sigma must be a finite number of voxels >= 0, "
                         f"got {smooth_sigma!r}")
    if not (isinstance(max_fill, (int, float)) and 0.0 < max_fill <= 1.0):
        raise ShapeError(f"max_fill must be a share in (0, 1], got {max_fill!r}")
    occ = np.asarray(hull.occupancy)
    if occ.ndim != 3 or min(occ.shape) < 1:
        raise ShapeError(f"hull.occupancy must have shape (X, Y, Z), got {occ.shape}")
    occ = occ > 0.5 if occ.dtype != np.bool_ else occ
    filled = float(occ.mean())
    if filled == 0.0:
        raise ShapeError("the visual hull is empty (no voxel lies inside every silhouette); "
                         "check that the masks mark the person, match the cameras' frames, "
                         "and that the bounds enclose the person")
    if filled > max_fill:
        raise ShapeError(f"the visual hull fills {filled:.0%} of its box, so the silhouettes "
                         "do not carve it; give bounds around the person only and check that "
                         "the masks are not all foreground")

    vertices, faces = _marching_cubes(occ, hull.origin, float(hull.voxel_size),
                                      float(smooth_sigma))
    vertices, faces = _clean(vertices, faces, fill=True)
    if faces.shape[0] == 0 or not is_closed_mesh(vertices, faces):
        raise ShapeError("the visual hull gives no closed surface (too thin for its voxels); "
                         "raise the carving resolution or lower smooth_sigma")
    if vertices.shape[0] > target_vertices:
        vertices, faces = _decimate(vertices, faces, int(target_vertices))
    return vertices, faces


def is_closed_mesh(vertices: np.ndarray, faces: np.ndarray) -> bool:
    """Whether a mesh is a closed oriented 2-manifold with positive volume.

    Every edge has exactly two faces traversed in opposite directions, the faces
    around every vertex form one fan, no vertex is unused, trimesh calls it
    watertight, and its signed volume is positive (normals point out).

    Args:
        vertices: ``(V, 3)`` positions.
        faces: ``(F, 3)`` triangles.

    Returns:
        ``True`` when all of these hold.
    """
    import trimesh

    f = np.asarray(faces, dtype=np.int64)
    v = np.asarray(vertices, dtype=np.float64)
    if f.ndim != 2 or f.shape[0] == 0 or closed_manifold_problems(f, v.shape[0]):
        return False
    mesh = trimesh.Trimesh(v, f, process=False)
    return bool(mesh.is_watertight) and float(mesh.volume) > 0.0


# ----------------------------------------------------------------------- internals
def _marching_cubes(occ: np.ndarray, origin: np.ndarray, size: float, sigma: float
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Level-0.5 surface of the (smoothed) occupancy, in world coordinates."""
    from scipy.ndimage import gaussian_filter
    from skimage.measure import marching_cubes

    idx = np.argwhere(occ)
    lo, hi = idx.min(0), idx.max(0) + 1
    pad = 1 + math.ceil(3.0 * sigma)
    vol = np.pad(occ[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]].astype(np.float32), pad)
    if sigma > 0:
        vol = gaussian_filter(vol, sigma, mode="constant", cval=0.0, truncate=3.0)
    for axis in range(3):  # the outer layer stays outside, so the surface closes
        border = [slice(None)] * 3
        border[axis] = slice(0, 1)
        vol[tuple(border)] = 0.0
        border[axis] = slice(-1, None)
        vol[tuple(border)] = 0.0
    if float(vol.max()) <= 0.5:
        raise ShapeError("the visual hull is too thin to mesh after smoothing; "
                         "lower smooth_sigma or raise the carving resolution")
    verts, faces, _normals, _values = marching_cubes(vol, 0.5, allow_degenerate=False)
    world = np.asarray(origin, dtype=np.float64) + size * (verts.astype(np.float64) + (lo - pad))
    return world, faces.astype(np.int64)


def _clean(vertices: np.ndarray, faces: np.ndarray, *, fill: bool) -> tuple[np.ndarray, np.ndarray]:
    """Merge duplicates, drop degenerate faces, keep the largest component, orient outward."""
    import trimesh

    mesh = trimesh.Trimesh(vertices, faces, process=True)  # merges duplicate vertices
    f = np.asarray(mesh.faces, dtype=np.int64)
    keep = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 2] != f[:, 0])
    area = np.asarray(mesh.area_faces)
    keep &= area > 0.0
    mesh.update_faces(keep)
    if len(mesh.faces) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    labels = trimesh.graph.connected_component_labels(mesh.face_adjacency,
                                                      node_count=len(mesh.faces))
    largest = int(np.bincount(labels).argmax())
    mesh.update_faces(labels == largest)
    mesh.remove_unreferenced_vertices()
    if fill and not mesh.is_watertight:
        trimesh.repair.fill_holes(mesh)
    trimesh.repair.fix_winding(mesh)
    if float(mesh.volume) < 0.0:
        mesh.invert()
    return (np.asarray(mesh.vertices, dtype=np.float64).copy(),
            np.asarray(mesh.faces, dtype=np.int64).copy())


def _decimate(vertices: np.ndarray, faces: np.ndarray, target_vertices: int
              ) -> tuple[np.ndarray, np.ndarray]:
    """Quadric decimation to about ``target_vertices`` that keeps the mesh closed."""
    import fast_simplification

    edges = np.unique(np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]],
                                              faces[:, [2, 0]]]), axis=1), axis=0)
    euler = vertices.shape[0] - edges.shape[0] + faces.shape[0]  # 2 - 2 genus
    target_faces = max(4, 2 * target_vertices - 2 * euler)
    tri = faces.astype(np.int32)
    for factor, agg in _DECIMATION_ATTEMPTS:
        count = int(round(target_faces * factor))
        if count >= faces.shape[0]:
            break
        v, f = fast_simplification.simplify(vertices, tri, target_count=count, agg=agg)
        v, f = _clean(np.asarray(v, dtype=np.float64), np.asarray(f, dtype=np.int64),
                      fill=False)
        if f.shape[0] and is_closed_mesh(v, f):
            return v, f
    return vertices, faces
