"""The embedded procedural default template: a clothed humanoid made from the skeleton.

Nothing is downloaded. The body is a signed-distance field, a smooth union
(polynomial smooth-min) of tapered capsules and ellipsoids placed on the rest
joints of :func:`~torchcap.rig.joints.rest_joints_for_height`, sampled on a
regular grid and turned into a closed, manifold, outward-oriented triangle mesh
by marching tetrahedra (Kuhn six-tetrahedra split of every cube, vertices
welded by grid edge). The mesh is relaxed (tangential umbrella smoothing with
each vertex projected back on the field's zero level), decimated with
``fast_simplification`` to about :data:`TARGET_VERTICES`, relaxed again so the
triangles are well shaped, checked to be a closed manifold, coloured by region
(skin, hair, T-shirt, trousers, shoes) and skinned with bone-heat weights
(:func:`~torchcap.rig.heat_weights.compute_skin_weights`).

Every dimension below is in metres for a body of :data:`REFERENCE_HEIGHT` and
scales linearly with the height. The result is deterministic: the same
arrays bit for bit on every call.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass

import fast_simplification
import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from torchcap.errors import RigError
from torchcap.rig.formats import NATIVE_FORMAT, NATIVE_VERSION
from torchcap.rig.heat_weights import compute_skin_weights
from torchcap.rig.joints import JOINT_INDEX, NUM_PARAMS, floor_offset, rest_joints_for_height

REFERENCE_HEIGHT = 1.75
"""Body height (metres) for which the shape dimensions of this module are written."""

TARGET_VERTICES = 10_000
"""Vertex count the decimation aims at."""

MAX_INFLUENCES = 4
"""Skin influences kept per vertex."""

GRID_SPACING = 0.008
"""Sampling step of the distance field at the reference height (metres)."""

_GRID_PAD_CELLS = 3  # empty cells around the body, so the surface closes inside the grid
_EDGE_T_MIN = 1e-3  # keep welded vertices strictly inside their grid edge
_RELAX_STEP = 0.5  # fraction of the umbrella vector moved per relaxation step
_RELAX_BEFORE = 4  # relaxation steps on the raw marching-tetrahedra mesh
_RELAX_AFTER = 3  # relaxation steps after decimation
_NEWTON_STEPS = 2  # projection steps onto the surface after each relaxation step
_DECIMATION_AGGRESSION = 3.0  # fast_simplification trade-off: lower keeps better triangles
_DECIMATION_RETRIES = 6  # other face targets tried if a decimation breaks manifoldness
_RETRY_FACE_STEP = 16  # change of the face target between retries

# ---------------------------------------------------------------- colours (RGB)
SKIN = (0.87, 0.67, 0.53)
HAIR = (0.22, 0.14, 0.09)
SHIRT = (0.16, 0.38, 0.66)
TROUSERS = (0.20, 0.22, 0.30)
SHOES = (0.13, 0.11, 0.10)
SOLE = (0.85, 0.84, 0.80)


# ================================================================ distance field
Field = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]


@dataclass(frozen=True)
class _Part:
    """One shape of the body: a distance function, its bounding box and its blend."""

    fn: Field  # signed distance (approximate) on broadcast grid axes
    lo: np.ndarray  # (3,) bounding-box corner of the zero set
    hi: np.ndarray  # (3,) opposite corner
    blend: float  # smooth-min radius with what came before


def _smin(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """Polynomial smooth minimum with blend radius ``k`` (exact min where ``|a - b| >= k``)."""
    if k <= 0:
        return np.minimum(a, b)
    h = np.maximum(k - np.abs(a - b), 0.0) / k
    return np.minimum(a, b) - h * h * k * 0.25


def _smax(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """Polynomial smooth maximum (smooth intersection)."""
    return -_smin(-a, -b, k)


def _sphere(c: np.ndarray, r: float) -> _Part:
    """Sphere of radius ``r`` at ``c``."""

    def fn(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
        return np.sqrt((x - c[0]) ** 2 + (y - c[1]) ** 2 + (z - c[2]) ** 2) - r

    return _Part(fn, c - r, c + r, 0.0)


def _ellipsoid(c: np.ndarray, radii: np.ndarray) -> _Part:
    """Ellipsoid, with the usual first-order distance estimate ``k0 (k0 - 1) / k1``."""
    r = np.asarray(radii, dtype=np.float64)

    def fn(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
        qx, qy, qz = (x - c[0]) / r[0], (y - c[1]) / r[1], (z - c[2]) / r[2]
        k0 = np.sqrt(qx * qx + qy * qy + qz * qz)
        k1 = np.sqrt((qx / r[0]) ** 2 + (qy / r[1]) ** 2 + (qz / r[2]) ** 2)
        # At the very centre the estimate is 0 / 0; the centre is inside by min(r).
        return np.where(k1 > 0, k0 * (k0 - 1.0) / np.maximum(k1, 1e-30), -float(r.min()))

    return _Part(fn, c - r, c + r, 0.0)


def _cone(a: np.ndarray, b: np.ndarray, ra: float, rb: float) -> _Part:
    """Tapered capsule: spheres of radius ``ra`` at ``a`` and ``rb`` at ``b``, hull between."""
    ba = b - a
    l2 = float(ba @ ba)
    dr = ra - rb
    a2 = l2 - dr * dr  # > 0: neither end sphere swallows the other
    il2 = 1.0 / l2
    sdr = float(np.sign(dr))

    def fn(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
        px, py, pz = x - a[0], y - a[1], z - a[2]
        t = px * ba[0] + py * ba[1] + pz * ba[2]
        u = t - l2
        qx, qy, qz = px * l2 - ba[0] * t, py * l2 - ba[1] * t, pz * l2 - ba[2] * t
        x2 = qx * qx + qy * qy + qz * qz
        y2 = t * t * l2
        z2 = u * u * l2
        k = sdr * dr * dr * x2
        at_b = np.sign(u) * a2 * z2 > k
        at_a = np.sign(t) * a2 * y2 < k
        side = (np.sqrt(x2 * a2 * il2) + t * dr) * il2 - ra
        return np.where(at_b, np.sqrt(x2 + z2) * il2 - rb,
                        np.where(at_a, np.sqrt(x2 + y2) * il2 - ra, side))

    lo = np.minimum(a - ra, b - rb)
    hi = np.maximum(a + ra, b + rb)
    return _Part(fn, lo, hi, 0.0)


def _with_blend(part: _Part, blend: float) -> _Part:
    """``part`` joined to the body with smooth-min radius ``blend``."""
    return _Part(part.fn, part.lo, part.hi, blend)


def _union(parts: list[_Part], blend: float) -> _Part:
    """Smooth union of several parts as one part (each evaluated on the whole box)."""

    def fn(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
        out = parts[0].fn(x, y, z)
        for p in parts[1:]:
            out = _smin(out, p.fn(x, y, z), blend)
        return out

    lo = np.min([p.lo for p in parts], axis=0)
    hi = np.max([p.hi for p in parts], axis=0)
    return _Part(fn, lo, hi, 0.0)


def _cut_below(part: _Part, floor_y: float, blend: float) -> _Part:
    """Keep ``y <= floor_y`` (``+y`` is down): a flat sole on the floor."""

    def fn(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
        return _smax(part.fn(x, y, z), np.broadcast_to(y - floor_y, np.broadcast_shapes(
            x.shape, y.shape, z.shape)), blend)

    hi = part.hi.copy()
    hi[1] = min(hi[1], floor_y)
    return _Part(fn, part.lo, hi, 0.0)


def _body_parts(height: float) -> list[_Part]:
    """The shapes of the default body, in union order, for a body ``height`` tall.

    Dimensions are written for :data:`REFERENCE_HEIGHT` (metres, body frame:
    ``+x`` the actor's left, ``+y`` down, ``+z`` back; pelvis at the origin)
    and scaled by ``height / REFERENCE_HEIGHT``; positions are offsets from
    the rest joints.
    """
    s = height / REFERENCE_HEIGHT
    rest = np.asarray(rest_joints_for_height(height), dtype=np.float64)

    def joint(name: str) -> np.ndarray:
        return rest[JOINT_INDEX[name]]

    def at(name: str, dx: float = 0.0, dy: float = 0.0, dz: float = 0.0) -> np.ndarray:
        return joint(name) + s * np.array([dx, dy, dz])

    def v(*xyz: float) -> np.ndarray:
        return s * np.array(xyz)

    floor_y = floor_offset(height)
    torso_blend = 0.05 * s
    limb_blend = 0.025 * s
    joint_blend = 0.02 * s
    detail_blend = 0.012 * s
    parts: list[_Part] = [
        # Torso: hips and buttocks, belly, ribcage with chest, shoulder girdle.
        _ellipsoid(at("pelvis", 0.0, -0.010, 0.012), v(0.156, 0.125, 0.108)),
        _with_blend(_ellipsoid(at("pelvis", 0.0, -0.150, -0.004), v(0.146, 0.150, 0.100)),
                    torso_blend),
        _with_blend(_ellipsoid(at("spine", 0.0, -0.085, -0.004), v(0.166, 0.175, 0.112)),
                    torso_blend),
        _with_blend(_ellipsoid(at("spine", 0.0, -0.130, -0.030), v(0.130, 0.090, 0.090)),
                    torso_blend),
        _with_blend(_cone(at("neck", 0.0, 0.035, 0.014), at("left_shoulder", -0.010, -0.012, 0.004),
                          0.064 * s, 0.054 * s), torso_blend),
        _with_blend(_cone(at("neck", 0.0, 0.035, 0.014), at("right_shoulder", 0.010, -0.012, 0.004),
                          0.064 * s, 0.054 * s), torso_blend),
        # Neck and head: skull, jaw and chin, nose, ears, hair volume.
        _with_blend(_cone(at("neck", 0.0, 0.040, 0.012), at("head", 0.0, -0.010, 0.016),
                          0.058 * s, 0.052 * s), limb_blend),
        _with_blend(_ellipsoid(at("head", 0.0, -0.040, 0.004), v(0.078, 0.108, 0.100)),
                    limb_blend),
        _with_blend(_ellipsoid(at("head", 0.0, 0.024, -0.034), v(0.060, 0.062, 0.070)),
                    limb_blend),
        _with_blend(_ellipsoid(at("head", 0.0, 0.060, -0.070), v(0.024, 0.020, 0.022)),
                    detail_blend),
        _with_blend(_ellipsoid(at("head", 0.0, -0.028, -0.100), v(0.013, 0.026, 0.020)),
                    detail_blend),
        _with_blend(_ellipsoid(at("head", 0.0, -0.072, -0.084), v(0.055, 0.014, 0.014)),
                    detail_blend),
        _with_blend(_ellipsoid(at("head", 0.079, -0.030, 0.014), v(0.013, 0.031, 0.019)),
                    detail_blend),
        _with_blend(_ellipsoid(at("head", -0.079, -0.030, 0.014), v(0.013, 0.031, 0.019)),
                    detail_blend),
        _with_blend(_ellipsoid(at("head", 0.0, -0.062, 0.012), v(0.081, 0.096, 0.102)),
                    detail_blend),
    ]
    for side, sign in (("left", 1.0), ("right", -1.0)):
        shoulder, elbow, wrist = (f"{side}_shoulder", f"{side}_elbow", f"{side}_wrist")
        hip, knee, ankle = (f"{side}_hip", f"{side}_knee", f"{side}_ankle")
        parts += [
            # Arm: deltoid, upper arm (T-shirt sleeve), forearm with its muscle belly,
            # flat hand with a thumb.
            _with_blend(_sphere(at(shoulder, sign * 0.010, -0.006, 0.002), 0.058 * s), limb_blend),
            _with_blend(_cone(joint(shoulder), joint(elbow), 0.052 * s, 0.038 * s), limb_blend),
            _with_blend(_cone(joint(elbow), at(wrist, sign * 0.010), 0.038 * s, 0.027 * s),
                        joint_blend),
            _with_blend(_ellipsoid(at(elbow, sign * 0.060, 0.002, 0.0), v(0.085, 0.041, 0.044)),
                        joint_blend),
            _with_blend(_ellipsoid(at(wrist, sign * 0.078, 0.002, 0.0), v(0.088, 0.018, 0.045)),
                        joint_blend),
            _with_blend(_cone(at(wrist, sign * 0.025, 0.000, -0.032),
                              at(wrist, sign * 0.080, 0.004, -0.066), 0.014 * s, 0.011 * s),
                        detail_blend),
            # Leg: thigh, knee, shin with calf (loose trousers), shoe with a flat sole.
            _with_blend(_cone(at(hip, sign * 0.002, -0.020, 0.006), joint(knee),
                              0.075 * s, 0.054 * s), torso_blend),
            _with_blend(_cone(joint(knee), at(ankle, 0.0, 0.000), 0.053 * s, 0.042 * s),
                        joint_blend),
            _with_blend(_ellipsoid(at(knee, 0.0, 0.130, 0.012), v(0.052, 0.120, 0.054)),
                        joint_blend),
            _with_blend(_cut_below(_union([
                _cone(at(ankle, 0.0, 0.016, 0.046), at(ankle, sign * 0.006, 0.024, -0.080),
                      0.054 * s, 0.056 * s),
                _cone(at(ankle, sign * 0.006, 0.024, -0.080),
                      at(ankle, sign * 0.010, 0.036, -0.168), 0.056 * s, 0.046 * s),
            ], joint_blend), floor_y, 0.006 * s), joint_blend),
        ]
    return parts


@dataclass(frozen=True)
class _Grid:
    """A regular grid: axis coordinates and the sampled field, shape ``(nx, ny, nz)``."""

    axes: tuple[np.ndarray, np.ndarray, np.ndarray]
    values: np.ndarray


def _sample_field(parts: list[_Part], spacing: float) -> _Grid:
    """Sample the smooth union of ``parts`` on a grid, each part only near its box.

    Outside a part's box grown by ``reach`` the part is at least ``reach`` away,
    so the field there takes the constant ``reach``; near the surface (and in
    sign everywhere) the result equals the full smooth union.
    """
    max_blend = max(p.blend for p in parts)
    reach = max_blend + 4.0 * spacing
    lo = np.min([p.lo for p in parts], axis=0) - _GRID_PAD_CELLS * spacing
    hi = np.max([p.hi for p in parts], axis=0) + _GRID_PAD_CELLS * spacing
    counts = np.ceil((hi - lo) / spacing).astype(np.int64) + 1
    axes = tuple(lo[k] + spacing * np.arange(counts[k]) for k in range(3))
    values = np.full(tuple(int(c) for c in counts), reach, dtype=np.float64)
    for part in parts:
        i0 = np.clip(np.floor((part.lo - reach - lo) / spacing).astype(np.int64), 0, counts)
        i1 = np.clip(np.ceil((part.hi + reach - lo) / spacing).astype(np.int64) + 1, 0, counts)
        box = tuple(slice(int(a), int(b)) for a, b in zip(i0, i1, strict=True))
        x = axes[0][box[0], None, None]
        y = axes[1][None, box[1], None]
        z = axes[2][None, None, box[2]]
        d = np.minimum(part.fn(x, y, z), reach)
        values[box] = _smin(values[box], d, part.blend)
    return _Grid((axes[0], axes[1], axes[2]), values)


# ============================================================ marching tetrahedra
# Cube corner c has offset (c & 1, (c >> 1) & 1, (c >> 2) & 1). The Kuhn split
# cuts the cube into six tetrahedra along the diagonal 0-7, one per axis order;
# neighbouring cubes cut their shared face along the same diagonal, so the
# tetrahedra form a conforming mesh and the extracted surface is closed.
def _kuhn_tetrahedra() -> np.ndarray:
    tets = []
    for order in itertools.permutations(range(3)):
        c = 0
        path = [c]
        for axis in order:
            c |= 1 << axis
            path.append(c)
        tets.append(path)
    return np.asarray(tets, dtype=np.int64)  # (6, 4) cube-corner ids


_CORNER_OFFSETS = np.array([[c & 1, (c >> 1) & 1, (c >> 2) & 1] for c in range(8)],
                           dtype=np.float64)
_KUHN = _kuhn_tetrahedra()


def _tet_cases() -> dict[tuple[int, int], np.ndarray]:
    """Triangles of every (tetrahedron, inside-code) case, as cube-corner edge pairs.

    Returns:
        ``{(tet, code): (T, 3, 2)}``: ``T`` triangles (1 or 2), each three edges
        given as ``(inside corner, outside corner)``, ordered counter-clockwise
        seen from outside. ``code`` bit ``k`` is set when tet vertex ``k`` is
        inside. Orientation is fixed on the midpoint triangles, which have the
        orientation of the true ones for every crossing inside the edges.
    """
    out: dict[tuple[int, int], np.ndarray] = {}
    for t, tet in enumerate(_KUHN):
        for code in range(1, 15):
            inside = [int(tet[k]) for k in range(4) if code >> k & 1]
            outside = [int(tet[k]) for k in range(4) if not code >> k & 1]
            if len(inside) == 1:
                tris = [[(inside[0], o) for o in outside]]
            elif len(inside) == 3:
                tris = [[(i, outside[0]) for i in inside]]
            else:
                (a, b), (c, d) = inside, outside
                tris = [[(a, c), (a, d), (b, d)], [(a, c), (b, d), (b, c)]]
            away = (_CORNER_OFFSETS[outside].mean(0) - _CORNER_OFFSETS[inside].mean(0))
            fixed = []
            for tri in tris:
                mid = [0.5 * (_CORNER_OFFSETS[i] + _CORNER_OFFSETS[o]) for i, o in tri]
                normal = np.cross(mid[1] - mid[0], mid[2] - mid[0])
                fixed.append(tri if float(normal @ away) > 0 else [tri[0], tri[2], tri[1]])
            out[(t, code)] = np.asarray(fixed, dtype=np.int64)
    return out


_TET_CASES = _tet_cases()


def _marching_tetrahedra(grid: _Grid) -> tuple[np.ndarray, np.ndarray]:
    """Zero level set of a sampled field (inside where negative) as a closed mesh.

    Args:
        grid: Field samples; the boundary layer of the grid must be outside.

    Returns:
        ``(vertices (V, 3), faces (F, 3))``, faces counter-clockwise from outside.
    """
    f = grid.values
    nx, ny, nz = f.shape
    inside = f < 0
    # Active cubes: corners not all on one side.
    any_in = np.zeros((nx - 1, ny - 1, nz - 1), dtype=bool)
    all_in = np.ones_like(any_in)
    for dx, dy, dz in _CORNER_OFFSETS.astype(np.int64):
        corner = inside[dx:nx - 1 + dx, dy:ny - 1 + dy, dz:nz - 1 + dz]
        any_in |= corner
        all_in &= corner
    ci, cj, ck = np.nonzero(any_in & ~all_in)
    base = (ci * ny + cj) * nz + ck  # linear id of corner 0
    offsets = ((_CORNER_OFFSETS[:, 0] * ny + _CORNER_OFFSETS[:, 1]) * nz
               + _CORNER_OFFSETS[:, 2]).astype(np.int64)
    corner_ids = base[:, None] + offsets[None, :]  # (C, 8) linear grid ids
    flat_in = inside.ravel()
    corner_in = flat_in[corner_ids]  # (C, 8)

    edge_lo, edge_hi = [], []
    for t, tet in enumerate(_KUHN):
        code = (corner_in[:, tet] * (1 << np.arange(4))).sum(axis=1)
        for c in range(1, 15):
            cubes = np.nonzero(code == c)[0]
            if cubes.size == 0:
                continue
            tris = _TET_CASES[(t, c)]  # (T, 3, 2)
            ids = corner_ids[cubes]  # (n, 8)
            ends = ids[:, tris]  # (n, T, 3, 2): (inside id, outside id)
            edge_lo.append(ends[..., 0].reshape(-1, 3))
            edge_hi.append(ends[..., 1].reshape(-1, 3))
    inner = np.concatenate(edge_lo)  # (F, 3) grid id of the inside end of each edge
    outer = np.concatenate(edge_hi)
    total = nx * ny * nz
    keys = np.minimum(inner, outer) * total + np.maximum(inner, outer)
    unique, faces = np.unique(keys.ravel(), return_inverse=True)
    faces = faces.reshape(-1, 3).astype(np.int64)
    a, b = unique // total, unique % total
    fv = f.ravel()
    fa, fb = fv[a], fv[b]
    t = np.clip(fa / (fa - fb), _EDGE_T_MIN, 1.0 - _EDGE_T_MIN)

    def position(ids: np.ndarray) -> np.ndarray:
        i, rem = np.divmod(ids, ny * nz)
        j, k = np.divmod(rem, nz)
        return np.stack([grid.axes[0][i], grid.axes[1][j], grid.axes[2][k]], axis=1)

    pa, pb = position(a), position(b)
    return pa + t[:, None] * (pb - pa), faces


# ================================================================ mesh utilities
def _largest_component(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Keep the connected component with the most faces; drop unused vertices."""
    n = vertices.shape[0]
    adj = sp.coo_matrix((np.ones(faces.size), (np.repeat(faces[:, 0], 3), faces.ravel())),
                        shape=(n, n))
    count, labels = connected_components(adj, directed=False)
    if count > 1:
        sizes = np.bincount(labels[faces[:, 0]], minlength=count)
        faces = faces[labels[faces[:, 0]] == int(np.argmax(sizes))]
    used = np.unique(faces)
    remap = np.full(n, -1, dtype=np.int64)
    remap[used] = np.arange(used.size)
    return vertices[used], remap[faces]


def _umbrella(faces: np.ndarray, n: int) -> sp.csr_matrix:
    """Uniform averaging operator: row ``i`` averages the neighbours of vertex ``i``."""
    i = np.concatenate([faces[:, 0], faces[:, 1], faces[:, 2]])
    j = np.concatenate([faces[:, 1], faces[:, 2], faces[:, 0]])
    adj = sp.coo_matrix((np.ones(2 * i.size), (np.concatenate([i, j]), np.concatenate([j, i]))),
                        shape=(n, n)).tocsr()
    adj.data[:] = 1.0  # neighbours once, however many faces share the edge
    degree = np.asarray(adj.sum(axis=1)).ravel()
    return (sp.diags(1.0 / np.maximum(degree, 1.0)) @ adj).tocsr()


def _face_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    tri = vertices[faces]
    return np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])


