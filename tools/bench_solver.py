"""Benchmark the least-squares engine (torchcap.solve) against scipy and Theseus.

Three problems of issue 3, each solved by torchcap and by baselines in the same run:

(a) ``ik``: 1000 independent inverse-kinematics fits with the project's ``Skeleton``
    (16 joint positions of a random in-limits pose, perturbed start; 48 residuals, 33
    unknowns, joint limits as bounds). Baselines: ``scipy.optimize.least_squares``
    (trf, bounds) looped over the problems -- on a random subset, its time scaled to
    all problems -- and Theseus ``LevenbergMarquardt`` (vmap autograd; Theseus has no
    bounds). Also times one batched Jacobian by each autograd strategy.
(b) ``window``: one coupled 50-frame window: (a)'s residuals per frame plus a DCT
    null-space penalty on each parameter's trajectory (K = 8); 1650 unknowns.
    Baseline: scipy trf with a sparse Jacobian (finite differences on the sparsity
    pattern, lsmr). Also times one linear solve by each linear solver.
(c) ``arap``: a 1000-node deformation graph (ARAP edges to 4 nearest nodes, 2000
    point-to-point constraints on 4 nodes each); 6000 unknowns. Baseline: scipy trf
    with lsmr and a sparse Jacobian. Peak memory is the max RSS of the case's own
    process. Also times one linear solve: PCG against scipy's sparse direct solvers.

Each case runs in its own subprocess. Timings are warm (after one warm-up solve):
torch.func pays a one-off set-up on the first call of a process (up to ~1 s here),
reported separately as "first call".

Usage:
    python tools/bench_solver.py [--cases ik,window,arap] [--scipy-subset 20] [--write]

``--write`` replaces the solver section of BENCHMARKS.md. The Theseus baseline needs
``tools/setup_theseus.sh``; without it that row says it was skipped.
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import resource
import statistics
import subprocess
import sys
import time
from typing import Any

from benchlib import machine, write_section  # tools/ is on sys.path when run as a script

CASES = ("ik", "window", "arap")

IK_PROBLEMS = 1000
IK_NOISE = 0.2  # rad / m, standard deviation of the start's perturbation
IK_F32_COST_TOL = 1e-10  # float32 rounding noise of 48 joint residuals near 3 m
# Stopping tolerances of torchcap on (a): tighter than scipy's 1e-8 defaults, so that the
# zero-residual fits end at the float64 rounding floor like Theseus's.
IK_TOL = 1e-10
WINDOW_FRAMES = 50
WINDOW_DCT_K = 8
WINDOW_DCT_WEIGHT = 10.0  # weight of the DCT penalty (its square root scales the residual)
WINDOW_TARGET_NOISE = 0.005  # m
ARAP_NODES = 1000
ARAP_POINTS = 2000
ARAP_NEIGHBOURS = 4
ARAP_WEIGHT = 10.0
ARAP_ITERATIONS = 10


# ----------------------------------------------------------------------------- data
def random_pose(sk, n: int, gen, dtype):
    """Random in-limits poses ``(n, 33)``: angles uniform in the limits, body 3 m ahead."""
    import torch

    lo, hi = sk.lower.to(dtype), sk.upper.to(dtype)
    finite = torch.isfinite(lo)
    u = torch.rand(n, 33, generator=gen, dtype=dtype)
    p = torch.zeros(n, 33, dtype=dtype)
    p[:, finite] = lo[finite] + u[:, finite] * (hi[finite] - lo[finite])
    p[:, :3] = 0.3 * torch.randn(n, 3, generator=gen, dtype=dtype)
    p[:, 2] += 3.0
    p[:, 3:6] = 0.5 * torch.randn(n, 3, generator=gen, dtype=dtype)
    return p


def ik_data(n: int, dtype, seed: int = 0):
    import torch

    from torchcap import Skeleton

    gen = torch.Generator().manual_seed(seed)
    sk = Skeleton.default(dtype=dtype)
    truth = random_pose(sk, n, gen, dtype)
    targets = sk(truth).joints.reshape(n, 48)
    x0 = sk.clamp(truth + IK_NOISE * torch.randn(n, 33, generator=gen, dtype=dtype))
    return sk, x0, targets


def ik_residual(sk):
    def residual(x, targets):
        return sk.forward_kinematics(x, check=False).joints.reshape(x.shape[0], 48) - targets

    return residual


def dct_basis(frames: int, k: int, dtype):
    import torch

    n = torch.arange(frames, dtype=dtype)
    f = torch.arange(k, dtype=dtype)
    b = torch.cos(math.pi / frames * (n[:, None] + 0.5) * f[None, :])
    return b / b.norm(dim=0, keepdim=True)


def window_problem(dtype):
    import torch

    from torchcap import Skeleton
    from torchcap.solve import Problem, ResidualBlock, SubspaceResidual

    f, k = WINDOW_FRAMES, WINDOW_DCT_K
    gen = torch.Generator().manual_seed(1)
    sk = Skeleton.default(dtype=dtype)
    basis = dct_basis(f, k, dtype)
    lo, hi = sk.lower, sk.upper
    finite = torch.isfinite(lo)
    mid = torch.zeros(33, dtype=dtype)
    mid[finite] = 0.5 * (lo[finite] + hi[finite])
    mid[2] = 3.0
    amp = torch.full((33,), 0.2, dtype=dtype)
    amp[finite] = 0.25 * (hi[finite] - lo[finite])
    coef = (
        torch.randn(k, 33, generator=gen, dtype=dtype)
        / (1.0 + torch.arange(k, dtype=dtype))[:, None]
    )
    traj = sk.clamp(mid + amp * torch.tanh(2.0 * basis @ coef))  # smooth, in limits
    noise = WINDOW_TARGET_NOISE * torch.randn(1, f, 48, generator=gen, dtype=dtype)
    targets = sk(traj).joints.reshape(1, f, 48) + noise
    x0 = sk.clamp(traj + 0.1 * torch.randn(f, 33, generator=gen, dtype=dtype)).reshape(1, -1)

    def ik(xg, target):
        return sk.forward_kinematics(xg, check=False).joints.reshape(*xg.shape[:2], 48) - target

    v = torch.kron(basis, torch.eye(33, dtype=dtype))  # frame-major: x[33 f + p]
    problem = Problem(
        f * 33,
        blocks=[ResidualBlock(ik, torch.arange(f * 33).reshape(f, 33), name="ik")],
        linear=[SubspaceResidual(v, sqrt_weight=math.sqrt(WINDOW_DCT_WEIGHT), name="dct")],
        block_size=33,
    )
    return problem, x0, targets, lo.repeat(f), hi.repeat(f)


def arap_problem(dtype):
    import torch

    from torchcap.geometry.rotations import axis_angle_to_matrix
    from torchcap.solve import Problem, ResidualBlock

    gen = torch.Generator().manual_seed(2)
    box = torch.tensor([0.5, 1.7, 0.3], dtype=dtype)  # a body-sized slab, metres
    nodes = torch.rand(ARAP_NODES, 3, generator=gen, dtype=dtype) * box
    nbr = torch.cdist(nodes, nodes).topk(ARAP_NEIGHBOURS + 1, largest=False).indices[:, 1:]
    src = torch.arange(ARAP_NODES).repeat_interleave(ARAP_NEIGHBOURS)
    dst = nbr.flatten()
    pts = torch.rand(ARAP_POINTS, 3, generator=gen, dtype=dtype) * box
    near = torch.cdist(pts, nodes).topk(4, largest=False)
    w = 1.0 / (near.values + 1e-3)
    w = w / w.sum(-1, keepdim=True)
    ang = 0.4 * pts[:, 1:2]  # targets: a bend about x growing with height, plus a shift
    y, z = pts[:, 1:2], pts[:, 2:3]
    bent = torch.cat(
        [pts[:, :1] + 0.05, ang.cos() * y - ang.sin() * z, ang.sin() * y + ang.cos() * z], 1
    )
    gs, gd, gn = nodes[src], nodes[dst], nodes[near.indices]

    def arap(xg, *_):
        rot = axis_angle_to_matrix(xg[..., 0:3])
        return (rot @ (gd - gs)[..., None])[..., 0] + gs + xg[..., 3:6] - (gd + xg[..., 9:12])

    def attach(xg, target):
        v = xg.unflatten(-1, (4, 6))
        rot = axis_angle_to_matrix(v[..., :3])
        warped = (rot @ (pts[:, None] - gn)[..., None])[..., 0] + gn + v[..., 3:]
        return (w[..., None] * warped).sum(-2) - target

    def node_idx(n):
        return (n[..., None] * 6 + torch.arange(6)).flatten(-2)

    blocks = [
        ResidualBlock(
            arap, node_idx(torch.stack([src, dst], 1)), math.sqrt(ARAP_WEIGHT), name="arap"
        ),
        ResidualBlock(attach, node_idx(near.indices), name="points"),
    ]
    problem = Problem(6 * ARAP_NODES, blocks=blocks, block_size=6)
    return problem, torch.zeros(1, 6 * ARAP_NODES, dtype=dtype), bent[None]


def with_rotation_retraction(problem):
    """The same problem with each node's axis-angle updated by ``R <- R exp(delta)``."""
    import dataclasses

    import torch

    from torchcap.solve import so3_retraction

    rot = (torch.arange(ARAP_NODES)[:, None] * 6 + torch.arange(3)).long()
    return dataclasses.replace(problem, retractions=[so3_retraction(rot)])


