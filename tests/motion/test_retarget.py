"""Retargeting BVH clips onto torchcap's skeleton (torchcap.motion.retarget)."""

from __future__ import annotations

import math
import tempfile
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from helpers import require_shared

from torchcap.errors import ConfigError, RigError
from torchcap.geometry.rotations import axis_angle_to_matrix, matrix_to_axis_angle
from torchcap.io.bvh import Y_UP, parse_bvh, read_bvh, rest_points, write_bvh
from torchcap.motion.procedural import procedural_motion
from torchcap.motion.retarget import (
    TIP_JOINTS,
    Retargeted,
    available_frames,
    body_rotation,
    default_mapping_path,
    load_bvh_mapping,
    map_points,
    resample,
    retarget_bvh,
    unwrap_axis_angle,
)
from torchcap.paths import configs_dir
from torchcap.rig import joints as J
from torchcap.rig.skeleton import Skeleton

TORCHCAP_MAPPING = configs_dir() / "rigs" / "bvh_torchcap.yaml"


def _within_limits(skeleton: Skeleton, params: torch.Tensor) -> bool:
    lower = skeleton.lower.to(params) - 1e-9
    upper = skeleton.upper.to(params) + 1e-9
    return bool(((params >= lower) & (params <= upper)).all())


# ----------------------------------------------------------------------------- mappings


def test_default_mapping() -> None:
    mapping = load_bvh_mapping()
    assert default_mapping_path().name == "bvh_cmu.yaml"
    assert mapping.source == "bvh_cmu.yaml"
    assert tuple(mapping.joints) == J.JOINT_NAMES
    assert mapping.joints["pelvis"].names == ("Hips",)
    assert mapping.joints["spine"].names == ("Chest", "Chest2")
    assert mapping.joints["spine"].weights == (0.5, 0.5)
    assert set(mapping.tips) == set(TIP_JOINTS)


def test_torchcap_mapping() -> None:
    mapping = load_bvh_mapping(TORCHCAP_MAPPING)
    assert mapping.source == "bvh_torchcap.yaml"
    for name, src in mapping.joints.items():
        assert src.single == name
    assert {k: v.single for k, v in mapping.tips.items()} == {t: f"{t}_end" for t in TIP_JOINTS}


def _mapping_file(tmp_path: Path, edit) -> Path:
    data = yaml.safe_load(default_mapping_path().read_text())
    edit(data)
    path = tmp_path / "map.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def _offset(data: dict) -> None:
    data["joints"]["pelvis"] = {"name": "Hips", "offset": [0.0, 0.1, 0.0]}


@pytest.mark.parametrize(("edit", "fragment"), [
    (lambda d: d.update(extra=1), "unknown key 'extra'"),
    (lambda d: d["tips"].update(nose="Head_end"), "tip 'nose' is not one of"),
    (_offset, "'pelvis' has an offset"),
    (lambda d: d["joints"].pop("left_knee"), "lacks left_knee"),
    (lambda d: d["joints"].update(tail="Hips"), "unknown joint 'tail'"),
    (lambda d: d.update(format="other"), "'format' must be 'torchcap-bvh-mapping'"),
    (lambda d: d.update(tips=["Head_end"]), "'tips' must map joint names"),
])
def test_mapping_errors(tmp_path: Path, edit, fragment: str) -> None:
    with pytest.raises(RigError) as info:
        load_bvh_mapping(_mapping_file(tmp_path, edit))
    assert fragment in str(info.value)
    assert str(info.value).startswith("map.yaml: ")


OTHER_SKELETON = """HIERARCHY
ROOT Root
{ OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation
  JOINT Spine1 { OFFSET 0 1 0 CHANNELS 3 Zrotation Yrotation Xrotation
    End Site { OFFSET 0 1 0 } } }
MOTION
Frames: 1
Frame Time: 0.1
0 0 0 0 0 0 0 0 0
"""


