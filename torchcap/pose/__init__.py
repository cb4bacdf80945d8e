"""Batch-based pose estimation: skeleton motion from joint detections (stage 3).

:func:`estimate_motion` solves MonoPerfCap's window energy ``E2d + w3d E3d +
wd Ed`` with Levenberg-Marquardt over overlapping windows;
:func:`default_template_for` sizes the default template from the detections;
:func:`consistent_sides` relabels limb pairs whose left and right the detector
swapped for a few frames; :func:`e3d_operator` is the linear map through which
``E3d`` compares the skeletons (``pose.e3d_align``).
"""

from torchcap.pose.actor import default_template_for, estimate_bone_lengths, scale_template
from torchcap.pose.alignment import LIMB_ROOTS, TORSO_JOINTS, align_joints, e3d_operator
from torchcap.pose.data import PoseData, prepare, rescale_to_bones, root_translation
from torchcap.pose.dct import dct_basis, dct_null_space
from torchcap.pose.estimate import MotionEstimate, estimate_motion, initialise, param_scales
from torchcap.pose.sides import SIDE_GROUPS, consistent_sides, swap_sides
from torchcap.pose.windows import blend_weights, window_spans

__all__ = [
    "LIMB_ROOTS",
    "SIDE_GROUPS",
    "TORSO_JOINTS",
    "MotionEstimate",
    "PoseData",
    "align_joints",
    "blend_weights",
    "consistent_sides",
    "dct_basis",
    "dct_null_space",
    "default_template_for",
    "estimate_bone_lengths",
    "e3d_operator",
    "estimate_motion",
    "initialise",
    "param_scales",
    "prepare",
    "rescale_to_bones",
    "root_translation",
    "scale_template",
    "swap_sides",
    "window_spans",
]
