"""One clip in chunks of frames: detection and silhouettes as pieces of their own.

With ``runtime.chunk_frames`` set (or ``fit --ray-address``), the frame-by-frame
stages split the clip into chunks of ``C`` frames (:func:`chunk_spans`) and run
each chunk as a piece (:mod:`torchcap.parallel`: here, in order, or a Ray task).
A piece opens the input itself (:func:`open_range`, the video's absolute path or
the image folder: on a cluster, a file system every worker sees).

* **Detection** (:func:`detect_chunked`). Tracking is sequential, so each chunk
  starts afresh ``runtime.chunk_overlap`` frames before its own first frame
  (the subject chosen again, the ROI tracker warmed up over the overlap). The
  tracks are joined across the overlap: the frames before a chunk's own come from
  the chunk before it, and the two must agree there (the mean distance of the
  joints both see, over the person's height, at most :data:`JOIN_TOLERANCE`). A
  chunk that followed someone else is run again, after its neighbour, from the
  point where its neighbour's subject stands at the start of the overlap
  (``person``), so the whole clip follows one person. A ``--subject`` box is a
  choice at one frame: the detection then runs as one piece. Each finished chunk
  is checkpointed (``detections.parts/``, named by the cache key's hash), so a
  stopped run resumes with the chunks it has.
* **Silhouettes** (:func:`segment_chunked`). Each chunk renders the model of its
  frames and segments them with a fresh :class:`~torchcap.silhouette.stage.ClipSegmenter`
  primed with the frame before its first (the motion cue sees the same previous
  frame as an unchunked run); each chunk is checkpointed as a part
  (``silhouettes.parts/<first>.npz``), and the stage's frame pass then only draws
  ``silhouettes.mp4`` (and the overlay) from them.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from torchcap.camera.camera import Camera
from torchcap.config import SilhouetteConfig
from torchcap.detect.result import DetectionResult
from torchcap.errors import ShapeError, TorchcapError
from torchcap.media.sources import DEFAULT_IMAGE_FPS, FrameSource, ImageFrames, VideoFrames
from torchcap.parallel import Pieces
from torchcap.rig.template import Template
from torchcap.silhouette.stage import ClipSegmenter, SilhouetteResult, frame_masks

JOIN_TOLERANCE = 0.15
"""Largest mean joint distance over the overlap, in person heights, of two joined tracks."""

PER_FRAME = ("joints2d", "conf2d", "joints3d", "keypoints2d", "world33", "pose_score", "valid",
             "segmentation", "reason")
"""The per-frame arrays of a :class:`~torchcap.detect.result.DetectionResult`."""


def chunk_spans(n: int, chunk_frames: int) -> list[tuple[int, int]]:
    """``[(0, C), (C, 2C), ...]`` over ``n`` frames (``C`` 0: one span).

    Example:
        >>> chunk_spans(50, 20)
        [(0, 20), (20, 40), (40, 50)]
    """
    if chunk_frames <= 0:
        return [(0, n)] if n > 0 else []
    return [(a, min(n, a + chunk_frames)) for a in range(0, n, chunk_frames)]


def open_range(origin: tuple[str, str], start: int, stop: int) -> FrameSource:
    """Frames ``start .. stop - 1`` of the input ``origin`` (``("video"|"images", path)``)."""
    kind, path = origin
    if kind == "video":
        return VideoFrames(path, start=start, stop=stop)
    return ImageFrames(path, fps=DEFAULT_IMAGE_FPS, start=start, stop=stop)


def slice_detections(det: DetectionResult, a: int, b: int) -> DetectionResult:
    """The detections of frames ``a .. b - 1``."""
    per: dict[str, Any] = {k: (None if getattr(det, k) is None
                               else np.asarray(getattr(det, k))[a:b]) for k in PER_FRAME}
    return dataclasses.replace(det, **per)


def concat_detections(parts: list[DetectionResult]) -> DetectionResult:
    """The detections of consecutive parts as one (the subject choice is the first part's)."""
    first = parts[0]
    per: dict[str, Any] = {}
    for k in PER_FRAME:
        got = [getattr(p, k) for p in parts]
        per[k] = None if any(g is None for g in got) else np.concatenate(
            [np.asarray(g) for g in got])
    return dataclasses.replace(first, **per)


def track_distance(a: DetectionResult, b: DetectionResult) -> float | None:
    """Mean distance of the joints two tracks both see over the same frames, in person heights.

    ``None`` when no frame has the person in both.
    """
    both = np.asarray(a.valid, bool) & np.asarray(b.valid, bool)
    if not both.any():
        return None
    ja, jb = np.asarray(a.joints2d)[both], np.asarray(b.joints2d)[both]
    w = np.minimum(np.asarray(a.conf2d)[both], np.asarray(b.conf2d)[both])
    height = np.maximum(np.ptp(ja[..., 1], axis=-1), 1.0)  # (F,) pixels
    d = np.linalg.norm(ja - jb, axis=-1) / height[:, None]
    return float((d * w).sum() / max(float(w.sum()), 1e-9))


def subject_point(det: DetectionResult, frame: int) -> tuple[float, float] | None:
    """Where the subject of ``det`` stands in ``frame``: the mean of its confident joints."""
    if not bool(np.asarray(det.valid)[frame]):
        return None
    j, c = np.asarray(det.joints2d)[frame], np.asarray(det.conf2d)[frame]
    use = c > 0.3
    if not use.any():
        use = np.ones_like(c, bool)
    x, y = j[use].mean(0)
    return float(x), float(y)


@dataclasses.dataclass(frozen=True)
class DetectChunk:
    """A piece of the detection: frames ``start .. stop - 1`` tracked afresh from ``start``.

    Attributes:
        origin: The input (:func:`open_range`).
        start: The first frame read (the overlap before the chunk's own).
        stop: The frame after the last.
        detector: Detector spec file (``None``: BlazePose).
        models_dir: Folder of installed models.
        segmentation: Store person-probability maps.
        subject_options: The ``subject`` config section's options.
        person: ``(x, y)`` picking the person on the first frame (``None``: ``auto``).
    """

    origin: tuple[str, str]
    start: int
    stop: int
    detector: str | None
    models_dir: str | None
    segmentation: bool
    subject_options: Any
    person: tuple[float, float] | None = None


def detect_chunk(chunk: DetectChunk) -> DetectionResult:
    """Run the detector over one chunk (a piece of :func:`detect_chunked`)."""
    from torchcap.detect.pipeline import JointDetector

    det = JointDetector.from_spec(chunk.detector, chunk.models_dir,
                                  segmentation=chunk.segmentation, log=lambda _: None)
    source = open_range(chunk.origin, chunk.start, chunk.stop)
    try:
        result = det.run(source, person=chunk.person, segmentation=chunk.segmentation,
                         subject_options=chunk.subject_options)
    finally:
        source.close()
    if result.num_frames != chunk.stop - chunk.start:
        raise ShapeError(f"frames {chunk.start}..{chunk.stop - 1} of {chunk.origin[1]} decode "
                         f"to {result.num_frames} frames, not {chunk.stop - chunk.start}; the "
                         "input cannot be read in chunks (set runtime.chunk_frames=0)")
    return result


def can_chunk(state: Any) -> bool:
    """Whether the run splits its frame-by-frame stages into chunks.

    It has chunks (``state.chunk_frames``), more frames than one chunk, a known frame
    count and an input a piece can open (a video file or an image folder).
    """
    n = state.reader.count
    return (state.chunk_frames > 0 and state.reader.origin is not None and n is not None
            and int(n) > state.chunk_frames)


DETECT_PARTS_DIR = "detections.parts"
"""Checkpoints of the detection's chunks (``<key hash>-<first frame>.npz`` each)."""


class DetectParts:
    """The detection chunks an interrupted run finished, named by the key's hash.

    Args:
        out: The output folder.
        key: The detection cache's key (JSON text); a part of another key has another name.
    """

    def __init__(self, out: Any, key: str) -> None:
        import hashlib

        self.out = out
        self.tag = hashlib.sha256(key.encode("utf-8")).hexdigest()[:16]

    def _name(self, start: int) -> str:
        return f"{DETECT_PARTS_DIR}/{self.tag}-{start:07d}.npz"

    def load(self, chunk: DetectChunk) -> DetectionResult | None:
        """The finished chunk's detections, if a readable part of the right length exists."""
        name = self._name(chunk.start)
        if name not in self.out.owned or not self.out.file(name).is_file():
            return None
        try:
            got = DetectionResult.load(self.out.file(name))
        except (OSError, ValueError, KeyError, TorchcapError):
            return None
        return got if got.num_frames == chunk.stop - chunk.start else None

    def save(self, chunk: DetectChunk, result: DetectionResult) -> None:
        """Keep a finished chunk's detections (atomically)."""
        with self.out.atomic(self._name(chunk.start)) as tmp:
            result.save(tmp)


def detect_chunked(state: Any, segmentation: bool, subject_options: Any,
                   progress: Callable[[int], None] | None = None,
                   key: str | None = None) -> DetectionResult:
    """The clip's detections, chunk by chunk, joined across the overlaps (module doc).

    Args:
        state: The run (:class:`~torchcap.fit.state.FitState`: its reader's origin,
            chunking, executor, detector, models and messages).
        segmentation: Store person-probability maps.
        subject_options: The ``subject`` options.
        progress: Called with the frames finished so far.
        key: The detection cache's key: each finished chunk is checkpointed in
            ``detections.parts/`` under it, and a rerun reuses the chunks it finds.

    Raises:
        ShapeError: If a chunk decodes to another frame count than the reader's.
    """
    n = int(state.reader.count)
    spans = chunk_spans(n, state.chunk_frames)
    overlap = int(state.config.runtime.chunk_overlap)
    origin = state.reader.origin

    def make(a: int, b: int, person: tuple[float, float] | None = None) -> DetectChunk:
        return DetectChunk(origin=origin, start=max(0, a - overlap), stop=b,
                           detector=state.detector, models_dir=state.models_dir,
                           segmentation=segmentation, subject_options=subject_options,
                           person=person)

    store = DetectParts(state.out, key) if key is not None else None
    pieces = [make(a, b) for a, b in spans]
    results: list[DetectionResult | None] = [
        None if store is None else store.load(p) for p in pieces]
    todo = [j for j, r in enumerate(results) if r is None]
    done = sum(spans[j][1] - spans[j][0] for j in range(len(spans)) if results[j] is not None)
    if done:
        state.say(f"detect: resumed {len(spans) - len(todo)} chunk(s) ({done} frames) "
                  f"checkpointed in {state.out.file(DETECT_PARTS_DIR)}")

    def finished(k: int, result: DetectionResult) -> None:
        nonlocal done
        j = todo[k]
        if store is not None:
            store.save(pieces[j], result)
        results[j] = result
        done += spans[j][1] - spans[j][0]
        if progress is not None:
            progress(done)

    state.executor.map(detect_chunk, [pieces[j] for j in todo], on_result=finished)
    parts: list[DetectionResult] = []
    rerun = 0
    for j, (a, b) in enumerate(spans):
        got = results[j]
        assert got is not None
        lead = a - max(0, a - overlap)
        if j > 0:
            prev = parts[-1]
            mine = slice_detections(got, 0, lead)
            theirs = slice_detections(prev, prev.num_frames - lead, prev.num_frames)
            dist = track_distance(theirs, mine)
            if dist is not None and dist > JOIN_TOLERANCE:
                point = None
                for f in range(lead):
                    point = subject_point(theirs, f)
                    if point is not None:
                        break
                if point is not None:
                    again = make(a, b, point)
                    got = state.executor.map(detect_chunk, [again])[0]
                    if store is not None:
                        store.save(pieces[j], got)  # a rerun finds the joined track
                    rerun += 1
        parts.append(slice_detections(got, lead, got.num_frames))
    state.say(f"detect: {len(spans)} chunk(s) of {state.chunk_frames} frames "
              f"({state.executor.describe()}), joined over {overlap}-frame overlaps"
              + (f"; {rerun} chunk(s) followed someone else and were run again from the "
                 "subject of the chunk before" if rerun else ""))
    return concat_detections(parts)


@dataclasses.dataclass(frozen=True)
class SilhouetteChunk:
    """A piece of the silhouette stage: frames ``start .. stop - 1``.

    Attributes:
        origin: The input (:func:`open_range`).
        start: The chunk's first frame.
        stop: The frame after its last.
        params: ``(F, 33)`` the poses of its frames (``None`` with ``model_masks``).
        model_masks: ``(F, H, W)`` given model masks, or ``None``.
        prob: ``(F, H', W')`` person-probability maps, or ``None``.
        config: The ``silhouette`` section.
        segmenter: The segmenter name.
    """

    origin: tuple[str, str]
    start: int
    stop: int
    params: torch.Tensor | None
    model_masks: np.ndarray | None
    prob: np.ndarray | None
    config: SilhouetteConfig
    segmenter: str


def segment_chunk(chunk: SilhouetteChunk, template: Template | None, camera: Camera
                  ) -> SilhouetteResult:
    """Segment one chunk (a piece of :func:`segment_chunked`)."""
    from torchcap.render.model import ModelRenderer

    n = chunk.stop - chunk.start
    renderer = None
    if chunk.model_masks is None:
        assert chunk.params is not None and template is not None
        renderer = ModelRenderer(template, camera, chunk.params)
    seg = ClipSegmenter(chunk.config, chunk.segmenter, prob=chunk.prob, num_frames=n)
    first = max(0, chunk.start - 1)
    source = open_range(chunk.origin, first, chunk.stop)
    count = 0
    try:
        for k, frame in enumerate(source):
            if k == 0 and first < chunk.start:
                seg.prime(frame)  # the motion cue's previous frame
                continue
            i = count
            if chunk.model_masks is not None:
                m, r = chunk.model_masks[i], None
            else:
                assert renderer is not None
                m, r = frame_masks(renderer.view(i), chunk.config)
            seg.add(frame, m, r)
            count += 1
    finally:
        source.close()
    if count != n:
        raise ShapeError(f"frames {chunk.start}..{chunk.stop - 1} of {chunk.origin[1]} decode "
                         f"to {count} frames, not {n}; the input cannot be read in chunks "
                         "(set runtime.chunk_frames=0)")
    return seg.result()


def segment_chunked(state: Any, save: Callable[[int, SilhouetteResult], None],
                    first: int = 0, progress: Callable[[int], None] | None = None) -> None:
    """Segment the chunks from frame ``first`` on, handing each to ``save(start, result)``.

    Args:
        state: The run (:class:`~torchcap.fit.state.FitState`).
        save: Receives each chunk's silhouettes as it finishes (the checkpoint).
        first: The first frame not checkpointed yet (a chunk boundary).
        progress: Called with the frames finished so far.
    """
    n = state.num_frames
    spans = [s for s in chunk_spans(n, state.chunk_frames) if s[0] >= first]
    prob = state.detections.segmentation if state.detections is not None else None
    use_prob = prob is not None and state.config.silhouette.person_prob_weight > 0

    def make(j: int) -> SilhouetteChunk:
        a, b = spans[j]
        return SilhouetteChunk(
            origin=state.reader.origin, start=a, stop=b,
            params=None if state.params is None else state.params[a:b].clone(),
            model_masks=None if state.model_masks is None else state.model_masks[a:b],
            prob=np.asarray(prob[a:b]) if use_prob and prob is not None else None,
            config=state.config.silhouette, segmenter=state.segmenter)

    done = first

    def finished(j: int, result: SilhouetteResult) -> None:
        nonlocal done
        save(spans[j][0], result)
        done += spans[j][1] - spans[j][0]
        if progress is not None:
            progress(done)

    template = state.template if state.model_masks is None else None
    state.executor.map(segment_chunk, Pieces(len(spans), make), (template, state.camera),
                       on_result=finished)


__all__ = ["DETECT_PARTS_DIR", "JOIN_TOLERANCE", "DetectChunk", "DetectParts", "SilhouetteChunk",
           "can_chunk", "chunk_spans", "concat_detections", "detect_chunk", "detect_chunked",
           "open_range", "segment_chunk", "segment_chunked", "slice_detections",
           "subject_point", "track_distance"]
