"""Problem description: residual blocks over subsets of the variables, and linear terms.

A problem has ``N`` variables per independent problem, ``x (B, N)``. Its cost is

``0.5 * sum_blocks sum_rows rho(|r_row|^2) + 0.5 * sum_linear |r_lin|^2``

where a :class:`ResidualBlock` computes ``R`` rows at once, row ``i`` depending only
on the variables ``indices[i]``, and a linear term (:class:`LinearResidual`,
:class:`SubspaceResidual`) has a constant Jacobian whose ``J^T J`` is computed once
per solve.

Per-problem data (leading batch dimension ``B``) may live in a problem: a 3-D
``ResidualBlock.sqrt_weight (B, R, m)`` and a 2-D ``target`` of a linear term
(``(B, m)``, ``(B, N)``). :meth:`Problem.select` slices every such tensor to a
subset of the batch; the solver calls it when converged problems leave the batch.

Example:
    >>> import torch
    >>> block = ResidualBlock(lambda xg: xg**2 - 1.0, torch.arange(4).reshape(2, 2))
    >>> problem = Problem(4, blocks=[block])
    >>> problem.cost(torch.ones(3, 4)).tolist()
    [0.0, 0.0, 0.0]
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TypeVar, cast

import torch

from torchcap._checks import check_finite
from torchcap.errors import ConfigError, ShapeError
from torchcap.solve.kernels import RobustKernel, resolve_kernel
from torchcap.solve.manifold import Retraction

BlockFn = Callable[..., torch.Tensor]
"""``fn(xg (B, R, k), *args) -> (B, R, m)``: the residual rows of a block."""

ResidualFn = Callable[..., torch.Tensor]
"""``residual_fn(x (B, N), *args) -> (B, M)``: the residuals of the simple dense form."""

# Orthonormality check of SubspaceResidual bases: |V^T V - I|_max must stay below this.
_ORTHONORMAL_TOL = 1e-4


def _as_index_table(indices: torch.Tensor | Sequence[Sequence[int]], name: str) -> torch.Tensor:
    table = torch.as_tensor(indices)
    if table.dim() != 2 or table.shape[0] < 1 or table.shape[1] < 1:
        raise ShapeError(f"{name}.indices must have shape (R, k), got {tuple(table.shape)}")
    if table.dtype not in (torch.int32, torch.int64):
        raise ShapeError(f"{name}.indices must be an integer tensor, got dtype {table.dtype}")
    return table.long()


def _batched(value: object, dims: int) -> torch.Tensor | None:
    """``value`` if it is a tensor with a batch dimension of size ``> 1``, else ``None``.

    A field documented as ``(B, ...)`` with ``dims`` dimensions carries its batch
    dimension first exactly when it has all ``dims`` dimensions (fewer broadcast
    over the batch); a leading size of 1 broadcasts too.
    """
    if isinstance(value, torch.Tensor) and value.dim() == dims and value.shape[0] != 1:
        return value
    return None


def _batch_size(
    tensors: Mapping[str, torch.Tensor], batch_size: int | None, owner: str
) -> int | None:
    """The common batch size of per-problem ``tensors`` (and ``batch_size``), or ``None``.

    Raises:
        ShapeError: If two of them, or one and ``batch_size``, disagree.
    """
    if batch_size is not None and (
        isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 0
    ):
        raise ShapeError(f"batch_size must be a non-negative integer, got {batch_size!r}")
    size, source = batch_size, "batch_size"
    for label, t in tensors.items():
        b = int(t.shape[0])
        if size is None:
            size, source = b, f"{owner}{label}"
        elif b != size:
            raise ShapeError(
                f"{owner}{label} has batch size {b}, but {source} gives B={size}; "
                "per-problem tensors must share the batch size"
            )
    return size


def batch_index(rows: torch.Tensor, batch_size: int | None) -> torch.Tensor:
    """Validate a selection of problems and return it as a long index ``(K,)``.

    Args:
        rows: A bool mask ``(B,)`` or an integer (int32/int64) index ``(K,)`` with
            values in ``[0, B)``; duplicates and any order are allowed.
        batch_size: ``B``; ``None`` when unknown (a mask of any length and any
            non-negative index are then accepted).

    Returns:
        The selected batch rows, ``(K,)``, int64, on the device of ``rows``.

    Raises:
        ShapeError: If ``rows`` is not a 1-D bool or integer tensor, a mask does not
            have length ``B`` or an index lies outside ``[0, B)``.

    Example:
        >>> import torch
        >>> batch_index(torch.tensor([True, False, True]), 3).tolist()
        [0, 2]
    """
    if not isinstance(rows, torch.Tensor):
        raise ShapeError(
            f"rows must be a 1-D bool mask or integer index tensor, got {type(rows).__name__}"
        )
    if rows.dim() != 1:
        raise ShapeError(f"rows must be 1-D, got shape {tuple(rows.shape)}")
    if rows.dtype == torch.bool:
        if batch_size is not None and rows.shape[0] != batch_size:
            raise ShapeError(
                f"rows mask must have length B={batch_size}, got length {rows.shape[0]}"
            )
        return torch.nonzero(rows).flatten()
    if rows.dtype not in (torch.int32, torch.int64):
        raise ShapeError(
            f"rows must be a bool mask or an int32/int64 index tensor, got dtype {rows.dtype}"
        )
    if rows.numel():
        lo, hi = int(rows.min()), int(rows.max())
        if lo < 0 or (batch_size is not None and hi >= batch_size):
            span = "[0, B)" if batch_size is None else f"[0, {batch_size})"
            raise ShapeError(f"rows must lie in {span}, got values in [{lo}, {hi}]")
    return rows.long()


_T = TypeVar("_T")


def _take(obj: _T, tensors: Mapping[str, torch.Tensor], index: torch.Tensor) -> _T:
    """A shallow copy of the frozen ``obj`` with ``tensors`` (field name -> tensor) sliced."""
    if not tensors:
        return obj
    out = copy.copy(obj)  # shares the shared tensors (and caches); no re-validation
    for name, t in tensors.items():
        object.__setattr__(out, name, t[index.to(t.device)])
    return out


_TermT = TypeVar("_TermT", bound="_Term")


class _Term:
    """What the terms of a :class:`Problem` share: slicing their per-problem tensors."""

    name: str

    def per_problem(self) -> dict[str, torch.Tensor]:
        """The term's per-problem tensors by field name (leading batch dimension ``B``)."""
        raise NotImplementedError

    def select(self: _TermT, rows: torch.Tensor, batch_size: int | None = None) -> _TermT:
        """The term for the problems ``rows`` of the batch.

        Args:
            rows: Bool mask ``(B,)`` or integer index ``(K,)`` (see :func:`batch_index`).
            batch_size: ``B``, checked against the per-problem tensors
                (:meth:`per_problem`); taken from them when ``None``.

        Returns:
            The term with each per-problem tensor sliced from ``(B, ...)`` to
            ``(K, ...)``; the term itself when it has none. Shared fields stay shared.

        Raises:
            ShapeError: On a bad ``rows`` or a batch size mismatch.
        """
        tensors = self.per_problem()
        index = batch_index(rows, _batch_size(tensors, batch_size, f"{self.name}."))
        return _take(self, tensors, index)


