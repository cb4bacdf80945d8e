"""torchcap.report.html: the page of a fit output folder, its sections, flags and escaping."""

import re
from html.parser import HTMLParser
from pathlib import Path

import cv2
import numpy as np
import pytest
from helpers import write_npz

from torchcap.errors import InputFileError, ShapeError
from torchcap.eval import EvalReport
from torchcap.report import (
    REPORT_NAME,
    ReportInfo,
    flagged_frames,
    frame_ranges,
    overlay_thumbnails,
    render_report,
    reprojection_error,
    write_report,
)

N, W, H = 60, 64, 48
REFINE_NAMES = ("refined", "no_detection", "no_silhouette", "outside", "few_matches", "diverged")
SURFACE_NAMES = ("surfaced", "no_detection", "no_silhouette", "outside", "few_matches",
                 "diverged")
VOID = {"meta", "img", "br", "hr", "link", "input", "source", "wbr", "col", "area", "base",
        "embed", "track", "param"}
SVG_LEAVES = {"polyline", "line", "rect", "circle", "path"}  # self-closed inside <svg>


def write_overlay(path: Path, n: int = N) -> None:
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"mp4v"), 30.0, (W, H))
    for k in range(n):
        img = np.full((H, W, 3), (40, 120, 200), dtype=np.uint8)
        cv2.circle(img, (8 + k % 48, 24), 6, (0, 255, 0), -1)
        vw.write(img)
    vw.release()


def make_folder(folder: Path, *, full: bool = True) -> Path:
    """A tiny fit output folder: detections and motion; with ``full`` every other file too."""
    rng = np.random.default_rng(0)
    valid = np.ones(N, dtype=bool)
    valid[3:15] = False
    reason = np.where(valid, "tracked", "not_found")
    reason[30] = "occluded"
    valid[30] = False
    det2d = rng.uniform(0, W, size=(N, 16, 2))
    det2d[~valid] = np.nan
    write_npz(folder, "detections.npz", valid=valid, reason=reason, joints2d=det2d,
              conf2d=np.where(valid[:, None], 0.9, 0.0) * np.ones((N, 16)))
    motion = {
        "valid": valid, "use3d": valid.copy(),
        "e2d": rng.uniform(1, 5, N), "e3d": rng.uniform(1e-3, 4e-3, N),
        "ed": rng.uniform(0.1, 0.3, N),
        "joints2d": det2d + 1.0, "detector_joints2d": np.nan_to_num(det2d) + [3.0, 4.0],
    }
    if full:
        status = np.zeros(N, dtype=np.int8)
        status[[40, 41]] = 4
        status[~valid] = 1
        motion |= {"refine_cost": np.where(status == 0, rng.uniform(1, 2, N), 0.0),
                   "refine_cost_batch": rng.uniform(2, 4, N), "refine_status": status,
                   "refine_status_names": np.array(REFINE_NAMES)}
        sil_status = np.zeros(N, dtype=np.int8)
        sil_status[[20, 21, 22]] = 1
        write_npz(folder, "silhouettes.npz", model_iou=rng.uniform(0.6, 0.95, N),
                  status=sil_status, fg_fraction=rng.uniform(0.1, 0.2, N))
        surf_status = np.zeros(N, dtype=np.int8)
        surf_status[50] = 5
        write_npz(folder, "surface.npz", cost=rng.uniform(0.5, 1.0, N),
                  cost_start=rng.uniform(1.0, 2.0, N), arap=rng.uniform(1e-5, 1e-4, N),
                  status=surf_status, status_names=np.array(SURFACE_NAMES))
        write_overlay(folder / "overlay.mp4")
    write_npz(folder, "motion.npz", **motion)
    return folder


def info(**kw) -> ReportInfo:
    base = dict(input_name="clip.mp4", size=(W, H), fps=30.0, num_frames=N,
                stages=("detect", "pose", "silhouette", "refine", "surface"),
                timings={"detect": 2.0, "pose": 1.5, "silhouette": 3.0, "refine": 4.0,
                         "surface": 6.0, "read": 0.5, "overlay": 0.25, "total": 18.0},
                template="default", exports={"capture.glb": "31 morph targets"},
                messages=["detect: the subject is missing", "fit: done"])
    return ReportInfo(**(base | kw))


class TagChecker(HTMLParser):
    """Every non-void element is closed, in order."""

    def __init__(self):
        super().__init__()
        self.stack, self.errors = [], []

    def handle_starttag(self, tag, attrs):
        if tag not in VOID:
            self.stack.append(tag)

    def handle_startendtag(self, tag, attrs):
        if tag not in VOID | SVG_LEAVES:
            self.errors.append(f"self-closed <{tag}/>")

    def handle_endtag(self, tag):
        if not self.stack or self.stack[-1] != tag:
            self.errors.append(f"</{tag}> closes {self.stack[-1:]}")
        else:
            self.stack.pop()


