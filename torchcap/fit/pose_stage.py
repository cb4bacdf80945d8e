"""The ``pose`` stage: batch pose estimation over 50-frame windows, ``motion.npz`` and BVH."""

from __future__ import annotations

import copy
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from torchcap._checks import nonfinite_frames
from torchcap.camera.camera import Camera
from torchcap.config import Config
from torchcap.detect.result import DetectionResult
from torchcap.errors import ShapeError
from torchcap.fit.state import (
    BVH_NAME,
    ENERGY_KEYS,
    MOTION_NAME,
    TEMPLATE_NAME,
    FitState,
    FrameConsumer,
    Stage,
)
from torchcap.parallel import Executor
from torchcap.pose.estimate import MotionEstimate
from torchcap.progress import Progress
from torchcap.rig.skeleton import Skeleton
from torchcap.rig.template import Template


def check_finite_frames(name: str, values: np.ndarray) -> None:
    """Raise if any value of a per-frame array ``(N, ...)`` is NaN or infinite.

    Raises:
        ShapeError: Naming the first bad frame.

    Example:
        >>> check_finite_frames("params", np.zeros((2, 33)))
    """
    bad = nonfinite_frames(values)
    if bool(bad.any()):
        frame = int(np.flatnonzero(bad)[0])
        raise ShapeError(f"the fitted {name} of frame {frame} is not finite (NaN or inf; "
                         f"{int(bad.sum())} frame(s) in all); nothing was written to motion.npz")


def _numpy(x: Any) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        return x.detach().cpu().numpy()
    return np.asarray(x)


def motion_arrays(est: Any, skeleton: Skeleton, camera: Camera, fps: float) -> dict[str, Any]:
    """The ``motion.npz`` arrays of a :class:`~torchcap.pose.MotionEstimate` (checked finite).

    Raises:
        ShapeError: If a value is not finite (naming the frame) or a shape is wrong.
    """
    params = _numpy(est.params).astype(np.float64)
    n = params.shape[0]
    arrays: dict[str, Any] = {
        "params": params,
        "joints3d": _numpy(est.joints3d).astype(np.float64),
        "joints2d": _numpy(est.joints2d).astype(np.float64),
        "detector_joints2d": _numpy(est.detector_joints2d).astype(np.float64),
    }
    expect = {"params": (n, 33), "joints3d": (n, 16, 3), "joints2d": (n, 16, 2),
              "detector_joints2d": (n, 16, 2)}
    for name, shape in expect.items():
        if arrays[name].shape != shape:
            raise ShapeError(f"the fitted {name} has shape {arrays[name].shape}, expected {shape}")
        check_finite_frames(name, arrays[name])
    for key in ENERGY_KEYS:
        e = _numpy(est.energies[key]).astype(np.float64).reshape(-1)
        if e.shape != (n,):
            raise ShapeError(f"the energy {key} has shape {e.shape}, expected ({n},)")
        check_finite_frames(f"energy {key}", e)
        arrays[key] = e
    arrays["use3d"] = _numpy(est.use3d).astype(bool).reshape(n)
    arrays["sides_swapped"] = _numpy(est.swapped).astype(bool).reshape(n, 2)
    arrays["valid"] = _numpy(est.valid).astype(bool).reshape(n)
    arrays["K"] = camera.K.detach().cpu().double().numpy()
    arrays["joint_names"] = np.asarray(skeleton.joint_names)
    arrays["param_names"] = np.asarray(skeleton.param_names)
    arrays["fps"] = np.asarray(float(fps))
    arrays["frame"] = np.asarray("camera")
    return arrays


def estimate_pose(detections: DetectionResult, template: Template, camera: Camera, cfg: Config,
                  *, quiet: bool = False, chunk_frames: int = 0,
                  executor: Executor | None = None) -> MotionEstimate:
    """The batch pose estimation of ``fit`` and ``segment``, with its progress bar.

    Args:
        detections: The clip's detections.
        template: The actor template (its skeleton is copied, never changed).
        camera: The camera.
        cfg: The configuration (``pose`` section; ``solver`` for the LM defaults).
        quiet: No progress bar.
        chunk_frames: Frames per chunk of windows (0: one chunk).
        executor: Where the chunks are solved (here when ``None``).

    Returns:
        The :class:`~torchcap.pose.MotionEstimate`.
    """
    from torchcap.pose import estimate_motion

    bar = Progress(detections.num_frames, "pose", enabled=not quiet)

    try:
        # A copy: the estimator may convert the skeleton it gets (Module.double() is in place).
        return estimate_motion(detections, copy.deepcopy(template.skeleton), camera, cfg.pose,
                               progress=bar.advance_to, solver=cfg.solver,
                               chunk_frames=chunk_frames, executor=executor)
    finally:
        bar.close()