@dataclass(frozen=True, eq=False)
class ResidualBlock(_Term):
    """``R`` residual rows computed together; row ``i`` depends on ``x[:, indices[i]]``.

    The weighted residual is ``sqrt_weight * fn(x[:, indices])``, shape ``(B, R, m)``.
    With a robust kernel the cost of the block is ``0.5 * sum rho(|r_g|^2)`` over
    groups ``r_g`` of ``kernel_group`` consecutive entries of each row (the whole
    row when ``None``).

    Attributes:
        fn: ``fn(xg (B, R, k), *args) -> (B, R, m)``, with ``args`` the batch-first
            data tensors given to the solver. Row ``i`` of the output must depend
            only on row ``i`` of the input, and problem ``b`` only on problem ``b``:
            the Jacobian is taken per row and per problem.
        indices: Variable indices of each row, shape ``(R, k)``, into ``[0, N)``.
        sqrt_weight: Square-root weight, a number or a tensor broadcastable to
            ``(B, R, m)``. A 3-D tensor (``(B, R, m)``, ``(B, 1, m)``, ...) holds
            per-problem weights, sliced by :meth:`select`; fewer dimensions
            (``(R, m)``, ``(m,)``) or a leading size of 1 are shared by all problems.
        kernel: ``None``, ``"huber"``, ``"cauchy"`` or a
            :class:`~torchcap.solve.kernels.RobustKernel`.
        kernel_scale: Scale of a kernel given by name.
        kernel_group: Size of the residual groups a kernel applies to; must divide
            ``m``. ``None``: whole rows.
        jacobian: Optional analytic Jacobian of ``fn``,
            ``jacobian(xg (B, R, k), *args) -> (B, R, m, k)`` (unweighted); autograd
            otherwise.
        name: Name used in messages.
    """

    fn: BlockFn
    indices: torch.Tensor
    sqrt_weight: float | torch.Tensor = 1.0
    kernel: RobustKernel | str | None = None
    kernel_scale: float = 1.0
    kernel_group: int | None = None
    jacobian: Callable[..., torch.Tensor] | None = None
    name: str = "block"

    def __post_init__(self) -> None:
        if not callable(self.fn):
            raise ConfigError(f"{self.name}.fn must be callable, got {type(self.fn).__name__}")
        object.__setattr__(self, "indices", _as_index_table(self.indices, self.name))
        object.__setattr__(self, "kernel", resolve_kernel(self.kernel, self.kernel_scale))
        if self.kernel_group is not None and (
            isinstance(self.kernel_group, bool)
            or not isinstance(self.kernel_group, int)
            or self.kernel_group < 1
        ):
            raise ConfigError(f"{self.name}.kernel_group must be a positive integer or None")
        if isinstance(self.sqrt_weight, torch.Tensor):
            check_finite(self.sqrt_weight, f"{self.name}.sqrt_weight")
        elif isinstance(self.sqrt_weight, bool) or not isinstance(self.sqrt_weight, (int, float)):
            raise ConfigError(f"{self.name}.sqrt_weight must be a number or a tensor")

    @property
    def num_rows(self) -> int:
        """``R``."""
        return int(self.indices.shape[0])

    @property
    def row_size(self) -> int:
        """``k``, the number of variables of one row."""
        return int(self.indices.shape[1])

    def per_problem(self) -> dict[str, torch.Tensor]:
        """The per-problem tensors by field name: ``sqrt_weight`` when it is 3-D.

        Returns:
            ``{"sqrt_weight": (B, R, m)}`` (or ``(B, 1, m)``, ...), or ``{}``.
        """
        w = _batched(self.sqrt_weight, 3)
        return {} if w is None else {"sqrt_weight": w}



