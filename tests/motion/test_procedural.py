"""Procedural motions: shapes, joint limits and a few anatomical sanity checks."""

from __future__ import annotations

import math

import pytest
import torch

from torchcap.errors import ConfigError, TorchcapError
from torchcap.geometry.rotations import axis_angle_to_matrix, matrix_to_axis_angle
from torchcap.motion import MOTION_KINDS, procedural_motion
from torchcap.motion.procedural import (
    CARTWHEEL_PERIOD_S,
    FLOOR_SPIN_PERIOD_S,
    JACK_PERIOD_S,
    WALK_PERIOD_S,
)
from torchcap.rig.joints import JOINT_INDEX, NUM_JOINTS, PARAM_NAMES
from torchcap.rig.skeleton import Skeleton
from torchcap.rig.template import Template

P = {name: i for i, name in enumerate(PARAM_NAMES)}
FPS = 30.0
LIMIT_TOL = 1e-9  # rad
UPRIGHT = ("walk", "wave", "jumping_jack")
TURNED = ("handstand", "cartwheel", "floor_spin")


def _joints(params: torch.Tensor) -> torch.Tensor:
    return Skeleton.default(dtype=params.dtype)(params).joints


@pytest.fixture(scope="module")
def template() -> Template:
    return Template.default()


def _heading(vectors: torch.Tensor) -> torch.Tensor:
    """Unwrapped angle (rad) of the x-y (or any 2-column) components ``(N, 2)``."""
    angle = torch.atan2(vectors[:, 1], vectors[:, 0])
    step = torch.remainder(angle.diff() + math.pi, 2 * math.pi) - math.pi
    return torch.cat([angle[:1], angle[0] + torch.cumsum(step, 0)])


@pytest.mark.parametrize("kind", MOTION_KINDS)
@pytest.mark.parametrize("fps", [7.0, 30.0, 120.0])
def test_shape_and_joint_limits(kind, fps):
    params = procedural_motion(int(2 * fps), fps=fps, kind=kind, dtype=torch.float64)
    sk = Skeleton.default(dtype=torch.float64)
    assert params.shape == (int(2 * fps), 33) and params.dtype == torch.float64
    assert bool((params >= sk.lower - LIMIT_TOL).all())
    assert bool((params <= sk.upper + LIMIT_TOL).all())
    if kind in UPRIGHT:
        root = params[:, [P["root_tx"], P["root_tz"], P["root_rx"], P["root_ry"], P["root_rz"]]]
        assert bool((root == 0).all())
        assert float(params[:, P["root_ty"]].abs().max()) < 0.1  # only a small vertical bob
    else:
        assert float(params[:, 3:6].norm(dim=-1).max()) > 1.5  # turned over
        assert float(params[:, 0:3].abs().max()) < 0.6  # stays in place
    assert bool(torch.isfinite(params).all())
    assert params.std(0).max() > 0  # it moves
    assert procedural_motion(3, kind=kind).dtype == torch.get_default_dtype()
    torch.testing.assert_close(procedural_motion(int(2 * fps), fps=fps, kind=kind,
                                                 dtype=torch.float64), params)


def test_walk_is_periodic_with_alternating_legs_and_arms_down():
    period_frames = round(WALK_PERIOD_S * FPS * 10)  # 10 strides: an integer frame count
    params = procedural_motion(period_frames + 1, fps=FPS * 10, kind="walk", dtype=torch.float64)
    torch.testing.assert_close(params[0], params[-1])
    lh, rh = params[:, P["left_hip_flex"]], params[:, P["right_hip_flex"]]
    assert float(torch.corrcoef(torch.stack([lh, rh]))[0, 1]) < -0.99  # legs in antiphase
    ls, lsh = params[:, P["left_shoulder_flex"]], lh
    assert float(torch.corrcoef(torch.stack([ls, lsh]))[0, 1]) < -0.99  # arm against its leg
    j = _joints(params)
    for side in ("left", "right"):
        wrist_y = j[:, JOINT_INDEX[f"{side}_wrist"], 1]
        assert bool((wrist_y > j[:, JOINT_INDEX[f"{side}_shoulder"], 1]).all())  # +y is down
        knee = params[:, P[f"{side}_knee_flex"]]
        assert float(knee.max() - knee.min()) > 0.5  # rad


