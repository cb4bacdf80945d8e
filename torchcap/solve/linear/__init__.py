"""Linear solvers for the damped normal equations, behind one interface.

Each solves, per problem ``b`` of the batch,
``(J^T J + diag(lambda_b * scale_b)) dx_b = -J^T r_b`` over the free variables
(the others get ``dx = 0``), given a :class:`~torchcap.solve.linearization.Linearization`.
A factorisation that fails (not positive definite, NaN) is retried with more
damping; the damping actually used is returned so that the outer loop keeps it.

* ``cholesky``: dense batched Cholesky, ``(B, N, N)``; the default for small problems.
* ``block``: block-diagonal ``J^T J`` (``block_size`` variables per block, e.g. one
  frame) plus the constant ``J^T J`` of linear terms; Woodbury / Schur complement
  when those are a scaled identity plus a low-rank matrix
  (:class:`~torchcap.solve.problem.SubspaceResidual`), a block-banded Cholesky
  (:mod:`~torchcap.solve.linear.banded`) when they couple nearby blocks only
  (a :class:`~torchcap.solve.problem.SparseLinearResidual` such as second
  differences between frames), dense Cholesky otherwise.
* ``pcg``: matrix-free preconditioned conjugate gradients.
"""

from __future__ import annotations

from torchcap.solve.config import LINEAR_SOLVERS, LMConfig
from torchcap.solve.linear.base import LinearSolution, LinearSolver
from torchcap.solve.linear.block import BlockSolver
from torchcap.solve.linear.cholesky import CholeskySolver
from torchcap.solve.linear.pcg import PCGSolver
from torchcap.solve.linearization import Evaluator
from torchcap.solve.options import resolve_choice

_SOLVERS: dict[str, type[LinearSolver]] = {
    "cholesky": CholeskySolver,
    "block": BlockSolver,
    "pcg": PCGSolver,
}


def make_linear_solver(name: str, evaluator: Evaluator, config: LMConfig) -> LinearSolver:
    """The linear solver called ``name`` for a prepared problem.

    Raises:
        ConfigError: If ``name`` is unknown (listing the valid ones) or the problem
            lacks the structure the solver needs.
    """
    return _SOLVERS[resolve_choice(name, LINEAR_SOLVERS, "linear_solver")](evaluator, config)


__all__ = [
    "BlockSolver",
    "CholeskySolver",
    "LinearSolution",
    "LinearSolver",
    "PCGSolver",
    "make_linear_solver",
]
