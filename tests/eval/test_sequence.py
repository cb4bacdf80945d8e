"""torchcap.eval.sequence: loading predictions and ground truth, hand-made exact scores."""

import json
import math

import numpy as np
import pytest
from helpers import write_npz

from torchcap.errors import InputFileError
from torchcap.eval import EvalReport, evaluate, load_ground_truth, load_prediction
from torchcap.io.masks import pack_masks
from torchcap.io.mesh import save_ply
from torchcap.rig.joints import JOINT_NAMES

N = 6


def grid_vertices(n=N):
    """(N, 27, 3) points on a 0.1 m grid (nearest neighbours 0.1 m apart), drifting in z."""
    g = np.stack(np.meshgrid(*[np.arange(3) * 0.1] * 3, indexing="ij"), -1).reshape(-1, 3)
    return (g[None] + np.arange(n)[:, None, None] * [0.0, 0.0, 0.02]).astype(np.float32)


def make_gt(n=N):
    rng = np.random.default_rng(0)
    base = rng.normal(size=(16, 3)) * 0.3 + [0.0, 0.0, 3.0]
    joints3d = base + np.arange(n)[:, None, None] * [0.01, 0.0, 0.0]  # linear: no acceleration
    masks = np.zeros((n, 12, 20), dtype=bool)
    masks[:, 2:8, 4:14] = True  # 60 pixels
    faces = np.array([[0, 1, 2], [3, 4, 5], [6, 7, 8]], dtype=np.int32)
    return {
        "params": np.zeros((n, 33)), "joints3d": joints3d,
        "joints2d": rng.uniform(0, 100, size=(n, 16, 2)), "vertices": grid_vertices(n),
        "faces": faces, **pack_masks(masks), "K": np.eye(3), "image_size": np.array([20, 12]),
        "joint_names": np.array(JOINT_NAMES), "fps": np.array(30.0),
    }


@pytest.fixture
def gt(tmp_path):
    arrays = make_gt()
    write_npz(tmp_path / "gt", "gt.npz", **arrays)
    return arrays


def score(tmp_path, **kw):
    return evaluate(load_prediction(tmp_path / "pred"), load_ground_truth(tmp_path / "gt"), **kw)


def test_constant_offset_joints(tmp_path, gt):
    write_npz(tmp_path / "pred", "motion.npz", params=gt["params"],
          joints3d=gt["joints3d"] + [0.0, 0.0, 0.010], joints2d=gt["joints2d"] + [3.0, 4.0],
          frame=np.array("camera"))
    rep = score(tmp_path)
    s = rep.summary
    assert list(rep.per_frame) == ["mpjpe", "rr_mpjpe", "pa_mpjpe", "err2d", "pck",
                                   "accel_error", "jitter"]
    assert s["mpjpe"]["mean"] == pytest.approx(10.0, abs=1e-9)
    assert s["mpjpe"]["unit"] == "mm" and s["mpjpe"]["count"] == N
    for name in ("rr_mpjpe", "pa_mpjpe", "accel_error", "jitter"):
        assert s[name]["mean"] == pytest.approx(0.0, abs=1e-6), name
    assert s["err2d"]["mean"] == pytest.approx(5.0) and s["err2d"]["unit"] == "px"
    assert s["pck"]["mean"] == 1.0
    assert rep.per_joint["mpjpe"] == pytest.approx(np.full(16, 10.0))
    assert score(tmp_path, pck_px=4.9).summary["pck"]["mean"] == 0.0


def test_alternating_offset_gives_known_acceleration(tmp_path, gt):
    sign = (-1.0) ** np.arange(N)
    pred = gt["joints3d"] + sign[:, None, None] * [0.001, 0.0, 0.0]  # +-1 mm, all joints
    write_npz(tmp_path / "pred", "motion.npz", joints3d=pred)
    rep = score(tmp_path)
    assert rep.summary["mpjpe"]["mean"] == pytest.approx(1.0)
    assert rep.summary["rr_mpjpe"]["mean"] == pytest.approx(0.0, abs=1e-9)
    for name in ("accel_error", "jitter"):  # |(-1)^t d (-1 - 2 - 1)| = 4 d
        values = rep.per_frame[name]
        assert np.isnan(values[[0, -1]]).all() and values[1:-1] == pytest.approx(4.0)
        assert rep.summary[name]["count"] == N - 2


