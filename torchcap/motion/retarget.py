"""Retarget a BVH clip onto torchcap's skeleton by fitting the 33 pose parameters.

BVH skeletons differ from torchcap's in proportions, rest pose and joint
placement, so positions are not copied. Instead every frame's pose parameters
are fitted, within the joint limits, so that torchcap's bones point where the
clip's bones point:

* the 10 limb and trunk bones (pelvis-spine-neck-head, shoulder-elbow-wrist,
  hip-knee-ankle) match the direction of the mapped BVH points;
* the hip line and the shoulder line match (pelvis and thorax orientation);
* *tips* (top of the head, hands, feet) give the head, wrist and ankle angles;
* a weak prior pulls the joint angles towards zero, which settles what the
  joints do not show (twist of a straight limb).

Residuals of a direction are weighted by a length in metres (the bone's length,
or :data:`AXIS_WEIGHT_M`), so the cost reads as joint-position error. The root
translation is the clip's pelvis scaled by the ratio of torchcap's leg length to
the clip's, so that steps and foot contacts keep their size. All frames are
solved at once, as a batch of independent problems, with
:func:`torchcap.solve.levenberg_marquardt`.

The clip's axes are found from its rest pose (up: pelvis to head; left: right
hip to left hip) and turned into torchcap's body frame (``+x`` the actor's left,
``+y`` down, ``+z`` back).
"""

from __future__ import annotations

import copy
import dataclasses
import math
import os
from pathlib import Path

import numpy as np
import torch

from torchcap.errors import ConfigError, RigError
from torchcap.functional.kinematics_jacobian import joints_jacobian
from torchcap.geometry.rotations import matrix_to_axis_angle
from torchcap.io._rigmap import (
    JointSource,
    check_format,
    check_keys,
    joint_positions,
    parse_joint_source,
    parse_joint_sources,
    read_yaml,
    source_position,
)
from torchcap.io.bvh import END_SUFFIX, BvhClip, bvh_points, rest_points
from torchcap.paths import configs_dir
from torchcap.rig.joints import JOINT_INDEX, NUM_PARAMS, NUM_ROOT_PARAMS, PARAM_NAMES
from torchcap.rig.skeleton import Skeleton
from torchcap.solve import levenberg_marquardt

MAPPING_FORMAT = "torchcap-bvh-mapping"
DEFAULT_MAPPING = "bvh_cmu.yaml"

BONES: tuple[tuple[str, str], ...] = (
    ("pelvis", "spine"),
    ("spine", "neck"),
    ("neck", "head"),
    ("left_shoulder", "left_elbow"),
    ("left_elbow", "left_wrist"),
    ("right_shoulder", "right_elbow"),
    ("right_elbow", "right_wrist"),
    ("left_hip", "left_knee"),
    ("left_knee", "left_ankle"),
    ("right_hip", "right_knee"),
    ("right_knee", "right_ankle"),
)
"""Bones whose directions are matched (parent joint, child joint)."""

AXES: tuple[tuple[str, str], ...] = (("right_hip", "left_hip"), ("right_shoulder", "left_shoulder"))
"""Lines across the body whose directions are matched (pelvis and thorax orientation)."""

TIP_JOINTS: tuple[str, ...] = ("head", "left_wrist", "right_wrist", "left_ankle", "right_ankle")
"""Joints that may carry a tip: a point beyond them giving their orientation."""

AXIS_WEIGHT_M = 0.2
"""Weight (metres) of the direction residuals of the hip and shoulder lines."""

PRIOR_WEIGHT = 0.02
"""Weight (metres per radian) of the prior pulling joint angles towards zero."""

TIP_WEIGHTS_M = {"head": 0.2, "left_wrist": 0.05, "right_wrist": 0.05, "left_ankle": 0.1,
                 "right_ankle": 0.1}
"""Weight (metres) of each tip's direction residual: low for the hands (one wrist
hinge cannot follow every hand direction) and the feet (toe-out is hip twist)."""