# ----------------------------------------------------------------------------- helpers
def _median_time(fn, repeats: int) -> tuple[float, Any]:
    samples, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        samples.append(time.perf_counter() - t0)
    return statistics.median(samples), out


def _rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _lm_row(name: str, seconds: float, result, lower=None, upper=None) -> dict[str, Any]:
    its = result.iterations.double()
    row = {
        "solver": name,
        "seconds": seconds,
        "iterations_median": float(its.median()),
        "iterations_max": int(its.max()),
        "cost_median": float(result.cost.double().median()),
        "cost_max": float(result.cost.double().max()),
        "converged": sum(1 for s in result.status if s.value == "converged"),
        "problems": len(result.status),
    }
    if lower is not None:
        x = result.x.double()
        inside = (x >= lower.double().to(x)) & (x <= upper.double().to(x))
        row["in_bounds"] = bool(inside.all())
    return row


def _scipy_problem_fns(problem, args):
    """numpy residual of a torchcap Problem (batch of one) and its Jacobian sparsity."""
    import numpy as np
    import scipy.sparse as sp
    import torch

    from torchcap.solve import SubspaceResidual

    def fun(x):
        with torch.no_grad():
            return problem.residual(torch.from_numpy(x)[None], *args)[0].numpy()

    rows, cols, offset = [], [], 0
    for block in problem.blocks:
        idx = block.indices.numpy()
        m = int(block.fn(torch.zeros(1, *idx.shape, dtype=torch.float64), *args).shape[-1])
        r = offset + np.arange(idx.shape[0] * m).reshape(idx.shape[0], m)
        rows.append(np.repeat(r[:, :, None], idx.shape[1], axis=2).ravel())
        cols.append(np.repeat(idx[:, None, :], m, axis=1).ravel())
        offset += idx.shape[0] * m
    like = torch.empty(0, dtype=torch.float64)
    for term in problem.linear:
        # A SubspaceResidual's J = w (I - V V^T) has the pattern of its J^T J.
        jac = term.gram(like) if isinstance(term, SubspaceResidual) else term.matrix.double()
        nz = np.nonzero(np.abs(jac.numpy()) > 1e-12)
        rows.append(offset + nz[0])
        cols.append(nz[1])
        offset += jac.shape[0]
    pattern = sp.coo_matrix(
        (np.ones(sum(len(r) for r in rows)), (np.concatenate(rows), np.concatenate(cols))),
        shape=(offset, problem.num_variables),
    ).tocsr()
    pattern.data[:] = 1.0
    return fun, pattern


