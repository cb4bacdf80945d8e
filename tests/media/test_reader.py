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
