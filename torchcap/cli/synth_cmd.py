"""``torchcap synth``: a synthetic video with ground truth (motion, surface, masks, camera).

``torchcap synth --orbit`` renders instead a handheld camera circling a still
actor in a T- or A-pose (:mod:`torchcap.synth.orbit`), for building templates.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from typing import Any

from torchcap.synth.cloth import CLOTH_LEVELS


def add_synth_parser(sub: Any) -> None:
    """Register ``synth`` on the subcommand action ``sub``."""
    from torchcap.motion.procedural import MOTION_KINDS
    from torchcap.synth.bystanders import MAX_BYSTANDERS
    from torchcap.synth.orbit import (
        DEFAULT_ORBIT_FOV_DEG,
        DEFAULT_ORBIT_FRAMES,
        DEFAULT_RADIUS_M,
        MIN_ORBIT_FRAMES,
        ORBIT_POSES,
    )
    from torchcap.synth.sequence import DEFAULT_FOV_DEG, DEFAULT_FPS, DEFAULT_NOISE

    parser = sub.add_parser(
        "synth",
        help="render a synthetic sequence with ground truth",
        description="Drive a template with a BVH clip (retargeted by fitting torchcap's 33 "
        "parameters) or a procedural motion, add known cloth motion, and render it through a "
        "known camera. Writes video.mp4, template.npz, camera.json and gt.npz (docs/formats.md). "
        "With --orbit, the actor stands still in a T-pose (or an A-pose) in a textured room "
        "while a handheld camera circles them once, the footage for building a template: "
        "writes video.mp4, template.npz, camera.json and orbit_gt.npz (the posed mesh and "
        "every frame's camera, y-up world frame).",
    )
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder")
    parser.add_argument("--template", metavar="T",
                        help="template: .npz, .glb/.gltf, mesh + .rig.yaml, or a MakeHuman "
                        "folder (default: the built-in template)")
    parser.add_argument("--bvh", metavar="F", help="BVH clip for the motion (default: procedural)")
    parser.add_argument("--bvh-map", metavar="F",
                        help="mapping of the BVH's joints (default: configs/rigs/bvh_cmu.yaml)")
    parser.add_argument("--motion", choices=MOTION_KINDS,
                        help="procedural motion when there is no --bvh (default walk)")
    parser.add_argument("--frames", type=int, metavar="N",
                        help="number of frames (default: the whole clip, or 90; an orbit "
                        f"{DEFAULT_ORBIT_FRAMES}, at least {MIN_ORBIT_FRAMES})")
    parser.add_argument("--fps", type=float, default=DEFAULT_FPS, metavar="F",
                        help=f"frame rate (default {DEFAULT_FPS:g})")
    parser.add_argument("--size", metavar="WxH",
                        help="frame size in pixels (default 854x480; an orbit 1920x1080, even "
                        "width and height)")
    parser.add_argument("--cloth", metavar="LEVEL",
                        help=f"cloth motion: {', '.join(CLOTH_LEVELS)} (default loose)")
    parser.add_argument("--background", metavar="IMG",
                        help="background photo (default: a procedural room)")
    parser.add_argument("--seed", type=int, default=0, metavar="S",
                        help="random seed: view, light, colours, noise (default 0)")
    parser.add_argument("--fov", type=float, metavar="DEG",
                        help=f"horizontal field of view (default {DEFAULT_FOV_DEG:g}; an orbit "
                        f"{DEFAULT_ORBIT_FOV_DEG:g})")
    parser.add_argument("--noise", type=float, default=DEFAULT_NOISE, metavar="SIGMA",
                        help=f"sensor noise std. dev. on [0, 1] intensities (default "
                        f"{DEFAULT_NOISE:g}; 0 for none)")
    parser.add_argument("--motion-blur", type=int, metavar="K",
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
    parser.add_argument("--bystanders", type=int, metavar="N",
                        help=f"other people (0..{MAX_BYSTANDERS}, default 0) walking past, in "
                        "front of and behind the subject, in other colours; the masks are then "
                        "the subject's visible pixels")
    parser.add_argument("--orbit", action="store_true",
                        help="a handheld camera circling the still actor once (the footage for "
                        "building a template) instead of a motion; writes orbit_gt.npz")
    parser.add_argument("--orbit-pose", metavar="POSE",
                        help=f"the actor's still pose with --orbit: {', '.join(ORBIT_POSES)} "
                        "(default tpose: arms horizontal; apose: arms 45 degrees down)")
    parser.add_argument("--radius", type=float, metavar="M",
                        help=f"with --orbit: the camera's distance from the actor, metres "
                        f"(default {DEFAULT_RADIUS_M:g})")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.set_defaults(func=_synth)


ORBIT_EXCLUDES = ("bvh", "bvh_map", "motion", "cloth", "background", "motion_blur", "yaw",
                  "pitch", "root_rotation", "bystanders")
"""Options of a motion that ``--orbit`` refuses (its actor stands still in its own room)."""

ORBIT_ONLY = ("orbit_pose", "radius")


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def _progress(args: argparse.Namespace) -> tuple[Callable[[int, int], None], Callable[[], None]]:
    """A progress callback for the synthesisers and a function closing its bar."""
    from torchcap.progress import Progress

    bar: Progress | None = None

    def step(done: int, total: int) -> None:
        nonlocal bar
        if bar is None:
            bar = Progress(total, "synth", enabled=not args.quiet)
        bar.update(done - bar.done)

    def close() -> None:
        if bar is not None:
            bar.close()

    return step, close


def _synth(args: argparse.Namespace) -> int:
    from torchcap.errors import ConfigError

    if args.orbit:
        clash = [_flag(n) for n in ORBIT_EXCLUDES if getattr(args, n) is not None]
        if clash:
            raise ConfigError(f"--orbit cannot be combined with {', '.join(clash)}: an orbit's "
                              "actor stands still (--orbit-pose) in its own room")
        return _orbit(args)
    stray = [_flag(n) for n in ORBIT_ONLY if getattr(args, n) is not None]
    if stray:
        verb = "applies" if len(stray) == 1 else "apply"
        raise ConfigError(f"{', '.join(stray)} only {verb} with --orbit")
    return _motion_synth(args)


def _orbit(args: argparse.Namespace) -> int:
    from torchcap.rig.template import Template
    from torchcap.synth.orbit import (
        DEFAULT_ORBIT_FOV_DEG,
        DEFAULT_ORBIT_FRAMES,
        DEFAULT_ORBIT_SIZE,
        DEFAULT_RADIUS_M,
        OrbitOptions,
        synthesize_orbit,
    )
    from torchcap.synth.sequence import parse_size

    options = OrbitOptions(
        frames=DEFAULT_ORBIT_FRAMES if args.frames is None else args.frames, fps=args.fps,
        size=DEFAULT_ORBIT_SIZE if args.size is None else parse_size(args.size),
        radius_m=DEFAULT_RADIUS_M if args.radius is None else args.radius,
        pose=args.orbit_pose or "tpose", seed=args.seed,
        fov_deg=DEFAULT_ORBIT_FOV_DEG if args.fov is None else args.fov, noise=args.noise)
    options.check()
    template = Template.load(args.template) if args.template else None
    step, close = _progress(args)
    summary = synthesize_orbit(args.out, template, options, progress=step)
    close()
    t = summary["timings"]
    lo, hi = summary["camera_height_range_m"]
    print(f"{summary['out_dir']}: orbit of {summary['num_frames']} frames {summary['size'][0]}x"
          f"{summary['size'][1]} at {summary['fps']:g} fps, {summary['pose']} actor "
          f"{summary['height_m']:.2f} m tall, radius {summary['radius_m']:g} m "
          f"({summary['direction']}), camera {lo:.2f}-{hi:.2f} m high; "
          f"{1000 * t['render_per_frame']:.0f} ms per frame, {t['total']:.1f} s in all",
          file=sys.stdout)
    return 0


def _motion_synth(args: argparse.Namespace) -> int:
    from torchcap.rig.template import Template
    from torchcap.synth.sequence import (
        DEFAULT_FOV_DEG,
        DEFAULT_SIZE,
        SynthOptions,
        parse_root_rotation,
        parse_size,
        synthesize,
    )

    options = SynthOptions(
        bvh=args.bvh, bvh_map=args.bvh_map, motion=args.motion or "walk", frames=args.frames,
        fps=args.fps, size=DEFAULT_SIZE if args.size is None else parse_size(args.size),
        cloth="loose" if args.cloth is None else args.cloth,
        background=args.background, seed=args.seed,
        fov_deg=DEFAULT_FOV_DEG if args.fov is None else args.fov, noise=args.noise,
        motion_blur=1 if args.motion_blur is None else args.motion_blur, yaw_deg=args.yaw,
        pitch_deg=args.pitch,
        root_rotation_deg=(None if args.root_rotation is None
                           else parse_root_rotation(args.root_rotation)),
        bystanders=0 if args.bystanders is None else args.bystanders)
    options.check()
    template = Template.load(args.template) if args.template else None
    step, close = _progress(args)
    summary = synthesize(args.out, template, options, progress=step)
    close()
    t = summary["timings"]
    crowd = summary["bystanders"]
    people = f", {crowd} bystander{'s' if crowd > 1 else ''}" if crowd else ""
    print(f"{summary['out_dir']}: {summary['num_frames']} frames {summary['size'][0]}x"
          f"{summary['size'][1]} at {summary['fps']:g} fps, motion {summary['motion']}, cloth "
          f"{summary['cloth']} (RMS {summary['cloth_rms_mm']:.1f} mm){people}, camera "
          f"{summary['distance_m']:.2f} m away; {1000 * t['render_per_frame']:.0f} ms per frame, "
          f"{t['total']:.1f} s in all", file=sys.stdout)
    return 0
