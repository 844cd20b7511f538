"""Design-space sweeps: error and cost of many configurations, cached, in parallel.

A *grid* maps configuration fields to lists of values; :func:`expand` makes every valid
combination on top of a base configuration (fields that do not apply to the lerp baseline
are collapsed, duplicates dropped, invalid combinations skipped with their reason).
:func:`evaluate` measures one configuration (the DESIGN §8 metrics on the same seeded
triangles and extremes, the derived bound, multipliers of the row unit and the processor)
and returns one flat row; :func:`run` evaluates a list of configurations with a cache
directory (one JSON file per configuration and measurement setting, so an interrupted or
extended sweep resumes), over local processes or a Dask cluster.  Cache files are written
atomically and hold their key and a checksum of their row; a file that fails either check
is reported by name and recomputed; the key includes a hash of this package's sources
(:func:`model_source_hash`), so a model change recomputes.  Ctrl-C cancels the queued jobs,
stops the running ones and raises :class:`SweepInterrupted` (``chebyshade`` exits 130);
finished results stay cached.  Synthesis is a second,
optional phase: :func:`select_for_synth` picks the rows worth synthesising (by default the
cheapest of each form at each accuracy target) and :func:`run_synth` adds the ECP5 area and
Fmax of their row units (cached the same way; a synthesis takes minutes, an error
evaluation a fraction of a second).
"""
from __future__ import annotations

import concurrent.futures as cf
import contextlib
import dataclasses
import functools
import hashlib
import itertools
import json
import os
import signal
import sys
import tempfile
import time
from pathlib import Path

from .config import Config, ConfigError

__all__ = ["DEFAULT_GRID", "BASELINE_GRID", "TARGETS", "SYNTH_SELECT",
           "SYNTH_COLUMNS", "DEFAULT_RULE", "expand", "evaluate", "run", "row_unit",
           "choose_default", "scopes", "knob_effects", "synth_columns", "select_for_synth",
           "run_synth", "row_columns", "row_group", "pareto", "cheapest", "SweepError",
           "CACHE_VERSION", "SweepInterrupted", "model_source_hash"]

CACHE_VERSION = 5

#: The default design space: widths x forms x variables x degrees (432 points), with
#: C = F + COEF_MARGIN and 3 guard bits (fixed here, not taken from the base preset, so that
#: the table it produces does not move with the preset; C and G are swept at 16 bits by the
#: default-preset sweep of the README) ...
DEFAULT_GRID = {
    "normal_frac": [10, 12, 14, 16, 18, 20, 22, 24],
    "form": ["paper", "orthogonal", "recurrence"],
    "var": ["c", "s"],
    "deg_cos": [2, 3, 4],
    "deg_recip": [2, 3, 4],
    "guard": [3],
}
#: ... and the lerp-and-normalise baseline at the same widths (72 points).
BASELINE_GRID = {
    "arch": ["lerp"],
    "normal_frac": [10, 12, 14, 16, 18, 20, 22, 24],
    "deg_rsqrt": [1, 2, 3],
    "newton": [0, 1, 2],
    "guard": [3],
}
#: The shading options on top of a base preset (12 points): ``chebyshade sweep --preset
#: default --no-baseline --set shade_frac=0,-1,12 --set shade_products=point,triangle
#: --set spec_table=0,12`` runs the same grid from the command line.
SHADING_GRID = {
    "shade_frac": [0, -1, 12],
    "shade_products": ["point", "triangle"],
    "spec_table": [0, 12],
}
#: coef_frac follows normal_frac unless the grid sets it: C = F + COEF_MARGIN
COEF_MARGIN = 4
_LERP_IRRELEVANT = ("form", "var", "deg_cos", "deg_recip", "deg_dich", "fit")
_CHEB_IRRELEVANT = ("deg_rsqrt", "newton")


class SweepError(ValueError):
    """An invalid grid; the message names the field or value."""


