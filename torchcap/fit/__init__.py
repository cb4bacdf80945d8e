"""``torchcap fit``: the pipeline from a video to motion, silhouettes, BVH and an overlay video.

* :mod:`torchcap.fit.pipeline`: :func:`run_fit`, the command;
* :mod:`torchcap.fit.stages`: the stages in pipeline order and :func:`run_stages`;
* :mod:`torchcap.fit.state`: :class:`FitState`, the :class:`Stage` protocol and frame passes;
* :mod:`torchcap.fit.detect_stage`, :mod:`torchcap.fit.pose_stage`,
  :mod:`torchcap.fit.silhouette_stage`: the stages;
* :mod:`torchcap.fit.inputs`: the reader, camera, template and messages of a run;
* :mod:`torchcap.fit.outdir`: output-folder safety (the ``.torchcap.json`` manifest);
* :mod:`torchcap.fit.cache`: the detection cache and its key;
* :mod:`torchcap.fit.overlay`: the overlay video of the fitted template (drawing only);
* :mod:`torchcap.fit.segment`: ``torchcap segment`` (:func:`run_segment`), the
  silhouette stage on given poses or masks.
"""

from torchcap.fit.outdir import MANIFEST_NAME, OutputDir, foreign_files, read_manifest
from torchcap.fit.overlay import write_fit_overlay
from torchcap.fit.pipeline import FitSummary, run_fit
from torchcap.fit.segment import SegmentSummary, run_segment
from torchcap.fit.stages import STAGES, parse_stages, run_stages
from torchcap.fit.state import FitState, Stage

__all__ = [
    "MANIFEST_NAME",
    "STAGES",
    "FitState",
    "FitSummary",
    "OutputDir",
    "SegmentSummary",
    "Stage",
    "foreign_files",
    "parse_stages",
    "read_manifest",
    "run_fit",
    "run_segment",
    "run_stages",
    "write_fit_overlay",
]
