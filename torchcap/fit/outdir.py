"""Output-folder safety: torchcap replaces only the files it wrote itself.

Every output folder of ``torchcap fit`` holds a manifest, ``.torchcap.json``,
listing the files torchcap wrote there (paths relative to the folder, ``/``
separated). A folder is usable when it does not exist, is empty, or holds only
files named in its manifest (and the manifest). Any other file is *foreign*:
without ``overwrite`` the folder is refused; with it torchcap proceeds but
never deletes or modifies a foreign file, so a foreign file that has the name
of an output is refused even then.

A name is added to the manifest *before* its file is written, so a run that is
interrupted between the two leaves no unlisted output behind. All writes are
atomic (:mod:`torchcap.atomic`); the temporary file of a write that a killed
process left behind (``.<stem>.XXXXXXXX.tmp<suffixes>`` beside a listed name,
:func:`is_leftover`) is torchcap's too: it is not foreign, and :meth:`OutputDir.prune`
(at the end of a run) deletes it.

Example:
    >>> import tempfile
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     out = OutputDir.open(Path(tmp) / "run", outputs=["a.txt"])
    ...     _ = out.write_text("a.txt", "hello")
    ...     sorted(read_manifest(out.path))
    ['a.txt']
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path, PurePosixPath

from torchcap._version import __version__
from torchcap.atomic import atomic_path, atomic_write_bytes
from torchcap.errors import InputFileError

MANIFEST_NAME = ".torchcap.json"
"""The manifest file inside an output folder."""

MANIFEST_FORMAT = "torchcap-outdir"
MANIFEST_VERSION = 1


def read_manifest(folder: str | os.PathLike[str]) -> set[str]:
    """Names listed in a folder's manifest.

    Args:
        folder: The output folder.

    Returns:
        The relative paths torchcap recorded; empty when there is no manifest
        or it cannot be read (then every file counts as foreign).
    """
    path = Path(folder) / MANIFEST_NAME
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return set()
    if not isinstance(data, dict) or data.get("format") != MANIFEST_FORMAT:
        return set()
    files = data.get("files")
    if not isinstance(files, list):
        return set()
    return {f for f in files if isinstance(f, str)}


def is_leftover(rel: str, owned: set[str]) -> bool:
    """Whether ``rel`` is the temporary file of an atomic write of an owned name.

    :func:`torchcap.atomic.atomic_path` writes ``dir/name.ext`` through
    ``dir/.name.XXXXXXXX.tmp.ext`` and renames it; a process killed in between
    leaves that file behind. The manifest itself (:data:`MANIFEST_NAME`) counts as
    owned: a process killed while it rewrote the manifest leaves its temporary file.

    Example:
        >>> is_leftover("a/.motion.k2j_9x0q.tmp.npz", {"a/motion.npz"})
        True
        >>> is_leftover(".motion.k2j_9x0q.tmp.npz", {"a/motion.npz"})
        False
        >>> is_leftover("..torchcap.jlyd78_8.tmp.json", set())
        True
    """
    path = PurePosixPath(rel)
    name = path.name
    if not name.startswith(".") or ".tmp" not in name:
        return False
    for other in (*owned, MANIFEST_NAME):
        o = PurePosixPath(other)
        if o.parent != path.parent:
            continue
        head, tail = f".{o.stem}.", f".tmp{''.join(o.suffixes)}"  # as atomic_path names it
        middle = name[len(head):len(name) - len(tail)]
        if (name.startswith(head) and name.endswith(tail) and len(name) > len(head) + len(tail)
                and "." not in middle):
            return True
    return False


def _all_files(folder: Path) -> list[str]:
    out: list[str] = []
    for root, dirs, files in os.walk(folder):
        dirs.sort()
        rel_root = Path(root).relative_to(folder)
        for name in sorted(files):
            out.append((rel_root / name).as_posix())
    return out


def foreign_files(folder: str | os.PathLike[str]) -> list[str]:
    """Files of a folder that torchcap did not write (not in the manifest).

    Args:
        folder: The output folder (may be missing).

    Returns:
        Their relative paths, sorted; empty for a missing or empty folder.
    """
    d = Path(folder)
    if not d.is_dir():
        return []
    owned = read_manifest(d)
    return [f for f in _all_files(d)
            if f != MANIFEST_NAME and f not in owned and not is_leftover(f, owned)]


def check_writable(folder: str | os.PathLike[str]) -> None:
    """Raise unless files can be written in ``folder`` (or it can be created).

    A temporary file (or, for a missing folder, a temporary folder in its
    nearest existing parent) is created and removed again; nothing is left behind.

    Raises:
        InputFileError: Naming the folder and the reason, e.g. a read-only file system.
    """
    d = Path(folder)
    probe = d
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    try:
        if not probe.is_dir():
            raise NotADirectoryError(20, "not a folder", str(probe))
        if probe == d:
            fd, name = tempfile.mkstemp(prefix=".torchcap-probe.", dir=d)
            os.close(fd)
            os.unlink(name)
        else:
            os.rmdir(tempfile.mkdtemp(prefix=".torchcap-probe.", dir=probe))
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise InputFileError(f"cannot write to {d} ({reason} at {probe}); choose a writable "
                             "folder with --out") from None


class OutputDir:
    """An output folder checked by :meth:`open`; writes go through the manifest.

    Attributes:
        path: The folder.
        owned: Names in the manifest (written by torchcap, now or before).
        foreign: Files torchcap did not write; they are never touched.
    """

    def __init__(self, path: Path, owned: set[str], foreign: list[str]) -> None:
        self.path = path
        self.owned = set(owned)
        self.foreign = list(foreign)

    @classmethod
    def open(cls, path: str | os.PathLike[str], *, overwrite: bool = False,
             outputs: Iterable[str] = ()) -> OutputDir:
        """Check a folder for use as output; nothing is created yet.

        Args:
            path: The folder (created on the first write).
            overwrite: Proceed even if the folder holds foreign files (they stay untouched).
            outputs: Names the run will write; a foreign file with one of these
                names is refused even with ``overwrite``.

        Returns:
            The :class:`OutputDir`.

        Raises:
            InputFileError: If ``path`` is a file, cannot be written (a read-only
                path; :func:`check_writable`), or holds foreign files (see above).
        """
        d = Path(path)
        if d.exists() and not d.is_dir():
            raise InputFileError(f"{d} exists and is not a folder; choose another --out")
        check_writable(d)
        foreign = foreign_files(d)
        clash = [f for f in foreign if f in set(outputs)]
        if clash:
            raise InputFileError(
                f"{d / clash[0]} was not written by torchcap and would be replaced; move it away "
                "or choose another --out (--overwrite never replaces files torchcap did not write)")
        if foreign and not overwrite:
            more = f" (and {len(foreign) - 1} more)" if len(foreign) > 1 else ""
            raise InputFileError(
                f"{d} holds {foreign[0]}{more}, which torchcap did not write; pass --overwrite "
                "to write there anyway (such files are left untouched) or choose another --out")
        owned = read_manifest(d) if d.is_dir() else set()
        return cls(d, owned, foreign)

    def file(self, name: str) -> Path:
        """The path of output ``name`` (relative, ``/`` separated)."""
        return self.path / name

    def claim(self, name: str) -> Path:
        """Record ``name`` in the manifest (before writing it) and return its path.

        Raises:
            InputFileError: If ``name`` is a foreign file.
        """
        rel = Path(name).as_posix()
        if rel in self.foreign or rel == MANIFEST_NAME:
            raise InputFileError(f"{self.path / rel} was not written by torchcap; refusing to "
                                 "replace it")
        if rel not in self.owned:
            self.owned.add(rel)
            self._write_manifest()
        return self.path / rel

    def claim_all(self, names: Iterable[str]) -> list[Path]:
        """Record many names in the manifest at once (one manifest write); their paths.

        Raises:
            InputFileError: If one of them is a foreign file (nothing is recorded then).
        """
        rels = [Path(name).as_posix() for name in names]
        for rel in rels:
            if rel in self.foreign or rel == MANIFEST_NAME:
                raise InputFileError(f"{self.path / rel} was not written by torchcap; refusing "
                                     "to replace it")
        if not set(rels) <= self.owned:
            self.owned.update(rels)
            self._write_manifest()
        return [self.path / rel for rel in rels]

    def _write_manifest(self) -> None:
        data = {"format": MANIFEST_FORMAT, "version": MANIFEST_VERSION, "torchcap": __version__,
                "files": sorted(self.owned)}
        atomic_write_bytes(self.path / MANIFEST_NAME,
                           (json.dumps(data, indent=2) + "\n").encode("utf-8"))

    def remove(self, name: str) -> None:
        """Delete the owned file ``name`` (if it exists) and drop it from the manifest."""
        rel = Path(name).as_posix()
        if rel not in self.owned:
            return
        (self.path / rel).unlink(missing_ok=True)
        self.owned.discard(rel)
        self._write_manifest()

    def drop_folder(self, folder: str) -> None:
        """Delete the owned files under ``folder``, then the folder if it is empty; prune."""
        prefix = Path(folder).as_posix() + "/"
        for name in sorted(n for n in self.owned if n.startswith(prefix)):
            (self.path / name).unlink(missing_ok=True)
        path = self.path / folder
        if path.is_dir() and not any(path.iterdir()):
            path.rmdir()
        self.prune()

    def prune(self) -> None:
        """Drop manifest entries whose files no longer exist (rewrites the manifest).

        Temporary files that a killed write left beside owned names (:func:`is_leftover`)
        are deleted.
        """
        if self.path.is_dir():
            for rel in _all_files(self.path):
                if rel not in self.owned and is_leftover(rel, self.owned):
                    (self.path / rel).unlink(missing_ok=True)
        self.owned = {f for f in self.owned if (self.path / f).exists()}
        self._write_manifest()

    @contextlib.contextmanager
    def atomic(self, name: str) -> Iterator[Path]:
        """Claim ``name`` and yield a temporary path renamed onto it on success."""
        target = self.claim(name)
        with atomic_path(target) as tmp:
            yield tmp

    def write_bytes(self, name: str, data: bytes) -> Path:
        """Claim ``name`` and write ``data`` to it atomically."""
        target = self.claim(name)
        atomic_write_bytes(target, data)
        return target

    def write_text(self, name: str, text: str) -> Path:
        """Claim ``name`` and write UTF-8 ``text`` to it atomically."""
        return self.write_bytes(name, text.encode("utf-8"))
