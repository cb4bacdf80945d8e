"""The BVH reader (parse_bvh, read_bvh, bvh_points, rest_points) and write_bvh."""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
from helpers import require_shared
from scipy.spatial.transform import Rotation

from torchcap.errors import ConfigError, InputFileError, ShapeError
from torchcap.io.bvh import (
    FOOT_END_RATIOS,
    HAND_END_RATIO,
    HEAD_END_RATIO,
    Y_UP,
    bvh_points,
    parse_bvh,
    read_bvh,
    rest_points,
    write_bvh,
)
from torchcap.rig import joints as J
from torchcap.rig.skeleton import Skeleton

# Three joints with different channel orders (root ZYX, Arm ZXY, Hand XYZ plus
# position channels on a non-root joint) and an End Site.
TINY = """HIERARCHY
ROOT Hips
{
  OFFSET 0.5 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation
  JOINT Arm
  {
    OFFSET 1 2 3
    CHANNELS 3 Zrotation Xrotation Yrotation
    JOINT Hand
    {
      OFFSET 0 -1 0.5
      CHANNELS 6 Xrotation Yrotation Zrotation Xposition Yposition Zposition
      End Site
      {
        OFFSET 0.25 0 0
      }
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.04
{frames}
"""


def _tiny(values: np.ndarray) -> str:
    return TINY.replace("{frames}", "\n".join(" ".join(f"{v:.9f}" for v in row)
                                              for row in values))


def test_parse_channel_orders_match_scipy() -> None:
    rng = np.random.default_rng(0)
    values = rng.uniform(-170, 170, size=(2, 15))
    values[:, [0, 1, 2, 12, 13, 14]] = rng.uniform(-2, 2, size=(2, 6))  # positions
    clip = parse_bvh(_tiny(values), source="tiny.bvh")
    assert clip.names == ("Hips", "Arm", "Hand", "Hand_end")
    assert clip.parents == (-1, 0, 1, 2)
    assert clip.channels[1] == ("Zrotation", "Xrotation", "Yrotation")
    assert clip.channels[3] == ()
    assert clip.num_frames == 2 and clip.fps == pytest.approx(25.0)
    assert clip.duration == pytest.approx(0.04)
    np.testing.assert_allclose(clip.offsets, [[0.5, 0, 0], [1, 2, 3], [0, -1, 0.5], [0.25, 0, 0]])
    pts = bvh_points(clip)
    assert pts.shape == (2, 4, 3)
    for f in range(2):
        v = values[f]
        # Uppercase axes in scipy are intrinsic: "ZYX" is Rz @ Ry @ Rx, as in BVH.
        r0 = Rotation.from_euler("ZYX", v[3:6], degrees=True).as_matrix()
        p0 = np.array([0.5, 0, 0]) + v[0:3]
        r1 = r0 @ Rotation.from_euler("ZXY", v[6:9], degrees=True).as_matrix()
        p1 = p0 + r0 @ np.array([1.0, 2.0, 3.0])
        r2 = r1 @ Rotation.from_euler("XYZ", v[9:12], degrees=True).as_matrix()
        p2 = p1 + r1 @ (np.array([0.0, -1.0, 0.5]) + v[12:15])
        p3 = p2 + r2 @ np.array([0.25, 0.0, 0.0])
        np.testing.assert_allclose(pts[f], [p0, p1, p2, p3], atol=1e-9)


def test_rest_points_and_single_axis() -> None:
    values = np.zeros((2, 15))
    values[1, 6] = 90.0  # Arm: Zrotation 90 turns the Hand offset (0, -1, 0.5) to (1, 0, 0.5)
    clip = parse_bvh(_tiny(values))
    np.testing.assert_allclose(rest_points(clip), [[0.5, 0, 0], [1.5, 2, 3], [1.5, 1, 3.5],
                                                   [1.75, 1, 3.5]])
    pts = bvh_points(clip)
    np.testing.assert_allclose(pts[0], rest_points(clip), atol=1e-12)
    np.testing.assert_allclose(pts[1, 2], [2.5, 2.0, 3.5], atol=1e-12)
    np.testing.assert_allclose(pts[1, 3], [2.5, 2.25, 3.5], atol=1e-12)


