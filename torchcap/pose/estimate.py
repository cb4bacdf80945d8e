"""Batch-based pose estimation (MonoPerfCap stage 1): the skeleton motion of a clip.

For every window ``B`` of frames (:func:`~torchcap.pose.windows.window_spans`)
the pose parameters ``S_B`` (``|B| x 33``) minimise

``E(B) = E2d + w3d E3d + wd Ed``, ``lower <= theta <= upper``:

* ``E2d = mean_{f, i} c_fi |Pi(J_i(S_f)) - d2d_fi|^2``: the full perspective
  projection ``Pi`` of the :class:`~torchcap.camera.Camera` (pixels^2),
  weighted by the detection confidences ``c``;
* ``E3d = mean_f (w_f / 16) sum_i |(A J(S_f))_i - (A d3d_f)_i|^2`` (metres^2):
  ``d3d`` the root-relative 3D detections rescaled to the actor's bones, ``A``
  the operator of ``config.e3d_align`` (:mod:`torchcap.pose.alignment`) that
  eliminates the unknown translations in closed form: ``"global"`` is the
  paper's ``|J_i - (d3d_i + t_f)|^2`` (both skeletons centred on their joint
  means), ``"parts"`` (default) frees one translation for the torso and one per
  limb; ``w_f`` from :func:`~torchcap.pose.data.prepare`;
* ``Ed = (1 / |B|) |Lambda S_B Null(DCT)|_F^2`` with ``Lambda = diag(lambda_t,
  lambda_R, lambda_Theta)``: the part of each parameter's trajectory outside the
  ``K`` lowest DCT frequencies. The solver works on scaled variables
  ``y = Lambda s``, so Ed is one :class:`~torchcap.solve.SubspaceResidual`
  with a constant Jacobian, and the ``block`` linear solver factorises the
  33 x 33 frame blocks and handles the coupling by Woodbury.

Initialisation: per frame, inverse kinematics of the skeleton onto the rescaled
3D detections (bone directions, :func:`torchcap.motion.retarget.fit_directions`)
and the closed-form root translation from the 2D/3D correspondences; frames
without data are interpolated. The root axis-angle is unwrapped across frames,
so that the DCT term sees no 2 pi jumps. Each window starts from the previous
window's solution on the shared frames; overlaps are blended linearly.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable

import numpy as np
import torch

from torchcap._checks import nonfinite_frames
from torchcap.camera.camera import Camera
from torchcap.camera.scale import reference_scale, rolling_median
from torchcap.config import PoseConfig, SolverConfig
from torchcap.errors import InputFileError, ShapeError
from torchcap.functional.kinematics_jacobian import joints_jacobian
from torchcap.motion.retarget import START_POSES, fit_directions, unwrap_axis_angle
from torchcap.parallel import Executor, Pieces
from torchcap.pose.alignment import align_joints, e3d_operator
from torchcap.pose.data import PoseData, bone_lengths_of, prepare, root_translation
from torchcap.pose.dct import dct_basis, dct_penalty
from torchcap.pose.sides import SIDE_GROUPS, consistent_sides, swap_sides
from torchcap.pose.windows import blend_weights, window_spans
from torchcap.rig.joints import NUM_JOINTS, NUM_PARAMS
from torchcap.rig.skeleton import Skeleton
from torchcap.solve import (
    LMConfig,
    Problem,
    ResidualBlock,
    levenberg_marquardt,
    lm_config,
)

INIT_ROUNDS = 8
"""Restart rounds of the per-frame IK initialisation (see ``fit_directions``)."""

INIT_ITERATIONS = 25
INIT_FTOL = 1e-3


@dataclasses.dataclass(frozen=True)
class MotionEstimate:
    """The skeleton motion of a clip.

    Attributes:
        params: ``(N, 33)`` float64, camera frame.
        joints3d: ``(N, 16, 3)`` camera frame, metres.
        joints2d: ``(N, 16, 2)`` pixels, ``joints3d`` projected.
        detector_joints2d: ``(N, 16, 2)`` the fit's prediction of the 2D
            detections (the detector's joints of the skeleton, projected).
        valid: ``(N,)`` bool numpy: frames with a detected person.
        energies: ``{"e2d", "e3d", "ed"}``: per-frame terms, ``(N,)`` numpy
            (px^2, m^2 and the weighted DCT residual of the frame).
        use3d: ``(N,)`` bool numpy, ``w_f``.
        swapped: ``(N, G)`` bool numpy: the limb pairs of
            :data:`~torchcap.pose.sides.SIDE_GROUPS` whose left and right 2D
            detections were exchanged before fitting (see
            :func:`~torchcap.pose.sides.consistent_sides`).
        init: ``(N, 33)`` the initialisation (for diagnostics).
        timings: Seconds: ``prepare``, ``init``, ``solve``, ``total``.
    """

    params: torch.Tensor
    joints3d: torch.Tensor
    joints2d: torch.Tensor
    detector_joints2d: torch.Tensor
    valid: np.ndarray
    energies: dict[str, np.ndarray]
    use3d: np.ndarray
    swapped: np.ndarray
    init: torch.Tensor
    timings: dict[str, float]


def _float64(skeleton: Skeleton) -> Skeleton:
    """A float64 CPU copy (``Module.double()`` would convert the caller's skeleton in place)."""
    return Skeleton(skeleton.rest_joints.detach().to(device="cpu", dtype=torch.float64))


def model_joints(detections: object) -> torch.Tensor:
    """The detections' ``model_joints (16, 16)`` as float64 (identity when absent)."""
    m = getattr(detections, "model_joints", None)
    if m is None:
        return torch.eye(NUM_JOINTS, dtype=torch.float64)
    t = torch.tensor(np.array(m, dtype=np.float64))  # a copy: mapping arrays are read-only
    if t.shape != (NUM_JOINTS, NUM_JOINTS):
        raise ShapeError(f"model_joints must have shape (16, 16), got {tuple(t.shape)}")
    return t


def _apply(m: torch.Tensor, joints: torch.Tensor) -> torch.Tensor:
    """``(..., 16, 3)`` skeleton joints to the detector's joints."""
    return m.to(joints) @ joints  # (16, 16) @ (..., 16, 3): a batched matmul, no einsum copies


def param_scales(config: PoseConfig) -> torch.Tensor:
    """``Lambda`` as a ``(33,)`` vector: ``lambda_t`` x3, ``lambda_R`` x3, ``lambda_Theta`` x27."""
    lam = torch.full((NUM_PARAMS,), float(config.lambda_theta), dtype=torch.float64)
    lam[0:3] = float(config.lambda_t)
    lam[3:6] = float(config.lambda_r)
    return lam


def _interpolate_missing(params: torch.Tensor, ok: torch.Tensor) -> torch.Tensor:
    """Fill frames where ``ok`` is False by linear interpolation (held at the ends)."""
    if bool(ok.all()):
        return params
    idx = torch.nonzero(ok).flatten().numpy()
    frames = np.arange(params.shape[0])
    cols = [np.interp(frames, idx, params[idx, c].numpy()) for c in range(params.shape[1])]
    return torch.from_numpy(np.stack(cols, -1)).to(params)


def initialise(data: PoseData, skeleton: Skeleton, camera: Camera,
               model: torch.Tensor | None = None) -> torch.Tensor:
    """Per-frame starting pose ``(N, 33)``: IK onto the 3D detections, closed-form root.

    ``model`` is the detections' ``model_joints`` (identity when ``None``).

    Raises:
        InputFileError: If no frame has enough confident joints.
    """
    sk = _float64(skeleton)
    ok = data.valid & (data.conf2d > 0).sum(-1).ge(3)
    if not bool(ok.any()):
        raise InputFileError("no frame has enough confident joints to fit a pose; check that "
                             "the person is visible")
    rows = torch.nonzero(ok).flatten()
    targets = data.joints3d[rows].numpy()
    angles, _ = fit_directions(sk, targets, {}, {}, starts=(START_POSES[1],), rounds=INIT_ROUNDS,
                               max_iterations=INIT_ITERATIONS, ftol=INIT_FTOL)
    fk = sk(angles).joints  # root at the origin
    det = fk if model is None else _apply(model, fk)
    t, t_ok = root_translation(det - fk[:, :1], data.joints2d[rows], data.conf2d[rows], camera)
    good = torch.zeros(data.num_frames, dtype=torch.bool)
    good[rows[t_ok]] = True
    if not bool(good.any()):
        raise InputFileError("the closed-form root translation failed in every frame; check "
                             "the camera intrinsics")
    full = torch.zeros(data.num_frames, NUM_PARAMS, dtype=torch.float64)
    full[rows] = angles
    full[rows, 0:3] = t.nan_to_num(0.0)
    full = _interpolate_missing(full, good)
    full[:, 3:6] = unwrap_axis_angle(full[:, 3:6])
    return sk.clamp(full)


GROUP = 3
"""Residual entries per joint and term: 3D residuals are ``(x, y, z)``; 2D ones
``(u, v, 0)``, so that one robust kernel acts on whole joints of either term."""


def _mix_joints(m: torch.Tensor, dj: torch.Tensor) -> torch.Tensor:
    """``m (16, 16)`` over the joint axis of ``dj (..., 16, 3, P)``."""
    return (m @ dj.flatten(-2)).unflatten(-1, dj.shape[-2:])


def _frame_residual(skeleton: Skeleton, camera: Camera, inv_scale: torch.Tensor,
                    model: torch.Tensor | None, align: torch.Tensor
                    ) -> Callable[..., torch.Tensor]:
    """The per-frame residual rows ``(B, R, 96)``: 2D joints (16 x 3, padded) then 3D (16 x 3).

    ``align`` is the E3d operator ``A`` (:func:`~torchcap.pose.alignment.e3d_operator`);
    ``d3d`` must already be ``A`` applied to the detections.
    """

    def fn(y: torch.Tensor, d2d: torch.Tensor, sw2d: torch.Tensor, d3d: torch.Tensor,
           sw3d: torch.Tensor) -> torch.Tensor:
        s = y * inv_scale.to(y)
        joints = skeleton.forward_kinematics(s, check=False).joints  # (B, R, 16, 3)
        if model is not None:
            joints = _apply(model, joints)
        r2 = (camera.project(joints) - d2d) * sw2d[..., None]
        r2 = torch.cat([r2, torch.zeros_like(r2[..., :1])], -1)
        r3 = (align_joints(joints, align) - d3d) * sw3d[..., None, None]
        return torch.cat([r2.flatten(-2), r3.flatten(-2)], -1)

    return fn


def _frame_jacobian(skeleton: Skeleton, camera: Camera, inv_scale: torch.Tensor,
                    model: torch.Tensor | None, align: torch.Tensor
                    ) -> Callable[..., torch.Tensor] | None:
    """Analytic Jacobian ``(B, R, 96, 33)`` of :func:`_frame_residual` (pinhole cameras).

    ``None`` for a camera with lens distortion (autograd then differentiates the
    projection).
    """
    if camera.has_distortion:
        return None
    k = camera.K.double()
    fx, fy = float(k[0, 0]), float(k[1, 1])

    def jac(y: torch.Tensor, d2d: torch.Tensor, sw2d: torch.Tensor, d3d: torch.Tensor,
            sw3d: torch.Tensor) -> torch.Tensor:
        inv = inv_scale.to(y)
        joints, dj = joints_jacobian(y * inv, skeleton.rest_joints.to(y), skeleton._parents,
                                     skeleton.dof_axes, skeleton._dof_joint)
        if model is not None:
            joints = _apply(model, joints)
            dj = _mix_joints(model.to(y), dj)
        x, yy, z = joints.unbind(-1)
        iz = 1.0 / z
        du = fx * (dj[..., 0, :] - (x * iz)[..., None] * dj[..., 2, :]) * iz[..., None]
        dv = fy * (dj[..., 1, :] - (yy * iz)[..., None] * dj[..., 2, :]) * iz[..., None]
        w2 = sw2d[..., None]
        j2 = torch.stack([du * w2, dv * w2, torch.zeros_like(du)], -2)  # (B, R, 16, 3, P)
        j3 = _mix_joints(align.to(dj), dj) * sw3d[..., None, None, None]
        out = torch.cat([j2.flatten(-3, -2), j3.flatten(-3, -2)], -2)  # (B, R, 96, P)
        return out * inv

    return jac


def _pose_block(num: int, config: PoseConfig, fn: Callable[..., torch.Tensor],
                jacobian: Callable[..., torch.Tensor] | None = None) -> ResidualBlock:
    """The data terms of ``num`` frames: one row per frame."""
    # The weighted residual of a joint is |e| sqrt(c / (16 |B|)) (2D, pixels) or
    # |e| sqrt(w3d / (16 |B|)) (3D, metres); one Huber threshold in those units is
    # huber_px pixels in 2D and huber_px / sqrt(w3d) metres in 3D.
    robust = config.huber_px > 0
    return ResidualBlock(fn, torch.arange(num * NUM_PARAMS).reshape(num, NUM_PARAMS),
                         kernel="huber" if robust else None,
                         kernel_scale=config.huber_px / math.sqrt(NUM_JOINTS * num)
                         if robust else 1.0,
                         kernel_group=GROUP, jacobian=jacobian, name="pose")


def _window_problem(num: int, k: int, config: PoseConfig, fn: Callable[..., torch.Tensor],
                    jacobian: Callable[..., torch.Tensor] | None = None) -> Problem:
    blocks = [_pose_block(num, config, fn, jacobian)]
    linear = dct_penalty(num, k, config.wd, NUM_PARAMS)  # frame-major variables
    return Problem(num * NUM_PARAMS, blocks=blocks, linear=linear, block_size=NUM_PARAMS)


def estimate_motion(
    detections: object,
    skeleton: Skeleton,
    camera: Camera,
    config: PoseConfig | None = None,
    *,
    per_frame: bool = False,
    progress: Callable[[int, int], None] | None = None,
    solver: SolverConfig | None = None,
    chunk_frames: int = 0,
    executor: Executor | None = None,
) -> MotionEstimate:
    """Skeleton motion of a clip from its joint detections.

    Args:
        detections: A :class:`~torchcap.detect.result.DetectionResult` (or any
            object with ``joints2d (N, 16, 2)``, ``conf2d (N, 16)``,
            ``joints3d (N, 16, 3)`` root-relative and ``valid (N,)``).
        skeleton: The actor's skeleton (its bone lengths fix the metric scale).
        camera: The camera of the video.
        config: :class:`~torchcap.config.PoseConfig` (default values when ``None``).
        per_frame: Fit every frame alone, ``E2d + w3d E3d`` without ``Ed`` (one
            batch of independent problems): the baseline without temporal
            coupling, and the mode for unrelated single images (``N >= 1``);
            it leaves the left/right labels as detected.
        progress: Called as ``progress(frames_done, total)`` after each window.
        solver: The LM defaults (``solver`` section; default values when ``None``);
            the iteration cap and ``ftol`` come from ``config``.
        chunk_frames: Split the windows into chunks of this many frames
            (``runtime.chunk_frames``; 0: one chunk; :func:`window_chunks`),
            each a piece of its own: a chunk's first window starts from the
            per-frame initialisation instead of the window before it.
        executor: Where the chunks are solved (:class:`~torchcap.parallel.Executor`:
            here, in order, when ``None``); the same chunks give the same result.

    Returns:
        The :class:`MotionEstimate`.

    Raises:
        InputFileError: If no frame holds a usable detection.
        ShapeError: If the detection arrays have the wrong shapes.
    """
    cfg = config or PoseConfig()
    px_per_m = (solver or SolverConfig()).reference_px_per_m
    t0 = time.perf_counter()
    sk = _float64(skeleton)
    model = model_joints(detections)
    bones = bone_lengths_of(_apply(model, sk.rest_joints))
    j2 = torch.as_tensor(np.asarray(detections.joints2d))  # type: ignore[attr-defined]
    c2 = torch.as_tensor(np.asarray(detections.conf2d))  # type: ignore[attr-defined]
    found = torch.as_tensor(np.asarray(detections.valid))  # type: ignore[attr-defined]
    swapped = torch.zeros(j2.shape[0], len(SIDE_GROUPS), dtype=torch.bool)
    if not per_frame and cfg.swap_cost > 0 and j2.dim() == 3 and c2.dim() == 2 \
            and found.dim() == 1:
        swapped = consistent_sides(j2, c2, found, cost=cfg.swap_cost,
                                   min_confidence=cfg.min_confidence)
        j2, c2 = swap_sides(j2, swapped), swap_sides(c2, swapped)
    data = prepare(j2, c2, detections.joints3d, found,  # type: ignore[attr-defined]
                   bones, camera, min_confidence=cfg.min_confidence,
                   pck_threshold=cfg.pck_threshold, pck_radius=cfg.pck_radius)
    n = data.num_frames
    if n < 2 and not per_frame:
        raise ShapeError(f"need at least 2 frames to estimate motion, got {n}")
    t1 = time.perf_counter()
    init = initialise(data, sk, camera, model)
    t2 = time.perf_counter()

    lam = param_scales(cfg)
    align = e3d_operator(cfg.e3d_align)
    fn = _frame_residual(sk, camera, 1.0 / lam, model, align)
    jac = _frame_jacobian(sk, camera, 1.0 / lam, model, align)
    # Square-root weights: the mean over the 16 joints here, the mean over a window's
    # frames (1 / sqrt(|B|)) where each window is solved. The 2D residuals are measured in
    # reference pixels (torchcap.camera.scale), at the starting pose's depth (its rolling
    # median: one frame that starts nearer keeps its neighbours' weight).
    px = reference_scale(camera, rolling_median(init[:, 2]), px_per_m)
    sw2d = (data.conf2d / NUM_JOINTS).sqrt() * px[:, None]
    sw3d = math.sqrt(cfg.w3d / NUM_JOINTS) * data.use3d.to(torch.float64)
    d3d = align_joints(data.joints3d, align)
    lower, upper = sk.lower * lam, sk.upper * lam
    lm = lm_config(solver, linear_solver="block", max_iterations=cfg.max_iterations,
                   ftol=cfg.ftol)
    if per_frame:
        spans = [(f, f + 1) for f in range(n)]
        problem = Problem(NUM_PARAMS, blocks=[_pose_block(1, cfg, fn, jac)], block_size=NUM_PARAMS)
        result = levenberg_marquardt(
            problem, init * lam, lower=lower, upper=upper,
            args=(data.joints2d[:, None], sw2d[:, None], d3d[:, None], sw3d[:, None]),
            config=dataclasses.replace(lm, linear_solver="cholesky"))
        params = result.x / lam
        if progress is not None:
            progress(n, n)
        weights = torch.eye(n, dtype=torch.float64)
    else:
        spans, weights, params = _solve_windows(data, init, lam, lower, upper, sw2d, sw3d, d3d,
                                                fn, jac, cfg, lm, progress,
                                                chunk_frames=chunk_frames, executor=executor)
    t3 = time.perf_counter()

    with torch.no_grad():
        joints = sk(params).joints
        j2d = camera.project(joints)
        det = _apply(model, joints)
        det2d = camera.project(det)
        e2d = ((det2d - data.joints2d).square().sum(-1) * data.conf2d).mean(-1)
        e3d = ((align_joints(det, align) - d3d).square().sum(-1)).mean(-1) \
            * data.use3d.to(torch.float64)
        ed = _dct_energy(params, spans, weights, cfg, lam)
    bad = nonfinite_frames(params)
    if bool(bad.any()):
        raise ShapeError(f"the pose of frame {int(np.flatnonzero(bad)[0])} is not finite; "
                         "check the detections of that frame")
    return MotionEstimate(
        params=params, joints3d=joints, joints2d=j2d, detector_joints2d=det2d,
        valid=data.valid.numpy(),
        energies={"e2d": e2d.numpy(), "e3d": e3d.numpy(), "ed": ed},
        use3d=data.use3d.numpy(), swapped=swapped.numpy(), init=init,
        timings={"prepare": t1 - t0, "init": t2 - t1, "solve": t3 - t2,
                 "total": time.perf_counter() - t0})


@dataclasses.dataclass
class WindowSolver:
    """What every window of :func:`estimate_motion` shares: the residual, bounds and LM settings.

    Shared by the pieces of a clip (:func:`solve_window_chunk`; on Ray, put in the
    object store once).
    """

    fn: Callable[..., torch.Tensor]
    jac: Callable[..., torch.Tensor] | None
    cfg: PoseConfig
    lm: LMConfig
    lam: torch.Tensor
    lower: torch.Tensor
    upper: torch.Tensor


@dataclasses.dataclass
class WindowChunk:
    """A piece of :func:`estimate_motion`: consecutive windows, solved in order.

    Attributes:
        spans: The windows ``(first, stop)``, clip frames.
        first: The chunk's first frame (the arrays below start there).
        joints2d: ``(F, 16, 2)`` the detections.
        sw2d: ``(F, 16)`` square-root weights of the 2D joints.
        d3d: ``(F, 16, 3)`` the aligned 3D detections.
        sw3d: ``(F,)`` square-root weights of the 3D term.
        init: ``(F, 33)`` the per-frame initialisation.
    """

    spans: list[tuple[int, int]]
    first: int
    joints2d: torch.Tensor
    sw2d: torch.Tensor
    d3d: torch.Tensor
    sw3d: torch.Tensor
    init: torch.Tensor


def solve_window_chunk(chunk: WindowChunk, solver: WindowSolver) -> list[torch.Tensor]:
    """Solve a chunk's windows in order, each warm-started from the one before (not the first).

    Returns:
        Each window's poses ``(W, 33)``.
    """
    cfg, lam, o = solver.cfg, solver.lam, chunk.first
    solutions: list[torch.Tensor] = []
    prev: torch.Tensor | None = None
    for i, (a, b) in enumerate(chunk.spans):
        m = b - a
        x0 = chunk.init[a - o:b - o].clone()
        if prev is not None:
            pa, pb = chunk.spans[i - 1]
            shared = pb - a
            if shared > 0:
                x0[:shared] = prev[a - pa:]
        per_frame = 1.0 / math.sqrt(m)  # the mean over the window's frames
        problem = _window_problem(m, cfg.dct_k, cfg, solver.fn, solver.jac)
        result = levenberg_marquardt(
            problem, (x0 * lam).reshape(1, -1),
            lower=solver.lower.repeat(m), upper=solver.upper.repeat(m),
            args=(chunk.joints2d[None, a - o:b - o], (chunk.sw2d[a - o:b - o] * per_frame)[None],
                  chunk.d3d[None, a - o:b - o], (chunk.sw3d[a - o:b - o] * per_frame)[None]),
            config=solver.lm)
        sol = result.x.reshape(m, NUM_PARAMS) / lam
        solutions.append(sol)
        prev = sol
    return solutions


def window_chunks(spans: list[tuple[int, int]], chunk_frames: int = 0
                  ) -> list[list[tuple[int, int]]]:
    """The windows grouped into chunks: a window belongs to the chunk of its first frame.

    ``chunk_frames`` 0: one chunk.

    Example:
        >>> window_chunks([(0, 50), (40, 90), (80, 100)], 60)
        [[(0, 50), (40, 90)], [(80, 100)]]
    """
    if chunk_frames <= 0:
        return [list(spans)] if spans else []
    chunks: dict[int, list[tuple[int, int]]] = {}
    for a, b in spans:
        chunks.setdefault(a // chunk_frames, []).append((a, b))
    return list(chunks.values())


def _solve_windows(data: PoseData, init: torch.Tensor, lam: torch.Tensor, lower: torch.Tensor,
                   upper: torch.Tensor, sw2d: torch.Tensor, sw3d: torch.Tensor, d3d: torch.Tensor,
                   fn: Callable[..., torch.Tensor], jac: Callable[..., torch.Tensor] | None,
                   cfg: PoseConfig, lm: LMConfig,
                   progress: Callable[[int, int], None] | None, chunk_frames: int = 0,
                   executor: Executor | None = None
                   ) -> tuple[list[tuple[int, int]], torch.Tensor, torch.Tensor]:
    """Solve the overlapping windows in order (warm-started, chunk by chunk) and blend them."""
    n = data.num_frames
    spans = window_spans(n, cfg.window, cfg.overlap)
    chunks = window_chunks(spans, chunk_frames)
    solver = WindowSolver(fn, jac, cfg, lm, lam, lower, upper)

    def piece(j: int) -> WindowChunk:
        a0, b1 = chunks[j][0][0], max(b for _, b in chunks[j])
        return WindowChunk(spans=chunks[j], first=a0, joints2d=data.joints2d[a0:b1],
                           sw2d=sw2d[a0:b1], d3d=d3d[a0:b1], sw3d=sw3d[a0:b1],
                           init=init[a0:b1])

    def finished(j: int, _: list[torch.Tensor]) -> None:
        if progress is not None:
            progress(max(b for _, b in chunks[j]), n)

    run = executor if executor is not None else Executor()
    got = run.map(solve_window_chunk, Pieces(len(chunks), piece), (solver,), on_result=finished)
    solutions = [sol for chunk in got for sol in chunk]
    weights = torch.from_numpy(blend_weights(spans, n))
    params = torch.zeros(n, NUM_PARAMS, dtype=torch.float64)
    for w, (a, b), sol in zip(weights, spans, solutions, strict=True):
        params[a:b] += w[a:b, None] * sol
    return spans, weights, params


def _dct_energy(params: torch.Tensor, spans: list[tuple[int, int]], weights: torch.Tensor,
                cfg: PoseConfig, lam: torch.Tensor) -> np.ndarray:
    """Per-frame share of ``wd Ed``: the blended high-frequency residual of each frame."""
    n = params.shape[0]
    out = torch.zeros(n, dtype=torch.float64)
    for w, (a, b) in zip(weights, spans, strict=True):
        m = b - a
        if m <= cfg.dct_k:
            continue
        v = dct_basis(m, cfg.dct_k)
        y = params[a:b] * lam
        hf = y - v @ (v.T @ y)
        out[a:b] += w[a:b] * cfg.wd / m * hf.square().sum(-1)
    return out.numpy()
