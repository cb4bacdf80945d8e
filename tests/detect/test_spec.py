from pathlib import Path

import numpy as np
import pytest
import yaml

from torchcap.detect.spec import default_spec_path, load_spec
from torchcap.errors import ConfigError, InputFileError


def _write(tmp_path: Path, data: dict) -> Path:
    p = tmp_path / "spec.yaml"
    p.write_text(yaml.safe_dump(data, sort_keys=False))
    return p


def _default_dict() -> dict:
    return yaml.safe_load(default_spec_path().read_text())


def test_default_spec_is_blazepose():
    s = load_spec()
    assert s.name == "blazepose_full"
    assert s.model == "pose_landmark_full"
    assert (s.input.width, s.input.height, s.input.layout, s.input.colour) == (256, 256, "NCHW",
                                                                                 "RGB")
    assert s.input.value_range == (0.0, 1.0)
    assert s.decoding == "both"
    assert s.num_keypoints == 33 and s.keypoints[0] == "nose" and s.keypoints[32] == \
        "right_foot_index"
    assert s.landmarks is not None and (s.landmarks.count, s.landmarks.stride) == (39, 5)
    assert s.heatmaps is not None and s.heatmaps.method == "refine" and s.heatmaps.window == 7
    assert s.world is not None and s.world.scale == 1.0 and s.world.rotate_with_roi
    np.testing.assert_array_equal(s.world.axes, np.eye(3))
    assert (s.roi.tracking, s.roi.center, s.roi.scale_point, s.roi.scale) == ("auxiliary", 33,
                                                                               34, 1.25)
    assert s.person_detector is not None and s.person_detector.model == "pose_detection"
    assert s.mapping.is_file()


def test_missing_spec_file(tmp_path: Path):
    with pytest.raises(InputFileError, match="no such detector spec"):
        load_spec(tmp_path / "nope.yaml")


def test_not_yaml(tmp_path: Path):
    p = tmp_path / "bad.yaml"
    p.write_text("a: [1, 2\n")
    with pytest.raises(InputFileError, match="YAML"):
        load_spec(p)


def test_unknown_key_lists_valid_ones(tmp_path: Path):
    d = _default_dict()
    d["outputs"]["landmarks"]["strid"] = 5
    with pytest.raises(ConfigError, match="unknown key 'strid'.*stride"):
        load_spec(_write(tmp_path, d))


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (lambda d: d.update(decoding="magic"), "choose one of regression, heatmaps, both"),
        (lambda d: d["input"].update(layout="CHW"), "NCHW, NHWC"),
        (lambda d: d["outputs"].pop("heatmaps"), "needs outputs.heatmaps"),
        (lambda d: d["outputs"]["heatmaps"].update(method="argmax"), "refines the regression"),
        (lambda d: d["outputs"]["heatmaps"].update(window=6), "must be odd"),
        (lambda d: d["outputs"]["world"].update(axes=["x", "x", "z"]), "must appear once"),
        (lambda d: d["outputs"]["world"].update(units="inch"), "m, cm, mm"),
        (lambda d: d["roi"].update(center=40), "beyond the 39"),
        (lambda d: d.update(version=2), "version"),
        (lambda d: d.update(keypoints=["a", "a"]), "distinct"),
        (lambda d: d["outputs"]["landmarks"].update(fields={"x": 0, "y": 7}), "below the stride"),
        (lambda d: d.pop("mapping"), "mapping"),
        (lambda d: d["outputs"]["segmentation"].update(scales=[0.8]), "must include 1.0"),
        (lambda d: d["outputs"]["segmentation"].update(scales=0.8), "list of crop sizes"),
        (lambda d: d["outputs"]["segmentation"].update(scales=[1.0, 0.1]), "outside"),
        (lambda d: d["outputs"]["segmentation"].update(flip="yes"), "true or false"),
        (lambda d: d["outputs"]["segmentation"].update(mirror=True), "unknown key 'mirror'"),
    ],
)
def test_invalid_values(tmp_path: Path, edit, match):
    d = _default_dict()
    edit(d)
    with pytest.raises(ConfigError, match=match):
        load_spec(_write(tmp_path, d))


def test_axes_and_units(tmp_path: Path):
    d = _default_dict()
    d["outputs"]["world"].update(axes=["x", "-y", "-z"], units="mm")
    s = load_spec(_write(tmp_path, d))
    assert s.world is not None and s.world.scale == 0.001
    np.testing.assert_array_equal(s.world.axes, np.diag([1.0, -1.0, -1.0]))


def test_model_path_relative_to_spec(tmp_path: Path):
    d = _default_dict()
    d["model"] = "models/my.onnx"
    d["mapping"] = str(default_spec_path().parent / "blazepose_to_torchcap.yaml")
    s = load_spec(_write(tmp_path, d))
    assert s.model == str((tmp_path / "models" / "my.onnx").resolve())


def test_heatmap_only_spec(tiny_spec: Path):
    s = load_spec(tiny_spec)
    assert s.decoding == "heatmaps" and s.landmarks is None and s.person_detector is None
    assert s.input.layout == "NHWC" and s.input.colour == "BGR"
    assert s.roi.tracking == "keypoints"


def test_person_detector_shorthand(tmp_path: Path, tiny_spec: Path):
    d = yaml.safe_load(tiny_spec.read_text())
    d["person_detector"] = "blazepose"
    d["mapping"] = str(tiny_spec.parent / "tiny_mapping.yaml")
    d["model"] = str(tiny_spec.parent / "tiny_heatmaps.onnx")
    s = load_spec(_write(tmp_path, d))
    assert s.person_detector == load_spec().person_detector
    d["person_detector"] = "yolo"
    with pytest.raises(ConfigError, match="blazepose"):
        load_spec(_write(tmp_path, d))