START_POSES: tuple[dict[str, float], ...] = (
    {},
    {"left_shoulder_raise": -80.0, "right_shoulder_raise": -80.0,
     "left_elbow_flex": 20.0, "right_elbow_flex": 20.0},
)
"""Starting joint angles (degrees) tried for every frame: the T-pose and arms at the sides."""

PROPAGATION_ROUNDS = 60
RESTART_RATIO = 1.2
RESTART_MARGIN = 1e-5
"""A frame restarts from its neighbours' solutions when its cost exceeds
``RESTART_RATIO * (lower neighbour cost) + RESTART_MARGIN`` (cost in m^2) and a
neighbour changed in the last round; a bad stretch of frames shrinks by one
frame at each end per round."""

LM_ITERATIONS = 60


@dataclasses.dataclass(frozen=True)
class BvhMapping:
    """How a BVH skeleton's named points give torchcap's joints.

    Attributes:
        joints: A :class:`~torchcap.io._rigmap.JointSource` for each of the 16 joints.
        tips: Sources of the tips, keyed by a name of :data:`TIP_JOINTS`.
        source: File name for messages.
    """

    joints: dict[str, JointSource]
    tips: dict[str, JointSource]
    source: str


def default_mapping_path() -> Path:
    """``configs/rigs/bvh_cmu.yaml``: the mapping for CMU mocap BVH files."""
    return configs_dir() / "rigs" / DEFAULT_MAPPING


def load_bvh_mapping(path: str | os.PathLike[str] | None = None) -> BvhMapping:
    """Read a BVH mapping file (default :func:`default_mapping_path`).

    Raises:
        InputFileError: If the file is missing or not YAML.
        RigError: If its contents are invalid.
    """
    p = Path(path) if path is not None else default_mapping_path()
    data = read_yaml(p, "BVH mapping file")
    where = p.name
    check_keys(data, ("format", "version", "joints", "tips"), where)
    check_format(data, MAPPING_FORMAT, where)
    joints = parse_joint_sources(data.get("joints"), where)
    tips_table = data.get("tips") or {}
    if not isinstance(tips_table, dict):
        raise RigError(f"{where}: 'tips' must map joint names to BVH points, "
                       f"got {type(tips_table).__name__}")
    tips: dict[str, JointSource] = {}
    for name, spec in tips_table.items():
        if name not in TIP_JOINTS:
            raise RigError(f"{where}: tip {name!r} is not one of {', '.join(TIP_JOINTS)}")
        tips[name] = parse_joint_source(spec, where, name)
    for name, src in list(joints.items()) + list(tips.items()):
        if any(src.offset):
            raise RigError(f"{where}: {name!r} has an offset; BVH mappings take none (the "
                           "clip's units are unknown)")
    return BvhMapping(joints=joints, tips=tips, source=where)


def map_points(clip: BvhClip, points: np.ndarray,
               mapping: BvhMapping) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """The 16 torchcap joints and the tips from a clip's named points.

    Args:
        clip: The clip (for its point names).
        points: Positions of its named points, shape ``(..., P, 3)``.
        mapping: The mapping.

    Returns:
        ``(joints (..., 16, 3), {tip: (..., 3)})`` in the clip's units and axes.

    Raises:
        RigError: If the mapping names points the clip does not have.
    """
    index = {n: i for i, n in enumerate(clip.names)}
    needed = [(j, n) for j, s in list(mapping.joints.items()) + list(mapping.tips.items())
              for n in s.names]
    missing = [(j, n) for j, n in needed if n not in index]
    if missing:
        listed = ", ".join(f"{n!r} (for {j})" for j, n in missing[:4])
        more = f" and {len(missing) - 4} more" if len(missing) > 4 else ""
        have = ", ".join(n for n in clip.names if not n.endswith(END_SUFFIX))
        raise RigError(f"{clip.source}: its joints cannot be mapped with {mapping.source}: no "
                       f"{listed}{more}; the clip has {have}; pass a mapping for this skeleton "
                       "with --bvh-map FILE (see configs/rigs/bvh_cmu.yaml)")
    def lookup(name: str) -> np.ndarray | None:
        return points[..., index[name], :] if name in index else None

    joints = joint_positions(mapping.joints, lookup, clip.source)
    tips = {n: source_position(s, lookup, clip.source, n) for n, s in mapping.tips.items()}
    return joints, tips


