"""Synthetic ground-truth sequences rendered through a known camera.

A template is driven by real (BVH) or procedural motion and dressed in known
cloth motion.
:func:`synthesize` writes into a folder (formats in docs/formats.md):

* ``video.mp4``: the rendered frames (mp4v);
* ``template.npz``: the undeformed rig to give the tracker (``Template.save``);
* ``camera.json``: the intrinsics (``Camera.save``);
* ``gt.npz``: the pose, joints (3D and 2D), vertices with the cloth motion,
  faces, bit-packed silhouettes and the camera matrix of every frame.

``root_rotation_deg`` turns the whole motion in the body frame before it is
placed (e.g. upside down). ``bystanders`` adds people walking past the subject
(:mod:`torchcap.synth.bystanders`), in front of it and behind it; they are
z-buffered with the subject, the silhouettes are the subject's visible pixels
and ``gt.npz`` also holds the bystanders' poses and visibility.

Everything is deterministic for a given seed: the viewing direction, light,
colours, background, bystanders and sensor noise all derive from it.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import numbers
import os
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch

from torchcap.atomic import atomic_path
from torchcap.camera.camera import Camera
from torchcap.errors import ConfigError, InputFileError
from torchcap.geometry.rotations import axis_angle_to_matrix
from torchcap.io.bvh import read_bvh
from torchcap.io.masks import pack_masks
from torchcap.io.video import open_video_writer
from torchcap.motion.procedural import MOTION_KINDS, procedural_motion
from torchcap.motion.retarget import load_bvh_mapping, retarget_bvh
from torchcap.render.rasterize import Fragments, projected_box, rasterize
from torchcap.render.shading import shade
from torchcap.rig.joints import JOINT_NAMES, PARAM_NAMES
from torchcap.rig.skeleton import Skeleton
from torchcap.rig.template import Template
from torchcap.synth.appearance import Appearance, clothing_appearance, region_colors
from torchcap.synth.bystanders import MAX_BYSTANDERS, Bystander, make_bystanders
from torchcap.synth.cloth import CLOTH_LEVELS, cloth_offsets
from torchcap.synth.scene import (
    Lighting,
    check_size,
    photo_background,
    place_subject,
    procedural_background,
    random_lighting,
    transform_params,
)

DEFAULT_SIZE = (854, 480)
DEFAULT_FPS = 30.0
DEFAULT_FOV_DEG = 50.0
DEFAULT_PROCEDURAL_FRAMES = 90
DEFAULT_NOISE = 0.01
"""Sensor noise: standard deviation of Gaussian noise on ``[0, 1]`` intensities."""

YAW_RANGE_DEG = 40.0
PITCH_RANGE_DEG = (0.0, 12.0)
"""The seed draws the viewing yaw in ``±YAW_RANGE_DEG`` about the actor's initial
front and the camera's downward pitch in ``PITCH_RANGE_DEG``."""

BLUR_SHUTTER = 0.5
"""Motion blur: the shutter is open for this fraction of the frame interval."""

MAX_FRAMES = 10000