def test_map_points_names_the_missing_joints() -> None:
    clip = parse_bvh(OTHER_SKELETON, source="other.bvh")
    with pytest.raises(RigError) as info:
        map_points(clip, rest_points(clip), load_bvh_mapping())
    message = str(info.value)
    assert message.startswith("other.bvh: its joints cannot be mapped with bvh_cmu.yaml")
    assert "'Hips' (for pelvis)" in message
    assert "more" in message  # more than four are missing
    assert "the clip has Root, Spine1" in message
    assert "\n" not in message


def test_map_points_means_and_tips() -> None:
    sk = Skeleton.default(dtype=torch.float64)
    clip = parse_bvh(_torchcap_text(sk, torch.zeros(1, 33)))
    joints, tips = map_points(clip, rest_points(clip), load_bvh_mapping(TORCHCAP_MAPPING))
    np.testing.assert_allclose(joints, sk.rest_joints.numpy() @ Y_UP.T, atol=1e-8)
    assert set(tips) == set(TIP_JOINTS)
    assert tips["head"][1] > joints[J.JOINT_INDEX["head"], 1]  # the crown is above (y up)


def _torchcap_text(sk: Skeleton, params: torch.Tensor) -> str:
    with tempfile.TemporaryDirectory() as folder:
        path = write_bvh(Path(folder) / "m.bvh", sk, params, 30.0)
        return path.read_text()


# ----------------------------------------------------------------------------- pieces


def test_body_rotation_cmu() -> None:
    clip = read_bvh(require_shared("bvh", "cmu_131_01_walk.bvh"))
    rest, _ = map_points(clip, rest_points(clip), load_bvh_mapping())
    rot = body_rotation(rest, clip.source)
    np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(rot) == pytest.approx(1.0, abs=1e-12)
    up = rest[J.JOINT_INDEX["head"]] - rest[J.JOINT_INDEX["pelvis"]]
    left = rest[J.JOINT_INDEX["left_hip"]] - rest[J.JOINT_INDEX["right_hip"]]
    np.testing.assert_allclose(rot @ (up / np.linalg.norm(up)), [0, -1, 0], atol=1e-12)
    turned = rot @ (left / np.linalg.norm(left))
    assert turned[0] > 0.99 and abs(turned[1]) < 0.1  # the hip line is nearly level


def test_body_rotation_of_written_files() -> None:
    # write_bvh's y_up frame is torchcap's turned by S, so the rotation back is S.
    sk = Skeleton.default(dtype=torch.float64)
    clip = parse_bvh(_torchcap_text(sk, torch.zeros(1, 33)))
    rest, _ = map_points(clip, rest_points(clip), load_bvh_mapping(TORCHCAP_MAPPING))
    np.testing.assert_allclose(body_rotation(rest), Y_UP, atol=1e-12)


def test_body_rotation_degenerate() -> None:
    with pytest.raises(RigError, match="zero length"):
        body_rotation(np.zeros((16, 3)), "flat.bvh")


def test_resample() -> None:
    rng = np.random.default_rng(3)
    points = rng.normal(size=(6, 2, 3))
    clip_fps = 10.0
    np.testing.assert_allclose(resample(points, clip_fps, np.arange(6) / clip_fps), points,
                               atol=1e-12)
    mid = resample(points, clip_fps, (np.arange(5) + 0.25) / clip_fps)
    np.testing.assert_allclose(mid, 0.75 * points[:-1] + 0.25 * points[1:], atol=1e-12)
    clamped = resample(points, clip_fps, np.array([-1.0, 0.5, 9.0]))
    np.testing.assert_allclose(clamped, points[[0, 5, 5]], atol=1e-12)


def test_available_frames() -> None:
    clip = parse_bvh(OTHER_SKELETON.replace("Frames: 1", "Frames: 3") + "0 " * 18)
    assert clip.duration == pytest.approx(0.2)
    assert available_frames(clip, 10.0) == 3
    assert available_frames(clip, 30.0) == 7
    assert available_frames(clip, 4.0) == 1


