"""Many clips on Ray beside one clip after another (``torchcap batch``, torchcap/batch/runner.py).

Measured in the same run, on the same clips:

1. **Baselines, one clip after another**: the ``torchcap batch`` command without
   ``--ray-address`` (one process, the local backend), once with ``--threads 1``
   and once with the default threads (``runtime.threads`` 0: the cores, at most 4).
2. **Ray**: ``ray.init(num_cpus=W)`` in this process (W = ``--workers``, 2 by
   default), then :func:`torchcap.batch.run_batch` with ``ray_address="local"``
   (which uses the session already started) and ``--threads 1``: one single-threaded
   Ray task per clip, at most W in flight (``--max-in-flight``), so that a task's time
   as the driver sees it starts when a CPU is free for it.

Reported: wall time, frames per second (all clips' frames over the wall time),
the speed-up of Ray over the baselines, and Ray's overhead: the round trip of an
empty ``@ray.remote`` task and of a task carrying a clip's job and record (median of
``--round-trips``); per clip task, the time the driver saw minus the task's own time
(``wall_s`` in batch.json) and that minus the fit's (``timings.total``); and the
pickled sizes of what goes through Ray per task (the options put once, the job, the
record). The clips are ``torchcap synth`` clips (854x480, cloth none, seeds 0..N-1,
motions walk, wave, jumping_jack in turn), cached in ``--work`` between runs.

Usage:
    python tools/bench_batch.py [--clips 4] [--frames 60] [--work DIR] [--stages pose]
        [--workers 2] [--write]
"""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import logging
import os
import pickle
import re
import shlex
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from benchlib import run_header, write_section  # tools/ is on sys.path when run as a script

MOTIONS = ("walk", "wave", "jumping_jack")
"""Procedural motions of the clips, in turn."""

SIZE = "854x480"

FINISHED = re.compile(r"^batch: \[\d+/\d+\] (\S+): (ok|failed)")
"""A clip's line of ``torchcap batch`` (runner.py, ``_Batch.finish``)."""

SUBMITTING = "clip(s) on Ray ("
"""Part of the line ``torchcap batch`` says just before it submits the first Ray tasks."""


def cli() -> list[str]:
    """The ``torchcap`` command of this interpreter."""
    return [sys.executable, "-m", "torchcap.cli.main"]


def make_clips(work: Path, count: int, frames: int) -> list[Path]:
    """``count`` synthetic clips in ``work/clips/``, rendered once and kept for later runs."""
    folder = work / "clips"
    folder.mkdir(parents=True, exist_ok=True)
    clips = []
    for k in range(count):
        motion = MOTIONS[k % len(MOTIONS)]
        path = folder / f"{motion}-s{k}-{frames}f-{SIZE}.mp4"
        if not path.is_file():
            tmp = folder / f".{path.stem}.tmp"
            shutil.rmtree(tmp, ignore_errors=True)
            t0 = time.perf_counter()
            subprocess.run([*cli(), "synth", "--out", str(tmp), "--frames", str(frames),
                            "--size", SIZE, "--cloth", "none", "--seed", str(k),
                            "--motion", motion, "--quiet"], check=True)
            os.replace(tmp / "video.mp4", path)  # only the video is a clip; atomic
            shutil.rmtree(tmp, ignore_errors=True)
            print(f"synth {path.name}: {time.perf_counter() - t0:.1f} s", flush=True)
        clips.append(path)
    return clips


def fresh(root: Path) -> Path:
    """``root`` emptied, so that no clip is skipped as done before and no fit resumes."""
    shutil.rmtree(root, ignore_errors=True)
    return root


def read_batch(root: Path) -> dict[str, Any]:
    data = json.loads((root / "batch.json").read_text(encoding="utf-8"))
    bad = [f"{c['name']}: {c['status']} {c['error']}" for c in data["clips"]
           if c["status"] != "ok" or c.get("reused")]
    if bad:
        raise SystemExit("bench_batch: clips not fitted: " + "; ".join(bad))
    return data


