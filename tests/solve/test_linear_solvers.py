"""The linear solvers agree: dense Cholesky, block (Woodbury) and matrix-free PCG."""

from __future__ import annotations

import pytest
import torch

from torchcap.errors import ConfigError
from torchcap.solve import (
    LinearResidual,
    LMConfig,
    Problem,
    ResidualBlock,
    Status,
    check_jacobians,
    levenberg_marquardt,
)
from torchcap.solve.linear import make_linear_solver
from torchcap.solve.linearization import Evaluator

TIGHT = LMConfig(max_iterations=100, ftol=1e-12, xtol=1e-12, gtol=1e-12, pcg_tol=1e-10)


def _solve(case, solver, **options):
    cfg = LMConfig.from_dict({"linear_solver": solver, **options}, base=TIGHT)
    return levenberg_marquardt(case.problem, case.x0, args=(case.targets,), config=cfg)


@pytest.mark.parametrize("preconditioner", ["block_jacobi", "jacobi", "none"])
def test_arap_pcg_matches_cholesky(arap_case, preconditioner):
    case = arap_case()
    assert check_jacobians(case.problem, case.x0 + 0.05, args=(case.targets,)).passed
    ref = _solve(case, "cholesky")
    out = _solve(case, "pcg", preconditioner=preconditioner, pcg_max_iterations=500)
    for result in (ref, out):
        assert result.status[0] is Status.CONVERGED, result.reason[0]
    assert float(out.cost[0]) == pytest.approx(float(ref.cost[0]), rel=1e-8)
    torch.testing.assert_close(out.x, ref.x, atol=1e-6, rtol=0)


def test_arap_pcg_autograd_products_match(arap_case):
    case = arap_case()
    x = case.x0 + 0.05
    args = (case.targets,)
    ref = _one_step(case.problem, x, args, "cholesky")
    out = _one_step(case.problem, x, args, "pcg", pcg_products="autograd")
    assert bool(out.ok.all())
    torch.testing.assert_close(out.step, ref.step, atol=1e-8, rtol=0)


def test_arap_float32(arap_case):
    case = arap_case(dtype=torch.float32)
    cfg = LMConfig(linear_solver="pcg", max_iterations=30)
    out = levenberg_marquardt(case.problem, case.x0, args=(case.targets,), config=cfg)
    ref = _solve(arap_case(), "cholesky")
    assert out.status[0] is Status.CONVERGED, out.reason[0]
    assert float(out.cost[0]) == pytest.approx(float(ref.cost[0]), rel=1e-4)


@pytest.mark.parametrize("solver", ["block", "pcg"])
def test_window_structured_matches_dense(window_case, solver, device):
    case = window_case()
    assert check_jacobians(case.problem, case.x0, args=(case.targets,)).passed
    cfg = LMConfig.from_dict({"linear_solver": solver}, base=TIGHT)
    lower, upper = case.lower.to(device), case.upper.to(device)
    kwargs = dict(lower=lower, upper=upper, args=(case.targets.to(device),))
    x0 = case.x0.to(device)
    ref = levenberg_marquardt(case.problem, x0, config=TIGHT, **kwargs)
    out = levenberg_marquardt(case.problem, x0, config=cfg, **kwargs)
    for result in (ref, out):
        assert result.status[0] is Status.CONVERGED, result.reason[0]
        assert result.x.device.type == device.type
        assert bool((result.x >= lower).all() & (result.x <= upper).all())
    assert float(out.cost[0]) == pytest.approx(float(ref.cost[0]), rel=1e-8)
    torch.testing.assert_close(out.x, ref.x, atol=1e-6, rtol=0)


def _one_step(problem, x, args, solver, free=None, damping=1e-3, **options):
    cfg = LMConfig(linear_solver=solver, pcg_tol=1e-12, pcg_max_iterations=2000, **options)
    ev = Evaluator(problem, x, cfg)
    ev.resolve_modes(x, args)
    lin = ev.linearize(x, args)
    scale = lin.diagonal().clamp(min=1e-9)
    lam = torch.full((x.shape[0],), damping, dtype=x.dtype)
    return make_linear_solver(solver, ev, cfg).solve(lin, lam, scale, free)


@pytest.mark.parametrize("masked", [False, True])
def test_block_woodbury_step_equals_dense_step(window_case, dtype, masked):
    case = window_case(dtype=dtype)
    x = case.x0.to(dtype)
    args = (case.targets.to(dtype),)
    free = None
    if masked:
        free = torch.ones_like(x, dtype=torch.bool)
        free[:, ::7] = False
    steps = {s: _one_step(case.problem, x, args, s, free) for s in ("cholesky", "block", "pcg")}
    tol = {torch.float32: 1e-3, torch.float64: 1e-9}[dtype]
    ref = steps["cholesky"].step
    for name in ("block", "pcg"):
        assert bool(steps[name].ok.all())
        err = (steps[name].step - ref).norm() / ref.norm()
        assert float(err) < tol, name
    if masked:
        assert bool((steps["block"].step[~free] == 0).all())


def test_block_with_general_linear_term_falls_back_to_dense(window_case):
    case = window_case(frames=4, k=2)
    n = case.problem.num_variables
    gen = torch.Generator().manual_seed(0)
    smooth = LinearResidual(0.1 * torch.randn(20, n, generator=gen, dtype=torch.float64))
    problem = Problem(
        n, blocks=case.problem.blocks, linear=[*case.problem.linear, smooth], block_size=33
    )
    x, args = case.x0, (case.targets,)
    a = _one_step(problem, x, args, "block")
    b = _one_step(problem, x, args, "cholesky")
    torch.testing.assert_close(a.step, b.step)


