"""Command-line options shared by several subcommands (one definition, one help text)."""

from __future__ import annotations

import argparse


def add_config_options(parser: argparse.ArgumentParser) -> None:
    """Add ``--config FILE`` and repeatable ``--set key=value`` to a parser."""
    parser.add_argument(
        "--config", metavar="FILE", help="YAML config (default configs/default.yaml)"
    )
    parser.add_argument(
        "--set",
        dest="overrides",
        metavar="KEY=VALUE",
        action="append",
        default=[],
        help="override one value, e.g. --set pose.window=40 (repeatable)",
    )


def add_output_options(parser: argparse.ArgumentParser) -> None:
    """Add ``--overwrite`` and ``--quiet`` (commands writing into an output folder)."""
    parser.add_argument("--overwrite", action="store_true",
                        help="write into a folder holding files torchcap did not write (they are "
                        "left untouched)")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")


def add_segmenter_option(parser: argparse.ArgumentParser) -> None:
    """Add ``--segmenter`` (checked where it is used, for torchcap's one-line error)."""
    parser.add_argument("--segmenter", default="torchcap",
                        help="silhouette segmenter: torchcap (GrabCut with the motion cue, "
                        "default) or opencv (cv2.grabCut)")


def add_subject_option(parser: argparse.ArgumentParser) -> None:
    """Add ``--subject auto | X,Y,W,H[@FRAME]`` (checked where it is used)."""
    parser.add_argument("--subject", default="auto", metavar="auto|X,Y,W,H[@FRAME]",
                        help="who to follow: auto (default: the person seen largest and "
                        "longest, whole, in the opening seconds) or a box in pixels (top-left "
                        "corner, width, height) at frame FRAME (default 0), taking the person "
                        "it overlaps most")


def add_runtime_options(parser: argparse.ArgumentParser) -> None:
    """Add ``--threads N`` and ``--allow-partial`` (commands that read a video or images)."""
    parser.add_argument("--threads", type=int, default=None, metavar="N",
                        help="CPU threads of torch and onnxruntime (default: runtime.threads of "
                        "the config, 0: the cores this process may use, at most 4)")
    parser.add_argument("--allow-partial", action="store_true",
                        help="go on when fewer than half of the input's frames decode (a "
                        "truncated video, unreadable images); a smaller shortfall only warns")
