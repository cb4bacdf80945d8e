from __future__ import annotations

import base64
import json
import struct
from pathlib import Path

import numpy as np
import pytest
import trimesh
import yaml

from torchcap.errors import InputFileError, RigError
from torchcap.io.axes import from_body, to_body
from torchcap.io.gltf import (
    ARRAY_BUFFER,
    BufferBuilder,
    GltfDocument,
    load_gltf_template,
    save_gltf_template,
    write_gltf,
)
from torchcap.rig import joints as J
from torchcap.rig.template import Template

CUSTOM = ["Root", "Chest", "NeckBase", "Skull", "L_Arm", "L_Fore", "L_Hand", "R_Arm", "R_Fore",
          "R_Hand", "L_Thigh", "L_Shin", "L_Foot", "R_Thigh", "R_Shin", "R_Foot"]


def _mapping(path: Path, names: list[str] = CUSTOM, **extra) -> Path:
    data = {"joints": dict(zip(J.JOINT_NAMES, names, strict=True))}
    data.update(extra)
    path.write_text(yaml.safe_dump(data))
    return path


def test_glb_round_trip_custom_names(tmp_path: Path, synth: Template, templates_close) -> None:
    out = save_gltf_template(tmp_path / "actor.glb", synth, joint_names=CUSTOM)
    assert out.read_bytes()[:4] == b"glTF"
    assert [p.name for p in tmp_path.iterdir()] == ["actor.glb"]
    loaded = load_gltf_template(out, mapping=_mapping(tmp_path / "map.yaml"))
    templates_close(loaded, synth)
    np.testing.assert_allclose(loaded.vertex_colors.numpy(), synth.vertex_colors.numpy(),
                               atol=1e-6)
    # the file records its own names: no mapping needed, and Template.load dispatches here
    templates_close(load_gltf_template(out), synth)
    templates_close(Template.load(out), synth)


def test_written_file_is_valid_gltf(tmp_path: Path, synth: Template) -> None:
    out = save_gltf_template(tmp_path / "actor.glb", synth)
    doc = GltfDocument.read(out)
    names = [doc.node_name(i) for i in doc.json["skins"][0]["joints"]]
    assert names == list(J.JOINT_NAMES)
    for j, parent in enumerate(J.PARENTS):
        assert doc.parents.get(j, -1) == parent
    # y-up glTF convention, standing on the floor
    pos = doc.accessor(doc.json["meshes"][0]["primitives"][0]["attributes"]["POSITION"])
    assert pos[:, 1].min() == pytest.approx(0.0, abs=1e-6)
    head = doc.world_matrix(J.JOINT_INDEX["head"])[:3, 3]
    pelvis = doc.world_matrix(0)[:3, 3]
    assert head[1] > pelvis[1]
    # an independent reader sees the same geometry
    scene = trimesh.load(out, process=False)
    mesh = scene.to_geometry() if hasattr(scene, "to_geometry") else scene.dump(concatenate=True)
    assert len(mesh.vertices) == synth.num_vertices
    assert len(mesh.faces) == len(synth.faces)


def test_gltf_embedded_base64_and_external_bin(tmp_path: Path, synth: Template,
                                               templates_close) -> None:
    out = save_gltf_template(tmp_path / "actor.gltf", synth, joint_names=CUSTOM)
    doc = json.loads(out.read_text())
    assert doc["buffers"][0]["uri"].startswith("data:application/octet-stream;base64,")
    mapping = _mapping(tmp_path / "map.yaml")
    templates_close(load_gltf_template(out, mapping=mapping), synth)
    # the same with the buffer in an external file (name needs URI escaping)
    payload = base64.b64decode(doc["buffers"][0]["uri"].split(",", 1)[1])
    (tmp_path / "my data.bin").write_bytes(payload)
    doc["buffers"][0]["uri"] = "my%20data.bin"
    ext = tmp_path / "external.gltf"
    ext.write_text(json.dumps(doc))
    templates_close(load_gltf_template(ext, mapping=mapping), synth)
    (tmp_path / "my data.bin").unlink()
    with pytest.raises(InputFileError, match="my data.bin: buffer file named by external.gltf"):
        load_gltf_template(ext, mapping=mapping)


