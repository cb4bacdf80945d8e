"""Batch-based pose estimation: skeleton motion from joint detections (stage 3).

:func:`estimate_motion` solves MonoPerfCap's window energy ``E2d + w3d E3d +
wd Ed`` with Levenberg-Marquardt over overlapping windows;
:func:`default_template_for` sizes the default template from the detections;
:func:`consistent_sides` relabels limb pairs whose left and right the detector
swapped for a few frames; :func:`e3d_operator` is the linear map through which
``E3d`` compares the skeletons (``pose.e3d_align``). The DCT subspace
(:func:`dct_basis`, :func:`dct_null_space`) and the windows
(:func:`window_spans`) serve other temporal fits too.

The modules hold the rest: :mod:`~torchcap.pose.data` (the fit's inputs),
:mod:`~torchcap.pose.estimate` (initialisation, scales), :mod:`~torchcap.pose.windows`
(blending), :mod:`~torchcap.pose.alignment` (the parts).
"""

from torchcap.pose.actor import default_template_for, estimate_bone_lengths, scale_template
from torchcap.pose.alignment import align_joints, e3d_operator
from torchcap.pose.dct import dct_basis, dct_null_space
from torchcap.pose.estimate import MotionEstimate, estimate_motion
from torchcap.pose.sides import SIDE_GROUPS, consistent_sides, swap_sides
from torchcap.pose.windows import window_spans

__all__ = [
    "SIDE_GROUPS",
    "MotionEstimate",
    "align_joints",
    "consistent_sides",
    "dct_basis",
    "dct_null_space",
    "default_template_for",
    "e3d_operator",
    "estimate_bone_lengths",
    "estimate_motion",
    "scale_template",
    "swap_sides",
    "window_spans",
]
