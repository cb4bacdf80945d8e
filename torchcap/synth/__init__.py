"""Synthetic ground truth: retargeted motion, cloth deformation, scenes and rendering.

:func:`synthesize` (``torchcap synth``) writes a video with its ground truth;
:func:`cloth_offsets` is the known non-rigid clothing motion;
:func:`synthesize_orbit` (``torchcap synth --orbit``) a handheld camera circling a
still actor, the footage for building a template.
"""

from torchcap.synth.cloth import CLOTH_LEVELS, cloth_offsets
from torchcap.synth.orbit import (
    ORBIT_POSES,
    OrbitCameras,
    OrbitOptions,
    orbit_cameras,
    orbit_pose_params,
    synthesize_orbit,
)
from torchcap.synth.sequence import SynthOptions, parse_size, synthesize

__all__ = [
    "CLOTH_LEVELS",
    "ORBIT_POSES",
    "OrbitCameras",
    "OrbitOptions",
    "SynthOptions",
    "cloth_offsets",
    "orbit_cameras",
    "orbit_pose_params",
    "parse_size",
    "synthesize",
    "synthesize_orbit",
]
