"""Silhouette extraction (stage 4): trimaps from the fitted model and GrabCut segmentation.

* :mod:`torchcap.silhouette.trimap`: the trimap from the model mask ``M`` and the
  skeleton mask ``R``, its pixel radii and crop box.
* :mod:`torchcap.silhouette.grabcut`: the OpenCV GrabCut baseline and mask
  post-processing.
* :mod:`torchcap.silhouette.segment`: torchcap's own GrabCut with the motion cue.
"""

from torchcap.silhouette.grabcut import DEFAULT_MARGIN_PX, grabcut_opencv, postprocess
from torchcap.silhouette.segment import (
    NEIGHBOUR_OFFSETS,
    pairwise_weights,
    segment_frame,
    temporal_gradient,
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
    "DEFAULT_MARGIN_PX",
    "FG",
    "NEIGHBOUR_OFFSETS",
    "PROB_BG",
    "PROB_FG",
    "Box",
    "check_trimap",
    "crop_box",
    "grabcut_opencv",
    "has_foreground",
    "make_trimap",
    "pairwise_weights",
    "person_height_px",
    "postprocess",
    "radii_for",
    "segment_frame",
    "temporal_gradient",
]
