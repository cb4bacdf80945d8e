"""The HTML report of one ``torchcap fit`` output folder: one self-contained page.

:func:`render_report` reads those files of the folder that exist
(``detections.npz``, ``motion.npz``, ``silhouettes.npz``, ``surface.npz``,
``overlay.mp4``; docs/formats.md) and returns one HTML5 page:

* the run: input, frame size, fps, frames, template, stages, the time of each
  stage and part of the frame passes, the exports and the log messages
  (:class:`ReportInfo`);
* the frames each stage flagged and why (:func:`flagged_frames`), the frame
  numbers compressed into ranges (:func:`frame_ranges`);
* per-frame charts (inline SVG, :mod:`torchcap.report.svg`) of each stage's
  energies, the reprojection error and the silhouette IoU, the flagged frames
  shaded;
* a strip of overlay thumbnails (JPEG ``data:`` URIs);
* with ground truth, the scores (:class:`~torchcap.eval.sequence.EvalReport`).

Everything is inline (CSS in a ``<style>`` element, no script, no external
reference) and every text is escaped. A missing file leaves its section out; a
file that cannot be read is named in a note at the top. :func:`write_report`
writes the page to :data:`REPORT_NAME` in the folder.

Example:
    >>> frame_ranges([3, 4, 5, 9, 12, 13])
    '3-5, 9, 12, 13'
    >>> import tempfile
    >>> with tempfile.TemporaryDirectory() as folder:
    ...     page = render_report(folder, ReportInfo("clip.mp4", (64, 48), 30.0, 0, ("detect",),
    ...                                             {"total": 1.5}))
    >>> page.startswith("<!DOCTYPE html>"), "no frame flagged" in page
    (True, True)
"""

from __future__ import annotations

import base64
import math
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from html import escape
from pathlib import Path
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np

from torchcap._version import __version__
from torchcap.atomic import atomic_write_text
from torchcap.errors import InputFileError, ShapeError
from torchcap.report.svg import Series, line_chart, true_runs

if TYPE_CHECKING:
    from torchcap.eval.sequence import EvalReport

REPORT_NAME = "report.html"
"""The report's file name in the output folder."""

DETECTIONS, MOTION, SILHOUETTES, SURFACE, OVERLAY = (
    "detections.npz", "motion.npz", "silhouettes.npz", "surface.npz", "overlay.mp4")
THUMBNAILS = 8  # overlay frames shown
THUMB_WIDTH = 240  # pixels
MAX_RANGES = 40  # frame ranges listed per flag before "... more"
NUM_JOINTS = 16
DASH = "\u2013"  # shown for non-finite numbers

DETECT_MEANINGS = {
    "not_found": "nobody found, or nobody the landmark model accepts",
    "occluded": "somebody else covers where the subject should be",
    "rejected_identity": "people were found, none of them the subject",
}
SILHOUETTE_MEANINGS = {
    1: "model empty, previous silhouette reused",
    2: "model empty and no earlier silhouette: empty mask",
}
REFINE_MEANINGS = {
    "no_detection": "no detection; the batch pose kept",
    "no_silhouette": "empty silhouette; the batch pose kept",
    "outside": "the model is outside the image; the batch pose kept",
    "few_matches": "fewer outline matches than refine.min_matches; the batch pose kept",
    "diverged": "not finite, or the joints moved more than refine.max_shift_m; the batch pose kept",
}
SURFACE_MEANINGS = {
    "no_detection": "no detection; the previous frame's graph kept",
    "no_silhouette": "empty silhouette; the previous frame's graph kept",
    "outside": "the model is outside the image; the previous frame's graph kept",
    "few_matches": "too few outline matches; the previous frame's graph kept",
    "diverged": "diverged; the refined template with the identity graph",
}
_FRACTIONS = ("pck", "iou")  # score metrics in [0, 1]


