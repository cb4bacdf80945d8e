"""A minimal glTF 2.0 reader and writer for rigged templates (``.glb`` and ``.gltf``).

Reading takes the first skinned mesh (the first node with both ``mesh`` and
``skin``): ``POSITION``, indices, ``JOINTS_0``/``WEIGHTS_0`` (and
``JOINTS_1``/``WEIGHTS_1``), optional ``COLOR_0``, and the skin's joints.
Joint rest positions come from the inverse bind matrices; node transforms
(``matrix`` or TRS) place the bind pose in the scene. Buffers may sit in the
GLB binary chunk, in base64 ``data:`` URIs or in external ``.bin`` files.
Draco and meshopt compression are not supported.

A *mapping file* (YAML, default ``configs/rigs/gltf_default.yaml``, Mixamo
names) turns the file's joints into torchcap's 16::

    format: torchcap-gltf-mapping   # optional marker
    version: 1                      # optional
    units: m                        # optional, glTF is metres (m | dm | cm | mm)
    frame: y_up                     # optional, glTF is +Y up, faces +Z (y_up | z_up | body)
    strip_namespace: true           # optional: "mixamorig:Hips" matches "Hips" (default true)
    joints:                         # all 16: where each torchcap joint sits
      pelvis: Hips                  #   one glTF joint, or [A, B] / {mid: [A, B]} for
      spine: {mid: [Spine1, Spine2]}  # a mean, {weighted: {A: 0.7, B: 0.3}}, and
      ...                           #   an optional offset: [x, y, z] in metres
    weights:                        # optional: glTF joints (names or patterns) whose
      spine: [LeftShoulder, RightShoulder]  # skin weights go to a torchcap joint

Every glTF joint's weights go to one torchcap joint: the one it is listed
for under ``weights``; else the joint it alone positions under ``joints``;
else the joint of its nearest such ancestor in the node hierarchy; else the
pelvis. A file written by :func:`save_gltf_template` records its own mapping
and loads without a mapping file.

Writing (:func:`save_gltf_template`) produces a ``.glb`` (or a ``.gltf`` with
the buffer embedded as base64) in glTF's own convention (metres, ``+Y`` up,
the actor facing ``+Z``), with a 16-joint skin whose node hierarchy follows
:data:`torchcap.rig.joints.PARENTS`.
"""

from __future__ import annotations

import base64
import json
import os
import struct
import urllib.parse
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from torchcap.atomic import atomic_write_bytes
from torchcap.errors import ConfigError, InputFileError, RigError
from torchcap.io._rigmap import (
    JointSource,
    assign_bones,
    build_template,
    check_format,
    check_keys,
    joint_positions,
    parse_bone_rules,
    parse_joint_sources,
    read_yaml,
)
from torchcap.io.axes import (
    DEFAULT_UNITS,
    from_body,
    resolve_frame,
    to_body,
    unit_scale,
)
from torchcap.io.mesh import one_line
from torchcap.paths import configs_dir
from torchcap.rig.joints import JOINT_INDEX, JOINT_NAMES, NUM_JOINTS, PARENTS

if TYPE_CHECKING:
    from torchcap.rig.template import Template

GLB_MAGIC = 0x46546C67  # b"glTF"
CHUNK_JSON = 0x4E4F534A
CHUNK_BIN = 0x004E4942
ARRAY_BUFFER = 34962
ELEMENT_ARRAY_BUFFER = 34963

_COMPONENT_DTYPES: dict[int, str] = {
    5120: "<i1", 5121: "<u1", 5122: "<i2", 5123: "<u2", 5125: "<u4", 5126: "<f4",
}
_DTYPE_COMPONENTS = {np.dtype(v).str: k for k, v in _COMPONENT_DTYPES.items()}
_TYPE_SIZES = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
_SIZE_TYPES = {1: "SCALAR", 2: "VEC2", 3: "VEC3", 4: "VEC4", 16: "MAT4"}
_UNSUPPORTED_EXTENSIONS = ("KHR_draco_mesh_compression", "EXT_meshopt_compression")
_MAPPING_KEYS = ("format", "version", "units", "frame", "strip_namespace", "joints", "weights")
MAPPING_FORMAT = "torchcap-gltf-mapping"
EXTRAS_KEY = "torchcap_joints"
"""Key of the skin's ``extras`` where :func:`save_gltf_template` records its joint names."""


def default_mapping_path() -> Path:
    """``configs/rigs/gltf_default.yaml``."""
    return configs_dir() / "rigs" / "gltf_default.yaml"


