"""Chunks of a clip: the pieces of the pose, surface and refine cores are independent, and
the detection's chunks join across their overlaps."""

from __future__ import annotations

import dataclasses
import types
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import pytest
import torch

from torchcap.camera.camera import Camera
from torchcap.config import PoseConfig, SurfaceConfig, load_config
from torchcap.detect.result import DetectionResult
from torchcap.errors import ConfigError, ShapeError
from torchcap.fit.chunks import (
    chunk_spans,
    concat_detections,
    slice_detections,
    subject_point,
    track_distance,
)
from torchcap.motion.procedural import procedural_motion
from torchcap.parallel import Executor
from torchcap.pose import estimate_motion
from torchcap.pose.estimate import window_chunks
from torchcap.render.rasterize import coverage_depth
from torchcap.rig import Template
from torchcap.rig.skeleton import Skeleton
from torchcap.silhouette.stage import ClipSegmenter
from torchcap.surface import refine_surface, template_graph
from torchcap.surface.surface import surface_chunks


class Reversed(Executor):
    """Runs the pieces last first: a result that depends on the order would change."""

    def __init__(self) -> None:
        super().__init__()
        self.sizes: list[int] = []

    def map(self, fn: Callable[..., Any], items: Sequence[Any], shared: Sequence[Any] = (), *,
            on_result: Callable[[int, Any], None] | None = None) -> list[Any]:
        self.sizes.append(len(items))
        out: list[Any] = [None] * len(items)
        for i in reversed(range(len(items))):
            out[i] = fn(items[i], *shared)
            if on_result is not None:
                on_result(i, out[i])
        return out


def test_chunk_spans_and_grouping() -> None:
    assert chunk_spans(0, 20) == [] and chunk_spans(7, 0) == [(0, 7)]
    assert chunk_spans(45, 20) == [(0, 20), (20, 40), (40, 45)]
    spans = [(0, 50), (40, 90), (80, 130), (120, 150)]
    assert window_chunks(spans, 0) == [spans]
    assert window_chunks(spans, 100) == [spans[:3], spans[3:]]
    assert window_chunks([], 50) == []
    assert surface_chunks(35, 10, 0) == [[(0, 10), (10, 20), (20, 30), (30, 35)]]
    assert surface_chunks(35, 10, 15) == [[(0, 10), (10, 20)], [(20, 30)], [(30, 35)]]


def test_chunk_settings_are_checked() -> None:
    assert load_config(overrides=["runtime.chunk_frames=40"]).runtime.chunk_frames == 40
    with pytest.raises(ConfigError, match="runtime.chunk_frames must be 0"):
        load_config(overrides=["runtime.chunk_frames=5"])
    with pytest.raises(ConfigError, match="runtime.chunk_overlap must be >= 1"):
        load_config(overrides=["runtime.chunk_overlap=0"])
    with pytest.raises(ConfigError, match="smaller than runtime.chunk_frames"):
        load_config(overrides=["runtime.chunk_frames=20", "runtime.chunk_overlap=20"])


CAM = Camera.from_fov(640, 480, 55.0)


@pytest.fixture(scope="module")
def walk() -> tuple[Skeleton, types.SimpleNamespace]:
    sk = Skeleton.default(dtype=torch.float64)
    n = 130
    params = procedural_motion(n, 30.0, "walk", dtype=torch.float64)
    params[:, 0] = torch.linspace(-0.4, 0.4, n)
    params[:, 2] = 4.0
    joints = sk(params).joints
    noise = torch.Generator().manual_seed(0)
    j2 = CAM.project(joints) + 2.0 * torch.randn(n, 16, 2, generator=noise, dtype=torch.float64)
    det = types.SimpleNamespace(joints2d=j2.numpy(), conf2d=np.full((n, 16), 0.9),
                                joints3d=(joints - joints[:, :1]).numpy(),
                                valid=np.ones(n, dtype=bool))
    return sk, det