# ----------------------------------------------------------------------------- (a) IK
def case_ik(subset: int) -> dict[str, Any]:
    import numpy as np
    import torch
    from scipy.optimize import least_squares

    from torchcap.solve import LMConfig, levenberg_marquardt

    out: dict[str, Any] = {"rows": [], "jacobian": []}
    results = {}
    # float32 ends zero-residual fits in rounding noise: an absolute cost_tol stops there.
    for dtype, cost_tol in ((torch.float64, 0.0), (torch.float32, IK_F32_COST_TOL)):
        cfg = LMConfig(max_iterations=50, ftol=IK_TOL, xtol=IK_TOL, gtol=IK_TOL, cost_tol=cost_tol)
        sk, x0, targets = ik_data(IK_PROBLEMS, dtype)
        residual = ik_residual(sk)
        bounds = {"lower": sk.lower, "upper": sk.upper}
        t0 = time.perf_counter()
        levenberg_marquardt(residual, x0[:8], args=(targets[:8],), config=cfg, **bounds)
        cold = time.perf_counter() - t0
        seconds, result = _median_time(
            lambda cfg=cfg, sk=sk, x0=x0, targets=targets, residual=residual, bounds=bounds: (
                levenberg_marquardt(residual, x0, args=(targets,), config=cfg, **bounds)
            ),
            3,
        )
        name = f"torchcap LM, {str(dtype).replace('torch.', '')}"
        if cost_tol:
            name += f", cost_tol={cost_tol:g}"
        row = _lm_row(name, seconds, result, sk.lower, sk.upper)
        row["first_call_seconds"] = cold
        out["rows"].append(row)
        results[dtype] = result

    sk, x0, targets = ik_data(IK_PROBLEMS, torch.float64)
    residual = ik_residual(sk)
    ours = results[torch.float64]
    pick = np.random.default_rng(0).choice(
        IK_PROBLEMS, size=min(subset, IK_PROBLEMS), replace=False
    )
    lo, hi = sk.lower.numpy(), sk.upper.numpy()
    eye = torch.eye(33, dtype=torch.float64)
    costs, nfev, t_scipy = [], [], 0.0
    for i in pick:
        target = targets[i : i + 1]

        def fun(x, target=target):
            with torch.no_grad():
                return residual(torch.from_numpy(x)[None], target)[0].numpy()

        def jac(x, target=target):
            # Forward differences, all 33 columns in one batched FK call.
            xt = torch.from_numpy(x)
            h = 1e-7 * xt.abs().clamp(min=1.0)
            pts = torch.cat([xt[None], xt[None] + h[:, None] * eye])
            with torch.no_grad():
                f = residual(pts, target.expand(34, 48))
            return ((f[1:] - f[0]) / h[:, None]).T.numpy()

        t0 = time.perf_counter()
        ref = least_squares(fun, x0[i].numpy(), jac=jac, bounds=(lo, hi), method="trf")
        t_scipy += time.perf_counter() - t0
        costs.append(ref.cost)
        nfev.append(ref.nfev)
    ours_subset = ours.cost[torch.as_tensor(pick)].double()
    out["scipy"] = {
        "subset": len(pick),
        "seconds_subset": t_scipy,
        "seconds": t_scipy * IK_PROBLEMS / len(pick),
        "nfev_median": float(np.median(nfev)),
        "nfev_max": int(np.max(nfev)),
        "cost_median": float(np.median(costs)),
        "cost_max": float(np.max(costs)),
        "ours_cost_median_subset": float(ours_subset.median()),
        "ours_cost_max_subset": float(ours_subset.max()),
    }

    try:
        import theseus as th
    except ImportError as exc:
        out["theseus"] = {
            "skipped": f"theseus is not importable ({exc}); run tools/setup_theseus.sh"
        }
    else:
        out["theseus"] = _theseus_ik(th, sk, x0, targets, residual)

    out["jacobian"] = _jacobian_strategies(sk, x0, targets, residual)
    return out


