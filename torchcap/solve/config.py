"""Options of the least-squares engine: one frozen dataclass that rejects unknown keys."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

from torchcap.config import SolverConfig, _build
from torchcap.errors import ConfigError
from torchcap.solve.options import resolve_choice

LINEAR_SOLVERS: tuple[str, ...] = ("cholesky", "block", "pcg")
"""Valid ``LMConfig.linear_solver`` values (see :mod:`torchcap.solve.linear`)."""

JACOBIAN_MODES: tuple[str, ...] = ("auto", "forward", "reverse")
"""Valid ``LMConfig.jacobian`` values (see :mod:`torchcap.solve.jacobians`)."""

DAMPING_RULES: tuple[str, ...] = ("nielsen", "none")
"""Valid ``LMConfig.damping`` values: Nielsen's adaptive rule, or fixed (Gauss-Newton)."""

PRECONDITIONERS: tuple[str, ...] = ("block_jacobi", "jacobi", "none")
"""Valid ``LMConfig.preconditioner`` values for the ``pcg`` linear solver."""

PCG_PRODUCTS: tuple[str, ...] = ("jacobian", "autograd")
"""Valid ``LMConfig.pcg_products``: ``J v`` from the stored Jacobian blocks, or jvp/vjp."""


@dataclass(frozen=True)
class LMConfig:
    """Levenberg-Marquardt / Gauss-Newton options.

    The defaults of the stopping rules and of the damping match
    :class:`torchcap.config.SolverConfig`, so ``LMConfig.from_dict(
    dataclasses.asdict(config.solver))`` carries a pipeline configuration over.

    Attributes:
        max_iterations: Cap on iterations (one linearisation and one trial step
            each) per problem.
        ftol: Stop when both the actual and the predicted relative decrease of the
            cost in one step are at most ``ftol`` (MINPACK's rule).
        gtol: Stop when the largest cosine between the residual and a Jacobian
            column, over the variables not held at a bound, is at most ``gtol``.
        xtol: Stop when the step satisfies ``|dx| <= xtol * (xtol + |x|)``.
            ``ftol``, ``gtol`` and ``xtol`` below the machine epsilon of the solve's
            dtype act as that epsilon.
        cost_tol: Stop when the cost is at most this (absolute); ``0`` stops only at
            an exact zero. Useful in float32, where a zero-residual fit ends in
            rounding noise.
        initial_damping: Starting damping ``lambda`` of the Marquardt-scaled system
            ``(J^T J + lambda diag(J^T J)) dx = -J^T r``; dimensionless.
        damping: ``"nielsen"`` (adaptive, with gain-ratio acceptance) or ``"none"``
            (``lambda`` held at ``initial_damping``, every finite step accepted;
            with ``initial_damping=0`` this is Gauss-Newton).
        max_damping: A problem whose damping exceeds this without an acceptable step
            stops with status ``failed``.
        linear_solver: ``"cholesky"`` (dense, batched), ``"block"`` (block-diagonal
            plus linear coupling, Woodbury / Schur complement) or ``"pcg"``
            (matrix-free preconditioned conjugate gradients).
        jacobian: ``"forward"`` (jvp per variable), ``"reverse"`` (vjp per residual)
            or ``"auto"`` (forward when a block has no more variables than residuals).
        pcg_max_iterations: Cap on conjugate-gradient iterations per linear solve.
        pcg_tol: Relative residual ``|b - A x| / |b|`` at which CG stops.
        preconditioner: ``"block_jacobi"``, ``"jacobi"`` or ``"none"`` (``pcg`` only).
        pcg_products: ``"jacobian"`` (products with the stored Jacobian blocks) or
            ``"autograd"`` (``torch.func.jvp`` / ``vjp`` of the residual functions).
    """

    max_iterations: int = 100
    ftol: float = 1e-6
    gtol: float = 1e-8
    xtol: float = 1e-8
    cost_tol: float = 0.0
    initial_damping: float = 1e-3
    damping: str = "nielsen"
    max_damping: float = 1e16
    linear_solver: str = "cholesky"
    jacobian: str = "auto"
    pcg_max_iterations: int = 200
    pcg_tol: float = 1e-2
    preconditioner: str = "block_jacobi"
    pcg_products: str = "jacobian"

    def __post_init__(self) -> None:
        resolve_choice(self.damping, DAMPING_RULES, "damping")
        resolve_choice(self.linear_solver, LINEAR_SOLVERS, "linear_solver")
        resolve_choice(self.jacobian, JACOBIAN_MODES, "jacobian")
        resolve_choice(self.preconditioner, PRECONDITIONERS, "preconditioner")
        resolve_choice(self.pcg_products, PCG_PRODUCTS, "pcg_products")
        for name in ("max_iterations", "pcg_max_iterations"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ConfigError(f"{name} must be a positive integer, got {value!r}")
        for name in (
            "ftol",
            "gtol",
            "xtol",
            "cost_tol",
            "initial_damping",
            "pcg_tol",
            "max_damping",
        ):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ConfigError(f"{name} must be a number, got {value!r}")
            if not (math.isfinite(value) and value >= 0.0):
                raise ConfigError(f"{name} must be a finite number >= 0, got {value!r}")
        if self.damping == "nielsen" and self.initial_damping <= 0.0:
            raise ConfigError(
                "initial_damping must be > 0 with damping='nielsen'; "
                "use damping='none' with initial_damping=0 for Gauss-Newton"
            )
        if self.max_damping <= self.initial_damping:
            raise ConfigError("max_damping must be larger than initial_damping")

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], base: LMConfig | None = None) -> LMConfig:
        """Build a config from a mapping, rejecting unknown keys.

        Args:
            data: Option names and values; values are converted to the declared
                types as in :func:`torchcap.config.load_config`.
            base: Config whose values fill the keys absent from ``data``
                (default: the defaults).

        Returns:
            A validated :class:`LMConfig`.

        Raises:
            ConfigError: On an unknown key (the message lists the valid ones) or a
                bad value.

        Example:
            >>> LMConfig.from_dict({"max_iterations": 20}).max_iterations
            20
        """
        if not isinstance(data, Mapping):
            raise ConfigError(f"solver options must be a mapping, got {type(data).__name__}")
        merged: dict[str, Any] = {} if base is None else dataclasses.asdict(base)
        valid = [f.name for f in fields(cls)]
        for key in data:
            if key not in valid:
                raise ConfigError(
                    f"unknown solver option {key!r}; valid options: {', '.join(valid)}"
                )
        merged.update(data)
        return _build(cls, merged, "solver")


