"""Input validation helpers shared by the functional core.

Validation raises :class:`~torchcap.errors.ShapeError` (a ``ValueError``) that
names the expected and the received shape; it never uses ``assert``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from torchcap.errors import ShapeError


def check_last_dims(x: torch.Tensor, dims: Sequence[int], name: str) -> None:
    """Raise if the trailing dimensions of ``x`` are not ``dims``.

    Args:
        x: Tensor to check, shape ``(..., *dims)``.
        dims: Expected trailing dimensions.
        name: Name of the argument, used in the message.

    Raises:
        ShapeError: If ``x`` is not a tensor or its trailing shape differs.
    """
    if not isinstance(x, torch.Tensor):
        raise ShapeError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
    want = tuple(int(d) for d in dims)
    got = tuple(x.shape[-len(want) :]) if x.dim() >= len(want) else tuple(x.shape)
    if x.dim() < len(want) or got != want:
        expected = "(..., " + ", ".join(str(d) for d in want) + ")"
        raise ShapeError(f"{name} must have shape {expected}, got {tuple(x.shape)}")


def check_floating(x: torch.Tensor, name: str) -> None:
    """Raise if ``x`` is not a floating-point tensor."""
    if not x.is_floating_point():
        raise ShapeError(f"{name} must be a floating-point tensor, got dtype {x.dtype}")


def check_finite(x: torch.Tensor, name: str) -> None:
    """Raise if ``x`` holds NaN or inf, naming the first bad index.

    Args:
        x: Tensor to check.
        name: Name of the argument, used in the message.

    Raises:
        ShapeError: If any element is NaN or infinite.
    """
    if x.numel() == 0:
        return
    finite = torch.isfinite(x)
    if not bool(finite.all()):
        bad = torch.nonzero(~finite)[0].tolist()
        value = x[tuple(bad)].item()
        raise ShapeError(
            f"{name} contains non-finite values (first {value} at index {tuple(bad)}); "
            "check the upstream stage or the input file"
        )


def nonfinite_frames(values: torch.Tensor | np.ndarray) -> np.ndarray:
    """Which frames of a per-frame array ``(N, ...)`` hold NaN or inf: ``(N,)`` bool.

    A 0-d array counts as one frame.
    """
    arr = values.detach().cpu().numpy() if isinstance(values, torch.Tensor) else np.asarray(values)
    arr = np.asarray(arr, dtype=np.float64)
    if arr.ndim == 0:
        arr = arr[None]
    return ~np.isfinite(arr.reshape(arr.shape[0], -1)).all(axis=1)
