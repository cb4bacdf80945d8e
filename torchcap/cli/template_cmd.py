"""``torchcap template``: inspect and convert actor templates."""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

from torchcap.errors import InputFileError
from torchcap.rig.template import Template


def add_template_parser(sub: Any) -> None:
    """Register ``template`` on the subcommand action ``sub``."""
    parser = sub.add_parser(
        "template",
        help="inspect or convert an actor template",
        description="Inspect a template (default, .npz, glTF, OBJ/PLY + rig, MakeHuman folder) "
        "or convert it to torchcap's .npz or a rigged .glb.",
    )
    tsub = parser.add_subparsers(dest="template_command", metavar="ACTION", required=True)
    info = tsub.add_parser("info", help="print a summary of a template")
    info.add_argument("path", nargs="?", help="template file or folder (default: built-in)")
    _add_rig_options(info)
    info.set_defaults(func=_info)
    conv = tsub.add_parser("convert", help="convert a template to .npz or .glb")
    conv.add_argument("path", help="template file or folder, or 'default'")
    conv.add_argument("out", help="output path ending in .npz or .glb")
    _add_rig_options(conv)
    conv.set_defaults(func=_convert)
    build = tsub.add_parser(
        "build", help="build a rigged template from a video orbiting the still actor",
        description="Film the actor standing still in a T-pose or an A-pose while the camera "
        "walks a full circle around them (10-20 s, whole body in view). About 60 sharp frames "
        "are reconstructed (structure from motion with pycolmap, a visual hull of the "
        "silhouettes), rigged to the 16 joints and written as DIR/template.glb, with "
        "DIR/build.json (cameras, scale, timings, quality) and DIR/contact_sheet.png.")
    build.add_argument("--video", help="the orbit video; this or --images")
    build.add_argument("--images", metavar="DIR", help="folder of the orbit's images, in order")
    build.add_argument("--out", required=True, metavar="DIR", help="output folder")
    build.add_argument("--height", metavar="METRES",
                       help="the actor's height (fixes the scale; without it the bone lengths "
                       "of an average adult do, about 4 %% off for a typical adult)")
    build.add_argument("--frames", default="60", metavar="N",
                       help="frames to reconstruct (default 60)")
    build.add_argument("--quiet", action="store_true", help="no messages")
    build.add_argument("--allow-partial", action="store_true",
                       help="go on when fewer than half of the orbit's frames decode (a "
                       "truncated video, unreadable images); a smaller shortfall only warns")
    build.set_defaults(func=_build)


def _add_rig_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--rig", help="rig sidecar YAML for an OBJ/PLY mesh")
    parser.add_argument("--mapping", help="joint-name mapping YAML (glTF, MakeHuman)")
    parser.add_argument(
        "--height",
        type=float,
        default=1.75,
        help="height in metres of the built-in template (default 1.75)",
    )


def _load(args: argparse.Namespace) -> Template:
    if args.path in (None, "default"):
        return Template.default(args.height)
    return Template.load(args.path, rig=args.rig, mapping=args.mapping)


def _info(args: argparse.Namespace) -> int:
    t = _load(args)
    v = t.vertices
    lo, hi = v.min(0).values, v.max(0).values
    print(f"name: {t.name}")
    print(
        f"vertices: {t.num_vertices}  faces: {int(t.faces.shape[0])}  "
        f"influences/vertex: {int(t.skin_weights.indices.shape[1])}"
    )
    print(
        f"extent (m): x {float(hi[0] - lo[0]):.3f}  y {float(hi[1] - lo[1]):.3f}  "
        f"z {float(hi[2] - lo[2]):.3f}"
    )
    lengths = t.skeleton.bone_lengths
    print("joints of the mesh as modelled (bind pose, body frame, m):")
    for j, name in enumerate(t.skeleton.joint_names):
        x, y, z = (float(c) for c in t.bind_joints[j])
        print(f"  {j:2d} {name:15s} ({x:+.3f}, {y:+.3f}, {z:+.3f})  bone {float(lengths[j]):.3f} m")
    bent = [
        (n, math.degrees(float(v)))
        for n, v in zip(t.skeleton.param_names, t.bind_params, strict=True)
        if float(v) != 0.0
    ]
    if bent:
        print(
            "bind pose (degrees from the canonical T-pose): "
            + ", ".join(f"{n} {d:+.1f}" for n, d in bent)
        )
    else:
        print("bind pose: the canonical T-pose")
    return 0


def _convert(args: argparse.Namespace) -> int:
    t = _load(args)
    out = Path(args.out)
    suffix = out.suffix.lower()
    if suffix == ".npz":
        written = t.save(out)
    elif suffix == ".glb":
        from torchcap.io.gltf import save_gltf_template

        save_gltf_template(out, t)
        written = out
    else:
        raise InputFileError(f"{out}: unsupported output type {suffix!r}; use .npz or .glb")
    print(f"wrote {written} ({t.num_vertices} vertices)")
    return 0


def _build(args: argparse.Namespace) -> int:
    import sys

    from torchcap.errors import ConfigError
    from torchcap.media.reader import FrameReader
    from torchcap.media.sources import FrameSource, ImageFrames, VideoFrames
    from torchcap.scan.build import BuildOptions, build_template

    if (args.video is None) == (args.images is None):
        raise ConfigError("give the orbit as --video FILE or --images DIR (one of them)")
    try:
        frames_wanted = int(args.frames)
    except ValueError:
        raise ConfigError(f"--frames must be a whole number, got {args.frames!r}") from None
    try:
        height = None if args.height is None else float(args.height)
    except ValueError:
        raise ConfigError(f"--height must be metres, e.g. 1.72, got {args.height!r}") from None
    options = BuildOptions(frames=frames_wanted, height=height)
    from torchcap.scan.align import check_height

    check_height(height)
    if frames_wanted < 8:
        raise ConfigError(f"--frames must be at least 8, got {frames_wanted}")
    video, images = args.video, args.images

    def open_source() -> FrameSource:
        return VideoFrames(video) if video is not None else ImageFrames(images)

    # the input rule of fit (docs/formats.md, "Input frames"): frames that do not decode
    source = FrameReader(open_source, budget_bytes=0, allow_partial=args.allow_partial,
                         warn=lambda m: print(f"torchcap: {m}", file=sys.stderr))
    try:
        result = build_template(source, args.out, options,
                                log=None if args.quiet else (lambda m: print(m, file=sys.stderr)))
    finally:
        source.close()
    q = result.figures
    t = result.timings
    print(f"{result.out_dir / 'template.glb'}: {q['vertices']} vertices, height "
          f"{q['height_m']:.3f} m (scale from {q['scale_from']}), {q['frames_registered']} of "
          f"{q['frames_picked']} frames registered, reprojection {q['reprojection_px']:.2f} px")
    print("  time: " + ", ".join(f"{k} {v:.1f} s" for k, v in t.items()))
    for w in result.warnings:
        print(f"  warning: {w}")
    return 0
