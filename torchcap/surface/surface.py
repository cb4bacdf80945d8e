"""Stage 6: the non-rigid surface of every frame, by ICP of the deformed outline (MonoPerfCap).

The template skinned by the refined pose of frame ``f`` is the canonical surface
``v_hat_f``; an embedded deformation graph (:class:`~torchcap.deform.DeformationGraph`,
built once on the template's rest shape, geodesic) deforms it by per-node rotations and
translations ``D_f`` to meet the silhouette. Frames are solved in windows of
``surface.window`` (energy in :mod:`torchcap.surface.energy`): the node parameters of
the window's frames are unknowns together, tied by the temporal term, and each window
starts from the last frame of the one before (warm start), which also anchors its
temporal term, so the surface does not flicker across windows. Each window runs
``surface.icp_iterations`` rounds of: deform, find the deformed surface's outline
vertices (:func:`~torchcap.refine.model_outline`), match them to the silhouette
(:func:`~torchcap.refine.match_outline`, normal gate, distance limit), and solve
(Levenberg-Marquardt with the SO(3) retraction and conjugate gradients,
``surface.max_iterations`` iterations).

A frame with no detection, an empty silhouette, a surface outside the image or fewer
than ``surface.min_matches`` matches keeps the previous frame's graph. A frame whose
result is not finite, moves a vertex more than ``surface.max_move_m`` from the
pose-refined template or has an ``E_arap`` above :data:`MAX_ARAP`, falls back to that
template (identity graph). The status is
recorded per frame (:data:`STATUS_NAMES`); nothing non-finite is returned.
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
from torchcap.config import Config, SolverConfig, SurfaceConfig
from torchcap.deform import DeformationGraph
from torchcap.errors import ShapeError
from torchcap.functional.deformation import NODE_DOF, arap_energy, deform_points
from torchcap.parallel import Executor, Pieces
from torchcap.refine import (
    clip_inputs,
    height_limit,
    match_outline,
    model_outline,
    outline_mesh,
    silhouette_contours,
)
from torchcap.refine.match import ContourIndex
from torchcap.rig.template import Template
from torchcap.solve import levenberg_marquardt, lm_config
from torchcap.surface.energy import ConData, Weights, window_problem
from torchcap.timing import LapClock

STATUS_NAMES = ("surfaced", "no_detection", "no_silhouette", "outside", "few_matches",
                "diverged")
"""Per-frame surface status codes (their index)."""

(STATUS_SURFACED, STATUS_NO_DETECTION, STATUS_NO_SILHOUETTE, STATUS_OUTSIDE,
 STATUS_FEW_MATCHES, STATUS_DIVERGED) = range(len(STATUS_NAMES))

MAX_ARAP = 1e-2
"""A frame whose ``E_arap`` exceeds this (m^2: edges ~4 cm RMS off a rigid motion) diverged."""

FIGURES = ("status", "cost", "cost_start", "arap", "matches")
"""The per-frame figures of a window (:data:`WindowResult`)."""

WindowResult = tuple[np.ndarray, dict[str, np.ndarray]]
"""One window: node parameters ``(W, M, 6)`` and its :data:`FIGURES`, ``(W,)`` each."""


class Checkpoint(Protocol):
    """Where :func:`refine_surface` keeps finished windows, so an interrupted run resumes.

    A window is named by its first frame (:data:`WindowResult`).
    """

    def load(self, first: int, frames: int) -> WindowResult | None:
        """The saved result of the window starting at ``first`` (``None`` if none fits)."""

    def save(self, first: int, result: WindowResult) -> None:
        """Keep the result of the window starting at ``first``."""


@dataclasses.dataclass(frozen=True)
class SurfaceResult:
    """The non-rigid surface of a clip.

    Attributes:
        vertices: ``(N, V, 3)`` float32, the deformed surface, camera frame, metres.
        faces: ``(F, 3)`` int64, the template's triangles.
        node_params: ``(N, M, 6)`` float32, the graph's node parameters per frame
            (axis-angle radians, translation metres; see docs/conventions.md).
        cost: ``(N,)`` mean squared point-to-line distance (pixels^2) of the last
            round's matches on the final surface; 0 where none.
        cost_start: ``(N,)`` the same on the window's starting surface, first round.
        arap: ``(N,)`` ``E_arap`` of the final graph (m^2).
        matches: ``(N,)`` int64 matches of the last round.
        status: ``(N,)`` int8 :data:`STATUS_NAMES` codes.
        graph: The deformation graph used.
        timings: Seconds: ``contours``, ``deform``, ``outline``, ``match``,
            ``solve``, ``other``, ``total``.
    """

    vertices: np.ndarray
    faces: np.ndarray
    node_params: np.ndarray
    cost: np.ndarray
    cost_start: np.ndarray
    arap: np.ndarray
    matches: np.ndarray
    status: np.ndarray
    graph: DeformationGraph
    timings: dict[str, float]

    @property
    def surfaced(self) -> np.ndarray:
        """``(N,)`` bool: frames whose surface was solved."""
        return self.status == STATUS_SURFACED


def template_graph(template: Template, config: SurfaceConfig | None = None) -> DeformationGraph:
    """The deformation graph of a template's rest shape, as ``surface`` configures it."""
    cfg = config or SurfaceConfig()
    return DeformationGraph.from_mesh(template.vertices.detach().double().cpu(),
                                      template.faces.cpu(), num_nodes=cfg.num_nodes,
                                      max_influences=cfg.max_influences,
                                      placement=cfg.placement).double()


