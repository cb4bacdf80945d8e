"""The report in a real browser: headless Chromium renders it without errors or resource loads.

Chromium (the Debian package ``chromium``; /work/shared/docs/real-clients.md) takes a
screenshot of the page and logs to stderr. With ``--vmodule`` it logs every ``file://`` load
(``FileURLLoader::Start``) and every network request (``NotifyBeforeURLRequest``), so the test
sees which resources the page asked for: only the page itself (the images are ``data:`` URIs).
Chromium's own background requests to Google hosts and its harmless dbus errors are ignored.
A deliberately broken page checks that the log checks can fail. Without Chromium the tests
skip (they fail when ``CI=true``).
"""

import re
import shutil
import subprocess
from pathlib import Path

import cv2
import numpy as np
import pytest
from helpers import skip_unless, write_npz

from torchcap.report import ReportInfo, write_report
from torchcap.report.svg import PALETTE

N, W, H = 40, 64, 48
TIMEOUT_S = 120
WINDOW = (1280, 2400)
BACKGROUND_HOSTS = ("google.com", "googleapis.com", "gvt1.com", "gstatic.com")
THUMB_BGR = (200, 120, 40)  # the overlay frames' background colour


def chromium() -> str:
    found = next((p for p in map(shutil.which, ("chromium", "chromium-browser",
                                                "google-chrome")) if p), None)
    skip_unless(found, "Chromium is not installed (apt-get install chromium); it renders the "
                       "report in test_chromium.py")
    assert found is not None
    return found


def make_folder(folder: Path) -> Path:
    rng = np.random.default_rng(1)
    valid = np.ones(N, dtype=bool)
    valid[5:9] = False
    det2d = rng.uniform(0, W, size=(N, 16, 2))
    det2d[~valid] = np.nan
    write_npz(folder, "detections.npz", valid=valid, reason=np.where(valid, "tracked",
                                                                       "not_found"),
              joints2d=det2d)
    status = np.where(valid, 0, 1).astype(np.int8)
    status[20] = 4
    write_npz(folder, "motion.npz", valid=valid, e2d=rng.uniform(1, 5, N),
              e3d=rng.uniform(1e-3, 4e-3, N), ed=rng.uniform(0.1, 0.3, N),
              detector_joints2d=np.nan_to_num(det2d) + rng.normal(0, 2, (N, 16, 2)),
              refine_cost=np.where(status == 0, rng.uniform(1, 2, N), 0.0),
              refine_cost_batch=rng.uniform(2, 4, N), refine_status=status,
              refine_status_names=np.array(["refined", "no_detection", "no_silhouette",
                                            "outside", "few_matches", "diverged"]))
    write_npz(folder, "silhouettes.npz", model_iou=rng.uniform(0.6, 0.95, N),
              status=np.zeros(N, dtype=np.int8))
    vw = cv2.VideoWriter(str(folder / "overlay.mp4"), cv2.VideoWriter.fourcc(*"mp4v"), 30.0,
                         (W, H))
    for k in range(N):
        img = np.full((H, W, 3), THUMB_BGR, dtype=np.uint8)
        cv2.circle(img, (10 + k, 24), 6, (0, 255, 0), -1)
        vw.write(img)
    vw.release()
    return folder


def screenshot(page: Path, out: Path, profile: Path) -> str:
    """Run headless Chromium on ``page``; returns its stderr log (printed for debugging)."""
    cmd = [chromium(), "--headless", "--no-sandbox", "--disable-gpu", "--enable-logging=stderr",
           "--v=0", "--vmodule=file_url_loader_factory=1,network_delegate=1",
           "--disable-background-networking", "--disable-component-update", "--no-first-run",
           f"--user-data-dir={profile}", f"--screenshot={out}",
           f"--window-size={WINDOW[0]},{WINDOW[1]}", page.resolve().as_uri()]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=TIMEOUT_S)
    log = proc.stderr
    print("\n".join(line for line in log.splitlines() if "dbus" not in line))
    assert proc.returncode == 0, f"chromium exited with {proc.returncode}"
    return log


