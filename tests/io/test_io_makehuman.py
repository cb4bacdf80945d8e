from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh
import yaml
from helpers import require_shared

from torchcap.errors import RigError
from torchcap.io._rigmap import assign_bones, parse_bone_rules, read_yaml
from torchcap.io.makehuman import default_mapping_path, load_makehuman
from torchcap.rig import joints as J
from torchcap.rig.template import Template

IDX = J.JOINT_INDEX


@pytest.fixture(scope="module")
def mh() -> Template:
    return load_makehuman(require_shared("mesh", "makehuman_hm08"))


def test_body_group_only_and_metres(makehuman_dir: Path, mh: Template) -> None:
    assert mh.num_vertices == 13380  # of base.obj's 19158: only group 'body'
    assert len(mh.faces) == 2 * 13378  # 13378 quads, split
    height = float(np.ptp(mh.vertices[:, 1].numpy()))
    assert height == pytest.approx(1.666, abs=0.005)  # OBJ in decimetres: 16.66 units
    assert mh.name == "makehuman_hm08"


def test_valid_watertight_triangle_mesh(mh: Template) -> None:
    v, f = mh.vertices.double().numpy(), mh.faces.numpy()
    assert f.min() >= 0 and f.max() < len(v) and len(np.unique(f)) == len(v)  # no loose vertex
    mesh = trimesh.Trimesh(v, f, process=False)
    assert (mesh.area_faces > 0).all()
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert mesh.volume > 0.04  # outward normals; ~55 litres
    assert mesh.euler_number == 2


def _winding_number(points: np.ndarray, v: np.ndarray, f: np.ndarray) -> np.ndarray:
    a, b, c = (v[f[:, k]][None] - points[:, None] for k in range(3))
    la, lb, lc = (np.linalg.norm(x, axis=-1) for x in (a, b, c))
    det = np.einsum("pfi,pfi->pf", a, np.cross(b, c))
    den = (la * lb * lc + np.einsum("pfi,pfi->pf", a, b) * lc
           + np.einsum("pfi,pfi->pf", b, c) * la + np.einsum("pfi,pfi->pf", c, a) * lb)
    return np.arctan2(det, den).sum(1) / (2 * math.pi)


def test_joints_inside_and_in_anatomical_order(mh: Template) -> None:
    rest = mh.bind_joints.double().numpy()  # the joints of the mesh as modelled
    wn = _winding_number(rest, mh.vertices.double().numpy(), mh.faces.numpy())
    np.testing.assert_allclose(wn, 1.0, atol=1e-3)  # all 16 joints inside the body
    y = rest[:, 1]  # body frame: +y is down
    assert y[IDX["head"]] < y[IDX["neck"]] < y[IDX["spine"]] < y[IDX["pelvis"]] == 0.0
    for side, sign in (("left", 1.0), ("right", -1.0)):
        assert sign * rest[IDX[f"{side}_shoulder"], 0] > 0.1
        assert sign * rest[IDX[f"{side}_elbow"], 0] > sign * rest[IDX[f"{side}_shoulder"], 0]
        assert sign * rest[IDX[f"{side}_wrist"], 0] > sign * rest[IDX[f"{side}_elbow"], 0]
        assert sign * rest[IDX[f"{side}_hip"], 0] > 0.05
        assert y[IDX[f"{side}_hip"]] < y[IDX[f"{side}_knee"]] < y[IDX[f"{side}_ankle"]]
        assert y[IDX[f"{side}_shoulder"]] < y[IDX["spine"]]
    np.testing.assert_allclose(rest[:, 0][[IDX["left_wrist"]]], -rest[:, 0][[IDX["right_wrist"]]],
                               atol=1e-6)  # symmetric mesh
    # the actor faces -z: the toes lie in front of the ankles
    v = mh.vertices.numpy()
    feet = v[v[:, 1] > rest[IDX["left_ankle"], 1]]
    assert feet[:, 2].min() < rest[IDX["left_ankle"], 2] - 0.1


def test_weights(mh: Template) -> None:
    w = mh.skin_weights.to_dense(16)
    torch.testing.assert_close(w.sum(1), torch.ones(mh.num_vertices), atol=1e-5, rtol=0)
    assert mh.skin_weights.indices.shape == (mh.num_vertices, 4)
    dominant = w.argmax(1)
    for name in J.JOINT_NAMES:
        assert int((dominant == IDX[name]).sum()) > 50, name  # every joint drives a region


