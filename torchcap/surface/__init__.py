"""Stage 6: the non-rigid surface (MonoPerfCap), an embedded deformation graph solved by ICP.

* :func:`refine_surface` deforms the pose-refined template of every frame to meet its
  silhouette (:mod:`torchcap.surface.surface`);
* :mod:`torchcap.surface.energy`: ``E_con``, ``E_arap`` and the temporal terms as LM
  residual rows and sparse linear terms.
"""

from torchcap.surface.surface import STATUS_NAMES, SurfaceResult, refine_surface, template_graph

__all__ = ["STATUS_NAMES", "SurfaceResult", "refine_surface", "template_graph"]
