"""Benchmark the non-rigid surface stage (stage 6): accuracy, speed and memory.

1. **Synthetic sequences** (``torchcap synth``: exact cloth motion, ground-truth vertices
   on the template's topology): the CMU walk and the procedural jumping jack, each with
   the loose shirt and the skirt, default template. Each goes through
   ``torchcap fit --stages surface`` (real BlazePose detections, the chain's
   silhouettes). Rows, all from the same run: the batch pose's skinned template, the
   refined pose's skinned template (the baseline the targets name), the surface (ours),
   and two references: the template at the true pose, and the surface solved from the
   true pose and the true masks (the stage alone, without the pose stages' errors).

   Figures: per-frame Procrustes-aligned mean vertex distance over the whole mesh and
   over the cloth region (vertices whose true cloth displacement averages > 5 mm),
   camera-space vertex distance, silhouette IoU against the ground-truth masks, and the
   vertex acceleration error (mm/frame^2).
2. **DAVIS dance-twirl** (``../shared/data/davis``): IoU of the final mesh's mask and of
   the refined template's against the annotations, and two overlay frames as PNG.
3. **Speed** (854x480, the 10k-vertex default template, 1000 nodes): ms per frame of each
   part, beside a baseline in the same run: the same solve with exact inner solves
   (``pcg_tol`` 1e-8, 200 conjugate-gradient iterations).
4. **Memory**: peak RSS of a process that runs the surface stage on a 300-frame clip
   (the procedural walk: the CMU walk has 249 frames at 30 fps).

Usage::

    python tools/bench_surface.py [--frames 60] [--skip synthetic,davis,memory] [--write]
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from benchlib import davis_masks, machine, write_section

ROOT = Path(__file__).resolve().parent.parent
IMAGES = ROOT / "docs" / "images"
CLOTH_MM = 5.0  # a vertex is in the cloth region when its true cloth offset averages above this


def cases(frames: int, data: Path) -> list[tuple[str, Any]]:
    from torchcap.synth import SynthOptions

    bvh = str(data / "bvh" / "cmu_131_01_walk.bvh")
    return [
        ("CMU walk, loose shirt", SynthOptions(bvh=bvh, frames=frames, cloth="loose", seed=0)),
        ("CMU walk, skirt, yaw 30", SynthOptions(bvh=bvh, frames=frames, cloth="skirt", seed=7,
                                                 yaw_deg=30.0)),
        ("jumping jack, loose shirt", SynthOptions(motion="jumping_jack", frames=frames,
                                                   cloth="loose", seed=5, pitch_deg=10.0)),
        ("jumping jack, skirt", SynthOptions(motion="jumping_jack", frames=frames,
                                             cloth="skirt", seed=6)),
    ]


def _masks(template: Any, camera: Any, vertices: torch.Tensor) -> np.ndarray:
    from torchcap.render.rasterize import coverage_depth

    out = []
    for a in range(0, vertices.shape[0], 16):
        m, _ = coverage_depth(vertices[a:a + 16].float(), template.faces, camera)
        out.append(m.numpy())
    return np.concatenate(out)


def scores(template: Any, camera: Any, verts: torch.Tensor, truth: torch.Tensor,
           cloth: torch.Tensor, gt_masks: np.ndarray) -> dict[str, float]:
    """The figures of a vertex sequence ``(N, V, 3)`` against the truth (module doc)."""
    from torchcap.eval.metrics import procrustes_align, silhouette_iou

    v, g = verts.double(), truth.double()
    aligned = procrustes_align(v, g)
    d = (aligned - g).norm(dim=-1)
    acc = (v[2:] - 2 * v[1:-1] + v[:-2]) - (g[2:] - 2 * g[1:-1] + g[:-2])
    return {"all": 1000 * float(d.mean()), "cloth": 1000 * float(d[:, cloth].mean()),
            "cam": 1000 * float((v - g).norm(dim=-1).mean()),
            "iou": float(silhouette_iou(_masks(template, camera, v), gt_masks).mean()),
            "accel": 1000 * float(acc.norm(dim=-1).mean())}


def synthetic(frames: int, data: Path) -> list[dict[str, Any]]:
    from torchcap.camera.camera import Camera
    from torchcap.config import load_config
    from torchcap.fit.pipeline import run_fit
    from torchcap.io.masks import load_masks
    from torchcap.rig.template import Template
    from torchcap.surface import STATUS_NAMES, refine_surface
    from torchcap.synth import synthesize

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for i, (name, opts) in enumerate(cases(frames, data)):
            seq, out = Path(tmp) / f"seq{i}", Path(tmp) / f"fit{i}"
            synthesize(seq, None, opts)
            t0 = time.perf_counter()
            summary = run_fit(seq / "video.mp4", template=seq / "template.npz",
                              intrinsics=seq / "camera.json", out=out, stages="surface",
                              quiet=True)
            wall = time.perf_counter() - t0
            template = Template.load(seq / "template.npz")
            camera = Camera.from_file(seq / "camera.json")
            with np.load(seq / "gt.npz") as gt:
                truth = torch.from_numpy(gt["vertices"]).double()
                gt_params = torch.from_numpy(gt["params"]).double()
            gt_masks = load_masks(seq / "gt.npz")
            with np.load(out / "motion.npz") as z:
                params, batch = z["params"], z["params_batch"]
            with np.load(out / "surface.npz") as z:
                surface = torch.from_numpy(z["vertices"])
                status = z["status"]
            with torch.no_grad():
                def posed(p: Any, t: Any = template) -> torch.Tensor:
                    return t.pose(torch.as_tensor(p).to(t.vertices.dtype))
                at_truth = posed(gt_params)
                cloth = (truth - at_truth.double()).norm(dim=-1).mean(0) > CLOTH_MM / 1000
                row: dict[str, Any] = {"name": name, "frames": int(truth.shape[0]),
                                       "cloth_vertices": int(cloth.sum())}
                for key, verts in (("batch", posed(batch)), ("refined", posed(params)),
                                   ("surface", surface), ("truth_pose", at_truth)):
                    row[key] = scores(template, camera, verts, truth, cloth, gt_masks)
            oracle = refine_surface(gt_masks, template, camera, gt_params, load_config())
            row["oracle"] = scores(template, camera, torch.from_numpy(oracle.vertices), truth,
                                   cloth, gt_masks)
            row["status"] = {STATUS_NAMES[k]: int(c) for k, c in
                             enumerate(np.bincount(status, minlength=len(STATUS_NAMES))) if c}
            row["wall_ms"] = 1000 * wall / truth.shape[0]
            row["timings"] = {k: 1000 * v / truth.shape[0] for k, v in summary.timings.items()}
            if i == 1:
                _frame_png(out / "overlay.mp4", frames // 2, IMAGES / "surface_skirt_walk.png")
            if i == 0:
                row["speed"] = speed(template, camera, params, load_masks(
                    out / "silhouettes.npz"))
            rows.append(row)
            print(name, {k: row[k] for k in ("refined", "surface", "oracle", "status")},
                  flush=True)
    return rows


def speed(template: Any, camera: Any, params: np.ndarray, masks: np.ndarray
          ) -> dict[str, Any]:
    """Per-frame ms of the surface stage's parts, and the exact-inner-solve baseline."""
    from torchcap.config import load_config
    from torchcap.surface import refine_surface, template_graph

    cfg = load_config()
    t0 = time.perf_counter()
    graph = template_graph(template, cfg.surface)
    graph_s = time.perf_counter() - t0
    n = len(params)
    p = torch.from_numpy(params)
    res = refine_surface(masks, template, camera, p, cfg, graph=graph)
    out: dict[str, Any] = {f"{k}_ms": 1000 * v / n for k, v in res.timings.items()}
    exact = dataclasses.replace(cfg, surface=dataclasses.replace(cfg.surface, pcg_tol=1e-8,
                                                                 pcg_iterations=200))
    m = min(n, 20)
    base = refine_surface(masks[:m], template, camera, p[:m], exact, graph=graph)
    out["exact_ms"] = 1000 * base.timings["total"] / m
    out["exact_cost"] = float(base.cost[base.status == 0].mean())
    out["ours_cost_first"] = float(res.cost[:m][res.status[:m] == 0].mean())
    out["graph_s"] = graph_s
    out["nodes"] = graph.num_nodes
    out["vertices"] = int(template.num_vertices)
    out["size"] = f"{camera.width}x{camera.height}"
    s = cfg.surface
    out["what"] = (f"{s.icp_iterations} ICP rounds x {s.max_iterations} LM iterations, at most "
                   f"{s.pcg_iterations} PCG iterations each (block-Jacobi), windows of "
                   f"{s.window} frames")
    return out


