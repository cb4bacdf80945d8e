"""Small charts drawn with OpenCV: line charts, bar charts, panels, PNG files.

No plotting library is needed: :func:`line_chart` and :func:`bar_chart` draw
onto a white BGR image with axes, round tick values (:func:`nice_ticks`),
tick labels and a title, and return a :class:`Chart` whose :class:`Axes` maps
data coordinates to pixels (so tests can find the drawn data).
:func:`write_report_plots` draws the plots of ``torchcap eval``.

Example:
    >>> import numpy as np
    >>> chart = line_chart(np.full(20, 5.0), title="error (mm)")
    >>> chart.image.shape
    (260, 900, 3)
    >>> nice_ticks(0.0, 5.3).tolist()
    [0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0]
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

from torchcap.atomic import atomic_path
from torchcap.errors import InputFileError

if TYPE_CHECKING:
    from torchcap.eval.sequence import EvalReport

Colour = tuple[int, int, int]  # BGR

WHITE: Colour = (255, 255, 255)
BLACK: Colour = (0, 0, 0)
GRID: Colour = (225, 225, 225)
TEXT: Colour = (40, 40, 40)
BLUE: Colour = (180, 119, 31)  # the data colour
RED: Colour = (40, 39, 214)  # reference lines (means)

FONT = cv2.FONT_HERSHEY_SIMPLEX
FONT_SCALE = 0.45
TITLE_SCALE = 0.55
_FRACTIONS = ("pck", "iou")  # metrics in [0, 1]: a fixed 0..1 axis


@dataclass(frozen=True)
class Axes:
    """The plotting area of a chart, in pixels, and the data ranges it spans.

    Attributes:
        left: First pixel column of the area.
        top: First pixel row.
        right: Last pixel column.
        bottom: Last pixel row.
        x_range: Data ``(x at left, x at right)``.
        y_range: Data ``(y at bottom, y at top)``.
    """

    left: int
    top: int
    right: int
    bottom: int
    x_range: tuple[float, float]
    y_range: tuple[float, float]

    def to_pixel(
        self, x: np.ndarray | float, y: np.ndarray | float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Data coordinates to (fractional) pixel columns and rows.

        Args:
            x: Data x, any shape.
            y: Data y, broadcastable with ``x``.

        Returns:
            ``(columns, rows)`` as float arrays.
        """
        (x0, x1), (y0, y1) = self.x_range, self.y_range
        fx = (np.asarray(x, dtype=np.float64) - x0) / (x1 - x0)
        fy = (np.asarray(y, dtype=np.float64) - y0) / (y1 - y0)
        cols = self.left + fx * (self.right - self.left)
        return cols, self.bottom - fy * (self.bottom - self.top)


@dataclass
class Chart:
    """A drawn chart.

    Attributes:
        image: ``(H, W, 3)`` uint8 BGR.
        axes: Where the data went.
    """

    image: np.ndarray
    axes: Axes


def nice_ticks(lo: float, hi: float, max_ticks: int = 7, integer: bool = False) -> np.ndarray:
    """Round tick values (steps of 1, 2, 2.5 or 5 times a power of ten) covering ``[lo, hi]``.

    Args:
        lo: Smallest value to cover.
        hi: Largest value to cover.
        max_ticks: At most this many ticks (at least 2).
        integer: Only whole-number steps (e.g. frame indices).

    Returns:
        Ascending ticks ``(K,)``; the first is ``<= lo`` and the last ``>= hi``.
    """
    if not (math.isfinite(lo) and math.isfinite(hi)):
        lo, hi = 0.0, 1.0
    if hi < lo:
        lo, hi = hi, lo
    if hi - lo <= 1e-12 * max(1.0, abs(hi)):
        pad = 1.0 if lo == 0 else 0.5 * abs(lo)
        lo, hi = lo - pad, hi + pad
    raw = (hi - lo) / max(max_ticks - 1, 1)
    mag = 10.0 ** math.floor(math.log10(raw))
    mults = (1.0, 2.0, 5.0, 10.0) if integer and mag <= 1.0 else (1.0, 2.0, 2.5, 5.0, 10.0)
    while True:  # a rounded range can need one tick more than raw promises: widen the step
        step = next(m * mag for m in mults if m * mag >= raw * (1 - 1e-9))
        if integer:
            step = max(step, 1.0)
        start, stop = math.floor(lo / step + 1e-9), math.ceil(hi / step - 1e-9)
        if stop - start + 1 <= max(max_ticks, 2):
            break
        raw = step * 1.0001
    ticks = np.arange(start, stop + 1, dtype=np.float64) * step
    return np.round(ticks, 10) + 0.0  # + 0.0 turns -0.0 into 0.0