def _canonical(cfg: Config, base: Config) -> Config:
    """Collapse knobs that do not apply to the architecture to the base's values."""
    if cfg.arch == "lerp":
        kw = {k: getattr(Config(), k) for k in _LERP_IRRELEVANT}
        kw["fit"] = "minimax"
    else:
        kw = {k: getattr(base, k) for k in _CHEB_IRRELEVANT}
    return dataclasses.replace(cfg, **kw)


def expand(grids, base: Config) -> tuple:
    """All valid configurations of one or more grids on top of ``base``.

    Returns ``(configs, skipped)``; ``skipped`` lists ``(knobs, reason)`` of invalid
    combinations.  Raises :class:`SweepError` for unknown fields or an empty result."""
    if isinstance(grids, dict):
        grids = [grids]
    fields = {f.name for f in dataclasses.fields(Config)}
    seen, out, skipped = set(), [], []
    for grid in grids:
        for k, vals in grid.items():
            if k not in fields:
                raise SweepError(f"unknown configuration field {k!r} in the grid; known: "
                                 f"{sorted(fields - {'name'})}")
            if not isinstance(vals, (list, tuple)) or not vals:
                raise SweepError(f"grid field {k!r} needs a non-empty list of values, not {vals!r}")
        keys = list(grid)
        for combo in itertools.product(*(grid[k] for k in keys)):
            kw = dict(zip(keys, combo))
            if "normal_frac" in kw and "coef_frac" not in kw:
                kw["coef_frac"] = kw["normal_frac"] + COEF_MARGIN
            kw.setdefault("name", "sweep")
            if "fit" not in kw and kw.get("arch", base.arch) == "cheb" and base.fit == "printed" \
                    and any(kw.get(k, getattr(base, k)) != getattr(base, k)
                            for k in ("w", "var", "deg_cos", "deg_recip", "theta_max_deg")):
                kw["fit"] = "minimax"
            try:
                cfg = _canonical(dataclasses.replace(base, **kw), base)
            except ConfigError as e:
                skipped.append((kw, str(e)))
                continue
            key = cfg.to_json(sort_keys=True)
            if key not in seen:
                seen.add(key)
                out.append(cfg)
    if not out:
        reason = skipped[0][1] if skipped else "the grid is empty"
        raise SweepError(f"no valid configuration in the grid ({len(skipped)} skipped; first: {reason})")
    return out, skipped


@functools.lru_cache(maxsize=None)
def model_source_hash() -> str:
    """SHA-256 (16 hex digits) of the ``chebyshade.model`` package's sources (every ``*.py``
    beside this file, by name and content): part of every cache key, so that a change of
    the model recomputes instead of reusing stale rows."""
    return sources_hash(Path(__file__).resolve().parent)


def sources_hash(directory) -> str:
    """SHA-256 (16 hex digits) of the ``*.py`` files of ``directory`` (names and contents,
    in name order)."""
    h = hashlib.sha256()
    for p in sorted(Path(directory).glob("*.py")):
        h.update(p.name.encode() + b"\0" + p.read_bytes() + b"\0")
    return h.hexdigest()[:16]


def _cache_key(payload: dict) -> str:
    """The cache file stem of a job: a hash of ``payload`` (the configuration and the
    measurement or synthesis settings), :data:`CACHE_VERSION` and :func:`model_source_hash`."""
    blob = json.dumps(dict(payload, v=CACHE_VERSION, src=model_source_hash()), sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:20]


def _row_digest(row: dict) -> str:
    return hashlib.sha256(json.dumps(row, sort_keys=True).encode()).hexdigest()


def _read_cached(f: Path):
    """``(row, None)`` for a valid cache file ``f``; ``(None, None)`` when it is absent;
    ``(None, reason)`` when it is unreadable, truncated, empty, foreign (another key or
    format) or edited by hand (its checksum does not match its row)."""
    try:
        text = f.read_text(encoding="utf-8")
    except FileNotFoundError:
        return None, None
    except (OSError, UnicodeDecodeError) as e:
        return None, f"unreadable ({type(e).__name__}: {e})"
    if not text.strip():
        return None, "empty"
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as e:
        return None, f"not valid JSON (truncated?): {e}"
    if not isinstance(doc, dict) or not {"key", "sha256", "row"} <= set(doc):
        return None, "not a chebyshade cache entry (no key, sha256 and row)"
    if doc["key"] != f.stem:
        return None, f"foreign: it holds key {str(doc['key'])[:24]!r}, not {f.stem!r}"
    if not isinstance(doc["row"], dict) or _row_digest(doc["row"]) != doc["sha256"]:
        return None, "its checksum does not match its row (edited or corrupted)"
    return doc["row"], None


