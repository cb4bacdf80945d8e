"""Procedural, loopable motions for demos and tests: upright, inverted and horizontal ones.

Every motion is a sum of a few sinusoids per joint angle, written by name
(:data:`torchcap.rig.joints.PARAM_NAMES`) and kept inside the skeleton's joint
limits. The motions stay in place; whoever renders them places the subject
(e.g. by adding a depth to ``root_tz``).

* ``walk`` (in place), ``wave`` and ``jumping_jack`` stand upright: zero root
  rotation, and a root translation that is zero except for a small vertical
  pelvis motion along ``root_ty`` (the body frame has ``+y`` down, so negative
  is up): the bob of a walk and the hop of a jumping jack.
* ``handstand``: inverted (the root turned by 180 degrees about the front-back
  axis, still facing ``-z``), arms straight overhead, hands on the floor, legs
  together and gently scissoring while the body sways over the hands.
* ``cartwheel``: a star (arms overhead and apart, legs spread) turning about the
  front-back axis ``z``, one full turn per :data:`CARTWHEEL_PERIOD_S`, without
  lateral travel.
* ``floor_spin``: lying on the back, legs raised in a V, spinning about the
  vertical axis ``y``, one turn per :data:`FLOOR_SPIN_PERIOD_S`.

Those three have a non-zero root rotation, a continuous axis-angle sequence
(no 2 pi jumps, so its norm may exceed pi). The root translation of
``handstand`` keeps the hands in place, and that of ``handstand``,
``cartwheel`` and ``floor_spin`` the lowest point of the body at one height; both are
measured on the default template (:meth:`~torchcap.rig.template.Template.default`,
1.75 m), so on other proportions a contact may lift or sink by a few centimetres.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import NamedTuple

import torch

from torchcap.errors import ConfigError
from torchcap.geometry.rotations import axis_angle_to_matrix, matrix_to_axis_angle
from torchcap.motion.retarget import unwrap_axis_angle
from torchcap.rig.joints import JOINT_INDEX, NUM_JOINTS, NUM_PARAMS, PARAM_NAMES
from torchcap.rig.template import Template

MOTION_KINDS: tuple[str, ...] = ("walk", "wave", "jumping_jack", "handstand", "cartwheel",
                                 "floor_spin")
"""Motions :func:`procedural_motion` knows."""

DEFAULT_FPS = 30.0

PARAM_INDEX: dict[str, int] = {name: i for i, name in enumerate(PARAM_NAMES)}

ARMS_DOWN_DEG = -78.0
"""Shoulder raise that hangs the arms at the sides, just clear of the hips (-90 is vertical)."""

# Walk in place: one stride (two steps) per period, a cadence of about 110 steps/min.
WALK_PERIOD_S = 1.1
WALK_HIP_MEAN_DEG, WALK_HIP_AMP_DEG = 10.0, 20.0  # hip flexion swings over [-10, 30] degrees
WALK_KNEE_STANCE_DEG, WALK_KNEE_SWING_DEG = 5.0, 55.0  # knee peaks near 60 degrees in swing
WALK_KNEE_PEAK_LEAD = 0.3  # rad of gait phase by which peak knee flexion precedes mid-swing
WALK_ANKLE_AMP_DEG = 10.0
WALK_ARM_SWING_DEG = 18.0  # shoulder flexion, opposite to the leg on the same side
WALK_ELBOW_MEAN_DEG, WALK_ELBOW_AMP_DEG = 20.0, 8.0
WALK_SPINE_TWIST_DEG = 4.0  # thorax turns with the forward arm
WALK_SPINE_LEAN_DEG = 3.0
WALK_BOB_M = 0.02  # pelvis drop at double support, metres

# Wave: the right arm raised, forearm up, hand waving side to side.
WAVE_PERIOD_S = 0.8
WAVE_RAISE_DEG = 15.0  # upper arm a little above horizontal
WAVE_FLEX_DEG = 15.0  # and a little forward
WAVE_TWIST_DEG = 80.0  # external rotation turns the elbow hinge so the forearm points up
WAVE_ELBOW_MEAN_DEG, WAVE_ELBOW_AMP_DEG = 95.0, 25.0
WAVE_WRIST_AMP_DEG = 12.0
WAVE_LEAN_DEG = 4.0  # trunk leans away from the raised arm
WAVE_HEAD_TILT_DEG = 5.0

# Jumping jack: arms from the sides to overhead while the legs open, with a hop at each switch.
JACK_PERIOD_S = 1.0
JACK_ARMS_UP_DEG = 80.0
JACK_HIP_ABDUCT_CLOSED_DEG, JACK_HIP_ABDUCT_OPEN_DEG = 3.0, 20.0
JACK_KNEE_STRAIGHT_DEG, JACK_KNEE_LANDING_DEG = 5.0, 15.0
JACK_ANKLE_POINT_DEG = 15.0  # plantar flexion while in the air
JACK_ELBOW_DEG = 10.0
JACK_HOP_M = 0.06

# Handstand: inverted over straight arms, legs together, swaying gently over the hands.
HANDSTAND_PERIOD_S = 2.4
HANDSTAND_ARMS_DEG = 90.0  # shoulder raise: arms straight overhead
HANDSTAND_WRIST_DEG = -60.0  # wrist extension: palms towards the floor
HANDSTAND_SWAY_DEG = (3.0, 2.0)  # body tilt over the hands, front-back and sideways
HANDSTAND_ARCH_DEG, HANDSTAND_ARCH_AMP_DEG = -6.0, 2.0  # spine extension
HANDSTAND_NECK_DEG = -25.0  # head back, looking at the floor
HANDSTAND_HIP_ABDUCT_DEG, HANDSTAND_HIP_ABDUCT_AMP_DEG = 5.0, 3.0
HANDSTAND_SCISSOR_DEG = 8.0  # hip flexion, opposite in the two legs
HANDSTAND_KNEE_DEG, HANDSTAND_KNEE_AMP_DEG = 6.0, 4.0
HANDSTAND_ANKLE_DEG = -35.0  # pointed toes

# Cartwheel: a star turning about the front-back axis.
CARTWHEEL_PERIOD_S = 1.5
CARTWHEEL_ARMS_DEG = 55.0  # shoulder raise: arms overhead, 35 degrees out from the vertical
CARTWHEEL_HIP_ABDUCT_DEG, CARTWHEEL_HIP_ABDUCT_AMP_DEG = 42.0, 4.0  # wider when inverted
CARTWHEEL_KNEE_DEG = 5.0
CARTWHEEL_ELBOW_DEG = 5.0
CARTWHEEL_ANKLE_DEG = -20.0
CARTWHEEL_BEND_DEG = 6.0  # the trunk bends a little towards the leading hand

# Floor spin: lying on the back, legs in a V, spinning about the vertical.
FLOOR_SPIN_PERIOD_S = 2.0
FLOOR_SPIN_LEG_PERIOD_S = 1.0  # the V opens and closes twice per turn
FLOOR_SPIN_HIP_FLEX_DEG, FLOOR_SPIN_HIP_FLEX_AMP_DEG = 50.0, 8.0
FLOOR_SPIN_HIP_ABDUCT_DEG, FLOOR_SPIN_HIP_ABDUCT_AMP_DEG = 30.0, 8.0
FLOOR_SPIN_KNEE_DEG = 10.0
FLOOR_SPIN_ANKLE_DEG = -30.0
FLOOR_SPIN_SPINE_DEG = 12.0  # trunk curled up a little
FLOOR_SPIN_NECK_DEG = 25.0  # chin towards the chest
FLOOR_SPIN_ARMS_DEG = 15.0  # shoulder raise: arms out on the floor
FLOOR_SPIN_ARMS_BACK_DEG = -20.0  # shoulder flexion: hands down onto the floor
FLOOR_SPIN_ELBOW_DEG = 15.0

CONTACT_HEIGHT = 1.75
"""Body height (m) of the default template on which the floor contacts are computed."""
CONTACT_CHUNK = 256
"""Frames posed at a time for the contacts."""


def procedural_motion(
    num_frames: int,
    fps: float = DEFAULT_FPS,
    kind: str = "walk",
    *,
    dtype: torch.dtype | None = None,
) -> torch.Tensor:
    """Pose parameters of a procedural motion.

    Args:
        num_frames: Number of frames ``N >= 1``.
        fps: Frame rate, frames per second (the motion's speed is fixed in seconds).
        kind: One of :data:`MOTION_KINDS`: ``"walk"`` (walking in place),
            ``"wave"`` (right arm waving), ``"jumping_jack"``, ``"handstand"``,
            ``"cartwheel"`` or ``"floor_spin"`` (see the module docstring).
        dtype: Floating dtype (default: torch's default dtype).

    Returns:
        Pose parameters, shape ``(N, 33)``, body frame: root translation (metres)
        and rotation (continuous axis-angle) as in the module docstring, joint
        angles in radians within :class:`~torchcap.rig.skeleton.Skeleton` limits.

    Raises:
        ConfigError: If ``num_frames``, ``fps`` or ``kind`` is invalid.

    Example:
        >>> procedural_motion(4, kind="wave").shape
        torch.Size([4, 33])
    """
    if isinstance(num_frames, bool) or not isinstance(num_frames, int) or num_frames < 1:
        raise ConfigError(f"num_frames must be a positive integer, got {num_frames!r}")
    if not (isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0):
        raise ConfigError(f"fps must be a positive number, got {fps!r}")
    try:
        builder = _BUILDERS[kind]
    except (KeyError, TypeError):
        raise ConfigError(
            f"unknown motion {kind!r}; choose one of {', '.join(MOTION_KINDS)}") from None
    t = torch.arange(num_frames, dtype=torch.float64) / fps
    built = builder(t)
    params = torch.zeros(num_frames, NUM_PARAMS, dtype=torch.float64)
    for name, value in built.angles.items():
        params[:, PARAM_INDEX[name]] = torch.deg2rad(value)
    params[:, PARAM_INDEX["root_ty"]] = built.root_ty
    if built.root_rotation is not None:
        params[:, 3:6] = built.root_rotation
    if built.contact is not None:
        params[:, 0:3] += _contact_translation(params, built.contact)
    return params.to(dtype or torch.get_default_dtype())


Angles = dict[str, torch.Tensor]


class _Built(NamedTuple):
    """What a motion builder returns for times ``t (N,)``.

    ``angles``: degrees by DoF name; ``root_ty``: ``(N,)`` metres; ``root_rotation``:
    continuous axis-angle ``(N, 3)`` or ``None`` for zero; ``contact``: ``"hands"``
    (the hands stay in place) or ``"lowest"`` (the lowest hand or foot stays at one
    height), ``None`` for no correction.
    """

    angles: Angles
    root_ty: torch.Tensor
    root_rotation: torch.Tensor | None = None
    contact: str | None = None


@functools.lru_cache(maxsize=1)
def _contact_template() -> tuple[Template, torch.Tensor]:
    """The default template (:data:`CONTACT_HEIGHT`) and the mask ``(V,)`` of its hands."""
    template = Template.default(CONTACT_HEIGHT)
    dense = template.skin_weights.to_dense(NUM_JOINTS)
    hands = (dense[:, JOINT_INDEX["left_wrist"]] + dense[:, JOINT_INDEX["right_wrist"]]) > 0.5
    return template, hands


def _contact_translation(params: torch.Tensor, contact: str) -> torch.Tensor:
    """Root translation ``(N, 3)`` to add so that the contact holds (see :class:`_Built`).

    Measured on the default template's surface (:data:`CONTACT_HEIGHT`): the
    lowest vertex keeps the height it has in the first frame and, for
    ``"hands"``, the centroid of the hands its horizontal position.
    """
    template, hands = _contact_template()
    lowest, centre = [], []
    with torch.no_grad():
        for chunk in params.split(CONTACT_CHUNK):
            verts = template.pose(chunk.to(template.vertices.dtype)).double()
            lowest.append(verts[..., 1].amax(1))  # +y is down: the lowest point has the largest y
            centre.append(verts[:, hands].mean(1))
    low, mid = torch.cat(lowest), torch.cat(centre)
    shift = torch.zeros(params.shape[0], 3, dtype=params.dtype)
    shift[:, 1] = low[:1] - low
    if contact == "hands":
        shift[:, [0, 2]] = mid[:1, [0, 2]] - mid[:, [0, 2]]
    return shift


def _rotations(matrices: torch.Tensor) -> torch.Tensor:
    """Rotation matrices ``(N, 3, 3)`` to a continuous axis-angle sequence ``(N, 3)``."""
    return unwrap_axis_angle(matrix_to_axis_angle(matrices))


def _about(axis: int, angle_rad: torch.Tensor) -> torch.Tensor:
    """Rotations ``(N, 3, 3)`` by ``angle_rad (N,)`` about body axis ``axis`` (0 x, 1 y, 2 z)."""
    aa = torch.zeros(angle_rad.shape[0], 3, dtype=torch.float64)
    aa[:, axis] = angle_rad
    return axis_angle_to_matrix(aa)


def _both(angles: Angles, suffix: str, left: torch.Tensor, right: torch.Tensor) -> None:
    angles[f"left_{suffix}"] = left
    angles[f"right_{suffix}"] = right


def _lerp(a: float, b: float, s: torch.Tensor) -> torch.Tensor:
    return a + (b - a) * s


def _walk(t: torch.Tensor) -> _Built:
    phase = 2 * math.pi * t / WALK_PERIOD_S  # left leg swings forward while sin(phase) > 0
    a: Angles = {}
    for side, shift in (("left", 0.0), ("right", math.pi)):
        p = phase + shift
        a[f"{side}_hip_flex"] = WALK_HIP_MEAN_DEG + WALK_HIP_AMP_DEG * torch.sin(p)
        # Swing (hip moving forward) is where cos(p) > 0; the knee bends most early in it.
        swing = torch.cos(p + WALK_KNEE_PEAK_LEAD).clamp_min(0.0)
        a[f"{side}_knee_flex"] = WALK_KNEE_STANCE_DEG + WALK_KNEE_SWING_DEG * swing**2
        a[f"{side}_ankle_flex"] = WALK_ANKLE_AMP_DEG * torch.cos(p)
        arm = -torch.sin(p)  # the arm swings against the leg of its side
        a[f"{side}_shoulder_raise"] = torch.full_like(t, ARMS_DOWN_DEG)
        a[f"{side}_shoulder_flex"] = WALK_ARM_SWING_DEG * arm
        a[f"{side}_elbow_flex"] = WALK_ELBOW_MEAN_DEG + WALK_ELBOW_AMP_DEG * arm
    # Left arm forward (sin < 0) brings the left shoulder forward: a twist to the right (-).
    a["spine_twist"] = WALK_SPINE_TWIST_DEG * torch.sin(phase)
    a["spine_flex"] = torch.full_like(t, WALK_SPINE_LEAN_DEG)
    a["neck_twist"] = -0.5 * a["spine_twist"]  # the head keeps looking ahead
    bob = WALK_BOB_M * torch.sin(phase) ** 2  # lowest (+y) when the legs are furthest apart
    return _Built(a, bob)


def _wave(t: torch.Tensor) -> _Built:
    osc = torch.sin(2 * math.pi * t / WAVE_PERIOD_S)
    const = torch.ones_like(t)
    a: Angles = {
        "right_shoulder_raise": WAVE_RAISE_DEG * const,
        "right_shoulder_flex": WAVE_FLEX_DEG * const,
        "right_shoulder_twist": WAVE_TWIST_DEG * const,
        "right_elbow_flex": WAVE_ELBOW_MEAN_DEG + WAVE_ELBOW_AMP_DEG * osc,
        "right_wrist_flex": WAVE_WRIST_AMP_DEG * osc,
        "left_shoulder_raise": ARMS_DOWN_DEG * const,
        "left_elbow_flex": WALK_ELBOW_MEAN_DEG * const,
        "spine_bend": WAVE_LEAN_DEG * const,
        "neck_bend": -WAVE_HEAD_TILT_DEG * const,
        "neck_twist": -WAVE_HEAD_TILT_DEG * const,  # glance towards the waving hand
    }
    _both(a, "knee_flex", JACK_KNEE_STRAIGHT_DEG * const, JACK_KNEE_STRAIGHT_DEG * const)
    return _Built(a, torch.zeros_like(t))


def _jumping_jack(t: torch.Tensor) -> _Built:
    phase = 2 * math.pi * t / JACK_PERIOD_S
    opened = (1 - torch.cos(phase)) / 2  # 0 closed, 1 open
    airborne = torch.sin(phase).abs()  # the hops happen between the closed and open stances
    raise_deg = _lerp(ARMS_DOWN_DEG, JACK_ARMS_UP_DEG, opened)
    hip = _lerp(JACK_HIP_ABDUCT_CLOSED_DEG, JACK_HIP_ABDUCT_OPEN_DEG, opened)
    knee = _lerp(JACK_KNEE_LANDING_DEG, JACK_KNEE_STRAIGHT_DEG, airborne)
    a: Angles = {}
    _both(a, "shoulder_raise", raise_deg, raise_deg)
    elbow = torch.full_like(t, JACK_ELBOW_DEG)
    _both(a, "elbow_flex", elbow, elbow)
    _both(a, "hip_abduct", hip, hip)
    _both(a, "knee_flex", knee, knee)
    _both(a, "ankle_flex", -JACK_ANKLE_POINT_DEG * airborne, -JACK_ANKLE_POINT_DEG * airborne)
    return _Built(a, -JACK_HOP_M * airborne)


def _handstand(t: torch.Tensor) -> _Built:
    phase = 2 * math.pi * t / HANDSTAND_PERIOD_S
    const = torch.ones_like(t)
    a: Angles = {}
    _both(a, "shoulder_raise", HANDSTAND_ARMS_DEG * const, HANDSTAND_ARMS_DEG * const)
    _both(a, "wrist_flex", HANDSTAND_WRIST_DEG * const, HANDSTAND_WRIST_DEG * const)
    a["spine_flex"] = HANDSTAND_ARCH_DEG + HANDSTAND_ARCH_AMP_DEG * torch.sin(phase)
    a["neck_flex"] = HANDSTAND_NECK_DEG * const
    abduct = HANDSTAND_HIP_ABDUCT_DEG + HANDSTAND_HIP_ABDUCT_AMP_DEG * torch.sin(2 * phase)
    _both(a, "hip_abduct", abduct, abduct)
    scissor = HANDSTAND_SCISSOR_DEG * torch.sin(phase + 0.5)
    _both(a, "hip_flex", scissor, -scissor)
    knee = HANDSTAND_KNEE_DEG + HANDSTAND_KNEE_AMP_DEG * torch.cos(phase)
    _both(a, "knee_flex", knee, knee)
    _both(a, "ankle_flex", HANDSTAND_ANKLE_DEG * const, HANDSTAND_ANKLE_DEG * const)
    front, side = HANDSTAND_SWAY_DEG
    sway = (_about(0, torch.deg2rad(front * torch.sin(phase)))
            @ _about(2, torch.deg2rad(side * torch.sin(phase + 1.0))))
    inverted = _about(2, torch.full_like(t, math.pi))  # head down, still facing -z
    return _Built(a, torch.zeros_like(t), _rotations(sway @ inverted), "hands")


def _cartwheel(t: torch.Tensor) -> _Built:
    turn = 2 * math.pi * t / CARTWHEEL_PERIOD_S  # the left hand leads (+z turns +x to +y)
    const = torch.ones_like(t)
    inverted = (1 - torch.cos(turn)) / 2  # 0 upright, 1 upside down
    a: Angles = {}
    _both(a, "shoulder_raise", CARTWHEEL_ARMS_DEG * const, CARTWHEEL_ARMS_DEG * const)
    _both(a, "elbow_flex", CARTWHEEL_ELBOW_DEG * const, CARTWHEEL_ELBOW_DEG * const)
    abduct = CARTWHEEL_HIP_ABDUCT_DEG + CARTWHEEL_HIP_ABDUCT_AMP_DEG * inverted
    _both(a, "hip_abduct", abduct, abduct)
    _both(a, "knee_flex", CARTWHEEL_KNEE_DEG * const, CARTWHEEL_KNEE_DEG * const)
    _both(a, "ankle_flex", CARTWHEEL_ANKLE_DEG * const, CARTWHEEL_ANKLE_DEG * const)
    a["spine_bend"] = CARTWHEEL_BEND_DEG * torch.sin(turn)
    root = torch.zeros(t.shape[0], 3, dtype=torch.float64)
    root[:, 2] = turn  # continuous by construction
    return _Built(a, torch.zeros_like(t), root, "lowest")


def _floor_spin(t: torch.Tensor) -> _Built:
    spin = 2 * math.pi * t / FLOOR_SPIN_PERIOD_S
    legs = torch.sin(2 * math.pi * t / FLOOR_SPIN_LEG_PERIOD_S)
    const = torch.ones_like(t)
    a: Angles = {}
    flex = FLOOR_SPIN_HIP_FLEX_DEG + FLOOR_SPIN_HIP_FLEX_AMP_DEG * legs
    _both(a, "hip_flex", flex, flex)
    abduct = FLOOR_SPIN_HIP_ABDUCT_DEG + FLOOR_SPIN_HIP_ABDUCT_AMP_DEG * legs
    _both(a, "hip_abduct", abduct, abduct)
    _both(a, "knee_flex", FLOOR_SPIN_KNEE_DEG * const, FLOOR_SPIN_KNEE_DEG * const)
    _both(a, "ankle_flex", FLOOR_SPIN_ANKLE_DEG * const, FLOOR_SPIN_ANKLE_DEG * const)
    a["spine_flex"] = FLOOR_SPIN_SPINE_DEG * const
    a["neck_flex"] = FLOOR_SPIN_NECK_DEG * const
    _both(a, "shoulder_raise", FLOOR_SPIN_ARMS_DEG * const, FLOOR_SPIN_ARMS_DEG * const)
    _both(a, "shoulder_flex", FLOOR_SPIN_ARMS_BACK_DEG * const, FLOOR_SPIN_ARMS_BACK_DEG * const)
    _both(a, "elbow_flex", FLOOR_SPIN_ELBOW_DEG * const, FLOOR_SPIN_ELBOW_DEG * const)
    on_back = _about(0, torch.full_like(t, -math.pi / 2))  # front up (-y), head towards +z
    return _Built(a, torch.zeros_like(t), _rotations(_about(1, spin) @ on_back), "lowest")


_BUILDERS: dict[str, Callable[[torch.Tensor], _Built]] = {
    "walk": _walk,
    "wave": _wave,
    "jumping_jack": _jumping_jack,
    "handstand": _handstand,
    "cartwheel": _cartwheel,
    "floor_spin": _floor_spin,
}
