"""Limb joints moved onto the limbs' axes, measured on the reconstructed surface.

A 2D joint detector reports landmarks on the body as it sees it: BlazePose's
shoulder sits on top of the shoulder (the acromion), its hips and knees towards
the front of the legs, and triangulation adds a few millimetres of noise. The
template's skeleton wants the joints' centres: inside the limb, on its axis,
where the mesh bends about them. :func:`centre_limb_joints` measures each long
limb segment's axis on the built mesh (the centroids of its cross-sections
between 25 % and 75 % of the way along it, away from the torso and the other
limb, fitted by a line) and moves the segment's joints onto that line,
perpendicularly: how far along the limb each joint sits stays the detector's.

Example:
    >>> import numpy as np
    >>> import trimesh
    >>> tube = trimesh.creation.cylinder(radius=0.05, height=1.0, sections=32)
    >>> v, f = np.asarray(tube.vertices), np.asarray(tube.faces)  # along z
    >>> ends = np.array([[0.0, 0.03, -0.5], [0.0, 0.03, 0.5]])  # off the axis by 3 cm
    >>> axis = limb_axis(v, f, ends[0], ends[1])
    >>> bool(np.abs(axis[0][:2]).max() < 1e-3)
    True
"""

from __future__ import annotations

import numpy as np

from torchcap.errors import ShapeError
from torchcap.rig.joints import JOINT_INDEX, JOINT_NAMES

LIMB_SEGMENTS: tuple[tuple[str, str], ...] = (
    ("left_shoulder", "left_elbow"), ("left_elbow", "left_wrist"),
    ("right_shoulder", "right_elbow"), ("right_elbow", "right_wrist"),
    ("left_hip", "left_knee"), ("left_knee", "left_ankle"),
    ("right_hip", "right_knee"), ("right_knee", "right_ankle"),
)
"""The long limb segments (parent joint, child joint) whose axes are measured."""

KEEP_JOINTS = ("left_hip", "right_hip")
"""Joints left where detected: the hip joint's centre (the femoral head) sits inside the
pelvis, medial to and above the thigh's axis, not on it."""

SECTION_SPAN = (0.25, 0.75)
"""Share of a segment along which its cross-sections are cut (clear of the joints,
where an arm meets the torso or a thigh the other thigh)."""

SECTIONS = 9
"""Cross-sections per segment."""

MAX_RADIUS_RATIO = 0.45
"""Cross-section points farther than this share of the segment's length from the
detected axis are left out (the torso beside the upper arm); and those farther than
half the gap to the other side's limb (the other leg)."""

MAX_SHIFT_RATIO = 0.25
"""Largest move of a joint onto the axis, over the segment's length: more means the
section caught something else (the joint is left where it was)."""


def _other(name: str) -> str:
    """The same joint on the other side."""
    return name.replace("left_", "right_") if name.startswith("left_") else \
        name.replace("right_", "left_")


def _section_centre(vertices: np.ndarray, faces: np.ndarray, point: np.ndarray,
                    direction: np.ndarray, radius: float) -> np.ndarray | None:
    """The centroid of the mesh's outline in a plane (``None`` if it misses the mesh).

    The plane passes through ``point``, normal to ``direction``; only the outline's
    pieces within ``radius`` of ``point`` count (each weighted by its length).
    """
    tri = vertices[faces]  # (F, 3, 3)
    d = (tri - point) @ direction  # (F, 3) signed distances to the plane
    cross = (d.min(1) < 0) & (d.max(1) > 0)
    if not cross.any():
        return None
    tri, d = tri[cross], d[cross]
    pieces = []
    for a, b in ((0, 1), (1, 2), (2, 0)):
        da, db = d[:, a], d[:, b]
        hit = (da < 0) != (db < 0)
        s = np.where(hit, da / np.where(hit, da - db, 1.0), 0.0)
        pieces.append((tri[:, a] + s[:, None] * (tri[:, b] - tri[:, a]), hit))
    ends = []
    for k in range(len(tri)):
        pts = [p[k] for p, h in pieces if h[k]]
        if len(pts) >= 2:
            ends.append((pts[0], pts[1]))
    if not ends:
        return None
    e = np.asarray(ends)  # (S, 2, 3) outline pieces
    mid = e.mean(1)
    keep = np.linalg.norm(mid - point, axis=1) < radius
    if not keep.any():
        return None
    length = np.linalg.norm(e[keep, 1] - e[keep, 0], axis=1)
    if length.sum() <= 0:
        return None
    return np.asarray((mid[keep] * length[:, None]).sum(0) / length.sum())


