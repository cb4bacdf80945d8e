"""One long clip across Ray workers (``torchcap fit --ray-address``) beside one process.

One ``torchcap synth`` clip (``--frames``, 854x480, cloth loose, walk, seed 0), fitted
with ``--stages STAGES`` and scored against its ground truth (``--gt``), four times in
this process, each into an empty folder:

1. **baseline: one piece, --threads 1**: ``runtime.chunk_frames`` 0, everything here.
2. **baseline: one piece, default threads** (``runtime.threads`` 0).
3. **chunks here, --threads 1**: ``runtime.chunk_frames=CHUNK``, the pieces run here in
   order; the pieces and their results are also pickled (Ray's cloudpickle, protocol 5)
   to measure what Ray would move (the pickling time is reported; it is in this row's
   wall time).
4. **Ray**: ``ray.init(num_cpus=W)`` first (timed apart), then the same chunks with
   ``--ray-address local`` on that session, one CPU per piece.

Reported: wall time, frames per second, each stage's seconds, the scores of rows 1 and
3 (what chunking costs in accuracy: a chunk's first window starts afresh), the largest
difference between rows 3 and 4 in ``motion.npz`` and ``surface.npz`` (the same answer
is required within 1e-6), the pieces per stage, and the bytes per frame that go through
the object store.

Usage:
    python tools/bench_long.py [--frames 180] [--chunk 60] [--stages surface]
        [--workers 2] [--work DIR] [--write]
"""

from __future__ import annotations

import argparse
import importlib.metadata
import logging
import os
import shlex
import shutil
import subprocess
import sys
import time
from collections import defaultdict
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from benchlib import run_header, write_section  # tools/ is on sys.path when run as a script

SIZE = "854x480"
STAGE_KEYS = ("detect", "pose", "silhouette", "refine", "resegment", "surface", "overlay",
              "export")


def make_clip(work: Path, frames: int) -> Path:
    """The synthetic clip folder (video, template, camera, gt), rendered once and kept."""
    folder = work / f"walk-{frames}f-{SIZE}"
    if not (folder / "gt.npz").is_file():
        tmp = work / f".{folder.name}.tmp"
        shutil.rmtree(tmp, ignore_errors=True)
        subprocess.run([sys.executable, "-m", "torchcap.cli.main", "synth", "--out", str(tmp),
                        "--frames", str(frames), "--size", SIZE, "--cloth", "loose",
                        "--seed", "0", "--quiet"], check=True)
        shutil.rmtree(folder, ignore_errors=True)
        os.replace(tmp, folder)
    return folder


class Meter:
    """Wraps ``Executor.map`` to count the pieces and the pickled bytes in and out.

    Pickled with Ray's own cloudpickle (what Ray uses for task arguments and results).
    """

    def __init__(self) -> None:
        self.pieces: dict[str, int] = defaultdict(int)
        self.bytes_in: dict[str, int] = defaultdict(int)
        self.bytes_out: dict[str, int] = defaultdict(int)
        self.shared: dict[str, int] = {}
        self.seconds = 0.0

    def wrap(self, real: Callable[..., list[Any]]) -> Callable[..., list[Any]]:
        meter = self

        def map_(self: Any, fn: Callable[..., Any], items: Sequence[Any],
                 shared: Sequence[Any] = (), *, on_result: Any = None) -> list[Any]:
            from ray import cloudpickle

            name = fn.__name__
            t0 = time.perf_counter()
            for s in shared:
                meter.shared.setdefault(f"{name}: {type(s).__name__}",
                                        len(cloudpickle.dumps(s, protocol=5)))
            meter.seconds += time.perf_counter() - t0

            def counted(i: int, r: Any) -> None:
                t = time.perf_counter()
                meter.pieces[name] += 1
                meter.bytes_in[name] += len(cloudpickle.dumps(items[i], protocol=5))
                meter.bytes_out[name] += len(cloudpickle.dumps(r, protocol=5))
                meter.seconds += time.perf_counter() - t
                if on_result is not None:
                    on_result(i, r)

            return real(self, fn, items, shared, on_result=counted)

        return map_


