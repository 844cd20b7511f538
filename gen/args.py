"""Options and checks shared by every subcommand.

- ``--preset NAME`` or ``--config FILE.json``, then ``--set FIELD=VALUE`` overrides (:func:`add_config_args`,
  :func:`config_from_args`: a directory, an unreadable or non-UTF-8 file is a
  :class:`~chebyshade.model.ConfigError` naming the file);
- argparse types for counts and seeds (:func:`positive_int`, :func:`nonneg_int`,
  :func:`positive_float`): a bad value is a usage error (exit status 2) before any work;
- output paths checked before computing (:func:`check_output`): a file or directory that
  cannot be written is a :class:`UsageError` naming it, so no result is computed and lost;
- writers: :func:`write_json` (``-`` is standard output, and :func:`json_stdout` sends the
  command's other output to standard error then; a file is written atomically) and
  :func:`write_text_atomic` (a temporary name in the same directory, then ``os.replace``).
"""
from __future__ import annotations

import argparse
import contextlib
import functools
import json
import os
import sys
import tempfile
from pathlib import Path

from ..model import Config, ConfigError, preset
from ..model.config import PRESETS
from ..model.bounds import vacuous_message

__all__ = ["add_config_args", "config_from_args", "UsageError", "positive_int", "nonneg_int",
           "positive_float", "check_output", "check_outputs", "write_json", "write_text_atomic",
           "replace_files",
           "json_stdout", "STDOUT"]

#: the output path that means standard output (``--json -``)
STDOUT = "-"


class UsageError(ValueError):
    """A bad command-line value found before computing (exit status 2); the message names
    the option and the path or value."""


def add_config_args(p: argparse.ArgumentParser, overrides: bool = True) -> None:
    """``--preset`` / ``--config`` and (``overrides``) ``--set FIELD=VALUE``, repeatable,
    applied on top of either (``chebyshade sweep`` has its own ``--set`` grid)."""
    g = p.add_mutually_exclusive_group()
    g.add_argument("--preset", default=None, help="preset configuration: "
                   f"{', '.join(PRESETS)} (default: default)")
    g.add_argument("--config", default=None, metavar="FILE.json",
                   help="configuration JSON (as written by the tools; see model.Config)")
    if overrides:
        p.add_argument("--set", dest="overrides", action="append", default=[],
                       metavar="FIELD=VALUE", help="override one configuration field of the "
                       "preset or file, e.g. --set row_units=31 (repeatable)")


def _override(item: str) -> tuple:
    """``(field, value)`` of one ``--set FIELD=VALUE`` (the value parsed by the field's type)."""
    import dataclasses
    if "=" not in item:
        raise UsageError(f"--set takes FIELD=VALUE, not {item!r}")
    field, text = (x.strip() for x in item.split("=", 1))
    kinds = {f.name: f.type for f in dataclasses.fields(Config)}
    if field not in kinds:
        raise UsageError(f"--set {field}: unknown configuration field; known: {sorted(kinds)}")
    kind = kinds[field] if isinstance(kinds[field], str) else kinds[field].__name__
    try:
        value = int(text) if kind == "int" else float(text) if kind == "float" else text
    except ValueError:
        raise UsageError(f"--set {field}: {text!r} is not {'an integer' if kind == 'int' else 'a number'}") from None
    return field, value


def config_from_args(args):
    """The Config named by ``--preset``/``--config`` (default preset if neither).  A config
    file that is missing, a directory, unreadable, not UTF-8 or not a valid configuration
    raises :class:`ConfigError` naming the file.  A configuration whose derived error bound
    is vacuous (:func:`model.bounds.vacuous_message`) is accepted with a one-line warning on
    standard error."""
    cfg = _load_config(args)
    items = getattr(args, "overrides", None) or ()
    if items:
        kw = dict(_override(item) for item in items)      # applied together (a later one wins)
        try:
            cfg = cfg.replace(**kw)
        except ConfigError as e:
            raise ConfigError(f"--set {' '.join(items)}: {e}") from None
    msg = vacuous_message(cfg)
    if msg:
        print(f"chebyshade: warning: {msg}", file=sys.stderr)
    return cfg


def _load_config(args):
    path = getattr(args, "config", None)
    if not path:
        return preset(args.preset or "default")
    if os.path.isdir(path):
        raise ConfigError(f"--config {path}: is a directory, not a configuration JSON file")
    try:
        data = Path(path).read_bytes()
    except OSError as e:
        raise ConfigError(f"--config {path}: cannot be read ({e.strerror or e})") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ConfigError(f"--config {path}: not UTF-8 text (byte 0x{data[e.start]:02x} at "
                          f"offset {e.start}); a configuration is JSON") from None
    try:
        return Config.from_json(text)
    except ConfigError as e:
        raise ConfigError(f"--config {path}: {e}") from None