def test_pose_chunks_are_independent_and_restart_the_warm_start(walk: tuple) -> None:
    sk, det = walk
    cfg = PoseConfig(max_iterations=15)
    whole = estimate_motion(det, sk, CAM, cfg)
    ours = Reversed()
    chunked = estimate_motion(det, sk, CAM, cfg, chunk_frames=60, executor=ours)
    assert ours.sizes == [2]  # windows from 0, 40 | 80 (starts // 60)
    again = estimate_motion(det, sk, CAM, cfg, chunk_frames=60)
    torch.testing.assert_close(chunked.params, again.params, rtol=0, atol=1e-12)
    # the chunk at frame 80 starts from the initialisation: it differs, a little
    diff = (chunked.params - whole.params).abs().amax(-1)
    assert float(diff[:40].max()) < 1e-12  # the first window is solved alike
    assert 0 < float(diff.max()) < 0.2
    whole_again = estimate_motion(det, sk, CAM, cfg, executor=Reversed())
    torch.testing.assert_close(whole_again.params, whole.params, rtol=0, atol=1e-12)


N_SURF = 6
CAM_S = Camera(300.0, 300.0, 160.0, 120.0, 320, 240)
CFG_S = SurfaceConfig(num_nodes=120, window=2, render_scale=1.0, max_outline=0, min_matches=10,
                      icp_iterations=2, max_iterations=3, w_arap=1000.0, w_anchor=100.0,
                      max_distance=0.04)


def test_surface_chunks_are_independent_and_checkpoint_each_window() -> None:
    from torchcap.geometry.mesh import vertex_normals

    t = Template.default()
    p = torch.zeros(N_SURF, 33, dtype=torch.float64)
    p[:, 2] = 3.0
    p[:, 4] = torch.linspace(-0.2, 0.2, N_SURF)
    with torch.no_grad():
        posed = t.pose(p.float())
        masks, _ = coverage_depth(posed + 0.015 * vertex_normals(posed, t.faces), t.faces, CAM_S)
    masks = masks.numpy()
    graph = template_graph(t, CFG_S)

    class Keep:
        def __init__(self) -> None:
            self.saved: dict[int, Any] = {}

        def load(self, first: int, frames: int) -> Any:
            return self.saved.get(first)

        def save(self, first: int, result: Any) -> None:
            self.saved[first] = result

    ref = refine_surface(masks, t, CAM_S, p, CFG_S, graph=graph, chunk_frames=4)
    ours = Reversed()
    keep = Keep()
    got = refine_surface(masks, t, CAM_S, p, CFG_S, graph=graph, chunk_frames=4, executor=ours,
                         checkpoint=keep)
    assert ours.sizes == [2] and sorted(keep.saved) == [0, 2, 4]
    np.testing.assert_allclose(got.vertices, ref.vertices, rtol=0, atol=1e-6)
    # resumed from the checkpoints: nothing is solved again, and the answer is the same
    again = refine_surface(masks, t, CAM_S, p, CFG_S, graph=graph, chunk_frames=4,
                           executor=ours, checkpoint=keep)
    assert ours.sizes[-1] == 0
    np.testing.assert_allclose(again.vertices, ref.vertices, rtol=0, atol=1e-6)
    # the chunk at frame 4 starts from the identity graph, not from frame 3's
    whole = refine_surface(masks, t, CAM_S, p, CFG_S, graph=graph)
    np.testing.assert_allclose(whole.vertices[:4], ref.vertices[:4], rtol=0, atol=1e-6)


def test_refine_groups_are_independent() -> None:
    from torchcap.config import Config, RefineConfig
    from torchcap.refine import refine_pose
    from torchcap.render.model import ModelRenderer

    t = Template.default()
    cam = Camera.from_fov(200, 150, 55.0)
    n = 12
    truth = torch.zeros(n, 33, dtype=torch.float64)
    truth[:, 0] = 0.02 * torch.arange(n) - 0.1
    truth[:, 2] = 4.0
    truth[:, 4] = 0.3
    r = ModelRenderer(t, cam, truth, normals=False)
    masks = np.stack([r.view(i).mask() for i in range(n)])
    batch = truth.clone()
    batch[:, 0] += 0.04
    cfg = Config(pose=PoseConfig(window=6, overlap=2),
                 refine=RefineConfig(icp_iterations=1, max_iterations=3))
    ours = Reversed()
    a = refine_pose(masks, t, cam, batch, cfg, executor=ours)
    b = refine_pose(masks, t, cam, batch, cfg)
    assert ours.sizes[0] >= 2  # windows of 6 and the last, shorter one
    torch.testing.assert_close(a.params, b.params, rtol=0, atol=1e-12)


