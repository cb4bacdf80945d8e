"""``synthesize_orbit`` / ``torchcap synth --orbit``: the ground truth agrees with itself and the
video, the camera goes once around the actor, the poses, determinism, another template, bad
input."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
from helpers import read_video_frames

from torchcap.camera.camera import Camera
from torchcap.cli.main import main
from torchcap.errors import ConfigError
from torchcap.geometry.rotations import axis_angle_to_matrix
from torchcap.io.masks import unpack_masks
from torchcap.render.rasterize import rasterize
from torchcap.rig.joints import JOINT_INDEX, JOINT_NAMES, PARAM_NAMES
from torchcap.rig.template import Template
from torchcap.synth.orbit import (
    APOSE_ARM_DEG,
    OrbitOptions,
    make_room,
    orbit_cameras,
    orbit_pose_params,
    synthesize_orbit,
)

W, H, N = 160, 96, 12
TPOSE = OrbitOptions(frames=N, size=(W, H), seed=3)
APOSE = OrbitOptions(frames=N, size=(W, H), seed=5, pose="apose", radius_m=3.0)
KEYS = {"vertices", "faces", "joints3d", "params", "K", "R", "t", "image_size", "fps", "masks",
        "masks_shape", "pose", "height_m", "radius_m", "seed", "joint_names", "param_names",
        "room_box"}


@pytest.fixture(scope="module")
def template() -> Template:
    return Template.default()


@pytest.fixture(scope="module")
def tpose(tmp_path_factory: pytest.TempPathFactory, template: Template) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("orbit") / "tpose"
    return out, synthesize_orbit(out, template, TPOSE)


@pytest.fixture(scope="module")
def apose(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    """Another template (1.6 m tall), the A-pose, another seed and radius."""
    out = tmp_path_factory.mktemp("orbit") / "apose"
    return out, synthesize_orbit(out, Template.default(1.6), APOSE)


def _load(out: Path) -> dict[str, np.ndarray]:
    with np.load(out / "orbit_gt.npz") as gt:
        return {k: gt[k] for k in gt.files}


def _camera_frame(gt: dict[str, np.ndarray], f: int) -> np.ndarray:
    return gt["vertices"].astype(np.float64) @ gt["R"][f].T + gt["t"][f]


def _camera(gt: dict[str, np.ndarray]) -> Camera:
    k = gt["K"]
    w, h = (int(v) for v in gt["image_size"])
    return Camera(float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2]), w, h)


@pytest.fixture(params=["tpose", "apose"])
def run(request: pytest.FixtureRequest) -> tuple[Path, dict]:
    return request.getfixturevalue(request.param)


def test_outputs_and_their_agreement(tpose: tuple[Path, dict]) -> None:
    out, summary = tpose
    assert sorted(p.name for p in out.iterdir()) == ["camera.json", "orbit_gt.npz",
                                                     "template.npz", "video.mp4"]
    assert summary["num_frames"] == N and summary["size"] == (W, H)
    assert summary["pose"] == "tpose" and summary["timings"]["render_per_frame"] > 0
    gt = _load(out)
    assert set(gt) == KEYS
    frames = read_video_frames(out / "video.mp4")
    assert len(frames) == N and frames[0].shape == (H, W, 3)  # the stored image size
    assert tuple(gt["image_size"]) == (W, H) and float(gt["fps"]) == 30.0
    template = Template.load(out / "template.npz")
    v = template.num_vertices
    assert gt["vertices"].shape == (v, 3) and gt["vertices"].dtype == np.float32
    assert gt["faces"].shape == (template.faces.shape[0], 3)
    assert gt["joints3d"].shape == (16, 3) and gt["params"].shape == (33,)
    assert gt["R"].shape == (N, 3, 3) and gt["t"].shape == (N, 3)
    assert gt["radius_m"].shape == (N,) and gt["masks_shape"].tolist() == [N, H, W]
    assert str(gt["pose"]) == "tpose" and int(gt["seed"]) == 3
    assert tuple(gt["joint_names"]) == JOINT_NAMES and tuple(gt["param_names"]) == PARAM_NAMES
    np.testing.assert_allclose(gt["K"], Camera.from_file(out / "camera.json").K.numpy(),
                               atol=1e-6)
    np.testing.assert_allclose(gt["K"], Camera.from_fov(W, H, 72.0).K.numpy(), atol=1e-4)
    # params in the world frame: the template posed by them is the mesh, FK the joints
    params = torch.from_numpy(gt["params"])
    np.testing.assert_allclose(template.pose(params.float()).numpy(), gt["vertices"], atol=1e-5)
    np.testing.assert_allclose(template.skeleton(params).joints.numpy(), gt["joints3d"],
                               atol=1e-5)
    # the room holds the camera and the actor
    lo, hi = gt["room_box"]
    centres = -np.einsum("nji,nj->ni", gt["R"], gt["t"])
    for pts in (centres, gt["vertices"]):
        assert bool((pts >= lo - 1e-6).all() and (pts < hi).all())
    assert float(gt["height_m"]) == pytest.approx(float(gt["vertices"][:, 1].max()), abs=1e-6)


def test_masks_are_the_mesh_and_hold_the_joints(run: tuple[Path, dict]) -> None:
    out, _ = run
    gt = _load(out)
    masks = unpack_masks(gt)
    camera = _camera(gt)
    faces = torch.from_numpy(gt["faces"].astype(np.int64))
    k = gt["K"]
    for f in range(N):
        frags = rasterize(torch.from_numpy(_camera_frame(gt, f)), faces, camera)
        mine = frags.mask.numpy()
        iou = (mine & masks[f]).sum() / (mine | masks[f]).sum()
        assert iou > 0.99, (f, iou)
        p = gt["joints3d"] @ gt["R"][f].T + gt["t"][f]
        u = np.rint(k[0, 0] * p[:, 0] / p[:, 2] + k[0, 2]).astype(int)
        v = np.rint(k[1, 1] * p[:, 1] / p[:, 2] + k[1, 2]).astype(int)
        ok = (u >= 0) & (u < W) & (v >= 0) & (v < H)
        assert ok.all()
        inside = masks[f][v, u]
        assert inside.sum() >= 14, (f, [JOINT_NAMES[j] for j in np.flatnonzero(~inside)])


def test_the_camera_goes_once_around_the_actor(run: tuple[Path, dict]) -> None:
    out, summary = run
    gt = _load(out)
    rot, t = gt["R"], gt["t"]
    np.testing.assert_allclose(rot @ rot.transpose(0, 2, 1), np.broadcast_to(np.eye(3), rot.shape),
                               atol=1e-9)
    np.testing.assert_allclose(np.linalg.det(rot), 1.0, atol=1e-9)
    centres = -np.einsum("nji,nj->ni", rot, t)
    angles = np.arctan2(centres[:, 0], centres[:, 2])
    steps = np.angle(np.exp(1j * np.diff(np.r_[angles, angles[0]])))  # the loop closes
    assert bool((steps > 0).all() or (steps < 0).all())  # monotonic
    assert abs(steps.sum()) == pytest.approx(2.0 * math.pi, abs=1e-6)  # once around
    mean_step = 2.0 * math.pi / N
    assert bool((np.abs(steps) > 0.4 * mean_step).all() and (np.abs(steps) < 1.6 * mean_step).all())
    assert np.abs(steps).std() > 0.02 * mean_step  # the speed varies
    radius = np.hypot(centres[:, 0], centres[:, 2])
    np.testing.assert_allclose(gt["radius_m"], radius, atol=1e-9)
    assert np.abs(radius - summary["radius_m"]).max() < 0.05
    assert bool(((centres[:, 1] > 1.15) & (centres[:, 1] < 1.75)).all())
    # looking at the actor: its centre projects near the image centre, the whole actor in view
    verts = gt["vertices"].astype(np.float64)
    centre = 0.5 * (verts.min(0) + verts.max(0))
    k = gt["K"]
    for f in range(N):
        p = rot[f] @ centre + t[f]
        assert p[2] > 2.0
        u, v = k[0, 0] * p[0] / p[2] + k[0, 2], k[1, 1] * p[1] / p[2] + k[1, 2]
        assert abs(u - (W - 1) / 2) < 0.1 * W and abs(v - (H - 1) / 2) < 0.1 * H
        q = _camera_frame(gt, f)
        uu, vv = k[0, 0] * q[:, 0] / q[:, 2] + k[0, 2], k[1, 1] * q[:, 1] / q[:, 2] + k[1, 2]
        assert uu.min() > -0.5 and uu.max() < W - 0.5 and vv.min() > -0.5 and vv.max() < H - 0.5
        # upright: the world's up is up in the image (camera y down), the roll small
        up = rot[f] @ np.array([0.0, 1.0, 0.0])
        assert up[1] < -0.9 and abs(math.degrees(math.atan2(up[0], -up[1]))) < 3.0


def test_the_wobble_is_small_and_smooth() -> None:
    actor = np.array([[0.0, 0.0, 0.0], [0.0, 1.75, 0.0], [0.8, 1.4, 0.0], [-0.8, 1.4, 0.0]])
    cams = orbit_cameras(300, 30.0, 2.5, seed=4, points=actor)
    heights = cams.centres[:, 1]
    assert 1.15 < heights.min() and heights.max() < 1.75 and np.ptp(heights) < 0.07
    assert np.ptp(cams.radius) < 0.09 and np.ptp(cams.radius) > 0.005
    assert np.abs(np.diff(cams.radius, 2)).max() < 1e-3  # smooth: tiny second differences
    forward = cams.rotation[:, 2]
    turn = np.degrees(np.arccos(np.clip((forward[1:] * forward[:-1]).sum(-1), -1.0, 1.0)))
    assert turn.max() < 3.0  # no jumps of the aim from frame to frame


@pytest.mark.parametrize("pose", ["tpose", "apose"])
def test_poses_arms_and_limits(template: Template, pose: str) -> None:
    params = orbit_pose_params(template, pose)
    sk = template.skeleton
    assert bool((params >= sk.lower.double() - 1e-12).all() and
                (params <= sk.upper.double() + 1e-12).all())
    joints = sk(params.to(sk.rest_joints.dtype)).joints.double()
    verts = template.pose(params.float()).double()
    assert float(verts[:, 1].min()) == pytest.approx(0.0, abs=1e-5)  # on the floor
    assert float(joints[0, 0]) == pytest.approx(0.0, abs=1e-9)  # the pelvis above the origin
    assert float(joints[0, 2]) == pytest.approx(0.0, abs=1e-9)
    assert float(joints[JOINT_INDEX["head"], 1]) > float(joints[0, 1]) > 0.5  # y up
    assert float(joints[JOINT_INDEX["left_shoulder"], 0]) > 0.1  # the actor's left at +x
    front = axis_angle_to_matrix(params[3:6]) @ torch.tensor([0.0, 0.0, -1.0],
                                                             dtype=torch.float64)
    np.testing.assert_allclose(front.numpy(), [0.0, 0.0, 1.0], atol=1e-9)  # facing +z
    want = 0.0 if pose == "tpose" else -APOSE_ARM_DEG
    for side in ("left", "right"):
        arm = joints[JOINT_INDEX[f"{side}_wrist"]] - joints[JOINT_INDEX[f"{side}_shoulder"]]
        elevation = math.degrees(math.asin(float(arm[1] / arm.norm())))
        assert elevation == pytest.approx(want, abs=2.0)
        assert abs(float(arm[2])) < 0.02  # in the frontal plane


def test_other_template(apose: tuple[Path, dict]) -> None:
    out, summary = apose
    gt = _load(out)
    assert summary["height_m"] == pytest.approx(1.6, abs=0.03)
    assert float(gt["height_m"]) == pytest.approx(summary["height_m"])
    assert str(gt["pose"]) == "apose" and Template.load(out / "template.npz").num_vertices == len(
        gt["vertices"])
    assert np.abs(gt["radius_m"] - 3.0).max() < 0.05


def test_same_seed_same_output(tmp_path: Path, tpose: tuple[Path, dict],
                               template: Template) -> None:
    out, _ = tpose
    synthesize_orbit(tmp_path / "again", template, TPOSE)
    a, b = _load(out), _load(tmp_path / "again")
    for key in KEYS:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    fa, fb = read_video_frames(out / "video.mp4"), read_video_frames(tmp_path / "again" /
                                                                    "video.mp4")
    assert all(np.array_equal(x, y) for x, y in zip(fa, fb, strict=True))


def test_different_seed_different_path() -> None:
    actor = np.array([[0.0, 0.0, 0.0], [0.0, 1.75, 0.0]])
    a = orbit_cameras(N, 30.0, 2.5, seed=0, points=actor)
    b = orbit_cameras(N, 30.0, 2.5, seed=1, points=actor)
    assert np.abs(a.centres - b.centres).max() > 0.1
    assert np.abs(a.rotation - b.rotation).max() > 0.05
    same = orbit_cameras(N, 30.0, 2.5, seed=0, points=actor)
    np.testing.assert_array_equal(a.rotation, same.rotation)


def test_room_is_the_same_at_any_texel_size() -> None:
    coarse, fine = make_room(2.5, seed=1, texel_m=0.04), make_room(2.5, seed=1, texel_m=0.02)
    small = cv2_area(fine.atlas, coarse.atlas.shape)
    assert np.abs(small - coarse.atlas).mean() < 0.06
    assert np.abs(make_room(2.5, seed=2, texel_m=0.04).atlas - coarse.atlas).mean() > 0.06


def cv2_area(image: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    import cv2

    return np.asarray(cv2.resize(image, (shape[1], shape[0]), interpolation=cv2.INTER_AREA))


# ------------------------------------------------------------------------------ the CLI

def _error(capsys: pytest.CaptureFixture[str], argv: list[str]) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("torchcap: error: ") and "\n" not in err
    return err


def test_cli_orbit_runs(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "o"
    assert main(["synth", "--orbit", "--out", str(out), "--size", "64x48", "--frames", "8",
                 "--orbit-pose", "apose", "--seed", "2", "--radius", "2.8", "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "orbit of 8 frames 64x48 at 30 fps, apose actor 1.76 m tall, radius 2.8 m" in printed
    assert "ms per frame" in printed and "\n" not in printed.strip()
    with np.load(out / "orbit_gt.npz") as gt:
        assert gt["R"].shape == (8, 3, 3) and tuple(gt["image_size"]) == (64, 48)
        assert str(gt["pose"]) == "apose" and int(gt["seed"]) == 2


def test_cli_bad_orbit_input(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = str(tmp_path / "o")
    base = ["synth", "--orbit", "--out", out]
    err = _error(capsys, [*base, "--bvh", "walk.bvh"])
    assert "--orbit cannot be combined with --bvh" in err
    err = _error(capsys, [*base, "--cloth", "none", "--yaw", "10"])
    assert "--orbit cannot be combined with --cloth, --yaw" in err
    for flag in (["--motion", "walk"], ["--bystanders", "1"], ["--root-rotation", "0,0,180"],
                 ["--pitch", "5"]):
        assert f"--orbit cannot be combined with {flag[0]}" in _error(capsys, [*base, *flag])
    assert "--orbit-pose 'star' is unknown; choose one of tpose, apose" in _error(
        capsys, [*base, "--orbit-pose", "star"])
    for radius in ("0", "-1", "nan"):
        assert f"--radius {radius} is out of range" in _error(capsys, [*base,
                                                                        f"--radius={radius}"])
    assert "--frames 7 is out of range for an orbit; use 8..10000" in _error(
        capsys, [*base, "--frames", "7"])
    assert "width and height must be even" in _error(capsys, [*base, "--size", "161x96"])
    assert "the actor leaves the image in frame" in _error(
        capsys, [*base, "--radius", "1.0", "--size", "64x48"])
    assert "--radius only applies with --orbit" in _error(
        capsys, ["synth", "--out", out, "--radius", "3"])
    assert "--orbit-pose only applies with --orbit" in _error(
        capsys, ["synth", "--out", out, "--orbit-pose", "apose"])
    assert not Path(out).exists()


def test_options_check(template: Template) -> None:
    with pytest.raises(ConfigError, match="--fov 5 is out of range"):
        OrbitOptions(fov_deg=5.0).check()
    with pytest.raises(ConfigError, match="--orbit-pose 'x' is unknown"):
        orbit_pose_params(template, "x")
    OrbitOptions().check()  # the defaults pass
