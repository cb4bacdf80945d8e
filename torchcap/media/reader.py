"""One reader of a run's input, shared by every stage: decoded once where memory allows.

A ``torchcap fit`` or ``torchcap segment`` run opens its input once, as a
:class:`FrameReader`. Its first pass decodes the frames from the file (a
video, or a folder of images); while the decoded frames fit the memory budget
(``runtime.frame_cache_mb``, :data:`DEFAULT_BUDGET_MB` MiB by default: 300
frames of 1080p take 1.8 GiB) it keeps them, and later passes are served from
memory. Keeping costs about what a decode does (fresh pages for every frame), so
the run sets :attr:`FrameReader.keep` off for its last pass over the frames. A
clip larger than the budget is streamed: each later pass opens the file again
and decodes it anew (the kept frames are dropped as soon as the budget is
passed). :attr:`FrameReader.decodes` counts the passes that read the
file.

The input tells the truth: a video whose container promises more frames than
decode (truncated, corrupt) and a folder with unreadable images (skipped) are
checked at the end of the first full pass (:meth:`FrameReader.input_frames`).
Fewer than half of the promised frames stop the run with an error, unless
``allow_partial`` (``--allow-partial``); otherwise a shortfall is warned about,
with both counts, once.

Example:
    >>> import numpy as np
    >>> class Three(FrameSource):
    ...     name, width, height, fps, count = "three", 2, 1, 30.0, 3
    ...     def __iter__(self):
    ...         return iter(np.zeros((3, 1, 2, 3), np.uint8))
    >>> reader = FrameReader(Three, budget_bytes=1 << 20)
    >>> [len(list(reader)) for _ in range(2)], reader.decodes
    ([3, 3], 1)
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from torchcap.errors import ConfigError, InputFileError
from torchcap.media.sources import (
    DEFAULT_IMAGE_FPS,
    IMAGE_SUFFIXES,
    FrameSource,
    ImageFrames,
    VideoFrames,
)

DEFAULT_BUDGET_MB = 2048
"""Default memory budget of the decoded frames, MiB (``runtime.frame_cache_mb``)."""

MIB = 1 << 20


def video_fingerprint(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Identity of a video file: absolute path, size in bytes, mtime in nanoseconds.

    Raises:
        InputFileError: If the file is missing.
    """
    p = Path(path).resolve()
    try:
        st = p.stat()
    except OSError:
        raise InputFileError(f"{path}: no such video file; check the path") from None
    return {"kind": "video", "path": str(p), "size": int(st.st_size),
            "mtime_ns": int(st.st_mtime_ns)}


def images_fingerprint(folder: str | os.PathLike[str],
                       files: Iterable[str | os.PathLike[str]] | None = None) -> dict[str, Any]:
    """Identity of an image folder: absolute path and the sorted image names with sizes.

    Args:
        folder: The folder.
        files: The images used (default: every image file of the folder).

    Raises:
        InputFileError: If the folder is missing.
    """
    d = Path(folder).resolve()
    if not d.is_dir():
        raise InputFileError(f"{folder}: no such folder of images; check the --images path")
    if files is None:
        paths = [f for f in d.iterdir() if f.is_file() and f.suffix.lower() in IMAGE_SUFFIXES]
    else:
        paths = [Path(f) for f in files]
    images = sorted([Path(f).name, int(Path(f).stat().st_size)] for f in paths)
    return {"kind": "images", "path": str(d), "images": images}


@dataclass(frozen=True)
class SourceInfo:
    """What a run knows of its input before reading it.

    Attributes:
        name: The input's name for messages.
        width: Frame width.
        height: Frame height.
        fps: Frame rate.
        count: Frame count (a video's is an estimate), or ``None`` when unknown.
        exact_count: Whether ``count`` is exact (a folder of images) or the
            container's estimate (a video).
        fingerprint: Identity of the input for caches and checkpoints
            (:func:`video_fingerprint` or :func:`images_fingerprint`).
    """

    name: str
    width: int
    height: int
    fps: float
    count: int | None
    exact_count: bool
    fingerprint: dict[str, Any]


