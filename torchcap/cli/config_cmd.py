"""``torchcap config show``: print the effective configuration."""

from __future__ import annotations

import argparse
from typing import Any

import yaml

from torchcap.cli.options import add_config_options
from torchcap.config import load_config

__all__ = ["add_config_options", "add_config_parser"]


def add_config_parser(sub: Any) -> None:
    """Register ``config`` on the subcommand action ``sub``."""
    parser = sub.add_parser(
        "config",
        help="show the effective pipeline configuration",
        description="Print the configuration after --config and --set.",
    )
    parser.add_argument("action", choices=["show"], help="what to do")
    add_config_options(parser)
    parser.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    cfg = load_config(args.config, args.overrides)
    print(yaml.safe_dump(cfg.to_dict(), sort_keys=False), end="")
    return 0
