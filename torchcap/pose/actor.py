"""The actor's size when no template is given: bone lengths from the 3D detections.

The detector's 3D joints are normalised to an average body, so their bone
lengths (a robust median over frames) give a plausible scale. The default
template is scaled uniformly to match: the ratio of the summed median bone
lengths to the default skeleton's.
"""

from __future__ import annotations

import numpy as np
import torch

from torchcap.errors import InputFileError
from torchcap.pose.data import bone_lengths_of
from torchcap.rig.skeleton import Skeleton
from torchcap.rig.template import Template

DEFAULT_HEIGHT_M = 1.75
MIN_SCALE, MAX_SCALE = 0.6, 1.3
"""Accepted range of the estimated scale relative to a 1.75 m actor."""


def estimate_bone_lengths(joints3d: np.ndarray | torch.Tensor,
                          valid: np.ndarray | torch.Tensor) -> torch.Tensor:
    """Median bone lengths ``(16,)`` over the valid frames of ``joints3d (N, 16, 3)``.

    Raises:
        InputFileError: If no frame is valid.
    """
    j = torch.as_tensor(np.asarray(joints3d), dtype=torch.float64)
    ok = torch.as_tensor(np.asarray(valid), dtype=torch.bool) & torch.isfinite(j).all(-1).all(-1)
    if not bool(ok.any()):
        raise InputFileError("no frame has 3D joints to estimate the actor's size from; give "
                             "--template")
    return bone_lengths_of(j[ok]).median(0).values


def default_template_for(detections: object) -> Template:
    """``Template.default`` scaled to the actor seen in ``detections``.

    Args:
        detections: Anything with ``joints3d (N, 16, 3)`` and ``valid (N,)``
            (a :class:`~torchcap.detect.result.DetectionResult`).

    Returns:
        The default template, vertices and skeleton scaled by one factor (clamped
        to ``[MIN_SCALE, MAX_SCALE]``).
    """
    bones = estimate_bone_lengths(detections.joints3d,  # type: ignore[attr-defined]
                                  detections.valid)  # type: ignore[attr-defined]
    base = Template.default(DEFAULT_HEIGHT_M)
    ref = bone_lengths_of(base.skeleton.rest_joints.double())
    scale = float(np.clip(float(bones[1:].sum() / ref[1:].sum()), MIN_SCALE, MAX_SCALE))
    return scale_template(base, scale)


def scale_template(template: Template, scale: float) -> Template:
    """A copy of ``template`` with vertices and skeleton scaled by ``scale``."""
    sk = Skeleton(template.skeleton.rest_joints * scale)
    return Template(template.vertices * scale, template.faces, sk, template.skin_weights,
                    vertex_colors=template.vertex_colors, name=f"{template.name}*{scale:.3f}",
                    bind_params=template.bind_params * torch.cat(
                        [torch.full((3,), scale), torch.ones(30)]).to(template.bind_params))
