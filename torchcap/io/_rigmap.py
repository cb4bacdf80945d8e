"""Shared pieces of the rig readers: YAML files, joint tables, joint sources, bone rules.

A *joint source* says where one of torchcap's 16 joints sits, in terms of the
named points of a source rig (glTF joints, MakeHuman joints or vertex groups).
In a mapping file it is written as one of::

    pelvis: Hips                                  # one named point
    pelvis: [LeftUpLeg, RightUpLeg]               # the mean of several
    pelvis: {mid: [LeftUpLeg, RightUpLeg]}        # the same, spelled out
    head: {weighted: {Head: 0.7, HeadTop_End: 0.3}}  # a weighted mean (weights normalised)
    pelvis: {name: Hips, offset: [0.0, 0.02, 0.0]}   # any of the above plus an offset

``offset`` is in metres along the source file's axes (for glTF and MakeHuman
``+y`` is up), added after unit scaling.

A *bone rule table* assigns source bones (joints) to torchcap joints for the
re-aggregation of skin weights::

    weights:
      left_wrist: [wrist.L, "metacarpal*.L", "finger*.L"]

Entries are exact names or shell-style patterns (``*``, ``?``, ``[...]``).
An exact name wins over patterns; a bone that matches patterns of two
different joints is an error.
"""

from __future__ import annotations

import fnmatch
import math
import os
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
import torch
import yaml

from torchcap.errors import InputFileError, RigError, TorchcapError
from torchcap.io.mesh import one_line
from torchcap.rig.joints import JOINT_INDEX, JOINT_NAMES, NUM_JOINTS

if TYPE_CHECKING:
    from torchcap.rig.template import Template

_LOADER: Any = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
_GLOB_CHARS = set("*?[")


def read_yaml(path: str | os.PathLike[str], what: str) -> dict[str, Any]:
    """Read a YAML file holding a mapping.

    Args:
        path: The file.
        what: What the file is, for messages (``"rig sidecar"``, ``"mapping file"``).

    Returns:
        The top-level mapping.

    Raises:
        InputFileError: If the file is missing or is not valid YAML.
        RigError: If the top level is not a mapping.
    """
    p = Path(path)
    if not p.is_file():
        raise InputFileError(f"{p}: no such {what}; check the path")
    try:
        data = yaml.load(p.read_text(encoding="utf-8"), Loader=_LOADER)
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise InputFileError(f"{p}: cannot read the {what} as YAML ({one_line(exc)}); "
                             "fix its syntax") from None
    if not isinstance(data, dict):
        raise RigError(f"{p}: the {what} must be a YAML mapping (key: value lines), "
                       f"got {type(data).__name__}")
    return data


def check_keys(
    data: Mapping[str, Any],
    allowed: Iterable[str],
    where: str,
    error: type[TorchcapError] = RigError,
) -> None:
    """Raise ``error`` (:class:`RigError` by default) on a key outside ``allowed``."""
    allowed = tuple(allowed)
    for key in data:
        if key not in allowed:
            raise error(f"{where}: unknown key {key!r}; valid keys: {', '.join(allowed)}")


def check_format(data: Mapping[str, Any], expected: str, where: str) -> None:
    """Raise :class:`RigError` unless ``data['format']`` (default ``expected``) is ``expected``."""
    fmt = data.get("format", expected)
    if fmt != expected:
        raise RigError(f"{where}: 'format' must be {expected!r}, got {fmt!r}")


def unknown_joint(where: str, name: object) -> RigError:
    """The error for a name that is not one of the 16 joints."""
    return RigError(f"{where}: unknown joint {name!r}; valid joints: {', '.join(JOINT_NAMES)}")


def joint_table(table: object, where: str, *, section: str = "joints",
                require_all: bool = True) -> dict[str, Any]:
    """Validate a mapping keyed by torchcap joint names.

    Args:
        table: The parsed YAML value.
        where: File name for messages.
        section: The key the table sits under, for messages.
        require_all: Whether all 16 joints must be present.

    Returns:
        The table as a ``dict``.

    Raises:
        RigError: If it is not a mapping, names an unknown joint or lacks one.
    """
    if not isinstance(table, dict):
        raise RigError(f"{where}: '{section}' must be a mapping of joint name to value, "
                       f"got {type(table).__name__}")
    for key in table:
        if key not in JOINT_INDEX:
            raise unknown_joint(where, key)
    if require_all:
        missing = [n for n in JOINT_NAMES if n not in table]
        if missing:
            raise RigError(f"{where}: '{section}' lacks {', '.join(missing)}; "
                           f"all {NUM_JOINTS} joints are required")
    return dict(table)


class JointSource(NamedTuple):
    """Where one torchcap joint sits: a weighted mean of named points plus an offset.

    Attributes:
        names: Names of the source points.
        weights: Their weights, summing to 1.
        offset: Metres added after unit scaling, source axes.
    """

    names: tuple[str, ...]
    weights: tuple[float, ...]
    offset: tuple[float, float, float]

    @property
    def single(self) -> str | None:
        """The one source name when the joint is exactly one named point without offset."""
        if len(self.names) == 1 and not any(self.offset):
            return self.names[0]
        return None


