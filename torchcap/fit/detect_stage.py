"""The ``detect`` stage: the person's joints in every frame, or the cached detections."""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from torchcap.config import Config
from torchcap.detect.result import DetectionResult
from torchcap.detect.subject import SubjectSpec
from torchcap.errors import InputFileError
from torchcap.fit.cache import CACHE_NAME, KEY_NAME, detection_key, load_cached, save_cache
from torchcap.fit.state import MIN_FRAMES, FitState, FrameConsumer, Stage
from torchcap.media.reader import FrameReader
from torchcap.progress import Progress


def need_segmentation(config: Config, stages: Sequence[str]) -> bool:
    """Whether the detector must store person-probability maps (the silhouette cue)."""
    return "silhouette" in stages and config.silhouette.person_prob_weight > 0


class DetectStage(Stage):
    """Detect the person's joints in every frame, or reuse the cached detections."""

    name = "detect"
    summary = "detect the person's joints in every frame (cached in detections.npz)"
    reads = ("reader",)
    produces = ("detections",)
    files = (CACHE_NAME, KEY_NAME)

    def __init__(self, segmentation: bool = False) -> None:
        self.segmentation = segmentation

    def key(self, state: FitState) -> str | None:
        """The detection cache's key (:func:`~torchcap.fit.cache.detection_key`), as JSON."""
        return json.dumps(self._key(state), sort_keys=True)

    def _key(self, state: FitState) -> dict[str, Any]:
        from torchcap.detect.subject import options_key, subject_options
        from torchcap.fit.chunks import can_chunk

        key = detection_key(state.reader.info.fingerprint, state.reader.info.count,
                            state.detector, state.subject.text,
                            options_key(subject_options(state.config.subject)))
        if can_chunk(state) and state.subject.auto:
            key["chunks"] = [state.chunk_frames, state.config.runtime.chunk_overlap]
        return key

    def run(self, state: FitState, extra: Sequence[FrameConsumer] = ()) -> None:
        """Reuse ``detections.npz`` when its key matches, else run the detector (and cache)."""
        key = self._key(state)
        detections, reason = load_cached(state.out.path, key)
        if detections is not None and self.segmentation and detections.segmentation is None:
            detections, reason = None, ("the cached detections hold no person-probability "
                                        "maps, which silhouette.person_prob_weight > 0 uses")
        state.cache_used = detections is not None
        if detections is not None:
            state.say(f"detect: reusing the cached detections {state.out.file(CACHE_NAME)} "
                      f"({reason})")
        else:
            state.say(f"detect: running the detector ({reason})")
            detections = self._detect(state)
            save_cache(state.out, detections, key)
        state.cache_reason = reason
        state.files.append(state.out.file(CACHE_NAME))
        from torchcap.fit.chunks import DETECT_PARTS_DIR

        state.defer_drop(DETECT_PARTS_DIR)  # chunks a stopped run left: detections.npz has them
        n = detections.num_frames
        name = state.reader.name
        if n < MIN_FRAMES:
            raise InputFileError(f"{name} has {n} decodable frame(s); torchcap fit needs at "
                                 f"least {MIN_FRAMES} frames")
        if not bool(np.asarray(detections.valid).any()):
            raise InputFileError(f"{name}: no person was found in any of its {n} frames; "
                                 "torchcap fit needs one person visible in the video")
        if detections.fps > 0:
            state.fps = float(detections.fps)
        report_flagged(detections, state.say)
        state.detections = detections


    def _detect(self, state: FitState) -> DetectionResult:
        from torchcap.detect.subject import subject_options
        from torchcap.fit.chunks import can_chunk, detect_chunked

        if not can_chunk(state):
            return detect_subject(state.reader, state.subject, state.config, state.detector,
                                  state.models_dir, self.segmentation, state.quiet, state.say)
        if not state.subject.auto:
            state.say(f"detect: --subject {state.subject.text} picks the person at one frame; "
                      "the detection runs as one piece, not in chunks")
            return detect_subject(state.reader, state.subject, state.config, state.detector,
                                  state.models_dir, self.segmentation, state.quiet, state.say)
        total = int(state.reader.count or 0)  # known: can_chunk checked it
        bar = Progress(total, "detect", enabled=not state.quiet)
        try:
            found = detect_chunked(state, self.segmentation,
                                   subject_options(state.config.subject),
                                   progress=lambda done: bar.advance_to(done, total),
                                   key=self.key(state))
        finally:
            bar.close()
        return found


def detect_subject(reader: FrameReader, subject: SubjectSpec, config: Config,
                   detector: str | os.PathLike[str] | None,
                   models_dir: str | os.PathLike[str] | None, segmentation: bool, quiet: bool,
                   say: Callable[[str], None]) -> DetectionResult:
    """Run the detector over ``reader``, following ``subject`` (``fit`` and ``segment``).

    Args:
        reader: The run's input.
        subject: ``--subject``.
        config: The configuration (its ``subject`` section).
        detector: Detector spec YAML (``None``: BlazePose).
        models_dir: Folder of installed models.
        segmentation: Store person-probability maps.
        quiet: No progress bar.
        say: Receives one-line messages (model installs, the subject choice).

    Returns:
        The detections.
    """
    from torchcap.detect.pipeline import JointDetector
    from torchcap.detect.subject import subject_options

    det = JointDetector.from_spec(detector, models_dir, segmentation=segmentation, log=say)
    bar = Progress(reader.count, "detect", enabled=not quiet)
    try:
        return det.run(reader, progress=bar, segmentation=segmentation, subject=subject,
                       subject_options=subject_options(config.subject), log=say)
    finally:
        bar.close()


def report_flagged(detections: DetectionResult, say: Callable[[str], None]) -> None:
    """Say how many frames lack the subject, by reason (nothing when every frame has them)."""
    missing = {r: c for r, c in detections.missing_counts().items() if c}
    if missing:
        listing = ", ".join(f"{c} {r}" for r, c in missing.items())
        say(f"detect: the subject is missing from {sum(missing.values())} of "
            f"{detections.num_frames} frames ({listing}); the pose stage carries the motion "
            "through them")
