"""``chebyshade sweep``: the speed-accuracy trade over widths, degrees, forms, variables and
the lerp-and-normalise baseline.

Writes to ``-o DIR`` (default ``build/sweep``):

- ``sweep.csv``: one row per configuration; every knob (``cfg_*``) and metric as a column
  (errors against the equal-angle reference; ``own_*`` against the architecture's own exact
  maths, which differs only for the baseline; multipliers of the row unit and the processor;
  with ``--synth`` LUT4-equivalents/DSPs/FF/EBR/Fmax/latency of the row unit of the synthesised rows
  and empty cells elsewhere);
- ``summary.json``: the Pareto fronts and, for each accuracy target, the cheapest
  configuration of each form and of the baseline;
- ``pareto.png``, ``error_vs_width.png``, with ``--synth`` ``synth.png`` (error vs row-unit
  LUTs/DSPs and vs throughput at Fmax) and, with ``--stability``, ``stability.png``;
- ``report.md``: the tables and plots in Markdown;
- ``cache/``: one JSON per evaluated configuration (a re-run or an extended grid reuses it).

Grid: ``--set FIELD=V1,V2,...`` (repeatable) replaces the default grid
(``model.sweep.DEFAULT_GRID`` plus ``BASELINE_GRID`` unless ``--no-baseline``).

Synthesis (``--synth``) runs after the error sweep, on the rows chosen by ``--synth-select``
(``targets``: the cheapest row of each form and of the baseline at each accuracy target, at
most 15 per (w, theta_max), and the default-preset rule's rows; ``pareto``: those plus every Pareto-front row; ``all``), each row unit at pipeline
level ``--synth-pipeline`` (default 3: every multiplier registered; the arithmetic is the
same at every level), on ``--target`` (``ecp5`` or ``nexus``, its largest device unless
``--device``).  A row unit needing more DSPs than the device has (an LFE5U-85F: 156
MULT18X18D) has no Fmax; its sub-units are then placed alone and the slowest gives an upper
bound (``synth_fmax_units_mhz``) unless ``--no-unit-fmax``.  About 2-4 minutes per row unit.
"""
from __future__ import annotations

import csv
import functools
import json
import os
import sys
from pathlib import Path

from .args import (add_config_args, check_outputs, config_from_args, nonneg_int, positive_float,
                   positive_int)

from ..model.config import Config
from ..model.sweep import TARGETS
from ..model.target import TARGETS as FPGA_TARGETS, target as get_target

#: the pipeline levels a configuration accepts (its own validation range)
PIPELINE_LEVELS = tuple(range(Config.FIELDS["pipeline"][0], Config.FIELDS["pipeline"][1] + 1))


def add_parser(sub):
    p = sub.add_parser("sweep", help="sweep configurations: error vs cost, Pareto fronts, plots",
                       description=__doc__)
    add_config_args(p, overrides=False)
    p.add_argument("-o", "--out", default="build/sweep", help="output directory")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=V1,V2",
                   help="a grid axis (repeatable); replaces the default grid")
    p.add_argument("--no-baseline", action="store_true", help="leave out the lerp baseline")
    p.add_argument("-n", "--triangles", type=nonneg_int, default=300,
                   help="random triangles per configuration besides the extremes (default 300)")
    p.add_argument("--seed", type=nonneg_int, default=1)
    p.add_argument("--synth", action="store_true",
                   help="also synthesise the selected row units (yosys + nextpnr): slow")
    p.add_argument("--target", default="ecp5", choices=sorted(FPGA_TARGETS),
                   help="FPGA family of --synth (default ecp5)")
    p.add_argument("--device", default=None,
                   help="device of --target to place on (default the family's largest)")
    p.add_argument("--synth-select", default="targets", choices=["targets", "pareto", "all"],
                   help="which rows --synth synthesises (default: targets, the cheapest of each "
                        "form and of the baseline per accuracy target)")
    p.add_argument("--synth-pipeline", type=int, default=min(3, PIPELINE_LEVELS[-1]),
                   choices=PIPELINE_LEVELS,
                   help="pipeline level of the synthesised row units (default 3)")
    p.add_argument("--dsp-fit", dest="dsp_fit", action="store_true",
                   help="place row units that need more DSPs than the device has with some "
                        "multipliers in LUTs (very slow; see chebyshade synth --dsp-fit)")
    p.add_argument("--no-unit-fmax", dest="unit_fmax", action="store_false",
                   help="no sub-unit Fmax bound for row units that cannot be placed")
    p.add_argument("--synth-timeout", type=positive_float, default=3600, metavar="S",
                   help="per yosys / nextpnr run (default 3600 s)")
    p.add_argument("--build-dir", default="build",
                   help="where the synthesised netlists go (default build)")
    p.add_argument("--workers", type=positive_int, default=None,
                   help="local processes (default: all cores)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run on a Dask distributed scheduler (e.g. tcp://127.0.0.1:8786)")
    p.add_argument("--stability", action="store_true",
                   help="also scan error vs theta (0 .. 1.1 theta_max) per form and width")
    p.add_argument("--max", type=positive_int, default=None,
                   help="evaluate at most this many configurations")


