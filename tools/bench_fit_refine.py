"""The refine part of ``tools/bench_fit.py``: silhouette pose refinement, batch beside refined.

Run as ``python tools/bench_fit.py --part refine [--frames 150] [--write]``. Measured in one
run, each figure beside its baseline:

1. **Synthetic sequences** (``torchcap synth``, 854x480): the three of the batch part, two more
   variants of the CMU walk (a skirt on the default template, a loose shirt on MakeHuman) and
   the jumping jack in a skirt (the legs in the image plane under a skirt: where the outline is
   the skirt's, not the legs'). Each goes through ``torchcap fit --stages refine`` (the real
   detector, the chain's silhouettes); the rows compare the batch pose with the refined one:
   MPJPE root-relative and in camera space, acceleration error, the rendered model's IoU against
   the ground-truth masks, and the IoU of the silhouettes extracted from the batch pose and
   again from the refined one, and the IoU of the template at the true pose (the ceiling of a
   pose-only fit, since the cloth is not in the template). Ablations re-run the refinement on
   the same inputs: the paper's E_stab (on the joints as they are, depth included), the
   silhouette beyond the model at half weight, without the robust kernel, the batch stage's DCT
   term in place of the acceleration term (the earlier default), without any temporal term,
   E_stab 10x weaker and stronger, E_stab on each joint's depth relative to the root 10x
   stronger, without the distance rejection, and the exact brute-force matcher. Two oracles
   start the refinement from the true pose (E_stab then holds the true joints), with the default
   w_stab and with w_stab 1, to show where the silhouette energy itself leads.
2. **DAVIS dance-twirl** (90 real frames): the IoU against the annotations of the model
   mask and of the full chain's silhouettes, batch beside refined (re-extracted).
3. **Human3.6M frames**: each frame alone (detections, per-frame pose with the default
   template sized from them, silhouettes from the chain without the motion cue, refinement
   without a temporal term); limb MPJPE before and after.
4. **Speed** at 854x480 with the 10k-vertex default template (the first sequence): ms per
   frame of each part (contours, posing, outline, matching, solving), beside baselines in
   the same run: the outline from the render service's full-resolution rasterisation one
   frame at a time (``ModelView.boundary``), the brute-force matcher, autograd
   Jacobians of the whole E_con residual, and each window's damped system factorised
   densely instead of as a banded matrix. The machine's speed drifts by a third over
   minutes, so the default refinement is timed :data:`SPEED_REPEATS` times and each
   part's best run is reported.
"""

from __future__ import annotations

import dataclasses
import datetime
import math
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from benchlib import davis_masks, machine

from torchcap.io.masks import load_masks

SPEED_REPEATS = 3
"""Runs of the default refinement timed; each part's fastest is reported."""

ABLATIONS = {
    "paper": ("the paper's E_stab (stab_depth 1, stab_torso_depth 1)",
              {"stab_depth": 1.0, "stab_torso_depth": 1.0}),
    "inside": ("silhouette beyond the model at half weight (inside_weight 0.5)",
               {"inside_weight": 0.5}),
    "no_kernel": ("no robust kernel (huber_px 1e6)", {"huber_px": 1e6}),
    "dct": ("the DCT term instead (wd 100, w_accel 0: the earlier default)",
            {"wd": 100.0, "w_accel": 0.0}),
    "no_temporal": ("no temporal term (w_accel 0)", {"w_accel": 0.0}),
    "weak_stab": ("E_stab 10x weaker (w_stab 10)", {"w_stab": 10.0}),
    "torso_held": ("the torso's depth held as the limbs' (stab_torso_depth 1: the earlier default)",
                   {"stab_torso_depth": 1.0}),
    "legs_loose": ("the knees' and ankles' depth about the root held loosely "
                   "(stab_leg_depth 0.1)", {"stab_leg_depth": 0.1}),
    "hold_depth": ("E_stab on the limbs' depths 10x stronger (stab_relative_depth 10)",
                   {"stab_relative_depth": 10.0}),
    "strong_stab": ("E_stab 10x stronger (w_stab 1000)", {"w_stab": 1000.0}),
    "no_reject": ("no distance rejection (max_distance 1.0, the person's height)",
                  {"max_distance": 1.0}),
    "brute": ("exact brute-force matcher", {"matcher": "brute"}),
    "as_projected": ("outline vertices as projected (edge_px 0: the earlier default)",
                     {"edge_px": 0.0}),
    "no_gaps": ("outline vertices facing a narrow gap of the model matched too "
                "(max_gap 0: the earlier default)", {"max_gap": 0.0}),
    "wide_normals": ("normals matched within 45 degrees (normal_angle_deg 45: the earlier "
                     "default)", {"normal_angle_deg": 45.0}),
}
"""Refinement variants re-run on each sequence's batch pose and silhouettes."""


