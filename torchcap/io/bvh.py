"""BVH motion files: a strict reader and forward kinematics of the clip.

A BVH file holds a joint hierarchy (``ROOT``/``JOINT`` with an ``OFFSET`` and
``CHANNELS``, leaves closed by ``End Site``) and a ``MOTION`` block of one line
of channel values per frame. Conventions, as written by every mainstream tool:

* a joint's local transform is ``translate(offset + position channels)``
  followed by the rotation channels *in the order listed*, each an intrinsic
  rotation about the joint's own axis: ``Zrotation Yrotation Xrotation`` means
  ``R = Rz @ Ry @ Rx`` (degrees);
* world transforms chain from the root: ``T_world(j) = T_world(parent) @ T_local(j)``.

End sites become extra named points, ``<joint>_end`` (e.g. ``Head_end``), so a
mapping can use them (the top of the head, a toe tip).

Units and axes are the file's own; :func:`bvh_points` returns positions in them.

Example:
    >>> text = '''HIERARCHY
    ... ROOT Hips
    ... { OFFSET 0 0 0
    ...   CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation
    ...   JOINT Knee { OFFSET 0 -1 0 CHANNELS 3 Zrotation Yrotation Xrotation
    ...     End Site { OFFSET 0 -1 0 } } }
    ... MOTION
    ... Frames: 1
    ... Frame Time: 0.5
    ... 0 0 0 0 0 0 90 0 0'''
    >>> clip = parse_bvh(text)
    >>> clip.names, clip.fps
    (('Hips', 'Knee', 'Knee_end'), 2.0)
    >>> [round(float(v), 6) + 0.0 for v in bvh_points(clip)[0, 2]]
    [1.0, -1.0, 0.0]
"""

from __future__ import annotations

import dataclasses
import math
import os
from pathlib import Path

import numpy as np

from torchcap.errors import InputFileError

_AXES = {"X": 0, "Y": 1, "Z": 2}
_POSITION = ("Xposition", "Yposition", "Zposition")
_ROTATION = ("Xrotation", "Yrotation", "Zrotation")
END_SUFFIX = "_end"
"""Suffix of the named points made from ``End Site`` blocks."""


@dataclasses.dataclass(frozen=True)
class BvhClip:
    """A parsed BVH clip.

    Attributes:
        names: Point names: the joints, then an ``<joint>_end`` per end site,
            in file order (parents precede children), length ``P``.
        parents: Parent index per point, ``-1`` for the root.
        offsets: Offsets from the parent, shape ``(P, 3)``, file units.
        channels: Channel names per point (empty for end sites).
        motion: Channel values, shape ``(F, C)``: every frame, channels in file order.
        frame_time: Seconds per frame.
        source: File name for messages.
    """

    names: tuple[str, ...]
    parents: tuple[int, ...]
    offsets: np.ndarray
    channels: tuple[tuple[str, ...], ...]
    motion: np.ndarray
    frame_time: float
    source: str = "bvh"

    @property
    def num_frames(self) -> int:
        """Number of frames ``F``."""
        return int(self.motion.shape[0])

    @property
    def fps(self) -> float:
        """Frames per second, ``1 / frame_time``."""
        return 1.0 / self.frame_time

    @property
    def duration(self) -> float:
        """Seconds from the first to the last frame."""
        return (self.num_frames - 1) * self.frame_time


class _Tokens:
    """Whitespace tokens with their line numbers, for error messages."""

    def __init__(self, text: str, where: str) -> None:
        self.items: list[tuple[str, int]] = []
        for lineno, line in enumerate(text.splitlines(), start=1):
            for tok in line.replace("{", " { ").replace("}", " } ").split():
                self.items.append((tok, lineno))
        self.pos = 0
        self.where = where

    def error(self, message: str) -> InputFileError:
        line = self.items[min(self.pos, len(self.items) - 1)][1] if self.items else 1
        return InputFileError(f"{self.where}: not a valid BVH file (line {line}: {message}); "
                              "export it again as BVH")

    def peek(self) -> str | None:
        return self.items[self.pos][0] if self.pos < len(self.items) else None

    def next(self, what: str) -> str:
        if self.pos >= len(self.items):
            raise self.error(f"the file ends where {what} was expected")
        tok = self.items[self.pos][0]
        self.pos += 1
        return tok

    def expect(self, word: str) -> None:
        tok = self.next(repr(word))
        if tok.upper() != word.upper():
            self.pos -= 1
            raise self.error(f"expected {word!r}, found {tok!r}")

    def number(self, what: str) -> float:
        tok = self.next(what)
        try:
            value = float(tok)
        except ValueError:
            self.pos -= 1
            raise self.error(f"expected a number for {what}, found {tok!r}") from None
        if not math.isfinite(value):
            self.pos -= 1
            raise self.error(f"{what} is {tok}")
        return value


