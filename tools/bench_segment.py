"""Accuracy and speed of the silhouette stage (issue: automatic silhouette extraction).

Measured, each beside its baseline in the same run:

1. **DAVIS dance-twirl** (../shared/data/davis/dance-twirl, 90 frames 854x480,
   ground-truth masks): mean IoU of

   * the full chain: BlazePose detection (with its person-probability maps),
     batch pose estimation with the default template sized from the
     detections, model masks ``M``/``R``, trimap, segmentation;
   * trimaps made from the ground-truth masks by the same erode/dilate rule
     (``R`` empty), which isolates the segmenter;

   each with torchcap's segmenter with and without the motion cue and with and
   without the person-probability cue, beside ``cv2.grabCut`` (5 iterations)
   on the same trimaps, and beside the person-probability map alone (> 0.5);
   * a ceiling of GrabCut's energy on the ground-truth trimaps: colour models
     fitted on the ground-truth labels themselves and kept fixed
     (``segment_frame(colour_labels=...)``), with and without the
     person-probability cue, 5 and 20 components. No segmenter can learn
     better colour models than these, so the figures bound what the colour
     term contributes on this clip.
2. **Synthetic** ``torchcap synth`` sequences: the full chain on the rendered
   video, IoU against ``gt.npz`` masks.
3. **Speed** per frame at 854x480 and 1080p (the DAVIS frames and their
   full-chain masks resized to 1920x1080): model masks (rasterising ``M`` and
   ``R``), trimap morphology (OpenCV, beside kornia's), and the segmenter's
   parts (GMM fitting, graph construction, max-flow, post-processing), beside
   ``cv2.grabCut`` with 5 iterations on the same trimaps.

Usage:
    python tools/bench_segment.py [--frames 60] [--speed-frames 15] [--write]
        [--skip davis,synthetic,speed]
"""

from __future__ import annotations

import argparse
import copy
import datetime
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from benchlib import machine, write_section  # tools/ is on sys.path when run as a script

from torchcap.eval.metrics import silhouette_iou

DAVIS = ("davis", "dance-twirl")
VARIANTS = {
    "full": "torchcap: motion + person-prob cues (default)",
    "no_motion": "torchcap: person-prob cue, no motion cue",
    "no_prob": "torchcap: motion cue, no person-prob cue",
    "plain": "torchcap: neither cue",
    "opencv": "baseline: cv2.grabCut, 5 iterations (`--segmenter opencv`)",
}


def iou(a: np.ndarray, b: np.ndarray) -> float:
    return float(silhouette_iou(a, b))


def detect(frames: Any) -> Any:
    from torchcap.detect.pipeline import JointDetector

    try:
        return JointDetector.from_spec(None, segmentation=True).run(frames, segmentation=True)
    finally:
        frames.close()


def chain_masks(det: Any, width: int, height: int, camera: Any = None,
                template: Any = None) -> tuple[list[tuple[np.ndarray, np.ndarray]], Any, Any]:
    """Batch pose on the detections, then the model masks; returns (masks, params, template)."""
    from torchcap.config import load_config
    from torchcap.fit.inputs import resolve_camera
    from torchcap.pose import estimate_motion
    from torchcap.pose.actor import default_template_for
    from torchcap.silhouette.stage import model_masks

    cfg = load_config(None, [])
    tm = template if template is not None else default_template_for(det)
    cam = camera if camera is not None else resolve_camera(width, height, config=cfg)
    est = estimate_motion(det, copy.deepcopy(tm.skeleton), cam, cfg.pose)
    return list(model_masks(tm, est.params, cam, cfg.silhouette)), est.params, tm


def variant_config(key: str) -> Any:
    from torchcap.config import SilhouetteConfig

    base = SilhouetteConfig()
    if key == "no_motion":
        return replace(base, motion_weight=0.0)
    if key == "no_prob":
        return replace(base, person_prob_weight=0.0)
    if key == "plain":
        return replace(base, motion_weight=0.0, person_prob_weight=0.0)
    return base


