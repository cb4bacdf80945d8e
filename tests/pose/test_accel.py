"""The acceleration term of the refinement: second differences, sparse, frame-major."""

import numpy as np
import pytest
import torch

from torchcap.errors import ConfigError
from torchcap.pose.accel import accel_penalty, second_difference


def test_second_difference_matches_numpy() -> None:
    rng = np.random.default_rng(0)
    n, b = 7, 3
    x = rng.normal(size=(n, b))
    d = second_difference(n, b)
    assert d.shape == ((n - 2) * b, n * b) and d.layout == torch.sparse_coo
    got = (d.to_dense() @ torch.from_numpy(x.reshape(-1))).reshape(n - 2, b).numpy()
    np.testing.assert_allclose(got, np.diff(x, n=2, axis=0), atol=1e-12)


def test_a_straight_trajectory_costs_nothing_and_a_bend_does() -> None:
    n, b = 6, 2
    (term,) = accel_penalty(n, 30.0, b)
    t = torch.arange(n, dtype=torch.float64)
    line = torch.stack([2.0 * t + 1.0, -t], 1).reshape(1, -1)
    assert float(term.residual(line).abs().max()) < 1e-12
    bent = line.clone()
    bent[0, 2 * b] += 1.0  # frame 2, first variable, one unit off the line
    r = term.residual(bent)
    # the unit bump shows in three second differences: 1, -2, 1, weighted sqrt(30 / n)
    np.testing.assert_allclose(float((r ** 2).sum()), 30.0 / n * 6.0, rtol=1e-12)


def test_off_or_too_short_is_no_term_and_bad_sizes_say_why() -> None:
    assert accel_penalty(10, 0.0, 33) == [] and accel_penalty(2, 30.0, 33) == []
    with pytest.raises(ConfigError, match="n >= 3"):
        second_difference(2, 33)
    with pytest.raises(ConfigError, match="block >= 1"):
        second_difference(5, 0)