def test_unwrap_axis_angle() -> None:
    axis = torch.tensor([0.3, -0.8, 0.5], dtype=torch.float64)
    axis = axis / axis.norm()
    angles = torch.linspace(2.6, 3.8, 9, dtype=torch.float64)
    wrapped = matrix_to_axis_angle(axis_angle_to_matrix(axis * angles[:, None]))
    assert float((wrapped[1:] - wrapped[:-1]).norm(dim=-1).max()) > 5.0  # a 2 pi jump
    out = unwrap_axis_angle(wrapped)
    assert float((out[1:] - out[:-1]).norm(dim=-1).max()) < 0.2
    torch.testing.assert_close(axis_angle_to_matrix(out), axis_angle_to_matrix(wrapped),
                               atol=1e-10, rtol=0)
    torch.testing.assert_close(out, axis * angles[:, None], atol=1e-10, rtol=0)
    assert torch.equal(out[0], wrapped[0])
    still = torch.zeros(3, 3, dtype=torch.float64)
    assert torch.equal(unwrap_axis_angle(still), still)


# ----------------------------------------------------------------------------- retargeting


@pytest.mark.parametrize(("kind", "frame"), [("walk", "native"), ("jumping_jack", "y_up")])
def test_round_trip_through_write_bvh(tmp_path: Path, kind: str, frame: str) -> None:
    sk = Skeleton.default(dtype=torch.float64)
    params = procedural_motion(12, 30.0, kind, dtype=torch.float64)
    params[:, 3:6] = torch.tensor([0.1, 0.7, -0.05], dtype=torch.float64)
    params[:, 0:3] += torch.tensor([0.3, -0.1, 2.5], dtype=torch.float64)
    clip = read_bvh(write_bvh(tmp_path / "motion.bvh", sk, params, 30.0, frame=frame))
    result = retarget_bvh(clip, sk, 30.0, mapping=load_bvh_mapping(TORCHCAP_MAPPING))
    assert isinstance(result, Retargeted)
    assert result.params.shape == (12, 33) and result.fps == 30.0
    np.testing.assert_allclose(result.times, np.arange(12) / 30.0)
    assert result.scale == pytest.approx(1.0, abs=1e-9)
    assert _within_limits(sk, result.params)
    want = sk.forward_kinematics(params).joints.numpy().copy()
    want[..., [0, 2]] -= want[0, 0, [0, 2]]  # retarget_bvh re-centres the first pelvis
    got = sk.forward_kinematics(result.params).joints.numpy()
    err = np.linalg.norm(got - want, axis=-1)
    assert err.max() < 5e-3, err.max()
    assert err.mean() < 2e-3, err.mean()
    assert result.rms_m.max() < 2e-3
    torch.testing.assert_close(result.params[:, 3:6], params[:, 3:6], atol=0.01, rtol=0)


def test_round_trip_other_fps_and_height(tmp_path: Path) -> None:
    # A taller actor's clip at 60 fps onto the default skeleton at 30 fps: the root
    # translation scales by the leg-length ratio, the directions carry over.
    tall = Skeleton.default(height=2.0, dtype=torch.float64)
    sk = Skeleton.default(dtype=torch.float64)
    params = procedural_motion(13, 60.0, "walk", dtype=torch.float64)
    clip = read_bvh(write_bvh(tmp_path / "tall.bvh", tall, params, 60.0))
    result = retarget_bvh(clip, sk, 30.0, mapping=load_bvh_mapping(TORCHCAP_MAPPING))
    assert result.params.shape == (7, 33)
    assert result.scale == pytest.approx(1.75 / 2.0, rel=1e-9)
    want = params[::2].clone()
    want[:, 1] *= 1.75 / 2.0
    got_dirs = sk.forward_kinematics(result.params).joints.numpy()
    want_dirs = sk.forward_kinematics(want).joints.numpy()
    assert np.linalg.norm(got_dirs - want_dirs, axis=-1).max() < 5e-3