def resolve_config(config: LMConfig | Mapping[str, Any] | None) -> LMConfig:
    """Accept an :class:`LMConfig`, a mapping of options or ``None`` (the defaults).

    Raises:
        ConfigError: On unknown keys or bad values.
    """
    if config is None:
        return LMConfig()
    if isinstance(config, LMConfig):
        return config
    return LMConfig.from_dict(config)


def lm_config(solver: SolverConfig | None = None, **stage: Any) -> LMConfig:
    """The LM options of one stage: the ``solver`` section's defaults, then the stage's own.

    Args:
        solver: The pipeline's :class:`~torchcap.config.SolverConfig` (``None``: defaults).
        **stage: The stage's options (``max_iterations``, ``ftol``, ``linear_solver``, ...),
            which take precedence.

    Returns:
        A validated :class:`LMConfig`.

    Raises:
        ConfigError: On an unknown option or a bad value.

    Example:
        >>> from torchcap.config import SolverConfig
        >>> cfg = lm_config(SolverConfig(xtol=1e-6), ftol=1e-3)
        >>> cfg.xtol, cfg.ftol
        (1e-06, 0.001)
    """
    base = dataclasses.asdict(solver if solver is not None else SolverConfig())
    base.pop("reference_px_per_m")  # how the stages weigh pixels, not an LM option
    return LMConfig.from_dict({**base, **stage})