def write_motion(state: FitState, arrays: dict[str, Any]) -> torch.Tensor:
    """Write ``motion.npz``, ``template.npz`` and ``motion.bvh`` of ``arrays``; their ``params``.

    ``template.npz`` is the template the motion refers to (the default template as
    sized for this actor, or ``--template`` in torchcap's own format), so that the
    motion can be turned back into the mesh (``Template.load``, ``torchcap eval``);
    ``motion.npz`` names it in its ``template`` entry. Every file is written
    atomically and listed in ``state.files`` once; the time goes to ``timings["write"]``.
    """
    assert state.template is not None
    t0 = time.perf_counter()
    with state.out.atomic(TEMPLATE_NAME) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, **state.template.to_arrays())  # type: ignore[arg-type]
    arrays = {**arrays, "template": np.asarray(TEMPLATE_NAME)}
    with state.out.atomic(MOTION_NAME) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, **arrays)
    from torchcap.io.bvh import write_bvh

    params = torch.as_tensor(arrays["params"])
    write_bvh(state.out.claim(BVH_NAME), copy.deepcopy(state.template.skeleton).double(),
              params, state.fps)
    for name in (MOTION_NAME, TEMPLATE_NAME, BVH_NAME):
        if state.out.file(name) not in state.files:
            state.files.append(state.out.file(name))
    state.timings["write"] = state.timings.get("write", 0.0) + time.perf_counter() - t0
    return params


POSE_PARTS_DIR = "pose.parts"
"""Folder of the pose stage's checkpoint (the whole estimate, one file)."""

_POSE_PART = f"{POSE_PARTS_DIR}/estimate.npz"
_TENSORS = ("params", "joints3d", "joints2d", "detector_joints2d", "init")
_ARRAYS = ("valid", "use3d", "swapped")


def pose_key(state: FitState) -> str:
    """A hash of everything the batch pose depends on (its checkpoint key).

    The detections, the template, the camera, the ``pose`` and ``solver`` config
    sections and torchcap's version.
    """
    import dataclasses

    from torchcap._version import __version__
    from torchcap.fit.cache import inputs_digest

    det = state.detections
    assert det is not None and state.template is not None
    meta: dict[str, Any] = {name: dataclasses.asdict(getattr(state.config, name))
                            for name in ("pose", "solver")}
    meta.update(torchcap=__version__, size=[state.camera.width, state.camera.height],
                names=[str(n) for n in det.joint_names])
    if state.chunk_frames > 0:
        meta["chunk_frames"] = state.chunk_frames
    return inputs_digest(meta, det.joints2d, det.conf2d, det.joints3d, det.valid,
                         det.model_joints, state.camera.K, state.template)


def save_estimate(state: FitState, key: str, est: MotionEstimate) -> None:
    """Checkpoint the batch pose (atomically) until the run is done."""
    arrays: dict[str, Any] = {k: _numpy(getattr(est, k)) for k in _TENSORS + _ARRAYS}
    arrays.update({f"energy_{k}": np.asarray(v) for k, v in est.energies.items()})
    arrays.update({f"timing_{k}": np.asarray(v) for k, v in est.timings.items()})
    arrays["key"] = np.asarray(key)
    with state.out.atomic(_POSE_PART) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, **arrays)
    state.defer_drop(POSE_PARTS_DIR)


def load_estimate(state: FitState, key: str) -> MotionEstimate | None:
    """The checkpointed batch pose of an earlier run with this ``key``, or ``None``."""
    path = state.out.file(_POSE_PART)
    if _POSE_PART not in state.out.owned or not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            if str(z["key"]) != key:
                return None
            data = {k: z[k] for k in z.files}
    except (OSError, ValueError, KeyError):
        return None
    tensors: dict[str, Any] = {k: torch.as_tensor(data[k]) for k in _TENSORS}
    if not all(bool(torch.isfinite(t).all()) for t in tensors.values()):
        return None
    arrays: dict[str, Any] = {k: data[k] for k in _ARRAYS}
    return MotionEstimate(
        **tensors, **arrays,
        energies={k[7:]: data[k] for k in data if k.startswith("energy_")},
        timings={k[7:]: float(data[k]) for k in data if k.startswith("timing_")})


class PoseStage(Stage):
    """The batch pose estimation over 50-frame windows; writes ``motion.npz`` and the BVH."""

    name = "pose"
    summary = "batch pose estimation over 50-frame windows (motion.npz, motion.bvh)"
    requires = ("detect",)
    reads = ("detections", "camera")
    produces = ("template", "motion", "params", "valid")
    files = (MOTION_NAME, TEMPLATE_NAME, BVH_NAME)

    def run(self, state: FitState, extra: Sequence[FrameConsumer] = ()) -> None:
        """Size the default template if none was given, fit, check and write the motion."""
        det = state.detections
        assert det is not None  # run_stages checks the reads
        if state.template is None:
            from torchcap.pose import default_template_for

            state.template = default_template_for(det)
            state.say(f"fit: no --template; using the default template ({state.template.name})")
        key = pose_key(state)
        est = load_estimate(state, key)
        if est is not None:
            state.say(f"pose: resumed the batch pose checkpointed in "
                      f"{state.out.file(POSE_PARTS_DIR)}")
            state.defer_drop(POSE_PARTS_DIR)
        else:
            est = estimate_pose(det, state.template, state.camera, state.config,
                                quiet=state.quiet, chunk_frames=state.chunk_frames,
                                executor=state.executor)
            save_estimate(state, key, est)
        arrays = motion_arrays(est, state.template.skeleton, state.camera, state.fps)
        params = write_motion(state, arrays)
        state.motion, state.params, state.valid = est, params, arrays["valid"]
