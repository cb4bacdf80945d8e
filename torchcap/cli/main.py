"""Entry point of the ``torchcap`` command.

User errors (:class:`~torchcap.errors.TorchcapError`) print one line,
``torchcap: error: <message>``, and exit with status 2; no traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from torchcap._version import __version__
from torchcap.errors import TorchcapError

EXIT_USER_ERROR = 2


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every subcommand registered."""
    from torchcap.cli.batch_cmd import add_batch_parser
    from torchcap.cli.config_cmd import add_config_parser
    from torchcap.cli.demo import add_demo_parser
    from torchcap.cli.detect_cmd import add_detect_parser
    from torchcap.cli.eval_cmd import add_eval_parser
    from torchcap.cli.fit_cmd import add_fit_parser
    from torchcap.cli.models_cmd import add_models_parser
    from torchcap.cli.segment_cmd import add_segment_parser
    from torchcap.cli.synth_cmd import add_synth_parser
    from torchcap.cli.template_cmd import add_template_parser

    parser = argparse.ArgumentParser(
        prog="torchcap",
        description="Monocular human performance capture in PyTorch (MonoPerfCap).",
    )
    parser.add_argument("--version", action="version", version=f"torchcap {__version__}")
    sub = parser.add_subparsers(title="subcommands", dest="command", metavar="COMMAND")
    add_demo_parser(sub)
    add_template_parser(sub)
    add_config_parser(sub)
    add_detect_parser(sub)
    add_models_parser(sub)
    add_synth_parser(sub)
    add_eval_parser(sub)
    add_fit_parser(sub)
    add_batch_parser(sub)
    add_segment_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI and return the exit status.

    Args:
        argv: Arguments without the program name (default: ``sys.argv[1:]``).

    Returns:
        0 on success, 2 on a user error (``batch``: 1 when some clips failed).
    """
    from torchcap._alloc import keep_large_blocks

    keep_large_blocks()  # reuse freed frame buffers (see torchcap/_alloc.py)
    parser = build_parser()
    args = parser.parse_args(argv)
    func = getattr(args, "func", None)
    if func is None:
        parser.print_help()
        return EXIT_USER_ERROR
    try:
        return int(func(args) or 0)
    except TorchcapError as exc:
        message = " ".join(str(exc).split())
        print(f"torchcap: error: {message}", file=sys.stderr)
        return EXIT_USER_ERROR
    except KeyboardInterrupt:
        print("torchcap: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