@dataclass(frozen=True, eq=False)
class LinearResidual(_Term):
    """``r = sqrt_weight * (x @ matrix.T - target)``: a linear term, shape ``(B, m)``.

    Attributes:
        matrix: Constant Jacobian, shape ``(m, N)``, dense.
        target: ``(m,)`` or ``(B, m)``; zero when ``None``.
        sqrt_weight: Square-root weight, a number.
        name: Name used in messages.
    """

    matrix: torch.Tensor
    target: torch.Tensor | None = None
    sqrt_weight: float = 1.0
    name: str = "linear"

    def __post_init__(self) -> None:
        if not isinstance(self.matrix, torch.Tensor) or self.matrix.dim() != 2:
            got = tuple(self.matrix.shape) if isinstance(self.matrix, torch.Tensor) else "?"
            raise ShapeError(f"{self.name}.matrix must have shape (m, N), got {got}")
        check_finite(self.matrix, f"{self.name}.matrix")

    @property
    def num_variables(self) -> int:
        """``N``."""
        return int(self.matrix.shape[1])

    def per_problem(self) -> dict[str, torch.Tensor]:
        """The per-problem tensors by field name: ``target`` when it is ``(B, m)``.

        Returns:
            ``{"target": (B, m)}`` or ``{}``.
        """
        t = _batched(self.target, 2)
        return {} if t is None else {"target": t}


    def residual(self, x: torch.Tensor) -> torch.Tensor:
        """Weighted residual ``(B, m)`` at ``x (B, N)``."""
        a = self.matrix.to(x)
        r = x @ a.T
        if self.target is not None:
            r = r - self.target.to(x)
        return self.sqrt_weight * r

    def matvec(self, v: torch.Tensor) -> torch.Tensor:
        """``J v``: ``(B, N) -> (B, m)``."""
        return self.sqrt_weight * (v @ self.matrix.to(v).T)

    def rmatvec(self, u: torch.Tensor) -> torch.Tensor:
        """``J^T u``: ``(B, m) -> (B, N)``."""
        return self.sqrt_weight * (u @ self.matrix.to(u))

    def gram(self, like: torch.Tensor) -> torch.Tensor:
        """``J^T J``, shape ``(N, N)``, in the dtype and device of ``like``."""
        a = self.matrix.to(like)
        return (self.sqrt_weight**2) * (a.T @ a)

    def gram_blocks(self, like: torch.Tensor, block_size: int) -> torch.Tensor:
        """Diagonal ``(d, d)`` blocks of ``J^T J``, ``(N / d, d, d)``, without forming it."""
        a = self.matrix.to(like)
        parts = a.reshape(a.shape[0], -1, block_size)
        return (self.sqrt_weight**2) * torch.einsum("mpi,mpj->pij", parts, parts)

    def gram_structure(self, like: torch.Tensor) -> tuple[float, torch.Tensor, torch.Tensor] | None:
        """``J^T J`` as ``a I + U S U^T`` with a thin ``U`` when known; ``None`` here."""
        return None


