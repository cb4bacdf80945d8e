"""Accuracy and speed of the batch pose stage (issue: batch-based pose estimation).

Measured, each beside its baseline in the same run:

1. **Synthetic sequences** from ``torchcap synth`` (real BlazePose detections
   on the rendered video, then the batch stage): full energy; per-frame fitting
   without Ed (the baseline for the acceleration error); without E3d; the
   paper's E3d (one translation per frame). Four more **validation sequences**
   (procedural walks and waves, both templates, other views) compare the default
   E3d alignment with the paper's, so that its choice rests on more than the
   three sequences above.
2. **Human3.6M frames** (../shared/data/h36m): each frame alone, E2d + E3d,
   its own camera; the default template sized from the detections.
3. **Real video** (../shared/data/video/jumping_jacks.mp4, 300 frames):
   reprojection error against the detections; solve time per frame of the
   batch stage (detection excluded) beside per-frame independent LM and a
   generic solver (scipy ``least_squares``) on one 50-frame window.

4. **Silhouette pose refinement** (``--part refine``, tools/bench_fit_refine.py): the
   refined pose beside the batch pose on five synthetic sequences, DAVIS and Human3.6M,
   with ablations and a speed breakdown; its own section of BENCHMARKS.md.

Usage:
    python tools/bench_fit.py [--part batch|refine] [--frames 150] [--write]
"""

from __future__ import annotations

import argparse
import datetime
import math
import pickle
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import torch
from benchlib import machine, write_section  # tools/ is on sys.path when run as a script

LIMBS = ("left_shoulder", "left_elbow", "left_wrist", "right_shoulder", "right_elbow",
         "right_wrist", "left_hip", "left_knee", "left_ankle", "right_hip", "right_knee",
         "right_ankle")


def detect_video(path: Path) -> Any:
    from torchcap.detect.pipeline import JointDetector
    from torchcap.media.sources import VideoFrames

    frames = VideoFrames(path)
    try:
        return JointDetector.from_spec(None).run(frames)
    finally:
        frames.close()


def scores(est: Any, gt: torch.Tensor) -> dict[str, float]:
    from torchcap.eval import acceleration_error, mpjpe, pa_mpjpe, root_relative_mpjpe

    j = est.joints3d
    return {"rr": 1000 * float(root_relative_mpjpe(j, gt).mean()),
            "cam": 1000 * float(mpjpe(j, gt).mean()),
            "pa": 1000 * float(pa_mpjpe(j, gt).mean()),
            "accel": 1000 * float(acceleration_error(j, gt).mean()),
            "reproj": float(np.sqrt(est.energies["e2d"].mean())),
            "solve_ms": 1000 * est.timings["solve"] / j.shape[0],
            "init_ms": 1000 * est.timings["init"] / j.shape[0]}


LABELS = {"full": "E2d + E3d + Ed (ours)",
          "per_frame": "per frame, no Ed (baseline)",
          "per_frame_sides": "per frame, no Ed, sides relabelled as ours",
          "no_sides": "no left/right relabelling (ablation)",
          "global_e3d": "paper's E3d, one translation per frame, w3d 3000 (ablation)",
          "no_e3d": "no E3d (ablation)",
          "exact_2d": "detector oracle: exact 2D joints (ground truth projected), BlazePose 3D",
          "exact_3d": "detector oracle: BlazePose 2D, exact root-relative 3D joints"}
"""Rows per synthetic sequence. The two oracles replace one detector output by the ground
truth (the detector's joints of the true skeleton), so they split the error between the
detector's 2D, its 3D and the fit itself; no detector can give them."""


def relabelled(det: Any) -> Any:
    """``det`` with its 2D limb pairs relabelled as the batch stage does (``consistent_sides``)."""
    import dataclasses

    from torchcap.config import PoseConfig
    from torchcap.pose import consistent_sides, swap_sides

    cfg = PoseConfig()
    j2, c2 = torch.from_numpy(det.joints2d), torch.from_numpy(det.conf2d)
    marks = consistent_sides(j2, c2, torch.from_numpy(det.valid), cost=cfg.swap_cost,
                             min_confidence=cfg.min_confidence)
    return dataclasses.replace(det, joints2d=swap_sides(j2, marks).numpy(),
                               conf2d=swap_sides(c2, marks).numpy())


