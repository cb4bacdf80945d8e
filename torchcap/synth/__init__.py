"""Synthetic ground truth: retargeted motion, cloth deformation, scenes and rendering.

:func:`synthesize` (``torchcap synth``) writes a video with its ground truth;
:func:`cloth_offsets` is the known non-rigid clothing motion.
"""

from torchcap.synth.cloth import CLOTH_LEVELS, cloth_offsets
from torchcap.synth.sequence import SynthOptions, parse_size, synthesize

__all__ = ["CLOTH_LEVELS", "SynthOptions", "cloth_offsets", "parse_size", "synthesize"]
