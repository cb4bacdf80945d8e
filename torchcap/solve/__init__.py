"""Least-squares engine: batched Gauss-Newton / Levenberg-Marquardt with autograd Jacobians.

Every stage of torchcap is a non-linear least-squares problem solved here.

* :func:`levenberg_marquardt` / :func:`gauss_newton`: the entry points, for
  ``residual_fn (B, N) -> (B, M)`` or a structured :class:`Problem`.
* :class:`Problem`: :class:`ResidualBlock` s over subsets of the variables (with
  square-root weights and robust kernels :class:`Huber`, :class:`Cauchy`) and
  linear terms (:class:`LinearResidual`, :class:`SubspaceResidual`,
  :class:`SparseLinearResidual`), and :class:`Retraction` s for variables on a
  manifold (:func:`so3_retraction`: rotations updated by ``R <- R exp(delta)``).
* :class:`LMConfig`: options; linear solvers ``cholesky``, ``block``, ``pcg``.
* :class:`LMResult`: solution, cost, per-problem :class:`Status` and history.
* :func:`check_jacobians`: autograd against central finite differences.

Example:
    >>> import torch
    >>> x0 = torch.tensor([[-1.2, 1.0]], dtype=torch.float64)
    >>> rosenbrock = lambda x: torch.stack([10 * (x[:, 1] - x[:, 0] ** 2), 1 - x[:, 0]], -1)
    >>> result = levenberg_marquardt(rosenbrock, x0)
    >>> result.status[0].value, [round(v, 6) for v in result.x[0].tolist()]
    ('converged', [1.0, 1.0])
"""

from torchcap.solve.config import LMConfig, lm_config
from torchcap.solve.jacobians import JacobianCheck, check_jacobians
from torchcap.solve.kernels import Cauchy, Huber, RobustKernel
from torchcap.solve.lm import gauss_newton, levenberg_marquardt
from torchcap.solve.manifold import Retraction, so3_retraction, so3_right_jacobian_inverse
from torchcap.solve.problem import (
    LinearResidual,
    Problem,
    ResidualBlock,
    SparseLinearResidual,
    SubspaceResidual,
    dense_problem,
)
from torchcap.solve.result import LMResult, Status

__all__ = [
    "Cauchy",
    "Huber",
    "JacobianCheck",
    "LMConfig",
    "lm_config",
    "LMResult",
    "LinearResidual",
    "Problem",
    "ResidualBlock",
    "Retraction",
    "RobustKernel",
    "SparseLinearResidual",
    "Status",
    "SubspaceResidual",
    "check_jacobians",
    "dense_problem",
    "gauss_newton",
    "levenberg_marquardt",
    "so3_retraction",
    "so3_right_jacobian_inverse",
]