def _parse_joint(tok: _Tokens, name: str, parent: int, out: dict[str, list]) -> None:
    index = len(out["names"])
    if name in out["names"]:
        raise tok.error(f"joint name {name!r} appears twice")
    out["names"].append(name)
    out["parents"].append(parent)
    tok.expect("{")
    tok.expect("OFFSET")
    out["offsets"].append([tok.number(f"the OFFSET of {name}") for _ in range(3)])
    chans: tuple[str, ...] = ()
    if (tok.peek() or "").upper() == "CHANNELS":
        tok.next("CHANNELS")
        count = tok.number(f"the channel count of {name}")
        if count != int(count) or not 0 <= count <= 6:
            raise tok.error(f"{name} has {count:g} channels; BVH joints have 0 to 6")
        chans = tuple(tok.next(f"a channel name of {name}") for _ in range(int(count)))
        bad = [c for c in chans if c not in _POSITION + _ROTATION]
        if bad or len(set(chans)) != len(chans):
            raise tok.error(f"{name} has channels {' '.join(chans)}; each must be one of "
                            f"{', '.join(_POSITION + _ROTATION)}, at most once")
    out["channels"].append(chans)
    while True:
        word = tok.next(f"JOINT, End Site or '}}' in {name}")
        key = word.upper()
        if key == "}":
            return
        if key == "JOINT":
            _parse_joint(tok, tok.next("a joint name"), index, out)
        elif key == "END":
            tok.expect("Site")
            end = f"{name}{END_SUFFIX}"
            out["names"].append(end)
            out["parents"].append(index)
            out["channels"].append(())
            tok.expect("{")
            tok.expect("OFFSET")
            out["offsets"].append([tok.number(f"the End Site OFFSET of {name}") for _ in range(3)])
            tok.expect("}")
        else:
            tok.pos -= 1
            raise tok.error(f"expected JOINT, End Site or '}}' in {name}, found {word!r}")


def parse_bvh(text: str, source: str = "bvh") -> BvhClip:
    """Parse the text of a BVH file.

    Args:
        text: File contents.
        source: File name for messages.

    Returns:
        The :class:`BvhClip`.

    Raises:
        InputFileError: If the text is not a well-formed BVH clip (names the line).
    """
    tok = _Tokens(text, source)
    tok.expect("HIERARCHY")
    tok.expect("ROOT")
    out: dict[str, list] = {"names": [], "parents": [], "offsets": [], "channels": []}
    _parse_joint(tok, tok.next("the root name"), -1, out)
    if (tok.peek() or "").upper() == "ROOT":
        raise tok.error("more than one ROOT; torchcap reads one skeleton per file")
    tok.expect("MOTION")
    tok.expect("Frames:")
    frames = tok.number("the frame count")
    if frames != int(frames) or frames < 1:
        raise tok.error(f"the frame count must be a positive integer, got {frames:g}")
    tok.expect("Frame")
    tok.expect("Time:")
    frame_time = tok.number("the frame time")
    if frame_time <= 0:
        raise tok.error(f"the frame time must be positive, got {frame_time:g}")
    num_channels = sum(len(c) for c in out["channels"])
    rest = tok.items[tok.pos:]
    expected = int(frames) * num_channels
    if len(rest) != expected:
        raise tok.error(f"the MOTION block holds {len(rest)} values; {int(frames)} frames of "
                        f"{num_channels} channels need {expected}")
    try:
        motion = np.array([float(t) for t, _ in rest], dtype=np.float64)
    except ValueError:
        bad = next(t for t, _ in rest if not _is_number(t))
        raise tok.error(f"the MOTION block holds {bad!r}, not a number") from None
    if not np.isfinite(motion).all():
        raise tok.error("the MOTION block holds NaN or inf")
    return BvhClip(
        names=tuple(out["names"]),
        parents=tuple(out["parents"]),
        offsets=np.asarray(out["offsets"], dtype=np.float64).reshape(-1, 3),
        channels=tuple(out["channels"]),
        motion=motion.reshape(int(frames), num_channels),
        frame_time=float(frame_time),
        source=source,
    )


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def read_bvh(path: str | os.PathLike[str]) -> BvhClip:
    """Read a BVH file.

    Raises:
        InputFileError: If the file is missing, unreadable or not valid BVH.
    """
    p = Path(path)
    if not p.is_file():
        raise InputFileError(f"{p}: no such BVH file; check the path")
    try:
        text = p.read_text(encoding="utf-8", errors="replace")
    except OSError as exc:
        raise InputFileError(f"{p}: cannot read the BVH file ({exc.strerror})") from None
    return parse_bvh(text, source=p.name)


def _axis_rotation(axis: int, degrees: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(F, 3, 3)`` about a coordinate axis."""
    a = np.deg2rad(degrees)
    c, s = np.cos(a), np.sin(a)
    r = np.zeros(a.shape + (3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    r[..., axis, axis] = 1.0
    r[..., i, i] = c
    r[..., j, j] = c
    r[..., i, j] = -s
    r[..., j, i] = s
    return r


def bvh_points(clip: BvhClip) -> np.ndarray:
    """World positions of every named point (joints and end sites) in every frame.

    Args:
        clip: A parsed clip.

    Returns:
        Positions, shape ``(F, P, 3)``, the file's units and axes.
    """
    f = clip.num_frames
    num = len(clip.names)
    rot = np.empty((f, num, 3, 3))
    pos = np.empty((f, num, 3))
    col = 0
    for j in range(num):
        local_t = np.broadcast_to(clip.offsets[j], (f, 3)).copy()
        local_r = np.broadcast_to(np.eye(3), (f, 3, 3)).copy()
        for name in clip.channels[j]:
            values = clip.motion[:, col]
            col += 1
            axis = _AXES[name[0]]
            if name in _POSITION:
                local_t[:, axis] += values
            else:
                local_r = local_r @ _axis_rotation(axis, values)
        p = clip.parents[j]
        if p < 0:
            rot[:, j], pos[:, j] = local_r, local_t
        else:
            pos[:, j] = pos[:, p] + np.einsum("fij,fj->fi", rot[:, p], local_t)
            rot[:, j] = rot[:, p] @ local_r
    return pos


def rest_points(clip: BvhClip) -> np.ndarray:
    """Positions of the named points with every channel zero, shape ``(P, 3)``."""
    pos = np.zeros((len(clip.names), 3))
    for j, p in enumerate(clip.parents):
        pos[j] = clip.offsets[j] if p < 0 else pos[p] + clip.offsets[j]
    return pos