def _theseus_ik(th, sk, x0, targets, residual) -> dict[str, Any]:
    import torch

    dt = x0.dtype
    xv = th.Vector(33, name="x", dtype=dt)
    tv = th.Variable(targets, name="targets")

    def err_fn(optim_vars, aux_vars):
        return residual(optim_vars[0].tensor, aux_vars[0].tensor)

    cost = th.AutoDiffCostFunction(
        [xv],
        err_fn,
        48,
        aux_vars=[tv],
        autograd_mode="vmap",
        name="ik",
        cost_weight=th.ScaleCostWeight(torch.tensor(1.0, dtype=dt)),
    )
    objective = th.Objective(dtype=dt)
    objective.add(cost)
    optimizer = th.LevenbergMarquardt(
        objective, max_iterations=50, step_size=1.0, abs_err_tolerance=1e-20, rel_err_tolerance=1e-8
    )
    layer = th.TheseusLayer(optimizer)
    kwargs = {"damping": 1e-3, "adaptive_damping": True, "verbose": False}
    with torch.no_grad():
        layer.forward({"x": x0[:8], "targets": targets[:8]}, optimizer_kwargs=kwargs)  # warm-up
        t0 = time.perf_counter()
        sol, info = layer.forward({"x": x0, "targets": targets}, optimizer_kwargs=kwargs)
        seconds = time.perf_counter() - t0
    x = sol["x"]
    final = 0.5 * residual(x, targets).square().sum(-1)
    its = info.converged_iter.double()
    its = torch.where(its < 0, torch.full_like(its, 50.0), its)
    inside = (x >= sk.lower) & (x <= sk.upper)
    return {
        "seconds": seconds,
        "iterations_median": float(its.median()),
        "iterations_max": int(its.max()),
        "cost_median": float(final.median()),
        "cost_max": float(final.max()),
        "in_bounds_fraction": float(inside.all(-1).double().mean()),
        "version": th.__version__,
    }


def _jacobian_strategies(sk, x0, targets, residual) -> list[dict[str, Any]]:
    import torch
    from torch.func import jacfwd, jacrev, vmap

    from torchcap.solve.jacobians import block_jacobian

    xg = x0[:, None, :]
    tg = targets[:, None, :]

    def block_fn(z):
        return residual(z[:, 0], tg[:, 0])[:, None]

    def single(x, t):
        return residual(x[None], t[None])[0]

    strategies = {
        "forward: vmap over 33 basis tangents of jvp on the batch (torchcap default)": lambda: (
            block_jacobian(block_fn, xg, "forward")
        ),
        "reverse: vmap over 48 basis cotangents of vjp on the batch": lambda: block_jacobian(
            block_fn, xg, "reverse"
        ),
        "vmap over problems of jacrev (Theseus vmap mode)": lambda: vmap(jacrev(single))(
            x0, targets
        ),
        "vmap over problems of jacfwd": lambda: vmap(jacfwd(single))(x0, targets),
    }
    rows = []
    for name, fn in strategies.items():
        fn()
        seconds, _ = _median_time(fn, 3)
        rows.append({"strategy": name, "ms": 1000.0 * seconds})
    with torch.no_grad():
        seconds, _ = _median_time(lambda: residual(x0, targets), 5)
    rows.append({"strategy": "(one residual evaluation, for scale)", "ms": 1000.0 * seconds})
    return rows


# ----------------------------------------------------------------------------- (b) window
def case_window() -> dict[str, Any]:
    import torch
    from scipy.optimize import least_squares

    from torchcap.solve import LMConfig, levenberg_marquardt

    dt = torch.float64
    problem, x0, targets, lo, hi = window_problem(dt)
    out: dict[str, Any] = {"rows": [], "linear": []}
    for solver in ("block", "cholesky", "pcg"):
        cfg = LMConfig(max_iterations=50, linear_solver=solver)

        def run(cfg=cfg):
            return levenberg_marquardt(problem, x0, lower=lo, upper=hi, args=(targets,), config=cfg)

        t0 = time.perf_counter()
        run()
        cold = time.perf_counter() - t0
        seconds, result = _median_time(run, 3)
        row = _lm_row(f"torchcap LM, linear_solver={solver}", seconds, result, lo, hi)
        row["first_call_seconds"] = cold
        row["reason"] = result.reason[0]
        out["rows"].append(row)

    fun, pattern = _scipy_problem_fns(problem, (targets,))
    t0 = time.perf_counter()
    ref = least_squares(
        fun,
        x0[0].numpy(),
        jac_sparsity=pattern,
        bounds=(lo.numpy(), hi.numpy()),
        method="trf",
        tr_solver="lsmr",
    )
    out["scipy"] = {
        "seconds": time.perf_counter() - t0,
        "nfev": int(ref.nfev),
        "njev": int(ref.njev or 0),
        "cost": float(ref.cost),
        "status": int(ref.status),
        "message": ref.message,
    }
    out["linear"] = _linear_solves(problem, x0, (targets,), ("block", "cholesky", "pcg"))
    return out


