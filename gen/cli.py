"""``chebyshade`` command line (also ``python -m gen``).

Each subcommand lives in its own module of this package exposing ``add_parser(subparsers)``
(which registers the subcommand, named as the module, and its options) and
``run(args) -> int`` (the exit code).
Common options: ``--preset NAME`` or ``--config FILE.json``.
"""
from __future__ import annotations

import argparse
import importlib
import sys

__all__ = ["main", "add_config_args", "config_from_args", "SUBCOMMANDS"]

#: subcommand modules, in the order of ``chebyshade --help``
SUBCOMMANDS = ("verilog", "sim", "error", "sweep", "synth", "scene", "bench")


def add_config_args(p: argparse.ArgumentParser) -> None:
    g = p.add_mutually_exclusive_group()
    g.add_argument("--preset", default=None, help="preset configuration: paper or default "
                   "(default: default)")
    g.add_argument("--config", default=None, metavar="FILE.json",
                   help="configuration JSON (as written by the tools; see model.Config)")


def config_from_args(args):
    """The Config named by ``--preset``/``--config`` (default preset if neither)."""
    from model import Config, preset
    if getattr(args, "config", None):
        return Config.load(args.config)
    return preset(args.preset or "default")


def _modules() -> dict:
    mods = {}
    for name in SUBCOMMANDS:
        try:
            mods[name] = importlib.import_module(f"gen.{name}")
        except ModuleNotFoundError as e:
            if e.name != f"gen.{name}":
                raise
    return mods


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="chebyshade", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    mods = _modules()
    for mod in mods.values():
        mod.add_parser(sub)
    args = parser.parse_args(argv)
    if not getattr(args, "command", None):
        parser.print_help()
        return 2
    from model import ConfigError, InputError
    from model.sweep import SweepError
    try:
        return int(mods[args.command].run(args) or 0)
    except (ConfigError, InputError, SweepError, FileNotFoundError) as e:
        print(f"chebyshade {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
