"""The summary of ``torchcap batch``: ``batch.json`` and the index page ``batch.html``.

``batch.json`` (format ``torchcap-batch``, version 1) holds the run (backend,
options, wall time, whether it finished, the counts) and one record per clip
(:class:`ClipResult`). ``batch.html`` is one self-contained page (no scripts,
no external files) with a row per clip: its status, frames, flagged frames,
timings and a link to its ``report.html``. The batch rewrites both (atomically)
whenever a clip finishes, so a killed run leaves the clips finished so far
recorded and the others ``pending``.

Example:
    >>> r = ClipResult(name="walk", clip="/clips/walk.mp4", out="/out/walk", status="ok",
    ...                frames=12, timings={"total": 4.2})
    >>> page = batch_html([r], BatchInfo(root="/out"))
    >>> page.startswith("<!DOCTYPE html>"), 'href="walk/report.html"' in page
    (True, True)
"""

from __future__ import annotations

import dataclasses
import html
import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any
from urllib.parse import quote

from torchcap._version import __version__

BATCH_JSON_NAME = "batch.json"
"""The batch's summary table in its root folder."""

BATCH_HTML_NAME = "batch.html"
"""The batch's index page in its root folder."""

BATCH_FORMAT = "torchcap-batch"
BATCH_VERSION = 1

STATUSES = ("ok", "failed", "pending")
"""A clip's status: fitted (now or by an earlier run), failed, or not finished yet."""

TIMING_KEYS = ("detect", "pose", "silhouette", "refine", "surface", "overlay", "export", "total")
"""The timings ``batch.html`` shows (``batch.json`` keeps every one of ``FitSummary.timings``)."""


@dataclass
class ClipResult:
    """One clip's row of ``batch.json``.

    Attributes:
        name: Its folder name under the root (:func:`~torchcap.batch.clips.unique_names`).
        clip: The clip's path (absolute).
        out: Its output folder (absolute).
        status: ``ok``, ``failed`` or ``pending``.
        error: With ``failed``: the one-line reason (the ``TorchcapError`` text).
        frames: Frames fitted.
        valid_frames: Frames where the person was detected.
        timings: ``FitSummary.timings`` (seconds per stage, ``total``).
        flagged_frames: Frames any stage flagged (``report.html``'s list), if known.
        wall_s: Seconds the clip took in its worker (the attempt that finished).
        reused: A finished fit with the same options was found and not fitted again.
        host: The machine that fitted it.
        pid: The process that fitted it.
    """

    name: str
    clip: str
    out: str
    status: str = "pending"
    error: str = ""
    frames: int | None = None
    valid_frames: int | None = None
    timings: dict[str, float] = field(default_factory=dict)
    flagged_frames: int | None = None
    wall_s: float | None = None
    reused: bool = False
    host: str = ""
    pid: int | None = None

    def to_dict(self) -> dict[str, Any]:
        """The record as plain JSON types."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ClipResult:
        """A record from :meth:`to_dict`'s output (unknown keys are ignored)."""
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in data.items() if k in names})


@dataclass
class BatchInfo:
    """The run a ``batch.json`` describes.

    Attributes:
        root: The root folder.
        backend: ``local`` (one clip after another in the driver) or ``ray``.
        ray_address: The address given (``local``, ``auto``, ``HOST:PORT``), if any.
        options: The fit options shared by every clip.
        started: When the run started (ISO 8601, UTC).
        wall_s: Seconds since then.
        finished: Whether every clip has a final status.
    """

    root: str
    backend: str = "local"
    ray_address: str | None = None
    options: dict[str, Any] = field(default_factory=dict)
    started: str = ""
    wall_s: float = 0.0
    finished: bool = False


def counts(results: Sequence[ClipResult]) -> dict[str, int]:
    """Clips per status (every status of :data:`STATUSES`, zeros included)."""
    return {s: sum(r.status == s for r in results) for s in STATUSES}


