"""Block-banded symmetric positive definite systems: Cholesky factor and solve.

A matrix of ``P x P`` blocks of size ``d`` whose block ``(i, j)`` is zero for
``|i - j| > w`` (a window of frames with a coupling between frames at most ``w``
apart: ``w = 2`` for second differences of the trajectories) is stored by its
lower band, ``band (B, P, w + 1, d, d)`` with ``band[:, i, o]`` the block
``(i, i - o)``; entries with ``i - o < 0`` are ignored. Its Cholesky factor ``L``
has the same band, and factorising costs ``O(P w^2 d^3)`` instead of the dense
``O(P^3 d^3 / 3)``: ``P`` steps of ``d x d`` products, triangular solves and one
``d x d`` Cholesky, each batched over the ``B`` problems.

Example:
    >>> import torch
    >>> a = torch.tensor([[4.0, 1.0, 0.0], [1.0, 4.0, 1.0], [0.0, 1.0, 4.0]], dtype=torch.float64)
    >>> band = dense_to_band(a[None], 1, 1)
    >>> chol, info = band_cholesky(band)
    >>> x = band_solve(chol, torch.ones(1, 3, 1, 1, dtype=torch.float64))
    >>> torch.allclose(a @ x.reshape(3), torch.ones(3, dtype=torch.float64)), int(info[0])
    (True, 0)
"""

from __future__ import annotations

import torch

from torchcap.errors import ShapeError


def _check_band(band: torch.Tensor) -> tuple[int, int, int, int]:
    if band.dim() != 5 or band.shape[-1] != band.shape[-2] or band.shape[2] < 1:
        raise ShapeError(f"band must have shape (B, P, w + 1, d, d), got {tuple(band.shape)}")
    b, p, w1, d, _ = band.shape
    return b, p, w1 - 1, d


