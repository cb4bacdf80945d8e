"""Detection over a whole sequence: frames in, a :class:`DetectionResult` out, streaming.

Example (needs the default models; installs them on first use)::

    from torchcap.detect import JointDetector
    from torchcap.media import VideoFrames
    det = JointDetector.from_spec()            # configs/detectors/blazepose_full.yaml
    result = det.run(VideoFrames("clip.mp4"))
    result.save("det.npz")
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from torchcap.detect.mapping import JointMapping, load_mapping
from torchcap.detect.overlay import OverlayWriter
from torchcap.detect.person import PersonDetector
from torchcap.detect.regressor import JointRegressor, preprocess
from torchcap.detect.result import DetectionResult, ResultBuilder
from torchcap.detect.roi import Roi, crop, full_frame_roi
from torchcap.detect.spec import DetectorSpec, load_spec
from torchcap.detect.subject import (
    SubjectChoice,
    SubjectOptions,
    SubjectSpec,
    choose_subject,
)
from torchcap.detect.tracker import FramePose, PoseTracker, frame_pose
from torchcap.errors import ConfigError
from torchcap.media.sources import FrameSource, prefetch, timed
from torchcap.progress import Progress
from torchcap.timing import StageTimer


@dataclass
class JointDetector:
    """A regressor, its person detector and its mapping to torchcap's joints.

    Attributes:
        spec: The detector spec.
        regressor: The joint regressor.
        person_detector: The person detector, or ``None`` (start from the whole frame).
        mapping: Keypoints to joints.
    """

    spec: DetectorSpec
    regressor: JointRegressor
    person_detector: PersonDetector | None
    mapping: JointMapping

    @classmethod
    def from_spec(cls, spec: str | os.PathLike[str] | DetectorSpec | None = None,
                  models_dir: str | os.PathLike[str] | None = None, *,
                  threads: int | None = None, segmentation: bool = False,
                  log: Callable[[str], Any] = print) -> JointDetector:
        """Load a spec (default: BlazePose), its models and its mapping file.

        Args:
            spec: Spec file, loaded spec, or ``None`` for the default.
            models_dir: Folder of installed models (``--models-dir``).
            threads: onnxruntime intra-op threads (default: the CPU count).
            segmentation: Decode the model's segmentation output.
            log: Receives the line printed when a model is installed on first use.

        Returns:
            The :class:`JointDetector`.
        """
        s = spec if isinstance(spec, DetectorSpec) else load_spec(spec)
        mapping = load_mapping(s.mapping, s.keypoints)
        reg = JointRegressor.from_spec(s, models_dir, threads=threads,
                                       segmentation=segmentation, log=log)
        person = None
        if s.person_detector is not None:
            person = PersonDetector.from_spec(s.person_detector, models_dir, threads=threads,
                                              log=log)
        return cls(s, reg, person, mapping)

    def tracker(self, person: Sequence[float] | None = None,
                timer: StageTimer | None = None, subject: SubjectChoice | None = None,
                options: SubjectOptions | None = None) -> PoseTracker:
        """A fresh :class:`PoseTracker` on this detector."""
        return PoseTracker(self.regressor, self.person_detector, person=person, timer=timer,
                           subject=subject, options=options, mapping=self.mapping)

    def choose(self, frames: FrameSource, subject: SubjectSpec,
               options: SubjectOptions | None = None,
               timer: StageTimer | None = None) -> SubjectChoice | None:
        """Apply ``--subject`` to ``frames`` (:mod:`torchcap.detect.subject`) before tracking.

        Returns:
            The choice, or ``None`` without a person detector (the whole frame is used).

        Raises:
            ConfigError: If the box lies outside the frame, past the clip, overlaps nobody,
                or the source cannot be read ahead for a box.
        """
        subject.check(frames.width, frames.height, frames.count)
        if self.person_detector is None:
            return None
        o = options or SubjectOptions()
        timer = timer if timer is not None else StageTimer()
        with timer.stage("subject_scan"):
            if subject.auto:
                preview = frames.preview(o.scan_frames, o.scan_every)
                return choose_subject(self.person_detector, preview, subject, o)
            ahead = frames.preview(subject.frame + 1, max(subject.frame, 1))
            if ahead is None:
                raise ConfigError(f"--subject {subject.text}: this input cannot be read ahead; "
                                  "give a video file or a folder of images, or --subject auto")
            at = next((f for i, f in ahead if i == subject.frame), None)
            return choose_subject(self.person_detector, None, subject, o, frame_at=at)

    def run(self, frames: FrameSource, *, person: Sequence[float] | None = None,
            overlay: OverlayWriter | None = None, progress: Progress | None = None,
            timer: StageTimer | None = None, background_decode: bool = False,
            segmentation: bool = False, subject: SubjectSpec | None = None,
            subject_options: SubjectOptions | None = None,
            log: Callable[[str], Any] | None = None) -> DetectionResult:
        """Track one person through ``frames``.

        Args:
            frames: The source (read once, frame by frame; ``subject`` reads ahead with
                :meth:`~torchcap.media.sources.FrameSource.preview`).
            person: ``(x, y)`` pixels picking the person on the first frame (``--person``;
                replaces ``subject``).
            overlay: Receives every frame with its skeleton drawn.
            progress: Advanced once per frame.
            timer: Receives stage times (``decode``, ``crop``, ``model``, ...).
            background_decode: Decode in a background thread, overlapping with inference
                (off by default: on 2 cores the thread competes with onnxruntime's and the
                total is slower, see BENCHMARKS.md).
            segmentation: Store person-probability maps in the result.
            subject: ``--subject`` (default ``auto``).
            subject_options: The scan and identity settings (``subject`` config section).
            log: Receives the line reporting the subject choice.

        Returns:
            The :class:`DetectionResult`.

        Raises:
            ConfigError: On a ``subject`` box that selects nobody (see :meth:`choose`).
        """
        timer = timer if timer is not None else StageTimer()
        choice = None
        if person is None:
            choice = self.choose(frames, subject or SubjectSpec(), subject_options, timer)
            if choice is not None and log is not None:
                log(choice.describe())
        tracker = self.tracker(person, timer, choice, subject_options)
        builder = ResultBuilder(self.mapping, frames.width, frames.height, frames.fps,
                                segmentation=segmentation)
        if person is not None:
            builder.set_subject("point", None, 0)
        elif choice is not None:
            builder.set_subject(choice.rule, choice.box, choice.frame)
        stream: Iterator[np.ndarray] = prefetch(frames, timer) if background_decode \
            else timed(frames, timer)
        try:
            for frame in stream:
                pose = tracker.step(frame)
                if builder.subject_rule == "first" and pose.valid and builder.subject_frame < 0 \
                        and pose.roi is not None:
                    x0, y0, x1, y1 = pose.roi.box()
                    builder.set_subject("first", (x0, y0, x1 - x0, y1 - y0), tracker.frame_index)
                builder.add(pose)
                if overlay is not None:
                    j2d, c2d = self.joints(pose)
                    overlay.write(frame, j2d, c2d, pose.score, pose.valid)
                if progress is not None:
                    progress.update()
            return builder.build()
        finally:
            builder.close()  # a memory-mapped segmentation keeps its own handle

    def run_independent(self, frames: FrameSource, *, batch: int = 4,
                        whole_frame: bool = False, person: Sequence[float] | None = None,
                        overlay: OverlayWriter | None = None, progress: Progress | None = None,
                        timer: StageTimer | None = None) -> DetectionResult:
        """Detect on every frame independently, no tracking; crops go through the model in batches.

        For folders of unrelated images, and the benchmark's baseline: the person detector
        runs on every frame; the landmark model sees the chosen person's ROI, or with
        ``whole_frame`` the whole frame letterboxed (when the detector found someone).

        Args:
            frames: The source.
            batch: Crops per model call (frames are independent, so they batch).
            whole_frame: Use the whole frame as the ROI instead of the detection's.
            person: ``(x, y)`` pixels picking the person in every frame (default: largest).
            overlay: Receives every frame with its skeleton drawn.
            progress: Advanced once per frame.
            timer: Receives stage times.

        Returns:
            The :class:`DetectionResult`.
        """
        timer = timer if timer is not None else StageTimer()
        tracker = self.tracker(person, timer)
        builder = ResultBuilder(self.mapping, frames.width, frames.height, frames.fps)
        inp = self.spec.input
        rotate = self.spec.world is not None and self.spec.world.rotate_with_roi
        pending: list[tuple[np.ndarray, Roi | None]] = []

        def flush() -> None:
            have = [(f, r) for f, r in pending if r is not None]
            poses: list[FramePose] = []
            if have:
                with timer.stage("crop"):
                    crops = np.stack([crop(f, r, inp.width, inp.height, inp.sample_offset)
                                      for f, r in have])
                    tensor = preprocess(crops, self.spec)
                with timer.stage("model"):
                    raw = self.regressor.run(tensor)
                with timer.stage("decode_output"):
                    out = self.regressor.decode(raw)
                    poses = [frame_pose(out, i, r, self.spec.roi.min_score, rotate, True)
                             for i, (_, r) in enumerate(have)]
            it = iter(poses)
            for f, r in pending:
                pose = next(it) if r is not None else tracker.nobody()
                builder.add(pose)
                if overlay is not None:
                    j2d, c2d = self.joints(pose)
                    overlay.write(f, j2d, c2d, pose.score, pose.valid)
                if progress is not None:
                    progress.update()
            pending.clear()

        try:
            for frame in timed(frames, timer):
                h, w = frame.shape[:2]
                roi = tracker.detect_roi(frame)
                if whole_frame and roi is not None:
                    roi = full_frame_roi(w, h, inp.width, inp.height, inp.sample_offset)
                pending.append((frame, roi))
                if len(pending) >= max(1, batch):
                    flush()
            flush()
            return builder.build()
        finally:
            builder.close()

    def joints(self, pose: FramePose) -> tuple[np.ndarray, np.ndarray]:
        """``(16, 2)`` joints and ``(16,)`` confidences of one frame (NaN / 0 if not valid)."""
        k = self.spec.num_keypoints
        j2d = self.mapping.positions(pose.points[None, :k])[0]
        conf = self.mapping.confidences((pose.visibility[:k] * pose.presence[:k])[None])[0]
        return j2d, conf if pose.valid else np.zeros_like(conf)

    def detect_image(self, image: np.ndarray, *, person: Sequence[float] | None = None
                     ) -> FramePose:
        """Detect on one image, independently of any sequence (detector first)."""
        return self.tracker(person).step(image)
