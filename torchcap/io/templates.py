"""Loading a template from any supported file: the format dispatch behind ``Template.load``.

:func:`load_template` picks the reader by the path:

* ``.npz``: torchcap's own format (:meth:`~torchcap.rig.template.Template.load_npz`);
* ``.glb`` / ``.gltf``: a rigged glTF (:func:`~torchcap.io.gltf.load_gltf_template`);
* ``.obj`` / ``.ply`` / ``.off`` / ``.stl``: a mesh with its rig sidecar
  (:func:`~torchcap.io.sidecar.load_mesh_with_rig`);
* a folder: a MakeHuman export (:func:`~torchcap.io.makehuman.load_makehuman`).

io depends on rig, never the reverse: :mod:`torchcap.rig.template` declares a
loader hook and this module fills it when :mod:`torchcap.io` is imported (as
``import torchcap`` does), so ``Template.load`` is a thin delegate to
:func:`load_template`.
"""

from __future__ import annotations

import os
from pathlib import Path

from torchcap.errors import InputFileError
from torchcap.rig.template import GLTF_SUFFIXES, MESH_SUFFIXES, Template, set_template_loader


def load_template(
    path: str | os.PathLike[str],
    *,
    rig: str | os.PathLike[str] | None = None,
    mapping: str | os.PathLike[str] | None = None,
) -> Template:
    """Load a template from a file or folder (module doc for the formats).

    Args:
        path: The template file or MakeHuman folder.
        rig: Rig sidecar of a plain mesh (default ``<mesh>.rig.yaml`` beside it).
        mapping: Joint-name mapping YAML of a glTF or MakeHuman rig (default:
            ``configs/rigs/gltf_default.yaml`` or ``configs/rigs/makehuman_hm08.yaml``).

    Returns:
        The :class:`~torchcap.rig.template.Template`.

    Raises:
        InputFileError: If the path is missing, of an unsupported type, unreadable or
            malformed, or a plain mesh without its rig sidecar.
        RigError: If the rig names unknown joints.
    """
    p = Path(path)
    if not p.exists():
        raise InputFileError(f"{p}: no such file or folder; check the template path")
    if p.is_dir():
        from torchcap.io.makehuman import load_makehuman

        return load_makehuman(p, mapping=mapping)
    suffix = p.suffix.lower()
    if suffix == ".npz":
        return Template.load_npz(p)
    if suffix in GLTF_SUFFIXES:
        from torchcap.io.gltf import load_gltf_template

        return load_gltf_template(p, mapping=mapping)
    if suffix in MESH_SUFFIXES:
        from torchcap.io.sidecar import load_mesh_with_rig

        return load_mesh_with_rig(p, rig=rig)
    raise InputFileError(
        f"{p}: unsupported template type {suffix!r}; use .npz, .glb/.gltf, "
        f"{'/'.join(MESH_SUFFIXES)} with a rig sidecar, or a MakeHuman folder"
    )


set_template_loader(load_template)

__all__ = ["load_template"]