def band_cholesky(band: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Lower Cholesky factor of a block-banded SPD matrix, in the same band layout.

    Args:
        band: ``(B, P, w + 1, d, d)``, the lower band (module doc).

    Returns:
        ``(chol (B, P, w + 1, d, d), info (B,))``: ``info`` is 0 where the matrix
        is positive definite, else positive (as ``torch.linalg.cholesky_ex``); the
        factor of such a problem is not to be used.

    Raises:
        ShapeError: If ``band`` is not ``(B, P, w + 1, d, d)``.
    """
    b, p, w, d = _check_band(band)
    rows: list[list[torch.Tensor]] = []  # rows[i][o]: block (i, i - o) of L
    info = torch.zeros(b, dtype=torch.int32, device=band.device)
    for i in range(p):
        reach = min(i, w)
        row: list[torch.Tensor] = [band[:, i, 0]] * (reach + 1)
        for o in range(reach, 0, -1):  # column j = i - o, left to right
            j = i - o
            s = band[:, i, o]
            for k in range(o + 1, reach + 1):  # column i - k < j, in both rows' band
                s = s - row[k] @ rows[j][k - o].mT
            row[o] = torch.linalg.solve_triangular(rows[j][0].mT, s, upper=True, left=False)
        s = band[:, i, 0]
        for k in range(1, reach + 1):
            s = s - row[k] @ row[k].mT
        c, bad = torch.linalg.cholesky_ex(s)
        info = torch.where((info == 0) & (bad != 0), bad, info)
        row[0] = c
        rows.append(row)
    out = band.new_zeros(band.shape)
    for i, row in enumerate(rows):
        out[:, i, : len(row)] = torch.stack(row, 1)
    return out, info


def band_solve(chol: torch.Tensor, rhs: torch.Tensor) -> torch.Tensor:
    """``x`` with ``L L^T x = rhs`` for the band factor of :func:`band_cholesky`.

    Args:
        chol: ``(B, P, w + 1, d, d)``.
        rhs: ``(B, P, d, c)``: ``c`` right-hand sides.

    Returns:
        ``(B, P, d, c)``.

    Raises:
        ShapeError: If the shapes do not agree.
    """
    b, p, w, d = _check_band(chol)
    if rhs.dim() != 4 or tuple(rhs.shape[:3]) != (b, p, d):
        raise ShapeError(f"rhs must have shape ({b}, {p}, {d}, c), got {tuple(rhs.shape)}")
    y: list[torch.Tensor] = []
    for i in range(p):  # L y = rhs
        s = rhs[:, i]
        for o in range(1, min(i, w) + 1):
            s = s - chol[:, i, o] @ y[i - o]
        y.append(torch.linalg.solve_triangular(chol[:, i, 0], s, upper=False))
    x: list[torch.Tensor] = [y[0]] * p
    for i in range(p - 1, -1, -1):  # L^T x = y
        s = y[i]
        for o in range(1, min(p - 1 - i, w) + 1):
            s = s - chol[:, i + o, o].mT @ x[i + o]
        x[i] = torch.linalg.solve_triangular(chol[:, i, 0].mT, s, upper=True)
    return torch.stack(x, 1)


def regroup_band(band: torch.Tensor, group: int) -> torch.Tensor:
    """The same matrix in blocks of ``g = group`` blocks: ``(B, ceil(P / g), W + 1, g d, g d)``.

    ``W = ceil(w / g)``; ``group = w`` makes a band of width ``w`` block-tridiagonal,
    which factorises in a quarter of the steps with larger blocks (fewer, better
    filled products). Frames added to fill the last group get identity blocks,
    uncoupled from the others, so the solution of the first ``P`` is unchanged.

    Raises:
        ShapeError: If ``band`` is not ``(B, P, w + 1, d, d)`` or ``group < 1``.
    """
    b, p, w, d = _check_band(band)
    if group < 1:
        raise ShapeError(f"group must be >= 1, got {group}")
    g = group
    q = -(-p // g)
    if q * g > p:  # identity blocks for the frames that fill the last group
        pad = band.new_zeros(b, q * g - p, w + 1, d, d)
        pad[:, :, 0] = torch.eye(d, dtype=band.dtype, device=band.device)
        band = torch.cat([band, pad], 1)
    wide = -(-w // g)
    out = band.new_zeros(b, q, wide + 1, g * d, g * d)
    big = torch.arange(q, device=band.device)
    for o_new in range(wide + 1):
        rows = big[o_new:]
        for a in range(g):
            for c in range(g):
                o = g * o_new + a - c  # old offset of block (g I + a, g (I - O) + c)
                if o > w or (o_new == 0 and a < c) or o < 0:
                    continue
                part = band[:, g * rows + a, o]
                out[:, o_new:, o_new, a * d:(a + 1) * d, c * d:(c + 1) * d] = part
        if o_new == 0:  # the upper triangle of the diagonal blocks
            for a in range(g):
                for c in range(a + 1, g):
                    if c - a <= w:
                        out[:, :, 0, a * d:(a + 1) * d, c * d:(c + 1) * d] = (
                            band[:, g * big + c, c - a].mT)
    return out


def dense_to_band(a: torch.Tensor, block_size: int, width: int) -> torch.Tensor:
    """The lower band ``(B, P, width + 1, d, d)`` of a dense ``(B, P d, P d)`` matrix.

    Blocks outside the band are dropped (the caller knows they are zero).

    Raises:
        ShapeError: If ``a`` is not ``(B, N, N)`` with ``N`` a multiple of ``block_size``.
    """
    d = block_size
    if a.dim() != 3 or a.shape[1] != a.shape[2] or a.shape[1] % d or width < 0:
        raise ShapeError(f"a must be (B, P d, P d) with d={d}, got {tuple(a.shape)}")
    b, p = a.shape[0], a.shape[1] // d
    blocks = a.reshape(b, p, d, p, d).transpose(2, 3)  # (B, P, P, d, d)
    out = a.new_zeros(b, p, width + 1, d, d)
    for o in range(min(width, p - 1) + 1):
        i = torch.arange(o, p, device=a.device)
        out[:, o:, o] = blocks[:, i, i - o]
    return out


def band_to_dense(band: torch.Tensor) -> torch.Tensor:
    """The symmetric dense ``(B, P d, P d)`` matrix of a lower band (undoes dense_to_band)."""
    b, p, w, d = _check_band(band)
    blocks = band.new_zeros(b, p, p, d, d)
    for o in range(min(w, p - 1) + 1):
        i = torch.arange(o, p, device=band.device)
        blocks[:, i, i - o] = band[:, o:, o]
        if o:
            blocks[:, i - o, i] = band[:, o:, o].mT
    return blocks.transpose(2, 3).reshape(b, p * d, p * d)


__all__ = ["band_cholesky", "band_solve", "band_to_dense", "dense_to_band", "regroup_band"]