def _det(n: int, x0: float, valid: np.ndarray | None = None) -> DetectionResult:
    j = np.zeros((n, 16, 2))
    j[..., 0] = x0 + np.arange(16)[None] * 2.0
    j[..., 1] = np.linspace(100, 300, 16)[None]  # 200 px tall
    return DetectionResult(
        joints2d=j, conf2d=np.full((n, 16), 0.9), joints3d=np.zeros((n, 16, 3)),
        joint_names=np.asarray([f"j{k}" for k in range(16)]),
        keypoints2d=np.zeros((n, 33, 3)), world33=np.zeros((n, 33, 3)),
        pose_score=np.ones(n), valid=np.ones(n, bool) if valid is None else valid, fps=30.0,
        width=640, height=480, reason=np.asarray(["tracked"] * n), subject_rule="auto")


def test_detections_slice_and_join() -> None:
    a, b = _det(5, 100.0), _det(3, 400.0)
    joined = concat_detections([slice_detections(a, 1, 4), b])
    assert joined.num_frames == 6 and joined.subject_rule == "auto"
    assert joined.joints2d[2, 0, 0] == 100.0 and joined.joints2d[3, 0, 0] == 400.0
    assert joined.reason.shape == (6,) and joined.segmentation is None


def test_track_distance_tells_the_same_person_from_another() -> None:
    a = _det(4, 100.0)
    assert track_distance(a, _det(4, 104.0)) == pytest.approx(4.0 / 200.0)
    assert track_distance(a, _det(4, 300.0)) == pytest.approx(1.0)  # 200 px away
    none = _det(4, 100.0, valid=np.zeros(4, bool))
    assert track_distance(a, none) is None
    assert subject_point(a, 0) == pytest.approx((115.0, 200.0))
    assert subject_point(none, 0) is None


def test_a_primed_segmenter_sees_the_frame_before() -> None:
    seg = ClipSegmenter()
    with pytest.raises(ShapeError, match="uint8"):
        seg.prime(np.zeros((4, 4), np.uint8))
    seg.prime(np.zeros((8, 8, 3), np.uint8))
    m = np.zeros((8, 8), bool)
    seg.add(np.zeros((8, 8, 3), np.uint8), m, None)
    with pytest.raises(ShapeError, match="before the first frame"):
        seg.prime(np.zeros((8, 8, 3), np.uint8))


def test_a_chunk_reads_the_frames_it_names(tmp_path: Any) -> None:
    import cv2

    from torchcap.fit.chunks import open_range
    from torchcap.media.sources import VideoFrames

    path = tmp_path / "count.mp4"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, (64, 48))
    for k in range(30):
        w.write(np.full((48, 64, 3), 8 * k, np.uint8))
    w.release()
    every = list(VideoFrames(path))
    part = list(open_range(("video", str(path)), 12, 20))
    assert len(part) == 8
    for k, frame in enumerate(part):
        np.testing.assert_array_equal(frame, every[12 + k])
    img = tmp_path / "imgs"
    img.mkdir()
    for k in range(5):
        cv2.imwrite(str(img / f"{k:03d}.png"), np.full((6, 6, 3), 40 * k, np.uint8))
    got = list(open_range(("images", str(img)), 2, 4))
    assert [int(f[0, 0, 0]) for f in got] == [80, 120]


def test_dataclass_pieces_pickle_without_their_callbacks() -> None:
    import pickle

    from torchcap.surface.surface import SurfaceChunk

    chunk = SurfaceChunk(spans=[(0, 2)], poses=torch.zeros(2, 33), contours=[],
                         valid=np.ones(2, bool), saved={}, on_window=lambda a, r: None)
    back = pickle.loads(pickle.dumps(chunk))
    assert back.on_window is None and back.spans == [(0, 2)]
    assert dataclasses.is_dataclass(back)


