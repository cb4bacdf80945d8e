"""``refine_surface``: the deformed template meets the silhouettes; every fallback; bad input."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from torchcap.camera.camera import Camera
from torchcap.config import SurfaceConfig
from torchcap.errors import ShapeError
from torchcap.eval.metrics import silhouette_iou
from torchcap.geometry.mesh import vertex_normals
from torchcap.render.rasterize import coverage_depth
from torchcap.rig import Template
from torchcap.surface import STATUS_NAMES, refine_surface, template_graph

N = 4
CAM = Camera(300.0, 300.0, 160.0, 120.0, 320, 240)
CFG = SurfaceConfig(num_nodes=150, window=2, render_scale=1.0, max_outline=0, min_matches=10,
                    icp_iterations=3, max_iterations=5, w_arap=1000.0, w_anchor=100.0,
                    max_distance=0.04)


@pytest.fixture(scope="module")
def scene():
    t = Template.default()
    p = torch.zeros(N, 33, dtype=torch.float64)
    p[:, 2] = 3.0
    p[:, 4] = torch.linspace(-0.2, 0.2, N)  # turning about y
    with torch.no_grad():
        posed = t.pose(p.float())
        wider = posed + 0.015 * vertex_normals(posed, t.faces)  # cloth 1.5 cm out all round
        masks, _ = coverage_depth(wider, t.faces, CAM)
    graph = template_graph(t, CFG)
    return t, p, posed, masks.numpy(), graph


def _iou(template: Template, vertices: np.ndarray, masks: np.ndarray) -> float:
    m, _ = coverage_depth(torch.from_numpy(vertices), template.faces, CAM)
    return float(silhouette_iou(m.numpy(), masks).mean())


def test_the_surface_grows_onto_a_wider_silhouette(scene) -> None:
    t, p, posed, masks, graph = scene
    res = refine_surface(masks, t, CAM, p, CFG, graph=graph)
    assert list(res.status) == [0] * N and STATUS_NAMES[0] == "surfaced"
    assert res.vertices.shape == (N, t.num_vertices, 3) and res.vertices.dtype == np.float32
    assert res.node_params.shape == (N, graph.num_nodes, 6)
    assert np.isfinite(res.vertices).all() and np.isfinite(res.node_params).all()
    before = _iou(t, posed.numpy(), masks)
    after = _iou(t, res.vertices, masks)
    assert after > before + 0.05, (before, after)
    # each round matches a new outline, so a frame's last cost can sit a little above its
    # first (a warm-started frame of the second window starts near the answer)
    assert (res.cost < 1.1 * res.cost_start).all() and res.cost.mean() < res.cost_start.mean()
    assert (res.cost[:2] < 0.5 * res.cost_start[:2]).all() and (res.matches > 10).all()
    assert (res.arap >= 0).all()
    # the surface moved outwards: the mean displacement along the normals is positive
    normals = vertex_normals(posed, t.faces).numpy()
    out = ((res.vertices - posed.numpy()) * normals).sum(-1).mean()
    assert out > 0.003
    for key in ("contours", "outline", "match", "solve", "total"):
        assert res.timings[key] >= 0


def test_frames_without_silhouette_or_detection_keep_the_previous_graph(scene) -> None:
    t, p, _, masks, graph = scene
    holes = masks.copy()
    holes[2] = False
    valid = np.array([True, True, True, False])
    res = refine_surface(holes, t, CAM, p, CFG, graph=graph, valid=valid)
    names = [STATUS_NAMES[s] for s in res.status]
    assert names == ["surfaced", "surfaced", "no_silhouette", "no_detection"]
    np.testing.assert_array_equal(res.node_params[2], res.node_params[1])
    np.testing.assert_array_equal(res.node_params[3], res.node_params[2])
    assert res.matches[2] == 0 and res.cost[2] == 0


def test_a_surface_moving_too_far_falls_back_to_the_template(scene) -> None:
    t, p, posed, masks, graph = scene
    cfg = dataclasses.replace(CFG, max_move_m=1e-4)
    res = refine_surface(masks, t, CAM, p, cfg, graph=graph)
    assert all(STATUS_NAMES[s] == "diverged" for s in res.status)
    assert not res.node_params.any()
    np.testing.assert_allclose(res.vertices, posed.numpy(), atol=1e-5)


def test_exploding_arap_or_a_nan_solve_falls_back(scene, monkeypatch) -> None:
    import torchcap.surface.surface as module

    t, p, posed, masks, graph = scene
    monkeypatch.setattr(module, "MAX_ARAP", 0.0)  # any bend counts as exploding
    res = refine_surface(masks, t, CAM, p, CFG, graph=graph)
    assert all(STATUS_NAMES[s] == "diverged" for s in res.status)
    monkeypatch.undo()
    real = module.levenberg_marquardt

    def nan_solve(*args, **kwargs):
        out = real(*args, **kwargs)
        return dataclasses.replace(out, x=torch.full_like(out.x, float("nan")))

    monkeypatch.setattr(module, "levenberg_marquardt", nan_solve)
    res = refine_surface(masks, t, CAM, p, CFG, graph=graph)
    assert all(STATUS_NAMES[s] == "diverged" for s in res.status)
    assert np.isfinite(res.vertices).all() and np.isfinite(res.node_params).all()
    assert np.isfinite(res.arap).all() and np.isfinite(res.cost).all()
    np.testing.assert_allclose(res.vertices, posed.numpy(), atol=1e-5)


def test_a_template_outside_the_image_is_kept(scene) -> None:
    t, p, _, masks, graph = scene
    away = p.clone()
    away[:, 0] = 40.0  # far to the right of the view
    res = refine_surface(masks, t, CAM, away, CFG, graph=graph)
    assert all(STATUS_NAMES[s] in ("outside", "few_matches") for s in res.status)
    assert not res.node_params.any() and np.isfinite(res.vertices).all()


class _Parts:
    def __init__(self) -> None:
        self.saved: dict[int, object] = {}
        self.loaded = 0

    def load(self, first: int, frames: int):
        if first in self.saved:
            self.loaded += frames
            return self.saved[first]
        return None

    def save(self, first: int, result) -> None:
        self.saved[first] = result


def test_checkpointed_windows_resume_with_the_same_result(scene) -> None:
    t, p, _, masks, graph = scene
    parts = _Parts()
    first = refine_surface(masks, t, CAM, p, CFG, graph=graph, checkpoint=parts)
    assert sorted(parts.saved) == [0, 2]
    del parts.saved[2]  # the run stopped after the first window
    again = refine_surface(masks, t, CAM, p, CFG, graph=graph, checkpoint=parts)
    assert parts.loaded == 2
    np.testing.assert_allclose(again.node_params, first.node_params, atol=1e-6)
    np.testing.assert_array_equal(again.status, first.status)


def test_bad_input(scene) -> None:
    t, p, _, masks, graph = scene
    with pytest.raises(ShapeError, match="params must have shape"):
        refine_surface(masks, t, CAM, p[:, :30], CFG, graph=graph)
    bad = p.clone()
    bad[1, 3] = float("nan")
    with pytest.raises(ShapeError, match="frame 1 is not finite"):
        refine_surface(masks, t, CAM, bad, CFG, graph=graph)
    with pytest.raises(ShapeError, match="frames_masks has 3 frames"):
        refine_surface(masks[:3], t, CAM, p, CFG, graph=graph)
    with pytest.raises(ShapeError, match="silhouettes are"):
        refine_surface(masks[:, :100], t, CAM, p, CFG, graph=graph)
    with pytest.raises(ShapeError, match="valid must have shape"):
        refine_surface(masks, t, CAM, p, CFG, graph=graph, valid=np.ones(3, bool))
    from torchcap.deform import DeformationGraph

    other = DeformationGraph.from_mesh(t.vertices[:500].double(),
                                       t.faces[(t.faces < 500).all(1)], num_nodes=20)
    with pytest.raises(ShapeError, match="graph was built for 500 vertices"):
        refine_surface(masks, t, CAM, p, CFG, graph=other)


def test_the_surface_does_not_depend_on_the_video_resolution(scene) -> None:
    """The 1.5 cm wider silhouette of 2 frames seen at 300 and at 600 px per metre, under a
    stiff graph: in reference pixels the surface grows as far at both; in the video's pixels
    the finer view pulls it much further (its E_con four times as strong)."""
    from torchcap.config import Config, SolverConfig

    t, p, _, _, _ = scene
    cfg = dataclasses.replace(CFG, render_scale=0.35, w_arap=3.0e4, w_anchor=3.0e3)
    graph = template_graph(t, cfg)
    p = p[:2]
    with torch.no_grad():
        posed = t.pose(p.float())
        normals = vertex_normals(posed, t.faces)
    grown = {}
    ours = SolverConfig().reference_px_per_m
    for ref, f in ((ours, 900.0), (ours, 1800.0), (0.0, 1800.0)):
        w, h = int(f * 320 / 300), int(f * 240 / 300)
        cam = Camera(f, f, (w - 1) / 2, (h - 1) / 2, w, h)
        masks, _ = coverage_depth(posed + 0.015 * normals, t.faces, cam)
        res = refine_surface(masks.numpy(), t, cam, p, dataclasses.replace(
            Config(), surface=cfg, solver=SolverConfig(reference_px_per_m=ref)), graph=graph)
        assert list(res.status) == [0, 0]
        grown[ref > 0, f] = float(((res.vertices - posed.numpy()) * normals.numpy()).sum(-1).mean())
    assert grown[True, 900.0] > 0.0005  # it does grow
    assert abs(grown[True, 1800.0] - grown[True, 900.0]) < 0.15 * grown[True, 900.0]
    assert grown[False, 1800.0] > 1.4 * grown[True, 1800.0]
