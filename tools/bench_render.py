"""Benchmark the z-buffer rasteriser against a painter's-algorithm baseline.

Rasterises the default template (about 20k faces), framed to fill most of the
image height, at 640x480 and 1920x1080. The baseline, measured in the same run,
is a simple painter's algorithm: faces sorted back to front and filled one by
one with OpenCV ``fillConvexPoly`` (face indices into an int32 image).

It then times ``torchcap synth`` at 854x480 (30 frames of the default template:
the CMU walk from ../shared/data when present, and a procedural walk), per
frame, beside the rasterisation alone and the painter baseline at that size.

Usage:
    python tools/bench_render.py [--repeats 10] [--write]
"""

from __future__ import annotations

import argparse
import datetime
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np
import torch
from benchlib import machine, median_ms, write_section  # tools/ is on sys.path when run as a script

SIZES = ((640, 480), (1920, 1080))
SYNTH_SIZE = (854, 480)
SYNTH_FRAMES = 30
TARGET_MS = {(640, 480): 20.0, (1920, 1080): 80.0}


def painter(vertices: torch.Tensor, faces: torch.Tensor, camera) -> np.ndarray:
    """Face-index image by painter's algorithm (no per-pixel depth test)."""
    pix = camera.project(vertices).numpy()
    depth = vertices[:, 2].numpy()[faces.numpy()].mean(1)
    order = np.argsort(-depth)  # far to near
    out = np.full((camera.height, camera.width), -1, np.int32)
    tri = np.round(pix[faces.numpy()] * 16).astype(np.int32)  # 4 fractional bits
    for f in order:
        cv2.fillConvexPoly(out, tri[f], int(f), lineType=cv2.LINE_8, shift=4)
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--write", action="store_true", help="update BENCHMARKS.md")
    args = parser.parse_args()
    from torchcap import Camera, Template
    from torchcap._alloc import keep_large_blocks
    from torchcap.render import rasterize

    t = Template.default()
    faces = t.faces
    scenes = []
    for w, h in SIZES:
        cam = Camera.from_fov(w, h, 40.0)
        p = torch.zeros(33)
        # distance at which the 1.75 m actor spans ~85 % of the image height
        p[2] = 1.75 / (0.85 * h / float(cam.K[1, 1]))
        scenes.append((w, h, cam, t.pose(p).detach()))
    # First with the default allocator, then as the torchcap command runs (freed frame
    # buffers kept for reuse, torchcap/_alloc.py); the rest of the run keeps that setting.
    plain = [median_ms(lambda cam=cam, verts=verts: rasterize(verts, faces, cam), args.repeats)
             for _, _, cam, verts in scenes]
    keep_large_blocks()
    rows = []
    for (w, h, cam, verts), first in zip(scenes, plain, strict=True):
        ours = median_ms(lambda cam=cam, verts=verts: rasterize(verts, faces, cam), args.repeats)
        base = median_ms(
            lambda cam=cam, verts=verts: painter(verts, faces, cam), max(3, args.repeats // 3)
        )
        frags = rasterize(verts, faces, cam)
        agree = float((frags.face_index.numpy() == painter(verts, faces, cam)).mean())
        rows.append((w, h, int(faces.shape[0]), ours, first, base, agree, int(frags.mask.sum())))
    header = (
        f"Machine: {machine(f'torch {torch.__version__}, {torch.get_num_threads()} threads')}."
        f"  \nCommand: `python tools/bench_render.py --repeats {args.repeats}`, "
        f"{datetime.date.today()}.  \nMedian wall time per rasterisation of the default "
        "template framed to ~85 % of the image height; the baseline is a painter's "
        "algorithm with OpenCV fillConvexPoly in the same run. Agreement: fraction of "
        "pixels with the same face index as the baseline. The torchcap column runs as the "
        "`torchcap` command does (glibc keeps freed frame buffers for reuse, "
        "torchcap/_alloc.py); the default-allocator column is the same code without that "
        "setting, measured first in the same run."
    )
    lines = [
        "| size | faces | torchcap z-buffer (ms) | target (ms) | default allocator (ms) | "
        "painter baseline (ms) | baseline / torchcap | agreement | covered pixels |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for w, h, nf, ours, first, base, agree, cov in rows:
        lines.append(
            f"| {w}x{h} | {nf} | {ours:.1f} | {TARGET_MS[(w, h)]:.0f} | {first:.1f} | "
            f"{base:.1f} | {base / ours:.2f} | {agree:.4f} | {cov} |"
        )
    lines += ["", *synth_rows(t, args.repeats)]
    table = "\n".join(lines)
    print(header)
    print()
    print(table)
    if args.write:
        bench = write_section(
            "bench_render", "## Rasteriser (`tools/bench_render.py`)", f"{header}\n\n{table}"
        )
        print(f"\nupdated {bench}")
    return 0


def synth_rows(template, repeats: int) -> list[str]:
    """Table rows timing ``torchcap synth`` per frame at 854x480."""
    from torchcap import Camera
    from torchcap.paths import shared_data_dir
    from torchcap.render import rasterize
    from torchcap.synth import SynthOptions, synthesize

    w, h = SYNTH_SIZE
    runs = [("procedural walk", SynthOptions(frames=SYNTH_FRAMES, size=SYNTH_SIZE))]
    bvh = shared_data_dir() / "bvh" / "cmu_131_01_walk.bvh"
    if bvh.is_file():
        runs.insert(0, ("CMU walk (BVH, retargeted)",
                        SynthOptions(bvh=str(bvh), frames=SYNTH_FRAMES, size=SYNTH_SIZE)))
    rows = [
        f"`torchcap synth` at {w}x{h}, {SYNTH_FRAMES} frames, default template, loose cloth "
        "(per frame: rasterise, shade with texture, composite, noise, encode):",
        "",
        "| motion | synth total per frame (ms) | of which rendering (ms) | motion set-up (s) | "
        "rasterisation alone (ms) | painter baseline (ms) |",
        "|---|---|---|---|---|---|",
    ]
    cam = Camera.from_fov(w, h, 50.0)
    faces = template.faces
    with tempfile.TemporaryDirectory() as tmp:
        for name, opts in runs:
            summary = synthesize(Path(tmp) / "seq", template, opts)
            with np.load(Path(tmp) / "seq" / "gt.npz") as gt:
                verts = torch.from_numpy(gt["vertices"][SYNTH_FRAMES // 2])
            ras = median_ms(lambda v=verts: rasterize(v, faces, cam), repeats)
            base = median_ms(lambda v=verts: painter(v, faces, cam), max(3, repeats // 3))
            tm = summary["timings"]
            rows.append(f"| {name} | {1000 * tm['total'] / summary['num_frames']:.1f} | "
                        f"{1000 * tm['render_per_frame']:.1f} | {tm['motion']:.2f} | "
                        f"{ras:.1f} | {base:.1f} |")
    return rows


if __name__ == "__main__":
    sys.exit(main())
