"""``torchcap eval``: table, JSON, plots, and every bad-input path (exit 2, one line)."""

import json

import cv2
import numpy as np
import pytest
from helpers import write_npz

from torchcap.cli.main import main
from torchcap.io.masks import pack_masks
from torchcap.rig.joints import JOINT_NAMES

N = 5


def make_gt(n=N):
    rng = np.random.default_rng(1)
    masks = np.zeros((n, 12, 20), dtype=bool)
    masks[:, 2:8, 4:14] = True
    return {
        "joints3d": rng.normal(size=(n, 16, 3)) * 0.3 + [0.0, 0.0, 3.0],
        "joints2d": rng.uniform(0, 100, size=(n, 16, 2)),
        "vertices": rng.normal(size=(n, 10, 3)).astype(np.float32),
        "faces": np.array([[0, 1, 2], [2, 3, 4]], dtype=np.int32),
        **pack_masks(masks), "joint_names": np.array(JOINT_NAMES),
    }


@pytest.fixture
def dirs(tmp_path):
    gt = make_gt()
    write_npz(tmp_path / "gt", "gt.npz", **gt)
    write_npz(tmp_path / "pred", "motion.npz", joints3d=gt["joints3d"] + [0.010, 0.0, 0.0],
          joints2d=gt["joints2d"] + [3.0, 4.0], params=np.zeros((N, 33)))
    write_npz(tmp_path / "pred", "silhouettes.npz", **pack_masks(gt_masks(gt)))
    write_npz(tmp_path / "pred", "surface.npz", vertices=gt["vertices"], faces=gt["faces"])
    return tmp_path / "pred", tmp_path / "gt", gt


def gt_masks(gt):
    from torchcap.io.masks import unpack_masks

    return unpack_masks(gt)


def run_eval(pred, gt, *extra):
    return main(["eval", "--pred", str(pred), "--gt", str(gt), *extra])


def one_error_line(capsys):
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("torchcap: error: "), err
    return err[0]


def test_prints_table(dirs, capsys):
    pred, gt, _ = dirs
    assert run_eval(pred, gt) == 0
    out = capsys.readouterr().out
    rows = {line.split()[0]: line.split() for line in out.splitlines()[2:]}
    assert out.splitlines()[1].split() == ["metric", "unit", "mean", "median", "count"]
    assert rows["mpjpe"] == ["mpjpe", "mm", "10.000", "10.000", str(N)]
    assert rows["rr_mpjpe"][2] == "0.000" and rows["pa_mpjpe"][2] == "0.000"
    assert rows["err2d"][1:4] == ["px", "5.000", "5.000"]
    assert rows["iou"][2] == "1.000" and rows["v2v"][2] == "0.000"
    assert rows["accel_error"][-1] == str(N - 2)


def test_json_and_plots(dirs, tmp_path, capsys):
    pred, gt, _ = dirs
    assert run_eval(pred, gt, "--json", str(tmp_path / "r.json"), "--plots",
                    str(tmp_path / "plots"), "--pck-px", "4") == 0
    d = json.loads((tmp_path / "r.json").read_text())
    assert d["metrics"]["mpjpe"]["mean"] == pytest.approx(10.0)
    assert d["metrics"]["pck"]["mean"] == 0.0 and d["settings"]["pck_px"] == 4.0
    assert d["per_frame"]["jitter"][0] is None and len(d["per_frame"]["iou"]) == N
    assert d["per_joint"]["err2d"]["pelvis"] == pytest.approx(5.0)
    frames = cv2.imread(str(tmp_path / "plots" / "per_frame.png"))
    joints = cv2.imread(str(tmp_path / "plots" / "per_joint.png"))
    assert frames.shape == (260 * len(d["per_frame"]), 900, 3)
    assert joints.shape == (2 * 420, 2 * 560, 3)
    for img in (frames, joints):
        assert img.std() > 10  # not blank
    assert "per_joint.png" in capsys.readouterr().out
    assert not list((tmp_path / "plots").glob("*.tmp*"))


def test_silhouettes_only_writes_no_per_joint_plot(tmp_path):
    gt = make_gt()
    write_npz(tmp_path / "gt", "gt.npz", **gt)
    write_npz(tmp_path / "pred", "silhouettes.npz", **pack_masks(gt_masks(gt)))
    assert run_eval(tmp_path / "pred", tmp_path / "gt", "--plots", str(tmp_path / "p")) == 0
    assert [p.name for p in (tmp_path / "p").iterdir()] == ["per_frame.png"]


def test_missing_pred_folder(dirs, tmp_path, capsys):
    _, gt, _ = dirs
    assert run_eval(tmp_path / "nope", gt) == 2
    line = one_error_line(capsys)
    assert "nope" in line and "no such file or folder" in line