def log_errors(log: str) -> list[str]:
    """Console messages (the page has no script: any is an error) and failed loads."""
    bad = []
    for line in log.splitlines():
        if "dbus" in line or "gaia" in line or any(h in line for h in BACKGROUND_HOSTS):
            continue  # Chromium's own: the bus, its sign-in and update requests (offline here)
        console = ":CONSOLE" in line or ("CONSOLE" in line and ("ERROR" in line
                                                                or "Uncaught" in line))
        if console or "Failed to load resource" in line or "net::ERR_" in line:
            bad.append(line)
    return bad


def loaded_urls(log: str) -> list[str]:
    """The URLs Chromium loaded from files or the network, its own background requests left out."""
    urls = re.findall(r"(?:FileURLLoader::Start|NotifyBeforeURLRequest): (\S+)", log)
    return [u for u in urls if not re.match(
        r"https?://([\w-]+\.)*(" + "|".join(map(re.escape, BACKGROUND_HOSTS)) + r")[/:]", u)]


def colour_pixels(img: np.ndarray, bgr: tuple[int, int, int], tol: int = 30) -> int:
    return int((np.abs(img.astype(np.int16) - np.array(bgr)).max(axis=-1) <= tol).sum())


def hex_bgr(colour: str) -> tuple[int, int, int]:
    r, g, b = (int(colour[k:k + 2], 16) for k in (1, 3, 5))
    return b, g, r


def test_report_renders_in_chromium(tmp_path):
    folder = make_folder(tmp_path / "fit")
    page = write_report(folder, ReportInfo(
        input_name="clip.mp4", size=(W, H), fps=30.0, num_frames=N,
        stages=("detect", "pose", "silhouette", "refine"),
        timings={"detect": 1.0, "pose": 0.5, "silhouette": 2.0, "refine": 3.0, "total": 7.0},
        template="default", messages=["fit: done"]))
    shot = tmp_path / "shot.png"
    log = screenshot(page, shot, tmp_path / "profile")
    assert log_errors(log) == []
    assert loaded_urls(log) == [page.resolve().as_uri()]
    img = cv2.imread(str(shot), cv2.IMREAD_COLOR)
    assert img is not None and img.shape == (WINDOW[1], WINDOW[0], 3)
    assert float(img.std()) > 10.0, "the screenshot is blank"
    assert colour_pixels(img, hex_bgr(PALETTE[0])) > 500, "no plotted line (first colour)"
    assert colour_pixels(img, hex_bgr(PALETTE[1])) > 100, "no second series (refine batch)"
    assert colour_pixels(img, THUMB_BGR, tol=20) > 5000, "no overlay thumbnail"


def test_the_log_checks_can_fail(tmp_path):
    page = tmp_path / "broken.html"
    page.write_text('<!DOCTYPE html><html><head><meta charset="utf-8"><title>x</title></head>'
                    '<body><img src="missing.png" alt=""><img src="http://127.0.0.1:9/x.png" '
                    'alt=""><script>console.error("boom");</script></body></html>',
                    encoding="utf-8")
    log = screenshot(page, tmp_path / "shot.png", tmp_path / "profile")
    assert any("boom" in line for line in log_errors(log))
    urls = loaded_urls(log)
    assert (tmp_path / "missing.png").as_uri() in urls and "http://127.0.0.1:9/x.png" in urls


@pytest.mark.parametrize("line", [
    '[1:1:1218/000000.1:INFO:CONSOLE:1] "Uncaught ReferenceError: f is not defined", source: x',
    "[1:1:1218/000000.1:ERROR:x.cc:1] Failed to load resource: net::ERR_FILE_NOT_FOUND",
])
def test_log_errors_match(line):
    assert log_errors("[1:1:1218/000000.1:ERROR:dbus/bus.cc:405] Failed to connect\n" + line) \
        == [line]


@pytest.mark.e2e
@pytest.mark.slow
def test_a_real_fit_report_renders_in_chromium(small_capture, tmp_path):
    _, fit = small_capture
    page = fit / "report.html"
    shot = tmp_path / "shot.png"
    log = screenshot(page, shot, tmp_path / "profile")
    assert log_errors(log) == []
    assert loaded_urls(log) == [page.resolve().as_uri()]
    img = cv2.imread(str(shot), cv2.IMREAD_COLOR)
    assert img is not None and float(img.std()) > 10.0, "the screenshot is blank"
    assert colour_pixels(img, hex_bgr(PALETTE[0])) > 500, "no plotted line"