def per_task(data: dict[str, Any], start: float, finished: dict[str, float],
             order: list[str], slots: int) -> list[dict[str, Any]]:
    """Each clip task's time as the driver saw it, from its submission to its record.

    With at most ``slots`` tasks in flight the driver submits the first ``slots``
    clips at ``start`` and each later clip when a record comes back (the ``j``-th
    clip at the ``(j - slots)``-th finish), so a task's time starts when a CPU is free.
    """
    by_time = sorted(finished.values())
    recs = {c["name"]: c for c in data["clips"]}
    seen: set[int] = set()
    rows = []
    for j, name in enumerate(order):
        submitted = start if j < slots else by_time[j - slots]
        rec = recs[name]
        rows.append({"name": name, "driver_s": finished[name] - submitted,
                     "wall_s": float(rec["wall_s"]), "fit_s": float(rec["timings"]["total"]),
                     "first_on_worker": rec["pid"] not in seen})
        seen.add(rec["pid"])
    return rows


def summarise(label: str, backend: str, threads: str, cpus: str, wall: float,
              data: dict[str, Any], tasks: list[dict[str, Any]]) -> dict[str, Any]:
    frames = sum(int(c["frames"]) for c in data["clips"])
    return {"label": label, "backend": backend, "threads": threads, "cpus": cpus,
            "wall": wall, "batch_wall": float(data["wall_s"]), "frames": frames,
            "clips": len(data["clips"]), "fps": frames / wall, "tasks": tasks}


def run_local(clips: list[Path], root: Path, stages: str, threads: int | None,
              label: str) -> dict[str, Any]:
    """The ``torchcap batch`` command without ``--ray-address``: one clip after another."""
    cmd = [*cli(), "batch", *map(str, clips), "--out", str(fresh(root)), "--stages", stages,
           "--quiet"] + ([] if threads is None else ["--threads", str(threads)])
    finished: dict[str, float] = {}
    tail: list[str] = []
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    assert proc.stderr is not None
    for line in proc.stderr:  # the batch's lines, timed as they come
        now = time.perf_counter()
        tail = (tail + [line.rstrip()])[-20:]
        m = FINISHED.match(line)
        if m:
            finished[m.group(1)] = now
    rc = proc.wait()
    wall = time.perf_counter() - t0
    if rc != 0:
        raise SystemExit(f"bench_batch: {shlex.join(cmd)} exited {rc}:\n" + "\n".join(tail))
    data = read_batch(root)
    order = [c["name"] for c in data["clips"]]
    resolved = data["options"].get("threads")
    shown = str(threads) if threads is not None else (
        f"default ({resolved or _auto_threads()})")
    row = summarise(label, "local", shown, "1 process", wall, data,
                    per_task(data, t0, finished, order, 1))
    print(f"{label}: {wall:.1f} s, {row['fps']:.2f} frames/s", flush=True)
    return row


def _auto_threads() -> int:
    from torchcap.threads import auto_threads

    return auto_threads()


def batch_options(stages: str, threads: int) -> dict[str, Any]:
    """The fit options as ``torchcap batch --stages STAGES --threads N`` passes them on."""
    from torchcap.cli.fit_cmd import fit_kwargs
    from torchcap.cli.main import build_parser

    args = build_parser().parse_args(["batch", "clip.mp4", "--out", "out", "--stages", stages,
                                      "--threads", str(threads)])
    options = fit_kwargs(args)
    options.pop("overwrite")
    options.pop("quiet")
    return options


def _noop() -> None:
    return None


def round_trip_ms(ray: Any, fn: Any, args: tuple[Any, ...], repeats: int) -> float:
    """Median ms of ``ray.get(fn.remote(*args))`` over ``repeats`` after 5 warm-up calls."""
    samples = []
    for i in range(5 + repeats):
        t0 = time.perf_counter()
        ray.get(fn.remote(*args))
        if i >= 5:
            samples.append(time.perf_counter() - t0)
    return 1000.0 * statistics.median(samples)


def payload_sizes(options: dict[str, Any], data: dict[str, Any]) -> dict[str, Any]:
    """Pickled bytes of what goes through Ray per task, built as torchcap.batch builds it."""
    from torchcap.batch.runner import normalise_options, options_key

    opts = normalise_options({**options, "overwrite": False, "quiet": True})
    task_options = {**opts, "threads": opts.get("threads") or 1, "quiet": True}  # _run_ray's
    root = Path(data["root"])
    jobs, recs = [], []
    for i, c in enumerate(data["clips"]):
        jobs.append({"index": i, "name": c["name"], "clip": c["clip"], "kind": "video",
                     "out": c["out"], "key": options_key(Path(c["clip"]), opts),
                     "task_file": str(root / ".batch" / f"{c['name']}.task.json"),
                     "done_file": str(root / ".batch" / f"{c['name']}.done.json")})
        recs.append(c)
    size = lambda obj: len(pickle.dumps(obj, protocol=5))  # noqa: E731
    return {"options": size(task_options),
            "job": round(statistics.mean(size(j) for j in jobs)),
            "record": round(statistics.mean(size(r) for r in recs)),
            "task_options": task_options, "job_example": jobs[0], "record_example": recs[0]}


