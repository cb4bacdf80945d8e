"""Shared pieces of the benchmarks in tools/: machine description and BENCHMARKS.md sections.

Each benchmark owns one section of BENCHMARKS.md between ``<!-- BEGIN name -->`` and
``<!-- END name -->`` markers and replaces only that section, atomically.
"""

from __future__ import annotations

import os
import platform
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import numpy as np

ROOT = Path(__file__).resolve().parents[1]
BENCHMARKS = ROOT / "BENCHMARKS.md"


def cpu_model() -> str:
    """The CPU model name from /proc/cpuinfo (or the platform's guess)."""
    model = platform.processor() or "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return model


def machine(runtime: str) -> str:
    """One line naming the CPU, core count, Python and the given runtime description."""
    return f"{cpu_model()}, {os.cpu_count()} cores, Python {platform.python_version()}, {runtime}"


def run_header(versions: str, command: str, load: tuple[float, float]) -> list[str]:
    """The first lines of a section: the machine, the command and date, the load average."""
    import datetime

    return [
        f"Machine: {machine(versions)}.  ",
        f"Command: `{command}`, {datetime.date.today()}.  ",
        f"Load average (1 min) {load[0]:.1f} before and {load[1]:.1f} after the run "
        f"({os.cpu_count()} means every core busy with other work).",
    ]


def median_ms(fn: Callable[[], object], repeats: int, warmup: int = 1) -> float:
    """Median wall time of ``fn()`` in milliseconds over ``repeats`` calls after ``warmup``."""
    for _ in range(warmup):
        fn()
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - t0)
    return 1000.0 * sorted(samples)[len(samples) // 2]


def davis_masks(root: Path) -> tuple[list[Path], np.ndarray]:
    """The frames of a DAVIS sequence folder and its annotated masks ``(N, H, W)`` bool."""
    import cv2
    import numpy as np

    names = sorted((root / "JPEGImages").glob("*.jpg"))
    truth = np.stack([cv2.imread(str(root / "Annotations" / (f.stem + ".png")),
                                 cv2.IMREAD_GRAYSCALE) > 127 for f in names])
    return names, truth


def write_section(name: str, title: str, body: str) -> Path:
    """Replace (or append) the ``name`` section of BENCHMARKS.md with ``title`` and ``body``."""
    from torchcap.atomic import atomic_write_text

    begin, end = f"<!-- BEGIN {name} -->", f"<!-- END {name} -->"
    text = BENCHMARKS.read_text() if BENCHMARKS.exists() else "# Benchmarks\n"
    section = f"{begin}\n{title}\n\n{body}\n{end}"
    if begin in text and end in text:
        start = text.index(begin)
        stop = text.index(end) + len(end)
        text = text[:start] + section + text[stop:]
    else:
        text = text.rstrip("\n") + "\n\n" + section + "\n"
    atomic_write_text(BENCHMARKS, text)
    return BENCHMARKS