def _name_list(value: object, where: str, joint: str) -> tuple[str, ...]:
    if isinstance(value, str):
        return (value,)
    if isinstance(value, (list, tuple)) and value and all(isinstance(v, str) for v in value):
        return tuple(value)
    raise RigError(f"{where}: joint {joint!r} must name a source joint or a non-empty list of "
                   f"them, got {value!r}")


def parse_joint_source(spec: object, where: str, joint: str) -> JointSource:
    """Parse one joint source (see the module docstring for the forms).

    Raises:
        RigError: If the value has none of the accepted forms.
    """
    offset = (0.0, 0.0, 0.0)
    if isinstance(spec, dict):
        keys = set(spec)
        forms = keys & {"name", "mid", "weighted"}
        extra = keys - {"name", "mid", "weighted", "offset"}
        if len(forms) != 1 or extra:
            raise RigError(f"{where}: joint {joint!r} needs exactly one of 'name', 'mid' or "
                           f"'weighted' (plus an optional 'offset'), got keys {sorted(keys)}")
        if "offset" in spec:
            off = spec["offset"]
            if (not isinstance(off, (list, tuple)) or len(off) != 3
                    or not all(isinstance(x, (int, float)) and math.isfinite(x) for x in off)):
                raise RigError(f"{where}: joint {joint!r} offset must be [x, y, z] in metres, "
                               f"got {off!r}")
            offset = (float(off[0]), float(off[1]), float(off[2]))
        form = forms.pop()
        value = spec[form]
        if form == "weighted":
            if not isinstance(value, dict) or not value:
                raise RigError(f"{where}: joint {joint!r} 'weighted' must map source names to "
                               f"weights, got {value!r}")
            names = tuple(str(k) for k in value)
            raw = list(value.values())
            if not all(isinstance(w, (int, float)) and math.isfinite(w) and w >= 0 for w in raw) \
                    or sum(raw) <= 0:
                raise RigError(f"{where}: joint {joint!r} weights must be non-negative numbers "
                               f"with a positive sum, got {raw!r}")
            total = float(sum(raw))
            return JointSource(names, tuple(float(w) / total for w in raw), offset)
        names = _name_list(value, where, joint)
    else:
        names = _name_list(spec, where, joint)
    return JointSource(names, tuple(1.0 / len(names) for _ in names), offset)


def parse_joint_sources(table: object, where: str) -> dict[str, JointSource]:
    """Parse a full ``joints:`` table (all 16 joints) of joint sources."""
    checked = joint_table(table, where)
    return {name: parse_joint_source(checked[name], where, name) for name in JOINT_NAMES}


def joint_positions(
    sources: Mapping[str, JointSource],
    lookup: Callable[[str], np.ndarray | None],
    where: str,
    *,
    scale: float = 1.0,
    known: str = "",
) -> np.ndarray:
    """Evaluate joint sources.

    Args:
        sources: One :class:`JointSource` per torchcap joint.
        lookup: Position of a named source point in file units and axes, or
            ``None`` when the name is unknown.
        where: File name for messages.
        scale: Metres per file unit.
        known: A short hint on the valid names, appended to the error.

    Returns:
        Joint positions, shape ``(..., 16, 3)`` (the lookup's leading dims, e.g.
        frames), metres, source axes.

    Raises:
        RigError: If a source name is unknown.
    """
    return np.stack([source_position(sources[name], lookup, where, name, scale=scale,
                                     known=known) for name in JOINT_NAMES], axis=-2)


def source_position(
    src: JointSource,
    lookup: Callable[[str], np.ndarray | None],
    where: str,
    joint: str,
    *,
    scale: float = 1.0,
    known: str = "",
) -> np.ndarray:
    """Evaluate one joint source: the weighted mean of its points, scaled, plus its offset.

    Args:
        src: The source.
        lookup: Position ``(..., 3)`` of a named point, or ``None`` when unknown.
        where: File name for messages.
        joint: The joint it is for, for messages.
        scale: Metres per file unit.
        known: A short hint on the valid names, appended to the error.

    Returns:
        ``(..., 3)``.

    Raises:
        RigError: If a source name is unknown.
    """
    acc: np.ndarray | float = 0.0
    for sname, w in zip(src.names, src.weights, strict=True):
        pos = lookup(sname)
        if pos is None:
            hint = f"; {known}" if known else ""
            raise RigError(f"{where}: joint {joint!r} refers to unknown source {sname!r}{hint}")
        acc = acc + w * np.asarray(pos, dtype=np.float64)
    return np.asarray(acc) * scale + np.asarray(src.offset)