def check_well_formed(page: str) -> None:
    parser = TagChecker()
    parser.feed(page)
    assert parser.errors == [] and parser.stack == []


@pytest.fixture
def full_page(tmp_path):
    return render_report(make_folder(tmp_path), info())


def test_full_folder_has_every_section(full_page):
    page = full_page
    assert page.startswith("<!DOCTYPE html>")
    assert '<meta charset="utf-8">' in page and "<title>torchcap report: clip.mp4</title>" in page
    for ident in ("run", "flagged", "plots-pose", "plots-silhouette", "plots-refine",
                  "plots-surface", "overlay"):
        assert f'<section id="{ident}">' in page, ident
        assert f'href="#{ident}"' in page
    assert 'id="scores"' not in page
    assert "<style>" in page and "<script" not in page
    assert page.count("<svg") == 8  # e2d, e3d, ed, reprojection, IoU, refine, surface x 2
    assert page.count("data:image/jpeg;base64,") == 8
    assert "frame 0<" in page and f"frame {N - 1}<" in page
    assert "31 morph targets" in page and "<details" in page and "fit: done" in page
    check_well_formed(page)


def test_timings_table(full_page):
    table = full_page.split('class=timings>')[1].split("</table>")[0]
    names = re.findall(r"<tr><td>([a-z]+)</td>", table)
    assert names == ["detect", "pose", "silhouette", "refine", "surface", "read", "overlay",
                     "total"]
    assert "<td class=num>30.0</td>" in table  # detect: 60 frames in 2 s
    assert "<td class=num>18.00</td>" in table and "<td class=num>100%</td>" in table


def test_pose_only_folder_leaves_out_later_stages(tmp_path):
    page = render_report(make_folder(tmp_path, full=False), info(stages=("detect", "pose")))
    assert 'id="plots-pose"' in page and 'id="flagged"' in page
    for ident in ("plots-silhouette", "plots-refine", "plots-surface", "scores"):
        assert f'id="{ident}"' not in page, ident
    assert "No overlay video" in page
    assert page.count("<svg") == 4
    check_well_formed(page)


def test_empty_folder(tmp_path):
    page = render_report(tmp_path, info(exports={}, messages=[], timings={}))
    assert "no frame flagged" in page and "No timings recorded" in page
    assert "No log messages" in page and 'id="plots-pose"' not in page
    assert "Exports" not in page
    check_well_formed(page)


def test_missing_folder_raises(tmp_path):
    with pytest.raises(InputFileError, match="not a folder"):
        render_report(tmp_path / "nope", info())


def test_unreadable_file_is_noted(tmp_path):
    make_folder(tmp_path, full=False)
    (tmp_path / "surface.npz").write_bytes(b"not a zip")
    page = render_report(tmp_path, info())
    assert "surface.npz: cannot be read" in page and 'id="plots-surface"' not in page


def test_flagged_frames(tmp_path):
    flags = flagged_frames(make_folder(tmp_path))
    lines = [f.line() for f in flags]
    assert lines == [
        "detect: not_found \u2014 12 frames (3-14)",
        "detect: occluded \u2014 1 frame (30)",
        "silhouette: status 1 \u2014 3 frames (20-22)",
        "refine: no_detection \u2014 13 frames (3-14, 30)",
        "refine: few_matches \u2014 2 frames (40, 41)",
        "surface: diverged \u2014 1 frame (50)",
    ]
    assert flags[2].meaning == "model empty, previous silhouette reused"
    page = render_report(tmp_path, info())
    table = page.split('class=flags>')[1].split("</table>")[0]
    assert table.count("<tr>") == 1 + len(flags)
    assert "<td>3-14, 30</td>" in table and "<td>40, 41</td>" in table


def test_pose_flag_without_detections(tmp_path):
    make_folder(tmp_path, full=False)
    (tmp_path / "detections.npz").unlink()
    lines = [f.line() for f in flagged_frames(tmp_path)]
    assert lines == ["pose: no_pose \u2014 13 frames (3-14, 30)"]


def test_old_detections_without_reason(tmp_path):
    valid = np.ones(10, dtype=bool)
    valid[[2, 3, 4, 7]] = False
    write_npz(tmp_path, "detections.npz", valid=valid)
    assert [f.line() for f in flagged_frames(tmp_path)] == ["detect: not_found \u2014 4 frames "
                                                            "(2-4, 7)"]