@pytest.fixture(scope="module")
def cmu_retargeted() -> tuple[Retargeted, Skeleton]:
    clip = read_bvh(require_shared("bvh", "cmu_131_01_walk.bvh"))
    sk = Skeleton.default()
    return retarget_bvh(clip, sk, 30.0, num_frames=20), sk


def test_retarget_cmu(cmu_retargeted: tuple[Retargeted, Skeleton]) -> None:
    result, sk = cmu_retargeted
    params = result.params
    assert params.shape == (20, 33) and params.dtype == torch.float64
    assert bool(torch.isfinite(params).all())
    assert _within_limits(sk, params)
    assert result.rms_m.shape == (20,) and float(result.rms_m.mean()) < 0.02
    # CMU units are about 5.6 cm (inches / 0.45); the first pelvis is centred horizontally.
    assert 0.03 < result.scale < 0.1
    np.testing.assert_allclose(params[0, [0, 2]].numpy(), 0.0, atol=1e-12)
    # Upright: the head is above the pelvis (y down) in every frame, and the walk advances.
    joints = sk.forward_kinematics(params).joints
    assert bool((joints[:, J.JOINT_INDEX["head"], 1] < joints[:, 0, 1] - 0.4).all())
    step = (params[1:, [0, 2]] - params[:-1, [0, 2]]).norm(dim=-1)
    assert float(step.max()) < 0.1  # under 3 m/s at 30 fps
    # No 2 pi jumps in the root rotation.
    assert float((params[1:, 3:6] - params[:-1, 3:6]).norm(dim=-1).max()) < 0.5


def test_retarget_ranges() -> None:
    clip = read_bvh(require_shared("bvh", "cmu_131_01_walk.bvh"))
    sk = Skeleton.default()
    have = available_frames(clip, 30.0)
    assert have == int(math.floor(clip.duration * 30.0 + 1e-6)) + 1 == 249
    for bad in (0, have + 1, 2.5, True):
        with pytest.raises(ConfigError) as info:
            retarget_bvh(clip, sk, 30.0, num_frames=bad)  # type: ignore[arg-type]
        assert f"gives 1 to {have} frames at 30 fps" in str(info.value)
        assert "cmu_131_01_walk.bvh" in str(info.value)
    for fps in (0.0, -30.0, math.nan, math.inf):
        with pytest.raises(ConfigError, match="fps must be a positive number"):
            retarget_bvh(clip, sk, fps, num_frames=2)


def test_retarget_unmappable_clip() -> None:
    clip = parse_bvh(OTHER_SKELETON, source="other.bvh")
    with pytest.raises(RigError, match="its joints cannot be mapped"):
        retarget_bvh(clip, Skeleton.default(), 30.0)


def test_fit_directions_analytic_jacobian_matches_autograd() -> None:
    """Without tips fit_directions uses the analytic Jacobian; it must equal autograd's result."""
    import torchcap.motion.retarget as rt

    sk = Skeleton.default(dtype=torch.float64)
    params = procedural_motion(6, 30.0, "jumping_jack", dtype=torch.float64)
    params[:, 3:6] = torch.tensor([0.1, 0.6, -0.05], dtype=torch.float64)
    joints = sk(params).joints.numpy()
    fast, rms_fast = rt.fit_directions(sk, joints, {}, {}, rounds=0)
    original = rt.levenberg_marquardt

    def autograd_only(*args, **kwargs):  # the same solve with the Jacobian by autograd
        kwargs["jacobian"] = None
        return original(*args, **kwargs)

    rt.levenberg_marquardt = autograd_only
    try:
        slow, rms_slow = rt.fit_directions(sk, joints, {}, {}, rounds=0)
    finally:
        rt.levenberg_marquardt = original
    torch.testing.assert_close(fast, slow, atol=1e-6, rtol=0)
    assert float(rms_fast.max()) < 2e-3