def _model_masks(template: Any, camera: Any, params: Any) -> np.ndarray:
    from torchcap.render.model import ModelRenderer

    r = ModelRenderer(template, camera, torch.as_tensor(params), normals=False)
    return np.stack([r.view(i).mask() for i in range(len(r))])


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    """Mean IoU of two mask sequences ``(N, H, W)``."""
    from torchcap.eval.metrics import silhouette_iou

    return float(silhouette_iou(a, b).mean())


def _scores(template: Any, params: Any, truth: torch.Tensor, camera: Any,
            gt_masks: np.ndarray) -> dict[str, float]:
    from torchcap.eval import acceleration_error, mpjpe, root_relative_mpjpe

    j = template.skeleton.double()(torch.as_tensor(params)).joints
    d = (j - j[..., :1, :]) - (truth - truth[..., :1, :])  # root-relative, camera axes
    return {"rr": 1000 * float(root_relative_mpjpe(j, truth).mean()),
            "rr_plane": 1000 * float(d[..., :2].norm(dim=-1).mean()),
            "rr_depth": 1000 * float(d[..., 2].abs().mean()),
            "cam": 1000 * float(mpjpe(j, truth).mean()),
            "accel": 1000 * float(acceleration_error(j, truth).mean()),
            "iou": _iou(_model_masks(template, camera, params), gt_masks)}


def synthetic_cases(frames: int, data: Path) -> list[tuple[str, Path | None, Any]]:
    """The batch part's three sequences, two more CMU walk variants, a skirted jumping jack."""
    from bench_fit import synthetic_cases as batch_cases

    from torchcap.synth import SynthOptions

    bvh = str(data / "bvh" / "cmu_131_01_walk.bvh")
    return [*batch_cases(frames, data),
            ("CMU walk, default template, skirt, yaw 30", None,
             SynthOptions(bvh=bvh, frames=frames, cloth="skirt", seed=7, yaw_deg=30.0)),
            ("CMU walk, MakeHuman, loose shirt, yaw -40", data / "mesh" / "makehuman_hm08",
             SynthOptions(bvh=bvh, frames=frames, cloth="loose", seed=8, yaw_deg=-40.0)),
            ("procedural jumping jack, default template, skirt", None,
             SynthOptions(motion="jumping_jack", frames=frames, cloth="skirt", seed=6))]


def _refine_again(template: Any, camera: Any, batch: np.ndarray, masks: np.ndarray,
                  valid: np.ndarray, **changes: Any) -> Any:
    from torchcap.config import load_config
    from torchcap.refine import refine_pose

    cfg = load_config()
    cfg = dataclasses.replace(cfg, refine=dataclasses.replace(cfg.refine, **changes))
    return refine_pose(masks, template, camera, torch.from_numpy(batch), cfg, valid=valid)


