"""``torchcap fit`` end to end: the stages over one input, then the configuration.

:func:`run_fit` resolves the configuration (``load_config`` plus ``--set``
overrides), opens the input once (:class:`~torchcap.media.reader.FrameReader`),
resolves the camera (an intrinsics file or a field of view and the frame size)
and the template (a file, or the default template sized from the detections),
and runs the stages ``--stages`` selects (:mod:`torchcap.fit.stages`), which
write their files through the output folder's manifest
(:mod:`torchcap.fit.outdir`):

==================  =========================================================
file                what
==================  =========================================================
``detections.npz``  the detection cache (with ``detections.key.json``)
``motion.npz``      docs/formats.md ``motion.npz`` (camera frame) plus the
                    per-frame energies ``e2d``, ``e3d``, ``ed`` and ``use3d``;
                    with ``refine`` the refined pose, the batch pose beside it
                    (``params_batch``) and ``refine_*`` per frame
``template.npz``    the template the motion refers to (the default template
                    as sized for the actor, or ``--template``), torchcap's
                    own format: ``Template.load`` and ``torchcap eval`` read it
``motion.bvh``      :func:`~torchcap.io.bvh.write_bvh` (y-up)
``overlay.mp4``     the final pose's template (with ``surface``, the deformed
                    surface) and skeleton over the frames
                    (:mod:`torchcap.fit.overlay`)
``silhouettes.npz`` with ``--stages pose,silhouette``: docs/formats.md
                    ``silhouettes.npz`` (:mod:`torchcap.fit.silhouette_stage`)
``silhouettes.mp4`` with the silhouette stage: the silhouette contours over
                    the frames
``silhouettes_batch.npz`` with ``refine`` (``refine.resegment``): the batch
                    pose's silhouettes; ``silhouettes.npz`` is then the
                    refined pose's (:mod:`torchcap.fit.refine_stage`)
``surface.npz``     with ``surface``: docs/formats.md ``surface.npz``, the
                    deformed surface per frame (:mod:`torchcap.fit.surface_stage`)
``capture.glb``     the template skinned and animated over the clip, the
                    surface as morph targets (:mod:`torchcap.fit.exports`)
``capture.usdc``    UsdSkel skeleton and animation and a point cache
                    (``export.usd``)
``meshes/``         ``--mesh-sequence ply|obj``: one mesh per frame
``config.yaml``     the resolved configuration (every section)
``fit.json``        the run: input, stages, timings, flagged frames, exports
``scores.json``     with ``--gt DIR``: ``torchcap eval``'s report against it
``report.html``     one self-contained page: the run, plots per frame, overlay
                    thumbnails and the scores (:mod:`torchcap.report`)
==================  =========================================================

The exports (:mod:`torchcap.export`) are in the world frame (``y`` up, the
floor at ``y = 0``); ``motion.npz`` and ``surface.npz`` stay in the camera
frame. The stages' checkpoints are kept until everything is written, so a run
interrupted anywhere resumes without solving a finished stage again.
"""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from torchcap._version import __version__
from torchcap.config import Config, load_config
from torchcap.errors import InputFileError
from torchcap.export.capture import MESHES_DIR
from torchcap.fit.cache import CACHE_NAME, KEY_NAME
from torchcap.fit.exports import (
    GLTF_NAME,
    USD_NAME,
    resolve_mesh_format,
    resolve_usd,
    write_exports,
)
from torchcap.fit.inputs import (
    check_camera_options,
    default_out_dir,
    load_template,
    messenger,
    open_reader,
    resolve_camera,
    warner,
)
from torchcap.fit.outdir import OutputDir
from torchcap.fit.refine_stage import SILHOUETTES_BATCH_NAME
from torchcap.fit.scoring import FIT_JSON_NAME, SCORES_NAME, headline, info_json, score_folder
from torchcap.fit.stages import STAGES, make_stages, parse_stages, parse_stages_raw, run_stages
from torchcap.fit.state import (
    BVH_NAME,
    CONFIG_NAME,
    MIN_FRAMES,
    MOTION_NAME,
    OVERLAY_NAME,
    SILHOUETTE_VIDEO_NAME,
    SILHOUETTES_NAME,
    TEMPLATE_NAME,
    FitState,
)
from torchcap.fit.surface_stage import SURFACE_NAME
from torchcap.parallel import Executor, import_ray, open_executor
from torchcap.report import REPORT_NAME
from torchcap.threads import using_threads

RAY_CHUNK_FRAMES = 300
"""Frames per chunk on Ray when ``runtime.chunk_frames`` is 0 (a piece runs for seconds)."""

OUTPUT_NAMES = (CACHE_NAME, MOTION_NAME, TEMPLATE_NAME, BVH_NAME, OVERLAY_NAME,
                SILHOUETTES_NAME, SILHOUETTE_VIDEO_NAME, SILHOUETTES_BATCH_NAME, SURFACE_NAME,
                GLTF_NAME, USD_NAME, MESHES_DIR, CONFIG_NAME, FIT_JSON_NAME, SCORES_NAME,
                REPORT_NAME, KEY_NAME)
