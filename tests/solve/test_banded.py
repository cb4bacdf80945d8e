"""Block-banded Cholesky (torchcap.solve.linear.banded) and the block solver's banded path."""

from __future__ import annotations

import pytest
import torch

from torchcap.errors import ShapeError
from torchcap.pose.accel import accel_penalty, second_difference
from torchcap.pose.dct import dct_penalty
from torchcap.solve import LMConfig, Problem, ResidualBlock, SparseLinearResidual
from torchcap.solve.linear import BlockSolver, make_linear_solver
from torchcap.solve.linear.banded import (
    band_cholesky,
    band_solve,
    band_to_dense,
    dense_to_band,
    regroup_band,
)
from torchcap.solve.linearization import Evaluator

F64 = torch.float64


def _banded_spd(b: int, p: int, w: int, d: int, seed: int = 0) -> torch.Tensor:
    """A dense ``(B, P d, P d)`` SPD matrix ``L L^T`` with ``L`` lower block-banded (width w)."""
    gen = torch.Generator().manual_seed(seed)
    lo = torch.zeros(b, p * d, p * d, dtype=F64)
    for i in range(p):
        for j in range(max(0, i - w), i + 1):
            blk = 0.3 * torch.randn(b, d, d, generator=gen, dtype=F64)
            if i == j:
                blk = torch.tril(blk) + 2.0 * torch.eye(d, dtype=F64)
            lo[:, i * d:(i + 1) * d, j * d:(j + 1) * d] = blk
    return lo @ lo.mT


@pytest.mark.parametrize(("p", "w", "d"), [(1, 0, 3), (6, 1, 2), (7, 2, 3), (9, 3, 1)])
def test_band_cholesky_and_solve_equal_dense(p: int, w: int, d: int) -> None:
    a = _banded_spd(2, p, w, d)
    band = dense_to_band(a, d, w)
    torch.testing.assert_close(band_to_dense(band), a)
    chol, info = band_cholesky(band)
    assert info.tolist() == [0, 0]
    torch.testing.assert_close(band_to_dense(chol).tril(), torch.linalg.cholesky(a))
    rhs = torch.randn(2, p, d, 3, generator=torch.Generator().manual_seed(1), dtype=F64)
    x = band_solve(chol, rhs)
    torch.testing.assert_close(x.reshape(2, p * d, 3), torch.linalg.solve(a, rhs.reshape(2, -1, 3)))


@pytest.mark.parametrize(("p", "w", "group"),
                         [(7, 2, 2), (8, 2, 2), (7, 2, 3), (5, 1, 2), (6, 3, 2)])
