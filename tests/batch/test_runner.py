"""``torchcap batch`` without fitting: bad inputs, the root folder's rule, resuming.

``run_fit`` is replaced by a fake that writes a ``fit.json`` through the clip's
``OutputDir`` (the real one runs in test_batch_e2e.py), so the batch's own logic
is checked in milliseconds.
"""

from __future__ import annotations

import json
import socket
import sys
import time
from importlib.util import find_spec
from pathlib import Path
from typing import Any

import pytest
from helpers import skip_unless

import torchcap.fit.pipeline as pipeline
from torchcap.batch.runner import (
    effective_address,
    normalise_options,
    open_root,
    options_key,
    run_batch,
)
from torchcap.cli.main import main
from torchcap.errors import InputFileError
from torchcap.fit.outdir import OutputDir


class FakeFit:
    """Stands in for run_fit: ``bad*`` clips fail, ``stop_at`` raises KeyboardInterrupt."""

    def __init__(self, stop_at: str | None = None) -> None:
        self.calls: list[tuple[str, dict[str, Any]]] = []
        self.images: list[str] = []
        self.stop_at = stop_at

    def __call__(self, video: Any, images: Any, *, out: Any, log: Any = None,
                 **kw: Any) -> pipeline.FitSummary:
        clip = Path(video if video is not None else images)
        self.calls.append((clip.name, kw))
        if images is not None:
            self.images.append(clip.name)
        if clip.name == self.stop_at:
            raise KeyboardInterrupt
        if clip.name.startswith("bad"):
            raise InputFileError(f"{clip}: not a video\nOpenCV can decode")
        d = OutputDir.open(out, overwrite=kw["overwrite"], outputs=pipeline.OUTPUT_NAMES)
        d.write_text("fit.json", json.dumps({"clip": str(clip), "kw": sorted(kw)}))
        return pipeline.FitSummary(out_dir=d.path, files=[], num_frames=3, valid_frames=2,
                                   fps=30.0, size=(4, 4), cache_used=False, cache_reason="",
                                   timings={"pose": 1.0, "total": 2.0})


@pytest.fixture
def fake(monkeypatch: pytest.MonkeyPatch) -> FakeFit:
    f = FakeFit()
    monkeypatch.setattr(pipeline, "run_fit", f)
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    return f


def _clips(tmp_path: Path, *names: str) -> list[str]:
    out = []
    for name in names:
        p = tmp_path / "clips" / name
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(b"clip " + name.encode())
        out.append(str(p))
    return out


def _batch(root: Path) -> dict[str, Any]:
    return json.loads((root / "batch.json").read_text(encoding="utf-8"))