class FrameReader(FrameSource):
    """The frames of a run's input, read by every stage; decoded once within the budget.

    Args:
        open_source: Opens a fresh :class:`FrameSource` of the input (called once
            here, and again for each streamed pass).
        budget_bytes: Memory for the decoded frames; ``0`` never keeps them.
        fingerprint: The input's identity (:attr:`info`).
        exact_count: Whether the source's ``count`` is exact.

    Raises:
        ConfigError: If ``budget_bytes`` is negative.
        InputFileError: If the input cannot be opened.
    """

    def __init__(self, open_source: Callable[[], FrameSource], *, budget_bytes: int,
                 fingerprint: dict[str, Any] | None = None, exact_count: bool = False,
                 allow_partial: bool = False, warn: Callable[[str], Any] | None = None) -> None:
        if budget_bytes < 0:
            raise ConfigError(f"runtime.frame_cache_mb must be >= 0, got {budget_bytes / MIB:g}")
        self._open = open_source
        self._source: FrameSource | None = open_source()
        src = self._source
        self.name, self.width, self.height = src.name, src.width, src.height
        self.fps, self.count = src.fps, src.count
        self.budget_bytes = int(budget_bytes)
        self.info = SourceInfo(src.name, src.width, src.height, src.fps, src.count, exact_count,
                               fingerprint or {})
        self._frames: list[np.ndarray] | None = None
        self.keep = True
        """Keep a decoding pass's frames (within the budget) for a later pass."""
        self.decodes = 0
        """Passes that decoded the input from the file (1 while the frames fit the budget)."""
        self.declared = src.count
        """Frames the input promised: the container's count, or the image files."""
        self.decoded: int | None = None
        """Frames the first full pass decoded (``None`` until one ended)."""
        self.unreadable: list[str] = []
        """Names of the images the first full pass skipped (unreadable)."""
        self.allow_partial = bool(allow_partial)
        self._warn = warn
        self.origin: tuple[str, str] | None = None
        """``("video", path)`` or ``("images", folder)`` (:meth:`open`), for pieces that
        open the input themselves (:mod:`torchcap.fit.chunks`); ``None`` otherwise."""

    @classmethod
    def open(cls, video: str | os.PathLike[str] | None = None,
             images: str | os.PathLike[str] | None = None, *,
             budget_mb: float = DEFAULT_BUDGET_MB, allow_partial: bool = False,
             warn: Callable[[str], Any] | None = None) -> FrameReader:
        """The reader of ``--video`` or ``--images`` (exactly one), at :data:`DEFAULT_IMAGE_FPS`.

        Args:
            video: The video file.
            images: The folder of images.
            budget_mb: Memory for the decoded frames, MiB.
            allow_partial: Go on when fewer than half of the promised frames decode.
            warn: Receives the one-line warning of a shortfall (default: none).

        Raises:
            ConfigError: If both or neither is given, or the budget is negative.
            InputFileError: If the input is missing or unreadable.
        """
        if (video is None) == (images is None):
            raise ConfigError("pass exactly one of --video FILE and --images DIR")
        budget = int(float(budget_mb) * MIB)
        if video is not None:
            v = video
            reader = cls(lambda: VideoFrames(v), budget_bytes=budget,
                         fingerprint=video_fingerprint(v), allow_partial=allow_partial,
                         warn=warn)
            reader.origin = ("video", str(Path(v).absolute()))
            return reader
        assert images is not None
        d = images
        first = ImageFrames(d, fps=DEFAULT_IMAGE_FPS)
        sources = [first]

        def open_images() -> FrameSource:
            return sources.pop() if sources else ImageFrames(d, fps=DEFAULT_IMAGE_FPS)

        reader = cls(open_images, budget_bytes=budget, exact_count=True,
                     fingerprint=images_fingerprint(first.name, first.files),
                     allow_partial=allow_partial, warn=warn)
        reader.origin = ("images", str(Path(d).absolute()))
        return reader

    @property
    def cached(self) -> bool:
        """Whether the decoded frames are kept (the first pass ended within the budget)."""
        return self._frames is not None

    def __iter__(self) -> Iterator[np.ndarray]:
        """Yield ``(H, W, 3)`` BGR uint8 frames: from memory after a kept pass, else decoded."""
        if self._frames is not None:
            yield from self._frames
            return
        source = self._source if self._source is not None else self._open()
        self._source = None
        self.decodes += 1
        keep: list[np.ndarray] | None = [] if self.budget_bytes > 0 and self.keep else None
        used = 0
        yielded = 0
        complete = False
        try:
            for frame in source:
                yielded += 1
                if keep is not None:
                    used += frame.nbytes
                    if used <= self.budget_bytes:
                        frame.setflags(write=False)  # shared by every later pass
                        keep.append(frame)
                    else:
                        keep = None
                yield frame
            complete = True
        finally:
            source.close()
        if complete and self.decoded is None:
            self.decoded = yielded
            self.unreadable = [Path(f).name for f in getattr(source, "unreadable", [])]
            self._check_decoded()
        if complete and keep is not None:
            self._frames = keep
            self.count = len(keep)

    def input_frames(self) -> dict[str, Any]:
        """What the input held, for the outputs (``fit.json``'s ``input_frames``).

        ``declared``: frames promised (a video container's count, ``None`` when it
        gives none; the image files); ``decoded``: frames the first full pass read
        (``None`` before one); ``unreadable``: the images skipped; ``partial``:
        fewer frames decoded than were promised.

        Example:
            >>> class Two(FrameSource):
            ...     name, width, height, fps, count = "two", 2, 1, 30.0, 2
            ...     def __iter__(self):
            ...         return iter(np.zeros((2, 1, 2, 3), np.uint8))
            >>> r = FrameReader(Two, budget_bytes=0)
            >>> _ = list(r)
            >>> r.input_frames()
            {'declared': 2, 'decoded': 2, 'unreadable': [], 'partial': False}
        """
        partial = (self.decoded is not None and self.declared is not None
                   and self.decoded < self.declared)
        return {"declared": self.declared, "decoded": self.decoded,
                "unreadable": list(self.unreadable), "partial": bool(partial)}

    def _check_decoded(self) -> None:
        """Hold the first full pass to the input rule: error below half, else warn."""
        n, promised = self.decoded, self.declared
        if n is None or promised is None or n >= promised:
            return
        if self.unreadable:
            names = ", ".join(self.unreadable[:3]) + (
                f" and {len(self.unreadable) - 3} more" if len(self.unreadable) > 3 else "")
            what = (f"{self.name}: {len(self.unreadable)} of {promised} images cannot be read "
                    f"({names}), {n} can")
            fix = "replace or remove the unreadable images"
        else:
            what = (f"{self.name}: the container says {promised} frames but only {n} decode "
                    "(truncated or corrupt)")
            fix = "re-export or re-download the video"
        if 2 * n < promised and not self.allow_partial:
            raise InputFileError(f"{what}; fewer than half is not a usable clip: {fix}, or "
                                 f"pass --allow-partial to use the {n} frames")
        if self._warn is not None:
            self._warn(f"warning: {what}; using the {n} frames")

    def preview(self, stop: int, step: int = 1) -> Iterator[tuple[int, np.ndarray]] | None:
        """From the kept frames, else from the open source (or a freshly opened one)."""
        if self._frames is not None:
            kept = self._frames
            return ((i, kept[i]) for i in range(0, min(int(stop), len(kept)), max(1, int(step))))
        if self._source is not None:
            return self._source.preview(stop, step)
        fresh = self._open()
        inner = fresh.preview(stop, step)
        if inner is None:
            fresh.close()
            return None

        def closing() -> Iterator[tuple[int, np.ndarray]]:
            try:
                yield from inner
            finally:
                fresh.close()

        return closing()

    def close(self) -> None:
        """Release the open source and the kept frames."""
        if self._source is not None:
            self._source.close()
            self._source = None
        self._frames = None


__all__ = [
    "DEFAULT_BUDGET_MB",
    "FrameReader",
    "SourceInfo",
    "images_fingerprint",
    "video_fingerprint",
]