def limb_axis(vertices: np.ndarray, faces: np.ndarray, start: np.ndarray, end: np.ndarray,
              radius: float | None = None) -> tuple[np.ndarray, np.ndarray] | None:
    """The axis of the limb between two detected joints, measured on the mesh.

    Args:
        vertices: ``(V, 3)`` mesh vertices.
        faces: ``(F, 3)`` triangles.
        start: ``(3,)`` the proximal joint as detected.
        end: ``(3,)`` the distal joint.
        radius: Outline pieces farther than this from the detected axis are left out
            (default :data:`MAX_RADIUS_RATIO` of the segment's length).

    Returns:
        ``(point, direction)`` of the line through the cross-sections' centroids
        (:data:`SECTION_SPAN`, :data:`SECTIONS`), or ``None`` when fewer than three
        sections meet the limb.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    a, b = np.asarray(start, dtype=np.float64), np.asarray(end, dtype=np.float64)
    length = float(np.linalg.norm(b - a))
    if length <= 0:
        return None
    u = (b - a) / length
    r = MAX_RADIUS_RATIO * length if radius is None else min(float(radius),
                                                              MAX_RADIUS_RATIO * length)
    centres = []
    for s in np.linspace(*SECTION_SPAN, SECTIONS):
        c = _section_centre(v, f, a + s * (b - a), u, r)
        if c is not None:
            centres.append(c)
    if len(centres) < 3:
        return None
    c = np.asarray(centres)
    mean = c.mean(0)
    _, _, vt = np.linalg.svd(c - mean)
    direction = vt[0] if np.dot(vt[0], u) >= 0 else -vt[0]
    return mean, direction


def centre_limb_joints(joints: np.ndarray, vertices: np.ndarray, faces: np.ndarray
                       ) -> np.ndarray:
    """The joints ``(16, 3)`` with the limbs' joints moved onto the limbs' axes (module doc).

    Each joint of a :data:`LIMB_SEGMENTS` segment but :data:`KEEP_JOINTS` is projected
    onto the segment's measured axis (:func:`limb_axis`); an elbow or a knee, on two
    segments, takes the mean of its two projections. Joints whose move would exceed
    :data:`MAX_SHIFT_RATIO` of the segment, or whose segment's axis cannot be
    measured, stay where they are; the other joints are returned unchanged.

    Args:
        joints: ``(16, 3)`` detected joints, in the mesh's frame.
        vertices: ``(V, 3)`` the actor's mesh.
        faces: ``(F, 3)`` its triangles.

    Returns:
        ``(16, 3)`` float64 joints.

    Raises:
        ShapeError: On wrong shapes.
    """
    j = np.asarray(joints, dtype=np.float64)
    if j.shape != (16, 3) or np.asarray(vertices).ndim != 2 or np.asarray(faces).ndim != 2:
        raise ShapeError(f"joints must be (16, 3), vertices (V, 3) and faces (F, 3); got "
                         f"{j.shape}, {np.shape(vertices)}, {np.shape(faces)}")
    moves: dict[int, list[np.ndarray]] = {}
    for parent, child in LIMB_SEGMENTS:
        p, c = JOINT_INDEX[parent], JOINT_INDEX[child]
        # the other side's limb is farther than half the gap between the two
        gap = min(float(np.linalg.norm(j[k] - j[JOINT_INDEX[_other(JOINT_NAMES[k])]]))
                  for k in (p, c))
        axis = limb_axis(vertices, faces, j[p], j[c], radius=0.5 * gap)
        if axis is None:
            continue
        point, direction = axis
        length = float(np.linalg.norm(j[c] - j[p]))
        for k in (p, c):
            if JOINT_NAMES[k] in KEEP_JOINTS:
                continue
            on_axis = point + np.dot(j[k] - point, direction) * direction
            if np.linalg.norm(on_axis - j[k]) <= MAX_SHIFT_RATIO * length:
                moves.setdefault(k, []).append(on_axis)
    out = j.copy()
    for k, targets in moves.items():
        out[k] = np.mean(targets, axis=0)
    return out


def place_ankles(joints: np.ndarray, vertices: np.ndarray, *, up: int = 1) -> np.ndarray:
    """The joints ``(16, 3)`` with each ankle at the skeleton's ankle height above its sole.

    The detector's ankle landmark is a poor measure of the ankle joint's height (on
    the synthetic orbits of ``torchcap synth --orbit`` BlazePose puts it 6-7 cm up
    the shin), while the joint's height over the sole is nearly a fixed share of body
    height (:data:`torchcap.rig.joints.REST_PROPORTIONS`, the template's own ankle).
    The sole is the lowest vertex under the foot (within half the gap between the
    ankles, sideways); the body height the mesh's extent along ``up``. The ankle's
    other two coordinates stay as given.

    Args:
        joints: ``(16, 3)`` joints, in the mesh's frame, axis ``up`` pointing up
            (an upright actor).
        vertices: ``(V, 3)`` the actor's mesh.
        up: The vertical axis.

    Returns:
        ``(16, 3)`` float64 joints.

    Raises:
        ShapeError: On wrong shapes.
    """
    from torchcap.rig.joints import REST_PROPORTIONS

    j = np.asarray(joints, dtype=np.float64)
    v = np.asarray(vertices, dtype=np.float64)
    if j.shape != (16, 3) or v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
        raise ShapeError(f"joints must be (16, 3) and vertices (V, 3); got {j.shape}, {v.shape}")
    height = float(v[:, up].max() - v[:, up].min())
    side = [a for a in range(3) if a != up]
    out = j.copy()
    la, ra = JOINT_INDEX["left_ankle"], JOINT_INDEX["right_ankle"]
    gap = float(np.linalg.norm(j[la, side] - j[ra, side]))
    for k in (la, ra):
        near = np.linalg.norm(v[:, side] - j[k, side], axis=1) < max(0.5 * gap, 0.02 * height)
        if not near.any():
            continue
        sole = float(v[near, up].min())
        out[k, up] = sole + REST_PROPORTIONS[JOINT_NAMES[k]][1] * height
    return out


KNEE_UP_THIGH = 0.061
"""BlazePose's knee landmark lies this share of the thigh above the rig's knee.

The median over both legs of the five synthetic walks of ``tools/bench_fit.py --part
refine`` (the default and MakeHuman rigs; BlazePose's 2D knees against the true ones,
along the true thigh, in the frames where the thigh is seen at least 85 % as long as it
gets): 3.7-12.8 %, median 6.1 %."""

HIP_BEYOND_THIGH = 0.021
"""BlazePose's hip landmark lies this share of the thigh beyond the rig's hip (away from
the knee); measured as :data:`KNEE_UP_THIGH` (-3.8 to +4.6 %, median 2.1 %)."""


def leg_joints(joints: np.ndarray) -> np.ndarray:
    """The joints ``(16, 3)`` with BlazePose's hips and knees moved to the rig's.

    Each knee moves away from its hip by :data:`KNEE_UP_THIGH` of the thigh, each hip
    towards its knee by :data:`HIP_BEYOND_THIGH` (both along the detected thigh). The
    other joints are returned unchanged.

    Raises:
        ShapeError: If ``joints`` is not ``(16, 3)``.
    """
    j = np.asarray(joints, dtype=np.float64)
    if j.shape != (16, 3):
        raise ShapeError(f"joints must be (16, 3), got {j.shape}")
    out = j.copy()
    for side in ("left", "right"):
        h, k = JOINT_INDEX[f"{side}_hip"], JOINT_INDEX[f"{side}_knee"]
        thigh = j[k] - j[h]
        out[h] = j[h] + HIP_BEYOND_THIGH * thigh
        out[k] = j[k] + KNEE_UP_THIGH * thigh
    return out


__all__ = ["HIP_BEYOND_THIGH", "KEEP_JOINTS", "KNEE_UP_THIGH", "LIMB_SEGMENTS",
           "centre_limb_joints", "leg_joints", "limb_axis", "place_ankles"]
