"""Benchmark joint detection: ms/frame per stage, with naive baselines in the same run.

Inputs (../shared/data): ``video/jumping_jacks.mp4`` (1920x1080, 300 frames) and
``davis/dance-twirl/JPEGImages`` (854x480, 90 frames). Modes:

- ``tracked``: torchcap's default (detector on the first frame and on loss, ROI tracked
  from the auxiliary landmarks, decode in the main thread);
- ``tracked, decode thread``: the same with decoding in a background thread;
- ``baseline: whole frame``: the naive pipeline, no tracking: the person detector on every
  frame and the landmark model on the whole frame (letterboxed), one frame per call;
- ``no tracking, batched``: ``torchcap detect --no-tracking``: the detector on every frame,
  the landmark model on the detected ROI, 4 crops per call.

Stages: decode (frame read), crop (warp + tensor), model (landmark network), decode-output
(decoding, refinement, mapping to pixels), detector (letterbox + SSD + NMS); ``end to end``
is wall time per frame. Each mode runs ``--repeats`` times; the fastest run is reported.
"deviation" is the mean 2D distance (pixels, 12 limb joints) from the tracked result.

Also printed: Human3.6M accuracy (2D px; 3D root-relative mm after scale and after
Procrustes alignment) and the left/right consistency of the full jumping-jacks clip.

Usage:
    python tools/bench_detect.py [--repeats 2] [--write]

``--write`` replaces the detection section of BENCHMARKS.md (between its markers).
"""

from __future__ import annotations

import argparse
import datetime
import os
import resource
import sys
import time
from pathlib import Path

import numpy as np
from benchlib import machine, write_section  # tools/ is on sys.path when run as a script

STAGES = ("decode", "crop", "model", "decode_output", "detector")
CROSS_FADES = ((78, 86), (266, 275))  # jumping_jacks.mp4: shots joined by cross-fades


def _cpu_busy_seconds() -> float:
    """CPU seconds all processes have been busy since boot (Linux ``/proc/stat``)."""
    try:
        fields = [float(v) for v in Path("/proc/stat").read_text().splitlines()[0].split()[1:]]
    except (OSError, ValueError, IndexError):
        return float("nan")
    idle = fields[3] + (fields[4] if len(fields) > 4 else 0.0)
    return (sum(fields[:8]) - idle) / os.sysconf("SC_CLK_TCK")


def _own_cpu_seconds() -> float:
    t = os.times()
    return t.user + t.system


def _machine() -> str:
    import onnxruntime

    from torchcap.detect.session import default_threads

    return machine(f"onnxruntime {onnxruntime.__version__}, {default_threads()} intra-op threads")


def _source(kind: str, path: Path):
    from torchcap.media import ImageFrames, VideoFrames

    return VideoFrames(path) if kind == "video" else ImageFrames(path, fps=24.0)


def _run_mode(det, mode: str, kind: str, path: Path):
    from torchcap.timing import StageTimer

    timer = StageTimer()
    frames = _source(kind, path)
    t0 = time.perf_counter()
    if mode == "tracked":
        res = det.run(frames, timer=timer)
    elif mode == "earlier":
        from torchcap.detect.baseline import earlier_rule

        res = earlier_rule(det).run(frames, timer=timer)
    elif mode == "tracked_thread":
        res = det.run(frames, timer=timer, background_decode=True)
    elif mode == "baseline":
        res = det.run_independent(frames, batch=1, whole_frame=True, timer=timer)
    else:
        res = det.run_independent(frames, batch=4, timer=timer)
    wall = time.perf_counter() - t0
    n = res.num_frames
    row: dict[str, object] = {k: timer.ms_per(k, n) for k in STAGES}
    row["end_to_end"] = 1000.0 * wall / n
    return row, res


SUBJECT_CLIPS = (
    ("CMU walk (131_01), 3 bystanders", dict(bvh="cmu_131_01_walk.bvh", bystanders=3, seed=0)),
    ("jumping jacks, 3 bystanders", dict(motion="jumping_jack", bystanders=3, seed=1)),
    ("handstand", dict(motion="handstand", seed=2)),
    ("handstand, 3 bystanders", dict(motion="handstand", bystanders=3, seed=4)),
    ("cartwheel", dict(motion="cartwheel", seed=3)),
)
"""Synthetic clips of the subject-following rows (150 frames each, 854x480)."""


