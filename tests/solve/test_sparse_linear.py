"""SparseLinearResidual: a sparse constant Jacobian, equal to the dense LinearResidual."""

from __future__ import annotations

import pytest
import torch

from torchcap.errors import ShapeError
from torchcap.solve import (
    LinearResidual,
    Problem,
    ResidualBlock,
    SparseLinearResidual,
    levenberg_marquardt,
)

F64 = torch.float64


def _matrix(m: int = 7, n: int = 12, seed: int = 0) -> torch.Tensor:
    gen = torch.Generator().manual_seed(seed)
    a = torch.randn(m, n, generator=gen, dtype=F64)
    return a * (torch.rand(m, n, generator=gen, dtype=F64) < 0.3)


@pytest.mark.parametrize("layout", ["coo", "csr", "dense"])
def test_products_and_grams_equal_the_dense_term(layout: str) -> None:
    a = _matrix()
    given = {"coo": a.to_sparse(), "csr": a.to_sparse_csr(), "dense": a}[layout]
    target = torch.randn(3, 7, dtype=F64)
    sparse = SparseLinearResidual(given, target=target, sqrt_weight=0.7)
    dense = LinearResidual(a, target=target, sqrt_weight=0.7)
    x, u = torch.randn(3, 12, dtype=F64), torch.randn(3, 7, dtype=F64)
    like = torch.empty(0, dtype=F64)
    torch.testing.assert_close(sparse.residual(x), dense.residual(x))
    torch.testing.assert_close(sparse.matvec(x), dense.matvec(x))
    torch.testing.assert_close(sparse.rmatvec(u), dense.rmatvec(u))
    torch.testing.assert_close(sparse.gram(like), dense.gram(like))
    for d in (1, 3, 4):
        torch.testing.assert_close(sparse.gram_blocks(like, d), dense.gram_blocks(like, d))
    assert sparse.gram_structure(like) is None
    torch.testing.assert_close(sparse.columns(), (a.abs().sum(0) > 0).nonzero().flatten())
    # Per-problem targets are sliced with the problem.
    part = sparse.select(torch.tensor([2, 0]))
    torch.testing.assert_close(part.target, target[[2, 0]])


@pytest.mark.parametrize("solver", ["cholesky", "block", "pcg"])
def test_lm_with_a_sparse_term_equals_the_dense_term(solver: str) -> None:
    """A chain of 30 points pulled to noisy targets, smoothed by second differences."""
    n = 30
    gen = torch.Generator().manual_seed(1)
    target = torch.randn(2, n, 1, generator=gen, dtype=F64)
    block = ResidualBlock(lambda xg, t: torch.sinh(xg) - t, torch.arange(n)[:, None])
    rows = torch.arange(n - 2)
    idx = torch.stack([torch.stack([rows, rows]), torch.stack([rows, rows + 1]),
                       torch.stack([rows, rows + 2])], 0).permute(1, 0, 2).reshape(2, -1)
    vals = torch.tensor([1.0, -2.0, 1.0], dtype=F64).repeat(n - 2)
    diff = torch.sparse_coo_tensor(idx, vals, (n - 2, n), check_invariants=True).coalesce()
    cfg = {"linear_solver": solver, "ftol": 1e-14, "xtol": 1e-14, "pcg_tol": 1e-12,
           "max_iterations": 50}
    out = []
    for term in (SparseLinearResidual(diff, sqrt_weight=3.0),
                 LinearResidual(diff.to_dense(), sqrt_weight=3.0)):
        problem = Problem(n, blocks=[block], linear=[term], block_size=1)
        out.append(levenberg_marquardt(problem, torch.zeros(2, n, dtype=F64), args=(target,),
                                       config=cfg))
    assert all(s.value == "converged" for s in out[0].status)
    torch.testing.assert_close(out[0].x, out[1].x, atol=1e-9, rtol=0)
    # The smoothing acted: the result is smoother than the targets.
    d2 = (diff.to_dense() @ out[0].x.T).abs().mean()
    assert float(d2) < float((diff.to_dense() @ torch.asinh(target[..., 0]).T).abs().mean())


def test_bad_sparse_terms() -> None:
    with pytest.raises(ShapeError):
        SparseLinearResidual(torch.zeros(3))
    bad = torch.sparse_coo_tensor(torch.tensor([[0], [1]]), torch.tensor([float("nan")]), (2, 3),
                                  check_invariants=True)
    with pytest.raises(ShapeError):
        SparseLinearResidual(bad)
    with pytest.raises(ShapeError):
        Problem(4, linear=[SparseLinearResidual(_matrix(3, 5))])
