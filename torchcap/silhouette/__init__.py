"""Silhouette extraction (stage 4): trimaps from the fitted model and GrabCut segmentation.

* :mod:`torchcap.silhouette.trimap`: the trimap from the model mask ``M`` and the
  skeleton mask ``R``, its pixel radii and crop box.
* :mod:`torchcap.silhouette.grabcut`: the OpenCV GrabCut baseline and mask
  post-processing.
* :mod:`torchcap.silhouette.segment`: torchcap's own GrabCut with the motion cue.
* :mod:`torchcap.silhouette.stage`: the whole stage over a clip: model masks,
  segmentation with either segmenter, ``silhouettes.npz`` arrays and the contour video.
"""

from torchcap.silhouette.grabcut import DEFAULT_MARGIN_PX, grabcut_opencv, postprocess
from torchcap.silhouette.segment import (
    NEIGHBOUR_OFFSETS,
    pairwise_weights,
    segment_frame,
    temporal_gradient,
)
from torchcap.silhouette.stage import (
    CHUNK_FRAMES,
    SEGMENTERS,
    STATUS_EMPTY,
    STATUS_REUSED,
    STATUS_SEGMENTED,
    SilhouetteResult,
    check_result,
    check_segmenter,
    concat_results,
    draw_contour,
    extract_silhouettes,
    mask_iou,
    model_mask,
    model_masks,
    resize_prob,
    result_from_arrays,
    silhouette_arrays,
    write_silhouette_video,
)
from torchcap.silhouette.trimap import (
    BG,
    FG,
    PROB_BG,
    PROB_FG,
    Box,
    check_trimap,
    crop_box,
    has_foreground,
    make_trimap,
    person_height_px,
    radii_for,
)

__all__ = [
    "BG",
    "CHUNK_FRAMES",
    "DEFAULT_MARGIN_PX",
    "FG",
    "NEIGHBOUR_OFFSETS",
    "PROB_BG",
    "PROB_FG",
    "SEGMENTERS",
    "STATUS_EMPTY",
    "STATUS_REUSED",
    "STATUS_SEGMENTED",
    "Box",
    "SilhouetteResult",
    "check_result",
    "check_segmenter",
    "check_trimap",
    "concat_results",
    "crop_box",
    "draw_contour",
    "extract_silhouettes",
    "grabcut_opencv",
    "has_foreground",
    "make_trimap",
    "mask_iou",
    "model_mask",
    "model_masks",
    "pairwise_weights",
    "person_height_px",
    "postprocess",
    "radii_for",
    "resize_prob",
    "result_from_arrays",
    "segment_frame",
    "silhouette_arrays",
    "temporal_gradient",
    "write_silhouette_video",
]