def _parse_value(field, text, base):
    cur = getattr(base, field, None)
    try:
        if isinstance(cur, bool):
            return text.lower() in ("1", "true", "yes")
        if isinstance(cur, int):
            return int(text)
        if isinstance(cur, float):
            return float(text)
    except ValueError:
        from ..model.sweep import SweepError
        raise SweepError(f"--set {field}: {text!r} is not a number") from None
    return text


def grids_from_args(args, base):
    from ..model.sweep import BASELINE_GRID, DEFAULT_GRID, SweepError
    if not args.set:
        return [DEFAULT_GRID] + ([] if args.no_baseline else [BASELINE_GRID])
    grid = {}
    for item in args.set:
        if "=" not in item:
            raise SweepError(f"--set takes FIELD=V1,V2,..., not {item!r}")
        field, vals = item.split("=", 1)
        grid[field.strip()] = [_parse_value(field.strip(), v.strip(), base) for v in vals.split(",") if v.strip()]
    grids = [grid]
    if not args.no_baseline and "arch" not in grid:
        bl = {k: v for k, v in grid.items() if k not in ("form", "var", "deg_cos", "deg_recip", "deg_dich", "fit")}
        bl.update({"arch": ["lerp"]})
        bl.setdefault("deg_rsqrt", BASELINE_GRID["deg_rsqrt"])
        bl.setdefault("newton", BASELINE_GRID["newton"])
        grids.append(bl)
    return grids


def _netlist_source_hash() -> str:
    """What a synthesised netlist depends on beyond the model (the RTL, the Verilog
    generator, Amaranth's version): part of the synthesis cache key."""
    from .verilog import source_hash
    return source_hash()


def write_csv(rows, path):
    from ..model.sweep import row_columns
    cols = row_columns(rows)
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        for r in rows:
            w.writerow(r)


def _label(r) -> str:
    if r["cfg_arch"] == "lerp":
        return (f"lerp F={r['cfg_normal_frac']} C={r['cfg_coef_frac']} G={r['cfg_guard']} "
                f"rsqrt{r['cfg_deg_rsqrt']} newton{r['cfg_newton']}")
    return (f"{r['cfg_form']} {r['cfg_var']} F={r['cfg_normal_frac']} C={r['cfg_coef_frac']} G={r['cfg_guard']} "
            f"deg {r['cfg_deg_cos']}/{r['cfg_deg_recip']}/{r['cfg_deg_dich']}")


#: synthesis columns carried into the summary
SYNTH_KEYS = ("synth_target", "synth_device", "synth_lut4", "synth_dsp", "synth_ff", "synth_ebr",
              "synth_fmax_mhz", "synth_fmax_units_mhz", "synth_slowest_unit", "synth_latency",
              "synth_pipeline", "synth_normals_per_second")


def fmax_text(r) -> str:
    """Fmax of a summary entry for tables: the placed row unit's, or the sub-unit bound."""
    if r.get("synth_fmax_mhz"):
        return f"{r['synth_fmax_mhz']:.1f}"
    if r.get("synth_fmax_units_mhz"):
        return f"<= {r['synth_fmax_units_mhz']:.1f} (does not fit: slowest sub-unit alone)"
    return ""


