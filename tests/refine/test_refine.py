"""refine_pose: silhouette ICP of batch poses on rendered silhouettes (torchcap.refine)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from torchcap.camera import Camera
from torchcap.config import Config, RefineConfig
from torchcap.errors import ShapeError
from torchcap.eval.metrics import silhouette_iou
from torchcap.refine import STATUS_NAMES, refine_pose
from torchcap.refine.refine import (
    STATUS_DIVERGED,
    STATUS_NO_DETECTION,
    STATUS_NO_SILHOUETTE,
    STATUS_OUTSIDE,
    STATUS_REFINED,
)
from torchcap.render.model import ModelRenderer
from torchcap.rig.template import Template

N = 12


@pytest.fixture(scope="module")
def scene() -> tuple[Template, Camera, torch.Tensor, np.ndarray]:
    t = Template.default()
    cam = Camera.from_fov(200, 150, 55.0)
    truth = torch.zeros(N, 33, dtype=torch.float64)
    f = torch.arange(N, dtype=torch.float64)
    truth[:, 0] = 0.02 * f - 0.1
    truth[:, 2] = 4.0
    truth[:, 4] = 0.3 + 0.02 * f  # turning slowly
    truth[:, 6 + 14] = -0.6 + 0.05 * f  # an arm moving
    truth = t.skeleton.double().clamp(truth)
    return t, cam, truth, _render(t, cam, truth)


def _render(t: Template, cam: Camera, params: torch.Tensor) -> np.ndarray:
    """The template's masks ``(N, H, W)`` at the poses ``params (N, 33)``."""
    r = ModelRenderer(t, cam, params, normals=False)
    return np.stack([r.view(i).mask() for i in range(len(r))])


def _batch(truth: torch.Tensor) -> torch.Tensor:
    b = truth.clone()
    b[:, 0] += 0.04
    b[:, 1] -= 0.03
    b[:, 6 + 14] += 0.25
    return b


def _joint_error(t: Template, a: torch.Tensor, b: torch.Tensor) -> float:
    sk = t.skeleton.double()
    return float((sk(a).joints - sk(b).joints).norm(dim=-1).mean())


def _iou(t: Template, cam: Camera, params: torch.Tensor, masks: np.ndarray) -> float:
    return float(silhouette_iou(_render(t, cam, params), masks).mean())


def test_refinement_moves_the_model_onto_the_silhouettes(scene: tuple) -> None:
    t, cam, truth, masks = scene
    batch = _batch(truth)
    res = refine_pose(masks, t, cam, batch)
    assert (res.status == STATUS_REFINED).all()
    assert _joint_error(t, res.params, truth) < 0.8 * _joint_error(t, batch, truth)
    assert _iou(t, cam, res.params, masks) > _iou(t, cam, batch, masks) + 0.05
    assert (res.cost < res.cost_batch).all() and (res.matches > 0).all()
    torch.testing.assert_close(res.params_batch, batch)
    torch.testing.assert_close(res.joints3d, t.skeleton.double()(res.params).joints)
    assert set(res.timings) >= {"contours", "render", "outline", "match", "solve", "total"}
    assert len(STATUS_NAMES) == 6


def test_a_silhouette_result_gives_the_same_answer(scene: tuple) -> None:
    from torchcap.silhouette.stage import SilhouetteResult

    t, cam, truth, masks = scene
    packed = SilhouetteResult(np.packbits(masks, axis=-1), masks.shape[2], np.zeros(N),
                              np.zeros(N), np.zeros(N, np.int8), "torchcap")
    a = refine_pose(masks, t, cam, _batch(truth), RefineConfig(icp_iterations=1))
    b = refine_pose(packed, t, cam, _batch(truth), RefineConfig(icp_iterations=1))
    torch.testing.assert_close(a.params, b.params)
    c = refine_pose(list(masks), t, cam, _batch(truth), RefineConfig(icp_iterations=1))
    torch.testing.assert_close(a.params, c.params)