def score_variants(frames: list[np.ndarray], masks: list[tuple[np.ndarray, np.ndarray]],
                   prob: np.ndarray | None, truth: list[np.ndarray]) -> dict[str, float]:
    from torchcap.silhouette.stage import extract_silhouettes

    out: dict[str, float] = {}
    for key in VARIANTS:
        seg = "opencv" if key == "opencv" else "torchcap"
        res = extract_silhouettes(frames, masks, variant_config(key), seg, prob=prob)
        out[key] = float(np.mean([iou(m, g) for m, g in zip(res.masks, truth, strict=True)]))
        print(f"  {key}: {out[key]:.4f}", flush=True)
    if prob is not None:
        h, w = truth[0].shape
        out["prob_only"] = float(np.mean([
            iou(cv2.resize(p, (w, h), interpolation=cv2.INTER_LINEAR) > 127, g)
            for p, g in zip(prob, truth, strict=True)]))
    out["model"] = float(np.mean([iou(m, g) for (m, _), g in zip(masks, truth, strict=True)]))
    return out


KNOWN_COLOURS = (("known_prob", 5, True), ("known", 5, False), ("known_prob_k20", 20, True),
                 ("known_k20", 20, False))
"""The known-colour-model ceilings: key, GMM components, person-probability cue."""


def known_colours(frames: list[np.ndarray], truth: list[np.ndarray],
                  prob: np.ndarray | None) -> dict[str, float]:
    """Mean IoU on ground-truth trimaps with colour models fitted on the ground truth.

    Each frame: the ground-truth trimap (same erode/dilate rule, ``R`` empty), the
    motion cue from the previous frame, the person-probability map resized as the
    stage resizes it, and both GMMs fitted once on the frame's ground-truth mask.
    """
    from torchcap.config import SilhouetteConfig
    from torchcap.silhouette.segment import segment_frame
    from torchcap.silhouette.stage import resize_prob
    from torchcap.silhouette.trimap import make_trimap, radii_for

    out: dict[str, float] = {}
    for key, k, use_prob in KNOWN_COLOURS:
        if use_prob and prob is None:
            continue
        base = SilhouetteConfig()
        cfg = replace(base, gmm_components=k,
                      person_prob_weight=base.person_prob_weight if use_prob else 0.0)
        scores = []
        for i, (img, gt) in enumerate(zip(frames, truth, strict=True)):
            _, erode_px, dilate_px = radii_for(gt, cfg)
            tri = make_trimap(gt, np.zeros_like(gt), erode_px, dilate_px)
            p = (resize_prob(prob[i], gt.shape[1], gt.shape[0])
                 if use_prob and prob is not None else None)
            seg = segment_frame(img, tri, prev_image=frames[i - 1] if i else None, prob=p,
                                config=cfg, colour_labels=gt)
            scores.append(iou(seg, gt))
        out[key] = float(np.mean(scores))
        print(f"  known colours, {k} components, prob {use_prob}: {out[key]:.4f}", flush=True)
    return out


def davis(data: Path) -> dict[str, Any] | None:
    from torchcap.media.sources import ImageFrames

    root = data.joinpath(*DAVIS)
    if not root.is_dir():
        print(f"skip DAVIS: {root} is missing", flush=True)
        return None
    files = sorted((root / "JPEGImages").glob("*.jpg"))
    frames = [cv2.imread(str(f)) for f in files]
    truth = [cv2.imread(str(root / "Annotations" / (f.stem + ".png")), cv2.IMREAD_GRAYSCALE) > 127
             for f in files]
    h, w = truth[0].shape
    det = detect(ImageFrames(root / "JPEGImages", fps=24.0))
    masks, params, template = chain_masks(det, w, h)
    print("DAVIS full chain", flush=True)
    chain = score_variants(frames, masks, det.segmentation, truth)
    gt_masks = [(g, np.zeros_like(g)) for g in truth]
    print("DAVIS ground-truth trimaps", flush=True)
    gt = score_variants(frames, gt_masks, det.segmentation, truth)
    print("DAVIS ground-truth trimaps, colour models fitted on the ground truth", flush=True)
    gt.update(known_colours(frames, truth, det.segmentation))
    return {"frames": len(frames), "chain": chain, "gt": gt, "det": det, "masks": masks,
            "images": frames, "truth": truth, "params": params, "template": template}