def bench_subject(det, frames: int = 150) -> list[dict[str, object]]:
    """Subject following on synthetic clips: torchcap's tracker and the earlier rule."""
    import tempfile

    from torchcap.detect.baseline import earlier_rule
    from torchcap.detect.evaluate import follow_scores
    from torchcap.detect.subject import SubjectOptions
    from torchcap.media import VideoFrames
    from torchcap.paths import shared_data_dir
    from torchcap.rig.template import Template
    from torchcap.synth.sequence import SynthOptions, synthesize
    from torchcap.timing import StageTimer

    rows: list[dict[str, object]] = []
    bvh_dir = shared_data_dir() / "bvh"
    with tempfile.TemporaryDirectory(prefix="torchcap-bench-subject-") as tmp:
        for label, kw in SUBJECT_CLIPS:
            opts = dict(kw)
            if "bvh" in opts:
                path = bvh_dir / str(opts["bvh"])
                if not path.exists():
                    rows.append({"clip": label, "skipped": f"{path} absent"})
                    continue
                opts["bvh"] = str(path)
            out = Path(tmp) / f"clip{len(rows)}"
            t0 = time.perf_counter()
            synthesize(out, options=SynthOptions(frames=frames, cloth="none", **opts))
            synth_s = time.perf_counter() - t0
            with np.load(out / "gt.npz") as z:
                gt = {k: z[k] for k in z.files}
            tmpl = Template.load(out / "template.npz")
            verts = tmpl.vertices.detach().numpy()
            height_m = float(np.ptp(verts[:, 1]))
            fx = float(gt["K"][0, 0])
            height_px = height_m * fx / gt["joints3d"][:, 0, 2]
            visible = gt.get("visible_fraction", np.ones(len(height_px))) >= 0.5
            others = gt.get("bystander_joints2d")
            for name, detector, options in (
                    ("torchcap", det, None),
                    ("torchcap without focused crops (focus_radius 0)", det,
                     SubjectOptions(focus_radius=0.0)),
                    ("earlier rule", earlier_rule(det), None)):
                timer = StageTimer()
                t0 = time.perf_counter()
                res = detector.run(VideoFrames(out / "video.mp4"), timer=timer,
                                   subject_options=options)
                wall = time.perf_counter() - t0
                sc = follow_scores(res.joints2d.astype(np.float64), res.valid, gt["joints2d"],
                                   height_px, visible, others)
                row = {"clip": label, "tracker": name, **sc,
                       "ms": 1000.0 * wall / res.num_frames, "synth_s": synth_s,
                       "half_visible": int(visible.sum()), "n": res.num_frames,
                       "flagged": res.missing_counts(),
                       "detector_calls": timer.count("detector")}
                rows.append(row)
                print(f"{label:36s} {name:13s} on subject {100 * sc['on_subject']:6.2f} % "
                      f"tracked {100 * sc['tracked']:6.2f} % on bystander "
                      f"{sc['on_bystander']:.0f} err {sc['error_px']:6.2f} px "
                      f"{row['ms']:6.2f} ms/frame", flush=True)
    return rows


