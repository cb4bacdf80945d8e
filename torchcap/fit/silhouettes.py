"""The silhouette stage as a step of ``torchcap fit`` and as ``torchcap segment``.

:func:`silhouette_step` runs :func:`~torchcap.silhouette.stage.extract_silhouettes`
over a frame source with a progress bar and writes ``silhouettes.npz`` and
``silhouettes.mp4`` through an :class:`~torchcap.fit.outdir.OutputDir`;
:func:`run_segment` is ``torchcap segment``: the model masks come from a
``motion.npz`` (plus a template), from detections (the batch pose estimation
runs first) or from a mask file (``--model-masks``), and ``--gt-masks``
scores the result (``segment.json``).
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import torch

from torchcap.camera.camera import Camera
from torchcap.config import Config, SilhouetteConfig, load_config
from torchcap.errors import ConfigError, InputFileError, ShapeError, TorchcapError
from torchcap.fit.outdir import OutputDir
from torchcap.media.sources import FrameSource
from torchcap.progress import Progress
from torchcap.silhouette import stage
from torchcap.silhouette.stage import (
    FrameMasks,
    SilhouetteResult,
    check_segmenter,
    concat_results,
    extract_silhouettes,
    mask_iou,
    model_masks,
    result_from_arrays,
    silhouette_arrays,
    write_silhouette_video,
)

SILHOUETTES_NAME = "silhouettes.npz"
SILHOUETTE_VIDEO_NAME = "silhouettes.mp4"
SEGMENT_JSON_NAME = "segment.json"
PARTS_DIR = "silhouettes.parts"
"""Folder of the silhouette stage's checkpoints, inside the output folder."""
SEGMENT_OUTPUT_NAMES = (SILHOUETTES_NAME, SILHOUETTE_VIDEO_NAME, SEGMENT_JSON_NAME)
"""Every file ``torchcap segment`` writes into its output folder (besides the manifest)."""


@dataclass
class SegmentSummary:
    """What :func:`run_segment` did.

    Attributes:
        out_dir: The output folder.
        files: The files written, in order.
        result: The silhouettes.
        fps: Frame rate.
        size: ``(width, height)`` of the frames.
        source: Where the model masks came from (``motion``, ``detections`` or ``model-masks``).
        iou: Per-frame IoU against ``--gt-masks`` ``(N,)``, or ``None``.
        timings: Seconds per step (``pose``, ``silhouette``, ``video``, ``total``).
    """

    out_dir: Path
    files: list[Path]
    result: SilhouetteResult
    fps: float
    size: tuple[int, int]
    source: str
    iou: np.ndarray | None = None
    timings: dict[str, float] = field(default_factory=dict)