def _synth_text(r) -> str:
    if r.get("synth_lut4") is None:
        return ""
    return (f"  | row unit {r['synth_lut4']} LUT4 {r['synth_dsp']} DSP "
            f"{fmax_text(r) or '-'} MHz")


def _entry(r, keys) -> dict:
    """A summary entry of row ``r``: its label, ``keys`` and the synthesis columns, and its
    configuration."""
    return {"label": _label(r), **{k: r.get(k) for k in tuple(keys) + SYNTH_KEYS},
            "config": {k[4:]: v for k, v in r.items() if k.startswith("cfg_")}}


def summarise(rows) -> dict:
    from ..model.sweep import cheapest, choose_default, knob_effects, pareto, scopes
    out = {"configurations": len(rows), "targets": []}
    sc = scopes(rows)
    for (w, tm), part in sc.items():
        for ang, lsb in TARGETS:
            best = cheapest(part, ang, lsb)
            best_own = cheapest([r for r in part if r["cfg_arch"] == "lerp"], ang, lsb, err_prefix="own_")
            entry = {"w": w, "theta_max_deg": tm, "max_angle_deg": ang, "max_diffuse_lsb": lsb,
                     "cheapest": {}, "baseline_own_arith": None}
            for g, r in sorted(best.items()):
                entry["cheapest"][g] = _entry(r, ("max_angle_deg", "diffuse_max_lsb",
                                                  "proc_multipliers", "proc_mult_bits",
                                                  "unit_multipliers", "unit_mult_bits"))
            if best_own:
                r = best_own["baseline (lerp)"]
                entry["baseline_own_arith"] = dict(
                    _entry(r, ("own_max_angle_deg", "own_diffuse_max_lsb", "proc_mult_bits",
                               "proc_multipliers")),
                    max_angle_deg_vs_equal_angle=r["max_angle_deg"])
            out["targets"].append(entry)
    dc = choose_default(rows)
    out["default_choice"] = {"rule": dc["rule"], **{
        k: None if dc[k] is None else _entry(dc[k], (
            "max_angle_deg", "diffuse_max_lsb", "specular_max_lsb", "proc_multipliers",
            "proc_mult_bits")) for k in ("chosen", "without_specular")}}
    out["pareto"] = {}
    for (w, tm), part in sc.items():
        for g, front in pareto(part).items():
            key = g if len(sc) == 1 else f"{g} (w={w}, theta_max={tm:g})"
            out["pareto"][key] = [{"label": _label(r), "max_angle_deg": r["max_angle_deg"],
                                   "proc_mult_bits": r["proc_mult_bits"]} for r in front]
    out["knob_effects"] = knob_effects(rows)
    return out


def _save(fig, outdir, name) -> Path:
    import matplotlib.pyplot as plt
    fig.tight_layout()
    p = Path(outdir) / name
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p


