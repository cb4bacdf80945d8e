"""The HTML report of a ``torchcap fit`` output folder, with inline SVG charts.

:func:`render_report` turns an output folder and a :class:`ReportInfo` into one
self-contained HTML page (:mod:`torchcap.report.html`); the charts are drawn by
:func:`torchcap.report.svg.line_chart`, without a plotting library.
"""

from __future__ import annotations

from torchcap.report.html import (
    REPORT_NAME,
    Flag,
    ReportInfo,
    flagged_frames,
    frame_ranges,
    overlay_thumbnails,
    render_report,
    reprojection_error,
    write_report,
)
from torchcap.report.svg import Series, line_chart, true_runs

__all__ = [
    "REPORT_NAME",
    "Flag",
    "ReportInfo",
    "Series",
    "flagged_frames",
    "frame_ranges",
    "line_chart",
    "overlay_thumbnails",
    "render_report",
    "reprojection_error",
    "true_runs",
    "write_report",
]
