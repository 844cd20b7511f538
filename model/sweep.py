"""Design-space sweeps: error and cost of many configurations, cached, in parallel.

A *grid* maps configuration fields to lists of values; :func:`expand` makes every valid
combination on top of a base configuration (fields that do not apply to the lerp baseline
are collapsed, duplicates dropped, invalid combinations skipped with their reason).
:func:`evaluate` measures one configuration (the DESIGN §8 metrics on the same seeded
triangles and extremes, the derived bound, multipliers of the row unit and the processor)
and returns one flat row; :func:`run` evaluates a list of configurations with a cache
directory (one JSON file per configuration and measurement setting, so an interrupted or
extended sweep resumes), over local processes or a Dask cluster.
"""
from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import hashlib
import itertools
import json
import os
import sys
import time
from pathlib import Path

from .config import Config, ConfigError

__all__ = ["DEFAULT_GRID", "BASELINE_GRID", "expand", "evaluate", "run", "row_columns",
           "pareto", "cheapest", "SweepError", "CACHE_VERSION"]

CACHE_VERSION = 3

#: The default design space: widths x forms x variables x degrees (432 points) ...
DEFAULT_GRID = {
    "normal_frac": [10, 12, 14, 16, 18, 20, 22, 24],
    "form": ["paper", "orthogonal", "recurrence"],
    "var": ["c", "s"],
    "deg_cos": [2, 3, 4],
    "deg_recip": [2, 3, 4],
}
#: ... and the lerp-and-normalise baseline at the same widths (72 points).
BASELINE_GRID = {
    "arch": ["lerp"],
    "normal_frac": [10, 12, 14, 16, 18, 20, 22, 24],
    "deg_rsqrt": [1, 2, 3],
    "newton": [0, 1, 2],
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


def _cache_key(cfg: Config, n_triangles: int, seed: int, synth: bool) -> str:
    blob = json.dumps({"cfg": cfg.to_dict(), "n": n_triangles, "seed": seed, "synth": synth,
                       "v": CACHE_VERSION}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:20]


def evaluate(cfg: Config, n_triangles: int = 300, seed: int = 1, synth: bool = False) -> dict:
    """One flat row: every knob, every error metric, the bound and the cost."""
    from .cost import cost_summary
    from .errors import measure
    t0 = time.perf_counter()
    r = measure(cfg, n_triangles=n_triangles, seed=seed)
    unit = "lerp_row" if cfg.arch == "lerp" else "basic_block"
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
    for func, p in r["poly"].items():
        row[f"poly_{func}_max_rel_err"] = p["max_rel_err"]
    if synth:
        from gen.synth import synth_block
        s = synth_block(cfg, unit)
        area = s.get("area", {})
        row.update({"synth_lut4": area.get("lut4_equiv", area.get("LUT4")),
                    "synth_mult18": area.get("MULT18X18D"), "synth_ff": area.get("FF"),
                    "synth_fmax_mhz": s.get("fmax_mhz"), "synth_latency": s.get("latency"),
                    "synth_error": s.get("error")})
        if s.get("fmax_mhz"):
            row["synth_normals_per_second"] = s["fmax_mhz"] * 1e6 * cfg.w
    row["eval_seconds"] = time.perf_counter() - t0
    return row


def _eval_job(args):
    cfg_dict, n, seed, synth = args
    return evaluate(Config.from_dict(cfg_dict), n, seed, synth)


def run(configs, cache_dir, n_triangles: int = 300, seed: int = 1, synth: bool = False,
        workers: int | None = None, scheduler: str | None = None, progress=True) -> list:
    """Evaluate ``configs`` (cached in ``cache_dir``); rows in the order of ``configs``.

    ``workers``: local processes (default: all cores); ``scheduler``: a Dask distributed
    scheduler address (``tcp://host:port``) to run on instead."""
    cache = Path(cache_dir)
    cache.mkdir(parents=True, exist_ok=True)
    rows = [None] * len(configs)
    todo = []
    for i, cfg in enumerate(configs):
        f = cache / f"{_cache_key(cfg, n_triangles, seed, synth)}.json"
        if f.exists():
            rows[i] = dict(json.loads(f.read_text()), cached=True)
        else:
            todo.append((i, cfg, f))
    done, total, t0 = len(configs) - len(todo), len(configs), time.perf_counter()
    tty = sys.stderr.isatty()
    last = [-1]

    def report(extra=""):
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
        bar = "#" * int(30 * done / total)
        print(f"{chr(13) if tty else ''}[{bar:30s}] {done}/{total} ({total - len(todo)} cached) "
              f"{el:5.0f}s elapsed, eta {eta:4.0f}s {extra}", end="" if tty else "\n",
              file=sys.stderr, flush=True)

    def store(i, f, row):
        nonlocal done
        f.write_text(json.dumps(row))
        rows[i] = dict(row, cached=False)
        done += 1
        report()

    report()
    jobs = [(cfg.to_dict(), n_triangles, seed, synth) for _, cfg, _ in todo]
    if todo and scheduler:
        from dask.distributed import Client, as_completed
        with Client(scheduler) as client:
            futs = {client.submit(_eval_job, j, pure=False): k for k, j in enumerate(jobs)}
            for fut in as_completed(futs):
                k = futs[fut]
                store(todo[k][0], todo[k][2], fut.result())
    elif todo and (workers or os.cpu_count() or 1) > 1 and len(todo) > 1:
        with cf.ProcessPoolExecutor(max_workers=workers or os.cpu_count()) as ex:
            futs = {ex.submit(_eval_job, j): k for k, j in enumerate(jobs)}
            for fut in cf.as_completed(futs):
                k = futs[fut]
                store(todo[k][0], todo[k][2], fut.result())
    else:
        for k, j in enumerate(jobs):
            store(todo[k][0], todo[k][2], _eval_job(j))
    if progress and tty:
        print(file=sys.stderr)
    return rows


def row_columns(rows) -> list:
    """CSV columns: configuration knobs first, then metrics, in a stable order."""
    cols = []
    for r in rows:
        for k in r:
            if k not in cols:
                cols.append(k)
    knobs = [c for c in cols if c.startswith("cfg_")]
    return knobs + [c for c in cols if not c.startswith("cfg_")]


def _group(row) -> str:
    return "baseline (lerp)" if row["cfg_arch"] == "lerp" else row["cfg_form"]


def pareto(rows, err="max_angle_deg", cost="proc_mult_bits") -> dict:
    """Per form (and the baseline): the rows not dominated in (cost, error)."""
    out = {}
    for r in sorted(rows, key=lambda r: (r[cost], r[err])):
        g = out.setdefault(_group(r), [])
        if not g or r[err] < g[-1][err]:
            g.append(r)
    return out


def cheapest(rows, max_angle_deg=None, max_diffuse_lsb=None, cost="proc_mult_bits",
             err_prefix="") -> dict:
    """Per form and for the baseline, the cheapest row meeting the targets.  The
    baseline is judged on its arithmetic error (``own_*``) when ``err_prefix='own_'``."""
    best = {}
    for r in rows:
        ok = (max_angle_deg is None or r[err_prefix + "max_angle_deg"] <= max_angle_deg) and \
             (max_diffuse_lsb is None or r[err_prefix + "diffuse_max_lsb"] <= max_diffuse_lsb)
        if ok:
            g = _group(r)
            if g not in best or (r[cost], r[err_prefix + "max_angle_deg"]) < \
                    (best[g][cost], best[g][err_prefix + "max_angle_deg"]):
                best[g] = r
    return best