def _unit(v: np.ndarray, what: str, where: str) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    if not bool((n > 1e-9).all()):
        raise RigError(f"{where}: the mapped {what} has zero length in the rest pose; "
                       "check the BVH mapping")
    return v / n


def body_rotation(rest_joints: np.ndarray, where: str = "bvh") -> np.ndarray:
    """Rotation ``(3, 3)`` from a clip's axes to torchcap's body frame.

    Found from the mapped rest joints: up is pelvis to head, left is right hip
    to left hip (made orthogonal to up).
    """
    up = _unit(rest_joints[JOINT_INDEX["head"]] - rest_joints[JOINT_INDEX["pelvis"]],
               "pelvis-to-head line", where)
    left = rest_joints[JOINT_INDEX["left_hip"]] - rest_joints[JOINT_INDEX["right_hip"]]
    left = _unit(left - (left @ up) * up, "hip line", where)
    down = -up
    back = np.cross(left, down)
    return np.stack([left, down, back])


def _tip_vectors(rest_joints: np.ndarray, rest_tips: dict[str, np.ndarray],
                 where: str) -> dict[str, np.ndarray]:
    """Each tip's direction in its joint's frame when that joint's angles are zero.

    The head and the hands continue their parent bone (neck-head, elbow-wrist);
    a foot keeps the angle its rest pose makes with the shank, pointing forward.
    """
    out: dict[str, np.ndarray] = {}
    for name in rest_tips:
        if name == "head":
            out[name] = np.array([0.0, -1.0, 0.0])
        elif name.endswith("wrist"):
            out[name] = np.array([1.0 if name.startswith("left") else -1.0, 0.0, 0.0])
        else:
            side = name.split("_")[0]
            shank = _unit(rest_joints[JOINT_INDEX[name]] - rest_joints[JOINT_INDEX[f"{side}_knee"]],
                          f"{side} shank", where)
            foot = _unit(rest_tips[name] - rest_joints[JOINT_INDEX[name]], f"{side} foot", where)
            angle = math.acos(float(np.clip(shank @ foot, -1.0, 1.0)))
            out[name] = np.array([0.0, math.cos(angle), -math.sin(angle)])
    return out


@dataclasses.dataclass(frozen=True)
class Retargeted:
    """A retargeted motion.

    Attributes:
        params: Pose parameters, shape ``(N, 33)``, body frame, metres (float64).
        fps: Frame rate.
        times: Time of each frame in the clip, seconds, shape ``(N,)``.
        rms_m: Per-frame RMS of the weighted direction residuals, metres, ``(N,)``.
        scale: Metres per clip unit used for the root translation.
    """

    params: torch.Tensor
    fps: float
    times: np.ndarray
    rms_m: np.ndarray
    scale: float


def available_frames(clip: BvhClip, fps: float) -> int:
    """How many frames at ``fps`` the clip covers (its first to last frame)."""
    return int(math.floor(clip.duration * fps + 1e-6)) + 1


def resample(points: np.ndarray, clip_fps: float, times: np.ndarray) -> np.ndarray:
    """Linear interpolation in time of ``points (F, ...)`` at ``times`` (seconds)."""
    f = points.shape[0]
    pos = np.clip(times * clip_fps, 0.0, f - 1)
    i0 = np.floor(pos).astype(np.int64)
    i1 = np.minimum(i0 + 1, f - 1)
    w = (pos - i0).reshape((-1,) + (1,) * (points.ndim - 1))
    return points[i0] * (1.0 - w) + points[i1] * w


def _leg_length(joints: np.ndarray) -> float:
    total = 0.0
    for side in ("left", "right"):
        h, k, a = (joints[JOINT_INDEX[f"{side}_{n}"]] for n in ("hip", "knee", "ankle"))
        total += float(np.linalg.norm(k - h) + np.linalg.norm(a - k))
    return total / 2.0


