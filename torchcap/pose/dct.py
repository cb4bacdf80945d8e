"""DCT trajectory bases: the smooth subspace of a window and its complement.

MonoPerfCap's smoothness term penalises the part of every parameter trajectory
outside the ``K`` lowest frequencies of the DCT-II over the window:
``E_d = (1/|B|) ||Lambda S_B Null(DCT)||_F^2``. With the orthonormal DCT, the
null space of the ``K`` lowest basis vectors is spanned by the other ``|B| - K``
ones, so ``||S Null||^2 = ||S (I - V V^T)||^2`` with ``V`` the ``K`` lowest.

Example:
    >>> import torch
    >>> v = dct_basis(10, 3)
    >>> torch.allclose(v.T @ v, torch.eye(3, dtype=v.dtype))
    True
"""

from __future__ import annotations

import math

import torch

from torchcap.errors import ConfigError
from torchcap.solve import SubspaceResidual


def dct_basis(num_frames: int, k: int, dtype: torch.dtype = torch.float64) -> torch.Tensor:
    """The ``k`` lowest orthonormal DCT-II basis vectors over ``num_frames`` frames.

    Args:
        num_frames: ``n >= 1``.
        k: ``1 <= k <= n`` (clipped to ``n``).
        dtype: Floating dtype.

    Returns:
        ``(n, k)`` with orthonormal columns; column 0 is constant.

    Raises:
        ConfigError: If ``k < 1`` or ``n < 1``.
    """
    if num_frames < 1 or k < 1:
        raise ConfigError(f"DCT basis needs n >= 1 and k >= 1, got n={num_frames}, k={k}")
    k = min(k, num_frames)
    n = torch.arange(num_frames, dtype=torch.float64)
    f = torch.arange(k, dtype=torch.float64)
    b = torch.cos(math.pi / num_frames * (n[:, None] + 0.5) * f[None, :])
    return (b / b.norm(dim=0, keepdim=True)).to(dtype)


def dct_null_space(num_frames: int, k: int, dtype: torch.dtype = torch.float64) -> torch.Tensor:
    """``Null(DCT)``: the ``n - k`` higher-frequency DCT-II vectors, ``(n, n - k)``.

    Their span is the orthogonal complement of :func:`dct_basis` (``n, k``).
    """
    k = min(k, num_frames)
    full = dct_basis(num_frames, num_frames, dtype)
    return full[:, k:]


def dct_penalty(num_frames: int, k: int, weight: float, block: int) -> list[SubspaceResidual]:
    """``E_d`` of a window as the solver's linear term: ``[]`` when it is off or empty.

    The variables are frame-major, ``block`` per frame (``Lambda s``); the term is
    ``(weight / n) |(I - V V^T) x|^2`` with ``V`` the :func:`dct_basis` of each variable's
    trajectory. It is off for ``weight <= 0`` and has nothing to penalise for ``k >= n``.

    Example:
        >>> [t.name for t in dct_penalty(10, 3, 100.0, 33)], dct_penalty(3, 8, 100.0, 33)
        (['dct'], [])
    """
    if weight <= 0 or k >= num_frames:
        return []
    v = torch.kron(dct_basis(num_frames, k), torch.eye(block, dtype=torch.float64))
    return [SubspaceResidual(v, sqrt_weight=math.sqrt(weight / num_frames), name="dct")]
