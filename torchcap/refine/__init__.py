"""Stage 5: silhouette-based pose refinement (MonoPerfCap), ICP of the model's outline.

* :func:`refine_pose` refines a clip's batch poses against its silhouettes
  (:mod:`torchcap.refine.refine`);
* :func:`silhouette_contours`: the silhouettes' contour points and normals;
* :func:`model_outline`: the posed template's outline vertices, batched;
* :func:`match_outline`: their correspondences;
* :func:`narrow_gaps`: the outline vertices facing a narrow gap of the model's own
  silhouette, which take no match (:mod:`torchcap.refine.gaps`);
* :mod:`torchcap.refine.energy`: ``E_con`` and ``E_stab`` as LM residual rows.
"""

from torchcap.refine.contour import Contours, MaskSource, clip_inputs, silhouette_contours
from torchcap.refine.gaps import drop_matches, narrow_gaps
from torchcap.refine.match import Matches, height_limit, match_outline
from torchcap.refine.outline import Outline, OutlineMesh, model_outline, outline_mesh
from torchcap.refine.refine import STATUS_NAMES, RefineResult, refine_pose

__all__ = [
    "STATUS_NAMES",
    "Contours",
    "MaskSource",
    "Matches",
    "Outline",
    "OutlineMesh",
    "RefineResult",
    "clip_inputs",
    "drop_matches",
    "height_limit",
    "match_outline",
    "model_outline",
    "narrow_gaps",
    "outline_mesh",
    "refine_pose",
    "silhouette_contours",
]
