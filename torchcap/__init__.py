"""torchcap: monocular human performance capture in PyTorch.

Public API (see docs/conventions.md for frames, units and joint order):

* :class:`Skeleton`: the 16-joint, 33-parameter kinematic tree;
* :class:`LinearBlendSkinning`: sparse-weight skinning;
* :class:`Template`: mesh + skeleton + skinning, loaders and the default template;
* :class:`Camera`: pinhole projection through kornia;
* :mod:`torchcap.functional`: the functional core behind the modules;
* the pipeline's packages (:mod:`torchcap.solve`, :mod:`torchcap.pose`,
  :mod:`torchcap.silhouette`, ...) as attributes, imported on first use:
  ``import torchcap; torchcap.solve.solve(...)``.

Importing torchcap imports :mod:`torchcap.io`, which installs the file-format
dispatch behind :meth:`Template.load` (docs/architecture.md). It first sets
``OMP_WAIT_POLICY=PASSIVE`` when that is unset and torch is not loaded yet, so
that idle OpenMP threads sleep instead of spinning beside other work
(:mod:`torchcap.threads`).
"""

from torchcap.threads import set_passive_wait

set_passive_wait()  # before torch loads: OpenMP reads OMP_WAIT_POLICY once (torchcap/threads.py)

import torchcap.io  # noqa: F401 (installs Template.load's format dispatch)
from torchcap._lazy import lazy_getattr
from torchcap._version import __version__
from torchcap.camera import Camera
from torchcap.errors import TorchcapError
from torchcap.functional import FKResult, SkinWeights
from torchcap.rig import LinearBlendSkinning, Skeleton, Template
from torchcap.rig.joints import DOFS, JOINT_NAMES, PARAM_NAMES, PARENTS

_PACKAGES = ("batch", "camera", "deform", "detect", "eval", "export", "fit", "functional",
             "geometry", "media", "models", "motion", "pose", "refine", "render", "report", "rig",
             "scan", "silhouette", "solve", "surface", "synth")
__getattr__ = lazy_getattr(__name__, {name: f"torchcap.{name}" for name in _PACKAGES})

__all__ = [
    "DOFS",
    "JOINT_NAMES",
    "PARAM_NAMES",
    "PARENTS",
    "Camera",
    "FKResult",
    "LinearBlendSkinning",
    "Skeleton",
    "SkinWeights",
    "Template",
    "TorchcapError",
    "__version__",
]
