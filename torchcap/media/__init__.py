"""Reading the input: frame sources over a video file or a folder of images.

* :mod:`torchcap.media.sources`: :class:`FrameSource` and its two kinds,
  :class:`VideoFrames` and :class:`ImageFrames`, plus read-ahead helpers;
* :mod:`torchcap.media.reader`: :class:`FrameReader`, the one reader of a run's
  input that every stage shares (decoded once within a memory budget), and the
  input's identity (:class:`SourceInfo`, :func:`video_fingerprint`,
  :func:`images_fingerprint`).
"""

from torchcap.media.reader import (
    DEFAULT_BUDGET_MB,
    FrameReader,
    SourceInfo,
    images_fingerprint,
    video_fingerprint,
)
from torchcap.media.sources import (
    DEFAULT_IMAGE_FPS,
    IMAGE_SUFFIXES,
    FrameSource,
    ImageFrames,
    VideoFrames,
)

__all__ = [
    "DEFAULT_BUDGET_MB",
    "DEFAULT_IMAGE_FPS",
    "IMAGE_SUFFIXES",
    "FrameReader",
    "FrameSource",
    "ImageFrames",
    "SourceInfo",
    "VideoFrames",
    "images_fingerprint",
    "video_fingerprint",
]
