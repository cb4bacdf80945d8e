"""The ``silhouette`` stage: GrabCut silhouettes from the trimap of the rendered model.

:class:`SilhouetteStage` walks the frames once (:func:`~torchcap.fit.state.frame_pass`)
with a :class:`SilhouetteConsumer`: it segments each frame from its rendered
model masks (:class:`~torchcap.silhouette.stage.ClipSegmenter`), draws
``silhouettes.mp4`` in the same pass, checkpoints every
:data:`~torchcap.silhouette.stage.CHUNK_FRAMES` frames (keyed by
:func:`silhouette_key`) and writes ``silhouettes.npz``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from torchcap._version import __version__
from torchcap.camera.camera import Camera
from torchcap.config import Config
from torchcap.errors import ShapeError, TorchcapError
from torchcap.fit.cache import inputs_digest
from torchcap.fit.outdir import OutputDir
from torchcap.fit.state import (
    PARTS_DIR,
    SILHOUETTE_VIDEO_NAME,
    SILHOUETTES_NAME,
    FitState,
    FrameConsumer,
    Stage,
    frame_pass,
)
from torchcap.io.video import open_video_writer
from torchcap.progress import Progress
from torchcap.render.model import ModelView
from torchcap.rig.template import Template
from torchcap.silhouette import stage
from torchcap.silhouette.stage import (
    ClipSegmenter,
    SilhouetteResult,
    concat_results,
    draw_contour,
    frame_masks,
    result_from_arrays,
    silhouette_arrays,
)


def silhouette_key(source: dict[str, Any], params: torch.Tensor | None, camera: Camera | None,
                   cfg: Config, segmenter: str, prob: np.ndarray | None, *,
                   template: Template | None = None,
                   model_masks: np.ndarray | None = None, chunk_frames: int = 0) -> str:
    """The checkpoint key of the silhouette stage: a hash of everything its masks depend on.

    Args:
        source: Fingerprint of the input (:func:`~torchcap.media.reader.video_fingerprint`).
        params: The fitted poses ``(N, 33)`` (``None`` with given model masks).
        camera: The camera (``None`` with given model masks).
        cfg: The resolved configuration (its ``silhouette`` section counts).
        segmenter: The segmenter name.
        prob: The person-probability maps, or ``None``.
        template: The posed template (its mesh, rig and skinning shape ``M``).
        model_masks: Given model masks ``(N, H, W)`` replacing the posed template's.
        chunk_frames: Frames per chunk when the clip is segmented in chunks (0: not).

    Returns:
        A hex SHA-256 digest.
    """
    meta: dict[str, Any] = {"source": source, "segmenter": segmenter, "torchcap": __version__,
            "silhouette": dataclasses.asdict(cfg.silhouette)}
    if chunk_frames > 0:
        meta["chunk_frames"] = int(chunk_frames)
    shape = [] if template is None else [template]  # the mesh, rig and skinning shape M
    return inputs_digest(meta, params, None if camera is None else camera.K, *shape, prob,
                         model_masks)


class SilhouetteStage(Stage):
    """GrabCut silhouettes from the trimap of the rendered model; ``silhouettes.npz`` and video."""

    name = "silhouette"
    summary = "GrabCut silhouettes from the fitted model (silhouettes.npz, silhouettes.mp4)"
    requires = ("pose",)
    reads = ("reader", "camera")
    produces = ("silhouettes",)
    files = (SILHOUETTES_NAME, SILHOUETTE_VIDEO_NAME)
    frame_pass = True

    def key(self, state: FitState) -> str | None:
        """:func:`silhouette_key` of the run's input, pose, template, cues and settings."""
        from torchcap.fit.chunks import can_chunk

        prob = state.detections.segmentation if state.detections is not None else None
        chunks = state.chunk_frames if can_chunk(state) else 0
        if state.model_masks is not None:
            return silhouette_key(state.reader.info.fingerprint, None, None, state.config,
                                  state.segmenter, prob, model_masks=state.model_masks,
                                  chunk_frames=chunks)
        return silhouette_key(state.reader.info.fingerprint, state.params, state.camera,
                              state.config, state.segmenter, prob, template=state.template,
                              chunk_frames=chunks)

    def run(self, state: FitState, extra: Sequence[FrameConsumer] = ()) -> None:
        """Segment every frame in one pass (with ``extra`` consumers), then write the results."""
        if state.model_masks is None and (state.params is None or state.template is None):
            raise ShapeError("the silhouette stage needs the fitted pose and template, or "
                             "given model masks")
        key = self.key(state)
        assert key is not None
        chunked = segment_in_chunks(state, key, PARTS_DIR, "silhouette")
        consumer = SilhouetteConsumer(state, key, announce=not chunked)
        frame_pass(state, [consumer, *extra], "silhouette")