def test_elbow_flex_moves_hand_not_torso(mh: Template) -> None:
    params = mh.bind_params.clone()
    params[J.PARAM_NAMES.index("left_elbow_flex")] += math.pi / 2
    rest = mh.pose(mh.bind_params)
    torch.testing.assert_close(rest, mh.vertices, atol=1e-5, rtol=0)
    moved = (mh.pose(params) - rest).norm(dim=1)
    w = mh.skin_weights.to_dense(16)
    hand = w[:, IDX["left_wrist"]] > 0.99
    dominant = w.argmax(1)
    torso = (dominant == IDX["pelvis"]) | (dominant == IDX["spine"])
    right_hand = w[:, IDX["right_wrist"]] > 0.99
    assert hand.sum() > 1000 and torso.sum() > 1000
    assert float(moved[hand].min()) > 0.1
    assert float(moved[torso].max()) < 1e-6
    assert float(moved[right_hand].max()) < 1e-6


def test_every_bone_is_mapped(makehuman_dir: Path) -> None:
    skel = json.loads((makehuman_dir / "default.mhskel").read_text())
    data = read_yaml(default_mapping_path(), "mapping file")
    rules = parse_bone_rules(data["weights"], "m")
    got = assign_bones(list(skel["bones"]), rules, "m", require_all=True, require_used=True)
    assert len(skel["bones"]) == 163 and len(got) == 163
    limbs = {"upperarm": "shoulder", "lowerarm": "elbow", "wrist": "wrist", "finger": "wrist",
             "metacarpal": "wrist", "upperleg": "hip", "lowerleg": "knee", "foot": "ankle",
             "toe": "ankle"}
    for bone, joint in got.items():
        for prefix, part in limbs.items():
            if bone.startswith(prefix):
                side = "left" if bone.endswith(".L") else "right"
                assert joint == f"{side}_{part}", bone
    assert got["spine05"] == "pelvis" and got["spine01"] == "spine"
    assert got["clavicle.L"] == "spine" and got["neck02"] == "neck" and got["jaw"] == "head"


def _edited_mapping(tmp_path: Path, edit) -> Path:
    data = yaml.safe_load(default_mapping_path().read_text())
    edit(data)
    path = tmp_path / "mh.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def _one_line_rig_error(folder: Path, mapping: Path) -> str:
    with pytest.raises(RigError) as exc:
        load_makehuman(folder, mapping=mapping)
    msg = str(exc.value)
    assert "\n" not in msg and "mh.yaml" in msg
    return msg


def test_unmapped_bone_is_named(tmp_path: Path, makehuman_dir: Path) -> None:
    def drop_jaw(d: dict) -> None:
        d["weights"]["head"].remove("jaw")

    msg = _one_line_rig_error(makehuman_dir, _edited_mapping(tmp_path, drop_jaw))
    assert "bone 'jaw' is not mapped to any joint" in msg


def test_unknown_joint_in_mapping(tmp_path: Path, makehuman_dir: Path) -> None:
    def rename(d: dict) -> None:
        d["joints"]["lefthand"] = d["joints"].pop("left_wrist")

    msg = _one_line_rig_error(makehuman_dir, _edited_mapping(tmp_path, rename))
    assert "unknown joint 'lefthand'; valid joints: pelvis, spine" in msg


def test_mapping_typos(tmp_path: Path, makehuman_dir: Path) -> None:
    def bad_source(d: dict) -> None:
        d["joints"]["neck"] = "joint-nek"

    assert "joint 'neck' refers to unknown source 'joint-nek'" in _one_line_rig_error(
        makehuman_dir, _edited_mapping(tmp_path, bad_source))

    def bad_pattern(d: dict) -> None:
        d["weights"]["head"].append("tounge*")

    assert "pattern 'tounge*' (for 'head') matches no bone" in _one_line_rig_error(
        makehuman_dir, _edited_mapping(tmp_path, bad_pattern))

    def bad_units(d: dict) -> None:
        d["units"] = "m"

    assert "16.7 m tall with units 'm'" in _one_line_rig_error(
        makehuman_dir, _edited_mapping(tmp_path, bad_units))