def _frame_png(video: Path, index: int, path: Path) -> None:
    cap = cv2.VideoCapture(str(video))
    cap.set(cv2.CAP_PROP_POS_FRAMES, index)
    ok, frame = cap.read()
    cap.release()
    if ok:
        path.parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(path), frame)


def davis(data: Path) -> dict[str, Any] | None:
    from torchcap.camera.camera import Camera
    from torchcap.detect.result import DetectionResult
    from torchcap.eval.metrics import silhouette_iou
    from torchcap.fit.pipeline import run_fit
    from torchcap.pose import default_template_for

    root = data / "davis" / "dance-twirl"
    if not root.is_dir():
        return None
    names, truth = davis_masks(root)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "fit"
        t0 = time.perf_counter()
        run_fit(images=root / "JPEGImages", out=out, stages="surface", quiet=True)
        wall = time.perf_counter() - t0
        with np.load(out / "motion.npz") as z:
            params, k = z["params"], z["K"]
        with np.load(out / "surface.npz") as z:
            surface, status = torch.from_numpy(z["vertices"]), z["status"]
        camera = Camera(float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2]),
                        truth.shape[2], truth.shape[1])
        template = default_template_for(DetectionResult.load(out / "detections.npz"))
        with torch.no_grad():
            refined = template.pose(torch.from_numpy(params).to(template.vertices.dtype))
        for i in (20, 60):
            _frame_png(out / "overlay.mp4", i, IMAGES / f"surface_dance_twirl_{i:03d}.png")
        return {"frames": len(names), "wall_ms": 1000 * wall / len(names),
                "refined": float(silhouette_iou(_masks(template, camera, refined),
                                                truth).mean()),
                "surface": float(silhouette_iou(_masks(template, camera, surface),
                                                truth).mean()),
                "surfaced": int((status == 0).sum())}


