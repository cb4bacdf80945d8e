"""A plain mesh plus a YAML rig sidecar: the simplest way to bring your own template.

Put ``actor.rig.yaml`` beside ``actor.obj`` (or ``.ply``, ``.off``, ``.stl``),
or pass the sidecar explicitly. Schema (version 1)::

    format: torchcap-rig   # optional marker
    version: 1             # optional; only 1 exists
    name: actor            # optional template name (default: the mesh file's stem)
    units: m               # m | dm | cm | mm: units of the mesh file AND the joints below
    frame: y_up            # y_up | z_up | body: axes of the mesh file AND the joints
                           #   (see torchcap.io.axes; default y_up)
    joints:                # all 16 joints, [x, y, z] in the mesh file's units and axes
      pelvis: [0.0, 0.95, 0.0]
      spine: [0.0, 1.22, 0.0]
      # ... neck, head, left_/right_ shoulder, elbow, wrist, hip, knee, ankle
    weights:               # optional skin weights, either per joint ...
      pelvis: [[0, 1.0], [1, 0.4]]   # [vertex index, weight] pairs (0-based file order)
      spine: [[1, 0.6]]
    # ... or a dense (V, 16) .npy in torchcap joint order, relative to this file:
    # weights: actor.weights.npy

Without ``weights`` they are computed from the mesh and joints by
:func:`torchcap.rig.heat_weights.compute_skin_weights`. Weights per vertex are
normalised; only the 4 largest are kept. After conversion to the body frame the
mesh and joints are translated together so the pelvis sits at the origin.

:func:`save_rig_sidecar` and :func:`save_mesh_with_rig` write this format.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from torchcap.atomic import atomic_path, atomic_write_text
from torchcap.errors import ConfigError, InputFileError, RigError
from torchcap.io._rigmap import build_template, check_format, check_keys, joint_table, read_yaml
from torchcap.io.axes import (
    DEFAULT_FRAME,
    DEFAULT_UNITS,
    AxisFrame,
    from_body,
    resolve_frame,
    to_body,
    unit_scale,
)
from torchcap.io.mesh import load_mesh, one_line, save_obj, save_ply
from torchcap.rig.joints import JOINT_INDEX, JOINT_NAMES, NUM_JOINTS

if TYPE_CHECKING:
    from torchcap.rig.template import Template

SIDECAR_SUFFIX = ".rig.yaml"
SIDECAR_FORMAT = "torchcap-rig"
SIDECAR_VERSION = 1
_KEYS = ("format", "version", "name", "units", "frame", "joints", "weights")
_WEIGHT_MODES = ("inline", "npy", "none")


def default_rig_path(mesh_path: str | os.PathLike[str]) -> Path:
    """The sidecar beside a mesh: ``actor.obj`` -> ``actor.rig.yaml``."""
    p = Path(mesh_path)
    return p.with_name(p.stem + SIDECAR_SUFFIX)


def _rig_base_name(rig_path: Path) -> str:
    name = rig_path.name
    if name.endswith(SIDECAR_SUFFIX):
        return name[: -len(SIDECAR_SUFFIX)]
    return rig_path.stem


def _parse_joints(table: object, where: str) -> np.ndarray:
    checked = joint_table(table, where)
    out = np.zeros((NUM_JOINTS, 3))
    for name, value in checked.items():
        if (not isinstance(value, (list, tuple)) or len(value) != 3
                or not all(isinstance(x, (int, float)) and not isinstance(x, bool)
                           and math.isfinite(x) for x in value)):
            raise RigError(f"{where}: joint {name!r} must be [x, y, z] (three finite numbers), "
                           f"got {value!r}")
        out[JOINT_INDEX[name]] = value
    return out


def _parse_sparse_weights(table: object, where: str, num_vertices: int,
                          mesh_path: Path) -> np.ndarray:
    checked = joint_table(table, where, section="weights", require_all=False)
    dense = np.zeros((num_vertices, NUM_JOINTS))
    for name, pairs in checked.items():
        try:
            arr = np.asarray(pairs, dtype=np.float64)
        except (TypeError, ValueError):
            arr = np.zeros((0, 0))
        if arr.size == 0 and isinstance(pairs, list) and not pairs:
            continue
        if arr.ndim != 2 or arr.shape[1] != 2:
            raise RigError(f"{where}: weights.{name} must be a list of [vertex index, weight] "
                           "pairs")
        idx, w = arr[:, 0], arr[:, 1]
        if not np.isfinite(arr).all() or (idx != np.round(idx)).any():
            raise RigError(f"{where}: weights.{name} holds a non-integer vertex index or a "
                           "non-finite weight")
        bad = np.flatnonzero((idx < 0) | (idx >= num_vertices))
        if len(bad):
            raise RigError(f"{where}: weights.{name}: vertex index {int(idx[bad[0]])} is out of "
                           f"range; {mesh_path.name} has {num_vertices} vertices (0-based)")
        if (w < 0).any():
            raise RigError(f"{where}: weights.{name} holds a negative weight")
        np.add.at(dense[:, JOINT_INDEX[name]], idx.astype(np.int64), w)
    return dense


def _load_npy_weights(value: str, rig_path: Path, where: str, num_vertices: int) -> np.ndarray:
    p = Path(value)
    if not p.is_absolute():
        p = rig_path.parent / p
    if not p.is_file():
        raise InputFileError(f"{p}: no such weights file (named in {rig_path.name}); check the "
                             "'weights' path, relative to the sidecar")
    try:
        arr = np.load(p, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise InputFileError(f"{p}: cannot read as a .npy array ({one_line(exc)})") from None
    if arr.shape != (num_vertices, NUM_JOINTS) or not np.issubdtype(arr.dtype, np.number):
        raise RigError(f"{where}: weights file {p.name} must hold a ({num_vertices}, "
                       f"{NUM_JOINTS}) number array, got {arr.shape} {arr.dtype}")
    return np.asarray(arr, dtype=np.float64)


def _auto_weights(vertices: np.ndarray, faces: np.ndarray, joints: np.ndarray,
                  where: str) -> np.ndarray:
    try:
        from torchcap.rig.heat_weights import compute_skin_weights
    except ModuleNotFoundError as exc:
        if exc.name != "torchcap.rig.heat_weights":
            raise
        raise RigError(f"{where}: no 'weights' given and automatic skin weights are not "
                       "available in this install; add weights to the sidecar") from None
    return np.asarray(compute_skin_weights(vertices, faces, joints), dtype=np.float64)


def load_mesh_with_rig(
    mesh_path: str | os.PathLike[str],
    rig: str | os.PathLike[str] | None = None,
) -> Template:
    """Load a mesh file plus its rig sidecar as a template.

    Args:
        mesh_path: The mesh (``.obj``, ``.ply``, ``.off``, ``.stl``, ...).
        rig: The sidecar; default ``<mesh stem>.rig.yaml`` beside the mesh.

    Returns:
        A :class:`~torchcap.rig.template.Template` in the body frame, metres,
        pelvis at the origin.

    Raises:
        InputFileError: If the mesh, the sidecar or a weights file is missing or unreadable.
        RigError: If the sidecar's content is invalid (unknown or missing
            joints, bad units or frame, weight indices out of range, ...).
    """
    mesh_p = Path(mesh_path)
    rig_p = Path(rig) if rig is not None else default_rig_path(mesh_p)
    vertices, faces = load_mesh(mesh_p)
    if not rig_p.is_file():
        raise InputFileError(f"{mesh_p}: no rig sidecar {rig_p}; write one (schema in "
                             "torchcap.io.sidecar) or pass rig=")
    data = read_yaml(rig_p, "rig sidecar")
    where = str(rig_p)
    check_keys(data, _KEYS, where)
    check_format(data, SIDECAR_FORMAT, where)
    version = data.get("version", SIDECAR_VERSION)
    if version != SIDECAR_VERSION:
        raise RigError(f"{where}: unsupported sidecar version {version!r}; this torchcap reads "
                       f"version {SIDECAR_VERSION}")
    try:
        scale = unit_scale(str(data.get("units", DEFAULT_UNITS)))
        frame = resolve_frame(str(data.get("frame", DEFAULT_FRAME)))
    except ConfigError as exc:
        raise RigError(f"{where}: {exc}") from None
    if "joints" not in data:
        raise RigError(f"{where}: no 'joints' table; list all {NUM_JOINTS} joints as "
                       "name: [x, y, z]")
    joints = _parse_joints(data["joints"], where)
    weights_value = data.get("weights")
    if weights_value is None:
        dense = None
    elif isinstance(weights_value, str):
        dense = _load_npy_weights(weights_value, rig_p, where, len(vertices))
    else:
        dense = _parse_sparse_weights(weights_value, where, len(vertices), mesh_p)
    v_body = to_body(vertices, frame, scale)
    j_body = to_body(joints, frame, scale)
    if dense is None:
        dense = _auto_weights(v_body - j_body[0], faces, j_body - j_body[0], where)
    name = str(data.get("name", mesh_p.stem))
    return build_template(v_body, faces, j_body, dense, name=name, where=where)


def _fmt(x: float) -> str:
    return f"{x:.9g}"


def save_rig_sidecar(
    path: str | os.PathLike[str],
    template: Template,
    frame: str | AxisFrame = "body",
    *,
    weights: str = "inline",
) -> Path:
    """Write a template's rig as a sidecar (units metres, pelvis at the origin).

    The sidecar describes the template's own vertices: the mesh beside it
    must hold ``template.vertices`` in the same ``frame`` and order (see
    :func:`save_mesh_with_rig`, which writes both).

    Args:
        path: Destination, e.g. ``actor.rig.yaml``.
        template: The template.
        frame: Axes to write the joints in (``"body"``, ``"y_up"``, ``"z_up"``).
        weights: ``"inline"`` (per-joint ``[vertex, weight]`` lists), ``"npy"``
            (a dense ``<name>.weights.npy`` beside the sidecar) or ``"none"``
            (omitted; computed automatically on load).

    Returns:
        The sidecar path.

    Raises:
        ConfigError: If ``frame`` or ``weights`` is not a valid choice.
    """
    target = Path(path)
    axis = resolve_frame(frame)
    if weights not in _WEIGHT_MODES:
        raise ConfigError(f"unknown weights mode {weights!r}; valid modes: "
                          f"{', '.join(_WEIGHT_MODES)}")
    joints = from_body(template.bind_joints.detach().cpu().double().numpy(), axis)
    lines = [
        "# torchcap rig sidecar; schema documented in torchcap/io/sidecar.py",
        f"format: {SIDECAR_FORMAT}",
        f"version: {SIDECAR_VERSION}",
        f"name: {_yaml_str(template.name)}",
        "units: m",
        f"frame: {axis.name}",
        "joints:",
    ]
    lines += [f"  {n}: [{', '.join(_fmt(c) for c in row)}]" for n, row in
              zip(JOINT_NAMES, joints, strict=True)]
    dense = template.skin_weights.to_dense(NUM_JOINTS).detach().cpu().double().numpy()
    if weights == "inline":
        lines.append("weights:")
        for j, name in enumerate(JOINT_NAMES):
            rows = np.flatnonzero(dense[:, j] > 0)
            pairs = ", ".join(f"[{int(i)}, {_fmt(dense[i, j])}]" for i in rows)
            lines.append(f"  {name}: [{pairs}]")
    elif weights == "npy":
        npy = target.with_name(_rig_base_name(target) + ".weights.npy")
        with atomic_path(npy) as tmp:
            with open(tmp, "wb") as fh:
                np.save(fh, dense.astype(np.float32))
        lines.append(f"weights: {_yaml_str(npy.name)}")
    atomic_write_text(target, "\n".join(lines) + "\n")
    return target


def _yaml_str(text: str) -> str:
    return json.dumps(str(text))  # a JSON string is a valid YAML scalar


def save_mesh_with_rig(
    mesh_path: str | os.PathLike[str],
    template: Template,
    frame: str | AxisFrame = "body",
    *,
    weights: str = "inline",
) -> tuple[Path, Path]:
    """Write a template as a mesh file plus its sidecar, readable by :func:`load_mesh_with_rig`.

    Args:
        mesh_path: Destination mesh, ``.ply`` (with vertex colours if any) or ``.obj``.
        template: The template.
        frame: Axes of the written mesh and joints.
        weights: As in :func:`save_rig_sidecar`.

    Returns:
        ``(mesh path, sidecar path)``; the sidecar is ``<mesh stem>.rig.yaml``.

    Raises:
        ConfigError: If the suffix, ``frame`` or ``weights`` is not a valid choice.
    """
    target = Path(mesh_path)
    axis = resolve_frame(frame)
    verts = from_body(template.vertices.detach().cpu().double().numpy(), axis)
    faces = template.faces.detach().cpu().numpy()
    suffix = target.suffix.lower()
    if suffix == ".ply":
        colors: Any = None
        if template.vertex_colors is not None:
            colors = template.vertex_colors.detach().cpu().numpy()
        save_ply(target, verts, faces, colors)
    elif suffix == ".obj":
        save_obj(target, verts, faces)
    else:
        raise ConfigError(f"{target}: mesh suffix must be .ply or .obj, got {suffix!r}")
    rig = save_rig_sidecar(default_rig_path(target), template, axis, weights=weights)
    return target, rig