def test_mapping_unknown_joint_is_a_one_line_rig_error(tmp_path: Path, synth: Template) -> None:
    out = save_gltf_template(tmp_path / "actor.glb", synth, joint_names=CUSTOM)
    data = {"joints": dict(zip(J.JOINT_NAMES, CUSTOM, strict=True))}
    data["joints"]["lefthand"] = "L_Hand"
    (tmp_path / "bad.yaml").write_text(yaml.safe_dump(data))
    with pytest.raises(RigError) as exc:
        load_gltf_template(out, mapping=tmp_path / "bad.yaml")
    msg = str(exc.value)
    assert "\n" not in msg and "bad.yaml" in msg
    assert "unknown joint 'lefthand'; valid joints: pelvis, spine, neck" in msg
    # unknown target in the weights table too
    data["joints"].pop("lefthand")
    data["weights"] = {"lefthand": ["L_Hand"]}
    (tmp_path / "bad.yaml").write_text(yaml.safe_dump(data))
    with pytest.raises(RigError, match="unknown joint 'lefthand'"):
        load_gltf_template(out, mapping=tmp_path / "bad.yaml")


def test_mapping_names_missing_gltf_joint(tmp_path: Path, synth: Template) -> None:
    out = save_gltf_template(tmp_path / "actor.glb", synth, joint_names=CUSTOM)
    names = list(CUSTOM)
    names[0] = "Hipz"
    with pytest.raises(RigError) as exc:
        load_gltf_template(out, mapping=_mapping(tmp_path / "m.yaml", names))
    msg = str(exc.value)
    assert "\n" not in msg
    assert "joint 'pelvis' refers to unknown source 'Hipz'" in msg
    assert "actor.glb skin joints: Root, Chest" in msg


def test_default_mapping_rejects_foreign_names(tmp_path: Path, synth: Template) -> None:
    out = save_gltf_template(tmp_path / "actor.glb", synth, joint_names=CUSTOM)
    doc = json.loads(_glb_json(out))
    assert "torchcap_joints" in doc["skins"][0]["extras"]
    with pytest.raises(RigError, match="gltf_default.yaml: joint 'pelvis' refers to unknown "
                                       "source 'Hips'"):
        load_gltf_template(_strip_extras(out, tmp_path / "plain.glb"))


def test_joint_source_forms(tmp_path: Path, synth: Template) -> None:
    out = save_gltf_template(tmp_path / "actor.glb", synth, joint_names=CUSTOM)
    joints = dict(zip(J.JOINT_NAMES, CUSTOM, strict=True))
    joints["pelvis"] = {"mid": ["L_Thigh", "R_Thigh"], "offset": [0.0, 0.05, 0.0]}
    joints["head"] = {"weighted": {"Skull": 3.0, "NeckBase": 1.0}}
    joints["spine"] = ["Chest", "NeckBase"]
    loaded = load_gltf_template(out, mapping=_write(tmp_path / "m.yaml", {"joints": joints}))
    rest = synth.skeleton.rest_joints.double().numpy()
    i = J.JOINT_INDEX
    pelvis = (rest[i["left_hip"]] + rest[i["right_hip"]]) / 2 + to_body(np.array([0, 0.05, 0]),
                                                                         "y_up")
    head = 0.75 * rest[i["head"]] + 0.25 * rest[i["neck"]]
    spine = (rest[i["spine"]] + rest[i["neck"]]) / 2
    got = loaded.skeleton.rest_joints.double().numpy()
    np.testing.assert_allclose(got[i["head"]], head - pelvis, atol=1e-5)
    np.testing.assert_allclose(got[i["spine"]], spine - pelvis, atol=1e-5)
    np.testing.assert_allclose(got[i["left_knee"]], rest[i["left_knee"]] - pelvis, atol=1e-5)
    np.testing.assert_allclose(loaded.vertices.double().numpy(),
                               synth.vertices.double().numpy() - pelvis, atol=1e-5)


def _write(path: Path, data: dict) -> Path:
    path.write_text(yaml.safe_dump(data))
    return path


def _glb_json(path: Path) -> str:
    data = path.read_bytes()
    n = struct.unpack_from("<I", data, 12)[0]
    return data[20:20 + n].decode()


