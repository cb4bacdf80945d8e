"""``torchcap fit --stages refine`` end to end: the real detector on rendered and real video."""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from helpers import (
    interrupt_refinement,
    read_video_frames,
    require_default_models,
    require_shared,
)

from torchcap.cli.main import main
from torchcap.eval.metrics import silhouette_iou
from torchcap.io.masks import load_masks

N = 20


def _model_masks(folder: Path, params: np.ndarray, template: Path | None) -> np.ndarray:
    from torchcap.camera import Camera
    from torchcap.render.model import ModelRenderer
    from torchcap.rig.template import Template

    with np.load(folder / "motion.npz") as z:
        k = z["K"]
    first = read_video_frames(folder / "overlay.mp4")[0]
    cam = Camera(float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2]),
                 first.shape[1], first.shape[0])
    t = Template.load(template)
    r = ModelRenderer(t, cam, params, normals=False)
    return np.stack([r.view(i).mask() for i in range(len(params))])


@pytest.mark.slow
@pytest.mark.e2e
def test_refine_on_a_synthetic_clip(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    require_default_models()
    syn, fit = tmp_path / "S", tmp_path / "F"
    assert main(["synth", "--out", str(syn), "--frames", str(N), "--size", "320x240",
                 "--motion", "walk", "--cloth", "loose", "--seed", "2", "--quiet"]) == 0
    argv = ["fit", "--video", str(syn / "video.mp4"), "--intrinsics", str(syn / "camera.json"),
            "--template", str(syn / "template.npz"), "--out", str(fit), "--stages", "refine"]
    capsys.readouterr()
    assert main(argv) == 0
    cap = capsys.readouterr()
    assert "refine: " in cap.err and "frames refined" in cap.err and "refine [" in cap.err
    assert "resegment [" in cap.err and "refine " in cap.out  # its time in the summary
    for name in ("motion.npz", "motion.bvh", "overlay.mp4", "silhouettes.npz",
                 "silhouettes_batch.npz", "silhouettes.mp4", "config.yaml"):
        assert (fit / name).is_file(), name
    assert not [p for p in fit.iterdir() if ".tmp" in p.name]
    with np.load(fit / "motion.npz") as z:
        for key, shape in {"params_batch": (N, 33), "joints3d_batch": (N, 16, 3),
                           "refine_cost": (N,), "refine_cost_batch": (N,),
                           "refine_matches": (N,), "refine_status": (N,)}.items():
            assert z[key].shape == shape, key
            assert np.isfinite(z[key]).all(), key
        params, batch, status = z["params"], z["params_batch"], z["refine_status"]
        assert list(z["refine_status_names"])[0] == "refined"
        assert (status == 0).mean() > 0.8
        refined = status == 0
        assert (np.abs(params - batch)[refined].max(1) > 0).all()
        # the acceleration term trades some frames' silhouette cost for a smoother motion
        # (0.80 of the frames lower on one host, 0.65 on another, whose detector floats differ
        # in their last digits): the mean falls by a tenth, most frames' costs fall
        cost, cost_batch = z["refine_cost"][refined], z["refine_cost_batch"][refined]
        assert (cost < cost_batch).mean() > 0.5 and cost.mean() < 0.9 * cost_batch.mean()
        joints = z["joints3d"]
    from torchcap.rig.template import Template

    sk = Template.load(syn / "template.npz").skeleton.double()
    import torch

    np.testing.assert_allclose(sk(torch.from_numpy(params)).joints.numpy(), joints, atol=1e-9)
    from torchcap.io.bvh import bvh_points, read_bvh
    from torchcap.rig.joints import JOINT_NAMES

    clip = read_bvh(fit / "motion.bvh")
    points = bvh_points(clip)[:, [clip.names.index(j) for j in JOINT_NAMES]]
    np.testing.assert_allclose(points, joints @ np.diag([1.0, -1.0, -1.0]), atol=1e-3)
    # the refined model covers the true silhouettes better than the batch one
    gt = load_masks(syn / "gt.npz")
    ours = _model_masks(fit, params, syn / "template.npz")
    theirs = _model_masks(fit, batch, syn / "template.npz")
    iou = float(silhouette_iou(ours, gt).mean())
    iou_batch = float(silhouette_iou(theirs, gt).mean())
    assert iou > iou_batch + 0.02, (iou, iou_batch)
    # the silhouettes were extracted again from the refined pose
    assert not np.array_equal(load_masks(fit / "silhouettes.npz"),
                              load_masks(fit / "silhouettes_batch.npz"))
    vc = cv2.VideoCapture(str(fit / "overlay.mp4"))
    assert int(vc.get(cv2.CAP_PROP_FRAME_COUNT)) == N
    vc.release()

    # without resegment: no second pass, the overlay walks the frames after the stages
    out2 = tmp_path / "F2"
    assert main([*argv[:-4], "--out", str(out2), "--stages", "refine", "--quiet",
                 "--set", "refine.resegment=false"]) == 0
    cap = capsys.readouterr()
    assert not (out2 / "silhouettes_batch.npz").exists()
    assert (out2 / "overlay.mp4").is_file() and "decoded in 1 pass(es)" in cap.out
    with np.load(out2 / "motion.npz") as z:
        np.testing.assert_allclose(z["params"], params, atol=1e-9)  # the same refinement


@pytest.mark.slow
@pytest.mark.e2e
def test_refine_on_real_davis_frames(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    require_default_models()
    davis = require_shared("davis", "dance-twirl")
    images = tmp_path / "img"
    images.mkdir()
    names = sorted((davis / "JPEGImages").glob("*.jpg"))[:12]
    for f in names:
        shutil.copy(f, images / f.name)
    out = tmp_path / "out"
    assert main(["fit", "--images", str(images), "--stages", "refine", "--out", str(out),
                 "--quiet"]) == 0, capsys.readouterr().err
    truth = np.stack([cv2.imread(str(davis / "Annotations" / (f.stem + ".png")),
                                 cv2.IMREAD_GRAYSCALE) > 0 for f in names])
    with np.load(out / "motion.npz") as z:
        assert np.isfinite(z["params"]).all() and (z["refine_status"] == 0).mean() > 0.8
    after = float(silhouette_iou(load_masks(out / "silhouettes.npz"), truth).mean())
    before = float(silhouette_iou(load_masks(out / "silhouettes_batch.npz"), truth).mean())
    assert after > 0.8 and after > before - 0.01, (after, before)


@pytest.mark.slow
@pytest.mark.e2e
def test_an_interrupted_refinement_resumes(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    import torchcap.refine.refine as module

    require_default_models()
    syn, fit = tmp_path / "S", tmp_path / "F"
    assert main(["synth", "--out", str(syn), "--frames", "14", "--size", "320x240",
                 "--motion", "walk", "--seed", "4", "--quiet"]) == 0
    argv = ["fit", "--video", str(syn / "video.mp4"), "--intrinsics", str(syn / "camera.json"),
            "--template", str(syn / "template.npz"), "--out", str(fit), "--stages", "refine",
            "--set", "pose.window=6", "--set", "pose.overlap=2", "--set", "pose.dct_k=3",
            "--set", "refine.resegment=false"]
    interrupt_refinement(monkeypatch, after=2)  # one window per group: three groups
    assert main([*argv, "--quiet"]) == 130  # "torchcap: interrupted"
    parts = sorted(p.name for p in (fit / "refine.parts").iterdir())
    assert parts == ["0000000.npz", "0000004.npz"]
    monkeypatch.undo()
    monkeypatch.setattr(module, "GROUP_FRAMES", 6)
    capsys.readouterr()
    assert main(argv) == 0
    assert "refine: resumed 12 window frames checkpointed" in capsys.readouterr().err
    assert not (fit / "refine.parts").exists()  # dropped once motion.npz holds the result
    with np.load(fit / "motion.npz") as z:
        resumed = z["params"]
    again = tmp_path / "G"
    assert main([*argv[:8], str(again), *argv[9:], "--quiet"]) == 0
    with np.load(again / "motion.npz") as z:
        np.testing.assert_allclose(resumed, z["params"], rtol=0, atol=1e-12)
