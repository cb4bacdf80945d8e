from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh
import yaml

from torchcap.errors import InputFileError, RigError
from torchcap.io.mesh import save_obj, save_ply
from torchcap.io.sidecar import (
    default_rig_path,
    load_mesh_with_rig,
    save_mesh_with_rig,
    save_rig_sidecar,
)
from torchcap.rig import joints as J
from torchcap.rig.template import Template


@pytest.mark.parametrize(("suffix", "frame", "weights"),
                         [(".ply", "y_up", "inline"), (".obj", "z_up", "npy"),
                          (".ply", "body", "inline")])
def test_round_trip(tmp_path: Path, synth: Template, templates_close, suffix: str, frame: str,
                    weights: str) -> None:
    mesh_path, rig_path = save_mesh_with_rig(tmp_path / f"actor{suffix}", synth, frame,
                                             weights=weights)
    assert rig_path == tmp_path / "actor.rig.yaml"
    data = yaml.safe_load(rig_path.read_text())
    assert data["frame"] == frame and data["units"] == "m" and len(data["joints"]) == 16
    loaded = load_mesh_with_rig(mesh_path)
    templates_close(loaded, synth)
    assert loaded.name == "synthetic"
    if suffix == ".ply":
        assert loaded.vertex_colors is None  # colours are not part of the sidecar format
    if weights == "npy":
        assert (tmp_path / "actor.weights.npy").is_file()
    # Template.load dispatches to the same reader.
    templates_close(Template.load(mesh_path), synth)


def _box_rig(tmp_path: Path, **overrides) -> tuple[Path, Path, dict]:
    """An 8-vertex box in centimetres, y-up, with a hand-written rig."""
    box = trimesh.creation.box(extents=(20.0, 20.0, 20.0))
    box.apply_translation([0.0, 100.0, 0.0])
    mesh = save_ply(tmp_path / "box.ply", box.vertices, box.faces)
    joints = {name: [x * 100, 55.0 - y * 100, -z * 100]
              for name, (x, y, z) in zip(J.JOINT_NAMES, J.rest_joints_for_height(1.0),
                                         strict=True)}
    rig = {"units": "cm", "frame": "y_up", "joints": joints,
           "weights": {"pelvis": [[i, 1.0] for i in range(4)],
                       "spine": [[i, 0.5] for i in range(4, 8)],
                       "neck": [[i, 1.5] for i in range(4, 8)]}}
    rig.update(overrides)
    rig_path = default_rig_path(mesh)
    rig_path.write_text(yaml.safe_dump(rig))
    return mesh, rig_path, rig


def test_hand_written_sidecar_units_frame_and_centring(tmp_path: Path) -> None:
    mesh, _, _ = _box_rig(tmp_path)
    t = load_mesh_with_rig(mesh)
    # a 1 m figure standing on y = 0, in cm: the pelvis is 55 cm up
    np.testing.assert_allclose(t.skeleton.rest_joints[0].numpy(), 0.0, atol=1e-7)
    want = np.asarray(J.rest_joints_for_height(1.0))
    np.testing.assert_allclose(t.skeleton.rest_joints.numpy(), want, atol=1e-6)
    # the box centre (0, 100 cm, 0) y-up is 45 cm above the pelvis: body y = -0.45
    np.testing.assert_allclose(t.vertices.numpy().mean(0), [0.0, -0.45, 0.0], atol=1e-6)
    w = t.skin_weights.to_dense(16).numpy()
    np.testing.assert_allclose(w.sum(1), 1.0, atol=1e-6)
    np.testing.assert_allclose(w[4:, 1], 0.25, atol=1e-6)  # spine 0.5 / (0.5 + 1.5)
    np.testing.assert_allclose(w[4:, 2], 0.75, atol=1e-6)


def _rig_error_named(mesh: Path, rig_name: str) -> str:
    with pytest.raises(RigError) as exc:
        load_mesh_with_rig(mesh)
    msg = str(exc.value)
    assert "\n" not in msg
    assert rig_name in msg
    return msg


def _rig_error(mesh: Path) -> str:
    return _rig_error_named(mesh, "box.rig.yaml")


def test_unknown_joint_is_named(tmp_path: Path) -> None:
    mesh, rig_path, rig = _box_rig(tmp_path)
    rig["joints"]["lefthand"] = [0.0, 0.0, 0.0]
    rig_path.write_text(yaml.safe_dump(rig))
    msg = _rig_error(mesh)
    assert "unknown joint 'lefthand'; valid joints: pelvis, spine, neck, head, left_shoulder" in msg


def test_unknown_weight_joint_is_named(tmp_path: Path) -> None:
    mesh, _, _ = _box_rig(tmp_path, weights={"lefthand": [[0, 1.0]]})
    assert "unknown joint 'lefthand'" in _rig_error(mesh)


def test_missing_joints_are_listed(tmp_path: Path) -> None:
    mesh, rig_path, rig = _box_rig(tmp_path)
    del rig["joints"]["left_knee"], rig["joints"]["head"]
    rig_path.write_text(yaml.safe_dump(rig))
    assert "'joints' lacks head, left_knee" in _rig_error(mesh)