MEMORY_SCRIPT = """
import resource, sys, time, torch
from pathlib import Path
from torchcap.camera.camera import Camera
from torchcap.config import load_config
from torchcap.io.masks import load_masks
from torchcap.rig.template import Template
from torchcap.surface import refine_surface
import numpy as np
seq = Path(sys.argv[1])
t = Template.load(seq / "template.npz"); cam = Camera.from_file(seq / "camera.json")
with np.load(seq / "gt.npz") as z:
    p = torch.from_numpy(z["params"]).double()
masks = load_masks(seq / "gt.npz")
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
t0 = time.perf_counter()
res = refine_surface(masks, t, cam, p, load_config())
print(before, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, time.perf_counter() - t0)
"""


def memory(data: Path, frames: int = 300) -> dict[str, Any]:
    """Peak RSS (MiB) of a process running the surface stage on ``frames`` frames."""
    from torchcap.synth import SynthOptions, synthesize

    with tempfile.TemporaryDirectory() as tmp:
        seq = Path(tmp) / "long"
        synthesize(seq, None, SynthOptions(motion="walk", frames=frames, cloth="loose",
                                           seed=1))
        run = subprocess.run([sys.executable, "-c", MEMORY_SCRIPT, str(seq)], check=True,
                             capture_output=True, text=True)
        before, peak, seconds = run.stdout.split()
    return {"frames": frames, "start_mib": int(before) / 1024, "peak_mib": int(peak) / 1024,
            "seconds": float(seconds)}


def _row(label: str, s: dict[str, float]) -> str:
    return (f"| {label} | {s['all']:.1f} | {s['cloth']:.1f} | {s['cam']:.1f} | {s['iou']:.3f} "
            f"| {s['accel']:.2f} |")


