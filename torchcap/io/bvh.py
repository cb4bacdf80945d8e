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

:func:`write_bvh` writes a motion of torchcap's skeleton (metres, y-up by
default) that this reader, Blender and other tools read back.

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
import warnings
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from torchcap.atomic import atomic_write_text
from torchcap.errors import ConfigError, InputFileError, ShapeError
from torchcap.functional.kinematics import forward_kinematics
from torchcap.rig.joints import JOINT_INDEX, JOINT_NAMES, NUM_JOINTS, NUM_PARAMS, PARENTS

if TYPE_CHECKING:
    from torchcap.rig.skeleton import Skeleton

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
        tok.pos -= 1  # name the line of the repeated name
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
            tok.pos -= 1
            raise tok.error(f"{name} has {count:g} channels; BVH joints have 0 to 6")
        first = tok.pos
        chans = tuple(tok.next(f"a channel name of {name}") for _ in range(int(count)))
        bad = [i for i, c in enumerate(chans)
               if c not in _POSITION + _ROTATION or c in chans[:i]]
        if bad:
            tok.pos = first + bad[0]  # name the line of the first bad channel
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
        tok.pos -= 1
        raise tok.error(f"the frame count must be a positive integer, got {frames:g}")
    tok.expect("Frame")
    tok.expect("Time:")
    frame_time = tok.number("the frame time")
    if frame_time <= 0:
        tok.pos -= 1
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
        bad = next(i for i, (t, _) in enumerate(rest) if not _is_number(t))
        tok.pos += bad  # the message names the line of the bad value
        raise tok.error(f"the MOTION block holds {rest[bad][0]!r}, not a number") from None
    if not np.isfinite(motion).all():
        tok.pos += int(np.flatnonzero(~np.isfinite(motion))[0])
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


# --------------------------------------------------------------------------- writer

BVH_FRAMES: tuple[str, ...] = ("y_up", "native")
"""Frames :func:`write_bvh` can write."""

Y_UP = np.diag([1.0, -1.0, -1.0])
"""``S``: torchcap's body frame (``+y`` down, ``+z`` back) to BVH's usual y-up frame,
a half turn about ``x`` (a proper rotation, so the file stays right-handed)."""

HEAD_END_RATIO = 1.13
"""Head end site: this many neck-to-head lengths straight up from the head joint
(the skull base), which reaches the crown with the default proportions (0.085 of
the body height above the skull base, for a 0.075 neck-to-head bone)."""

HAND_END_RATIO = 0.77
"""Wrist end sites: this many forearm lengths along the forearm (elbow to wrist),
the hand length to the fingertips (0.108 of the body height for a 0.140 forearm)."""

FOOT_END_RATIOS = (0.45, 0.16)
"""Ankle end sites, in shank (knee-to-ankle) lengths: this far forward and this far
down from the ankle, i.e. at the toes on the floor (0.11 and 0.039 of the body
height for a 0.246 shank)."""

_ROTATION_ORDER = "ZYX"
_POS_FMT = "{:.8f}"
_ANGLE_FMT = "{:.6f}"
_GIMBAL_EPS = 1e-7


def _number(fmt: str, value: float) -> str:
    text = fmt.format(float(value))
    return text[1:] if text.startswith("-") and not text.strip("-0.") else text


def _end_offsets(rest: np.ndarray) -> dict[int, np.ndarray]:
    """End-site offsets (body frame, metres) of the leaf joints, keyed by joint index."""
    def length(a: str, b: str) -> float:
        return float(np.linalg.norm(rest[JOINT_INDEX[b]] - rest[JOINT_INDEX[a]]))

    out = {JOINT_INDEX["head"]: np.array([0.0, -HEAD_END_RATIO * length("neck", "head"), 0.0])}
    for side in ("left", "right"):
        forearm = rest[JOINT_INDEX[f"{side}_wrist"]] - rest[JOINT_INDEX[f"{side}_elbow"]]
        out[JOINT_INDEX[f"{side}_wrist"]] = HAND_END_RATIO * forearm
        shank = length(f"{side}_knee", f"{side}_ankle")
        forward, down = FOOT_END_RATIOS
        out[JOINT_INDEX[f"{side}_ankle"]] = np.array([0.0, down * shank, -forward * shank])
    return out


def _children() -> list[list[int]]:
    kids: list[list[int]] = [[] for _ in range(NUM_JOINTS)]
    for j, p in enumerate(PARENTS):
        if p >= 0:
            kids[p].append(j)
    return kids