@pytest.mark.parametrize(("key", "value", "text"), [
    ("units", "inch", "unknown units 'inch'; valid units: m, dm, cm, mm"),
    ("frame", "x_up", "unknown frame 'x_up'; valid frames: y_up, z_up, body"),
    ("colour", "red", "unknown key 'colour'"),
    ("format", "someone-else-rig", "'format' must be"),
])
def test_bad_settings(tmp_path: Path, key: str, value: str, text: str) -> None:
    mesh, _, _ = _box_rig(tmp_path, **{key: value})
    assert text in _rig_error(mesh)


def test_bad_joint_value(tmp_path: Path) -> None:
    mesh, rig_path, rig = _box_rig(tmp_path)
    rig["joints"]["neck"] = [0.0, 1.0]
    rig_path.write_text(yaml.safe_dump(rig))
    assert "joint 'neck' must be [x, y, z]" in _rig_error(mesh)


def test_weight_index_out_of_range(tmp_path: Path) -> None:
    mesh, _, _ = _box_rig(tmp_path, weights={"pelvis": [[i, 1.0] for i in range(9)]})
    assert "vertex index 8 is out of range; box.ply has 8 vertices" in _rig_error(mesh)


def test_vertex_without_weight(tmp_path: Path) -> None:
    mesh, _, _ = _box_rig(tmp_path, weights={"pelvis": [[i, 1.0] for i in range(7)]})
    assert "vertex 7 has no skin weight" in _rig_error(mesh)


def test_npy_weights_wrong_shape(tmp_path: Path) -> None:
    np.save(tmp_path / "w.npy", np.ones((8, 15)))
    mesh, _, _ = _box_rig(tmp_path, weights="w.npy")
    assert "must hold a (8, 16) number array" in _rig_error(mesh)


def test_missing_sidecar_and_weights_file(tmp_path: Path) -> None:
    box = trimesh.creation.box()
    mesh = save_obj(tmp_path / "lonely.obj", box.vertices, box.faces)
    with pytest.raises(InputFileError, match="no rig sidecar .*lonely.rig.yaml"):
        load_mesh_with_rig(mesh)
    mesh2, _, _ = _box_rig(tmp_path, weights="absent.npy")
    with pytest.raises(InputFileError, match="absent.npy: no such weights file"):
        load_mesh_with_rig(mesh2)


def test_invalid_yaml(tmp_path: Path) -> None:
    mesh, rig_path, _ = _box_rig(tmp_path)
    rig_path.write_text("joints: [unclosed\n")
    with pytest.raises(InputFileError, match="cannot read the rig sidecar as YAML"):
        load_mesh_with_rig(mesh)


def test_explicit_rig_path(tmp_path: Path, synth: Template, templates_close) -> None:
    mesh, _ = save_mesh_with_rig(tmp_path / "a.ply", synth)
    other = save_rig_sidecar(tmp_path / "elsewhere.yaml", synth, "body")
    default_rig_path(mesh).unlink()
    templates_close(load_mesh_with_rig(mesh, rig=other), synth)
    templates_close(Template.load(mesh, rig=other), synth)


def test_auto_weights(tmp_path: Path, synth: Template) -> None:
    # torchcap.rig.heat_weights is part of the package: this test always runs.
    from torchcap.functional import sparsify_weights
    from torchcap.rig.heat_weights import compute_skin_weights

    mesh, rig = save_mesh_with_rig(tmp_path / "auto.ply", synth, "y_up", weights="none")
    assert "weights" not in yaml.safe_load(rig.read_text())
    t = load_mesh_with_rig(mesh)
    w = t.skin_weights.to_dense(16)
    torch.testing.assert_close(w.sum(1), torch.ones(t.num_vertices), atol=1e-5, rtol=0)
    np.testing.assert_allclose(t.vertices.numpy(), synth.vertices.numpy(), atol=1e-5)
    # the weights are the bone-heat weights of the mesh, 4 largest kept and renormalised
    heat = compute_skin_weights(t.vertices.double().numpy(), t.faces.numpy(),
                                t.skeleton.rest_joints.double().numpy())
    want = sparsify_weights(torch.as_tensor(heat), 4).to_dense(16)
    torch.testing.assert_close(w.double(), want, atol=1e-5, rtol=0)
    # and not the hand-written weights the sidecar left out
    assert float((w - synth.skin_weights.to_dense(16)).abs().max()) > 0.1


def test_auto_weights_unavailable_is_a_rig_error(tmp_path: Path, synth: Template,
                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    mesh, _ = save_mesh_with_rig(tmp_path / "auto.ply", synth, "y_up", weights="none")
    monkeypatch.setitem(sys.modules, "torchcap.rig.heat_weights", None)  # as if not installed
    msg = _rig_error_named(mesh, "auto.rig.yaml")
    assert "no 'weights' given and automatic skin weights are not available" in msg