@dataclass
class ReportInfo:
    """What the report says about the run, beside what the folder's files hold.

    Attributes:
        input_name: The input video file or image folder, as given.
        size: ``(W, H)`` of the frames, pixels.
        fps: Frame rate.
        num_frames: Frames of the clip.
        stages: The stages run, in pipeline order (e.g. ``("detect", "pose")``).
        timings: Seconds; keys are stage names, parts of the frame passes
            (``read``, ``render``, ``overlay``, ``write``, ...) and ``total``.
        template: The template's name (empty: not given).
        scores: The evaluation against ground truth, when there was some.
        exports: Output file name to a one-line note.
        messages: The run's one-line log messages.
        cache_used: The detections came from the cache.
        input_frames: What the input held: ``declared`` (the container's frame count
            or the image files), ``decoded``, ``unreadable`` (images skipped) and
            ``partial`` (fewer decoded than declared;
            :meth:`~torchcap.media.reader.FrameReader.input_frames`).
    """

    input_name: str
    size: tuple[int, int]
    fps: float
    num_frames: int
    stages: tuple[str, ...]
    timings: dict[str, float]
    template: str = ""
    scores: EvalReport | None = None
    exports: dict[str, str] = field(default_factory=dict)
    messages: list[str] = field(default_factory=list)
    cache_used: bool = False
    input_frames: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Flag:
    """The frames one stage flagged for one reason.

    Attributes:
        stage: The stage (``detect``, ``pose``, ``silhouette``, ``refine``, ``surface``).
        reason: Its reason or status name (e.g. ``not_found``, ``status 1``).
        meaning: What the reason means, in words.
        frames: The frame numbers, ascending.
    """

    stage: str
    reason: str
    meaning: str
    frames: tuple[int, ...]

    def line(self) -> str:
        """One line, e.g. ``"detect: not_found — 12 frames (3-14)"``."""
        n = len(self.frames)
        return (f"{self.stage}: {self.reason} \u2014 {n} frame{'s' if n != 1 else ''} "
                f"({frame_ranges(self.frames)})")


@dataclass
class _Outputs:
    """The arrays of the folder's files (None: absent or unreadable) and notes on them."""

    folder: Path
    detections: dict[str, np.ndarray] | None = None
    motion: dict[str, np.ndarray] | None = None
    silhouettes: dict[str, np.ndarray] | None = None
    surface: dict[str, np.ndarray] | None = None
    notes: list[str] = field(default_factory=list)


# ---------------------------------------------------------------- frame ranges and flags


def frame_ranges(frames: Iterable[int], max_ranges: int = MAX_RANGES) -> str:
    """Frame numbers compressed into ranges: runs of three or more as ``first-last``.

    Args:
        frames: Frame numbers, any order (duplicates are dropped).
        max_ranges: List at most this many ranges, then say how many more there are.

    Returns:
        E.g. ``"3-5, 9"``, ``"40, 41"``; ``""`` for no frame.

    Example:
        >>> frame_ranges([9, 3, 4, 5]), frame_ranges([40, 41]), frame_ranges(range(100), 1)
        ('3-5, 9', '40, 41', '0-99')
        >>> frame_ranges([0, 2, 4, 6], max_ranges=2)
        '0, 2, ... (2 more)'
    """
    values = sorted({int(f) for f in frames})
    if not values:
        return ""
    mask = np.zeros(values[-1] - values[0] + 1, dtype=bool)
    mask[np.asarray(values) - values[0]] = True
    parts: list[str] = []
    for a, b in true_runs(mask):
        a, b = a + values[0], b + values[0]
        parts += [f"{a}-{b}"] if b - a >= 2 else [str(f) for f in range(a, b + 1)]
    if len(parts) > max_ranges:
        return ", ".join(parts[:max_ranges]) + f", ... ({len(parts) - max_ranges} more)"
    return ", ".join(parts)


def _frames_of(mask: np.ndarray) -> tuple[int, ...]:
    return tuple(int(f) for f in np.flatnonzero(mask))


def _detect_reasons(det: dict[str, np.ndarray]) -> np.ndarray | None:
    """Per-frame reasons of ``detections.npz`` (derived from ``valid`` in older files)."""
    if "reason" in det and det["reason"].ndim == 1:
        return det["reason"].astype(str)
    if "valid" in det and det["valid"].ndim == 1:
        return np.where(det["valid"].astype(bool), "tracked", "not_found")
    return None


def _detect_flags(det: dict[str, np.ndarray]) -> list[Flag]:
    reasons = _detect_reasons(det)
    if reasons is None:
        return []
    return [Flag("detect", r, DETECT_MEANINGS.get(r, ""), _frames_of(reasons == r))
            for r in dict.fromkeys(reasons.tolist()) if r != "tracked"]