def run_ray(clips: list[Path], root: Path, stages: str, workers: int, max_in_flight: int,
            repeats: int) -> dict[str, Any]:
    """``ray.init(num_cpus=workers)`` here, then run_batch on it with ``--threads 1``."""
    import ray

    from torchcap.batch import plan_clips, run_batch

    t0 = time.perf_counter()
    ray.init(num_cpus=workers, include_dashboard=False, logging_level=logging.WARNING)
    ray_start = time.perf_counter() - t0
    try:
        options = batch_options(stages, 1)
        events: list[tuple[float, str]] = []

        def log(text: str) -> None:
            events.append((time.perf_counter(), text))
            print(text, file=sys.stderr, flush=True)

        plan = plan_clips([str(c) for c in clips])
        t0 = time.perf_counter()
        result = run_batch(plan, fresh(root), options, ray_address="local", quiet=True,
                           max_in_flight=max_in_flight, log=log)
        wall = time.perf_counter() - t0
        data = read_batch(root)
        start = next(t for t, text in events if SUBMITTING in text)
        finished = {m.group(1): t for t, text in events if (m := FINISHED.match(text))}
        order = [r.name for r in result.results]
        row = summarise(f"Ray, {workers} workers, --threads 1", "ray", "1",
                        f"{workers} (ray.init num_cpus)", wall, data,
                        per_task(data, start, finished, order, min(max_in_flight, workers)))
        sizes = payload_sizes(options, data)
        row["sizes"] = sizes
        row["ray_start"] = ray_start
        row["noop_ms"] = round_trip_ms(ray, ray.remote(num_cpus=1)(_noop), (), repeats)
        record = sizes["record_example"]

        def echo(job: dict[str, Any], task_options: dict[str, Any]) -> dict[str, Any]:
            return record  # a clip's record back, as fit_clip returns it

        shared = ray.put(sizes["task_options"])
        row["echo_ms"] = round_trip_ms(ray, ray.remote(num_cpus=1)(echo),
                                       (sizes["job_example"], shared), repeats)
        row["repeats"] = repeats
        row["ray_version"] = ray.__version__
    finally:
        ray.shutdown()
    print(f"{row['label']}: {wall:.1f} s, {row['fps']:.2f} frames/s", flush=True)
    return row


def _mean(values: list[float]) -> str:
    return f"{1000 * statistics.mean(values):.0f}" if values else "-"


def overhead(tasks: list[dict[str, Any]], first: bool | None = None) -> tuple[str, str]:
    """Mean ms of (driver-seen - task wall) and (task wall - fit), over the chosen tasks."""
    chosen = [t for t in tasks if first is None or t["first_on_worker"] == first]
    return (_mean([t["driver_s"] - t["wall_s"] for t in chosen]),
            _mean([t["wall_s"] - t["fit_s"] for t in chosen]))


