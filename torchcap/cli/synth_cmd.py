"""``torchcap synth``: a synthetic video with ground truth (motion, surface, masks, camera)."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from torchcap.synth.cloth import CLOTH_LEVELS


def add_synth_parser(sub: Any) -> None:
    """Register ``synth`` on the subcommand action ``sub``."""
    from torchcap.motion.procedural import MOTION_KINDS
    from torchcap.synth.bystanders import MAX_BYSTANDERS
    from torchcap.synth.sequence import DEFAULT_FOV_DEG, DEFAULT_FPS, DEFAULT_NOISE

    parser = sub.add_parser(
        "synth",
        help="render a synthetic sequence with ground truth",
        description="Drive a template with a BVH clip (retargeted by fitting torchcap's 33 "
        "parameters) or a procedural motion, add known cloth motion, and render it through a "
        "known camera. Writes video.mp4, template.npz, camera.json and gt.npz (docs/formats.md).",
    )
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder")
    parser.add_argument("--template", metavar="T",
                        help="template: .npz, .glb/.gltf, mesh + .rig.yaml, or a MakeHuman "
                        "folder (default: the built-in template)")
    parser.add_argument("--bvh", metavar="F", help="BVH clip for the motion (default: procedural)")
    parser.add_argument("--bvh-map", metavar="F",
                        help="mapping of the BVH's joints (default: configs/rigs/bvh_cmu.yaml)")
    parser.add_argument("--motion", default="walk", choices=MOTION_KINDS,
                        help="procedural motion when there is no --bvh (default walk)")
    parser.add_argument("--frames", type=int, metavar="N",
                        help="number of frames (default: the whole clip, or 90)")
    parser.add_argument("--fps", type=float, default=DEFAULT_FPS, metavar="F",
                        help=f"frame rate (default {DEFAULT_FPS:g})")
    parser.add_argument("--size", default="854x480", metavar="WxH",
                        help="frame size in pixels (default 854x480)")
    parser.add_argument("--cloth", default="loose", metavar="LEVEL",
                        help=f"cloth motion: {', '.join(CLOTH_LEVELS)} (default loose)")
    parser.add_argument("--background", metavar="IMG",
                        help="background photo (default: a procedural room)")
    parser.add_argument("--seed", type=int, default=0, metavar="S",
                        help="random seed: view, light, colours, noise (default 0)")
    parser.add_argument("--fov", type=float, default=DEFAULT_FOV_DEG, metavar="DEG",
                        help=f"horizontal field of view (default {DEFAULT_FOV_DEG:g})")
    parser.add_argument("--noise", type=float, default=DEFAULT_NOISE, metavar="SIGMA",
                        help=f"sensor noise std. dev. on [0, 1] intensities (default "
                        f"{DEFAULT_NOISE:g}; 0 for none)")
    parser.add_argument("--motion-blur", type=int, default=1, metavar="K",
                        help="sub-frames averaged per frame for motion blur (default 1: none)")
    parser.add_argument("--yaw", type=float, metavar="DEG",
                        help="viewing yaw from the actor's front (default: drawn from the seed)")
    parser.add_argument("--pitch", type=float, metavar="DEG",
                        help="downward camera pitch (default: drawn from the seed)")
    parser.add_argument("--root-rotation", metavar="RX,RY,RZ",
                        help="turn the whole motion by this axis-angle vector in degrees, body "
                        "frame (x the actor's left, y down, z back), before the camera is placed; "
                        "e.g. 0,0,180 upside down (--yaw still counts from the actor's front "
                        "before the turn; write --root-rotation=-90,0,0 for a leading minus)")
    parser.add_argument("--bystanders", type=int, default=0, metavar="N",
                        help=f"other people (0..{MAX_BYSTANDERS}, default 0) walking past, in "
                        "front of and behind the subject, in other colours; the masks are then "
                        "the subject's visible pixels")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.set_defaults(func=_synth)


def _synth(args: argparse.Namespace) -> int:
    from torchcap.progress import Progress
    from torchcap.rig.template import Template
    from torchcap.synth.sequence import (
        SynthOptions,
        parse_root_rotation,
        parse_size,
        synthesize,
    )

    options = SynthOptions(
        bvh=args.bvh, bvh_map=args.bvh_map, motion=args.motion, frames=args.frames,
        fps=args.fps, size=parse_size(args.size), cloth=args.cloth,
        background=args.background, seed=args.seed, fov_deg=args.fov, noise=args.noise,
        motion_blur=args.motion_blur, yaw_deg=args.yaw, pitch_deg=args.pitch,
        root_rotation_deg=(None if args.root_rotation is None
                           else parse_root_rotation(args.root_rotation)),
        bystanders=args.bystanders)
    options.check()
    template = Template.load(args.template) if args.template else None
    bar: Progress | None = None

    def step(done: int, total: int) -> None:
        nonlocal bar
        if bar is None:
            bar = Progress(total, "synth", enabled=not args.quiet)
        bar.update(done - bar.done)

    summary = synthesize(args.out, template, options, progress=step)
    if bar is not None:
        bar.close()
    t = summary["timings"]
    crowd = summary["bystanders"]
    people = f", {crowd} bystander{'s' if crowd > 1 else ''}" if crowd else ""
    print(f"{summary['out_dir']}: {summary['num_frames']} frames {summary['size'][0]}x"
          f"{summary['size'][1]} at {summary['fps']:g} fps, motion {summary['motion']}, cloth "
          f"{summary['cloth']} (RMS {summary['cloth_rms_mm']:.1f} mm){people}, camera "
          f"{summary['distance_m']:.2f} m away; {1000 * t['render_per_frame']:.0f} ms per frame, "
          f"{t['total']:.1f} s in all", file=sys.stdout)
    return 0