def _initial_root(joints: np.ndarray) -> np.ndarray:
    """Axis-angle ``(N, 3)`` turning the rest pelvis frame onto each frame's pelvis."""
    up = joints[:, JOINT_INDEX["spine"]] - joints[:, JOINT_INDEX["pelvis"]]
    left = joints[:, JOINT_INDEX["left_hip"]] - joints[:, JOINT_INDEX["right_hip"]]
    down = -up / np.linalg.norm(up, axis=-1, keepdims=True).clip(1e-9)
    left = left - (left * down).sum(-1, keepdims=True) * down
    left = left / np.linalg.norm(left, axis=-1, keepdims=True).clip(1e-9)
    back = np.cross(left, down)
    rot = np.stack([left, down, back], axis=-1)  # columns: where the rest x, y, z go
    return matrix_to_axis_angle(torch.from_numpy(rot)).numpy()


def unwrap_axis_angle(aa: torch.Tensor) -> torch.Tensor:
    """Make a sequence of axis-angle vectors ``(N, 3)`` continuous.

    ``v`` and ``v - 2 pi v/|v|`` are the same rotation; each frame picks the
    equivalent closest to the previous frame, so that no 2 pi jumps remain.
    """
    out = aa.clone()
    for i in range(1, out.shape[0]):
        v = out[i]
        n = float(v.norm())
        if n < 1e-9:
            continue
        axis = v / n
        best, best_d = v, float((v - out[i - 1]).norm())
        for k in (-2, -1, 1, 2):
            cand = axis * (n + 2.0 * math.pi * k)
            d = float((cand - out[i - 1]).norm())
            if d < best_d - 1e-12:
                best, best_d = cand, d
        out[i] = best
    return out


