"""The detection cache of ``torchcap fit``: ``detections.npz`` and its key.

Detection is the slow part of a re-run, so ``torchcap fit`` keeps the result in
the output folder (``detections.npz``, :class:`~torchcap.detect.result.DetectionResult`)
with a key beside it (``detections.key.json``). The key names everything the
detections depend on:

* the input: absolute path of the video and its size and modification time
  (nanoseconds), or of the image folder and its sorted image names and sizes;
* the number of frames (as the reader reports it);
* the SHA-256 of the detector spec file's contents;
* the torchcap version.

The cache is reused only when the stored key equals the current one exactly
and ``detections.npz`` still has the SHA-256 recorded with the key; otherwise
the detector runs again and both files are replaced.

Example:
    >>> a = {"source": {"path": "/v.mp4", "size": 10}, "frames": 3}
    >>> key_differences(a, dict(a, frames=4))
    ['frames']
"""

from __future__ import annotations

import hashlib
import json
import os
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml

from torchcap._version import __version__
from torchcap.atomic import file_sha256
from torchcap.detect.result import DetectionResult
from torchcap.detect.spec import default_spec_path
from torchcap.errors import InputFileError
from torchcap.fit.outdir import OutputDir

CACHE_NAME = "detections.npz"
"""The cached detections inside the output folder."""

KEY_NAME = "detections.key.json"
"""The key of the cache, beside it."""

KEY_FORMAT = "torchcap-detection-cache"
KEY_VERSION = 1


def inputs_digest(meta: dict[str, Any], *parts: Any) -> str:
    """The SHA-256 (hex) of a stage's inputs: a checkpoint key.

    ``meta`` (settings, names, versions) is hashed as sorted JSON, then each part
    in order: ``None`` as ``-``, a tensor or array by its bytes, a module (the
    template) by its sorted ``state_dict``.

    Example:
        >>> len(inputs_digest({"a": 1}, None, np.zeros(3)))
        64
    """
    h = hashlib.sha256()
    h.update(json.dumps(meta, sort_keys=True, default=str).encode())
    for part in parts:
        if part is None:
            h.update(b"-")
        elif isinstance(part, torch.nn.Module):
            for name, value in sorted(part.state_dict().items()):
                h.update(name.encode())
                h.update(np.ascontiguousarray(value.detach().cpu().numpy()).tobytes())
        else:
            if isinstance(part, torch.Tensor):
                part = part.detach().cpu().numpy()
            h.update(np.ascontiguousarray(part).tobytes())
    return h.hexdigest()


def spec_fingerprint(spec: str | os.PathLike[str] | None = None) -> dict[str, Any]:
    """The detector spec file (default: BlazePose's) and the SHA-256 of it and its mapping.

    The joint mapping file the spec names is hashed too: editing either changes
    the detections.

    Raises:
        InputFileError: If the spec file is missing.
    """
    p = Path(spec) if spec is not None else default_spec_path()
    try:
        digest = file_sha256(p)
    except OSError:
        raise InputFileError(f"{p}: no such detector spec file; check the --detector path") \
            from None
    out: dict[str, Any] = {"path": str(p.resolve()), "sha256": digest}
    try:
        data = yaml.safe_load(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, yaml.YAMLError):
        data = None
    mapping = data.get("mapping") if isinstance(data, dict) else None
    if isinstance(mapping, str):
        mp = (p.parent / mapping) if not Path(mapping).is_absolute() else Path(mapping)
        try:
            out["mapping_sha256"] = file_sha256(mp)
        except OSError:
            out["mapping_sha256"] = None  # the detector reports the missing file itself
    return out