def silhouette_step(
    out_dir: OutputDir,
    open_source: Callable[[], FrameSource],
    masks: Iterable[FrameMasks],
    num_frames: int,
    fps: float,
    config: SilhouetteConfig,
    segmenter: str,
    *,
    prob: np.ndarray | None = None,
    quiet: bool = False,
    timings: dict[str, float] | None = None,
    resume_key: str | None = None,
    log: Callable[[str], Any] | None = None,
) -> tuple[SilhouetteResult, list[Path]]:
    """Segment every frame, then write ``silhouettes.npz`` and ``silhouettes.mp4``.

    The frames are read twice (segmentation, then the contour video), so a long
    video is never held in memory; the masks are, bit-packed.

    With a ``resume_key``, every :data:`~torchcap.silhouette.stage.CHUNK_FRAMES`
    frames are checkpointed to ``silhouettes.parts/<first frame>.npz`` (the
    ``silhouettes.npz`` arrays of those frames plus the key); a later call with
    the same key resumes after the checkpointed frames (parts with another key,
    or after a gap, are ignored), and the parts are deleted once
    ``silhouettes.npz`` is written.

    Args:
        out_dir: The output folder.
        open_source: Opens the frame source (called twice; each source is closed).
        masks: ``num_frames`` pairs ``(M, R)`` (:func:`~torchcap.silhouette.stage.model_masks`).
        num_frames: ``N``, for the progress bars and the count check.
        fps: Frame rate of the video written.
        config: The silhouette configuration.
        segmenter: ``"torchcap"`` or ``"opencv"``.
        prob: Optional ``(N, H', W')`` uint8 person probabilities.
        quiet: No progress bars.
        timings: Receives ``silhouette`` (segmentation and ``silhouettes.npz``)
            and ``silhouette_video`` seconds.
        resume_key: Identifies the inputs (frames, poses, config, segmenter, cues)
            for checkpoints; ``None``: no checkpoints.
        log: Receives one-line messages (resuming).

    Returns:
        The :class:`~torchcap.silhouette.stage.SilhouetteResult` and the files written.

    Raises:
        TorchcapError: On a count or shape mismatch, a bad config value, an unwritable file.
    """
    t0 = time.perf_counter()
    done = None if resume_key is None else load_parts(out_dir, resume_key, num_frames)
    if done is not None and log is not None:
        log(f"silhouette: resuming after {done.num_frames} frames checkpointed in "
            f"{out_dir.file(PARTS_DIR)}")

    def save(start: int, part: SilhouetteResult) -> None:
        arrays: dict[str, Any] = silhouette_arrays(part, fps)
        arrays["key"] = np.asarray(str(resume_key))
        arrays["start"] = np.asarray(start, dtype=np.int64)
        with out_dir.atomic(f"{PARTS_DIR}/{start:07d}.npz") as tmp, open(tmp, "wb") as fh:
            np.savez(fh, **arrays)

    bar = Progress(num_frames, "silhouette", enabled=not quiet)
    frames = open_source()
    try:
        result = extract_silhouettes(frames, masks, config, segmenter, prob=prob,
                                     progress=lambda done, _t: bar.update(done - bar.done),
                                     done=done, on_chunk=save if resume_key else None,
                                     chunk=stage.CHUNK_FRAMES)
    finally:
        frames.close()
        bar.close()
    if result.num_frames != num_frames:
        raise ShapeError(f"{num_frames} frames expected but {result.num_frames} were "
                         "segmented; the video decodes to another frame count")
    arrays: dict[str, Any] = silhouette_arrays(result, fps)
    with out_dir.atomic(SILHOUETTES_NAME) as tmp, open(tmp, "wb") as fh:
        np.savez_compressed(fh, **arrays)
    files = [out_dir.file(SILHOUETTES_NAME)]
    drop_parts(out_dir)
    t1 = time.perf_counter()
    video_bar = Progress(num_frames, "silhouette video", enabled=not quiet)
    frames = open_source()
    try:
        write_silhouette_video(out_dir.claim(SILHOUETTE_VIDEO_NAME), frames, result, fps,
                               lambda done, _n: video_bar.update(done - video_bar.done))
    finally:
        frames.close()
        video_bar.close()
    files.append(out_dir.file(SILHOUETTE_VIDEO_NAME))
    if timings is not None:
        timings["silhouette"] = t1 - t0
        timings["silhouette_video"] = time.perf_counter() - t1
    return result, files


def load_parts(out_dir: OutputDir, key: str, num_frames: int) -> SilhouetteResult | None:
    """The checkpointed silhouettes of an interrupted run with this ``key``, or ``None``.

    Parts are read in frame order from frame 0 while they are contiguous, carry
    ``key`` and fit in ``num_frames``; anything else (another key, a gap, an
    unreadable file) ends the run of usable parts.

    Args:
        out_dir: The output folder.
        key: The inputs' key (:func:`silhouette_step`).
        num_frames: Frames of the clip.

    Returns:
        The joined parts, or ``None`` when there is none to use.
    """
    parts: list[SilhouetteResult] = []
    frame = 0
    for name in _part_names(out_dir):
        path = out_dir.file(name)
        try:
            with np.load(path) as z:
                if str(z["key"]) != key or int(z["start"]) != frame:
                    break
                part = result_from_arrays(z, str(path))
        except (OSError, ValueError, KeyError, TorchcapError):
            break
        if frame + part.num_frames > num_frames:
            break
        parts.append(part)
        frame += part.num_frames
    return concat_results(parts) if parts else None


