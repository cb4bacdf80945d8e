"""``torchcap eval``: score a predicted sequence against the ground truth of a synthetic one.

Prints a table of every metric both sides have data for (docs/formats.md lists
the files and the JSON layout); optionally writes the report as JSON and PNG
plots. Exit status: 0 on success, 2 on a user error.
"""

from __future__ import annotations

import argparse
import math
import sys
from typing import Any

from torchcap.errors import ConfigError


def add_eval_parser(sub: Any) -> None:
    """Register ``eval`` on the subcommand action ``sub``."""
    parser = sub.add_parser(
        "eval",
        help="score a predicted sequence against ground truth",
        description="Compare a prediction (the output folder of torchcap fit: motion.npz, "
        "surface.npz or meshes/frame_*.ply, silhouettes.npz) with the gt.npz of torchcap synth. "
        "Every metric both sides have data for is scored: mpjpe, rr_mpjpe, pa_mpjpe (mm), err2d "
        "(px), pck, iou, v2v or chamfer (mm), accel_error and jitter (mm/frame^2).",
    )
    parser.add_argument("--pred", required=True, metavar="DIR",
                        help="prediction folder (or its motion.npz file)")
    parser.add_argument("--gt", required=True, metavar="DIR",
                        help="ground-truth folder holding gt.npz (or the gt.npz file)")
    parser.add_argument("--json", metavar="FILE", help="also write the report as JSON")
    parser.add_argument("--plots", metavar="DIR",
                        help="also write per_frame.png and per_joint.png to this folder")
    parser.add_argument("--report", action="store_true",
                        help="also add the scores to the prediction folder's report.html and "
                        "fit.json, and write its scores.json (a torchcap fit output folder)")
    parser.add_argument("--pck-px", type=float, default=10.0, metavar="PX",
                        help="PCK threshold in pixels (default 10)")
    parser.set_defaults(func=_eval)


def _eval(args: argparse.Namespace) -> int:
    from torchcap.eval.sequence import evaluate, load_ground_truth, load_prediction

    if not (math.isfinite(args.pck_px) and args.pck_px > 0):
        raise ConfigError(f"--pck-px must be a positive number of pixels, got {args.pck_px}")
    if args.report:
        from pathlib import Path

        if not (Path(args.pred) / "fit.json").is_file():
            raise ConfigError(f"--report needs the output folder of torchcap fit as --pred; "
                              f"{args.pred} holds no fit.json")
    pred = load_prediction(args.pred)
    gt = load_ground_truth(args.gt)
    report = evaluate(pred, gt, pck_px=args.pck_px)
    for warning in report.warnings:
        print(f"torchcap: warning: {warning}", file=sys.stderr)
    valid = report.settings["valid_frames"]
    print(f"pred {pred.path} ({', '.join(pred.frames)}) vs gt {gt.path}: {report.num_frames} "
          f"frames, {valid} valid")
    print(report.format_table())
    if args.json:
        print(f"wrote {report.save_json(args.json)}")
    if args.report:
        from torchcap.fit.scoring import rescore

        rescore(args.pred, args.gt, say=lambda m: print(f"torchcap: {m}", file=sys.stderr))
        print(f"updated {args.pred}/report.html, fit.json and scores.json")
    if args.plots:
        from torchcap.eval.plots import write_report_plots

        for path in write_report_plots(report, args.plots):
            print(f"wrote {path}")
    return 0