@dataclass(frozen=True, eq=False)
class SubspaceResidual(_Term):
    """``r = sqrt_weight * (I - V V^T)(x - target)``: the part of ``x`` outside ``span(V)``.

    A linear term whose ``J^T J = w^2 (I - V V^T)`` is a scaled identity minus a
    low-rank matrix, which the ``block`` linear solver exploits (Woodbury). Example:
    a DCT penalty on trajectories, with ``V`` the ``K`` lowest DCT bases per parameter.

    Attributes:
        basis: ``V``, shape ``(N, r)``, orthonormal columns.
        target: ``(N,)`` or ``(B, N)``; zero when ``None``.
        sqrt_weight: ``w``, a number.
        name: Name used in messages.
    """

    basis: torch.Tensor
    target: torch.Tensor | None = None
    sqrt_weight: float = 1.0
    name: str = "subspace"
    _cache: dict[tuple[torch.dtype, torch.device], torch.Tensor] = field(
        default_factory=dict, repr=False, compare=False
    )

    def __post_init__(self) -> None:
        v = self.basis
        if not isinstance(v, torch.Tensor) or v.dim() != 2 or v.shape[1] > v.shape[0]:
            got = tuple(v.shape) if isinstance(v, torch.Tensor) else "?"
            raise ShapeError(f"{self.name}.basis must have shape (N, r) with r <= N, got {got}")
        check_finite(v, f"{self.name}.basis")
        v64 = v.double()
        eye = torch.eye(v.shape[1], dtype=torch.float64, device=v.device)
        if float((v64.T @ v64 - eye).abs().max()) > _ORTHONORMAL_TOL:
            raise ShapeError(f"{self.name}.basis must have orthonormal columns (V^T V = I)")

    @property
    def num_variables(self) -> int:
        """``N``."""
        return int(self.basis.shape[0])

    def per_problem(self) -> dict[str, torch.Tensor]:
        """The per-problem tensors by field name: ``target`` when it is ``(B, N)``.

        Returns:
            ``{"target": (B, N)}`` or ``{}``.
        """
        t = _batched(self.target, 2)
        return {} if t is None else {"target": t}


    def _v(self, like: torch.Tensor) -> torch.Tensor:
        key = (like.dtype, like.device)
        if key not in self._cache:
            self._cache[key] = self.basis.to(like)
        return self._cache[key]

    def _project_out(self, d: torch.Tensor) -> torch.Tensor:
        v = self._v(d)
        return d - (d @ v) @ v.T

    def residual(self, x: torch.Tensor) -> torch.Tensor:
        """Weighted residual ``(B, N)`` at ``x (B, N)``."""
        d = x if self.target is None else x - self.target.to(x)
        return self.sqrt_weight * self._project_out(d)

    def matvec(self, v: torch.Tensor) -> torch.Tensor:
        """``J v``: ``(B, N) -> (B, N)``."""
        return self.sqrt_weight * self._project_out(v)

    def rmatvec(self, u: torch.Tensor) -> torch.Tensor:
        """``J^T u``: ``(B, N) -> (B, N)`` (``J`` is symmetric)."""
        return self.sqrt_weight * self._project_out(u)

    def gram(self, like: torch.Tensor) -> torch.Tensor:
        """``J^T J = w^2 (I - V V^T)``, shape ``(N, N)``."""
        v = self._v(like)
        eye = torch.eye(v.shape[0], dtype=v.dtype, device=v.device)
        return (self.sqrt_weight**2) * (eye - v @ v.T)

    def gram_blocks(self, like: torch.Tensor, block_size: int) -> torch.Tensor:
        """Diagonal ``(d, d)`` blocks of ``J^T J``, ``(N / d, d, d)``, without forming it."""
        v = self._v(like)
        parts = v.reshape(-1, block_size, v.shape[1])
        eye = torch.eye(block_size, dtype=v.dtype, device=v.device)
        return (self.sqrt_weight**2) * (eye - parts @ parts.transpose(-1, -2))

    def gram_structure(self, like: torch.Tensor) -> tuple[float, torch.Tensor, torch.Tensor]:
        """``J^T J = a I + U S U^T`` with ``a = w^2``, ``U = V``, ``S = -w^2 I``."""
        v = self._v(like)
        w2 = float(self.sqrt_weight**2)
        s = -w2 * torch.eye(v.shape[1], dtype=v.dtype, device=v.device)
        return w2, v, s