@dataclasses.dataclass(frozen=True)
class SynthOptions:
    """Options of :func:`synthesize` (the ``torchcap synth`` flags).

    Attributes:
        bvh: BVH clip driving the motion; ``None`` for a procedural motion.
        bvh_map: Mapping of the BVH's joints (default configs/rigs/bvh_cmu.yaml).
        motion: Procedural motion kind when there is no BVH.
        frames: Number of frames (default: the whole clip, or 90 procedural).
        fps: Frame rate of the output.
        size: ``(W, H)`` in pixels.
        cloth: Cloth level, one of ``none``, ``loose``, ``skirt``.
        background: A photo for the background; ``None`` for a procedural room.
        seed: Random seed.
        fov_deg: Horizontal field of view, degrees.
        noise: Sensor noise standard deviation (intensities in ``[0, 1]``).
        motion_blur: Sub-frames averaged per frame (1: no blur).
        yaw_deg: Viewing yaw about the actor's initial front (default from the seed).
        pitch_deg: Downward camera pitch (default from the seed).
        root_rotation_deg: Axis-angle ``(rx, ry, rz)`` in degrees, body frame
            (``+x`` the actor's left, ``+y`` down, ``+z`` back), turning the whole
            motion about the body-frame origin before it is placed; ``None``: no
            turn. The viewing yaw is still taken from the actor's front *before*
            the turn, so the turn shows as such (``0,90,0`` with ``yaw_deg=0``
            shows the actor side-on; ``0,0,180`` upside down, facing the camera).
        bystanders: Number of other people walking past, ``0..8``.
    """

    bvh: str | None = None
    bvh_map: str | None = None
    motion: str = "walk"
    frames: int | None = None
    fps: float = DEFAULT_FPS
    size: tuple[int, int] = DEFAULT_SIZE
    cloth: str = "loose"
    background: str | None = None
    seed: int = 0
    fov_deg: float = DEFAULT_FOV_DEG
    noise: float = DEFAULT_NOISE
    motion_blur: int = 1
    yaw_deg: float | None = None
    pitch_deg: float | None = None
    root_rotation_deg: tuple[float, float, float] | None = None
    bystanders: int = 0

    def check(self) -> None:
        """Raise :class:`ConfigError` on an out-of-range option."""
        check_size(self.size)
        if self.frames is not None and (isinstance(self.frames, bool) or not isinstance(
                self.frames, int) or not 1 <= self.frames <= MAX_FRAMES):
            raise ConfigError(f"--frames {self.frames} is out of range; use 1..{MAX_FRAMES}")
        if not (math.isfinite(self.fps) and 1.0 <= self.fps <= 240.0):
            raise ConfigError(f"--fps {self.fps:g} is out of range; use 1..240")
        if self.cloth not in CLOTH_LEVELS:
            raise ConfigError(f"--cloth {self.cloth!r} is unknown; choose one of "
                              f"{', '.join(CLOTH_LEVELS)}")
        if self.bvh is None and self.motion not in MOTION_KINDS:
            raise ConfigError(f"--motion {self.motion!r} is unknown; choose one of "
                              f"{', '.join(MOTION_KINDS)}")
        if not (math.isfinite(self.fov_deg) and 10.0 <= self.fov_deg <= 120.0):
            raise ConfigError(f"--fov {self.fov_deg:g} is out of range; use 10..120 degrees")
        if not (math.isfinite(self.noise) and 0.0 <= self.noise <= 0.5):
            raise ConfigError(f"--noise {self.noise:g} is out of range; use 0..0.5")
        if not 1 <= self.motion_blur <= 16:
            raise ConfigError(f"--motion-blur {self.motion_blur} is out of range; use 1..16 "
                              "sub-frames (1 = no blur)")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError(f"--seed must be a non-negative integer, got {self.seed!r}")
        if isinstance(self.bystanders, bool) or not isinstance(self.bystanders, int) or not (
                0 <= self.bystanders <= MAX_BYSTANDERS):
            raise ConfigError(f"--bystanders {self.bystanders!r} is out of range; use an integer "
                              f"0..{MAX_BYSTANDERS}")
        if self.root_rotation_deg is not None and not _three_numbers(self.root_rotation_deg):
            raise ConfigError(f"--root-rotation must be three finite numbers RX,RY,RZ in degrees "
                              f"(e.g. 0,0,180), got {self.root_rotation_deg!r}")


def _three_numbers(value: object) -> bool:
    if isinstance(value, (str, bytes)) or not isinstance(value, Sequence) or len(value) != 3:
        return False
    return all(isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v)
               for v in value)


def parse_size(text: str) -> tuple[int, int]:
    """``"854x480"`` to ``(854, 480)``.

    Raises:
        ConfigError: If the text is not ``WxH`` with positive integers.
    """
    parts = str(text).lower().replace(" ", "").split("x")
    if len(parts) == 2 and all(p.isdigit() for p in parts):
        w, h = int(parts[0]), int(parts[1])
        if w > 0 and h > 0:
            return w, h
    raise ConfigError(f"--size must be WxH in pixels, e.g. 854x480, got {text!r}")


