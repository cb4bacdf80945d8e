"""A real capture's exports in the clients people use: Blender (glTF, BVH) and usd-core.

The capture is ``make_small_capture``'s: a rendered clip fitted with every stage by the
real detector. Blender (Debian package ``blender``, headless) imports ``capture.glb`` and
``motion.bvh`` in a script this module writes; usd-core reads ``capture.usdc`` back and
runs its checkers. Without Blender or usd-core the tests skip (they fail when ``CI=true``;
``.ci/run`` installs both).
"""

from __future__ import annotations

import importlib.util
import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
import trimesh
from helpers import SMALL_CAPTURE_FRAMES, skip_unless, usd_validation_errors

from torchcap.export.world import apply
from torchcap.io.gltf import GltfDocument

pytestmark = [pytest.mark.e2e, pytest.mark.slow]

BLENDER_TIMEOUT_S = 300

GLTF_SCRIPT = r'''
import json, sys
import numpy
numpy.bool = bool  # Blender 3.4's glTF add-on still uses numpy.bool
import bpy
glb, out, fps, frames = sys.argv[sys.argv.index("--") + 1:]
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.context.scene.render.fps = int(round(float(fps)))  # key times (s) -> frames at this rate
bpy.ops.import_scene.gltf(filepath=glb)
scene = bpy.context.scene
arm = [o for o in scene.objects if o.type == "ARMATURE"][0]
mesh = [o for o in scene.objects if o.type == "MESH"][0]
keys = mesh.data.shape_keys
res = {"bones": [b.name for b in arm.pose.bones],
       "actions": [list(a.frame_range) for a in bpy.data.actions],
       "shape_keys": [k.name for k in keys.key_blocks] if keys else [],
       "joints": {}, "vertices": {}}
for f in [int(x) for x in frames.split(",")]:
    scene.frame_set(f)
    graph = bpy.context.evaluated_depsgraph_get()
    res["joints"][f] = {b.name: list(arm.matrix_world @ b.head) for b in arm.pose.bones}
    ev = mesh.evaluated_get(graph)
    me = ev.to_mesh()
    res["vertices"][f] = [list(mesh.matrix_world @ v.co) for v in me.vertices]
    ev.to_mesh_clear()
json.dump(res, open(out, "w"))
'''

BVH_SCRIPT = r'''
import builtins, json, sys
import bpy
_open = builtins.open
# Blender 3.4's BVH add-on opens the file with mode "rU", which Python 3.11 removed
builtins.open = lambda f, mode="r", *a, **k: _open(f, mode.replace("U", ""), *a, **k)
bvh, out = sys.argv[sys.argv.index("--") + 1:]
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_anim.bvh(filepath=bvh, global_scale=1.0, use_fps_scale=False,
                        update_scene_fps=True, update_scene_duration=True)
scene = bpy.context.scene
arm = [o for o in scene.objects if o.type == "ARMATURE"][0]
bones = {b.name: {"head": list(b.head_local), "parent": b.parent.name if b.parent else None}
         for b in arm.data.bones}
act = arm.animation_data.action
json.dump({"bones": bones, "frame_range": list(act.frame_range), "fps": scene.render.fps,
           "scene_range": [scene.frame_start, scene.frame_end]}, open(out, "w"))
'''


def _blender() -> str:
    found = shutil.which("blender")
    skip_unless(found, "Blender is not installed (apt-get install blender python3-numpy; "
                       ".ci/run installs it)")
    assert found is not None
    return found


def _run_blender(script: str, tmp_path: Path, *args: str) -> dict:
    py = tmp_path / "script.py"
    py.write_text(script, encoding="utf-8")
    out = tmp_path / "result.json"
    cmd = [_blender(), "-b", "--factory-startup", "--python-exit-code", "1", "--python",
           str(py), "--", args[0], str(out), *args[1:]]  # the script reads: file, out, rest
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=BLENDER_TIMEOUT_S)
    assert proc.returncode == 0 and out.is_file(), proc.stdout[-3000:] + proc.stderr[-3000:]
    return json.loads(out.read_text())


def _zup(p: np.ndarray) -> np.ndarray:
    """glTF's y-up to Blender's z-up, as Blender's glTF importer turns it: (x, -z, y)."""
    return np.stack([p[..., 0], -p[..., 2], p[..., 1]], axis=-1)


