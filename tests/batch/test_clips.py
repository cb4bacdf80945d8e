"""``torchcap.batch.clips``: the list file, stems and distinct folder names."""

from __future__ import annotations

from pathlib import Path

import pytest

from torchcap.batch.clips import RESERVED_NAMES, clip_stem, plan_clips, read_list, unique_names
from torchcap.errors import ConfigError, InputFileError


def test_read_list_skips_comments_and_blanks_and_resolves_against_the_list(tmp_path: Path
                                                                           ) -> None:
    (tmp_path / "lists").mkdir()
    listing = tmp_path / "lists" / "clips.txt"
    listing.write_text("# my takes\n\n  a.mp4  \n   # indented comment\n../b.mov\n"
                       "/abs/c.mp4\nframes/\n~/d.mp4\n", encoding="utf-8")
    got = read_list(listing)
    base = (tmp_path / "lists").resolve()
    assert got == [base / "a.mp4", base / "../b.mov", Path("/abs/c.mp4"), base / "frames",
                   Path.home() / "d.mp4"]


def test_read_list_errors(tmp_path: Path) -> None:
    with pytest.raises(InputFileError, match="does not exist"):
        read_list(tmp_path / "none.txt")
    with pytest.raises(InputFileError, match="is a folder"):
        read_list(tmp_path)
    bad = tmp_path / "bad.txt"
    bad.write_bytes(b"\xff\xfe\x00bad")
    with pytest.raises(InputFileError, match="cannot read"):
        read_list(bad)


def test_clip_stem(tmp_path: Path) -> None:
    (tmp_path / "frames.v2").mkdir()
    assert clip_stem("x/jump.mp4") == "jump"
    assert clip_stem("x/take.01.mov") == "take.01"
    assert clip_stem(tmp_path / "frames.v2") == "frames.v2"  # a folder keeps its whole name
    assert clip_stem(str(tmp_path / "frames.v2") + "/") == "frames.v2"


def test_unique_names_rule() -> None:
    assert unique_names(["a", "b", "a", "a", "A"]) == ["a", "b", "a-2", "a-3", "A-4"]
    # a literal "a-2" later in the list does not collide with the generated one
    assert unique_names(["a", "a", "a-2"]) == ["a", "a-2", "a-2-2"]
    # the batch's own names in ROOT are never taken by a clip
    assert unique_names(["batch", "Batch.json", ".batch"]) == ["batch", "Batch.json-2",
                                                               ".batch-2"]
    assert "batch.json" in RESERVED_NAMES


def test_plan_clips_gives_same_stems_distinct_folders(tmp_path: Path) -> None:
    for sub in ("x", "y"):
        (tmp_path / sub).mkdir()
        (tmp_path / sub / "walk.mp4").write_bytes(b"")
    listing = tmp_path / "list.txt"
    listing.write_text("y/walk.mp4\nmissing.mp4\n", encoding="utf-8")
    clips = plan_clips([str(tmp_path / "x" / "walk.mp4")], listing)
    assert [c.name for c in clips] == ["walk", "walk-2", "missing"]
    assert [c.kind for c in clips] == ["video", "video", "missing"]
    assert all(c.path.is_absolute() for c in clips)
    assert clips[1].path == (tmp_path / "y" / "walk.mp4").resolve()


def test_plan_clips_needs_a_clip(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="no clips"):
        plan_clips([])
    empty = tmp_path / "empty.txt"
    empty.write_text("# nothing\n\n", encoding="utf-8")
    with pytest.raises(ConfigError, match="lists none"):
        plan_clips([], empty)
