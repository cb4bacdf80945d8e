"""``torchcap detect``: 2D/3D joints of one person in every frame of a video.

Exit status: 0 on success; 1 when nobody was found in any frame (the ``.npz``
is still written, with ``valid`` all False); 2 on a user error (missing or
undecodable input, bad spec, model not installable).
"""

from __future__ import annotations

import argparse
import contextlib
import math
import sys
from typing import Any

from torchcap.cli.options import add_subject_option
from torchcap.errors import ConfigError, InputFileError

EXIT_NOBODY = 1


def add_detect_parser(sub: Any) -> None:
    """Register ``detect`` on the subcommand action ``sub``."""
    parser = sub.add_parser(
        "detect",
        help="detect 2D/3D joints of one person in a video",
        description="Track one person through a video (or a folder of images) and write their "
        "2D joints (pixels), confidences and root-relative 3D joints (metres) per frame to an "
        ".npz file. Exit status 1 means nobody was found in any frame (the file is still "
        "written, with valid all False).",
    )
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument("--video", help="video file (anything OpenCV/FFmpeg decodes)")
    src.add_argument("--images", metavar="DIR", help="folder of images, sorted by name")
    parser.add_argument("--out", required=True, help="output .npz file")
    parser.add_argument("--overlay", metavar="VIDEO", help="also write an overlay video (.mp4)")
    parser.add_argument("--person", metavar="X,Y",
                        help="pixel position picking the person to track on the first frame "
                        "(replaces --subject)")
    add_subject_option(parser)
    parser.add_argument("--detector", metavar="SPEC",
                        help="detector spec YAML (default: configs/detectors/blazepose_full.yaml)")
    parser.add_argument("--models-dir", metavar="DIR",
                        help="folder of installed models (default: $TORCHCAP_MODELS or the "
                        "user cache)")
    parser.add_argument("--segmentation", action="store_true",
                        help="also store the person-probability maps (uint8, long side 256)")
    parser.add_argument("--fps", type=float, default=30.0,
                        help="frame rate recorded for --images (default 30)")
    parser.add_argument("--no-tracking", action="store_true",
                        help="treat frames as unrelated images: run the person detector on "
                        "every frame and batch the crops (no ROI tracking)")
    parser.add_argument("--batch", type=int, default=4,
                        help="crops per model call with --no-tracking (default 4)")
    parser.add_argument("--threads", type=int, default=None,
                        help="CPU threads of onnxruntime and torch (default: the cores this "
                        "process may use, at most 4)")
    parser.add_argument("--allow-partial", action="store_true",
                        help="go on when fewer than half of the input's frames decode (a "
                        "truncated video, unreadable images); a smaller shortfall only warns")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.set_defaults(func=_detect)


def parse_point(text: str | None) -> tuple[float, float] | None:
    """``"x,y"`` to a pixel position.

    Raises:
        ConfigError: If the text is not two finite numbers.
    """
    if text is None:
        return None
    parts = text.replace(" ", "").split(",")
    try:
        x, y = (float(p) for p in parts)
    except ValueError:
        raise ConfigError(f"--person expects X,Y in pixels (e.g. 960,540), got {text!r}") from None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise ConfigError(f"--person expects finite X,Y, got {text!r}")
    return x, y


def _detect(args: argparse.Namespace) -> int:
    from torchcap.detect.overlay import open_overlay
    from torchcap.detect.pipeline import JointDetector
    from torchcap.media.reader import FrameReader
    from torchcap.media.sources import FrameSource, ImageFrames, VideoFrames
    from torchcap.progress import Progress
    from torchcap.threads import apply_threads

    if not str(args.out).lower().endswith(".npz"):
        raise InputFileError(f"--out {args.out}: the output must be an .npz file")
    if args.threads is not None and args.threads < 1:
        raise ConfigError(f"--threads must be at least 1, got {args.threads}")
    if args.batch < 1:
        raise ConfigError(f"--batch must be at least 1, got {args.batch}")
    if args.no_tracking and args.segmentation:
        raise ConfigError("--segmentation is not available with --no-tracking")
    from torchcap.detect.subject import parse_subject

    person = parse_point(args.person)
    subject = parse_subject(args.subject)
    if person is not None and not subject.auto:
        raise ConfigError("give --person or --subject, not both")
    apply_threads(args.threads)
    source: FrameSource = (VideoFrames(args.video) if args.video is not None
                           else ImageFrames(args.images, fps=args.fps))

    def log(msg: str) -> None:
        print(msg, file=sys.stderr)

    # one pass, nothing kept; the reader holds the input to the rule on decoded frames
    frames = FrameReader(lambda: source, budget_bytes=0, allow_partial=args.allow_partial,
                         warn=lambda m: log(f"torchcap: {m}"))

    try:
        det = JointDetector.from_spec(args.detector, args.models_dir, threads=args.threads,
                                      segmentation=args.segmentation, log=log)
        if person is not None and not (0 <= person[0] < frames.width
                                       and 0 <= person[1] < frames.height):
            raise ConfigError(f"--person {args.person} lies outside the {frames.width}x"
                              f"{frames.height} frame")
        progress = Progress(frames.count, "detect", enabled=not args.quiet)
        with contextlib.ExitStack() as stack:
            overlay = None
            if args.overlay:
                overlay = stack.enter_context(
                    open_overlay(args.overlay, frames.width, frames.height, frames.fps))
            if args.no_tracking:
                result = det.run_independent(frames, batch=args.batch, person=person,
                                             overlay=overlay, progress=progress)
            else:
                result = det.run(frames, person=person, overlay=overlay, progress=progress,
                                 segmentation=args.segmentation, subject=subject, log=log)
            progress.close()
            result.save(args.out)
    finally:
        frames.close()
    n, found = result.num_frames, int(result.valid.sum())
    if found == 0:
        print(f"torchcap: warning: nobody was found in any of the {n} frames of {frames.name}; "
              f"{args.out} has valid all False", file=sys.stderr)
        return EXIT_NOBODY
    print(f"{args.out}: {n} frames, person found in {found} ({100.0 * found / n:.1f} %)")
    flagged = result.missing_counts()
    if found < n:
        print("  frames without the subject: " + ", ".join(f"{c} {r}" for r, c in
                                                          flagged.items() if c))
    return 0
