"""Triangle-mesh helpers in torch: normals and validation."""

from __future__ import annotations

import torch

from torchcap._checks import check_last_dims
from torchcap.errors import ShapeError


def check_faces(faces: torch.Tensor, num_vertices: int, name: str = "faces") -> None:
    """Raise unless ``faces`` is a non-empty ``(F, 3)`` integer tensor indexing ``num_vertices``."""
    if faces.dim() != 2 or faces.shape[1] != 3:
        raise ShapeError(f"{name} must have shape (F, 3), got {tuple(faces.shape)}")
    if faces.shape[0] == 0:
        raise ShapeError(f"{name} is empty: the mesh has no faces")
    if faces.is_floating_point():
        raise ShapeError(f"{name} must be an integer tensor, got {faces.dtype}")
    if int(faces.min()) < 0 or int(faces.max()) >= num_vertices:
        raise ShapeError(f"{name} index vertices outside [0, {num_vertices})")


def face_normals(vertices: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    """Unnormalised face normals (twice the face area in length).

    Args:
        vertices: Vertices, shape ``(..., V, 3)``.
        faces: Triangles, shape ``(F, 3)``, counter-clockwise seen from outside.

    Returns:
        Normals, shape ``(..., F, 3)``.
    """
    return face_normals_and_corners(vertices, faces)[0]


def face_normals_and_corners(vertices: torch.Tensor, faces: torch.Tensor
                             ) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`face_normals` and each face's first corner, ``(..., F, 3)`` each.

    The corners are gathered once (``index_select`` over the vertex dimension,
    faster than three advanced-indexing gathers on large batches), so a caller
    that needs a point of each face's plane (a facing test) does not gather again.
    """
    check_last_dims(vertices, (3,), "vertices")
    corners = vertices.index_select(-2, faces.reshape(-1)).reshape(
        *vertices.shape[:-2], faces.shape[0], 3, 3)
    a = corners[..., 0, :]
    return torch.linalg.cross(corners[..., 1, :] - a, corners[..., 2, :] - a), a


def vertex_normals(vertices: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    """Area-weighted unit vertex normals.

    Args:
        vertices: Vertices, shape ``(..., V, 3)``.
        faces: Triangles, shape ``(F, 3)``.

    Returns:
        Unit normals, shape ``(..., V, 3)``; zero for isolated vertices.
    """
    fn = face_normals(vertices, faces)
    out = torch.zeros_like(vertices)
    for k in range(3):
        out = out.index_add(-2, faces[:, k], fn)
    norm = out.norm(dim=-1, keepdim=True)
    return out / norm.clamp_min(torch.finfo(out.dtype).tiny)
