"""estimate_motion: exact data, missing frames, smoothing, bad input; real detections end to end."""

from __future__ import annotations

import types
from pathlib import Path

import numpy as np
import pytest
import torch
from helpers import detect_video

from torchcap.camera.camera import Camera
from torchcap.config import PoseConfig
from torchcap.errors import InputFileError, ShapeError
from torchcap.eval import mpjpe, root_relative_mpjpe
from torchcap.motion.procedural import procedural_motion
from torchcap.pose import default_template_for, estimate_motion
from torchcap.rig.skeleton import Skeleton

CAM = Camera.from_fov(640, 480, 55.0)


def _detections(joints: torch.Tensor, valid: np.ndarray | None = None) -> types.SimpleNamespace:
    n = joints.shape[0]
    return types.SimpleNamespace(
        joints2d=CAM.project(joints).numpy(), conf2d=np.full((n, 16), 0.95),
        joints3d=(joints - joints[:, :1]).numpy(),
        valid=np.ones(n, dtype=bool) if valid is None else valid)


@pytest.fixture(scope="module")
def truth() -> tuple[Skeleton, torch.Tensor, torch.Tensor]:
    sk = Skeleton.default(dtype=torch.float64)
    params = procedural_motion(60, 30.0, "walk", dtype=torch.float64)
    params[:, 0] = torch.linspace(-0.4, 0.4, 60)
    params[:, 1] = -0.1
    params[:, 2] = 4.0
    params[:, 4] = torch.linspace(0.0, 0.8, 60)  # turning
    return sk, params, sk(params).joints


@pytest.mark.parametrize("alignment", ["global", "parts"])
def test_exact_detections_are_recovered(truth: tuple[Skeleton, torch.Tensor, torch.Tensor],
                                        alignment: str) -> None:
    sk, params, joints = truth
    est = estimate_motion(_detections(joints), sk, CAM, PoseConfig(e3d_align=alignment))
    assert est.params.shape == (60, 33) and est.joints3d.shape == (60, 16, 3)
    assert est.joints2d.shape == (60, 16, 2) and est.use3d.all() and est.valid.all()
    err = mpjpe(est.joints3d, joints)  # two windows blended; Ed pulls most at the clip's ends
    assert float(err.mean()) < 0.005 and float(err.max()) < 0.02
    assert float(np.sqrt(est.energies["e2d"].mean())) < 1.0  # pixels
    torch.testing.assert_close(est.joints2d, CAM.project(est.joints3d))
    lo, hi = sk.lower, sk.upper
    assert bool(((est.params[:, 6:] >= lo[6:] - 1e-9) & (est.params[:, 6:] <= hi[6:] + 1e-9)).all())
    assert set(est.energies) == {"e2d", "e3d", "ed"}
    assert float(np.sqrt(est.energies["e3d"].mean())) < 0.01  # metres
    assert set(est.timings) >= {"init", "solve", "total"}


def test_missing_frames_are_carried_by_the_motion(truth: tuple[Skeleton, torch.Tensor,
                                                                torch.Tensor]) -> None:
    sk, _, joints = truth
    valid = np.ones(60, dtype=bool)
    valid[20:24] = False
    det = _detections(joints, valid)
    det.joints2d[~valid] = np.nan
    det.joints3d[~valid] = np.nan
    det.conf2d[~valid] = 0.0
    est = estimate_motion(det, sk, CAM, PoseConfig())
    assert not est.valid[20:24].any()
    assert float(est.energies["e2d"][20:24].max()) == 0.0  # no data terms there
    assert bool(torch.isfinite(est.params).all())
    assert float(mpjpe(est.joints3d[20:24], joints[20:24]).max()) < 0.08


def test_smoothness_term_reduces_jitter(truth: tuple[Skeleton, torch.Tensor, torch.Tensor]
                                        ) -> None:
    sk, _, joints = truth
    gen = torch.Generator().manual_seed(3)
    noisy = _detections(joints)
    noisy.joints2d = noisy.joints2d + 3.0 * torch.randn(60, 16, 2, generator=gen,
                                                        dtype=torch.float64).numpy()
    from torchcap.eval import acceleration_error

    smooth = estimate_motion(noisy, sk, CAM, PoseConfig(wd=10.0))
    rough = estimate_motion(noisy, sk, CAM, PoseConfig(wd=0.0))
    a_s = float(acceleration_error(smooth.joints3d, joints).mean())
    a_r = float(acceleration_error(rough.joints3d, joints).mean())
    assert a_s < 0.7 * a_r
    assert float(rough.energies["ed"].max()) == 0.0 < float(smooth.energies["ed"].max())