def parse_root_rotation(text: str) -> tuple[float, float, float]:
    """``"0,0,180"`` to ``(0.0, 0.0, 180.0)`` (degrees).

    Raises:
        ConfigError: If the text is not three finite numbers separated by commas.
    """
    parts = str(text).replace(" ", "").split(",")
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        values = ()
    if len(values) == 3 and all(math.isfinite(v) for v in values):
        return values[0], values[1], values[2]
    raise ConfigError(f"--root-rotation must be three finite numbers RX,RY,RZ in degrees, e.g. "
                      f"0,0,180 (write --root-rotation=-90,0,0 for a leading minus), got {text!r}")


FACING_MIN_HORIZONTAL = 0.5
"""Below this horizontal length of the front, :func:`_facing_yaw` reads the left instead."""


def _facing_yaw(params: torch.Tensor) -> float:
    """Yaw (degrees) of the actor's front in the first frame (0: facing ``-z``).

    For an actor whose front points up or down (lying on the back or front),
    the yaw that turns their left (``+x``) to ``+x``.
    """
    rot = axis_angle_to_matrix(params[0, 3:6].double())
    front = rot @ torch.tensor([0.0, 0.0, -1.0], dtype=torch.float64)
    if math.hypot(float(front[0]), float(front[2])) >= FACING_MIN_HORIZONTAL:
        return math.degrees(math.atan2(-float(front[0]), -float(front[2])))
    left = rot[:, 0]
    return math.degrees(math.atan2(-float(left[2]), float(left[0])))


def _turned(params: torch.Tensor, rotation_deg: tuple[float, float, float] | None
            ) -> torch.Tensor:
    """``params (N, 33)`` turned about the body-frame origin by axis-angle ``rotation_deg``."""
    if rotation_deg is None:
        return params
    rot = axis_angle_to_matrix(torch.deg2rad(torch.tensor(rotation_deg, dtype=torch.float64)))
    return transform_params(params, rot, torch.zeros(3, dtype=torch.float64))


def _motion(template: Template, opts: SynthOptions) -> tuple[torch.Tensor, str, dict[str, Any]]:
    if opts.bvh is not None:
        clip = read_bvh(opts.bvh)
        mapping = load_bvh_mapping(opts.bvh_map)
        skeleton = Skeleton(template.skeleton.rest_joints.detach().double())
        result = retarget_bvh(clip, skeleton, opts.fps, opts.frames, mapping)
        info = {"retarget_rms_mm": float(result.rms_m.mean() * 1000.0),
                "retarget_max_mm": float(result.rms_m.max() * 1000.0)}
        return result.params, Path(opts.bvh).name, info
    frames = opts.frames or DEFAULT_PROCEDURAL_FRAMES
    params = procedural_motion(frames, opts.fps, opts.motion, dtype=torch.float64)
    return params, f"procedural:{opts.motion}", {}


def _blur_vertices(vertices: torch.Tensor, f: int, k: int) -> list[torch.Tensor]:
    """Vertices at ``k`` instants across the shutter, centred on frame ``f``."""
    n = vertices.shape[0]
    out = []
    for tau in np.linspace(-0.5 * BLUR_SHUTTER, 0.5 * BLUR_SHUTTER, k):
        t = min(max(f + float(tau), 0.0), n - 1.0)
        i0 = int(math.floor(t))
        i1 = min(i0 + 1, n - 1)
        w = t - i0
        out.append(vertices[i0] * (1.0 - w) + vertices[i1] * w)
    return out


Box = tuple[int, int, int, int]


def _crowd_instants(crowd: Sequence[Bystander], f: int, n: int, k: int, camera: Camera
                    ) -> list[list[tuple[int, torch.Tensor, Box]]]:
    """The bystanders in view at each of the ``k`` instants of frame ``f``.

    Returns:
        Per instant, ``(b, vertices (V, 3), pixel box)`` of each bystander ``b``
        in view (:func:`~torchcap.render.rasterize.projected_box`).
    """
    per: list[list[torch.Tensor]] = []
    for person in crowd:
        if k == 1:
            per.append([person.vertices(f)])
        else:  # the shutter spans at most the neighbouring frames
            lo, hi = max(f - 1, 0), min(f + 1, n - 1)
            per.append(_blur_vertices(person.vertices(slice(lo, hi + 1)), f - lo, k))
    out: list[list[tuple[int, torch.Tensor, Box]]] = [[] for _ in range(k)]
    for b, verts in enumerate(per):
        for i in range(k):
            box = projected_box(verts[i], camera)
            if box is not None:
                out[i].append((b, verts[i], box))
    return out


