"""The inputs of a ``fit`` or ``segment`` run: output folder, reader, camera, template, messages.

One definition each of what both commands check on their command line: the
``--video``/``--images`` reader, the ``--intrinsics``/``--fov`` camera
(:func:`resolve_camera`, the one place that checks the pair), the
``--template`` (:func:`load_template`) and where one-line messages go.
"""

from __future__ import annotations

import math
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from torchcap.camera.camera import Camera
from torchcap.config import Config
from torchcap.errors import ConfigError, InputFileError
from torchcap.io.templates import load_template as io_load_template
from torchcap.media.reader import FrameReader
from torchcap.rig.template import Template


def default_out_dir(video: str | os.PathLike[str] | None = None,
                    images: str | os.PathLike[str] | None = None) -> Path:
    """The default output folder: ``<video stem>_torchcap/`` or ``<folder name>_torchcap/``.

    It sits beside the video, or beside the folder of images.

    Example:
        >>> default_out_dir(video="clips/jump.mp4").as_posix()
        'clips/jump_torchcap'
    """
    if video is not None:
        v = Path(video)
        return v.with_name(f"{v.stem}_torchcap")
    if images is None:
        raise ConfigError("pass --video FILE or --images DIR")
    d = Path(images)
    if not d.name or d.name in (".", ".."):
        d = d.resolve()
    return d.parent / f"{d.name}_torchcap"


def open_reader(video: str | os.PathLike[str] | None,
                images: str | os.PathLike[str] | None, config: Config, *,
                allow_partial: bool = False,
                warn: Callable[[str], Any] | None = None) -> FrameReader:
    """The run's one :class:`~torchcap.media.reader.FrameReader` of ``--video`` or ``--images``.

    Its memory budget is ``runtime.frame_cache_mb``; ``allow_partial`` and ``warn``
    are the input rule's (:mod:`torchcap.media.reader`: fewer than half of the
    promised frames decoding is an error without ``--allow-partial``).

    Raises:
        ConfigError: If both or neither is given.
        InputFileError: If the input is missing or unreadable.
    """
    return FrameReader.open(video, images, budget_mb=config.runtime.frame_cache_mb,
                            allow_partial=allow_partial, warn=warn)


def check_camera_options(intrinsics: str | os.PathLike[str] | None, fov: float | None) -> None:
    """Refuse ``--intrinsics`` together with ``--fov``.

    Raises:
        ConfigError: If both are given.
    """
    if intrinsics is not None and fov is not None:
        raise ConfigError("pass --intrinsics or --fov, not both")


def resolve_camera(width: int, height: int, *, intrinsics: str | os.PathLike[str] | None = None,
                   fov: float | None = None, config: Config | None = None) -> Camera:
    """The camera: an intrinsics file, or ``fov`` (default ``camera.fov_deg``) and the frame size.

    Raises:
        ConfigError: If both are given or ``fov`` is out of range.
        InputFileError: If the file is unreadable, lacks keys, or is for another frame size.
    """
    check_camera_options(intrinsics, fov)
    if intrinsics is not None:
        cam = Camera.from_file(intrinsics)
        if (cam.width, cam.height) != (width, height):
            raise InputFileError(f"{intrinsics}: the camera is {cam.width}x{cam.height} but the "
                                 f"frames are {width}x{height}; pass the intrinsics of this video")
        return cam
    deg = float(fov) if fov is not None else (config or Config()).camera.fov_deg
    if not (math.isfinite(deg) and 0.0 < deg < 180.0):
        raise ConfigError(f"--fov must be in (0, 180) degrees, got {fov:g}" if fov is not None
                          else f"camera.fov_deg must be in (0, 180) degrees, got {deg:g}")
    return Camera.from_fov(width, height, deg)


def load_template(path: str | os.PathLike[str]) -> Template:
    """Load ``--template``; a mesh without a rig sidecar gets an error that says so.

    Raises:
        InputFileError: If the file is missing, unreadable, or a mesh without a rig.
        RigError: If the rig is invalid.
    """
    p = Path(path)
    from torchcap.io.sidecar import default_rig_path
    from torchcap.rig.template import MESH_SUFFIXES

    if p.is_file() and p.suffix.lower() in MESH_SUFFIXES and not default_rig_path(p).is_file():
        raise InputFileError(
            f"--template {p}: a plain mesh has no rig (no {default_rig_path(p).name} beside it); "
            "write the rig sidecar (schema in torchcap.io.sidecar), or pass a rigged .glb/.gltf, "
            "a torchcap .npz template or a MakeHuman folder")
    return io_load_template(p)


def messenger(log: Callable[[str], Any] | None, quiet: bool) -> Callable[[str], None]:
    """Where a command's one-line messages go: ``log``, else stderr unless ``quiet``."""

    def say(msg: str) -> None:
        if log is not None:
            log(msg)
        elif not quiet:
            print(msg, file=sys.stderr)

    return say


def warner(log: Callable[[str], Any] | None) -> Callable[[str], None]:
    """Where a run's warnings go: ``log``, else stderr, ``--quiet`` or not."""

    def warn(msg: str) -> None:
        if log is not None:
            log(msg)
        else:
            print(f"torchcap: {msg}", file=sys.stderr)

    return warn


__all__ = ["check_camera_options", "default_out_dir", "load_template", "messenger", "open_reader",
           "resolve_camera", "warner"]
