"""``torchcap batch`` end to end with the real detector: here, on a local Ray, and a worker killed.

Three clips: two short ``torchcap synth`` clips and a third "clip" that is a broken file (as
if the third synthetic clip had been replaced by garbage). The batch fits the two, records the
third as failed and exits 1; the Ray run gives the same ``motion.npz`` as the local one, and a
Ray task whose worker process is killed with SIGKILL mid-fit is run again by Ray with the same
result.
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
from helpers import require_default_models

from torchcap.cli.main import main

pytestmark = [pytest.mark.slow, pytest.mark.e2e]


@pytest.fixture(scope="module")
def clips(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    require_default_models()
    folder = tmp_path_factory.mktemp("batch_clips")
    out = []
    for k, name in enumerate(("walk", "turn")):
        synth = folder / f"synth_{name}"
        assert main(["synth", "--out", str(synth), "--frames", "12", "--size", "320x240",
                     "--cloth", "none", "--seed", str(k), "--yaw", str(30 * k), "--quiet"]) == 0
        clip = folder / f"{name}.mp4"
        (synth / "video.mp4").rename(clip)
        out.append(clip)
    broken = folder / "broken.mp4"
    broken.write_bytes(b"\x00\x00\x00\x18ftypmp42 this is not a video any more")
    out.append(broken)
    return out


@pytest.fixture(scope="module")
def local_root(clips: list[Path], tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("batch_local") / "root"
    os.environ.pop("RAY_ADDRESS", None)
    assert main(["batch", *map(str, clips), "--out", str(root), "--quiet", "--threads", "1"]) == 1
    return root


def _batch(root: Path) -> dict[str, Any]:
    return json.loads((root / "batch.json").read_text(encoding="utf-8"))


def _same_motion(a: Path, b: Path) -> None:
    x, y = np.load(a / "motion.npz"), np.load(b / "motion.npz")
    assert sorted(x.files) == sorted(y.files)
    for key in x.files:
        if x[key].dtype.kind == "f":
            np.testing.assert_allclose(x[key], y[key], rtol=0, atol=1e-6, err_msg=key)
        else:
            np.testing.assert_array_equal(x[key], y[key], err_msg=key)


def test_local_batch(clips: list[Path], local_root: Path,
                     capsys: pytest.CaptureFixture[str]) -> None:
    data = _batch(local_root)
    assert data["backend"] == "local" and data["finished"] is True
    assert data["counts"] == {"ok": 2, "failed": 1, "pending": 0}
    rows = {c["name"]: c for c in data["clips"]}
    assert list(rows) == ["walk", "turn", "broken"]
    for name in ("walk", "turn"):
        r = rows[name]
        assert r["status"] == "ok" and r["error"] == "" and r["frames"] == 12
        assert {"detect", "pose", "total"} <= set(r["timings"])
        assert isinstance(r["flagged_frames"], int) and r["wall_s"] > 0
        assert (local_root / name / "report.html").is_file()
        assert (local_root / name / "motion.npz").is_file()
    assert rows["broken"]["status"] == "failed"
    assert "broken.mp4" in rows["broken"]["error"] and "\n" not in rows["broken"]["error"]
    page = (local_root / "batch.html").read_text(encoding="utf-8")
    for name in ("walk", "turn"):
        assert f'href="{name}/report.html"' in page
    assert "broken" in page and "failed" in page
    # the same command again: the two fits are found done, the broken clip fails again
    capsys.readouterr()
    t0 = time.perf_counter()
    assert main(["batch", *map(str, clips), "--out", str(local_root), "--quiet", "--threads",
                 "1"]) == 1
    assert time.perf_counter() - t0 < 15
    err = capsys.readouterr().err
    assert "walk: already fitted with these options" in err
    assert "turn: already fitted with these options" in err
    assert [c["reused"] for c in _batch(local_root)["clips"]] == [True, True, False]


def test_ray_batch_matches_local(clips: list[Path], local_root: Path, ray_session: Any,
                                 tmp_path: Path) -> None:
    root = tmp_path / "root"
    assert main(["batch", *map(str, clips), "--out", str(root), "--quiet", "--ray-address",
                 "local"]) == 1
    data = _batch(root)
    assert data["backend"] == "ray" and data["ray_address"] == "local"
    assert [c["status"] for c in data["clips"]] == ["ok", "ok", "failed"]
    assert all(c["pid"] != os.getpid() for c in data["clips"])  # fitted in Ray's workers
    for name in ("walk", "turn"):
        _same_motion(local_root / name, root / name)
    assert data["clips"][2]["error"] == _batch(local_root)["clips"][2]["error"]


def test_a_killed_worker_is_retried(clips: list[Path], local_root: Path, ray_session: Any,
                                    tmp_path: Path) -> None:
    from torchcap.batch import plan_clips, run_batch

    root = tmp_path / "root"
    task_file = root / ".batch" / "walk.task.json"
    started = root / "walk" / ".torchcap.json"  # the fit's first write (the detections)
    killed: list[int] = []

    def kill_the_first_worker() -> None:
        deadline = time.monotonic() + 120
        while not (task_file.is_file() and started.is_file()) and time.monotonic() < deadline:
            time.sleep(0.02)
        if not started.is_file():
            return
        pid = int(json.loads(task_file.read_text(encoding="utf-8"))["pid"])
        os.kill(pid, signal.SIGKILL)  # inside the fit, before fit.json
        killed.append(pid)

    killer = threading.Thread(target=kill_the_first_worker, daemon=True)
    killer.start()
    result = run_batch(plan_clips([clips[0]]), root, {"stages": "pose"}, ray_address="local",
                       quiet=True, retries=2, log=lambda _line: None)
    killer.join(timeout=10)
    assert len(killed) == 1
    (rec,) = result.results
    assert rec.status == "ok", rec.error
    assert rec.pid is not None and rec.pid != killed[0]  # another worker finished it
    done = json.loads((root / ".batch" / "walk.done.json").read_text(encoding="utf-8"))
    assert done["result"]["pid"] == rec.pid
    _same_motion(local_root / "walk", root / "walk")
