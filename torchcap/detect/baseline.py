"""The tracking rule before subject following, kept as the baseline of the benchmarks.

:func:`earlier_rule` wraps a :class:`~torchcap.detect.pipeline.JointDetector` so that it
tracks as torchcap did before ``--subject``: the largest person on the first
detection; on a lost track, the person nearest to where the tracked one was last
seen; the upright detector only; no identity checks and no detector runs while
tracking; no focused crops; the person detector's threads spin. ``tools/bench_detect.py`` reports it
beside the default tracker, and the tests show the crowds it fails on.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from torchcap.detect.person import PersonDetector
from torchcap.detect.pipeline import JointDetector
from torchcap.detect.session import open_session, resolve_model
from torchcap.detect.subject import SubjectChoice, SubjectOptions
from torchcap.detect.tracker import FramePose, PoseTracker
from torchcap.timing import StageTimer


class EarlierTracker(PoseTracker):
    """:class:`PoseTracker` without the subject's identity (see the module docstring)."""

    def _check(self, frame: np.ndarray, i: int, pose: FramePose) -> FramePose:
        return pose

    def _search(self, frame: np.ndarray, i: int, failed: FramePose | None = None) -> FramePose:
        roi = self.detect_roi(frame)
        if roi is None:
            return failed if failed is not None else self.nobody()
        pose = self._landmarks(frame, roi, True)
        if failed is not None and not pose.valid and failed.score >= pose.score:
            return failed
        return pose


class EarlierDetector(JointDetector):
    """A :class:`JointDetector` that tracks by the earlier rule (no subject scan)."""

    def choose(self, *args: Any, **kwargs: Any) -> SubjectChoice | None:
        """No choice: the first person found is followed."""
        return None

    def tracker(self, person: Any = None, timer: StageTimer | None = None,
                subject: SubjectChoice | None = None,
                options: SubjectOptions | None = None) -> PoseTracker:
        """An :class:`EarlierTracker`."""
        return EarlierTracker(self.regressor, self.person_detector, person=person, timer=timer,
                              options=SubjectOptions(focus_radius=0.0))


def earlier_rule(det: JointDetector, models_dir: str | None = None) -> EarlierDetector:
    """``det``'s models tracking by the earlier rule (its own, spinning, person detector)."""
    person = None
    if det.spec.person_detector is not None:
        spec = det.spec.person_detector
        path = resolve_model(spec.model, models_dir, log=lambda _m: None)
        person = PersonDetector(spec, open_session(path, spinning=True))
    return EarlierDetector(det.spec, det.regressor, person, det.mapping)