def test_alternative_joint_sources(tmp_path: Path, makehuman_dir: Path, mh: Template) -> None:
    def mid_pelvis(d: dict) -> None:
        d["joints"]["pelvis"] = {"mid": ["upperleg01.L____head", "upperleg01.R____head"],
                                 "offset": [0.0, 0.02, 0.0]}

    t = load_makehuman(makehuman_dir, mapping=_edited_mapping(tmp_path, mid_pelvis))
    # the new pelvis: hip line raised 2 cm (y up in MakeHuman, so body y -0.02)
    rest = mh.skeleton.rest_joints
    hips = (rest[IDX["left_hip"]] + rest[IDX["right_hip"]]) / 2
    shift = hips + torch.tensor([0.0, -0.02, 0.0])
    torch.testing.assert_close(t.vertices, mh.vertices - shift, atol=1e-5, rtol=0)


def test_template_load_dispatches_folders(makehuman_dir: Path, mh: Template) -> None:
    t = Template.load(makehuman_dir)
    torch.testing.assert_close(t.vertices, mh.vertices)


def test_export_round_trips(tmp_path: Path, mh: Template) -> None:
    from torchcap.io.gltf import save_gltf_template
    from torchcap.io.sidecar import save_mesh_with_rig

    def close(t: Template) -> None:
        torch.testing.assert_close(t.vertices, mh.vertices, atol=1e-5, rtol=0)
        torch.testing.assert_close(t.skeleton.rest_joints, mh.skeleton.rest_joints, atol=1e-5,
                                   rtol=0)
        torch.testing.assert_close(t.skin_weights.to_dense(16), mh.skin_weights.to_dense(16),
                                   atol=1e-5, rtol=0)
        assert torch.equal(t.faces, mh.faces)

    close(Template.load(save_gltf_template(tmp_path / "mh.glb", mh)))
    mesh, _ = save_mesh_with_rig(tmp_path / "mh.ply", mh, "y_up", weights="npy")
    close(Template.load(mesh))


def test_a_pose_becomes_bind_pose_of_canonical_t_pose(mh: Template) -> None:
    rest = mh.skeleton.rest_joints
    # canonical skeleton: arms horizontal along +-x, legs straight down
    for side, sign in (("left", 1.0), ("right", -1.0)):
        s, e, w = (rest[IDX[f"{side}_{j}"]] for j in ("shoulder", "elbow", "wrist"))
        torch.testing.assert_close(e[1:], s[1:])
        torch.testing.assert_close(w[1:], s[1:])
        assert sign * (w[0] - s[0]) > 0.4
        h, k, a = (rest[IDX[f"{side}_{j}"]] for j in ("hip", "knee", "ankle"))
        assert abs(float(k[0] - h[0])) < 1e-6 and abs(float(a[2] - h[2])) < 1e-6
        # MakeHuman's A-pose: the arms are lowered by roughly 40-50 degrees
        raise_idx = J.PARAM_NAMES.index(f"{side}_shoulder_raise")
        raise_deg = math.degrees(float(mh.bind_params[raise_idx]))
        assert -55.0 < raise_deg < -35.0
    # bind pose within the limits, zero root; pose(zeros) lifts the hands to shoulder height
    sk = mh.skeleton
    assert bool((mh.bind_params >= sk.lower).all()) and bool((mh.bind_params <= sk.upper).all())
    assert bool((mh.bind_params[:6] == 0).all())
    t_pose = mh.pose(torch.zeros(J.NUM_PARAMS))
    w = mh.skin_weights.to_dense(16)
    hand = w[:, IDX["left_wrist"]] > 0.99
    shoulder_y = float(rest[IDX["left_shoulder"], 1])
    assert abs(float(t_pose[hand, 1].mean()) - shoulder_y) < 0.06
    assert float(mh.vertices[hand, 1].mean()) - shoulder_y > 0.3


def test_makehuman_exports_keep_the_modelled_pose(mh: Template, tmp_path: Path) -> None:
    from torchcap.io.gltf import save_gltf_template
    from torchcap.io.sidecar import save_mesh_with_rig

    save_gltf_template(tmp_path / "mh.glb", mh)
    back = Template.load(tmp_path / "mh.glb")
    torch.testing.assert_close(back.bind_joints, mh.bind_joints, atol=1e-4, rtol=0)
    torch.testing.assert_close(back.bind_params, mh.bind_params, atol=1e-3, rtol=0)
    torch.testing.assert_close(back.vertices, mh.vertices, atol=1e-5, rtol=0)
    save_mesh_with_rig(tmp_path / "mh.ply", mh)
    side = Template.load(tmp_path / "mh.ply")
    torch.testing.assert_close(side.bind_joints, mh.bind_joints, atol=1e-4, rtol=0)