def detection_key(source: dict[str, Any], num_frames: int | None,
                  spec: str | os.PathLike[str] | None = None, subject: str = "auto",
                  subject_options: dict[str, Any] | None = None) -> dict[str, Any]:
    """The cache key of a detection run.

    Args:
        source: :func:`video_fingerprint` or :func:`images_fingerprint` of the input.
        num_frames: Frame count reported by the reader (``None``: unknown).
        spec: The detector spec file (default: the BlazePose spec).
        subject: ``--subject``, normalised (:attr:`~torchcap.detect.subject.SubjectSpec.text`).
        subject_options: The ``subject`` config section.

    Returns:
        A JSON-serialisable dict; equal keys mean equal detections.
    """
    fp = spec_fingerprint(spec)
    return {"source": source, "frames": None if num_frames is None else int(num_frames),
            "detector_spec_sha256": fp["sha256"],
            "detector_mapping_sha256": fp.get("mapping_sha256"), "subject": subject,
            "subject_options": subject_options or {}, "torchcap": __version__}


def key_differences(old: dict[str, Any] | None, new: dict[str, Any]) -> list[str]:
    """Top-level (and ``source``) fields that differ between two keys, for messages.

    Args:
        old: The stored key, or ``None`` when there is none.
        new: The current key.

    Returns:
        Names of the differing fields (``"source.mtime_ns"``, ``"frames"``, ...);
        empty when the keys are equal.
    """
    if old is None:
        return ["(no key)"]
    diffs: list[str] = []
    for k in sorted(set(old) | set(new)):
        a, b = old.get(k), new.get(k)
        if a == b:
            continue
        if isinstance(a, dict) and isinstance(b, dict):
            diffs += [f"{k}.{s}" for s in sorted(set(a) | set(b)) if a.get(s) != b.get(s)]
        else:
            diffs.append(k)
    return diffs


def read_key(folder: str | os.PathLike[str]) -> tuple[dict[str, Any] | None, str | None]:
    """The stored key and the recorded SHA-256 of ``detections.npz``.

    Returns:
        ``(key, sha256)``; ``(None, None)`` when the key file is missing or unreadable.
    """
    try:
        data = json.loads((Path(folder) / KEY_NAME).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None, None
    if not isinstance(data, dict) or data.get("format") != KEY_FORMAT \
            or not isinstance(data.get("key"), dict):
        return None, None
    digest = data.get("detections_sha256")
    return data["key"], digest if isinstance(digest, str) else None


def load_cached(folder: str | os.PathLike[str],
                key: dict[str, Any]) -> tuple[DetectionResult | None, str]:
    """Load the cached detections if their key matches ``key`` exactly.

    Args:
        folder: The output folder.
        key: The current :func:`detection_key`.

    Returns:
        ``(result, reason)``: the detections, or ``None`` with the reason they
        cannot be reused (for the log line).
    """
    d = Path(folder)
    npz = d / CACHE_NAME
    if not npz.is_file():
        return None, "no cached detections"
    stored, digest = read_key(d)
    if stored is None:
        return None, f"no readable {KEY_NAME}"
    diffs = key_differences(stored, key)
    if diffs:
        return None, f"the input changed ({', '.join(diffs)})"
    try:
        if digest != file_sha256(npz):
            return None, f"{CACHE_NAME} was modified"
        result = DetectionResult.load(npz)
    except (OSError, ValueError, KeyError, zipfile.BadZipFile):
        return None, f"{CACHE_NAME} cannot be read"
    if key.get("frames") is not None and result.num_frames == 0:
        return None, f"{CACHE_NAME} holds no frames"
    return result, "the key matches"


def save_cache(out: OutputDir, result: DetectionResult, key: dict[str, Any]) -> Path:
    """Write ``detections.npz`` and then its key (both atomically, through the manifest).

    Args:
        out: The output folder.
        result: The detections.
        key: Their :func:`detection_key`.

    Returns:
        The path of ``detections.npz``.
    """
    out.claim(KEY_NAME)
    key_path = out.file(KEY_NAME)
    if key_path.exists():  # our own file: invalidate it before the detections change
        key_path.unlink()
    npz = out.claim(CACHE_NAME)
    result.save(npz)
    data = {"format": KEY_FORMAT, "version": KEY_VERSION, "key": key,
            "detections_sha256": file_sha256(npz)}
    out.write_text(KEY_NAME, json.dumps(data, indent=2) + "\n")
    return npz