"""Every file ``torchcap fit`` writes into its output folder (besides the manifest)."""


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
        timings: Seconds per stage (``detect``, ``pose``, ``silhouette``, ...) and
            per part of the frame passes (``read``, ``render``, ``overlay``,
            ``silhouette_video``), ``write`` and ``total``.
        stages: The stages run (``detect`` left out).
        exports: Export file name to a one-line note (``capture.glb``: the morph
            targets' compression error).
        scores: With ``gt``: metric to its ``mean`` and ``unit`` (``torchcap eval``).
        messages: The one-line messages of the run.
        rasterised: Rasterisations of the template (one per frame and pose).
        decoded_passes: Passes that decoded the input from its file.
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
    exports: dict[str, str] = field(default_factory=dict)
    scores: dict[str, dict[str, Any]] = field(default_factory=dict)
    messages: list[str] = field(default_factory=list)
    rasterised: int = 0
    decoded_passes: int = 0


def config_yaml(config: Config) -> str:
    """The resolved configuration as YAML (every section), readable by ``load_config``."""
    head = f"# torchcap {__version__}: the resolved configuration of this fit\n"
    return head + yaml.safe_dump(config.to_dict(), sort_keys=False)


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
    subject: str | None = None,
    mesh_sequence: str | None = None,
    gt: str | os.PathLike[str] | None = None,
    threads: int | None = None,
    allow_partial: bool = False,
    ray_address: str | None = None,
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
        stages: Stages to run (:data:`~torchcap.fit.stages.STAGES`), a comma list
            or a sequence; prerequisites are added (``silhouette`` runs
            ``detect`` and ``pose`` too).
        segmenter: The silhouette stage's segmenter, ``"torchcap"`` or ``"opencv"``.
        overwrite: Write into a folder holding files torchcap did not write
            (they are left untouched).
        quiet: No progress bars and no messages on stderr (unless ``log`` is given).
        detector: Detector spec YAML (default: BlazePose).
        models_dir: Folder of installed models.
        log: Receives one-line messages (default: print to stderr).
        subject: ``--subject``: ``auto`` (default) or ``X,Y,W,H[@FRAME]``
            (:mod:`torchcap.detect.subject`).
        mesh_sequence: ``--mesh-sequence``: ``ply``, ``obj`` or ``none`` (default
            ``export.mesh_sequence``).
        gt: ``--gt``: a folder holding ``gt.npz`` (``torchcap synth``); the result is
            scored against it (``scores.json``, the report).
        threads: ``--threads``: CPU threads of torch and onnxruntime for the run
            (default ``runtime.threads``; 0: :func:`torchcap.threads.auto_threads`);
            torch's own setting is restored afterwards.
        allow_partial: ``--allow-partial``: go on when fewer than half of the
            input's frames decode (a truncated video, unreadable images). A smaller
            shortfall is warned about; both counts go into ``fit.json``
            (``input_frames``).
        ray_address: ``--ray-address``: ``local``, ``auto``, ``HOST:PORT`` or
            ``ray://...`` (``auto`` reads ``RAY_ADDRESS`` as Ray does; ``None``:
            everything here, whatever ``RAY_ADDRESS`` says). The clip is split into chunks of
            ``runtime.chunk_frames`` frames (300 when it is 0) and the pieces of
            detection, the pose windows, the silhouettes, the refinement and the
            surface run as Ray tasks of one CPU each (docs/scaling.md). The same
            ``runtime.chunk_frames`` without Ray gives the same result here.

    Returns:
        A :class:`FitSummary`.

    Raises:
        TorchcapError: On bad input (one-line message): see the checks above,
            nobody detected in any frame, fewer than 2 frames, a template without
            a rig, a non-finite fitted value, an output folder that cannot be
            written, an unknown mesh format, ``export.usd=true`` without usd-core,
            unreadable ground truth (all before any stage runs).
    """
    t_start = time.perf_counter()
    messages: list[str] = []
    shout = messenger(log, quiet)

    def say(text: str) -> None:
        messages.append(text)
        shout(text)

    stage_names = parse_stages(stages)
    asked = parse_stages_raw(stages)
    added = [s for s in stage_names if s not in asked and s != "detect"]
    from torchcap.silhouette.stage import check_segmenter

    seg_name = check_segmenter(segmenter)
    from torchcap.detect.subject import parse_subject

    subject_spec = parse_subject(subject)
    cfg = load_config(config, list(overrides))
    mesh_format = resolve_mesh_format(mesh_sequence, cfg.export.mesh_sequence)
    write_usd = resolve_usd(cfg.export.usd)
    truth = None
    if gt is not None:
        from torchcap.eval.sequence import load_ground_truth

        truth = load_ground_truth(gt)
    check_camera_options(intrinsics, fov)
    with using_threads(threads if threads is not None else cfg.runtime.threads):
        loud = warner(log)

        def warn(text: str) -> None:  # said even with --quiet, and kept for fit.json
            messages.append(text)
            loud(text)

        if ray_address is not None:
            import_ray()  # the one-line error before anything is read or written
        reader = open_reader(video, images, cfg, allow_partial=allow_partial, warn=warn)
        stack = contextlib.ExitStack()
        try:
            if reader.count is not None and reader.count < MIN_FRAMES:
                raise InputFileError(f"{reader.name} has {reader.count} frame; torchcap fit needs "
                                     f"at least {MIN_FRAMES} frames")
            out_dir = OutputDir.open(out if out is not None else default_out_dir(video, images),
                                     overwrite=overwrite, outputs=OUTPUT_NAMES)
            if added:
                say(f"fit: the {', '.join(asked)} stage needs {', '.join(added)}; running "
                    f"{', '.join(s for s in stage_names if s != 'detect')}")
            if out_dir.foreign:
                say(f"fit: {out_dir.path} holds {len(out_dir.foreign)} file(s) torchcap did not "
                    "write; they are left untouched")
            subject_spec.check(reader.width, reader.height, reader.count)
            camera = resolve_camera(reader.width, reader.height, intrinsics=intrinsics, fov=fov,
                                    config=cfg)
            tmpl = load_template(template) if template is not None else None
            executor = open_executor(ray_address) if ray_address is not None else Executor()
            stack.callback(executor.close)
            chunk_frames = cfg.runtime.chunk_frames or (
                RAY_CHUNK_FRAMES if executor.name == "ray" else 0)
            state = FitState(reader=reader, camera=camera, config=cfg, out=out_dir, say=say,
                             quiet=quiet, segmenter=seg_name, subject=subject_spec,
                             detector=None if detector is None else str(detector),
                             models_dir=None if models_dir is None else str(models_dir),
                             fps=reader.fps, template=tmpl, chunk_frames=chunk_frames,
                             executor=executor)
            if chunk_frames or executor.name != "local":
                say(f"fit: chunks of {chunk_frames or 'all'} frames (runtime.chunk_frames), "
                    f"their pieces {executor.describe()}")
            run_stages(state, make_stages(stage_names, cfg))
            exports = write_exports(state, mesh_format, write_usd)
            t0 = time.perf_counter()
            state.files.append(out_dir.write_text(CONFIG_NAME, config_yaml(cfg)))
            state.timings["write"] = state.timings.get("write", 0.0) + time.perf_counter() - t0
            scores = None
            if truth is not None:
                scores = _score(state, truth)
            state.timings["total"] = time.perf_counter() - t_start
            info = _report_info(state, video if video is not None else images, stage_names,
                                exports, messages, scores)
            state.files.append(out_dir.write_text(FIT_JSON_NAME, info_json(info)))
            _write_report(state, info)
            state.drop_finished()  # everything is written: the stages' checkpoints go
            out_dir.prune()
        finally:
            stack.close()
            reader.close()
        state.timings["total"] = time.perf_counter() - t_start
        valid = state.valid if state.valid is not None else (
            np.asarray(state.detections.valid) if state.detections is not None else np.zeros(0))
        return FitSummary(out_dir=out_dir.path, files=_ordered(state.files),
                          num_frames=state.num_frames,
                          valid_frames=int(np.asarray(valid).sum()), fps=state.fps,
                          size=(reader.width, reader.height), cache_used=state.cache_used,
                          cache_reason=state.cache_reason, timings=state.timings,
                          stages=tuple(s for s in stage_names if s != "detect"),
                          exports=exports,
                          scores={} if scores is None else scores.summary,
                          messages=messages,
                          rasterised=state.rasterised, decoded_passes=reader.decodes)


def _score(state: FitState, truth: Any) -> Any:
    """Score the written outputs against the ground truth; write ``scores.json``."""
    report = score_folder(state.out, truth)
    for warning in report.warnings:
        state.say(f"fit: --gt: {warning}")
    state.files.append(state.out.file(SCORES_NAME))
    state.say(f"fit: scores against {truth.path}: {headline(report)}")
    return report


def _report_info(state: FitState, source: Any, stage_names: Sequence[str],
                 exports: dict[str, str], messages: list[str], scores: Any) -> Any:
    from torchcap.report import ReportInfo

    return ReportInfo(input_name=str(source), size=(state.reader.width, state.reader.height),
                      input_frames=state.reader.input_frames(),
                      fps=float(state.fps), num_frames=int(state.num_frames),
                      stages=tuple(stage_names), timings=dict(state.timings),
                      template="" if state.template is None else state.template.name,
                      scores=scores, exports=dict(exports), messages=list(messages),
                      cache_used=state.cache_used)


def _write_report(state: FitState, info: Any) -> None:
    from torchcap.report import render_report

    t0 = time.perf_counter()
    state.files.append(state.out.write_text(REPORT_NAME, render_report(state.out.path, info)))
    state.timings["report"] = time.perf_counter() - t0


def _ordered(files: list[Path]) -> list[Path]:
    """The files written, in :data:`OUTPUT_NAMES` order (each once)."""
    rank = {name: k for k, name in enumerate(OUTPUT_NAMES)}
    seen = list(dict.fromkeys(files))
    return sorted(seen, key=lambda f: rank.get(f.name, len(rank)))


__all__ = ["OUTPUT_NAMES", "RAY_CHUNK_FRAMES", "FitSummary", "config_yaml", "run_fit"]
