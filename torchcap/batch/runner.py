"""``torchcap batch``'s runner: every clip fitted by ``run_fit``, here or on a Ray cluster.

:func:`run_batch` checks the shared fit options once, opens the root folder
(:func:`open_root`: the rule of ``fit``'s output folders, with the clips' own
folders left to ``fit``), records every clip as ``pending`` and fits the clips
that are not done yet, each into ``ROOT/<name>/`` with :func:`fit_clip`:

* **local** (no ``ray_address`` and no ``RAY_ADDRESS`` in the environment):
  one clip after another in this process.
* **ray**: each clip is one Ray task (``num_cpus`` = the fit's threads, 1 by
  default; retried up to ``retries`` times when its worker dies), the shared
  options put in the object store once, at most ``max_in_flight`` tasks
  submitted at a time (:func:`ray.wait`). ``ray_address`` ``local`` starts a
  Ray instance on this machine, ``auto`` or ``HOST:PORT`` (or ``ray://...``)
  connect to a running cluster; ``RAY_ADDRESS`` is honoured as Ray's own
  tools honour it (it replaces a missing address or ``auto``). An address that
  cannot be reached is a one-line error within :data:`CONNECT_TIMEOUT` seconds.
  The root folder must be on a file system every worker sees (it always is
  for ``local``).

A clip that fails (a missing or broken file, nobody detected: a
``TorchcapError``) is recorded with its one-line error and the others go on.
Every clip's task writes ``ROOT/.batch/<name>.task.json`` (host, pid, start)
when it starts and ``ROOT/.batch/<name>.done.json`` when its fit has finished:
the options' key (:func:`options_key`), a hash of its ``fit.json`` and its
record. A rerun of the same command skips the clips whose ``done.json`` matches
(the same options and clip, ``fit.json`` unchanged) and fits the others, which
resume from ``fit``'s own per-stage checkpoints. ``batch.json`` and
``batch.html`` (:mod:`torchcap.batch.summary`) are rewritten, atomically,
whenever a clip finishes.
"""

from __future__ import annotations

import datetime
import hashlib
import json
import os
import socket
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from torchcap._version import __version__
from torchcap.atomic import atomic_write_text, file_sha256
from torchcap.batch.clips import Clip
from torchcap.batch.summary import (
    BATCH_HTML_NAME,
    BATCH_JSON_NAME,
    BatchInfo,
    ClipResult,
    batch_html,
    batch_json,
)
from torchcap.errors import ConfigError, InputFileError, TorchcapError
from torchcap.fit.outdir import MANIFEST_NAME, OutputDir, foreign_files
from torchcap.parallel import (
    CONNECT_TIMEOUT,
    DEFAULT_RETRIES,
    RAY_HINT,
    check_reachable,
    connect_ray,
    effective_address,
    import_ray,
    one_line,
)

TASK_DIR = ".batch"
"""The folder in the root that holds each clip's ``<name>.task.json`` and ``<name>.done.json``."""

KEY_OPTIONS = ("template", "intrinsics", "fov", "config", "overrides", "stages", "segmenter",
               "subject", "mesh_sequence", "allow_partial")
"""The fit options that make a clip's result (``threads``, ``quiet`` and ``overwrite`` do not)."""

PATH_OPTIONS = ("template", "intrinsics", "config")
"""The fit options that name files (made absolute: Ray workers may start elsewhere)."""


@dataclass
class BatchResult:
    """What :func:`run_batch` did.

    Attributes:
        root: The root folder.
        results: One record per clip, in the clips' order.
        info: The run as ``batch.json`` describes it.
        files: ``batch.json`` and ``batch.html``.
    """

    root: Path
    results: list[ClipResult]
    info: BatchInfo
    files: list[Path] = field(default_factory=list)

    @property
    def failed(self) -> list[ClipResult]:
        """The clips that did not finish with ``ok``."""
        return [r for r in self.results if r.status != "ok"]


def _now() -> str:
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")


def normalise_options(options: dict[str, Any]) -> dict[str, Any]:
    """The fit options with the file options made absolute (the workers' view)."""
    out = dict(options)
    for name in PATH_OPTIONS:
        if out.get(name) is not None:
            out[name] = str(Path(out[name]).expanduser().absolute())
    out["overrides"] = list(out.get("overrides") or [])
    return out


