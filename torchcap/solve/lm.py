"""Levenberg-Marquardt and Gauss-Newton over a batch of independent problems.

Each iteration linearises every active problem at once, solves the damped,
Marquardt-scaled normal equations ``(J^T J + lambda D) dx = -J^T r`` (``D`` the
running maximum of ``diag(J^T J)``, as MINPACK) over the variables not held at a
bound, projects the trial point onto the box and accepts it when the gain ratio
``(actual decrease) / (predicted decrease)`` is positive. ``lambda`` follows
Nielsen's rule. Problems stop one by one (converged, max_iterations or failed);
there is no per-problem Python loop.
"""

from __future__ import annotations

import dataclasses
import enum
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import torch

from torchcap._checks import check_finite, check_floating
from torchcap.errors import ConfigError, ShapeError
from torchcap.solve.bounds import BoundLike, free_mask, project, resolve_bounds
from torchcap.solve.config import LMConfig, resolve_config
from torchcap.solve.kernels import RobustKernel
from torchcap.solve.linear import make_linear_solver
from torchcap.solve.linearization import Evaluator
from torchcap.solve.problem import Problem, ResidualFn, dense_problem
from torchcap.solve.result import LMResult, Status

# A step is accepted when its gain ratio exceeds this (MINPACK uses 1e-4).
ACCEPT_RATIO = 1e-4
# Lower limit of the damping, so that a rejection after many good steps recovers fast.
MIN_DAMPING = 1e-12
# Nielsen's rule: lambda *= max(NIELSEN_MIN_SHRINK, 1 - (2 rho - 1)^3) on acceptance.
NIELSEN_MIN_SHRINK = 1.0 / 3.0
# MINPACK's ftol rule also requires a gain ratio of at most this.
FTOL_MAX_RATIO = 2.0
# With data passed as `args`, the working batch shrinks to the active problems once
# at most this fraction of it is still running (their Jacobians are the main cost).
# The per-problem tensors of the Problem shrink with it (`Problem.select`).
COMPACT_FRACTION = 0.5


class _Why(enum.IntEnum):
    RUNNING = 0
    ZERO_COST = 1
    GTOL = 2
    FTOL = 3
    XTOL = 4
    MAX_ITERATIONS = 5
    NONFINITE_X0 = 6
    NONFINITE_JACOBIAN = 7
    DAMPING = 8
    SOLVE_FAILED = 9
    NONFINITE_TRIAL = 10


_CONVERGED = (_Why.ZERO_COST, _Why.GTOL, _Why.FTOL, _Why.XTOL)
_FAILED = (
    _Why.NONFINITE_X0,
    _Why.NONFINITE_JACOBIAN,
    _Why.DAMPING,
    _Why.SOLVE_FAILED,
    _Why.NONFINITE_TRIAL,
)


def _check_x0(x0: Any, n: int | None) -> None:
    if not isinstance(x0, torch.Tensor):
        raise ShapeError(f"x0 must be a torch.Tensor of shape (B, N), got {type(x0).__name__}")
    want = "(B, N)" if n is None else f"(B, {n})"
    if x0.dim() != 2 or x0.shape[0] < 1 or (n is not None and x0.shape[1] != n):
        raise ShapeError(f"x0 must have shape {want}, got {tuple(x0.shape)}")
    check_floating(x0, "x0")
    check_finite(x0, "x0")


def _check_args(args: Sequence[torch.Tensor], x0: torch.Tensor) -> tuple[torch.Tensor, ...]:
    out = tuple(args)
    for i, a in enumerate(out):
        if not isinstance(a, torch.Tensor) or a.dim() < 1 or a.shape[0] != x0.shape[0]:
            got = tuple(a.shape) if isinstance(a, torch.Tensor) else type(a).__name__
            raise ShapeError(f"args[{i}] must have shape ({x0.shape[0]}, ...), got {got}")
    return out