def fit(clip: Path, out: Path, stages: str, threads: int | None, chunk: int,
        ray_address: str | None = None) -> dict[str, Any]:
    from torchcap.fit.pipeline import run_fit

    shutil.rmtree(out, ignore_errors=True)
    t0 = time.perf_counter()
    s = run_fit(clip / "video.mp4", template=clip / "template.npz",
                intrinsics=clip / "camera.json", out=out, stages=stages, threads=threads,
                overrides=[f"runtime.chunk_frames={chunk}"], gt=clip, quiet=True,
                ray_address=ray_address, log=lambda _: None)
    wall = time.perf_counter() - t0
    return {"wall": wall, "frames": s.num_frames, "timings": dict(s.timings),
            "scores": {k: v["mean"] for k, v in s.scores.items()}, "out": out,
            "messages": list(s.messages)}


def max_diff(a: Path, b: Path, name: str) -> float | None:
    if not (a / name).is_file():
        return None
    with np.load(a / name) as x, np.load(b / name) as y:
        worst = 0.0
        for k in x.files:
            if x[k].dtype.kind == "f":
                worst = max(worst, float(np.abs(x[k] - y[k]).max()) if x[k].size else 0.0)
            elif not np.array_equal(x[k], y[k]):
                return float("inf")
        return worst


def stage_seconds(t: dict[str, float], key: str) -> float | None:
    got = t.get(key)
    return None if got is None else float(got)