def test_frames_without_data_keep_the_batch_pose(scene: tuple) -> None:
    t, cam, truth, masks = scene
    batch = _batch(truth)
    masks = masks.copy()
    masks[3] = False  # empty silhouette
    valid = np.ones(N, bool)
    valid[5] = False  # no detection
    res = refine_pose(masks, t, cam, batch, valid=valid)
    assert res.status[3] == STATUS_NO_SILHOUETTE
    assert res.status[5] == STATUS_NO_DETECTION
    for f in (3, 5):
        torch.testing.assert_close(res.params[f], batch[f], rtol=0, atol=0)
        assert res.matches[f] == 0 and res.cost[f] == 0
    others = [f for f in range(N) if f not in (3, 5)]
    assert (res.status[others] == STATUS_REFINED).all()
    assert _joint_error(t, res.params[others], truth[others]) \
        < 0.8 * _joint_error(t, batch[others], truth[others])


def test_a_model_outside_the_image_keeps_the_batch_pose(scene: tuple) -> None:
    t, cam, truth, masks = scene
    away = _batch(truth)
    away[:, 0] += 60.0  # the template projects outside the image
    res = refine_pose(masks, t, cam, away)
    assert (res.status == STATUS_OUTSIDE).all()
    torch.testing.assert_close(res.params, away, rtol=0, atol=0)


def test_too_few_matches_keep_the_batch_pose(scene: tuple) -> None:
    t, cam, truth, masks = scene
    res = refine_pose(masks, t, cam, _batch(truth), RefineConfig(min_matches=100000))
    assert (res.status == STATUS_NAMES.index("few_matches")).all()
    torch.testing.assert_close(res.params, _batch(truth), rtol=0, atol=0)


def test_a_diverging_frame_is_set_back(scene: tuple) -> None:
    t, cam, truth, masks = scene
    res = refine_pose(masks, t, cam, _batch(truth), RefineConfig(max_shift_m=1e-4))
    assert (res.status == STATUS_DIVERGED).all()
    torch.testing.assert_close(res.params, _batch(truth), rtol=0, atol=0)
    assert np.isfinite(res.cost).all()


def test_a_depth_correction_is_no_divergence(scene: tuple) -> None:
    # the batch pose 0.4 m too far (10 %): refinement brings the body nearer, every joint by
    # more than max_shift_m, and keeps it; a depth change above max_depth_change is set back
    t, cam, truth, masks = scene
    far = truth.clone()
    far[:, 2] += 0.4
    cfg = RefineConfig(max_shift_m=0.05)
    res = refine_pose(masks, t, cam, far, cfg)
    assert (res.status == STATUS_REFINED).all()
    moved = (res.joints3d - t.skeleton.double()(far).joints).norm(dim=-1).mean(-1)
    assert float(moved.min()) > cfg.max_shift_m
    assert float((res.params[:, 2] - truth[:, 2]).abs().max()) < 0.35
    tight = refine_pose(masks, t, cam, far, dataclasses.replace(cfg, max_depth_change=0.01))
    assert (tight.status == STATUS_DIVERGED).all()
    torch.testing.assert_close(tight.params, far, rtol=0, atol=0)


def test_divergence_takes_the_depth_shift_out() -> None:
    from torchcap.refine.refine import divergence

    g = torch.Generator().manual_seed(0)
    batch = torch.randn(3, 16, 3, generator=g, dtype=torch.float64) * 0.3
    batch[..., 2] += 4.0
    moved = batch.clone()
    moved[..., 2] += torch.tensor([0.5, -0.2, 0.0], dtype=torch.float64)[:, None]
    shift, depth = divergence(moved, batch)
    torch.testing.assert_close(shift, torch.zeros(3, dtype=torch.float64))
    torch.testing.assert_close(depth, torch.tensor([0.5, 0.2, 0.0], dtype=torch.float64)
                               / batch[:, 0, 2])
    sideways = batch.clone()
    sideways[..., 0] += 0.1
    sideways[:, 5] += torch.tensor([0.0, 0.0, 0.3], dtype=torch.float64)  # one joint in depth
    shift, depth = divergence(sideways, batch)
    expected = (15 * 0.1 + (0.1 ** 2 + 0.3 ** 2) ** 0.5) / 16  # joint 5 moved in depth as well
    torch.testing.assert_close(shift, torch.full((3,), expected, dtype=torch.float64))
    assert bool((depth == 0).all())