def _linear_solves(problem, x0, args, solvers, pcg_tols=(1e-2, 1e-8)) -> list[dict[str, Any]]:
    """Time one damped solve at x0 by each solver, with its error against the sparse LU."""
    import numpy as np
    import scipy.sparse as sp
    import scipy.sparse.linalg as spl
    import torch

    from torchcap.solve import LMConfig
    from torchcap.solve.linear import make_linear_solver
    from torchcap.solve.linearization import Evaluator

    cfg = LMConfig()
    ev = Evaluator(problem, x0, cfg)
    ev.resolve_modes(x0, args)
    lin = ev.linearize(x0, args)
    n = problem.num_variables
    scale = lin.diagonal().clamp(min=1e-12)
    lam = torch.full((1,), 1e-3, dtype=x0.dtype)

    def assemble():
        rs, cs, vs = [], [], []
        for pb, jac in zip(ev.blocks, lin.jacobians, strict=True):
            jtj = (jac.transpose(-1, -2) @ jac)[0]
            idx = pb.indices
            rs.append(idx[:, :, None].expand_as(jtj).reshape(-1))
            cs.append(idx[:, None, :].expand_as(jtj).reshape(-1))
            vs.append(jtj.reshape(-1))
        h = sp.csc_matrix(
            (torch.cat(vs).numpy(), (torch.cat(rs).numpy(), torch.cat(cs).numpy())), shape=(n, n)
        )
        gram = ev.gram()
        if gram is not None:
            h = h + sp.csc_matrix(gram.numpy() * (np.abs(gram.numpy()) > 1e-14))
        return (h + sp.diags(lam.item() * scale[0].numpy())).tocsc()

    rhs = -lin.gradient[0].numpy()
    t_asm, a = _median_time(assemble, 3)
    t_lu, lu = _median_time(lambda: spl.splu(a), 3)
    exact = lu.solve(rhs)
    rows = [
        {"solver": "scipy sparse assembly (CSC)", "ms": 1000 * t_asm, "nnz": int(a.nnz)},
        {"solver": "scipy splu (SuperLU) factor + solve", "ms": 1000 * t_lu, "error": 0.0},
    ]
    try:
        from sksparse.cholmod import cholesky as cholmod
    except ImportError:
        rows.append({"solver": "CHOLMOD (scikit-sparse)", "skipped": "scikit-sparse not installed"})
    else:
        t_cm, factor = _median_time(lambda: cholmod(a), 3)
        err = np.linalg.norm(factor(rhs) - exact) / np.linalg.norm(exact)
        rows.append(
            {
                "solver": "CHOLMOD (scikit-sparse) factor + solve",
                "ms": 1000 * t_cm,
                "error": float(err),
            }
        )
    variants: list[dict[str, Any]] = []
    for name in solvers:
        if name != "pcg":
            variants.append({"linear_solver": name})
            continue
        variants += [{"linear_solver": name, "pcg_tol": tol} for tol in pcg_tols]
        variants.append({"linear_solver": name, "pcg_tol": pcg_tols[0], "pcg_products": "autograd"})
    for options in variants:
        name, tol = options["linear_solver"], options.get("pcg_tol")
        solver = make_linear_solver(name, ev, LMConfig.from_dict(options))
        solver.solve(lin, lam, scale, None)
        seconds, sol = _median_time(lambda solver=solver: solver.solve(lin, lam, scale, None), 3)
        step = sol.step[0].numpy()
        err = np.linalg.norm(step - exact) / np.linalg.norm(exact)
        label = f"torchcap {name}" + (f" (pcg_tol={tol:g})" if tol is not None else "")
        if "pcg_products" in options:
            label += ", pcg_products=autograd (jvp / vjp)"
        rows.append({"solver": label, "ms": 1000 * seconds, "error": float(err)})
    return rows


