"""The world frame of the exports: ``y`` up, the floor at ``y = 0``, the camera above the origin.

torchcap fits in the camera frame (x right, y down, z forward; docs/conventions.md).
The exports (``capture.glb``, ``capture.usdc``, ``meshes/``) are in a *world*
frame that DCC tools expect:

1. Turn the camera frame upright: ``q = (x, -y, -z)`` (``y`` up, the camera
   looking down ``-z``, as a glTF camera does).
2. Find the floor from the feet (:func:`estimate_floor`): per frame, the lowest
   point of the posed surface; a plane ``y = a x + b z + c`` fitted to them by
   least squares with a ridge on the tilt ``(a, b)`` (towards the camera's own
   horizon; a spread of 0.1 m weighs as much as the prior), refitted
   twice without the points more than 3 cm above it (frames in flight).
3. Rotate by the smallest rotation taking the plane's normal to ``+y`` and
   shift along ``y`` so that the plane is ``y = 0``.

The camera then sits at ``x = z = 0``, ``height`` metres above the floor (the
origin is its foot point on the floor). With fewer than :data:`MIN_FLOOR_FRAMES`
valid frames, or a fitted tilt over :data:`MAX_TILT_DEG`, there is no floor:
the world is step 1 only (the camera at the origin).

``world_from_camera`` is a rigid ``(4, 4)`` matrix, ``p_world = R p_cam + t``.

Example:
    >>> import numpy as np
    >>> feet = np.array([[x, 1.5, z] for x in (-0.5, 0.5) for z in (3.0, 4.0)] * 5)
    >>> w = estimate_floor(feet)
    >>> bool(w.floor), round(w.height, 3)
    (True, 1.5)
    >>> apply(w.matrix, np.array([[0.0, 1.5, 3.0]])).round(6).tolist()
    [[0.0, 0.0, -3.0]]
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from torchcap.errors import ShapeError

UPRIGHT = np.diag([1.0, -1.0, -1.0])
"""World-from-camera rotation before the floor: ``(x, y, z) -> (x, -y, -z)``."""

MIN_FLOOR_FRAMES = 10
"""Valid frames needed to estimate the floor."""

MAX_TILT_DEG = 30.0
"""A fitted floor tilted more than this from the camera's horizon is not trusted."""

RIDGE_SPREAD_M = 0.1
"""A spread of the foot points this wide weighs as much as the prior of no tilt."""

FLIGHT_M = 0.03
"""Foot points farther above the fitted plane than this are left out of the refit."""


@dataclass(frozen=True)
class WorldFrame:
    """The exports' world frame (module doc).

    Attributes:
        matrix: World-from-camera, shape ``(4, 4)`` float64 (rigid).
        floor: Whether a floor was estimated (else the world is only turned upright).
        height: The camera's height above the floor, metres (0 without a floor).
        tilt_deg: The angle between the floor's normal and the camera's ``-y``, degrees.
        frames_used: Frames whose foot point lies on the fitted floor.
    """

    matrix: np.ndarray
    floor: bool
    height: float
    tilt_deg: float
    frames_used: int

    @property
    def rotation(self) -> np.ndarray:
        """The rotation part, ``(3, 3)``."""
        return self.matrix[:3, :3]

    def describe(self) -> str:
        """One line for logs: the floor and the camera height."""
        if not self.floor:
            return "world frame: y up, camera at the origin (no floor estimated)"
        return (f"world frame: y up, floor at y = 0 from {self.frames_used} foot points "
                f"(tilt {self.tilt_deg:.1f} deg), camera {self.height:.2f} m above it")


def upright() -> WorldFrame:
    """The world without a floor: the camera frame turned ``y`` up (camera at the origin)."""
    m = np.eye(4)
    m[:3, :3] = UPRIGHT
    return WorldFrame(m, False, 0.0, 0.0, 0)


def apply(matrix: np.ndarray, points: np.ndarray) -> np.ndarray:
    """``matrix (4, 4)`` applied to points ``(..., 3)``; float64."""
    p = np.asarray(points, dtype=np.float64)
    return p @ matrix[:3, :3].T + matrix[:3, 3]


def _rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation taking unit vector ``a`` to unit vector ``b`` (not opposite)."""
    v = np.cross(a, b)
    c = float(np.dot(a, b))
    k = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    return np.eye(3) + k + k @ k / (1.0 + c)


def estimate_floor(feet: np.ndarray) -> WorldFrame:
    """The world frame from the lowest point of the body in each frame (module doc).

    Args:
        feet: Camera-frame points ``(F, 3)``, metres: per valid frame, the posed
            surface's lowest point (largest camera ``y``).

    Returns:
        The :class:`WorldFrame` (:func:`upright` when no floor can be estimated).

    Raises:
        ShapeError: If ``feet`` is not ``(F, 3)`` or is not finite.
    """
    p = np.asarray(feet, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ShapeError(f"feet must have shape (F, 3), got {p.shape}")
    if not np.isfinite(p).all():
        raise ShapeError("feet holds NaN or inf")
    if len(p) < MIN_FLOOR_FRAMES:
        return upright()
    q = p @ UPRIGHT.T
    x, y, z = q[:, 0], q[:, 1], q[:, 2]
    design = np.stack([x - x.mean(), z - z.mean(), np.ones_like(x)], axis=1)
    keep = np.ones(len(q), dtype=bool)
    coef = np.zeros(3)
    for _ in range(3):
        a = design[keep]
        ridge = np.diag([1.0, 1.0, 0.0]) * keep.sum() * RIDGE_SPREAD_M**2
        coef = np.linalg.solve(a.T @ a + ridge, a.T @ y[keep])
        resid = y - design @ coef
        new = resid <= FLIGHT_M
        if new.sum() < MIN_FLOOR_FRAMES or (new == keep).all():
            break
        keep = new
    ga, gb = float(coef[0]), float(coef[1])
    normal = np.array([-ga, 1.0, -gb])
    normal /= np.linalg.norm(normal)
    tilt = float(np.degrees(np.arccos(np.clip(normal[1], -1.0, 1.0))))
    if tilt > MAX_TILT_DEG:
        return upright()
    rot = _rotation_between(normal, np.array([0.0, 1.0, 0.0]))
    # a point of the plane: (mean x, c, mean z); after the rotation its y is the floor's
    on_plane = np.array([x.mean(), coef[2], z.mean()])
    floor_y = float((rot @ on_plane)[1])
    m = np.eye(4)
    m[:3, :3] = rot @ UPRIGHT
    m[1, 3] = -floor_y
    return WorldFrame(m, True, -floor_y, tilt, int(keep.sum()))


def lowest_points(vertices: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
    """Per frame, the vertex with the largest camera ``y`` (the lowest): ``(F, 3)``.

    Args:
        vertices: Posed vertices ``(N, V, 3)``, camera frame.
        valid: ``(N,)`` bool, the frames to use (default all).

    Returns:
        The lowest vertex of each used frame.
    """
    v = np.asarray(vertices)
    if v.ndim != 3 or v.shape[2] != 3:
        raise ShapeError(f"vertices must have shape (N, V, 3), got {v.shape}")
    idx = np.argmax(v[..., 1], axis=1)
    low = v[np.arange(len(v)), idx].astype(np.float64)
    if valid is not None:
        low = low[np.asarray(valid, dtype=bool)]
    return low


__all__ = ["FLIGHT_M", "MAX_TILT_DEG", "MIN_FLOOR_FRAMES", "UPRIGHT", "WorldFrame", "apply",
           "estimate_floor", "lowest_points", "upright"]
