"""Benchmark: the same capture at three video resolutions (reference pixels, torchcap.camera.scale).

The same synthetic scene (``torchcap synth``, the same seed, camera and motion) is rendered at
428x240, 854x480 and 1708x960 and fitted with ``torchcap fit --stages surface`` three times on each
video, in the same run:

* **ours**: the default, pixel residuals weighed in reference pixels
  (``solver.reference_px_per_m``, the default of :class:`torchcap.config.SolverConfig`);
* the earlier default reference, 270 px per metre (the finest view the weights were tuned on);
* **baseline**: the video's own pixels (``solver.reference_px_per_m 0``, torchcap before it).

Rows: root-relative and camera-space MPJPE (mm) and the acceleration error (mm/frame^2) of the
batch and the refined pose, and of the surface its Procrustes-aligned error over the cloth
region, its camera-space vertex error and its IoU against the true masks (as
``tools/bench_surface.py`` measures them). A capture should not get worse when the same scene
is filmed more finely.

Usage::

    python tools/bench_resolution.py [--frames 90] [--write]
"""

from __future__ import annotations

import argparse
import datetime
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import torch
from bench_surface import CLOTH_MM, scores
from benchlib import machine, write_section

SIZES = ((428, 240), (854, 480), (1708, 960))
EARLIER_REF = 270.0
"""The default reference before it became 200 px per metre."""


def refs() -> tuple[tuple[str, float], ...]:
    """``(label, solver.reference_px_per_m)`` of the rows fitted on each video."""
    from torchcap.config import SolverConfig

    return (("ours", float(SolverConfig().reference_px_per_m)),
            (f"the earlier default ({EARLIER_REF:g} px per metre)", EARLIER_REF),
            ("baseline: the video's pixels", 0.0))


def cases(frames: int, data: Path) -> list[tuple[str, dict[str, Any]]]:
    """Name and ``SynthOptions`` fields (all but the size) of each scene."""
    bvh = str(data / "bvh" / "cmu_131_01_walk.bvh")
    return [
        ("CMU walk, default template, loose shirt",
         dict(bvh=bvh, frames=frames, cloth="loose", seed=0)),
        ("jumping jack, default template, loose shirt, pitch 10",
         dict(motion="jumping_jack", frames=frames, cloth="loose", seed=5, pitch_deg=10.0)),
    ]


def _pose_scores(template: Any, params: np.ndarray, truth: np.ndarray) -> dict[str, float]:
    from torchcap.eval import acceleration_error, mpjpe, root_relative_mpjpe

    with torch.no_grad():
        j = template.skeleton.double()(torch.as_tensor(params, dtype=torch.float64)).joints
    t = torch.as_tensor(truth, dtype=torch.float64)
    return {"rr": 1000 * float(root_relative_mpjpe(j, t).mean()),
            "cam": 1000 * float(mpjpe(j, t).mean()),
            "accel": 1000 * float(acceleration_error(j, t).mean())}


def run_case(seq: Path, out: Path, ref: float) -> dict[str, Any]:
    from torchcap.camera.camera import Camera
    from torchcap.fit.pipeline import run_fit
    from torchcap.io.masks import load_masks
    from torchcap.rig.template import Template

    run_fit(seq / "video.mp4", template=seq / "template.npz", intrinsics=seq / "camera.json",
            out=out, stages="surface", quiet=True,
            overrides=[f"solver.reference_px_per_m={ref}"])
    template = Template.load(seq / "template.npz")
    camera = Camera.from_file(seq / "camera.json")
    with np.load(seq / "gt.npz") as gt:
        joints = gt["joints3d"].astype(np.float64)
        verts = torch.from_numpy(gt["vertices"]).double()
        gt_params = torch.from_numpy(gt["params"]).double()
    with np.load(out / "motion.npz") as z:
        params, batch = z["params"], z["params_batch"]
    with np.load(out / "surface.npz") as z:
        surface = torch.from_numpy(z["vertices"])
    with torch.no_grad():
        at_truth = template.pose(gt_params.to(template.vertices.dtype)).double()
    cloth = (verts - at_truth).norm(dim=-1).mean(0) > CLOTH_MM / 1000
    return {"batch": _pose_scores(template, batch, joints),
            "refined": _pose_scores(template, params, joints),
            "surface": scores(template, camera, surface, verts, cloth, load_masks(seq / "gt.npz"))}