def with_exact(det: Any, camera: Any, truth: torch.Tensor, part: str) -> Any:
    """``det`` with its 2D (``part="2d"``, confidence 1) or 3D (``"3d"``) joints exact.

    The exact joints are the detector's joints of the true skeleton (``model_joints``
    applied to the ground truth), so the fit's own mapping sees exactly what it models.
    """
    import dataclasses

    from torchcap.pose.estimate import model_joints

    joints = model_joints(det) @ truth.double()  # (N, 16, 3) detector joints, camera frame
    if part == "2d":
        uv = camera.project(joints).numpy().astype(det.joints2d.dtype)
        conf = np.where(det.valid[:, None], 1.0, 0.0) * np.ones_like(det.conf2d)
        return dataclasses.replace(det, joints2d=uv, conf2d=conf.astype(det.conf2d.dtype))
    rel = (joints - joints[:, :1]).numpy().astype(det.joints3d.dtype)
    return dataclasses.replace(det, joints3d=rel)


def rendered(out: Path, template: Any, opts: Any) -> tuple[Any, Any, Any, torch.Tensor]:
    """Render a ``torchcap synth`` sequence into ``out`` and detect it.

    Returns:
        ``(detections, camera, the rendered template, ground-truth joints (N, 16, 3))``.
    """
    from torchcap.camera.camera import Camera
    from torchcap.rig.template import Template
    from torchcap.synth import synthesize

    synthesize(out, template, opts)
    det = detect_video(out / "video.mp4")
    with np.load(out / "gt.npz") as gt:
        truth = torch.from_numpy(gt["joints3d"])
    return det, Camera.from_file(out / "camera.json"), Template.load(out / "template.npz"), truth


def synthetic_cases(frames: int, data: Path) -> list[tuple[str, Path | None, Any]]:
    """The three synthetic sequences: name, template (a mesh folder, or the default) and options."""
    from torchcap.synth import SynthOptions

    bvh = str(data / "bvh" / "cmu_131_01_walk.bvh")
    mh = data / "mesh" / "makehuman_hm08"
    return [
        ("CMU walk, default template, loose shirt", None,
         SynthOptions(bvh=bvh, frames=frames, cloth="loose", seed=0)),
        ("CMU walk, MakeHuman, skirt, yaw 60, fov 40", mh,
         SynthOptions(bvh=bvh, frames=frames, cloth="skirt", seed=3, yaw_deg=60.0, fov_deg=40.0)),
        ("procedural jumping jack, default template, pitch 10", None,
         SynthOptions(motion="jumping_jack", frames=frames, cloth="loose", seed=5,
                      pitch_deg=10.0)),
    ]


def synthetic(frames: int, data: Path) -> list[dict[str, Any]]:
    from torchcap.config import PoseConfig
    from torchcap.pose import estimate_motion
    from torchcap.rig.template import Template

    cases = synthetic_cases(frames, data)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for i, (name, tpl_path, opts) in enumerate(cases):
            template = Template.load(tpl_path) if tpl_path is not None else None
            det, cam, rig, truth = rendered(Path(tmp) / f"seq{i}", template, opts)
            row: dict[str, Any] = {"name": name, "frames": int(truth.shape[0])}
            for key, cfg, per_frame in (("full", PoseConfig(), False),
                                        ("per_frame", PoseConfig(), True),
                                        ("per_frame_sides", PoseConfig(), True),
                                        ("no_sides", PoseConfig(swap_cost=0.0), False),
                                        ("global_e3d", PoseConfig(e3d_align="global",
                                                                  w3d=3000.0), False),
                                        ("no_e3d", PoseConfig(w3d=0.0), False),
                                        ("exact_2d", PoseConfig(), False),
                                        ("exact_3d", PoseConfig(), False)):
                data = (relabelled(det) if key == "per_frame_sides"
                        else with_exact(det, cam, truth, key[-2:]) if key.startswith("exact")
                        else det)
                est = estimate_motion(data, rig.skeleton, cam, cfg, per_frame=per_frame)
                row[key] = scores(est, truth)
                if key == "full":
                    row["swapped"] = tuple(int(x) for x in est.swapped.sum(0))
            rows.append(row)
            print(name, {k: row[k] for k in LABELS}, flush=True)
    return rows