def _write_cached(f: Path, row: dict) -> None:
    """Store ``row`` in ``f`` atomically (a temporary file in the same directory, then
    ``os.replace``): a reader sees the old file, the new one or none, never half of one."""
    doc = {"key": f.stem, "sha256": _row_digest(row), "row": row}
    fd, tmp = tempfile.mkstemp(dir=f.parent, prefix=f".{f.stem}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            json.dump(doc, fh)
        os.replace(tmp, f)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


class SweepInterrupted(KeyboardInterrupt):
    """Ctrl-C (SIGINT) during :func:`run` or :func:`run_synth`: the queued jobs were
    cancelled and the running ones stopped; every finished result is in the cache.  The
    message says how many."""


def _quiet_sigint():
    """Worker-process initializer: Ctrl-C is the parent's to handle (it cancels the queue
    and stops the workers).  Each worker leads its own process group, so that stopping it
    also stops the tools its job started (yosys, nextpnr), and the terminal's SIGINT reaches
    only the parent; a no-op SIGINT handler (not SIG_IGN, which tools would inherit) covers
    a platform without process groups."""
    signal.signal(signal.SIGINT, lambda *_: None)
    with contextlib.suppress(AttributeError, OSError):
        os.setpgid(0, 0)


def _signal_worker(p, sig) -> None:
    with contextlib.suppress(Exception):
        try:
            os.killpg(p.pid, sig)                 # the worker and the tools it started
        except (AttributeError, OSError):
            os.kill(p.pid, sig)


def _stop_workers(ex) -> None:
    """Cancel the queued jobs of a ``ProcessPoolExecutor`` and stop its processes (SIGTERM
    to each worker's process group, SIGKILL after 1 s)."""
    procs = list((getattr(ex, "_processes", None) or {}).values())
    ex.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        _signal_worker(p, signal.SIGTERM)
    deadline = time.monotonic() + 1.0
    for p in procs:
        with contextlib.suppress(Exception):
            p.join(max(0.0, deadline - time.monotonic()))
            if p.is_alive():
                _signal_worker(p, signal.SIGKILL)


def evaluate(cfg: Config, n_triangles: int = 300, seed: int = 1) -> dict:
    """One flat row: every knob, every error metric, the bound and the multiplier cost
    (synthesis columns are added by :func:`run_synth`)."""
    from .cost import cost_summary
    from .errors import measure
    t0 = time.perf_counter()
    r = measure(cfg, n_triangles=n_triangles, seed=seed)
    unit = row_unit(cfg)
    cu = cost_summary(cfg, unit)
    cp = cost_summary(cfg, "processor")
    row = {f"cfg_{k}": v for k, v in cfg.to_dict().items()}
    row.update({
        "max_angle_deg": r["normals"]["max_angle_deg"], "rms_angle_deg": r["normals"]["rms_angle_deg"],
        "max_len_err": r["normals"]["max_len_err"], "max_ulp": r["normals"]["max_ulp"],
        "diffuse_max_lsb": r["diffuse"]["max_lsb"], "specular_max_lsb": r["specular"]["max_lsb"],
        "own_max_angle_deg": r["own"]["normals"]["max_angle_deg"],
        "own_max_len_err": r["own"]["normals"]["max_len_err"],
        "own_diffuse_max_lsb": r["own"]["diffuse"]["max_lsb"],
        "own_specular_max_lsb": r["own"]["specular"]["max_lsb"],
        "bound_max_angle_deg": r["bound"]["normals"]["max_angle_deg"],
        "unit": unit, "unit_multipliers": cu["multipliers"], "unit_mult_bits": cu["mult_bits"],
        "unit_mult18_estimate": cu["mult18_estimate"], "unit_max_width": cu["max_width"],
        "proc_multipliers": cp["multipliers"], "proc_mult_bits": cp["mult_bits"],
        "proc_mult18_estimate": cp["mult18_estimate"],
        "unit_normals_per_cycle": cfg.w,
        "triangles": r["triangles"], "seed": seed,
    })
    from .cost import shade_cost                  # one shade unit and its table (ROM)
    sc = shade_cost(cfg)
    row.update({"shade_multipliers": sc["multipliers"], "shade_mult18_estimate": sc["mult18_estimate"],
                "shade_mult_bits": sc["mult_bits"], "shade_table_bits": sc["table_bits"],
                "shade_table_ebr": sc["table_ebr"], "proc_table_bits": sc["processor_table_bits"]})
    for func, p in r["poly"].items():
        row[f"poly_{func}_max_rel_err"] = p["max_rel_err"]
    row["eval_seconds"] = time.perf_counter() - t0
    return row


def _eval_job(args):
    cfg_dict, n, seed = args
    return evaluate(Config.from_dict(cfg_dict), n, seed)


def _map_cached(fn, jobs, files, workers=None, scheduler=None, progress=True, what="",
                log=None) -> list:
    """``[fn(j) for j in jobs]``, each result cached as JSON in ``files[k]`` (a valid file is
    read instead of calling ``fn``), over local processes or a Dask scheduler, with a
    progress bar on stderr (one line per 10 % when stderr is not a terminal).  Results are
    dicts with ``cached`` set to whether they came from the cache.

    A cache file holds ``{"key", "sha256", "row"}`` and is written atomically; one that is
    truncated, empty, foreign or edited (:func:`_read_cached`) is reported by name through
    ``log`` (default: a line on stderr) and recomputed.  Ctrl-C cancels the queued jobs,
    stops the running ones (local worker processes are terminated; Dask futures are
    cancelled) and raises :class:`SweepInterrupted`; results that finished are cached."""
    log = log or (lambda s: print(s, file=sys.stderr, flush=True))
    out = [None] * len(jobs)
    todo = []
    for k, f in enumerate(files):
        row, why = _read_cached(f)
        if row is not None:
            out[k] = dict(row, cached=True)
        else:
            if why:
                log(f"sweep cache: {f}: {why}; recomputing it")
            todo.append(k)
    total = len(jobs)
    done, t0 = total - len(todo), time.perf_counter()
    tty = sys.stderr.isatty()
    last = [-1]

    def report():
        if not progress:
            return
        if not tty:                                  # a log: one line per 10 %
            step = int(10 * done / max(total, 1))
            if step == last[0]:
                return
            last[0] = step
        el = time.perf_counter() - t0
        new = done - (total - len(todo))
        eta = (el / new * (total - done)) if new else 0
        bar = "#" * int(30 * done / max(total, 1))
        print(f"{chr(13) if tty else ''}{what}[{bar:30s}] {done}/{total} ({total - len(todo)} cached) "
              f"{el:5.0f}s elapsed, eta {eta:4.0f}s", end="" if tty else "\n",
              file=sys.stderr, flush=True)

    def store(k, row):
        nonlocal done
        _write_cached(files[k], row)
        out[k] = dict(row, cached=False)
        done += 1
        report()

    report()
    nproc = workers or os.cpu_count() or 1
    try:
        if todo and scheduler:
            from dask.distributed import Client, as_completed
            with Client(scheduler) as client:
                futs = {client.submit(fn, jobs[k], pure=False): k for k in todo}
                try:
                    for fut in as_completed(futs):
                        store(futs[fut], fut.result())
                except KeyboardInterrupt:
                    client.cancel(list(futs), force=True)
                    raise
        elif todo and nproc > 1 and len(todo) > 1:
            ex = cf.ProcessPoolExecutor(max_workers=min(nproc, len(todo)),
                                        initializer=_quiet_sigint)
            try:
                futs = {ex.submit(fn, jobs[k]): k for k in todo}
                for fut in cf.as_completed(futs):
                    store(futs[fut], fut.result())
            except BaseException:
                _stop_workers(ex)
                raise
            ex.shutdown()
        else:
            for k in todo:
                store(k, fn(jobs[k]))
    except KeyboardInterrupt:
        if progress and tty:
            print(file=sys.stderr)
        where = files[0].parent if files else "the cache"
        raise SweepInterrupted(
            f"interrupted: {done} of {total} {what.strip() or 'evaluation'} results are cached "
            f"in {where} (a re-run resumes from them); {total - done} cancelled") from None
    if progress and tty:
        print(file=sys.stderr)
    return out


def run(configs, cache_dir, n_triangles: int = 300, seed: int = 1,
        workers: int | None = None, scheduler: str | None = None, progress=True) -> list:
    """Evaluate ``configs`` (cached in ``cache_dir``); rows in the order of ``configs``.

    ``workers``: local processes (default: all cores); ``scheduler``: a Dask distributed
    scheduler address (``tcp://host:port``) to run on instead."""
    cache = Path(cache_dir)
    cache.mkdir(parents=True, exist_ok=True)
    jobs = [(cfg.to_dict(), n_triangles, seed) for cfg in configs]
    files = [cache / f"{_cache_key({'cfg': j[0], 'n': n_triangles, 'seed': seed})}.json" for j in jobs]
    return _map_cached(_eval_job, jobs, files, workers, scheduler, progress)


# ---------------------------------------------------------------------------------------
# synthesis of selected configurations

#: accuracy targets of the summaries: (max normal angle in degrees, max diffuse LSB)
TARGETS = ((0.2, 2.0), (0.05, 1.0), (0.01, 1.0))
SYNTH_SELECT = ("targets", "pareto", "all")
#: the columns :func:`synth_columns` writes (empty in rows that were not synthesised)
#: (``synth_lut4``: LUT4 equivalents, a carry cell two; ``synth_dsp``: the target's 18x18
#: DSP units; ``synth_target`` / ``synth_device``: where it was synthesised and placed)
SYNTH_COLUMNS = ("synth_unit", "synth_target", "synth_device", "synth_pipeline", "synth_latency",
                 "synth_lut4", "synth_dsp", "synth_ff", "synth_ebr", "synth_fmax_mhz",
                 "synth_fmax_note", "synth_normals_per_second", "synth_fmax_units_mhz",
                 "synth_slowest_unit", "synth_seconds")
#: how the ``default`` preset is chosen (DESIGN section 5: "the best configuration the
#: sweeps find for 16-bit normals"): the cheapest (processor multiplier area) configuration
#: at ``w``, ``theta_max_deg`` and ``normal_frac`` meeting every bound on its equal-angle
#: errors.  The specular bound is the project's own (``chebyshade scene`` sizes processors to
#: it as well); :func:`choose_default` also reports the winner of angle and diffuse alone.
DEFAULT_RULE = {"w": 9, "theta_max_deg": 90.0, "normal_frac": 16, "max_angle_deg": 0.05,
                "diffuse_max_lsb": 1.0, "specular_max_lsb": 2.0}


def row_unit(cfg: Config) -> str:
    """The 9-point row unit synthesised for ``cfg``: the basic block, or the baseline's
    lerp-and-normalise row."""
    return "lerp_row" if cfg.arch == "lerp" else "basic_block"


def synth_columns(cfg: Config, synth, sub_units: dict, pipeline: int = 3, dsp_fit: bool = False,
                  unit_fmax: bool = True, build_dir="build", timeout: float = 3600) -> dict:
    """Synthesis columns of one sweep row: the row unit of ``cfg`` at ``pipeline`` (which
    changes no arithmetic, only registers), synthesised by ``synth`` (the caller's synthesis
    function with the signature of :func:`chebyshade.gen.synth.synth_block`, its target and
    device already bound, e.g. with :func:`functools.partial`: the model does not import the
    generator).  ``sub_units``, the caller's too: row unit -> the blocks that hold every
    multiplier of it (the block descriptors' ``SUB_UNITS``, e.g.
    :func:`chebyshade.gen.synth.sub_units`).

    ``synth_fmax_mhz``: the placed row unit's Fmax (``None`` if it cannot be placed);
    ``synth_fmax_units_mhz`` (when ``unit_fmax`` and the row unit has no Fmax): the lowest Fmax
    of its sub-units each placed alone (``sub_units``), an *upper bound* on the row unit's
    (at ``pipeline`` >= 3 every multiplier is registered, so every timing path lies within one
    sub-unit, but the sub-unit alone is placed without the whole block's congestion);
    ``synth_normals_per_second``: ``w`` normals per clock at ``synth_fmax_mhz``."""
    t0 = time.perf_counter()
    c = cfg.replace(pipeline=pipeline)
    unit = row_unit(c)
    s = synth(c, unit, build_dir=build_dir, dsp_fit=dsp_fit, synth_timeout=timeout,
                    pnr_timeout=timeout)
    area = s.get("area", {})
    row = dict.fromkeys(SYNTH_COLUMNS)
    row.update({"synth_unit": unit, "synth_target": s.get("target"), "synth_device": s.get("device"),
                "synth_pipeline": pipeline, "synth_latency": s.get("latency"),
                "synth_lut4": area.get("lut4_equiv"), "synth_dsp": area.get("dsp"),
                "synth_ff": area.get("ff"), "synth_ebr": area.get("ebr"), "synth_fmax_mhz": s.get("fmax_mhz"),
                "synth_fmax_note": s.get("fmax_unavailable") or s.get("error") or s.get("fmax_variant"),
                "synth_normals_per_second": s["fmax_mhz"] * 1e6 * cfg.w if s.get("fmax_mhz") else None})
    if unit_fmax and "area" in s and not s.get("fmax_mhz"):
        subs = {}
        for b in sub_units[unit]:
            r = synth(c, b, build_dir=build_dir, synth_timeout=timeout, pnr_timeout=timeout)
            if r.get("fmax_mhz"):
                subs[b] = r["fmax_mhz"]
        if len(subs) == len(sub_units[unit]):
            slow = min(subs, key=subs.get)
            row.update(synth_fmax_units_mhz=subs[slow], synth_slowest_unit=slow)
    row["synth_seconds"] = round(time.perf_counter() - t0, 1)
    return row


def _synth_job(args):
    cfg_dict, kw = args
    return synth_columns(Config.from_dict(cfg_dict), **kw)


def scopes(rows) -> dict:
    """Rows by ``(w, theta_max_deg)``: accuracy targets and Pareto fronts are only compared
    within one scope (a narrower cone or a shorter row is a different job, not a cheaper
    answer to the same one)."""
    out = {}
    for r in rows:
        out.setdefault((r["cfg_w"], r["cfg_theta_max_deg"]), []).append(r)
    return dict(sorted(out.items()))


def knob_effects(rows, metrics=("own_max_angle_deg", "own_diffuse_max_lsb", "proc_mult_bits")) -> list:
    """What each swept knob does, other knobs held equal: for every ``cfg_*`` field with
    several values among ``rows`` and every value ``v`` but the first (sorted), the rows that
    differ from a row with the first value in that field only are paired, and the median,
    min and max of each metric's ratio (``v`` over first) are reported.  Errors are the
    ``own_*`` ones (against each architecture's own exact maths, which for the Chebyshev
    forms is the equal-angle reference).  Knobs that the grid ties to this one (one value of
    theirs per value of it, like ``coef_frac`` following ``normal_frac``) move with it
    (``tied``).  JSON-able list of ``{"knob", "tied", "value", "reference", "pairs",
    "<metric>": {"median", "min", "max"}}``."""
    import statistics
    knobs = sorted({k for r in rows for k in r if k.startswith("cfg_") and k not in
                    ("cfg_name", "cfg_arch")}, key=lambda k: (k != "cfg_normal_frac", k))
    out, seen = [], set()
    for k in knobs:
        vals = sorted({r.get(k) for r in rows}, key=lambda v: (str(type(v)), v))
        if len(vals) < 2:
            continue
        # knobs the grid ties to this one (e.g. coef_frac = normal_frac + 4) move with it
        tied = [c for c in knobs if c != k and len({r.get(c) for r in rows}) > 1 and
                len({(r.get(k), r.get(c)) for r in rows}) == len(vals)]
        if seen & set(tied):
            continue                                   # reported with the knob it follows
        seen.add(k)
        held = [c for c in knobs if c != k and c not in tied]
        ref = {}
        for r in rows:
            if r.get(k) == vals[0]:
                ref[tuple((c, r.get(c)) for c in held)] = r
        for v in vals[1:]:
            ratios = {m: [] for m in metrics}
            for r in rows:
                if r.get(k) != v:
                    continue
                b = ref.get(tuple((c, r.get(c)) for c in held))
                if b is None:
                    continue
                for m in metrics:
                    if b[m] and r[m] is not None:
                        ratios[m].append(r[m] / b[m])
            n = len(ratios[metrics[0]])
            if n:
                out.append({"knob": k[4:], "tied": [c[4:] for c in tied], "value": v,
                            "reference": vals[0], "pairs": n, **{
                    m: {"median": statistics.median(x), "min": min(x), "max": max(x)}
                    for m, x in ratios.items() if x}})
    return out


def select_for_synth(rows, mode: str = "targets") -> list:
    """Indices of the rows worth synthesising: ``targets`` -- for each accuracy target of
    :data:`TARGETS`, the cheapest row of each form and of the baseline (judged on equal-angle
    error, and the baseline also on its own arithmetic), within each :func:`scopes` part,
    and the rows of :func:`choose_default`; ``pareto`` -- those and every row on a Pareto
    front (:func:`pareto`; the baseline's on its own arithmetic error); ``all`` -- every
    row."""
    if mode not in SYNTH_SELECT:
        raise SweepError(f"synth selection {mode!r}: choose one of {list(SYNTH_SELECT)}")
    if mode == "all":
        return list(range(len(rows)))
    ids = {id(r): k for k, r in enumerate(rows)}
    chosen = []
    for part in scopes(rows).values():
        for ang, lsb in TARGETS:
            chosen += cheapest(part, ang, lsb).values()
            chosen += cheapest([r for r in part if r["cfg_arch"] == "lerp"], ang, lsb,
                               err_prefix="own_").values()
        if mode == "pareto":
            for front in pareto([r for r in part if r["cfg_arch"] != "lerp"]).values():
                chosen += front
            for front in pareto([r for r in part if r["cfg_arch"] == "lerp"],
                                err="own_max_angle_deg").values():
                chosen += front
    dc = choose_default(rows)
    chosen += [r for r in (dc["chosen"], dc["without_specular"]) if r is not None]
    return sorted({ids[id(r)] for r in chosen})


def run_synth(rows, configs, indices, cache_dir, synth, sub_units: dict, pipeline: int = 3,
              dsp_fit: bool = False, unit_fmax: bool = True, build_dir="build", timeout: float = 3600,
              workers: int | None = None, scheduler: str | None = None, progress=True,
              source: str = "") -> list:
    """Add synthesis columns (:func:`synth_columns`) to ``rows[k]`` for ``k`` in ``indices``
    (``rows[k]`` measured ``configs[k]``) with the synthesis function ``synth`` and the row
    units' ``sub_units`` (see :func:`synth_columns`; ``synth`` module-level, so that it
    pickles for worker processes), cached in
    ``cache_dir`` per configuration and synthesis setting; returns ``rows``.  Rows not synthesised get empty synthesis columns.
    ``source``: a hash of the sources the netlist depends on beyond the model (the RTL and
    the generator, e.g. ``gen.verilog.source_hash()``), part of the cache key."""
    cache = Path(cache_dir)
    cache.mkdir(parents=True, exist_ok=True)
    kw = {"synth": synth, "sub_units": {u: list(b) for u, b in sorted(sub_units.items())},
          "pipeline": pipeline, "dsp_fit": dsp_fit, "unit_fmax": unit_fmax,
          "build_dir": str(Path(build_dir).resolve()), "timeout": timeout}
    jobs = [(configs[k].to_dict(), kw) for k in indices]
    key = {k: v for k, v in kw.items() if k not in ("synth", "build_dir", "timeout")}
    if source:
        key["source"] = source
    files = [cache / f"synth-{_cache_key({'cfg': configs[k].replace(name='sweep').to_dict(), **key})}.json"
             for k in indices]
    res = _map_cached(_synth_job, jobs, files, workers, scheduler, progress, what="synth ")
    for r in rows:
        for c in SYNTH_COLUMNS:
            r.setdefault(c, None)
    for k, sr in zip(indices, res):
        cached = sr.pop("cached")
        rows[k].update(sr, synth_cached=cached)
    return rows


def row_bounded(row) -> bool:
    """True for a row whose derived bound is not vacuous (``bound_max_angle_deg`` finite and
    below ``model.bounds.VACUOUS_DEG`` = 90 deg): only such rows can count as meeting a
    target (measured *and* bounded); a row without the column is not bounded."""
    from .bounds import VACUOUS_DEG
    try:
        return float(row.get("bound_max_angle_deg")) < VACUOUS_DEG      # NaN: False
    except (TypeError, ValueError):
        return False


def choose_default(rows, rule=None) -> dict:
    """The rows the ``default`` preset is chosen by: ``{"rule", "chosen", "without_specular"}``
    (``chosen``: the cheapest row meeting every bound of ``rule`` (default
    :data:`DEFAULT_RULE`); ``without_specular``: the cheapest ignoring the specular bound;
    either ``None`` when no row qualifies, e.g. no row has the rule's width).  Rows with a
    vacuous bound never qualify (:func:`row_bounded`)."""
    rule = dict(DEFAULT_RULE if rule is None else rule)
    pool = [r for r in rows if r["cfg_arch"] == "cheb" and row_bounded(r) and
            all(r[f"cfg_{k}"] == rule[k] for k in ("w", "theta_max_deg", "normal_frac"))]

    def best(keys):
        ok = [r for r in pool if all(r[k] <= rule[k] for k in keys)]
        return min(ok, key=lambda r: (r["proc_mult_bits"], r["max_angle_deg"]), default=None)

    return {"rule": rule,
            "chosen": best(("max_angle_deg", "diffuse_max_lsb", "specular_max_lsb")),
            "without_specular": best(("max_angle_deg", "diffuse_max_lsb"))}


def row_columns(rows) -> list:
    """CSV columns: configuration knobs first, then metrics, in a stable order."""
    cols = []
    for r in rows:
        for k in r:
            if k not in cols:
                cols.append(k)
    knobs = [c for c in cols if c.startswith("cfg_")]
    return knobs + [c for c in cols if not c.startswith("cfg_")]


def row_group(row) -> str:
    """The group a row is compared within: its form, or ``baseline (lerp)``."""
    return "baseline (lerp)" if row["cfg_arch"] == "lerp" else row["cfg_form"]


def pareto(rows, err="max_angle_deg", cost="proc_mult_bits") -> dict:
    """Per form (and the baseline): the rows not dominated in (cost, error)."""
    out = {}
    for r in sorted(rows, key=lambda r: (r[cost], r[err])):
        g = out.setdefault(row_group(r), [])
        if not g or r[err] < g[-1][err]:
            g.append(r)
    return out


def cheapest(rows, max_angle_deg=None, max_diffuse_lsb=None, cost="proc_mult_bits",
             err_prefix="") -> dict:
    """Per form and for the baseline, the cheapest row meeting the targets.  The
    baseline is judged on its arithmetic error (``own_*``) when ``err_prefix='own_'``.
    Rows with a vacuous bound never meet a target (:func:`row_bounded`)."""
    best = {}
    for r in rows:
        if not row_bounded(r):
            continue
        ok = (max_angle_deg is None or r[err_prefix + "max_angle_deg"] <= max_angle_deg) and \
             (max_diffuse_lsb is None or r[err_prefix + "diffuse_max_lsb"] <= max_diffuse_lsb)
        if ok:
            g = row_group(r)
            if g not in best or (r[cost], r[err_prefix + "max_angle_deg"]) < \
                    (best[g][cost], best[g][err_prefix + "max_angle_deg"]):
                best[g] = r
    return best