def test_wave_raises_the_right_hand_above_the_head():
    j = _joints(procedural_motion(24, kind="wave", dtype=torch.float64))
    head_y = j[:, JOINT_INDEX["head"], 1]
    assert bool((j[:, JOINT_INDEX["right_wrist"], 1] < head_y).all())  # +y is down
    assert bool((j[:, JOINT_INDEX["left_wrist"], 1] > j[:, JOINT_INDEX["left_shoulder"], 1]).all())
    assert float(j[:, JOINT_INDEX["right_wrist"], 0].std()) > 0.01  # the hand moves side to side


def test_jumping_jack_opens_arms_and_legs_and_hops():
    frames = round(JACK_PERIOD_S * FPS)
    params = procedural_motion(frames, fps=FPS, kind="jumping_jack", dtype=torch.float64)
    j = _joints(params)
    half = frames // 2  # fully open
    assert float(j[half, JOINT_INDEX["left_wrist"], 1]) < float(j[half, JOINT_INDEX["head"], 1])
    assert float(j[0, JOINT_INDEX["left_wrist"], 1]) > float(j[0, JOINT_INDEX["left_shoulder"], 1])
    spread = j[:, JOINT_INDEX["left_ankle"], 0] - j[:, JOINT_INDEX["right_ankle"], 0]
    assert float(spread[half]) > float(spread[0]) + 0.2
    assert float(params[:, P["root_ty"]].min()) < -0.03  # up in the air between stances


@pytest.mark.parametrize(("kwargs", "error"), [
    ({"num_frames": 0}, ConfigError),
    ({"num_frames": 2.5}, ConfigError),
    ({"num_frames": True}, ConfigError),
    ({"num_frames": 4, "fps": 0.0}, ConfigError),
    ({"num_frames": 4, "fps": float("nan")}, ConfigError),
    ({"num_frames": 4, "kind": "moonwalk"}, ConfigError),
    ({"num_frames": 4, "kind": None}, ConfigError),
])
def test_bad_arguments(kwargs, error):
    with pytest.raises(error) as info:
        procedural_motion(**kwargs)
    assert isinstance(info.value, TorchcapError)


def test_handstand_is_inverted_on_its_hands(template: Template) -> None:
    params = procedural_motion(90, fps=FPS, kind="handstand", dtype=torch.float64)
    j = _joints(params)
    head_y = j[:, JOINT_INDEX["head"], 1]
    for side in ("left", "right"):  # +y is down: the head below the feet, the hands below it
        assert bool((head_y > j[:, JOINT_INDEX[f"{side}_ankle"], 1] + 1.0).all())
        assert bool((j[:, JOINT_INDEX[f"{side}_wrist"], 1] > head_y).all())
    spread = (j[:, JOINT_INDEX["left_ankle"]] - j[:, JOINT_INDEX["right_ankle"]]).norm(dim=-1)
    assert float(spread.max()) < 0.5  # legs together or slightly apart
    assert float(j[:, JOINT_INDEX["left_ankle"]].std(0).max()) > 0.01  # not static
    # on the default template the hands stay put and the lowest point at one height
    verts = template.pose(params.float()).double()
    hands = template.skin_weights.to_dense(NUM_JOINTS)[:, [JOINT_INDEX["left_wrist"],
                                                          JOINT_INDEX["right_wrist"]]].sum(1) > 0.5
    centre = verts[:, hands].mean(1)
    assert float((centre[:, [0, 2]] - centre[:1, [0, 2]]).abs().max()) < 1e-4
    lowest = verts[..., 1].amax(1)
    assert float(lowest.max() - lowest.min()) < 1e-4
    assert float((centre[:, 1] - lowest).abs().max()) < 0.1  # the lowest points are the hands