# ---------------------------------------------------------------- reading
class GltfDocument:
    """A parsed glTF file: its JSON and binary buffers, with accessor and node helpers.

    Args:
        path: The file (for messages and external buffers).
        gltf: The parsed JSON.
        buffers: The bytes of each buffer, in order.
    """

    def __init__(self, path: Path, gltf: dict[str, Any], buffers: list[bytes]) -> None:
        self.path = path
        self.json = gltf
        self.buffers = buffers
        self.nodes: list[dict[str, Any]] = list(gltf.get("nodes", []))
        self.parents: dict[int, int] = {}
        for i, node in enumerate(self.nodes):
            for child in node.get("children", []):
                self.parents[int(child)] = i
        self._world: dict[int, np.ndarray] = {}

    @classmethod
    def read(cls, path: str | os.PathLike[str]) -> GltfDocument:
        """Read a ``.glb`` or ``.gltf`` file.

        Raises:
            InputFileError: If the file or a buffer is missing, or the file is malformed.
        """
        p = Path(path)
        if not p.is_file():
            raise InputFileError(f"{p}: no such file; check the glTF path")
        data = p.read_bytes()
        bin_chunk: bytes | None = None
        if data[:4] == b"glTF":
            gltf, bin_chunk = _parse_glb(p, data)
        else:
            try:
                gltf = json.loads(data.decode("utf-8"))
            except (UnicodeDecodeError, json.JSONDecodeError) as exc:
                raise InputFileError(f"{p}: not a glTF file (neither GLB nor JSON: "
                                     f"{one_line(exc)}); re-export it as .glb") from None
        if not isinstance(gltf, dict) or not str(gltf.get("asset", {}).get("version", "")) \
                .startswith("2"):
            raise InputFileError(f"{p}: not a glTF 2.0 file (asset.version missing or not 2.x); "
                                 "re-export it as glTF 2.0")
        required = [e for e in gltf.get("extensionsRequired", []) if e in _UNSUPPORTED_EXTENSIONS]
        if required:
            raise InputFileError(f"{p}: uses {required[0]}, which torchcap cannot decode; "
                                 "re-export without mesh compression")
        buffers = [_load_buffer(p, i, b, bin_chunk) for i, b in enumerate(gltf.get("buffers", []))]
        return cls(p, gltf, buffers)

    def _fail(self, what: str) -> InputFileError:
        return InputFileError(f"{self.path}: {what}; the file is malformed, re-export it")

    def accessor(self, index: int) -> np.ndarray:
        """Read an accessor.

        Args:
            index: Accessor index.

        Returns:
            Array of shape ``(count, components)``; float32 when the accessor
            is float or ``normalized``, else its integer type.

        Raises:
            InputFileError: If the accessor or its buffer view is malformed.
        """
        try:
            acc = self.json["accessors"][int(index)]
            dtype = np.dtype(_COMPONENT_DTYPES[int(acc["componentType"])])
            ncomp = _TYPE_SIZES[str(acc["type"])]
            count = int(acc["count"])
        except (KeyError, IndexError, TypeError, ValueError):
            raise self._fail(f"accessor {index} is missing or invalid") from None
        if "bufferView" in acc:
            out = self._read_view(int(acc["bufferView"]), int(acc.get("byteOffset", 0)),
                                  dtype, ncomp, count)
        else:
            out = np.zeros((count, ncomp), dtype=dtype)
        sparse = acc.get("sparse")
        if sparse:
            out = out.copy()
            try:
                n = int(sparse["count"])
                idx_dtype = np.dtype(_COMPONENT_DTYPES[int(sparse["indices"]["componentType"])])
                idx = self._read_view(int(sparse["indices"]["bufferView"]),
                                      int(sparse["indices"].get("byteOffset", 0)), idx_dtype, 1, n)
                vals = self._read_view(int(sparse["values"]["bufferView"]),
                                       int(sparse["values"].get("byteOffset", 0)), dtype, ncomp, n)
            except (KeyError, TypeError, ValueError):
                raise self._fail(f"accessor {index} has an invalid sparse block") from None
            if n and int(idx.max()) >= count:
                raise self._fail(f"accessor {index} sparse indices exceed its count")
            out[idx[:, 0].astype(np.int64)] = vals
        if acc.get("normalized") and dtype.kind in "iu":
            scale = float(np.iinfo(dtype).max)
            return np.maximum(out.astype(np.float32) / scale, -1.0)
        return out

    def _read_view(self, view_index: int, offset: int, dtype: np.dtype, ncomp: int,
                   count: int) -> np.ndarray:
        try:
            view = self.json["bufferViews"][view_index]
            buf = self.buffers[int(view["buffer"])]
            start = int(view.get("byteOffset", 0)) + offset
            length = int(view["byteLength"])
        except (KeyError, IndexError, TypeError, ValueError):
            raise self._fail(f"buffer view {view_index} is missing or invalid") from None
        item = dtype.itemsize * ncomp
        stride = int(view.get("byteStride", 0)) or item
        if count == 0:
            return np.zeros((0, ncomp), dtype=dtype)
        need = stride * (count - 1) + item
        view_end = int(view.get("byteOffset", 0)) + length
        if start + need > view_end or view_end > len(buf):
            raise self._fail(f"buffer view {view_index} is shorter than its accessor")
        raw = np.frombuffer(buf, dtype=np.uint8, count=need, offset=start)
        if stride == item:
            return raw.view(dtype).reshape(count, ncomp)
        rows = (np.arange(count)[:, None] * stride + np.arange(item)[None, :])
        return np.ascontiguousarray(raw[rows]).view(dtype).reshape(count, ncomp)

    def node_name(self, index: int) -> str:
        """A node's name, ``node<i>`` when it has none."""
        return str(self.nodes[index].get("name") or f"node{index}")

    def local_matrix(self, index: int) -> np.ndarray:
        """Parent-from-node transform of a node, shape ``(4, 4)``."""
        node = self.nodes[index]
        if "matrix" in node:
            return np.asarray(node["matrix"], dtype=np.float64).reshape(4, 4).T
        m = np.eye(4)
        if "scale" in node:
            m = np.diag([*np.asarray(node["scale"], dtype=np.float64), 1.0])
        if "rotation" in node:
            r = np.eye(4)
            r[:3, :3] = _quat_to_matrix(np.asarray(node["rotation"], dtype=np.float64))
            m = r @ m
        if "translation" in node:
            t = np.eye(4)
            t[:3, 3] = np.asarray(node["translation"], dtype=np.float64)
            m = t @ m
        return m

    def world_matrix(self, index: int) -> np.ndarray:
        """Scene-from-node transform of a node, shape ``(4, 4)``."""
        chain = []
        i: int | None = index
        while i is not None and i not in self._world:
            if i in chain:
                raise self._fail("the node hierarchy has a cycle")
            chain.append(i)
            i = self.parents.get(i)
        acc = self._world[i] if i is not None else np.eye(4)
        for j in reversed(chain):
            acc = acc @ self.local_matrix(j)
            self._world[j] = acc
        return self._world[index]