def fit_directions(
    skeleton: Skeleton,
    joints: np.ndarray,
    tips: dict[str, np.ndarray],
    tip_vectors: dict[str, np.ndarray],
    *,
    starts: tuple[dict[str, float], ...] = START_POSES,
    rounds: int = PROPAGATION_ROUNDS,
    max_iterations: int = LM_ITERATIONS,
    ftol: float = 1e-6,
) -> tuple[torch.Tensor, np.ndarray]:
    """Fit root rotation and joint angles to bone directions, frame by frame.

    Args:
        skeleton: torchcap's skeleton (bone lengths weight the residuals).
        joints: Target joints in the body frame, shape ``(N, 16, 3)``, any units.
        tips: Target tip points, ``{name: (N, 3)}``.
        tip_vectors: Each tip's direction in its joint frame at zero angles.
        starts: Starting joint angles (degrees by name) tried for every frame.
        rounds: Rounds of restarts from neighbouring frames' solutions.
        max_iterations: Levenberg-Marquardt iterations per solve.
        ftol: Relative cost decrease that ends a solve.

    Returns:
        ``(params (N, 33) float64 with zero root translation, rms (N,) metres)``.
    """
    dt = torch.float64
    n = joints.shape[0]
    tj = torch.from_numpy(np.ascontiguousarray(joints)).to(dt)
    rest = skeleton.rest_joints.to(dt)

    def unit(v: torch.Tensor) -> torch.Tensor:
        return v / v.norm(dim=-1, keepdim=True).clamp_min(1e-12)

    pairs = BONES + AXES
    a_idx = torch.tensor([JOINT_INDEX[a] for a, _ in pairs])
    b_idx = torch.tensor([JOINT_INDEX[b] for _, b in pairs])
    weights = [float((rest[JOINT_INDEX[b]] - rest[JOINT_INDEX[a]]).norm()) for a, b in BONES]
    weights += [AXIS_WEIGHT_M] * len(AXES)
    w_pairs = torch.tensor(weights, dtype=dt)[:, None]
    target_dirs = unit(tj[:, b_idx] - tj[:, a_idx])  # (N, P, 3)
    tip_names = list(tips)
    tip_joint = torch.tensor([JOINT_INDEX[t] for t in tip_names], dtype=torch.long)
    tip_local = torch.tensor(np.array([tip_vectors[t] for t in tip_names]).reshape(-1, 3),
                             dtype=dt)
    w_tips = torch.tensor([TIP_WEIGHTS_M[t] for t in tip_names], dtype=dt)[:, None]
    tip_target = (unit(torch.stack([torch.from_numpy(tips[t]).to(dt) for t in tip_names], 1)
                       - tj[:, tip_joint]) if tip_names else tj.new_zeros(n, 0, 3))

    def residual(x: torch.Tensor, dirs: torch.Tensor, tip_t: torch.Tensor) -> torch.Tensor:
        params = torch.cat([x.new_zeros(x.shape[0], 3), x], -1)
        fk = skeleton.forward_kinematics(params, check=False)
        ours = unit(fk.joints[:, b_idx] - fk.joints[:, a_idx])
        res = [((ours - dirs) * w_pairs).flatten(1)]
        if tip_names:
            rot = fk.transforms[:, tip_joint, :3, :3]
            tip_dir = (rot @ tip_local[:, :, None])[..., 0]
            res.append(((tip_dir - tip_t) * w_tips).flatten(1))
        res.append(PRIOR_WEIGHT * x[:, 3:])
        return torch.cat(res, -1)

    def jacobian(x: torch.Tensor, dirs: torch.Tensor, tip_t: torch.Tensor) -> torch.Tensor:
        """Analytic Jacobian of ``residual`` without tips: d unit(v) = (I - u u^T) dv / |v|."""
        params = torch.cat([x.new_zeros(x.shape[0], 3), x], -1)
        joints, dj = joints_jacobian(params, skeleton.rest_joints.to(x), skeleton._parents,
                                     skeleton.dof_axes, skeleton._dof_joint)
        dj = dj[..., 3:]  # (N, 16, 3, 30): the translation is not a variable here
        v = joints[:, b_idx] - joints[:, a_idx]
        norm = v.norm(dim=-1, keepdim=True).clamp_min(1e-12)
        u = v / norm
        dv = dj[:, b_idx] - dj[:, a_idx]  # (N, P, 3, 30)
        du = (dv - u[..., None] * (u[..., None] * dv).sum(-2, keepdim=True)) / norm[..., None]
        rows = (du * w_pairs[..., None]).flatten(1, 2)
        prior = torch.zeros(x.shape[0], x.shape[1] - 3, x.shape[1], dtype=x.dtype)
        prior[:, :, 3:] = PRIOR_WEIGHT * torch.eye(x.shape[1] - 3, dtype=x.dtype)
        return torch.cat([rows, prior], 1)

    lower = skeleton.lower.to(dt)[3:]
    upper = skeleton.upper.to(dt)[3:]

    def solve(x0: torch.Tensor, rows: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        result = levenberg_marquardt(residual, x0, lower=lower, upper=upper,
                                     args=(target_dirs[rows], tip_target[rows]),
                                     config={"max_iterations": max_iterations, "ftol": ftol},
                                     jacobian=None if tip_names else jacobian)
        return result.x, result.cost

    # Several starts per frame (arms at the sides or in the T-pose), the best kept;
    # then frames whose cost stands above their neighbours' restart from the
    # neighbours' solutions, so that no frame stays in a local minimum its
    # neighbours escaped.
    root = torch.from_numpy(_initial_root(joints)).to(dt)
    x0s = []
    for start in starts:
        x0 = torch.zeros(n, NUM_PARAMS - 3, dtype=dt)
        x0[:, :3] = root
        for name, deg in start.items():
            x0[:, PARAM_NAMES.index(name) - 3] = math.radians(deg)
        x0s.append(x0)
    everything = torch.arange(n)
    xs, costs = solve(torch.cat(x0s), everything.repeat(len(x0s)))
    best = costs.reshape(len(x0s), n).argmin(0)
    pick = best * n + everything
    x, cost = xs[pick], costs[pick]
    changed = torch.ones(n, dtype=torch.bool)
    for _ in range(rounds):
        prev = torch.cat([cost[:1], cost[:-1]])
        nxt = torch.cat([cost[1:], cost[-1:]])
        near = changed | torch.cat([changed[:1], changed[:-1]]) | torch.cat([changed[1:],
                                                                              changed[-1:]])
        suspects = torch.nonzero(near & (cost > RESTART_RATIO * torch.minimum(prev, nxt)
                                         + RESTART_MARGIN)).flatten()
        if suspects.numel() == 0:
            break
        before = (suspects - 1).clamp(min=0)
        after = (suspects + 1).clamp(max=n - 1)
        cand_x, cand_c = solve(torch.cat([x[before], x[after]]), suspects.repeat(2))
        cand_c = cand_c.reshape(2, -1)
        which = cand_c.argmin(0)
        c_best = cand_c.gather(0, which[None])[0]
        x_best = cand_x.reshape(2, -1, x.shape[1])[which, torch.arange(suspects.numel())]
        better = c_best < cost[suspects]
        if not bool(better.any()):
            break
        changed = torch.zeros(n, dtype=torch.bool)
        changed[suspects[better]] = True
        x[suspects[better]] = x_best[better]
        cost[suspects[better]] = c_best[better]
    with torch.no_grad():
        r = residual(x, target_dirs, tip_target)[:, : -(NUM_PARAMS - NUM_ROOT_PARAMS)]
    per = r.reshape(n, -1, 3).norm(dim=-1)
    rms = per.pow(2).mean(-1).sqrt().numpy()
    params = torch.cat([x.new_zeros(n, 3), x], -1)
    params[:, 3:6] = unwrap_axis_angle(params[:, 3:6])
    return params, rms


def retarget_bvh(
    clip: BvhClip,
    skeleton: Skeleton,
    fps: float,
    num_frames: int | None = None,
    mapping: BvhMapping | None = None,
) -> Retargeted:
    """Retarget a BVH clip onto ``skeleton`` at ``fps``.

    Args:
        clip: The parsed clip.
        skeleton: torchcap's skeleton of the actor.
        fps: Output frame rate; the clip is resampled (linear in time).
        num_frames: Frames to produce from the clip's start (default: all it covers).
        mapping: How the clip's joints give torchcap's (default: CMU mapping).

    Returns:
        The :class:`Retargeted` motion, body frame: the clip's first pelvis
        position sits at the origin horizontally, the height kept.

    Raises:
        RigError: If the clip's joints cannot be mapped.
        ConfigError: If ``fps`` or ``num_frames`` is out of range.
    """
    mapping = mapping or load_bvh_mapping()
    if skeleton.rest_joints.device.type != "cpu":  # the fit runs on the CPU; leave the caller's
        skeleton = copy.deepcopy(skeleton).cpu()
    if not (isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0):
        raise ConfigError(f"fps must be a positive number, got {fps!r}")
    have = available_frames(clip, fps)
    if num_frames is None:
        num_frames = have
    if isinstance(num_frames, bool) or not isinstance(num_frames, int) \
            or not 1 <= num_frames <= have:
        raise ConfigError(f"--frames {num_frames} is out of range: {clip.source} "
                          f"({clip.duration:.2f} s) gives 1 to {have} frames at {fps:g} fps")
    rest_j, rest_t = map_points(clip, rest_points(clip), mapping)
    rot = body_rotation(rest_j, clip.source)
    times = np.arange(num_frames, dtype=np.float64) / fps
    pts = resample(bvh_points(clip), clip.fps, times) @ rot.T
    joints, tips = map_points(clip, pts, mapping)
    rest_j, rest_t = rest_j @ rot.T, {k: v @ rot.T for k, v in rest_t.items()}
    scale = _leg_length(skeleton.rest_joints.double().numpy()) / max(_leg_length(rest_j), 1e-12)
    params, rms = fit_directions(skeleton, joints, tips, _tip_vectors(rest_j, rest_t,
                                                                      clip.source))
    root = joints[:, JOINT_INDEX["pelvis"]] * scale
    root[:, [0, 2]] -= root[0, [0, 2]]
    params[:, :3] = torch.from_numpy(root)
    return Retargeted(params=params, fps=float(fps), times=times, rms_m=rms, scale=float(scale))