def _stat(path: Path) -> list[Any]:
    try:
        if path.is_dir():
            return sorted([e.name, e.stat().st_size, e.stat().st_mtime_ns]
                          for e in os.scandir(path) if e.is_file())
        st = path.stat()
        return [st.st_size, st.st_mtime_ns]
    except OSError:
        return []


def options_key(clip: Path, options: dict[str, Any]) -> str:
    """A hash of what makes a clip's fit: the clip (path, sizes, times), options, version.

    Args:
        clip: The clip (a video file or a folder of images).
        options: The fit options (:func:`normalise_options`).

    Returns:
        A hex SHA-256; a finished fit with the same key is not fitted again.
    """
    data = {"clip": str(clip), "stat": _stat(clip), "torchcap": __version__,
            "options": {k: options.get(k) for k in KEY_OPTIONS}}
    files = {k: _stat(Path(options[k])) for k in PATH_OPTIONS if options.get(k) is not None}
    data["files"] = files
    return hashlib.sha256(json.dumps(data, sort_keys=True, default=str).encode()).hexdigest()


def check_options(options: dict[str, Any]) -> None:
    """Check the fit options every clip shares, once, before any clip is fitted.

    Raises:
        TorchcapError: The error ``run_fit`` would give for each clip (an unknown
            stage, segmenter or config key, a bad ``--subject``, ``--fov`` with
            ``--intrinsics``, a missing template or intrinsics file).
    """
    from torchcap.config import load_config
    from torchcap.detect.subject import parse_subject
    from torchcap.fit.exports import resolve_mesh_format, resolve_usd
    from torchcap.fit.inputs import check_camera_options
    from torchcap.fit.stages import parse_stages
    from torchcap.silhouette.stage import check_segmenter

    parse_stages(options.get("stages", "pose"))
    check_segmenter(options.get("segmenter", "torchcap"))
    parse_subject(options.get("subject"))
    cfg = load_config(options.get("config"), list(options.get("overrides") or []))
    resolve_mesh_format(options.get("mesh_sequence"), cfg.export.mesh_sequence)
    resolve_usd(cfg.export.usd)
    check_camera_options(options.get("intrinsics"), options.get("fov"))
    for name in ("template", "intrinsics"):
        value = options.get(name)
        if value is not None and not Path(value).exists():
            raise InputFileError(f"--{name} {value} does not exist")


def open_root(root: str | os.PathLike[str], names: Sequence[str], *,
              overwrite: bool = False) -> OutputDir:
    """Check the batch's root folder with the rule of ``fit``'s output folders.

    The clips' folders are left to ``fit``, which checks each (:class:`OutputDir`):
    a sub-folder named for one of this batch's clips, or one holding only files
    torchcap wrote (an earlier batch's clip), is not foreign to the root. Any
    other file not in the root's manifest is.

    Args:
        root: The root folder (``--out``).
        names: The clips' folder names.
        overwrite: Proceed even if the root holds foreign files (they stay untouched).

    Returns:
        The root's :class:`OutputDir`.

    Raises:
        InputFileError: As :meth:`OutputDir.open`.
    """
    d = Path(root)
    base = OutputDir.open(d, overwrite=True, outputs=(BATCH_JSON_NAME, BATCH_HTML_NAME))
    ours = set(names)
    clean: dict[str, bool] = {}

    def in_clip_folder(rel: str) -> bool:
        top, sep, _ = rel.partition("/")
        if not sep or top == TASK_DIR:
            return False
        if top in ours:
            return True
        if top not in clean:
            clean[top] = (d / top / MANIFEST_NAME).is_file() and not foreign_files(d / top)
        return clean[top]

    foreign = [f for f in base.foreign if not in_clip_folder(f)]
    if foreign and not overwrite:
        more = f" (and {len(foreign) - 1} more)" if len(foreign) > 1 else ""
        raise InputFileError(
            f"{d} holds {foreign[0]}{more}, which torchcap did not write; pass --overwrite "
            "to write there anyway (such files are left untouched) or choose another --out")
    return OutputDir(d, base.owned, foreign)