def test_missing_gt_folder_and_file(dirs, tmp_path, capsys):
    pred, _, _ = dirs
    assert run_eval(pred, tmp_path / "nogt") == 2
    assert "no such file or folder" in one_error_line(capsys)
    (tmp_path / "empty").mkdir()
    assert run_eval(pred, tmp_path / "empty") == 2
    assert "has no gt.npz" in one_error_line(capsys)


def test_folder_without_known_files(dirs, tmp_path, capsys):
    _, gt, _ = dirs
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("x")
    assert run_eval(tmp_path / "other", gt) == 2
    line = one_error_line(capsys)
    assert "holds none of motion.npz, surface.npz, meshes/frame_*.ply, silhouettes.npz" in line


def test_corrupt_npz(dirs, capsys):
    pred, gt, _ = dirs
    (pred / "motion.npz").write_bytes(b"not a zip file")
    assert run_eval(pred, gt) == 2
    assert "motion.npz: cannot read as an .npz file" in one_error_line(capsys)


@pytest.mark.parametrize(("name", "arrays", "key"), [
    ("surface.npz", {"vertices": np.zeros((N, 10, 3))}, "faces"),
    ("surface.npz", {"faces": np.zeros((1, 3), np.int32)}, "vertices"),
    ("motion.npz", {"fps": np.array(30.0)}, "joints3d"),
    ("silhouettes.npz", {"other": np.zeros(3)}, "masks"),
])
def test_npz_missing_key(dirs, capsys, name, arrays, key):
    pred, gt, _ = dirs
    write_npz(pred, name, **arrays)
    assert run_eval(pred, gt) == 2
    line = one_error_line(capsys)
    assert name in line and repr(key) in line


def test_gt_missing_keys(dirs, tmp_path, capsys):
    pred, _, _ = dirs
    write_npz(tmp_path / "g2", "gt.npz", fps=np.array(30.0))
    assert run_eval(pred, tmp_path / "g2") == 2
    line = one_error_line(capsys)
    assert "gt gt.npz: missing key 'joints3d'" in line and "keys: fps" in line


@pytest.mark.parametrize(("key", "shape", "expected"), [
    ("joints3d", (N, 15, 3), "(N, 16, 3)"),
    ("joints2d", (N, 16, 3), "(N, 16, 2)"),
])
def test_wrong_joint_shapes(dirs, capsys, key, shape, expected):
    pred, gt, _ = dirs
    write_npz(pred, "motion.npz", **{key: np.zeros(shape)})
    assert run_eval(pred, gt) == 2
    line = one_error_line(capsys)
    assert f"pred motion.npz: {key} has shape {shape}" in line and expected in line


def test_frame_count_mismatch(dirs, capsys):
    pred, gt, g = dirs
    write_npz(pred, "motion.npz", joints3d=g["joints3d"][:3])
    assert run_eval(pred, gt) == 2
    assert "pred motion.npz has 3 frames but gt gt.npz has 5" in one_error_line(capsys)


def test_mesh_frame_count_mismatch(tmp_path, capsys):
    from torchcap.io.mesh import save_ply

    gt = make_gt()
    write_npz(tmp_path / "gt", "gt.npz", **gt)
    for i in range(N + 1):
        save_ply(tmp_path / "pred" / "meshes" / f"frame_{i:04d}.ply", gt["vertices"][0],
                 gt["faces"])
    assert run_eval(tmp_path / "pred", tmp_path / "gt") == 2
    assert f"pred meshes/ has {N + 1} frames but gt gt.npz has {N}" in one_error_line(capsys)


def test_silhouette_size_mismatch(dirs, capsys):
    pred, gt, _ = dirs
    write_npz(pred, "silhouettes.npz", **pack_masks(np.zeros((N, 12, 21), dtype=bool)))
    assert run_eval(pred, gt) == 2
    line = one_error_line(capsys)
    assert "silhouettes.npz masks are 21x12 pixels but gt gt.npz masks are 20x12" in line


def test_non_finite_prediction_names_the_frame(dirs, capsys):
    pred, gt, g = dirs
    j = g["joints3d"].copy()
    j[3, 7, 0] = np.nan
    write_npz(pred, "motion.npz", joints3d=j)
    assert run_eval(pred, gt) == 2
    line = one_error_line(capsys)
    assert "pred motion.npz: joints3d holds NaN or infinite values (first at frame 3)" in line


def test_nothing_to_score_names_both_sides(dirs, tmp_path, capsys):
    pred, _, g = dirs
    write_npz(tmp_path / "g2", "gt.npz", joints2d=g["joints2d"])
    (pred / "motion.npz").unlink()
    assert run_eval(pred, tmp_path / "g2") == 2
    line = one_error_line(capsys)
    assert "nothing to score" in line and "vertices, masks" in line and "has joints2d" in line


def test_bad_pck_threshold(dirs, capsys):
    pred, gt, _ = dirs
    assert run_eval(pred, gt, "--pck-px", "0") == 2
    assert "--pck-px must be a positive number" in one_error_line(capsys)


def test_help_lists_eval(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    assert "eval" in capsys.readouterr().out
