"""One clip in chunks, end to end with the real detector: here, on a local Ray, a worker killed,
and a driver stopped and run again.

A 48-frame ``torchcap synth`` clip is fitted with every stage in chunks of 24 frames
(``runtime.chunk_frames``): the detection in two chunks joined over their overlap, the
pose windows, the silhouettes, the refinement and the surface as pieces. Fitted again
with ``--ray-address local`` (a Ray of 2 CPUs started by the test), ``motion.npz`` and
``surface.npz`` equal the local ones within 1e-6. A Ray worker killed with SIGKILL in the
middle of a piece is replaced and the piece run again, with the same answer; a run stopped
after its first silhouette chunk resumes from that chunk's checkpoint.
"""

from __future__ import annotations

import json
import os
import signal
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from helpers import require_default_models, skip_unless

from torchcap.cli.main import main

pytestmark = [pytest.mark.slow, pytest.mark.e2e]

FRAMES, CHUNK = 48, 24


@pytest.fixture(scope="module")
def clip(tmp_path_factory: pytest.TempPathFactory) -> Path:
    require_default_models()
    folder = tmp_path_factory.mktemp("ray_fit") / "clip"
    assert main(["synth", "--out", str(folder), "--frames", str(FRAMES), "--size", "320x240",
                 "--cloth", "loose", "--quiet"]) == 0
    return folder


def _fit_args(clip: Path, out: Path, stages: str = "surface") -> list[str]:
    return ["fit", "--video", str(clip / "video.mp4"), "--template", str(clip / "template.npz"),
            "--intrinsics", str(clip / "camera.json"), "--stages", stages, "--out", str(out),
            "--threads", "1", "--set", f"runtime.chunk_frames={CHUNK}", "--quiet"]


@pytest.fixture(scope="module")
def local(clip: Path) -> Path:
    out = clip.parent / "local"
    assert main(_fit_args(clip, out)) == 0
    return out


def _messages(out: Path) -> list[str]:
    return list(json.loads((out / "fit.json").read_text(encoding="utf-8"))["messages"])


def _same(a: Path, b: Path, name: str, keys: dict[str, str] | None = None) -> None:
    x, y = np.load(a / name), np.load(b / name)
    pairs = keys or {k: k for k in x.files}
    if keys is None:
        assert sorted(x.files) == sorted(y.files)
    for kx, ky in pairs.items():
        if x[kx].dtype.kind == "f":
            np.testing.assert_allclose(x[kx], y[ky], rtol=0, atol=1e-6, err_msg=kx)
        else:
            np.testing.assert_array_equal(x[kx], y[ky], err_msg=kx)


def test_a_chunked_fit_runs_every_stage_in_pieces(local: Path) -> None:
    said = _messages(local)
    assert "fit: chunks of 24 frames (runtime.chunk_frames), their pieces in this process" in said
    assert any(m.startswith("detect: 2 chunk(s) of 24 frames (in this process), joined over "
                            "10-frame overlaps") for m in said)
    assert "silhouette: 48 frames segmented in chunks of 24 (in this process)" in said
    assert "resegment: 48 frames segmented in chunks of 24 (in this process)" in said
    motion = np.load(local / "motion.npz")
    assert motion["params"].shape == (FRAMES, 33) and motion["valid"].all()
    surface = np.load(local / "surface.npz")
    assert surface["vertices"].shape[0] == FRAMES and np.isfinite(surface["vertices"]).all()
    assert (local / "silhouettes.mp4").is_file() and (local / "overlay.mp4").is_file()
    assert not any(p.name.endswith(".parts") for p in local.iterdir())  # checkpoints dropped


def test_the_fit_on_ray_equals_the_local_one(clip: Path, local: Path, ray_session: Any,
                                             tmp_path: Path) -> None:
    out = tmp_path / "ray"
    assert main([*_fit_args(clip, out), "--ray-address", "local"]) == 0
    said = _messages(out)
    assert any("their pieces on Ray (local): 2 CPUs, 1 per task" in m for m in said)
    _same(local, out, "motion.npz")
    _same(local, out, "surface.npz")
    _same(local, out, "silhouettes.npz")
    _same(local, out, "detections.npz")