def synthetic(frames: int, data: Path) -> list[dict[str, Any]]:
    from torchcap.camera.camera import Camera
    from torchcap.io.masks import unpack_masks
    from torchcap.media.sources import VideoFrames
    from torchcap.rig.template import Template
    from torchcap.silhouette.stage import extract_silhouettes
    from torchcap.synth import SynthOptions, synthesize

    bvh = str(data / "bvh" / "cmu_131_01_walk.bvh")
    mh = data / "mesh" / "makehuman_hm08"
    tmpdir = tempfile.TemporaryDirectory()
    photo = _crowd_photo(data, Path(tmpdir.name))
    cases = [
        ("CMU walk, default template, loose shirt, room", None,
         SynthOptions(bvh=bvh, frames=frames, cloth="loose", seed=0)),
        ("CMU walk, MakeHuman, skirt, yaw 60, fov 40, DAVIS crowd photo", mh,
         SynthOptions(bvh=bvh, frames=frames, cloth="skirt", seed=3, yaw_deg=60.0, fov_deg=40.0,
                      background=str(photo))),
        ("procedural jumping jack, default template, loose shirt", None,
         SynthOptions(motion="jumping_jack", frames=frames, cloth="loose", seed=5)),
    ]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for i, (name, tpl_path, opts) in enumerate(cases):
            out = Path(tmp) / f"seq{i}"
            template = Template.load(tpl_path) if tpl_path is not None else None
            synthesize(out, template, opts)
            det = detect(VideoFrames(out / "video.mp4"))
            cam = Camera.from_file(out / "camera.json")
            rig = Template.load(out / "template.npz")
            with np.load(out / "gt.npz") as z:
                truth = list(unpack_masks(z, "masks", "gt.npz"))
            reader = VideoFrames(out / "video.mp4")
            try:
                images = list(reader)
            finally:
                reader.close()
            masks, _, _ = chain_masks(det, cam.width, cam.height, cam, rig)
            row: dict[str, Any] = {"name": name, "frames": len(truth)}
            for key in ("full", "no_motion", "no_prob", "opencv"):
                res = extract_silhouettes(images, masks, variant_config(key),
                                          "opencv" if key == "opencv" else "torchcap",
                                          prob=det.segmentation)
                row[key] = float(np.mean([iou(m, g) for m, g in zip(res.masks, truth,
                                                                     strict=True)]))
            row["model"] = float(np.mean([iou(m, g) for (m, _), g in zip(masks, truth,
                                                                         strict=True)]))
            rows.append(row)
            print(name, row, flush=True)
    tmpdir.cleanup()
    return rows


def _crowd_photo(data: Path, folder: Path) -> Path:
    """DAVIS dance-twirl frame 0 with the dancer inpainted away (its mask grown by 9 px): a
    cluttered background of seated people in which no one stands where the subject walks."""
    root = data.joinpath(*DAVIS)
    img = cv2.imread(str(root / "JPEGImages" / "00000.jpg"))
    mask = cv2.imread(str(root / "Annotations" / "00000.png"), cv2.IMREAD_GRAYSCALE) > 127
    grown = cv2.dilate(mask.astype(np.uint8) * 255,
                       cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (19, 19)))
    path = folder / "crowd.png"
    cv2.imwrite(str(path), cv2.inpaint(img, grown, 7, cv2.INPAINT_TELEA))
    return path


