"""Evaluation: accuracy metrics of joints, silhouettes, surfaces and motion."""

from torchcap.eval.metrics import (
    acceleration_error,
    chamfer_distance,
    jitter,
    joint_errors_2d,
    mask_iou,
    mpjpe,
    pa_mpjpe,
    pck,
    procrustes_align,
    root_relative_mpjpe,
    scale_align,
    silhouette_iou,
    vertex_errors,
)
from torchcap.eval.sequence import (
    EvalReport,
    GroundTruth,
    Prediction,
    evaluate,
    load_ground_truth,
    load_prediction,
)

__all__ = [
    "EvalReport",
    "GroundTruth",
    "Prediction",
    "evaluate",
    "load_ground_truth",
    "load_prediction",
    "acceleration_error",
    "chamfer_distance",
    "jitter",
    "joint_errors_2d",
    "mask_iou",
    "mpjpe",
    "pa_mpjpe",
    "pck",
    "procrustes_align",
    "root_relative_mpjpe",
    "scale_align",
    "silhouette_iou",
    "vertex_errors",
]