def _pose_flags(motion: dict[str, np.ndarray], detected: np.ndarray | None) -> list[Flag]:
    """Frames without a pose that the detect stage did not flag already."""
    valid = _vector(motion, "valid")
    if valid is None:
        return []
    bad = ~valid.astype(bool)
    if detected is not None and len(detected) == len(bad):
        bad &= detected
    if not bad.any():
        return []
    return [Flag("pose", "no_pose", "no pose for the frame (motion.npz valid is False)",
                 _frames_of(bad))]


def _code_flags(stage: str, codes: np.ndarray | None, names: np.ndarray | None,
                meanings: dict[Any, str], by_name: bool) -> list[Flag]:
    """One flag per non-zero status code (0 is the stage's success)."""
    if codes is None:
        return []
    status = codes.astype(np.int64)
    labels = [str(s) for s in names.tolist()] if names is not None and names.ndim == 1 else []
    out = []
    for code in sorted(set(status.tolist()) - {0}):
        name = labels[code] if 0 <= code < len(labels) else f"status {code}"
        meaning = meanings.get(name if by_name else code, "")
        out.append(Flag(stage, name, meaning, _frames_of(status == code)))
    return out


def _flags(out: _Outputs) -> list[Flag]:
    flags: list[Flag] = []
    detected = None
    if out.detections is not None:
        flags += _detect_flags(out.detections)
        reasons = _detect_reasons(out.detections)
        detected = None if reasons is None else reasons == "tracked"
    if out.motion is not None:
        flags += _pose_flags(out.motion, detected)
    if out.silhouettes is not None:
        flags += _code_flags("silhouette", _vector(out.silhouettes, "status"), None,
                             SILHOUETTE_MEANINGS, by_name=False)
    if out.motion is not None:
        flags += _code_flags("refine", _vector(out.motion, "refine_status"),
                             out.motion.get("refine_status_names"), REFINE_MEANINGS, by_name=True)
    if out.surface is not None:
        flags += _code_flags("surface", _vector(out.surface, "status"),
                             out.surface.get("status_names"), SURFACE_MEANINGS, by_name=True)
    return flags


def flagged_frames(folder: str | os.PathLike[str]) -> list[Flag]:
    """The frames each stage of a ``torchcap fit`` output folder flagged, and why.

    ``detections.npz``: one flag per ``reason`` other than ``tracked`` (files without
    ``reason``: ``not_found`` where not ``valid``); ``motion.npz``: ``no_pose`` where
    ``valid`` is False and the detections did not flag the frame already;
    ``silhouettes.npz``: one flag per ``status`` code other than 0; ``motion.npz``'s
    ``refine_status`` and ``surface.npz``'s ``status``: one flag per code other than 0,
    named by ``refine_status_names`` / ``status_names``.

    Args:
        folder: The output folder.

    Returns:
        The flags in pipeline order (empty when no frame was flagged).

    Raises:
        InputFileError: If ``folder`` is not a folder.
    """
    return _flags(_load_outputs(Path(folder)))


# ---------------------------------------------------------------- reading the folder


def _read_npz(path: Path, notes: list[str]) -> dict[str, np.ndarray] | None:
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except Exception as exc:  # numpy raises many types on a corrupt or foreign file
        notes.append(f"{path.name}: cannot be read ({type(exc).__name__}: "
                     f"{' '.join(str(exc).split())}); its sections are left out")
        return None


def _load_outputs(folder: Path) -> _Outputs:
    if not folder.is_dir():
        raise InputFileError(f"report: {folder} is not a folder; pass the output folder of "
                             "torchcap fit")
    out = _Outputs(folder=folder)
    out.detections = _read_npz(folder / DETECTIONS, out.notes)
    out.motion = _read_npz(folder / MOTION, out.notes)
    out.silhouettes = _read_npz(folder / SILHOUETTES, out.notes)
    out.surface = _read_npz(folder / SURFACE, out.notes)
    return out


def _vector(data: dict[str, np.ndarray] | None, key: str) -> np.ndarray | None:
    """``data[key]`` as a float64 ``(N,)`` array; None when absent or not 1-D numbers."""
    if data is None or key not in data:
        return None
    a = data[key]
    if a.ndim != 1 or not (np.issubdtype(a.dtype, np.number) or a.dtype == np.bool_):
        return None
    return a.astype(np.float64)