def _configs(config: Config | SurfaceConfig | None) -> tuple[SurfaceConfig, SolverConfig | None]:
    if isinstance(config, Config):
        return config.surface, config.solver
    return config or SurfaceConfig(), None


def _mean_sq(camera: Camera, deformed: torch.Tensor, vertex: torch.Tensor,
             targets: torch.Tensor, normals: torch.Tensor, use: torch.Tensor) -> np.ndarray:
    """Mean squared point-to-line distance ``(W,)`` of the matches ``use``."""
    v = deformed.gather(1, vertex[..., None].expand(*vertex.shape, 3))
    e = ((camera.project(v) - targets) * normals).sum(-1)
    w = use.to(e.dtype)
    num = w.sum(-1)
    out = torch.where(num > 0, (e.square() * w).sum(-1) / num.clamp_min(1.0), 0.0)
    return out.numpy()


def refine_surface(
    frames_masks: Any,
    template: Template,
    camera: Camera,
    params: torch.Tensor | np.ndarray,
    config: Config | SurfaceConfig | None = None,
    *,
    valid: np.ndarray | None = None,
    graph: DeformationGraph | None = None,
    progress: Callable[[int, int], None] | None = None,
    checkpoint: Checkpoint | None = None,
    chunk_frames: int = 0,
    executor: Executor | None = None,
) -> SurfaceResult:
    """The deformed surface of every frame (module doc).

    Args:
        frames_masks: The silhouettes: ``(N, H, W)`` bool array, a sequence of
            ``(H, W)`` masks, or a :class:`~torchcap.silhouette.stage.SilhouetteResult`.
        template: The actor template.
        camera: The camera of the video (its size is the masks').
        params: The (refined) poses, ``(N, 33)``, camera frame.
        config: A :class:`~torchcap.config.Config` (its ``surface`` and ``solver``
            sections) or a :class:`~torchcap.config.SurfaceConfig`.
        valid: ``(N,)`` bool, frames with a detected person (all when ``None``).
        graph: The deformation graph (:func:`template_graph` when ``None``).
        progress: Called as ``progress(frames_done, N)``.
        checkpoint: Keeps each finished window and gives back those a previous run
            with the same inputs finished (:class:`Checkpoint`).
        chunk_frames: Split the clip into chunks of this many frames
            (``runtime.chunk_frames``; 0: one chunk), each a piece of its own:
            a chunk's first window starts from the identity graph instead of the
            previous window's last frame (:func:`surface_chunks`).
        executor: Where the chunks are solved (:class:`~torchcap.parallel.Executor`:
            here, in order, when ``None``); the same chunks give the same result.

    Returns:
        The :class:`SurfaceResult`.

    Raises:
        ShapeError: If the shapes disagree, or ``params`` is not finite.
    """
    t_start = time.perf_counter()
    cfg, scfg = _configs(config)
    poses, masks, ok = clip_inputs(frames_masks, camera, params, valid, "pose")
    n = poses.shape[0]
    g = graph if graph is not None else template_graph(template, cfg)
    if g.num_vertices != template.num_vertices:
        raise ShapeError(f"the graph was built for {g.num_vertices} vertices, the template has "
                         f"{template.num_vertices}")
    g = g.double()
    spent: dict[str, float] = {}
    timer = LapClock(spent)
    solver = _Window(template, camera, g, cfg, scfg)
    m = g.num_nodes
    node_params = np.zeros((n, m, NODE_DOF), np.float32)
    vertices = np.zeros((n, template.num_vertices, 3), np.float32)
    figures = {k: np.zeros(n, np.float64) for k in FIGURES}
    chunks = surface_chunks(n, cfg.window, chunk_frames)
    solved: dict[int, WindowResult] = {}
    todo: list[int] = []
    for c, spans in enumerate(chunks):
        saved = {} if checkpoint is None else {
            a: got for a, b in spans if (got := checkpoint.load(a, b - a)) is not None}
        solved.update(saved)
        if len(saved) < len(spans):
            todo.append(c)
    timer.lap("other")
    run = executor if executor is not None else Executor()
    here = run.name == "local"  # a piece run here checkpoints each window as it ends

    def piece(j: int) -> SurfaceChunk:
        spans = chunks[todo[j]]
        a0, b1 = spans[0][0], spans[-1][1]
        t = time.perf_counter()
        contours = [silhouette_contours(masks.take(np.arange(a, b)), border_px=cfg.border_px)
                    for a, b in spans]
        spent["contours"] = spent.get("contours", 0.0) + time.perf_counter() - t
        return SurfaceChunk(spans=spans, poses=poses[a0:b1], contours=contours,
                            valid=ok[a0:b1], saved={a: solved[a] for a, _ in spans
                                                    if a in solved},
                            on_window=(checkpoint.save if here and checkpoint is not None
                                       else None))

    def finished(j: int, got: tuple[dict[int, WindowResult], dict[str, float]]) -> None:
        results, took = got
        for k, v in took.items():
            spent[k] = spent.get(k, 0.0) + v
        for a, result in results.items():
            if checkpoint is not None and not here and a not in solved:
                checkpoint.save(a, result)
            solved[a] = result
        if progress is not None:
            progress(max(b for _, b in chunks[todo[j]]), n)

    run.map(solve_chunk, Pieces(len(todo), piece), (solver, template), on_result=finished)
    timer.last = time.perf_counter()  # the pieces' own clocks counted their time
    for a in range(0, n, cfg.window):
        b = min(n, a + cfg.window)
        x, st = solved[a]
        with torch.no_grad():
            canonical = template.pose(poses[a:b].to(template.vertices.dtype)).double()
            xt = torch.from_numpy(np.array(x, np.float64))  # a copy: Ray hands read-only
            deformed = deform_points(canonical, canonical[:, g.node_vertex], xt, g.neighbours,
                                     g.weights)
        node_params[a:b] = np.asarray(x, np.float32)
        vertices[a:b] = deformed.numpy().astype(np.float32)
        for k in FIGURES:
            figures[k][a:b] = st[k]
        timer.lap("deform")
    if progress is not None:
        progress(n, n)
    timings = dict(spent)
    timings["total"] = time.perf_counter() - t_start
    return SurfaceResult(vertices=vertices, faces=template.faces.cpu().numpy().astype(np.int64),
                         node_params=node_params, cost=figures["cost"],
                         cost_start=figures["cost_start"], arap=figures["arap"],
                         matches=figures["matches"].astype(np.int64),
                         status=figures["status"].astype(np.int8), graph=g, timings=timings)