def _check_retracted_bounds(problem: Problem, lo: torch.Tensor | None,
                            hi: torch.Tensor | None) -> None:
    if not problem.retractions:
        return
    mask = problem.retracted()
    for bound, name in ((lo, "lower"), (hi, "upper")):
        if bound is not None and bool(torch.isfinite(bound[..., mask.to(bound.device)]).any()):
            raise ConfigError(f"{name} bounds must be infinite on retracted variables "
                              "(a retraction moves them on their manifold)")


def levenberg_marquardt(
    residual_fn: ResidualFn | Problem,
    x0: torch.Tensor,
    *,
    lower: BoundLike = None,
    upper: BoundLike = None,
    args: Sequence[torch.Tensor] = (),
    config: LMConfig | Mapping[str, Any] | None = None,
    kernel: RobustKernel | str | None = None,
    kernel_scale: float = 1.0,
    jacobian: Callable[..., torch.Tensor] | None = None,
) -> LMResult:
    """Solve ``B`` independent bounded non-linear least-squares problems.

    Minimises ``0.5 * sum(rho(r_i^2))`` per problem, ``lower <= x <= upper``.

    Args:
        residual_fn: ``residual_fn(x (B, N), *args) -> (B, M)``, problem ``b`` of
            the output depending only on problem ``b`` of the input; or a
            structured :class:`~torchcap.solve.problem.Problem`.
        x0: Starting points, shape ``(B, N)``, floating point, finite; clipped into
            the box. Its dtype and device are those of the solve.
        lower: Lower bounds, ``None``, a number, ``(N,)`` or ``(B, N)``; ``-inf``
            for none.
        upper: Upper bounds, as ``lower``.
        args: Batch-first data tensors ``(B, ...)`` passed to the residual
            functions after ``x``. Per-problem data passed here, rather than
            captured in a closure, lets the solver drop converged problems from
            the batch, so the remaining ones iterate faster; the per-problem
            tensors of a ``Problem`` (see
            :meth:`~torchcap.solve.problem.Problem.select`) are dropped with them.
        config: :class:`~torchcap.solve.config.LMConfig` or a mapping of its
            fields; unknown keys raise.
        kernel: Robust kernel applied to each residual of ``residual_fn``
            (``"huber"``, ``"cauchy"`` or an instance); for a ``Problem`` set
            kernels on its blocks.
        kernel_scale: Scale of a kernel given by name.
        jacobian: Analytic Jacobian ``(B, N), *args -> (B, M, N)`` of
            ``residual_fn``; autograd when ``None``.

    Returns:
        An :class:`~torchcap.solve.result.LMResult`.

    Raises:
        ShapeError: If ``x0``, the bounds or a residual have the wrong shape.
        ConfigError: On unknown or invalid options.

    Example:
        >>> import torch
        >>> t = torch.linspace(0, 1, 20, dtype=torch.float64)
        >>> y = 2.0 * torch.exp(-1.5 * t)
        >>> fit = levenberg_marquardt(
        ...     lambda p: p[:, :1] * torch.exp(-p[:, 1:] * t) - y,
        ...     torch.tensor([[1.0, 1.0]], dtype=torch.float64),
        ... )
        >>> fit.status[0].value, [round(v, 6) for v in fit.x[0].tolist()]
        ('converged', [2.0, 1.5])
    """
    cfg = resolve_config(config)
    if isinstance(residual_fn, Problem):
        if kernel is not None or jacobian is not None:
            raise ConfigError(
                "kernel and jacobian apply to a plain residual_fn; "
                "set them on the ResidualBlocks of a Problem"
            )
        problem = residual_fn
        _check_x0(x0, problem.num_variables)
    else:
        if not callable(residual_fn):
            raise ConfigError(
                f"residual_fn must be callable or a Problem, got {type(residual_fn).__name__}"
            )
        _check_x0(x0, None)
        problem = dense_problem(
            residual_fn, x0.shape[1], kernel=kernel, kernel_scale=kernel_scale, jacobian=jacobian
        )
    return _solve(problem, x0, lower, upper, cfg, _check_args(args, x0))


