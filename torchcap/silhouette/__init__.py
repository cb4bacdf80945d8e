"""Silhouette extraction (stage 4): trimaps from the fitted model and GrabCut segmentation.

What users call:

* :func:`extract_silhouettes` (a loop over :class:`ClipSegmenter`): the stage over a
  clip, from frames and per-frame model masks (:func:`model_masks`, or your own);
* :func:`segment_frame`: torchcap's GrabCut of one frame and its trimap
  (:func:`make_trimap`), :func:`grabcut_opencv` the OpenCV baseline;
* :class:`SilhouetteResult`, :func:`silhouette_arrays` / :func:`result_from_arrays`
  (``silhouettes.npz``) and :func:`write_silhouette_video`.

The modules hold the rest: :mod:`~torchcap.silhouette.trimap` (radii, crop
boxes, labels), :mod:`~torchcap.silhouette.segment` (graph weights, the motion
cue), :mod:`~torchcap.silhouette.grabcut` and :mod:`~torchcap.silhouette.stage`.
"""

from torchcap.silhouette.grabcut import grabcut_opencv
from torchcap.silhouette.segment import segment_frame
from torchcap.silhouette.stage import (
    SEGMENTERS,
    ClipSegmenter,
    SilhouetteResult,
    extract_silhouettes,
    frame_masks,
    model_masks,
    result_from_arrays,
    silhouette_arrays,
    write_silhouette_video,
)
from torchcap.silhouette.trimap import make_trimap

__all__ = [
    "SEGMENTERS",
    "ClipSegmenter",
    "SilhouetteResult",
    "extract_silhouettes",
    "frame_masks",
    "grabcut_opencv",
    "make_trimap",
    "model_masks",
    "result_from_arrays",
    "segment_frame",
    "silhouette_arrays",
    "write_silhouette_video",
]
