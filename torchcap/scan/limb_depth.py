"""The depth of near-horizontal limbs, which an orbit's silhouettes cannot carve.

A camera circling a still actor looks at them from (nearly) one horizontal plane.
A limb that lies in that plane, an arm of a T-pose, is seen by every view as a
band across the image: the views bound its extent along the vertical (its
thickness in each image) but, apart from the few views along the arm (where it
falls inside the torso's outline), none bounds its extent along the horizontal
direction across it. The visual hull keeps that extent as wide as the torso
allows: measured on the MakeHuman orbit (``tools/bench_template.py``), the upper
arm's hull was 60 mm tall but 140-160 mm deep, where the true arm is about 70 by
75 mm.

:func:`limit_limb_depth` gives such limbs a plausible depth. For each long arm
segment (shoulder to elbow, elbow to wrist) whose axis ``a`` is within
:data:`MAX_TILT_DEG` of the horizontal, the carved direction is ``u``, the up
axis made perpendicular to ``a``, and the uncarved one ``w = a x u``. The
segment's vertices (those nearer to it than to any other bone, and within
:data:`MAX_RADIUS_RATIO` of its length from it) are cut into
:data:`SECTIONS` slices along it; in each slice, an extent along ``w`` more than
:data:`MAX_ASPECT` times the extent along ``u`` is scaled down to it, about the
slice's middle. Limbs' cross-sections are close to round (their depth over their
height is about 1.0-1.2 along an arm, more only at the shoulder, where the
scaling fades in; the hand, wide and flat, is left alone). The scale is
interpolated between slices and fades in with the tilt (none at
:data:`MAX_TILT_DEG`), so vertical limbs (legs, A-pose arms that views from all
around do carve) are not touched.

Example:
    >>> import numpy as np
    >>> from torchcap.rig.joints import JOINT_INDEX as J
    >>> t = np.linspace(0.2, 0.6, 40)
    >>> ang = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    >>> tt, aa = np.meshgrid(t, ang)  # an arm along +x, 6 cm tall, 16 cm deep
    >>> arm = np.stack([tt.ravel(), 1.4 + 0.03 * np.sin(aa.ravel()),
    ...                 0.08 * np.cos(aa.ravel())], axis=1)
    >>> joints = np.zeros((16, 3)); joints[:, 1] = 1.0
    >>> joints[J["left_shoulder"]] = [0.15, 1.4, 0]
    >>> joints[J["left_elbow"]] = [0.40, 1.4, 0]
    >>> joints[J["left_wrist"]] = [0.62, 1.4, 0]
    >>> out = limit_limb_depth(arm, joints)
    >>> mid = np.abs(arm[:, 0] - 0.5) < 0.03
    >>> round(float(np.ptp(out[mid, 2]) / np.ptp(out[mid, 1])), 2)
    1.2
"""

from __future__ import annotations

import math

import numpy as np

from torchcap.errors import ShapeError
from torchcap.rig.heat_weights import BoneSegments, point_segment_distances
from torchcap.rig.joints import JOINT_INDEX, PARENTS

__all__ = ["ARM_SEGMENTS", "MAX_ASPECT", "MAX_RADIUS_RATIO", "MAX_TILT_DEG", "SECTIONS",
           "limit_limb_depth"]

ARM_SEGMENTS: tuple[tuple[str, str, tuple[float, float], tuple[float, float]], ...] = (
    ("left_shoulder", "left_elbow", (0.2, 0.4), (1.0, 1.0)),
    ("left_elbow", "left_wrist", (0.0, 0.0), (0.85, 1.0)),
    ("right_shoulder", "right_elbow", (0.2, 0.4), (1.0, 1.0)),
    ("right_elbow", "right_wrist", (0.0, 0.0), (0.85, 1.0)),
)
"""``(proximal, distal, fade in, fade out)``: the prior's weight rises from 0 to 1 over
the fade-in span of the segment (0 at the start, 1 at the end) and falls back to 0
over the fade-out span: in past the deltoid and armpit, out before the hand."""

MAX_ASPECT = 1.2
"""Largest depth over height of a limb's cross-section."""

MAX_TILT_DEG = 45.0
"""Segments steeper than this (from the horizontal) are left alone; the prior's weight
falls from 1 (horizontal) to 0 here, as ``cos^2`` of the tilt, rescaled."""

MAX_RADIUS_RATIO = 0.45
"""Vertices farther than this share of the segment's length from it are not the limb's."""

SECTIONS = 10
"""Slices per segment."""

MIN_SECTION_VERTICES = 8
"""A slice with fewer vertices keeps its shape (its scale is interpolated)."""


