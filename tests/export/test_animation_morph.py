"""The exported skeleton animation and the surface's morph targets."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from torchcap.errors import ConfigError, RigError, ShapeError
from torchcap.export.animation import (
    BODY_TO_YUP,
    continuous_quaternions,
    joint_animation,
    matrix_to_quaternion_xyzw,
)
from torchcap.export.morph import (
    compress_offsets,
    compression_error,
    skinning_blend,
    surface_morph,
    surface_offsets,
)
from torchcap.export.world import apply
from torchcap.rig.joints import NUM_PARAMS, PARENTS
from torchcap.rig.template import Template


def _random_world(seed: int = 0) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = Rotation.random(random_state=seed).as_matrix()
    m[:3, 3] = [0.3, 1.2, -0.4]
    return m


def _params(n: int, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    p = 0.3 * torch.randn(n, NUM_PARAMS, generator=g, dtype=torch.float64)
    p[:, 2] += 3.0
    return p


def _posed_rig(template: Template, n: int, seed: int) -> tuple:
    """A random motion's animation, the exported rest mesh, the skin and the posed surface."""
    params = _params(n, seed=seed)
    world = _random_world(seed)
    anim = joint_animation(template, params, world)
    rest = template.vertices.detach().double().numpy() @ BODY_TO_YUP.T
    idx = template.skinning.skin_indices.numpy()
    w = template.skinning.skin_weights.double().numpy()
    posed = apply(world, template.pose(params.to(template.vertices.dtype)).detach().numpy())
    return anim, rest, idx, w, posed


@pytest.fixture(scope="module")
def template() -> Template:
    return Template.default()


@pytest.fixture(scope="module")
def bent_template(template: Template) -> Template:
    """The default template modelled in a non-zero bind pose (an A-pose-like mesh)."""
    arrays = template.to_arrays()
    bind = np.zeros(NUM_PARAMS)
    bind[6:] = 0.2 * np.random.default_rng(3).standard_normal(NUM_PARAMS - 6)
    posed = template.pose(torch.as_tensor(bind, dtype=template.vertices.dtype)[None])[0]
    arrays["vertices"] = posed.detach().numpy()
    arrays["bind_params"] = bind
    return Template.from_arrays(arrays)


def test_quaternions_match_scipy() -> None:
    rots = Rotation.random(50, random_state=1)
    q = matrix_to_quaternion_xyzw(rots.as_matrix())
    ref = rots.as_quat()  # (x, y, z, w)
    ref = np.where(ref[:, 3:4] < 0, -ref, ref)
    np.testing.assert_allclose(q, ref, atol=1e-12)
    np.testing.assert_allclose(matrix_to_quaternion_xyzw(np.diag([1.0, -1.0, -1.0])),
                               [1.0, 0.0, 0.0, 0.0], atol=1e-12)  # 180 degrees: w = 0


def test_continuous_quaternions_flip_signs_only() -> None:
    q = np.array([[0.0, 0.0, 0.1, 0.995], [0.0, 0.0, -0.2, -0.98], [0.0, 0.0, 0.3, 0.954]])
    out = continuous_quaternions(q)
    assert ((out[1:] * out[:-1]).sum(-1) > 0).all()
    np.testing.assert_allclose(np.abs(out), np.abs(q))


@pytest.mark.parametrize("which", ["template", "bent_template"])
def test_animation_reproduces_fk_and_lbs_in_the_world(which: str,
                                                      request: pytest.FixtureRequest) -> None:
    t: Template = request.getfixturevalue(which)
    params = _params(4)
    world = _random_world()
    anim = joint_animation(t, params, world)
    joints = t.skeleton(params.to(t.vertices.dtype)).joints.detach().double().numpy()
    np.testing.assert_allclose(anim.world[..., :3, 3], apply(world, joints), atol=1e-5)
    # local translations are the rest skeleton's but for the root
    np.testing.assert_allclose(anim.translations[:, 1:],
                               np.broadcast_to(anim.rest_offsets[1:], (4, 15, 3)), atol=1e-5)
    # composing the local transforms along the hierarchy gives the world transforms back
    local = np.tile(np.eye(4), (4, 16, 1, 1))
    local[..., :3, :3] = Rotation.from_quat(anim.rotations.reshape(-1, 4)).as_matrix().reshape(
        4, 16, 3, 3)
    local[..., :3, 3] = anim.translations
    comp = local.copy()
    for j in range(1, 16):
        comp[:, j] = comp[:, PARENTS[j]] @ local[:, j]
    np.testing.assert_allclose(comp, anim.world, atol=1e-9)
    # skinning the exported mesh reproduces torchcap's LBS
    rest = t.vertices.detach().double().numpy() @ BODY_TO_YUP.T
    blend = skinning_blend(anim, t.skinning.skin_indices.numpy(),
                           t.skinning.skin_weights.double().numpy())
    skinned = (blend[..., :3] @ rest[None, :, :, None])[..., 0] + blend[..., 3]
    posed = t.pose(params.to(t.vertices.dtype)).detach().double().numpy()
    np.testing.assert_allclose(skinned, apply(world, posed), atol=1e-5)
    assert t.skeleton.rest_joints.dtype == t.vertices.dtype  # the template was not converted


