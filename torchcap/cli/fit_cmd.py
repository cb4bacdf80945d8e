"""``torchcap fit``: fit the skeleton motion of one person in a video.

Writes ``motion.npz``, ``motion.bvh``, ``overlay.mp4``, ``capture.glb`` (and
``capture.usdc`` with usd-core), ``config.yaml``, ``fit.json``, ``report.html``
and ``detections.npz`` (the detection cache, reused by later runs on the same
input) into the output folder, and with ``--stages pose,silhouette`` also
``silhouettes.npz`` and ``silhouettes.mp4``; see :mod:`torchcap.fit.pipeline`. Exit status 0
on success, 2 on a user error (one line, ``torchcap: error: ...``).
"""

from __future__ import annotations

import argparse
from typing import Any

from torchcap.cli.options import (
    add_config_options,
    add_output_options,
    add_runtime_options,
    add_segmenter_option,
    add_subject_option,
)
from torchcap.errors import ConfigError


def add_fit_parser(sub: Any) -> None:
    """Register ``fit`` on the subcommand action ``sub``."""
    from torchcap.fit.stages import stage_help

    parser = sub.add_parser(
        "fit",
        help="fit the skeleton motion of one person in a video",
        description="Detect one person's joints in every frame (cached in the output folder), "
        "estimate the skeleton motion in the camera frame and write motion.npz, motion.bvh, "
        "overlay.mp4, capture.glb, capture.usdc (with usd-core), config.yaml, fit.json, "
        "report.html and detections.npz into the output folder (with --stages "
        "pose,silhouette also silhouettes.npz and silhouettes.mp4; with --stages refine the "
        "refined pose in motion.npz, the batch pose beside it, and the silhouettes extracted "
        "again, the first ones in silhouettes_batch.npz). Files in that "
        "folder that torchcap did not write are never modified. Stages: " + stage_help() + ".",
    )
    # Exclusive options are checked by run_fit, so that misuse gets torchcap's one-line error.
    parser.add_argument("--video", help="video file (anything OpenCV/FFmpeg decodes); this or "
                        "--images")
    parser.add_argument("--images", metavar="DIR",
                        help="folder of images, sorted by name (30 fps); this or --video")
    parser.add_argument("--out", metavar="DIR",
                        help="output folder (default: <video stem>_torchcap/ beside the video, "
                        "or <images folder>_torchcap/)")
    parser.add_argument("--gt", metavar="DIR",
                        help="ground truth (a torchcap synth folder with gt.npz): score the "
                        "result against it (scores.json and the report)")
    add_fit_options(parser)
    parser.add_argument("--ray-address", metavar="local|auto|HOST:PORT", default=None,
                        help="split the clip into chunks of runtime.chunk_frames frames (300 "
                        "when 0) and run their detection, pose windows, silhouettes, "
                        "refinement and surface as Ray tasks: local starts Ray on this machine, "
                        "auto (RAY_ADDRESS) or HOST:PORT joins a cluster whose workers see the "
                        "input and the output folder (needs torchcap[cluster])")
    parser.set_defaults(func=_fit)


def add_fit_options(parser: argparse.ArgumentParser) -> None:
    """Add the options of ``fit`` besides its input, ``--out`` and ``--gt``.

    ``torchcap batch`` takes the same ones, so both commands share one definition
    (read them back with :func:`fit_kwargs`).
    """
    from torchcap.fit.stages import stage_help

    parser.add_argument("--template", metavar="T",
                        help="template: .npz, .glb/.gltf, mesh + .rig.yaml, or a MakeHuman "
                        "folder (default: the built-in template sized from the detections)")
    parser.add_argument("--intrinsics", metavar="K.json",
                        help="camera JSON (fx, fy, cx, cy or K, width, height); excludes --fov")
    parser.add_argument("--fov", metavar="DEG",
                        help="horizontal field of view in degrees (default: camera.fov_deg of "
                        "the config); excludes --intrinsics")
    add_config_options(parser)
    parser.add_argument("--stages", default="pose", nargs="?", const=None,
                        help="comma list of stages to run, in pipeline order (default pose; "
                        "each adds the stages it needs): " + stage_help()
                        + "; --stages with no value lists them")
    parser.add_argument("--mesh-sequence", metavar="FORMAT", default=None,
                        help="also write one mesh per frame into meshes/, world frame: ply, obj "
                        "or none (default: export.mesh_sequence of the config, none)")
    add_segmenter_option(parser)
    add_subject_option(parser)
    add_output_options(parser)
    add_runtime_options(parser)


def fit_kwargs(args: argparse.Namespace) -> dict[str, Any]:
    """The keyword arguments of ``run_fit`` that :func:`add_fit_options` added.

    Args:
        args: The parsed command line.

    Returns:
        Keyword arguments of :func:`~torchcap.fit.pipeline.run_fit`.

    Raises:
        ConfigError: If ``--fov`` is not a number.
    """
    return {"template": args.template, "intrinsics": args.intrinsics,
            "fov": parse_fov(args.fov), "config": args.config,
            "overrides": list(args.overrides), "stages": args.stages,
            "segmenter": args.segmenter, "overwrite": args.overwrite, "quiet": args.quiet,
            "subject": args.subject, "mesh_sequence": args.mesh_sequence,
            "threads": args.threads, "allow_partial": args.allow_partial}


def parse_fov(text: str | None) -> float | None:
    """``--fov`` to degrees.

    Raises:
        ConfigError: If the text is not a number.
    """
    if text is None:
        return None
    try:
        return float(text)
    except ValueError:
        raise ConfigError(f"--fov expects degrees, e.g. 55, got {text!r}") from None


def _fit(args: argparse.Namespace) -> int:
    from torchcap.fit.pipeline import run_fit

    s = run_fit(args.video, args.images, out=args.out, gt=args.gt,
                ray_address=args.ray_address, **fit_kwargs(args))
    t = s.timings
    n = max(s.num_frames, 1)
    parts = []
    for k in ("detect", "pose", "read", "render", "silhouette", "refine", "surface", "overlay",
              "export", "write"):
        if k not in t:
            continue
        if k == "detect" and s.cache_used:
            parts.append(f"detect {t[k]:.1f} s (cached)")
        elif k not in ("write", "export") and t[k] > 0:
            parts.append(f"{k} {t[k]:.1f} s ({n / t[k]:.1f} fps)")
        else:
            parts.append(f"{k} {t[k]:.1f} s")
    stage_times = ", ".join(parts)
    cache = "cached" if s.cache_used else "detected"
    print(f"{s.out_dir}: {s.num_frames} frames {s.size[0]}x{s.size[1]} at {s.fps:g} fps, person "
          f"found in {s.valid_frames} ({100.0 * s.valid_frames / n:.1f} %), detections {cache}")
    print(f"  files: {', '.join(f.name for f in s.files)}")
    for name, note in s.exports.items():
        print(f"  {name}: {note}")
    if s.scores:
        shown = [f"{k} {v['mean']:.4g} {v['unit']}" for k, v in s.scores.items()]
        print(f"  scores: {', '.join(shown)}")
    print(f"  time: {stage_times}; {t['total']:.1f} s in all (the template rasterised "
          f"{s.rasterised} times, the input decoded in {s.decoded_passes} pass(es))")
    return 0
