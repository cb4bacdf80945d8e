"""``torchcap segment``: the person's silhouette in every frame (GrabCut on model trimaps).

Writes ``silhouettes.npz`` and ``silhouettes.mp4`` (and ``segment.json`` with
``--gt-masks``) into ``--out``; see :func:`torchcap.fit.segment.run_segment`.
Exit status 0 on success, 2 on a user error (one line, ``torchcap: error: ...``).
"""

from __future__ import annotations

import argparse
from typing import Any

from torchcap.cli.options import (
    add_config_options,
    add_output_options,
    add_runtime_options,
    add_segmenter_option,
)


def add_segment_parser(sub: Any) -> None:
    """Register ``segment`` on the subcommand action ``sub``."""
    parser = sub.add_parser(
        "segment",
        help="extract the person's silhouette in every frame",
        description="Segment the person in every frame with GrabCut on a trimap from the model "
        "mask M (the posed template rasterised) and the skeleton mask R. M comes from --motion "
        "(a motion.npz of torchcap fit), from --detections (the batch pose estimation runs "
        "first) or from --model-masks (then R is empty); given none of them, the person is "
        "detected (--subject, default auto) and the pose estimated first, as torchcap fit "
        "--stages pose,silhouette does (detections.npz is written too). Writes silhouettes.npz and "
        "silhouettes.mp4 into --out; with --gt-masks also segment.json (per-frame and mean IoU).",
    )
    parser.add_argument("--video", help="video file; this or --images")
    parser.add_argument("--images", metavar="DIR",
                        help="folder of images, sorted by name (30 fps); this or --video")
    parser.add_argument("--motion", metavar="motion.npz",
                        help="camera-frame motion of torchcap fit (params, K)")
    parser.add_argument("--detections", metavar="detections.npz",
                        help="joint detections (torchcap detect); without --motion the pose is "
                        "estimated from them; their person probabilities are used when present")
    parser.add_argument("--template", metavar="T",
                        help="template of the motion (default: the built-in template sized from "
                        "the detections, else from the motion's joints3d)")
    parser.add_argument("--intrinsics", metavar="K.json",
                        help="camera JSON; excludes --fov (default: the motion's K, else "
                        "camera.fov_deg)")
    parser.add_argument("--fov", metavar="DEG", help="horizontal field of view in degrees")
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder")
    add_segmenter_option(parser)
    parser.add_argument("--model-masks", metavar="M",
                        help="model masks replacing the rasterised template: an .npz of packed "
                        "masks or a folder of PNG masks sorted by name (>127 = foreground)")
    parser.add_argument("--subject", metavar="auto|X,Y,W,H[@FRAME]",
                        help="detect this person first (auto: the person seen largest and "
                        "longest in the opening seconds; a box in pixels at frame FRAME takes "
                        "the person it overlaps most), when no --motion, --detections or "
                        "--model-masks is given (default then: auto); writes detections.npz")
    parser.add_argument("--detector", metavar="SPEC",
                        help="detector spec YAML for --subject (default: BlazePose)")
    parser.add_argument("--gt-masks", metavar="G",
                        help="ground-truth masks (same formats): print and write the IoU")
    add_config_options(parser)
    add_output_options(parser)
    add_runtime_options(parser)
    parser.set_defaults(func=_segment)


def _segment(args: argparse.Namespace) -> int:
    import numpy as np

    from torchcap.cli.fit_cmd import parse_fov
    from torchcap.fit.segment import run_segment
    from torchcap.silhouette.stage import STATUS_EMPTY, STATUS_REUSED

    s = run_segment(args.video, args.images, motion=args.motion, detections=args.detections,
                    template=args.template, intrinsics=args.intrinsics, fov=parse_fov(args.fov),
                    out=args.out, segmenter=args.segmenter, model_masks_path=args.model_masks,
                    gt_masks=args.gt_masks, config=args.config, overrides=args.overrides,
                    overwrite=args.overwrite, quiet=args.quiet, subject=args.subject,
                    detector=args.detector, threads=args.threads,
                    allow_partial=args.allow_partial)
    r = s.result
    n = max(r.num_frames, 1)
    reused = int(np.count_nonzero(r.status == STATUS_REUSED))
    empty = int(np.count_nonzero(r.status == STATUS_EMPTY))
    t = s.timings
    sil = t.get("silhouette", 0.0)
    rate = f" ({n / sil:.1f} fps)" if sil > 0 else ""
    print(f"{s.out_dir}: {r.num_frames} frames {s.size[0]}x{s.size[1]}, segmenter "
          f"{r.segmenter}, model masks from {s.source}; model IoU {float(r.model_iou.mean()):.3f}, "
          f"{reused} frame(s) reused, {empty} empty")
    if s.iou is not None:
        per = " ".join(f"{v:.3f}" for v in s.iou)
        print(f"  IoU vs --gt-masks: mean {float(s.iou.mean()):.4f}; per frame: {per}")
    print(f"  files: {', '.join(f.name for f in s.files)}")
    print(f"  time: silhouette {sil:.1f} s{rate}; {t['total']:.1f} s in all")
    return 0