def limit_limb_depth(vertices: np.ndarray, joints: np.ndarray, *,
                     up: np.ndarray | None = None,
                     max_aspect: float = MAX_ASPECT) -> np.ndarray:
    """Near-horizontal arms' uncarved depth limited to ``max_aspect`` times their height.

    Args:
        vertices: ``(V, 3)`` the reconstructed mesh, metres, in a frame where ``up`` is up.
        joints: ``(16, 3)`` its joints (:data:`~torchcap.rig.joints.JOINT_NAMES` order),
            same frame.
        up: ``(3,)`` the orbit's axis (default ``+y``).
        max_aspect: Largest depth over height, ``>= 1``.

    Returns:
        ``(V, 3)`` float64: the vertices, those of the near-horizontal arm segments moved
        along the segment's uncarved direction (module doc); the others unchanged.

    Raises:
        ShapeError: If a shape is wrong, a value is not finite, ``up`` is zero or
            ``max_aspect < 1``.
    """
    v = np.asarray(vertices, dtype=np.float64)
    j = np.asarray(joints, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 3:
        raise ShapeError(f"vertices must be (V, 3), got {v.shape}")
    if j.shape != (16, 3):
        raise ShapeError(f"joints must be (16, 3), got {j.shape}")
    if not (np.isfinite(v).all() and np.isfinite(j).all()):
        raise ShapeError("vertices and joints must be finite")
    axis_up = np.array([0.0, 1.0, 0.0]) if up is None else np.asarray(up, dtype=np.float64)
    if axis_up.shape != (3,) or not np.isfinite(axis_up).all() or np.linalg.norm(axis_up) < 1e-9:
        raise ShapeError(f"up must be a finite non-zero (3,) vector, got {axis_up!r}")
    if not (isinstance(max_aspect, (int, float)) and math.isfinite(max_aspect)
            and max_aspect >= 1.0):
        raise ShapeError(f"max_aspect must be a number >= 1, got {max_aspect!r}")
    axis_up = axis_up / np.linalg.norm(axis_up)
    out = v.copy()
    if len(v) == 0:
        return out
    bones = [(p, c) for c, p in enumerate(PARENTS) if p >= 0]
    segments = BoneSegments(j[[p for p, _ in bones]], j[[c for _, c in bones]],
                            np.asarray([p for p, _ in bones], dtype=np.int64))
    dist = point_segment_distances(v, segments)  # (V, bones)
    nearest = dist.argmin(1)
    cos_limit = math.cos(math.radians(MAX_TILT_DEG)) ** 2
    for start, end, fade_in, fade_out in ARM_SEGMENTS:
        p, c = JOINT_INDEX[start], JOINT_INDEX[end]
        length = float(np.linalg.norm(j[c] - j[p]))
        if length < 1e-6:
            continue
        a = (j[c] - j[p]) / length
        u = axis_up - np.dot(axis_up, a) * a
        horizontal = float(np.dot(u, u))  # cos^2 of the tilt from the horizontal
        tilt_weight = (horizontal - cos_limit) / (1.0 - cos_limit)
        if tilt_weight <= 0:
            continue
        u /= math.sqrt(horizontal)
        w = np.cross(a, u)
        bone = bones.index((p, c))
        t = (v - j[p]) @ a / length  # position along the segment, unclipped
        mine = (nearest == bone) & (dist[:, bone] < MAX_RADIUS_RATIO * length)
        idx = np.flatnonzero(mine & (t >= 0.0) & (t <= 1.0))
        if len(idx) < MIN_SECTION_VERTICES:
            continue
        rel = v[idx] - j[p]
        along, pu, pw = t[idx], rel @ u, rel @ w
        centres, scales, middles = [], [], []
        edges = np.linspace(0.0, 1.0, SECTIONS + 1)
        for lo, hi in zip(edges[:-1], edges[1:], strict=True):
            s = (along >= lo) & (along <= hi)
            if s.sum() < MIN_SECTION_VERTICES:
                continue
            height, depth = np.ptp(pu[s]), np.ptp(pw[s])
            centres.append(0.5 * (lo + hi))
            scales.append(min(1.0, max_aspect * height / depth) if depth > 0 else 1.0)
            middles.append(0.5 * (pw[s].max() + pw[s].min()))
        if not centres:
            continue
        scale = np.interp(along, centres, scales)
        middle = np.interp(along, centres, middles)
        weight = tilt_weight * _fade(along, fade_in, rising=True) * _fade(along, fade_out,
                                                                          rising=False)
        factor = 1.0 - weight * (1.0 - scale)
        out[idx] += ((factor - 1.0) * (pw - middle))[:, None] * w
    return out


def _fade(t: np.ndarray, span: tuple[float, float], *, rising: bool) -> np.ndarray:
    """0 to 1 over ``span`` (``rising``), or 1 to 0; a step where the span is empty."""
    lo, hi = span
    if hi <= lo:
        ramp = (t >= lo).astype(np.float64)
    else:
        ramp = np.clip((t - lo) / (hi - lo), 0.0, 1.0)
    return ramp if rising else 1.0 - ramp
