"""Mask sequences stored bit-packed in ``.npz`` files.

A stack of boolean masks ``(N, H, W)`` is stored under two keys: ``<key>``, the
bits packed along the image rows with :func:`numpy.packbits` (``uint8``, shape
``(N, H, ceil(W / 8))``, big-endian bit order), and ``<key>_shape``, the
original ``(N, H, W)`` as ``int64``. Eight times smaller than ``bool`` arrays
and exact.

Example:
    >>> import numpy as np
    >>> m = np.zeros((2, 3, 10), dtype=bool); m[1, 2, 9] = True
    >>> arrays = pack_masks(m)
    >>> arrays["masks"].shape, arrays["masks_shape"].tolist()
    ((2, 3, 2), [2, 3, 10])
    >>> bool((unpack_masks(arrays) == m).all())
    True
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from torchcap.errors import InputFileError, ShapeError


def pack_masks(masks: Any, key: str = "masks") -> dict[str, np.ndarray]:
    """Pack boolean masks ``(N, H, W)`` for an ``.npz`` file.

    Args:
        masks: Boolean (or 0/1) array-like, shape ``(N, H, W)``.
        key: Name of the packed array; its shape goes under ``<key>_shape``.

    Returns:
        ``{key: uint8 (N, H, ceil(W/8)), key + "_shape": int64 (3,)}``.

    Raises:
        ShapeError: If ``masks`` is not three-dimensional.
    """
    m = np.asarray(masks)
    if m.ndim != 3:
        raise ShapeError(f"masks must have shape (N, H, W), got {m.shape}")
    bits = np.packbits(m.astype(bool), axis=-1)
    return {key: bits, f"{key}_shape": np.asarray(m.shape, dtype=np.int64)}


def unpack_masks(arrays: Mapping[str, Any], key: str = "masks", where: str = "file") -> np.ndarray:
    """Unpack masks written by :func:`pack_masks`.

    A plain ``bool`` array ``(N, H, W)`` under ``key`` (no ``<key>_shape``) is
    accepted as it is.

    Args:
        arrays: Mapping of arrays, e.g. an opened ``.npz``.
        key: Name of the packed array.
        where: File name for error messages.

    Returns:
        Boolean masks ``(N, H, W)``.

    Raises:
        InputFileError: If the keys are missing or their shapes disagree.
    """
    if key not in arrays:
        raise InputFileError(f"{where}: no {key!r} array; expected masks packed as in "
                             "docs/formats.md")
    data = np.asarray(arrays[key])
    shape_key = f"{key}_shape"
    if shape_key not in arrays:
        if data.dtype == bool and data.ndim == 3:
            return data
        raise InputFileError(f"{where}: {key!r} is packed but {shape_key!r} is missing; "
                             "write masks with torchcap.io.masks.pack_masks")
    shape = tuple(int(s) for s in np.asarray(arrays[shape_key]).ravel())
    if len(shape) != 3 or min(shape) < 0:
        raise InputFileError(f"{where}: {shape_key!r} must hold (N, H, W), got {shape}")
    n, h, w = shape
    if data.dtype != np.uint8 or data.shape != (n, h, (w + 7) // 8):
        raise InputFileError(f"{where}: {key!r} has shape {data.shape} {data.dtype}, expected "
                             f"uint8 {(n, h, (w + 7) // 8)} for masks of shape {shape}")
    return np.unpackbits(data, axis=-1, count=w).astype(bool)


MASK_IMAGE_SUFFIXES = (".png", ".bmp", ".tif", ".tiff")
"""Lossless image files :func:`load_masks` reads from a folder."""

MASK_THRESHOLD = 127
"""A mask image's pixel is foreground when its value is above this (0-255)."""


def load_masks(path: str | os.PathLike[str], key: str = "masks",
               what: str = "masks") -> np.ndarray:
    """Read a mask sequence: an ``.npz`` (:func:`pack_masks`) or a folder of mask images.

    In a folder, the images (:data:`MASK_IMAGE_SUFFIXES`) are read sorted by
    name, one per frame; a pixel whose value (the maximum over the colour
    channels) is above :data:`MASK_THRESHOLD` is foreground.

    Args:
        path: The ``.npz`` file or the folder.
        key: Array name in an ``.npz``.
        what: What the masks are, for error messages (e.g. ``"--gt-masks"``).

    Returns:
        Boolean masks ``(N, H, W)``.

    Raises:
        InputFileError: If the path is missing or unreadable, the folder holds
            no mask images, or the images differ in size.
    """
    p = Path(path)
    if p.is_dir():
        files = sorted(f for f in p.iterdir() if f.suffix.lower() in MASK_IMAGE_SUFFIXES)
        if not files:
            raise InputFileError(f"{what} {p}: no mask images ({', '.join(MASK_IMAGE_SUFFIXES)}) "
                                 "in this folder")
        out: list[np.ndarray] = []
        for f in files:
            img = cv2.imread(str(f), cv2.IMREAD_UNCHANGED)
            if img is None:
                raise InputFileError(f"{what} {f}: cannot read this image")
            if img.ndim == 3:
                img = img[..., :3].max(axis=2)
            m = np.asarray(img) > MASK_THRESHOLD
            if out and m.shape != out[0].shape:
                raise InputFileError(f"{what} {f} is {m.shape[1]}x{m.shape[0]} but {files[0].name} "
                                     f"is {out[0].shape[1]}x{out[0].shape[0]}; every mask must "
                                     "have one size")
            out.append(m)
        return np.stack(out)
    if not p.is_file():
        raise InputFileError(f"{what} {p}: no such .npz file or folder of mask images")
    if p.suffix.lower() != ".npz":
        raise InputFileError(f"{what} {p}: expected an .npz of packed masks or a folder of mask "
                             "images")
    try:
        with np.load(p, allow_pickle=False) as z:
            return unpack_masks(z, key=key, where=f"{what} {p}")
    except (OSError, ValueError) as exc:
        if isinstance(exc, InputFileError):
            raise
        raise InputFileError(f"{what} {p}: not a readable .npz of masks ({exc})") from None