def count_flagged(folder: str | os.PathLike[str]) -> int | None:
    """Frames any stage flagged in a fit's output folder (the report's list); None: unknown."""
    from torchcap.report import flagged_frames

    try:
        frames: set[int] = set()
        for flag in flagged_frames(folder):
            frames.update(flag.frames)
        return len(frames)
    except Exception:  # noqa: BLE001 - a count for the summary only, never fatal
        return None


def fit_clip(job: dict[str, Any], options: dict[str, Any],
             log: Callable[[str], Any] | None = None) -> dict[str, Any]:
    """Fit one clip (the body of a Ray task, or a step of the local loop).

    Writes ``job["task_file"]`` (host, pid, start) first and, after a finished
    fit, ``job["done_file"]`` (the key, ``fit.json``'s hash and the record).

    Args:
        job: ``name``, ``clip``, ``kind`` (``video`` or ``images``), ``out``,
            ``key``, ``task_file``, ``done_file``.
        options: Keyword arguments of :func:`~torchcap.fit.pipeline.run_fit`.
        log: Receives fit's one-line messages (default: fit's own).

    Returns:
        The clip's :class:`~torchcap.batch.summary.ClipResult` as a dict.
    """
    from torchcap._alloc import keep_large_blocks
    from torchcap.fit.pipeline import run_fit
    from torchcap.fit.scoring import FIT_JSON_NAME

    keep_large_blocks()  # as the torchcap command sets it (a Ray worker is its own process)
    t0 = time.perf_counter()
    host, pid = socket.gethostname(), os.getpid()
    atomic_write_text(job["task_file"], json.dumps({"pid": pid, "host": host, "started": _now(),
                                                    "key": job["key"]}) + "\n")
    rec = ClipResult(name=job["name"], clip=job["clip"], out=job["out"], host=host, pid=pid)
    video, images = (job["clip"], None) if job["kind"] == "video" else (None, job["clip"])
    try:
        s = run_fit(video, images, out=job["out"], log=log, **options)
    except TorchcapError as exc:
        rec.status, rec.error = "failed", one_line(exc)
    except Exception as exc:  # noqa: BLE001 - a bug is recorded and the other clips go on
        rec.status, rec.error = "failed", f"internal error: {type(exc).__name__}: {one_line(exc)}"
    else:
        rec.status = "ok"
        rec.frames, rec.valid_frames = int(s.num_frames), int(s.valid_frames)
        rec.timings = {k: float(v) for k, v in s.timings.items()}
        rec.flagged_frames = count_flagged(s.out_dir)
    rec.wall_s = time.perf_counter() - t0
    if rec.status == "ok":
        done = {"key": job["key"], "fit_json_sha256": file_sha256(Path(job["out"]) / FIT_JSON_NAME),
                "finished": _now(), "result": rec.to_dict()}
        atomic_write_text(job["done_file"], json.dumps(done, indent=1) + "\n")
    return rec.to_dict()


def _done_before(job: dict[str, Any]) -> ClipResult | None:
    """The record of a finished fit of this clip with these options, if its folder holds one."""
    from torchcap.fit.scoring import FIT_JSON_NAME

    try:
        data = json.loads(Path(job["done_file"]).read_text(encoding="utf-8"))
        fit_json = Path(job["out"]) / FIT_JSON_NAME
        if data.get("key") != job["key"] or not fit_json.is_file():
            return None
        if data.get("fit_json_sha256") != file_sha256(fit_json):
            return None
        rec = ClipResult.from_dict(data["result"])
    except (OSError, ValueError, KeyError, TypeError):
        return None
    rec.reused = True
    return rec


def _ray_error(exc: Exception, retries: int) -> str:
    name = type(exc).__name__
    if "WorkerCrashed" in name or "NodeDied" in name or "ActorDied" in name:
        return (f"the Ray worker fitting this clip died {retries + 1} time(s) ({name}); "
                "rerun the same command to resume it")
    text = str(exc).strip()
    return f"Ray: {name}: {one_line(text.splitlines()[0]) if text else ''}"


WRITE_EVERY_S = 5.0
"""Least seconds between two rewrites of ``batch.json`` and ``batch.html`` (after 10 clips)."""


