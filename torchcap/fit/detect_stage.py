"""The ``detect`` stage: the person's joints in every frame, or the cached detections."""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Any

import numpy as np

from torchcap.config import Config
from torchcap.errors import InputFileError
from torchcap.fit.cache import CACHE_NAME, KEY_NAME, detection_key, load_cached, save_cache
from torchcap.fit.state import MIN_FRAMES, FitState, FrameConsumer, Stage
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

        return detection_key(state.reader.info.fingerprint, state.reader.info.count,
                             state.detector, state.subject.text,
                             options_key(subject_options(state.config.subject)))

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
            from torchcap.detect.pipeline import JointDetector
            from torchcap.detect.subject import subject_options

            det = JointDetector.from_spec(state.detector, state.models_dir,
                                          segmentation=self.segmentation, log=state.say)
            bar = Progress(state.reader.count, "detect", enabled=not state.quiet)
            try:
                detections = det.run(state.reader, progress=bar, segmentation=self.segmentation,
                                     subject=state.subject,
                                     subject_options=subject_options(state.config.subject),
                                     log=state.say)
            finally:
                bar.close()
            save_cache(state.out, detections, key)
        state.cache_reason = reason
        state.files.append(state.out.file(CACHE_NAME))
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


def report_flagged(detections: Any, say: Any) -> None:
    """Say how many frames lack the subject, by reason (nothing when every frame has them)."""
    reasons = np.asarray(detections.reasons())
    missing = [(r, int(np.count_nonzero(reasons == r))) for r in
               ("not_found", "occluded", "rejected_identity")]
    missing = [(r, c) for r, c in missing if c]
    if missing:
        listing = ", ".join(f"{c} {r}" for r, c in missing)
        say(f"detect: the subject is missing from {sum(c for _, c in missing)} of "
            f"{len(reasons)} frames ({listing}); the pose stage carries the motion through "
            "them")