def _euler_zyx(rot: np.ndarray) -> np.ndarray:
    """Intrinsic ``Z Y X`` angles in degrees, continuous across frames.

    Args:
        rot: Rotations ``(N, J, 3, 3)``.

    Returns:
        Angles ``(N, J, 3)`` (Z, Y, X) with ``R = Rz @ Ry @ Rx``. Each frame takes,
        of the two equivalent triples ``(a, b, c)`` and ``(a + 180, 180 - b, c + 180)``
        and their 360-degree shifts, the one closest to the previous frame; at gimbal
        lock (``b = +-90``) it keeps the previous ``c`` and solves ``a``.
    """
    n, j = rot.shape[:2]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # scipy's gimbal-lock warning
        raw = Rotation.from_matrix(rot.reshape(-1, 3, 3)).as_euler(_ROTATION_ORDER, degrees=True)
    raw = raw.reshape(n, j, 3)
    # sin(b) = -R[2, 0] for R = Rz Ry Rx; cos(b) ~ 0 is gimbal lock.
    cos_b = np.hypot(rot[..., 0, 0], rot[..., 1, 0])
    out = np.empty_like(raw)
    for f in range(n):
        prev = out[f - 1] if f else np.zeros((j, 3))
        cand = raw[f].copy()
        locked = cos_b[f] < _GIMBAL_EPS
        if locked.any():
            c = prev[locked, 2]
            b = raw[f, locked, 1]
            # Rz(a) = R @ Rx(c)^T @ Ry(b)^T
            rx = Rotation.from_euler("X", c, degrees=True).as_matrix()
            ry = Rotation.from_euler("Y", b, degrees=True).as_matrix()
            m = rot[f, locked] @ np.swapaxes(rx, -1, -2) @ np.swapaxes(ry, -1, -2)
            cand[locked, 0] = np.degrees(np.arctan2(m[:, 1, 0], m[:, 0, 0]))
            cand[locked, 2] = c
        if f == 0:
            out[f] = cand
            continue
        alt = cand + np.array([180.0, 0.0, 180.0])
        alt[:, 1] = 180.0 - cand[:, 1]
        options = np.stack([cand, alt])  # (2, J, 3)
        options = options + 360.0 * np.round((prev - options) / 360.0)
        cost = np.abs(options - prev).sum(-1)  # (2, J)
        pick = (cost[1] < cost[0] - 1e-9).astype(np.int64)
        out[f] = options[pick, np.arange(j)]
    return out