@pytest.mark.parametrize(("frames", "expected"), [
    ([3, 4, 5, 9], "3-5, 9"),
    ([40, 41], "40, 41"),
    ([], ""),
    ([7], "7"),
    ([5, 1, 2, 3, 3, 0], "0-3, 5"),
    (range(10, 20), "10-19"),
])
def test_frame_ranges(frames, expected):
    assert frame_ranges(frames) == expected


def test_frame_ranges_truncated():
    assert frame_ranges(range(0, 100, 2), max_ranges=3) == "0, 2, 4, ... (47 more)"


def test_scores_section(tmp_path):
    mpjpe = np.linspace(40.0, 60.0, N)
    mpjpe[:2] = np.nan
    iou = np.full(N, 0.8)
    report = EvalReport(num_frames=N, per_frame={"mpjpe": mpjpe, "iou": iou}, per_joint={},
                        warnings=["a body-frame prediction"])
    page = render_report(make_folder(tmp_path, full=False), info(scores=report))
    section = page.split('<section id="scores">')[1].split("</section>")[0]
    rows = re.findall(r"<tr><td><code>(\w+)</code></td><td>([^<]*)</td><td class=num>([^<]*)"
                      r"</td><td class=num>([^<]*)</td><td class=num>(\d+)</td></tr>", section)
    assert rows == [("mpjpe", "mm", "50.34", "50.34", str(N - 2)),
                    ("iou", "ratio", "0.8", "0.8", str(N))]
    assert section.count("<svg") == 2 and "mpjpe per frame" in section
    assert "a body-frame prediction" in section


def test_scores_with_undefined_metric_show_a_dash(tmp_path):
    report = EvalReport(num_frames=3, per_frame={"mpjpe": np.full(3, np.nan)}, per_joint={})
    page = render_report(tmp_path, info(scores=report, num_frames=3))
    section = page.split('<section id="scores">')[1].split("</section>")[0]
    assert section.count("<td class=num>\u2013</td>") == 2 and "no data" in section


def test_no_external_references(full_page):
    refs = re.findall(r"""(?:src|href)\s*=\s*["']?([^"'\s>]*)""", full_page)
    assert refs, "the page links its sections"
    assert all(r.startswith(("data:", "#")) for r in refs), [r for r in refs if r[:5] != "data:"]
    assert not re.search(r"https?://", full_page)
    assert "url(" not in full_page and "@import" not in full_page


def test_text_is_escaped(tmp_path):
    evil = '<script>alert("x")</script>'
    page = render_report(make_folder(tmp_path, full=False),
                         info(input_name=evil, template=evil, messages=[evil],
                              exports={evil: evil}, timings={evil: 1.0}))
    assert "<script" not in page
    assert page.count("&lt;script&gt;alert(&quot;x&quot;)&lt;/script&gt;") >= 6
    check_well_formed(page)


def test_non_finite_numbers_show_a_dash(tmp_path):
    page = render_report(tmp_path, info(fps=float("nan"), timings={"pose": 0.0}))
    assert "<tr><th>fps</th><td>\u2013</td></tr>" in page
    assert "<td>pose</td><td>stage</td><td class=num>0.00</td><td class=num>\u2013</td>" in page


def test_write_report(tmp_path):
    make_folder(tmp_path, full=False)
    path = write_report(tmp_path, info())
    assert path == tmp_path / REPORT_NAME and path.read_text(encoding="utf-8").startswith(
        "<!DOCTYPE html>")


def test_overlay_thumbnails(tmp_path):
    write_overlay(tmp_path / "o.mp4", n=5)
    thumbs = overlay_thumbnails(tmp_path / "o.mp4", count=8, width=32)
    assert [k for k, _ in thumbs] == [0, 1, 2, 3, 4]
    import base64

    jpeg = base64.b64decode(thumbs[0][1].split(",", 1)[1])
    img = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
    assert img.shape == (24, 32, 3)
    assert overlay_thumbnails(tmp_path / "missing.mp4") == []


def test_reprojection_error():
    det = np.zeros((3, 16, 2))
    det[1, :8] = np.nan
    det[2] = np.nan
    pred = det * 0 + np.nan_to_num(det) + [3.0, 4.0]
    pred[1, :8] = 0.0
    err = reprojection_error(det, pred)
    assert err[0] == pytest.approx(5.0) and err[1] == pytest.approx(5.0) and np.isnan(err[2])
    with pytest.raises(ShapeError, match="differ"):
        reprojection_error(det, pred[:2])
