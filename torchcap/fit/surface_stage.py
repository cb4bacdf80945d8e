"""The ``surface`` stage: the non-rigid surface of every frame (stage 6).

:class:`SurfaceStage` deforms the pose-refined template of each frame with the
embedded deformation graph to meet the silhouettes the refine stage extracted
again (:func:`~torchcap.surface.refine_surface`) and writes ``surface.npz``
(docs/formats.md). Finished windows are checkpointed in ``surface.parts/``, so an
interrupted run resumes; they are dropped once ``surface.npz`` is written. The
overlay video then shows the deformed surface.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from torchcap.errors import ShapeError
from torchcap.fit.outdir import OutputDir
from torchcap.fit.parts import Parts, pose_fit_key
from torchcap.fit.state import FitState, FrameConsumer, Stage
from torchcap.progress import Progress
from torchcap.surface import STATUS_NAMES, SurfaceResult, refine_surface
from torchcap.surface.surface import FIGURES

SURFACE_NAME = "surface.npz"
"""The surface stage's output file."""

SURFACE_PARTS_DIR = "surface.parts"
"""Folder of the surface stage's checkpoints (one file per window)."""


def surface_key(state: FitState) -> str:
    """A hash of everything the surface depends on (its checkpoint key).

    The poses, the valid frames, the silhouettes, the template, the camera, the
    ``surface`` and ``solver`` config sections and torchcap's version.
    """
    return pose_fit_key(state, ("surface", "solver"), chunked=True)


class SurfaceParts(Parts):
    """The surface stage's checkpoints: ``surface.parts/<first frame>.npz`` per window.

    Implements :class:`~torchcap.surface.surface.Checkpoint`
    (:class:`~torchcap.fit.parts.Parts`).
    """

    def __init__(self, out: OutputDir, key: str) -> None:
        super().__init__(out, key, SURFACE_PARTS_DIR, "node_params", FIGURES)

    def load(self, first: int, frames: int) -> Any:
        """The window's node parameters ``(W, M, 6)`` and figures, if its part fits."""
        return self.load_arrays(first, lambda s: len(s) == 3 and s[0] == frames, frames)

    def save(self, first: int, result: Any) -> None:
        """Write the window's part atomically."""
        x, figures = result
        self.save_arrays(first, np.asarray(x), figures)


def surface_arrays(result: SurfaceResult, fps: float) -> dict[str, np.ndarray]:
    """The arrays of ``surface.npz`` (docs/formats.md), each checked finite.

    Raises:
        ShapeError: If an array holds NaN or inf (never expected: the stage falls back).
    """
    g = result.graph
    arrays: dict[str, np.ndarray] = {
        "vertices": np.asarray(result.vertices, np.float32),
        "faces": np.asarray(result.faces, np.int64),
        "node_params": np.asarray(result.node_params, np.float32),
        "node_vertex": g.node_vertex.cpu().numpy().astype(np.int64),
        "graph_edges": g.edges.cpu().numpy().astype(np.int64),
        "node_radius": g.radius.cpu().numpy().astype(np.float32),
        "cost": np.asarray(result.cost, np.float64),
        "cost_start": np.asarray(result.cost_start, np.float64),
        "arap": np.asarray(result.arap, np.float64),
        "matches": np.asarray(result.matches, np.int64),
        "status": np.asarray(result.status, np.int8),
        "status_names": np.asarray(STATUS_NAMES),
        "fps": np.asarray(float(fps)),
    }
    for key, value in arrays.items():
        if value.dtype.kind == "f" and not np.isfinite(value).all():
            raise ShapeError(f"surface.npz: {key} is not finite; this is a bug, please report it")
    return arrays


class SurfaceStage(Stage):
    """The embedded deformation graph of every frame, solved against the silhouettes."""

    name = "surface"
    summary = ("non-rigid surface: an embedded deformation graph of the refined template "
               "fitted to the silhouettes (surface.npz)")
    requires = ("refine",)
    reads = ("camera", "template", "params", "silhouettes")
    produces = ("surface",)
    files = (SURFACE_NAME,)

    def key(self, state: FitState) -> str:
        """:func:`surface_key`: the checkpoints of an interrupted run with this key are reused."""
        return surface_key(state)

    def run(self, state: FitState, extra: Sequence[FrameConsumer] = ()) -> None:
        """Solve the surface and write ``surface.npz``."""
        assert state.template is not None and state.params is not None
        bar = Progress(state.num_frames, "surface", enabled=not state.quiet)

        parts = SurfaceParts(state.out, self.key(state))
        try:
            result = refine_surface(state.silhouettes, state.template, state.camera,
                                    state.params, state.config, valid=state.valid,
                                    progress=bar.advance_to, checkpoint=parts,
                                    chunk_frames=state.chunk_frames, executor=state.executor)
        finally:
            bar.close()
        if parts.loaded:
            state.say(f"surface: resumed {parts.loaded} frames checkpointed in "
                      f"{state.out.file(SURFACE_PARTS_DIR)}")
        arrays = surface_arrays(result, state.fps)
        with state.out.atomic(SURFACE_NAME) as tmp, open(tmp, "wb") as fh:
            np.savez_compressed(fh, allow_pickle=False, **arrays)
        state.files.append(state.out.file(SURFACE_NAME))
        state.defer_drop(SURFACE_PARTS_DIR)
        state.add_timings("surface", result.timings)
        counts = np.bincount(result.status, minlength=len(STATUS_NAMES))
        kept = ", ".join(f"{int(c)} {name}" for name, c in zip(STATUS_NAMES, counts, strict=True)
                         if c and name != "surfaced")
        state.say(f"surface: {int(counts[0])} of {len(result.status)} frames deformed, "
                  f"{result.graph.num_nodes} graph nodes"
                  + (f"; kept the previous frame's graph or fell back: {kept}" if kept else ""))
        state.surface = result


__all__ = ["SURFACE_NAME", "SURFACE_PARTS_DIR", "SurfaceParts", "SurfaceStage",
           "surface_arrays", "surface_key"]
