"""The ``refine`` stage: silhouette-based pose refinement, then the silhouettes again.

:class:`RefineStage` refines the batch poses against the silhouette stage's
silhouettes (:func:`~torchcap.refine.refine_pose`), rewrites ``motion.npz``
and ``motion.bvh`` with the refined pose (the batch pose kept beside it) and,
with ``refine.resegment`` (the default, as MonoPerfCap does before its
surface stage), extracts the silhouettes again from the refined model in one
frame pass: the first ones are kept as ``silhouettes_batch.npz``. The overlay
video joins that pass, so it shows the refined pose.
"""

from __future__ import annotations

import dataclasses
import shutil
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from torchcap.fit.outdir import OutputDir
from torchcap.fit.parts import Parts, pose_fit_key
from torchcap.fit.pose_stage import check_finite_frames, motion_arrays, write_motion
from torchcap.fit.silhouette_stage import SilhouetteConsumer, SilhouetteStage, segment_in_chunks
from torchcap.fit.state import (
    BVH_NAME,
    MOTION_NAME,
    SILHOUETTE_VIDEO_NAME,
    SILHOUETTES_NAME,
    TEMPLATE_NAME,
    FitState,
    FrameConsumer,
    Stage,
    frame_pass,
)
from torchcap.pose.estimate import model_joints
from torchcap.progress import Progress
from torchcap.refine import STATUS_NAMES, refine_pose
from torchcap.refine.refine import FIGURES

SILHOUETTES_BATCH_NAME = "silhouettes_batch.npz"
"""The silhouettes of the batch pose, kept when the refined pose re-extracts them."""

REFINE_PARTS_DIR = "refine.parts"
RESEGMENT_PARTS_DIR = "silhouettes_refined.parts"
"""Checkpoints of the second silhouette pass (kept apart from the first pass's)."""
"""Folder of the refine stage's checkpoints (one file per group of windows)."""


def refine_key(state: FitState) -> str:
    """A hash of everything the refinement depends on (its checkpoint key).

    The batch poses, the valid frames, the silhouettes, the template, the camera,
    the ``refine``, ``pose`` and ``solver`` config sections and torchcap's version.
    """
    return pose_fit_key(state, ("refine", "pose", "solver"))


class RefineParts(Parts):
    """The refine stage's checkpoints: ``refine.parts/<first frame>.npz`` per group of windows.

    Implements :class:`~torchcap.refine.refine.Checkpoint` (:class:`~torchcap.fit.parts.Parts`).
    """

    def __init__(self, out: OutputDir, key: str) -> None:
        super().__init__(out, key, REFINE_PARTS_DIR, "params", FIGURES)

    def load(self, first: int, shape: tuple[int, int]) -> Any:
        """The group's poses ``(G, R, 33)`` and figures, if a part with this key fits."""
        got = self.load_arrays(first, lambda s: s == (*shape, 33), int(np.prod(shape)))
        return None if got is None else (torch.from_numpy(got[0]), got[1])

    def save(self, first: int, result: Any) -> None:
        """Write the group's part atomically."""
        x, figures = result
        self.save_arrays(first, x.detach().cpu().numpy(), figures)


def refined_motion_arrays(state: FitState, result: Any) -> dict[str, Any]:
    """The ``motion.npz`` arrays of the refined pose, with the batch pose and the figures.

    ``params``, ``joints3d``, ``joints2d`` and ``detector_joints2d`` are the
    refined pose's; ``params_batch`` and ``joints3d_batch`` the batch stage's;
    ``refine_cost``, ``refine_cost_batch``, ``refine_matches`` and
    ``refine_status`` (with ``refine_status_names``) are per frame. The
    energies ``e2d``, ``e3d`` and ``ed`` stay the batch stage's.
    """
    est = state.motion
    assert est is not None and state.template is not None
    params = result.params
    joints = result.joints3d
    det = model_joints(state.detections) @ joints
    refined = dataclasses.replace(est, params=params, joints3d=joints,
                                  joints2d=state.camera.project(joints),
                                  detector_joints2d=state.camera.project(det))
    arrays = motion_arrays(refined, state.template.skeleton, state.camera, state.fps)
    arrays["params_batch"] = result.params_batch.numpy().astype(np.float64)
    arrays["joints3d_batch"] = np.asarray(est.joints3d, dtype=np.float64)
    arrays["refine_cost"] = np.asarray(result.cost, dtype=np.float64)
    arrays["refine_cost_batch"] = np.asarray(result.cost_batch, dtype=np.float64)
    arrays["refine_matches"] = np.asarray(result.matches, dtype=np.int64)
    arrays["refine_status"] = np.asarray(result.status, dtype=np.int8)
    arrays["refine_status_names"] = np.asarray(STATUS_NAMES)
    for key in ("params_batch", "refine_cost", "refine_cost_batch"):
        check_finite_frames(key, arrays[key])
    return arrays