def report(rows: list[dict[str, Any]], ray_row: dict[str, Any], args: argparse.Namespace,
           load: tuple[float, float], command: str) -> str:
    base, default = rows[0], rows[1]
    every = [*rows, ray_row]
    versions = f"torch {importlib.metadata.version('torch')}, ray {ray_row['ray_version']}"
    lines = [
        *run_header(versions, command, load),
        "",
        f"`torchcap batch --stages {args.stages}` of {args.clips} `torchcap synth` clips "
        f"({args.frames} frames each, {SIZE}, cloth none, seeds 0..{args.clips - 1}, motions "
        f"{', '.join(MOTIONS)} in turn). Baselines: the command without `--ray-address`, one "
        "clip after another in one process (wall time from the process's start to its exit). "
        f"Ray: `ray.init(num_cpus={args.workers})` in the benchmark, then "
        "`torchcap.batch.run_batch(..., ray_address=\"local\")` on that session with "
        f"`--threads 1` and at most {ray_row['max_in_flight']} tasks in flight (wall time of "
        f"the call; starting Ray took {ray_row['ray_start']:.1f} s more, paid once per "
        "cluster). Every run writes into an empty root, so nothing is reused.",
        "",
        "| run | backend | CPUs | threads per clip | clips x frames | wall (s) | batch.json "
        "wall_s (s) | frames per s | speed-up over --threads 1 | over default threads |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in every:
        name = f"**{r['label']}**" if r is ray_row else f"baseline: {r['label']}"
        lines.append(f"| {name} | {r['backend']} | {r['cpus']} | {r['threads']} | "
                     f"{r['clips']} x {r['frames'] // r['clips']} | {r['wall']:.1f} | "
                     f"{r['batch_wall']:.1f} | {r['fps']:.2f} | "
                     f"{base['wall'] / r['wall']:.2f}x | {default['wall'] / r['wall']:.2f}x |")
    s = ray_row["sizes"]
    lines += [
        "",
        "Overhead per clip task, ms (mean over the clips; \"seen by the driver\": from the "
        "task's submission, or from the moment a CPU came free for it, to its record; "
        "\"task\": `wall_s` of batch.json, measured inside `fit_clip`; \"fit\": "
        "`timings.total`). A worker's first task also imports torch and the fit (before "
        "`fit_clip` starts its clock); the baselines' first clip pays the process's start "
        "and the same imports.",
        "",
        "| run | seen by the driver - task, all | first task per worker | later tasks | "
        "task - fit, all |",
        "|---|---|---|---|---|",
    ]
    for r in every:
        name = f"**{r['label']}**" if r is ray_row else f"baseline: {r['label']}"
        alls, inner = overhead(r["tasks"])
        first, _ = overhead(r["tasks"], True)
        later, _ = overhead(r["tasks"], False)
        lines.append(f"| {name} | {alls} | {first} | {later} | {inner} |")
    lines += [
        "",
        "| Ray round trip (`ray.get(f.remote(...))`, median of "
        f"{ray_row['repeats']}, 5 warm-up calls) | ms |",
        "|---|---|",
        f"| empty task | {ray_row['noop_ms']:.2f} |",
        f"| a clip's job dict and the options' ref in, a clip's record out | "
        f"{ray_row['echo_ms']:.2f} |",
        "",
        "Pickled sizes (protocol 5) of what goes through Ray, built as torchcap.batch builds "
        f"them: the fit options, put once with `ray.put`, {s['options']} B; per task, the job "
        f"dict {s['job']} B (mean) in and the clip's record {s['record']} B (mean) out.",
    ]
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clips", type=int, default=4, help="synthetic clips (default 4)")
    parser.add_argument("--frames", type=int, default=60, help="frames per clip (default 60)")
    parser.add_argument("--work", type=Path,
                        default=Path(tempfile.gettempdir()) / "torchcap-bench-batch",
                        help="folder for the clips (kept between runs) and the runs' outputs")
    parser.add_argument("--stages", default="pose", help="torchcap batch --stages (default pose)")
    parser.add_argument("--workers", type=int, default=2,
                        help="Ray CPUs, one single-threaded clip task each (default 2)")
    parser.add_argument("--max-in-flight", type=int, default=None,
                        help="Ray tasks submitted at a time (default: --workers)")
    parser.add_argument("--round-trips", type=int, default=50,
                        help="calls timed per Ray round trip (default 50)")
    parser.add_argument("--write", action="store_true", help="update BENCHMARKS.md")
    args = parser.parse_args()
    if args.clips < 1 or args.frames < 8 or args.workers < 1:
        parser.error("--clips and --workers must be >= 1, --frames >= 8")
    command = shlex.join(["python", "tools/bench_batch.py", *sys.argv[1:]])
    work = args.work.expanduser().absolute()
    clips = make_clips(work, args.clips, args.frames)
    slots = args.max_in_flight or args.workers
    load0 = os.getloadavg()[0]
    rows = [run_local(clips, work / "runs" / "local-threads1", args.stages, 1,
                      "one after another, --threads 1"),
            run_local(clips, work / "runs" / "local-default", args.stages, None,
                      "one after another, default threads")]
    ray_row = run_ray(clips, work / "runs" / "ray", args.stages, args.workers, slots,
                      args.round_trips)
    ray_row["max_in_flight"] = slots
    load = (load0, os.getloadavg()[0])
    body = report(rows, ray_row, args, load, command)
    print()
    print(body)
    if args.write:
        path = write_section("batch", "## Many clips on Ray (`tools/bench_batch.py`)", body)
        print(f"\nupdated {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
