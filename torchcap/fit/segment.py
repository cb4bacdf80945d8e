"""The silhouette stage's frame consumer, its checkpoints, and ``torchcap segment``.

:class:`SilhouetteConsumer` is the silhouette stage inside a frame pass
(:mod:`torchcap.fit.stages`): it segments each frame from the trimap of its
rendered model masks (:class:`~torchcap.silhouette.stage.ClipSegmenter`),
draws ``silhouettes.mp4`` in the same pass, checkpoints every
:data:`~torchcap.silhouette.stage.CHUNK_FRAMES` frames and writes
``silhouettes.npz``. :func:`run_segment` is ``torchcap segment``: it prepares
the model masks' source (a ``motion.npz`` plus a template, detections and the
pose stage's estimate, or a mask file ``--model-masks``) and runs the same
silhouette stage through :func:`~torchcap.fit.stages.run_stages`;
``--gt-masks`` scores the result (``segment.json``).
"""

from __future__ import annotations

import contextlib
import json
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import torch

from torchcap.camera.camera import Camera
from torchcap.config import Config, load_config
from torchcap.errors import ConfigError, InputFileError
from torchcap.eval.metrics import mask_iou
from torchcap.fit.inputs import (
    check_camera_options,
    load_template,
    messenger,
    open_reader,
    resolve_camera,
    warner,
)
from torchcap.fit.outdir import OutputDir
from torchcap.fit.pose_stage import estimate_pose
from torchcap.fit.silhouette_stage import SilhouetteStage
from torchcap.fit.stages import run_stages
from torchcap.fit.state import SILHOUETTE_VIDEO_NAME, SILHOUETTES_NAME, FitState
from torchcap.silhouette.stage import SilhouetteResult, check_segmenter
from torchcap.threads import using_threads

SEGMENT_JSON_NAME = "segment.json"
SEGMENT_DETECTIONS_NAME = "detections.npz"
"""The subject's detections, written when ``torchcap segment --subject`` detects them itself."""

SEGMENT_OUTPUT_NAMES = (SILHOUETTES_NAME, SILHOUETTE_VIDEO_NAME, SEGMENT_JSON_NAME,
                        SEGMENT_DETECTIONS_NAME)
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
    if intrinsics is None and fov is None and motion is not None and "K" in motion:
        k = np.asarray(motion["K"], dtype=np.float64)
        if k.shape != (3, 3) or not np.isfinite(k).all():
            raise InputFileError(f"--motion: K has shape {k.shape} or is not finite; pass "
                                 "--intrinsics or --fov")
        return Camera(float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2]), width,
                      height)
    return resolve_camera(width, height, intrinsics=intrinsics, fov=fov, config=cfg)


def _frame_masks_file(flag: str, path: str | os.PathLike[str], exact: int | None, name: str,
                      width: int, height: int) -> np.ndarray:
    """The masks of ``--gt-masks`` or ``--model-masks``, one per frame at the video's size.

    Raises:
        InputFileError: If the file is unreadable, or its count or size differs from the video's.
    """
    from torchcap.io.masks import load_masks

    masks = load_masks(path, what=flag)
    _check_count(f"{flag} {path}", len(masks), exact, name)
    if masks.shape[1:] != (height, width):
        raise InputFileError(f"{flag} {path} are {masks.shape[2]}x{masks.shape[1]} but {name} is "
                             f"{width}x{height}; give masks at the video's size")
    return masks


def _check_count(what: str, n: int, frames: int | None, name: str) -> None:
    if frames is not None and n != frames:
        raise InputFileError(f"{what} has {n} frames but {name} has {frames}; give the "
                             "file of this video")