def test_cmu_clip() -> None:
    clip = read_bvh(require_shared("bvh", "cmu_131_01_walk.bvh"))
    assert clip.source == "cmu_131_01_walk.bvh"
    assert clip.num_frames == 994
    assert clip.fps == pytest.approx(120.0, abs=1e-3)
    assert len(clip.names) == 38
    for name in ("Hips", "LeftKnee", "Head", "Head_end", "LFingers", "RightToe_end"):
        assert name in clip.names
    assert clip.channels[0][:3] == ("Xposition", "Yposition", "Zposition")
    pts = bvh_points(clip)
    assert pts.shape == (994, 38, 3) and np.isfinite(pts).all()
    # y is up: the hips stand about one leg length above the lowest point (the toes).
    rest = rest_points(clip)
    leg = rest[0, 1] - rest[:, 1].min()
    height0 = pts[0, 0, 1] - pts[0, :, 1].min()
    assert 0.85 * leg < height0 < 1.15 * leg
    assert (pts[:, 0, 1] > pts[:, :, 1].min(1)).all()


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "bad.bvh"
    path.write_text(text)
    return path


def _valid_lines() -> list[str]:
    return TINY.replace("{frames}", "\n".join(["0 " * 14 + "0"] * 2)).splitlines()


def _edit(line: int, old: str, new: str) -> str:
    lines = _valid_lines()
    assert old in lines[line - 1], (line, lines[line - 1])
    lines[line - 1] = lines[line - 1].replace(old, new, 1)
    return "\n".join(lines) + "\n"


def _second_root() -> str:
    lines = _valid_lines()
    end = lines.index("MOTION")
    lines[end:end] = ["ROOT Other", "{", "  OFFSET 0 0 0", "}"]
    return "\n".join(lines) + "\n"


BAD_CASES = {
    "not_bvh": ("hello world\n", 1, "expected 'HIERARCHY'"),
    "missing_offset": (_edit(8, "OFFSET 1 2 3", ""), 9, "expected 'OFFSET'"),
    "bad_channel": (_edit(9, "Xrotation", "Wrotation"), 9, "Wrotation"),
    "duplicate_channel": (_edit(9, "Xrotation", "Zrotation"), 9, "at most once"),
    "too_many_channels": (_edit(9, "CHANNELS 3", "CHANNELS 7"), 9, "0 to 6"),
    "offset_not_number": (_edit(8, "OFFSET 1 2", "OFFSET 1 two"), 8, "'two'"),
    "missing_values": (_edit(25, "0 0 0 ", "0 0 "), 24, "holds 29 values"),
    "extra_values": (_edit(25, "0 0 0", "0 0 0 0"), 24, "need 30"),
    "not_a_number": (_edit(25, "0 0 0 ", "0 x 0 "), 25, "'x', not a number"),
    "nan_value": (_edit(25, "0 0 0 ", "0 nan 0 "), 25, "NaN or inf"),
    "zero_frame_time": (_edit(23, "0.04", "0"), 23, "frame time must be positive"),
    "negative_frame_time": (_edit(23, "0.04", "-0.1"), 23, "frame time must be positive"),
    "zero_frames": (_edit(22, "2", "0"), 22, "frame count must be a positive integer"),
    "two_roots": (_second_root(), 21, "more than one ROOT"),
    "duplicate_joint": (_edit(10, "Hand", "Arm"), 10, "'Arm' appears twice"),
    "truncated": ("\n".join(_valid_lines()[:12]) + "\n", 12, "the file ends"),
}


@pytest.mark.parametrize("case", list(BAD_CASES))
def test_bad_files_name_the_line(tmp_path: Path, case: str) -> None:
    text, line, fragment = BAD_CASES[case]
    with pytest.raises(InputFileError) as info:
        read_bvh(_write(tmp_path, text))
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith("bad.bvh: not a valid BVH file")
    assert f"(line {line}:" in message
    assert fragment in message


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(InputFileError, match="no such BVH file") as info:
        read_bvh(tmp_path / "absent.bvh")
    assert "absent.bvh" in str(info.value)


