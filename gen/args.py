"""Options shared by every subcommand: ``--preset NAME`` or ``--config FILE.json``."""
from __future__ import annotations

import argparse

from ..model import Config, preset

__all__ = ["add_config_args", "config_from_args"]


def add_config_args(p: argparse.ArgumentParser) -> None:
    g = p.add_mutually_exclusive_group()
    g.add_argument("--preset", default=None, help="preset configuration: paper or default "
                   "(default: default)")
    g.add_argument("--config", default=None, metavar="FILE.json",
                   help="configuration JSON (as written by the tools; see model.Config)")


def config_from_args(args):
    """The Config named by ``--preset``/``--config`` (default preset if neither)."""
    if getattr(args, "config", None):
        return Config.load(args.config)
    return preset(args.preset or "default")