def synthetic(frames: int, data: Path) -> list[dict[str, Any]]:
    from torchcap.camera.camera import Camera
    from torchcap.fit.pipeline import run_fit
    from torchcap.refine import STATUS_NAMES
    from torchcap.rig.template import Template
    from torchcap.synth import synthesize

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for i, (name, mesh, opts) in enumerate(synthetic_cases(frames, data)):
            seq, out = Path(tmp) / f"seq{i}", Path(tmp) / f"fit{i}"
            synthesize(seq, Template.load(mesh) if mesh is not None else None, opts)
            t0 = time.perf_counter()
            summary = run_fit(seq / "video.mp4", template=seq / "template.npz",
                              intrinsics=seq / "camera.json", out=out, stages="refine",
                              quiet=True)
            wall = time.perf_counter() - t0
            template = Template.load(seq / "template.npz")
            camera = Camera.from_file(seq / "camera.json")
            with np.load(seq / "gt.npz") as gt:
                truth = torch.from_numpy(gt["joints3d"])
                gt_params = gt["params"].astype(np.float64)
            gt_masks = load_masks(seq / "gt.npz")
            with np.load(out / "motion.npz") as z:
                params, batch = z["params"], z["params_batch"]
                status, valid = z["refine_status"], z["valid"]
            sil_batch = load_masks(out / "silhouettes_batch.npz")
            row: dict[str, Any] = {
                "name": name, "frames": int(truth.shape[0]),
                "batch": _scores(template, batch, truth, camera, gt_masks),
                "refined": _scores(template, params, truth, camera, gt_masks),
                "sil_batch": _iou(sil_batch, gt_masks),
                "ceiling": _iou(_model_masks(template, camera, gt_params), gt_masks),
                "sil_refined": _iou(load_masks(out / "silhouettes.npz"), gt_masks),
                "status": {STATUS_NAMES[k]: int(c) for k, c in
                           enumerate(np.bincount(status, minlength=len(STATUS_NAMES))) if c},
                "wall_ms": 1000 * wall / truth.shape[0],
                "timings": {k: 1000 * v / truth.shape[0] for k, v in summary.timings.items()},
            }
            for key, (_, changes) in ABLATIONS.items():
                res = _refine_again(template, camera, batch, sil_batch, valid, **changes)
                row[key] = _scores(template, res.params, truth, camera, gt_masks)
            for key, start in (("oracle_true", gt_params), ("oracle_free", gt_params)):
                # from the true pose: where the energy itself leads (E_stab to the true joints)
                changes = {"w_stab": 1.0} if key == "oracle_free" else {}
                res = _refine_again(template, camera, start, sil_batch, valid, **changes)
                row[key] = _scores(template, res.params, truth, camera, gt_masks)
            if i == 0:
                row["speed"] = speed(template, camera, batch, sil_batch, valid)
            rows.append(row)
            print(name, {k: row[k] for k in ("batch", "refined", "sil_batch", "sil_refined",
                                             "status")}, flush=True)
    return rows