def _parse_glb(path: Path, data: bytes) -> tuple[Any, bytes | None]:
    if len(data) < 20:
        raise InputFileError(f"{path}: truncated GLB header; the file is damaged, re-export it")
    magic, version, length = struct.unpack_from("<III", data, 0)
    if magic != GLB_MAGIC or version != 2:
        raise InputFileError(f"{path}: GLB version {version}, torchcap reads glTF 2.0 only")
    if length > len(data):
        raise InputFileError(f"{path}: GLB is truncated ({len(data)} of {length} bytes); "
                             "the file is damaged, re-export it")
    pos = 12
    gltf: Any = None
    bin_chunk: bytes | None = None
    while pos + 8 <= length:
        chunk_len, chunk_type = struct.unpack_from("<II", data, pos)
        body = data[pos + 8: pos + 8 + chunk_len]
        if len(body) != chunk_len:
            raise InputFileError(f"{path}: GLB chunk is truncated; the file is damaged")
        if chunk_type == CHUNK_JSON and gltf is None:
            try:
                gltf = json.loads(body.decode("utf-8"))
            except (UnicodeDecodeError, json.JSONDecodeError) as exc:
                raise InputFileError(f"{path}: GLB JSON chunk is invalid ({one_line(exc)})") \
                    from None
        elif chunk_type == CHUNK_BIN and bin_chunk is None:
            bin_chunk = body
        pos += 8 + chunk_len + (-chunk_len % 4)
    if gltf is None:
        raise InputFileError(f"{path}: GLB has no JSON chunk; the file is damaged")
    return gltf, bin_chunk


