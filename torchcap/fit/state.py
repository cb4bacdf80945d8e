"""The data of one ``torchcap fit`` run and the protocol of its stages.

* :class:`FitState`: what the stages read and produce, one per run (typed
  fields; a stage names the ones it reads and produces);
* :class:`Stage`: a stage's declaration (name, prerequisites, reads,
  products, checkpoint key, files) and its :meth:`Stage.run`;
* :class:`FrameConsumer` and :func:`frame_pass`: one walk over the frames of
  the run's :class:`~torchcap.media.reader.FrameReader`, rendering each
  frame's :class:`~torchcap.render.model.ModelView` once for every consumer.

The stages themselves are in :mod:`torchcap.fit.detect_stage`,
:mod:`torchcap.fit.pose_stage` and :mod:`torchcap.fit.silhouette_stage`;
:mod:`torchcap.fit.stages` lists them and runs them (docs/architecture.md).
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, ClassVar, Protocol

import numpy as np
import torch

from torchcap.camera.camera import Camera
from torchcap.config import Config
from torchcap.detect.result import DetectionResult
from torchcap.detect.subject import SubjectSpec
from torchcap.fit.outdir import OutputDir
from torchcap.media.reader import FrameReader
from torchcap.parallel import Executor
from torchcap.pose.estimate import MotionEstimate
from torchcap.progress import Progress
from torchcap.render.model import ModelRenderer, ModelView
from torchcap.rig.template import Template
from torchcap.silhouette.stage import SilhouetteResult

if TYPE_CHECKING:
    from torchcap.refine.refine import RefineResult
    from torchcap.surface.surface import SurfaceResult

MOTION_NAME = "motion.npz"
BVH_NAME = "motion.bvh"
TEMPLATE_NAME = "template.npz"
"""The template the motion refers to (``Template.load`` reads it; ``motion.npz`` names it)."""
OVERLAY_NAME = "overlay.mp4"
CONFIG_NAME = "config.yaml"
SILHOUETTES_NAME = "silhouettes.npz"
SILHOUETTE_VIDEO_NAME = "silhouettes.mp4"
PARTS_DIR = "silhouettes.parts"
"""Folder of the silhouette stage's checkpoints, inside the output folder."""

MIN_FRAMES = 2
ENERGY_KEYS = ("e2d", "e3d", "ed")

@dataclass
class FitState:
    """What the stages of one run read and produce (one per run).

    Attributes:
        reader: The run's one reader of its input.
        camera: The camera.
        config: The resolved configuration.
        out: The output folder.
        say: Receives one-line messages.
        quiet: No progress bars.
        segmenter: The silhouette stage's segmenter.
        detector: Detector spec file (``None``: BlazePose).
        subject: ``--subject``.
        models_dir: Folder of installed models.
        fps: Frame rate (the detections' once they exist).
        template: The actor template (``None`` until the pose stage sizes the
            default one).
        detections: The clip's detections.
        motion: The batch pose estimate.
        params: The current pose ``(N, 33)`` float64, camera frame.
        valid: ``(N,)`` bool: frames with a detected person.
        model_masks: Given model masks ``(N, H, W)`` replacing the rendered
            template's ``M`` (``torchcap segment --model-masks``).
        silhouettes: The silhouettes (the refined pose's once ``refine`` re-extracts them).
        refinement: The refine stage's result (refined and batch poses, figures).
        surface: The surface stage's result (deformed vertices per frame); the
            overlay draws it.
        files: Files written, in order.
        timings: Seconds per stage and per part of a frame pass.
        cache_used: Whether the detections came from the cache.
        cache_reason: Why the cache was (not) used.
        rasterised: Rasterisations of the template by the render service.
        finished_parts: Checkpoint folders of finished stages, deleted at the end
            of the run (:meth:`defer_drop`).
        chunk_frames: Frames per chunk of the clip (``runtime.chunk_frames``, or
            300 on Ray when it is 0; 0: one piece).
        executor: Where the stages' pieces run (here, or Ray tasks with
            ``--ray-address``; :mod:`torchcap.parallel`).
    """

    reader: FrameReader
    camera: Camera
    config: Config
    out: OutputDir
    say: Callable[[str], None]
    quiet: bool = False
    segmenter: str = "torchcap"
    detector: str | None = None
    subject: SubjectSpec = field(default_factory=SubjectSpec)
    models_dir: str | None = None
    fps: float = 0.0
    template: Template | None = None
    detections: DetectionResult | None = None
    motion: MotionEstimate | None = None
    params: torch.Tensor | None = None
    valid: np.ndarray | None = None
    model_masks: np.ndarray | None = None
    silhouettes: SilhouetteResult | None = None
    refinement: RefineResult | None = None
    surface: SurfaceResult | None = None
    files: list[Path] = field(default_factory=list)
    timings: dict[str, float] = field(default_factory=dict)
    cache_used: bool = False
    cache_reason: str = ""
    rasterised: int = 0
    finished_parts: list[str] = field(default_factory=list)
    chunk_frames: int = 0
    executor: Executor = field(default_factory=Executor)

    def defer_drop(self, folder: str) -> None:
        """Keep a finished stage's checkpoint ``folder`` until the run is done.

        A run interrupted after the stage (e.g. in the exports) resumes from the
        checkpoints without solving it again; :meth:`drop_finished` deletes them
        once the run has written everything.
        """
        if folder not in self.finished_parts:
            self.finished_parts.append(folder)

    def drop_finished(self) -> None:
        """Delete the checkpoints of the finished stages (:meth:`defer_drop`)."""
        for folder in self.finished_parts:
            self.out.drop_folder(folder)
        self.finished_parts.clear()

    def add_timings(self, prefix: str, timings: dict[str, float]) -> None:
        """Add a core's part timings (seconds) as ``<prefix>_<part>``, its ``total`` left out."""
        for part, seconds in timings.items():
            if part != "total":
                key = f"{prefix}_{part}"
                self.timings[key] = self.timings.get(key, 0.0) + seconds

    @property
    def num_frames(self) -> int:
        """Frames of the clip: the detections', else the pose's, else the reader's count."""
        if self.detections is not None:
            return self.detections.num_frames
        if self.params is not None:
            return int(self.params.shape[0])
        if self.model_masks is not None:
            return len(self.model_masks)
        return int(self.reader.count or 0)