def _subject_table(rows: list[dict[str, object]]) -> str:
    lines = ["| synthetic clip, 150 frames 854x480 | tracker | frames counted (subject >= half "
             "visible) | tracked | on the subject (limb joints within 10 % of its height) | "
             "frames on a bystander | 2D error, limb joints (px) | frames flagged "
             "(not found / occluded / rejected) | person-detector runs | ms/frame |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if "skipped" in r:
            lines.append(f"| {r['clip']} | skipped: {r['skipped']} | | | | | | | | |")
            continue
        fl = r["flagged"]
        assert isinstance(fl, dict)
        lines.append(
            f"| {r['clip']} | {r['tracker']} | {r['half_visible']} / {r['n']} | "
            f"{100 * float(r['tracked']):.2f} % | **{100 * float(r['on_subject']):.2f} %** | "
            f"{float(r['on_bystander']):.0f} | {_f(r['error_px'])} | {fl['not_found']} / "
            f"{fl['occluded']} / {fl['rejected_identity']} | {r['detector_calls']} | "
            f"{_f(r['ms'])} |")
    return "\n".join(lines)


def _deviation(res, ref) -> float:
    from torchcap.detect.evaluate import LIMB_JOINTS
    from torchcap.rig.joints import JOINT_INDEX

    idx = [JOINT_INDEX[j] for j in LIMB_JOINTS]
    both = res.valid & ref.valid
    if not both.any():
        return float("nan")
    d = np.linalg.norm(res.joints2d[both][:, idx] - ref.joints2d[both][:, idx], axis=-1)
    return float(d.mean())


MODES = (("tracked", "tracked (torchcap)"),
         ("earlier", "tracked, earlier rule: no subject scan, no identity, upright only"),
         ("tracked_thread", "tracked, decode thread"),
         ("baseline", "baseline: whole frame, detector every frame"),
         ("independent", "no tracking, detected ROI, batch 4"))


def bench_speed(det, repeats: int) -> list[dict[str, object]]:
    from torchcap.paths import shared_data_dir

    data = shared_data_dir()
    inputs = [("jumping_jacks.mp4 1920x1080", "video", data / "video" / "jumping_jacks.mp4"),
              ("dance-twirl 854x480 JPEG", "images", data / "davis" / "dance-twirl" /
               "JPEGImages")]
    rows: list[dict[str, object]] = []
    for label, kind, path in inputs:
        if not path.exists():
            rows.append({"input": label, "skipped": f"{path} absent"})
            continue
        ref = None
        for mode, mode_label in MODES:
            best = None
            for _ in range(repeats):
                rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
                row, res = _run_mode(det, mode, kind, path)
                row["rss_growth"] = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
                                     - rss0) / 1024.0
                if best is None or row["end_to_end"] < best[0]["end_to_end"]:
                    best = (row, res)
            assert best is not None
            row, res = best
            if mode == "tracked":
                ref = res
            row.update(input=label, mode=mode_label, frames=res.num_frames,
                       valid=100.0 * float(res.valid.mean()),
                       deviation=_deviation(res, ref) if ref is not None else float("nan"))
            rows.append(row)
            print(f"{label:28s} {mode_label:45s} {row['end_to_end']:7.2f} ms/frame", flush=True)
    return rows


def bench_batches(det, calls: int = 20) -> dict[int, float]:
    """Landmark model alone: median ms per crop at batch sizes 1, 2, 4."""
    from torchcap.detect import preprocess

    rng = np.random.default_rng(0)
    out = {}
    for b in (1, 2, 4):
        crops = rng.integers(0, 256, (b, det.spec.input.height, det.spec.input.width, 3),
                             dtype=np.uint8)
        tensor = preprocess(crops, det.spec)
        for _ in range(3):
            det.regressor.run(tensor)
        times = []
        for _ in range(calls):
            t0 = time.perf_counter()
            det.regressor.run(tensor)
            times.append(time.perf_counter() - t0)
        out[b] = 1000.0 * float(np.median(times)) / b
    return out


def bench_segmentation_iou(models_log) -> dict[str, float]:
    """Person-probability maps (> 0.5) against DAVIS's ground-truth masks, and their cost.

    The default spec's maps (averaged over its extra crops and mirror images) beside
    the tracked crop's map alone (the baseline), in the same run: mean IoU and
    end-to-end ms per frame of ``run(..., segmentation=True)``.
    """
    import dataclasses

    import cv2

    from torchcap.detect import JointDetector
    from torchcap.detect.spec import load_spec
    from torchcap.media import ImageFrames
    from torchcap.paths import shared_data_dir

    root = shared_data_dir() / "davis" / "dance-twirl"
    spec = load_spec(None)
    if not root.exists() or spec.segmentation is None:
        return {}
    plain = dataclasses.replace(spec, segmentation=dataclasses.replace(
        spec.segmentation, scales=(1.0,), flip=False))
    masks = sorted((root / "Annotations").glob("*.png"))
    out: dict[str, float] = {}
    for key, sp in (("davis_iou", spec), ("davis_iou_plain", plain)):
        det = JointDetector.from_spec(sp, segmentation=True, log=models_log)
        t0 = time.perf_counter()
        res = det.run(ImageFrames(root / "JPEGImages"), segmentation=True)
        out[key.replace("iou", "ms")] = 1000.0 * (time.perf_counter() - t0) / res.num_frames
        if res.segmentation is None:
            return {}
        ious = []
        for k, f in enumerate(masks[: res.num_frames]):
            gt = np.asarray(cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)) > 127
            pr = np.asarray(cv2.resize(res.segmentation[k], (gt.shape[1], gt.shape[0]),
                                       interpolation=cv2.INTER_LINEAR)) > 127
            ious.append((gt & pr).sum() / max((gt | pr).sum(), 1))
        out[key] = float(np.mean(ious))
    return out