class RefineStage(Stage):
    """Silhouette ICP of the batch poses; re-extracts the silhouettes from the refined pose."""

    name = "refine"
    summary = ("silhouette pose refinement: ICP of the model's outline to the silhouettes "
               "(motion.npz refined, silhouettes.npz extracted again)")
    requires = ("silhouette",)
    reads = ("reader", "camera", "template", "motion", "params", "silhouettes")
    produces = ("params", "refinement", "silhouettes")
    files = (MOTION_NAME, TEMPLATE_NAME, BVH_NAME, SILHOUETTES_BATCH_NAME, SILHOUETTES_NAME,
             SILHOUETTE_VIDEO_NAME)

    def key(self, state: FitState) -> str:
        """:func:`refine_key`: the checkpoints of an interrupted run with this key are reused."""
        return refine_key(state)

    def __init__(self, resegment: bool = True) -> None:
        self.resegment = bool(resegment)
        self.frame_pass = self.resegment  # type: ignore[misc]

    def run(self, state: FitState, extra: Sequence[FrameConsumer] = ()) -> None:
        """Refine, write the motion, then (``resegment``) segment again with ``extra``."""
        assert state.template is not None and state.params is not None
        bar = Progress(state.num_frames, "refine", enabled=not state.quiet)

        t0 = time.perf_counter()
        parts = RefineParts(state.out, self.key(state))
        try:
            result = refine_pose(state.silhouettes, state.template, state.camera, state.params,
                                 state.config, valid=state.valid, progress=bar.advance_to,
                                 checkpoint=parts, executor=state.executor)
        finally:
            bar.close()
        if parts.loaded:
            state.say(f"refine: resumed {parts.loaded} window frames checkpointed in "
                      f"{state.out.file(REFINE_PARTS_DIR)}")
        arrays = refined_motion_arrays(state, result)
        t1 = time.perf_counter()
        params = write_motion(state, arrays)
        state.defer_drop(REFINE_PARTS_DIR)  # motion.npz holds the refinement now
        state.add_timings("refine", result.timings)
        state.timings["refine"] = state.timings.get("refine", 0.0) + t1 - t0
        counts = np.bincount(result.status, minlength=len(STATUS_NAMES))
        kept = ", ".join(f"{int(c)} {name}" for name, c in zip(STATUS_NAMES, counts, strict=True)
                         if c and name != "refined")
        state.say(f"refine: {int(counts[0])} of {len(result.status)} frames refined"
                  + (f"; batch pose kept: {kept}" if kept else ""))
        state.params, state.refinement = params, result
        if not self.resegment:
            return
        with state.out.atomic(SILHOUETTES_BATCH_NAME) as tmp:  # silhouettes.npz stays until
            shutil.copyfile(state.out.file(SILHOUETTES_NAME), tmp)  # the new one replaces it
        state.files = [f for f in state.files if f.name != SILHOUETTES_NAME]
        state.files.append(state.out.file(SILHOUETTES_BATCH_NAME))
        key = SilhouetteStage().key(state)
        assert key is not None
        chunked = segment_in_chunks(state, key, RESEGMENT_PARTS_DIR, "resegment")
        frame_pass(state, [SilhouetteConsumer(state, key, RESEGMENT_PARTS_DIR,
                                              announce=not chunked), *extra], "resegment")


__all__ = ["REFINE_PARTS_DIR", "RESEGMENT_PARTS_DIR", "SILHOUETTES_BATCH_NAME", "RefineParts",
           "RefineStage", "refine_key", "refined_motion_arrays"]
