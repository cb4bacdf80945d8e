"""Triangle-mesh files: read any format trimesh knows, write binary PLY and OBJ.

Reading keeps the file's vertex order (no merging, no reordering), so vertex
indices in a rig sidecar refer to the file's own vertices. Polygons are
triangulated. The one exception is STL, which has no shared vertices: its
duplicate corners are merged.
"""

from __future__ import annotations

import io
import os
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from torchcap.atomic import atomic_path
from torchcap.errors import InputFileError, ShapeError


def one_line(exc: BaseException, limit: int = 200) -> str:
    """A short single-line description of an exception, for error messages."""
    text = " ".join(str(exc).split()) or type(exc).__name__
    if len(text) > limit:
        text = text[: limit - 3] + "..."
    return text


def _load_obj_arrays(path: Path) -> tuple[np.ndarray, np.ndarray]:
    # trimesh.load on an OBJ with texture coordinates needs Pillow and splits
    # vertices at UV seams; the lower-level reader with maintain_order keeps
    # the file's vertices exactly, and Trimesh() triangulates its polygons.
    import trimesh
    from trimesh.exchange.obj import load_obj

    data = path.read_bytes()
    if b"\x00" in data:
        raise ValueError("binary data, not a text OBJ file")
    with warnings.catch_warnings():  # trimesh warns on UV quirks that do not concern us
        warnings.simplefilter("ignore", RuntimeWarning)
        loaded = load_obj(io.StringIO(data.decode("utf-8", errors="replace")),
                          skip_materials=True, maintain_order=True)
    verts: list[np.ndarray] = []
    faces: list[np.ndarray] = []
    offset = 0
    for geom in loaded.get("geometry", {}).values():
        mesh = trimesh.Trimesh(vertices=geom.get("vertices"), faces=geom.get("faces"),
                               process=False)
        v = np.asarray(mesh.vertices, dtype=np.float64).reshape(-1, 3)
        verts.append(v)
        faces.append(np.asarray(mesh.faces, dtype=np.int64).reshape(-1, 3) + offset)
        offset += len(v)
    if not verts:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    return np.concatenate(verts), np.concatenate(faces)


def _load_trimesh_arrays(path: Path) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    mesh: Any = trimesh.load(path, process=False, force="mesh")
    if path.suffix.lower() == ".stl" and len(getattr(mesh, "faces", ())) > 0:
        mesh.merge_vertices()
    verts = np.asarray(getattr(mesh, "vertices", np.zeros((0, 3))), dtype=np.float64)
    faces = np.asarray(getattr(mesh, "faces", np.zeros((0, 3))), dtype=np.int64)
    return verts.reshape(-1, 3), faces.reshape(-1, 3)


def load_mesh(path: str | os.PathLike[str]) -> tuple[np.ndarray, np.ndarray]:
    """Read a triangle mesh (OBJ, PLY, OFF, STL, ... anything trimesh reads).

    Args:
        path: The mesh file.

    Returns:
        ``(vertices (V, 3) float64, faces (F, 3) int64)`` in the file's own
        units and axes, vertices in file order; polygons are triangulated.

    Raises:
        InputFileError: If the file is missing, cannot be parsed, or has no
            faces (a point cloud).
    """
    p = Path(path)
    if not p.is_file():
        what = "is a folder, not a mesh file" if p.is_dir() else "no such file"
        raise InputFileError(f"{p}: {what}; check the mesh path")
    try:
        if p.suffix.lower() == ".obj":
            verts, faces = _load_obj_arrays(p)
        else:
            verts, faces = _load_trimesh_arrays(p)
    except Exception as exc:  # trimesh raises many types on corrupt input
        # trimesh falls back to optional text-encoding detectors on undecodable
        # bytes; a missing detector only means the file is not valid text.
        reason = (f"not a valid {p.suffix or 'mesh'} file" if isinstance(exc, ImportError)
                  else one_line(exc))
        raise InputFileError(
            f"{p}: cannot read as a mesh ({reason}); re-export it as OBJ or PLY"
        ) from None
    if len(faces) == 0:
        raise InputFileError(
            f"{p} has no faces; torchcap needs a triangle mesh (point clouds are not templates)"
        )
    if len(verts) == 0 or int(faces.min()) < 0 or int(faces.max()) >= len(verts):
        raise InputFileError(f"{p}: faces index missing vertices; the file is corrupt, "
                             "re-export it")
    if not np.isfinite(verts).all():
        raise InputFileError(f"{p}: vertices hold NaN or infinite values; re-export the mesh")
    return verts, faces


