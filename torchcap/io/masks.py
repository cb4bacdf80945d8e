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

from collections.abc import Mapping
from typing import Any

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
