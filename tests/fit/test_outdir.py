"""Output-folder safety: the manifest decides which files torchcap may replace."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from torchcap.errors import InputFileError
from torchcap.fit.outdir import MANIFEST_NAME, OutputDir, foreign_files, read_manifest

OUTPUTS = ("motion.npz", "config.yaml")


def _run(folder: Path, text: str, *, overwrite: bool = False) -> OutputDir:
    out = OutputDir.open(folder, overwrite=overwrite, outputs=OUTPUTS)
    out.write_text("motion.npz", text)
    out.write_text("config.yaml", f"cfg {text}\n")
    return out


def test_new_folder(tmp_path: Path) -> None:
    folder = tmp_path / "a" / "run"
    out = OutputDir.open(folder, outputs=OUTPUTS)
    assert not folder.exists()  # nothing is created before the first write
    assert out.foreign == []
    _run(folder, "one")
    assert (folder / "motion.npz").read_text() == "one"
    assert read_manifest(folder) == set(OUTPUTS)
    data = json.loads((folder / MANIFEST_NAME).read_text())
    assert data["format"] == "torchcap-outdir" and data["files"] == sorted(OUTPUTS)
    assert foreign_files(folder) == []


def test_empty_folder(tmp_path: Path) -> None:
    folder = tmp_path / "run"
    folder.mkdir()
    _run(folder, "one")
    assert sorted(p.name for p in folder.iterdir()) == sorted([*OUTPUTS, MANIFEST_NAME])


def test_rerun_replaces_own_files(tmp_path: Path) -> None:
    folder = tmp_path / "run"
    _run(folder, "one")
    _run(folder, "two")  # no --overwrite needed for torchcap's own files
    assert (folder / "motion.npz").read_text() == "two"
    assert (folder / "config.yaml").read_text() == "cfg two\n"
    assert not [p for p in folder.iterdir() if ".tmp" in p.name]


def test_foreign_file_refused(tmp_path: Path) -> None:
    folder = tmp_path / "run"
    _run(folder, "one")
    (folder / "notes.txt").write_text("mine")
    with pytest.raises(InputFileError, match=r"notes\.txt.*--overwrite") as info:
        OutputDir.open(folder, outputs=OUTPUTS)
    assert "\n" not in str(info.value)
    assert (folder / "motion.npz").read_text() == "one"


def test_foreign_file_in_subfolder_refused(tmp_path: Path) -> None:
    folder = tmp_path / "run"
    (folder / "sub").mkdir(parents=True)
    (folder / "sub" / "x.bin").write_bytes(b"\x00")
    assert foreign_files(folder) == ["sub/x.bin"]
    with pytest.raises(InputFileError, match="sub/x.bin"):
        OutputDir.open(folder, outputs=OUTPUTS)


def test_overwrite_leaves_foreign_file_untouched(tmp_path: Path) -> None:
    folder = tmp_path / "run"
    _run(folder, "one")
    foreign = folder / "notes.bin"
    payload = bytes(range(256)) * 3
    foreign.write_bytes(payload)
    stat = foreign.stat()
    out = _run(folder, "two", overwrite=True)
    assert out.foreign == ["notes.bin"]
    out.prune()
    assert foreign.read_bytes() == payload
    assert foreign.stat().st_mtime_ns == stat.st_mtime_ns
    assert (folder / "motion.npz").read_text() == "two"
    assert "notes.bin" not in read_manifest(folder)  # still foreign: the next run asks again
    with pytest.raises(InputFileError, match="notes.bin"):
        OutputDir.open(folder, outputs=OUTPUTS)


def test_overwrite_never_replaces_a_foreign_file_named_like_an_output(tmp_path: Path) -> None:
    folder = tmp_path / "run"
    folder.mkdir()
    (folder / "config.yaml").write_text("user's own")
    with pytest.raises(InputFileError, match=r"config\.yaml was not written by torchcap"):
        OutputDir.open(folder, overwrite=True, outputs=OUTPUTS)
    out = OutputDir.open(folder, overwrite=True)  # outputs not declared: claim refuses
    with pytest.raises(InputFileError, match="refusing to replace"):
        out.write_text("config.yaml", "x")
    assert (folder / "config.yaml").read_text() == "user's own"


def test_unreadable_manifest_makes_everything_foreign(tmp_path: Path) -> None:
    folder = tmp_path / "run"
    _run(folder, "one")
    (folder / MANIFEST_NAME).write_text("{not json")
    assert read_manifest(folder) == set()
    assert foreign_files(folder) == sorted(OUTPUTS)
    with pytest.raises(InputFileError):
        OutputDir.open(folder, outputs=())


def test_out_is_a_file(tmp_path: Path) -> None:
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(InputFileError, match="is not a folder"):
        OutputDir.open(f)


def test_prune_drops_missing_entries(tmp_path: Path) -> None:
    folder = tmp_path / "run"
    out = _run(folder, "one")
    (folder / "config.yaml").unlink()
    out.prune()
    assert read_manifest(folder) == {"motion.npz"}


def test_a_killed_write_leaves_no_foreign_file(tmp_path: Path) -> None:
    from torchcap.atomic import atomic_path

    out = OutputDir.open(tmp_path / "run", outputs=["motion.npz", "meshes/f.ply"])
    out.write_text("motion.npz", "x")
    out.claim("meshes/f.ply")
    leftovers = []
    for name in ("motion.npz", "meshes/f.ply"):  # the temporary files a SIGKILL leaves
        cm = atomic_path(out.file(name))
        leftovers.append(cm.__enter__())
        leftovers[-1].write_text("partial")
    (tmp_path / "run" / ".other.abcdefgh.tmp.npz").write_text("not ours")  # no such output
    assert foreign_files(tmp_path / "run") == [".other.abcdefgh.tmp.npz"]
    again = OutputDir.open(tmp_path / "run", overwrite=True, outputs=["motion.npz"])
    again.prune()
    assert not any(p.exists() for p in leftovers)
    assert (tmp_path / "run" / ".other.abcdefgh.tmp.npz").exists()  # never touched


def test_a_killed_manifest_rewrite_leaves_no_foreign_file(tmp_path: Path) -> None:
    from torchcap.atomic import atomic_path

    out = OutputDir.open(tmp_path / "run", outputs=["motion.npz"])
    out.write_text("motion.npz", "x")
    cm = atomic_path(out.file(MANIFEST_NAME))  # a SIGKILL while the manifest is rewritten
    tmp = cm.__enter__()
    tmp.write_text("{partial")
    assert tmp.name.startswith("..torchcap.") and foreign_files(tmp_path / "run") == []
    OutputDir.open(tmp_path / "run", outputs=["motion.npz"]).prune()  # no --overwrite needed
    assert not tmp.exists()
