"""The public API of torchcap.solve is a contract: renaming anything must be deliberate."""

import torchcap.solve

EXPECTED = {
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
    "so3_retraction",
    "so3_right_jacobian_inverse",
    "check_jacobians",
    "dense_problem",
    "gauss_newton",
    "levenberg_marquardt",
}


def test_solve_api():
    assert set(torchcap.solve.__all__) == EXPECTED
    for name in EXPECTED:
        assert hasattr(torchcap.solve, name)


def test_result_members():
    fields = set(torchcap.solve.LMResult.__dataclass_fields__)
    assert {"x", "cost", "iterations", "status", "reason", "cost_history"} <= fields
    assert {s.value for s in torchcap.solve.Status} == {"converged", "max_iterations", "failed"}