def _strip_extras(src: Path, dst: Path) -> Path:
    doc = GltfDocument.read(src)
    gltf = dict(doc.json)
    gltf["skins"] = [{k: v for k, v in s.items() if k != "extras"} for s in gltf["skins"]]
    gltf.pop("buffers")
    return write_gltf(dst, gltf, doc.buffers[0])


# ------------------------------------------------- a foreign, Mixamo-like rig
MIXAMO = ["Hips", "Spine1", "Neck", "Head", "LeftArm", "LeftForeArm", "LeftHand", "RightArm",
          "RightForeArm", "RightHand", "LeftUpLeg", "LeftLeg", "LeftFoot", "RightUpLeg",
          "RightLeg", "RightFoot"]


def _trs(t, q=(0.0, 0.0, 0.0, 1.0), s=(1.0, 1.0, 1.0)) -> np.ndarray:
    x, y, z, w = q
    r = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                  [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                  [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    m = np.eye(4)
    m[:3, :3] = r @ np.diag(s)
    m[:3, 3] = t
    return m


def _mixamo_like(path: Path, synth: Template) -> Path:
    """A y-up rig in the Mixamo naming with extra joints, an armature node carrying a
    rotation and a 0.01 scale (mesh and bind matrices in armature space), shuffled skin
    order, TRS and matrix node transforms, and JOINTS_1/WEIGHTS_1."""
    rest_w = from_body(synth.skeleton.rest_joints.double().numpy(), "y_up") + [0.0, 1.0, 0.0]
    verts_w = from_body(synth.vertices.double().numpy(), "y_up") + [0.0, 1.0, 0.0]
    dense = synth.skin_weights.to_dense(16).double().numpy()
    joints = {f"mixamorig:{n}": (rest_w[k], None) for k, n in enumerate(MIXAMO)}
    parents = {f"mixamorig:{MIXAMO[k]}": (f"mixamorig:{MIXAMO[p]}" if p >= 0 else None)
               for k, p in enumerate(J.PARENTS)}
    extra = {  # name: (parent, position, torchcap joint whose weight it takes half of)
        "mixamorig:Spine": ("mixamorig:Hips", (rest_w[0] + rest_w[1]) / 2, "pelvis"),
        "mixamorig:LeftHandIndex1": ("mixamorig:LeftHand", rest_w[6] + [0.08, 0, 0],
                                     "left_wrist"),
        "mixamorig:LeftToeBase": ("mixamorig:LeftFoot", rest_w[12] + [0, -0.03, 0.1],
                                  "left_ankle"),
        "mixamorig:HeadTop_End": ("mixamorig:Head", rest_w[3] + [0, 0.15, 0], "head"),
    }
    parents["mixamorig:Spine1"] = "mixamorig:Spine"
    for name, (parent, pos, _) in extra.items():
        joints[name] = (np.asarray(pos), None)
        parents[name] = parent
    order = list(extra) + [f"mixamorig:{n}" for n in MIXAMO]  # skin order != torchcap order
    arm = _trs([0.3, 0.0, -0.2], q=(0.0, np.sin(0.3), 0.0, np.cos(0.3)), s=(0.01,) * 3)
    lin = arm[:3, :3]
    world = {n: np.block([[lin, joints[n][0][:, None]], [np.zeros((1, 3)), np.ones((1, 1))]])
             for n in order}
    # weights over skin joints: half of a torchcap joint's weight moves to its extra joint
    sk = np.zeros((len(verts_w), len(order)))
    for k, n in enumerate(MIXAMO):
        sk[:, order.index(f"mixamorig:{n}")] = dense[:, k]
    for name, (_, _, tc) in extra.items():
        src = order.index(f"mixamorig:{MIXAMO[J.JOINT_INDEX[tc]]}")
        half = sk[:, src] / 2
        sk[:, src] -= half
        sk[:, order.index(name)] += half
    top = np.argsort(-sk, axis=1)[:, :8]
    wts = np.take_along_axis(sk, top, 1).astype(np.float32)
    gltf: dict = {"asset": {"version": "2.0"}}
    b = BufferBuilder(gltf)
    local_verts = (verts_w - arm[:3, 3]) @ np.linalg.inv(lin).T
    attrs = {"POSITION": b.add(local_verts.astype(np.float32), target=ARRAY_BUFFER, minmax=True),
             "JOINTS_0": b.add(top[:, :4].astype(np.uint16), target=ARRAY_BUFFER),
             "WEIGHTS_0": b.add(wts[:, :4], target=ARRAY_BUFFER),
             "JOINTS_1": b.add(top[:, 4:].astype(np.uint16), target=ARRAY_BUFFER),
             "WEIGHTS_1": b.add(wts[:, 4:], target=ARRAY_BUFFER)}
    indices = b.add(synth.faces.numpy().astype(np.uint32).reshape(-1))
    ibm = np.stack([np.linalg.inv(world[n]) @ arm for n in order])
    ibm_acc = b.add(ibm.transpose(0, 2, 1).reshape(-1, 16).astype(np.float32), kind="MAT4")
    nodes: list[dict] = [{"name": "Armature", "rotation": [0.0, float(np.sin(0.3)), 0.0,
                                                           float(np.cos(0.3))],
                          "translation": [0.3, 0.0, -0.2], "scale": [0.01] * 3, "children": []}]
    nodes.append({"name": "Body", "mesh": 0, "skin": 0})
    nodes[0]["children"].append(1)
    node_of = {n: 2 + k for k, n in enumerate(order)}
    for k, n in enumerate(order):
        parent = parents[n]
        pw = world[parent] if parent else arm
        local = np.linalg.inv(pw) @ world[n]
        node: dict = {"name": n}
        if k % 2:
            node["matrix"] = [float(x) for x in local.T.reshape(-1)]
        else:
            node["translation"] = [float(x) for x in local[:3, 3]]
        nodes.append(node)
    for n in order:
        parent = parents[n]
        (nodes[node_of[parent]] if parent else nodes[0]).setdefault("children", []).append(
            node_of[n])
    gltf.update({"scene": 0, "scenes": [{"nodes": [0]}], "nodes": nodes,
                 "meshes": [{"primitives": [{"attributes": attrs, "indices": indices}]}],
                 "skins": [{"joints": [node_of[n] for n in order],
                            "inverseBindMatrices": ibm_acc}]})
    return write_gltf(path, gltf, bytes(b.data))


def test_mixamo_like_rig_with_default_mapping(tmp_path: Path, synth: Template,
                                              templates_close) -> None:
    out = _mixamo_like(tmp_path / "mixamo.glb", synth)
    loaded = load_gltf_template(out)  # configs/rigs/gltf_default.yaml, namespace stripped
    templates_close(loaded, synth, atol=2e-5)


def test_no_skin_and_damaged_files(tmp_path: Path) -> None:
    box = trimesh.creation.box()
    gltf: dict = {"asset": {"version": "2.0"}}
    b = BufferBuilder(gltf)
    pos = b.add(np.asarray(box.vertices, dtype=np.float32), minmax=True)
    idx = b.add(np.asarray(box.faces, dtype=np.uint32).reshape(-1))
    gltf.update({"nodes": [{"mesh": 0}], "meshes": [{"primitives": [
        {"attributes": {"POSITION": pos}, "indices": idx}]}]})
    plain = write_gltf(tmp_path / "plain.glb", gltf, bytes(b.data))
    with pytest.raises(InputFileError, match="plain.glb: no skinned mesh"):
        load_gltf_template(plain)
    cut = tmp_path / "cut.glb"
    cut.write_bytes(plain.read_bytes()[:-40])
    with pytest.raises(InputFileError, match="cut.glb: GLB is truncated"):
        load_gltf_template(cut)
    junk = tmp_path / "junk.gltf"
    junk.write_bytes(np.random.default_rng(0).integers(0, 256, 300, dtype=np.uint8).tobytes())
    with pytest.raises(InputFileError, match="junk.gltf: not a glTF file"):
        Template.load(junk)
    with pytest.raises(InputFileError, match="missing.glb: no such file"):
        load_gltf_template(tmp_path / "missing.glb")


def test_bad_joint_names_for_writer(tmp_path: Path, synth: Template) -> None:
    with pytest.raises(RigError, match="16 distinct non-empty names"):
        save_gltf_template(tmp_path / "x.glb", synth, joint_names=["a"] * 16)
    assert not (tmp_path / "x.glb").exists()