# ----------------------------------------------------------------------------- (c) ARAP
def case_arap() -> dict[str, Any]:
    import torch

    from torchcap.solve import LMConfig, levenberg_marquardt

    dt = torch.float64
    problem, x0, targets = arap_problem(dt)
    out: dict[str, Any] = {"rows": []}
    rss_built = _rss_mib()
    retracted = with_rotation_retraction(problem)
    for pre, tol, retract in (("jacobi", 1e-2, False), ("block_jacobi", 1e-2, False),
                              ("block_jacobi", 1e-8, False), ("block_jacobi", 1e-2, True)):
        cfg = LMConfig(
            max_iterations=ARAP_ITERATIONS, linear_solver="pcg", preconditioner=pre, pcg_tol=tol
        )

        def run(cfg=cfg, p=retracted if retract else problem):
            return levenberg_marquardt(p, x0, args=(targets,), config=cfg)

        t0 = time.perf_counter()
        run()
        cold = time.perf_counter() - t0
        seconds, result = _median_time(run, 3)
        label = f"torchcap LM, pcg, {pre}, pcg_tol={tol:g}"
        if retract:
            label += ", rotations by SO(3) retraction (R <- R exp(delta))"
        row = _lm_row(label, seconds, result)
        row["first_call_seconds"] = cold
        row["reason"] = result.reason[0]
        out["rows"].append(row)
    out["rss_after_build_mib"] = rss_built
    out["peak_rss_mib"] = _rss_mib()
    return out


def case_arap_baselines() -> dict[str, Any]:
    import torch
    from scipy.optimize import least_squares

    problem, x0, targets = arap_problem(torch.float64)
    fun, pattern = _scipy_problem_fns(problem, (targets,))
    t0 = time.perf_counter()
    ref = least_squares(fun, x0[0].numpy(), jac_sparsity=pattern, method="trf", tr_solver="lsmr")
    out = {
        "scipy": {
            "seconds": time.perf_counter() - t0,
            "nfev": int(ref.nfev),
            "njev": int(ref.njev or 0),
            "cost": float(ref.cost),
            "status": int(ref.status),
            "message": ref.message,
        }
    }
    out["linear"] = _linear_solves(problem, x0, (targets,), ("pcg",), pcg_tols=(1e-2, 1e-4, 1e-8))
    out["peak_rss_mib"] = _rss_mib()
    return out


# ----------------------------------------------------------------------------- report
def _machine() -> str:
    import torch

    return machine(f"torch {torch.__version__}, {torch.get_num_threads()} threads")


def _g(v: float) -> str:
    return f"{v:.3g}"


def _row(*cells: object) -> str:
    return "| " + " | ".join(str(c) for c in cells) + " |"


def _timed(row: dict[str, Any], digits: int = 2) -> str:
    return f"{row['seconds']:.{digits}f} (first call {row['first_call_seconds']:.2f})"


def _report_ik(res: dict[str, Any]) -> str:
    ours = res["rows"][0]
    lines = [
        f"### (a) Batched inverse kinematics: {IK_PROBLEMS} problems, "
        "48 residuals x 33 unknowns, bounded",
        "",
        _row(
            "solver",
            "wall time (s)",
            "iterations median / max",
            "final cost median",
            "final cost max",
            "converged",
            "in bounds",
            "time ratio (this / torchcap f64)",
        ),
        "|---|---|---|---|---|---|---|---|",
    ]
    for row in res["rows"]:
        lines.append(
            _row(
                row["solver"],
                _timed(row),
                f"{row['iterations_median']:.0f} / {row['iterations_max']}",
                _g(row["cost_median"]),
                _g(row["cost_max"]),
                f"{row['converged']}/{row['problems']}",
                "yes" if row["in_bounds"] else "NO",
                f"{row['seconds'] / ours['seconds']:.2f}",
            )
        )
    sc = res["scipy"]
    lines.append(
        _row(
            f"scipy least_squares (trf, bounds) looped, on {sc['subset']} random problems, "
            f"time x {IK_PROBLEMS // sc['subset']}",
            f"{sc['seconds']:.0f} ({sc['seconds_subset']:.1f} for {sc['subset']})",
            f"nfev {sc['nfev_median']:.0f} / {sc['nfev_max']}",
            _g(sc["cost_median"]),
            _g(sc["cost_max"]),
            "-",
            "yes",
            f"**{sc['seconds'] / ours['seconds']:.0f}**",
        )
    )
    th = res["theseus"]
    if "skipped" in th:
        lines.append(_row("Theseus LevenbergMarquardt", f"skipped: {th['skipped']}", *[""] * 6))
    else:
        lines.append(
            _row(
                f"Theseus {th['version']} LevenbergMarquardt (vmap autograd; no bounds)",
                f"{th['seconds']:.1f}",
                f"{th['iterations_median']:.0f} / {th['iterations_max']}",
                _g(th["cost_median"]),
                _g(th["cost_max"]),
                "-",
                f"{100 * th['in_bounds_fraction']:.0f}% of problems",
                f"**{th['seconds'] / ours['seconds']:.1f}**",
            )
        )
    lines += [
        "",
        f"On the same {sc['subset']} problems torchcap's median / max final cost is "
        f"{_g(sc['ours_cost_median_subset'])} / {_g(sc['ours_cost_max_subset'])}, scipy's "
        f"{_g(sc['cost_median'])} / {_g(sc['cost_max'])}. The scipy loop gets its Jacobian "
        "cheaply (forward differences, all 33 columns in one batched FK call); its time goes "
        "into trf's many evaluations on these bound-touching, rank-deficient fits (5 of the 27 "
        "angles move no joint). torchcap passes the targets as `args`, so converged problems "
        "leave the batch.",
        "",
        "One Jacobian of the 1000-problem batch, float64 (median of 3):",
        "",
        "| strategy | ms |",
        "|---|---|",
    ]
    for row in res["jacobian"]:
        lines.append(_row(row["strategy"], f"{row['ms']:.1f}"))
    return "\n".join(lines)