def _check_mesh_arrays(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3:
        raise ShapeError(f"vertices must have shape (V, 3), got {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3 or not np.issubdtype(f.dtype, np.integer):
        raise ShapeError(f"faces must be an integer array of shape (F, 3), got {f.shape} {f.dtype}")
    if len(f) and (int(f.min()) < 0 or int(f.max()) >= len(v)):
        raise ShapeError(f"faces index vertices outside [0, {len(v)})")
    return v, f.astype(np.int64)


def _as_colors_u8(colors: np.ndarray, num_vertices: int) -> np.ndarray:
    c = np.asarray(colors)
    if c.shape != (num_vertices, 3):
        raise ShapeError(f"colors must have shape ({num_vertices}, 3), got {c.shape}")
    if np.issubdtype(c.dtype, np.integer):
        return np.clip(c, 0, 255).astype(np.uint8)
    return np.round(np.clip(c.astype(np.float64), 0.0, 1.0) * 255.0).astype(np.uint8)


def save_ply(
    path: str | os.PathLike[str],
    vertices: np.ndarray,
    faces: np.ndarray,
    colors: np.ndarray | None = None,
) -> Path:
    """Write a binary little-endian PLY atomically.

    Args:
        path: Destination file.
        vertices: Vertices, shape ``(V, 3)`` (stored as float32).
        faces: Triangles, shape ``(F, 3)``, integer (stored as int32).
        colors: Optional per-vertex RGB, shape ``(V, 3)``: floats in ``[0, 1]``
            or integers in ``[0, 255]`` (stored as uchar).

    Returns:
        The path written.

    Raises:
        ShapeError: If an array has the wrong shape or faces index missing vertices.
    """
    v, f = _check_mesh_arrays(vertices, faces)
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    rgb = None
    if colors is not None:
        rgb = _as_colors_u8(colors, len(v))
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    vert_rec = np.empty(len(v), dtype=np.dtype(fields))
    vert_rec["x"], vert_rec["y"], vert_rec["z"] = v[:, 0], v[:, 1], v[:, 2]
    if rgb is not None:
        vert_rec["red"], vert_rec["green"], vert_rec["blue"] = rgb[:, 0], rgb[:, 1], rgb[:, 2]
    face_rec = np.empty(len(f), dtype=np.dtype([("n", "u1"), ("idx", "<i4", (3,))]))
    face_rec["n"] = 3
    face_rec["idx"] = f
    header = ["ply", "format binary_little_endian 1.0", "comment written by torchcap",
              f"element vertex {len(v)}", "property float x", "property float y",
              "property float z"]
    if rgb is not None:
        header += ["property uchar red", "property uchar green", "property uchar blue"]
    header += [f"element face {len(f)}", "property list uchar int vertex_indices", "end_header"]
    target = Path(path)
    with atomic_path(target) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(("\n".join(header) + "\n").encode("ascii"))
            fh.write(vert_rec.tobytes())
            fh.write(face_rec.tobytes())
    return target


def save_obj(path: str | os.PathLike[str], vertices: np.ndarray, faces: np.ndarray) -> Path:
    """Write a Wavefront OBJ (vertices and triangles only) atomically.

    Args:
        path: Destination file.
        vertices: Vertices, shape ``(V, 3)``.
        faces: Triangles, shape ``(F, 3)``, integer, 0-based.

    Returns:
        The path written.

    Raises:
        ShapeError: If an array has the wrong shape or faces index missing vertices.
    """
    v, f = _check_mesh_arrays(vertices, faces)
    lines = ["# written by torchcap"]
    lines += [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in v.tolist()]
    lines += [f"f {a} {b} {c}" for a, b, c in (f + 1).tolist()]
    target = Path(path)
    with atomic_path(target) as tmp:
        tmp.write_text("\n".join(lines) + "\n", encoding="ascii")
    return target