def _points(data: dict[str, np.ndarray] | None, key: str) -> np.ndarray | None:
    """``data[key]`` as float64 ``(N, 16, 2)``; None when absent or another shape."""
    if data is None or key not in data:
        return None
    a = data[key]
    if a.shape[1:] != (NUM_JOINTS, 2) or not np.issubdtype(a.dtype, np.number):
        return None
    return a.astype(np.float64)


def reprojection_error(detected: np.ndarray, predicted: np.ndarray,
                       valid: np.ndarray | None = None) -> np.ndarray:
    """Per-frame mean distance between detected and predicted 2D joints.

    Args:
        detected: ``(N, 16, 2)`` pixels (``detections.npz`` ``joints2d``; NaN where missing).
        predicted: ``(N, 16, 2)`` pixels (``motion.npz`` ``detector_joints2d``).
        valid: ``(N,)`` bools; frames where False are NaN.

    Returns:
        ``(N,)`` float64 pixels, the mean over the joints with finite values on both
        sides (NaN where there is none).

    Raises:
        ShapeError: If the shapes differ.

    Example:
        >>> d = np.zeros((2, 16, 2)); p = d + [3.0, 4.0]
        >>> reprojection_error(d, p, np.array([True, False])).tolist()
        [5.0, nan]
    """
    if detected.shape != predicted.shape or (valid is not None
                                             and valid.shape != detected.shape[:1]):
        raise ShapeError(f"reprojection_error: shapes {detected.shape}, {predicted.shape} and "
                         f"{None if valid is None else valid.shape} differ; expected (N, 16, 2) "
                         "twice and (N,)")
    dist = np.linalg.norm(detected - predicted, axis=-1)
    ok = np.isfinite(dist)
    count = ok.sum(axis=1)
    with np.errstate(invalid="ignore"):
        err = np.where(ok, dist, 0.0).sum(axis=1) / count
    err[count == 0] = np.nan
    if valid is not None:
        err[~valid.astype(bool)] = np.nan
    return err


# ---------------------------------------------------------------- formatting


def _num(value: float | None, spec: str = ".4g") -> str:
    """A number for the page; ``–`` when it is missing or not finite."""
    if value is None or not math.isfinite(float(value)):
        return DASH
    return format(float(value), spec)


def _table(head: Sequence[str], rows: Sequence[Sequence[str]], numeric: Sequence[int] = (),
           cls: str = "") -> str:
    """A table of already escaped cells; columns in ``numeric`` are right-aligned."""
    th = "".join(f'<th{" class=num" if k in numeric else ""}>{h}</th>'
                 for k, h in enumerate(head))
    body = "".join("<tr>" + "".join(f'<td{" class=num" if k in numeric else ""}>{c}</td>'
                                    for k, c in enumerate(r)) + "</tr>\n" for r in rows)
    return (f'<table{f" class={cls}" if cls else ""}><thead><tr>{th}</tr></thead>'
            f"<tbody>\n{body}</tbody></table>")


def _section(ident: str, title: str, body: str) -> str:
    return f'<section id="{ident}">\n<h2>{escape(title)}</h2>\n{body}\n</section>'


def _charts(svgs: Sequence[str]) -> str:
    return '<div class="charts">\n' + "\n".join(f"<figure>{s}</figure>" for s in svgs) + "\n</div>"


# ---------------------------------------------------------------- the header


def _timing_order(info: ReportInfo) -> list[str]:
    keys = [k for k in info.stages if k in info.timings]
    keys += [k for k in info.timings if k not in keys and k != "total"]
    return keys + (["total"] if "total" in info.timings else [])


def _timings_table(info: ReportInfo) -> str:
    if not info.timings:
        return "<p>No timings recorded.</p>"
    total = info.timings.get("total", math.nan)
    rows = []
    for key in _timing_order(info):
        sec = float(info.timings[key])
        kind = "stage" if key in info.stages else ("run" if key == "total" else "part")
        fps = info.num_frames / sec if sec > 0 else math.nan
        share = 100.0 * sec / total if total > 0 else math.nan
        rows.append([escape(key), kind, _num(sec, ".2f"), _num(fps, ".1f"),
                     _num(share, ".0f") + ("%" if math.isfinite(share) else "")])
    return _table(["timing", "kind", "seconds", "frames/s", "share of total"], rows,
                  numeric=(2, 3, 4), cls="timings")