class _Batch:
    """The state of one run: jobs, records and the summary files."""

    def __init__(self, root: OutputDir, clips: Sequence[Clip], options: dict[str, Any],
                 info: BatchInfo, say: Callable[[str], None]) -> None:
        self.root = root
        self.info = info
        self.say = say
        self.t0 = time.perf_counter()
        self.results: list[ClipResult] = []
        self.jobs: list[dict[str, Any]] = []
        self.files: list[Path] = []
        self.done_count = 0
        self.last_write = 0.0  # when the summary was last written (perf_counter)
        self.write_cost = 0.0  # and how long that took, seconds
        names = [n for c in clips for n in (f"{TASK_DIR}/{c.name}.task.json",
                                            f"{TASK_DIR}/{c.name}.done.json")]
        root.claim_all(names)
        for c in clips:
            out = root.path.absolute() / c.name
            rec = ClipResult(name=c.name, clip=str(c.path), out=str(out))
            self.results.append(rec)
            kind = c.kind
            if kind == "missing":
                rec.status, rec.error = "failed", f"clip {c.source} does not exist; skipped"
                say(f"batch: {c.name}: {rec.error}")
                continue
            job: dict[str, Any] = {
                "index": len(self.results) - 1, "name": c.name, "clip": str(c.path),
                "kind": kind, "out": str(out), "key": options_key(c.path, options),
                "task_file": str(root.file(f"{TASK_DIR}/{c.name}.task.json").absolute()),
                "done_file": str(root.file(f"{TASK_DIR}/{c.name}.done.json").absolute())}
            before = _done_before(job)
            if before is not None:
                before.clip, before.out = rec.clip, rec.out
                self.results[-1] = before
                say(f"batch: {c.name}: already fitted with these options ({out}); skipped")
                continue
            Path(job["done_file"]).unlink(missing_ok=True)
            self.jobs.append(job)
        self.total = len(self.jobs)

    def write(self) -> None:
        t0 = time.perf_counter()
        self.info.wall_s = t0 - self.t0
        self.info.finished = all(r.status != "pending" for r in self.results)
        self.files = [self.root.write_text(BATCH_JSON_NAME, batch_json(self.results, self.info)),
                      self.root.write_text(BATCH_HTML_NAME, batch_html(self.results, self.info))]
        self.last_write = time.perf_counter()
        self.write_cost = self.last_write - t0

    def finish(self, job: dict[str, Any], record: dict[str, Any] | ClipResult) -> None:
        rec = record if isinstance(record, ClipResult) else ClipResult.from_dict(record)
        self.results[job["index"]] = rec
        self.done_count += 1
        where = f" on {rec.host} (pid {rec.pid})" if self.info.backend == "ray" and rec.host else ""
        if rec.status == "ok":
            what = (f"ok, {rec.frames} frames, {rec.flagged_frames} flagged, "
                    f"{rec.wall_s or 0.0:.1f} s{where}")
        else:
            what = f"failed: {rec.error}"
        self.say(f"batch: [{self.done_count}/{self.total}] {rec.name}: {what}")
        # Rewriting the summary grows with the clips: after the first few, at most every
        # WRITE_EVERY_S seconds and never more than a tenth of the driver's time (the run's
        # end and an interruption always write it).
        now = time.perf_counter()
        if (self.done_count <= 10 or self.done_count == self.total
                or now - self.last_write >= max(WRITE_EVERY_S, 10.0 * self.write_cost)):
            self.write()


def _run_local(batch: _Batch, options: dict[str, Any], log: Callable[[str], Any] | None) -> None:
    for job in batch.jobs:
        batch.finish(job, fit_clip(job, options, log=log))


