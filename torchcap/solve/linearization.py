"""Evaluate a :class:`~torchcap.solve.problem.Problem` and linearise it at a point.

The :class:`Evaluator` holds the problem moved to the solver's dtype and device,
with the index tables that scatter per-row quantities into the ``N`` variables.
A :class:`Linearization` holds, per block, the IRLS-weighted residual
``(B, R, m)`` and Jacobian ``(B, R, m, k)``, and offers the products and
assemblies the linear solvers need (``J v``, ``J^T J v``, diagonal, diagonal
blocks, dense ``J^T J``) without ever coupling independent problems.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import torch
from torch.func import jvp, vjp

from torchcap.errors import ShapeError
from torchcap.solve.bounds import project
from torchcap.solve.config import LMConfig
from torchcap.solve.jacobians import block_jacobian, resolve_mode
from torchcap.solve.problem import (
    LinearTerm,
    Problem,
    ResidualBlock,
    check_block_output,
    kernel_weights,
)

Args = tuple[torch.Tensor, ...]
"""Batch-first data tensors passed to every residual function after the variables."""


def _bind(fn: Callable[..., torch.Tensor], args: Args) -> Callable[[torch.Tensor], torch.Tensor]:
    if not args:
        return fn
    return lambda xg: fn(xg, *args)


def scatter_rows(values: torch.Tensor, flat_index: torch.Tensor, n: int) -> torch.Tensor:
    """Sum per-row values ``(B, R, k)`` into ``(B, n)`` at ``flat_index (R * k,)``."""
    out = values.new_zeros(values.shape[0], n)
    return out.index_add_(1, flat_index, values.reshape(values.shape[0], -1))


@dataclass
class TangentPlan:
    """Where a block's Jacobian columns read one retraction's groups (see :meth:`apply`).

    ``rows``, ``cols``, ``group``, ``comp``: ``(E,)`` each retracted entry of the
    block's index table (row, column, group, component); ``same (E, d)``: the
    columns of that row that hold the group's ``d`` components, in order.
    """

    retraction: int
    rows: torch.Tensor
    cols: torch.Tensor
    group: torch.Tensor
    comp: torch.Tensor
    same: torch.Tensor

    @staticmethod
    def build(indices: torch.Tensor, ret_indices: torch.Tensor, n: int,
              which: int) -> TangentPlan | None:
        """The plan of a block with index table ``indices (R, k)``; ``None`` if it reads none."""
        k_groups, d = ret_indices.shape
        group = torch.full((n,), -1, dtype=torch.long, device=indices.device)
        comp = torch.full((n,), -1, dtype=torch.long, device=indices.device)
        flat = ret_indices.reshape(-1).to(indices.device)
        group[flat] = torch.arange(k_groups, device=indices.device).repeat_interleave(d)
        comp[flat] = torch.arange(d, device=indices.device).repeat(k_groups)
        g, a = group[indices], comp[indices]
        hit = g >= 0
        if not bool(hit.any()):
            return None
        rows, cols = torch.nonzero(hit, as_tuple=True)
        g_e, a_e = g[rows, cols], a[rows, cols]
        order = torch.argsort((rows * k_groups + g_e) * d + a_e)
        rows, cols, g_e, a_e = rows[order], cols[order], g_e[order], a_e[order]
        same = cols.reshape(-1, d).repeat_interleave(d, dim=0)  # runs of d, one per (row, group)
        return TangentPlan(which, rows, cols, g_e, a_e, same)

    def apply(self, jac: torch.Tensor, tangent: torch.Tensor) -> torch.Tensor:
        """``jac (B, R, m, k)`` in the variables to the tangent coordinates of the groups.

        ``tangent (B, K, d, d)``: ``d x / d delta`` per group. Column ``c`` of a group's
        component ``a`` becomes ``sum_a' J[..., c(a')] T[a', a]``.
        """
        jp = jac.transpose(-1, -2)  # (B, R, k, m)
        sel = jp[:, self.rows[:, None], self.same]  # (B, E, d, m)
        t = tangent.transpose(-1, -2)[:, self.group, self.comp]  # (B, E, d): T[g, :, a]
        new = torch.einsum("bedm,bed->bem", sel, t)
        out = jp.clone()
        out[:, self.rows, self.cols] = new
        return out.transpose(-1, -2)


@dataclass
class PreparedBlock:
    """A residual block on the solver's device, with its scatter tables."""

    block: ResidualBlock
    indices: torch.Tensor  # (R, k), long
    flat: torch.Tensor  # (R * k,)
    sqrt_weight: float | torch.Tensor
    dense: bool  # one row over all variables in order: no gather or scatter needed
    mode: str = "forward"
    plans: tuple[TangentPlan, ...] = ()
    _pair_index: dict[int, tuple[torch.Tensor, torch.Tensor]] = field(default_factory=dict)
    _aligned: dict[int, torch.Tensor | None] = field(default_factory=dict)

    def gather(self, x: torch.Tensor) -> torch.Tensor:
        """``x (B, N) -> xg (B, R, k)``."""
        return x[:, None, :] if self.dense else x[:, self.indices]

    def aligned_parts(self, block_size: int) -> torch.Tensor | None:
        """Variable-block index of each chunk of ``d`` row variables, ``(R, k / d)``.

        ``None`` unless every row is a sequence of whole variable blocks, each in
        its natural order (as ``6 * node + arange(6)``).
        """
        if block_size not in self._aligned:
            d = block_size
            rows, k = self.indices.shape
            found: torch.Tensor | None = None
            if k % d == 0:
                chunks = self.indices.reshape(rows, k // d, d)
                first = chunks[..., :1]
                expected = first + torch.arange(d, device=first.device)
                if bool((first % d == 0).all()) and bool((chunks == expected).all()):
                    found = first[..., 0] // d
            self._aligned[block_size] = found
        return self._aligned[block_size]

    def pair_index(self, n: int, block_size: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Flat targets of the ``(k, k)`` entries of each row in ``(n / d, d, d)``.

        Returns:
            ``(target, keep)``, both ``(R, k, k)``: the index into the flattened
            diagonal blocks, and whether both variables lie in the same block.
            With ``block_size == n`` this indexes the dense ``(n, n)`` matrix.
        """
        if block_size not in self._pair_index:
            d = block_size
            part = self.indices // d
            local = self.indices % d
            target = part[:, :, None] * d * d + local[:, :, None] * d + local[:, None, :]
            keep = part[:, :, None] == part[:, None, :]
            self._pair_index[block_size] = (torch.where(keep, target, 0), keep)
        return self._pair_index[block_size]


class Evaluator:
    """A :class:`Problem` prepared for one dtype and device.

    Args:
        problem: The problem.
        like: A tensor with the dtype and device of the solve.
        config: Solver options (Jacobian mode, product mode).
    """

    def __init__(self, problem: Problem, like: torch.Tensor, config: LMConfig) -> None:
        self.problem = problem
        self.n = problem.num_variables
        self.dtype = like.dtype
        self.device = like.device
        self.config = config
        self.blocks: list[PreparedBlock] = []
        for block in problem.blocks:
            idx = block.indices
            arange = torch.arange(self.n, device=idx.device)
            dense = idx.shape[0] == 1 and idx.shape[1] == self.n and bool((idx[0] == arange).all())
            idx = idx.to(self.device)
            w = self._prepare_weight(block)
            plans = tuple(
                plan for i, ret in enumerate(problem.retractions)
                if (plan := TangentPlan.build(idx, ret.indices, self.n, i)) is not None)
            self.blocks.append(PreparedBlock(block, idx, idx.flatten(), w, dense, plans=plans))
        self.linear: tuple[LinearTerm, ...] = tuple(problem.linear)
        self.retractions = tuple(problem.retractions)
        self.retracted = problem.retracted().to(self.device) if self.retractions else None
        self._gram: torch.Tensor | None = None
        self._gram_blocks: dict[int, torch.Tensor | None] = {}

    def _prepare_weight(self, block: ResidualBlock) -> float | torch.Tensor:
        w = block.sqrt_weight
        if isinstance(w, torch.Tensor):
            w = w.to(dtype=self.dtype, device=self.device)
        return w

    def select(self, rows: torch.Tensor, batch_size: int | None = None) -> Evaluator:
        """The evaluator of ``problem.select(rows)``, for a batch compacted to ``rows``.

        The per-problem tensors of the problem (block ``sqrt_weight (B, R, m)``,
        linear ``target (B, m)``) are sliced; everything that does not depend on
        the batch is shared with this evaluator: index and scatter tables, the
        Jacobian mode of each block, and the linear terms' ``J^T J`` (it does not
        depend on their targets).

        Args:
            rows: Bool mask ``(B,)`` or integer index ``(K,)`` into the current batch.
            batch_size: ``B``, checked against the per-problem tensors.

        Returns:
            A new :class:`Evaluator` for ``K`` problems.

        Raises:
            ShapeError: On a bad ``rows`` or a batch size mismatch.
        """
        problem = self.problem.select(rows, batch_size)
        out = copy.copy(self)  # shares the cached J^T J of the linear terms
        out.problem = problem
        out.blocks = [
            dataclasses.replace(pb, block=block, sqrt_weight=self._prepare_weight(block))
            for pb, block in zip(self.blocks, problem.blocks, strict=True)
        ]
        out.linear = tuple(problem.linear)
        return out

    def gram_blocks(self, block_size: int) -> torch.Tensor | None:
        """Diagonal ``(d, d)`` blocks of the linear terms' ``J^T J``, ``(N / d, d, d)``, cached.

        ``block_size=1`` gives the diagonal as ``(N, 1, 1)``. ``None`` without linear terms.
        """
        if block_size not in self._gram_blocks:
            like = torch.empty(0, dtype=self.dtype, device=self.device)
            parts = [term.gram_blocks(like, block_size) for term in self.linear]
            self._gram_blocks[block_size] = sum(parts) if parts else None  # type: ignore[assignment]
        return self._gram_blocks[block_size]

    def gram(self) -> torch.Tensor | None:
        """Sum of ``J^T J`` of the linear terms, ``(N, N)``, computed once; ``None`` if none."""
        if self._gram is None and self.linear:
            like = torch.empty(0, dtype=self.dtype, device=self.device)
            self._gram = sum(term.gram(like) for term in self.linear)  # type: ignore[assignment]
        return self._gram

    def _weighted(self, pb: PreparedBlock, xg: torch.Tensor, args: Args) -> torch.Tensor:
        r = pb.block.fn(xg, *args)
        check_block_output(pb.block, r, xg)
        w = pb.sqrt_weight
        return r if (not isinstance(w, torch.Tensor) and w == 1.0) else w * r

    def cost(self, x: torch.Tensor, args: Args = ()) -> torch.Tensor:
        """Cost ``(B,)`` at ``x (B, N)``; NaN or inf where a residual is not finite."""
        total = x.new_zeros(x.shape[0])
        with torch.no_grad():
            for pb in self.blocks:
                total = total + kernel_weights(pb.block, self._weighted(pb, pb.gather(x), args))[0]
            for term in self.linear:
                total = total + 0.5 * term.residual(x).square().sum(-1)
        return total

    def first_bad_residual(self, x: torch.Tensor, args: Args = ()) -> torch.Tensor:
        """Index of the first non-finite residual entry per problem (``-1`` if none), ``(B,)``."""
        with torch.no_grad():
            r = self.problem.residual(x, *args)
        bad = ~torch.isfinite(r)
        first = bad.to(torch.int8).argmax(dim=1)
        return torch.where(bad.any(dim=1), first, torch.full_like(first, -1))

    def tangents(self, x: torch.Tensor) -> list[torch.Tensor]:
        """``d x / d delta`` of each retraction's groups at ``x``, ``(B, K, d, d)`` each."""
        out = []
        for ret in self.retractions:
            idx = ret.indices.to(x.device)
            t = ret.tangent(x[:, idx].detach())
            if tuple(t.shape) != (x.shape[0], *idx.shape, idx.shape[1]):
                raise ShapeError(f"{ret.name}.tangent must return shape "
                                 f"{(x.shape[0], *idx.shape, idx.shape[1])}, got {tuple(t.shape)}")
            out.append(t.to(x.dtype))
        return out

    def step(self, x: torch.Tensor, step: torch.Tensor, lower: torch.Tensor | None,
             upper: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
        """The trial point from ``x`` by ``step`` (both ``(B, N)``) and the step taken.

        Euclidean variables move by ``step``, projected into the box; retracted ones
        by their retraction (their bounds are infinite). Returns ``(trial, d)``, with
        ``d`` the step in tangent coordinates (``trial - x`` where Euclidean).
        """
        trial = project(x + step, lower, upper)
        if not self.retractions:
            return trial, trial - x
        for ret in self.retractions:
            idx = ret.indices.to(x.device)
            moved = ret.retract(x[:, idx], step[:, idx])
            trial = trial.index_copy(1, idx.reshape(-1), moved.reshape(x.shape[0], -1).to(x))
        assert self.retracted is not None
        return trial, torch.where(self.retracted, step, trial - x)

    def linearize(self, x: torch.Tensor, args: Args = ()) -> Linearization:
        """Residuals, Jacobians and gradient at ``x (B, N)``.

        With retractions the Jacobian columns of their groups are in tangent
        coordinates (the Jacobian in the variables times ``d x / d delta``).
        """
        tangents = self.tangents(x) if self.retractions else []
        jacs: list[torch.Tensor] = []
        ress: list[torch.Tensor] = []
        irls: list[torch.Tensor | None] = []
        total = x.new_zeros(x.shape[0])
        for pb in self.blocks:
            xg = pb.gather(x).detach()
            block = pb.block
            if block.jacobian is not None:
                with torch.no_grad():
                    r = block.fn(xg, *args)
                    jac = block.jacobian(xg, *args)
                expected = (*r.shape, xg.shape[-1])
                if tuple(jac.shape) != expected:
                    raise ShapeError(
                        f"{block.name}.jacobian must return shape {expected}, "
                        f"got {tuple(jac.shape)}"
                    )
            else:
                r, jac = block_jacobian(_bind(block.fn, args), xg, pb.mode)
            check_block_output(block, r, xg)
            for plan in pb.plans:
                jac = plan.apply(jac, tangents[plan.retraction])
            w = pb.sqrt_weight
            if isinstance(w, torch.Tensor) or w != 1.0:
                wt = torch.as_tensor(w, dtype=r.dtype, device=r.device)
                r = wt * r
                jac = wt[..., None] * jac if wt.dim() else wt * jac
            cost, sqrt_w = kernel_weights(block, r)
            total = total + cost
            if sqrt_w is not None:
                r = r * sqrt_w
                jac = jac * sqrt_w[..., None]
            ress.append(r.detach())
            jacs.append(jac.detach())
            irls.append(sqrt_w)
        lin_res = [term.residual(x) for term in self.linear]
        for r_lin in lin_res:
            total = total + 0.5 * r_lin.square().sum(-1)
        return Linearization(self, x, args, ress, jacs, irls, lin_res, total, tangents)

    def resolve_modes(self, x: torch.Tensor, args: Args = ()) -> None:
        """Pick forward or reverse mode per block once ``m`` is known (one evaluation)."""
        with torch.no_grad():
            for pb in self.blocks:
                if pb.block.jacobian is None:
                    xg = pb.gather(x)
                    r = pb.block.fn(xg, *args)
                    check_block_output(pb.block, r, xg)
                    m = r.shape[-1]
                    pb.mode = resolve_mode(self.config.jacobian, xg.shape[-1], m)


class Linearization:
    """The problem linearised at ``x``: IRLS-weighted residuals and Jacobian blocks.

    Attributes:
        x: The point, ``(B, N)``.
        residuals: Per block, ``(B, R, m)``.
        jacobians: Per block, ``(B, R, m, k)``.
        linear_residuals: Per linear term, ``(B, m)``.
        cost: Cost at ``x``, ``(B,)``.
        gradient: ``J^T r``, ``(B, N)``.
    """

    def __init__(
        self,
        evaluator: Evaluator,
        x: torch.Tensor,
        args: Args,
        residuals: list[torch.Tensor],
        jacobians: list[torch.Tensor],
        irls: list[torch.Tensor | None],
        linear_residuals: list[torch.Tensor],
        cost: torch.Tensor,
        tangents: list[torch.Tensor] | None = None,
    ) -> None:
        self.ev = evaluator
        self.tangents = tangents or []
        self.x = x
        self.args = args
        self.residuals = residuals
        self.jacobians = jacobians
        self.irls = irls
        self.linear_residuals = linear_residuals
        self.cost = cost
        n = evaluator.n
        grad = x.new_zeros(x.shape[0], n)
        for pb, r, jac in zip(evaluator.blocks, residuals, jacobians, strict=True):
            jtr = torch.einsum("brmk,brm->brk", jac, r)
            grad = grad + (jtr[:, 0] if pb.dense else scatter_rows(jtr, pb.flat, n))
        for term, r_lin in zip(evaluator.linear, linear_residuals, strict=True):
            grad = grad + term.rmatvec(r_lin)
        self.gradient = grad
        self._diag: torch.Tensor | None = None

    @property
    def finite(self) -> torch.Tensor:
        """Whether cost, residuals and Jacobians are finite, per problem, ``(B,)``."""
        ok = torch.isfinite(self.cost) & torch.isfinite(self.gradient).all(-1)
        for jac in self.jacobians:
            ok = ok & torch.isfinite(jac.flatten(1)).all(-1)
        return ok

    @property
    def residual_norm(self) -> torch.Tensor:
        """Norm of all IRLS-weighted residuals, ``(B,)``."""
        sq = self.x.new_zeros(self.x.shape[0])
        for r in self.residuals:
            sq = sq + r.square().flatten(1).sum(-1)
        for r in self.linear_residuals:
            sq = sq + r.square().sum(-1)
        return sq.sqrt()

    # -- products -----------------------------------------------------------------
    def jv(
        self, v: torch.Tensor, autograd: bool = False
    ) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        """``J v`` per block ``(B, R, m)`` and per linear term ``(B, m)``, for ``v (B, N)``.

        Args:
            v: Directions, ``(B, N)``.
            autograd: Use ``torch.func.jvp`` of the residual functions instead of the
                stored Jacobian blocks.
        """
        if autograd:
            return self._jv_autograd(v), [t.matvec(v) for t in self.ev.linear]
        out = [
            torch.einsum("brmk,brk->brm", jac, pb.gather(v))
            for pb, jac in zip(self.ev.blocks, self.jacobians, strict=True)
        ]
        return out, [term.matvec(v) for term in self.ev.linear]

    def jtu(
        self, u: list[torch.Tensor], u_lin: list[torch.Tensor], autograd: bool = False
    ) -> torch.Tensor:
        """``J^T u`` for per-block ``u`` as returned by :meth:`jv`, ``(B, N)``.

        With ``autograd``, through ``torch.func.vjp`` pullbacks (built once per
        linearisation) instead of the stored Jacobian blocks.
        """
        if autograd:
            out = self._jtu_autograd(u)
        else:
            n = self.ev.n
            out = self.x.new_zeros(self.x.shape[0], n)
            for pb, jac, ub in zip(self.ev.blocks, self.jacobians, u, strict=True):
                jtu = torch.einsum("brmk,brm->brk", jac, ub)
                out = out + (jtu[:, 0] if pb.dense else scatter_rows(jtu, pb.flat, n))
        for term, ul in zip(self.ev.linear, u_lin, strict=True):
            out = out + term.rmatvec(ul)
        return out

    def jtjv(self, v: torch.Tensor, autograd: bool = False) -> torch.Tensor:
        """``J^T J v``, ``(B, N)``, without forming ``J^T J`` (see :meth:`jv`)."""
        u, u_lin = self.jv(v, autograd)
        return self.jtu(u, u_lin, autograd)

    def sq_norm_jv(self, v: torch.Tensor) -> torch.Tensor:
        """``|J v|^2`` per problem, ``(B,)``."""
        u, u_lin = self.jv(v)
        total = v.new_zeros(v.shape[0])
        for ub in u:
            total = total + ub.square().flatten(1).sum(-1)
        for ul in u_lin:
            total = total + ul.square().sum(-1)
        return total

    def _row_weight(self, i: int) -> torch.Tensor | None:
        pb = self.ev.blocks[i]
        w = pb.sqrt_weight
        sw = self.irls[i]
        if isinstance(w, torch.Tensor) or w != 1.0:
            wt = torch.as_tensor(w, dtype=self.x.dtype, device=self.x.device)
            return wt if sw is None else wt * sw
        return sw

    def _groups(self, v: torch.Tensor, transpose: bool) -> torch.Tensor:
        """``T v`` (tangent to variables) or ``T^T v`` per retraction group, ``(B, N)``."""
        for ret, t in zip(self.ev.retractions, self.tangents, strict=True):
            idx = ret.indices.to(v.device)
            eq = "bkji,bkj->bki" if transpose else "bkij,bkj->bki"
            moved = torch.einsum(eq, t, v[:, idx])
            v = v.index_copy(1, idx.reshape(-1), moved.reshape(v.shape[0], -1))
        return v

    def _jv_autograd(self, v: torch.Tensor) -> list[torch.Tensor]:
        if self.tangents:
            v = self._groups(v, transpose=False)
        out = []
        for i, pb in enumerate(self.ev.blocks):
            xg = pb.gather(self.x).detach()
            pushed: Any = jvp(_bind(pb.block.fn, self.args), (xg,), (pb.gather(v),))
            tangent = pushed[1]
            w = self._row_weight(i)
            out.append(tangent if w is None else w * tangent)
        return out

    def _jtu_autograd(self, u: list[torch.Tensor]) -> torch.Tensor:
        n = self.ev.n
        out = self.x.new_zeros(self.x.shape[0], n)
        if not hasattr(self, "_pullbacks"):
            self._pullbacks = [
                vjp(_bind(pb.block.fn, self.args), pb.gather(self.x).detach())[1]
                for pb in self.ev.blocks
            ]
        for i, (pb, ub) in enumerate(zip(self.ev.blocks, u, strict=True)):
            w = self._row_weight(i)
            (jtu,) = self._pullbacks[i](ub if w is None else w * ub)
            out = out + (jtu[:, 0] if pb.dense else scatter_rows(jtu, pb.flat, n))
        return self._groups(out, transpose=True) if self.tangents else out

    # -- assemblies ---------------------------------------------------------------
    def diagonal(self) -> torch.Tensor:
        """``diag(J^T J)``, ``(B, N)``."""
        if self._diag is None:
            n = self.ev.n
            d = self.x.new_zeros(self.x.shape[0], n)
            for pb, jac in zip(self.ev.blocks, self.jacobians, strict=True):
                sq = jac.square().sum(2)
                d = d + (sq[:, 0] if pb.dense else scatter_rows(sq, pb.flat, n))
            gram_diag = self.ev.gram_blocks(1)
            if gram_diag is not None:
                d = d + gram_diag.reshape(-1)
            self._diag = d
        return self._diag

    def block_diagonal(self, block_size: int, include_linear: bool = True) -> torch.Tensor:
        """Diagonal ``(d, d)`` blocks of ``J^T J``, ``(B, N / d, d, d)``.

        Args:
            block_size: ``d``.
            include_linear: Add the diagonal blocks of the linear terms' ``J^T J``.
        """
        n, d = self.ev.n, block_size
        b = self.x.shape[0]
        p = n // d
        out = self.x.new_zeros(b, p * d * d)
        for pb, jac in zip(self.ev.blocks, self.jacobians, strict=True):
            parts = pb.aligned_parts(d)
            if parts is not None:
                # Rows made of whole variable blocks: only the q diagonal sub-blocks.
                rows, m, k = jac.shape[1], jac.shape[2], jac.shape[3]
                jq = jac.reshape(b, rows, m, k // d, d)
                sub = torch.einsum("brmqi,brmqj->brqij", jq, jq)
                target = (parts * (d * d))[:, :, None] + torch.arange(d * d, device=parts.device)
                out.index_add_(1, target.flatten(), sub.reshape(b, -1))
                continue
            jtj = jac.transpose(-1, -2) @ jac  # (B, R, k, k)
            target, keep = pb.pair_index(n, d)
            vals = torch.where(keep, jtj, jtj.new_zeros(()))
            out.index_add_(1, target.flatten(), vals.reshape(b, -1))
        blocks = out.reshape(b, p, d, d)
        gram_blocks = self.ev.gram_blocks(d) if include_linear else None
        if gram_blocks is not None:
            blocks = blocks + gram_blocks
        return blocks

    def dense(self, include_linear: bool = True) -> torch.Tensor:
        """``J^T J`` assembled densely, ``(B, N, N)``."""
        n = self.ev.n
        b = self.x.shape[0]
        out: torch.Tensor | None = None
        for pb, jac in zip(self.ev.blocks, self.jacobians, strict=True):
            if pb.dense:
                j0 = jac[:, 0]
                h = j0.transpose(-1, -2) @ j0
                out = h if out is None else out + h
                continue
            jtj = jac.transpose(-1, -2) @ jac
            target, _ = pb.pair_index(n, n)
            flat = self.x.new_zeros(b, n * n) if out is None else out.reshape(b, n * n)
            flat.index_add_(1, target.flatten(), jtj.reshape(b, -1))
            out = flat.reshape(b, n, n)
        if out is None:
            out = self.x.new_zeros(b, n, n)
        gram = self.ev.gram()
        if include_linear and gram is not None:
            out = out + gram
        return out