def gauss_newton(
    residual_fn: ResidualFn | Problem,
    x0: torch.Tensor,
    *,
    lower: BoundLike = None,
    upper: BoundLike = None,
    args: Sequence[torch.Tensor] = (),
    config: LMConfig | Mapping[str, Any] | None = None,
    kernel: RobustKernel | str | None = None,
    kernel_scale: float = 1.0,
    jacobian: Callable[..., torch.Tensor] | None = None,
) -> LMResult:
    """Gauss-Newton: :func:`levenberg_marquardt` with zero damping, every finite step taken.

    Arguments and result as :func:`levenberg_marquardt`; ``config``'s
    ``damping`` and ``initial_damping`` are overridden. A singular system is
    solved with the smallest damping that makes it factorise.
    """
    cfg = dataclasses.replace(resolve_config(config), damping="none", initial_damping=0.0)
    return levenberg_marquardt(
        residual_fn,
        x0,
        lower=lower,
        upper=upper,
        args=args,
        config=cfg,
        kernel=kernel,
        kernel_scale=kernel_scale,
        jacobian=jacobian,
    )


def _solve(
    problem: Problem,
    x0: torch.Tensor,
    lower: BoundLike,
    upper: BoundLike,
    cfg: LMConfig,
    args: tuple[torch.Tensor, ...],
) -> LMResult:
    lo, hi = resolve_bounds(lower, upper, x0)
    _check_retracted_bounds(problem, lo, hi)
    x = project(x0.detach().clone(), lo, hi)
    b, n = x.shape
    ev = Evaluator(problem, x, cfg)
    ev.resolve_modes(x, args)
    solver = make_linear_solver(cfg.linear_solver, ev, cfg)
    adaptive = cfg.damping == "nielsen"
    dev, dt = x.device, x.dtype
    eps = torch.finfo(dt).eps
    # Tolerances below the dtype's resolution cannot be met; they act as epsilon.
    ftol, xtol, gtol = (max(float(t), eps) for t in (cfg.ftol, cfg.xtol, cfg.gtol))
    compactable = len(args) > 0

    # Per-problem state of the working batch (all problems, or the active ones
    # once the batch has been compacted); `rows` maps it to the full batch.
    rows = torch.arange(b, device=dev)
    lam = torch.full((b,), float(cfg.initial_damping), dtype=dt, device=dev)
    nu = torch.full((b,), 2.0, dtype=dt, device=dev)
    why = torch.zeros(b, dtype=torch.int8, device=dev)
    when = torch.zeros(b, dtype=torch.long, device=dev)
    iterations = torch.zeros(b, dtype=torch.long, device=dev)
    scale = torch.zeros(b, n, dtype=dt, device=dev)
    gnorm = torch.zeros(b, dtype=dt, device=dev)
    trial_bad_seen = torch.zeros(b, dtype=torch.bool, device=dev)
    # Results of the full batch, written when the batch is compacted and at the end.
    out = {
        "x": x.clone(),
        "cost": x.new_zeros(b),
        "lam": lam.clone(),
        "why": why.clone(),
        "when": when.clone(),
        "iterations": iterations.clone(),
        "gnorm": gnorm.clone(),
        "trial_bad": trial_bad_seen.clone(),
    }

    def stop(mask: torch.Tensor, reason: _Why, it: int) -> None:
        fresh = mask & (why == _Why.RUNNING)
        why.masked_fill_(fresh, int(reason))
        when.masked_fill_(fresh, it)

    def flush() -> None:
        for key, value in (
            ("x", x),
            ("cost", cost),
            ("lam", lam if adaptive else torch.full_like(lam, float(cfg.initial_damping))),
            ("why", why),
            ("when", when),
            ("iterations", iterations),
            ("gnorm", gnorm),
            ("trial_bad", trial_bad_seen),
        ):
            out[key].index_copy_(0, rows, value)

    lin = ev.linearize(x, args)
    cost = lin.cost.detach().clone()
    x0_bad = ~torch.isfinite(cost)
    first_bad = ev.first_bad_residual(x, args) if bool(x0_bad.any()) else None
    stop(x0_bad, _Why.NONFINITE_X0, 0)
    stop(~x0_bad & ~lin.finite, _Why.NONFINITE_JACOBIAN, 0)
    active = why == _Why.RUNNING
    cost = torch.where(x0_bad, torch.full_like(cost, float("nan")), cost)
    cost_all = cost.clone()
    history = [cost_all.clone()]
    relinearize = False

    for it in range(1, cfg.max_iterations + 1):
        count = int(active.sum())
        if compactable and 0 < count <= COMPACT_FRACTION * rows.numel():
            flush()
            keep = torch.nonzero(active).flatten()
            # Per-problem tensors of the problem (block sqrt_weight (B, R, m), linear
            # targets (B, m)) follow `args`. The linear solver keeps the evaluator it
            # was built with: it reads only batch-independent structure from it.
            ev = ev.select(keep, batch_size=rows.numel())
            rows = rows[keep]
            x, cost, lam, nu, scale = x[keep], cost[keep], lam[keep], nu[keep], scale[keep]
            why, when, iterations = why[keep], when[keep], iterations[keep]
            gnorm, trial_bad_seen, active = gnorm[keep], trial_bad_seen[keep], active[keep]
            lo = None if lo is None else lo[keep]
            hi = None if hi is None else hi[keep]
            args = tuple(a[keep] for a in args)
            relinearize = True
        if relinearize:
            lin = ev.linearize(x, args)
            stop(active & ~lin.finite, _Why.NONFINITE_JACOBIAN, it)
            active = why == _Why.RUNNING
        g = lin.gradient
        free = free_mask(x, g, lo, hi)
        diag = lin.diagonal()
        scale = torch.maximum(scale, torch.where(active[:, None], diag, scale))
        top = scale.amax(-1, keepdim=True)
        top = torch.where(top > 0, top, torch.ones_like(top))
        scaled = torch.maximum(scale, eps * top)

        pg = g if free is None else torch.where(free, g, torch.zeros_like(g))
        gnorm = torch.where(active, pg.abs().amax(-1), gnorm)
        denom = diag.sqrt() * lin.residual_norm[:, None]
        cosine = torch.where(denom > 0, pg.abs() / torch.where(denom > 0, denom, 1.0), 0.0)
        stop(active & (cost <= cfg.cost_tol), _Why.ZERO_COST, it - 1)
        stop(active & (cosine.amax(-1) <= gtol), _Why.GTOL, it - 1)
        active = why == _Why.RUNNING
        if not bool(active.any()):
            break

        damping = lam if adaptive else torch.full_like(lam, float(cfg.initial_damping))
        sol = solver.solve(lin, damping, scaled, free)
        step = torch.where(active[:, None], sol.step, torch.zeros_like(sol.step))
        trial, d = ev.step(x, step, lo, hi)
        trial_cost = ev.cost(trial, args)
        pred = -(g * d).sum(-1) - 0.5 * lin.sq_norm_jv(d)
        actual = cost - trial_cost
        finite = torch.isfinite(trial_cost) & sol.ok
        positive = pred > 0
        rho = torch.where(positive, actual / torch.where(positive, pred, 1.0), 0.0)
        if adaptive:
            accept = active & finite & positive & (rho > ACCEPT_RATIO)
            shrink = (1.0 - (2.0 * rho - 1.0) ** 3).clamp(min=NIELSEN_MIN_SHRINK)
            new_lam = torch.where(accept, sol.damping * shrink, sol.damping * nu)
            lam = torch.where(active, new_lam.clamp(min=MIN_DAMPING), lam)
            nu = torch.where(active, torch.where(accept, torch.full_like(nu, 2.0), 2.0 * nu), nu)
        else:
            accept = active & finite
            stop(active & ~sol.ok, _Why.SOLVE_FAILED, it)
            stop(active & ~torch.isfinite(trial_cost), _Why.NONFINITE_TRIAL, it)
        old_cost = cost
        x = torch.where(accept[:, None], trial, x)
        cost = torch.where(accept, trial_cost, cost)
        iterations = iterations + active.long()

        stop(active & (cost <= cfg.cost_tol), _Why.ZERO_COST, it)
        safe_cost = torch.where(old_cost > 0, old_cost, torch.ones_like(old_cost))
        small_f = (actual.abs() <= ftol * safe_cost) & (pred <= ftol * safe_cost)
        stop(active & finite & small_f & (rho <= FTOL_MAX_RATIO), _Why.FTOL, it)
        small_x = d.norm(dim=-1) <= xtol * (xtol + x.norm(dim=-1))
        stop(active & finite & small_x, _Why.XTOL, it)
        if adaptive:
            stop(active & (lam > cfg.max_damping), _Why.DAMPING, it)
        trial_bad_seen = trial_bad_seen | (active & ~torch.isfinite(trial_cost))
        active = why == _Why.RUNNING
        relinearize = bool(accept.any())
        cost_all = cost_all.index_copy(0, rows, cost)
        history.append(cost_all)
        if not bool(active.any()):
            break
    stop(active, _Why.MAX_ITERATIONS, cfg.max_iterations)
    flush()

    codes = out["why"].tolist()
    whens = out["when"].tolist()
    bad_rows = first_bad.tolist() if first_bad is not None else None
    seen = out["trial_bad"].tolist()
    statuses: list[Status] = []
    reasons: list[str] = []
    for i, code in enumerate(codes):
        reason = _Why(code)
        if reason in _CONVERGED:
            statuses.append(Status.CONVERGED)
        elif reason is _Why.MAX_ITERATIONS:
            statuses.append(Status.MAX_ITERATIONS)
        else:
            statuses.append(Status.FAILED)
        row = bad_rows[i] if bad_rows is not None else -1
        reasons.append(_describe(reason, cfg, whens[i], row, seen[i]))
    return LMResult(
        x=out["x"],
        cost=out["cost"],
        iterations=out["iterations"],
        status=tuple(statuses),
        reason=tuple(reasons),
        cost_history=torch.stack(history, dim=1),
        damping=out["lam"],
        gradient_norm=out["gnorm"],
    )


