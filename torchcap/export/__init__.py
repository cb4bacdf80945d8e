"""Stage 7: what a capture hands over, in the world frame (docs/formats.md).

* :mod:`torchcap.export.world` -- the world frame: ``y`` up, the floor from the feet;
* :mod:`torchcap.export.animation` -- the fitted motion as a skeleton animation;
* :mod:`torchcap.export.morph` -- the non-rigid surface as morph targets (PCA);
* :mod:`torchcap.export.gltf` -- ``capture.glb`` (glTF 2.0);
* :mod:`torchcap.export.usd` -- ``capture.usdc`` (UsdSkel and a point cache, usd-core);
* :mod:`torchcap.export.capture` -- :func:`build_capture` and the writers.
"""

from torchcap.export.capture import Capture, build_capture, write_gltf, write_usd
from torchcap.export.world import WorldFrame, estimate_floor

__all__ = ["Capture", "WorldFrame", "build_capture", "estimate_floor", "write_gltf", "write_usd"]
