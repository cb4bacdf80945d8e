"""Solver options: one frozen dataclass, unknown keys rejected with the valid ones listed."""

from __future__ import annotations

import dataclasses

import pytest

from torchcap.config import load_config
from torchcap.errors import ConfigError
from torchcap.solve import LMConfig, levenberg_marquardt
from torchcap.solve.config import LINEAR_SOLVERS, lm_config
from torchcap.solve.options import resolve_choice


def test_defaults_match_pipeline_solver_section():
    """The section's LM options are LMConfig's defaults; lm_config leaves out the one key that
    is not an LM option (how the stages weigh pixel residuals)."""
    solver = load_config().solver
    lm_keys = [f.name for f in dataclasses.fields(solver) if f.name != "reference_px_per_m"]
    cfg = LMConfig.from_dict({k: getattr(solver, k) for k in lm_keys})
    for name in lm_keys:
        assert getattr(cfg, name) == getattr(solver, name) == getattr(lm_config(solver), name)
    assert not hasattr(cfg, "reference_px_per_m")


def test_unknown_key_lists_valid_ones():
    with pytest.raises(
        ConfigError, match=r"unknown solver option 'ftoll'; valid options: max_iterations, ftol"
    ):
        LMConfig.from_dict({"ftoll": 1e-6})
    with pytest.raises(ConfigError, match="unknown solver option"):
        levenberg_marquardt(lambda x: x, __import__("torch").zeros(1, 1), config={"maxiter": 3})


def test_values_are_converted_and_checked():
    assert LMConfig.from_dict({"max_iterations": 5.0}).max_iterations == 5
    with pytest.raises(ConfigError, match="max_iterations must be an integer"):
        LMConfig.from_dict({"max_iterations": 2.5})
    with pytest.raises(ConfigError, match="ftol must be a finite number >= 0"):
        LMConfig(ftol=-1.0)
    with pytest.raises(ConfigError, match="initial_damping must be > 0 with damping='nielsen'"):
        LMConfig(initial_damping=0.0)
    assert LMConfig(damping="none", initial_damping=0.0).initial_damping == 0.0


def test_options_resolver_lists_choices():
    with pytest.raises(
        ConfigError, match="unknown linear_solver 'lu'; valid choices: cholesky, block, pcg"
    ):
        LMConfig(linear_solver="lu")
    with pytest.raises(ConfigError, match="valid choices: auto, forward, reverse"):
        LMConfig(jacobian="central")
    with pytest.raises(ConfigError, match="valid choices: block_jacobi, jacobi, none"):
        LMConfig(preconditioner="ilu")
    assert resolve_choice("block", LINEAR_SOLVERS, "linear_solver") == "block"


def test_config_is_frozen_and_based():
    cfg = LMConfig()
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.ftol = 1.0  # type: ignore[misc]
    based = LMConfig.from_dict({"ftol": 1e-3}, base=LMConfig(max_iterations=7))
    assert (based.ftol, based.max_iterations) == (1e-3, 7)
    with pytest.raises(ConfigError, match="must be a mapping"):
        LMConfig.from_dict([("ftol", 1.0)])  # type: ignore[arg-type]
