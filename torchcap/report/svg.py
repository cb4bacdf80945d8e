"""Inline SVG line charts for the HTML report: axes, round ticks, legend, gaps and bands.

No plotting library and no JavaScript: :func:`line_chart` writes one ``<svg>``
element with a grid, an axis box, round tick values (linear or log-10 y axis),
axis labels, a title, a legend when there are several series (or shaded
bands), one ``<polyline>`` per run of finite values (NaN breaks the line; a lone
finite value is a ``<circle>``) and optional shaded ``<rect>`` bands marking
frames (e.g. flagged ones). The element carries no ``xmlns``: it is meant to be
embedded in an HTML5 page, which needs none, so the page holds no external
reference. :func:`true_runs` turns a per-frame mask into the ``(first, last)``
runs that the bands (and the report's frame ranges) are made of.

Example:
    >>> import numpy as np
    >>> y = np.array([1.0, 2.0, np.nan, 4.0, 5.0])
    >>> svg = line_chart([Series("e2d", y)], title="e2d (px^2)")
    >>> svg.startswith("<svg") and svg.count("<polyline") == 2
    True
    >>> true_runs(np.array([False, True, True, False, True]))
    [(1, 2), (4, 4)]
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from html import escape

import numpy as np

from torchcap.errors import ConfigError, ShapeError
from torchcap.eval.plots import nice_ticks

PALETTE: tuple[str, ...] = ("#1f77b4", "#ff7f0e", "#2ca02c", "#9467bd", "#8c564b", "#e377c2",
                            "#17becf", "#7f7f7f")
"""Line colours of the series, in order (those of matplotlib's ``tab10``, red left out)."""

BAND_COLOUR = "#d62728"
"""Fill colour of the bands (drawn at :data:`BAND_OPACITY`)."""

BAND_OPACITY = 0.16
FONT_PX = 12  # tick labels, axis labels, legend
TITLE_PX = 13
CHAR_PX = 0.6 * FONT_PX  # estimated mean glyph width of the sans-serif font
GRID = "#e3e3e3"
AXIS = "#333333"
TEXT = "#222222"
MIN_SIZE = (200, 120)


@dataclass(frozen=True)
class Series:
    """One line of a chart.

    Attributes:
        label: Legend text.
        values: ``(N,)`` values, one per x; NaN (and, on a log axis, values ``<= 0``)
            leave gaps.
        colour: CSS colour of the line (default: the next of :data:`PALETTE`).
        dashed: Draw the line dashed (e.g. a reference such as the mean).
    """

    label: str
    values: np.ndarray
    colour: str | None = None
    dashed: bool = False


@dataclass(frozen=True)
class _Area:
    """The plotting area in SVG pixels and the data ranges it spans (y in axis units)."""

    left: float
    top: float
    right: float
    bottom: float
    x_range: tuple[float, float]
    y_range: tuple[float, float]

    def px(self, x: np.ndarray) -> np.ndarray:
        (x0, x1) = self.x_range
        return self.left + (np.asarray(x, np.float64) - x0) / (x1 - x0) * (self.right - self.left)

    def py(self, y: np.ndarray) -> np.ndarray:
        (y0, y1) = self.y_range
        rows = self.bottom - (np.asarray(y, np.float64) - y0) / (y1 - y0) * (self.bottom - self.top)
        return np.clip(rows, self.top, self.bottom)


def true_runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """The runs of consecutive True values of a 1-D mask, as inclusive ``(first, last)`` indices.

    Args:
        mask: ``(N,)`` bools (anything ``astype(bool)`` accepts).

    Returns:
        The runs in order; empty when nothing is True.

    Raises:
        ShapeError: If ``mask`` is not 1-D.
    """
    m = np.asarray(mask).astype(bool)
    if m.ndim != 1:
        raise ShapeError(f"true_runs: the mask has shape {m.shape}, expected (N,)")
    edges = np.flatnonzero(np.diff(np.concatenate([[0], m.astype(np.int8), [0]])))
    return [(int(a), int(b) - 1) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def format_ticks(ticks: np.ndarray) -> list[str]:
    """Labels of evenly spaced ticks, with as many decimals as their step needs.

    Ticks of magnitude ``1e5`` or more, or steps below ``1e-3``, are written in
    scientific notation.

    Args:
        ticks: ``(K,)`` ascending, evenly spaced values.

    Returns:
        ``K`` labels.

    Example:
        >>> format_ticks(np.array([0.0, 0.25, 0.5]))
        ['0.00', '0.25', '0.50']
        >>> format_ticks(np.array([0.0, 50.0, 100.0])), format_ticks(np.array([0.0, 1e5, 2e5]))
        (['0', '50', '100'], ['0', '1e+05', '2e+05'])
    """
    t = np.asarray(ticks, dtype=np.float64)
    step = float(t[1] - t[0]) if len(t) > 1 else 1.0
    big = float(np.abs(t).max()) if len(t) else 0.0
    if big >= 1e5 or 0 < step < 1e-3:
        return ["0" if v == 0 else f"{v:.3g}" for v in t.tolist()]
    decimals = _decimals(step)
    return [f"{v + 0.0:.{decimals}f}" for v in t.tolist()]


def _decimals(step: float) -> int:
    if not step > 0:
        return 0
    decimals = max(0, -math.floor(math.log10(step) + 1e-9))
    if step * 10 ** decimals % 1 > 1e-6:  # steps of 2.5 x 10^k need one digit more
        decimals += 1
    return decimals


def _log_label(exponent: float) -> str:
    value = 10.0 ** exponent
    return f"{value:g}" if -3 <= exponent <= 4 else f"1e{int(round(exponent))}"


def _check_inputs(series: Sequence[Series], x: np.ndarray | None,
                  size: tuple[int, int]) -> tuple[list[np.ndarray], np.ndarray]:
    """The series' values as float64 arrays and the x positions, checked."""
    if not series:
        raise ConfigError("line_chart needs at least one series")
    if size[0] < MIN_SIZE[0] or size[1] < MIN_SIZE[1]:
        raise ConfigError(f"line_chart: size {size} is too small; give at least {MIN_SIZE}")
    ys = [np.asarray(s.values, dtype=np.float64) for s in series]
    for s, y in zip(series, ys, strict=True):
        if y.ndim != 1:
            raise ShapeError(f"line_chart: series {s.label!r} has shape {y.shape}, expected (N,)")
    xv = np.arange(len(ys[0]), dtype=np.float64) if x is None else np.asarray(x, np.float64)
    if xv.ndim != 1:
        raise ShapeError(f"line_chart: x has shape {xv.shape}, expected (N,)")
    for s, y in zip(series, ys, strict=True):
        if len(y) != len(xv):
            raise ShapeError(f"line_chart: series {s.label!r} has {len(y)} values but there are "
                             f"{len(xv)} x positions; give every series one value per x")
    return ys, xv


def _y_axis(values: np.ndarray, *, log_y: bool, include_zero: bool,
            y_limits: tuple[float, float] | None,
            max_ticks: int) -> tuple[np.ndarray, list[str], str]:
    """Ticks (in axis units: log10 on a log axis), their labels and a scale note.

    Linear ticks of magnitude ``1e5`` or more, or all below ``1e-3``, are labelled in
    units of a power of ten, which the note (e.g. ``"×1e-4"``) names.
    """
    if log_y:
        if y_limits is not None:
            lo, hi = math.log10(y_limits[0]), math.log10(y_limits[1])
        else:
            lo, hi = (float(values.min()), float(values.max())) if len(values) else (0.0, 1.0)
        first, last = math.floor(lo + 1e-9), math.ceil(hi - 1e-9)
        last = max(last, first + 1)
        step = max(1, math.ceil((last - first) / max(max_ticks - 1, 1)))
        ticks = first + step * np.arange(math.ceil((last - first) / step) + 1, dtype=np.float64)
        return ticks, [_log_label(float(t)) for t in ticks], ""
    if y_limits is not None:
        lo, hi = y_limits
    elif len(values):
        lo, hi = float(values.min()), float(values.max())
        if include_zero:
            lo = min(lo, 0.0)
    else:
        lo, hi = 0.0, 1.0
    ticks = nice_ticks(lo, hi, max_ticks=max_ticks)
    big = float(np.abs(ticks).max())
    if not (big >= 1e5 or 0 < big < 1e-3):
        return ticks, format_ticks(ticks), ""
    exponent = math.floor(math.log10(big))
    return ticks, format_ticks(ticks / 10.0 ** exponent), f"×1e{exponent}"


def _x_axis(xv: np.ndarray, max_ticks: int) -> tuple[tuple[float, float], np.ndarray]:
    """The x range and the whole-number ticks inside it."""
    fin = xv[np.isfinite(xv)]
    lo, hi = (float(fin.min()), float(fin.max())) if len(fin) else (0.0, 1.0)
    if hi <= lo:
        hi = lo + 1.0
    ticks = nice_ticks(lo, hi, max_ticks=max_ticks, integer=True)
    return (lo, hi), ticks[(ticks >= lo - 1e-9) & (ticks <= hi + 1e-9)]


def _text(x: float, y: float, text: str, *, anchor: str = "start", size: int = FONT_PX,
          extra: str = "") -> str:
    return (f'<text x="{x:.1f}" y="{y:.1f}" font-size="{size}" text-anchor="{anchor}" '
            f'fill="{TEXT}"{extra}>{escape(text)}</text>')


def _legend(entries: list[tuple[str, str, str]], left: float, right: float,
            top: float) -> tuple[list[str], float]:
    """Legend items laid out in rows from ``top``; returns the elements and the height used.

    ``entries`` are ``(label, colour, kind)`` with kind ``"line"``, ``"dash"`` or ``"band"``.
    """
    out, x, y, row_h = [], left, top + FONT_PX, FONT_PX + 6
    for label, colour, kind in entries:
        width = 26 + len(label) * CHAR_PX + 14
        if x > left and x + width > right:
            x, y = left, y + row_h
        mid = y - FONT_PX / 3
        if kind == "band":
            out.append(f'<rect x="{x:.1f}" y="{mid - 5:.1f}" width="20" height="10" '
                       f'fill="{colour}" fill-opacity="{BAND_OPACITY * 2:.2f}"/>')
        else:
            dash = ' stroke-dasharray="5 3"' if kind == "dash" else ""
            out.append(f'<line x1="{x:.1f}" y1="{mid:.1f}" x2="{x + 20:.1f}" y2="{mid:.1f}" '
                       f'stroke="{colour}" stroke-width="2"{dash}/>')
        out.append(_text(x + 26, y, label))
        x += width
    return out, (y - top) + 6


def _legend_height(entries: list[tuple[str, str, str]], left: float, right: float) -> float:
    return _legend(entries, left, right, 0.0)[1] if entries else 0.0


def _frame(area: _Area, xticks: np.ndarray, yticks: np.ndarray, ylabels: list[str]) -> list[str]:
    """Grid lines, tick marks and tick labels of both axes."""
    out = []
    for t, label in zip(yticks, ylabels, strict=True):
        r = float(area.py(np.array(t)))
        out.append(f'<line x1="{area.left:.1f}" y1="{r:.1f}" x2="{area.right:.1f}" y2="{r:.1f}" '
                   f'stroke="{GRID}" stroke-width="1"/>')
        out.append(f'<line x1="{area.left - 4:.1f}" y1="{r:.1f}" x2="{area.left:.1f}" '
                   f'y2="{r:.1f}" stroke="{AXIS}" stroke-width="1"/>')
        out.append(_text(area.left - 7, r + FONT_PX / 3, label, anchor="end"))
    for t, label in zip(xticks, format_ticks(xticks), strict=True):
        c = float(area.px(np.array(t)))
        out.append(f'<line x1="{c:.1f}" y1="{area.top:.1f}" x2="{c:.1f}" y2="{area.bottom:.1f}" '
                   f'stroke="{GRID}" stroke-width="1"/>')
        out.append(f'<line x1="{c:.1f}" y1="{area.bottom:.1f}" x2="{c:.1f}" '
                   f'y2="{area.bottom + 4:.1f}" stroke="{AXIS}" stroke-width="1"/>')
        out.append(_text(c, area.bottom + 5 + FONT_PX, label, anchor="middle"))
    return out


def _bands(area: _Area, bands: Sequence[tuple[float, float]]) -> list[str]:
    """Shaded rectangles over ``[first - 0.5, last + 0.5]`` of each band, clipped to the area."""
    out = []
    for first, last in bands:
        x0 = float(np.clip(area.px(np.array(first - 0.5)), area.left, area.right))
        x1 = float(np.clip(area.px(np.array(last + 0.5)), area.left, area.right))
        if x1 - x0 > 0:
            out.append(f'<rect class="band" x="{x0:.1f}" y="{area.top:.1f}" '
                       f'width="{max(x1 - x0, 1.0):.1f}" height="{area.bottom - area.top:.1f}" '
                       f'fill="{BAND_COLOUR}" fill-opacity="{BAND_OPACITY}"/>')
    return out


def _lines(area: _Area, xv: np.ndarray, y: np.ndarray, colour: str, dashed: bool) -> list[str]:
    """One polyline per run of finite points (a circle for a lone point)."""
    cols, rows = area.px(xv), area.py(y)
    ok = np.isfinite(xv) & np.isfinite(y)
    dash = ' stroke-dasharray="5 3"' if dashed else ""
    out = []
    for a, b in true_runs(ok):
        if a == b:
            out.append(f'<circle class="point" cx="{cols[a]:.1f}" cy="{rows[a]:.1f}" r="2.5" '
                       f'fill="{colour}"/>')
            continue
        pts = " ".join(f"{c:.1f},{r:.1f}" for c, r in zip(cols[a:b + 1], rows[a:b + 1],
                                                         strict=True))
        out.append(f'<polyline class="line" points="{pts}" fill="none" stroke="{colour}" '
                   f'stroke-width="1.8" stroke-linejoin="round"{dash}/>')
    return out


def line_chart(
    series: Sequence[Series],
    x: np.ndarray | None = None,
    *,
    title: str = "",
    xlabel: str = "frame",
    ylabel: str = "",
    size: tuple[int, int] = (560, 250),
    bands: Sequence[tuple[float, float]] = (),
    band_label: str = "flagged",
    log_y: bool = False,
    include_zero: bool = True,
    y_limits: tuple[float, float] | None = None,
) -> str:
    """An SVG line chart of one or more series over a shared x axis.

    Args:
        series: The lines, drawn in order; each has one value per x.
        x: Positions ``(N,)`` (default ``0 .. N - 1``: frame numbers); whole-number ticks.
        title: Text above the chart.
        xlabel: Text below the x axis.
        ylabel: Text beside the y axis (drawn vertically).
        size: ``(width, height)`` in pixels (the ``viewBox``; CSS may scale it).
        bands: Inclusive ``(first, last)`` x runs to shade (each widened by half a
            step either side), e.g. :func:`true_runs` of the flagged frames.
        band_label: Legend text of the bands.
        log_y: A log-10 y axis with decade ticks; values ``<= 0`` leave gaps.
        include_zero: Start a linear y axis at zero (or below), as for errors.
        y_limits: Fixed ``(low, high)`` of the y axis (e.g. ``(0, 1)`` for ratios),
            widened to round ticks; values outside are drawn at the edge.

    Returns:
        The ``<svg>`` element as a string, with ``role="img"`` and a ``<title>``.

    Raises:
        ConfigError: If there is no series, ``size`` is below 200 x 120, or
            ``log_y`` is given limits that are not positive.
        ShapeError: If a series or ``x`` is not 1-D, or the lengths differ.
    """
    ys, xv = _check_inputs(series, x, size)
    if log_y and y_limits is not None and not (0 < y_limits[0] < y_limits[1]):
        raise ConfigError(f"line_chart: log_y needs 0 < low < high limits, got {y_limits}")
    if log_y:
        with np.errstate(divide="ignore", invalid="ignore"):
            ys = [np.where(y > 0, np.log10(np.where(y > 0, y, 1.0)), np.nan) for y in ys]
    w, h = size
    colours = [s.colour or PALETTE[k % len(PALETTE)] for k, s in enumerate(series)]
    entries = [(s.label, c, "dash" if s.dashed else "line")
               for s, c in zip(series, colours, strict=True)] if len(series) > 1 else []
    if bands:
        entries.append((band_label, BAND_COLOUR, "band"))
    finite = np.concatenate([y[np.isfinite(y)] for y in ys])
    plot_top = (10 + TITLE_PX + 8 if title else 12)
    legend_h = _legend_height(entries, 60.0, w - 16.0)
    bottom = h - (38 if xlabel else 24)
    yticks, ylabels, scale = _y_axis(
        finite, log_y=log_y, include_zero=include_zero, y_limits=y_limits,
        max_ticks=max(3, int(bottom - plot_top - legend_h) // 38))
    ylabel = f"{ylabel} ({scale})" if ylabel and scale else ylabel or scale
    left = 12 + (18 if ylabel else 0) + max(len(s) for s in ylabels) * CHAR_PX + 8
    legend_h = _legend_height(entries, left, w - 16.0)
    x_range, xticks = _x_axis(xv, max_ticks=max(3, int(w - 16 - left) // 60))
    area = _Area(left=left, top=plot_top + legend_h, right=w - 16.0, bottom=float(bottom),
                 x_range=x_range, y_range=(float(yticks[0]), float(yticks[-1])))
    parts = [f'<svg class="chart" width="{w}" height="{h}" viewBox="0 0 {w} {h}" role="img" '
             f'font-family="system-ui, -apple-system, Segoe UI, Helvetica, Arial, sans-serif">',
             f"<title>{escape(title or 'chart')}</title>",
             f'<rect x="0" y="0" width="{w}" height="{h}" fill="#ffffff"/>']
    parts += _bands(area, bands)
    parts += _frame(area, xticks, yticks, ylabels)
    for y, s, c in zip(ys, series, colours, strict=True):
        parts += _lines(area, xv, y, c, s.dashed)
    parts.append(f'<rect x="{area.left:.1f}" y="{area.top:.1f}" '
                 f'width="{area.right - area.left:.1f}" height="{area.bottom - area.top:.1f}" '
                 f'fill="none" stroke="{AXIS}" stroke-width="1"/>')
    if not len(finite):
        parts.append(_text((area.left + area.right) / 2, (area.top + area.bottom) / 2, "no data",
                           anchor="middle", size=TITLE_PX))
    if title:
        parts.append(_text(w / 2, 10 + TITLE_PX, title, anchor="middle", size=TITLE_PX,
                           extra=' font-weight="600"'))
    parts += _legend(entries, left, w - 16.0, plot_top - 4)[0] if entries else []
    if xlabel:
        parts.append(_text((area.left + area.right) / 2, h - 8, xlabel, anchor="middle"))
    if ylabel:
        cy = (area.top + area.bottom) / 2
        parts.append(_text(16, cy, ylabel, anchor="middle",
                           extra=f' transform="rotate(-90 16 {cy:.1f})"'))
    parts.append("</svg>")
    return "\n".join(parts)


__all__ = ["BAND_COLOUR", "PALETTE", "Series", "format_ticks", "line_chart", "true_runs"]