def speed(template: Any, camera: Any, batch: np.ndarray, masks: np.ndarray,
          valid: np.ndarray) -> dict[str, float]:
    """Per-frame ms of the refinement's parts and of the baselines (module doc, 4)."""
    import torchcap.refine.refine as module
    from torchcap.refine import outline_mesh
    from torchcap.render.model import ModelRenderer
    from torchcap.solve.problem import SparseLinearResidual

    n = len(batch)
    _refine_again(template, camera, batch[:20], masks[:20], valid[:20])  # warm up
    out: dict[str, Any] = {}
    for _ in range(SPEED_REPEATS):  # the machine's speed drifts: each part's best run
        t0 = time.perf_counter()
        res = _refine_again(template, camera, batch, masks, valid)
        wall = 1000 * (time.perf_counter() - t0) / n
        out["wall_ms"] = min(out.get("wall_ms", math.inf), wall)
        for k, v in res.timings.items():
            out[f"{k}_ms"] = min(out.get(f"{k}_ms", math.inf), 1000 * v / n)
    brute = _refine_again(template, camera, batch, masks, valid, matcher="brute")
    out["brute_match_ms"] = 1000 * brute.timings["match"] / n
    banded = SparseLinearResidual.band_width
    SparseLinearResidual.band_width = lambda self, d: 1 << 30  # type: ignore[method-assign]
    try:  # the window's damped system factorised densely, as before the banded solve
        dense = _refine_again(template, camera, batch, masks, valid)
    finally:
        SparseLinearResidual.band_width = banded  # type: ignore[method-assign]
    out["dense_solve_ms"] = 1000 * dense.timings["solve"] / n
    real = module.con_jacobian
    module.con_jacobian = lambda *a, **k: None  # type: ignore[assignment]
    try:
        auto = _refine_again(template, camera, batch, masks, valid)
    finally:
        module.con_jacobian = real
    out["autograd_solve_ms"] = 1000 * auto.timings["solve"] / n
    # the outline from the render service: full-resolution rasterisation, one frame at a time
    renderer = ModelRenderer(template, camera, torch.from_numpy(batch), normals=False)
    t0 = time.perf_counter()
    for i in range(n):
        renderer.view(i).boundary()
    out["service_outline_ms"] = 1000 * (time.perf_counter() - t0) / n
    verts = template.pose(torch.from_numpy(batch).to(template.vertices.dtype))
    from torchcap.refine import model_outline

    mesh = outline_mesh(template.vertices, template.faces)
    t0 = time.perf_counter()
    model_outline(verts, mesh, camera, scale=0.35, max_vertices=300)
    out["outline_once_ms"] = 1000 * (time.perf_counter() - t0) / n
    out["vertices"] = int(template.num_vertices)
    out["size"] = f"{camera.width}x{camera.height}"
    from torchcap.config import load_config

    out["icp"] = int(load_config().refine.icp_iterations)
    return out


def davis(data: Path) -> dict[str, Any] | None:
    from torchcap.fit.pipeline import run_fit
    from torchcap.rig.template import Template

    root = data / "davis" / "dance-twirl"
    if not root.is_dir():
        return None
    names, truth = davis_masks(root)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "fit"
        run_fit(images=root / "JPEGImages", out=out, stages="refine", quiet=True,
                overrides=["refine.resegment=true"])
        with np.load(out / "motion.npz") as z:
            params, batch, k = z["params"], z["params_batch"], z["K"]
            status = z["refine_status"]
        from torchcap.camera.camera import Camera

        camera = Camera(float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2]),
                        truth.shape[2], truth.shape[1])
        # the default template sized from the detections, as fit used it
        from torchcap.detect.result import DetectionResult
        from torchcap.pose import default_template_for

        template: Template = default_template_for(DetectionResult.load(out / "detections.npz"))
        return {"frames": len(names),
                "model_batch": _iou(_model_masks(template, camera, batch), truth),
                "model_refined": _iou(_model_masks(template, camera, params), truth),
                "sil_batch": _iou(load_masks(out / "silhouettes_batch.npz"), truth),
                "sil_refined": _iou(load_masks(out / "silhouettes.npz"), truth),
                "refined": int((status == 0).sum())}