def test_blender_imports_capture_glb(small_capture: tuple[Path, Path], tmp_path: Path) -> None:
    _, fit = small_capture
    doc = GltfDocument.read(fit / "capture.glb")
    extras = doc.json["scenes"][0]["extras"]["torchcap"]
    world = np.array(extras["world_from_camera"], dtype=np.float64).reshape(4, 4)
    n = SMALL_CAPTURE_FRAMES
    frames = [0, n // 2, n - 1]
    with np.load(fit / "motion.npz") as m:
        joints3d, names, fps = m["joints3d"], [str(x) for x in m["joint_names"]], float(m["fps"])
    with np.load(fit / "surface.npz") as s:
        surface = s["vertices"]
    res = _run_blender(GLTF_SCRIPT, tmp_path, str(fit / "capture.glb"), str(fps),
                       ",".join(map(str, frames)))
    assert res["bones"] == names
    assert [0.0, n - 1.0] in res["actions"]
    assert len(res["shape_keys"]) == extras["morph_targets"] + 1  # Basis + the targets
    tolerance_mm = extras["morph_error_max_mm"] + 0.05  # the stated error + float32 storage
    for f in frames:
        got = np.array([res["joints"][str(f)][name] for name in names])
        want = _zup(apply(world, joints3d[f]))
        assert np.abs(got - want).max() < 1e-3, f"frame {f}: joints off by more than 1 mm"
        verts = np.array(res["vertices"][str(f)])
        err_mm = 1000.0 * np.linalg.norm(verts - _zup(apply(world, surface[f])), axis=1)
        assert err_mm.max() <= tolerance_mm, (f, err_mm.max(), tolerance_mm)


def test_blender_imports_motion_bvh(small_capture: tuple[Path, Path], tmp_path: Path) -> None:
    clip, fit = small_capture
    from torchcap.rig.joints import JOINT_NAMES, PARENTS
    from torchcap.rig.template import Template

    res = _run_blender(BVH_SCRIPT, tmp_path, str(fit / "motion.bvh"))
    start, end = res["frame_range"]
    assert end - start + 1 == SMALL_CAPTURE_FRAMES
    assert res["fps"] == 30
    rest = Template.load(clip / "template.npz").skeleton.rest_joints.double().numpy()
    bones = res["bones"]
    for j, name in enumerate(JOINT_NAMES):
        assert name in bones
        p = PARENTS[j]
        if p < 0:
            continue
        assert bones[name]["parent"] == JOINT_NAMES[p]
        length = np.linalg.norm(np.subtract(bones[name]["head"], bones[JOINT_NAMES[p]]["head"]))
        assert length == pytest.approx(float(np.linalg.norm(rest[j] - rest[p])), abs=1e-4)


def test_usd_capture_reads_back_in_usd_core(small_capture: tuple[Path, Path]) -> None:
    skip_unless(importlib.util.find_spec("pxr") is not None,
                "usd-core is not installed (pip install 'torchcap[usd]')")
    from pxr import Usd, UsdGeom

    _, fit = small_capture
    stage = Usd.Stage.Open(str(fit / "capture.usdc"))
    world = np.array(stage.GetRootLayer().customLayerData["torchcap"]["world_from_camera"],
                     dtype=np.float64).reshape(4, 4)
    with np.load(fit / "surface.npz") as s:
        surface = s["vertices"]
    points = UsdGeom.Mesh(stage.GetPrimAtPath("/Capture/Surface")).GetPointsAttr()
    n = SMALL_CAPTURE_FRAMES
    for f in (0, n // 2, n - 1):
        np.testing.assert_allclose(np.array(points.Get(float(f))), apply(world, surface[f]),
                                   atol=1e-4)
    assert stage.GetFramesPerSecond() == 30.0
    assert usd_validation_errors(stage) == []


def test_fit_mesh_sequence_is_the_world_frame_surface(small_capture: tuple[Path, Path]) -> None:
    _, fit = small_capture
    files = sorted((fit / "meshes").glob("frame_*.ply"))
    assert len(files) == SMALL_CAPTURE_FRAMES
    info = json.loads((fit / "meshes" / "world.json").read_text())
    world = np.array(info["world_from_camera"]).reshape(4, 4)
    with np.load(fit / "surface.npz") as s:
        surface = s["vertices"]
    last = trimesh.load(files[-1], process=False)
    np.testing.assert_allclose(last.vertices, apply(world, surface[-1]), atol=1e-5)
    # the floor is y = 0: the lowest point of each frame sits near it
    lows = [trimesh.load(f, process=False).vertices[:, 1].min() for f in files[::5]]
    assert max(abs(v) for v in lows) < 0.05


def test_eval_reads_the_world_frame_meshes_back_into_the_camera_frame(
        small_capture: tuple[Path, Path], tmp_path: Path) -> None:
    from torchcap.eval.sequence import evaluate, load_ground_truth, load_prediction

    clip, fit = small_capture
    meshes_only = tmp_path / "pred"
    meshes_only.mkdir()
    shutil.copytree(fit / "meshes", meshes_only / "meshes")
    shutil.copy(fit / "motion.npz", meshes_only)
    gt = load_ground_truth(clip)
    from_meshes = evaluate(load_prediction(meshes_only), gt).summary["v2v"]["mean"]
    from_npz = evaluate(load_prediction(fit), gt).summary["v2v"]["mean"]
    assert from_meshes == pytest.approx(from_npz, abs=1e-2)


def test_eval_report_adds_the_scores_to_the_report(small_capture: tuple[Path, Path],
                                                   tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    from torchcap.cli.main import main

    clip, fit = small_capture
    out = tmp_path / "fit"
    shutil.copytree(fit, out)
    assert "Scores against ground truth" not in (out / "report.html").read_text(encoding="utf-8")
    assert main(["eval", "--pred", str(out), "--gt", str(clip), "--report"]) == 0
    assert "updated" in capsys.readouterr().out
    page = (out / "report.html").read_text(encoding="utf-8")
    assert "Scores against ground truth" in page and "mpjpe" in page and "v2v" in page
    info = json.loads((out / "fit.json").read_text())
    assert info["scores"]["iou"]["unit"] == "ratio" and info["scores"]["iou"]["mean"] > 0.5
    assert json.loads((out / "scores.json").read_text())["num_frames"] == SMALL_CAPTURE_FRAMES
    assert main(["eval", "--pred", str(out / "motion.npz"), "--gt", str(clip), "--report"]) == 2