def _report_linear(rows: list[dict[str, Any]], title: str) -> list[str]:
    lines = [title, "", "| linear solver | ms | relative error vs splu |", "|---|---|---|"]
    for row in rows:
        if "skipped" in row:
            lines.append(_row(row["solver"], f"skipped: {row['skipped']}", ""))
            continue
        err = row.get("error")
        extra = f"nnz {row['nnz']}" if "nnz" in row else (f"{err:.1e}" if err is not None else "")
        lines.append(_row(row["solver"], f"{row['ms']:.1f}", extra))
    return lines


def _report_window(res: dict[str, Any]) -> str:
    sc = res["scipy"]
    lines = [
        f"### (b) One coupled {WINDOW_FRAMES}-frame window: per-frame IK + DCT null-space "
        f"penalty (K = {WINDOW_DCT_K}), {WINDOW_FRAMES * 33} unknowns, bounded",
        "",
        _row("solver", "wall time (s)", "iterations", "final cost", "stop", "scipy time / this"),
        "|---|---|---|---|---|---|",
    ]
    for row in res["rows"]:
        lines.append(
            _row(
                row["solver"],
                _timed(row, 3),
                row["iterations_max"],
                f"{row['cost_median']:.8g}",
                row["reason"],
                f"{sc['seconds'] / row['seconds']:.1f}",
            )
        )
    lines.append(
        _row(
            "scipy least_squares (trf, lsmr, sparse Jacobian by finite differences, bounds)",
            f"{sc['seconds']:.2f}",
            f"nfev {sc['nfev']}, njev {sc['njev']}",
            f"{sc['cost']:.8g}",
            f"status {sc['status']}",
            "1",
        )
    )
    lines.append("")
    lines += _report_linear(res["linear"], "One damped linear solve at the start (median of 3):")
    return "\n".join(lines)


def _report_arap(res: dict[str, Any], base: dict[str, Any]) -> str:
    sc = base["scipy"]
    best = min(r["seconds"] for r in res["rows"])
    lines = [
        f"### (c) Deformation graph: {ARAP_NODES} nodes, {ARAP_NODES * ARAP_NEIGHBOURS} ARAP "
        f"edges, {ARAP_POINTS} point constraints, {6 * ARAP_NODES} unknowns",
        "",
        _row("solver", "wall time (s)", "iterations", "final cost", "stop", "scipy time / this"),
        "|---|---|---|---|---|---|",
    ]
    for row in res["rows"]:
        lines.append(
            _row(
                row["solver"],
                _timed(row, 3),
                row["iterations_max"],
                f"{row['cost_median']:.8g}",
                row["reason"],
                f"{sc['seconds'] / row['seconds']:.0f}",
            )
        )
    lines.append(
        _row(
            "scipy least_squares (trf, lsmr, sparse Jacobian by finite differences)",
            f"{sc['seconds']:.2f}",
            f"nfev {sc['nfev']}, njev {sc['njev']}",
            f"{sc['cost']:.8g}",
            f"status {sc['status']}",
            "1",
        )
    )
    lines += [
        "",
        f"Peak memory (max RSS of the process): torchcap {res['peak_rss_mib']:.0f} MiB, of which "
        f"{res['rss_after_build_mib']:.0f} MiB after imports and problem set-up; the scipy "
        f"baseline's process (with its linear-solver timings) {base['peak_rss_mib']:.0f} MiB. "
        f"Fastest torchcap solve: {best:.3f} s.",
        "",
    ]
    lines += _report_linear(base["linear"], "One damped linear solve at the start (median of 3):")
    return "\n".join(lines)


def _ms(rows: list[dict[str, Any]], prefix: str) -> str:
    for row in rows:
        if row["solver"].startswith(prefix) and "ms" in row:
            return f"{row['ms']:.0f} ms"
    return "n/a"