def _valid_count(out: _Outputs) -> str:
    valid = _vector(out.motion, "valid")
    if valid is None:
        return ""
    return f"<tr><th>frames with a pose</th><td>{int(valid.sum())} of {len(valid)}</td></tr>"


def _run_section(info: ReportInfo, out: _Outputs) -> str:
    w, h = info.size
    rows = [("input", info.input_name), ("output folder", out.folder.name),
            ("frame size", f"{w} \u00d7 {h} px"), ("fps", _num(info.fps, ".3g")),
            ("frames", str(info.num_frames)), ("template", info.template or DASH),
            ("stages", ", ".join(info.stages) or DASH),
            ("detections", "from the cache" if info.cache_used else "computed in this run")]
    if info.input_frames.get("partial"):
        f = info.input_frames
        skipped = f.get("unreadable") or []
        rows.insert(5, ("input frames", f"{f.get('decoded')} decoded of {f.get('declared')} "
                        + (f"({len(skipped)} unreadable images skipped)" if skipped
                           else "declared by the container (truncated or corrupt)")))
    facts = "".join(f"<tr><th>{escape(k)}</th><td>{escape(v)}</td></tr>" for k, v in rows)
    parts = [f'<table class="facts">{facts}{_valid_count(out)}</table>',
             "<h3>Timings</h3>", _timings_table(info)]
    if info.exports:
        parts += ["<h3>Exports</h3>",
                  _table(["file", "note"], [[f"<code>{escape(k)}</code>", escape(v)]
                                            for k, v in info.exports.items()], cls="exports")]
    parts += [_messages(info.messages)]
    return _section("run", "Run", "\n".join(parts))


def _messages(messages: Sequence[str]) -> str:
    if not messages:
        return "<p>No log messages.</p>"
    items = "".join(f"<li>{escape(m)}</li>" for m in messages)
    return (f'<details class="log"><summary>Log ({len(messages)} message'
            f'{"s" if len(messages) != 1 else ""})</summary><ol>{items}</ol></details>')


# ---------------------------------------------------------------- flagged frames


def _flagged_section(flags: Sequence[Flag]) -> str:
    if not flags:
        return _section("flagged", "Frames flagged", '<p class="ok">no frame flagged</p>')
    rows = [[escape(f.stage), f"<code>{escape(f.reason)}</code>", escape(f.meaning or DASH),
             str(len(f.frames)), escape(frame_ranges(f.frames))] for f in flags]
    body = ("<p>Frames a stage could not handle normally, by stage and reason; the charts "
            "below shade them.</p>\n"
            + _table(["stage", "reason", "what it means", "frames", "frame numbers"], rows,
                     numeric=(3,), cls="flags"))
    return _section("flagged", "Frames flagged", body)


# ---------------------------------------------------------------- charts of the stages


def _log_scale(values: Sequence[np.ndarray]) -> bool:
    """A log axis when every finite value is positive and they span more than 3 decades."""
    fin = np.concatenate([v[np.isfinite(v)] for v in values])
    return bool(len(fin)) and bool(fin.min() > 0) and float(fin.max() / fin.min()) > 1e3


def _energy_chart(title: str, series: list[Series], ylabel: str,
                  bands: list[tuple[int, int]], band_label: str) -> str:
    log = _log_scale([s.values for s in series])
    return line_chart(series, title=title + (" (log scale)" if log else ""), ylabel=ylabel,
                      bands=bands, band_label=band_label, log_y=log)


def _masked(values: np.ndarray, bad: np.ndarray | None) -> np.ndarray:
    """``values`` with NaN where ``bad`` (same length) is True."""
    if bad is None or len(bad) != len(values):
        return values
    return np.where(bad, np.nan, values)


def _no_pose(out: _Outputs) -> np.ndarray | None:
    """Frames without a pose: ``motion.npz`` not ``valid``, or the detections flag them."""
    valid = _vector(out.motion, "valid")
    bad = None if valid is None else valid == 0
    reasons = _detect_reasons(out.detections) if out.detections is not None else None
    if reasons is not None:
        undetected = reasons != "tracked"
        bad = undetected if bad is None or len(bad) != len(undetected) else bad | undetected
    return bad


