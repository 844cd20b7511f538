"""``chebyshade`` command line (also ``python -m chebyshade``).

Each subcommand lives in its own module of this package exposing ``add_parser(subparsers)``
(which registers the subcommand, named as the module, and its options) and
``run(args) -> int`` (the exit code); :data:`COMMANDS` is the one dispatch table.
Common options (:mod:`.args`): ``--preset NAME`` or ``--config FILE.json``.

Exit status: 0 success; 1 a check failed (a simulation mismatch, a failed tool); 2 bad
input (usage, configuration, mesh, an output path that cannot be written: reported before
any computation, one line naming the option, field or file); 130 interrupted (Ctrl-C; a
sweep keeps every finished result in its cache).
"""
from __future__ import annotations

import argparse
import sys

from ..model import ConfigError, InputError
from ..model.sweep import SweepError
from . import error, scene, sim, sweep, synth, verilog
from .args import UsageError, add_config_args, config_from_args

__all__ = ["main", "add_config_args", "config_from_args", "COMMANDS"]

#: subcommand name -> module (``add_parser``, ``run``), in the order of ``chebyshade --help``
COMMANDS = {"verilog": verilog, "sim": sim, "error": error, "sweep": sweep, "synth": synth,
            "scene": scene}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="chebyshade", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for mod in COMMANDS.values():
        mod.add_parser(sub)
    args = parser.parse_args(argv)
    if not getattr(args, "command", None):
        parser.print_help()
        return 2
    try:
        return int(COMMANDS[args.command].run(args) or 0)
    except (ConfigError, InputError, SweepError, UsageError, OSError) as e:
        print(f"chebyshade {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as e:             # Ctrl-C: one line, the shell's 128 + SIGINT
        msg = str(e) or "interrupted"
        print(f"chebyshade {args.command}: {msg}", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
