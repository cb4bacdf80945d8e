"""Silhouette-based pose refinement (MonoPerfCap stage 5): :func:`refine_pose`.

The batch poses ``S^*`` are refined against the clip's silhouettes by ICP.
Each round renders the template's outline in every frame at the current pose
(:func:`~torchcap.refine.outline.model_outline`), matches it to the
silhouette contours (:func:`~torchcap.refine.match.match_outline`; outline
vertices facing a gap of the model narrower than ``refine.max_gap`` of its
height take no match, :mod:`torchcap.refine.gaps`) and
solves ``E_con + w_stab E_stab`` (:mod:`torchcap.refine.energy`) with the
project's LM engine, within the joint limits.

**Temporal coherence.** The frames are refined inside the batch stage's
windows (``pose.window`` frames overlapping by ``pose.overlap``) with a
penalty on each parameter's acceleration (:mod:`torchcap.pose.accel`, weight
``refine.w_accel``, the batch stage's ``Lambda`` scaling), and the windows are
blended as in the batch stage. The batch stage's DCT null-space term can be
kept as well (``refine.wd``, the ``pose.dct_k`` lowest frequencies); it is off
by default: it flattens true motion (refined from the true pose against exact
silhouettes it costs 26 mm root-relative, the acceleration term 10 mm). Windows
of equal length are solved together, one LM problem each (at most
:data:`GROUP_FRAMES` frames at a time); per-window data go to the solver as
``args``, so converged windows leave the batch.

**Frames that keep the batch pose.** A frame without a detection, with an
empty silhouette, whose model covers no pixel of the image, or with fewer than
``refine.min_matches`` matches has its variables fixed to the batch pose
(equal bounds), so its neighbours move smoothly around it. A refined frame
whose joints move more than ``refine.max_shift_m`` (mean, metres) from the
batch pose once the whole body's shift in depth is taken out, whose depth changes
by more than ``refine.max_depth_change`` of the batch pose's, or that is not
finite, is set back to it (:func:`divergence`): the silhouette's size is meant to
correct the batch stage's depth (``refine.stab_depth``), and a frame 5 m away whose
batch depth is 0.5 m off must move every joint by that much.
:attr:`RefineResult.status` records which (:data:`STATUS_NAMES`).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np
import torch

from torchcap.camera.camera import Camera
from torchcap.camera.scale import reference_scale
from torchcap.config import Config, PoseConfig, RefineConfig, SolverConfig
from torchcap.parallel import Executor, Pieces
from torchcap.pose.accel import accel_penalty
from torchcap.pose.dct import dct_penalty
from torchcap.pose.estimate import param_scales
from torchcap.pose.windows import blend_weights, window_spans
from torchcap.refine.contour import Contours, clip_inputs, silhouette_contours
from torchcap.refine.energy import con_jacobian, con_residual, dense_bags, stab_residual
from torchcap.refine.gaps import drop_matches, narrow_gaps
from torchcap.refine.match import ContourIndex, Matches, height_limit, match_outline
from torchcap.refine.outline import Outline, model_outline, outline_mesh
from torchcap.rig.joints import NUM_JOINTS, NUM_PARAMS
from torchcap.rig.skeleton import Skeleton
from torchcap.rig.template import Template
from torchcap.solve import (
    Problem,
    ResidualBlock,
    SparseLinearResidual,
    SubspaceResidual,
    levenberg_marquardt,
    lm_config,
)
from torchcap.timing import LapClock

STATUS_NAMES = ("refined", "no_detection", "no_silhouette", "outside", "few_matches", "diverged")
"""``RefineResult.status`` codes, by value: refined; kept the batch pose because the
frame has no detection, an empty silhouette, a model outside the image, too few
matches, or because its refinement diverged."""
(STATUS_REFINED, STATUS_NO_DETECTION, STATUS_NO_SILHOUETTE, STATUS_OUTSIDE,
 STATUS_FEW_MATCHES, STATUS_DIVERGED) = range(len(STATUS_NAMES))

GROUP_FRAMES = 100
"""Frames (window frames, overlaps counted twice) refined together; bounds memory."""


@dataclasses.dataclass(frozen=True)
class RefineResult:
    """The refined motion of a clip.

    Attributes:
        params: ``(N, 33)`` float64, the refined poses (camera frame).
        params_batch: ``(N, 33)`` float64, the batch poses given.
        joints3d: ``(N, 16, 3)`` float64, joints of ``params``.
        cost: ``(N,)`` mean squared point-to-line distance (pixels^2) of the last
            round's matches at the refined pose; 0 where there is none.
        cost_batch: ``(N,)`` the same distance at the batch pose, first round's matches.
        matches: ``(N,)`` int64, matches of the last round (0 for frames kept).
        status: ``(N,)`` int8, :data:`STATUS_NAMES` codes.
        timings: Seconds: ``contours``, ``render``, ``outline``, ``match``,
            ``solve``, ``total``.
    """

    params: torch.Tensor
    params_batch: torch.Tensor
    joints3d: torch.Tensor
    cost: np.ndarray
    cost_batch: np.ndarray
    matches: np.ndarray
    status: np.ndarray
    timings: dict[str, float]

    @property
    def refined(self) -> np.ndarray:
        """``(N,)`` bool: frames whose pose was refined."""
        return self.status == STATUS_REFINED


FIGURES = ("status", "cost", "cost_batch", "matches")
"""The per-frame figures of a group of windows (:data:`GroupResult`)."""

GroupResult = tuple[torch.Tensor, dict[str, np.ndarray]]
"""One group of windows: poses ``(G, R, 33)`` and its :data:`FIGURES`, ``(G, R)`` each."""


class Checkpoint(Protocol):
    """Where :func:`refine_pose` keeps finished groups of windows, so an interrupted run resumes.

    A group is named by its first frame (:data:`GroupResult`).
    """

    def load(self, first: int, shape: tuple[int, int]) -> GroupResult | None:
        """The saved result of the group starting at ``first`` (``None`` if none fits ``shape``)."""

    def save(self, first: int, result: GroupResult) -> None:
        """Keep the result of the group starting at ``first``."""


def _configs(config: Config | RefineConfig | None
             ) -> tuple[RefineConfig, PoseConfig, SolverConfig | None]:
    if isinstance(config, Config):
        return config.refine, config.pose, config.solver
    return config or RefineConfig(), PoseConfig(), None


def _groups(spans: list[tuple[int, int]]) -> list[list[int]]:
    """Consecutive spans of equal length, at most :data:`GROUP_FRAMES` frames per group."""
    out: list[list[int]] = []
    for i, (a, b) in enumerate(spans):
        if out:
            last = out[-1]
            la, lb = spans[last[0]]
            if lb - la == b - a and (len(last) + 1) * (b - a) <= GROUP_FRAMES:
                last.append(i)
                continue
        out.append([i])
    return out


def refine_pose(
    frames_masks: Any,
    template: Template,
    camera: Camera,
    params: torch.Tensor | np.ndarray,
    config: Config | RefineConfig | None = None,
    *,
    valid: np.ndarray | None = None,
    progress: Callable[[int, int], None] | None = None,
    checkpoint: Checkpoint | None = None,
    executor: Executor | None = None,
) -> RefineResult:
    """Refine the batch poses of a clip against its silhouettes (module doc).

    Args:
        frames_masks: The silhouettes: ``(N, H, W)`` bool array, a sequence of
            ``(H, W)`` masks, or a :class:`~torchcap.silhouette.stage.SilhouetteResult`.
        template: The actor template the poses drive.
        camera: The camera of the video (its size is the masks').
        params: The batch poses ``S^*``, ``(N, 33)``, camera frame.
        config: A :class:`~torchcap.config.Config` (its ``refine``, ``pose`` and
            ``solver`` sections) or a :class:`~torchcap.config.RefineConfig`
            (with the default ``pose`` windows); defaults when ``None``.
        valid: ``(N,)`` bool, frames with a detected person (all when ``None``).
        progress: Called as ``progress(frames_done, N)``.
        checkpoint: Keeps each finished group of windows and gives back the
            ones a previous run with the same inputs finished (:class:`Checkpoint`);
            a resumed run returns the same result.
        executor: Where the groups of windows are solved
            (:class:`~torchcap.parallel.Executor`: here, in order, when ``None``;
            a :class:`~torchcap.parallel.RayExecutor` solves them as Ray tasks);
            the groups are independent, so the result is the same.

    Returns:
        The :class:`RefineResult`.

    Raises:
        ShapeError: If the shapes disagree, or ``params`` is not finite.
    """
    t_start = time.perf_counter()
    rcfg, pcfg, scfg = _configs(config)
    batch, masks, ok = clip_inputs(frames_masks, camera, params, valid, "batch pose")
    n = batch.shape[0]
    spent: dict[str, float] = {}
    timer = LapClock(spent)
    solver = _Solver(template, camera, rcfg, pcfg, scfg)
    spans = window_spans(n, pcfg.window, pcfg.overlap)
    solutions: list[torch.Tensor] = [batch[a:b] for a, b in spans]
    stats: list[dict[str, np.ndarray]] = [{} for _ in spans]
    groups = _groups(spans)
    todo: list[tuple[list[int], np.ndarray]] = []
    done = 0

    def keep(group: list[int], frames: np.ndarray, x: torch.Tensor,
             st: dict[str, np.ndarray]) -> None:
        nonlocal done
        for g, i in enumerate(group):
            solutions[i] = x[g]
            stats[i] = {k: v[g] for k, v in st.items()}
        done = max(done, int(frames.max()) + 1)
        if progress is not None:
            progress(done, n)

    for group in groups:
        frames = np.stack([np.arange(*spans[i]) for i in group])  # (G, R)
        saved = None if checkpoint is None else checkpoint.load(int(frames[0, 0]), frames.shape)
        if saved is not None:
            keep(group, frames, *saved)
        else:
            todo.append((group, frames))
    timer.lap("other")

    def piece(j: int) -> tuple[torch.Tensor, Contours, np.ndarray]:
        frames = todo[j][1]
        t = time.perf_counter()
        contours = silhouette_contours(masks.take(frames.reshape(-1)), border_px=rcfg.border_px)
        spent["contours"] = spent.get("contours", 0.0) + time.perf_counter() - t
        return batch[torch.from_numpy(frames)], contours, ok[frames]

    def finished(j: int, got: tuple[torch.Tensor, dict[str, np.ndarray], dict[str, float]]
                 ) -> None:
        group, frames = todo[j]
        x, st, took = got
        for k, v in took.items():
            spent[k] = spent.get(k, 0.0) + v
        if checkpoint is not None:
            checkpoint.save(int(frames[0, 0]), (x, st))
        keep(group, frames, x, st)

    run = executor if executor is not None else Executor()
    run.map(solve_group, Pieces(len(todo), piece), (solver,), on_result=finished)
    timer.last = time.perf_counter()  # the pieces' own clocks counted their time
    weights = torch.from_numpy(blend_weights(spans, n))
    refined = torch.zeros_like(batch)
    best = np.full(n, -1.0)
    out = {k: np.zeros(n, dtype=v.dtype) for k, v in stats[0].items()}
    for w, (a, b), sol, st in zip(weights, spans, solutions, stats, strict=True):
        refined[a:b] += w[a:b, None] * sol
        wins = w[a:b].numpy() > best[a:b]  # a frame's figures come from its heaviest window
        for k, v in st.items():
            out[k][a:b][wins] = v[wins]
        best[a:b] = np.where(wins, w[a:b].numpy(), best[a:b])
    status = out["status"].astype(np.int8)
    sk = solver.skeleton
    with torch.no_grad():
        j_ref = sk(refined).joints
        j_batch = sk(batch).joints
    shift, depth = divergence(j_ref, j_batch)
    bad = ~torch.isfinite(refined).all(1) | ~torch.isfinite(shift) | ~torch.isfinite(depth) \
        | (shift > rcfg.max_shift_m) | (depth > rcfg.max_depth_change)
    bad_np = bad.numpy() & (status == STATUS_REFINED)
    if bad_np.any():
        refined[torch.from_numpy(bad_np)] = batch[torch.from_numpy(bad_np)]
        status[bad_np] = STATUS_DIVERGED
        j_ref = sk(refined).joints
    kept = status != STATUS_REFINED
    for k in ("cost", "matches"):
        out[k][kept] = 0
    timer.lap("other")
    timings = dict(spent)
    timings["total"] = time.perf_counter() - t_start
    return RefineResult(params=refined, params_batch=batch, joints3d=j_ref.detach(),
                        cost=out["cost"].astype(np.float64),
                        cost_batch=out["cost_batch"].astype(np.float64),
                        matches=out["matches"].astype(np.int64), status=status,
                        timings=timings)


def solve_group(item: tuple[torch.Tensor, Contours, np.ndarray], solver: _Solver
                ) -> tuple[torch.Tensor, dict[str, np.ndarray], dict[str, float]]:
    """One group of windows (a piece of :func:`refine_pose`): poses, figures and seconds.

    Args:
        item: The group's batch poses ``(G, R, 33)``, its silhouette contours
            (``G * R`` frames) and valid frames ``(G, R)``.
        solver: The stage's solver (shared by every group).

    Returns:
        The refined poses ``(G, R, 33)``, the :data:`FIGURES` ``(G, R)`` each, and
        the seconds spent per part (``outline``, ``match``, ``solve``, ...).
    """
    batch, contours, ok = item
    spent: dict[str, float] = {}
    x, st = solver.solve(batch, contours, ok, LapClock(spent))
    return x, st, spent


class _Solver:
    """The ICP rounds of one group of equal-length windows."""

    def __init__(self, template: Template, camera: Camera, rcfg: RefineConfig,
                 pcfg: PoseConfig, scfg: SolverConfig | None) -> None:
        self.template, self.camera, self.cfg, self.pcfg = template, camera, rcfg, pcfg
        self.skeleton = Skeleton(template.skeleton.rest_joints.detach().double().cpu())
        self.mesh = outline_mesh(template.vertices, template.faces)
        self.bags = dense_bags(template)
        self.inv_rest = template.skinning.inv_rest_transforms.detach().double()
        self.lam = param_scales(pcfg)
        self.px_per_m = (scfg or SolverConfig()).reference_px_per_m
        self.lm = lm_config(scfg, linear_solver="block", max_iterations=rcfg.max_iterations,
                            ftol=rcfg.ftol)

    def _outline(self, x: torch.Tensor, timer: LapClock) -> Outline:
        t = self.template
        with torch.no_grad():
            verts = t.pose(x.reshape(-1, NUM_PARAMS).to(t.vertices.dtype))
        timer.lap("render")
        out = model_outline(verts, self.mesh, self.camera, scale=self.cfg.render_scale,
                            max_vertices=self.cfg.max_outline or None, edge_px=self.cfg.edge_px)
        timer.lap("outline")
        return out

    def _match(self, outline: Outline, contours: Contours, index: ContourIndex | None,
               timer: LapClock) -> Matches:
        m = match_outline(outline, contours, normal_angle_deg=self.cfg.normal_angle_deg,
                          max_distance_px=height_limit(outline, self.cfg.max_distance),
                          method=self.cfg.matcher, index=index)
        if self.cfg.max_gap > 0.0:  # a narrow gap the silhouette seldom keeps (refine.gaps)
            m = drop_matches(m, narrow_gaps(outline, height_limit(outline, self.cfg.max_gap)))
        timer.lap("match")
        return m

    def solve(self, batch: torch.Tensor, contours: Contours, valid: np.ndarray, timer: LapClock
              ) -> tuple[torch.Tensor, dict[str, np.ndarray]]:
        """Refine ``batch (G, R, 33)``; returns the poses and per-frame figures ``(G, R)``."""
        g, r = batch.shape[:2]
        cfg, lam = self.cfg, self.lam
        sk = self.skeleton
        with torch.no_grad():
            ref = sk(batch).joints  # (G, R, 16, 3)
        # a copy: arrays that come through Ray are read-only
        static = ~torch.from_numpy(np.array(valid, dtype=bool).reshape(-1))
        status = torch.where(static, STATUS_NO_DETECTION, STATUS_REFINED)
        empty = contours.counts == 0
        status = torch.where(~static & empty, STATUS_NO_SILHOUETTE, status)
        x = batch.clone()
        lower0 = (sk.lower * lam).repeat(r)
        upper0 = (sk.upper * lam).repeat(r)
        inv = 1.0 / lam
        con = con_residual(sk, self.inv_rest, self.camera, inv, cfg.inside_weight)
        con_jac = con_jacobian(sk, self.inv_rest, self.camera, inv, cfg.inside_weight)
        plain = con_residual(sk, self.inv_rest, self.camera, inv)  # the reported distances
        stab_w = math.sqrt(cfg.w_stab / NUM_JOINTS / r)
        stab, stab_jac = stab_residual(sk, inv, stab_w, depth=cfg.stab_depth,
                                        relative_depth=cfg.stab_relative_depth,
                                        torso_depth=cfg.stab_torso_depth,
                                        # a factor on the limbs' weight: it reaches the legs too
                                        leg_depth=cfg.stab_relative_depth * cfg.stab_leg_depth)
        rows = torch.arange(r * NUM_PARAMS).reshape(r, NUM_PARAMS)
        linear: list[SubspaceResidual | SparseLinearResidual] = [
            *dct_penalty(r, self.pcfg.dct_k, cfg.wd, NUM_PARAMS),
            *accel_penalty(r, cfg.w_accel, NUM_PARAMS)]
        # E_con in reference pixels (torchcap.camera.scale), at the batch pose's depth
        px_scale = reference_scale(self.camera, batch[..., 2].reshape(-1), self.px_per_m)
        cost_batch = torch.zeros(g * r, dtype=torch.float64)
        counts = torch.zeros(g * r, dtype=torch.int64)
        args: tuple[torch.Tensor, ...] = ()
        matches: Matches | None = None
        timer.lap("other")
        # the contours stay: one KD-tree serves every round (timed with the matching)
        index = ContourIndex(contours) if cfg.matcher == "kdtree" else None
        timer.lap("match")
        for round_ in range(cfg.icp_iterations):
            outline = self._outline(x, timer)
            matches = self._match(outline, contours, index, timer)
            counts = matches.counts
            s = status.clone()
            s = torch.where((s == STATUS_REFINED) & ~outline.covered, STATUS_OUTSIDE, s)
            s = torch.where((s == STATUS_REFINED) & (counts < cfg.min_matches),
                            STATUS_FEW_MATCHES, s)
            free = s == STATUS_REFINED
            use = matches.matched & free[:, None]
            m_ref = float(counts[free].double().mean()) if bool(free.any()) else 1.0
            sw = use.to(torch.float64) * px_scale[:, None] / math.sqrt(max(m_ref, 1.0) * r)
            m = outline.indices.shape[1]
            args = (self.bags[outline.indices].reshape(g, r, m, -1),
                    matches.targets.reshape(g, r, m, 2), matches.normals.reshape(g, r, m, 2),
                    sw.reshape(g, r, m), ref)
            if round_ == 0:
                cost_batch = _mean_sq(plain, batch * lam, args, use, r)
            blocks = [
                ResidualBlock(con, rows, kernel="huber",
                              kernel_scale=cfg.huber_px / math.sqrt(max(m_ref, 1.0) * r),
                              kernel_group=1, jacobian=con_jac, name="e_con"),
                ResidualBlock(stab, rows, jacobian=stab_jac, name="e_stab"),
            ]
            problem = Problem(r * NUM_PARAMS, blocks=blocks, linear=linear,
                              block_size=NUM_PARAMS)
            fixed = (~free).reshape(g, r, 1).expand(g, r, NUM_PARAMS).reshape(g, -1)
            y_batch = (batch * lam).reshape(g, -1)
            lower = torch.where(fixed, y_batch, lower0.expand(g, -1))
            upper = torch.where(fixed, y_batch, upper0.expand(g, -1))
            y0 = torch.where(fixed, y_batch, (x * lam).reshape(g, -1))
            timer.lap("other")
            if bool(free.any()):
                result = levenberg_marquardt(problem, y0, lower=lower, upper=upper, args=args,
                                             config=self.lm)
                x = (result.x.reshape(g, r, NUM_PARAMS) / lam).detach()
            broken = ~torch.isfinite(x).all(-1).reshape(-1)  # never hand NaN on
            if bool(broken.any()):
                x = torch.where(broken.reshape(g, r, 1), batch, x)
                status = torch.where(broken, STATUS_DIVERGED, status)
                s = torch.where(broken, STATUS_DIVERGED, s)
            timer.lap("solve")
            status_round = s
        assert matches is not None
        cost = _mean_sq(plain, x * lam, args, matches.matched, r)
        timer.lap("solve")
        out = {"status": status_round.reshape(g, r).numpy().astype(np.int64),
               "cost": cost.reshape(g, r).numpy(), "cost_batch": cost_batch.reshape(g, r).numpy(),
               "matches": counts.reshape(g, r).numpy().astype(np.int64)}
        return x, out


def divergence(joints: torch.Tensor, batch: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """How far refined joints moved from the batch pose's, per frame (the divergence test).

    Args:
        joints: ``(N, 16, 3)`` refined joints, camera frame, metres.
        batch: ``(N, 16, 3)`` the batch pose's joints.

    Returns:
        ``(shift (N,), depth (N,))``: the joints' mean move in metres once the root's move
        along the camera's ``z`` is taken out of every joint, and that move of the root as a
        fraction of the batch root's depth.
    """
    d = joints - batch
    dz = d[..., :1, 2]  # (N, 1): the root's move in depth
    flat = torch.cat([d[..., :2], (d[..., 2] - dz)[..., None]], -1)
    depth = dz[..., 0].abs() / batch[..., 0, 2].abs().clamp_min(1e-9)
    return flat.norm(dim=-1).mean(-1), depth


def _mean_sq(con: Callable[..., torch.Tensor], y: torch.Tensor, args: tuple[torch.Tensor, ...],
             use: torch.Tensor, r: int) -> torch.Tensor:
    """Mean squared point-to-line distance ``(G R,)`` of the matches ``use`` at ``y (G, R, 33)``."""
    g = y.shape[0]
    w = use.to(torch.float64).reshape(g, r, -1)
    with torch.no_grad():
        e = con(y, args[0], args[1], args[2], w, args[4])
    num = w.sum(-1).reshape(-1)
    return torch.where(num > 0, e.square().sum(-1).reshape(-1) / num.clamp_min(1.0),
                       torch.zeros_like(num))


__all__ = ["FIGURES", "GROUP_FRAMES", "STATUS_NAMES", "Checkpoint", "GroupResult", "RefineResult",
           "divergence", "refine_pose"]