VALIDATION = (
    ("procedural walk, default template, loose shirt, yaw 30", None,
     dict(motion="walk", cloth="loose", seed=11, yaw_deg=30.0)),
    ("procedural walk, MakeHuman, skirt, yaw -45, fov 45", "makehuman_hm08",
     dict(motion="walk", cloth="skirt", seed=12, yaw_deg=-45.0, fov_deg=45.0)),
    ("procedural wave, default template, loose shirt, pitch 15", None,
     dict(motion="wave", cloth="loose", seed=13, pitch_deg=15.0)),
    ("procedural wave, MakeHuman, loose shirt, yaw 75", "makehuman_hm08",
     dict(motion="wave", cloth="loose", seed=14, yaw_deg=75.0)),
)
"""Validation sequences: name, template (a mesh under ../shared/data/mesh, or the default),
and ``SynthOptions`` besides the frame count."""


def validation(frames: int, data: Path) -> list[dict[str, Any]]:
    """The default E3d alignment and the paper's on the :data:`VALIDATION` sequences."""
    from torchcap.config import PoseConfig
    from torchcap.pose import estimate_motion
    from torchcap.rig.template import Template
    from torchcap.synth import SynthOptions

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for i, (name, mesh, opts) in enumerate(VALIDATION):
            template = Template.load(data / "mesh" / mesh) if mesh else None
            det, cam, rig, truth = rendered(Path(tmp) / f"val{i}", template,
                                            SynthOptions(frames=frames, **opts))
            row: dict[str, Any] = {"name": name, "frames": int(truth.shape[0])}
            for key, cfg in (("full", PoseConfig()),
                             ("global_e3d", PoseConfig(e3d_align="global", w3d=3000.0))):
                row[key] = scores(estimate_motion(det, rig.skeleton, cam, cfg), truth)
            rows.append(row)
            print(name, {k: row[k] for k in ("full", "global_e3d")}, flush=True)
    return rows


def h36m_frames(data: Path, segmentation: bool = False) -> Iterator[dict[str, Any]]:
    """The Human3.6M frames of ../shared/data/h36m, each detected and fitted alone.

    Yields, per frame: ``image``, ``camera``, ``detections`` (one-frame result, with
    person-probability maps when ``segmentation``), ``template`` (the default one sized
    from them), ``motion`` (E2d + E3d, no Ed) and ``truth`` (the 12 :data:`LIMBS`, metres,
    camera frame), with ``limbs`` the indices of those joints in torchcap's order.
    """
    import cv2

    from torchcap.camera.camera import Camera
    from torchcap.config import PoseConfig
    from torchcap.detect.h36m import H36M_INDEX
    from torchcap.detect.pipeline import JointDetector
    from torchcap.detect.result import ResultBuilder
    from torchcap.pose import default_template_for, estimate_motion
    from torchcap.rig.joints import JOINT_INDEX

    root = data / "h36m"
    with np.load(root / "test_h36m_body3d.npz") as z:
        names, s3d = z["imgname"], z["S"]
    with open(root / "cameras.pkl", "rb") as fh:
        cams = pickle.load(fh)  # noqa: S301 - the benchmark's own shared data
    det = JointDetector.from_spec(None, segmentation=segmentation)
    ours = [JOINT_INDEX[n] for n in LIMBS]
    theirs = [H36M_INDEX[n] for n in LIMBS]
    for i, name in enumerate(names):
        subject, rest = str(name).split("/")[0], str(name).split("/")[1]
        c = cams[(subject, rest.split(".")[1])]
        img = cv2.imread(str(root / str(name)))
        camera = Camera(float(c["f"][0, 0]), float(c["f"][1, 0]), float(c["c"][0, 0]),
                        float(c["c"][1, 0]), img.shape[1], img.shape[0])
        b = ResultBuilder(det.mapping, img.shape[1], img.shape[0], 1.0, segmentation=segmentation)
        b.add(det.detect_image(img))
        r = b.build()
        template = default_template_for(r)
        est = estimate_motion(r, template.skeleton, camera, PoseConfig(), per_frame=True)
        yield {"image": img, "camera": camera, "detections": r, "template": template,
               "motion": est, "truth": s3d[i, theirs, :3], "limbs": ours}