def _decisions(results: dict[str, Any]) -> str:
    """The design choices these figures support, with the figures."""
    lines = ["Design choices these figures decide:", ""]
    if "ik" in results:
        jac = {
            r["strategy"].split(":")[0].split(" (")[0]: r["ms"] for r in results["ik"]["jacobian"]
        }
        fwd = jac.get("forward", float("nan"))
        rev = jac.get("reverse", float("nan"))
        per = jac.get("vmap over problems of jacrev", float("nan"))
        lines.append(
            f"- Jacobians: forward mode, one `vmap` over the k basis tangents of a `jvp` of the "
            f"whole batch ({fwd:.0f} ms for 1000 IK problems), not reverse mode ({rev:.0f} ms) "
            f"nor per-problem `jacrev` under `vmap` as Theseus does ({per:.0f} ms). `auto` picks "
            "reverse only where a row has more variables than residuals (the graph's rows)."
        )
    if "window" in results:
        rows = results["window"]["linear"]
        lines.append(
            "- Structured window solve: Woodbury / Schur complement on the block-diagonal "
            f"per-frame blocks ({_ms(rows, 'torchcap block')} per solve at 1650 unknowns) over "
            f"dense batched Cholesky ({_ms(rows, 'torchcap cholesky')}), scipy SuperLU "
            f"({_ms(rows, 'scipy splu')} plus {_ms(rows, 'scipy sparse assembly')} assembly) and "
            f"CHOLMOD ({_ms(rows, 'CHOLMOD')}); `linear_solver='block'`."
        )
    if "arap-baselines" in results:
        rows = results["arap-baselines"]["linear"]
        lines.append(
            f"- Deformation graph: PCG ({_ms(rows, 'torchcap pcg (pcg_tol=0.01)')} at "
            f"pcg_tol=1e-2, {_ms(rows, 'torchcap pcg (pcg_tol=1e-08)')} at 1e-8) beats scipy's "
            f"sparse direct solvers at 6000 unknowns (SuperLU {_ms(rows, 'scipy splu')}, "
            f"CHOLMOD {_ms(rows, 'CHOLMOD')}, plus {_ms(rows, 'scipy sparse assembly')} "
            "assembly), so no sparse direct solver is kept. The default `pcg_tol=1e-2` "
            "(an inexact Newton step) reaches the same final cost as 1e-8 in less time, "
            "table (c). Products `J^T J v` go through the stored per-row Jacobian blocks "
            f"({_ms(rows, 'torchcap pcg (pcg_tol=0.01)')} per solve) rather than "
            f"`torch.func.jvp` / `vjp` ({_ms(rows, 'torchcap pcg (pcg_tol=0.01), pcg_products')}"
            ", kept as `pcg_products='autograd'`); neither forms `J^T J`."
        )
    return "\n".join(lines) if len(lines) > 2 else ""


def _run_case(name: str, subset: int) -> dict[str, Any]:
    cmd = [sys.executable, __file__, "--case", name, "--scipy-subset", str(subset)]
    out = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if out.returncode != 0:
        raise RuntimeError(f"case {name} failed:\n{out.stderr[-4000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--cases", default=",".join(CASES), help="comma-separated subset of ik,window,arap"
    )
    parser.add_argument(
        "--scipy-subset", type=int, default=20, help="IK problems solved by the scipy loop"
    )
    parser.add_argument("--write", action="store_true", help="update BENCHMARKS.md")
    parser.add_argument("--case", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.case:
        fn = {
            "ik": lambda: case_ik(args.scipy_subset),
            "window": case_window,
            "arap": case_arap,
            "arap-baselines": case_arap_baselines,
        }[args.case]
        print(json.dumps(fn()))
        return 0
    cases = [c.strip() for c in args.cases.split(",") if c.strip()]
    load_before = os.getloadavg()
    t_start = time.perf_counter()
    parts, results = [], {}
    for case in cases:
        if case == "ik":
            results["ik"] = _run_case("ik", args.scipy_subset)
            parts.append(_report_ik(results["ik"]))
        elif case == "window":
            results["window"] = _run_case("window", args.scipy_subset)
            parts.append(_report_window(results["window"]))
        elif case == "arap":
            results["arap"] = _run_case("arap", 0)
            results["arap-baselines"] = _run_case("arap-baselines", 0)
            parts.append(_report_arap(results["arap"], results["arap-baselines"]))
        else:
            parser.error(f"unknown case {case!r}; valid cases: {', '.join(CASES)}")
        print(parts[-1] + "\n", flush=True)
    decisions = _decisions(results)
    if decisions:
        parts.insert(0, decisions)
        print(decisions + "\n")
    load_after = os.getloadavg()
    command = (
        f"python tools/bench_solver.py --cases {','.join(cases)} --scipy-subset {args.scipy_subset}"
    )
    header = (
        f"Machine: {_machine()}.  \nCommand: `{command}`, {datetime.date.today()}, "
        f"{time.perf_counter() - t_start:.0f} s in all.  \n"
        f"Load average (1 min) {load_before[0]:.1f} before and {load_after[0]:.1f} after the run "
        f"(2 means both cores busy with other work).  \n"
        "float64 unless stated; torchcap wall times are warm medians of 3 (the Theseus and "
        'scipy baselines run once); "first call" is a cold call, with torch.func\'s one-off '
        "set-up in the process's first solve. Targets (issue 3): (a) >= 20x faster "
        "than scipy looped and >= 2x faster than Theseus with median final cost no worse; "
        "(b) converged in <= 0.5 s; (c) <= 10 iterations in <= 1 s with peak memory <= 500 MB."
    )
    print(header)
    if args.write:
        title = "## Least-squares engine (`tools/bench_solver.py`)"
        bench = write_section("bench_solver", title, f"{header}\n\n" + "\n\n".join(parts))
        print(f"wrote {bench}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