def report(rows: list[dict[str, Any]], meter: Meter, args: argparse.Namespace,
           ray_start: float, diffs: dict[str, float | None], load: tuple[float, float],
           command: str, ray_version: str) -> str:
    n = rows[0]["frames"]
    base = rows[0]
    versions = f"torch {importlib.metadata.version('torch')}, ray {ray_version}"
    lines = [
        *run_header(versions, command, load),
        "",
        f"One `torchcap synth` clip ({n} frames, {SIZE}, cloth loose, walk, seed 0) fitted with "
        f"`--stages {args.stages}` and `--gt`, four times in one process, each into an empty "
        f"folder. Chunks: `runtime.chunk_frames={args.chunk}`. Ray: `ray.init(num_cpus="
        f"{args.workers})` first ({ray_start:.1f} s, paid once per cluster, not in the row), "
        "then `fit --ray-address local` on that session: one CPU and one thread per piece.",
        "",
        "| run | wall (s) | frames per s | speed-up over one piece, --threads 1 | "
        + " | ".join(STAGE_KEYS) + " |",
        "|---|---|---|---|" + "---|" * len(STAGE_KEYS),
    ]
    for r in rows:
        t = r["timings"]
        cells = [("-" if stage_seconds(t, k) is None else f"{t[k]:.1f}") for k in STAGE_KEYS]
        name = f"**{r['label']}**" if r.get("ray") else r["label"]
        lines.append(f"| {name} | {r['wall']:.1f} | {n / r['wall']:.2f} | "
                     f"{base['wall'] / r['wall']:.2f}x | " + " | ".join(cells) + " |")
    keys = [k for k in ("rr_mpjpe", "mpjpe", "v2v", "iou", "accel_error")
            if k in rows[0]["scores"]]
    lines += ["", "Stage seconds from `fit.json` timings (on Ray, the driver's wall time of "
              "each stage: its pieces ran in the workers). What chunking costs, scored against "
              "the ground truth (a chunk's first pose and surface window start afresh):", "",
              "| run | " + " | ".join(keys) + " |", "|---|" + "---|" * len(keys)]
    for r in rows:
        lines.append(f"| {r['label']} | "
                     + " | ".join(f"{r['scores'][k]:.4g}" for k in keys) + " |")
    lines += ["", "The same answer, chunks here against chunks on Ray (largest absolute "
              "difference over every float array; 1e-6 required): "
              + ", ".join(f"`{k}` {('-' if v is None else f'{v:.1e}')}" for k, v in diffs.items())
              + ".", "",
              "Pieces and the bytes through the object store (cloudpickle, protocol 5; measured in "
              f"the chunks-here row, where pickling took {meter.seconds:.1f} s):", "",
              "| piece | count | in per piece (KB) | out per piece (KB) | in + out per frame "
              "(KB) |",
              "|---|---|---|---|---|"]
    total = 0
    for name, count in meter.pieces.items():
        b_in, b_out = meter.bytes_in[name], meter.bytes_out[name]
        total += b_in + b_out
        lines.append(f"| `{name}` | {count} | {b_in / count / 1e3:.1f} | "
                     f"{b_out / count / 1e3:.1f} | {(b_in + b_out) / n / 1e3:.1f} |")
    shared = sum(meter.shared.values())
    lines += ["", f"In all {total / n / 1e3:.0f} KB per frame through the object store, plus "
              f"{shared / 1e6:.2f} MB put once per stage call (the template, camera and solver "
              "settings: " + ", ".join(f"{k} {v / 1e3:.0f} KB" for k, v in meter.shared.items())
              + ")."]
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=180)
    parser.add_argument("--chunk", type=int, default=60)
    parser.add_argument("--stages", default="surface")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--work", type=Path, default=Path("/tmp/torchcap_bench_long"))
    parser.add_argument("--write", action="store_true", help="update BENCHMARKS.md")
    args = parser.parse_args()
    import ray

    import torchcap.parallel as parallel

    logging.getLogger("ray").setLevel(logging.WARNING)
    load0 = os.getloadavg()[0]
    args.work.mkdir(parents=True, exist_ok=True)
    clip = make_clip(args.work, args.frames)
    rows = []
    for label, threads, chunk in (("baseline: one piece, --threads 1", 1, 0),
                                  ("baseline: one piece, default threads", None, 0)):
        r = fit(clip, args.work / f"out{len(rows)}", args.stages, threads, chunk)
        r["label"] = label
        rows.append(r)
        print(f"{label}: {r['wall']:.1f} s", flush=True)
    meter = Meter()
    real = parallel.Executor.map
    parallel.Executor.map = meter.wrap(real)  # type: ignore[method-assign]
    try:
        r = fit(clip, args.work / "chunks", args.stages, 1, args.chunk)
    finally:
        parallel.Executor.map = real  # type: ignore[method-assign]
    r["label"] = f"chunks of {args.chunk} here, --threads 1"
    rows.append(r)
    print(f"{r['label']}: {r['wall']:.1f} s", flush=True)
    t0 = time.perf_counter()
    ray.init(num_cpus=args.workers, include_dashboard=False, logging_level=logging.WARNING)
    ray_start = time.perf_counter() - t0
    try:
        r = fit(clip, args.work / "ray", args.stages, 1, args.chunk, ray_address="local")
    finally:
        ray.shutdown()
    r["label"] = f"chunks of {args.chunk} on Ray, {args.workers} workers"
    r["ray"] = True
    rows.append(r)
    print(f"{r['label']}: {r['wall']:.1f} s", flush=True)
    diffs = {name: max_diff(rows[2]["out"], rows[3]["out"], name)
             for name in ("motion.npz", "surface.npz", "silhouettes.npz", "detections.npz")}
    load1 = os.getloadavg()[0]
    command = shlex.join(["python", "tools/bench_long.py", *sys.argv[1:]])
    body = report(rows, meter, args, ray_start, diffs, (load0, load1), command, ray.__version__)
    print(body)
    if args.write:
        write_section("long", "One long clip on Ray (`tools/bench_long.py`)", body)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
