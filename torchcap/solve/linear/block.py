"""Structured solve: block-diagonal ``J^T J`` plus the constant ``J^T J`` of linear terms.

For a window of ``P`` frames with ``d`` unknowns each (the batch pose problem:
``P = 50``, ``d = 33``) the per-frame residuals give a block-diagonal
``H = diag(H_1 .. H_P)`` and linear coupling terms give a constant ``C``. When every
linear term is a :class:`~torchcap.solve.problem.SubspaceResidual`,
``C = a I + U S U^T`` with a thin ``U (N, r)``, and the damped system
``A + U S U^T`` with block-diagonal ``A = H + a I + diag(lambda * scale)`` is solved
by the Woodbury identity -- the Schur complement of the bordered system
``[[A, U], [U^T, -S^-1]]`` on its block-diagonal part:

``x = A^-1 b - A^-1 U (I + S U^T A^-1 U)^-1 S U^T A^-1 b``.

That is ``P`` Cholesky factorisations of ``d x d`` blocks and one ``r x r`` solve per
problem, instead of one ``N x N`` factorisation. With other linear terms (a general
constant ``C``) the solver assembles ``H + C`` densely and uses Cholesky.

**Separable coupling.** When ``U = D ⊗ I_d`` up to a column order (``D (P, k)``: every
column of ``U`` touches one unknown of each frame, and each of the ``d`` unknowns has
the same ``k`` coefficient columns over the frames, as a DCT basis per trajectory
has), ``A^-1 U`` is never formed: with the per-frame inverses ``A_p^-1`` (``d`` right-
hand sides instead of ``r = k d``),
``U^T A^-1 U = sum_p (D_p D_p^T) ⊗ A_p^-1`` is one ``(k^2 x P) (P x d^2)`` product and
``U^T z``, ``U t`` are ``(k x P) (P x d)`` products: about ``k^2`` times fewer operations
than the dense ``(r x N) (N x r)`` product (:class:`_Separable`).
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from torchcap.errors import ConfigError
from torchcap.solve.config import LMConfig
from torchcap.solve.linear.banded import band_cholesky, band_solve, regroup_band
from torchcap.solve.linear.base import LinearSolution, LinearSolver, factor_with_retry, masked_rhs
from torchcap.solve.linear.cholesky import CholeskySolver
from torchcap.solve.linearization import Evaluator, Linearization
from torchcap.solve.problem import SparseLinearResidual


class BlockSolver(LinearSolver):
    """Block-diagonal plus low-rank coupling (Woodbury), or dense for general coupling.

    Raises:
        ConfigError: If the problem has no ``block_size`` or a residual row spans
            two variable blocks.
    """

    name = "block"

    def __init__(self, evaluator: Evaluator, config: LMConfig) -> None:
        super().__init__(evaluator, config)
        d = evaluator.problem.block_size
        if d is None:
            raise ConfigError(
                "linear_solver='block' needs Problem(block_size=...) (e.g. 33 per frame)"
            )
        self.d = d
        for pb in evaluator.blocks:
            _, keep = pb.pair_index(evaluator.n, d)
            if not bool(keep.all()):
                raise ConfigError(
                    f"linear_solver='block': rows of {pb.block.name} span several variable "
                    f"blocks of size {d}; use 'cholesky' or 'pcg'"
                )
        like = torch.empty(0, dtype=evaluator.dtype, device=evaluator.device)
        self._dense: CholeskySolver | None = None
        n, p = evaluator.n, evaluator.n // d
        low: list[tuple[float, torch.Tensor, torch.Tensor]] = []
        banded: list[torch.Tensor] = []
        for term in evaluator.linear:
            structure = term.gram_structure(like)
            if structure is not None:
                low.append(structure)
                continue
            width = term.band_width(d) if isinstance(term, SparseLinearResidual) else 0
            if not isinstance(term, SparseLinearResidual) or 2 * width > p or n % d:
                self._dense = CholeskySolver(evaluator, config)
                return
            banded.append(term.gram_band(like, d, width))
        self.identity = float(sum(s[0] for s in low))
        self.u = torch.cat([s[1] for s in low], dim=1) if low else like.new_zeros(n, 0)
        self.s = torch.block_diag(*[s[2] for s in low]) if low else like.new_zeros(0, 0)
        self.band: torch.Tensor | None = None  # the banded terms' J^T J, (P, w + 1, d, d)
        if banded:
            w = max(b.shape[1] for b in banded) - 1
            self.band = like.new_zeros(p, w + 1, d, d)
            for b in banded:
                self.band[:, : b.shape[1]] += b
        # the Woodbury correction needs A^-1 U: per block when A is block-diagonal
        self._separable = None if self.band is not None else _Separable.detect(self.u, self.s, d)

    def solve(
        self,
        lin: Linearization,
        damping: torch.Tensor,
        scale: torch.Tensor,
        free: torch.Tensor | None,
    ) -> LinearSolution:
        """See :meth:`LinearSolver.solve`."""
        if self._dense is not None:
            return self._dense.solve(lin, damping, scale, free)
        b, n, d = lin.x.shape[0], self.ev.n, self.d
        p = n // d
        hb = lin.block_diagonal(d, include_linear=False)  # (B, P, d, d)
        fr = None if free is None else free.reshape(b, p, d)
        sc = scale.reshape(b, p, d)
        if self.band is not None:
            return self._solve_banded(lin, hb, fr, sc, damping, free)
        a_id = self.identity

        def factor(
            lam: torch.Tensor, index: torch.Tensor | None
        ) -> tuple[torch.Tensor, torch.Tensor]:
            h, s, f = _rows(index, hb, sc, fr)
            diag = a_id + lam[:, None, None] * s
            if f is not None:
                keep = f[..., :, None] & f[..., None, :]
                h = torch.where(keep, h, torch.zeros((), dtype=h.dtype, device=h.device))
                diag = torch.where(f, diag, torch.ones_like(diag))
            chol, info = torch.linalg.cholesky_ex(h + torch.diag_embed(diag))
            ok = (info == 0).all(-1) & torch.isfinite(chol).flatten(1).all(-1)
            return chol, ok

        chol, used, ok = factor_with_retry(factor, damping)
        rhs = masked_rhs(lin, free).reshape(b, p, d, 1)
        z = torch.cholesky_solve(rhs, chol)[..., 0]  # A^-1 b, (B, P, d)
        if self._separable is not None:  # only ever found for r > 0
            z, ok_w = self._separable.correct(z, chol, fr)
            ok = ok & ok_w
        elif self.u.shape[1]:
            z, ok_w = self._woodbury(z, lambda rhs: torch.cholesky_solve(rhs, chol), fr)
            ok = ok & ok_w
        return self._finish(z, used, ok, free)

    def _woodbury(self, z: torch.Tensor, solve: Callable[[torch.Tensor], torch.Tensor],
                  fr: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
        """``z - A^-1 U (I + S U^T A^-1 U)^-1 S U^T z``; ``solve(rhs)`` gives ``A^-1 rhs``."""
        b, p, d = z.shape
        r = self.u.shape[1]
        u = self.u.reshape(1, p, d, r)
        if fr is not None:
            u = torch.where(fr[..., None], u, torch.zeros((), dtype=u.dtype, device=u.device))
        u = u.expand(b, p, d, r)
        y = solve(u)  # A^-1 U, (B, P, d, r)
        uty = torch.einsum("bpdr,bpds->brs", u, y)
        utz = torch.einsum("bpdr,bpd->br", u, z)
        eye = torch.eye(r, dtype=uty.dtype, device=uty.device)
        cap = eye + self.s @ uty
        t, info = solve_each(cap, (utz @ self.s.T)[..., None])
        return z - torch.einsum("bpdr,br->bpd", y, t[..., 0]), info == 0

    def _solve_banded(self, lin: Linearization, hb: torch.Tensor, fr: torch.Tensor | None,
                      sc: torch.Tensor, damping: torch.Tensor, free: torch.Tensor | None
                      ) -> LinearSolution:
        """The damped system when linear terms couple frames at most ``w`` apart (module doc)."""
        const = self.band
        assert const is not None
        b, p, d = sc.shape
        w = const.shape[1] - 1
        group = max(w, 1)  # blocks of w frames: block-tridiagonal
        q = -(-p // group)
        a_id = self.identity

        def factor(
            lam: torch.Tensor, index: torch.Tensor | None
        ) -> tuple[torch.Tensor, torch.Tensor]:
            h, s, f = _rows(index, hb, sc, fr)
            diag = a_id + lam[:, None, None] * s
            band = const.expand(h.shape[0], *const.shape)
            band = torch.cat([(band[:, :, 0] + h)[:, :, None], band[:, :, 1:]], 2)
            if f is not None:
                zero = torch.zeros((), dtype=h.dtype, device=h.device)
                cols = torch.stack([torch.roll(f, o, 1) for o in range(w + 1)], 2)
                band = torch.where(f[:, :, None, :, None] & cols[..., None, :], band, zero)
                diag = torch.where(f, diag, torch.ones_like(diag))
            band[:, :, 0] += torch.diag_embed(diag)
            chol, info = band_cholesky(regroup_band(band, group))
            ok = (info == 0) & torch.isfinite(chol).flatten(1).all(-1)
            return chol, ok

        chol, used, ok = factor_with_retry(factor, damping)

        def solve(rhs: torch.Tensor) -> torch.Tensor:
            c = rhs.shape[-1]
            if q * group > p:
                rhs = torch.cat([rhs, rhs.new_zeros(b, q * group - p, d, c)], 1)
            x = band_solve(chol, rhs.reshape(b, q, group, d, c).reshape(b, q, group * d, c))
            return x.reshape(b, q * group, d, c)[:, :p]

        z = solve(masked_rhs(lin, free).reshape(b, p, d, 1))[..., 0]
        if self.u.shape[1]:
            z, ok_w = self._woodbury(z, solve, fr)
            ok = ok & ok_w
        return self._finish(z, used, ok, free)

    @staticmethod
    def _finish(z: torch.Tensor, used: torch.Tensor, ok: torch.Tensor,
                free: torch.Tensor | None) -> LinearSolution:
        step = z.reshape(z.shape[0], -1)
        ok = ok & torch.isfinite(step).all(-1)
        step = torch.where(ok[:, None], step, torch.zeros_like(step))
        if free is not None:
            step = torch.where(free, step, torch.zeros_like(step))
        return LinearSolution(step, used, ok)


def _rows(index: torch.Tensor | None, h: torch.Tensor, s: torch.Tensor, f: torch.Tensor | None
          ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
    """The problems ``index`` (all when ``None``) of the blocks, scales and free mask."""
    if index is None:
        return h, s, f
    return h[index], s[index], None if f is None else f[index]


def solve_each(a: torch.Tensor, b: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``torch.linalg.solve_ex(a, b)`` for ``a (B, r, r)``, one problem at a time.

    Batched LU in torch 2.13's CPU build (MKL ``getrf`` in a parallel loop, 2
    threads) can return a batch element without its pivots, and the solve then
    fails with "Pivots given to lu_solve must all be greater or equal to 1"
    (seen for ``B = 2``, ``r = 264``). These ``r x r`` systems are few and
    small, so they are solved one by one.

    Returns:
        ``(x (B, r, c), info (B,))`` as ``solve_ex``.
    """
    if a.shape[0] <= 1:
        return torch.linalg.solve_ex(a, b)
    parts = [torch.linalg.solve_ex(a[i], b[i]) for i in range(a.shape[0])]
    return torch.stack([x for x, _ in parts]), torch.stack([i for _, i in parts])


