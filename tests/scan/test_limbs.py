"""Rig joints from the detector's landmarks: limb axes and ankle heights from the mesh."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from torchcap.errors import ShapeError
from torchcap.io.axes import from_body
from torchcap.rig.joints import JOINT_INDEX as J
from torchcap.rig.joints import JOINT_NAMES, REST_PROPORTIONS
from torchcap.rig.template import Template
from torchcap.scan.build import anatomical_joints
from torchcap.scan.limbs import centre_limb_joints, limb_axis, place_ankles


def _actor(height: float = 1.75) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The default template in the actor frame (y up): vertices, faces, joints."""
    t = Template.default(height)
    v = from_body(t.vertices.detach().double().numpy(), "y_up")
    j = from_body(t.bind_joints.detach().double().numpy(), "y_up")
    return v, t.faces.numpy(), j


def test_limb_axis_of_a_tilted_tube_is_its_axis() -> None:
    tube = trimesh.creation.cylinder(radius=0.04, height=0.6, sections=48)
    rot = trimesh.transformations.rotation_matrix(0.4, [1.0, 0.0, 0.0])[:3, :3]
    v = np.asarray(tube.vertices) @ rot.T + [0.2, 1.0, 0.0]
    f = np.asarray(tube.faces)
    axis_dir = rot @ [0.0, 0.0, 1.0]
    ends = np.stack([[0.2, 1.0, 0.0] - 0.3 * axis_dir, [0.2, 1.0, 0.0] + 0.3 * axis_dir])
    ends += [0.0, 0.02, -0.01]  # detected off the axis
    got = limb_axis(v, f, ends[0], ends[1])
    assert got is not None
    point, direction = got
    assert abs(abs(float(direction @ axis_dir)) - 1.0) < 1e-6
    off = point - [0.2, 1.0, 0.0]
    assert np.linalg.norm(off - (off @ axis_dir) * axis_dir) < 1e-3
    # a plane that misses the mesh: no axis
    assert limb_axis(v, f, ends[0] + 5.0, ends[1] + 5.0) is None


def test_limb_joints_come_back_onto_the_limbs_axes() -> None:
    v, f, j = _actor()
    moved = j.copy()
    moved[J["left_shoulder"]] += [0.0, 0.025, 0.0]  # BlazePose's shoulder: on top of it
    moved[J["right_elbow"]] += [0.0, 0.0, 0.02]
    moved[J["left_knee"]] += [0.015, 0.0, 0.02]
    moved[J["right_ankle"]] += [0.0, 0.0, -0.015]
    out = centre_limb_joints(moved, v, f)
    for name in ("left_shoulder", "right_elbow", "left_knee", "right_ankle"):
        assert np.linalg.norm(out[J[name]] - j[J[name]]) < 0.008, name
    # along the limb the detector's position is kept; the hips and the torso are not moved
    moved2 = j.copy()
    moved2[J["left_elbow"]] += [0.03, 0.0, 0.0]
    out2 = centre_limb_joints(moved2, v, f)
    assert abs(out2[J["left_elbow"], 0] - moved2[J["left_elbow"], 0]) < 0.005
    for name in ("pelvis", "spine", "neck", "head", "left_hip", "right_hip"):
        assert np.array_equal(out[J[name]], moved[J[name]])
    with pytest.raises(ShapeError):
        centre_limb_joints(j[:10], v, f)


def test_ankles_sit_at_the_skeletons_ankle_height_over_the_soles() -> None:
    v, _, j = _actor(1.6)
    moved = j.copy()
    moved[J["left_ankle"]] += [0.005, 0.065, 0.01]
    moved[J["right_ankle"]] += [0.0, 0.04, 0.0]
    out = place_ankles(moved, v)
    floor = v[:, 1].min()
    for name in ("left_ankle", "right_ankle"):
        expect = floor + REST_PROPORTIONS[name][1] * 1.6
        assert abs(out[J[name], 1] - expect) < 0.01
        assert np.array_equal(out[J[name], [0, 2]], moved[J[name], [0, 2]])
    keep = [k for k in range(16) if k not in (J["left_ankle"], J["right_ankle"])]
    assert np.array_equal(out[keep], moved[keep])
    with pytest.raises(ShapeError):
        place_ankles(j, np.zeros((0, 3)))


def test_anatomical_joints_undo_a_landmark_like_offset() -> None:
    v, f, j = _actor()
    moved = j.copy()
    for name in ("left_shoulder", "right_shoulder"):
        moved[J[name]] += [0.0, 0.022, 0.0]
    for name in ("left_ankle", "right_ankle"):
        moved[J[name]] += [0.0, 0.06, 0.0]
    from torchcap.scan.limbs import HIP_BEYOND_THIGH, KNEE_UP_THIGH

    for side in ("left", "right"):  # BlazePose's hips and knees, up the thigh
        h, k = J[f"{side}_hip"], J[f"{side}_knee"]
        moved[h] += HIP_BEYOND_THIGH * (j[h] - j[k])
        moved[k] += KNEE_UP_THIGH * (j[h] - j[k])
    out = anatomical_joints(moved, v, f)
    before = np.linalg.norm(moved - j, axis=1).mean()
    after = np.linalg.norm(out - j, axis=1).mean()
    assert after < 0.3 * before


def test_blazeposes_hips_and_knees_come_down_the_thigh() -> None:
    from torchcap.scan.limbs import HIP_BEYOND_THIGH, KNEE_UP_THIGH, leg_joints

    _, _, j = _actor()
    out = leg_joints(j)
    for side in ("left", "right"):
        h, k = J[f"{side}_hip"], J[f"{side}_knee"]
        thigh = j[k] - j[h]
        np.testing.assert_allclose(out[h], j[h] + HIP_BEYOND_THIGH * thigh)
        np.testing.assert_allclose(out[k], j[k] + KNEE_UP_THIGH * thigh)
        assert out[k, 1] < j[k, 1] and out[h, 1] < j[h, 1]  # both lower (y up), standing
    rest = [i for i in range(16) if JOINT_NAMES[i] not in
            ("left_hip", "right_hip", "left_knee", "right_knee")]
    assert np.array_equal(out[rest], j[rest])
    with pytest.raises(ShapeError, match=r"joints must be \(16, 3\)"):
        leg_joints(j[:15])
