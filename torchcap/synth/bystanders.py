"""Bystanders of synthetic sequences: other people walking past the subject.

Each bystander is the subject's template scaled uniformly (:func:`scale_template`)
and dressed in colours unlike the subject's
(:func:`~torchcap.synth.appearance.bystander_appearance`). It walks the
procedural ``walk`` (in place) along a straight line across the image on the
floor plane of :func:`~torchcap.synth.scene.place_subject`, facing where it
goes, at its own speed, and turns back (ping-pong) out of view beyond the image
edges. Even-numbered bystanders walk in front of the subject (nearer the
camera), odd-numbered ones behind it, and bystander ``b`` passes the subject's
pelvis in the image at a time drawn in its own slot of the clip, so that the
crossings are staggered through the clip whatever its length.

Their randomness comes from ``np.random.default_rng([seed, 7])``, never from the
subject's generator, so adding bystanders changes nothing else in a sequence.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from torchcap.camera.camera import Camera
from torchcap.motion.procedural import WALK_PERIOD_S, procedural_motion
from torchcap.rig.template import Template
from torchcap.synth.appearance import Appearance, bystander_appearance
from torchcap.synth.scene import Placement, transform_params, view_rotation

MAX_BYSTANDERS = 8
SCALE_RANGE = (0.9, 1.1)
"""Uniform scale of the subject's template for a bystander."""
SPEED_RANGE_MPS = (1.0, 1.4)
FRONT_GAP_M = (0.7, 1.3)
"""A front bystander's path is this much nearer the camera than the subject's pelvis..."""
MIN_DEPTH_M = 1.2
"""...but no nearer the camera than this."""
BEHIND_GAP_M = (0.8, 2.0)
"""A bystander behind walks this much farther than the subject's pelvis..."""
WALL_CLEARANCE_M = 0.6
"""...and at least this far in front of the back wall."""
BODY_CLEARANCE_M = 0.35
"""Either way the path keeps this far (times the scale) from the subject's nearest
or farthest point over the clip, so that nobody walks through the subject."""
EXIT_MARGIN_M = 0.7
"""The path reaches this far (times the scale) beyond the image edge, out of view."""
CROSSING_JITTER = 0.25
"""The crossing time is drawn within ``±CROSSING_JITTER`` of the middle of its slot."""
SEED_STREAM = 7


@dataclasses.dataclass(frozen=True)
class Bystander:
    """One bystander, camera frame.

    Attributes:
        template: The scaled template (same topology as the subject's).
        look: Its colours and texture.
        params: Pose parameters of every frame, ``(N, 33)`` float64, camera frame.
        scale: Scale of the subject's template.
        front: Whether it walks nearer the camera than the subject.
        depth: Camera-frame depth of its path (pelvis), metres.
    """

    template: Template
    look: Appearance
    params: torch.Tensor
    scale: float
    front: bool
    depth: float

    def vertices(self, frames: slice | int) -> torch.Tensor:
        """Posed vertices of ``frames`` (an index: ``(V, 3)``, a slice: ``(n, V, 3)``), float32."""
        with torch.no_grad():
            return self.template.pose(self.params[frames].float())


def scale_template(template: Template, factor: float) -> Template:
    """``template`` scaled uniformly by ``factor`` about the pelvis (vertices and rest joints).

    Faces, skin weights and bind pose are kept, so poses mean the same; the
    vertex colours are dropped.
    """
    return Template(template.vertices.detach() * factor, template.faces,
                    type(template.skeleton)(template.skeleton.rest_joints.detach() * factor),
                    template.skin_weights, name=f"{template.name}-x{factor:.3f}",
                    max_influences=int(template.skinning.skin_indices.shape[1]),
                    bind_params=template.bind_params.detach())


def _fold(q: np.ndarray, half: float) -> tuple[np.ndarray, np.ndarray]:
    """Ping-pong in ``[-half, half]``: position and direction (``±1``) for unfolded ``q``."""
    m = np.mod(q + half, 4.0 * half)
    forward = m <= 2.0 * half
    return np.where(forward, m, 4.0 * half - m) - half, np.where(forward, 1.0, -1.0)


def _crossing_q(x: float, direction: float, half: float) -> float:
    """The unfolded coordinate at which :func:`_fold` is at ``x`` going ``direction``."""
    return x if direction > 0 else 2.0 * half - x


def _floor_y(template: Template, fps: float) -> float:
    """Body-frame height (``+y`` down) of the soles' lowest point over one stride."""
    stride = procedural_motion(max(2, round(WALK_PERIOD_S * fps)), fps, "walk")
    with torch.no_grad():
        return float(template.pose(stride.to(template.vertices.dtype))[..., 1].max())


def _walk_params(n: int, fps: float, offset: int) -> torch.Tensor:
    """The procedural walk ``(n, 33)`` float64, started ``offset`` frames into it."""
    return procedural_motion(n + offset, fps, "walk", dtype=torch.float64)[offset:]


@dataclasses.dataclass(frozen=True)
class _Draw:
    """One bystander's random choices."""

    scale: float
    speed: float  # m/s
    direction: float  # +1 towards +x at the crossing, -1 towards -x
    gap: float  # metres nearer (front) or farther (behind) than the subject's pelvis
    t_cross: float  # seconds: when it passes the subject's pelvis in the image
    offset: int  # frames into the walk cycle
    look_seed: int