def _detect_subject(reader: Any, subject: Any, cfg: Config,
                    detector: str | os.PathLike[str] | None,
                    models_dir: str | os.PathLike[str] | None, quiet: bool,
                    say: Callable[[str], None]) -> Any:
    """``torchcap segment --subject``: the subject's detections, with person probabilities."""
    from torchcap.fit.detect_stage import detect_subject, report_flagged

    subject.check(reader.width, reader.height, reader.count)
    result = detect_subject(reader, subject, cfg, detector, models_dir,
                            cfg.silhouette.person_prob_weight > 0, quiet, say)
    if not bool(np.asarray(result.valid).any()):
        raise InputFileError(f"{reader.name}: no person was found in any of its "
                             f"{result.num_frames} frames")
    report_flagged(result, say)
    return result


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
    subject: str | None = None,
    detector: str | os.PathLike[str] | None = None,
    models_dir: str | os.PathLike[str] | None = None,
    threads: int | None = None,
    allow_partial: bool = False,
) -> SegmentSummary:
    """Extract the person's silhouette in every frame (``torchcap segment``).

    The model masks ``M`` (and skeleton masks ``R``) come from, in order of
    precedence: ``model_masks_path`` (``R`` empty; no pose needed), ``motion``
    (its ``params`` and ``K``; the template is ``template``, else the default
    template sized from the detections, else from the motion's ``joints3d``),
    or ``detections`` (the batch pose estimation runs first), or, given none
    of them, the subject's detections made here (``subject``, default
    ``auto``; written as ``detections.npz``; the batch pose estimation runs on
    them, as ``torchcap fit --stages pose,silhouette`` does, and a message says so). Person
    probabilities of the detections are passed to the segmenter when present.
    Like ``torchcap fit``, it checkpoints every
    :data:`~torchcap.silhouette.stage.CHUNK_FRAMES` frames and resumes an
    interrupted run with the same inputs
    (:class:`~torchcap.fit.silhouette_stage.SilhouetteConsumer`).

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
        subject: ``--subject`` (``auto`` or ``X,Y,W,H[@FRAME]``): with no model masks,
            motion or detections given, detect this person first.
        detector: Detector spec YAML for that (default: BlazePose).
        models_dir: Folder of installed models.
        threads: CPU threads for the run (default ``runtime.threads``; see
            :func:`~torchcap.fit.run_fit`).
        allow_partial: Go on when fewer than half of the input's frames decode.

    Returns:
        A :class:`SegmentSummary`.

    Raises:
        TorchcapError: On bad input, with a one-line message (missing inputs,
            frame counts that differ, a bad segmenter name, ...).
    """
    t_start = time.perf_counter()
    say = messenger(log, quiet)

    seg_name = check_segmenter(segmenter)
    cfg = load_config(config, list(overrides))
    if out is None:
        raise ConfigError("pass --out DIR, the folder for silhouettes.npz and silhouettes.mp4")
    subject_spec = None
    if subject is not None:
        from torchcap.detect.subject import parse_subject

        subject_spec = parse_subject(subject)
        if model_masks_path is not None or motion is not None or detections is not None:
            raise ConfigError("--subject picks the person to detect; it cannot change "
                              "--motion, --detections or --model-masks (drop one or the other)")
    if model_masks_path is None and motion is None and detections is None and \
            subject_spec is None:
        from torchcap.detect.subject import parse_subject

        subject_spec = parse_subject("auto")
        say("segment: no --motion, --detections or --model-masks; detecting the person "
            "(--subject auto) and estimating the pose first, as fit --stages pose,silhouette "
            "does")
    if model_masks_path is not None and motion is not None:
        raise ConfigError("pass --model-masks or --motion, not both (--model-masks replaces "
                          "the model masks of the motion)")
    check_camera_options(intrinsics, fov)
    with using_threads(threads if threads is not None else cfg.runtime.threads), \
            contextlib.closing(open_reader(video, images, cfg, allow_partial=allow_partial,
                                           warn=warner(log))) as reader:
        info = reader.info
        name, width, height, fps = info.name, info.width, info.height, info.fps
        exact = info.count if info.exact_count else None  # a video's count is only an estimate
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
            gt = _frame_masks_file("--gt-masks", gt_masks, exact, name, width, height)

        out_dir = OutputDir.open(out, overwrite=overwrite, outputs=SEGMENT_OUTPUT_NAMES)
        if out_dir.foreign:
            say(f"segment: {out_dir.path} holds {len(out_dir.foreign)} file(s) torchcap did not "
                "write; they are left untouched")
        timings: dict[str, float] = {}
        detected_files: list[Path] = []
        if subject_spec is not None:
            t0 = time.perf_counter()
            det = _detect_subject(reader, subject_spec, cfg, detector, models_dir, quiet, say)
            timings["detect"] = time.perf_counter() - t0
            det.save(out_dir.path / SEGMENT_DETECTIONS_NAME)
            detected_files.append(out_dir.file(SEGMENT_DETECTIONS_NAME))
            detections = out_dir.path / SEGMENT_DETECTIONS_NAME
        prob = det.segmentation if det is not None else None
        given = None
        tmpl = None
        params = None
        mot = None
        if model_masks_path is not None:
            given = _frame_masks_file("--model-masks", model_masks_path, exact, name, width,
                                      height)
            n, source = len(given), "model-masks"
        else:
            mot = _read_motion(motion) if motion is not None else None
        camera = _camera_for(width, height, mot, intrinsics, fov, cfg)
        if given is None:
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
                t0 = time.perf_counter()
                if not bool(np.asarray(det.valid).any()):
                    raise InputFileError(f"--detections {detections}: no person was found in "
                                         f"any of its {det.num_frames} frames")
                est = estimate_pose(det, tmpl, camera, cfg, quiet=quiet)
                params = torch.as_tensor(np.asarray(est.params.detach().cpu()), dtype=torch.float64)
                timings["pose"] = time.perf_counter() - t0
                source = "detections"
            n = int(params.shape[0])

        if gt is not None:
            _check_count(f"--gt-masks {gt_masks}", len(gt), n, name)
        if prob is not None and len(prob) != n:
            raise InputFileError(f"--detections {detections} has {len(prob)} segmentation maps "
                                 f"but {n} frames")
        state = FitState(reader=reader, camera=camera, config=cfg, out=out_dir, say=say,
                         quiet=quiet, segmenter=seg_name, fps=fps, template=tmpl, detections=det,
                         params=params, model_masks=given)
        state.timings.update(timings)
        run_stages(state, [SilhouetteStage()], overlay=False)
        result = state.silhouettes
        assert result is not None  # run_stages checks the stage's products
        files = detected_files + list(state.files)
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
        state.drop_finished()
        out_dir.prune()
        state.timings["total"] = time.perf_counter() - t_start
        return SegmentSummary(out_dir=out_dir.path, files=files, result=result, fps=fps,
                              size=(width, height), source=source, iou=iou, timings=state.timings)


__all__ = [
    "SEGMENT_JSON_NAME",
    "SEGMENT_OUTPUT_NAMES",
    "SegmentSummary",
    "run_segment",
]
