"""Scale and axes of a reconstruction, from the actor's triangulated skeleton.

Structure from motion leaves the world's scale and axes arbitrary.
:func:`actor_frame` fixes both:

* **Axes** (glTF's, the ``y_up`` frame of :mod:`torchcap.io.axes`): ``+y`` up,
  from the ankles' midpoint to the neck and head; ``+x`` the actor's left, from
  the right hip and shoulder to the left ones, made orthogonal to up; ``+z``
  ``= x cross y``, the way the actor faces.
* **Origin**: below the pelvis on the floor (the lowest point given, else the
  ankles less :data:`ANKLE_HEIGHT_RATIO` of the height).
* **Scale**: with ``height`` (``--height``), the reconstructed body's height
  (the mesh's extent along up) becomes it. Without, the skeleton's bone lengths
  are matched to the default template's (an average adult, 1.75 m): the median
  ratio over the long bones. This leaves the spread of adult heights as the
  error: about 4 % (7 cm) for a typical adult, more for a child.

Example:
    >>> import numpy as np
    >>> from torchcap.rig.template import Template
    >>> j = Template.default().bind_joints.double().numpy() @ np.diag([1.0, -1, -1]) * 0.5
    >>> f = actor_frame(j)
    >>> round(f.scale, 3)
    2.0
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from torchcap.errors import ConfigError, ShapeError
from torchcap.rig.joints import JOINT_INDEX, PARENTS

MIN_HEIGHT_M, MAX_HEIGHT_M = 0.5, 2.5
"""Accepted ``--height`` values, metres."""

ANKLE_HEIGHT_RATIO = 0.045
"""Ankle height over body height, for the floor when no mesh is given."""

HEIGHT_SPREAD = 0.04
"""Relative spread of adult heights: the scale error without ``--height``."""

LONG_BONES = ("left_elbow", "left_wrist", "right_elbow", "right_wrist", "left_knee",
              "left_ankle", "right_knee", "right_ankle", "spine", "neck")
"""Joints whose bone to the parent sets the scale without ``--height``."""


def check_height(height: float | None) -> float | None:
    """``--height`` in metres, or ``None``.

    Raises:
        ConfigError: Outside ``[0.5, 2.5]`` m.
    """
    if height is None:
        return None
    h = float(height)
    if not (np.isfinite(h) and MIN_HEIGHT_M <= h <= MAX_HEIGHT_M):
        raise ConfigError(f"--height must be the actor's height in metres, between {MIN_HEIGHT_M} "
                          f"and {MAX_HEIGHT_M}, got {height}")
    return h


@dataclass(frozen=True)
class ActorFrame:
    """World (SfM) to actor frame: ``p_actor = scale * rotation @ (p - origin)``.

    Attributes:
        rotation: ``(3, 3)`` rows: the actor's left, up and forward in the SfM world.
        origin: ``(3,)`` SfM point that becomes the origin.
        scale: Metres per SfM unit.
        scale_from: ``"height"`` or ``"bones"``.
    """

    rotation: np.ndarray
    origin: np.ndarray
    scale: float
    scale_from: str

    def apply(self, points: np.ndarray) -> np.ndarray:
        """SfM points ``(..., 3)`` in the actor frame, metres."""
        return self.scale * (np.asarray(points, dtype=np.float64) - self.origin) @ self.rotation.T


def _unit(v: np.ndarray, what: str) -> np.ndarray:
    n = float(np.linalg.norm(v))
    if not np.isfinite(n) or n < 1e-9:
        raise ShapeError(f"the triangulated skeleton gives no {what} direction")
    return v / n


def actor_frame(joints: np.ndarray, *, height: float | None = None,
                surface: np.ndarray | None = None) -> ActorFrame:
    """The actor frame of a reconstruction (module doc).

    Args:
        joints: The 16 triangulated joints ``(16, 3)``, SfM world.
        height: The actor's height in metres (``--height``), or ``None``.
        surface: The reconstructed body's points ``(P, 3)`` (for the height and the floor).

    Returns:
        The :class:`ActorFrame`.

    Raises:
        ShapeError: If a joint is missing (NaN) or the skeleton is degenerate.
        ConfigError: If ``height`` is implausible.
    """
    from torchcap.rig.template import Template

    h = check_height(height)
    j = np.asarray(joints, dtype=np.float64)
    if j.shape != (16, 3) or not np.isfinite(j).all():
        raise ShapeError("all 16 joints must be triangulated to orient the template; film the "
                         "whole body from every side")
    ix = JOINT_INDEX
    feet = 0.5 * (j[ix["left_ankle"]] + j[ix["right_ankle"]])
    top = 0.5 * (j[ix["neck"]] + j[ix["head"]])
    up = _unit(top - feet, "up")
    left = (j[ix["left_hip"]] - j[ix["right_hip"]]) + (j[ix["left_shoulder"]]
                                                        - j[ix["right_shoulder"]])
    left = _unit(left - np.dot(left, up) * up, "left-right")
    rot = np.stack([left, up, np.cross(left, up)])
    if surface is not None and len(surface):
        s = np.asarray(surface, dtype=np.float64)
        along = (s - feet) @ up
        extent = float(along.max() - along.min())
        floor = feet + float(along.min()) * up
    else:
        extent = float(np.dot(top - feet, up)) * 1.25
        floor = feet - ANKLE_HEIGHT_RATIO * extent * up
    pelvis = j[ix["pelvis"]]
    origin = floor + (pelvis - floor) - np.dot(pelvis - floor, up) * up
    if h is not None:
        return ActorFrame(rot, origin, h / extent, "height")
    ref = Template.default().skeleton.rest_joints.detach().double().numpy()
    ratios = []
    for name in LONG_BONES:
        c = ix[name]
        p = PARENTS[c]
        got = float(np.linalg.norm(j[c] - j[p]))
        if got > 1e-9:
            ratios.append(float(np.linalg.norm(ref[c] - ref[p])) / got)
    if not ratios:
        raise ShapeError("the triangulated skeleton has no bone lengths to scale by")
    return ActorFrame(rot, origin, float(np.median(ratios)), "bones")


__all__ = ["ANKLE_HEIGHT_RATIO", "HEIGHT_SPREAD", "LONG_BONES", "MAX_HEIGHT_M", "MIN_HEIGHT_M",
           "ActorFrame", "actor_frame", "check_height"]
