"""Reading the input: frame sources over a video file or a folder of images.

* :mod:`torchcap.media.sources`: :class:`FrameSource` and its two kinds,
  :class:`VideoFrames` and :class:`ImageFrames`, plus read-ahead helpers.
"""

from torchcap.media.sources import (
    DEFAULT_IMAGE_FPS,
    IMAGE_SUFFIXES,
    FrameSource,
    ImageFrames,
    VideoFrames,
)

__all__ = ["DEFAULT_IMAGE_FPS", "IMAGE_SUFFIXES", "FrameSource", "ImageFrames", "VideoFrames"]
