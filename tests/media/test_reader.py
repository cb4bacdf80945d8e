"""FrameReader: one open per run, frames kept within the budget, streamed beyond it."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from torchcap.errors import ConfigError, InputFileError
from torchcap.media.reader import FrameReader
from torchcap.media.sources import FrameSource, ImageFrames


class Counted(FrameSource):
    """Three 4x2 frames; counts how often it is opened."""

    opened = 0

    def __init__(self) -> None:
        Counted.opened += 1
        self.name, self.width, self.height, self.fps, self.count = "c", 4, 2, 30.0, 3
        self.closed = False

    def __iter__(self):  # type: ignore[no-untyped-def]
        for k in range(3):
            yield np.full((2, 4, 3), k, np.uint8)

    def close(self) -> None:
        self.closed = True


def _values(reader: FrameReader) -> list[int]:
    return [int(f[0, 0, 0]) for f in reader]


def test_kept_within_the_budget() -> None:
    Counted.opened = 0
    reader = FrameReader(Counted, budget_bytes=3 * 24)
    assert Counted.opened == 1 and (reader.width, reader.height, reader.count) == (4, 2, 3)
    assert _values(reader) == [0, 1, 2] and reader.cached
    assert _values(reader) == [0, 1, 2] and reader.decodes == 1 and Counted.opened == 1
    frame = next(iter(reader))
    with pytest.raises(ValueError):
        frame[0, 0, 0] = 9  # shared by every pass: read-only


@pytest.mark.parametrize("budget", [0, 3 * 24 - 1])
def test_streamed_beyond_the_budget(budget: int) -> None:
    Counted.opened = 0
    reader = FrameReader(Counted, budget_bytes=budget)
    assert _values(reader) == [0, 1, 2] and not reader.cached
    assert _values(reader) == [0, 1, 2] and reader.decodes == 2 and Counted.opened == 2


def test_an_unfinished_pass_keeps_nothing() -> None:
    reader = FrameReader(Counted, budget_bytes=1 << 20)
    it = iter(reader)
    next(it)
    it.close()  # type: ignore[attr-defined]
    assert not reader.cached
    assert _values(reader) == [0, 1, 2] and reader.decodes == 2


def test_open_images_once_and_bad_input(tmp_path: Path) -> None:
    for k in range(2):
        cv2.imwrite(str(tmp_path / f"{k}.png"), np.full((5, 6, 3), 40 * k, np.uint8))
    reader = FrameReader.open(images=tmp_path, budget_mb=1)
    assert reader.info.exact_count and reader.info.count == 2
    assert reader.info.fingerprint["kind"] == "images"
    assert [int(f[0, 0, 0]) for f in reader] == [0, 40] and reader.cached
    with pytest.raises(ConfigError, match="pass exactly one of --video FILE and --images DIR"):
        FrameReader.open()
    with pytest.raises(ConfigError, match="pass exactly one"):
        FrameReader.open(video=tmp_path / "a.mp4", images=tmp_path)
    with pytest.raises(ConfigError, match="runtime.frame_cache_mb must be >= 0"):
        FrameReader.open(images=tmp_path, budget_mb=-1)
    with pytest.raises(InputFileError, match="no such video file"):
        FrameReader.open(video=tmp_path / "missing.mp4")
    assert isinstance(ImageFrames(tmp_path), FrameSource)


def test_a_last_pass_keeps_nothing() -> None:
    Counted.opened = 0
    reader = FrameReader(Counted, budget_bytes=1 << 20)
    reader.keep = False
    assert _values(reader) == [0, 1, 2] and not reader.cached
    reader.keep = True
    assert _values(reader) == [0, 1, 2] and reader.cached and reader.decodes == 2


def test_preview_from_the_source_then_from_the_kept_frames(tmp_path: Path) -> None:
    for i in range(4):
        cv2.imwrite(str(tmp_path / f"{i}.png"), np.full((2, 3, 3), 10 * i, np.uint8))
    reader = FrameReader.open(images=tmp_path, budget_mb=1)
    ahead = reader.preview(4, 2)
    assert ahead is not None and [int(f[0, 0, 0]) for _, f in ahead] == [0, 20]
    assert len(list(reader)) == 4 and reader.cached
    kept = reader.preview(4, 3)
    assert kept is not None and [i for i, _ in kept] == [0, 3]
    assert reader.decodes == 1


def test_preview_of_a_source_that_cannot_look_ahead() -> None:
    reader = FrameReader(Counted, budget_bytes=1 << 20)
    assert reader.preview(2) is None
    list(reader)
    assert reader.preview(2) is not None  # the kept frames can


def test_preview_after_a_streamed_pass_opens_and_closes_a_fresh_source() -> None:
    reader = FrameReader(Counted, budget_bytes=0)
    list(reader)
    before = Counted.opened
    assert reader.preview(2) is None  # Counted cannot look ahead; the fresh one is closed
    assert Counted.opened == before + 1


def _clip(path: Path, n: int = 20) -> Path:
    """A small synthetic clip: a bright square moving over noise (mp4v)."""
    rng = np.random.default_rng(0)
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 25.0, (96, 64))
    for k in range(n):
        f = rng.integers(0, 255, (64, 96, 3), dtype=np.uint8)
        f[20:40, 4 * k:4 * k + 20] = 255
        w.write(f)
    w.release()
    return path


@pytest.mark.parametrize("keep", [0.95, 0.2])
def test_a_truncated_video_is_warned_about_or_refused(tmp_path: Path, keep: float) -> None:
    from helpers import truncate_mp4

    cut = truncate_mp4(_clip(tmp_path / "full.mp4"), tmp_path / "cut.mp4", keep)
    said: list[str] = []
    reader = FrameReader.open(video=cut, warn=said.append)
    assert reader.declared == 20
    if keep > 0.5:
        n = len(list(reader))
        assert 10 <= n < 20
        assert said == [f"warning: {cut}: the container says 20 frames but only {n} decode "
                        f"(truncated or corrupt); using the {n} frames"]
        assert reader.input_frames() == {"declared": 20, "decoded": n, "unreadable": [],
                                         "partial": True}
        assert len(list(reader)) == n and len(said) == 1  # checked once
    else:
        with pytest.raises(InputFileError, match=r"the container says 20 frames but only \d "
                           r"decode .*re-export or re-download the video, or pass "
                           r"--allow-partial"):
            list(reader)
        allowed = FrameReader.open(video=cut, warn=said.append, allow_partial=True)
        n = len(list(allowed))
        assert 0 < n < 10 and allowed.input_frames()["partial"]
        assert said[-1].endswith(f"using the {n} frames")


def test_a_whole_video_is_not_partial(tmp_path: Path) -> None:
    said: list[str] = []
    reader = FrameReader.open(video=_clip(tmp_path / "full.mp4"), warn=said.append)
    assert reader.input_frames()["decoded"] is None  # before a full pass
    assert len(list(reader)) == 20 and not said
    assert reader.input_frames() == {"declared": 20, "decoded": 20, "unreadable": [],
                                     "partial": False}


@pytest.mark.parametrize("bad", [1, 3])
def test_unreadable_images_follow_the_same_rule(tmp_path: Path, bad: int) -> None:
    for k in range(5):
        cv2.imwrite(str(tmp_path / f"{k}.png"), np.full((5, 6, 3), 40 * k, np.uint8))
    for k in range(5 - bad, 5):
        (tmp_path / f"{k}.png").write_bytes(b"broken")
    said: list[str] = []
    reader = FrameReader.open(images=tmp_path, warn=said.append)
    names = [f"{k}.png" for k in range(5 - bad, 5)]
    if bad == 1:
        assert [int(f[0, 0, 0]) for f in reader] == [0, 40, 80, 120]
        assert said == [f"warning: {tmp_path}: 1 of 5 images cannot be read (4.png), 4 can; "
                        "using the 4 frames"]
        assert reader.input_frames() == {"declared": 5, "decoded": 4, "unreadable": names,
                                         "partial": True}
    else:
        with pytest.raises(InputFileError, match=r"3 of 5 images cannot be read \(2.png, 3.png, "
                           r"4.png\), 2 can; .*replace or remove the unreadable images, or "
                           "pass --allow-partial"):
            list(reader)
