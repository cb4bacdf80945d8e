"""Import a MakeHuman base mesh with its skeleton and skin weights as a template.

A MakeHuman folder holds ``base.obj`` (the hm08 base mesh with many vertex
groups: ``body``, helper geometry and ``joint-*`` marker cubes), a skeleton
``*.mhskel`` (JSON: ``bones`` with ``head``/``tail`` joint names, and
``joints`` giving each joint name as a list of vertex indices whose mean is
its position) and weights ``*.mhw`` (JSON: ``weights[bone] = [[vertex,
weight], ...]`` over the full OBJ vertex indexing).

A *mapping file* (YAML, default ``configs/rigs/makehuman_hm08.yaml``) says
which faces to keep, the units and axes of the OBJ, where torchcap's 16 joints
sit and which torchcap joint receives each bone's weights::

    format: torchcap-makehuman-mapping   # optional marker
    version: 1                           # optional
    mesh: base.obj                       # inside the folder (default base.obj)
    skeleton: default.mhskel             # default: default.mhskel, else the only *.mhskel
    weights_file: default_weights.mhw    # default: the skeleton's 'weights_file'
    keep_groups: [body]                  # OBJ groups whose faces make the template
    units: dm                            # m | dm | cm | mm
    frame: y_up                          # y_up | z_up | body
    joints:                              # all 16; names are .mhskel joints
      pelvis: joint-pelvis               #   ("spine05____head") or OBJ groups
      ...                                #   ("joint-pelvis"); forms as in torchcap.io.gltf
    weights:                             # every bone of the skeleton must match
      left_wrist: [wrist.L, "metacarpal?.L", "finger*.L"]   # names or patterns

Only the vertices used by the kept faces remain, re-indexed in file order;
quads are split into triangles. Weights summed per torchcap joint are
normalised and reduced to the 4 largest per vertex by the template.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from torchcap.errors import ConfigError, InputFileError, RigError
from torchcap.io._rigmap import (
    assign_bones,
    build_template,
    check_format,
    check_keys,
    joint_positions,
    parse_bone_rules,
    parse_joint_sources,
    read_yaml,
)
from torchcap.io.axes import DEFAULT_FRAME, resolve_frame, to_body, unit_scale
from torchcap.io.mesh import one_line
from torchcap.paths import configs_dir
from torchcap.rig.joints import JOINT_INDEX, NUM_JOINTS

if TYPE_CHECKING:
    from torchcap.rig.template import Template

MAPPING_FORMAT = "torchcap-makehuman-mapping"
_MAPPING_KEYS = ("format", "version", "mesh", "skeleton", "weights_file", "keep_groups", "units",
                 "frame", "joints", "weights")
_PLAUSIBLE_HEIGHT_M = (0.3, 3.0)


def default_mapping_path() -> Path:
    """``configs/rigs/makehuman_hm08.yaml``."""
    return configs_dir() / "rigs" / "makehuman_hm08.yaml"


class ObjGroups(NamedTuple):
    """An OBJ read with its face groups.

    Attributes:
        vertices: All vertices, shape ``(N, 3)``, file units.
        polygons: Each face as a tuple of 0-based vertex indices.
        face_group: Group index of each face, length ``len(polygons)``.
        group_names: Group names; ``face_group`` indexes this.
    """

    vertices: np.ndarray
    polygons: list[tuple[int, ...]]
    face_group: list[int]
    group_names: list[str]

    def group_vertices(self, name: str) -> np.ndarray:
        """Sorted unique vertex indices used by the faces of one group."""
        g = self.group_names.index(name)
        pairs = zip(self.polygons, self.face_group, strict=True)
        used = {i for poly, fg in pairs if fg == g for i in poly}
        return np.array(sorted(used), dtype=np.int64)


def read_obj_groups(path: str | os.PathLike[str]) -> ObjGroups:
    """Read vertices and faces of an OBJ with their ``g`` groups (texture data ignored).

    Args:
        path: The OBJ file.

    Returns:
        :class:`ObjGroups`; faces before any ``g`` line belong to group ``"default"``.

    Raises:
        InputFileError: If the file is missing or malformed.
    """
    p = Path(path)
    if not p.is_file():
        raise InputFileError(f"{p}: no such OBJ file; check the path")
    verts: list[list[float]] = []
    polys: list[tuple[int, ...]] = []
    face_group: list[int] = []
    names: list[str] = []
    lookup: dict[str, int] = {}
    current = -1
    lineno = 0
    try:
        with open(p, encoding="utf-8", errors="replace") as fh:
            for line in fh:
                lineno += 1
                if line.startswith("v "):
                    verts.append([float(x) for x in line.split()[1:4]])
                elif line.startswith("f "):
                    if current < 0:
                        current = lookup.setdefault("default", len(names))
                        if current == len(names):
                            names.append("default")
                    n = len(verts)
                    idx = []
                    for tok in line.split()[1:]:
                        k = int(tok.split("/", 1)[0])
                        idx.append(k - 1 if k > 0 else n + k)
                    polys.append(tuple(idx))
                    face_group.append(current)
                elif line.startswith("g ") or line.rstrip() == "g":
                    name = line[1:].strip() or "default"
                    if name not in lookup:
                        lookup[name] = len(names)
                        names.append(name)
                    current = lookup[name]
    except (OSError, ValueError) as exc:
        raise InputFileError(f"{p}: cannot parse as OBJ near line {lineno} ({one_line(exc)})") \
            from None
    vertices = np.asarray(verts, dtype=np.float64).reshape(-1, 3)
    for poly in polys:
        if len(poly) < 3 or min(poly) < 0 or max(poly) >= len(vertices):
            raise InputFileError(f"{p}: a face indexes a missing vertex; the file is corrupt")
    return ObjGroups(vertices, polys, face_group, names)


def _read_json(path: Path, what: str) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputFileError(f"{path}: cannot read the MakeHuman {what} as JSON "
                             f"({one_line(exc)})") from None
    if not isinstance(data, dict):
        raise InputFileError(f"{path}: the MakeHuman {what} must be a JSON object")
    return data


def _pick(folder: Path, explicit: object, preferred: str, pattern: str, what: str) -> Path:
    if explicit:
        p = folder / str(explicit)
        if not p.is_file():
            raise InputFileError(f"{p}: no such MakeHuman {what} file; check the mapping's name")
        return p
    if (folder / preferred).is_file():
        return folder / preferred
    found = sorted(folder.glob(pattern))
    if len(found) != 1:
        state = "none" if not found else f"{len(found)} ({', '.join(f.name for f in found)})"
        raise InputFileError(f"{folder}: expected one MakeHuman {what} ({pattern}), found "
                             f"{state}; name it in the mapping file")
    return found[0]


def load_makehuman(
    folder: str | os.PathLike[str],
    mapping: str | os.PathLike[str] | None = None,
) -> Template:
    """Import a MakeHuman folder (``base.obj``, ``*.mhskel``, ``*.mhw``) as a template.

    Args:
        folder: The MakeHuman folder.
        mapping: Mapping YAML (see the module docstring); default
            ``configs/rigs/makehuman_hm08.yaml``.

    Returns:
        A :class:`~torchcap.rig.template.Template` in the body frame, metres,
        pelvis at the origin, in MakeHuman's rest pose (an A-pose).

    Raises:
        InputFileError: If a file is missing or malformed.
        RigError: If the mapping names unknown joints, groups or bones, leaves
            a bone unmapped, or gives implausible units.
    """
    root = Path(folder)
    if not root.is_dir():
        raise InputFileError(f"{root}: not a folder; a MakeHuman template is a folder with "
                             "base.obj, a .mhskel and a .mhw")
    map_path = Path(mapping) if mapping is not None else default_mapping_path()
    data = read_yaml(map_path, "mapping file")
    where = str(map_path)
    check_keys(data, _MAPPING_KEYS, where)
    check_format(data, MAPPING_FORMAT, where)
    try:
        units = str(data.get("units", "dm"))
        scale = unit_scale(units)
        frame = resolve_frame(str(data.get("frame", DEFAULT_FRAME)))
    except ConfigError as exc:
        raise RigError(f"{where}: {exc}") from None
    if "joints" not in data:
        raise RigError(f"{where}: no 'joints' table; map all {NUM_JOINTS} torchcap joints")
    sources = parse_joint_sources(data["joints"], where)
    if "weights" not in data:
        raise RigError(f"{where}: no 'weights' table; map every MakeHuman bone to a joint")
    rules = parse_bone_rules(data["weights"], where)
    keep = data.get("keep_groups", ["body"])
    if isinstance(keep, str):
        keep = [keep]
    if not isinstance(keep, list) or not keep or not all(isinstance(g, str) for g in keep):
        raise RigError(f"{where}: 'keep_groups' must be a non-empty list of OBJ group names")

    mesh_path = root / str(data.get("mesh", "base.obj"))
    if not mesh_path.is_file():
        raise InputFileError(f"{mesh_path}: no such file; a MakeHuman folder needs the base "
                             "mesh (base.obj), a .mhskel and a .mhw")
    skel_path = _pick(root, data.get("skeleton"), "default.mhskel", "*.mhskel", "skeleton")
    skel = _read_json(skel_path, "skeleton")
    bones = skel.get("bones")
    skel_joints = skel.get("joints")
    if not isinstance(bones, dict) or not bones or not isinstance(skel_joints, dict):
        raise InputFileError(f"{skel_path}: a .mhskel needs 'bones' and 'joints' objects")
    weights_path = _pick(root, data.get("weights_file") or skel.get("weights_file"),
                         "default_weights.mhw", "*.mhw", "weights")
    weights = _read_json(weights_path, "weights").get("weights")
    if not isinstance(weights, dict):
        raise InputFileError(f"{weights_path}: a .mhw needs a 'weights' object")

    obj = read_obj_groups(mesh_path)
    num_all = len(obj.vertices)
    group_ids = []
    for g in keep:
        if g not in obj.group_names:
            shown = ", ".join(obj.group_names[:8]) + ", ..."
            raise RigError(f"{where}: keep_groups names {g!r}, which {mesh_path.name} lacks; "
                           f"its groups: {shown}")
        group_ids.append(obj.group_names.index(g))
    tris: list[tuple[int, int, int]] = []
    kept_groups = set(group_ids)
    for poly, fg in zip(obj.polygons, obj.face_group, strict=True):
        if fg in kept_groups:
            tris += [(poly[0], poly[k], poly[k + 1]) for k in range(1, len(poly) - 1)]
    faces_all = np.asarray(tris, dtype=np.int64).reshape(-1, 3)
    kept = np.unique(faces_all)
    remap = np.full(num_all, -1, dtype=np.int64)
    remap[kept] = np.arange(len(kept))
    faces = remap[faces_all]

    group_cache: dict[str, np.ndarray] = {}

    def lookup(name: str) -> np.ndarray | None:
        if name in skel_joints:
            idx = np.asarray(skel_joints[name], dtype=np.int64).reshape(-1)
        elif name in obj.group_names:
            idx = group_cache.setdefault(name, obj.group_vertices(name))
        else:
            return None
        if len(idx) == 0 or int(idx.min()) < 0 or int(idx.max()) >= num_all:
            raise InputFileError(f"{skel_path}: joint {name!r} indexes vertices outside "
                                 f"{mesh_path.name}'s {num_all}")
        return obj.vertices[idx].mean(0)

    joints_m = joint_positions(sources, lookup, where, scale=scale,
                               known="use .mhskel joint names (e.g. 'spine05____head') or "
                                     "base.obj groups (e.g. 'joint-pelvis')")
    assignment = assign_bones(list(bones), rules, where, require_all=True, require_used=True)

    dense_all = np.zeros((num_all, NUM_JOINTS))
    for bone, pairs in weights.items():
        if bone not in assignment:
            raise InputFileError(f"{weights_path}: weights for bone {bone!r}, which "
                                 f"{skel_path.name} lacks; use the skeleton's own weights file")
        arr = np.asarray(pairs, dtype=np.float64).reshape(-1, 2)
        idx = arr[:, 0].astype(np.int64)
        if len(idx) and (int(idx.min()) < 0 or int(idx.max()) >= num_all):
            raise InputFileError(f"{weights_path}: bone {bone!r} weights index vertices outside "
                                 f"{mesh_path.name}'s {num_all}")
        np.add.at(dense_all[:, JOINT_INDEX[assignment[bone]]], idx, np.clip(arr[:, 1], 0, None))
    verts = to_body(obj.vertices[kept], frame, scale)
    height = float(np.ptp(verts[:, 1]))
    lo, hi = _PLAUSIBLE_HEIGHT_M
    if not lo <= height <= hi:
        raise RigError(f"{where}: the kept mesh is {height:.3g} m tall with units {units!r}; "
                       "set 'units' to the OBJ's real unit")
    joints = to_body(joints_m, frame)
    return build_template(verts, faces, joints, dense_all[kept], name=root.name, where=where)