def bench_accuracy(det) -> dict[str, float]:
    from torchcap.detect.evaluate import axis_turns, swap_margins
    from torchcap.detect.h36m import evaluate_h36m
    from torchcap.media import VideoFrames
    from torchcap.paths import shared_data_dir

    data = shared_data_dir()
    out: dict[str, float] = {}
    if (data / "h36m").exists():
        acc = evaluate_h36m(det, data / "h36m")
        out.update(h36m_frames=len(acc.images), h36m_valid=int(acc.valid.sum()),
                   h36m_2d=float(acc.err2d.mean()), h36m_2d_max_frame=float(
                       acc.err2d.mean(axis=1).max()),
                   h36m_3d_scale=1000 * float(acc.err3d_scale.mean()),
                   h36m_3d_pa=1000 * float(acc.err3d_procrustes.mean()),
                   h36m_3d_zflip=1000 * float(acc.err3d_scale_zflip.mean()))
    video = data / "video" / "jumping_jacks.mp4"
    if video.exists():
        from torchcap.timing import StageTimer

        timer = StageTimer()
        res = det.run(VideoFrames(video), timer=timer)
        m = swap_margins(res.joints2d)
        t = np.arange(len(m))
        inside = np.zeros(len(m), bool)
        for a, b in CROSS_FADES:
            inside |= (t + 1 >= a) & (t <= b)
        names = det.spec.keypoints
        turns = [axis_turns(res.world33, names.index(a), names.index(b)).max()
                 for a, b in (("left_hip", "right_hip"), ("left_shoulder", "right_shoulder"))]
        out.update(jj_frames=res.num_frames, jj_valid=int(res.valid.sum()),
                   jj_margin_min=float(m[~inside].min()), jj_margin_min_all=float(m.min()),
                   jj_axis_turn_max=float(max(turns)),
                   jj_detector_calls=timer.count("detector"))
    return out


def _f(x: object) -> str:
    return "-" if isinstance(x, float) and not np.isfinite(x) else (
        f"{x:.2f}" if isinstance(x, float) else str(x))


