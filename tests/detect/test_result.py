import io
from pathlib import Path

import numpy as np
import pytest

from torchcap.detect.mapping import load_mapping
from torchcap.detect.result import DetectionResult, ResultBuilder
from torchcap.detect.roi import Roi
from torchcap.detect.spec import load_spec
from torchcap.detect.tracker import FramePose
from torchcap.errors import InputFileError
from torchcap.progress import Progress

SPEC = load_spec()


def _pose(valid: bool, rng) -> FramePose:
    pose = FramePose(valid=True, score=0.9, points=rng.uniform(0, 100, (39, 2)),
                     z=rng.normal(size=39), visibility=rng.uniform(size=39),
                     presence=rng.uniform(size=39), world=rng.normal(size=(39, 3)),
                     roi=Roi(50.0, 50.0, 80.0, 0.1), segmentation=np.ones((256, 256), np.float32),
                     detected=False)
    return pose if valid else pose.invalidated()


def test_builder_round_trip(tmp_path: Path):
    rng = np.random.default_rng(0)
    b = ResultBuilder(load_mapping(SPEC.mapping, SPEC.keypoints), 120, 100, 30.0,
                      segmentation=True)
    poses = [_pose(v, rng) for v in (True, False, True)]
    for p in poses:
        b.add(p)
    res = b.build()
    b.close()
    assert res.segmentation is not None and res.segmentation.shape == (3, 100, 120)
    assert res.segmentation[1].max() == 0 and res.segmentation[0].max() == 255
    np.testing.assert_allclose(res.keypoints2d[0, :, :2], poses[0].points[:33], rtol=1e-6)
    np.testing.assert_allclose(res.keypoints2d[0, :, 2], poses[0].visibility[:33], rtol=1e-6)
    np.testing.assert_allclose(res.joints3d[:, 0][res.valid], 0.0, atol=1e-7)
    assert np.isnan(res.joints3d[1]).all() and np.isnan(res.world33[1]).all()
    res.save(tmp_path / "r.npz")
    back = DetectionResult.load(tmp_path / "r.npz")
    np.testing.assert_array_equal(back.valid, [True, False, True])
    np.testing.assert_array_equal(back.segmentation, res.segmentation)
    np.testing.assert_array_equal(back.joints2d, res.joints2d)
    assert back.fps == 30.0 and (back.width, back.height) == (120, 100)


def test_load_errors(tmp_path: Path):
    with pytest.raises(InputFileError, match="no such detection file"):
        DetectionResult.load(tmp_path / "x.npz")
    np.savez(tmp_path / "other.npz", a=np.zeros(3))
    with pytest.raises(InputFileError, match="not a torchcap detection file"):
        DetectionResult.load(tmp_path / "other.npz")


def test_progress_on_a_log_stream():
    s = io.StringIO()
    p = Progress(20, "detect", stream=s)
    for _ in range(20):
        p.update()
    p.close()
    lines = s.getvalue().splitlines()
    assert 10 <= len(lines) <= 11 and lines[-1].startswith("detect [") and "20/20 100%" in lines[-1]
    quiet = io.StringIO()
    q = Progress(None, "detect", stream=quiet, enabled=False)
    q.update()
    q.close()
    assert quiet.getvalue() == ""


def test_progress_as_a_done_total_callback():
    """``advance_to`` is the ``progress(done, total)`` callback the stages' cores call."""
    s = io.StringIO()
    p = Progress(None, "refine", stream=s)
    for done in (5, 10, 10, 20):
        p.advance_to(done, 20)
    p.close()
    assert p.done == 20 and p.total == 20 and "20/20 100%" in s.getvalue().splitlines()[-1]
    p.advance_to(3, 0)  # an unknown total draws no bar
    assert p.total is None and p.done == 3


def test_reason_and_subject_round_trip(tmp_path: Path):
    rng = np.random.default_rng(1)
    b = ResultBuilder(load_mapping(SPEC.mapping, SPEC.keypoints), 120, 100, 30.0)
    b.set_subject("box", (1.0, 2.0, 30.0, 40.0), 2)
    b.add(_pose(True, rng))
    b.add(_pose(True, rng).invalidated("occluded"))
    b.add(_pose(True, rng).invalidated("rejected_identity"))
    res = b.build()
    res.save(tmp_path / "r.npz")
    back = DetectionResult.load(tmp_path / "r.npz")
    assert back.reasons().tolist() == ["tracked", "occluded", "rejected_identity"]
    assert back.subject_rule == "box" and back.subject_frame == 2
    np.testing.assert_array_equal(back.subject_box, [1.0, 2.0, 30.0, 40.0])


def test_files_without_reasons_derive_them_and_bad_shapes_are_refused(tmp_path: Path):
    rng = np.random.default_rng(2)
    b = ResultBuilder(load_mapping(SPEC.mapping, SPEC.keypoints), 120, 100, 30.0)
    for v in (True, False):
        b.add(_pose(v, rng))
    res = b.build()
    res.reason = None
    res.save(tmp_path / "old.npz")
    old = DetectionResult.load(tmp_path / "old.npz")
    assert old.reason is None and old.reasons().tolist() == ["tracked", "not_found"]
    assert old.subject_rule == "" and old.subject_box is None and old.subject_frame == -1
    with np.load(tmp_path / "old.npz") as z:
        arrays = dict(z)
    np.savez(tmp_path / "bad.npz", **arrays, reason=np.array(["tracked"] * 3))
    with pytest.raises(InputFileError, match=r"reason must have shape \(2,\)"):
        DetectionResult.load(tmp_path / "bad.npz")
    np.savez(tmp_path / "bad2.npz", **arrays, subject_rule=np.array("auto"),
             subject_box=np.zeros(3), subject_frame=np.int64(0))
    with pytest.raises(InputFileError, match=r"subject_box must have shape \(4,\)"):
        DetectionResult.load(tmp_path / "bad2.npz")