def parse_bone_rules(table: object, where: str, section: str = "weights") -> list[tuple[str, str]]:
    """Parse a bone rule table ``{joint: [bone name or pattern, ...]}``.

    Returns:
        ``(torchcap joint, name or pattern)`` pairs in file order.

    Raises:
        RigError: On unknown joint names or malformed entries.
    """
    checked = joint_table(table, where, section=section, require_all=False)
    rules = []
    for joint, entries in checked.items():
        names = [entries] if isinstance(entries, str) else entries
        if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
            raise RigError(f"{where}: '{section}.{joint}' must be a list of bone names or "
                           f"patterns, got {entries!r}")
        rules += [(joint, n) for n in names]
    return rules


def assign_bones(
    bones: Sequence[str],
    rules: Sequence[tuple[str, str]],
    where: str,
    *,
    require_all: bool,
    require_used: bool,
) -> dict[str, str]:
    """Assign source bones to torchcap joints by rules.

    Args:
        bones: All source bone names.
        rules: ``(joint, name or pattern)`` pairs from :func:`parse_bone_rules`.
        where: File name for messages.
        require_all: Raise if a bone matches no rule.
        require_used: Raise if a rule matches no bone (catches typos).

    Returns:
        ``{bone: torchcap joint}`` for every matched bone.

    Raises:
        RigError: On an unmatched bone or rule (as requested), or on a bone
            listed or matched for two different joints.
    """
    out: dict[str, str] = {}
    exact: dict[str, str] = {}
    bone_set = set(bones)
    for joint, name in rules:
        if any(c in _GLOB_CHARS for c in name):
            continue
        if name in exact and exact[name] != joint:
            raise RigError(f"{where}: bone {name!r} is listed for both {exact[name]!r} "
                           f"and {joint!r}")
        exact[name] = joint
        if require_used and name not in bone_set:
            raise RigError(f"{where}: bone {name!r} (listed for {joint!r}) does not exist in "
                           "the source rig; fix the name")
    for bone in bones:
        if bone in exact:
            out[bone] = exact[bone]
            continue
        hits = {j for j, pat in rules if any(c in _GLOB_CHARS for c in pat)
                and fnmatch.fnmatchcase(bone, pat)}
        if len(hits) > 1:
            raise RigError(f"{where}: bone {bone!r} matches patterns of several joints "
                           f"({', '.join(sorted(hits))}); list it by its exact name")
        if hits:
            out[bone] = hits.pop()
        elif require_all:
            raise RigError(f"{where}: bone {bone!r} is not mapped to any joint; add it (or a "
                           "pattern matching it) under 'weights'")
    if require_used:
        for joint, pat in rules:
            if any(c in _GLOB_CHARS for c in pat) and not any(
                    fnmatch.fnmatchcase(b, pat) for b in bones):
                raise RigError(f"{where}: pattern {pat!r} (for {joint!r}) matches no bone of "
                               "the source rig; fix or remove it")
    return out


def build_template(
    vertices: np.ndarray,
    faces: np.ndarray,
    joints: np.ndarray,
    weights: np.ndarray,
    *,
    name: str,
    where: str,
    colors: np.ndarray | None = None,
) -> Template:
    """Centre on the pelvis and build a :class:`~torchcap.rig.template.Template`.

    Args:
        vertices: Rest vertices, shape ``(V, 3)``, metres, body frame.
        faces: Triangles, shape ``(F, 3)``.
        joints: Rest joints, shape ``(16, 3)``, metres, body frame.
        weights: Dense non-negative skin weights, shape ``(V, 16)``.
        name: Template name.
        where: File name for messages.
        colors: Optional vertex colours in ``[0, 1]``, shape ``(V, 3)``.

    Returns:
        The :class:`~torchcap.rig.template.Template`, pelvis at the origin.

    Raises:
        RigError: If the weights are malformed or a vertex has no weight.
    """
    from torchcap.rig.template import Template

    w = np.asarray(weights, dtype=np.float64)
    if w.shape != (len(vertices), NUM_JOINTS):
        raise RigError(f"{where}: skin weights must have shape ({len(vertices)}, {NUM_JOINTS}), "
                       f"got {w.shape}")
    if not np.isfinite(w).all() or (w < 0).any():
        raise RigError(f"{where}: skin weights must be finite and non-negative")
    empty = np.flatnonzero(w.sum(1) <= 0)
    if len(empty):
        raise RigError(f"{where}: vertex {int(empty[0])} has no skin weight ({len(empty)} "
                       "vertices lack one); every vertex needs at least one joint")
    dtype = torch.get_default_dtype()
    try:
        return Template.from_bind_pose(
            torch.as_tensor(np.asarray(vertices, dtype=np.float64), dtype=dtype),
            torch.as_tensor(np.asarray(faces, dtype=np.int64)),
            torch.as_tensor(np.asarray(joints, dtype=np.float64), dtype=dtype),
            torch.as_tensor(w, dtype=dtype),
            vertex_colors=None if colors is None else torch.as_tensor(colors, dtype=dtype),
            name=name,
        )
    except RigError as exc:
        raise RigError(f"{where}: {exc}") from None
