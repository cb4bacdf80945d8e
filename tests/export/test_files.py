"""capture.glb, capture.usdc and the mesh sequence of a small capture of the default template."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh
from helpers import skip_unless, usd_validation_errors
from scipy.spatial.transform import Rotation

from torchcap.errors import ConfigError, RigError, ShapeError
from torchcap.export.capture import (
    build_capture,
    check_mesh_format,
    frame_mesh_name,
    write_frame_mesh,
    write_gltf,
    write_mesh_info,
    write_usd,
)
from torchcap.export.gltf import MESH_NODE
from torchcap.export.world import apply
from torchcap.io.gltf import GltfDocument, load_gltf_template
from torchcap.rig.joints import NUM_PARAMS, PARENTS
from torchcap.rig.template import Template

N = 12


@pytest.fixture(scope="module")
def template() -> Template:
    return Template.default()


@pytest.fixture(scope="module")
def motion(template: Template) -> tuple[torch.Tensor, np.ndarray]:
    """A small walk-like motion on the floor 1.5 m below the camera, and a wobbling surface."""
    t = torch.linspace(0, 1, N, dtype=torch.float64)
    p = torch.zeros(N, NUM_PARAMS, dtype=torch.float64)
    p[:, 0] = -0.5 + t
    p[:, 2] = 4.0
    p[:, 6:] = 0.3 * torch.sin(6.0 * t[:, None] + torch.arange(NUM_PARAMS - 6))
    posed = template.pose(p.to(template.vertices.dtype)).detach().double().numpy()
    low = posed[..., 1].max(1)  # stand the lowest point of every frame on y = 1.5
    p[:, 1] += torch.as_tensor(1.5 - low)
    posed = template.pose(p.to(template.vertices.dtype)).detach().double().numpy()
    rng = np.random.default_rng(0)
    bulge = rng.standard_normal((1, posed.shape[1], 3)) * 0.002
    surface = posed + np.sin(np.arange(N) / 2.0)[:, None, None] * bulge
    return p, surface.astype(np.float32)


def _accessor(doc: GltfDocument, index: int) -> np.ndarray:
    a = np.asarray(doc.accessor(index), dtype=np.float64)
    return a[:, 0] if a.ndim == 2 and a.shape[1] == 1 else a


def _joints_from_file(doc: GltfDocument, frame: int) -> np.ndarray:
    """Evaluate the file's animation at key ``frame``: the joints' world positions."""
    anim = doc.json["animations"][0]
    trs = {j: {"t": np.array(doc.nodes[j].get("translation", [0, 0, 0]), float),
               "r": np.array(doc.nodes[j].get("rotation", [0, 0, 0, 1]), float)}
           for j in range(16)}
    for ch in anim["channels"]:
        node, path = ch["target"]["node"], ch["target"]["path"]
        if node >= 16:
            continue
        out = _accessor(doc, anim["samplers"][ch["sampler"]]["output"])
        trs[node]["t" if path == "translation" else "r"] = out[frame]
    world = []
    for j in range(16):
        m = np.eye(4)
        m[:3, :3] = Rotation.from_quat(trs[j]["r"]).as_matrix()
        m[:3, 3] = trs[j]["t"]
        world.append(m if PARENTS[j] < 0 else world[PARENTS[j]] @ m)
    return np.array([w[:3, 3] for w in world])


def test_glb_holds_the_skinned_animated_template_and_the_morph_targets(
        tmp_path: Path, template: Template, motion: tuple[torch.Tensor, np.ndarray]) -> None:
    params, surface = motion
    cap = build_capture(template, params, 30.0, surface=surface, morph_targets=4)
    assert cap.world.floor and cap.world.height == pytest.approx(1.5, abs=0.02)
    path = write_gltf(cap, tmp_path / "capture.glb")
    doc = GltfDocument.read(path)
    gl = doc.json
    extras = gl["scenes"][0]["extras"]["torchcap"]
    world = np.array(extras["world_from_camera"]).reshape(4, 4)
    np.testing.assert_allclose(world, cap.world.matrix)
    assert extras["frames"] == N and extras["fps"] == 30.0 and extras["morph_targets"] == 4
    assert extras["morph_error_max_mm"] == pytest.approx(cap.morph.error_max_mm)
    times = _accessor(doc, gl["animations"][0]["samplers"][0]["input"])
    np.testing.assert_allclose(times, np.arange(N) / 30.0, atol=1e-6)
    joints = template.skeleton(params.to(template.vertices.dtype)).joints.detach().numpy()
    for f in (0, N // 2, N - 1):
        np.testing.assert_allclose(_joints_from_file(doc, f), apply(world, joints[f]), atol=1e-5)
    prim = gl["meshes"][0]["primitives"][0]
    assert len(prim["targets"]) == 4 and "COLOR_0" in prim["attributes"]
    assert gl["meshes"][0]["extras"]["targetNames"][0] == "offset"
    weights = [ch for ch in gl["animations"][0]["channels"] if ch["target"]["node"] == MESH_NODE]
    assert weights and weights[0]["target"]["path"] == "weights"
    w = _accessor(doc, gl["animations"][0]["samplers"][weights[0]["sampler"]]["output"])
    assert w.shape == (N * 4,) and (w >= 0).all() and (w <= 1).all()
    # the file still loads as a template (its own mapping), with the mesh unchanged
    back = load_gltf_template(path)
    assert back.num_vertices == template.num_vertices
    assert back.vertex_colors is not None


def test_pose_only_capture_has_no_morph_targets(tmp_path: Path, template: Template,
                                               motion: tuple[torch.Tensor, np.ndarray]) -> None:
    params, _ = motion
    cap = build_capture(template, params, 25.0)
    assert cap.morph is None and not cap.deformed
    posed = template.pose(params.to(template.vertices.dtype)).detach().numpy()
    np.testing.assert_allclose(cap.surface, apply(cap.world.matrix, posed), atol=1e-5)
    gl = GltfDocument.read(write_gltf(cap, tmp_path / "c.glb")).json
    assert "targets" not in gl["meshes"][0]["primitives"][0]
    assert all(ch["target"]["path"] != "weights" for ch in gl["animations"][0]["channels"])
    flat = build_capture(template, params, 25.0, floor=False)
    assert not flat.world.floor


def test_build_capture_bad_inputs(template: Template,
                                  motion: tuple[torch.Tensor, np.ndarray]) -> None:
    params, surface = motion
    with pytest.raises(ShapeError, match="surface"):
        build_capture(template, params, 30.0, surface=surface[:, :10])
    nan = surface.copy()
    nan[3, 0, 0] = np.nan
    with pytest.raises(ShapeError, match="NaN"):
        build_capture(template, params, 30.0, surface=nan)
    with pytest.raises(ConfigError, match="fps"):
        build_capture(template, params, 0.0)
    with pytest.raises(ShapeError, match="valid"):
        build_capture(template, params, 30.0, valid=np.ones(3, bool))
    with pytest.raises(ShapeError, match=r"\(N, 33\)"):
        build_capture(template, params[:, :20], 30.0)

    class Unrigged:
        skinning = None
        skeleton = None

    with pytest.raises(RigError, match="no rig"):
        build_capture(Unrigged(), params, 30.0)  # type: ignore[arg-type]


def test_mesh_sequence_files(tmp_path: Path, template: Template,
                             motion: tuple[torch.Tensor, np.ndarray]) -> None:
    params, surface = motion
    cap = build_capture(template, params, 30.0, surface=surface)
    assert frame_mesh_name(3, "PLY") == "meshes/frame_000003.ply"
    ply = write_frame_mesh(cap, 3, tmp_path / "f.ply", "ply")
    mesh = trimesh.load(ply, process=False)
    np.testing.assert_allclose(mesh.vertices, apply(cap.world.matrix, surface[3]), atol=1e-5)
    assert mesh.visual.vertex_colors.shape[0] == template.num_vertices
    obj = write_frame_mesh(cap, 3, tmp_path / "f.obj", "obj")
    np.testing.assert_allclose(trimesh.load(obj, process=False).vertices, mesh.vertices,
                               atol=1e-5)
    info = json.loads(write_mesh_info(cap, tmp_path / "world.json").read_text())
    assert info["frame"] == "world" and info["frames"] == N
    with pytest.raises(ConfigError, match="--mesh-sequence ply | obj | none"):
        check_mesh_format("stl")
    with pytest.raises(ConfigError, match="none"):
        write_frame_mesh(cap, 0, tmp_path / "x", "none")


def _need_usd() -> None:
    skip_unless(importlib.util.find_spec("pxr") is not None,
                "usd-core is not installed (pip install 'torchcap[usd]')")


def test_usd_stage_round_trip_and_validation(tmp_path: Path, template: Template,
                                             motion: tuple[torch.Tensor, np.ndarray]) -> None:
    _need_usd()
    from pxr import Usd, UsdGeom, UsdSkel

    params, surface = motion
    cap = build_capture(template, params, 24.0, surface=surface)
    path = write_usd(cap, tmp_path / "capture.usdc")
    stage = Usd.Stage.Open(str(path))
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    assert stage.GetTimeCodesPerSecond() == 24.0 and stage.GetFramesPerSecond() == 24.0
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (0.0, N - 1.0)
    pts = UsdGeom.Mesh(stage.GetPrimAtPath("/Capture/Surface")).GetPointsAttr()
    for f in (0, 5, N - 1):
        np.testing.assert_allclose(np.array(pts.Get(f)), apply(cap.world.matrix, surface[f]),
                                   atol=1e-4)
    skel = UsdSkel.Skeleton(stage.GetPrimAtPath("/Capture/Rig/Skeleton"))
    cache = UsdSkel.Cache()
    cache.Populate(UsdSkel.Root(stage.GetPrimAtPath("/Capture/Rig")),
                   Usd.TraverseInstanceProxies())
    query = cache.GetSkelQuery(skel)
    joints = template.skeleton(params.to(template.vertices.dtype)).joints.detach().numpy()
    for f in (0, N - 1):
        xf = query.ComputeJointSkelTransforms(float(f))
        got = np.array([[m[3][0], m[3][1], m[3][2]] for m in xf])
        np.testing.assert_allclose(got, apply(cap.world.matrix, joints[f]), atol=1e-5)
    data = stage.GetRootLayer().customLayerData["torchcap"]
    np.testing.assert_allclose(np.array(data["world_from_camera"]).reshape(4, 4),
                               cap.world.matrix)
    assert usd_validation_errors(stage) == []


def test_usd_validation_catches_a_broken_stage(tmp_path: Path) -> None:
    _need_usd()
    from pxr import Sdf, Usd, UsdGeom

    stage = Usd.Stage.CreateNew(str(tmp_path / "bad.usda"))  # no up axis, no metres per unit
    mesh = UsdGeom.Mesh.Define(stage, "/Bad")
    mesh.GetPrim().CreateAttribute("primvars:skel:jointIndices", Sdf.ValueTypeNames.IntArray)
    stage.GetRootLayer().Save()
    assert usd_validation_errors(stage)


def test_usd_bad_suffix(tmp_path: Path, template: Template,
                        motion: tuple[torch.Tensor, np.ndarray]) -> None:
    _need_usd()
    from torchcap.export.usd import save_capture_usd

    with pytest.raises(ConfigError, match=r"\.usdc"):
        save_capture_usd(tmp_path / "capture.abc", object())