def _runs(mask: np.ndarray | None) -> list[tuple[int, int]]:
    return [] if mask is None else true_runs(mask)


def _pose_section(out: _Outputs) -> str:
    motion = out.motion or {}
    bad = _no_pose(out)
    bands = _runs(bad)
    use3d = _vector(motion, "use3d")
    energies = [("e2d", "E2d: 2D joint energy", "px\u00b2", None),
                ("e3d", "E3d: 3D joint energy", "m\u00b2", None if use3d is None else use3d == 0),
                ("ed", "Ed: smoothness energy (weighted DCT residual)", "", None)]
    svgs = []
    for key, title, unit, extra in energies:
        values = _vector(motion, key)
        if values is not None:
            values = _masked(_masked(values, bad), extra)
            svgs.append(_energy_chart(title, [Series(key, values)], unit, bands, "no pose"))
    err = _reprojection(out, bad)
    if err is not None:
        svgs.append(line_chart([Series("error", err)], title="reprojection error (mean over "
                               "16 joints)", ylabel="px", bands=bands, band_label="no pose"))
    if not svgs:
        return ""
    note = ("<p>The batch pose stage's energies per frame; frames without a pose are shaded and "
            "left out (E3d also where the frame's 3D detection failed the PCK test). The "
            "reprojection error is the distance between the detected 2D joints "
            "(<code>detections.npz</code>) and the fit's prediction of them "
            "(<code>detector_joints2d</code>).</p>")
    return _section("plots-pose", "Pose", note + _charts(svgs))


def _reprojection(out: _Outputs, bad: np.ndarray | None) -> np.ndarray | None:
    detected = _points(out.detections, "joints2d")
    predicted = _points(out.motion, "detector_joints2d")
    if detected is None or predicted is None or detected.shape != predicted.shape:
        return None
    valid = None if bad is None or len(bad) != len(detected) else ~bad
    return reprojection_error(detected, predicted, valid)


def _silhouette_section(out: _Outputs) -> str:
    iou = _vector(out.silhouettes, "model_iou")
    if iou is None:
        return ""
    status = _vector(out.silhouettes, "status")
    svg = line_chart([Series("IoU", iou)], title="silhouette IoU: model vs extracted silhouette",
                     ylabel="IoU", y_limits=(0.0, 1.0), bands=_runs(None if status is None
                                                                    else status != 0),
                     band_label="status \u2260 0 (model empty)")
    return _section("plots-silhouette", "Silhouette", _charts([svg]))


def _refine_section(out: _Outputs) -> str:
    cost = _vector(out.motion, "refine_cost")
    batch = _vector(out.motion, "refine_cost_batch")
    if cost is None and batch is None:
        return ""
    status = _vector(out.motion, "refine_status")
    kept = None if status is None else status != 0
    series = []
    if cost is not None:
        series.append(Series("refined pose (last round)", _masked(cost, kept)))
    if batch is not None:
        series.append(Series("batch pose (first round)", batch))
    svg = _energy_chart("refinement: mean squared point-to-line distance", series, "px\u00b2",
                        _runs(kept), "batch pose kept")
    note = "<p>Frames where the batch pose was kept are shaded (their refined cost is 0).</p>"
    return _section("plots-refine", "Refinement", note + _charts([svg]))


def _surface_section(out: _Outputs) -> str:
    surface = out.surface or {}
    cost, start, arap = (_vector(surface, k) for k in ("cost", "cost_start", "arap"))
    if cost is None and start is None and arap is None:
        return ""
    status = _vector(surface, "status")
    kept = None if status is None else status != 0
    bands, svgs = _runs(kept), []
    series = []
    if cost is not None:
        series.append(Series("final surface (last round)", _masked(cost, kept)))
    if start is not None:
        series.append(Series("starting surface (first round)", start))
    if series:
        svgs.append(_energy_chart("surface: mean squared point-to-line distance", series,
                                  "px\u00b2", bands, "not surfaced"))
    if arap is not None:
        svgs.append(_energy_chart("surface: E_arap of the graph", [Series("arap", arap)],
                                  "m\u00b2", bands, "not surfaced"))
    return _section("plots-surface", "Surface", _charts(svgs))