def report(syn: list[dict[str, Any]], dv: dict[str, Any] | None, mem: dict[str, Any] | None,
           frames: int) -> str:
    lines = [
        f"Machine: {machine(f'torch {torch.__version__}, {torch.get_num_threads()} threads')}.  ",
        f"Command: `python tools/bench_surface.py --frames {frames}`, {datetime.date.today()}. "
        "Default config (configs/default.yaml).",
        "",
        "Synthetic sequences (`torchcap synth`, 854x480, default template; `torchcap fit "
        "--stages surface`: real BlazePose detections, batch and refined pose, the chain's "
        "silhouettes). Vertex errors in mm against the true vertices (same topology): "
        "Procrustes-aligned per frame over the whole mesh and over the cloth region "
        f"(true cloth offset > {CLOTH_MM:g} mm on average), and camera space; IoU of the "
        "mesh's mask against the true masks; vertex acceleration error in mm/frame^2. "
        "Targets: cloth-region error >= 40 % below the refined template's, IoU >= 0.96, "
        "acceleration error no higher than the refined template's.",
        "",
    ]
    for row in syn:
        lines += [f"**{row['name']}** ({row['frames']} frames, {row['cloth_vertices']} cloth "
                  "vertices; status " + ", ".join(f"{k} {v}" for k, v in row["status"].items())
                  + ")", "",
                  "| mesh | whole (PA) | cloth (PA) | camera space | IoU | accel |",
                  "|---|---|---|---|---|---|",
                  _row("batch pose, skinned template", row["batch"]),
                  _row("refined pose, skinned template (baseline)", row["refined"]),
                  _row("**surface (ours)**", row["surface"]),
                  _row("reference: template at the true pose", row["truth_pose"]),
                  _row("reference: surface from the true pose and true masks", row["oracle"]),
                  ""]
        r, s = row["refined"]["cloth"], row["surface"]["cloth"]
        lines[-1:] = ["", f"Cloth-region error {r:.1f} -> {s:.1f} mm ({100 * (r - s) / r:.0f} % "
                      "lower; target 40 %); from the true pose the stage alone gives "
                      f"{row['truth_pose']['cloth']:.1f} -> {row['oracle']['cloth']:.1f} mm.",
                      ""]
    if dv is not None:
        lines += [f"DAVIS dance-twirl ({dv['frames']} real frames, 854x480, default template "
                  f"sized from the detections; {dv['surfaced']} frames deformed), mean IoU "
                  "against `Annotations/` (targets: >= 0.90 and >= 0.05 above the refined "
                  "template):", "",
                  "| mesh | IoU |", "|---|---|",
                  f"| refined pose, skinned template (baseline) | {dv['refined']:.3f} |",
                  f"| **surface (ours)** | {dv['surface']:.3f} |", "",
                  "![dance-twirl overlay, frame 20](docs/images/surface_dance_twirl_020.png) "
                  "![dance-twirl overlay, frame 60](docs/images/surface_dance_twirl_060.png) "
                  "![skirt walk overlay](docs/images/surface_skirt_walk.png)", ""]
    sp = syn[0].get("speed") if syn else None
    if sp:
        lines += [f"Speed, ms per frame ({syn[0]['name']}, {sp['size']}, {sp['vertices']} "
                  f"vertices, {sp['nodes']} nodes; {sp['what']}; target <= 500):", "",
                  "| part | ms per frame |", "|---|---|"]
        for part in ("contours", "deform", "outline", "match", "solve", "other"):
            lines.append(f"| {part} | {sp.get(part + '_ms', 0.0):.1f} |")
        lines += [f"| **surface stage in all** | **{sp['total_ms']:.1f}** |",
                  f"| baseline in the same run: exact inner solves (pcg_tol 1e-8, 200 "
                  f"iterations), first 20 frames | {sp['exact_ms']:.1f} |", "",
                  f"Final point-to-line cost on those 20 frames: ours {sp['ours_cost_first']:.3f}"
                  f" px^2, exact inner solves {sp['exact_cost']:.3f} px^2. Building the graph "
                  f"(once per template) took {sp['graph_s']:.2f} s. LiveCap runs 3 Gauss-Newton "
                  "x 4 PCG iterations per frame on a GPU.", ""]
        t = syn[0]["timings"]
        lines += [f"The whole `torchcap fit --stages surface` of that sequence: "
                  f"{syn[0]['wall_ms']:.0f} ms per frame (surface {t.get('surface', 0):.0f}, "
                  f"refine {t.get('refine', 0):.0f}, detection {t.get('detect', 0):.0f}).", ""]
    if mem is not None:
        lines += [f"Memory: the surface stage on a {mem['frames']}-frame 854x480 clip (true "
                  f"pose and masks given) peaked at {mem['peak_mib']:.0f} MiB of RSS, of which "
                  f"{mem['start_mib']:.0f} MiB before it started (imports, masks, template); "
                  f"{mem['seconds']:.0f} s. Target <= 2048 MiB."]
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--skip", default="", help="comma list of synthetic,davis,memory")
    parser.add_argument("--data", default=str(ROOT.parent / "shared" / "data"))
    parser.add_argument("--write", action="store_true", help="update BENCHMARKS.md")
    args = parser.parse_args()
    skip = set(filter(None, args.skip.split(",")))
    data = Path(args.data)
    mem = memory(data) if "memory" not in skip else None
    print("memory", mem, flush=True)
    syn = synthetic(args.frames, data) if "synthetic" not in skip else []
    dv = davis(data) if "davis" not in skip else None
    print("davis", dv, flush=True)
    body = report(syn, dv, mem, args.frames)
    print(body)
    print("max RSS of this process (MiB):",
          resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
    if args.write:
        path = write_section("bench_surface", "## Non-rigid surface (`tools/bench_surface.py`)",
                             body)
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