def h36m(data: Path) -> dict[str, Any] | None:
    from torchcap.eval import pa_mpjpe

    if not (data / "h36m").is_dir():
        return None
    cam_err, rr_err, pa_err = [], [], []
    for f in h36m_frames(data):
        p = f["motion"].joints3d[0, f["limbs"]].numpy()
        g = f["truth"]
        cam_err.append(np.linalg.norm(p - g, axis=-1).mean())
        hip_p = 0.5 * (p[LIMBS.index("left_hip")] + p[LIMBS.index("right_hip")])
        hip_g = 0.5 * (g[LIMBS.index("left_hip")] + g[LIMBS.index("right_hip")])
        rr_err.append(np.linalg.norm((p - hip_p) - (g - hip_g), axis=-1).mean())
        pa_err.append(float(pa_mpjpe(torch.from_numpy(p), torch.from_numpy(g))))
    return {"frames": len(cam_err), "cam": 1000 * float(np.mean(cam_err)),
            "rr": 1000 * float(np.mean(rr_err)), "pa": 1000 * float(np.mean(pa_err))}


def scipy_window(det: Any, skeleton: Any, camera: Any) -> float:
    """Seconds for scipy least_squares (trf with LSMR, autograd Jacobian) on one 50-frame window.

    (The dense-SVD variant of trf fails to converge on this problem's Jacobian.)
    """
    from scipy.optimize import least_squares

    from torchcap.config import PoseConfig
    from torchcap.pose import estimate
    from torchcap.pose.alignment import align_joints, e3d_operator
    from torchcap.pose.data import bone_lengths_of, prepare

    cfg = PoseConfig()
    sk = estimate._float64(skeleton)
    data = prepare(det.joints2d[:50], det.conf2d[:50], det.joints3d[:50], det.valid[:50],
                   bone_lengths_of(estimate._apply(estimate.model_joints(det), sk.rest_joints)),
                   camera, min_confidence=cfg.min_confidence,
                   pck_threshold=cfg.pck_threshold, pck_radius=cfg.pck_radius)
    model = estimate.model_joints(det)
    init = estimate.initialise(data, sk, camera, model)
    lam = estimate.param_scales(cfg)
    align = e3d_operator(cfg.e3d_align)
    fn = estimate._frame_residual(sk, camera, 1.0 / lam, model, align)
    m = data.num_frames
    sw2d = (data.conf2d / 16).sqrt() / math.sqrt(m)
    sw3d = math.sqrt(cfg.w3d / 16) * data.use3d.double() / math.sqrt(m)
    d3d = align_joints(data.joints3d, align)
    null = estimate.dct_basis(m, m)[:, cfg.dct_k:]
    w_d = math.sqrt(cfg.wd / m)

    def residual_t(y: torch.Tensor) -> torch.Tensor:
        ys = y.reshape(1, m, 33)
        r = fn(ys, data.joints2d[None], sw2d[None], d3d[None], sw3d[None]).flatten()
        return torch.cat([r, w_d * (ys[0].T @ null).flatten()])

    def residual(y: np.ndarray) -> np.ndarray:
        return residual_t(torch.from_numpy(y)).numpy()

    def jac(y: np.ndarray) -> np.ndarray:
        return torch.func.jacfwd(residual_t)(torch.from_numpy(y)).numpy()

    lo = (sk.lower * lam).repeat(m).numpy()
    hi = (sk.upper * lam).repeat(m).numpy()
    y0 = np.clip((init * lam).flatten().numpy(), lo + 1e-9, hi - 1e-9)
    lo, hi = np.where(np.isfinite(lo), lo, -np.inf), np.where(np.isfinite(hi), hi, np.inf)
    t0 = time.perf_counter()
    least_squares(residual, y0, jac=jac, bounds=(lo, hi), method="trf", tr_solver="lsmr",
                  ftol=cfg.ftol, max_nfev=cfg.max_iterations)
    return time.perf_counter() - t0


