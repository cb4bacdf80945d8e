"""``torchcap fit`` end to end: frames in, motion, BVH, overlay and config out.

:func:`run_fit` resolves the configuration (``load_config`` plus ``--set``
overrides), the camera (an intrinsics file or a field of view and the frame
size), the template (a file, or the default template sized from the
detections), runs the detector (or reuses the cache of :mod:`torchcap.fit.cache`),
estimates the motion (:func:`torchcap.pose.estimate_motion`), checks it and
writes the outputs through the output folder's manifest
(:mod:`torchcap.fit.outdir`):

==================  =========================================================
file                what
==================  =========================================================
``motion.npz``      docs/formats.md ``motion.npz`` (camera frame) plus the
                    per-frame energies ``e2d``, ``e3d``, ``ed`` and ``use3d``
``motion.bvh``      :func:`~torchcap.io.bvh.write_bvh` (y-up)
``overlay.mp4``     :func:`~torchcap.fit.overlay.write_fit_overlay`
``config.yaml``     the resolved configuration (every section)
``detections.npz``  the detection cache (with ``detections.key.json``)
``silhouettes.npz`` with ``--stages pose,silhouette``: docs/formats.md
                    ``silhouettes.npz`` (:mod:`torchcap.fit.silhouettes`)
``silhouettes.mp4`` with the silhouette stage: the silhouette contours over
                    the frames
==================  =========================================================
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
import math
import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
import yaml

from torchcap._checks import nonfinite_frames
from torchcap._version import __version__
from torchcap.camera.camera import Camera
from torchcap.config import Config, load_config
from torchcap.detect.result import DetectionResult
from torchcap.errors import ConfigError, InputFileError, ShapeError
from torchcap.fit.cache import (
    CACHE_NAME,
    KEY_NAME,
    detection_key,
    images_fingerprint,
    load_cached,
    save_cache,
    video_fingerprint,
)
from torchcap.fit.outdir import OutputDir
from torchcap.fit.overlay import write_fit_overlay
from torchcap.fit.silhouettes import SILHOUETTE_VIDEO_NAME, SILHOUETTES_NAME, silhouette_step
from torchcap.media.sources import DEFAULT_IMAGE_FPS, FrameSource, ImageFrames, VideoFrames
from torchcap.progress import Progress
from torchcap.rig.template import Template

if TYPE_CHECKING:
    from torchcap.rig.skeleton import Skeleton

STAGES = ("pose", "silhouette")
"""The stages ``--stages`` accepts, in pipeline order."""

STAGE_REQUIRES: dict[str, tuple[str, ...]] = {"silhouette": ("pose",)}
"""Stages each stage needs; :func:`parse_stages` adds them."""

MOTION_NAME = "motion.npz"
BVH_NAME = "motion.bvh"
OVERLAY_NAME = "overlay.mp4"
CONFIG_NAME = "config.yaml"
OUTPUT_NAMES = (MOTION_NAME, BVH_NAME, OVERLAY_NAME, CONFIG_NAME, CACHE_NAME, KEY_NAME,
                SILHOUETTES_NAME, SILHOUETTE_VIDEO_NAME)
"""Every file ``torchcap fit`` writes into its output folder (besides the manifest)."""

MIN_FRAMES = 2
ENERGY_KEYS = ("e2d", "e3d", "ed")


@dataclass
class FitSummary:
    """What :func:`run_fit` did.

    Attributes:
        out_dir: The output folder.
        files: The files written, in order.
        num_frames: Frames fitted.
        valid_frames: Frames where a person was detected.
        fps: Frame rate.
        size: ``(width, height)`` of the frames.
        cache_used: Whether the detections came from the cache.
        cache_reason: Why the cache was (not) used.
        timings: Seconds per stage (``detect``, ``pose``, ``overlay``, ``silhouette``,
            ``silhouette_video``, ``write``, ``total``; the silhouette ones only when run).
        stages: The stages run.
    """

    out_dir: Path
    files: list[Path]
    num_frames: int
    valid_frames: int
    fps: float
    size: tuple[int, int]
    cache_used: bool
    cache_reason: str
    timings: dict[str, float] = field(default_factory=dict)
    stages: tuple[str, ...] = STAGES


def parse_stages(value: str | Sequence[str]) -> tuple[str, ...]:
    """``"pose,silhouette"`` (a comma list) to the stage names, in pipeline order.

    A stage's prerequisites (:data:`STAGE_REQUIRES`) are added: ``silhouette``
    runs ``pose`` too.

    Raises:
        ConfigError: If a name is unknown (the message lists the valid ones) or none is given.

    Example:
        >>> parse_stages("pose")
        ('pose',)
        >>> parse_stages("silhouette")
        ('pose', 'silhouette')
    """
    wanted = set(parse_stages_raw(value))
    for name in tuple(wanted):
        wanted.update(STAGE_REQUIRES.get(name, ()))
    return tuple(s for s in STAGES if s in wanted)


def parse_stages_raw(value: str | Sequence[str]) -> tuple[str, ...]:
    """The stage names as given (checked, in pipeline order), without prerequisites.

    Raises:
        ConfigError: As :func:`parse_stages`.

    Example:
        >>> parse_stages_raw("silhouette")
        ('silhouette',)
    """
    parts = value.split(",") if isinstance(value, str) else list(value)
    names = [p.strip().lower() for p in parts if p.strip()]
    if not names:
        raise ConfigError(f"--stages needs at least one stage; valid stages: {', '.join(STAGES)}")
    for name in names:
        if name not in STAGES:
            raise ConfigError(f"unknown stage {name!r} in --stages; valid stages: "
                              f"{', '.join(STAGES)}")
    return tuple(s for s in STAGES if s in names)


def default_out_dir(video: str | os.PathLike[str] | None = None,
                    images: str | os.PathLike[str] | None = None) -> Path:
    """The default output folder: ``<video stem>_torchcap/`` or ``<folder name>_torchcap/``.

    It sits beside the video, or beside the folder of images.

    Example:
        >>> default_out_dir(video="clips/jump.mp4").as_posix()
        'clips/jump_torchcap'
    """
    if video is not None:
        v = Path(video)
        return v.with_name(f"{v.stem}_torchcap")
    if images is None:
        raise ConfigError("pass --video FILE or --images DIR")
    d = Path(images)
    if not d.name or d.name in (".", ".."):
        d = d.resolve()
    return d.parent / f"{d.name}_torchcap"


def open_frames(video: str | os.PathLike[str] | None,
                images: str | os.PathLike[str] | None) -> FrameSource:
    """The frame source of ``--video`` or ``--images`` (exactly one must be given).

    Raises:
        ConfigError: If both or neither is given.
        InputFileError: If the input is missing or unreadable.
    """
    if (video is None) == (images is None):
        raise ConfigError("pass exactly one of --video FILE and --images DIR")
    if video is not None:
        return VideoFrames(video)
    assert images is not None
    return ImageFrames(images, fps=DEFAULT_IMAGE_FPS)


@dataclasses.dataclass(frozen=True)
class SourceInfo:
    """What ``fit`` and ``segment`` read of their input before the run.

    Attributes:
        name: The input's name for messages.
        width: Frame width.
        height: Frame height.
        fps: Frame rate.
        count: Frame count (a video's is an estimate), or ``None`` when unknown.
        fingerprint: Identity of the input for caches and checkpoints
            (:func:`~torchcap.fit.cache.video_fingerprint` or ``images_fingerprint``).
    """

    name: str
    width: int
    height: int
    fps: float
    count: int | None
    fingerprint: dict[str, Any]


def probe_source(video: str | os.PathLike[str] | None,
                 images: str | os.PathLike[str] | None) -> SourceInfo:
    """Open the input of ``--video`` or ``--images`` once for its :class:`SourceInfo`.

    Raises:
        ConfigError: If both or neither is given.
        InputFileError: If the input is missing or unreadable.
    """
    frames = open_frames(video, images)
    try:
        fingerprint = (video_fingerprint(video) if video is not None
                       else images_fingerprint(frames.name, getattr(frames, "files", None)))
        return SourceInfo(frames.name, frames.width, frames.height, frames.fps, frames.count,
                          fingerprint)
    finally:
        frames.close()


def resolve_camera(width: int, height: int, *, intrinsics: str | os.PathLike[str] | None = None,
                   fov: float | None = None, config: Config | None = None) -> Camera:
    """The camera: an intrinsics file, or ``fov`` (default ``camera.fov_deg``) and the frame size.

    Raises:
        ConfigError: If both are given or ``fov`` is out of range.
        InputFileError: If the file is unreadable, lacks keys, or is for another frame size.
    """
    if intrinsics is not None and fov is not None:
        raise ConfigError("pass --intrinsics or --fov, not both")
    if intrinsics is not None:
        cam = Camera.from_file(intrinsics)
        if (cam.width, cam.height) != (width, height):
            raise InputFileError(f"{intrinsics}: the camera is {cam.width}x{cam.height} but the "
                                 f"frames are {width}x{height}; pass the intrinsics of this video")
        return cam
    deg = float(fov) if fov is not None else (config or Config()).camera.fov_deg
    if not (math.isfinite(deg) and 0.0 < deg < 180.0):
        raise ConfigError(f"--fov must be in (0, 180) degrees, got {fov:g}" if fov is not None
                          else f"camera.fov_deg must be in (0, 180) degrees, got {deg:g}")
    return Camera.from_fov(width, height, deg)


def load_template(path: str | os.PathLike[str]) -> Template:
    """Load ``--template``; a mesh without a rig sidecar gets an error that says so.

    Raises:
        InputFileError: If the file is missing, unreadable, or a mesh without a rig.
        RigError: If the rig is invalid.
    """
    p = Path(path)
    from torchcap.io.sidecar import default_rig_path
    from torchcap.rig.template import MESH_SUFFIXES

    if p.is_file() and p.suffix.lower() in MESH_SUFFIXES and not default_rig_path(p).is_file():
        raise InputFileError(
            f"--template {p}: a plain mesh has no rig (no {default_rig_path(p).name} beside it); "
            "write the rig sidecar (schema in torchcap.io.sidecar), or pass a rigged .glb/.gltf, "
            "a torchcap .npz template or a MakeHuman folder")
    return Template.load(p)


def check_finite_frames(name: str, values: np.ndarray) -> None:
    """Raise if any value of a per-frame array ``(N, ...)`` is NaN or infinite.

    Raises:
        ShapeError: Naming the first bad frame.

    Example:
        >>> check_finite_frames("params", np.zeros((2, 33)))
    """
    bad = nonfinite_frames(values)
    if bool(bad.any()):
        frame = int(np.flatnonzero(bad)[0])
        raise ShapeError(f"the fitted {name} of frame {frame} is not finite (NaN or inf; "
                         f"{int(bad.sum())} frame(s) in all); nothing was written to motion.npz")


def _numpy(x: Any) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        return x.detach().cpu().numpy()
    return np.asarray(x)


def motion_arrays(est: Any, skeleton: Skeleton, camera: Camera, fps: float) -> dict[str, Any]:
    """The ``motion.npz`` arrays of a :class:`~torchcap.pose.MotionEstimate` (checked finite).

    Raises:
        ShapeError: If a value is not finite (naming the frame) or a shape is wrong.
    """
    params = _numpy(est.params).astype(np.float64)
    n = params.shape[0]
    arrays: dict[str, Any] = {
        "params": params,
        "joints3d": _numpy(est.joints3d).astype(np.float64),
        "joints2d": _numpy(est.joints2d).astype(np.float64),
        "detector_joints2d": _numpy(est.detector_joints2d).astype(np.float64),
    }
    expect = {"params": (n, 33), "joints3d": (n, 16, 3), "joints2d": (n, 16, 2),
              "detector_joints2d": (n, 16, 2)}
    for name, shape in expect.items():
        if arrays[name].shape != shape:
            raise ShapeError(f"the fitted {name} has shape {arrays[name].shape}, expected {shape}")
        check_finite_frames(name, arrays[name])
    for key in ENERGY_KEYS:
        e = _numpy(est.energies[key]).astype(np.float64).reshape(-1)
        if e.shape != (n,):
            raise ShapeError(f"the energy {key} has shape {e.shape}, expected ({n},)")
        check_finite_frames(f"energy {key}", e)
        arrays[key] = e
    arrays["use3d"] = _numpy(est.use3d).astype(bool).reshape(n)
    arrays["sides_swapped"] = _numpy(est.swapped).astype(bool).reshape(n, 2)
    arrays["valid"] = _numpy(est.valid).astype(bool).reshape(n)
    arrays["K"] = camera.K.detach().cpu().double().numpy()
    arrays["joint_names"] = np.asarray(skeleton.joint_names)
    arrays["param_names"] = np.asarray(skeleton.param_names)
    arrays["fps"] = np.asarray(float(fps))
    arrays["frame"] = np.asarray("camera")
    return arrays


def config_yaml(config: Config) -> str:
    """The resolved configuration as YAML (every section), readable by ``load_config``."""
    head = f"# torchcap {__version__}: the resolved configuration of this fit\n"
    return head + yaml.safe_dump(config.to_dict(), sort_keys=False)


def estimate_pose(detections: DetectionResult, template: Template, camera: Camera, cfg: Config,
                  *, quiet: bool = False) -> Any:
    """The batch pose estimation of ``fit`` and ``segment``, with its progress bar.

    Args:
        detections: The clip's detections.
        template: The actor template (its skeleton is copied, never changed).
        camera: The camera.
        cfg: The configuration (``pose`` section).
        quiet: No progress bar.

    Returns:
        The :class:`~torchcap.pose.MotionEstimate`.
    """
    from torchcap.pose import estimate_motion

    bar = Progress(detections.num_frames, "pose", enabled=not quiet)

    def step(done: int, total: int) -> None:
        bar.total = total
        bar.update(done - bar.done)

    try:
        # A copy: the estimator may convert the skeleton it gets (Module.double() is in place).
        return estimate_motion(detections, copy.deepcopy(template.skeleton), camera, cfg.pose,
                               progress=step)
    finally:
        bar.close()


def messenger(log: Callable[[str], Any] | None, quiet: bool) -> Callable[[str], None]:
    """Where a command's one-line messages go: ``log``, else stderr unless ``quiet``."""

    def say(msg: str) -> None:
        if log is not None:
            log(msg)
        elif not quiet:
            print(msg, file=sys.stderr)

    return say


def silhouette_key(source: dict[str, Any], params: torch.Tensor | None, camera: Camera | None,
                   cfg: Config, segmenter: str, prob: np.ndarray | None, *,
                   template: Template | None = None,
                   model_masks: np.ndarray | None = None) -> str:
    """The checkpoint key of the silhouette stage: a hash of everything its masks depend on.

    Args:
        source: Fingerprint of the input (:func:`~torchcap.fit.cache.video_fingerprint`).
        params: The fitted poses ``(N, 33)`` (``None`` with given model masks).
        camera: The camera (``None`` with given model masks).
        cfg: The resolved configuration (its ``silhouette`` section counts).
        segmenter: The segmenter name.
        prob: The person-probability maps, or ``None``.
        template: The posed template (its mesh, rig and skinning shape ``M``).
        model_masks: Given model masks ``(N, H, W)`` replacing the posed template's.

    Returns:
        A hex SHA-256 digest.
    """
    h = hashlib.sha256()
    h.update(json.dumps({"source": source, "segmenter": segmenter, "torchcap": __version__,
                         "silhouette": dataclasses.asdict(cfg.silhouette)},
                        sort_keys=True, default=str).encode())
    for array in (params, None if camera is None else camera.K):
        h.update(b"-" if array is None else
                 np.ascontiguousarray(array.detach().cpu().numpy()).tobytes())
    if template is not None:
        for name, value in sorted(template.state_dict().items()):
            h.update(name.encode())
            h.update(np.ascontiguousarray(value.detach().cpu().numpy()).tobytes())
    for extra in (prob, model_masks):
        h.update(b"-" if extra is None else np.ascontiguousarray(extra).tobytes())
    return h.hexdigest()


def _default_template(detections: DetectionResult) -> Template:
    from torchcap.pose import default_template_for

    return default_template_for(detections)


def run_fit(
    video: str | os.PathLike[str] | None = None,
    images: str | os.PathLike[str] | None = None,
    *,
    template: str | os.PathLike[str] | None = None,
    intrinsics: str | os.PathLike[str] | None = None,
    fov: float | None = None,
    out: str | os.PathLike[str] | None = None,
    config: str | os.PathLike[str] | None = None,
    overrides: Sequence[str] = (),
    stages: str | Sequence[str] = "pose",
    segmenter: str = "torchcap",
    overwrite: bool = False,
    quiet: bool = False,
    detector: str | os.PathLike[str] | None = None,
    models_dir: str | os.PathLike[str] | None = None,
    log: Callable[[str], Any] | None = None,
) -> FitSummary:
    """Fit the skeleton motion of one person in a video (or folder of images).

    Args:
        video: The video file (``--video``); exactly one of ``video`` and ``images``.
        images: A folder of images, sorted by name (``--images``), at 30 fps.
        template: Template file or folder (default: the default template sized
            from the detections).
        intrinsics: Camera JSON (``Camera.from_file``); excludes ``fov``.
        fov: Horizontal field of view in degrees (default ``camera.fov_deg``).
        out: Output folder (default :func:`default_out_dir`).
        config: Config YAML (default configs/default.yaml).
        overrides: ``section.key=value`` overrides (``--set``).
        stages: Stages to run (:data:`STAGES`), a comma list or a sequence;
            ``silhouette`` runs ``pose`` too.
        segmenter: The silhouette stage's segmenter, ``"torchcap"`` or ``"opencv"``.
        overwrite: Write into a folder holding files torchcap did not write
            (they are left untouched).
        quiet: No progress bars and no messages on stderr (unless ``log`` is given).
        detector: Detector spec YAML (default: BlazePose).
        models_dir: Folder of installed models.
        log: Receives one-line messages (default: print to stderr).

    Returns:
        A :class:`FitSummary`.

    Raises:
        TorchcapError: On bad input (one-line message): see the checks above,
            nobody detected in any frame, fewer than 2 frames, a template without
            a rig, a non-finite fitted value.
    """
    t_start = time.perf_counter()
    say = messenger(log, quiet)
    stage_names = parse_stages(stages)
    asked = parse_stages_raw(stages)
    added = [s for s in stage_names if s not in asked]
    from torchcap.silhouette.stage import check_segmenter

    seg_name = check_segmenter(segmenter)
    cfg = load_config(config, list(overrides))
    if intrinsics is not None and fov is not None:
        raise ConfigError("pass --intrinsics or --fov, not both")
    info = probe_source(video, images)
    name, width, height, fps, count = info.name, info.width, info.height, info.fps, info.count
    source = info.fingerprint
    if count is not None and count < MIN_FRAMES:
        raise InputFileError(f"{name} has {count} frame; torchcap fit needs at least "
                             f"{MIN_FRAMES} frames")
    out_dir = OutputDir.open(out if out is not None else default_out_dir(video, images),
                             overwrite=overwrite, outputs=OUTPUT_NAMES)
    if added:
        say(f"fit: the {', '.join(asked)} stage needs {', '.join(added)}; running "
            f"{', '.join(stage_names)}")
    if out_dir.foreign:
        say(f"fit: {out_dir.path} holds {len(out_dir.foreign)} file(s) torchcap did not write; "
            "they are left untouched")
    camera = resolve_camera(width, height, intrinsics=intrinsics, fov=fov, config=cfg)
    tmpl = load_template(template) if template is not None else None
    timings: dict[str, float] = {}

    # ---- detection (cached)
    t0 = time.perf_counter()
    key = detection_key(source, count, detector)
    detections, reason = load_cached(out_dir.path, key)
    # The silhouette stage's person-probability cue needs the detector's segmentation maps.
    need_seg = "silhouette" in stage_names and cfg.silhouette.person_prob_weight > 0
    if detections is not None and need_seg and detections.segmentation is None:
        detections, reason = None, ("the cached detections hold no person-probability maps, "
                                    "which silhouette.person_prob_weight > 0 uses")
    cache_used = detections is not None
    if detections is not None:
        say(f"detect: reusing the cached detections {out_dir.file(CACHE_NAME)} ({reason})")
    else:
        say(f"detect: running the detector ({reason})")
        from torchcap.detect.pipeline import JointDetector

        det = JointDetector.from_spec(detector, models_dir, segmentation=need_seg, log=say)
        frames = open_frames(video, images)
        try:
            bar = Progress(frames.count, "detect", enabled=not quiet)
            detections = det.run(frames, progress=bar, segmentation=need_seg)
            bar.close()
        finally:
            frames.close()
        save_cache(out_dir, detections, key)
    timings["detect"] = time.perf_counter() - t0

    n = detections.num_frames
    found = int(np.asarray(detections.valid).sum())
    if n < MIN_FRAMES:
        raise InputFileError(f"{name} has {n} decodable frame(s); torchcap fit needs at least "
                             f"{MIN_FRAMES} frames")
    if found == 0:
        raise InputFileError(f"{name}: no person was found in any of its {n} frames; "
                             "torchcap fit needs one person visible in the video")
    fps = float(detections.fps) if detections.fps > 0 else fps
    if tmpl is None:
        tmpl = _default_template(detections)
        say(f"fit: no --template; using the default template ({tmpl.name})")

    # ---- pose
    t0 = time.perf_counter()
    est = estimate_pose(detections, tmpl, camera, cfg, quiet=quiet)
    timings["pose"] = time.perf_counter() - t0
    arrays = motion_arrays(est, tmpl.skeleton, camera, fps)

    # ---- outputs
    files: list[Path] = [out_dir.file(CACHE_NAME)]
    t0 = time.perf_counter()
    with out_dir.atomic(MOTION_NAME) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, **arrays)
    files.append(out_dir.file(MOTION_NAME))
    from torchcap.io.bvh import write_bvh

    params = torch.as_tensor(arrays["params"])
    write_bvh(out_dir.claim(BVH_NAME), copy.deepcopy(tmpl.skeleton).double(), params, fps)
    files.append(out_dir.file(BVH_NAME))
    timings["write"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    frames = open_frames(video, images)
    # the overlay rasterises the template in every frame: the silhouette stage's M, kept
    coverage = None
    if "silhouette" in stage_names:
        from torchcap.silhouette.masks import CroppedMasks

        coverage = CroppedMasks(width, height)
    try:
        overlay_bar = Progress(n, "overlay", enabled=not quiet)
        write_fit_overlay(out_dir.claim(OVERLAY_NAME), frames, tmpl, params, camera, fps,
                          lambda done, total: overlay_bar.update(done - overlay_bar.done),
                          valid=arrays["valid"], coverage=coverage)
        overlay_bar.close()
    finally:
        frames.close()
    files.append(out_dir.file(OVERLAY_NAME))
    timings["overlay"] = time.perf_counter() - t0

    # ---- silhouettes
    if "silhouette" in stage_names:
        from torchcap.silhouette.stage import model_masks

        prob = detections.segmentation
        _, sil_files = silhouette_step(
            out_dir, lambda: open_frames(video, images),
            model_masks(tmpl, params, camera, cfg.silhouette, given=coverage), n, fps,
            cfg.silhouette, seg_name,
            prob=prob, quiet=quiet, timings=timings, log=say,
            resume_key=silhouette_key(source, params, camera, cfg, seg_name, prob,
                                      template=tmpl))
        files.extend(sil_files)

    t0 = time.perf_counter()
    files.append(out_dir.write_text(CONFIG_NAME, config_yaml(cfg)))
    out_dir.prune()
    timings["write"] += time.perf_counter() - t0
    timings["total"] = time.perf_counter() - t_start
    return FitSummary(out_dir=out_dir.path, files=files, num_frames=n, valid_frames=found,
                      fps=fps, size=(width, height), cache_used=cache_used, cache_reason=reason,
                      timings=timings, stages=stage_names)


__all__ = [
    "MIN_FRAMES",
    "OUTPUT_NAMES",
    "STAGES",
    "STAGE_REQUIRES",
    "FitSummary",
    "SourceInfo",
    "check_finite_frames",
    "config_yaml",
    "default_out_dir",
    "estimate_pose",
    "load_template",
    "messenger",
    "motion_arrays",
    "open_frames",
    "parse_stages",
    "parse_stages_raw",
    "probe_source",
    "resolve_camera",
    "run_fit",
    "silhouette_key",
]
