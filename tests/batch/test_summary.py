"""``torchcap.batch.summary``: batch.json and the self-contained batch.html."""

from __future__ import annotations

import json
import re

from torchcap.batch.summary import (
    BATCH_FORMAT,
    BatchInfo,
    ClipResult,
    batch_html,
    batch_json,
    counts,
    read_batch_json,
)


def _results() -> list[ClipResult]:
    return [ClipResult(name="walk", clip="/c/walk.mp4", out="/o/walk", status="ok", frames=12,
                       valid_frames=11, timings={"detect": 1.0, "pose": 2.5, "total": 4.0},
                       flagged_frames=1, wall_s=4.5, host="h", pid=7),
            ClipResult(name="a<b>&c", clip="/c/a<b>&c.mp4", out="/o/a<b>&c", status="failed",
                       error="/c/a<b>&c.mp4: not a video <x>", wall_s=0.1),
            ClipResult(name="walk-2", clip="/c/x/walk.mp4", out="/o/walk-2", status="ok",
                       frames=12, timings={"total": 3.0}, reused=True),
            ClipResult(name="later", clip="/c/later.mp4", out="/o/later")]


def test_batch_json_round_trip() -> None:
    results = _results()
    info = BatchInfo(root="/o", backend="ray", ray_address="local", options={"stages": "pose"},
                     started="2026-01-01T00:00:00+00:00", wall_s=9.0, finished=False)
    text = batch_json(results, info)
    data = json.loads(text)
    assert data["format"] == BATCH_FORMAT and data["version"] == 1
    assert data["backend"] == "ray" and data["ray_address"] == "local"
    assert data["counts"] == {"ok": 2, "failed": 1, "pending": 1}
    assert data["finished"] is False and data["options"] == {"stages": "pose"}
    first = data["clips"][0]
    assert {"name", "clip", "out", "status", "error", "frames", "timings", "flagged_frames",
            "wall_s", "reused"} <= set(first)
    assert first["timings"]["pose"] == 2.5
    assert read_batch_json(text) == results
    assert read_batch_json("not json") == [] and read_batch_json('{"format": "x"}') == []
    assert counts(results)["pending"] == 1


def test_batch_html_is_self_contained_and_escaped() -> None:
    page = batch_html(_results(), BatchInfo(root="/o", finished=True, wall_s=3.0))
    assert page.startswith("<!DOCTYPE html>") and page.rstrip().endswith("</html>")
    assert "<script" not in page and "http://" not in page and "https://" not in page
    assert "src=" not in page  # nothing to fetch: the page opens offline
    hrefs = re.findall(r'href="([^"]+)"', page)
    assert hrefs == ["walk/report.html", "walk-2/report.html"]  # only fitted clips link
    assert "a&lt;b&gt;&amp;c" in page and "<b>" not in page.replace("<br>", "")
    assert "not a video &lt;x&gt;" in page
    assert "done before" in page and "pending" in page
    assert "2 ok, 1 failed, 1 pending" in page
    assert "4.0 s" in page and "pose 2.5" in page