def write_bvh(
    path: str | os.PathLike[str],
    skeleton: Skeleton,
    params: torch.Tensor,
    fps: float,
    *,
    frame: str = "y_up",
) -> Path:
    """Write a motion of torchcap's skeleton as a BVH file (metres, degrees).

    The hierarchy is torchcap's 16 joints with their names and parents
    (:data:`torchcap.rig.joints.JOINT_NAMES`, :data:`~torchcap.rig.joints.PARENTS`);
    each ``OFFSET`` is the rest bone vector ``rest_joints[j] - rest_joints[parent]``
    (the root's is zero). The leaves get an ``End Site`` (read back as
    ``<joint>_end``): the head :data:`HEAD_END_RATIO` neck-to-head lengths up, the
    wrists :data:`HAND_END_RATIO` forearm lengths along the forearm, the ankles
    :data:`FOOT_END_RATIOS` shank lengths forward and down. The root has
    ``CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation``
    (the pelvis position and rotation), every other joint ``CHANNELS 3 Zrotation
    Yrotation Xrotation``: its local rotation ``R_parent^T @ R_joint`` as
    intrinsic ``Z Y X`` angles, ``R = Rz @ Ry @ Rx``, unwrapped across frames
    (no 360-degree jumps, continuous through the two Euler solutions) so that
    interpolation in Blender is smooth.

    Axes of the file (``P[:, j]`` below is the re-read point named after joint
    ``j``: ``bvh_points(read_bvh(path))[:, clip.names.index(JOINT_NAMES[j])]``, as
    the end sites sit between the joints in file order; ``fk`` is
    ``skeleton.forward_kinematics(params)``):

    * ``frame="y_up"`` (default): ``+x`` the actor's left, ``+y`` up, ``+z`` the
      actor's front (right-handed; the actor faces ``+z``), i.e. torchcap's
      body/camera frame turned by the half turn ``S = diag(1, -1, -1)``:
      positions and offsets ``p' = S p``, rotations ``R' = S R S``. Then
      ``P == fk.joints @ S`` (``S`` is symmetric), within 1e-6 m.
    * ``frame="native"``: torchcap's frame unchanged (``+x`` the actor's left,
      ``+y`` down, ``+z`` back; right-handed), and ``P == fk.joints``.

    Values are written with 8 decimals for positions (0.01 micrometre) and 6 for
    angles; the file is written atomically. The configs/rigs/bvh_torchcap.yaml
    mapping retargets such files (:func:`torchcap.motion.retarget.retarget_bvh`).

    Args:
        path: Output file (``.bvh``).
        skeleton: The skeleton (its rest joints give the offsets).
        params: Pose parameters, shape ``(N, 33)``, ``N >= 1``, finite.
        fps: Frames per second, positive.
        frame: ``"y_up"`` or ``"native"``, see above.

    Returns:
        The path written.

    Raises:
        ShapeError: If ``params`` is not a finite ``(N, 33)`` tensor with ``N >= 1``.
        ConfigError: If ``fps`` is not a positive number or ``frame`` is unknown.

    Example:
        >>> import tempfile
        >>> from torchcap.rig.skeleton import Skeleton
        >>> with tempfile.TemporaryDirectory() as tmp:
        ...     out = write_bvh(Path(tmp) / "motion.bvh", Skeleton.default(), torch.zeros(2, 33),
        ...                     30.0)
        ...     clip = read_bvh(out)
        >>> clip.num_frames, len(clip.names), round(clip.fps, 6)
        (2, 21, 30.0)
    """
    if frame not in BVH_FRAMES:
        raise ConfigError(f"unknown BVH frame {frame!r}; choose one of {', '.join(BVH_FRAMES)}")
    if isinstance(fps, bool) or not isinstance(fps, (int, float)) or not math.isfinite(fps) \
            or fps <= 0:
        raise ConfigError(f"fps must be a positive number, got {fps!r}")
    if not isinstance(params, torch.Tensor):
        raise ShapeError(f"params must be a torch.Tensor of shape (N, {NUM_PARAMS}), "
                         f"got {type(params).__name__}")
    if params.ndim != 2 or params.shape[1] != NUM_PARAMS or params.shape[0] < 1:
        raise ShapeError(f"params must have shape (N, {NUM_PARAMS}) with N >= 1, "
                         f"got {tuple(params.shape)}")
    if not params.is_floating_point():
        raise ShapeError(f"params must be a floating tensor, got {params.dtype}")
    p64 = params.detach().to("cpu", torch.float64)
    bad = torch.nonzero(~torch.isfinite(p64))
    if bad.numel():
        raise ShapeError(f"params must be finite; frame {int(bad[0, 0])}, parameter "
                         f"{int(bad[0, 1])} is {float(p64[bad[0, 0], bad[0, 1]])}")
    rest_t = skeleton.rest_joints.detach().to("cpu", torch.float64)
    fk = forward_kinematics(p64, rest_t, PARENTS,
                            skeleton.dof_axes.detach().to("cpu", torch.float64),
                            tuple(int(j) for j in skeleton.dof_joint.tolist()), check=False)
    world = fk.transforms[..., :3, :3].numpy()  # (N, 16, 3, 3)
    joints = fk.joints.numpy()
    rest = rest_t.numpy()
    local = world.copy()
    for j, p in enumerate(PARENTS):
        if p >= 0:
            local[:, j] = np.swapaxes(world[:, p], -1, -2) @ world[:, j]
    offsets = np.zeros((NUM_JOINTS, 3))
    for j, p in enumerate(PARENTS):
        if p >= 0:
            offsets[j] = rest[j] - rest[p]
    ends = _end_offsets(rest)
    root_pos = joints[:, 0]
    if frame == "y_up":
        s = Y_UP
        local = s @ local @ s
        offsets = offsets @ s
        root_pos = root_pos @ s
        ends = {j: s @ v for j, v in ends.items()}
    angles = _euler_zyx(local)  # (N, 16, 3)

    def vec(v: np.ndarray) -> str:
        return " ".join(_number(_POS_FMT, x) for x in v)

    kids = _children()
    lines = ["HIERARCHY"]
    order: list[int] = []

    def emit(j: int, depth: int) -> None:
        pad = "\t" * depth
        head = "ROOT" if PARENTS[j] < 0 else "JOINT"
        lines.append(f"{pad}{head} {JOINT_NAMES[j]}")
        lines.append(f"{pad}{{")
        lines.append(f"{pad}\tOFFSET {vec(offsets[j])}")
        if PARENTS[j] < 0:
            lines.append(f"{pad}\tCHANNELS 6 Xposition Yposition Zposition "
                         "Zrotation Yrotation Xrotation")
        else:
            lines.append(f"{pad}\tCHANNELS 3 Zrotation Yrotation Xrotation")
        order.append(j)
        for k in kids[j]:
            emit(k, depth + 1)
        if not kids[j]:
            lines.append(f"{pad}\tEnd Site")
            lines.append(f"{pad}\t{{")
            lines.append(f"{pad}\t\tOFFSET {vec(ends[j])}")
            lines.append(f"{pad}\t}}")
        lines.append(f"{pad}}}")

    emit(0, 0)
    n = p64.shape[0]
    lines += ["MOTION", f"Frames: {n}", f"Frame Time: {1.0 / float(fps):.10g}"]
    for f in range(n):
        values = [_number(_POS_FMT, x) for x in root_pos[f]]
        for j in order:
            values += [_number(_ANGLE_FMT, a) for a in angles[f, j]]
        lines.append(" ".join(values))
    out = Path(path)
    atomic_write_text(out, "\n".join(lines) + "\n")
    return out