def _draws(rng: np.random.Generator, count: int, duration: float, fps: float) -> list[_Draw]:
    """The random choices of ``count`` bystanders; crossing ``b`` in slot ``order[b]``."""
    order = rng.permutation(count)
    out = []
    for b in range(count):
        scale = float(rng.uniform(*SCALE_RANGE))
        speed = float(rng.uniform(*SPEED_RANGE_MPS))
        direction = 1.0 if rng.random() < 0.5 else -1.0
        gap_front = float(rng.uniform(*FRONT_GAP_M))
        gap_behind = float(rng.uniform(*BEHIND_GAP_M))
        slot = order[b] + 0.5 + rng.uniform(-CROSSING_JITTER, CROSSING_JITTER)
        offset = int(rng.integers(max(1, round(WALK_PERIOD_S * fps))))
        out.append(_Draw(scale, speed, direction, gap_front if b % 2 == 0 else gap_behind,
                         duration * slot / count, offset, int(rng.integers(2**31))))
    return out


def _depth(front: bool, draw: _Draw, pelvis_z: float, subject_depths: tuple[float, float],
           wall_depth: float) -> float:
    """Camera-frame depth of a bystander's path: in front of or behind the subject."""
    clear = BODY_CLEARANCE_M * draw.scale
    if front:
        return max(min(pelvis_z - draw.gap, subject_depths[0] - clear), MIN_DEPTH_M)
    return min(max(pelvis_z + draw.gap, subject_depths[1] + clear), wall_depth - WALL_CLEARANCE_M)


def _walker(person: Template, x: np.ndarray, heading: np.ndarray, depth: float,
            placement: Placement, pitch_deg: float, fps: float, offset: int) -> torch.Tensor:
    """Pose parameters ``(N, 33)``: the walk along ``x (N,)`` at ``depth``, facing ``heading``.

    The body frame's floor (its soles' lowest point over a stride) lands on the
    floor plane ``normal . p = offset`` of ``placement``.
    """
    n = x.shape[0]
    normal = placement.floor_normal
    height = (placement.floor_offset - _floor_y(person, fps) - normal[2] * depth) / normal[1]
    params = _walk_params(n, fps, offset)
    turned = torch.empty_like(params)
    for sign in (1.0, -1.0):  # facing +x (yaw -90) or -x (yaw +90), on the tilted floor
        rows = torch.from_numpy(heading == sign)
        if bool(rows.any()):
            rot = view_rotation(-90.0 * sign, pitch_deg)
            turned[rows] = transform_params(params[rows], rot, torch.zeros(3, dtype=torch.float64))
    turned[:, 0:3] += torch.tensor(np.stack([x, np.full(n, height), np.full(n, depth)], 1))
    return turned


def make_bystanders(
    template: Template,
    count: int,
    camera: Camera,
    placement: Placement,
    pitch_deg: float,
    subject_joints3d: torch.Tensor,
    subject_depths: tuple[float, float],
    fps: float,
    seed: int,
    avoid: np.ndarray,
) -> list[Bystander]:
    """Bystanders walking past the subject (see the module docstring).

    Args:
        template: The subject's template.
        count: Number of bystanders, ``0..MAX_BYSTANDERS``.
        camera: The camera.
        placement: The subject's placement (floor plane, back wall).
        pitch_deg: The camera's downward pitch (the floor's tilt).
        subject_joints3d: The subject's joints, camera frame, ``(N, 16, 3)``.
        subject_depths: Nearest and farthest depth of the subject's surface over the clip.
        fps: Frame rate.
        seed: The sequence's seed.
        avoid: Colours ``(K, 3)`` the bystanders' clothes must differ from.

    Returns:
        ``count`` :class:`Bystander` s, each with ``N`` frames.
    """
    n = subject_joints3d.shape[0]
    fx, cx = float(camera.K[0, 0]), float(camera.K[0, 2])
    half_view = max(cx + 0.5, camera.width - 0.5 - cx) / fx  # half-width per metre of depth
    times = np.arange(n) / fps
    out = []
    draws = _draws(np.random.default_rng([seed, SEED_STREAM]), count, n / fps, fps)
    for b, draw in enumerate(draws):
        pelvis = subject_joints3d[min(n - 1, max(0, round(draw.t_cross * fps))), 0].double()
        front = b % 2 == 0
        depth = _depth(front, draw, float(pelvis[2]), subject_depths, placement.wall_depth)
        x_cross = float(pelvis[0]) / float(pelvis[2]) * depth  # on the ray through the pelvis
        half = half_view * depth + EXIT_MARGIN_M * draw.scale
        x, heading = _fold(_crossing_q(x_cross, draw.direction, half)
                           + draw.speed * (times - draw.t_cross), half)
        person = scale_template(template, draw.scale)
        params = _walker(person, x, heading, depth, placement, pitch_deg, fps, draw.offset)
        out.append(Bystander(template=person, look=bystander_appearance(person, draw.look_seed,
                                                                        avoid),
                             params=params, scale=draw.scale, front=front, depth=depth))
    return out