def test_block_solver_needs_block_structure(arap_case, window_case):
    case = window_case(frames=3, k=2)
    no_blocks = Problem(case.problem.num_variables, blocks=case.problem.blocks)
    with pytest.raises(ConfigError, match="block_size"):
        levenberg_marquardt(
            no_blocks, case.x0, args=(case.targets,), config={"linear_solver": "block"}
        )
    arap = arap_case(nodes=8, points=8)
    with pytest.raises(ConfigError, match="span several variable blocks"):
        levenberg_marquardt(
            arap.problem, arap.x0, args=(arap.targets,), config={"linear_solver": "block"}
        )


def test_cholesky_retries_with_more_damping():
    # A zero Jacobian column makes J^T J singular: Gauss-Newton's zero damping fails to
    # factorise and the solver retries with a little damping instead of returning NaN.
    block = ResidualBlock(
        lambda xg: torch.cat([xg[..., :1] - 2.0, 0.0 * xg[..., 1:]], -1), [[0, 1]]
    )
    problem = Problem(2, blocks=[block])
    x = torch.zeros(1, 2, dtype=torch.float64)
    assert check_jacobians(problem, x).passed
    step = _one_step(problem, x, (), "cholesky", damping=0.0)
    assert bool(step.ok.all()) and float(step.damping[0]) > 0.0
    torch.testing.assert_close(
        step.step, torch.tensor([[2.0, 0.0]], dtype=torch.float64), atol=1e-6, rtol=0
    )


def _with_bases(case, *bases):
    from torchcap.solve import SubspaceResidual

    n = case.problem.num_variables
    linear = [SubspaceResidual(b, sqrt_weight=3.0 + i, name=f"sub{i}") for i, b in enumerate(bases)]
    return Problem(n, blocks=case.problem.blocks, linear=linear, block_size=33)


def test_separable_coupling_is_detected_in_any_column_order(window_case):
    from torchcap.pose.dct import dct_basis
    from torchcap.solve.linear.block import _Separable

    d = dct_basis(12, 4, torch.float64)
    v = torch.kron(d, torch.eye(33, dtype=torch.float64))
    s = -torch.eye(v.shape[1], dtype=torch.float64)
    perm = torch.randperm(v.shape[1], generator=torch.Generator().manual_seed(1))
    sep = _Separable.detect(v[:, perm], s, 33)
    assert sep is not None
    torch.testing.assert_close(sep.coef @ sep.coef.T, d @ d.T)  # D, in some column order
    # a column touching two unknowns, unequal column counts, or per-unknown coefficients
    mixed = v.clone()
    mixed[0, 1] = 0.5
    assert _Separable.detect(mixed, s, 33) is None
    assert _Separable.detect(v[:, 1:], s[1:, 1:], 33) is None
    other = v.clone()
    other[:, 33] = torch.roll(other[:, 33], 33)  # unknown 0, DCT column 1: frames shifted
    assert _Separable.detect(other, s, 33) is None
    assert _Separable.detect(v[:-1], s, 33) is None  # N not a multiple of d


@pytest.mark.parametrize("masked", [False, True])
def test_block_step_with_separable_and_general_bases_equals_dense(window_case, masked):
    from torchcap.pose.dct import dct_basis

    case = window_case()
    x, args = case.x0, (case.targets,)
    free = None
    if masked:
        free = torch.ones_like(x, dtype=torch.bool)
        free[:, ::5] = False
    n = case.problem.num_variables
    gen = torch.Generator().manual_seed(3)
    eye = torch.eye(33, dtype=torch.float64)
    dct = dct_basis(12, 5, torch.float64)
    kron = torch.kron(dct[:, :3], eye)
    perm = torch.randperm(kron.shape[1], generator=gen)
    general, _ = torch.linalg.qr(torch.randn(n, 40, generator=gen, dtype=torch.float64))
    # one separable term; two with different weights (S not a multiple of I); a general one
    for bases in ((kron[:, perm],), (kron, torch.kron(dct[:, 3:], eye)), (general,)):
        problem = _with_bases(case, *bases)
        block = _one_step(problem, x, args, "block", free)
        dense = _one_step(problem, x, args, "cholesky", free)
        assert bool(block.ok.all())
        torch.testing.assert_close(block.step, dense.step, atol=1e-9, rtol=1e-9)


def test_separable_and_general_woodbury_paths_agree(window_case):
    from torchcap.solve.linear.block import BlockSolver

    case = window_case()
    x, args = case.x0, (case.targets,)
    cfg = LMConfig(linear_solver="block")
    ev = Evaluator(case.problem, x, cfg)
    ev.resolve_modes(x, args)
    lin = ev.linearize(x, args)
    scale = lin.diagonal().clamp(min=1e-9)
    lam = torch.full((1,), 1e-3, dtype=x.dtype)
    fast = BlockSolver(ev, cfg)
    assert fast._separable is not None
    slow = BlockSolver(ev, cfg)
    slow._separable = None
    torch.testing.assert_close(fast.solve(lin, lam, scale, None).step,
                               slow.solve(lin, lam, scale, None).step, atol=1e-10, rtol=1e-10)
