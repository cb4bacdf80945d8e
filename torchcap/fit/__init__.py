"""``torchcap fit``: the pipeline from a video to motion, BVH and an overlay video.

* :mod:`torchcap.fit.pipeline`: :func:`run_fit`, the orchestration;
* :mod:`torchcap.fit.outdir`: output-folder safety (the ``.torchcap.json`` manifest);
* :mod:`torchcap.fit.cache`: the detection cache and its key;
* :mod:`torchcap.fit.overlay`: the overlay video of the fitted template;
* :mod:`torchcap.fit.silhouettes`: the silhouette stage's step of the pipeline and
  ``torchcap segment`` (:func:`run_segment`).
"""

from torchcap.fit.cache import detection_key, load_cached, save_cache
from torchcap.fit.outdir import MANIFEST_NAME, OutputDir, foreign_files, read_manifest
from torchcap.fit.overlay import write_fit_overlay
from torchcap.fit.pipeline import STAGES, FitSummary, parse_stages, run_fit
from torchcap.fit.silhouettes import SegmentSummary, run_segment, silhouette_step

__all__ = [
    "MANIFEST_NAME",
    "STAGES",
    "FitSummary",
    "OutputDir",
    "SegmentSummary",
    "detection_key",
    "foreign_files",
    "load_cached",
    "parse_stages",
    "read_manifest",
    "run_fit",
    "run_segment",
    "save_cache",
    "silhouette_step",
    "write_fit_overlay",
]