def test_animation_bad_inputs(template: Template) -> None:
    with pytest.raises(ShapeError, match=r"\(N, 33\)"):
        joint_animation(template, torch.zeros(3, 30), np.eye(4))
    bad = torch.zeros(2, NUM_PARAMS)
    bad[1, 0] = float("nan")
    with pytest.raises(ShapeError, match="NaN"):
        joint_animation(template, bad, np.eye(4))
    with pytest.raises(ShapeError, match=r"\(4, 4\)"):
        joint_animation(template, torch.zeros(2, NUM_PARAMS), np.eye(3))

    class NoRig:
        skeleton = None

    with pytest.raises(RigError, match="no rig"):
        joint_animation(NoRig(), torch.zeros(2, NUM_PARAMS), np.eye(4))  # type: ignore[arg-type]


def test_offsets_skin_exactly_onto_the_surface(template: Template) -> None:
    anim, rest, idx, w, posed = _posed_rig(template, 3, seed=2)
    blend = skinning_blend(anim, idx, w)
    target = posed + 0.01 * np.random.default_rng(0).standard_normal(posed.shape)
    d = surface_offsets(target, rest, blend)
    back = (blend[..., :3] @ (rest + d)[..., None])[..., 0] + blend[..., 3]
    np.testing.assert_allclose(back, target, atol=1e-9)
    with pytest.raises(ShapeError, match="do not agree"):
        surface_offsets(target[:, :5], rest, blend)


def test_compression_weights_in_unit_range_and_error_falls_with_more_targets() -> None:
    rng = np.random.default_rng(0)
    n, v = 20, 50
    basis = rng.standard_normal((4, v, 3))
    coef = rng.standard_normal((n, 4))
    d = np.einsum("nk,kvc->nvc", coef, basis) + 0.001 * rng.standard_normal((n, v, 3))
    errs = []
    for k in (1, 3, 5, 8):
        m = compress_offsets(d, k)
        assert m.count == k and m.names[0] == "offset" and len(m.names) == k
        assert m.weights.shape == (n, k) and m.weights.dtype == np.float32
        assert (m.weights >= 0).all() and (m.weights <= 1).all()
        np.testing.assert_array_equal(m.weights[:, 0], 1.0)
        errs.append(float(np.abs(m.reconstruct() - d).max()))
    assert errs[0] > errs[1] > errs[2] > errs[3]
    assert errs[2] < 0.01  # 4 components + the mean capture the data
    exact = compress_offsets(d, n + 5)  # at least the rank: exact
    assert exact.count == n
    np.testing.assert_allclose(exact.reconstruct(), d, atol=1e-4)


def test_compression_bad_inputs() -> None:
    with pytest.raises(ConfigError, match="morph_targets"):
        compress_offsets(np.zeros((2, 3, 3)), 0)
    with pytest.raises(ShapeError):
        compress_offsets(np.zeros((2, 3)), 4)
    with pytest.raises(ShapeError, match="NaN"):
        compress_offsets(np.full((2, 3, 3), np.nan), 4)


def test_surface_morph_reports_the_world_error(template: Template) -> None:
    anim, rest, idx, w, posed = _posed_rig(template, 6, seed=4)
    rng = np.random.default_rng(1)
    surf = posed + 0.005 * rng.standard_normal(posed.shape)
    one = surface_morph(anim, rest, idx, w, surf, 1)
    full = surface_morph(anim, rest, idx, w, surf, 6)
    assert full.error_max_mm < 0.01 < one.error_mean_mm < one.error_max_mm
    blend = skinning_blend(anim, idx, w)
    d = surface_offsets(surf, rest, blend)
    err = compression_error(one.morph, d, blend)
    assert one.error_max_mm == pytest.approx(1000 * err.max(), rel=1e-6)
    assert "morph targets; compression error mean" in one.describe()
    with pytest.raises(ShapeError, match="frames"):
        surface_morph(anim, rest, idx, w, surf[:3], 4)
    with pytest.raises(ShapeError, match="NaN"):
        surface_morph(anim, rest, idx, w, np.full_like(surf, np.nan), 4)