class _Separable:
    """``U = D ⊗ I_d`` up to a column order, and the Woodbury correction that uses it.

    Args:
        coef: ``D``, ``(P, k)``.
        s: ``S`` with rows and columns in the order ``(unknown j, column a)``, ``(r, r)``.
    """

    def __init__(self, coef: torch.Tensor, s: torch.Tensor) -> None:
        self.coef = coef
        p, k = coef.shape
        self.pairs = (coef[:, :, None] * coef[:, None, :]).reshape(p, k * k)  # D_p D_p^T
        self.s = s

    @classmethod
    def detect(cls, u: torch.Tensor, s: torch.Tensor, d: int) -> _Separable | None:
        """The structure of ``u (N, r)`` with ``N = P d``, or ``None`` when it has another."""
        n, r = u.shape
        if r == 0 or n % d:
            return None
        u3 = u.reshape(n // d, d, r)
        touched = (u3 != 0).any(0)  # (d, r): the unknowns each column touches
        if not bool((touched.sum(0) == 1).all()):
            return None
        unknown = touched.to(torch.int64).argmax(0)  # (r,)
        counts = torch.bincount(unknown, minlength=d)
        k = int(counts[0])
        if k == 0 or not bool((counts == k).all()):
            return None
        order = torch.argsort(unknown, stable=True).reshape(d, k)  # order[j, a]: a column
        rows = torch.arange(d)[:, None]
        coef = u3[:, rows, order]  # (P, d, k): unknown j's coefficient columns
        # Pair every unknown's columns with unknown 0's, whatever the column order.
        same = (coef[..., :, None] == coef[:, :1, None, :]).all(0)  # (d, k, k)
        if not bool((same.sum(-1) == 1).all() & (same.sum(-2) == 1).all()):
            return None
        match = same.to(torch.int64).argmax(-1)  # unknown j's column a is unknown 0's match[j, a]
        order = torch.empty_like(order).scatter_(1, match, order)
        coef = u3[:, rows, order]
        flat = order.reshape(-1)
        return cls(coef[:, 0].contiguous(), s[flat][:, flat])

    def correct(self, z: torch.Tensor, chol: torch.Tensor, free: torch.Tensor | None
                ) -> tuple[torch.Tensor, torch.Tensor]:
        """``z - A^-1 U (I + S U^T A^-1 U)^-1 S U^T z`` (module doc), and which solves held.

        Args:
            z: ``A^-1 b``, ``(B, P, d)``.
            chol: Cholesky factors of the blocks of ``A``, ``(B, P, d, d)``.
            free: Free unknowns ``(B, P, d)`` (the masked ``U``), or ``None``.

        Returns:
            The corrected ``(B, P, d)`` and a ``(B,)`` bool, False where the
            ``r x r`` system was singular.
        """
        b, p, d = z.shape
        k = self.coef.shape[1]
        eye = torch.eye(d, dtype=z.dtype, device=z.device).expand(b, p, d, d)
        ainv = torch.cholesky_solve(eye, chol)  # (B, P, d, d)
        q, zf = ainv, z
        if free is not None:
            zero = torch.zeros((), dtype=z.dtype, device=z.device)
            q = torch.where(free[..., :, None] & free[..., None, :], ainv, zero)
            zf = torch.where(free, z, zero)
        # U^T A^-1 U in (j, a) order: sum_p D_p[a] D_p[a'] A_p^-1[j, j'].
        g = (self.pairs.T @ q.reshape(b, p, d * d)).reshape(b, k, k, d, d)
        uty = g.permute(0, 3, 1, 4, 2).reshape(b, d * k, d * k)
        utz = (self.coef.T @ zf).transpose(1, 2).reshape(b, d * k)  # U^T z
        cap = torch.eye(d * k, dtype=z.dtype, device=z.device) + self.s @ uty
        t, info = solve_each(cap, (utz @ self.s.T)[..., None])
        ut = self.coef @ t[..., 0].reshape(b, d, k).transpose(1, 2)  # U t, (B, P, d)
        if free is not None:
            ut = torch.where(free, ut, torch.zeros((), dtype=ut.dtype, device=ut.device))
        return z - (ainv @ ut[..., None])[..., 0], info == 0
