"""Cloth motion: region, size, smoothness and the spring dynamics."""

from __future__ import annotations

import math

import pytest
import torch

from torchcap.errors import ConfigError
from torchcap.motion.procedural import procedural_motion
from torchcap.rig.joints import JOINT_INDEX, NUM_JOINTS
from torchcap.rig.template import Template
from torchcap.synth.cloth import (
    LOOSE_INFLATE_M,
    SPRING_DAMPING,
    SPRING_HZ,
    cloth_offsets,
    saturate,
    spring_lag,
)

FPS = 30.0


@pytest.fixture(scope="module")
def template() -> Template:
    return Template.default()


@pytest.fixture(scope="module")
def walk() -> torch.Tensor:
    params = procedural_motion(24, FPS, "walk")
    params[:, 2] = torch.linspace(0.0, -1.2, 24)  # walk forward, so the shirt lags
    return params


def _dominant(template: Template, *names: str) -> torch.Tensor:
    dense = template.skin_weights.to_dense(NUM_JOINTS)
    top = dense.argmax(1)
    return torch.isin(top, torch.tensor([JOINT_INDEX[n] for n in names]))


def test_none_is_zero(template: Template, walk: torch.Tensor) -> None:
    off = cloth_offsets(template, walk, FPS, "none")
    assert off.shape == (24, template.num_vertices, 3)
    assert bool((off == 0).all())


def test_unknown_level(template: Template, walk: torch.Tensor) -> None:
    with pytest.raises(ConfigError, match="unknown cloth level 'wet'.*none, loose, skirt"):
        cloth_offsets(template, walk, FPS, "wet")


def test_loose_shirt_is_centimetres_on_the_torso_only(template: Template,
                                                      walk: torch.Tensor) -> None:
    off = cloth_offsets(template, walk, FPS, "loose").norm(dim=-1)
    torso = _dominant(template, "spine")
    head_feet = _dominant(template, "head", "left_ankle", "right_ankle", "left_knee")
    assert float(off[:, torso].amax()) >= LOOSE_INFLATE_M  # at least the stand-off
    assert float(off.amax()) < 0.06  # centimetres, not decimetres
    assert float(off[:, head_feet].amax()) < 3e-3
    # smooth in time: no frame-to-frame jump above a few millimetres
    step = cloth_offsets(template, walk, FPS, "loose").diff(dim=0).norm(dim=-1)
    assert float(step.amax()) < 0.01


def test_skirt_moves_the_thighs_not_the_arms(template: Template, walk: torch.Tensor) -> None:
    off = cloth_offsets(template, walk, FPS, "skirt").norm(dim=-1)
    thighs = _dominant(template, "left_hip", "right_hip")
    arms = _dominant(template, "left_elbow", "right_elbow", "head")
    assert float(off[:, thighs].amax()) > 0.03
    assert float(off[:, arms].amax()) < 1e-3


def test_deterministic_and_seeded(template: Template, walk: torch.Tensor) -> None:
    a = cloth_offsets(template, walk, FPS, "loose", seed=1)
    b = cloth_offsets(template, walk, FPS, "loose", seed=1)
    c = cloth_offsets(template, walk, FPS, "loose", seed=2)
    assert torch.equal(a, b)
    assert not torch.equal(a, c)


def test_spring_follows_constant_velocity_and_lags_acceleration() -> None:
    still = torch.zeros(20, 3, dtype=torch.float64)
    assert bool((spring_lag(still, FPS) == 0).all())
    t = torch.arange(400, dtype=torch.float64)[:, None] / FPS
    v = torch.tensor([0.5, 0.0, -0.2], dtype=torch.float64)
    lag = spring_lag(t * v, FPS)
    torch.testing.assert_close(lag, torch.zeros_like(lag), atol=1e-9, rtol=0)
    # constant acceleration alpha: the lag settles to -alpha / omega^2
    alpha = torch.tensor([0.0, 1.5, 0.0], dtype=torch.float64)
    lag = spring_lag(0.5 * t * t * alpha, FPS)
    omega = 2 * math.pi * SPRING_HZ
    torch.testing.assert_close(lag[-1], -alpha / omega**2, atol=1e-6, rtol=0.05)
    assert SPRING_DAMPING > 0


def test_saturate() -> None:
    small = torch.tensor([[1e-4, 0.0, 0.0]])
    torch.testing.assert_close(saturate(small, 0.05), small, atol=1e-9, rtol=1e-5)
    big = torch.tensor([[10.0, 0.0, 0.0]])
    assert 0.049 < float(saturate(big, 0.05).norm()) < 0.05
