"""``torchcap demo``: the product's real job, end to end, on a clip it makes itself.

:func:`run_capture_demo`

1. synthesises a clip (:func:`torchcap.synth.sequence.synthesize`): the default
   template in a skirt doing a procedural motion, 90 frames at 854x480, into
   ``<out>/clip/`` (``video.mp4``, ``template.npz``, ``camera.json``, ``gt.npz``);
2. runs ``fit`` with every stage on that video into ``<out>/fit/`` with the
   actor's template and the camera's intrinsics, as a user would (the ground
   truth is not given to it);
3. scores the result against the synthetic ground truth
   (:func:`torchcap.fit.scoring.rescore`: ``scores.json``);
4. writes the report with the scores (``<out>/fit/report.html``).

The detector models are converted first when they are not installed yet.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from torchcap.eval.sequence import EvalReport
from torchcap.fit.pipeline import FitSummary, run_fit
from torchcap.fit.scoring import rescore

DEMO_FRAMES = 90
DEMO_SIZE = (854, 480)
DEMO_MOTION = "walk"
DEMO_CLOTH = "skirt"
DEMO_STAGES = "surface"
"""``--stages surface`` runs every stage (each adds the ones it needs)."""


@dataclass
class DemoSummary:
    """What :func:`run_capture_demo` did.

    Attributes:
        out_dir: The demo's folder.
        clip_dir: The synthetic clip and its ground truth.
        fit: The fit's summary (its ``out_dir`` holds the outputs).
        scores: The scores against the ground truth.
        timings: Seconds: ``synth``, ``fit``, ``score``, ``total``.
    """

    out_dir: Path
    clip_dir: Path
    fit: FitSummary
    scores: EvalReport
    timings: dict[str, float] = field(default_factory=dict)

    @property
    def report(self) -> Path:
        """The report page."""
        return self.fit.out_dir / "report.html"


def run_capture_demo(out: str | os.PathLike[str], *, frames: int = DEMO_FRAMES,
                     motion: str = DEMO_MOTION, quiet: bool = False, overwrite: bool = False,
                     models_dir: str | os.PathLike[str] | None = None,
                     log: Callable[[str], Any] | None = None) -> DemoSummary:
    """Synthesise a clip, capture it with every stage, score it and write the report.

    Args:
        out: The demo's folder (``clip/`` and ``fit/`` inside).
        frames: Frames of the clip.
        motion: The procedural motion (:data:`torchcap.motion.procedural.MOTION_KINDS`).
        quiet: No progress bars and no messages.
        overwrite: Write into a ``fit/`` folder holding files torchcap did not write.
        models_dir: Folder of installed models.
        log: Receives one-line messages (default: stderr unless ``quiet``).

    Returns:
        The :class:`DemoSummary`.

    Raises:
        TorchcapError: On bad options or outputs that cannot be written.
    """
    from torchcap.fit.outdir import check_writable
    from torchcap.progress import Progress
    from torchcap.synth.sequence import SynthOptions, synthesize

    t_start = time.perf_counter()
    root = Path(out)
    check_writable(root)
    clip = root / "clip"
    options = SynthOptions(motion=motion, frames=int(frames), size=DEMO_SIZE, cloth=DEMO_CLOTH)
    options.check()
    bar: Progress | None = None

    def step(done: int, total: int) -> None:
        nonlocal bar
        if bar is None:
            bar = Progress(total, "synth", enabled=not quiet)
        bar.update(done - bar.done)

    synthesize(clip, None, options, progress=step)
    if bar is not None:
        bar.close()
    t_synth = time.perf_counter() - t_start
    t0 = time.perf_counter()
    summary = run_fit(clip / "video.mp4", template=clip / "template.npz",
                      intrinsics=clip / "camera.json", out=root / "fit", stages=DEMO_STAGES,
                      quiet=quiet, overwrite=overwrite, log=log,
                      models_dir=None if models_dir is None else str(models_dir))
    t_fit = time.perf_counter() - t0
    t0 = time.perf_counter()
    scores = rescore(summary.out_dir, clip, say=log)
    t_score = time.perf_counter() - t0
    return DemoSummary(root, clip, summary, scores,
                       {"synth": t_synth, "fit": t_fit, "score": t_score,
                        "total": time.perf_counter() - t_start})


__all__ = ["DEMO_CLOTH", "DEMO_FRAMES", "DEMO_MOTION", "DEMO_SIZE", "DEMO_STAGES", "DemoSummary",
           "run_capture_demo"]
