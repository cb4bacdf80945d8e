"""The clips of ``torchcap batch``: the list file, and one output folder per clip.

A clip is a video file or a folder of images. They come from the command line
and from a list file (:func:`read_list`: one path per line, ``#`` comments and
blank lines ignored, relative paths relative to the list file's folder), in that
order. Each clip is fitted into ``ROOT/<name>/``, where the name is the clip's
stem (:func:`clip_stem`) made unique (:func:`unique_names`): the first clip with
a stem gets ``<stem>``, the next ones ``<stem>-2``, ``<stem>-3``, ... in list
order, skipping names already taken (compared ignoring case, for file systems
that do) and the names the batch itself writes in ``ROOT``.

Example:
    >>> unique_names(["walk", "jump", "walk", "Walk"])
    ['walk', 'jump', 'walk-2', 'Walk-3']
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

from torchcap.errors import ConfigError, InputFileError

RESERVED_NAMES = ("batch.json", "batch.html", ".batch", ".torchcap.json")
"""Names in ``ROOT`` that the batch writes itself; no clip folder takes them."""


@dataclass(frozen=True)
class Clip:
    """One clip of a batch.

    Attributes:
        source: The path as given (on the command line or in the list file).
        path: The absolute path (list entries resolved against the list's folder).
        name: The clip's folder name under the batch's root.
    """

    source: str
    path: Path
    name: str

    @property
    def kind(self) -> str:
        """``"video"`` (a file), ``"images"`` (a folder) or ``"missing"``."""
        if self.path.is_dir():
            return "images"
        if self.path.is_file():
            return "video"
        return "missing"


def read_list(path: str | os.PathLike[str]) -> list[Path]:
    """The clip paths of a list file.

    Args:
        path: A text file, one clip path per line; blank lines and lines whose
            first non-blank character is ``#`` are ignored; ``~`` is expanded and
            relative paths are taken relative to the list file's folder.

    Returns:
        The paths, absolute, in the file's order (missing ones included: the
        batch records them as failed).

    Raises:
        InputFileError: If the list file cannot be read.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputFileError(f"clip list {p} does not exist") from None
    except IsADirectoryError:
        raise InputFileError(f"clip list {p} is a folder; --list takes a text file with one "
                             "clip path per line") from None
    except (OSError, UnicodeDecodeError) as exc:
        reason = getattr(exc, "strerror", None) or type(exc).__name__
        raise InputFileError(f"cannot read clip list {p} ({reason})") from None
    base = p.resolve().parent
    out = []
    for line in text.splitlines():
        entry = line.strip()
        if not entry or entry.startswith("#"):
            continue
        clip = Path(entry).expanduser()
        out.append(clip if clip.is_absolute() else base / clip)
    return out


def clip_stem(path: str | os.PathLike[str]) -> str:
    """A clip's folder name before it is made unique: a file's stem, a folder's name.

    Example:
        >>> clip_stem("takes/jump.mp4"), clip_stem("takes/frames/"), clip_stem("a.b.mov")
        ('jump', 'frames', 'a.b')
    """
    p = Path(path)
    if not p.name or p.name in (".", ".."):
        p = p.resolve()
    stem = p.name if p.is_dir() else p.stem
    return stem or "clip"


def unique_names(stems: Iterable[str], reserved: Iterable[str] = RESERVED_NAMES) -> list[str]:
    """Distinct folder names for ``stems``, in order: ``stem``, ``stem-2``, ``stem-3``, ...

    Args:
        stems: The clips' stems (:func:`clip_stem`).
        reserved: Names no clip may take (compared ignoring case).

    Returns:
        One name per stem; names differ even ignoring case.
    """
    taken = {r.casefold() for r in reserved}
    out = []
    for stem in stems:
        name, k = stem, 2
        while name.casefold() in taken:
            name, k = f"{stem}-{k}", k + 1
        taken.add(name.casefold())
        out.append(name)
    return out


def plan_clips(paths: Sequence[str | os.PathLike[str]],
               list_file: str | os.PathLike[str] | None = None) -> list[Clip]:
    """The clips of a batch: ``paths`` (relative to the current folder), then the list file's.

    Args:
        paths: Clips given on the command line.
        list_file: ``--list``: a file read by :func:`read_list`.

    Returns:
        The clips with their folder names.

    Raises:
        ConfigError: If there is no clip at all.
        InputFileError: If the list file cannot be read.
    """
    sources = [(str(p), Path(p).expanduser().absolute()) for p in paths]
    if list_file is not None:
        sources += [(str(p), p) for p in read_list(list_file)]
    if not sources:
        where = f" ({list_file} lists none)" if list_file is not None else ""
        raise ConfigError(f"no clips to fit{where}: pass video files or image folders, or "
                          "--list FILE")
    names = unique_names(clip_stem(p) for _, p in sources)
    return [Clip(source=s, path=Path(os.path.normpath(p)), name=n)
            for (s, p), n in zip(sources, names, strict=True)]


__all__ = ["RESERVED_NAMES", "Clip", "clip_stem", "plan_clips", "read_list", "unique_names"]