def _piece_workers() -> list[int]:
    """PIDs of Ray workers running a piece now (their process title names the task)."""
    pids = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            title = (entry / "cmdline").read_bytes().split(b"\0")[0]
        except OSError:
            continue
        if title.startswith(b"ray::run_piece"):
            pids.append(int(entry.name))
    return pids


def test_a_killed_worker_is_replaced_with_the_same_answer(clip: Path, local: Path,
                                                          ray_session: Any,
                                                          tmp_path: Path) -> None:
    skip_unless(Path("/proc/self/cmdline").is_file(), "needs /proc to find Ray's workers")
    killed: list[int] = []
    stop = threading.Event()

    def kill_the_first_piece() -> None:
        deadline = time.monotonic() + 120
        while not stop.is_set() and time.monotonic() < deadline:
            pids = _piece_workers()
            if pids:
                time.sleep(0.5)  # inside the piece (the detector loaded and running)
                os.kill(pids[0], signal.SIGKILL)
                killed.append(pids[0])
                return
            time.sleep(0.05)

    out = tmp_path / "killed"
    killer = threading.Thread(target=kill_the_first_piece, daemon=True)
    killer.start()
    try:
        assert main([*_fit_args(clip, out, "pose"), "--ray-address", "local"]) == 0
    finally:
        stop.set()
        killer.join(timeout=10)
    assert len(killed) == 1
    # the batch pose of the local fit (kept beside the refined one) is this fit's pose
    _same(local, out, "motion.npz", {"params_batch": "params", "joints3d_batch": "joints3d"})
    # (the local fit's detections hold person-probability maps too, for its silhouettes)
    _same(local, out, "detections.npz", {k: k for k in ("joints2d", "conf2d", "joints3d",
                                                         "valid", "reason")})


def _stop_at_the_second(real: Any, calls: list[int]) -> Any:
    def piece(chunk: Any, *shared: Any) -> Any:
        calls.append(chunk.start)
        if len(calls) == 2:
            raise KeyboardInterrupt  # the driver stopped, as by Ctrl-C
        return real(chunk, *shared)

    return piece


def test_a_stopped_run_resumes_from_its_chunks(clip: Path, local: Path, tmp_path: Path,
                                               monkeypatch: pytest.MonkeyPatch,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    import torchcap.fit.chunks as chunks

    out = tmp_path / "stopped"
    args = _fit_args(clip, out, "silhouette")
    args.remove("--quiet")
    real_detect, real_segment = chunks.detect_chunk, chunks.segment_chunk
    calls: list[int] = []
    monkeypatch.setattr(chunks, "detect_chunk", _stop_at_the_second(real_detect, calls))
    assert main(args) == 130  # "torchcap: interrupted", in the second detection chunk
    assert calls == [0, CHUNK - 10]  # the second starts 10 frames (the overlap) early
    assert len(list((out / "detections.parts").glob("*.npz"))) == 1
    monkeypatch.setattr(chunks, "detect_chunk", real_detect)
    calls.clear()
    monkeypatch.setattr(chunks, "segment_chunk", _stop_at_the_second(real_segment, calls))
    capsys.readouterr()
    assert main(args) == 130  # now in the second silhouette chunk
    assert calls == [0, CHUNK]
    err = capsys.readouterr().err
    assert f"detect: resumed 1 chunk(s) ({CHUNK} frames) checkpointed in" in err
    assert (out / "silhouettes.parts").is_dir() and not (out / "silhouettes.npz").exists()
    monkeypatch.setattr(chunks, "segment_chunk", real_segment)
    assert main(args) == 0
    err = capsys.readouterr().err
    assert f"silhouette: resuming after {CHUNK} frames checkpointed" in err
    assert "detect: reusing the cached detections" in err
    assert not (out / "detections.parts").exists() and not (out / "silhouettes.parts").exists()
    # the same as the full local fit: its detections and its batch pose's silhouettes
    _same(local, out, "detections.npz", {k: k for k in ("joints2d", "conf2d", "joints3d",
                                                         "valid", "reason")})
    x, y = np.load(local / "silhouettes_batch.npz"), np.load(out / "silhouettes.npz")
    for key in x.files:
        np.testing.assert_array_equal(x[key], y[key], err_msg=key)