def _vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    fn = np.repeat(_face_normals(vertices, faces), 3, axis=0)
    idx = faces.ravel()
    n = vertices.shape[0]
    out = np.stack([np.bincount(idx, weights=fn[:, k], minlength=n) for k in range(3)], axis=1)
    return out / np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-30)


def _field_at(grid: _Grid, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The trilinear interpolant of the grid and its exact gradient at ``points (N, 3)``.

    Returns:
        ``(values (N,), gradients (N, 3))``.
    """
    nx, ny, nz = grid.values.shape
    origin = np.array([a[0] for a in grid.axes])
    step = np.array([a[1] - a[0] for a in grid.axes])
    upper = np.array([nx, ny, nz]) - 1 - 1e-6  # stay inside the last cell
    u = np.clip((points - origin) / step, 0.0, upper)
    cell = np.floor(u).astype(np.int64)
    t = u - cell
    base = (cell[:, 0] * ny + cell[:, 1]) * nz + cell[:, 2]
    flat = grid.values.ravel()
    value = np.zeros(points.shape[0])
    grad = np.zeros_like(points)
    for dx, dy, dz in itertools.product((0, 1), repeat=3):
        corner = flat[base + (dx * ny + dy) * nz + dz]
        wx = t[:, 0] if dx else 1.0 - t[:, 0]
        wy = t[:, 1] if dy else 1.0 - t[:, 1]
        wz = t[:, 2] if dz else 1.0 - t[:, 2]
        value += wx * wy * wz * corner
        grad[:, 0] += (1.0 if dx else -1.0) * wy * wz * corner
        grad[:, 1] += (1.0 if dy else -1.0) * wx * wz * corner
        grad[:, 2] += (1.0 if dz else -1.0) * wx * wy * corner
    return value, grad / step


def _project(grid: _Grid, points: np.ndarray, steps: int) -> np.ndarray:
    """Newton steps of ``points (N, 3)`` onto the zero level of the sampled field.

    Each step is at most one grid cell long, so a weak gradient cannot throw a
    vertex away.
    """
    cell = float(min(a[1] - a[0] for a in grid.axes))
    p = points
    for _ in range(steps):
        f, g = _field_at(grid, p)
        delta = (f / np.maximum((g * g).sum(1), 1e-12))[:, None] * g
        length = np.linalg.norm(delta, axis=1, keepdims=True)
        p = p - delta * np.minimum(1.0, cell / np.maximum(length, 1e-30))
    return p


def _relax(grid: _Grid, vertices: np.ndarray, faces: np.ndarray, iterations: int,
           step: float) -> np.ndarray:
    """Tangential umbrella smoothing, each step followed by projection on the surface."""
    avg = _umbrella(faces, vertices.shape[0])
    v = vertices
    for _ in range(iterations):
        n = _vertex_normals(v, faces)
        d = avg @ v - v
        d -= (d * n).sum(1, keepdims=True) * n
        v = _project(grid, v + step * d, _NEWTON_STEPS)
    return v


def closed_manifold_problems(faces: np.ndarray, num_vertices: int) -> list[str]:
    """What stops a triangle mesh from being a closed, oriented 2-manifold.

    Checks that every edge has exactly two faces, traversed in opposite
    directions, that the faces around every vertex form a single fan, and that
    no vertex is unused.

    Args:
        faces: Triangles, shape ``(F, 3)``.
        num_vertices: ``V``.

    Returns:
        Descriptions of the problems found; empty for a closed manifold.
    """
    problems = []
    f = np.asarray(faces, dtype=np.int64)
    nf = f.shape[0]
    if ((f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 2] == f[:, 0])).any():
        problems.append("degenerate faces repeat a vertex")
    src = f.ravel()
    dst = f[:, [1, 2, 0]].ravel()
    directed = src * num_vertices + dst
    uniq, counts = np.unique(directed, return_counts=True)
    if (counts > 1).any():
        problems.append("an edge is traversed twice in one direction (winding or non-manifold)")
    twin_keys = dst * num_vertices + src
    pos = np.searchsorted(uniq, twin_keys)
    pos = np.minimum(pos, uniq.size - 1)
    has_twin = uniq[pos] == twin_keys
    if not has_twin.all():
        problems.append(f"{int((~has_twin).sum())} half-edges have no twin (holes)")
    if np.bincount(src, minlength=num_vertices).min() == 0:
        problems.append("unused vertices")
    if problems:
        return problems
    # Fans: corners (f, k) at the same vertex are linked across each shared edge.
    order = np.argsort(directed)
    twin_half = order[np.searchsorted(directed[order], twin_keys)]  # half-edge id of the twin
    half = np.arange(3 * nf)
    face_of, k_of = half // 3, half % 3
    twin_face, twin_k = twin_half // 3, twin_half % 3
    # Half-edge (f, k) runs corner k -> k+1; its twin (g, m) runs m -> m+1 backwards,
    # so corner k of f and corner m+1 of g sit on the same vertex, and so do k+1 and m.
    c1 = face_of * 3 + k_of
    c2 = twin_face * 3 + (twin_k + 1) % 3
    graph = sp.coo_matrix((np.ones(half.size), (c1, c2)), shape=(3 * nf, 3 * nf))
    fans, _ = connected_components(graph, directed=False)
    if fans != num_vertices:
        problems.append(f"{fans - num_vertices} vertices are pinched (several face fans)")
    return problems


def _decimate(vertices: np.ndarray, faces: np.ndarray, target_vertices: int
              ) -> tuple[np.ndarray, np.ndarray]:
    """Quadric decimation to about ``target_vertices``, keeping a closed manifold.

    Raises:
        RuntimeError: If no face target tried gives a closed manifold (a bug).
    """
    target_faces = 2 * target_vertices - 4  # Euler: F = 2V - 4 for a closed genus-0 mesh
    for attempt in range(_DECIMATION_RETRIES):
        count = target_faces + attempt * _RETRY_FACE_STEP
        v, f = fast_simplification.simplify(vertices, faces.astype(np.int32), target_count=count,
                                            agg=_DECIMATION_AGGRESSION)
        v, f = _largest_component(np.asarray(v, dtype=np.float64), np.asarray(f, dtype=np.int64))
        if not closed_manifold_problems(f, v.shape[0]):
            return v, f
    raise RuntimeError("decimation of the default template did not give a closed manifold")


# ======================================================================= colours
def _ramp(x: np.ndarray, width: float) -> np.ndarray:
    """0 below ``-width / 2``, 1 above ``width / 2``, linear between: a soft colour edge."""
    return np.clip(0.5 + x / width, 0.0, 1.0)


def _vertex_colors(vertices: np.ndarray, height: float) -> np.ndarray:
    """RGB per vertex by region: skin, hair, T-shirt, trousers, shoes with a sole.

    Args:
        vertices: Rest vertices, shape ``(V, 3)``.
        height: Body height in metres.

    Returns:
        Colours in ``[0, 1]``, shape ``(V, 3)``, float32.
    """
    s = height / REFERENCE_HEIGHT
    rest = np.asarray(rest_joints_for_height(height), dtype=np.float64)
    x, y, z = vertices[:, 0], vertices[:, 1], vertices[:, 2]
    ax = np.abs(x)
    head = rest[JOINT_INDEX["head"]]
    neck = rest[JOINT_INDEX["neck"]]
    shoulder = rest[JOINT_INDEX["left_shoulder"]]
    elbow = rest[JOINT_INDEX["left_elbow"]]
    pelvis = rest[JOINT_INDEX["pelvis"]]
    floor_y = floor_offset(height)
    edge = 0.012 * s  # width of the soft colour edges

    def paint(colors: np.ndarray, alpha: np.ndarray, rgb: tuple[float, float, float]) -> None:
        colors += alpha[:, None] * (np.asarray(rgb) - colors)

    colors = np.tile(np.asarray(SKIN, dtype=np.float64), (vertices.shape[0], 1))
    # T-shirt: below a crew neckline (lower in front), down to the hips, and
    # short sleeves to a little past the middle of the upper arm.
    sleeve_end = shoulder[0] + 0.55 * (elbow[0] - shoulder[0])
    collar_y = neck[1] + s * (0.030 + 0.035 * np.clip(-z / (0.06 * s), 0.0, 1.0))
    neck_radius = np.hypot(x, z - 0.012 * s)
    shoulder_top = _ramp(neck_radius - 0.072 * s, edge) * _ramp(y - (neck[1] - 0.030 * s), edge)
    below_collar = np.maximum(_ramp(y - collar_y, edge), shoulder_top)
    hem = pelvis[1] + 0.030 * s
    shirt = below_collar * _ramp(sleeve_end - ax, edge) * _ramp(hem - y, edge)
    paint(colors, shirt, SHIRT)
    # Trousers from the hem down; shoes with a light sole band.
    paint(colors, _ramp(y - hem, edge), TROUSERS)
    paint(colors, _ramp(y - (floor_y - 0.088 * s), edge), SHOES)
    paint(colors, _ramp(y - (floor_y - 0.014 * s), 0.5 * edge), SOLE)
    # Hair: the top and back of the skull, above a hairline that runs from the
    # forehead over the ears (sideburns) to the nape.
    rel_y = y - head[1]
    rel_z = z - head[2]
    front = np.clip(-rel_z / (0.09 * s), 0.0, 1.0)  # 0 at the ears, 1 at the face
    hairline = np.where(rel_z < 0.0, -0.030 * s - 0.045 * s * front,
                        -0.030 * s + 0.070 * s * np.clip(rel_z / (0.09 * s), 0.0, 1.0))
    hair = _ramp(hairline - rel_y, edge) * _ramp(0.1 * s - ax, edge)
    hair *= _ramp(neck[1] - 0.02 * s - y, edge)
    paint(colors, hair, HAIR)
    return np.clip(colors, 0.0, 1.0).astype(np.float32)


# ==================================================================== the build
def build_default_mesh(height: float) -> tuple[np.ndarray, np.ndarray]:
    """The default body surface, without skinning or colours.

    Args:
        height: Body height in metres.

    Returns:
        ``(vertices (V, 3) float64, faces (F, 3) int64)`` of a closed manifold,
        counter-clockwise seen from outside, body frame, pelvis at the origin.

    Raises:
        RigError: If ``height`` is not a positive finite number.
    """
    if not (np.isfinite(height) and height > 0):
        raise RigError(f"height must be a positive number of metres, got {height!r}")
    s = height / REFERENCE_HEIGHT
    grid = _sample_field(_body_parts(height), GRID_SPACING * s)
    verts, faces = _marching_tetrahedra(grid)
    verts, faces = _largest_component(verts, faces)
    verts = _relax(grid, verts, faces, _RELAX_BEFORE, _RELAX_STEP)
    verts, faces = _decimate(verts, faces, TARGET_VERTICES)
    verts = _relax(grid, verts, faces, _RELAX_AFTER, _RELAX_STEP)
    return verts, faces


def build_default_arrays(height: float) -> dict[str, np.ndarray]:
    """Native-format arrays of the default template (see ``Template.to_arrays``).

    Args:
        height: Body height in metres (floor to top of head).

    Returns:
        ``format``, ``version``, ``name``, ``vertices (V, 3)`` float32,
        ``faces (F, 3)`` int64, ``rest_joints (16, 3)`` float32,
        ``skin_indices (V, 4)`` int64, ``skin_weights (V, 4)`` float32 and
        ``vertex_colors (V, 3)`` float32.

    Raises:
        RigError: If ``height`` is not a positive finite number.
    """
    height = float(height)
    verts, faces = build_default_mesh(height)
    rest = np.asarray(rest_joints_for_height(height), dtype=np.float64)
    dense = compute_skin_weights(verts, faces, rest)
    order = np.argsort(-dense, axis=1, kind="stable")[:, :MAX_INFLUENCES]
    top = np.take_along_axis(dense, order, axis=1)
    top = top / top.sum(axis=1, keepdims=True)
    return {
        "format": np.asarray(NATIVE_FORMAT),
        "version": np.asarray(NATIVE_VERSION),
        "name": np.asarray("default"),
        "vertices": verts.astype(np.float32),
        "faces": faces.astype(np.int64),
        "rest_joints": rest.astype(np.float32),
        "skin_indices": order.astype(np.int64),
        "skin_weights": top.astype(np.float32),
        "vertex_colors": _vertex_colors(verts, height),
        "bind_params": np.zeros(NUM_PARAMS, dtype=np.float32),  # modelled in the T-pose
    }