def test_border_silhouette_does_not_pull_the_model(scene: tuple) -> None:
    t, _, truth, _ = scene
    # twice the module's resolution: at 200x150 (a person 63 px tall) the contours' normals
    # are too coarse for the normal gate, and the drift from the true pose alone (11-19 mm
    # over gates of 15-45 degrees) hides what the border does
    cam = Camera.from_fov(400, 300, 55.0)
    whole = _render(t, cam, truth)
    # from the true pose, exact silhouettes leave under a pixel of error (about 5 mm here)
    baseline = _joint_error(t, refine_pose(whole, t, cam, truth).params, truth)
    cut = truth.clone()
    cut[:, 0] -= 1.55  # the body is cut by the left image border
    masks = _render(t, cam, cut)
    assert masks[:, :, 0].any()  # the silhouettes touch the border
    res = refine_pose(masks, t, cam, cut)
    assert (res.status == STATUS_REFINED).all()
    assert _joint_error(t, res.params, cut) < baseline + 0.005


def test_huber_kernel_resists_an_unmodelled_blob(scene: tuple) -> None:
    t, cam, truth, masks = scene
    blob = masks.copy()
    r = ModelRenderer(t, cam, truth, normals=False)
    for i in range(N):  # a bag at the hip: silhouette the template does not have
        j = r.view(i).joints2d.numpy()
        x, y = int(j[0, 0]), int(j[0, 1])
        blob[i, y - 4 : y + 10, x + 8 : x + 22] = True
    # the kernel alone against the blob (the blob sits in the gap beside the arm, where
    # max_gap would drop the matches of the vertices facing it)
    # (and a gate as wide as the earlier default: the default 20 degrees rejects part of the
    # blob's matches by their normals already)
    both = {"inside_weight": 1.0, "stab_depth": 1.0, "max_gap": 0.0, "normal_angle_deg": 45.0}
    robust = refine_pose(blob, t, cam, truth, RefineConfig(huber_px=2.0, **both))
    plain = refine_pose(blob, t, cam, truth, RefineConfig(huber_px=1e6, **both))
    assert _joint_error(t, robust.params, truth) < _joint_error(t, plain.params, truth)
    # (inside_weight < 1 also drew these poses nearer the truth while the outline's vertices
    # sat inside the model's edge, edge_px 0; with their offsets it no longer does here, so
    # what it weighs is tested in test_energy.py)


def test_full_config_and_windows(scene: tuple) -> None:
    t, cam, truth, masks = scene
    cfg = Config()
    cfg = dataclasses.replace(cfg, pose=dataclasses.replace(cfg.pose, window=6, overlap=2,
                                                            dct_k=3))
    res = refine_pose(masks, t, cam, _batch(truth), cfg)  # windows of 6 frames, blended
    assert (res.status == STATUS_REFINED).all()
    assert _joint_error(t, res.params, truth) < 0.8 * _joint_error(t, _batch(truth), truth)


def test_bad_inputs(scene: tuple) -> None:
    t, cam, truth, masks = scene
    with pytest.raises(ShapeError, match="params must have shape"):
        refine_pose(masks, t, cam, truth[:, :30])
    bad = truth.clone()
    bad[2, 4] = float("nan")
    with pytest.raises(ShapeError, match="frame 2 is not finite"):
        refine_pose(masks, t, cam, bad)
    with pytest.raises(ShapeError, match="one silhouette per frame"):
        refine_pose(masks[:5], t, cam, truth)
    with pytest.raises(ShapeError, match="the camera is 200x150"):
        refine_pose(masks[:, :100], t, cam, truth)
    with pytest.raises(ShapeError, match="frames_masks must have shape"):
        refine_pose(masks[0], t, cam, truth)
    with pytest.raises(ShapeError, match="valid must have shape"):
        refine_pose(masks, t, cam, truth, valid=np.ones(3, bool))