def real_video(data: Path) -> dict[str, Any] | None:
    from torchcap.camera.camera import Camera
    from torchcap.config import PoseConfig
    from torchcap.pose import default_template_for, estimate_motion

    path = data / "video" / "jumping_jacks.mp4"
    if not path.is_file():
        return None
    t0 = time.perf_counter()
    det = detect_video(path)
    t_det = time.perf_counter() - t0
    camera = Camera.from_fov(int(det.width), int(det.height), PoseConfig().window and 55.0)
    template = default_template_for(det)
    full = estimate_motion(det, template.skeleton, camera, PoseConfig())
    single = estimate_motion(det, template.skeleton, camera, PoseConfig(), per_frame=True)
    n = full.joints3d.shape[0]
    conf = det.conf2d >= PoseConfig().min_confidence
    from torchcap.pose import swap_sides

    # against the detections as the fit used them (limb pairs relabelled where it swapped them)
    used = swap_sides(torch.from_numpy(det.joints2d), torch.from_numpy(full.swapped)).numpy()
    err = np.linalg.norm(full.detector_joints2d.numpy() - used, axis=-1)
    return {"frames": n, "found": int(det.valid.sum()),
            "swapped": tuple(int(x) for x in full.swapped.sum(0)),
            "reproj_px": float(err[conf & det.valid[:, None]].mean()),
            "detect_ms": 1000 * t_det / n,
            "solve_ms": 1000 * full.timings["solve"] / n,
            "init_ms": 1000 * full.timings["init"] / n,
            "per_frame_solve_ms": 1000 * single.timings["solve"] / n,
            "scipy_window_s": scipy_window(det, template.skeleton, camera),
            "window_s": full.timings["solve"] * 50 / n}


OVERLAY_PARTS = ("read_ms", "render_ms", "overlay_ms")
"""The parts of the overlay's frame pass in ``FitSummary.timings`` (per frame)."""


def whole_fit(data: Path) -> dict[str, Any] | None:
    """``torchcap fit --stages pose`` on the real video: wall time per frame and per stage."""
    from torchcap.fit.pipeline import run_fit

    path = data / "video" / "jumping_jacks.mp4"
    if not path.is_file():
        return None
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        summary = run_fit(path, out=Path(tmp) / "fit", stages="pose", quiet=True)
        wall = time.perf_counter() - t0
    n = summary.num_frames
    return {"frames": n, "wall_ms": 1000 * wall / n, "decodes": summary.decoded_passes,
            "rasterised": summary.rasterised,
            **{f"{k}_ms": 1000 * v / n for k, v in summary.timings.items()}}


