"""The stages of ``torchcap fit``, in pipeline order, and the loop that runs them.

A run is a sequence of stages over one
:class:`~torchcap.fit.state.FitState`. Each stage is a
:class:`~torchcap.fit.state.Stage` that declares

* its ``name`` and the stages it ``requires`` (added by :func:`parse_stages`);
* the ``FitState`` fields it ``reads`` and ``produces`` (typed there;
  :func:`run_stages` checks that each read field is set before the stage runs
  and each produced one after it);
* its checkpoint key (:meth:`Stage.key`, ``None`` without checkpoints);
* the ``files`` it writes into the output folder.

Stages that walk the frames (``frame_pass``) read them from the run's one
:class:`~torchcap.media.reader.FrameReader` and the fitted template from the
model render service (:class:`~torchcap.render.model.ModelRenderer`), so each
frame is rasterised once per pose and every consumer of that pass shares it.
The overlay video only draws: it joins the first frame pass that renders the
final pose, or walks the frames on its own when no stage does.

========== ============ ================================ =====================================
stage      requires     produces                         files
========== ============ ================================ =====================================
detect     (none)       detections                       detections.npz, detections.key.json
pose       detect       template, params, motion         motion.npz, motion.bvh
silhouette pose         silhouettes                      silhouettes.npz, silhouettes.mp4
refine     silhouette   params, refinement, silhouettes  motion.npz, motion.bvh,
                                                         silhouettes_batch.npz, silhouettes.npz,
                                                         silhouettes.mp4
surface    refine       surface                          surface.npz
========== ============ ================================ =====================================

Stages in :data:`PLANNED` (none now) are refused with a one-line error until they
land. A new
stage is a ``Stage`` subclass in a module of its own, added to
:data:`STAGE_TYPES` in pipeline order (docs/architecture.md).
"""

from __future__ import annotations

import time
from collections.abc import Sequence

from torchcap.config import Config
from torchcap.errors import ConfigError, ShapeError
from torchcap.fit.detect_stage import DetectStage, need_segmentation
from torchcap.fit.overlay import OverlayConsumer
from torchcap.fit.pose_stage import PoseStage
from torchcap.fit.refine_stage import RefineStage
from torchcap.fit.silhouette_stage import SilhouetteStage
from torchcap.fit.state import FitState, FrameConsumer, Stage, frame_pass
from torchcap.fit.surface_stage import SurfaceStage

PLANNED: dict[str, str] = {}
"""Stages ``--stages`` knows but that are not implemented yet, with what they will do."""


STAGE_TYPES: tuple[type[Stage], ...] = (DetectStage, PoseStage, SilhouetteStage, RefineStage,
                                        SurfaceStage)
"""The implemented stages, in pipeline order."""

STAGES: tuple[str, ...] = tuple(s.name for s in STAGE_TYPES)
"""The implemented stage names, in pipeline order."""

STAGE_REQUIRES: dict[str, tuple[str, ...]] = {s.name: s.requires for s in STAGE_TYPES}
"""Stages each stage needs; :func:`parse_stages` adds them."""


def stage_help() -> str:
    """One line per stage for ``--stages`` and ``torchcap fit --help``."""
    lines = []
    for s in STAGE_TYPES:
        needs = f" (needs {', '.join(s.requires)})" if s.requires else ""
        lines.append(f"{s.name}: {s.summary}{needs}")
    for name, what in PLANNED.items():
        lines.append(f"{name}: {what}, not implemented yet")
    return "; ".join(lines)


def parse_stages_raw(value: str | Sequence[str] | None) -> tuple[str, ...]:
    """The stage names as given (checked, in pipeline order), without prerequisites.

    Raises:
        ConfigError: If a name is unknown or planned (the message lists the valid
            ones), or none is given.

    Example:
        >>> parse_stages_raw("silhouette")
        ('silhouette',)
    """
    if value is None:
        raise ConfigError(f"--stages needs a comma list of stages: {stage_help()}")
    parts = value.split(",") if isinstance(value, str) else list(value)
    names = [p.strip().lower() for p in parts if p.strip()]
    if not names:
        raise ConfigError(f"--stages needs a comma list of stages: {stage_help()}")
    for name in names:
        if name in PLANNED:
            raise ConfigError(f"stage {name!r} ({PLANNED[name]}) is not implemented yet; "
                              f"implemented stages: {', '.join(STAGES)}")
        if name not in STAGES:
            raise ConfigError(f"unknown stage {name!r} in --stages; valid stages: "
                              f"{', '.join(STAGES)}")
    return tuple(s for s in STAGES if s in names)