@dataclass(frozen=True, eq=False)
class SparseLinearResidual(_Term):
    """``r = sqrt_weight * (A x - target)`` with a sparse constant ``A (m, N)``.

    For coupling terms with few entries per row over many variables: differences of
    node parameters between frames, a smoothness Laplacian. Products go through
    ``torch.sparse.mm``; ``J^T J`` is formed densely only for the dense solvers,
    and its diagonal blocks (for ``pcg``'s preconditioner) from the sparse ``A^T A``.

    Attributes:
        matrix: ``A``, a sparse COO or CSR tensor ``(m, N)``, or a dense one
            (stored sparse).
        target: ``(m,)`` or ``(B, m)``; zero when ``None``.
        sqrt_weight: Square-root weight, a number.
        name: Name used in messages.
    """

    matrix: torch.Tensor
    target: torch.Tensor | None = None
    sqrt_weight: float = 1.0
    name: str = "sparse_linear"
    _cache: dict[tuple[torch.dtype, torch.device],
                 tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = field(
        default_factory=dict, repr=False, compare=False
    )

    def __post_init__(self) -> None:
        a = self.matrix
        if not isinstance(a, torch.Tensor) or a.dim() != 2:
            got = tuple(a.shape) if isinstance(a, torch.Tensor) else type(a).__name__
            raise ShapeError(f"{self.name}.matrix must have shape (m, N), got {got}")
        coo = (a if a.layout == torch.sparse_coo else a.to_sparse()).coalesce()
        check_finite(coo.values(), f"{self.name}.matrix")
        object.__setattr__(self, "matrix", coo)

    @property
    def num_variables(self) -> int:
        """``N``."""
        return int(self.matrix.shape[1])

    def columns(self) -> torch.Tensor:
        """The variables with a non-zero entry, ``(n,)``, sorted."""
        return self.matrix.indices()[1].unique()

    def per_problem(self) -> dict[str, torch.Tensor]:
        """``{"target": (B, m)}`` when the target is per problem, else ``{}``."""
        t = _batched(self.target, 2)
        return {} if t is None else {"target": t}

    def _entries(self, like: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(rows, cols, values)`` of ``A`` in the dtype and device of ``like``, cached."""
        key = (like.dtype, like.device)
        if key not in self._cache:
            a = self.matrix
            (row, col), val = a.indices(), a.values()
            self._cache[key] = (row.to(like.device), col.to(like.device),
                                val.to(dtype=like.dtype, device=like.device))
        return self._cache[key]

    def _product(self, v: torch.Tensor) -> torch.Tensor:
        # A v by gather and index_add over the entries: faster than torch.sparse.mm for
        # the one or few columns of a batch, and the same in every layout.
        row, col, val = self._entries(v)
        out = v.new_zeros(v.shape[0], int(self.matrix.shape[0]))
        return out.index_add_(1, row, v[:, col] * val)

    def matvec(self, v: torch.Tensor) -> torch.Tensor:
        """``J v``: ``(B, N) -> (B, m)``."""
        return self.sqrt_weight * self._product(v)

    def rmatvec(self, u: torch.Tensor) -> torch.Tensor:
        """``J^T u``: ``(B, m) -> (B, N)``."""
        row, col, val = self._entries(u)
        out = u.new_zeros(u.shape[0], self.num_variables)
        return self.sqrt_weight * out.index_add_(1, col, u[:, row] * val)

    def residual(self, x: torch.Tensor) -> torch.Tensor:
        """Weighted residual ``(B, m)`` at ``x (B, N)``."""
        r = self._product(x)
        if self.target is not None:
            r = r - self.target.to(x)
        return self.sqrt_weight * r

    def gram(self, like: torch.Tensor) -> torch.Tensor:
        """``J^T J``, dense ``(N, N)``, in the dtype and device of ``like``."""
        a = self.matrix.to(dtype=like.dtype, device=like.device)
        at = a.t().coalesce()
        return (self.sqrt_weight**2) * torch.sparse.mm(at, a.to_dense())

    def gram_blocks(self, like: torch.Tensor, block_size: int) -> torch.Tensor:
        """Diagonal ``(d, d)`` blocks of ``J^T J``, ``(N / d, d, d)``, without forming it.

        Each row's entries that fall in one variable block form a ``d``-vector ``a``;
        its block gains ``a a^T``.
        """
        d = block_size
        a = self.matrix.to(dtype=like.dtype, device=like.device)
        (row, col), val = a.indices(), a.values()
        part = col // d
        key, inverse = torch.unique(row * (self.num_variables // d) + part, return_inverse=True)
        pieces = like.new_zeros(key.numel(), d)
        pieces.index_put_((inverse, col % d), val, accumulate=True)
        out = like.new_zeros(self.num_variables // d, d, d)
        out.index_add_(0, key % (self.num_variables // d), pieces[:, :, None] * pieces[:, None, :])
        return (self.sqrt_weight**2) * out

    def gram_structure(self, like: torch.Tensor) -> tuple[float, torch.Tensor, torch.Tensor] | None:
        """No low-rank form: ``None``."""
        return None

    def band_width(self, block_size: int) -> int:
        """Blocks of ``block_size`` variables spanned by one row, minus one: ``J^T J``'s band.

        Block ``(i, j)`` of ``J^T J`` is zero for ``|i - j|`` above it (``2`` for the
        second differences of per-frame variables).
        """
        d = block_size
        (row, col) = self.matrix.indices()
        if row.numel() == 0:
            return 0
        part = col // d
        m = int(self.matrix.shape[0])
        hi = torch.full((m,), -1, dtype=part.dtype).scatter_reduce(0, row, part, "amax")
        lo = torch.full((m,), part.max().item() + 1, dtype=part.dtype).scatter_reduce(
            0, row, part, "amin")
        used = hi >= 0
        return int((hi - lo)[used].max()) if bool(used.any()) else 0

    def gram_band(self, like: torch.Tensor, block_size: int, width: int | None = None
                  ) -> torch.Tensor:
        """``J^T J`` as its lower block band ``(P, w + 1, d, d)``, ``w`` = :meth:`band_width`.

        Entry ``[i, o]`` is the block ``(i, i - o)`` (the layout of
        :mod:`torchcap.solve.linear.banded`); formed from the pairs of entries of each
        row of ``A``, never densely. ``width``: :meth:`band_width`, when known already.
        """
        d, n = block_size, self.num_variables
        p = n // d
        w = self.band_width(block_size) if width is None else int(width)
        row, col, val = self._entries(like)
        out = like.new_zeros(p * (w + 1) * d * d)
        if row.numel():
            m = int(self.matrix.shape[0])
            counts = torch.bincount(row, minlength=m)
            start = torch.cumsum(counts, 0) - counts
            slot = torch.arange(row.numel(), device=row.device) - start[row]  # rows are sorted
            k = int(counts.max())
            cols = torch.full((m, k), -1, dtype=col.dtype, device=col.device)
            vals = like.new_zeros(m, k)
            cols[row, slot], vals[row, slot] = col, val
            ci, cj = cols[:, :, None].expand(m, k, k), cols[:, None, :].expand(m, k, k)
            bi, bj = ci.div(d, rounding_mode="floor"), cj.div(d, rounding_mode="floor")
            keep = (ci >= 0) & (cj >= 0) & (bi >= bj)
            flat = (((bi * (w + 1) + (bi - bj)) * d + ci % d) * d + cj % d)[keep]
            out.index_add_(0, flat, (vals[:, :, None] * vals[:, None, :])[keep])
        return (self.sqrt_weight**2) * out.reshape(p, w + 1, d, d)


LinearTerm = LinearResidual | SubspaceResidual | SparseLinearResidual


@dataclass(frozen=True, eq=False)
class Problem:
    """A batch of independent least-squares problems with ``N`` variables each.

    Attributes:
        num_variables: ``N``.
        blocks: Non-linear :class:`ResidualBlock` s.
        linear: Linear terms (:class:`LinearResidual`, :class:`SubspaceResidual`).
        block_size: Size ``d`` of consecutive variable blocks (e.g. 33 per frame, 6
            per graph node). The ``block`` solver needs every row of every
            non-linear block inside one variable block; the ``pcg`` block-Jacobi
            preconditioner uses the ``d x d`` diagonal blocks. ``None``: no blocks.
        retractions: :class:`~torchcap.solve.manifold.Retraction` s: groups of
            variables updated on a manifold (rotations). A block row that reads a
            variable of a group must read the whole group; linear terms must not
            touch them, and their bounds must be infinite.
    """

    num_variables: int
    blocks: Sequence[ResidualBlock] = ()
    linear: Sequence[LinearTerm] = ()
    block_size: int | None = None
    retractions: Sequence[Retraction] = ()

    def __post_init__(self) -> None:
        n = self.num_variables
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ConfigError(f"num_variables must be a positive integer, got {n!r}")
        object.__setattr__(self, "blocks", tuple(self.blocks))
        object.__setattr__(self, "linear", tuple(self.linear))
        if not self.blocks and not self.linear:
            raise ConfigError("a problem needs at least one residual block or linear term")
        for block in self.blocks:
            if not isinstance(block, ResidualBlock):
                raise ConfigError(f"blocks must be ResidualBlocks, got {type(block).__name__}")
            lo, hi = int(block.indices.min()), int(block.indices.max())
            if lo < 0 or hi >= n:
                raise ShapeError(
                    f"{block.name}.indices must lie in [0, {n}), got values in [{lo}, {hi}]"
                )
        for term in self.linear:
            if not isinstance(term, (LinearResidual, SubspaceResidual, SparseLinearResidual)):
                raise ConfigError(
                    f"linear terms must be LinearResidual, SubspaceResidual or "
                    f"SparseLinearResidual, got {type(term).__name__}"
                )
            if term.num_variables != n:
                raise ShapeError(f"{term.name} must act on {n} variables, got {term.num_variables}")
        d = self.block_size
        if d is not None and (isinstance(d, bool) or not isinstance(d, int) or d < 1 or n % d != 0):
            raise ConfigError(f"block_size must be a positive divisor of {n}, got {d!r}")
        object.__setattr__(self, "retractions", tuple(self.retractions))
        if self.retractions:
            self._check_retractions()

    def retracted(self) -> torch.Tensor:
        """Whether each variable is updated by a retraction, ``(N,)`` bool."""
        mask = torch.zeros(self.num_variables, dtype=torch.bool)
        for ret in self.retractions:
            mask[ret.indices.reshape(-1)] = True
        return mask

    def _check_retractions(self) -> None:
        n = self.num_variables
        owner = torch.full((n,), -1, dtype=torch.long)
        for k, ret in enumerate(self.retractions):
            if not isinstance(ret, Retraction):
                raise ConfigError(f"retractions must be Retractions, got {type(ret).__name__}")
            idx = ret.indices.reshape(-1)
            if int(idx.min()) < 0 or int(idx.max()) >= n:
                raise ShapeError(f"{ret.name}.indices must lie in [0, {n})")
            if bool((owner[idx] >= 0).any()):
                raise ShapeError(f"{ret.name}: a variable belongs to two retractions")
            owner[idx] = k
        mask = owner >= 0
        for block in self.blocks:
            _check_whole_groups(block, self.retractions, n)
        for term in self.linear:
            if isinstance(term, SubspaceResidual):
                raise ConfigError(f"{term.name}: a SubspaceResidual acts on every variable, so "
                                  "it cannot be combined with retractions")
            cols = (term.matrix.abs().sum(0) != 0).nonzero().flatten() \
                if isinstance(term, LinearResidual) else term.columns()
            if bool(mask[cols].any()):
                raise ConfigError(f"{term.name} acts on retracted variables; a linear term "
                                  "must leave them alone (put such terms in a ResidualBlock)")

    def per_problem(self) -> dict[str, torch.Tensor]:
        """Every per-problem tensor, keyed ``"blocks[i].field"`` or ``"linear[j].field"``.

        Returns:
            The tensors with a leading batch dimension ``B`` (block ``sqrt_weight``
            ``(B, R, m)``, linear ``target`` ``(B, m)`` or ``(B, N)``); ``{}`` when
            every tensor is shared by the problems.
        """
        out: dict[str, torch.Tensor] = {}
        for i, block in enumerate(self.blocks):
            out.update({f"blocks[{i}].{k}": v for k, v in block.per_problem().items()})
        for j, term in enumerate(self.linear):
            out.update({f"linear[{j}].{k}": v for k, v in term.per_problem().items()})
        return out

    def select(self, rows: torch.Tensor, batch_size: int | None = None) -> Problem:
        """The problem restricted to the problems ``rows`` of the batch.

        Every per-problem tensor (see :meth:`per_problem`) is sliced along its batch
        dimension; shared tensors (indices, ``(R, m)`` weights, ``matrix``,
        ``basis``, ``(m,)`` targets) and the functions are kept as they are. Data
        passed to the solver as ``args`` is not part of the problem: slice it too.

        Args:
            rows: Bool mask ``(B,)`` or integer index ``(K,)`` with values in
                ``[0, B)`` (int32 or int64; any order, duplicates allowed).
            batch_size: ``B``, checked against the per-problem tensors; taken from
                them when ``None`` (and left unchecked when there are none).

        Returns:
            A new :class:`Problem` of ``K`` problems (``K`` the number of selected
            rows), sharing the blocks and terms without per-problem data.

        Raises:
            ShapeError: If ``rows`` is not a 1-D bool or int32/int64 tensor, a mask
                does not have length ``B``, an index lies outside ``[0, B)``, or
                two per-problem tensors disagree on ``B``.

        Example:
            >>> import torch
            >>> w = torch.arange(1.0, 5.0).reshape(4, 1, 1)  # (B, R, m) = (4, 1, 1)
            >>> block = ResidualBlock(lambda xg: xg - 1.0, [[0, 1]], sqrt_weight=w)
            >>> part = Problem(2, blocks=[block]).select(torch.tensor([3, 1]))
            >>> part.blocks[0].sqrt_weight.flatten().tolist()
            [4.0, 2.0]
        """
        tensors = self.per_problem()
        index = batch_index(rows, _batch_size(tensors, batch_size, ""))
        out = copy.copy(self)
        blocks = tuple(_take(b, b.per_problem(), index) for b in self.blocks)
        linear = tuple(_take(t, t.per_problem(), index) for t in self.linear)
        object.__setattr__(out, "blocks", blocks)
        object.__setattr__(out, "linear", linear)
        return out

    def residual(self, x: torch.Tensor, *args: torch.Tensor) -> torch.Tensor:
        """All weighted residuals (before robust kernels), flattened, ``(B, M)``."""
        parts = [_block_residual(b, x, args).flatten(1) for b in self.blocks]
        parts += [term.residual(x) for term in self.linear]
        return torch.cat(parts, dim=1)

    def cost(self, x: torch.Tensor, *args: torch.Tensor) -> torch.Tensor:
        """``0.5 * sum rho(|r|^2)``, shape ``(B,)``, at ``x (B, N)``."""
        total = x.new_zeros(x.shape[0])
        for block in self.blocks:
            total = total + block_cost(block, _block_residual(block, x, args))
        for term in self.linear:
            total = total + 0.5 * term.residual(x).square().sum(-1)
        return total


def _check_whole_groups(block: ResidualBlock, retractions: Sequence[Retraction], n: int) -> None:
    idx = block.indices
    for ret in retractions:
        group = torch.full((n,), -1, dtype=torch.long)
        group[ret.indices.reshape(-1)] = torch.arange(ret.indices.shape[0]).repeat_interleave(
            ret.group_size)
        g = group[idx]  # (R, k)
        hit = g >= 0
        if not bool(hit.any()):
            continue
        rows = torch.arange(idx.shape[0]).unsqueeze(1).expand_as(idx)
        _, counts = (rows[hit] * ret.indices.shape[0] + g[hit]).unique(return_counts=True)
        if bool((counts != ret.group_size).any()):
            raise ShapeError(f"{block.name}: a row reads part of a {ret.name} group; each row "
                             f"must read all {ret.group_size} variables of a group or none")


def _block_residual(
    block: ResidualBlock, x: torch.Tensor, args: tuple[torch.Tensor, ...] = ()
) -> torch.Tensor:
    xg = x[:, block.indices.to(x.device)]
    r = block.fn(xg, *args)
    check_block_output(block, r, xg)
    return block.sqrt_weight * r if _has_weight(block) else r


def _has_weight(block: ResidualBlock) -> bool:
    w = block.sqrt_weight
    return isinstance(w, torch.Tensor) or float(w) != 1.0


def check_block_output(block: ResidualBlock, r: torch.Tensor, xg: torch.Tensor) -> None:
    """Raise unless ``r`` has shape ``(B, R, m)`` for ``xg (B, R, k)``.

    Raises:
        ShapeError: Naming the expected and the received shape.
    """
    if not isinstance(r, torch.Tensor):
        raise ShapeError(f"{block.name}.fn must return a tensor, got {type(r).__name__}")
    b, rows = xg.shape[0], xg.shape[1]
    if r.dim() != 3 or r.shape[0] != b or r.shape[1] != rows:
        raise ShapeError(
            f"{block.name}.fn must return shape (B, R, m) = ({b}, {rows}, m), got {tuple(r.shape)}"
        )
    g = block.kernel_group
    if block.kernel is not None and g is not None and r.shape[2] % g != 0:
        raise ShapeError(f"{block.name}: kernel_group={g} must divide the row size m={r.shape[2]}")


def kernel_weights(
    block: ResidualBlock, r: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Cost per problem and IRLS square-root weights of a weighted block residual.

    Args:
        block: The block.
        r: Its weighted residual, shape ``(B, R, m)``.

    Returns:
        ``cost (B,)`` and ``sqrt(rho'(s))`` broadcastable to ``(B, R, m)``, or
        ``None`` without a kernel.
    """
    kernel = block.kernel
    if kernel is None:
        return 0.5 * r.square().flatten(1).sum(-1), None
    kernel = cast(RobustKernel, kernel)  # resolved from a name in __post_init__
    b, rows, m = r.shape
    g = m if block.kernel_group is None else block.kernel_group
    sq = r.reshape(b, rows, m // g, g).square().sum(-1)
    rho, weight = kernel(sq)
    sqrt_w = weight.sqrt().repeat_interleave(g, dim=-1)
    return 0.5 * rho.flatten(1).sum(-1), sqrt_w


def block_cost(block: ResidualBlock, r: torch.Tensor) -> torch.Tensor:
    """Cost per problem ``(B,)`` of a weighted block residual ``(B, R, m)``."""
    return kernel_weights(block, r)[0]


def dense_problem(
    residual_fn: ResidualFn,
    num_variables: int,
    *,
    kernel: RobustKernel | str | None = None,
    kernel_scale: float = 1.0,
    jacobian: Callable[..., torch.Tensor] | None = None,
) -> Problem:
    """Wrap ``residual_fn (B, N), *args -> (B, M)`` as a one-block :class:`Problem`.

    A robust kernel applies to each scalar residual (as scipy's ``loss``).

    Args:
        residual_fn: Residuals of each problem; problem ``b`` of the output must
            depend only on problem ``b`` of the input.
        num_variables: ``N``.
        kernel: Optional robust kernel (name or instance).
        kernel_scale: Scale of a kernel given by name.
        jacobian: Optional analytic Jacobian ``(B, N), *args -> (B, M, N)``.

    Returns:
        A :class:`Problem` with one block of one row over all ``N`` variables.
    """

    def fn(xg: torch.Tensor, *args: torch.Tensor) -> torch.Tensor:
        r = residual_fn(xg[:, 0], *args)
        if not isinstance(r, torch.Tensor) or r.dim() != 2 or r.shape[0] != xg.shape[0]:
            got = tuple(r.shape) if isinstance(r, torch.Tensor) else type(r).__name__
            raise ShapeError(
                f"residual_fn must return shape (B, M) = ({xg.shape[0]}, M), got {got}"
            )
        return r[:, None, :]

    block_jac = None
    if jacobian is not None:
        analytic = jacobian

        def block_jac(xg: torch.Tensor, *args: torch.Tensor) -> torch.Tensor:
            return analytic(xg[:, 0], *args)[:, None]

    block = ResidualBlock(
        fn,
        torch.arange(num_variables)[None, :],
        kernel=kernel,
        kernel_scale=kernel_scale,
        kernel_group=1,
        jacobian=block_jac,
        name="residual_fn",
    )
    return Problem(num_variables, blocks=[block])