def measure(frames: int, data: Path) -> list[dict[str, Any]]:
    from torchcap.camera.camera import Camera
    from torchcap.synth import SynthOptions, synthesize

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for i, (name, opts) in enumerate(cases(frames, data)):
            for w, h in SIZES:
                seq = Path(tmp) / f"seq{i}_{w}"
                synthesize(seq, None, SynthOptions(size=(w, h), **opts))
                with np.load(seq / "gt.npz") as gt:
                    z = gt["joints3d"][:, 0, 2]
                k = Camera.from_file(seq / "camera.json").K.double()
                ppm = float(np.median(0.5 * float(k[0, 0] + k[1, 1]) / z))
                for label, ref in refs():
                    got = run_case(seq, Path(tmp) / f"fit{i}_{w}_{ref:g}", ref)
                    row = {"name": name, "size": (w, h), "px_per_m": ppm, "label": label, **got}
                    rows.append(row)
                    print(name, w, h, label, {k: row[k] for k in ("batch", "refined")},
                          flush=True)
    return rows


def report(rows: list[dict[str, Any]], frames: int) -> str:
    lines = [
        f"Machine: {machine(f'torch {torch.__version__}')}.  ",
        f"Command: `python tools/bench_resolution.py --frames {frames} --write`, "
        f"{datetime.date.today()}.",
        "",
        "The same synthetic scene (`torchcap synth`, same seed, camera, motion and cloth) at "
        "three resolutions, each video fitted three times in the same run with "
        "`torchcap fit --stages surface` (real BlazePose detections, the chain's silhouettes): "
        "ours weighs the pixel "
        f"residuals in reference pixels (`solver.reference_px_per_m {refs()[0][1]:g}`, the "
        f"default, docs/conventions.md), beside the earlier default ({EARLIER_REF:g}) and the "
        "baseline in the video's own pixels (`0`, torchcap before the reference). Pose: "
        "root-relative / camera-space MPJPE (mm) / acceleration error (mm/frame^2); "
        "surface: Procrustes-aligned error over the cloth region / camera-space vertex error "
        "(mm) / IoU against the true masks. px/m: the actor's median pixels per metre.",
        "",
        "| scene | size | px/m | weighting | batch pose | refined pose | surface |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        b, p, s = r["batch"], r["refined"], r["surface"]
        lines.append(
            f"| {r['name']} | {r['size'][0]}x{r['size'][1]} | {r['px_per_m']:.0f} | "
            f"{'**ours**' if r['label'] == 'ours' else r['label']} | "
            f"{b['rr']:.1f} / {b['cam']:.1f} / {b['accel']:.2f} | "
            f"{p['rr']:.1f} / {p['cam']:.1f} / {p['accel']:.2f} | "
            f"{s['cloth']:.1f} / {s['cam']:.1f} / {s['iou']:.3f} |")
    ref = refs()[0][1]
    lines += ["", f"A view coarser than the reference keeps its own pixels "
              f"(torchcap/camera/scale.py): where the actor is seen at less than {ref:g} px per "
              "metre in every frame, the rows of a video are the same under each weighting. "
              f"A finer view is weighed as at {ref:g} px per metre.", ""]
    fine = [r for r in rows if r["size"] == SIZES[-1]]
    for name in dict.fromkeys(r["name"] for r in fine):
        cam = {r["label"]: r["refined"]["cam"] for r in fine if r["name"] == name}
        base = {r["label"]: r["refined"]["cam"] for r in rows
                if r["name"] == name and r["size"] == SIZES[1] and r["label"] == "ours"}
        lines.append(f"- {name}, refined camera-space error at {SIZES[-1][0]}x{SIZES[-1][1]}: "
                     + ", ".join(f"{k} {v:.1f} mm" for k, v in cam.items())
                     + "".join(f"; at {SIZES[1][0]}x{SIZES[1][1]}, ours {v:.1f} mm"
                               for v in base.values()) + ".")
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=90)
    parser.add_argument("--write", action="store_true", help="update BENCHMARKS.md")
    args = parser.parse_args()
    from torchcap._alloc import keep_large_blocks
    from torchcap.paths import shared_data_dir

    keep_large_blocks()
    body = report(measure(args.frames, shared_data_dir()), args.frames)
    print(body)
    if args.write:
        path = write_section("bench_resolution", "## The same capture at three resolutions "
                             "(`tools/bench_resolution.py`)", body)
        print(f"\nupdated {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