def _zbuffer(alone: Sequence[Fragments], boxes: Sequence[Box], num_faces: int
             ) -> tuple[Fragments, torch.Tensor]:
    """The fragments of several meshes with ``num_faces`` faces each, z-buffered together.

    The same as rasterising their concatenation (mesh ``m``'s faces at
    ``m F .. (m + 1) F - 1``; the earlier mesh wins a tie).

    Args:
        alone: Each mesh's own fragments, ``(H, W)`` maps.
        boxes: For each mesh after the first, the pixel box ``(x0, y0, x1, y1)``
            outside which it covers nothing.
        num_faces: ``F``.

    Returns:
        The fragments of the concatenation and the visible mesh of each pixel
        ``(H, W)`` (``-1``: background).
    """
    first = alone[0]
    near, face, bary = first.depth.clone(), first.face_index.clone(), first.bary.clone()
    win = torch.where(first.mask, 0, -1)
    for m, (other, (x0, y0, x1, y1)) in enumerate(zip(alone[1:], boxes, strict=True), start=1):
        window = (slice(y0, y1), slice(x0, x1))
        depth = other.depth[window]
        closer = depth < near[window]  # strictly: the earlier mesh keeps a tie
        near[window] = torch.where(closer, depth, near[window])
        face[window] = torch.where(closer, other.face_index[window] + m * num_faces, face[window])
        bary[window] = torch.where(closer[..., None], other.bary[window], bary[window])
        win[window] = torch.where(closer, m, win[window])
    return Fragments(face, near, bary, win >= 0), win


@dataclasses.dataclass(frozen=True)
class _Cast:
    """Everyone on stage: the subject's look and faces, the bystanders'."""

    faces: torch.Tensor
    looks: list[Appearance]  # the subject's, then the bystanders'
    light: Lighting
    background: torch.Tensor
    camera: Camera


@dataclasses.dataclass(frozen=True)
class _Shot:
    """One instant of a frame with bystanders: its image and who is seen where."""

    image: torch.Tensor  # (H, W, 3)
    visible: torch.Tensor  # (H, W) index into ``ids`` of the visible person, -1 background
    alone: list[int]  # pixels each person covers on their own
    ids: list[int]  # 0 the subject, 1 + b bystander b


def _shoot(cast: _Cast, subject: torch.Tensor,
           others: Sequence[tuple[int, torch.Tensor, Box]]) -> _Shot:
    """Render the subject's vertices ``(V, 3)`` with bystanders ``(b, vertices (V, 3), box)``."""
    meshes = [subject] + [v for _, v, _ in others]
    ids = [0] + [1 + b for b, _, _ in others]
    alone = [rasterize(v, cast.faces, cast.camera) for v in meshes]
    frags, visible = _zbuffer(alone, [box for _, _, box in others], cast.faces.shape[0])
    nv = subject.shape[0]
    faces = torch.cat([cast.faces + m * nv for m in range(len(meshes))])
    looks = [cast.looks[i] for i in ids]
    light = cast.light
    image = shade(frags, torch.cat(meshes), faces, torch.cat([lk.colors for lk in looks]),
                  light_dir=light.direction, ambient=light.ambient, diffuse=light.diffuse,
                  background=cast.background,
                  texcoords=torch.cat([lk.texcoords for lk in looks]),
                  texture=cast.looks[0].texture)
    return _Shot(image, visible, [int(a.mask.sum()) for a in alone], ids)


def _fraction(visible: int, alone: int) -> float:
    return visible / alone if alone > 0 else 0.0