def report(syn: list[dict[str, Any]], h: dict[str, Any] | None, real: dict[str, Any] | None,
           frames: int, whole: dict[str, Any] | None = None,
           val: list[dict[str, Any]] | None = None) -> str:
    lines = [
        f"Machine: {machine(f'torch {torch.__version__}, {torch.get_num_threads()} threads')}.  ",
        f"Command: `python tools/bench_fit.py --frames {frames}`, {datetime.date.today()} "
        "(allocator as the `torchcap` command sets it).",
        "",
        "Synthetic sequences (`torchcap synth`, 854x480, 30 fps; real BlazePose detections of "
        "the rendered video; errors in mm, acceleration error in mm/frame^2, reprojection "
        "RMS against the detections in px). Targets: root-relative MPJPE <= 50 mm, camera-"
        "space MPJPE <= 120 mm, acceleration error at most half of per-frame fitting.",
        "",
        "| sequence | fit | root-relative | camera space | PA | accel | reproj (px) |",
        "|---|---|---|---|---|---|---|",
    ]
    for row in syn:
        for key, label in LABELS.items():
            s = row[key]
            lines.append(f"| {row['name']} ({row['frames']} frames) | {label} | {s['rr']:.1f} | "
                         f"{s['cam']:.1f} | {s['pa']:.1f} | {s['accel']:.2f} | "
                         f"{s['reproj']:.2f} |")
    if syn:
        ratio = [r["full"]["accel"] / r["per_frame"]["accel"] for r in syn]
        sides = [r["full"]["accel"] / r["per_frame_sides"]["accel"] for r in syn]
        lines += ["", "Acceleration error, ours / per-frame: "
                  + ", ".join(f"{x:.2f}" for x in ratio) + " (target <= 0.5); against per-frame "
                  "fitting of the relabelled detections: " + ", ".join(f"{x:.2f}" for x in sides)
                  + "."]
        swaps = [r["swapped"] for r in syn]
        lines += ["", "Frames whose limb pairs the batch stage relabelled (arms/legs), per "
                  "sequence: " + ", ".join(f"{a}/{b}" for a, b in swaps) + "."]
        lines += ["", "Detector oracles (the last two rows of each sequence), root-relative / "
                  "camera mm: exact 2D with BlazePose 3D "
                  + ", ".join(f"{r['exact_2d']['rr']:.1f} / {r['exact_2d']['cam']:.1f}"
                              for r in syn)
                  + "; BlazePose 2D with exact 3D "
                  + ", ".join(f"{r['exact_3d']['rr']:.1f} / {r['exact_3d']['cam']:.1f}"
                              for r in syn)
                  + ". They show how much of the error the detector's 2D and 3D cause."]
    if val:
        lines += ["", "Validation sequences (`torchcap synth`, same set-up; they chose the "
                  "default E3d alignment and w3d): errors in mm, root-relative / camera space.",
                  "", "| sequence | ours (E3d by parts, w3d 1500) | paper's E3d (w3d 3000) |",
                  "|---|---|---|"]
        for row in val:
            f, g = row["full"], row["global_e3d"]
            lines.append(f"| {row['name']} ({row['frames']} frames) | {f['rr']:.1f} / "
                         f"{f['cam']:.1f} | {g['rr']:.1f} / {g['cam']:.1f} |")
        every = syn + val
        lines += ["", f"Mean over all {len(every)} synthetic sequences, root-relative / camera: "
                  f"ours {np.mean([r['full']['rr'] for r in every]):.1f} / "
                  f"{np.mean([r['full']['cam'] for r in every]):.1f} mm, paper's E3d "
                  f"{np.mean([r['global_e3d']['rr'] for r in every]):.1f} / "
                  f"{np.mean([r['global_e3d']['cam'] for r in every]):.1f} mm."]
    if h is not None:
        lines += ["", f"Human3.6M, {h['frames']} frames fitted one by one (E2d + E3d, no Ed, "
                  "default template sized from the detections), 12 limb joints: camera space "
                  f"{h['cam']:.1f} mm, root-relative (mid-hip) {h['rr']:.1f} mm, PA "
                  f"{h['pa']:.1f} mm."]
    if real is not None:
        lines += [
            "", f"Real video `jumping_jacks.mp4` ({real['frames']} frames 1920x1080, person "
            f"found in {real['found']}): mean reprojection error against the detections "
            f"{real['reproj_px']:.2f} px (target <= 8 px); limb pairs relabelled in "
            f"{real['swapped'][0]} (arms) and {real['swapped'][1]} (legs) frames.", "",
            "| batch stage, 300-frame clip | ms per frame |", "|---|---|",
            f"| torchcap batch LM, 50-frame windows (solve; target <= 15) | "
            f"{real['solve_ms']:.1f} |",
            f"| its initialisation (IK + closed-form root) | {real['init_ms']:.1f} |",
            f"| baseline: per-frame independent LM, no Ed | {real['per_frame_solve_ms']:.1f} |",
            f"| detection (BlazePose, tracked) | {real['detect_ms']:.1f} |",
            "", f"One 50-frame window: torchcap {real['window_s']:.2f} s; scipy least_squares "
            f"(trf + LSMR, autograd Jacobian, same residuals, same iteration cap) "
            f"{real['scipy_window_s']:.2f} s."]
    if whole is not None:
        lines += ["", "Whole `torchcap fit --stages pose` on `jumping_jacks.mp4` "
                  f"({whole['frames']} frames, 1080p, nothing cached): "
                  f"{whole['wall_ms']:.0f} ms per frame in all: "
                  f"detection {whole.get('detect_ms', 0):.0f}, pose {whole.get('pose_ms', 0):.0f}, "
                  f"overlay video {sum(whole.get(k, 0) for k in OVERLAY_PARTS):.0f} ms per frame "
                  f"(its frame pass: reading the kept frames {whole.get('read_ms', 0):.0f}, "
                  f"rasterising {whole.get('render_ms', 0):.0f}, shading, drawing and encoding "
                  f"{whole.get('overlay_ms', 0):.0f}); the input decoded {whole['decodes']} "
                  f"time(s), the template rasterised {whole['rasterised']} times."]
    return "\n".join(lines)


