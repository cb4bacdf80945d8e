"""torchcap beside a busy process: the rows of ``bench_detect.py`` and ``bench_fit.py``.

Each measurement runs in a fresh Python process (OpenMP reads its wait policy once, when
torch loads), alone on the machine or beside a competing process that spins on one core
(``python -c "while True: pass"``), in one of these modes:

* ``before``: the behaviour before ``--threads`` and the passive wait: torch loaded before
  torchcap (so OpenMP keeps its own default policy: GNU OpenMP spins a while between
  parallel regions), onnxruntime's landmark session spinning, threads at the defaults
  (torch: its own; onnxruntime: every core);
* ``after``: torchcap's defaults now (``OMP_WAIT_POLICY=PASSIVE`` set by ``import torchcap``,
  onnxruntime threads not spinning, ``runtime.threads`` 0: the cores, at most 4);
* ``after, --threads 1``: the same on one thread.

Tasks: ``detect`` (tracked BlazePose detection of the first frames of
``video/jumping_jacks.mp4``, ms per frame) and ``fit`` (``torchcap fit --stages pose`` of
the first frames of DAVIS ``dance-twirl``: detection, batch pose and overlay; ms per
frame). Run as a script it is the child: ``python tools/contention.py TASK MODE FRAMES``
prints one JSON line.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
SHARED = ROOT.parent / "shared" / "data"
MODES = ("before", "after", "after, --threads 1")
SPIN = "while True: pass"


@contextlib.contextmanager
def busy(on: bool) -> Iterator[None]:
    """A competing process spinning on one core while the block runs (when ``on``)."""
    proc = subprocess.Popen([sys.executable, "-c", SPIN]) if on else None
    try:
        time.sleep(0.5 if on else 0.0)
        yield
    finally:
        if proc is not None:
            proc.kill()
            proc.wait()


def measure(task: str, mode: str, frames: int) -> dict[str, Any]:
    """One child run: ``{"ms_per_frame", "threads", "policy", "frames"}``."""
    env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    env["PYTHONPATH"] = str(ROOT)
    out = subprocess.run([sys.executable, __file__, task, mode, str(frames)], env=env,
                         capture_output=True, text=True, check=True)
    return dict(json.loads(out.stdout.strip().splitlines()[-1]))


def rows(task: str, frames: int) -> list[dict[str, Any]]:
    """Every mode alone and beside the busy process, in that order."""
    found = []
    for competing in (False, True):
        for mode in MODES:
            with busy(competing):
                r = measure(task, mode, frames)
            r.update(mode=mode, busy=competing)
            print(json.dumps(r), flush=True)
            found.append(r)
    return found


def table(found: list[dict[str, Any]], what: str) -> str:
    """The Markdown table of :func:`rows`: each mode alone and beside the busy process."""
    by = {(r["mode"], r["busy"]): r for r in found}
    lines = [f"| mode | threads | OpenMP wait | {what} alone (ms/frame) | beside a busy process "
             "(ms/frame) | slowdown |", "|---|---|---|---|---|---|"]
    for mode in MODES:
        a, b = by[(mode, False)], by[(mode, True)]
        lines.append(f"| {mode} | {a['threads']} | {a['policy']} | {a['ms_per_frame']:.1f} | "
                     f"{b['ms_per_frame']:.1f} | {b['ms_per_frame'] / a['ms_per_frame']:.2f}x |")
    return "\n".join(lines)


def report(found: list[dict[str, Any]], what: str, command: str, task: str) -> str:
    """The BENCHMARKS.md section body: machine, command, what was timed, :func:`table`."""
    import datetime

    from benchlib import machine

    return (f"Machine: {machine('torch and onnxruntime in a fresh process per row')}.  \n"
            f"Command: `{command}`, {datetime.date.today()}.  \n{task}, wall time per frame, "
            "alone and beside a process spinning on one core (`python -c \"while True: "
            "pass\"`). Modes: tools/contention.py (before: OpenMP's default wait and "
            "onnxruntime's landmark session spinning; after: torchcap's passive wait).\n\n"
            + table(found, what))


def _child(task: str, mode: str, frames: int) -> dict[str, Any]:
    if mode == "before":
        import torch  # noqa: F401 (loaded first: torchcap leaves the OpenMP policy alone)

        import torchcap.threads as threads

        threads.onnx_spinning = lambda: True  # the landmark session spun before
        n_threads = None  # torch's own default; onnxruntime: every core
    else:
        import torchcap.threads as threads

        n_threads = 1 if mode.endswith("--threads 1") else 0
    import torch

    if task == "detect":
        from torchcap.detect.pipeline import JointDetector
        from torchcap.media import VideoFrames

        if n_threads is not None:
            threads.apply_threads(n_threads)
        det = JointDetector.from_spec()
        src = VideoFrames(SHARED / "video" / "jumping_jacks.mp4", stop=frames)
        t0 = time.perf_counter()
        res = det.run(src)
        wall = time.perf_counter() - t0
        n = res.num_frames
    else:
        from torchcap.fit.pipeline import run_fit

        with tempfile.TemporaryDirectory() as tmp:
            images = Path(tmp) / "images"
            images.mkdir()
            for f in sorted((SHARED / "davis" / "dance-twirl" / "JPEGImages").glob("*.jpg"))[
                    :frames]:
                shutil.copy(f, images / f.name)
            t0 = time.perf_counter()
            summary = run_fit(images=images, out=Path(tmp) / "fit", stages="pose", quiet=True,
                              threads=n_threads if n_threads is not None
                              else torch.get_num_threads())
            wall = time.perf_counter() - t0
            n = summary.num_frames
    return {"ms_per_frame": 1000.0 * wall / n, "frames": n,
            "threads": torch.get_num_threads() if n_threads is None or task == "detect"
            else threads.resolve_threads(n_threads),
            "policy": threads.wait_policy()}


if __name__ == "__main__":
    print(json.dumps(_child(sys.argv[1], sys.argv[2], int(sys.argv[3]))))