def _part_names(out_dir: OutputDir) -> list[str]:
    """The checkpoint files torchcap wrote in ``out_dir`` (relative names), in frame order."""
    return sorted(n for n in out_dir.owned if n.startswith(PARTS_DIR + "/"))


def drop_parts(out_dir: OutputDir) -> None:
    """Delete the checkpoints of :func:`silhouette_step` (only files torchcap wrote)."""
    for name in _part_names(out_dir):
        out_dir.file(name).unlink(missing_ok=True)
    folder = out_dir.file(PARTS_DIR)
    if folder.is_dir() and not any(folder.iterdir()):
        folder.rmdir()
    out_dir.prune()


def _read_motion(path: str | os.PathLike[str]) -> dict[str, np.ndarray]:
    p = Path(path)
    if not p.is_file():
        raise InputFileError(f"--motion {p}: no such file; pass the motion.npz of torchcap fit")
    try:
        with np.load(p, allow_pickle=False) as z:
            arrays = {k: np.asarray(z[k]) for k in z.files}
    except (OSError, ValueError) as exc:
        raise InputFileError(f"--motion {p}: not a readable .npz ({exc})") from None
    if "params" not in arrays:
        raise InputFileError(f"--motion {p}: no 'params' array; pass the motion.npz of "
                             "torchcap fit")
    params = arrays["params"]
    if params.ndim != 2 or params.shape[1] != 33:
        raise InputFileError(f"--motion {p}: params has shape {params.shape}, expected (N, 33)")
    if "frame" in arrays and str(arrays["frame"]) != "camera":
        raise InputFileError(f"--motion {p}: the motion is in the {str(arrays['frame'])!r} frame; "
                             "segmenting needs a camera-frame motion (torchcap fit's)")
    return arrays


def _camera_for(width: int, height: int, motion: dict[str, np.ndarray] | None,
                intrinsics: str | os.PathLike[str] | None, fov: float | None,
                cfg: Config) -> Camera:
    from torchcap.fit.pipeline import resolve_camera

    if intrinsics is None and fov is None and motion is not None and "K" in motion:
        k = np.asarray(motion["K"], dtype=np.float64)
        if k.shape != (3, 3) or not np.isfinite(k).all():
            raise InputFileError(f"--motion: K has shape {k.shape} or is not finite; pass "
                                 "--intrinsics or --fov")
        return Camera(float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2]), width,
                      height)
    return resolve_camera(width, height, intrinsics=intrinsics, fov=fov, config=cfg)


def _check_count(what: str, n: int, frames: int | None, name: str) -> None:
    if frames is not None and n != frames:
        raise InputFileError(f"{what} has {n} frames but {name} has {frames}; give the "
                             "file of this video")