def _speed_table(rows: list[dict[str, object]]) -> str:
    lines = ["| input | mode | decode | crop | model | decode-output | detector | "
             "end to end (ms/frame) | frames found | deviation (px) | peak RSS growth (MiB) |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if "skipped" in r:
            lines.append(f"| {r['input']} | skipped: {r['skipped']} | | | | | | | | | |")
            continue
        lines.append(f"| {r['input']} | {r['mode']} | {_f(r['decode'])} | {_f(r['crop'])} | "
                     f"{_f(r['model'])} | {_f(r['decode_output'])} | {_f(r['detector'])} | "
                     f"**{_f(r['end_to_end'])}** | {_f(r['valid'])} % | {_f(r['deviation'])} | "
                     f"{_f(r['rss_growth'])} |")
    return "\n".join(lines)


def _accuracy_text(a: dict[str, float]) -> str:
    lines = []
    if "h36m_2d" in a:
        lines += [
            "| Human3.6M test frames (4, one subject each) | value |", "|---|---|",
            f"| person found | {a['h36m_valid']} / {a['h36m_frames']} |",
            f"| 2D mean error, 12 limb joints (target <= 15 px) | {a['h36m_2d']:.2f} px "
            f"(worst frame {a['h36m_2d_max_frame']:.2f}) |",
            f"| 3D root-relative error after scale alignment | {a['h36m_3d_scale']:.1f} mm |",
            f"| 3D root-relative error after Procrustes alignment | {a['h36m_3d_pa']:.1f} mm |",
            f"| (check) scale-aligned with z negated | {a['h36m_3d_zflip']:.1f} mm |",
        ]
    if "jj_frames" in a:
        lines += [
            "", "| jumping_jacks.mp4, full clip | value |", "|---|---|",
            f"| frames with the person tracked | {a['jj_valid']} / {a['jj_frames']} |",
            f"| person-detector runs | {a['jj_detector_calls']} |",
            "| min left/right swap margin, consecutive frames outside the cross-fades "
            f"(> 0: never swapped) | {a['jj_margin_min']:.3f} torso |",
            f"| the same including the cross-fade frames | {a['jj_margin_min_all']:.3f} torso |",
            "| (frames 78-86 and 266-275 cross-fade between shots: two superimposed people, "
            "limbs jump from one to the other) | |",
            "| max frame-to-frame turn of the 3D hip / shoulder axes (a swap turns ~180) | "
            f"{a['jj_axis_turn_max']:.1f} deg |",
        ]
    if "davis_iou" in a:
        lines += ["", "| dance-twirl (DAVIS), 90 frames, person-probability maps "
                  "(`--segmentation`) > 0.5 vs ground-truth masks | mean IoU | ms per frame, "
                  "detection with the maps |", "|---|---|---|",
                  "| default spec: averaged over crops of 1, 0.85, 0.7 x the ROI and their "
                  f"mirror images | {a['davis_iou']:.3f} | {a['davis_ms']:.1f} |",
                  "| baseline: the tracked crop's map alone | "
                  f"{a['davis_iou_plain']:.3f} | {a['davis_ms_plain']:.1f} |"]
    return "\n".join(lines)


def _contention(frames: int, write: bool) -> int:
    import contention

    found = contention.rows("detect", frames)
    body = contention.report(found, "detection",
                             f"python tools/bench_detect.py --contention {frames} --write",
                             f"Tracked detection of the first {frames} frames of "
                             "jumping_jacks.mp4 (1920x1080)")
    print(body)
    if write:
        write_section("detect_contention", "## Joint detection beside a busy process "
                      "(`tools/bench_detect.py --contention`)", body)
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--write", action="store_true", help="update BENCHMARKS.md")
    parser.add_argument("--skip-subject", action="store_true",
                        help="skip the synthetic subject-following clips")
    parser.add_argument("--contention", type=int, default=None, metavar="FRAMES",
                        help="only the rows beside a busy process (tools/contention.py), over "
                        "the first FRAMES frames of jumping_jacks.mp4")
    args = parser.parse_args()
    if args.contention is not None:
        return _contention(args.contention, args.write)
    from torchcap.detect import JointDetector

    det = JointDetector.from_spec(None, log=lambda m: print(m, file=sys.stderr))
    busy0, own0, wall0 = _cpu_busy_seconds(), _own_cpu_seconds(), time.perf_counter()
    subject_rows = [] if args.skip_subject else bench_subject(det)
    rows = bench_speed(det, args.repeats)
    acc = bench_accuracy(det)
    batches = bench_batches(det)
    acc.update(bench_segmentation_iou(lambda m: print(m, file=sys.stderr)))
    wall = time.perf_counter() - wall0
    others = (_cpu_busy_seconds() - busy0) - (_own_cpu_seconds() - own0)
    share = others / wall if wall > 0 else float("nan")  # cores' worth used by other processes
    shared = share > 0.1
    command = f"python tools/bench_detect.py --repeats {args.repeats}" + (
        " --skip-subject" if args.skip_subject else "")
    header = (
        f"Machine: {_machine()}.  \nCommand: `{command}`, {datetime.date.today()}.  \n"
        f"Other processes used {max(others, 0.0):.0f} CPU-seconds during the {wall:.0f} s run "
        f"({100 * max(share, 0.0):.0f} % of one core)"
        + (": the machine was shared, figures are pessimistic." if shared
           else ": the machine was otherwise idle.")
        + "  \nPer-stage ms/frame; the fastest of the runs. Target: <= 25 ms/frame end to end "
        "at 1080p. \"frames found\": frames with a person; \"deviation\": mean 2D distance "
        "from the tracked result over the 12 limb joints; \"peak RSS growth\": rise of the "
        "process's memory high-water mark during the run (frames are streamed: 300 decoded "
        "1080p frames would be 1.8 GiB). The baseline runs the person detector and the "
        "landmark model on the whole (letterboxed) frame every frame."
    )
    batch_text = (
        "Landmark model alone, ms per crop (median of 20 calls): "
        + ", ".join(f"batch {b}: {ms:.2f}" for b, ms in batches.items())
        + ". Batching helps where crops are independent (`--no-tracking`); the tracker "
        "needs each frame's landmarks for the next frame's ROI, so it runs one crop per call."
    )
    text = (f"{header}\n\n{_speed_table(rows)}\n\n{batch_text}\n\nAccuracy (same run):\n\n"
            f"{_accuracy_text(acc)}")
    if subject_rows:
        text += ("\n\nFollowing the subject (same run; `torchcap synth` clips, cloth none, the "
                 "subject's ground truth against each tracker; \"on a bystander\": valid frames "
                 "whose limb joints lie nearer a bystander's ground truth than the subject's; "
                 "targets: >= 97 % on the subject with bystanders, no frame on a bystander, "
                 ">= 95 % tracked when inverted):\n\n" + _subject_table(subject_rows))
    print()
    print(text)
    if args.write:
        bench = write_section("bench_detect", "## Joint detection (`tools/bench_detect.py`)", text)
        print(f"\nupdated {bench}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