def test_cartwheel_turns_through_upright_and_inverted(template: Template) -> None:
    frames = round(CARTWHEEL_PERIOD_S * FPS)
    params = procedural_motion(frames + 1, fps=FPS, kind="cartwheel", dtype=torch.float64)
    j = _joints(params)
    up = j[:, JOINT_INDEX["neck"]] - j[:, JOINT_INDEX["pelvis"]]  # trunk axis, towards the head
    assert float(up[0, 1]) < -0.4 and float(up[frames // 2, 1]) > 0.4  # upright, then inverted
    # a full turn about the front-back axis z in one period: the trunk stays in the x-y plane
    assert float(up[:, 2].abs().max()) < 1e-9
    turn = _heading(up[:, :2])
    assert abs(float(turn[-1] - turn[0]) - 2 * math.pi) < 1e-6
    assert float(params[:, 0].abs().max()) < 0.3  # little lateral travel
    # arms overhead and apart, legs spread wide
    hands = j[:, JOINT_INDEX["left_wrist"]] - j[:, JOINT_INDEX["right_wrist"]]
    feet = j[:, JOINT_INDEX["left_ankle"]] - j[:, JOINT_INDEX["right_ankle"]]
    assert float(hands.norm(dim=-1).min()) > 0.8 and float(feet.norm(dim=-1).min()) > 0.8
    lowest = template.pose(params.float())[..., 1].amax(1)  # the lowest point keeps its height
    assert float(lowest.max() - lowest.min()) < 1e-4


def test_floor_spin_lies_flat_and_spins_about_the_vertical() -> None:
    frames = round(FLOOR_SPIN_PERIOD_S * FPS)
    params = procedural_motion(frames + 1, fps=FPS, kind="floor_spin", dtype=torch.float64)
    j = _joints(params)
    axis = j[:, JOINT_INDEX["head"]] - j[:, JOINT_INDEX["pelvis"]]
    tilt = torch.rad2deg(torch.atan2(-axis[:, 1], axis[:, [0, 2]].norm(dim=-1)))
    assert float(tilt.abs().max()) < 30.0  # roughly horizontal, the head a little raised
    turn = _heading(axis[:, [2, 0]])  # about the vertical y
    assert abs(abs(float(turn[-1] - turn[0])) - 2 * math.pi) < 0.05  # a turn per period
    ankles_y = j[:, [JOINT_INDEX["left_ankle"], JOINT_INDEX["right_ankle"]], 1]
    assert bool((ankles_y < j[:, JOINT_INDEX["pelvis"], 1:2] - 0.3).all())  # legs up in a V
    spread = j[:, JOINT_INDEX["left_ankle"]] - j[:, JOINT_INDEX["right_ankle"]]
    assert float(spread.norm(dim=-1).min()) > 0.5


@pytest.mark.parametrize("kind", TURNED)
def test_turned_motions_are_smooth_and_continuous(template: Template, kind: str) -> None:
    fps = 120.0
    params = procedural_motion(int(3 * fps), fps=fps, kind=kind, dtype=torch.float64)
    # no 2 pi jumps in the axis-angle, and each vector is the rotation it should be
    assert float(params[:, 3:6].diff(dim=0).norm(dim=-1).max()) < 0.1
    rot = axis_angle_to_matrix(params[:, 3:6])
    torch.testing.assert_close(axis_angle_to_matrix(matrix_to_axis_angle(rot)), rot,
                               atol=1e-9, rtol=0)
    # joints and vertices move by less than 10 cm per 1/120 s (a cartwheel: about 5 m/s)
    assert float(_joints(params).diff(dim=0).norm(dim=-1).max()) < 0.08
    verts = template.pose(params.float())
    assert float(verts.diff(dim=0).norm(dim=-1).max()) < 0.1