def _int_type(lo: int, what: str):
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{what}, not {text!r}") from None
        if v < lo:
            raise argparse.ArgumentTypeError(f"{what}, not {v}")
        return v
    parse.__name__ = what                     # argparse names the type in its messages
    return parse


#: argparse type: an integer >= 1 (counts of triangles, workers, threads)
positive_int = _int_type(1, "must be a positive integer")
#: argparse type: an integer >= 0 (seeds, optional counts where 0 means none)
nonneg_int = _int_type(0, "must be a non-negative integer")


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0 (timeouts, frequencies)."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a positive number, not {text!r}") from None
    if not (v > 0 and v != float("inf")):
        raise argparse.ArgumentTypeError(f"must be a positive number, not {text!r}")
    return v


def _nearest_existing(p: Path) -> Path:
    p = p.absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def check_output(path, option: str, kind: str = "file", stdout_ok: bool = False) -> None:
    """Raise :class:`UsageError` unless ``path`` can be written as a ``kind`` (``file`` or
    ``dir``): an existing target must have that kind and be writable; a missing one must
    lie under a writable directory (missing parents are created later, when writing).
    ``-`` is accepted only when ``stdout_ok``.  Nothing is created.  ``None`` is accepted
    (the option was not given)."""
    if path is None:
        return
    s = str(path)
    if s == STDOUT:
        if stdout_ok:
            return
        raise UsageError(f"{option}: '-' (standard output) is not supported for this output")
    if not s:
        raise UsageError(f"{option}: empty path")
    p = Path(s)
    if p.exists():
        if kind == "file" and p.is_dir():
            raise UsageError(f"{option} {s}: is a directory, not a file")
        if kind == "dir" and not p.is_dir():
            raise UsageError(f"{option} {s}: exists and is not a directory")
        if not os.access(p, os.W_OK | (os.X_OK if kind == "dir" else 0)):
            raise UsageError(f"{option} {s}: not writable")
        return
    anc = _nearest_existing(p.parent if kind == "file" else p)
    if not anc.is_dir():
        raise UsageError(f"{option} {s}: cannot be created: {anc} is not a directory")
    if not os.access(anc, os.W_OK | os.X_OK):
        raise UsageError(f"{option} {s}: cannot be created: directory {anc} is not writable")


def check_outputs(args, files=(), dirs=(), stdout=("json",)) -> None:
    """:func:`check_output` for the attributes ``files`` (files) and ``dirs``
    (directories) of ``args`` that are present and set, the ones in ``stdout`` accepting
    ``-``.  Option names in messages are ``--name`` (``-o/--out`` for ``out``)."""
    for names, kind in ((files, "file"), (dirs, "dir")):
        for a in names:
            v = getattr(args, a, None)
            opt = "-o/--out" if a == "out" else "--" + a.replace("_", "-")
            check_output(v, opt, kind, stdout_ok=a in stdout)


#: the real standard output while a :func:`json_stdout` command runs
_JSON_STDOUT: list = []


def json_stdout(run):
    """Decorator of a command's ``run(args)``: with ``--json -`` standard output carries the
    JSON alone (:func:`write_json`), and everything else the command prints goes to
    standard error."""
    @functools.wraps(run)
    def wrapper(args):
        if getattr(args, "json", None) != STDOUT:
            return run(args)
        _JSON_STDOUT.append(sys.stdout)
        try:
            with contextlib.redirect_stdout(sys.stderr):
                return run(args)
        finally:
            _JSON_STDOUT.pop()
    return wrapper


def write_text_atomic(path, text: str) -> None:
    """Write ``text`` to ``path`` (parents created) through a temporary file in the same
    directory and ``os.replace``: a failure leaves the old file, never a partial one."""
    replace_files({path: text})


def replace_files(texts: dict) -> None:
    """Write several files as one step: every text to a temporary name in its directory,
    then each renamed over its target (``os.replace``), so that a failure while writing
    (a full disk, an exception) leaves the previous set of files, not a new file beside old
    ones.  ``texts``: path -> text."""
    tmps = []
    try:
        for path, text in texts.items():
            p = Path(path)
            p.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=p.parent, prefix=f".{p.name}.", suffix=".tmp")
            tmps.append((tmp, p))
            with os.fdopen(fd, "w", encoding="utf-8") as f:
                f.write(text)
        for tmp, p in tmps:
            os.replace(tmp, p)
    except BaseException:
        for tmp, _ in tmps:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
        raise


def write_json(obj, path, indent=2, **kw) -> str:
    """Write ``obj`` as JSON to ``path``: ``-`` is standard output, anything else a file
    written atomically.  Returns the line to report (``wrote PATH``; ``""`` for ``-``)."""
    text = json.dumps(obj, indent=indent, **kw) + "\n"
    if str(path) == STDOUT:
        out = _JSON_STDOUT[-1] if _JSON_STDOUT else sys.stdout
        out.write(text)
        out.flush()
        return ""
    write_text_atomic(path, text)
    return f"wrote {path}"