def h36m(data: Path) -> dict[str, Any] | None:
    from bench_fit import LIMBS, h36m_frames

    from torchcap.config import load_config
    from torchcap.refine import refine_pose
    from torchcap.silhouette.stage import extract_silhouettes, model_masks

    if not (data / "h36m").is_dir():
        return None
    cfg = load_config(overrides=["refine.wd=0", "refine.w_accel=0",
                                 "silhouette.motion_weight=0"])
    before, after, refined = [], [], 0
    rr_before, rr_after, hip_before, hip_after = [], [], [], []
    for f in h36m_frames(data, segmentation=True):
        template, camera, est = f["template"], f["camera"], f["motion"]
        sil = extract_silhouettes([f["image"]], model_masks(template, est.params, camera,
                                                            cfg.silhouette),
                                  cfg.silhouette, prob=f["detections"].segmentation)
        res = refine_pose(sil, template, camera, est.params, cfg)
        refined += int((res.status == 0).sum())
        g = f["truth"]
        g_hip = 0.5 * (g[LIMBS.index("left_hip")] + g[LIMBS.index("right_hip")])
        for p, acc, acc_rr, acc_hip in (
                (est.joints3d[0, f["limbs"]].numpy(), before, rr_before, hip_before),
                (res.joints3d[0, f["limbs"]].numpy(), after, rr_after, hip_after)):
            acc.append(float(np.linalg.norm(p - g, axis=-1).mean()))
            hip = 0.5 * (p[LIMBS.index("left_hip")] + p[LIMBS.index("right_hip")])
            acc_rr.append(float(np.linalg.norm((p - hip) - (g - g_hip), axis=-1).mean()))
            acc_hip.append(hip - g_hip)
    return {"frames": len(before), "before": 1000 * float(np.mean(before)),
            "after": 1000 * float(np.mean(after)), "refined": refined,
            "rr_before": 1000 * float(np.mean(rr_before)),
            "rr_after": 1000 * float(np.mean(rr_after)),
            "hip_z_before": 1000 * float(np.mean([h[2] for h in hip_before])),
            "hip_z_after": 1000 * float(np.mean([h[2] for h in hip_after]))}