def segment_in_chunks(state: FitState, key: str, folder: str, label: str) -> bool:
    """Segment the clip chunk by chunk into checkpoint parts, when the run has chunks.

    The chunks (:func:`~torchcap.fit.chunks.segment_chunked`) run on the run's
    executor; each is written as a part ``<folder>/<first frame>.npz`` with ``key``,
    and parts an earlier run left are reused. The stage's frame pass then finds
    every frame checkpointed and only draws.

    Returns:
        Whether the clip was segmented in chunks (``False``: the frame pass segments).
    """
    from torchcap.fit.chunks import can_chunk, segment_chunked

    if not can_chunk(state):
        return False
    n = state.num_frames
    done = load_parts(state.out, key, n, folder)
    first = done.num_frames if done is not None else 0
    if first:
        state.say(f"{label}: resuming after {first} frames checkpointed in "
                  f"{state.out.file(folder)}")
    if first < n:
        t0 = time.perf_counter()
        bar = Progress(n, label, enabled=not state.quiet)

        def save(start: int, part: SilhouetteResult) -> None:
            save_part(state.out, folder, key, start, part, state.fps)

        try:
            segment_chunked(state, save, first, progress=lambda k: bar.advance_to(k, n))
        finally:
            bar.close()
        state.say(f"{label}: {n - first} frames segmented in chunks of {state.chunk_frames} "
                  f"({state.executor.describe()})")
        state.timings[label] = state.timings.get(label, 0.0) + time.perf_counter() - t0
    return True


def save_part(out: OutputDir, folder: str, key: str | None, start: int,
              part: SilhouetteResult, fps: float) -> None:
    """Write the checkpoint part ``<folder>/<start>.npz`` of a run of frames, atomically."""
    arrays: dict[str, Any] = silhouette_arrays(part, fps)
    arrays["key"] = np.asarray(str(key))
    arrays["start"] = np.asarray(start, dtype=np.int64)
    with out.atomic(f"{folder}/{start:07d}.npz") as tmp, open(tmp, "wb") as fh:
        np.savez(fh, **arrays)