def batch_json(results: Sequence[ClipResult], info: BatchInfo) -> str:
    """``batch.json``'s text: the run, the counts and one record per clip."""
    data = {"format": BATCH_FORMAT, "version": BATCH_VERSION, "torchcap": __version__,
            **dataclasses.asdict(info), "counts": counts(results),
            "clips": [r.to_dict() for r in results]}
    return json.dumps(data, indent=1, default=str) + "\n"


def read_batch_json(text: str) -> list[ClipResult]:
    """The clip records of a ``batch.json`` (empty when it is not one)."""
    try:
        data = json.loads(text)
    except json.JSONDecodeError:
        return []
    if not isinstance(data, dict) or data.get("format") != BATCH_FORMAT:
        return []
    return [ClipResult.from_dict(c) for c in data.get("clips", []) if isinstance(c, dict)]


_CSS = """
body{font-family:system-ui,sans-serif;margin:2em;color:#222}
table{border-collapse:collapse}td,th{padding:.3em .7em;border-bottom:1px solid #ddd;
text-align:left;vertical-align:top}th{background:#f4f4f4}
.ok{color:#176f2c;font-weight:600}.failed{color:#b00020;font-weight:600}
.pending{color:#8a6d00;font-weight:600}.num{text-align:right}.small{font-size:85%;color:#555}
"""


def _seconds(value: float | None) -> str:
    return "" if value is None else f"{value:.1f} s"


def _row(r: ClipResult) -> str:
    e = html.escape
    href = quote(r.name) + "/report.html"
    link = (f'<a href="{href}">{e(r.name)}</a>' if r.status == "ok" else e(r.name))
    note = " (done before)" if r.reused else ""
    status = f'<span class="{e(r.status)}">{e(r.status)}</span>{note}'
    if r.error:
        status += f'<br><span class="small">{e(r.error)}</span>'
    parts = [f"{k} {r.timings[k]:.1f}" for k in TIMING_KEYS if k in r.timings and k != "total"]
    flagged = "" if r.flagged_frames is None else str(r.flagged_frames)
    frames = "" if r.frames is None else str(r.frames)
    return (f"<tr><td>{link}<br><span class=\"small\">{e(r.clip)}</span></td><td>{status}</td>"
            f"<td class=\"num\">{frames}</td><td class=\"num\">{flagged}</td>"
            f"<td class=\"num\">{_seconds(r.timings.get('total'))}</td>"
            f"<td class=\"small\">{e(', '.join(parts))}</td>"
            f"<td class=\"num\">{_seconds(r.wall_s)}</td></tr>")


def batch_html(results: Sequence[ClipResult], info: BatchInfo) -> str:
    """``batch.html``: one self-contained index page, a row per clip linking its report.

    Args:
        results: The clips' records.
        info: The run.

    Returns:
        The page (links are relative: ``<name>/report.html`` beside the page).
    """
    e = html.escape
    c = counts(results)
    state = "finished" if info.finished else "in progress (or interrupted)"
    head = (f"{len(results)} clips: {c['ok']} ok, {c['failed']} failed"
            + (f", {c['pending']} pending" if c["pending"] else "")
            + f"; {state}; backend {info.backend}"
            + (f" ({info.ray_address})" if info.ray_address else "")
            + f"; {info.wall_s:.1f} s wall time")
    rows = "\n".join(_row(r) for r in results)
    return (f"<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<title>torchcap batch: {e(info.root)}</title><style>{_CSS}</style></head><body>\n"
            f"<h1>torchcap batch</h1>\n<p>{e(info.root)}<br>{e(head)}<br>"
            f"<span class=\"small\">started {e(info.started)}, torchcap {e(__version__)}"
            f"</span></p>\n<table>\n<tr><th>clip</th><th>status</th><th>frames</th>"
            f"<th>flagged frames</th><th>fit time</th><th>stages (s)</th><th>wall</th></tr>\n"
            f"{rows}\n</table>\n</body></html>\n")


__all__ = ["BATCH_HTML_NAME", "BATCH_JSON_NAME", "BatchInfo", "ClipResult", "batch_html",
           "batch_json", "counts", "read_batch_json"]