def _describe(reason: _Why, cfg: LMConfig, it: int, bad_row: int, trial_bad: bool) -> str:
    if reason is _Why.ZERO_COST:
        if cfg.cost_tol > 0:
            return f"converged: cost below cost_tol={cfg.cost_tol:g}"
        return "converged: the cost is zero"
    if reason is _Why.GTOL:
        return f"converged: gradient below gtol={cfg.gtol:g} (cosine with the residual)"
    if reason is _Why.FTOL:
        return f"converged: relative cost decrease below ftol={cfg.ftol:g}"
    if reason is _Why.XTOL:
        return f"converged: relative step below xtol={cfg.xtol:g}"
    if reason is _Why.MAX_ITERATIONS:
        return f"stopped: max_iterations={cfg.max_iterations} reached"
    if reason is _Why.NONFINITE_X0:
        return (
            f"failed: the residual is NaN or inf at x0 (first at flattened residual {bad_row}); "
            "x is x0"
        )
    if reason is _Why.NONFINITE_JACOBIAN:
        return f"failed: the Jacobian is NaN or inf at iteration {it}; x is the last finite point"
    if reason is _Why.DAMPING:
        extra = " (the residual was NaN or inf at trial points)" if trial_bad else ""
        return (
            f"failed: damping exceeded max_damping={cfg.max_damping:g} without a decrease"
            f"{extra}; x is the last accepted point"
        )
    if reason is _Why.SOLVE_FAILED:
        return f"failed: the linear solve failed at iteration {it} (Gauss-Newton, no damping)"
    if reason is _Why.NONFINITE_TRIAL:
        return f"failed: the residual is NaN or inf at the trial point of iteration {it}"
    return "running"