def _contention(frames: int, write: bool) -> int:
    import contention

    found = contention.rows("fit", frames)
    body = contention.report(found, "fit",
                             f"python tools/bench_fit.py --contention {frames} --write",
                             "`torchcap fit --stages pose` (detection, batch pose, overlay) of "
                             f"the first {frames} images of DAVIS dance-twirl (854x480)")
    print(body)
    if write:
        write_section("fit_contention", "## Fitting beside a busy process "
                      "(`tools/bench_fit.py --contention`)", body)
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=150)
    parser.add_argument("--write", action="store_true", help="update BENCHMARKS.md")
    parser.add_argument("--skip", default="",
                        help="comma list of synthetic,validation,h36m,real,whole to skip "
                        "(--part refine: synthetic,davis,h36m)")
    parser.add_argument("--part", choices=("batch", "refine"), default="batch",
                        help="batch: the batch pose stage; refine: the refine stage")
    parser.add_argument("--contention", type=int, default=None, metavar="FRAMES",
                        help="only the rows beside a busy process (tools/contention.py): "
                        "torchcap fit --stages pose of the first FRAMES DAVIS dance-twirl images")
    args = parser.parse_args()
    if args.contention is not None:
        return _contention(args.contention, args.write)
    from torchcap._alloc import keep_large_blocks
    from torchcap.paths import shared_data_dir

    keep_large_blocks()  # as the torchcap command runs (torchcap/_alloc.py)
    data = shared_data_dir()
    skip = set(filter(None, args.skip.split(",")))
    if args.part == "refine":
        from bench_fit_refine import run

        body = run(args.frames, data, skip)
        print(body)
        if args.write:
            path = write_section("bench_fit_refine",
                                 "## Silhouette pose refinement (`tools/bench_fit.py --part "
                                 "refine`)", body)
            print(f"\nupdated {path}")
        return 0
    syn = synthetic(args.frames, data) if "synthetic" not in skip else []
    val = validation(args.frames, data) if "validation" not in skip else []
    h = h36m(data) if "h36m" not in skip else None
    print("h36m", h, flush=True)
    real = real_video(data) if "real" not in skip else None
    print("real", real, flush=True)
    whole = whole_fit(data) if "whole" not in skip else None
    print("whole", whole, flush=True)
    body = report(syn, h, real, args.frames, whole, val)
    print(body)
    if args.write:
        path = write_section("bench_fit", "## Batch pose estimation (`tools/bench_fit.py`)", body)
        print(f"\nupdated {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
