"""``torchcap fit --stages surface`` end to end: real detector, real mesh, rendered video."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from helpers import require_default_models

from torchcap.cli.main import main
from torchcap.eval.metrics import silhouette_iou
from torchcap.io.masks import load_masks

N = 20


def _masks(vertices: np.ndarray, faces: torch.Tensor, k: np.ndarray, shape: tuple) -> np.ndarray:
    from torchcap.camera import Camera
    from torchcap.render.rasterize import coverage_depth

    cam = Camera(float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2]), shape[2],
                 shape[1])
    m, _ = coverage_depth(torch.as_tensor(vertices).float(), faces, cam)
    return m.numpy()


@pytest.mark.slow
@pytest.mark.e2e
def test_surface_on_a_synthetic_clip(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                     monkeypatch: pytest.MonkeyPatch) -> None:
    require_default_models()
    syn, fit = tmp_path / "S", tmp_path / "F"
    assert main(["synth", "--out", str(syn), "--frames", str(N), "--size", "320x240",
                 "--motion", "walk", "--cloth", "loose", "--seed", "2", "--quiet"]) == 0
    argv = ["fit", "--video", str(syn / "video.mp4"), "--intrinsics", str(syn / "camera.json"),
            "--template", str(syn / "template.npz"), "--out", str(fit), "--stages", "surface",
            "--set", "surface.window=5"]
    # Interrupted in the third window: exits 130 with two windows checkpointed.
    import torchcap.fit.surface_stage as stage

    real = stage.SurfaceParts.save
    saved: list[int] = []

    def save(self: object, first: int, result: object) -> None:
        if len(saved) == 2:
            raise KeyboardInterrupt
        saved.append(first)
        real(self, first, result)  # type: ignore[arg-type]

    monkeypatch.setattr(stage.SurfaceParts, "save", save)
    capsys.readouterr()
    assert main(argv) == 130
    assert sorted(p.name for p in (fit / "surface.parts").iterdir()) == ["0000000.npz",
                                                                          "0000005.npz"]
    assert not (fit / "surface.npz").exists()
    monkeypatch.undo()
    assert main(argv) == 0
    cap = capsys.readouterr()
    assert "surface: resumed 10 frames" in cap.err and "frames deformed" in cap.err
    assert "surface " in cap.out  # its time in the summary
    assert not (fit / "surface.parts").exists()
    for name in ("motion.npz", "overlay.mp4", "silhouettes.npz", "surface.npz", "config.yaml"):
        assert (fit / name).is_file(), name
    assert not [p for p in fit.iterdir() if ".tmp" in p.name]
    from torchcap.rig.template import Template

    t = Template.load(syn / "template.npz")
    with np.load(fit / "surface.npz") as z:
        shapes = {"vertices": (N, t.num_vertices, 3), "faces": tuple(t.faces.shape),
                  "cost": (N,), "cost_start": (N,), "arap": (N,), "matches": (N,),
                  "status": (N,)}
        for key, shape in shapes.items():
            assert z[key].shape == shape, key
        m = z["node_params"].shape[1]
        assert z["node_params"].shape == (N, m, 6) and 900 <= m <= 1100
        assert z["vertices"].dtype == np.float32 and z["node_vertex"].shape == (m,)
        for key in z.files:
            if z[key].dtype.kind == "f":
                assert np.isfinite(z[key]).all(), key
        assert list(z["status_names"])[0] == "surfaced" and (z["status"] == 0).mean() > 0.8
        ok = z["status"] == 0
        assert (z["cost"][ok] < z["cost_start"][ok]).mean() > 0.7
        vertices = z["vertices"]
    with np.load(fit / "motion.npz") as z:
        params, k = z["params"], z["K"]
    with torch.no_grad():
        refined = t.pose(torch.from_numpy(params).float()).numpy()
    gt = load_masks(syn / "gt.npz")
    iou = float(silhouette_iou(_masks(vertices, t.faces, k, gt.shape), gt).mean())
    iou_refined = float(silhouette_iou(_masks(refined, t.faces, k, gt.shape), gt).mean())
    assert iou > iou_refined + 0.01, (iou, iou_refined)
    # not torn, spiky or inside out: no vertex far from the refined template, 99.9 % of
    # the edges within [0.6, 1.6] of their length, and (almost) no face turned over
    assert float(np.linalg.norm(vertices - refined, axis=-1).max()) < 0.1
    e = t.faces.numpy()[:, :2]
    stretch = (np.linalg.norm(vertices[:, e[:, 0]] - vertices[:, e[:, 1]], axis=-1)
               / np.linalg.norm(refined[:, e[:, 0]] - refined[:, e[:, 1]], axis=-1))
    assert np.percentile(stretch, 0.1) > 0.6 and np.percentile(stretch, 99.9) < 1.6
    from torchcap.geometry.mesh import face_normals

    n_ours = face_normals(torch.from_numpy(vertices), t.faces)
    n_ref = face_normals(torch.from_numpy(refined), t.faces)
    assert float(((n_ours * n_ref).sum(-1) < 0).double().mean()) < 1e-3
    vc = cv2.VideoCapture(str(fit / "overlay.mp4"))
    assert int(vc.get(cv2.CAP_PROP_FRAME_COUNT)) == N
    vc.release()
    # torchcap eval scores the surface against the true vertices (same topology: v2v)
    capsys.readouterr()
    assert main(["eval", "--pred", str(fit), "--gt", str(syn)]) == 0
    out = capsys.readouterr().out
    assert "surface.npz" in out and "v2v" in out
