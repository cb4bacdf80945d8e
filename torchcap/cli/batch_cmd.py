"""``torchcap batch``: fit many clips with one command, here or on a Ray cluster.

Each clip (a video file or a folder of images) is fitted as ``torchcap fit``
would, with the same options, into ``ROOT/<clip stem>/``; ``ROOT/batch.json``
and ``ROOT/batch.html`` sum the run up (:mod:`torchcap.batch`). Exit status 0
when every clip was fitted, 1 when some failed (one line says how many), 2 on a
user error (one line, ``torchcap: error: ...``), before any clip is fitted.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from torchcap.cli.fit_cmd import add_fit_options, fit_kwargs

EXIT_SOME_FAILED = 1


def add_batch_parser(sub: Any) -> None:
    """Register ``batch`` on the subcommand action ``sub``."""
    parser = sub.add_parser(
        "batch",
        help="fit many clips with one command, here or on a Ray cluster",
        description="Fit every clip (a video file or a folder of images) as torchcap fit "
        "does, with the same options, into ROOT/<clip stem>/, and write ROOT/batch.json (per "
        "clip: status ok|failed, its error, frames, timings, flagged frames, wall time) and "
        "ROOT/batch.html (an index page linking every report.html). Two clips with the same "
        "stem get distinct folders: the first <stem>, the next ones <stem>-2, <stem>-3, ... in "
        "list order (names compared ignoring case). A clip that fails is recorded and the "
        "others go on. Without --ray-address (and without RAY_ADDRESS) the clips run one after "
        "another here; with it each clip is one Ray task (pip install 'torchcap[cluster]'). "
        "Running the same command again skips the clips already fitted with the same options "
        "and resumes the others from fit's checkpoints. Exit status 0 when every clip was "
        "fitted, 1 when some failed, 2 on a user error.",
    )
    parser.add_argument("clips", nargs="*", metavar="CLIP",
                        help="video files or folders of images")
    parser.add_argument("--list", metavar="FILE", dest="list_file",
                        help="text file of clip paths, one per line (# comments and blank lines "
                        "ignored, relative paths relative to the file's folder); after any CLIP")
    parser.add_argument("--out", metavar="ROOT", required=True,
                        help="root folder: one sub-folder per clip, batch.json and batch.html")
    parser.add_argument("--ray-address", metavar="local|auto|HOST:PORT", default=None,
                        help="run each clip as a Ray task: local starts Ray on this machine, "
                        "auto or HOST:PORT (or ray://HOST:PORT) joins a running cluster whose "
                        "workers see ROOT (default: RAY_ADDRESS if set, else one clip after "
                        "another in this process)")
    parser.add_argument("--retries", type=int, default=3, metavar="N",
                        help="with Ray: times a clip's task is run again when its worker dies "
                        "(default 3)")
    parser.add_argument("--max-in-flight", type=int, default=None, metavar="N",
                        help="with Ray: clips submitted at a time (default: twice the cluster's "
                        "CPUs over --threads)")
    add_fit_options(parser)
    parser.set_defaults(func=_batch)


def _batch(args: argparse.Namespace) -> int:
    from torchcap.batch.clips import plan_clips
    from torchcap.batch.runner import run_batch

    clips = plan_clips(args.clips, args.list_file)
    options = fit_kwargs(args)
    overwrite, quiet = options.pop("overwrite"), options.pop("quiet")
    result = run_batch(clips, args.out, options, ray_address=args.ray_address,
                       overwrite=overwrite, quiet=quiet, retries=args.retries,
                       max_in_flight=args.max_in_flight)
    ok = [r for r in result.results if r.status == "ok"]
    for r in result.results:
        if r.status == "ok":
            total = r.timings.get("total")
            took = f"{total:.1f} s" if total is not None else "?"
            done = ", done before" if r.reused else ""
            print(f"{r.name}: ok, {r.frames} frames, {r.flagged_frames} flagged, fit {took}"
                  f"{done} ({r.out})")
        else:
            print(f"{r.name}: {r.status}: {r.error}")
    print(f"batch: {len(ok)} of {len(result.results)} clips fitted; "
          f"{result.root / 'batch.html'}")
    failed = result.failed
    if failed:
        print(f"torchcap: batch: {len(failed)} of {len(result.results)} clips failed "
              f"({', '.join(r.name for r in failed)}); see {result.root / 'batch.json'}",
              file=sys.stderr)
        return EXIT_SOME_FAILED
    return 0
