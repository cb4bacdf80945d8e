"""Problem.select and batch compaction with per-problem tensors inside a Problem."""

from __future__ import annotations

import math
from dataclasses import dataclass

import pytest
import torch

import torchcap.solve.lm as lm
from torchcap.errors import ShapeError
from torchcap.solve import (
    LinearResidual,
    LMConfig,
    LMResult,
    Problem,
    ResidualBlock,
    Status,
    SubspaceResidual,
    levenberg_marquardt,
)
from torchcap.solve.linearization import Evaluator
from torchcap.solve.problem import batch_index

F64 = torch.float64
# Compacted and uncompacted solves run the same per-problem arithmetic.
SAME_ATOL = 1e-10
B = 16
HARD = [3, 11]  # Rosenbrock problems: many iterations; the others converge in 1-2
BOUNDED = [0, 5, 9, 14]  # easy problems whose x[0] is held at an upper bound of 0.8


def rosenbrock_rows(xg: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
    """Row ``(x_a, x_b) -> (c (x_b - x_a^2), 1 - x_a)``; linear where ``c = 0``."""
    return torch.stack([c[:, None] * (xg[..., 1] - xg[..., 0] ** 2), 1.0 - xg[..., 0]], -1)


@dataclass
class Batch:
    weight: torch.Tensor  # (B, R, m) = (B, 2, 2)
    target: torch.Tensor  # (B, 2), of the LinearResidual
    subspace_target: torch.Tensor  # (B, 4), of the SubspaceResidual
    c: torch.Tensor  # (B,), args
    x0: torch.Tensor  # (B, 4)

    def problem(self, rows: slice = slice(None)) -> Problem:
        basis = torch.tensor([[1.0], [0.0], [1.0], [0.0]], dtype=F64) / math.sqrt(2.0)
        block = ResidualBlock(rosenbrock_rows, [[0, 1], [2, 3]], sqrt_weight=self.weight[rows])
        odd = torch.eye(4, dtype=F64)[1::2]
        linear = [
            LinearResidual(odd, target=self.target[rows], sqrt_weight=0.1),
            SubspaceResidual(basis, target=self.subspace_target[rows], sqrt_weight=0.05),
        ]
        return Problem(4, blocks=[block], linear=linear, block_size=2)


def make_batch(seed: int = 0) -> Batch:
    gen = torch.Generator().manual_seed(seed)
    c = torch.zeros(B, dtype=F64)
    c[HARD] = 10.0
    weight = 0.5 + torch.rand(B, 2, 2, generator=gen, dtype=F64)
    target = torch.randn(B, 2, generator=gen, dtype=F64)
    subspace_target = torch.randn(B, 4, generator=gen, dtype=F64)
    x0 = 0.3 * torch.randn(B, 4, generator=gen, dtype=F64)
    x0[HARD] = torch.tensor([-1.2, 1.0, -1.2, 1.0], dtype=F64)
    return Batch(weight, target, subspace_target, c, x0)


def _solve(batch: Batch, solver: str, upper: torch.Tensor | None = None) -> LMResult:
    cfg = LMConfig(linear_solver=solver, initial_damping=1e-9)
    return levenberg_marquardt(batch.problem(), batch.x0, upper=upper, args=(batch.c,), config=cfg)


def _assert_same(a: LMResult, b: LMResult) -> None:
    torch.testing.assert_close(a.x, b.x, atol=SAME_ATOL, rtol=0)
    torch.testing.assert_close(a.cost, b.cost, atol=SAME_ATOL, rtol=0)
    torch.testing.assert_close(a.iterations, b.iterations, atol=0, rtol=0)
    torch.testing.assert_close(a.cost_history, b.cost_history, atol=SAME_ATOL, rtol=0)
    assert a.status == b.status and a.reason == b.reason


def _count_selects(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """Record the batch size of every Evaluator.select call of the solver."""
    calls: list[int] = []
    select = Evaluator.select

    def spy(self: Evaluator, rows: torch.Tensor, batch_size: int | None = None) -> Evaluator:
        calls.append(int(rows.numel()))
        return select(self, rows, batch_size)

    monkeypatch.setattr(Evaluator, "select", spy)
    return calls


@pytest.mark.parametrize("solver", ["cholesky", "block", "pcg"])
@pytest.mark.parametrize("bounded", [False, True])
def test_compacted_solve_equals_uncompacted(monkeypatch, solver, bounded):
    batch = make_batch()
    upper = None
    if bounded:  # per-problem bounds (B, N), active on some easy problems
        upper = torch.full((B, 4), math.inf, dtype=F64)
        upper[BOUNDED, 0] = 0.8
    calls = _count_selects(monkeypatch)
    compacted = _solve(batch, solver, upper)
    assert calls, "the batch was never compacted"
    assert calls[-1] <= len(HARD)  # the last compaction leaves the hard problems only
    monkeypatch.setattr(lm, "COMPACT_FRACTION", 0.0)  # never compact
    calls.clear()
    full = _solve(batch, solver, upper)
    assert not calls
    assert all(s is Status.CONVERGED for s in full.status), full.reason
    easy = torch.ones(B, dtype=torch.bool)
    easy[HARD] = False
    if solver != "pcg":  # pcg's inexact steps take one or two more
        assert int(full.iterations[easy].max()) <= 2
    assert int(full.iterations[HARD].min()) >= 10
    _assert_same(compacted, full)
    if bounded:
        assert bool((compacted.x <= upper).all())
        assert bool((compacted.x[BOUNDED, 0] == 0.8).all())


def test_compacted_solve_equals_each_problem_alone():
    batch = make_batch(seed=1)
    together = _solve(batch, "cholesky")
    for i in range(B):
        alone_batch = Batch(
            batch.weight[i : i + 1],
            batch.target[i : i + 1],
            batch.subspace_target[i : i + 1],
            batch.c[i : i + 1],
            batch.x0[i : i + 1],
        )
        alone = _solve(alone_batch, "cholesky")  # B = 1: never compacted
        torch.testing.assert_close(together.x[i], alone.x[0], atol=SAME_ATOL, rtol=0)
        torch.testing.assert_close(together.cost[i], alone.cost[0], atol=SAME_ATOL, rtol=0)
        assert int(together.iterations[i]) == int(alone.iterations[0])
        assert together.status[i] is alone.status[0]


def test_the_batch_problem_breaks_compaction_without_select(monkeypatch):
    # The old compaction sliced `args` but not the Problem's tensors: with the
    # evaluator left as it was, the (B, R, m) weight meets a compacted batch.
    monkeypatch.setattr(Evaluator, "select", lambda self, rows, batch_size=None: self)
    with pytest.raises(RuntimeError, match="must match the size"):
        _solve(make_batch(), "cholesky")


# -- Problem.select --------------------------------------------------------------------


def pairwise(xg: torch.Tensor, *_: torch.Tensor) -> torch.Tensor:
    return torch.stack([xg[..., 0] - xg[..., 1], xg[..., 0] * xg[..., 1]], -1)


@dataclass
class Parts:
    problem: Problem
    weight: torch.Tensor  # (B, R, m) per problem
    shared_weight: torch.Tensor  # (R, m) with R == B: shared all the same
    target: torch.Tensor  # (B, m) per problem
    shared_target: torch.Tensor  # (m,) with m == B: shared
    subspace_target: torch.Tensor  # (B, N) per problem


def make_parts(b: int = 4) -> Parts:
    gen = torch.Generator().manual_seed(5)
    n = 8
    # Four rows so that R == B: the (R, m) weight must not be taken for per-problem data.
    indices = torch.tensor([[0, 1], [2, 3], [4, 5], [6, 7]])
    weight = torch.rand(b, 4, 2, generator=gen, dtype=F64) + 0.5
    shared_weight = torch.rand(4, 2, generator=gen, dtype=F64) + 0.5
    target = torch.randn(b, 3, generator=gen, dtype=F64)
    shared_target = torch.randn(b, generator=gen, dtype=F64)  # (m,) with m == B
    subspace_target = torch.randn(b, n, generator=gen, dtype=F64)
    basis, _ = torch.linalg.qr(torch.randn(n, 2, generator=gen, dtype=F64))
    problem = Problem(
        n,
        blocks=[
            ResidualBlock(pairwise, indices, sqrt_weight=weight, name="per_problem"),
            ResidualBlock(pairwise, indices, sqrt_weight=shared_weight, name="shared"),
            ResidualBlock(pairwise, indices, sqrt_weight=weight[:1], name="broadcast"),
            ResidualBlock(pairwise, indices[:2], sqrt_weight=2.0, name="number"),
        ],
        linear=[
            LinearResidual(torch.randn(3, n, generator=gen, dtype=F64), target=target),
            LinearResidual(torch.randn(b, n, generator=gen, dtype=F64), target=shared_target),
            SubspaceResidual(basis, target=subspace_target),
            SubspaceResidual(basis),
        ],
        block_size=2,
    )
    return Parts(problem, weight, shared_weight, target, shared_target, subspace_target)


def test_per_problem_lists_exactly_the_batch_first_tensors():
    parts = make_parts()
    found = parts.problem.per_problem()
    assert sorted(found) == ["blocks[0].sqrt_weight", "linear[0].target", "linear[2].target"]
    assert found["blocks[0].sqrt_weight"] is parts.weight
    assert found["linear[0].target"] is parts.target
    assert found["linear[2].target"] is parts.subspace_target


@pytest.mark.parametrize(
    "rows",
    [
        torch.tensor([False, True, False, True]),
        torch.tensor([1, 3]),
        torch.tensor([1, 3], dtype=torch.int32),
    ],
    ids=["mask", "index", "index32"],
)
def test_select_slices_every_per_problem_tensor(rows):
    parts = make_parts()
    old = parts.problem
    new = old.select(rows)
    assert isinstance(new, Problem) and new is not old
    assert new.num_variables == old.num_variables and new.block_size == old.block_size
    keep = [1, 3]
    per, shared, broadcast, number = new.blocks
    torch.testing.assert_close(per.sqrt_weight, parts.weight[keep], atol=0, rtol=0)
    assert per.indices is old.blocks[0].indices and per.fn is old.blocks[0].fn
    assert per.kernel is old.blocks[0].kernel and per.name == "per_problem"
    # Blocks and terms without per-problem data are shared, not copied.
    assert shared is old.blocks[1] and shared.sqrt_weight is parts.shared_weight
    assert broadcast is old.blocks[2] and number is old.blocks[3]
    lin, lin_shared, sub, sub_none = new.linear
    torch.testing.assert_close(lin.target, parts.target[keep], atol=0, rtol=0)
    assert lin.matrix is old.linear[0].matrix and lin.sqrt_weight == old.linear[0].sqrt_weight
    assert lin_shared is old.linear[1] and lin_shared.target is parts.shared_target
    torch.testing.assert_close(sub.target, parts.subspace_target[keep], atol=0, rtol=0)
    assert sub.basis is old.linear[2].basis and sub_none is old.linear[3]
    # The original problem is left alone.
    assert old.blocks[0].sqrt_weight is parts.weight and old.linear[0].target is parts.target


def test_selected_problem_evaluates_the_selected_rows():
    parts = make_parts()
    gen = torch.Generator().manual_seed(6)
    x = torch.randn(4, 8, generator=gen, dtype=F64)
    rows = torch.tensor([2, 0, 2])  # any order, duplicates allowed
    new = parts.problem.select(rows)
    torch.testing.assert_close(new.cost(x[rows]), parts.problem.cost(x)[rows], atol=0, rtol=0)
    torch.testing.assert_close(
        new.residual(x[rows]), parts.problem.residual(x)[rows], atol=0, rtol=0
    )
    ev = Evaluator(parts.problem, x, LMConfig())
    ev.resolve_modes(x)
    sub = ev.select(rows, batch_size=4)
    assert [pb.mode for pb in sub.blocks] == [pb.mode for pb in ev.blocks]
    torch.testing.assert_close(sub.cost(x[rows]), ev.cost(x)[rows], atol=0, rtol=0)
    lin, full = sub.linearize(x[rows]), ev.linearize(x)
    torch.testing.assert_close(lin.gradient, full.gradient[rows], atol=1e-14, rtol=0)
    torch.testing.assert_close(lin.dense(), full.dense()[rows], atol=1e-14, rtol=0)


def test_block_and_term_select():
    parts = make_parts()
    block, term, sub = parts.problem.blocks[0], parts.problem.linear[0], parts.problem.linear[2]
    mask = torch.tensor([True, False, False, True])
    torch.testing.assert_close(block.select(mask).sqrt_weight, parts.weight[[0, 3]])
    torch.testing.assert_close(term.select(mask).target, parts.target[[0, 3]])
    torch.testing.assert_close(sub.select(mask).target, parts.subspace_target[[0, 3]])
    shared = parts.problem.blocks[1]
    assert shared.select(torch.tensor([0])) is shared
    assert block.select(torch.tensor([], dtype=torch.long)).sqrt_weight.shape == (0, 4, 2)


def test_select_without_per_problem_tensors():
    problem = Problem(2, blocks=[ResidualBlock(pairwise, [[0, 1]])])
    new = problem.select(torch.tensor([True, False, True]))  # B unknown: any length
    assert new is not problem and new.blocks[0] is problem.blocks[0]
    with pytest.raises(ShapeError, match=r"rows mask must have length B=2, got length 3"):
        problem.select(torch.tensor([True, False, True]), batch_size=2)
    with pytest.raises(ShapeError, match=r"rows must lie in \[0, B\), got values in \[-1, 0\]"):
        problem.select(torch.tensor([0, -1]))


@pytest.mark.parametrize(
    ("rows", "message"),
    [
        (torch.tensor([True, False, True]), r"rows mask must have length B=4, got length 3"),
        (torch.tensor([0, 4]), r"rows must lie in \[0, 4\), got values in \[0, 4\]"),
        (torch.tensor([-1, 2]), r"rows must lie in \[0, 4\), got values in \[-1, 2\]"),
        (torch.tensor([0.0, 1.0]), r"int32/int64 index tensor, got dtype torch.float32"),
        (torch.tensor([0, 1], dtype=torch.uint8), r"index tensor, got dtype torch.uint8"),
        (torch.tensor([[0, 1]]), r"rows must be 1-D, got shape \(1, 2\)"),
        ([0, 1], r"rows must be a 1-D bool mask or integer index tensor, got list"),
    ],
    ids=["mask_length", "past_end", "negative", "float", "uint8", "2d", "list"],
)
def test_select_rejects_bad_rows(rows, message):
    problem = make_parts().problem
    for target in (problem, problem.blocks[0], problem.linear[0], problem.linear[2]):
        with pytest.raises(ShapeError, match=message) as info:
            target.select(rows)
        assert "\n" not in str(info.value)


def test_select_rejects_inconsistent_batch_sizes():
    parts = make_parts()
    with pytest.raises(ShapeError, match=r"has batch size 4, but batch_size gives B=5") as info:
        parts.problem.select(torch.tensor([0]), batch_size=5)
    assert "\n" not in str(info.value)
    bad = Problem(
        8,
        blocks=[ResidualBlock(pairwise, [[0, 1]], sqrt_weight=parts.weight[:3, :1])],
        linear=[LinearResidual(torch.eye(8, dtype=F64)[:3], target=parts.target)],
    )
    with pytest.raises(
        ShapeError,
        match=r"linear\[0\].target has batch size 4, but blocks\[0\].sqrt_weight gives B=3",
    ):
        bad.select(torch.tensor([0]))
    with pytest.raises(ShapeError, match="batch_size must be a non-negative integer"):
        parts.problem.select(torch.tensor([0]), batch_size=-1)


def test_batch_index():
    assert batch_index(torch.tensor([2, 2, 0]), 3).tolist() == [2, 2, 0]
    assert batch_index(torch.tensor([False, True]), None).tolist() == [1]
    out = batch_index(torch.tensor([1], dtype=torch.int32), 2)
    assert out.dtype == torch.int64
