"""``torchcap demo``: the real job on a clip it makes itself; ``--rig``: the rig alone.

``torchcap demo --out DIR`` synthesises a clip of the default template in a
skirt, runs ``fit`` with every stage on it, scores the result against the
synthetic ground truth and writes the report (:mod:`torchcap.fit.demo`).

``torchcap demo --rig`` poses the default template through a procedural motion
and renders it; it writes, under the output folder:

* ``meshes/frame_0000.ply ...``: the posed mesh of every frame (binary PLY with
  vertex colours, body frame: ``+x`` the actor's left, ``+y`` down, ``+z`` back);
* ``motion.npz`` (docs/formats.md, ``frame = "body"``): ``params (N, 33)``,
  ``joints3d (N, 16, 3)``, ``param_names``,
  ``joint_names`` and ``fps``;
* ``contact_sheet.png``: row 1 the rest pose from the front, side and back;
  row 2 a few frames of the motion from the front; row 3 the same frames from
  the side. The motion frames share one camera (framed on the whole sequence),
  so the motion reads against a fixed background.

Everything is written atomically, so an interrupted run leaves no half files.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from torchcap.atomic import atomic_path
from torchcap.errors import ConfigError
from torchcap.io.mesh import save_ply
from torchcap.motion.procedural import DEFAULT_FPS, MOTION_KINDS, procedural_motion
from torchcap.render.contact_sheet import compute_framing, contact_sheet, render_views, save_png
from torchcap.rig.joints import JOINT_NAMES, PARAM_NAMES
from torchcap.rig.template import Template

DEFAULT_OUT = "torchcap_demo"
DEFAULT_FRAMES = 30
DEFAULT_SIZE = (512, 512)
DEFAULT_HEIGHT = 1.75
SHEET_MOTION_FRAMES = 4
"""Motion frames shown on the contact sheet (evenly spaced, fewer for short runs)."""

REST_VIEWS = ("front", "side", "back")
MOTION_VIEWS = ("front", "side")
MAX_SIZE_PX = 4096
"""Largest accepted tile width or height."""

MIN_HEIGHT_M, MAX_HEIGHT_M = 0.5, 2.5
"""Accepted body heights, metres."""


def run_demo(
    out_dir: Path,
    frames: int = DEFAULT_FRAMES,
    size: tuple[int, int] = DEFAULT_SIZE,
    motion: str = "walk",
    height: float = DEFAULT_HEIGHT,
) -> dict[str, Any]:
    """Build the default template, animate it, and write meshes, motion and a contact sheet.

    Args:
        out_dir: Output folder (created if missing; existing demo files are replaced).
        frames: Number of motion frames ``>= 1``.
        size: ``(W, H)`` of each contact-sheet tile, pixels.
        motion: One of :data:`~torchcap.motion.procedural.MOTION_KINDS`.
        height: Body height of the template, metres.

    Returns:
        Summary: ``out_dir``, ``meshes`` (list of paths), ``motion``,
        ``contact_sheet`` (paths), ``num_frames``, ``num_vertices``,
        ``num_faces``, ``fps``, ``motion_kind``, ``sheet_frames`` (frame indices
        shown), ``sheet_size`` (``(W, H)`` of the PNG) and ``timings`` (seconds
        per stage and ``total``).

    Raises:
        ConfigError: If an argument is out of range.
    """
    frames, size, height = _check_args(frames, size, motion, height)
    out = Path(out_dir)
    timings: dict[str, float] = {}
    start = clock = time.perf_counter()

    def lap(name: str) -> None:
        nonlocal clock
        now = time.perf_counter()
        timings[name] = now - clock
        clock = now

    template = Template.default(height)
    lap("template")
    params = procedural_motion(frames, DEFAULT_FPS, motion, dtype=template.vertices.dtype)
    with torch.no_grad():
        verts = template.pose(params)  # (N, V, 3), body frame
        joints = template.skeleton(params).joints
    lap("pose")

    faces_np = template.faces.cpu().numpy()
    colors = template.vertex_colors
    colors_np = None if colors is None else colors.cpu().numpy()
    verts_np = verts.cpu().numpy()
    meshes = [save_ply(out / "meshes" / f"frame_{i:04d}.ply", verts_np[i], faces_np, colors_np)
              for i in range(frames)]
    motion_path = out / "motion.npz"
    with atomic_path(motion_path) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, params=params.cpu().numpy(), joints3d=joints.cpu().numpy(),
                 param_names=np.asarray(PARAM_NAMES), joint_names=np.asarray(JOINT_NAMES),
                 fps=np.asarray(DEFAULT_FPS), frame=np.asarray("body"), motion=np.asarray(motion))
    lap("write")

    shown = sheet_frame_indices(frames)
    rest = render_views(template, views=REST_VIEWS, size=size)
    # One camera for all motion frames: frame the union of the shown frames' vertices.
    framing = compute_framing(verts[shown], size)
    per_frame = [render_views(verts[i], template.faces, colors, MOTION_VIEWS, size, framing=framing)
                 for i in shown]
    cols = max(len(REST_VIEWS), len(shown))
    tiles: list[np.ndarray | None] = [*rest, *([None] * (cols - len(rest)))]
    labels: list[str | None] = [f"rest {v}" for v in REST_VIEWS] + [None] * (cols - len(rest))
    for v, view in enumerate(MOTION_VIEWS):
        row = [images[v] for images in per_frame]
        tiles += [*row, *([None] * (cols - len(row)))]
        labels += [f"{motion} {i} {view}" for i in shown] + [None] * (cols - len(row))
    sheet = contact_sheet(tiles, cols, labels)
    sheet_path = save_png(out / "contact_sheet.png", sheet)
    lap("render")
    timings["total"] = time.perf_counter() - start
    return {
        "out_dir": out,
        "meshes": meshes,
        "motion": motion_path,
        "contact_sheet": sheet_path,
        "num_frames": frames,
        "num_vertices": template.num_vertices,
        "num_faces": int(template.faces.shape[0]),
        "fps": DEFAULT_FPS,
        "motion_kind": motion,
        "sheet_frames": shown,
        "sheet_size": (int(sheet.shape[1]), int(sheet.shape[0])),
        "timings": timings,
    }


def sheet_frame_indices(frames: int, count: int = SHEET_MOTION_FRAMES) -> list[int]:
    """Evenly spaced frame indices ``[0, ..., frames - 1]`` shown on the sheet.

    Example:
        >>> sheet_frame_indices(30), sheet_frame_indices(2)
        ([0, 10, 19, 29], [0, 1])
    """
    n = min(count, frames)
    if n == 1:
        return [0]
    return sorted({round(i * (frames - 1) / (n - 1)) for i in range(n)})


def _check_args(
    frames: Any, size: Any, motion: Any, height: Any
) -> tuple[int, tuple[int, int], float]:
    if isinstance(frames, bool) or not isinstance(frames, int) or frames < 1:
        raise ConfigError(f"frames must be a positive integer, got {frames!r}")
    try:
        w, h = (int(s) for s in size)
        ok = (w, h) == tuple(size)
    except (TypeError, ValueError):
        ok = False
    if not ok or not (0 < w <= MAX_SIZE_PX and 0 < h <= MAX_SIZE_PX):
        raise ConfigError(f"size must be (W, H) with 1..{MAX_SIZE_PX} pixels each, got {size!r}")
    if motion not in MOTION_KINDS:
        raise ConfigError(f"unknown motion {motion!r}; choose one of {', '.join(MOTION_KINDS)}")
    if not (isinstance(height, (int, float)) and math.isfinite(height)
            and MIN_HEIGHT_M <= height <= MAX_HEIGHT_M):
        raise ConfigError(
            f"height must be between {MIN_HEIGHT_M} and {MAX_HEIGHT_M} m, got {height!r}")
    return frames, (w, h), float(height)


def parse_size(text: str) -> tuple[int, int]:
    """Parse ``WxH`` (e.g. ``512x512``) into ``(W, H)``.

    Raises:
        ConfigError: If the text is not two positive integers joined by ``x``.

    Example:
        >>> parse_size("640x480")
        (640, 480)
    """
    parts = text.lower().replace("\u00d7", "x").split("x")
    try:
        w, h = (int(p) for p in parts)
    except ValueError:
        raise ConfigError(f"--size must look like WxH, e.g. 512x512; got {text!r}") from None
    if not (0 < w <= MAX_SIZE_PX and 0 < h <= MAX_SIZE_PX):
        raise ConfigError(f"--size must have 1..{MAX_SIZE_PX} pixels per side, got {text!r}")
    return w, h


def parse_frames(text: str) -> int:
    """Parse a positive frame count.

    Raises:
        ConfigError: If the text is not a positive integer.
    """
    try:
        value = int(text)
    except ValueError:
        raise ConfigError(f"--frames must be a positive integer, got {text!r}") from None
    if value < 1:
        raise ConfigError(f"--frames must be a positive integer, got {text!r}")
    return value


def _parse_height(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise ConfigError(f"--height must be a number of metres, got {text!r}") from None


def add_demo_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register the ``demo`` subcommand on an argparse subparsers action.

    Args:
        subparsers: The ``_SubParsersAction`` of the main parser.

    Returns:
        The new sub-parser (its handler is set with ``set_defaults(func=...)``).
    """
    from torchcap.fit.demo import DEMO_FRAMES

    parser: argparse.ArgumentParser = subparsers.add_parser(
        "demo", help="capture a synthetic clip end to end and score it (--rig: the rig alone)",
        description="Synthesise a clip of the built-in template in a skirt (854x480), run fit "
                    "with every stage on it, score the result against the synthetic ground "
                    "truth and write the report (DIR/fit/report.html). With --rig: pose the "
                    "built-in template through a procedural motion; write a PLY sequence, the "
                    "skeleton motion (motion.npz) and contact_sheet.png.")
    parser.add_argument("--out", default=DEFAULT_OUT, metavar="DIR",
                        help=f"output folder (default {DEFAULT_OUT})")
    parser.add_argument("--rig", action="store_true",
                        help="only pose the rig through the motion and render a contact sheet")
    parser.add_argument("--frames", default=None, metavar="N",
                        help=f"number of frames (default {DEMO_FRAMES}; {DEFAULT_FRAMES} with "
                        "--rig)")
    parser.add_argument("--size", default=None, metavar="WxH",
                        help="with --rig: size of each contact-sheet tile (default "
                        f"{DEFAULT_SIZE[0]}x{DEFAULT_SIZE[1]})")
    parser.add_argument("--motion", default="walk", choices=MOTION_KINDS,
                        help="procedural motion (default walk)")
    parser.add_argument("--height", default=None, metavar="M",
                        help=f"with --rig: body height in metres (default {DEFAULT_HEIGHT})")
    parser.add_argument("--overwrite", action="store_true",
                        help="write into a fit folder holding files torchcap did not write")
    parser.add_argument("--quiet", action="store_true", help="no progress bars or messages")
    parser.set_defaults(func=_handle)
    return parser