def _one_line_error(capsys: pytest.CaptureFixture[str], argv: list[str]) -> str:
    assert main(["batch", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("torchcap: error: ") and "\n" not in err, err
    return err


def test_a_failed_clip_is_recorded_and_the_others_go_on(
        tmp_path: Path, fake: FakeFit, capsys: pytest.CaptureFixture[str]) -> None:
    a, bad, b = _clips(tmp_path, "a.mp4", "bad.mp4", "sub/a.mp4")
    listing = tmp_path / "list.txt"
    listing.write_text(f"# takes\n{bad}\n\nclips/sub/a.mp4\nmissing.mp4\n", encoding="utf-8")
    root = tmp_path / "root"
    assert main(["batch", a, "--list", str(listing), "--out", str(root), "--quiet"]) == 1
    out, err = capsys.readouterr()
    assert "2 of 4 clips failed (bad, missing)" in err
    data = _batch(root)
    assert data["finished"] is True and data["counts"] == {"ok": 2, "failed": 2, "pending": 0}
    rows = {c["name"]: c for c in data["clips"]}
    assert list(rows) == ["a", "bad", "a-2", "missing"]
    assert rows["a"]["status"] == "ok" and rows["a"]["frames"] == 3
    assert rows["a"]["timings"] == {"pose": 1.0, "total": 2.0}
    assert rows["a"]["flagged_frames"] == 0 and rows["a"]["wall_s"] >= 0
    assert rows["a-2"]["out"] == str(root.absolute() / "a-2") and rows["a-2"]["clip"] == b
    assert rows["bad"]["status"] == "failed"
    assert rows["bad"]["error"] == f"{bad}: not a video OpenCV can decode"  # one line
    assert rows["missing"]["status"] == "failed" and "does not exist" in rows["missing"]["error"]
    assert (root / "a" / "fit.json").is_file() and (root / "a-2" / "fit.json").is_file()
    assert 'href="a/report.html"' in (root / "batch.html").read_text(encoding="utf-8")
    assert len(fake.calls) == 3  # the missing clip is never fitted
    kw = fake.calls[0][1]
    assert kw["quiet"] is True and kw["overwrite"] is False and kw["stages"] == "pose"


def test_only_missing_clips_exit_1(tmp_path: Path, fake: FakeFit,
                                   capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["batch", str(tmp_path / "nope.mp4"), "--out", str(tmp_path / "r")]) == 1
    assert "1 of 1 clips failed" in capsys.readouterr().err
    assert _batch(tmp_path / "r")["clips"][0]["status"] == "failed"


def test_a_rerun_skips_finished_clips_and_refits_on_change(
        tmp_path: Path, fake: FakeFit, capsys: pytest.CaptureFixture[str]) -> None:
    a, b = _clips(tmp_path, "a.mp4", "b.mp4")
    root = tmp_path / "root"
    argv = ["batch", a, b, "--out", str(root), "--quiet"]
    assert main(argv) == 0
    assert len(fake.calls) == 2
    capsys.readouterr()
    assert main(argv) == 0  # the same command: nothing to fit
    assert len(fake.calls) == 2
    err = capsys.readouterr().err
    assert "a: already fitted with these options" in err
    assert all(c["reused"] for c in _batch(root)["clips"])
    assert main([*argv, "--threads", "2"]) == 0  # threads do not change a result
    assert len(fake.calls) == 2
    assert main([*argv, "--set", "pose.wd=30"]) == 0  # other options do
    assert len(fake.calls) == 4
    Path(b).write_bytes(b"another clip")  # so does the clip
    assert main([*argv, "--set", "pose.wd=30"]) == 0
    assert [c[0] for c in fake.calls[4:]] == ["b.mp4"]
    (root / "a" / "fit.json").write_text("{}", encoding="utf-8")  # a fit.json not from it
    assert main([*argv, "--set", "pose.wd=30"]) == 0
    assert [c[0] for c in fake.calls[5:]] == ["a.mp4"]


def test_a_killed_driver_resumes(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                 capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    stopping = FakeFit(stop_at="b.mp4")
    monkeypatch.setattr(pipeline, "run_fit", stopping)
    clips = _clips(tmp_path, "a.mp4", "b.mp4", "c.mp4")
    root = tmp_path / "root"
    argv = ["batch", *clips, "--out", str(root), "--quiet"]
    assert main(argv) == 130  # interrupted inside b
    data = _batch(root)
    assert data["finished"] is False
    assert [c["status"] for c in data["clips"]] == ["ok", "pending", "pending"]
    assert "pending" in (root / "batch.html").read_text(encoding="utf-8")
    resumed = FakeFit()
    monkeypatch.setattr(pipeline, "run_fit", resumed)
    assert main(argv) == 0
    assert [c[0] for c in resumed.calls] == ["b.mp4", "c.mp4"]
    assert "a: already fitted" in capsys.readouterr().err
    assert _batch(root)["finished"] is True


def test_the_root_follows_fits_rule(tmp_path: Path, fake: FakeFit,
                                    capsys: pytest.CaptureFixture[str]) -> None:
    (a,) = _clips(tmp_path, "a.mp4")
    root = tmp_path / "root"
    root.mkdir()
    (root / "notes.txt").write_text("mine", encoding="utf-8")
    err = _one_line_error(capsys, [a, "--out", str(root)])
    assert "notes.txt" in err and "--overwrite" in err
    assert not (root / "batch.json").exists()
    assert main(["batch", a, "--out", str(root), "--overwrite", "--quiet"]) == 0
    assert (root / "notes.txt").read_text(encoding="utf-8") == "mine"  # left untouched
    assert fake.calls[-1][1]["overwrite"] is True  # and passed on to every clip's fit
    capsys.readouterr()
    # a foreign file named like the batch's own output is refused even with --overwrite
    other = tmp_path / "other"
    other.mkdir()
    (other / "batch.json").write_text("{}", encoding="utf-8")
    err = _one_line_error(capsys, [a, "--out", str(other), "--overwrite"])
    assert "batch.json" in err


def test_open_root_leaves_clip_folders_to_fit(tmp_path: Path) -> None:
    root = tmp_path / "root"
    earlier = OutputDir.open(root / "old", outputs=["fit.json"])
    earlier.write_text("fit.json", "{}")  # an earlier batch's clip: torchcap's own files
    (root / "walk").mkdir()
    (root / "walk" / "mine.txt").write_text("x", encoding="utf-8")  # fit checks this one
    assert open_root(root, ["walk"]).foreign == []
    (root / "stray").mkdir()
    (root / "stray" / "x.txt").write_text("x", encoding="utf-8")
    with pytest.raises(InputFileError, match="stray/x.txt"):
        open_root(root, ["walk"])
    (root / "stray" / "x.txt").unlink()
    (root / "old" / "added.txt").write_text("x", encoding="utf-8")  # now old/ is not clean
    with pytest.raises(InputFileError, match=r"root holds old/\S+ \(and 2 more\)"):
        open_root(root, ["walk"])
    assert open_root(root, ["walk"], overwrite=True).foreign[0].startswith("old/")


def test_a_clip_folder_with_foreign_files_fails_that_clip_only(
        tmp_path: Path, fake: FakeFit, capsys: pytest.CaptureFixture[str]) -> None:
    a, b = _clips(tmp_path, "a.mp4", "b.mp4")
    root = tmp_path / "root"
    (root / "a").mkdir(parents=True)
    (root / "a" / "mine.txt").write_text("x", encoding="utf-8")
    assert main(["batch", a, b, "--out", str(root), "--quiet"]) == 1
    rows = {c["name"]: c for c in _batch(root)["clips"]}
    assert rows["a"]["status"] == "failed" and "mine.txt" in rows["a"]["error"]
    assert rows["b"]["status"] == "ok"


def test_user_errors_exit_2_before_anything_is_written(
        tmp_path: Path, fake: FakeFit, capsys: pytest.CaptureFixture[str]) -> None:
    (a,) = _clips(tmp_path, "a.mp4")
    root = tmp_path / "root"
    assert "no clips" in _one_line_error(capsys, ["--out", str(root)])
    assert "clip list" in _one_line_error(capsys, ["--list", str(tmp_path / "x.txt"),
                                                   "--out", str(root)])
    assert "stage" in _one_line_error(capsys, [a, "--out", str(root), "--stages", "nope"])
    assert "--fov" in _one_line_error(capsys, [a, "--out", str(root), "--fov", "wide"])
    assert "does not exist" in _one_line_error(capsys, [a, "--out", str(root), "--template",
                                                        str(tmp_path / "t.glb")])
    assert "--retries" in _one_line_error(capsys, [a, "--out", str(root), "--retries", "-1"])
    assert not root.exists() and fake.calls == []


def test_without_ray_the_address_names_the_extra(
        tmp_path: Path, fake: FakeFit, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    (a,) = _clips(tmp_path, "a.mp4")
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray raises ImportError
    err = _one_line_error(capsys, [a, "--out", str(tmp_path / "r"), "--ray-address", "local"])
    assert "pip install 'torchcap[cluster]'" in err
    monkeypatch.setenv("RAY_ADDRESS", "127.0.0.1:6379")
    err = _one_line_error(capsys, [a, "--out", str(tmp_path / "r")])
    assert "pip install 'torchcap[cluster]'" in err
    assert not (tmp_path / "r").exists()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_an_unreachable_address_is_a_quick_one_line_error(
        tmp_path: Path, fake: FakeFit, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    skip_unless(find_spec("ray") is not None, "ray is not installed (pip install 'torchcap[dev]')")
    (a,) = _clips(tmp_path, "a.mp4")
    root = tmp_path / "root"
    for address in (f"127.0.0.1:{_free_port()}", f"ray://127.0.0.1:{_free_port()}"):
        t0 = time.monotonic()
        err = _one_line_error(capsys, [a, "--out", str(root), "--ray-address", address])
        assert time.monotonic() - t0 < 30
        assert f"cannot reach a Ray cluster at {address}" in err
    assert "HOST:PORT" in _one_line_error(capsys, [a, "--out", str(root), "--ray-address",
                                                   "nowhere"])
    monkeypatch.setenv("RAY_ADDRESS", f"127.0.0.1:{_free_port()}")  # honoured without the option
    assert "cannot reach" in _one_line_error(capsys, [a, "--out", str(root)])
    assert not root.exists() and fake.calls == []


def test_effective_address_follows_ray(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    assert effective_address(None) is None
    assert effective_address("auto") == "auto"
    monkeypatch.setenv("RAY_ADDRESS", "head:6379")
    assert effective_address(None) == "head:6379"
    assert effective_address("auto") == "head:6379"
    assert effective_address("local") == "local"
    assert effective_address("other:1") == "other:1"
    monkeypatch.setenv("RAY_ADDRESS", "")
    assert effective_address(None) is None


def test_options_key(tmp_path: Path) -> None:
    (a,) = _clips(tmp_path, "a.mp4")
    base = normalise_options({"stages": "pose", "overrides": [], "threads": 1})
    key = options_key(Path(a), base)
    assert key == options_key(Path(a), {**base, "threads": 4, "quiet": True})
    assert key != options_key(Path(a), {**base, "overrides": ["pose.wd=30"]})
    assert key != options_key(Path(a), {**base, "stages": "silhouette"})
    Path(a).write_bytes(b"changed clip")
    assert key != options_key(Path(a), base)


def test_run_batch_as_a_library(tmp_path: Path, fake: FakeFit) -> None:
    from torchcap.batch import plan_clips

    lines: list[str] = []
    frames = tmp_path / "clips" / "frames"
    frames.mkdir(parents=True)
    (frames / "0001.png").write_bytes(b"")
    result = run_batch(plan_clips([*_clips(tmp_path, "a.mp4", "bad.mp4"), str(frames)]),
                       tmp_path / "r", {"stages": "pose"}, quiet=True, log=lines.append)
    assert [r.status for r in result.results] == ["ok", "failed", "ok"]
    assert fake.images == ["frames"]  # a folder is fitted as --images
    assert (tmp_path / "r" / "frames" / "fit.json").is_file()
    assert [r.name for r in result.failed] == ["bad"]
    assert [f.name for f in result.files] == ["batch.json", "batch.html"]
    assert any("[2/3] bad: failed" in line for line in lines)
