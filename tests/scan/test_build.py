"""``torchcap template build`` end to end on small synthetic orbits, and its bad inputs."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from helpers import require_default_models, skip_unless

from torchcap.cli.main import main
from torchcap.io.axes import from_body
from torchcap.rig.joints import JOINT_INDEX as J
from torchcap.rig.template import Template
from torchcap.scan.limb_depth import MAX_ASPECT

pytestmark = [pytest.mark.e2e, pytest.mark.slow]

SIZE = "640x360"
FRAMES = 40
PICK = 24


def _need_tools() -> None:
    require_default_models()
    skip_unless(importlib.util.find_spec("pycolmap") is not None
                and importlib.util.find_spec("skimage") is not None,
                "pycolmap and scikit-image are not installed (pip install 'torchcap[template]')")


def _orbit(folder: Path, pose: str = "tpose") -> Path:
    assert main(["synth", "--orbit", "--out", str(folder), "--size", SIZE, "--frames",
                 str(FRAMES), "--orbit-pose", pose, "--quiet"]) == 0
    return folder


def _frames(video: Path) -> list[np.ndarray]:
    cap = cv2.VideoCapture(str(video))
    out = []
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        out.append(frame)
    cap.release()
    return out


def _write_video(path: Path, frames: list[np.ndarray]) -> Path:
    h, w = frames[0].shape[:2]
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"mp4v"), 30.0, (w, h))
    for f in frames:
        vw.write(f)
    vw.release()
    return path


@pytest.fixture(scope="module")
def orbit(tmp_path_factory: pytest.TempPathFactory) -> Path:
    _need_tools()
    return _orbit(tmp_path_factory.mktemp("orbit") / "clip")


@pytest.fixture(scope="module")
def built(orbit: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    out = tmp_path_factory.mktemp("built") / "tpl"
    gt = np.load(orbit / "orbit_gt.npz")
    import contextlib
    import io

    text = io.StringIO()
    with contextlib.redirect_stdout(text):
        assert main(["template", "build", "--video", str(orbit / "video.mp4"), "--out", str(out),
                     "--frames", str(PICK), "--height", f"{float(gt['height_m']):.4f}",
                     "--quiet"]) == 0
    return out, text.getvalue()


def test_build_writes_a_rigged_template_close_to_the_actor(orbit: Path,
                                                          built: tuple[Path, str]) -> None:
    from scipy.spatial import cKDTree

    out, printed = built
    assert "template.glb" in printed and f"{PICK} of {PICK} frames registered" in printed
    info = json.loads((out / "build.json").read_text())
    q = info["quality"]
    assert q["frames_registered"] == PICK and q["reprojection_px"] < 1.0
    assert q["moved_frames"] == [] and info["warnings"] == []
    assert set(info["timings"]) >= {"frames", "detect", "sfm", "silhouettes", "joints", "hull",
                                    "mesh", "colour", "rig", "total"}
    assert (out / "contact_sheet.png").is_file()
    template = Template.load(out / "template.glb")
    assert abs(template.num_vertices - Template.default().num_vertices) < 1500
    assert template.vertex_colors is not None
    gt = np.load(orbit / "orbit_gt.npz")
    v = from_body(template.vertices.detach().double().numpy(), "y_up")
    j = from_body(template.bind_joints.detach().double().numpy(), "y_up")
    assert v[:, 1].max() - v[:, 1].min() == pytest.approx(float(gt["height_m"]), abs=2e-3)
    # the template stands like the actor (no rotation fitted here): the shape is compared
    # after the translation that fits it best (point-to-point ICP on the shift alone), the
    # joints with the pelvis on the pelvis
    gv, gj = gt["vertices"].astype(np.float64), gt["joints3d"].astype(np.float64)
    tree = cKDTree(gv)
    shift = gv.mean(0) - v.mean(0)
    for _ in range(30):
        _, idx = tree.query(v + shift)
        shift = (gv[idx] - v).mean(0)
    d_b, _ = tree.query(v + shift)
    d_g, _ = cKDTree(v + shift).query(gv)
    # mm, at 640x360 from 24 views. The hull loses part of the thin forearms and hands at this
    # size (the arm span built is 84-89 % of the actor's over runs: pycolmap's threads make the
    # cameras differ slightly run to run), which dominates this figure; the 1080p benchmark
    # (tools/bench_template.py) holds the shape target
    assert 500 * (d_b.mean() + d_g.mean()) < 40.0
    assert np.ptp(v[:, 0]) > 0.8 * np.ptp(gv[:, 0])  # the arms are there
    # the T-posed arms' depth, which no view of the orbit carves, is a limb's, not the
    # torso's (torchcap.scan.limb_depth): mid upper arm, depth over height
    assert info["options"]["limb_aspect"] == MAX_ASPECT
    for side in ("left", "right"):
        a, b = j[J[f"{side}_shoulder"]], j[J[f"{side}_elbow"]]
        mid = 0.5 * (a + b)
        cut = v[(np.abs(v[:, 0] - mid[0]) < 0.01) & (np.abs(v[:, 1] - mid[1]) < 0.1)]
        assert np.ptp(cut[:, 2]) < 1.3 * np.ptp(cut[:, 1]), (side, np.ptp(cut, axis=0))
    j = j - j[0] + gj[0]
    assert 1000 * np.linalg.norm(j - gj, axis=1).mean() < 60.0
    # the template drives: posing it works and stays finite
    import torch

    posed = template.pose(torch.zeros(1, 33, dtype=template.vertices.dtype))
    assert bool(torch.isfinite(posed).all())


def test_an_actor_who_moves_is_reported(orbit: Path, tmp_path: Path) -> None:
    _need_tools()
    other = _orbit(tmp_path / "apose", "apose")  # same seed: the same camera path
    frames = _frames(orbit / "video.mp4")
    moved = _frames(other / "video.mp4")
    spliced = [moved[i] if 17 <= i < 21 else f for i, f in enumerate(frames)]
    video = _write_video(tmp_path / "moving.mp4", spliced)
    out = tmp_path / "tpl"
    assert main(["template", "build", "--video", str(video), "--out", str(out), "--frames",
                 str(PICK), "--quiet"]) == 0
    info = json.loads((out / "build.json").read_text())
    flagged = info["quality"]["moved_frames"]
    assert flagged and all(17 <= f < 21 for f in flagged), flagged
    assert "moved in frames" in info["warnings"][0]
    assert info["quality"]["scale_from"] == "bones"


def test_the_same_frames_give_the_same_cameras(orbit: Path, tmp_path: Path) -> None:
    # COLMAP's matching draws its RANSAC samples per thread: run on several, the cameras
    # (and whether a borderline orbit registers) varied from run to run
    _need_tools()
    from torchcap.scan.sfm import reconstruct

    frames = _frames(orbit / "video.mp4")
    chosen = {i: frames[i] for i in range(0, len(frames), 2)}
    a = reconstruct(chosen, tmp_path / "a")
    b = reconstruct(chosen, tmp_path / "b")
    assert a.frames == b.frames and len(a.frames) == len(chosen)
    np.testing.assert_allclose(a.R, b.R, rtol=0, atol=1e-6)
    np.testing.assert_allclose(a.t, b.t, rtol=0, atol=1e-6)
    np.testing.assert_allclose(a.K, b.K, rtol=0, atol=1e-6)
    assert abs(a.reprojection_px - b.reprojection_px) < 1e-6


def _one_line_error(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert err and err[-1].startswith("torchcap: error: "), err
    return err[-1]


def test_a_camera_that_does_not_move_is_refused(orbit: Path, tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    still = _write_video(tmp_path / "still.mp4", [_frames(orbit / "video.mp4")[0]] * 30)
    assert main(["template", "build", "--video", str(still), "--out", str(tmp_path / "o"),
                 "--frames", "12", "--quiet"]) == 2
    assert "circle around the still actor" in _one_line_error(capsys)


def test_a_video_with_nobody_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                        ) -> None:
    _need_tools()
    rng = np.random.default_rng(0)
    base = cv2.resize(rng.uniform(0, 255, (45, 80, 3)).astype(np.uint8), (640, 360))
    frames = [np.roll(base, 8 * i, axis=1) for i in range(20)]
    video = _write_video(tmp_path / "empty.mp4", frames)
    assert main(["template", "build", "--video", str(video), "--out", str(tmp_path / "o"),
                 "--frames", "10", "--quiet"]) == 2
    assert "nobody was found" in _one_line_error(capsys)


@pytest.mark.parametrize("extra, match", [
    (["--frames", "5"], "--frames must be at least 8"),
    (["--height", "3.5"], "--height must be the actor's height"),
    (["--height", "tall"], "--height must be metres"),
])
def test_bad_options(orbit: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str],
                     extra: list[str], match: str) -> None:
    assert main(["template", "build", "--video", str(orbit / "video.mp4"), "--out",
                 str(tmp_path / "o"), *extra]) == 2
    assert match in _one_line_error(capsys)


def test_too_short_a_clip_is_refused(orbit: Path, tmp_path: Path,
                                     capsys: pytest.CaptureFixture[str]) -> None:
    short = _write_video(tmp_path / "short.mp4", _frames(orbit / "video.mp4")[:6])
    assert main(["template", "build", "--video", str(short), "--out", str(tmp_path / "o"),
                 "--quiet"]) == 2
    assert "at least 8" in _one_line_error(capsys)


def _arm_joints() -> np.ndarray:
    j = np.zeros((16, 3))
    j[J["left_elbow"]], j[J["left_wrist"]] = [0.4, 1.4, 0.0], [0.65, 1.4, 0.0]
    j[J["right_elbow"]], j[J["right_wrist"]] = [-0.4, 1.4, 0.0], [-0.65, 1.4, 0.0]
    return j


def test_the_hand_region_lies_past_each_wrist_along_its_forearm() -> None:
    from torchcap.scan.build import HAND_RADIUS, HAND_REACH, hand_region

    j = _arm_joints()
    forearm = 0.25
    pts = np.array([
        [0.75, 1.4, 0.0],  # the left hand
        [-0.75, 1.38, 0.02],  # the right hand
        [0.65 + 0.95 * HAND_REACH * forearm, 1.4, 0.0],  # at the reach, inside
        [0.65 + 1.05 * HAND_REACH * forearm, 1.4, 0.0],  # past it
        [0.7, 1.4 + 1.05 * HAND_RADIUS * forearm, 0.0],  # too far from the axis
        [0.5, 1.4, 0.0],  # the forearm's middle
        [0.0, 1.0, 0.0],  # the torso
    ])
    np.testing.assert_array_equal(hand_region(pts, j),
                                  [True, True, True, False, False, False, False])
    # a forearm of no length (joints missing as the same point) gives no region
    j[J["left_wrist"]] = j[J["left_elbow"]]
    assert not hand_region(pts[:1], j).any()


def test_with_hands_adds_the_loose_hulls_voxels_about_the_hands_only() -> None:
    from torchcap.scan.build import with_hands
    from torchcap.scan.hull import Hull

    def hull(occ: np.ndarray) -> Hull:
        return Hull(occupancy=occ, origin=np.array([-1.0, 0.0, -0.5]), voxel_size=0.05,
                    views_seen=np.ones(3), disagreement=np.zeros(3), tolerance=1,
                    consensus_tolerance=2)

    tight = np.zeros((41, 40, 21), dtype=bool)
    loose = tight.copy()
    hand = (np.array([0.75, 1.4, 0.0]) - [-1.0, 0.0, -0.5]) / 0.05
    torso = (np.array([0.0, 1.0, 0.0]) - [-1.0, 0.0, -0.5]) / 0.05
    for p in (hand, torso):
        loose[tuple(np.round(p).astype(int))] = True
    out = with_hands(hull(tight), hull(loose), _arm_joints())
    assert out.occupancy[tuple(np.round(hand).astype(int))]
    assert not out.occupancy[tuple(np.round(torso).astype(int))]
    assert out.occupancy.sum() == 1 and out.tolerance == 1 and not tight.any()