def report(syn: list[dict[str, Any]], dv: dict[str, Any] | None, h: dict[str, Any] | None,
           frames: int) -> str:
    lines = [
        f"Machine: {machine(f'torch {torch.__version__}, {torch.get_num_threads()} threads')}.  ",
        f"Command: `python tools/bench_fit.py --part refine --frames {frames}`, "
        f"{datetime.date.today()} (allocator as the `torchcap` command sets it). Default "
        "refine config (configs/default.yaml).",
        "",
        "Synthetic sequences (`torchcap synth`, 854x480; `torchcap fit --stages refine`: real "
        "BlazePose detections, batch pose, the chain's silhouettes, refinement, silhouettes "
        "extracted again). Errors in mm, acceleration error in mm/frame^2; model IoU: the "
        "rendered template against the ground-truth masks (which include the cloth the "
        "template lacks). Targets: root-relative <= 45 mm (in a skirt: no worse than the batch "
        "stage), camera space <= 100 mm, model IoU >= 0.93, acceleration error at most 10 % "
        "above the batch stage's. The jumping jack in a skirt is not one of the issue's five "
        "sequences: it shows what a setting costs where a skirt, not the legs, draws the "
        "outline.",
        "",
        "The root-relative error is split into its part in the image plane (camera x, y) "
        "and its part in depth (camera z), both mean per joint, the root's zero included.",
        "",
        "| sequence | pose | root-relative | in the image plane | in depth | camera space "
        "| accel | model IoU |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for row in syn:
        for key, label in (("batch", "batch stage (baseline)"),
                           ("refined", "**refined (ours)**"),
                           *((k, v[0]) for k, v in ABLATIONS.items()),
                           ("oracle_true", "oracle: refined from the true pose"),
                           ("oracle_free", "oracle: from the true pose, w_stab 1")):
            s = row[key]
            lines.append(f"| {row['name']} ({row['frames']} frames) | {label} | {s['rr']:.1f} | "
                         f"{s['rr_plane']:.1f} | {s['rr_depth']:.1f} | "
                         f"{s['cam']:.1f} | {s['accel']:.2f} | {s['iou']:.3f} |")
    if syn:
        lines += ["", "Silhouettes against the ground-truth masks (mean IoU), extracted from "
                  "the batch pose and again from the refined pose (`refine.resegment`), and "
                  "the frames' refinement status:", "",
                  "| sequence | from the batch pose | from the refined pose | status | "
                  "template at the true pose (ceiling of model IoU) |",
                  "|---|---|---|---|---|"]
        for row in syn:
            st = ", ".join(f"{k} {v}" for k, v in row["status"].items())
            lines.append(f"| {row['name']} | {row['sil_batch']:.3f} | {row['sil_refined']:.3f} "
                         f"| {st} | {row['ceiling']:.3f} |")
    if dv is not None:
        lines += ["", f"DAVIS dance-twirl ({dv['frames']} real frames, 854x480, default template "
                  "sized from the detections), mean IoU against `Annotations/`; "
                  f"{dv['refined']} frames refined. Target: silhouettes after re-extraction "
                  ">= 0.88.", "",
                  "| | batch pose | refined pose |", "|---|---|---|",
                  f"| the model's mask | {dv['model_batch']:.3f} | {dv['model_refined']:.3f} |",
                  f"| the full chain's silhouettes | {dv['sil_batch']:.3f} | "
                  f"{dv['sil_refined']:.3f} |"]
    if h is not None:
        lines += ["", f"Human3.6M, {h['frames']} frames each alone (per-frame pose, silhouettes "
                  "from the chain without the motion cue, refinement without a temporal term; "
                  f"{h['refined']} refined), 12 limb joints, camera-space MPJPE: batch "
                  f"{h['before']:.1f} mm, refined {h['after']:.1f} mm. Root-relative: batch "
                  f"{h['rr_before']:.1f} mm, refined {h['rr_after']:.1f} mm. Mean depth error of "
                  f"the hips (camera z, negative is too near): batch {h['hip_z_before']:.1f} mm, "
                  f"refined {h['hip_z_after']:.1f} mm: the limbs improve, the whole body is "
                  "drawn nearer."]
    sp = syn[0].get("speed") if syn else None
    if sp:
        lines += ["", f"Speed, ms per frame ({syn[0]['name']}, {sp['size']}, default template "
                  f"{sp['vertices']} vertices, {sp['icp']} ICP rounds; each part's best of "
                  f"{SPEED_REPEATS} runs, baselines one run each; target <= 50):", "",
                  "| part | torchcap | baseline in the same run |", "|---|---|---|",
                  f"| contours of the silhouettes | {sp['contours_ms']:.1f} | |",
                  f"| posing the template (LBS) | {sp['render_ms']:.1f} | |",
                  f"| outline (batched z-buffer, {sp['icp']} rounds) | {sp['outline_ms']:.1f} | "
                  f"render service, full resolution, per frame: "
                  f"{sp['service_outline_ms'] * sp['icp']:.1f} |",
                  f"| matching (KD-tree) | {sp['match_ms']:.1f} | brute force: "
                  f"{sp['brute_match_ms']:.1f} |",
                  f"| solving (LM, closed-form Jacobian, banded solve) | {sp['solve_ms']:.1f} "
                  f"| autograd Jacobian of E_con: {sp['autograd_solve_ms']:.1f}; dense "
                  f"Cholesky of each window: {sp['dense_solve_ms']:.1f} |",
                  f"| **refinement in all** | **{sp['total_ms']:.1f}** | |"]
        t = syn[0]["timings"]
        lines += ["", f"The whole `torchcap fit --stages refine` of that sequence: "
                  f"{syn[0]['wall_ms']:.0f} ms per frame (detection {t.get('detect', 0):.0f}, "
                  f"pose {t.get('pose', 0):.0f}, refinement {t.get('refine', 0):.0f}, the two "
                  f"silhouette passes {t.get('silhouette', 0):.0f}, overlay "
                  f"{t.get('overlay', 0):.0f})."]
    return "\n".join(lines)


def run(frames: int, data: Path, skip: set[str]) -> str:
    syn = synthetic(frames, data) if "synthetic" not in skip else []
    dv = davis(data) if "davis" not in skip else None
    print("davis", dv, flush=True)
    h = h36m(data) if "h36m" not in skip else None
    print("h36m", h, flush=True)
    return report(syn, dv, h, frames)
