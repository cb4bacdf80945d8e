from __future__ import annotations

import numpy as np
import pytest

from torchcap.errors import ConfigError
from torchcap.io.axes import FRAMES, from_body, resolve_frame, to_body, unit_scale


def test_y_up_is_x_minus_y_minus_z() -> None:
    p = np.array([[1.0, 2.0, 3.0]])
    np.testing.assert_allclose(to_body(p, "y_up"), [[1.0, -2.0, -3.0]])


def test_z_up_maps_up_front_left() -> None:
    up, front, left = np.eye(3)[2], -np.eye(3)[1], np.eye(3)[0]
    np.testing.assert_allclose(to_body(up, "z_up"), [0, -1, 0], atol=1e-12)  # body +y is down
    np.testing.assert_allclose(to_body(front, "z_up"), [0, 0, -1], atol=1e-12)  # actor faces -z
    np.testing.assert_allclose(to_body(left, "z_up"), [1, 0, 0], atol=1e-12)


def test_body_is_identity_and_scale_applies() -> None:
    p = np.array([[1.0, 2.0, 3.0]])
    np.testing.assert_allclose(to_body(p, "body", 0.01), p * 0.01)


@pytest.mark.parametrize("name", sorted(FRAMES))
def test_frames_are_rotations_and_round_trip(name: str) -> None:
    rot = FRAMES[name].rotation
    np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(rot) == pytest.approx(1.0)
    p = np.random.default_rng(0).normal(size=(5, 3))
    np.testing.assert_allclose(from_body(to_body(p, name, 0.1), name, 0.1), p, atol=1e-12)


def test_resolve_frame_lists_choices() -> None:
    assert resolve_frame("Y_UP").name == "y_up"
    with pytest.raises(ConfigError, match="unknown frame 'x_up'; valid frames: y_up, z_up, body"):
        resolve_frame("x_up")


def test_units() -> None:
    assert unit_scale("cm") == 0.01
    assert unit_scale("dm") == 0.1
    with pytest.raises(ConfigError, match="valid units: m, dm, cm, mm"):
        unit_scale("inch")