def _load_buffer(path: Path, index: int, buffer: dict[str, Any], bin_chunk: bytes | None) -> bytes:
    uri = buffer.get("uri")
    length = int(buffer.get("byteLength", 0))
    if uri is None:
        if bin_chunk is None or index != 0:
            raise InputFileError(f"{path}: buffer {index} has no data (no uri and no GLB binary "
                                 "chunk); re-export it")
        data = bin_chunk
    elif uri.startswith("data:"):
        header, _, payload = uri.partition(",")
        if ";base64" not in header:
            raise InputFileError(f"{path}: buffer {index} data URI is not base64")
        try:
            data = base64.b64decode(payload, validate=False)
        except ValueError as exc:
            raise InputFileError(f"{path}: buffer {index} base64 is invalid ({one_line(exc)})") \
                from None
    else:
        ext = path.parent / urllib.parse.unquote(uri)
        if not ext.is_file():
            raise InputFileError(f"{ext}: buffer file named by {path.name} is missing; keep it "
                                 "beside the .gltf or export a .glb")
        data = ext.read_bytes()
    if len(data) < length:
        raise InputFileError(f"{path}: buffer {index} holds {len(data)} bytes, byteLength says "
                             f"{length}; the file is damaged")
    return data


def _quat_to_matrix(q: np.ndarray) -> np.ndarray:
    n = float(np.linalg.norm(q))
    x, y, z, w = (q / n) if n > 0 else (0.0, 0.0, 0.0, 1.0)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def _primitive_triangles(doc: GltfDocument, prim: dict[str, Any], num_vertices: int) -> np.ndarray:
    mode = int(prim.get("mode", 4))
    if "indices" in prim:
        idx = doc.accessor(int(prim["indices"]))[:, 0].astype(np.int64)
    else:
        idx = np.arange(num_vertices, dtype=np.int64)
    if mode == 4:
        tris = idx[: len(idx) // 3 * 3].reshape(-1, 3)
    elif mode == 5:  # strip: alternate the winding
        k = np.arange(max(len(idx) - 2, 0))
        a, b = np.where(k % 2 == 0, k, k + 1), np.where(k % 2 == 0, k + 1, k)
        tris = np.stack([idx[a], idx[b], idx[k + 2]], axis=1)
    elif mode == 6:  # fan
        k = np.arange(1, max(len(idx) - 1, 1))
        tris = np.stack([np.full_like(k, idx[0]), idx[k], idx[k + 1]], axis=1) if len(k) else \
            np.zeros((0, 3), dtype=np.int64)
    else:
        return np.zeros((0, 3), dtype=np.int64)
    if len(tris) and (int(tris.min()) < 0 or int(tris.max()) >= num_vertices):
        raise doc._fail("triangle indices exceed the vertex count")
    return tris


class _SkinnedMesh:
    """Arrays of the first skinned mesh, in the glTF scene (file units and axes)."""

    def __init__(self, doc: GltfDocument) -> None:
        node_index = next((i for i, n in enumerate(doc.nodes) if "mesh" in n and "skin" in n),
                          None)
        if node_index is None:
            raise InputFileError(f"{doc.path}: no skinned mesh (a node with both 'mesh' and "
                                 "'skin'); export the model with its armature, or use a mesh "
                                 "plus a .rig.yaml sidecar")
        node = doc.nodes[node_index]
        try:
            mesh = doc.json["meshes"][int(node["mesh"])]
            skin = doc.json["skins"][int(node["skin"])]
            joint_nodes = [int(j) for j in skin["joints"]]
        except (KeyError, IndexError, TypeError, ValueError):
            raise doc._fail(f"node {node_index} names a missing mesh or skin") from None
        if not joint_nodes:
            raise doc._fail("the skin has no joints")
        verts, faces, pairs, colors = [], [], [], []
        offset = 0
        for prim in mesh.get("primitives", []):
            attrs = prim.get("attributes", {})
            if "POSITION" not in attrs or "JOINTS_0" not in attrs or "WEIGHTS_0" not in attrs:
                continue  # an unskinned part (or no geometry): it cannot follow the skeleton
            pos = doc.accessor(int(attrs["POSITION"])).astype(np.float64)
            tris = _primitive_triangles(doc, prim, len(pos))
            if len(tris) == 0:
                continue
            sets = []
            k = 0
            while f"JOINTS_{k}" in attrs and f"WEIGHTS_{k}" in attrs:
                js = doc.accessor(int(attrs[f"JOINTS_{k}"])).astype(np.int64)
                ws = doc.accessor(int(attrs[f"WEIGHTS_{k}"])).astype(np.float64)
                if js.shape != (len(pos), 4) or ws.shape != (len(pos), 4):
                    raise doc._fail(f"JOINTS_{k}/WEIGHTS_{k} do not match POSITION")
                sets.append((js, ws))
                k += 1
            verts.append(pos)
            faces.append(tris + offset)
            pairs.append(sets)
            col = np.ones((len(pos), 3))
            if "COLOR_0" in attrs:
                col = doc.accessor(int(attrs["COLOR_0"])).astype(np.float64)[:, :3]
            colors.append(col)
            offset += len(pos)
        if not verts:
            raise InputFileError(f"{doc.path}: the skinned mesh has no skinned triangles "
                                 "(POSITION, JOINTS_0, WEIGHTS_0 and triangle primitives)")
        self.node_index = node_index
        self.joint_nodes = joint_nodes
        self.vertices = np.concatenate(verts)
        self.faces = np.concatenate(faces)
        self.has_colors = any("COLOR_0" in p.get("attributes", {})
                              for p in mesh.get("primitives", []))
        self.colors = np.clip(np.concatenate(colors), 0.0, 1.0)
        self.skin_sets = pairs
        self.skin = skin
        num = len(joint_nodes)
        for sets in pairs:
            for js, _ in sets:
                if len(js) and (int(js.min()) < 0 or int(js.max()) >= num):
                    raise doc._fail(f"JOINTS_n index a joint outside the skin's {num}")
        self._place(doc)

    def _place(self, doc: GltfDocument) -> None:
        """Joint positions, and the bind-space-to-scene transform applied to everything."""
        worlds = np.stack([doc.world_matrix(j) for j in self.joint_nodes])
        if "inverseBindMatrices" in self.skin:
            ibm = doc.accessor(int(self.skin["inverseBindMatrices"])).astype(np.float64)
            if ibm.shape != (len(self.joint_nodes), 16):
                raise doc._fail("inverseBindMatrices does not match the skin's joints")
            ibm = ibm.reshape(-1, 4, 4).transpose(0, 2, 1)
            try:
                bind = np.linalg.inv(ibm)
            except np.linalg.LinAlgError:
                raise doc._fail("an inverse bind matrix is singular") from None
            joints_bind = bind[:, :3, 3]
            per_joint = worlds @ ibm  # scene-from-bind of each joint; equal in the bind pose
            ref = per_joint[0]
            tol = 1e-4 * (1.0 + float(np.abs(ref).max()))
            if float(np.abs(per_joint - ref).max()) <= tol:
                place = ref
            else:  # scene posed away from the bind pose: use the mesh node's placement
                place = doc.world_matrix(self.node_index)
            self.joints = joints_bind @ place[:3, :3].T + place[:3, 3]
        else:  # no bind matrices: the scene's current pose is the rest pose
            place = np.eye(4)
            self.joints = worlds[:, :3, 3]
        self.vertices = self.vertices @ place[:3, :3].T + place[:3, 3]
        if float(np.linalg.det(place[:3, :3])) < 0:
            self.faces = self.faces[:, ::-1].copy()


def _normalise_name(name: str, strip: bool) -> str:
    return name.rsplit(":", 1)[-1] if strip else name


def _mapping_from_extras(skin: dict[str, Any], names: Sequence[str]) -> dict[str, Any] | None:
    recorded = (skin.get("extras") or {}).get(EXTRAS_KEY)
    if not isinstance(recorded, dict) or set(recorded) != set(JOINT_NAMES):
        return None
    if not all(isinstance(v, str) and v in names for v in recorded.values()):
        return None
    return {"joints": dict(recorded), "strip_namespace": False}


def load_gltf_template(
    path: str | os.PathLike[str],
    mapping: str | os.PathLike[str] | None = None,
) -> Template:
    """Load a rigged glTF (``.glb`` / ``.gltf``) as a template.

    Args:
        path: The glTF file.
        mapping: Mapping YAML (module docstring); default: the joint names the
            file recorded when torchcap wrote it, else ``configs/rigs/gltf_default.yaml``.

    Returns:
        A :class:`~torchcap.rig.template.Template` in the body frame, metres,
        pelvis at the origin, 4 influences per vertex.

    Raises:
        InputFileError: If the file is missing, malformed or has no skinned mesh.
        RigError: If the mapping names unknown torchcap joints or glTF joints
            the skin lacks, or a vertex ends up without weight.
    """
    p = Path(path)
    doc = GltfDocument.read(p)
    mesh = _SkinnedMesh(doc)
    names = [doc.node_name(j) for j in mesh.joint_nodes]
    data = None if mapping is not None else _mapping_from_extras(mesh.skin, names)
    where = f"{p} (recorded joint names)"
    if data is None:
        map_path = Path(mapping) if mapping is not None else default_mapping_path()
        data = read_yaml(map_path, "mapping file")
        where = str(map_path)
    check_keys(data, _MAPPING_KEYS, where)
    check_format(data, MAPPING_FORMAT, where)
    try:
        scale = unit_scale(str(data.get("units", DEFAULT_UNITS)))
        frame = resolve_frame(str(data.get("frame", "y_up")))
    except ConfigError as exc:
        raise RigError(f"{where}: {exc}") from None
    strip = bool(data.get("strip_namespace", True))
    if "joints" not in data:
        raise RigError(f"{where}: no 'joints' table; map all {NUM_JOINTS} torchcap joints")
    sources = parse_joint_sources(data["joints"], where)
    sources = {k: JointSource(tuple(_normalise_name(n, strip) for n in s.names), s.weights,
                              s.offset) for k, s in sources.items()}
    rules = [(j, _normalise_name(n, strip))
             for j, n in parse_bone_rules(data.get("weights") or {}, where)]

    index: dict[str, int] = {}
    for k, name in enumerate(names):
        index.setdefault(_normalise_name(name, strip), k)

    def lookup(name: str) -> np.ndarray | None:
        k = index.get(name)
        return None if k is None else mesh.joints[k]

    shown = ", ".join(names[:12]) + (", ..." if len(names) > 12 else "")
    joints_m = joint_positions(sources, lookup, where, scale=scale,
                               known=f"{p.name} skin joints: {shown} ({len(names)} in all)")

    norm_names = [_normalise_name(n, strip) for n in names]
    explicit = assign_bones(norm_names, rules, where, require_all=False, require_used=False)
    implicit = {s.single: j for j, s in sources.items() if s.single is not None}
    node_to_skin = {node: k for k, node in enumerate(mesh.joint_nodes)}
    target = np.zeros(len(names), dtype=np.int64)
    for k, node in enumerate(mesh.joint_nodes):
        target[k] = JOINT_INDEX[_weight_target(doc, node, node_to_skin, norm_names, explicit,
                                               implicit)]

    dense = np.zeros((len(mesh.vertices), NUM_JOINTS))
    start = 0
    for sets in mesh.skin_sets:
        n = len(sets[0][0]) if sets else 0
        rows = np.arange(start, start + n)
        for js, ws in sets:
            for c in range(4):
                np.add.at(dense, (rows, target[js[:, c]]), np.clip(ws[:, c], 0.0, None))
        start += n
    verts = to_body(mesh.vertices, frame, scale)
    joints = to_body(joints_m, frame)
    colors = mesh.colors if mesh.has_colors else None
    return build_template(verts, mesh.faces, joints, dense, name=p.stem, where=f"{p}",
                          colors=colors)


def _weight_target(doc: GltfDocument, node: int, node_to_skin: dict[int, int],
                   names: Sequence[str], explicit: dict[str, str],
                   implicit: dict[str, str]) -> str:
    current: int | None = node
    while current is not None:
        k = node_to_skin.get(current)
        if k is not None:
            name = names[k]
            if name in explicit:
                return explicit[name]
            if name in implicit:
                return implicit[name]
        current = doc.parents.get(current)
    return JOINT_NAMES[0]


# ---------------------------------------------------------------- writing
class BufferBuilder:
    """Collects arrays into one binary buffer with glTF buffer views and accessors.

    Args:
        gltf: The glTF JSON under construction; ``bufferViews`` and
            ``accessors`` are appended to.
    """

    def __init__(self, gltf: dict[str, Any]) -> None:
        self.gltf = gltf
        self.data = bytearray()
        gltf.setdefault("bufferViews", [])
        gltf.setdefault("accessors", [])

    def add(self, array: np.ndarray, *, target: int | None = None, minmax: bool = False,
            kind: str | None = None) -> int:
        """Append an array as a new buffer view and accessor.

        Args:
            array: Shape ``(count,)`` or ``(count, components)``; dtype one of
                int8/uint8/int16/uint16/uint32/float32.
            target: Optional buffer view target (``ARRAY_BUFFER``, ...).
            minmax: Record per-component ``min``/``max`` (required for ``POSITION``).
            kind: Accessor type (default from the component count).

        Returns:
            The accessor index.
        """
        arr = np.ascontiguousarray(array)
        if arr.dtype.byteorder == ">":
            arr = arr.astype(arr.dtype.newbyteorder("<"))
        comps = 1 if arr.ndim == 1 else int(np.prod(arr.shape[1:]))
        flat = arr.reshape(len(arr), comps)
        component = _DTYPE_COMPONENTS.get(flat.dtype.str)
        if component is None:
            raise ConfigError(f"glTF cannot store dtype {arr.dtype}")
        self.data.extend(b"\0" * (-len(self.data) % 4))
        view: dict[str, Any] = {"buffer": 0, "byteOffset": len(self.data),
                                "byteLength": flat.nbytes}
        if target is not None:
            view["target"] = target
        self.data.extend(flat.tobytes())
        self.gltf["bufferViews"].append(view)
        acc: dict[str, Any] = {"bufferView": len(self.gltf["bufferViews"]) - 1,
                               "componentType": component, "count": len(flat),
                               "type": kind or _SIZE_TYPES[comps]}
        if minmax and len(flat):
            cast = float if flat.dtype.kind == "f" else int
            acc["min"] = [cast(x) for x in flat.min(0)]
            acc["max"] = [cast(x) for x in flat.max(0)]
        self.gltf["accessors"].append(acc)
        return len(self.gltf["accessors"]) - 1


def write_gltf(path: str | os.PathLike[str], gltf: dict[str, Any], binary: bytes) -> Path:
    """Write a glTF with one buffer atomically: ``.glb``, or ``.gltf`` with base64 data.

    Args:
        path: Destination, ``.glb`` or ``.gltf``.
        gltf: The JSON; its ``buffers`` are set here.
        binary: The bytes of buffer 0.

    Returns:
        The path written.

    Raises:
        ConfigError: If the suffix is neither ``.glb`` nor ``.gltf``.
    """
    target = Path(path)
    suffix = target.suffix.lower()
    doc = dict(gltf)
    if suffix == ".glb":
        doc["buffers"] = [{"byteLength": len(binary)}]
        js = json.dumps(doc, separators=(",", ":")).encode("utf-8")
        js += b" " * (-len(js) % 4)
        bin_body = bytes(binary) + b"\0" * (-len(binary) % 4)
        total = 12 + 8 + len(js) + 8 + len(bin_body)
        out = struct.pack("<III", GLB_MAGIC, 2, total)
        out += struct.pack("<II", len(js), CHUNK_JSON) + js
        out += struct.pack("<II", len(bin_body), CHUNK_BIN) + bin_body
        atomic_write_bytes(target, out)
    elif suffix == ".gltf":
        uri = "data:application/octet-stream;base64," + base64.b64encode(binary).decode("ascii")
        doc["buffers"] = [{"byteLength": len(binary), "uri": uri}]
        atomic_write_bytes(target, json.dumps(doc, indent=1).encode("utf-8"))
    else:
        raise ConfigError(f"{target}: glTF output must end in .glb or .gltf, got {suffix!r}")
    return target


def _check_joint_names(joint_names: Sequence[str] | None) -> list[str]:
    if joint_names is None:
        return list(JOINT_NAMES)
    names = [str(n) for n in joint_names]
    if len(names) != NUM_JOINTS or len(set(names)) != NUM_JOINTS or not all(names):
        raise RigError(f"joint_names must be {NUM_JOINTS} distinct non-empty names in torchcap "
                       f"joint order ({', '.join(JOINT_NAMES)}), got {len(names)}")
    return names


def rigged_gltf(
    template: Template,
    joint_names: Sequence[str] | None = None,
    *,
    lift_to_floor: bool = True,
) -> tuple[dict[str, Any], BufferBuilder]:
    """Build the glTF JSON and buffer of a rigged template (no file written).

    Node ``i`` is torchcap joint ``i``; the mesh node comes after the 16 joints.
    Callers may add more (e.g. animations) through the returned builder.

    Args:
        template: The template.
        joint_names: Node names of the 16 joints (default torchcap's names).
        lift_to_floor: Translate so the lowest vertex sits at ``y = 0``.

    Returns:
        ``(gltf JSON, BufferBuilder holding the binary buffer)``.

    Raises:
        RigError: If ``joint_names`` is not 16 distinct names.
    """
    names = _check_joint_names(joint_names)
    verts = from_body(template.vertices.detach().cpu().double().numpy(), "y_up")
    joints = from_body(template.bind_joints.detach().cpu().double().numpy(), "y_up")
    normals = from_body(template.normals.detach().cpu().double().numpy(), "y_up")
    if lift_to_floor:
        lift = -float(verts[:, 1].min())
        verts[:, 1] += lift
        joints[:, 1] += lift
    gltf: dict[str, Any] = {"asset": {"version": "2.0", "generator": "torchcap"}}
    builder = BufferBuilder(gltf)
    attrs = {
        "POSITION": builder.add(verts.astype(np.float32), target=ARRAY_BUFFER, minmax=True),
        "NORMAL": builder.add(normals.astype(np.float32), target=ARRAY_BUFFER),
    }
    if template.vertex_colors is not None:
        colors = template.vertex_colors.detach().cpu().numpy().astype(np.float32)
        attrs["COLOR_0"] = builder.add(colors, target=ARRAY_BUFFER)
    idx = template.skinning.skin_indices.detach().cpu().numpy()
    wts = template.skinning.skin_weights.detach().cpu().numpy().astype(np.float32)
    pad = -idx.shape[1] % 4
    idx = np.pad(idx, ((0, 0), (0, pad)))
    wts = np.pad(wts, ((0, 0), (0, pad)))
    for k in range(idx.shape[1] // 4):
        attrs[f"JOINTS_{k}"] = builder.add(idx[:, 4 * k: 4 * k + 4].astype(np.uint8),
                                           target=ARRAY_BUFFER)
        attrs[f"WEIGHTS_{k}"] = builder.add(wts[:, 4 * k: 4 * k + 4], target=ARRAY_BUFFER)
    faces = template.faces.detach().cpu().numpy().astype(np.uint32).reshape(-1)
    indices = builder.add(faces, target=ELEMENT_ARRAY_BUFFER)
    ibm = np.tile(np.eye(4), (NUM_JOINTS, 1, 1))
    ibm[:, :3, 3] = -joints
    ibm_acc = builder.add(ibm.transpose(0, 2, 1).reshape(NUM_JOINTS, 16).astype(np.float32),
                          kind="MAT4")
    nodes: list[dict[str, Any]] = []
    for j in range(NUM_JOINTS):
        parent = PARENTS[j]
        offset = joints[j] - (joints[parent] if parent >= 0 else 0.0)
        node: dict[str, Any] = {"name": names[j], "translation": [float(x) for x in offset]}
        children = [c for c in range(NUM_JOINTS) if PARENTS[c] == j]
        if children:
            node["children"] = children
        nodes.append(node)
    nodes.append({"name": template.name, "mesh": 0, "skin": 0})
    gltf.update({
        "scene": 0,
        "scenes": [{"nodes": [0, NUM_JOINTS]}],
        "nodes": nodes,
        "meshes": [{"name": template.name,
                    "primitives": [{"attributes": attrs, "indices": indices, "mode": 4}]}],
        "skins": [{"name": "torchcap_skeleton", "joints": list(range(NUM_JOINTS)),
                   "skeleton": 0, "inverseBindMatrices": ibm_acc,
                   "extras": {EXTRAS_KEY: dict(zip(JOINT_NAMES, names, strict=True))}}],
    })
    return gltf, builder


def save_gltf_template(
    path: str | os.PathLike[str],
    template: Template,
    joint_names: Sequence[str] | None = None,
    *,
    lift_to_floor: bool = True,
) -> Path:
    """Write a template as a rigged glTF atomically (``.glb``, or ``.gltf`` with base64 data).

    glTF convention: metres, ``+Y`` up, the actor faces ``+Z``. The skin has
    the 16 joints as nodes ``0..15`` in the hierarchy of
    :data:`torchcap.rig.joints.PARENTS`, identity rotations at rest. The file
    records its joint names, so :func:`load_gltf_template` reads it back
    without a mapping file.

    Args:
        path: Destination ``.glb`` or ``.gltf``.
        template: The template.
        joint_names: Node names of the 16 joints in torchcap order (default torchcap's).
        lift_to_floor: Stand the model on ``y = 0`` (the loader re-centres on the pelvis).

    Returns:
        The path written.

    Raises:
        RigError: If ``joint_names`` is not 16 distinct names.
        ConfigError: If the suffix is neither ``.glb`` nor ``.gltf``.
    """
    gltf, builder = rigged_gltf(template, joint_names, lift_to_floor=lift_to_floor)
    return write_gltf(path, gltf, bytes(builder.data))