def test_similarity_transform_has_zero_pa_mpjpe(tmp_path, gt):
    c, s = math.cos(0.3), math.sin(0.3)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    write_npz(tmp_path / "pred", "motion.npz", joints3d=1.2 * gt["joints3d"] @ rot.T + 0.5)
    s_ = score(tmp_path).summary
    assert s_["mpjpe"]["mean"] > 100 and s_["pa_mpjpe"]["mean"] == pytest.approx(0.0, abs=1e-6)


def test_per_joint_breakdown_names_the_moved_joint(tmp_path, gt):
    pred = gt["joints3d"].copy()
    pred[:, 5, 1] += 0.016  # left_elbow, 16 mm
    write_npz(tmp_path / "pred", "motion.npz", joints3d=pred)
    rep = score(tmp_path)
    assert rep.summary["mpjpe"]["mean"] == pytest.approx(1.0)
    expected = np.zeros(16)
    expected[5] = 16.0
    assert rep.per_joint["mpjpe"] == pytest.approx(expected, abs=1e-9)
    assert rep.per_joint["rr_mpjpe"] == pytest.approx(expected, abs=1e-9)
    joints = rep.to_dict()["per_joint"]["mpjpe"]
    assert list(joints) == list(JOINT_NAMES) and joints["left_elbow"] == pytest.approx(16.0)


def test_invalid_frames_are_skipped_even_when_nan(tmp_path, gt):
    pred = gt["joints3d"] + [0.010, 0.0, 0.0]
    pred[2] = np.nan
    valid = np.ones(N, dtype=bool)
    valid[2] = False
    write_npz(tmp_path / "pred", "motion.npz", joints3d=pred, valid=valid)
    rep = score(tmp_path)
    assert rep.summary["mpjpe"] == {"mean": pytest.approx(10.0), "median": pytest.approx(10.0),
                                    "unit": "mm", "count": N - 1}
    d = rep.to_dict()
    assert d["per_frame"]["mpjpe"][2] is None and d["per_frame"]["mpjpe"][1] == pytest.approx(10)
    assert [v is None for v in d["per_frame"]["jitter"]] == [True, True, True, True, False, True]
    assert rep.settings["valid_frames"] == N - 1


def test_silhouette_iou(tmp_path, gt):
    masks = np.zeros((N, 12, 20), dtype=bool)
    masks[:, 2:8, 9:19] = True  # overlaps gt by 30 of 90 pixels
    masks[0] = False
    write_npz(tmp_path / "pred", "silhouettes.npz", **pack_masks(masks))
    rep = score(tmp_path)
    assert list(rep.per_frame) == ["iou"]
    assert rep.per_frame["iou"] == pytest.approx([0.0] + [1 / 3] * (N - 1))


def test_vertex_offset_gives_v2v(tmp_path, gt):
    write_npz(tmp_path / "pred", "surface.npz", vertices=gt["vertices"] + np.float32(0.005),
          faces=gt["faces"])
    rep = score(tmp_path)
    assert rep.settings["surface_metric"] == "v2v"
    assert rep.summary["v2v"]["mean"] == pytest.approx(5.0 * math.sqrt(3), abs=1e-3)


def test_ply_meshes_give_v2v(tmp_path, gt):
    for i, v in enumerate(gt["vertices"]):
        save_ply(tmp_path / "pred" / "meshes" / f"frame_{i:04d}.ply", v + [0.0, 0.004, 0.0],
                 gt["faces"])
    rep = score(tmp_path)
    assert rep.per_frame["v2v"] == pytest.approx(np.full(N, 4.0), abs=1e-3)


def test_surface_npz_is_preferred_over_meshes(tmp_path, gt):
    save_ply(tmp_path / "pred" / "meshes" / "frame_0000.ply", gt["vertices"][0], gt["faces"])
    write_npz(tmp_path / "pred", "surface.npz", vertices=gt["vertices"], faces=gt["faces"])
    pred = load_prediction(tmp_path / "pred")
    assert list(pred.frames) == ["surface.npz"]