def _tiny_video(path: Any) -> Any:
    import cv2

    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, (64, 48))
    for k in range(4):
        w.write(np.full((48, 64, 3), 30 * k, np.uint8))
    w.release()
    return path


def test_fit_with_an_unreachable_ray_address_is_a_one_line_error(
        tmp_path: Any, capsys: pytest.CaptureFixture[str]) -> None:
    import time
    from importlib.util import find_spec

    from helpers import skip_unless

    from torchcap.cli.main import main

    skip_unless(find_spec("ray") is not None, "ray is not installed (pip install 'torchcap[dev]')")
    video = _tiny_video(tmp_path / "v.mp4")
    t0 = time.monotonic()
    assert main(["fit", "--video", str(video), "--out", str(tmp_path / "o"), "--quiet",
                 "--ray-address", "127.0.0.1:9"]) == 2
    assert time.monotonic() - t0 < 30
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("torchcap: error: cannot reach a Ray cluster at 127.0.0.1:9")
    assert "ray start --head" in err[-1]


def test_fit_ray_address_without_ray_names_the_extra(tmp_path: Any,
                                                      monkeypatch: pytest.MonkeyPatch,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    import builtins

    from torchcap.cli.main import main

    real = builtins.__import__

    def no_ray(name: str, *args: Any, **kwargs: Any) -> Any:
        if name == "ray" or name.startswith("ray."):
            raise ImportError("No module named 'ray'")
        return real(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_ray)
    video = _tiny_video(tmp_path / "v.mp4")
    assert main(["fit", "--video", str(video), "--out", str(tmp_path / "o"), "--quiet",
                 "--ray-address", "local"]) == 2
    err = capsys.readouterr().err
    assert "--ray-address needs Ray, which is not installed: pip install 'torchcap[cluster]'" in err
    assert not (tmp_path / "o").exists()  # refused before anything was written


def test_a_chunk_that_follows_someone_else_is_run_again_from_the_subject(
        monkeypatch: pytest.MonkeyPatch, tmp_path: Any) -> None:
    """Chunk 2 starts on another person (x 400 instead of 100): it is run again from the point
    where chunk 1's subject stands, and the joined track follows one person."""
    import torchcap.fit.chunks as chunks
    from torchcap.config import Config, RuntimeConfig
    from torchcap.fit.outdir import OutputDir

    calls: list[tuple[int, Any]] = []

    def fake(chunk: Any) -> DetectionResult:
        calls.append((chunk.start, chunk.person))
        x0 = 400.0 if chunk.start > 0 and chunk.person is None else 100.0
        return _det(chunk.stop - chunk.start, x0)

    monkeypatch.setattr(chunks, "detect_chunk", fake)
    said: list[str] = []
    state = types.SimpleNamespace(
        reader=types.SimpleNamespace(count=50, origin=("video", "clip.mp4")),
        chunk_frames=20, config=Config(runtime=RuntimeConfig(chunk_frames=20, chunk_overlap=5)),
        detector=None, models_dir=None, executor=Executor(), say=said.append,
        out=OutputDir.open(tmp_path / "out"))
    got = chunks.detect_chunked(state, False, None, key="k")
    assert [c[0] for c in calls] == [0, 15, 35, 15, 35]  # chunks 2 and 3 again, in order
    assert calls[3][1] == pytest.approx((115.0, 200.0))  # from chunk 1's subject
    assert got.num_frames == 50 and (got.joints2d[:, 0, 0] == 100.0).all()
    assert "2 chunk(s) followed someone else and were run again" in said[-1]
    # the joined chunks were checkpointed: a rerun detects nothing
    calls.clear()
    again = chunks.detect_chunked(state, False, None, key="k")
    assert calls == [] and (again.joints2d == got.joints2d).all()
    assert any("resumed 3 chunk(s) (50 frames)" in m for m in said)
