"""E3d alignment operators: definitions, translation invariance, limb decoupling, bad input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from helpers import detect_video, require_default_models

from torchcap.config import E3D_ALIGNMENTS, PoseConfig, load_config
from torchcap.errors import ConfigError, ShapeError
from torchcap.pose.alignment import LIMB_ROOTS, TORSO_JOINTS, align_joints, e3d_operator
from torchcap.rig.joints import JOINT_INDEX, JOINT_NAMES

GEN = torch.Generator().manual_seed(7)
JOINTS = torch.randn(3, 16, 3, generator=GEN, dtype=torch.float64)


def test_every_joint_is_in_one_part() -> None:
    assert sorted(TORSO_JOINTS + tuple(LIMB_ROOTS)) == sorted(JOINT_NAMES)
    assert set(LIMB_ROOTS.values()) <= set(TORSO_JOINTS)
    assert PoseConfig().e3d_align in E3D_ALIGNMENTS == ("global", "parts")


def test_global_centres_on_the_joint_mean() -> None:
    out = align_joints(JOINTS, e3d_operator("global"))
    torch.testing.assert_close(out, JOINTS - JOINTS.mean(-2, keepdim=True))


def test_parts_by_hand() -> None:
    out = align_joints(JOINTS, e3d_operator("parts"))
    torso = [JOINT_INDEX[n] for n in TORSO_JOINTS]
    mean = JOINTS[:, torso].mean(-2)
    for n in TORSO_JOINTS:
        torch.testing.assert_close(out[:, JOINT_INDEX[n]], JOINTS[:, JOINT_INDEX[n]] - mean)
    for n, root in LIMB_ROOTS.items():
        torch.testing.assert_close(out[:, JOINT_INDEX[n]],
                                   JOINTS[:, JOINT_INDEX[n]] - JOINTS[:, JOINT_INDEX[root]])


@pytest.mark.parametrize("alignment", E3D_ALIGNMENTS)
def test_a_common_translation_is_eliminated(alignment: str) -> None:
    a = e3d_operator(alignment)
    torch.testing.assert_close(a.sum(1), torch.zeros(16, dtype=a.dtype))
    shift = torch.tensor([0.3, -1.2, 4.0], dtype=torch.float64)
    torch.testing.assert_close(align_joints(JOINTS + shift, a), align_joints(JOINTS, a))
    assert e3d_operator(alignment, torch.float32).dtype == torch.float32


def test_parts_keeps_limbs_out_of_a_torso_orientation_error() -> None:
    """Detection = truth with its torso turned 20 degrees and each limb carried along rigidly
    by its root: only ``parts`` sees no limb error."""
    c, s = torch.cos(torch.tensor(0.35, dtype=torch.float64)), \
        torch.sin(torch.tensor(0.35, dtype=torch.float64))
    rot = torch.tensor([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]], dtype=torch.float64)
    truth = JOINTS[0]
    det = truth.clone()
    torso = [JOINT_INDEX[n] for n in TORSO_JOINTS]
    centre = truth[torso].mean(0)
    det[torso] = (truth[torso] - centre) @ rot.T + centre
    for n, root in LIMB_ROOTS.items():
        i, r = JOINT_INDEX[n], JOINT_INDEX[root]
        det[i] = truth[i] + det[r] - truth[r]
    limbs = [JOINT_INDEX[n] for n in LIMB_ROOTS]
    parts = e3d_operator("parts")
    diff = align_joints(det, parts) - align_joints(truth, parts)
    assert float(diff[limbs].abs().max()) < 1e-12 and float(diff[torso].abs().max()) > 0.05
    glob = e3d_operator("global")
    assert float((align_joints(det, glob) - align_joints(truth, glob))[limbs].abs().max()) > 0.05


def test_gradcheck() -> None:
    x = JOINTS[:2].clone().requires_grad_(True)
    for alignment in E3D_ALIGNMENTS:
        a = e3d_operator(alignment)
        assert torch.autograd.gradcheck(lambda j, a=a: align_joints(j, a), (x,))


def test_bad_input() -> None:
    with pytest.raises(ConfigError, match="pose.e3d_align must be one of global, parts"):
        e3d_operator("bones")
    with pytest.raises(ConfigError, match="pose.e3d_align must be one of global, parts"):
        load_config(overrides=["pose.e3d_align=bones"])
    with pytest.raises(ShapeError, match=r"joints must be \(\.\.\., 16, 3\)"):
        align_joints(torch.zeros(15, 3), e3d_operator("parts"))
    with pytest.raises(ShapeError, match=r"joints must be"):
        align_joints(torch.zeros(3), e3d_operator("parts"))


def test_parts_beat_the_global_form_on_real_detections_of_a_rendered_clip(tmp_path: Path
                                                                          ) -> None:
    """A rendered 24-frame wave through real BlazePose: E3d by parts (the default) gives a
    lower root-relative error than the paper's single translation (its old weight, 3000)."""
    from torchcap.camera.camera import Camera
    from torchcap.eval import root_relative_mpjpe
    from torchcap.pose import estimate_motion
    from torchcap.rig.template import Template
    from torchcap.synth import SynthOptions, synthesize

    require_default_models()
    out = tmp_path / "wave"
    synthesize(out, None, SynthOptions(motion="wave", frames=24, cloth="loose", seed=13,
                                       pitch_deg=15.0, size=(640, 360)))
    det = detect_video(out / "video.mp4")
    cam = Camera.from_file(out / "camera.json")
    rig = Template.load(out / "template.npz").skeleton
    with np.load(out / "gt.npz") as gt:
        truth = torch.from_numpy(gt["joints3d"])
    errors = {}
    for name, cfg in (("parts", PoseConfig()),
                      ("global", PoseConfig(e3d_align="global", w3d=3000.0))):
        errors[name] = float(root_relative_mpjpe(
            estimate_motion(det, rig, cam, cfg).joints3d, truth).mean())
    # Measured: 47.2 mm by parts, 53.6 mm global.
    assert errors["parts"] < errors["global"] - 0.003, errors