def _run_ray(batch: _Batch, options: dict[str, Any], ray: Any, address: str, retries: int,
             max_in_flight: int | None) -> None:
    if not batch.jobs:
        return
    threads = options.get("threads") or 1
    task_options = {**options, "threads": threads, "quiet": True}
    remote = ray.remote(num_cpus=threads, max_retries=retries)(fit_clip)
    shared = ray.put(task_options)  # once, for every task
    cpus = float(ray.cluster_resources().get("CPU", 1.0))
    if max_in_flight is None:
        max_in_flight = max(1, int(2 * cpus / threads))
    batch.say(f"batch: {batch.total} clip(s) on Ray ({address}): {cpus:g} CPUs, {threads} per "
              f"clip, at most {max_in_flight} in flight")
    queue = list(batch.jobs)
    pending: dict[Any, dict[str, Any]] = {}
    try:
        while queue or pending:
            while queue and len(pending) < max_in_flight:
                job = queue.pop(0)
                pending[remote.remote(job, shared)] = job
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                job = pending.pop(ref)
                try:
                    record: dict[str, Any] | ClipResult = ray.get(ref)
                except Exception as exc:  # noqa: BLE001 - Ray's task errors: the clip failed
                    record = ClipResult(name=job["name"], clip=job["clip"], out=job["out"],
                                        status="failed", error=_ray_error(exc, retries))
                batch.finish(job, record)
    finally:
        for ref in pending:  # interrupted: the clips left resume on the next run
            ray.cancel(ref, force=True)


def run_batch(clips: Sequence[Clip], root: str | os.PathLike[str], options: dict[str, Any], *,
              ray_address: str | None = None, overwrite: bool = False, quiet: bool = False,
              retries: int = DEFAULT_RETRIES, max_in_flight: int | None = None,
              log: Callable[[str], Any] | None = None) -> BatchResult:
    """Fit every clip into ``root/<clip name>/`` (module doc).

    Args:
        clips: The clips (:func:`~torchcap.batch.clips.plan_clips`).
        root: The root folder (``--out``).
        options: Keyword arguments of :func:`~torchcap.fit.pipeline.run_fit`
            shared by every clip (``template``, ``stages``, ``threads``, ...;
            not the input, ``out`` or ``log``).
        ray_address: ``local``, ``auto``, ``HOST:PORT`` or ``ray://...``; None:
            ``RAY_ADDRESS`` if set, else the local backend.
        overwrite: ``--overwrite``, for the root and every clip's folder.
        quiet: No progress bars and no fit messages (the batch's lines still come).
        retries: Times a Ray task is run again when its worker dies.
        max_in_flight: Ray tasks submitted at a time (default: twice the
            cluster's CPUs over the CPUs per task).
        log: Receives the batch's one-line messages (default: stderr).

    Returns:
        A :class:`BatchResult` (``batch.json`` and ``batch.html`` written).

    Raises:
        TorchcapError: On a user error, before any clip is fitted: bad fit
            options, a root that cannot be used, Ray missing or unreachable.
    """
    if retries < 0:
        raise ConfigError(f"--retries must be 0 or more, got {retries}")
    if max_in_flight is not None and max_in_flight < 1:
        raise ConfigError(f"--max-in-flight must be 1 or more, got {max_in_flight}")
    say: Callable[[str], Any] = log if log is not None else (
        lambda text: print(text, file=sys.stderr, flush=True))
    opts = normalise_options({**options, "overwrite": overwrite, "quiet": quiet})
    check_options(opts)
    address = effective_address(ray_address)
    if address is not None:
        import_ray()  # the one-line error before anything is checked or written
    root_dir = open_root(root, [c.name for c in clips], overwrite=overwrite)
    ray: Any = None
    started = False
    if address is not None:
        ray, started = connect_ray(address)
    info = BatchInfo(root=str(root_dir.path.absolute()),
                     backend="local" if address is None else "ray", ray_address=address,
                     options={k: opts.get(k) for k in (*KEY_OPTIONS, "threads")}, started=_now())
    try:
        batch = _Batch(root_dir, clips, opts, info, say)
        try:
            batch.write()
            if address is None:
                _run_local(batch, opts, log)
            else:
                _run_ray(batch, opts, ray, address, retries, max_in_flight)
        finally:
            batch.write()
    finally:
        if started:
            ray.shutdown()
    return BatchResult(root=root_dir.path, results=batch.results, info=info, files=batch.files)


__all__ = ["CONNECT_TIMEOUT", "DEFAULT_RETRIES", "RAY_HINT", "TASK_DIR", "BatchResult",
           "check_options", "check_reachable", "connect_ray", "count_flagged",
           "effective_address", "fit_clip", "import_ray", "normalise_options", "one_line",
           "open_root", "options_key", "run_batch"]