def _morphology_ms(masks: list[tuple[np.ndarray, np.ndarray]]) -> dict[str, float]:
    """Per frame, erosion + dilation of M (full frame, same radii): exact distance transforms
    (what make_trimap uses), OpenCV's ellipse kernels, and kornia (on at most 3 frames)."""
    import kornia

    from torchcap.config import SilhouetteConfig
    from torchcap.silhouette.trimap import radii_for

    cfg = SilhouetteConfig()
    t = {"dt": 0.0, "ellipse": 0.0, "kornia": 0.0}
    for j, (m, _) in enumerate(masks):
        _, e, d = radii_for(m, cfg)
        m8 = m.astype(np.uint8)
        t0 = time.perf_counter()
        cv2.distanceTransform(m8, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        cv2.distanceTransform(1 - m8, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        t["dt"] += time.perf_counter() - t0
        ke = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * e + 1, 2 * e + 1))
        kd = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * d + 1, 2 * d + 1))
        t0 = time.perf_counter()
        cv2.erode(m8, ke)
        cv2.dilate(m8, kd)
        t["ellipse"] += time.perf_counter() - t0
        if j < 3:
            t0 = time.perf_counter()
            x = torch.from_numpy(m8).float()[None, None]
            kornia.morphology.erosion(x, torch.from_numpy(ke).float())
            kornia.morphology.dilation(x, torch.from_numpy(kd).float())
            t["kornia"] += time.perf_counter() - t0
    n = max(1, len(masks))
    return {"morph_dt": 1000 * t["dt"] / n, "morph_ellipse": 1000 * t["ellipse"] / n,
            "morph_kornia": 1000 * t["kornia"] / max(1, min(3, n))}


def speed(d: dict[str, Any], count: int) -> list[dict[str, Any]]:
    from torchcap.config import SilhouetteConfig
    from torchcap.silhouette.grabcut import grabcut_opencv, postprocess
    from torchcap.silhouette.segment import segment_frame as seg
    from torchcap.silhouette.stage import resize_prob
    from torchcap.silhouette.trimap import make_trimap, radii_for

    base = SilhouetteConfig()
    n = d["frames"]
    idx = [int(i) for i in np.linspace(1, n - 1, count).round()]
    rows = []
    import torchcap.silhouette.segment as segment_module

    cases = (("854x480", (854, 480), base, True, None),
             ("1920x1080 (DAVIS resized), default", (1920, 1080), base, True, None),
             ("1920x1080, the upsampled cut only (no full-size band: the earlier path)",
              (1920, 1080), base, False, 0.0),
             ("1920x1080, max_crop_px 0 (full resolution)", (1920, 1080),
              replace(base, max_crop_px=0), False, None))
    fine_band = segment_module.FINE_BAND
    try:
        for label, size, cfg, full, band in cases:
            segment_module.FINE_BAND = fine_band if band is None else band
            masks = [(_resize(d["masks"][i][0], size, True), _resize(d["masks"][i][1], size, True))
                     for i in idx]
            extra: dict[str, float] = {}
            if full:  # the parts that do not depend on the segmenter's settings, once per size
                extra = {"model_masks": _model_mask_ms(d, idx, size), **_morphology_ms(masks)}
            parts: dict[str, float] = {}
            t_tri = t_seg = t_cv = 0.0
            ious, ious_cv = [], []
            for j, i in enumerate(idx):
                img, prev = _resize(d["images"][i], size), _resize(d["images"][i - 1], size)
                truth = _resize(d["truth"][i], size, True)
                t0 = time.perf_counter()
                m, r = masks[j]
                _, e, dd = radii_for(m, cfg)
                tri = make_trimap(m, r, e, dd)
                t_tri += time.perf_counter() - t0
                p = resize_prob(d["det"].segmentation[i], *size)
                t0 = time.perf_counter()
                out = seg(img, tri, prev_image=prev, prob=p, config=cfg, timings=parts)
                t_seg += time.perf_counter() - t0
                ious.append(iou(out, truth))
                if full:
                    t0 = time.perf_counter()
                    ref = postprocess(grabcut_opencv(img, tri, iterations=5), tri)
                    t_cv += time.perf_counter() - t0
                    ious_cv.append(iou(ref, truth))
            k = len(idx)
            row = {"size": label, "frames": k, "trimap": 1000 * t_tri / k, **extra,
                   "segment": 1000 * t_seg / k, "iou": float(np.mean(ious)),
                   **{p: 1000 * v / k for p, v in parts.items()}}
            if full:
                row.update(opencv=1000 * t_cv / k, iou_cv=float(np.mean(ious_cv)))
            rows.append(row)
            print(row, flush=True)
    finally:
        segment_module.FINE_BAND = fine_band
    return rows