def parse_stages(value: str | Sequence[str] | None) -> tuple[str, ...]:
    """``"pose,silhouette"`` (a comma list) to the stage names, in pipeline order.

    A stage's prerequisites (:data:`STAGE_REQUIRES`) are added, transitively:
    ``silhouette`` runs ``detect`` and ``pose`` too.

    Raises:
        ConfigError: As :func:`parse_stages_raw`.

    Example:
        >>> parse_stages("pose")
        ('detect', 'pose')
        >>> parse_stages("silhouette")
        ('detect', 'pose', 'silhouette')
    """
    wanted = set(parse_stages_raw(value))
    todo = list(wanted)
    while todo:
        for need in STAGE_REQUIRES.get(todo.pop(), ()):
            if need not in wanted:
                wanted.add(need)
                todo.append(need)
    return tuple(s for s in STAGES if s in wanted)


def _check_fields(stage: Stage, state: FitState, names: Sequence[str], when: str) -> None:
    missing = [n for n in names if getattr(state, n) is None]
    if missing:
        raise ShapeError(f"the {stage.name} stage {when} {', '.join(missing)}, which is not set")


def run_stages(state: FitState, stages: Sequence[Stage], *, overlay: bool = True) -> None:
    """Run ``stages`` in order on ``state``, timing each; draw the overlay of the final pose.

    The overlay (``overlay=True`` and a pose at the end) joins the first frame
    pass from the last stage that produces ``params`` or ``surface`` on (that
    stage's own pass renders its new pose), or walks the frames alone after the
    stages (after ``surface``, to draw the deformed surface).

    Raises:
        TorchcapError: From the stages; ShapeError if a stage's declared reads
            are not set before it runs, or its products after.
    """
    last_pose = max((k for k, s in enumerate(stages)
                     if "params" in s.produces or "surface" in s.produces), default=-1)
    host = next((k for k, s in enumerate(stages) if s.frame_pass and k >= last_pose), None)
    trailing = overlay and host is None  # the overlay walks the frames after the stages
    drawn = False
    for k, stage in enumerate(stages):
        _check_fields(stage, state, stage.reads, "reads")
        # keep the decoded frames only for a pass that follows
        state.reader.keep = trailing or any("reader" in s.reads for s in stages[k + 1:])
        extra: list[FrameConsumer] = []
        if overlay and k == host and state.params is not None:
            extra.append(OverlayConsumer(state))
            drawn = True
        t0 = time.perf_counter()
        stage.run(state, extra)
        if not stage.frame_pass:  # a frame pass times its parts (read, render, consumers)
            state.timings[stage.name] = (state.timings.get(stage.name, 0.0)
                                         + time.perf_counter() - t0)
        _check_fields(stage, state, stage.produces, "did not produce")
    if overlay and not drawn and state.params is not None and state.template is not None:
        state.reader.keep = False
        frame_pass(state, [OverlayConsumer(state)], "overlay")


def make_stages(names: Sequence[str], config: Config) -> list[Stage]:
    """The :class:`Stage` objects of ``names`` (from :func:`parse_stages`), in order."""
    by_name = {s.name: s for s in STAGE_TYPES}
    out: list[Stage] = []
    for name in names:
        if name == "detect":
            out.append(DetectStage(segmentation=need_segmentation(config, names)))
        elif name == "refine":
            out.append(RefineStage(resegment=config.refine.resegment))
        else:
            out.append(by_name[name]())
    return out


__all__ = [
    "PLANNED",
    "STAGES",
    "STAGE_REQUIRES",
    "STAGE_TYPES",
    "make_stages",
    "parse_stages",
    "parse_stages_raw",
    "run_stages",
    "stage_help",
]