# ----------------------------------------------------------------------------- write_bvh


def _random_params(skeleton: Skeleton, n: int, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    lower = skeleton.lower.double().clone()
    upper = skeleton.upper.double().clone()
    lower[:3], upper[:3] = -1.0, 1.0
    lower[3:6], upper[3:6] = -2.0, 2.0
    return lower + (upper - lower) * torch.rand(n, J.NUM_PARAMS, generator=g,
                                                dtype=torch.float64)


def _points_by_joint(clip) -> np.ndarray:
    idx = [clip.names.index(n) for n in J.JOINT_NAMES]
    return bvh_points(clip)[:, idx]


@pytest.mark.parametrize("frame", ["y_up", "native"])
def test_write_round_trip(tmp_path: Path, frame: str) -> None:
    sk = Skeleton.default(height=1.7, dtype=torch.float64)
    params = _random_params(sk, 5, seed=1)
    out = write_bvh(tmp_path / "motion.bvh", sk, params, 30.0, frame=frame)
    assert out == tmp_path / "motion.bvh"
    assert [p.name for p in tmp_path.iterdir()] == ["motion.bvh"]  # no temporary left
    clip = read_bvh(out)
    s = Y_UP if frame == "y_up" else np.eye(3)
    fk = sk.forward_kinematics(params).joints.numpy()
    np.testing.assert_allclose(_points_by_joint(clip), fk @ s.T, atol=1e-6, rtol=0)
    # Names, hierarchy and channels.
    leaves = ("head", "left_wrist", "right_wrist", "left_ankle", "right_ankle")
    assert set(clip.names) == set(J.JOINT_NAMES) | {f"{n}_end" for n in leaves}
    for j, name in enumerate(J.JOINT_NAMES):
        i = clip.names.index(name)
        parent = J.PARENTS[j]
        assert clip.parents[i] == (-1 if parent < 0 else clip.names.index(J.JOINT_NAMES[parent]))
        expected = ("Xposition", "Yposition", "Zposition") if parent < 0 else ()
        assert clip.channels[i] == expected + ("Zrotation", "Yrotation", "Xrotation")
    # Offsets are the rest bone vectors, the root's zero.
    rest = sk.rest_joints.numpy()
    bones = np.array([rest[j] - rest[p] if p >= 0 else np.zeros(3)
                      for j, p in enumerate(J.PARENTS)])
    idx = [clip.names.index(n) for n in J.JOINT_NAMES]
    np.testing.assert_allclose(clip.offsets[idx], bones @ s.T, atol=1e-8)
    np.testing.assert_allclose(rest_points(clip)[idx], rest @ s.T, atol=1e-8)
    assert clip.fps == pytest.approx(30.0, rel=1e-9)
    # The file is plain BVH text: re-parsing the text gives the same clip.
    again = parse_bvh(out.read_text())
    np.testing.assert_array_equal(again.motion, clip.motion)


def test_write_end_sites(tmp_path: Path) -> None:
    sk = Skeleton.default(dtype=torch.float64)
    clip = read_bvh(write_bvh(tmp_path / "m.bvh", sk, torch.zeros(1, 33), 24.0))
    rest = rest_points(clip)  # y_up: +y up, +z the actor's front

    def at(name: str) -> np.ndarray:
        return rest[clip.names.index(name)]

    neck_head = np.linalg.norm(at("head") - at("neck"))
    np.testing.assert_allclose(at("head_end") - at("head"), [0, HEAD_END_RATIO * neck_head, 0],
                               atol=1e-8)
    for side, sign in (("left", 1.0), ("right", -1.0)):
        forearm = at(f"{side}_wrist") - at(f"{side}_elbow")
        assert sign * forearm[0] > 0
        np.testing.assert_allclose(at(f"{side}_wrist_end") - at(f"{side}_wrist"),
                                   HAND_END_RATIO * forearm, atol=1e-8)
        shank = np.linalg.norm(at(f"{side}_ankle") - at(f"{side}_knee"))
        forward, down = FOOT_END_RATIOS
        np.testing.assert_allclose(at(f"{side}_ankle_end") - at(f"{side}_ankle"),
                                   [0, -down * shank, forward * shank], atol=1e-8)
    # The toes reach the floor (0.039 of the height below the ankles).
    assert at("left_ankle_end")[1] == pytest.approx(at("pelvis")[1] - 0.55 * 1.75, abs=2e-3)


def test_write_unwraps_and_survives_gimbal_lock(tmp_path: Path) -> None:
    sk = Skeleton.default(dtype=torch.float64)
    n = 60
    t = torch.linspace(0.0, 1.0, n, dtype=torch.float64)
    params = torch.zeros(n, 33, dtype=torch.float64)
    params[:, 4] = 3.0 * 2.0 * math.pi * t * 0.98  # nearly three turns about the vertical
    params[:, 6] = 0.5 * torch.sin(2.0 * math.pi * t)  # spine flexion
    params[n // 2, 3:6] = torch.tensor([0.0, math.pi / 2, 0.0])  # exactly at gimbal lock
    params[n // 2 + 1, 3:6] = torch.tensor([math.pi / 2, 0.0, 0.0])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = write_bvh(tmp_path / "spin.bvh", sk, params, 60.0)
    clip = read_bvh(out)
    fk = sk.forward_kinematics(params).joints.numpy()
    np.testing.assert_allclose(_points_by_joint(clip), fk @ Y_UP.T, atol=1e-6, rtol=0)
    steps = np.abs(np.diff(clip.motion[:, 3:], axis=0))
    smooth = np.ones(n - 1, dtype=bool)
    smooth[n // 2 - 1: n // 2 + 2] = False  # the frames with the injected jumps
    assert steps[smooth].max() < 20.0  # no 360 or 180 degree jumps
    assert np.abs(clip.motion[:, 3:]).max() > 360.0  # the spin accumulates


def test_write_float32_and_overwrite(tmp_path: Path) -> None:
    sk = Skeleton.default()
    params = _random_params(sk, 3, seed=2).float()
    path = tmp_path / "sub" / "motion.bvh"
    write_bvh(path, sk, torch.zeros(1, 33), 30.0, frame="native")
    write_bvh(path, sk, params, 25.0, frame="native")
    clip = read_bvh(path)
    assert clip.num_frames == 3
    fk = Skeleton(sk.rest_joints.double()).forward_kinematics(params.double()).joints.numpy()
    np.testing.assert_allclose(_points_by_joint(clip), fk, atol=1e-6, rtol=0)


@pytest.mark.parametrize(("params", "fps", "frame", "error", "fragment"), [
    (torch.zeros(5, 32), 30.0, "y_up", ShapeError, r"shape \(N, 33\)"),
    (torch.zeros(33), 30.0, "y_up", ShapeError, r"got \(33,\)"),
    (torch.zeros(0, 33), 30.0, "y_up", ShapeError, "N >= 1"),
    (torch.zeros(2, 33, dtype=torch.long), 30.0, "y_up", ShapeError, "floating"),
    (np.zeros((2, 33)), 30.0, "y_up", ShapeError, "torch.Tensor"),
    (torch.full((2, 33), math.nan), 30.0, "y_up", ShapeError, "finite; frame 0"),
    (torch.zeros(2, 33), 0.0, "y_up", ConfigError, "fps must be a positive"),
    (torch.zeros(2, 33), -30.0, "y_up", ConfigError, "fps must be a positive"),
    (torch.zeros(2, 33), math.inf, "y_up", ConfigError, "fps must be a positive"),
    (torch.zeros(2, 33), True, "y_up", ConfigError, "fps must be a positive"),
    (torch.zeros(2, 33), 30.0, "z_up", ConfigError, "unknown BVH frame 'z_up'"),
])
def test_write_bad_inputs(tmp_path: Path, params, fps, frame, error, fragment) -> None:
    with pytest.raises(error, match=fragment) as info:
        write_bvh(tmp_path / "x.bvh", Skeleton.default(), params, fps, frame=frame)
    assert "\n" not in str(info.value)
    assert not list(tmp_path.iterdir())