def surface_chunks(n: int, window: int, chunk_frames: int = 0) -> list[list[tuple[int, int]]]:
    """The windows ``(first, stop)`` of ``n`` frames, grouped into chunks.

    Windows of ``window`` frames; a window belongs to the chunk of its first
    frame (``first // chunk_frames``); ``chunk_frames`` 0: one chunk.

    Example:
        >>> surface_chunks(25, 10, 20)
        [[(0, 10), (10, 20)], [(20, 25)]]
    """
    spans = [(a, min(n, a + window)) for a in range(0, n, window)]
    if chunk_frames <= 0:
        return [spans] if spans else []
    chunks: dict[int, list[tuple[int, int]]] = {}
    for a, b in spans:
        chunks.setdefault(a // chunk_frames, []).append((a, b))
    return list(chunks.values())


@dataclasses.dataclass
class SurfaceChunk:
    """A piece of :func:`refine_surface`: consecutive windows solved in order.

    Attributes:
        spans: The windows ``(first, stop)``, clip frames.
        poses: ``(F, 33)`` the poses of the chunk's frames.
        contours: The silhouette contours of each window.
        valid: ``(F,)`` bool, frames with a detection.
        saved: Windows already solved (checkpoints), by first frame.
        on_window: Called as ``on_window(first, result)`` after each window
            solved (in this process only; ``None`` on Ray).
    """

    spans: list[tuple[int, int]]
    poses: torch.Tensor
    contours: list[Any]
    valid: np.ndarray
    saved: dict[int, WindowResult]
    on_window: Callable[[int, WindowResult], None] | None = None

    def __getstate__(self) -> dict[str, Any]:
        return {**self.__dict__, "on_window": None}  # a callback stays in its process


def solve_chunk(chunk: SurfaceChunk, solver: _Window, template: Template
                ) -> tuple[dict[int, WindowResult], dict[str, float]]:
    """Solve a chunk's windows in order, each from the one before (the first from the identity).

    Returns:
        The windows' results by first frame, and the seconds spent per part.
    """
    spent: dict[str, float] = {}
    timer = LapClock(spent)
    a0 = chunk.spans[0][0]
    prev: torch.Tensor | None = None
    out: dict[int, WindowResult] = {}
    for k, (a, b) in enumerate(chunk.spans):
        got = chunk.saved.get(a)
        if got is None:
            with torch.no_grad():
                canonical = template.pose(
                    chunk.poses[a - a0:b - a0].to(template.vertices.dtype)).double()
            timer.lap("deform")
            got = solver.solve(canonical, chunk.contours[k], chunk.valid[a - a0:b - a0], prev,
                               timer)
            if chunk.on_window is not None:
                chunk.on_window(a, got)
        out[a] = got
        prev = torch.from_numpy(np.asarray(got[0], np.float64))[-1:].clone()
    return out, spent


class _Window:
    """The ICP rounds of one window of frames."""

    def __init__(self, template: Template, camera: Camera, graph: DeformationGraph,
                 cfg: SurfaceConfig, scfg: SolverConfig | None) -> None:
        self.camera, self.graph, self.cfg = camera, graph, cfg
        self.mesh = outline_mesh(template.vertices, template.faces)
        self.weights = Weights(cfg.w_arap, cfg.w_temporal, cfg.w_anchor, cfg.huber_px)
        self.px_per_m = (scfg or SolverConfig()).reference_px_per_m
        self.lm = lm_config(scfg, linear_solver="pcg", preconditioner="block_jacobi",
                            pcg_tol=cfg.pcg_tol, pcg_max_iterations=cfg.pcg_iterations,
                            max_iterations=cfg.max_iterations,
                            ftol=cfg.ftol)

    def solve(self, canonical: torch.Tensor, contours: Any, valid: np.ndarray,
              prev: torch.Tensor | None, timer: LapClock) -> WindowResult:
        """Node parameters ``(W, M, 6)`` of a window and its figures.

        ``prev`` (``(1, M, 6)``, the last solved frame's graph) starts the window and
        anchors its temporal term; ``None`` starts it from the identity.
        """
        g, cfg, cam = self.graph, self.cfg, self.camera
        w, m = canonical.shape[0], g.num_nodes
        nodes = canonical[:, g.node_vertex]
        start = prev if prev is not None else torch.zeros(1, m, NODE_DOF, dtype=torch.float64)
        x = start.expand(w, -1, -1).reshape(1, -1).clone()
        status = np.where(valid, STATUS_SURFACED, STATUS_NO_DETECTION)
        status = np.where((status == STATUS_SURFACED) & (contours.counts.numpy() == 0),
                          STATUS_NO_SILHOUETTE, status)
        cost_start = np.zeros(w)
        cost = np.zeros(w)
        counts = np.zeros(w, np.int64)
        round_status = status.copy()
        final: tuple[torch.Tensor, ...] | None = None
        broken = torch.zeros(w, dtype=torch.bool)
        index = ContourIndex(contours)  # the contours stay; every round queries one tree
        # E_con in reference pixels (torchcap.camera.scale), at the posed template's depth
        px_scale = reference_scale(cam, canonical[..., 2].mean(-1), self.px_per_m)
        timer.lap("match")
        for round_ in range(cfg.icp_iterations):
            with torch.no_grad():
                deformed = deform_points(canonical, nodes, x.reshape(w, m, NODE_DOF),
                                         g.neighbours, g.weights)
            timer.lap("deform")
            outline = model_outline(deformed, self.mesh, cam, scale=cfg.render_scale,
                                    max_vertices=cfg.max_outline or None, edge_px=cfg.edge_px)
            timer.lap("outline")
            matches = match_outline(outline, contours, normal_angle_deg=cfg.normal_angle_deg,
                                    max_distance_px=height_limit(outline, cfg.max_distance),
                                    method="kdtree", index=index)
            timer.lap("match")
            counts = matches.counts.numpy()
            s = status.copy()
            s = np.where((s == STATUS_SURFACED) & ~outline.covered.numpy(), STATUS_OUTSIDE, s)
            s = np.where((s == STATUS_SURFACED) & (counts < cfg.min_matches),
                         STATUS_FEW_MATCHES, s)
            round_status = s
            active = torch.from_numpy(s == STATUS_SURFACED)
            frame = torch.arange(w)[:, None].expand_as(outline.indices)
            con = ConData(outline.indices, canonical[frame, outline.indices], matches.targets,
                          matches.normals, matches.matched)
            if round_ == 0:
                cost_start = _mean_sq(cam, deformed, outline.indices, matches.targets,
                                      matches.normals, matches.matched & active[:, None])
            if not bool(active.any()):
                timer.lap("other")
                break
            problem, args = window_problem(cam, g.edges, g.neighbours, g.weights, nodes, con,
                                           prev, self.weights, active, px_scale)
            timer.lap("other")
            result = levenberg_marquardt(problem, x, args=args, config=self.lm)
            new = result.x.detach().reshape(w, m, NODE_DOF)
            bad_round = ~torch.isfinite(new).all(-1).all(-1)  # never carry NaN into a round
            broken |= bad_round
            x = torch.where(bad_round[:, None, None], x.reshape(w, m, NODE_DOF),
                            new).reshape(1, -1)
            timer.lap("solve")
            final = (matches.matched & active[:, None], outline.indices, matches.targets,
                     matches.normals)
        xs = x.reshape(w, m, NODE_DOF)
        with torch.no_grad():
            deformed = deform_points(canonical, nodes, xs, g.neighbours, g.weights)
            if final is not None:
                use, vidx, tgt, nrm = final
                cost = _mean_sq(cam, deformed, vidx, tgt, nrm, use)
            moved = (deformed - canonical).norm(dim=-1).amax(-1)
            arap = arap_energy(nodes, xs, g.edges)
        bad = ~torch.isfinite(xs).all(-1).all(-1) | ~torch.isfinite(moved) | \
            (moved > cfg.max_move_m) | ~torch.isfinite(arap) | (arap > MAX_ARAP) | broken
        out = xs.clone()
        status_out = round_status.copy()
        for f in range(w):  # frames kept: the previous frame's graph (or the last window's)
            before = start[0] if f == 0 else out[f - 1]
            if status_out[f] == STATUS_SURFACED and bool(bad[f]):
                out[f] = 0.0
                status_out[f] = STATUS_DIVERGED
            elif status_out[f] != STATUS_SURFACED:
                out[f] = before
        with torch.no_grad():
            arap = arap_energy(nodes, out, g.edges)
        kept = status_out != STATUS_SURFACED
        cost = np.where(kept, 0.0, cost)
        counts = np.where(kept, 0, counts)
        timer.lap("other")
        figures = {"status": status_out.astype(np.float64), "cost": np.asarray(cost, np.float64),
                   "cost_start": np.asarray(cost_start, np.float64),
                   "arap": arap.numpy().astype(np.float64),
                   "matches": counts.astype(np.float64)}
        if not math.isfinite(float(out.abs().max())):  # never hand NaN on
            raise AssertionError("surface parameters are not finite after the fallbacks")
        return out.numpy(), figures


__all__ = ["FIGURES", "MAX_ARAP", "STATUS_NAMES", "Checkpoint", "SurfaceChunk", "SurfaceResult",
           "WindowResult", "refine_surface", "solve_chunk", "surface_chunks", "template_graph"]
