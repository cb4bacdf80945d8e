"""Writing videos: mp4v through OpenCV, atomically."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path

import cv2

from torchcap.atomic import atomic_path
from torchcap.errors import InputFileError


@contextlib.contextmanager
def open_video_writer(path: str | os.PathLike[str], width: int, height: int,
                      fps: float) -> Iterator[cv2.VideoWriter]:
    """An OpenCV ``VideoWriter`` (mp4v) whose file appears at ``path`` only when complete.

    The writer targets a temporary file beside ``path``; it is released and
    renamed onto ``path`` when the block ends normally, and deleted when the
    block raises.

    Args:
        path: Output file (``.mp4``, or another container OpenCV writes).
        width: Frame width, pixels.
        height: Frame height, pixels.
        fps: Frame rate.

    Yields:
        The open writer; it takes BGR ``uint8`` frames of ``width x height``.

    Raises:
        InputFileError: If OpenCV cannot write that file.
    """
    with atomic_path(path) as tmp:
        writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter.fourcc(*"mp4v"), float(fps),
                                 (int(width), int(height)))
        if not writer.isOpened():
            raise InputFileError(f"{Path(path)}: OpenCV cannot write a video here; use a .mp4 "
                                 "name in a writable folder")
        try:
            yield writer
        finally:
            writer.release()