def test_a_non_finite_solve_keeps_the_batch_pose(scene: tuple,
                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    import torchcap.refine.refine as module

    real = module.levenberg_marquardt

    def broken(*args: object, **kwargs: object) -> object:
        out = real(*args, **kwargs)
        x = out.x.clone()
        x[0, 40] = float("nan")  # frame 1 of the window
        return dataclasses.replace(out, x=x)

    monkeypatch.setattr(module, "levenberg_marquardt", broken)
    t, cam, truth, masks = scene
    batch = _batch(truth)
    res = refine_pose(masks, t, cam, batch, RefineConfig(icp_iterations=1))
    assert res.status[1] == STATUS_DIVERGED
    assert torch.isfinite(res.params).all() and np.isfinite(res.cost).all()
    torch.testing.assert_close(res.params[1], batch[1], rtol=0, atol=0)
    assert (res.status[[0, 2, 3]] == STATUS_REFINED).all()


class _Memory:
    """An in-memory Checkpoint."""

    def __init__(self) -> None:
        self.parts: dict[int, object] = {}

    def load(self, first: int, shape: tuple[int, int]) -> object:
        return self.parts.get(first)

    def save(self, first: int, result: object) -> None:
        self.parts[first] = result


def test_a_checkpointed_run_resumes_with_the_same_result(scene: tuple,
                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    from helpers import interrupt_refinement

    t, cam, truth, masks = scene
    cfg = Config()
    cfg = dataclasses.replace(cfg, pose=dataclasses.replace(cfg.pose, window=6, overlap=2,
                                                            dct_k=3))
    memory = _Memory()
    interrupt_refinement(monkeypatch, after=2)  # one window per group: three groups
    with pytest.raises(KeyboardInterrupt):
        refine_pose(masks, t, cam, _batch(truth), cfg, checkpoint=memory)
    assert sorted(memory.parts) == [0, 4]  # two groups finished before the interruption
    monkeypatch.undo()
    import torchcap.refine.refine as module

    monkeypatch.setattr(module, "GROUP_FRAMES", 6)
    resumed = refine_pose(masks, t, cam, _batch(truth), cfg, checkpoint=memory)
    assert sorted(memory.parts) == [0, 4, 8]
    whole = refine_pose(masks, t, cam, _batch(truth), cfg)
    torch.testing.assert_close(resumed.params, whole.params, rtol=0, atol=0)
    np.testing.assert_array_equal(resumed.status, whole.status)


def test_the_acceleration_term_smooths_a_jittery_batch(scene: tuple) -> None:
    """Batch poses jittered frame to frame: with ``w_accel`` the refined trajectory's
    acceleration is far smaller than without any temporal term, and nearer the truth."""
    t, cam, truth, masks = scene
    g = torch.Generator().manual_seed(0)
    batch = truth.clone()
    batch[:, 0] += 0.02 * torch.randn(N, generator=g, dtype=torch.float64)
    batch[:, 6 + 14] += 0.2 * torch.randn(N, generator=g, dtype=torch.float64)
    batch = t.skeleton.double().clamp(batch)
    sk = t.skeleton.double()

    def accel(p: torch.Tensor) -> float:
        j = sk(p).joints
        return float((j[2:] - 2 * j[1:-1] + j[:-2]).norm(dim=-1).mean())

    free = refine_pose(masks, t, cam, batch, RefineConfig(wd=0.0, w_accel=0.0))
    smooth = refine_pose(masks, t, cam, batch, RefineConfig(wd=0.0, w_accel=300.0))
    assert accel(smooth.params) < 0.5 * accel(free.params)
    assert accel(smooth.params) < 0.5 * accel(batch)
    assert _joint_error(t, smooth.params, truth) < _joint_error(t, free.params, truth)


def test_the_refinement_does_not_depend_on_the_video_resolution() -> None:
    """Silhouettes 7 mm wider than the template all round (as clothing makes them), the same
    scene at 1200x900 and 2400x1800 (288 and 576 px per metre): weighed in reference pixels
    the two refinements agree; in the video's pixels the finer one follows the silhouette
    much further from the truth."""
    import cv2

    from torchcap.config import SolverConfig

    t = Template.default()
    sk = t.skeleton.double()
    truth = torch.zeros(4, 33, dtype=torch.float64)
    truth[:, 2] = 4.0
    truth[:, 4] = 0.3 + 0.02 * torch.arange(4)
    truth = sk.clamp(truth)
    batch = _batch(truth)
    joints = {}
    for ref in (SolverConfig().reference_px_per_m, 0.0):
        for width, grow in ((1200, 2), (2400, 4)):  # 2 px at 288 px/m, 4 px at 576: 7 mm
            cam = Camera.from_fov(width, width * 3 // 4, 55.0)
            r = ModelRenderer(t, cam, truth, normals=False)
            disk = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * grow + 1, 2 * grow + 1))
            masks = np.stack([cv2.dilate(r.view(i).mask().astype(np.uint8), disk) > 0
                              for i in range(4)])
            cfg = dataclasses.replace(Config(), solver=SolverConfig(reference_px_per_m=ref))
            res = refine_pose(masks, t, cam, batch, cfg)
            assert (res.status == STATUS_REFINED).all()
            joints[ref > 0, width] = sk(res.params).joints
    ours = float((joints[True, 1200] - joints[True, 2400]).norm(dim=-1).mean())
    pixels = float((joints[False, 1200] - joints[False, 2400]).norm(dim=-1).mean())
    assert ours < 0.03 and pixels > 3 * ours
    true = sk(truth).joints
    assert float((joints[False, 2400] - true).norm(dim=-1).mean()) > 1.5 * float(
        (joints[True, 2400] - true).norm(dim=-1).mean())


def test_the_silhouette_corrects_a_torso_leaning_in_depth() -> None:
    """A batch torso leaning towards or away from the camera: the outline shows it."""
    from torchcap.refine.energy import TORSO_JOINTS

    t = Template.default()
    cam = Camera.from_fov(320, 240, 40.0)
    truth = torch.zeros(8, 33, dtype=torch.float64)
    truth[:, 2] = 4.0
    truth[:, 4] = 0.2
    sk = t.skeleton.double()
    truth = sk.clamp(truth)
    masks = _render(t, cam, truth)

    def lean(p: torch.Tensor) -> float:  # the torso joints' depth about the root, against truth
        j, g = sk(p).joints, sk(truth).joints
        d = (j[..., 2] - j[..., :1, 2]) - (g[..., 2] - g[..., :1, 2])
        return float(d[:, list(TORSO_JOINTS)].abs().mean())

    for flex in (0.25, -0.2):  # spine_flex: bent forward, then back
        batch = truth.clone()
        batch[:, 6] += flex
        loose = refine_pose(masks, t, cam, batch)  # stab_torso_depth 0.1, the default
        held = refine_pose(masks, t, cam, batch, RefineConfig(stab_torso_depth=1.0))
        assert (loose.status == STATUS_REFINED).all()
        assert lean(batch) > 0.03
        # the outline takes away more than half of the lean (scratch: 27 % of it is left
        # bent forward, 41 % bent back), the paper's E_stab keeps it (92 % and 95 %)
        assert lean(loose.params) < 0.5 * lean(batch)
        assert lean(held.params) > 0.7 * lean(batch)


def test_a_silhouette_that_fills_the_gaps_beside_the_arms_does_not_pull_the_model() -> None:
    """Segmentation closes the narrow gaps between the arms and the torso: max_gap ignores them."""
    import cv2

    t = Template.default()
    cam = Camera.from_fov(320, 240, 40.0)
    truth = torch.zeros(8, 33, dtype=torch.float64)
    truth[:, 2] = 4.0
    truth[:, 4] = torch.linspace(-0.1, 0.1, 8, dtype=torch.float64)
    truth[:, 13] = truth[:, 18] = np.radians(-78.0)  # both arms nearly down by the sides
    sk = t.skeleton.double()
    truth = sk.clamp(truth)
    exact = _render(t, cam, truth)
    disk = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (7, 7))
    closed = np.stack([cv2.morphologyEx(m.astype(np.uint8), cv2.MORPH_CLOSE, disk).astype(bool)
                       for m in exact])
    assert (closed & ~exact).sum() > 200 * len(truth)  # the gaps beside the arms are filled
    batch = truth.clone()
    batch[:, 6] += 0.2
    batch[:, 13] += 0.1
    batch[:, 18] -= 0.1

    def error(p: torch.Tensor) -> float:
        return float((sk(p).joints - sk(truth).joints).norm(dim=-1).mean())

    # the rule alone, under a normal gate as wide as the earlier default (45 degrees): the
    # default gate (20) rejects part of those matches by their normals already
    wide = 45.0
    ours = refine_pose(closed, t, cam, batch, RefineConfig(normal_angle_deg=wide))  # max_gap 0.03
    every = refine_pose(closed, t, cam, batch, RefineConfig(max_gap=0.0, normal_angle_deg=wide))
    assert (ours.status == STATUS_REFINED).all() and (every.status == STATUS_REFINED).all()
    assert error(ours.params) < 0.85 * error(every.params)  # scratch: 31.9 against 41.4 mm
    # the default gate with the rule does better still (scratch: 18.4 mm)
    assert error(refine_pose(closed, t, cam, batch).params) < 0.85 * error(ours.params)
    # on silhouettes that keep the gaps the rule costs nothing
    assert error(refine_pose(exact, t, cam, batch).params) < 0.6 * error(batch)


