"""File input and output: meshes, rigs, templates, motion, masks and videos; all writes are atomic.

=================================  ============================================================
name                               what
=================================  ============================================================
:func:`load_template`              any template file or MakeHuman folder (:mod:`.templates`)
:func:`load_mesh`                  a triangle mesh, vertex order kept (:mod:`.mesh`)
:func:`save_ply`, :func:`save_obj` binary PLY and OBJ meshes
:func:`load_gltf_template`         a rigged glTF/GLB (:mod:`.gltf`)
:func:`save_gltf_template`         a template as a rigged glTF/GLB
:func:`load_mesh_with_rig`         a mesh with its ``.rig.yaml`` sidecar (:mod:`.sidecar`)
:func:`save_mesh_with_rig`         a template as a mesh plus sidecar
:func:`load_makehuman`             a MakeHuman folder (:mod:`.makehuman`)
:func:`read_bvh`, :func:`write_bvh` BVH motion (:mod:`.bvh`)
:func:`load_masks`                 mask sequences, ``.npz`` or PNG folders (:mod:`.masks`)
:func:`pack_masks`                 bit-packed mask arrays for ``.npz``
:func:`open_video_writer`          an mp4v video writer (:mod:`.video`)
:func:`to_body`, :func:`from_body` file axes to torchcap's body frame (:mod:`.axes`)
:func:`atomic_path` & co.          atomic writes (:mod:`torchcap.atomic`)
=================================  ============================================================

The readers are imported on first use; :func:`load_template` is imported at
once, since it installs the loader behind ``Template.load``.
"""

from typing import TYPE_CHECKING

from torchcap._lazy import lazy_getattr
from torchcap.atomic import atomic_path, atomic_write_bytes, atomic_write_text
from torchcap.io.templates import load_template

_LAZY = {
    "load_mesh": "torchcap.io.mesh",
    "save_ply": "torchcap.io.mesh",
    "save_obj": "torchcap.io.mesh",
    "load_gltf_template": "torchcap.io.gltf",
    "save_gltf_template": "torchcap.io.gltf",
    "load_mesh_with_rig": "torchcap.io.sidecar",
    "save_mesh_with_rig": "torchcap.io.sidecar",
    "load_makehuman": "torchcap.io.makehuman",
    "read_bvh": "torchcap.io.bvh",
    "write_bvh": "torchcap.io.bvh",
    "load_masks": "torchcap.io.masks",
    "pack_masks": "torchcap.io.masks",
    "open_video_writer": "torchcap.io.video",
    "to_body": "torchcap.io.axes",
    "from_body": "torchcap.io.axes",
}

__getattr__ = lazy_getattr(__name__, _LAZY)

if TYPE_CHECKING:
    from torchcap.io.axes import from_body, to_body
    from torchcap.io.bvh import read_bvh, write_bvh
    from torchcap.io.gltf import load_gltf_template, save_gltf_template
    from torchcap.io.makehuman import load_makehuman
    from torchcap.io.masks import load_masks, pack_masks
    from torchcap.io.mesh import load_mesh, save_obj, save_ply
    from torchcap.io.sidecar import load_mesh_with_rig, save_mesh_with_rig
    from torchcap.io.video import open_video_writer

__all__ = [
    "atomic_path",
    "atomic_write_bytes",
    "atomic_write_text",
    "from_body",
    "load_gltf_template",
    "load_makehuman",
    "load_masks",
    "load_mesh",
    "load_mesh_with_rig",
    "load_template",
    "open_video_writer",
    "pack_masks",
    "read_bvh",
    "save_gltf_template",
    "save_mesh_with_rig",
    "save_obj",
    "save_ply",
    "to_body",
    "write_bvh",
]