# ---------------------------------------------------------------- overlay thumbnails


def overlay_thumbnails(path: str | os.PathLike[str], count: int = THUMBNAILS,
                       width: int = THUMB_WIDTH) -> list[tuple[int, str]]:
    """About ``count`` evenly spaced frames of a video as small JPEG ``data:`` URIs.

    Args:
        path: The video (``overlay.mp4``).
        count: Frames to take (fewer when the video is shorter).
        width: Width of the thumbnails in pixels (the height keeps the aspect).

    Returns:
        ``(frame number, "data:image/jpeg;base64,...")`` pairs; empty when OpenCV
        cannot open the file or decodes no frame.
    """
    cap = cv2.VideoCapture(str(path))
    try:
        if not cap.isOpened():
            return []
        total = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        if total <= 0:
            return []
        wanted = set(np.unique(np.linspace(0, total - 1, min(count, total)).round()).astype(int)
                     .tolist())
        out = []
        for k in range(max(wanted) + 1):  # decode in order: seeking is not exact in every codec
            if k not in wanted:
                if not cap.grab():
                    break
                continue
            ok, frame = cap.read()
            if not ok:
                break
            out.append((k, _jpeg_uri(frame, width)))
        return out
    finally:
        cap.release()


def _jpeg_uri(frame: np.ndarray, width: int) -> str:
    h, w = frame.shape[:2]
    small = cv2.resize(frame, (width, max(1, round(h * width / w))), interpolation=cv2.INTER_AREA)
    ok, buf = cv2.imencode(".jpg", small, [cv2.IMWRITE_JPEG_QUALITY, 80])
    if not ok:
        raise InputFileError("report: OpenCV cannot encode a JPEG thumbnail")
    return "data:image/jpeg;base64," + base64.b64encode(buf.tobytes()).decode("ascii")


def _overlay_section(folder: Path) -> str:
    path = folder / OVERLAY
    if not path.is_file():
        return _section("overlay", "Overlay", f"<p>No overlay video (<code>{OVERLAY}</code>) "
                                              "in this folder.</p>")
    thumbs = overlay_thumbnails(path)
    if not thumbs:
        return _section("overlay", "Overlay", f"<p><code>{OVERLAY}</code> could not be "
                                              "decoded.</p>")
    figures = "".join(f'<figure><img src="{uri}" alt="overlay, frame {k}" width="{THUMB_WIDTH}">'
                      f"<figcaption>frame {k}</figcaption></figure>" for k, uri in thumbs)
    return _section("overlay", "Overlay", f'<div class="thumbs">{figures}</div>')


# ---------------------------------------------------------------- scores


def _scores_section(scores: EvalReport | None) -> str:
    if scores is None:
        return ""
    summary = scores.summary
    rows = [[f"<code>{escape(name)}</code>", escape(str(s["unit"])), _num(s["mean"]),
             _num(s["median"]), str(s["count"])] for name, s in summary.items()]
    parts = [_table(["metric", "unit", "mean", "median", "count"], rows, numeric=(2, 3, 4),
                    cls="scores")]
    svgs = []
    for name, values in scores.per_frame.items():
        v = np.asarray(values, dtype=np.float64)
        mean = float(summary[name]["mean"])
        series = [Series(name, v), Series("mean", np.full(len(v), mean), colour="#d62728",
                                          dashed=True)]
        svgs.append(line_chart(series, title=f"{name} per frame", ylabel=str(summary[name]["unit"]),
                               y_limits=(0.0, 1.0) if name in _FRACTIONS else None))
    if svgs:
        parts.append(_charts(svgs))
    parts += [f'<p class="warn">{escape(w)}</p>' for w in scores.warnings]
    return _section("scores", "Scores against ground truth", "\n".join(parts))


# ---------------------------------------------------------------- the page