class SilhouetteConsumer:
    """The silhouette stage in a frame pass: segment, draw the contour, checkpoint, write.

    With a ``resume_key``, every :data:`~torchcap.silhouette.stage.CHUNK_FRAMES`
    frames are checkpointed to ``silhouettes.parts/<first frame>.npz`` (the
    ``silhouettes.npz`` arrays of those frames plus the key); a later run with
    the same key resumes after the checkpointed frames (parts with another key,
    or after a gap, are ignored), and the parts are deleted once
    ``silhouettes.npz`` is written.

    Args:
        state: The run: its output folder, config, segmenter, the detections'
            person-probability maps, and given model masks if any.
        resume_key: Identifies the inputs for checkpoints; ``None``: no checkpoints.
        folder: The checkpoints' folder in the output folder.
        announce: Say when checkpointed frames are resumed.
    """

    label = "silhouette"
    needs_normals = False

    def __init__(self, state: FitState, resume_key: str | None,
                 folder: str = PARTS_DIR, *, announce: bool = True) -> None:
        self.state, self.key, self.folder = state, resume_key, folder
        self.out = state.out
        self.n = state.num_frames
        prob = state.detections.segmentation if state.detections is not None else None
        done = (None if resume_key is None
                else load_parts(self.out, resume_key, self.n, folder))
        if done is not None and announce:
            state.say(f"silhouette: resuming after {done.num_frames} frames checkpointed in "
                      f"{self.out.file(folder)}")
        self.segmenter = ClipSegmenter(state.config.silhouette, state.segmenter, prob=prob,
                                       num_frames=self.n, done=done,
                                       on_chunk=self._save if resume_key else None,
                                       chunk=stage.CHUNK_FRAMES)
        self.video_seconds = 0.0

    def _save(self, start: int, part: SilhouetteResult) -> None:
        save_part(self.out, self.folder, self.key, start, part, self.state.fps)

    def open(self, stack: contextlib.ExitStack) -> None:
        """Open the contour video's writer."""
        reader = self.state.reader
        self.writer = stack.enter_context(open_video_writer(
            self.out.claim(SILHOUETTE_VIDEO_NAME), reader.width, reader.height, self.state.fps))

    def needs_view(self, i: int) -> bool:
        """The rendered ``M`` is used where a frame is segmented and no mask was given."""
        return self.state.model_masks is None and self.segmenter.needs_masks(i)

    def add(self, i: int, frame: np.ndarray, view: ModelView | None) -> None:
        """Segment frame ``i`` and draw its contour."""
        m: np.ndarray | None = None
        r: np.ndarray | None = None
        if self.state.model_masks is not None:
            m = self.state.model_masks[i]
        elif view is not None:
            m, r = frame_masks(view, self.state.config.silhouette)
        s = self.segmenter.add(frame, m, r)
        t = time.perf_counter()
        self.writer.write(draw_contour(np.ascontiguousarray(frame.copy()), s))
        self.video_seconds += time.perf_counter() - t

    def finish(self, state: FitState, count: int) -> None:
        """Check the count, write ``silhouettes.npz`` and drop the checkpoints."""
        if count != self.n:
            raise ShapeError(f"{self.n} frames expected but {count} were segmented; the video "
                             "decodes to another frame count")
        result = self.segmenter.result()
        arrays: dict[str, Any] = silhouette_arrays(result, state.fps)
        with self.out.atomic(SILHOUETTES_NAME) as tmp, open(tmp, "wb") as fh:
            np.savez_compressed(fh, **arrays)
        state.defer_drop(self.folder)  # dropped when the whole run is done
        state.files.extend([self.out.file(SILHOUETTES_NAME), self.out.file(SILHOUETTE_VIDEO_NAME)])
        state.timings["silhouette_video"] = (state.timings.get("silhouette_video", 0.0)
                                             + self.video_seconds)
        state.silhouettes = result


def load_parts(out_dir: OutputDir, key: str, num_frames: int,
               folder: str = PARTS_DIR) -> SilhouetteResult | None:
    """The checkpointed silhouettes of an interrupted run with this ``key``, or ``None``.

    Parts are read in frame order from frame 0 while they are contiguous, carry
    ``key`` and fit in ``num_frames``; anything else (another key, a gap, an
    unreadable file) ends the run of usable parts.

    Args:
        out_dir: The output folder.
        key: The inputs' key (:class:`SilhouetteConsumer`).
        num_frames: Frames of the clip.
        folder: The parts' folder (the refine stage's second pass keeps its own).

    Returns:
        The joined parts, or ``None`` when there is none to use.
    """
    parts: list[SilhouetteResult] = []
    frame = 0
    for name in _part_names(out_dir, folder):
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


def _part_names(out_dir: OutputDir, folder: str = PARTS_DIR) -> list[str]:
    """The checkpoint files torchcap wrote in ``out_dir/folder`` (relative names), sorted."""
    return sorted(n for n in out_dir.owned if n.startswith(folder + "/"))


def drop_parts(out_dir: OutputDir, folder: str = PARTS_DIR) -> None:
    """Delete a stage's checkpoints in ``folder`` (only files torchcap wrote), then the folder.

    ``folder`` defaults to :class:`SilhouetteConsumer`'s; the refine stage keeps its own.
    """
    out_dir.drop_folder(folder)


__all__ = ["SilhouetteConsumer", "SilhouetteStage", "drop_parts", "load_parts", "save_part",
           "segment_in_chunks", "silhouette_key"]