def _handle(args: argparse.Namespace) -> int:
    if not args.rig:
        return _capture(args)
    frames = parse_frames(args.frames) if args.frames is not None else DEFAULT_FRAMES
    size = parse_size(args.size) if args.size is not None else DEFAULT_SIZE
    height = _parse_height(args.height) if args.height is not None else DEFAULT_HEIGHT
    summary = run_demo(Path(args.out), frames=frames, size=size, motion=args.motion,
                       height=height)
    t = summary["timings"]
    print(f"demo: {summary['num_frames']} frames of {summary['motion_kind']}, "
          f"{summary['num_vertices']} vertices, {summary['num_faces']} faces")
    print(f"  meshes:        {summary['out_dir'] / 'meshes'} ({len(summary['meshes'])} PLY files)")
    print(f"  motion:        {summary['motion']}")
    w, h = summary["sheet_size"]
    print(f"  contact sheet: {summary['contact_sheet']} ({w}x{h})")
    print("  time: " + ", ".join(f"{k} {v:.2f}s" for k, v in t.items()))
    return 0


def _capture(args: argparse.Namespace) -> int:
    from torchcap.fit.demo import DEMO_FRAMES, run_capture_demo
    from torchcap.fit.scoring import headline

    frames = parse_frames(args.frames) if args.frames is not None else DEMO_FRAMES
    given = [flag for flag, value in (("--size", args.size), ("--height", args.height))
             if value is not None]
    if given:
        raise ConfigError(f"{' and '.join(given)} apply to torchcap demo --rig only (the "
                          "capture demo's clip is 854x480 with the default template)")
    d = run_capture_demo(args.out, frames=frames, motion=args.motion, quiet=args.quiet,
                         overwrite=args.overwrite)
    f = d.fit
    t = d.timings
    print(f"demo: captured {f.num_frames} synthetic frames {f.size[0]}x{f.size[1]} "
          f"({args.motion}, skirt) with the stages {', '.join(f.stages)}")
    print(f"  scores against the synthetic ground truth: {headline(d.scores)}")
    print(f"  report:  {d.report}")
    print(f"  capture: {', '.join(str(p) for p in f.files if p.name.startswith('capture.'))}")
    print(f"  clip:    {d.clip_dir} (video.mp4, template.npz, camera.json, gt.npz)")
    print("  time: " + ", ".join(f"{k} {v:.1f} s" for k, v in t.items()))
    return 0