def test_bad_input(truth: tuple[Skeleton, torch.Tensor, torch.Tensor]) -> None:
    sk, _, joints = truth
    with pytest.raises(ShapeError, match="at least 2 frames"):
        estimate_motion(_detections(joints[:1]), sk, CAM)
    nobody = _detections(joints[:5], np.zeros(5, dtype=bool))
    with pytest.raises(InputFileError, match="no frame has enough confident joints"):
        estimate_motion(nobody, sk, CAM)
    with pytest.raises(InputFileError, match="no frame has 3D joints"):
        default_template_for(nobody)


def test_default_template_for_scales_to_the_detections(
        truth: tuple[Skeleton, torch.Tensor, torch.Tensor]) -> None:
    _, _, joints = truth
    det = _detections(joints * 0.9)  # a smaller actor (joints scaled about the camera)
    t = default_template_for(det)
    from torchcap.rig.template import Template

    ref = Template.default()
    ratio = float(t.skeleton.rest_joints.abs().max() / ref.skeleton.rest_joints.abs().max())
    assert ratio == pytest.approx(0.9, abs=0.01)
    assert t.num_vertices == ref.num_vertices


def test_real_detections_of_a_synthetic_clip(tmp_path: Path) -> None:
    """The chain on a rendered video: real BlazePose detections, then the batch stage."""
    from torchcap.rig.template import Template
    from torchcap.synth import SynthOptions, synthesize

    out = tmp_path / "seq"
    synthesize(out, None, SynthOptions(frames=30, size=(480, 360), motion="walk", seed=1))
    det = detect_video(out / "video.mp4")
    cam = Camera.from_file(out / "camera.json")
    template = Template.load(out / "template.npz")
    est = estimate_motion(det, template.skeleton, cam, PoseConfig())
    with np.load(out / "gt.npz") as gt:
        truth = torch.from_numpy(gt["joints3d"])
    rr = float(root_relative_mpjpe(est.joints3d, truth).mean())
    cam_err = float(mpjpe(est.joints3d, truth).mean())
    assert rr < 0.12 and cam_err < 0.3, (rr, cam_err)
    assert float(np.sqrt(est.energies["e2d"].mean())) < 10.0


def test_the_fit_does_not_depend_on_the_video_resolution(
        truth: tuple[Skeleton, torch.Tensor, torch.Tensor]) -> None:
    """The same noisy detections of one scene at 2x and 4x the 854x480 resolution (the 2D
    noise grows with the image): the same motion in reference pixels, not in video pixels."""
    from torchcap.config import SolverConfig

    sk, _, joints = truth
    joints = joints[:8]
    gen = torch.Generator().manual_seed(5)
    noise2d = torch.randn(joints.shape[:2] + (2,), generator=gen, dtype=torch.float64)
    noise3d = 0.03 * torch.randn(joints.shape, generator=gen, dtype=torch.float64)
    fits = {}
    for ref in (SolverConfig().reference_px_per_m, 0.0):  # 410 and 820 px per metre
        for k in (2, 4):
            cam = Camera.from_fov(854 * k, 480 * k, 55.0)
            det = types.SimpleNamespace(
                joints2d=(cam.project(joints) + 1.5 * k * noise2d).numpy(),
                conf2d=np.full((8, 16), 0.95), joints3d=(joints - joints[:, :1] + noise3d).numpy(),
                valid=np.ones(8, dtype=bool))
            fits[ref > 0, k] = estimate_motion(
                det, sk, cam, PoseConfig(), solver=SolverConfig(reference_px_per_m=ref)).joints3d
    torch.testing.assert_close(fits[True, 2], fits[True, 4], atol=2e-4, rtol=0)
    assert float(mpjpe(fits[False, 2], fits[False, 4]).mean()) > 10 * float(
        mpjpe(fits[True, 2], fits[True, 4]).mean())