CSS = """
:root { color-scheme: light; }
body { font: 14px/1.45 system-ui, -apple-system, "Segoe UI", Helvetica, Arial, sans-serif;
  color: #222; background: #f6f7f9; margin: 0; }
main { max-width: 1180px; margin: 0 auto; padding: 16px 24px 48px; background: #fff;
  min-height: 100vh; box-sizing: border-box; }
h1 { font-size: 22px; margin: 8px 0 4px; word-break: break-all; }
h2 { font-size: 18px; margin: 28px 0 8px; padding-bottom: 4px; border-bottom: 1px solid #ddd; }
h3 { font-size: 15px; margin: 18px 0 6px; }
nav { font-size: 13px; margin: 4px 0 12px; }
nav a { margin-right: 14px; color: #1f5fa6; text-decoration: none; }
table { border-collapse: collapse; margin: 6px 0; font-size: 13px; }
th, td { border: 1px solid #d9dce1; padding: 4px 9px; text-align: left; vertical-align: top; }
thead th { background: #eef1f5; }
tbody tr:nth-child(even) td { background: #fafbfc; }
table.facts th { background: #f3f5f8; font-weight: 600; width: 11em; }
td.num, th.num { text-align: right; font-variant-numeric: tabular-nums; }
table.flags td:last-child { max-width: 480px; word-break: break-word; }
code { font-size: 12px; }
.charts { display: grid; grid-template-columns: repeat(auto-fill, minmax(500px, 1fr));
  gap: 10px; }
figure { margin: 0; }
.charts figure { border: 1px solid #e4e6ea; padding: 4px; background: #fff; }
svg.chart { display: block; width: 100%; height: auto; }
.thumbs { display: flex; flex-wrap: wrap; gap: 10px; }
.thumbs figure { text-align: center; font-size: 12px; color: #555; }
.thumbs img { display: block; border: 1px solid #ccc; max-width: 100%; height: auto; }
details.log { margin: 10px 0; }
details.log ol { font: 12px/1.4 ui-monospace, Menlo, Consolas, monospace; margin: 6px 0;
  padding-left: 3.2em; }
p.ok { color: #1b7a35; font-weight: 600; }
p.warn { color: #9a4b00; }
footer { margin-top: 32px; font-size: 12px; color: #777; }
"""


def _nav(sections: Sequence[str]) -> str:
    links = []
    for s in sections:
        start = s.find('id="') + 4
        ident = s[start:s.index('"', start)]
        title = s[s.index("<h2>") + 4:s.index("</h2>")]
        links.append(f'<a href="#{ident}">{title}</a>')
    return "<nav>" + "".join(links) + "</nav>"


def render_report(folder: str | os.PathLike[str], info: ReportInfo) -> str:
    """The report of the output folder ``folder`` as one self-contained HTML string.

    Args:
        folder: A ``torchcap fit`` output folder; any of its files may be missing.
        info: What the run knows beside the files (input, timings, exports, log, scores).

    Returns:
        The HTML5 page (UTF-8 text; no script, no external reference).

    Raises:
        InputFileError: If ``folder`` is not a folder.
    """
    out = _load_outputs(Path(folder))
    sections = [_run_section(info, out), _flagged_section(_flags(out)), _pose_section(out),
                _silhouette_section(out), _refine_section(out), _surface_section(out),
                _overlay_section(out.folder), _scores_section(info.scores)]
    sections = [s for s in sections if s]
    notes = "".join(f'<p class="warn">{escape(n)}</p>' for n in out.notes)
    title = f"torchcap report: {info.input_name}"
    return "\n".join([
        "<!DOCTYPE html>", '<html lang="en">', "<head>", '<meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        f"<title>{escape(title)}</title>", f"<style>{CSS}</style>", "</head>", "<body>", "<main>",
        f"<h1>{escape(title)}</h1>", _nav(sections), notes, *sections,
        f"<footer>Written by torchcap {escape(__version__)}.</footer>",
        "</main>", "</body>", "</html>", ""])


def write_report(folder: str | os.PathLike[str], info: ReportInfo) -> Path:
    """Write :func:`render_report` of ``folder`` to ``folder/report.html`` atomically.

    Args:
        folder: The output folder.
        info: See :func:`render_report`.

    Returns:
        The path written.

    Raises:
        InputFileError: If ``folder`` is not a folder.
    """
    target = Path(folder) / REPORT_NAME
    atomic_write_text(target, render_report(folder, info))
    return target


__all__ = ["REPORT_NAME", "Flag", "ReportInfo", "flagged_frames", "frame_ranges",
           "overlay_thumbnails", "render_report", "reprojection_error", "write_report"]