def run_segment(
    video: str | os.PathLike[str] | None = None,
    images: str | os.PathLike[str] | None = None,
    *,
    motion: str | os.PathLike[str] | None = None,
    detections: str | os.PathLike[str] | None = None,
    template: str | os.PathLike[str] | None = None,
    intrinsics: str | os.PathLike[str] | None = None,
    fov: float | None = None,
    out: str | os.PathLike[str] | None = None,
    segmenter: str = "torchcap",
    model_masks_path: str | os.PathLike[str] | None = None,
    gt_masks: str | os.PathLike[str] | None = None,
    config: str | os.PathLike[str] | None = None,
    overrides: Sequence[str] = (),
    overwrite: bool = False,
    quiet: bool = False,
    log: Callable[[str], Any] | None = None,
) -> SegmentSummary:
    """Extract the person's silhouette in every frame (``torchcap segment``).

    The model masks ``M`` (and skeleton masks ``R``) come from, in order of
    precedence: ``model_masks_path`` (``R`` empty; no pose needed), ``motion``
    (its ``params`` and ``K``; the template is ``template``, else the default
    template sized from the detections, else from the motion's ``joints3d``),
    or ``detections`` (the batch pose estimation runs first). Person
    probabilities of the detections are passed to the segmenter when present.
    Like ``torchcap fit``, it checkpoints every
    :data:`~torchcap.silhouette.stage.CHUNK_FRAMES` frames and resumes an
    interrupted run with the same inputs (:func:`silhouette_step`).

    Args:
        video: The video file; exactly one of ``video`` and ``images``.
        images: A folder of images, sorted by name.
        motion: ``motion.npz`` of ``torchcap fit`` (camera frame).
        detections: ``detections.npz`` of ``torchcap detect`` / ``torchcap fit``.
        template: Template file or folder (default: the default template, sized).
        intrinsics: Camera JSON; excludes ``fov`` (default: the motion's ``K``,
            else ``camera.fov_deg``).
        fov: Horizontal field of view in degrees.
        out: Output folder (required).
        segmenter: ``"torchcap"`` or ``"opencv"``.
        model_masks_path: Masks replacing ``M`` (``.npz`` or a folder of PNGs).
        gt_masks: Ground-truth masks (same formats) to score the silhouettes.
        config: Config YAML (default configs/default.yaml).
        overrides: ``section.key=value`` overrides.
        overwrite: Write into a folder holding files torchcap did not write.
        quiet: No progress bars and no messages (unless ``log`` is given).
        log: Receives one-line messages (default: print to stderr).

    Returns:
        A :class:`SegmentSummary`.

    Raises:
        TorchcapError: On bad input, with a one-line message (missing inputs,
            frame counts that differ, a bad segmenter name, ...).
    """
    from torchcap.fit.pipeline import (
        load_template,
        messenger,
        open_frames,
        probe_source,
        silhouette_key,
    )
    from torchcap.io.masks import load_masks

    t_start = time.perf_counter()
    say = messenger(log, quiet)

    seg_name = check_segmenter(segmenter)
    cfg = load_config(config, list(overrides))
    if out is None:
        raise ConfigError("pass --out DIR, the folder for silhouettes.npz and silhouettes.mp4")
    if model_masks_path is None and motion is None and detections is None:
        raise ConfigError("pass --motion motion.npz, --detections detections.npz or "
                          "--model-masks M to give the model masks")
    if model_masks_path is not None and motion is not None:
        raise ConfigError("pass --model-masks or --motion, not both (--model-masks replaces "
                          "the model masks of the motion)")
    if intrinsics is not None and fov is not None:
        raise ConfigError("pass --intrinsics or --fov, not both")
    info = probe_source(video, images)
    name, width, height, fps, count = info.name, info.width, info.height, info.fps, info.count
    exact = count if images is not None else None  # a video's count is only an estimate

    def open_source() -> FrameSource:
        return open_frames(video, images)

    det = None
    if detections is not None:
        from torchcap.detect.result import DetectionResult

        det = DetectionResult.load(detections)
        _check_count(f"--detections {detections}", det.num_frames, exact, name)
        if (det.width, det.height) != (width, height):
            raise InputFileError(f"--detections {detections} are for {det.width}x{det.height} "
                                 f"frames but {name} is {width}x{height}; give the detections "
                                 "of this video")
        if det.fps > 0:
            fps = float(det.fps)
    gt = None
    if gt_masks is not None:
        gt = load_masks(gt_masks, what="--gt-masks")
        _check_count(f"--gt-masks {gt_masks}", len(gt), exact, name)
        if gt.shape[1:] != (height, width):
            raise InputFileError(f"--gt-masks {gt_masks} are {gt.shape[2]}x{gt.shape[1]} but "
                                 f"{name} is {width}x{height}; give masks at the video's size")

    out_dir = OutputDir.open(out, overwrite=overwrite, outputs=SEGMENT_OUTPUT_NAMES)
    if out_dir.foreign:
        say(f"segment: {out_dir.path} holds {len(out_dir.foreign)} file(s) torchcap did not "
            "write; they are left untouched")
    timings: dict[str, float] = {}
    prob = det.segmentation if det is not None else None
    masks: Iterable[FrameMasks]
    if model_masks_path is not None:
        given = load_masks(model_masks_path, what="--model-masks")
        _check_count(f"--model-masks {model_masks_path}", len(given), exact, name)
        if given.shape[1:] != (height, width):
            raise InputFileError(f"--model-masks {model_masks_path} are {given.shape[2]}x"
                                 f"{given.shape[1]} but {name} is {width}x{height}; give masks "
                                 "at the video's size")
        masks = [(m, None) for m in given]
        n, source = len(given), "model-masks"
        key = silhouette_key(info.fingerprint, None, None, cfg, seg_name, prob,
                             model_masks=given)
    else:
        mot = _read_motion(motion) if motion is not None else None
        camera = _camera_for(width, height, mot, intrinsics, fov, cfg)
        tmpl = None
        if template is not None:
            tmpl = load_template(template)
        else:
            from torchcap.pose import default_template_for

            if det is not None:
                tmpl = default_template_for(det)
            elif mot is not None and "joints3d" in mot:
                valid = mot.get("valid", np.ones(len(mot["params"]), dtype=bool))
                tmpl = default_template_for(SimpleNamespace(joints3d=mot["joints3d"],
                                                            valid=valid))
            else:
                raise InputFileError(f"--motion {motion} has no joints3d to size the default "
                                     "template from; pass --template or --detections")
            say(f"segment: no --template; using the default template ({tmpl.name})")
        if mot is not None:
            params = torch.as_tensor(mot["params"], dtype=torch.float64)
            _check_count(f"--motion {motion}", int(params.shape[0]), exact, name)
            if det is not None and det.num_frames != int(params.shape[0]):
                raise InputFileError(f"--motion {motion} has {int(params.shape[0])} frames but "
                                     f"--detections {detections} has {det.num_frames}")
            if "fps" in mot and float(mot["fps"]) > 0 and det is None:
                fps = float(mot["fps"])
            source = "motion"
        else:
            assert det is not None  # checked above: motion, detections or model masks
            from torchcap.fit.pipeline import estimate_pose

            t0 = time.perf_counter()
            if not bool(np.asarray(det.valid).any()):
                raise InputFileError(f"--detections {detections}: no person was found in any of "
                                     f"its {det.num_frames} frames")
            est = estimate_pose(det, tmpl, camera, cfg, quiet=quiet)
            params = torch.as_tensor(np.asarray(est.params.detach().cpu()), dtype=torch.float64)
            timings["pose"] = time.perf_counter() - t0
            source = "detections"
        n = int(params.shape[0])
        masks = model_masks(tmpl, params, camera, cfg.silhouette)
        key = silhouette_key(info.fingerprint, params, camera, cfg, seg_name, prob, template=tmpl)

    if gt is not None:
        _check_count(f"--gt-masks {gt_masks}", len(gt), n, name)
    if prob is not None and len(prob) != n:
        raise InputFileError(f"--detections {detections} has {len(prob)} segmentation maps but "
                             f"{n} frames")
    result, files = silhouette_step(out_dir, open_source, masks, n, fps, cfg.silhouette, seg_name,
                                    prob=prob, quiet=quiet, timings=timings, resume_key=key,
                                    log=say)
    iou = None
    if gt is not None:
        iou = mask_iou(result.masks, gt)
        report = {
            "num_frames": int(n),
            "segmenter": seg_name,
            "source": source,
            "mean_iou": float(iou.mean()),
            "per_frame_iou": [float(v) for v in iou],
            "status": [int(s) for s in result.status],
            "pred": str(out_dir.file(SILHOUETTES_NAME)),
            "gt": str(gt_masks),
        }
        files.append(out_dir.write_text(SEGMENT_JSON_NAME, json.dumps(report, indent=2) + "\n"))
    out_dir.prune()
    timings["total"] = time.perf_counter() - t_start
    return SegmentSummary(out_dir=out_dir.path, files=files, result=result, fps=fps,
                          size=(width, height), source=source, iou=iou, timings=timings)


__all__ = [
    "SEGMENT_JSON_NAME",
    "SEGMENT_OUTPUT_NAMES",
    "SILHOUETTES_NAME",
    "SILHOUETTE_VIDEO_NAME",
    "SegmentSummary",
    "run_segment",
    "silhouette_step",
]