def synthesize(
    out_dir: str | os.PathLike[str],
    template: Template | None = None,
    options: SynthOptions | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> dict[str, Any]:
    """Make a synthetic sequence with ground truth.

    Args:
        out_dir: Output folder (created; torchcap's files in it are replaced).
        template: The actor (default :meth:`Template.default`).
        options: :class:`SynthOptions`.
        progress: Called as ``progress(done, total)`` after each rendered frame.

    Returns:
        Summary: ``out_dir``, ``num_frames``, ``size``, ``fps``, ``motion``,
        ``cloth``, ``cloth_rms_mm`` (mean over frames), ``distance_m`` (camera
        to subject centre), ``yaw_deg``, ``pitch_deg``, ``root_rotation_deg``,
        ``bystanders`` (their number), ``files`` and ``timings`` (seconds:
        ``motion``, ``render``, ``render_per_frame``, ``total``).

    Raises:
        ConfigError: On an out-of-range option.
        InputFileError: On an unreadable BVH, background or output folder.
        RigError: If the BVH's joints cannot be mapped.
    """
    opts = options or SynthOptions()
    opts.check()
    t_start = time.perf_counter()
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputFileError(f"--out {out}: exists and is not a folder; choose another path")
    template = template if template is not None else Template.default()
    if template.vertices.dtype != torch.float32:  # a float32 copy; .float() works in place
        template = copy.deepcopy(template).float()
    rng = np.random.default_rng(opts.seed)

    params_motion, source, info = _motion(template, opts)
    params_body = _turned(params_motion, opts.root_rotation_deg)
    t_motion = time.perf_counter()
    n = params_body.shape[0]
    w, h = opts.size
    camera = Camera.from_fov(w, h, opts.fov_deg)
    yaw_draw = float(rng.uniform(-YAW_RANGE_DEG, YAW_RANGE_DEG))
    pitch_draw = float(rng.uniform(*PITCH_RANGE_DEG))
    yaw = opts.yaw_deg if opts.yaw_deg is not None else yaw_draw
    pitch = opts.pitch_deg if opts.pitch_deg is not None else pitch_draw
    with torch.no_grad():
        body_vertices = template.pose(params_body.float())
        # The yaw is measured on the motion before the turn, so that the turn shows.
        placement = place_subject(body_vertices, camera, -_facing_yaw(params_motion) + yaw,
                                  pitch)
        params = transform_params(params_body, placement.rotation, placement.translation)
        skinned = template.pose(params.float())
        offsets = cloth_offsets(template, params.float(), opts.fps, opts.cloth, opts.seed)
        vertices = skinned + offsets
        joints3d = template.skeleton(params).joints
        joints2d = camera.project(joints3d.float())
    if opts.background is not None:
        background = photo_background(opts.background, w, h)
    else:
        background = procedural_background(camera, placement, seed=opts.seed)
    light = random_lighting(opts.seed)
    look = clothing_appearance(template, opts.seed)
    bg = torch.from_numpy(background)
    faces = template.faces
    crowd: list[Bystander] = []
    if opts.bystanders:
        with torch.no_grad():
            crowd = make_bystanders(
                template, opts.bystanders, camera, placement, pitch, joints3d,
                (float(vertices[..., 2].min()), float(vertices[..., 2].max())), opts.fps,
                opts.seed, np.stack(region_colors(template, look.colors)))
    cast = _Cast(faces, [look] + [p.look for p in crowd], light, bg, camera)

    out.mkdir(parents=True, exist_ok=True)
    masks = np.zeros((n, h, w), dtype=bool)
    visible_fraction = np.ones(n, dtype=np.float64)
    crowd_fraction = np.zeros((len(crowd), n), dtype=np.float64)

    def record(f: int, shot: _Shot) -> None:
        masks[f] = (shot.visible == 0).numpy()
        seen = torch.bincount(shot.visible.flatten() + 1, minlength=len(shot.ids) + 1)[1:]
        visible_fraction[f] = _fraction(int(seen[0]), shot.alone[0])
        for j, who in enumerate(shot.ids[1:], start=1):
            crowd_fraction[who - 1, f] = _fraction(int(seen[j]), shot.alone[j])

    t_render0 = time.perf_counter()
    if progress is not None:
        progress(0, n)
    with open_video_writer(out / "video.mp4", w, h, opts.fps) as video, torch.no_grad():
        for f in range(n):
            instants = ([vertices[f]] if opts.motion_blur == 1
                        else _blur_vertices(vertices, f, opts.motion_blur))
            others = (_crowd_instants(crowd, f, n, len(instants), camera) if crowd
                      else [[] for _ in instants])
            acc = torch.zeros(h, w, 3)
            for k, verts in enumerate(instants):
                mask_instant = opts.motion_blur == 1 or k == len(instants) // 2
                if crowd:
                    shot = _shoot(cast, verts, others[k])
                    acc += shot.image
                    if mask_instant:
                        record(f, shot)
                    continue
                frags = rasterize(verts, faces, camera)
                acc += shade(frags, verts, faces, look.colors, light_dir=light.direction,
                             ambient=light.ambient, diffuse=light.diffuse, background=bg,
                             texcoords=look.texcoords, texture=look.texture)
                if mask_instant:
                    masks[f] = frags.mask.numpy()
            if opts.motion_blur > 1 and len(instants) % 2 == 0:
                if crowd:
                    record(f, _shoot(cast, vertices[f], _crowd_instants(crowd, f, n, 1,
                                                                        camera)[0]))
                else:
                    masks[f] = rasterize(vertices[f], faces, camera).mask.numpy()
            image = (acc / len(instants)).numpy()
            if opts.noise > 0:
                noise_rng = np.random.default_rng([opts.seed, f])
                image = image + noise_rng.normal(0.0, opts.noise, image.shape).astype(
                    np.float32)
            rgb = np.clip(image * 255.0 + 0.5, 0, 255).astype(np.uint8)
            video.write(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
            if progress is not None:
                progress(f + 1, n)
    t_render = time.perf_counter() - t_render0

    template.save(out / "template.npz")
    camera.save(out / "camera.json")
    cloth_rms = offsets.norm(dim=-1).pow(2).mean(-1).sqrt() * 1000.0
    gt: dict[str, Any] = {
        "params": params.numpy(),
        "joints3d": joints3d.numpy(),
        "joints2d": joints2d.numpy().astype(np.float64),
        "vertices": vertices.numpy().astype(np.float32),
        "faces": faces.numpy().astype(np.int32),
        "K": camera.K.numpy().astype(np.float64),
        "image_size": np.array([w, h], dtype=np.int64),
        "joint_names": np.array(JOINT_NAMES),
        "param_names": np.array(PARAM_NAMES),
        "fps": np.float64(opts.fps),
        "cloth": np.array(opts.cloth),
        "cloth_rms_mm": cloth_rms.numpy().astype(np.float64),
        "motion": np.array(source),
        "seed": np.int64(opts.seed),
        **pack_masks(masks),
        "visible_fraction": visible_fraction,
    }
    if crowd:
        gt.update(_crowd_arrays(crowd, camera, crowd_fraction))
    for key, value in gt.items():
        arr = np.asarray(value)
        if arr.dtype.kind == "f" and not np.isfinite(arr).all():
            raise InputFileError(f"synth produced non-finite {key}; report this as a bug")
    with atomic_path(out / "gt.npz") as tmp:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, **gt)
    total = time.perf_counter() - t_start
    return {
        "out_dir": out,
        "num_frames": n,
        "size": (w, h),
        "fps": opts.fps,
        "motion": source,
        "cloth": opts.cloth,
        "cloth_rms_mm": float(cloth_rms.mean()),
        "distance_m": float(placement.translation.norm()),
        "yaw_deg": yaw,
        "pitch_deg": pitch,
        "root_rotation_deg": opts.root_rotation_deg,
        "bystanders": len(crowd),
        "files": [out / name for name in ("video.mp4", "template.npz", "camera.json", "gt.npz")],
        "timings": {"motion": t_motion - t_start, "render": t_render,
                    "render_per_frame": t_render / n, "total": total},
        **info,
    }


def _crowd_arrays(crowd: Sequence[Bystander], camera: Camera, visible: np.ndarray
                  ) -> dict[str, np.ndarray]:
    """The bystanders' entries of ``gt.npz`` (docs/formats.md); ``visible (B, N)``."""
    with torch.no_grad():
        joints3d = torch.stack([p.template.skeleton(p.params).joints for p in crowd])
        joints2d = camera.project(joints3d.float())
    return {
        "bystander_params": torch.stack([p.params for p in crowd]).numpy(),
        "bystander_joints3d": joints3d.numpy(),
        "bystander_joints2d": joints2d.numpy().astype(np.float64),
        "bystander_visible_fraction": visible,
        "bystander_front": np.array([p.front for p in crowd], dtype=bool),
        "bystander_scale": np.array([p.scale for p in crowd], dtype=np.float64),
    }