def plots(rows, outdir, stability=None) -> list:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from ..model.sweep import pareto, row_group
    made = []
    colours = {"paper": "tab:red", "orthogonal": "tab:blue", "recurrence": "tab:green",
               "baseline (lerp)": "tab:gray"}
    # Pareto: error vs processor multiplier bits
    fig, ax = plt.subplots(figsize=(8, 5.5))
    for g, front in pareto(rows).items():
        pts = [r for r in rows if row_group(r) == g]
        ax.scatter([r["proc_mult_bits"] for r in pts], [r["max_angle_deg"] for r in pts], s=8,
                   alpha=0.25, color=colours.get(g))
        ax.plot([r["proc_mult_bits"] for r in front], [r["max_angle_deg"] for r in front], "-o",
                ms=3, color=colours.get(g), label=f"{g} (Pareto front)")
    ax.axhline(0.05, ls=":", color="k", lw=0.8)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("processor multiplier area (sum of operand width products, bits^2)")
    ax.set_ylabel("max normal angle error vs equal-angle reference (deg)")
    ax.set_title("chebyshade: error vs cost (17x17 processor)")
    ax.legend(fontsize=8)
    ax.grid(True, which="both", alpha=0.3)
    made.append(_save(fig, outdir, "pareto.png"))
    # error vs width, best per (group, width)
    fig, ax = plt.subplots(figsize=(8, 5))
    groups = {}
    for r in rows:
        g = "baseline (lerp), own maths" if r["cfg_arch"] == "lerp" else r["cfg_form"]
        e = r["own_max_angle_deg"] if r["cfg_arch"] == "lerp" else r["max_angle_deg"]
        d = groups.setdefault(g, {})
        d[r["cfg_normal_frac"]] = min(d.get(r["cfg_normal_frac"], 1e9), e)
    for g, d in groups.items():
        xs = sorted(d)
        ax.plot(xs, [d[x] for x in xs], "-o", ms=3, label=g,
                color=colours.get(g.split(",")[0] if "lerp" not in g else "baseline (lerp)"))
    ax.set_yscale("log")
    ax.set_xlabel("normal fraction bits F")
    ax.set_ylabel("best max angle error (deg)")
    ax.set_title("error vs width (best configuration per width)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    made.append(_save(fig, outdir, "error_vs_width.png"))
    syn = [r for r in rows if r.get("synth_lut4")]
    if syn:
        fig, (a1, a2) = plt.subplots(1, 2, figsize=(12, 5))
        for g in ("paper", "orthogonal", "recurrence", "baseline (lerp)"):
            pts = [r for r in syn if row_group(r) == g]
            if not pts:
                continue
            err = [r["own_max_angle_deg"] for r in pts]    # the baseline on its own maths
            lut = [r["synth_lut4"] for r in pts]
            a1.scatter(lut, err, s=[8 + r["synth_dsp"] for r in pts], color=colours.get(g),
                       alpha=0.7, label=g + (" (own maths)" if g.startswith("baseline") else ""))
            fm = [(r.get("synth_fmax_mhz") or r.get("synth_fmax_units_mhz")) for r in pts]
            gnps = [f * r["cfg_w"] / 1e3 if f else float("nan") for r, f in zip(pts, fm)]
            a2.scatter(gnps, err, color=colours.get(g), marker="o", alpha=0.7, label=g)
            for r, x, e in zip(pts, gnps, err):
                if x == x and not r.get("synth_fmax_mhz"):      # a bound only: ringed
                    a2.scatter([x], [e], s=60, facecolors="none", edgecolors="k")
        for a in (a1, a2):
            a.set_yscale("log")
            a.grid(True, which="both", alpha=0.3)
            a.set_ylabel("max normal angle error (deg)")
        a1.set_xlabel("row unit LUT4 equivalents (marker area ~ 18x18 DSPs)")
        a2.set_xlabel("row unit throughput at Fmax (G normals/s; ringed: sub-unit bound)")
        a1.legend(fontsize=8)
        where = sorted({f"{get_target(r['synth_target']).family} {r['synth_device']}" for r in syn
                        if r.get("synth_target")})
        fig.suptitle(f"synthesised row units ({', '.join(where)}, yosys + nextpnr)")
        made.append(_save(fig, outdir, "synth.png"))
    if stability:
        widths = sorted({int(k.split("F=")[1].split()[0]) for k in stability})
        fig, axes = plt.subplots(1, len(widths), figsize=(5 * len(widths), 4.5), sharey=True,
                                 squeeze=False)
        tm = stability_theta_max(stability)
        for ax, F in zip(axes[0], widths):
            for name, scan in stability.items():
                if f"F={F}" not in name:
                    continue
                form = name.split()[0]
                g = "baseline (lerp)" if form == "lerp" else form
                ls = "--" if " c " in name else "-"
                ax.plot([s["theta_deg"] for s in scan], [max(s["own_max_angle_deg"], 1e-6) for s in scan],
                        ls, color=colours.get(g), lw=1.2, label=name.replace(f" F={F}", ""))
            ax.axvline(tm, ls=":", color="k")
            ax.set_yscale("log")
            ax.set_title(f"F = {F} fraction bits")
            ax.set_xlabel("theta between the row's end normals (deg)")
            ax.grid(True, which="both", alpha=0.3)
        axes[0][0].set_ylabel("max angle error of the row (deg)")
        axes[0][-1].legend(fontsize=7)
        fig.suptitle("stability: row error vs theta (solid: s variable, dashed: c; dotted: theta_max)")
        made.append(_save(fig, outdir, "stability.png"))
    return made


def stability_theta_max(stability) -> float:
    return max(s["theta_deg"] for scan in stability.values() for s in scan) / 1.1


def stability_scan(base, widths=(12, 16, 20)):
    import numpy as np
    from ..model import ConfigError
    from ..model.stability import theta_scan
    thetas = np.concatenate([[0.0, 0.01, 0.1], np.linspace(1, base.theta_max_deg * 1.1, 23)])
    out = {}
    for form in ("paper", "orthogonal", "recurrence"):
        for var in ("c", "s"):
            for F in widths:
                try:
                    cfg = base.replace(name="stab", form=form, var=var, normal_frac=F,
                                       coef_frac=F + 4,
                                       fit="minimax" if base.fit == "printed" else base.fit)
                except ConfigError as e:
                    print(f"stability: skipping {form} {var} F={F}: {e}", file=sys.stderr)
                    continue
                out[f"{form} {var} F={F}"] = theta_scan(cfg, thetas)
    for F in widths:
        cfg = base.replace(name="stab", arch="lerp", normal_frac=F, coef_frac=F + 4,
                           fit="minimax" if base.fit == "printed" else base.fit)
        out[f"lerp F={F} (own maths)"] = theta_scan(cfg, thetas)
    return out


def report_md(summary, made, stability=None) -> str:
    lines = ["# chebyshade sweep", "",
             f"{summary['configurations']} configurations. Errors are against the exact "
             "equal-angle (slerp) reference on the same seeded triangles and extremes; cost is "
             "the processor's multiplier area (sum over multipliers of operand width products) "
             "and count, from the datapath (`model.cost`).", ""]
    fmt = lambda v: "" if v is None else (f"{v:,.4g}" if isinstance(v, float) else f"{v:,}")  # noqa: E731
    multi = len({(t["w"], t["theta_max_deg"]) for t in summary["targets"]}) > 1
    for t in summary["targets"]:
        scope = f" (w = {t['w']}, theta_max = {t['theta_max_deg']:g} deg)" if multi else ""
        lines += [f"## Target: max angle <= {t['max_angle_deg']} deg, diffuse <= {t['max_diffuse_lsb']} LSB{scope}", "",
                  "| group | cheapest configuration | max angle (deg) | diffuse (LSB) | multipliers | "
                  "mult. area | area / baseline | LUT4 eq. | DSP | FF | Fmax (MHz) | "
                  "latency | normals/s |",
                  "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
        b = t.get("baseline_own_arith")
        entries = list(t["cheapest"].items())
        if b:
            entries.append(("baseline (lerp), own maths", dict(b, max_angle_deg=b["own_max_angle_deg"],
                                                              diffuse_max_lsb=b.get("own_diffuse_max_lsb"))))
        for g, r in entries:
            ratio = f"{r['proc_mult_bits'] / b['proc_mult_bits']:.2f}" if b else ""
            nps = r.get("synth_normals_per_second")
            lines.append(f"| {g} | {r['label']} | {r['max_angle_deg']:.4f} | {fmt(r['diffuse_max_lsb'])} | "
                         f"{r['proc_multipliers']} | {r['proc_mult_bits']} | {ratio} | {fmt(r.get('synth_lut4'))} | "
                         f"{fmt(r.get('synth_dsp'))} | {fmt(r.get('synth_ff'))} | {fmax_text(r)} | "
                         f"{fmt(r.get('synth_latency'))} | {'' if not nps else f'{nps / 1e6:.0f} M'} |")
        if b:
            lines += ["", f"The lerp baseline meets the target on its *own* maths (against exact "
                      f"lerp-and-normalise); its normals differ from equal-angle interpolation by "
                      f"{b['max_angle_deg_vs_equal_angle']:.2f} deg by construction."]
        lines.append("")
    if any(t["cheapest"] and any(r.get("synth_lut4") for r in t["cheapest"].values())
           for t in summary["targets"]):
        placed = sorted({(e["synth_target"], e["synth_device"]) for t in summary["targets"]
                         for e in t["cheapest"].values() if e.get("synth_target")})
        where = "; ".join(f"{get_target(t).family}: yosys `{get_target(t).synth_command}` + "
                          f"`{get_target(t).pnr_exe.replace('yowasp-', '')}` on the {d} "
                          f"({get_target(t).device(d).dsp} {get_target(t).dsp_cell}-sized DSPs)"
                          for t, d in placed)
        lines += ["Synthesis: the row unit (basic block, or the baseline's 9-point lerp-and-normalise "
                  f"row) with registered ports, {where}; LUT4 eq. = LUT4 + 2 per carry cell; "
                  "`normals/s` = w x Fmax.  `<=` marks a row unit needing more DSPs than the "
                  "device has: the Fmax of its slowest sub-unit placed alone, an upper bound.", ""]
    eff = summary.get("knob_effects") or []
    if eff:
        lines += ["## What each knob does (other knobs equal)", "",
                  "Ratios of a value against the knob's first value over every pair of rows that "
                  "differ in that knob only: median [min, max].", "",
                  "| knob | value vs reference | pairs | max angle ratio (own maths) | diffuse ratio | area ratio |",
                  "|---|---|---|---|---|---|"]
        rng = lambda d: "" if not d else f"{d['median']:.3g} [{d['min']:.3g}, {d['max']:.3g}]"  # noqa: E731
        for e in eff:
            knob = e["knob"] + (f" (with {', '.join(e['tied'])})" if e.get("tied") else "")
            lines.append(f"| {knob} | {e['value']} vs {e['reference']} | {e['pairs']} | "
                         f"{rng(e.get('own_max_angle_deg'))} | {rng(e.get('own_diffuse_max_lsb'))} | "
                         f"{rng(e.get('proc_mult_bits'))} |")
        lines.append("")
    dc = summary.get("default_choice") or {}
    if dc.get("chosen") or dc.get("without_specular"):
        rule = dc["rule"]
        lines += [f"## The default preset's rule (within this grid): F = {rule['normal_frac']}, max angle <= "
                  f"{rule['max_angle_deg']} deg, diffuse <= {rule['diffuse_max_lsb']} LSB, "
                  f"specular <= {rule['specular_max_lsb']} LSB", "",
                  "| rule | cheapest configuration | max angle (deg) | diffuse (LSB) | specular (LSB) | "
                  "multipliers | mult. area | LUT4 eq. | DSP | Fmax (MHz) |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for k, what in (("chosen", "every bound"), ("without_specular", "angle and diffuse only")):
            r = dc.get(k)
            if r:
                lines.append(f"| {what} | {r['label']} | {r['max_angle_deg']:.4f} | {r['diffuse_max_lsb']:.2f} | "
                             f"{r['specular_max_lsb']:.2f} | {r['proc_multipliers']} | {r['proc_mult_bits']} | "
                             f"{fmt(r.get('synth_lut4'))} | {fmt(r.get('synth_dsp'))} | {fmax_text(r)} |")
        lines.append("")
    for p in made:
        lines += [f"![{p.stem}]({p.name})", ""]
    if stability:
        lines += ["## Stability at the extremes", "",
                  "| configuration | error at 0 deg | at theta_max | just over (+5%) | flag just over | signal that loses the bits near theta_max | near 0 |",
                  "|---|---|---|---|---|---|---|"]
        tm = stability_theta_max(stability)
        for name, scan in stability.items():
            at = min(scan, key=lambda s: abs(s["theta_deg"] - tm))
            over = min(scan, key=lambda s: abs(s["theta_deg"] - 1.05 * tm))
            lines.append(f"| {name} | {scan[0]['own_max_angle_deg']:.4f} | {at['own_max_angle_deg']:.4f} | "
                         f"{over['own_max_angle_deg']:.4f} | {over['flag_rate']:.0%} | {at['dominant_site']} | {scan[1]['dominant_site']} |")
        lines.append("")
    return "\n".join(lines)


def run(args) -> int:
    from ..model.sweep import expand, run as run_sweep, run_synth, select_for_synth
    check_outputs(args, dirs=("out",) + (("build_dir",) if args.synth else ()))
    base = config_from_args(args)
    tgt = get_target(args.target)
    try:
        dev = tgt.device(args.device).name              # checked before any work
    except ValueError as e:
        print(f"chebyshade sweep: --device: {e}", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    configs, skipped = expand(grids_from_args(args, base), base)
    if args.max:
        configs = configs[: args.max]
    print(f"chebyshade sweep: {len(configs)} configurations ({len(skipped)} invalid combinations "
          f"skipped), {args.triangles} triangles each, on "
          f"{args.scheduler or f'{args.workers or os.cpu_count()} local processes'}", file=sys.stderr)
    rows = run_sweep(configs, out / "cache", args.triangles, args.seed, args.workers, args.scheduler)
    if args.synth:
        pick = select_for_synth(rows, args.synth_select)
        print(f"synthesising {len(pick)} row units ({args.synth_select}) at pipeline "
              f"{args.synth_pipeline} on {args.target} ...", file=sys.stderr)
        from . import synth as gsynth
        # the target and device are bound into the synthesis function; the synthesis cache
        # is one folder per target and device (the cache key does not name them)
        synth = functools.partial(gsynth.synth_block, target=tgt.name, device=dev)
        run_synth(rows, configs, pick, out / "cache" / f"synth-{tgt.name}-{dev}", synth,
                  gsynth.sub_units(), pipeline=args.synth_pipeline,
                  dsp_fit=args.dsp_fit, unit_fmax=args.unit_fmax, build_dir=args.build_dir,
                  timeout=args.synth_timeout, workers=args.workers, scheduler=args.scheduler,
                  source=_netlist_source_hash())
    write_csv(rows, out / "sweep.csv")
    summary = summarise(rows)
    summary["skipped"] = [{"knobs": k, "reason": r} for k, r in skipped[:50]]
    stab = None
    if args.stability:
        print("stability scan ...", file=sys.stderr)
        stab = stability_scan(base)
        summary["stability"] = stab
    made = plots(rows, out, stab)
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
    (out / "report.md").write_text(report_md(summary, made, stab))
    print(f"{len(rows)} configurations ({sum(1 for r in rows if r.get('cached'))} from cache)")
    for t in summary["targets"]:
        print(f"target <= {t['max_angle_deg']} deg and <= {t['max_diffuse_lsb']} LSB diffuse "
              f"(w = {t['w']}, theta_max = {t['theta_max_deg']:g} deg):")
        for g, r in t["cheapest"].items():
            print(f"  {g:16s} {r['label']:44s} {r['max_angle_deg']:.4f} deg  "
                  f"{r['proc_multipliers']} mults  area {r['proc_mult_bits']}{_synth_text(r)}")
        b = t.get("baseline_own_arith")
        if b:
            print(f"  {'lerp (own maths)':16s} {b['label']:44s} {b['own_max_angle_deg']:.4f} deg  "
                  f"{b['proc_multipliers']} mults  area {b['proc_mult_bits']}  "
                  f"({b['max_angle_deg_vs_equal_angle']:.2f} deg from equal-angle){_synth_text(b)}")
    for k, what in (("chosen", "default-preset rule"), ("without_specular", "  (without specular)")):
        r = (summary.get("default_choice") or {}).get(k)
        if r:
            print(f"{what}: {r['label']} {r['max_angle_deg']:.4f} deg, {r['diffuse_max_lsb']:.2f} / "
                  f"{r['specular_max_lsb']:.2f} LSB, area {r['proc_mult_bits']}{_synth_text(r)}")
    print(f"wrote {out / 'sweep.csv'}, {out / 'summary.json'}, {out / 'report.md'} and "
          f"{', '.join(p.name for p in made)}")
    return 0