class FrameConsumer(Protocol):
    """One consumer of a frame pass: it gets every frame with its lazily rendered view."""

    label: str
    """Its key in :attr:`FitState.timings`."""

    needs_normals: bool
    """Whether it shades the views (the renderer then skins the vertex normals too)."""

    def open(self, stack: contextlib.ExitStack) -> None:
        """Open writers on ``stack`` (closed, atomically, when the pass ends)."""

    def needs_view(self, i: int) -> bool:
        """Whether frame ``i``'s rendered view is used."""

    def add(self, i: int, frame: np.ndarray, view: ModelView | None) -> None:
        """Take frame ``i`` (and its view, ``None`` where no consumer needs it)."""

    def finish(self, state: FitState, count: int) -> None:
        """After the last of ``count`` frames: hand results to ``state``, write files."""


class Stage:
    """A stage of the pipeline (module doc); subclasses set the class attributes."""

    name: ClassVar[str]
    summary: ClassVar[str] = ""
    """One line for ``--stages`` and ``torchcap fit --help``."""
    requires: ClassVar[tuple[str, ...]] = ()
    reads: ClassVar[tuple[str, ...]] = ()
    produces: ClassVar[tuple[str, ...]] = ()
    files: ClassVar[tuple[str, ...]] = ()
    frame_pass: ClassVar[bool] = False
    """Whether the stage walks the frames over the rendered views of ``params`` (a stage
    that produces ``params`` and walks the frames renders its new ``params``)."""

    def key(self, state: FitState) -> str | None:
        """The checkpoint key of this stage's results (``None``: no checkpoint)."""
        return None

    def run(self, state: FitState, extra: Sequence[FrameConsumer] = ()) -> None:
        """Run on ``state``; a frame pass also feeds ``extra`` consumers."""
        raise NotImplementedError(self.name)


def frame_pass(state: FitState, consumers: Sequence[FrameConsumer], label: str) -> int:
    """Walk the frames once, rendering each frame's view once for every consumer.

    Args:
        state: The run (its reader, and ``template``/``params`` for the views).
        consumers: Fed in order with each frame.
        label: The progress bar's label.

    Returns:
        The number of frames walked (at most the clip's ``N``).
    """
    n = state.num_frames
    renderer = None
    if state.params is not None and state.template is not None:
        renderer = ModelRenderer(state.template, state.camera, state.params,
                                 normals=any(c.needs_normals for c in consumers),
                                 vertices=None if state.surface is None
                                 else state.surface.vertices)
    bar = Progress(n, label, enabled=not state.quiet)
    spent = dict.fromkeys([c.label for c in consumers] + ["read", "render"], 0.0)
    count = 0
    try:
        with contextlib.ExitStack() as stack:
            for c in consumers:
                c.open(stack)
            frames = iter(state.reader)
            t = time.perf_counter()
            for i, frame in enumerate(frames):
                if i >= n:
                    break
                now = time.perf_counter()
                spent["read"] += now - t
                view = None
                if renderer is not None and any(c.needs_view(i) for c in consumers):
                    view = renderer.view(i)
                    _ = view.fragments  # rasterise here, so that "render" times it
                t = time.perf_counter()
                spent["render"] += t - now
                for c in consumers:
                    c.add(i, frame, view)
                    t1 = time.perf_counter()
                    spent[c.label] += t1 - t
                    t = t1
                count += 1
                bar.update(1)
            close = getattr(frames, "close", None)
            if close is not None:
                close()
        for c in consumers:  # the writers are closed (renamed into place) by now
            t = time.perf_counter()
            c.finish(state, count)
            spent[c.label] += time.perf_counter() - t
    finally:
        bar.close()
    for k, v in spent.items():
        state.timings[k] = state.timings.get(k, 0.0) + v
    if renderer is not None:
        state.rasterised += renderer.rasterised
    return count
