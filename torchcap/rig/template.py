"""The :class:`Template`: the actor's mesh, skeleton and skinning in one module."""

from __future__ import annotations

import functools
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from torchcap._checks import check_finite, check_last_dims
from torchcap.atomic import atomic_path
from torchcap.errors import InputFileError, ShapeError
from torchcap.functional.skinning import SkinWeights
from torchcap.geometry.mesh import check_faces, vertex_normals
from torchcap.rig.formats import NATIVE_FORMAT, NATIVE_VERSION
from torchcap.rig.joints import NUM_JOINTS, NUM_PARAMS, NUM_ROOT_PARAMS
from torchcap.rig.skeleton import Skeleton
from torchcap.rig.skinning import LinearBlendSkinning

MESH_SUFFIXES = (".obj", ".ply", ".off", ".stl")
GLTF_SUFFIXES = (".glb", ".gltf")

TemplateLoader = Callable[..., "Template"]
"""``loader(path, *, rig=None, mapping=None) -> Template``: the format dispatch."""

_LOADER: TemplateLoader | None = None


def set_template_loader(loader: TemplateLoader) -> None:
    """Install the format dispatch behind :meth:`Template.load`.

    :mod:`torchcap.io.templates` installs :func:`torchcap.io.load_template` when it
    is imported, so that rig never imports io (docs/architecture.md).

    Args:
        loader: Called as ``loader(path, rig=..., mapping=...)``.
    """
    global _LOADER
    _LOADER = loader