def test_the_outline_restores_a_legs_reach_in_depth() -> None:
    """A walking leg's depth swing halved (as the batch stage does): the outline gives it back."""
    from torchcap.refine.energy import LEG_JOINTS

    t = Template.default()
    cam = Camera.from_fov(320, 240, 40.0)
    sk = t.skeleton.double()
    truth = torch.zeros(8, 33, dtype=torch.float64)
    truth[:, 2] = 4.0
    phase = torch.linspace(0.0, 1.5, 8, dtype=torch.float64)
    truth[:, 23] = 0.5 * torch.sin(phase) + 0.1  # left_hip_flex: the legs swing in depth
    truth[:, 28] = -0.4 * torch.sin(phase) - 0.1  # right_hip_flex
    truth[:, 26], truth[:, 31] = 0.4, 0.2  # the knees bent
    truth = sk.clamp(truth)
    masks = _render(t, cam, truth)
    batch = truth.clone()
    batch[:, [23, 28]] *= 0.5

    def reach(p: torch.Tensor) -> float:  # the knees' and ankles' depth about the root, off
        j, g = sk(p).joints, sk(truth).joints
        d = (j[..., 2] - j[..., :1, 2]) - (g[..., 2] - g[..., :1, 2])
        return float(d[:, list(LEG_JOINTS)].abs().mean())

    loose = refine_pose(masks, t, cam, batch, RefineConfig(stab_leg_depth=0.1))
    held = refine_pose(masks, t, cam, batch)  # stab_leg_depth 1, the default (the paper's)
    assert (loose.status == STATUS_REFINED).all()
    assert reach(batch) > 0.1
    # scratch: 11.2 cm off in the batch pose, 5.8 held loosely, 9.9 held as the paper's
    assert reach(loose.params) < 0.6 * reach(batch)
    assert reach(loose.params) < 0.7 * reach(held.params)


def test_stab_leg_depth_is_a_factor_on_the_limbs_weight(scene: tuple,
                                                          monkeypatch: pytest.MonkeyPatch) -> None:
    """``stab_relative_depth`` reaches the knees and ankles too, times ``stab_leg_depth``."""
    import torchcap.refine.refine as module

    t, cam, truth, masks = scene
    seen: list[dict] = []
    real = module.stab_residual

    def spy(*args: object, **kwargs: object) -> object:
        seen.append(kwargs)
        return real(*args, **kwargs)

    monkeypatch.setattr(module, "stab_residual", spy)
    refine_pose(masks[:4], t, cam, truth[:4],
                RefineConfig(stab_relative_depth=4.0, stab_leg_depth=0.25, icp_iterations=1))
    assert seen and all(k["relative_depth"] == 4.0 and k["leg_depth"] == 1.0 for k in seen)