def _resize(img: np.ndarray, size: tuple[int, int], mask: bool = False) -> np.ndarray:
    """``img`` at ``size`` (w, h): bilinear for images, nearest for bool masks."""
    if (img.shape[1], img.shape[0]) == size:
        return img
    if mask:
        return cv2.resize(img.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST) > 0
    return cv2.resize(img, size, interpolation=cv2.INTER_LINEAR)


def _model_mask_ms(d: dict[str, Any], idx: list[int], size: tuple[int, int]) -> float:
    """Per frame: rasterising M and drawing R for the full-chain poses, at ``size``."""
    from torchcap.config import load_config
    from torchcap.fit.inputs import resolve_camera
    from torchcap.silhouette.stage import model_masks

    cfg = load_config(None, [])
    cam = resolve_camera(size[0], size[1], config=cfg)  # the same field of view, scaled
    t0 = time.perf_counter()
    for _ in model_masks(d["template"], d["params"][idx], cam, cfg.silhouette):
        pass
    return 1000 * (time.perf_counter() - t0) / len(idx)


def report(dv: dict[str, Any] | None, syn: list[dict[str, Any]], sp: list[dict[str, Any]],
           args: argparse.Namespace) -> str:
    lines = [
        f"Machine: {machine(f'torch {torch.__version__}, {torch.get_num_threads()} threads')}.  ",
        f"Command: `python tools/bench_segment.py --frames {args.frames} --speed-frames "
        f"{args.speed_frames}`, {datetime.date.today()} (allocator as the `torchcap` command "
        "sets it). Default silhouette config (configs/default.yaml); person-probability maps "
        "from the default detector spec (averaged over crops of 1, 0.85 and 0.7 times the "
        "ROI and their mirror images).",
    ]
    if dv is not None:
        c, g = dv["chain"], dv["gt"]
        lines += [
            "", f"DAVIS dance-twirl ({dv['frames']} frames, 854x480, moving camera, crowd "
            "behind), mean IoU against `Annotations/`. Targets: full chain >= 0.85, "
            "ground-truth trimaps >= 0.93.", "",
            "| segmenter | full chain (detect, batch pose, trimap) | ground-truth trimaps |",
            "|---|---|---|",
        ]
        for key, label in VARIANTS.items():
            lines.append(f"| {label} | {c[key]:.3f} | {g[key]:.3f} |")
        lines += [
            f"| reference: the detector's person probability > 0.5 alone | "
            f"{c['prob_only']:.3f} | - |",
            f"| reference: the model mask M itself | {c['model']:.3f} | (1.000) |",
        ]
        if "known" in g:
            lines += ["", "Ceiling of GrabCut's energy on the ground-truth trimaps: both colour "
                      "models fitted once on each frame's ground-truth mask and kept fixed "
                      "(`segment_frame(colour_labels=...)`), motion cue on, defaults otherwise. "
                      "No segmenter can learn better colour models, so these bound what the "
                      "colour term can reach on this clip.", "",
                      "| colour models known from the ground truth | mean IoU |", "|---|---|"]
            for key, k, use_prob in KNOWN_COLOURS:
                if key in g:
                    cue = "with" if use_prob else "without"
                    lines.append(f"| {k} components, {cue} the person-prob cue | {g[key]:.3f} |")
    if syn:
        lines += ["", "Synthetic sequences (`torchcap synth`, 854x480; real BlazePose detections "
                  "of the rendered video, batch pose with the sequence's template and camera), "
                  "mean IoU against `gt.npz` masks:", "",
                  "| sequence | torchcap (default) | no motion cue | no person-prob cue | "
                  "cv2.grabCut baseline | model mask M |",
                  "|---|---|---|---|---|---|"]
        for r in syn:
            lines.append(f"| {r['name']} ({r['frames']} frames) | {r['full']:.3f} | "
                         f"{r['no_motion']:.3f} | {r['no_prob']:.3f} | {r['opencv']:.3f} | "
                         f"{r['model']:.3f} |")
    if sp:
        lines += ["", f"Speed, ms per frame ({sp[0]['frames']} DAVIS frames with their "
                  "full-chain trimaps, person-probability and motion cues on), and the mean IoU "
                  "of those frames. Target: segmentation <= 150 ms at 854x480. By default crops "
                  "taller than `max_crop_px` = 540 rows are segmented at 540 rows and their "
                  "outline cut again at full size in a band of 1.5 reduced pixels (1080p; "
                  "854x480 crops are smaller and unaffected).",
                  "", "| frame size | model masks M, R | trimap | GMM | graph | max-flow | "
                  "post | **torchcap segment** | IoU | baseline cv2.grabCut (5 it.) | its IoU |",
                  "|---|---|---|---|---|---|---|---|---|---|---|"]
        for r in sp:
            mm = f"{r['model_masks']:.1f}" if "model_masks" in r else "-"
            cv = (f"{r['opencv']:.1f} | {r['iou_cv']:.3f}" if "opencv" in r else "- | -")
            lines.append(
                f"| {r['size']} | {mm} | {r['trimap']:.1f} | "
                f"{r.get('gmm', 0):.1f} | {r.get('graph', 0):.1f} | {r.get('maxflow', 0):.1f} | "
                f"{r.get('post', 0):.1f} | **{r['segment']:.1f}** | {r['iou']:.3f} | {cv} |")
        sp = [r for r in sp if "morph_dt" in r]
        lines += ["", "Trimap morphology, erosion + dilation of M over the full frame (the "
                  "trimap itself works in the box of M): "
                  + "; ".join(f"{r['size']}: exact distance transforms (used) "
                              f"{r['morph_dt']:.1f} ms, OpenCV ellipse kernels "
                              f"{r['morph_ellipse']:.1f} ms, kornia.morphology "
                              f"{r['morph_kornia']:.0f} ms" for r in sp) + "."]
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=60, help="frames per synthetic sequence")
    parser.add_argument("--speed-frames", type=int, default=15)
    parser.add_argument("--write", action="store_true", help="update BENCHMARKS.md")
    parser.add_argument("--skip", default="", help="comma list of davis,synthetic,speed to skip")
    args = parser.parse_args()
    from torchcap._alloc import keep_large_blocks
    from torchcap.paths import shared_data_dir

    keep_large_blocks()  # as the torchcap command runs (torchcap/_alloc.py)
    data = shared_data_dir()
    skip = set(filter(None, args.skip.split(",")))
    dv = davis(data) if "davis" not in skip or "speed" not in skip else None
    sp = speed(dv, args.speed_frames) if dv is not None and "speed" not in skip else []
    syn = synthetic(args.frames, data) if "synthetic" not in skip else []
    if "davis" in skip:
        dv = None
    body = report(dv, syn, sp, args)
    print(body)
    if args.write:
        path = write_section("bench_segment",
                             "## Silhouette extraction (`tools/bench_segment.py`)", body)
        print(f"\nupdated {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