class Template(nn.Module):
    """An actor template: mesh in the body frame, canonical skeleton and skin weights.

    The mesh lives in the body frame of docs/conventions.md (``+x`` the actor's
    left, ``+y`` down, ``+z`` back, metres) with the pelvis joint at the origin,
    modelled in the **bind pose** ``bind_params``: the pose of the canonical
    skeleton (T-pose at zero) in which the mesh was made. The default template's
    bind pose is zero; an imported A-pose mesh has its shoulders lowered there.
    So ``pose(bind_params)`` returns the mesh as modelled, ``pose(zeros)`` the
    canonical T-pose, and joint limits mean the same for every template.
    Buffers only; pose parameters come in through :meth:`pose`.

    Args:
        vertices: Rest vertices, shape ``(V, 3)``, metres.
        faces: Triangles, shape ``(F, 3)``, int64, counter-clockwise from outside.
        skeleton: The rig's :class:`Skeleton` (its rest pose matches ``vertices``).
        skin_weights: :class:`SkinWeights` ``(V, K)`` or dense ``(V, 16)`` weights.
        vertex_colors: Optional RGB colours in ``[0, 1]``, shape ``(V, 3)``.
        name: A label, stored with the template.
        max_influences: Influences kept per vertex (top-k, renormalised).
        bind_params: Pose ``(33,)`` in which the mesh was modelled; default zeros.
            Its root entries (translation, rotation) must be zero.
    """

    faces: torch.Tensor
    bind_params: torch.Tensor
    vertex_colors: torch.Tensor | None

    def __init__(
        self,
        vertices: torch.Tensor,
        faces: torch.Tensor,
        skeleton: Skeleton,
        skin_weights: SkinWeights | torch.Tensor,
        *,
        vertex_colors: torch.Tensor | None = None,
        name: str = "template",
        max_influences: int = 4,
        bind_params: torch.Tensor | None = None,
    ) -> None:
        super().__init__()
        vertices = torch.as_tensor(vertices)
        check_last_dims(vertices, (3,), "vertices")
        if vertices.dim() != 2 or vertices.shape[0] == 0:
            raise ShapeError(
                f"vertices must have shape (V, 3) with V > 0, got {tuple(vertices.shape)}"
            )
        if not vertices.is_floating_point():
            vertices = vertices.to(torch.get_default_dtype())
        check_finite(vertices, "vertices")
        faces = torch.as_tensor(faces)
        check_faces(faces, vertices.shape[0])
        faces = faces.long()
        skeleton = skeleton.to(vertices.dtype)
        if bind_params is None:
            bind = torch.zeros(NUM_PARAMS, dtype=vertices.dtype)
        else:
            bind = torch.as_tensor(bind_params, dtype=vertices.dtype).clone()
            check_last_dims(bind, (NUM_PARAMS,), "bind_params")
            check_finite(bind, "bind_params")
            if bind.dim() != 1 or bool((bind[:NUM_ROOT_PARAMS] != 0).any()):
                raise ShapeError("bind_params must be one (33,) pose with a zero root")
        normals = vertex_normals(vertices, faces)
        self.skeleton = skeleton
        self.register_buffer("bind_params", bind)
        self.skinning = LinearBlendSkinning(
            vertices,
            skin_weights,
            skeleton(bind).transforms,
            max_influences=max_influences,
            rest_normals=normals,
        )
        self.register_buffer("faces", faces.clone())
        if vertex_colors is not None:
            colors = torch.as_tensor(vertex_colors, dtype=vertices.dtype)
            if colors.shape != vertices.shape:
                raise ShapeError(
                    f"vertex_colors must have shape {tuple(vertices.shape)}, "
                    f"got {tuple(colors.shape)}"
                )
            self.register_buffer("vertex_colors", colors.clamp(0.0, 1.0).clone())
        else:
            self.vertex_colors = None
        self.name = str(name)

    # ------------------------------------------------------------------ data
    @property
    def vertices(self) -> torch.Tensor:
        """Rest vertices, shape ``(V, 3)``."""
        return self.skinning.rest_vertices

    @property
    def bind_joints(self) -> torch.Tensor:
        """Joint positions of the bind pose (the mesh as modelled), shape ``(16, 3)``."""
        return self.skeleton(self.bind_params).joints

    @property
    def normals(self) -> torch.Tensor:
        """Rest vertex normals, shape ``(V, 3)``."""
        normals = self.skinning.rest_normals
        if normals is None:  # always set by __init__
            raise RuntimeError("template lost its rest normals")
        return normals

    @property
    def skin_weights(self) -> SkinWeights:
        """Sparse skin weights, :class:`SkinWeights` with ``(V, K)`` tensors."""
        return self.skinning.skin

    @property
    def num_vertices(self) -> int:
        """``V``."""
        return self.skinning.num_vertices

    def pose(self, params: torch.Tensor) -> torch.Tensor:
        """Skinned vertices for pose parameters.

        Args:
            params: Pose parameters, shape ``(..., 33)``.

        Returns:
            Vertices in the camera frame, shape ``(..., V, 3)``.
        """
        return self.skinning(self.skeleton(params).transforms)

    def pose_with_normals(self, params: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Skinned vertices and unit normals, each ``(..., V, 3)``, for ``params (..., 33)``."""
        return self.skinning.forward_with_normals(self.skeleton(params).transforms)

    def forward(self, params: torch.Tensor) -> torch.Tensor:
        """Same as :meth:`pose`."""
        return self.pose(params)

    # ------------------------------------------------------------ factories
    @classmethod
    def default(cls, height: float = 1.75) -> Template:
        """The embedded procedural default template (generated, nothing downloaded).

        Args:
            height: Body height in metres.

        Returns:
            A new :class:`Template`, deterministic for a given height.
        """
        arrays = _default_arrays(float(height))
        return cls.from_arrays(arrays)

    @classmethod
    def from_bind_pose(
        cls,
        vertices: torch.Tensor,
        faces: torch.Tensor,
        joints: torch.Tensor,
        skin_weights: SkinWeights | torch.Tensor,
        *,
        vertex_colors: torch.Tensor | None = None,
        name: str = "template",
        max_influences: int = 4,
    ) -> Template:
        """Build from a mesh and joints in any rest pose (A-pose, T-pose, ...).

        The limbs are straightened into the canonical skeleton and the mesh's pose
        becomes :attr:`bind_params` (see :mod:`torchcap.rig.bind_pose`). Mesh and
        joints are moved so the pelvis is at the origin.

        Args:
            vertices: Mesh vertices, shape ``(V, 3)``, metres, body frame.
            faces: Triangles, shape ``(F, 3)``.
            joints: The mesh's joint positions, shape ``(16, 3)``, same frame.
            skin_weights: :class:`SkinWeights` ``(V, K)`` or dense ``(V, 16)``.
            vertex_colors: Optional RGB in ``[0, 1]``, shape ``(V, 3)``.
            name: A label.
            max_influences: Influences kept per vertex.

        Returns:
            A new :class:`Template` whose :attr:`bind_joints` match ``joints``.

        Raises:
            RigError: If the pose cannot be expressed within the joint limits.
        """
        from torchcap.rig.bind_pose import canonicalize_rig

        verts = torch.as_tensor(vertices)
        if not verts.is_floating_point():
            verts = verts.to(torch.get_default_dtype())
        j = torch.as_tensor(joints, dtype=verts.dtype)
        skeleton, bind = canonicalize_rig(j.detach().cpu().double().numpy(), dtype=verts.dtype)
        return cls(
            verts - j[0],
            faces,
            skeleton,
            skin_weights,
            vertex_colors=vertex_colors,
            name=name,
            max_influences=max_influences,
            bind_params=bind,
        )

    @classmethod
    def from_arrays(cls, arrays: dict[str, Any]) -> Template:
        """Build from the arrays of the native format (see :meth:`save`)."""
        colors = arrays.get("vertex_colors")
        bind = arrays.get("bind_params")
        skin = SkinWeights(
            torch.tensor(np.array(arrays["skin_indices"]), dtype=torch.long),
            torch.tensor(np.array(arrays["skin_weights"])),
        )
        verts = torch.tensor(np.array(arrays["vertices"]))
        return cls(
            verts,
            torch.tensor(np.array(arrays["faces"]), dtype=torch.long),
            Skeleton(torch.tensor(np.array(arrays["rest_joints"]), dtype=verts.dtype)),
            skin,
            vertex_colors=None if colors is None else torch.tensor(np.array(colors)),
            name=str(arrays.get("name", "template")),
            max_influences=int(np.asarray(arrays["skin_indices"]).shape[1]),
            bind_params=None if bind is None else torch.tensor(np.array(bind)),
        )

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The native-format arrays: everything needed to rebuild this template exactly."""
        out: dict[str, np.ndarray] = {
            "format": np.asarray(NATIVE_FORMAT),
            "version": np.asarray(NATIVE_VERSION),
            "name": np.asarray(self.name),
            "vertices": self.vertices.detach().cpu().numpy(),
            "faces": self.faces.detach().cpu().numpy(),
            "rest_joints": self.skeleton.rest_joints.detach().cpu().numpy(),
            "skin_indices": self.skinning.skin_indices.detach().cpu().numpy(),
            "skin_weights": self.skinning.skin_weights.detach().cpu().numpy(),
            "bind_params": self.bind_params.detach().cpu().numpy(),
        }
        if self.vertex_colors is not None:
            out["vertex_colors"] = self.vertex_colors.detach().cpu().numpy()
        return out

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write torchcap's own format (``.npz``) atomically.

        Args:
            path: Destination; ``.npz`` is appended when missing.

        Returns:
            The path written.
        """
        target = Path(path)
        if target.suffix != ".npz":
            target = target.with_name(target.name + ".npz")
        with atomic_path(target) as tmp:
            with open(tmp, "wb") as fh:
                np.savez(fh, **self.to_arrays())  # type: ignore[arg-type]
        return target

    @classmethod
    def load(
        cls,
        path: str | os.PathLike[str],
        *,
        rig: str | os.PathLike[str] | None = None,
        mapping: str | os.PathLike[str] | None = None,
    ) -> Template:
        """Load a template from a file or folder: delegates to :func:`torchcap.io.load_template`.

        Supported inputs:

        * ``.npz``: torchcap's own format (from :meth:`save`);
        * ``.glb`` / ``.gltf``: a rigged glTF whose joints map to the 16 through
          ``mapping`` (a YAML file, default ``configs/rigs/gltf_default.yaml``);
        * ``.obj`` / ``.ply`` / ``.off`` / ``.stl``: a mesh plus a rig sidecar,
          ``rig`` or ``<mesh>.rig.yaml`` beside it;
        * a MakeHuman folder (``base.obj``, ``*.mhskel``, ``*.mhw``), mapped by
          ``mapping`` (default ``configs/rigs/makehuman_hm08.yaml``).

        Raises:
            InputFileError: If the file is missing, unreadable or malformed.
            RigError: If the rig names unknown joints.
        """
        if _LOADER is None:  # only when torchcap.io was never imported (import torchcap does)
            raise InputFileError("no template loader is registered; import torchcap.io first")
        return _LOADER(path, rig=rig, mapping=mapping)

    @classmethod
    def load_npz(cls, path: str | os.PathLike[str]) -> Template:
        """Load torchcap's own format (from :meth:`save`).

        Raises:
            InputFileError: If the file is unreadable or not a torchcap template.
        """
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as data:
                arrays = {k: data[k] for k in data.files}
        except (OSError, ValueError) as exc:
            raise InputFileError(f"{path}: cannot read as a torchcap template ({exc})") from None
        if str(arrays.get("format", "")) != NATIVE_FORMAT:
            raise InputFileError(
                f"{path}: not a torchcap template (missing 'format' key); "
                "save one with Template.save"
            )
        missing = [
            k
            for k in ("vertices", "faces", "rest_joints", "skin_indices", "skin_weights")
            if k not in arrays
        ]
        if missing:
            raise InputFileError(f"{path}: torchcap template lacks {', '.join(missing)}")
        try:
            return cls.from_arrays(arrays)
        except ShapeError as exc:
            raise InputFileError(f"{path}: {exc}") from None

    def extra_repr(self) -> str:
        """Summary for ``print(template)``."""
        return (
            f"name={self.name!r}, vertices={self.num_vertices}, faces={int(self.faces.shape[0])}, "
            f"joints={NUM_JOINTS}, influences={int(self.skinning.skin_indices.shape[1])}"
        )


@functools.lru_cache(maxsize=4)
def _default_arrays(height: float) -> dict[str, Any]:
    from torchcap.rig.default_template import build_default_arrays

    arrays = build_default_arrays(height)
    for value in arrays.values():
        if isinstance(value, np.ndarray):
            value.setflags(write=False)
    return arrays
