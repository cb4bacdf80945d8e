"""Checkpoint parts of a stage: one ``.npz`` per finished piece, keyed by the stage's inputs.

The refine stage keeps a part per group of windows (``refine.parts/``), the surface stage
a part per window (``surface.parts/``). A part holds the piece's solution array, its
per-frame figures and the stage's key; a part with another key, another shape, a
non-finite solution or unreadable bytes is ignored, so a resumed run only reuses what
the same inputs produced. Parts are written atomically through the output folder and
dropped once the stage's output file holds the result.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from torchcap._version import __version__
from torchcap.fit.cache import inputs_digest
from torchcap.fit.outdir import OutputDir
from torchcap.fit.silhouette_stage import drop_parts
from torchcap.fit.state import FitState


def pose_fit_key(state: FitState, sections: Sequence[str], *, chunked: bool = False) -> str:
    """The checkpoint key of a stage that fits the current poses to the silhouettes.

    A hash of the poses, the valid frames, the silhouettes, the template, the camera,
    the config ``sections`` named and torchcap's version; with ``chunked`` (a stage
    whose result depends on the chunks), the run's chunk length when it has chunks.
    """
    assert state.params is not None and state.silhouettes is not None
    meta: dict[str, Any] = {name: dataclasses.asdict(getattr(state.config, name))
                            for name in sections}
    meta["torchcap"] = __version__
    meta["size"] = [state.camera.width, state.camera.height]
    if chunked and state.chunk_frames > 0:
        meta["chunk_frames"] = state.chunk_frames
    shape = [] if state.template is None else [state.template]
    return inputs_digest(meta, state.params, state.camera.K,
                         None if state.valid is None else np.asarray(state.valid),
                         state.silhouettes.packed, *shape)


class Parts:
    """The checkpoint parts ``<folder>/<first frame>.npz`` of one stage.

    Args:
        out: The output folder.
        key: The stage's checkpoint key.
        folder: The parts' folder inside ``out``.
        name: The key of the solution array in a part.
        figures: The keys of the per-frame figures.
    """

    def __init__(self, out: OutputDir, key: str, folder: str, name: str,
                 figures: Sequence[str]) -> None:
        self.out, self.key, self.folder = out, key, folder
        self.name, self.figures = name, tuple(figures)
        self.loaded = 0
        """Frames given back from parts so far."""

    def _file(self, first: int) -> str:
        return f"{self.folder}/{first:07d}.npz"

    def load_arrays(self, first: int, fits: Callable[[tuple[int, ...]], bool], frames: int
                    ) -> tuple[np.ndarray, dict[str, np.ndarray]] | None:
        """The solution (float64) and figures of the part at ``first``, if one fits.

        Args:
            first: The piece's first frame.
            fits: Whether a stored solution shape is the one wanted.
            frames: Frames the piece covers (counted in :attr:`loaded`).
        """
        name = self._file(first)
        if name not in self.out.owned or not self.out.file(name).is_file():
            return None
        try:
            with np.load(self.out.file(name)) as z:
                if str(z["key"]) != self.key or not fits(tuple(z[self.name].shape)):
                    return None
                x = z[self.name].astype(np.float64)
                figures = {k: z[k].copy() for k in self.figures}
        except (OSError, ValueError, KeyError):
            return None
        if not np.isfinite(x).all():
            return None
        self.loaded += frames
        return x, figures

    def save_arrays(self, first: int, x: np.ndarray, figures: dict[str, Any]) -> None:
        """Write the part of the piece at ``first`` atomically."""
        arrays: dict[str, Any] = {k: np.asarray(figures[k]) for k in self.figures}
        arrays[self.name] = np.asarray(x)
        arrays["key"] = np.asarray(self.key)
        with self.out.atomic(self._file(first)) as tmp, open(tmp, "wb") as fh:
            np.savez(fh, **arrays)

    def drop(self) -> None:
        """Delete the parts (only files torchcap wrote)."""
        drop_parts(self.out, self.folder)


__all__ = ["Parts", "pose_fit_key"]