def test_other_topology_gives_chamfer(tmp_path, gt):
    moved = gt["vertices"] + np.float32(0.01) * np.array([1, 0, 0], np.float32)
    extra = np.concatenate([moved, moved[:, :3]], axis=1)  # 30 vertices, duplicates
    write_npz(tmp_path / "pred", "surface.npz", vertices=extra,
          faces=np.array([[0, 1, 2]], dtype=np.int32))
    rep = score(tmp_path)
    assert "v2v" not in rep.per_frame and rep.settings["surface_metric"] == "chamfer"
    assert rep.per_frame["chamfer"] == pytest.approx(np.full(N, 10.0), abs=1e-3)


def test_same_vertex_count_other_faces_gives_chamfer(tmp_path, gt):
    write_npz(tmp_path / "pred", "surface.npz", vertices=gt["vertices"][:, ::-1],
          faces=np.array([[0, 1, 2]], dtype=np.int32))
    rep = score(tmp_path)
    assert rep.summary["chamfer"]["mean"] == pytest.approx(0.0, abs=1e-9)


def test_report_json_layout(tmp_path, gt):
    write_npz(tmp_path / "pred", "motion.npz", joints3d=gt["joints3d"], joints2d=gt["joints2d"])
    rep = score(tmp_path, pck_px=7.5)
    out = rep.save_json(tmp_path / "out" / "r.json")
    d = json.loads(out.read_text())
    assert set(d) == {"num_frames", "metrics", "per_frame", "per_joint", "settings", "warnings"}
    assert d["num_frames"] == N
    assert set(d["metrics"]["err2d"]) == {"mean", "median", "unit", "count"}
    assert all(len(v) == N for v in d["per_frame"].values())
    assert set(d["per_joint"]) == {"mpjpe", "rr_mpjpe", "pa_mpjpe", "err2d"}
    assert d["settings"]["pck_px"] == 7.5 and d["settings"]["root_joint"] == "pelvis"
    assert d["settings"]["gt"].endswith("gt.npz") and d["settings"]["pred_files"] == ["motion.npz"]
    assert "NaN" not in out.read_text()
    assert not list((tmp_path / "out").glob("*.tmp*"))


def test_table_lists_every_metric():
    rep = EvalReport(num_frames=3, per_frame={"mpjpe": np.array([1.0, np.nan, 3.0]),
                                               "iou": np.array([0.5, 0.5, 1.0])}, per_joint={})
    lines = rep.format_table().splitlines()
    assert lines[0].split() == ["metric", "unit", "mean", "median", "count"]
    assert lines[1].split() == ["mpjpe", "mm", "2.000", "2.000", "2"]
    assert lines[2].split() == ["iou", "ratio", "0.667", "0.500", "3"]


def test_motion_npz_file_and_gt_file_paths(tmp_path, gt):
    f = write_npz(tmp_path / "pred", "motion.npz", joints3d=gt["joints3d"])
    rep = evaluate(load_prediction(f), load_ground_truth(tmp_path / "gt" / "gt.npz"))
    assert rep.summary["mpjpe"]["mean"] == 0.0


def test_body_frame_prediction_warns(tmp_path, gt):
    write_npz(tmp_path / "pred", "motion.npz", joints3d=gt["joints3d"], frame=np.array("body"))
    assert "body-frame" in score(tmp_path).warnings[0]


def test_params_alone_cannot_be_scored(tmp_path, gt):
    write_npz(tmp_path / "pred", "motion.npz", params=gt["params"])
    with pytest.raises(InputFileError, match="nothing to score.*params"):
        score(tmp_path)


def test_non_finite_vertices_name_the_frame(tmp_path, gt):
    v = gt["vertices"].copy()
    v[4, 3, 1] = np.inf
    write_npz(tmp_path / "pred", "surface.npz", vertices=v, faces=gt["faces"])
    with pytest.raises(InputFileError, match=r"surface.npz: vertices .*first at frame 4"):
        load_prediction(tmp_path / "pred")
