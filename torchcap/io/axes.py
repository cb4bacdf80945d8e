"""Axis conventions and units of mesh files, and their conversion to the body frame.

torchcap's body frame (see :mod:`torchcap.rig.joints`): ``+x`` is the actor's
left, ``+y`` points down, ``+z`` points from the actor's front to the back, so
the actor faces ``-z``. Asset files use other conventions; each is a named
:class:`AxisFrame` holding the rotation from the file's axes to the body frame:

========  ==========================================  ====================
name      source axes                                  body = R @ source
========  ==========================================  ====================
``y_up``  +Y up, actor faces +Z, left +X (glTF, OBJ,   ``(x, -y, -z)``
          MakeHuman, most DCC exports); the default
``z_up``  +Z up, actor faces -Y, left +X (Blender,      ``(x, -z, y)``
          many scanners)
``body``  already torchcap's body frame                 ``(x, y, z)``
========  ==========================================  ====================

All three are proper rotations, so triangle winding is preserved.

Example:
    >>> import numpy as np
    >>> to_body(np.array([[0.0, 1.0, 0.0]]), "y_up").tolist()  # one metre up
    [[0.0, -1.0, 0.0]]
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from torchcap.errors import ConfigError


class AxisFrame(NamedTuple):
    """A named axis convention.

    Attributes:
        name: The name used in rig files and options (``"y_up"``, ...).
        rotation: Body-from-source rotation, shape ``(3, 3)``: ``p_body = rotation @ p_source``.
        description: One line for documentation and error messages.
    """

    name: str
    rotation: np.ndarray
    description: str


def _frame(name: str, rows: list[list[float]], description: str) -> AxisFrame:
    rot = np.asarray(rows, dtype=np.float64)
    rot.setflags(write=False)
    return AxisFrame(name, rot, description)


FRAMES: dict[str, AxisFrame] = {
    f.name: f
    for f in (
        _frame("y_up", [[1, 0, 0], [0, -1, 0], [0, 0, -1]],
               "+Y up, actor faces +Z, actor's left +X (glTF, OBJ, MakeHuman)"),
        _frame("z_up", [[1, 0, 0], [0, 0, -1], [0, 1, 0]],
               "+Z up, actor faces -Y, actor's left +X (Blender, many scanners)"),
        _frame("body", [[1, 0, 0], [0, 1, 0], [0, 0, 1]],
               "torchcap's body frame: +x left, +y down, actor faces -z"),
    )
}
"""The named source frames."""

DEFAULT_FRAME = "y_up"
"""The frame assumed when a file does not say."""

UNITS: dict[str, float] = {"m": 1.0, "dm": 0.1, "cm": 0.01, "mm": 0.001}
"""Length units of mesh files and their size in metres."""

DEFAULT_UNITS = "m"
"""The units assumed when a file does not say."""


def resolve_frame(frame: str | AxisFrame) -> AxisFrame:
    """Look up a source frame by name.

    Args:
        frame: A name from :data:`FRAMES` (case-insensitive) or an :class:`AxisFrame`.

    Returns:
        The :class:`AxisFrame`.

    Raises:
        ConfigError: If the name is unknown; the message lists the valid names.
    """
    if isinstance(frame, AxisFrame):
        return frame
    key = str(frame).strip().lower()
    if key not in FRAMES:
        raise ConfigError(f"unknown frame {frame!r}; valid frames: {', '.join(FRAMES)} "
                          f"(default {DEFAULT_FRAME})")
    return FRAMES[key]


def unit_scale(units: str) -> float:
    """Size of one file unit in metres.

    Args:
        units: A name from :data:`UNITS` (case-insensitive).

    Returns:
        Metres per unit.

    Raises:
        ConfigError: If the name is unknown; the message lists the valid names.
    """
    key = str(units).strip().lower()
    if key not in UNITS:
        raise ConfigError(f"unknown units {units!r}; valid units: {', '.join(UNITS)} "
                          f"(default {DEFAULT_UNITS})")
    return UNITS[key]


def to_body(points: np.ndarray, frame: str | AxisFrame, scale: float = 1.0) -> np.ndarray:
    """Convert points (or directions) from a source frame to the body frame.

    Args:
        points: Points, shape ``(..., 3)``, in the source frame.
        frame: The source frame (name or :class:`AxisFrame`).
        scale: Multiplier applied first, e.g. :func:`unit_scale` of the file's units.

    Returns:
        Points in the body frame, shape ``(..., 3)``, float64.
    """
    rot = resolve_frame(frame).rotation
    return (np.asarray(points, dtype=np.float64) * float(scale)) @ rot.T


def from_body(points: np.ndarray, frame: str | AxisFrame, scale: float = 1.0) -> np.ndarray:
    """Convert points (or directions) from the body frame to a target frame.

    The inverse of :func:`to_body`.

    Args:
        points: Points, shape ``(..., 3)``, body frame, metres.
        frame: The target frame (name or :class:`AxisFrame`).
        scale: Metres per target unit (points are divided by it).

    Returns:
        Points in the target frame, shape ``(..., 3)``, float64.
    """
    rot = resolve_frame(frame).rotation
    return (np.asarray(points, dtype=np.float64) @ rot) / float(scale)