def test_regrouped_band_is_the_same_matrix(p: int, w: int, group: int) -> None:
    d = 2
    a = _banded_spd(1, p, w, d, seed=2)
    big = regroup_band(dense_to_band(a, d, w), group)
    q = -(-p // group)
    assert big.shape == (1, q, -(-w // group) + 1, group * d, group * d)
    dense = band_to_dense(big)
    torch.testing.assert_close(dense[:, : p * d, : p * d], a)
    pad = dense[:, p * d:, p * d:]  # the frames that fill the last group: identity, uncoupled
    torch.testing.assert_close(pad, torch.eye(pad.shape[1], dtype=F64)[None])
    assert bool((dense[:, p * d:, : p * d] == 0).all())


def test_band_cholesky_reports_a_matrix_that_is_not_positive_definite() -> None:
    a = _banded_spd(2, 5, 1, 2)
    a[1] = a[1] - 50.0 * torch.eye(10, dtype=F64)
    _, info = band_cholesky(dense_to_band(a, 2, 1))
    assert int(info[0]) == 0 and int(info[1]) > 0


def test_banded_bad_shapes_are_named() -> None:
    with pytest.raises(ShapeError, match="band must have shape"):
        band_cholesky(torch.zeros(2, 3, 3))
    with pytest.raises(ShapeError, match="band must have shape"):
        band_cholesky(torch.zeros(1, 3, 2, 2, 3))
    chol, _ = band_cholesky(dense_to_band(_banded_spd(1, 3, 1, 2), 2, 1))
    with pytest.raises(ShapeError, match="rhs must have shape"):
        band_solve(chol, torch.zeros(1, 3, 2))
    with pytest.raises(ShapeError, match="group must be"):
        regroup_band(chol, 0)
    with pytest.raises(ShapeError, match="a must be"):
        dense_to_band(torch.zeros(1, 5, 5), 2, 1)


@pytest.mark.parametrize("d", [1, 3, 33])
def test_gram_band_of_second_differences_equals_the_dense_gram(d: int) -> None:
    (term,) = accel_penalty(6, 30.0, d)
    like = torch.empty(0, dtype=F64)
    assert term.band_width(d) == 2
    assert term.band_width(2 * d) == 1  # frames in pairs
    band = term.gram_band(like, d)
    assert band.shape == (6, 3, d, d)
    torch.testing.assert_close(band_to_dense(band[None])[0], term.gram(like))


def test_band_width_of_a_general_sparse_term() -> None:
    a = torch.zeros(3, 12, dtype=F64)
    a[0, 0], a[0, 11] = 1.0, -1.0  # first and last block of 3: width 3
    a[2, 4] = 2.0  # row 1 is empty
    term = SparseLinearResidual(a)
    assert term.band_width(3) == 3 and term.band_width(12) == 0
    like = torch.empty(0, dtype=F64)
    torch.testing.assert_close(band_to_dense(term.gram_band(like, 3)[None])[0], term.gram(like))
    assert SparseLinearResidual(torch.zeros(2, 6, dtype=F64)).band_width(3) == 0


def _window_problem(p: int, d: int, linear: list) -> tuple[Problem, torch.Tensor]:
    gen = torch.Generator().manual_seed(4)
    m = torch.randn(p, 5, d, generator=gen, dtype=F64)
    rows = torch.arange(p * d).reshape(p, d)
    block = ResidualBlock(
        lambda xg: torch.einsum("prd,bpd->bpr", m, xg) + 0.1 * xg.square().sum(-1, keepdim=True),
        rows, name="data")
    x = torch.randn(3, p * d, generator=gen, dtype=F64)
    return Problem(p * d, blocks=[block], linear=linear, block_size=d), x


def _step(problem: Problem, x: torch.Tensor, solver: str, free: torch.Tensor | None):
    cfg = LMConfig(linear_solver=solver)
    ev = Evaluator(problem, x, cfg)
    ev.resolve_modes(x, ())
    lin = ev.linearize(x, ())
    scale = lin.diagonal().clamp(min=1e-9)
    lam = torch.tensor([1e-3, 0.0, 1.0], dtype=F64)
    return make_linear_solver(solver, ev, cfg), make_linear_solver(solver, ev, cfg).solve(
        lin, lam, scale, free)


@pytest.mark.parametrize("masked", [False, True])
@pytest.mark.parametrize("with_dct", [False, True])
@pytest.mark.parametrize("p", [9, 10])
def test_block_solver_banded_step_equals_dense(masked: bool, with_dct: bool, p: int) -> None:
    d = 4
    linear = [*accel_penalty(p, 30.0, d), *(dct_penalty(p, 3, 5.0, d) if with_dct else [])]
    problem, x = _window_problem(p, d, linear)
    free = None
    if masked:
        free = torch.ones_like(x, dtype=torch.bool)
        free[:, ::5] = False
        free[1, : 2 * d] = False  # two whole frames held
    solver, block = _step(problem, x, "block", free)
    assert isinstance(solver, BlockSolver) and solver.band is not None
    assert solver._dense is None and solver._separable is None
    _, dense = _step(problem, x, "cholesky", free)
    assert bool(block.ok.all())
    torch.testing.assert_close(block.step, dense.step, atol=1e-10, rtol=1e-9)
    if masked:
        assert bool((block.step[~free] == 0).all())


def test_block_solver_uses_dense_for_a_band_wider_than_half_the_frames() -> None:
    p, d = 4, 2
    wide = torch.zeros(1, p * d, dtype=F64)
    wide[0, 0], wide[0, -1] = 1.0, -1.0  # first and last frame: width 3 > 4 / 2
    problem, x = _window_problem(p, d, [SparseLinearResidual(wide, sqrt_weight=2.0)])
    solver, block = _step(problem, x, "block", None)
    assert solver._dense is not None
    _, dense = _step(problem, x, "cholesky", None)
    torch.testing.assert_close(block.step, dense.step)


def test_second_difference_band_of_a_window() -> None:
    # the operator the refinement uses: rows span 3 frames of 33 variables
    assert SparseLinearResidual(second_difference(50, 33)).band_width(33) == 2
