"""Benchmark the exports (stage 7) and the demo: morph-target error, export time, file sizes.

1. **Morph targets** on the demo's clip (``torchcap demo``'s: the default template in a
   skirt walking, 90 frames 854x480, fitted with every stage): the mean and max distance
   (mm, world frame, all frames and vertices) between ``capture.glb``'s skinned surface and
   ``surface.npz`` for ``export.morph_targets`` K = 1, 8, 16, 32 (the default) and 64, beside
   the baseline measured in the same run: no morph targets at all (the skinned template,
   which is what an export without the surface carries).
2. **Export time** per frame (world frame + animation + morph targets, ``capture.glb``,
   ``capture.usdc``, a PLY sequence) beside the baseline of the same run: the fit's
   own time per frame (``fit.json``'s total, the export left out).
3. **File sizes** of ``capture.glb`` and ``capture.usdc``.
4. **The demo** (``--demo``): the wall time of ``torchcap demo`` with an empty models folder
   (the conversion of the detector models included), beside the same run's ``torchcap demo
   --rig`` (the rig-only demo it replaced as the first command).

Usage::

    python tools/bench_exports.py [--work DIR] [--demo] [--write]
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from benchlib import machine, write_section

ROOT = Path(__file__).resolve().parent.parent
TORCHCAP = [sys.executable, "-m", "torchcap.cli.main"]
COUNTS = (1, 8, 16, 32, 64)


def _demo_fit(work: Path) -> Path:
    """The demo's clip, fitted with every stage (reused from ``work`` when there)."""
    fit = work / "demo" / "fit"
    if not (fit / "surface.npz").is_file():
        subprocess.run([*TORCHCAP, "demo", "--out", str(work / "demo"), "--quiet"], check=True)
    return fit


def morph_rows(fit: Path, clip: Path) -> tuple[list[str], dict[str, float]]:
    from torchcap.export.capture import build_capture
    from torchcap.export.world import apply
    from torchcap.rig.template import Template

    template = Template.load(clip / "template.npz")
    with np.load(fit / "motion.npz") as m:
        params, valid, fps = torch.as_tensor(m["params"]), m["valid"], float(m["fps"])
    with np.load(fit / "surface.npz") as s:
        surface = s["vertices"]
    rows = []
    base = build_capture(template, params, fps, valid=valid)  # no morph targets
    world_surface = apply(base.world.matrix, surface)
    d = 1000.0 * np.linalg.norm(base.surface - world_surface, axis=-1)
    rows.append(f"| none (baseline: the skinned template) | {d.mean():.2f} | {d.max():.2f} | - |")
    figures = {"none_mean": float(d.mean()), "none_max": float(d.max())}
    for k in COUNTS:
        t0 = time.perf_counter()
        cap = build_capture(template, params, fps, valid=valid, surface=surface, morph_targets=k)
        seconds = time.perf_counter() - t0
        assert cap.morph is not None
        rows.append(f"| {k}{' (default)' if k == 32 else ''} | {cap.morph.error_mean_mm:.3f} | "
                    f"{cap.morph.error_max_mm:.2f} | {1000 * seconds / len(params):.1f} |")
        figures[f"k{k}_mean"] = cap.morph.error_mean_mm
        figures[f"k{k}_max"] = cap.morph.error_max_mm
    return rows, figures


def export_rows(fit: Path, clip: Path, work: Path) -> tuple[list[str], dict[str, float]]:
    from torchcap.export.capture import build_capture, write_frame_mesh, write_gltf, write_usd
    from torchcap.rig.template import Template

    template = Template.load(clip / "template.npz")
    with np.load(fit / "motion.npz") as m:
        params, valid, fps = torch.as_tensor(m["params"]), m["valid"], float(m["fps"])
    with np.load(fit / "surface.npz") as s:
        surface = s["vertices"]
    n = len(params)
    out = work / "exports"
    (out / "meshes").mkdir(parents=True, exist_ok=True)
    t: dict[str, float] = {}
    t0 = time.perf_counter()
    cap = build_capture(template, params, fps, valid=valid, surface=surface)
    t["capture (world frame, animation, 32 morph targets)"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    write_gltf(cap, out / "capture.glb")
    t["capture.glb"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    write_usd(cap, out / "capture.usdc")
    t["capture.usdc"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    for i in range(n):
        write_frame_mesh(cap, i, out / "meshes" / f"frame_{i:06d}.ply", "ply")
    t["meshes/ (PLY)"] = time.perf_counter() - t0
    info = json.loads((fit / "fit.json").read_text())
    fit_s = float(info["timings"]["total"]) - float(info["timings"].get("export", 0.0))
    rows = [f"| {name} | {1000 * s / n:.1f} |" for name, s in t.items()]
    rows.append(f"| all exports | {1000 * sum(t.values()) / n:.1f} |")
    rows.append(f"| baseline: the fit itself (fit.json total, export left out) | "
                f"{1000 * fit_s / n:.1f} |")
    sizes = {name: (out / name).stat().st_size / 1e6 for name in ("capture.glb", "capture.usdc")}
    return rows, {**{k: v / n for k, v in t.items()}, "fit_per_frame": fit_s / n, **sizes}


def demo_rows(work: Path) -> list[str]:
    env = dict(os.environ, TORCHCAP_MODELS=tempfile.mkdtemp(prefix="models-", dir=work))
    rows = []
    for label, extra in (("torchcap demo (models converted first)", []),
                         ("baseline: torchcap demo --rig", ["--rig"])):
        out = work / ("demo_timed" + ("_rig" if extra else ""))
        t0 = time.perf_counter()
        subprocess.run([*TORCHCAP, "demo", "--out", str(out), "--quiet", *extra], check=True,
                       env=env, stdout=subprocess.DEVNULL)
        rows.append(f"| {label} | {time.perf_counter() - t0:.1f} |")
        print(rows[-1], flush=True)
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--work", type=Path, default=None, help="working folder (kept)")
    parser.add_argument("--demo", action="store_true", help="also time torchcap demo")
    parser.add_argument("--write", action="store_true", help="record in BENCHMARKS.md")
    args = parser.parse_args()
    work = args.work or Path(tempfile.mkdtemp(prefix="bench_exports-"))
    work.mkdir(parents=True, exist_ok=True)
    fit = _demo_fit(work)
    clip = fit.parent / "clip"
    mrows, _ = morph_rows(fit, clip)
    erows, figures = export_rows(fit, clip, work)
    body = [f"Machine: {machine('torch ' + torch.__version__)}. Command: `python "
            f"tools/bench_exports.py{' --demo' if args.demo else ''} --write`, "
            f"{datetime.date.today().isoformat()}.", "",
            "The demo's clip (default template in a skirt, walk, 90 frames 854x480) fitted "
            "with every stage; distances in the world frame over all frames and vertices "
            "between capture.glb's skinned surface and surface.npz.", "",
            "| morph targets K | mean (mm) | max (mm) | build time (ms/frame) |",
            "|---|---|---|---|", *mrows, "",
            "| export | ms per frame |", "|---|---|", *erows, "",
            f"File sizes: capture.glb {figures['capture.glb']:.1f} MB, capture.usdc "
            f"{figures['capture.usdc']:.1f} MB (90 frames, 10k vertices)."]
    if args.demo:
        body += ["", "| command (fresh models folder) | wall time (s) |", "|---|---|",
                 *demo_rows(work)]
    text = "\n".join(body)
    print(text)
    if args.write:
        write_section("exports", "## Exports and the demo (`tools/bench_exports.py`)", text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