def _tick_label(value: float, step: float) -> str:
    decimals = max(0, -math.floor(math.log10(step) + 1e-9)) if step > 0 else 0
    if step * 10 ** decimals % 1 > 1e-6:  # steps of 2.5 x 10^k need one digit more
        decimals += 1
    return f"{value:.{decimals}f}"


def _text(img: np.ndarray, text: str, org: tuple[int, int], scale: float = FONT_SCALE,
          colour: Colour = TEXT, align: str = "left", valign: str = "baseline") -> None:
    (w, h), _ = cv2.getTextSize(text, FONT, scale, 1)
    x, y = org
    x -= {"left": 0, "center": w // 2, "right": w}[align]
    y += {"baseline": 0, "middle": h // 2, "top": h}[valign]
    cv2.putText(img, text, (int(x), int(y)), FONT, scale, colour, 1, cv2.LINE_AA)


def _vertical_text(img: np.ndarray, text: str, centre: tuple[int, int]) -> None:
    (w, h), base = cv2.getTextSize(text, FONT, FONT_SCALE, 1)
    flat = np.full((h + base + 2, w + 2, 3), 255, dtype=np.uint8)
    cv2.putText(flat, text, (1, h + 1), FONT, FONT_SCALE, TEXT, 1, cv2.LINE_AA)
    patch = np.asarray(cv2.rotate(flat, cv2.ROTATE_90_COUNTERCLOCKWISE))[: img.shape[0],
                                                                          : img.shape[1]]
    ph, pw = patch.shape[:2]
    r0 = max(0, min(img.shape[0] - ph, centre[1] - ph // 2))
    c0 = max(0, min(img.shape[1] - pw, centre[0] - pw // 2))
    region = img[r0:r0 + ph, c0:c0 + pw]
    np.minimum(region, patch, out=region)


def _label_width(labels: Sequence[str]) -> int:
    return max((cv2.getTextSize(t, FONT, FONT_SCALE, 1)[0][0] for t in labels), default=0)


def _dashed_hline(img: np.ndarray, row: int, left: int, right: int, colour: Colour) -> None:
    starts = np.arange(left, right, 12)
    segs = [np.array([[s, row], [min(s + 7, right), row]], dtype=np.int32) for s in starts]
    cv2.polylines(img, segs, False, colour, 2, cv2.LINE_8)


def _frame(img: np.ndarray, ax: Axes, xticks: np.ndarray | None, yticks: np.ndarray | None,
           title: str, xlabel: str, ylabel: str) -> None:
    """Grid, axis box, ticks, labels and title around ``ax``."""
    if yticks is not None:
        step = float(yticks[1] - yticks[0]) if len(yticks) > 1 else 1.0
        _, rows = ax.to_pixel(np.zeros_like(yticks), yticks)
        for t, r in zip(yticks, np.round(rows).astype(int), strict=True):
            cv2.line(img, (ax.left, int(r)), (ax.right, int(r)), GRID, 1)
            cv2.line(img, (ax.left - 4, int(r)), (ax.left, int(r)), BLACK, 1)
            _text(img, _tick_label(float(t), step), (ax.left - 7, int(r)), align="right",
                  valign="middle")
    if xticks is not None:
        step = float(xticks[1] - xticks[0]) if len(xticks) > 1 else 1.0
        cols, _ = ax.to_pixel(xticks, np.zeros_like(xticks))
        for t, c in zip(xticks, np.round(cols).astype(int), strict=True):
            cv2.line(img, (int(c), ax.top), (int(c), ax.bottom), GRID, 1)
            cv2.line(img, (int(c), ax.bottom), (int(c), ax.bottom + 4), BLACK, 1)
            _text(img, _tick_label(float(t), step), (int(c), ax.bottom + 8), align="center",
                  valign="top")
    cv2.rectangle(img, (ax.left, ax.top), (ax.right, ax.bottom), BLACK, 1)
    _text(img, title, (img.shape[1] // 2, 8), scale=TITLE_SCALE, colour=BLACK, align="center",
          valign="top")
    if xlabel:
        _text(img, xlabel, ((ax.left + ax.right) // 2, img.shape[0] - 6), align="center")
    if ylabel:
        _vertical_text(img, ylabel, (10, (ax.top + ax.bottom) // 2))


def _finite_runs(cols: np.ndarray, rows: np.ndarray) -> list[np.ndarray]:
    """Polylines ``(K, 1, 2)`` int32 of the consecutive finite points."""
    ok = np.isfinite(cols) & np.isfinite(rows)
    pts = np.stack([np.round(np.where(ok, cols, 0)), np.round(np.where(ok, rows, 0))], axis=-1)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], ok.astype(np.int8), [0]])))
    return [pts[a:b].astype(np.int32).reshape(-1, 1, 2) for a, b in zip(edges[::2], edges[1::2],
                                                                       strict=True)]


def line_chart(
    y: np.ndarray,
    x: np.ndarray | None = None,
    *,
    title: str = "",
    xlabel: str = "",
    ylabel: str = "",
    size: tuple[int, int] = (900, 260),
    colour: Colour = BLUE,
    hline: float | None = None,
    hline_label: str = "mean",
    include_zero: bool = True,
    y_limits: tuple[float, float] | None = None,
    integer_x: bool = True,
) -> Chart:
    """A line chart of one series; NaN values leave gaps.

    Args:
        y: Values ``(N,)``.
        x: Positions ``(N,)`` (default: ``0 .. N - 1``, e.g. frame indices).
        title: Text above the chart (e.g. the metric and its unit).
        xlabel: Text below the x axis.
        ylabel: Text beside the y axis (drawn vertically).
        size: ``(width, height)`` of the image in pixels.
        colour: BGR colour of the line.
        hline: Optional reference value drawn as a dashed red line (e.g. the mean).
        hline_label: Legend text of ``hline`` (its value is appended).
        include_zero: Start the y axis at zero (or below) as for errors.
        y_limits: Fixed ``(low, high)`` of the y axis (e.g. ``(0, 1)`` for fractions),
            widened to round ticks; values outside are clipped to the plotting area.
        integer_x: Whole-number x ticks.

    Returns:
        The chart; ``chart.axes`` maps data to pixels.
    """
    yv = np.asarray(y, dtype=np.float64).ravel()
    xv = np.arange(len(yv), dtype=np.float64) if x is None else np.asarray(x, np.float64).ravel()
    w, h = size
    img = np.full((h, w, 3), 255, dtype=np.uint8)
    fin = yv[np.isfinite(yv)]
    ref = [hline] if hline is not None and math.isfinite(hline) else []
    lo = min([*fin.tolist(), *ref], default=0.0)
    hi = max([*fin.tolist(), *ref], default=1.0)
    if include_zero:
        lo = min(lo, 0.0)
    lo, hi = (lo, hi + 0.04 * (hi - lo)) if y_limits is None else y_limits
    yticks = nice_ticks(lo, hi, max_ticks=max(3, h // 45))
    xlo, xhi = (float(xv.min()), float(xv.max())) if len(xv) else (0.0, 1.0)
    if xhi <= xlo:
        xhi = xlo + 1.0
    xticks = nice_ticks(xlo, xhi, max_ticks=max(3, w // 90), integer=integer_x)
    xticks = xticks[(xticks >= xlo - 1e-9) & (xticks <= xhi + 1e-9)]
    ystep = float(yticks[1] - yticks[0])
    left = 22 + (12 if ylabel else 0) + _label_width([_tick_label(t, ystep) for t in yticks])
    ax = Axes(left=int(left), top=34, right=w - 16, bottom=h - (38 if xlabel else 26),
              x_range=(xlo, xhi), y_range=(float(yticks[0]), float(yticks[-1])))
    _frame(img, ax, xticks, yticks, title, xlabel, ylabel)
    cols, rows = ax.to_pixel(xv, yv)
    rows = np.clip(rows, ax.top, ax.bottom)
    runs = _finite_runs(cols, rows)
    cv2.polylines(img, [r for r in runs if len(r) > 1], False, colour, 2, cv2.LINE_8)
    for r in (r for r in runs if len(r) == 1):  # isolated values: a dot
        cv2.circle(img, (int(r[0, 0, 0]), int(r[0, 0, 1])), 3, colour, -1, cv2.LINE_8)
    if ref:
        _, row = ax.to_pixel(0.0, ref[0])
        _dashed_hline(img, int(round(float(row))), ax.left, ax.right, RED)
        legend = f"{hline_label} {ref[0]:.3g}"  # in the top margin, right of the title
        _text(img, legend, (ax.right, ax.top - 10), colour=RED, align="right")
        (lw, _), _ = cv2.getTextSize(legend, FONT, FONT_SCALE, 1)
        _dashed_hline(img, ax.top - 14, ax.right - lw - 34, ax.right - lw - 8, RED)
    cv2.rectangle(img, (ax.left, ax.top), (ax.right, ax.bottom), BLACK, 1)  # over the data
    return Chart(image=img, axes=ax)


def bar_chart(
    values: np.ndarray,
    labels: Sequence[str],
    *,
    title: str = "",
    xlabel: str = "",
    size: tuple[int, int] = (560, 420),
    colour: Colour = BLUE,
) -> Chart:
    """A horizontal bar chart, one bar per label (first at the top); NaN bars read ``n/a``.

    Args:
        values: Bar lengths ``(K,)`` (non-negative for an axis from zero).
        labels: ``K`` names drawn left of the bars.
        title: Text above the chart.
        xlabel: Text below the value axis (e.g. the unit).
        size: ``(width, height)`` in pixels.
        colour: BGR colour of the bars.

    Returns:
        The chart; ``chart.axes`` maps ``(value, bar index)`` to pixels
        (bar ``k`` is centred on ``y = k``).

    Raises:
        ValueError: If ``labels`` and ``values`` differ in length.
    """
    v = np.asarray(values, dtype=np.float64).ravel()
    if len(labels) != len(v):
        raise ValueError(f"bar_chart: {len(v)} values but {len(labels)} labels")
    w, h = size
    img = np.full((h, w, 3), 255, dtype=np.uint8)
    fin = v[np.isfinite(v)]
    lo = min(0.0, float(fin.min())) if len(fin) else 0.0
    hi = float(fin.max()) if len(fin) else 1.0
    xticks = nice_ticks(lo, hi + 0.12 * (hi - lo), max_ticks=max(3, w // 90))
    k = max(len(v), 1)
    ax = Axes(left=16 + _label_width(labels), top=34, right=w - 16,
              bottom=h - (38 if xlabel else 26), x_range=(float(xticks[0]), float(xticks[-1])),
              y_range=(k - 0.5, -0.5))
    _frame(img, ax, xticks, None, title, xlabel, "")
    idx = np.arange(len(v), dtype=np.float64)
    _, centres = ax.to_pixel(np.zeros_like(idx), idx)
    half = max(1, int(0.35 * (ax.bottom - ax.top) / k))
    ends, _ = ax.to_pixel(np.nan_to_num(v), idx)
    zero, _ = ax.to_pixel(0.0, 0.0)
    x0 = int(round(float(zero)))
    for name, val, c, e in zip(labels, v, np.round(centres).astype(int),
                               np.round(ends).astype(int), strict=True):
        _text(img, name, (ax.left - 6, int(c)), align="right", valign="middle")
        if not math.isfinite(val):
            _text(img, "n/a", (x0 + 4, int(c)), valign="middle")
            continue
        cv2.rectangle(img, (min(x0, int(e)), int(c) - half), (max(x0, int(e)), int(c) + half),
                      colour, -1)
        _text(img, f"{val:.3g}", (max(x0, int(e)) + 4, int(c)), valign="middle")
    return Chart(image=img, axes=ax)


def stack_panels(images: Sequence[np.ndarray], columns: int = 1) -> np.ndarray:
    """Tile images row by row in a grid of ``columns``, padding with white.

    Args:
        images: ``(H_i, W_i, 3)`` uint8 images.
        columns: Images per row.

    Returns:
        One ``(H, W, 3)`` uint8 image.

    Raises:
        ValueError: If ``images`` is empty.
    """
    if not images:
        raise ValueError("stack_panels needs at least one image")
    cell_h = max(i.shape[0] for i in images)
    cell_w = max(i.shape[1] for i in images)
    rows = math.ceil(len(images) / columns)
    out = np.full((rows * cell_h, min(columns, len(images)) * cell_w, 3), 255, dtype=np.uint8)
    for n, im in enumerate(images):
        r, c = divmod(n, columns)
        out[r * cell_h: r * cell_h + im.shape[0], c * cell_w: c * cell_w + im.shape[1]] = im
    return out


def save_png(path: str | os.PathLike[str], image: np.ndarray) -> Path:
    """Write ``image`` (BGR uint8) as a PNG file atomically.

    Args:
        path: Destination ``.png`` file; its folder is created if missing.
        image: ``(H, W, 3)`` or ``(H, W)`` uint8.

    Returns:
        The path written.

    Raises:
        InputFileError: If OpenCV cannot write the file.
    """
    target = Path(path)
    with atomic_path(target) as tmp:
        if not cv2.imwrite(str(tmp), image):
            raise InputFileError(f"{target}: cannot write the PNG file; check the folder")
    return target


def write_report_plots(report: EvalReport, folder: str | os.PathLike[str]) -> list[Path]:
    """Draw the plots of an evaluation into ``folder``.

    ``per_frame.png``: one line-chart panel per per-frame metric (value against
    frame index, mean dashed); ``per_joint.png``: one bar-chart panel per
    per-joint metric (only when there is one).

    Args:
        report: From :func:`torchcap.eval.sequence.evaluate`.
        folder: Output folder, created if missing.

    Returns:
        The files written.
    """
    out = Path(folder)
    summary = report.summary
    panels = [line_chart(values, title=f"{name} ({summary[name]['unit']})", xlabel="frame",
                         hline=summary[name]["mean"],
                         y_limits=(0.0, 1.0) if name in _FRACTIONS else None).image
              for name, values in report.per_frame.items()]
    written = [save_png(out / "per_frame.png", stack_panels(panels))]
    if report.per_joint:
        from torchcap.rig.joints import JOINT_NAMES

        bars = [bar_chart(values, JOINT_NAMES,
                          title=f"{name} per joint ({summary[name]['unit']})",
                          xlabel=f"mean {name} ({summary[name]['unit']})").image
                for name, values in report.per_joint.items()]
        written.append(save_png(out / "per_joint.png", stack_panels(bars, columns=2)))
    return written
