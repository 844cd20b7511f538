"""The streaming processor per row-unit count R and shading option: units, II, latency,
MULT18X18D, EBR and the smallest ECP5 by DSPs; with ``--synth`` the synthesised LUT4
equivalents, FFs, EBRs, the smallest device by synthesis and, with ``--pnr``, Fmax and
triangles per second (= Fmax / II) placed and routed on an LFE5U-85F.

    .venv/bin/python bench/processor_table.py [--rows 1,2,4,8,31] [--shading full,cheap]
        [--synth [--pnr]] [--out build/processor_table]

Configurations: the ``fpga`` preset (pipeline 4, instantiated MULT18X18D, carry chains split
in stages of at most 13 bits, delay lines in block RAM from 4 clocks) with ``row_units = R`` and a shading option: ``cheap`` = the preset's (14-bit
dot products, ``I_l k`` per triangle, 2^12-entry specular table), ``full`` = the default
preset's (16-bit, per point, square-and-multiply).  The MULT18X18D count is counted, not
estimated: the instances in the emitted netlist of each unit (``chebyshade verilog --block
basic_block`` ... at that configuration) times the schedule's unit counts (R' basic blocks
used, 1 dichotomy, P shade units, 1 shade-inputs unit when the shading has one: the
sidecar's ``protocol.units``).  EBR: the units' DP16KD counted the same way (their delay
lines' block-RAM stages, ``delay_ebr``, and the shade units' specular tables), plus the
output FIFO's (``fifo_depth`` entries of the beat width in 512 x 36 blocks; model.cost).  Synthesis: ``chebyshade synth --block
stream_processor`` (gen.synth.synth_block); a block over the LFE5U-85F's DSPs is synthesised
but not placed.  A benchmark: numbers are quoted in the README, never asserted.  Results are
kept per row in ``OUT/<tag>.json`` and reused (delete one to redo it); the table goes to
``OUT/table.json``, ``OUT/table.csv`` and standard output (Markdown).  Set
``CHEBYSHADE_YOSYS=yosys`` to synthesise with a native yosys.
"""
from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from pathlib import Path

from chebyshade.gen.synth import synth_block
from chebyshade.gen.verilog import generate, top_name
from chebyshade.model import schedule as ms
from chebyshade.model.config import preset
from chebyshade.model.cost import fifo_ebr_estimate
from chebyshade.model.target import target as get_target
from chebyshade.rtl.stream import StreamProcessor, out_layout

SHADING = {"cheap": {"shade_frac": -1, "shade_products": "triangle", "spec_table": 12},
           "full": {"shade_frac": 0, "shade_products": "point", "spec_table": 0}}
UNITS = ("basic_block", "dichotomy", "shade", "shade_inputs")


def config(R: int, shading: str):
    return preset("fpga").replace(name=f"fpga_R{R}_{shading}", row_units=R, **SHADING[shading])


def unit_cells(cfg, build: Path) -> dict:
    """``{unit: (MULT18X18D, DP16KD)}``: the instances in each unit's emitted netlist (its
    sidecar's ``cells``): the multipliers; the block RAMs of its delay lines and tables."""
    out = {}
    for b in UNITS:
        if b == "shade_inputs" and not ms.has_shade_inputs(cfg):
            continue
        sc = json.loads((generate(cfg, b, build) / f"{top_name(b)}.json").read_text())
        inst = (sc.get("cells") or {}).get("instances") or {}
        out[b] = ((inst.get("MULT18X18D") or {}).get("count", 0),
                  (inst.get("DP16KD") or {}).get("count", 0))
    return out


def row(R: int, shading: str, args) -> dict:
    cfg = config(R, shading)
    dut = StreamProcessor(cfg=cfg)
    dut._MustUse__silence = True
    s = dut.schedule
    cells = unit_cells(cfg, args.out)
    units = dut.protocol()["units"]             # the sidecar's unit counts
    n = {"basic_block": units["basic_block_units"], "dichotomy": units["dichotomy_units"],
         "shade": units["shade_units"], "shade_inputs": units["shade_input_units"]}
    dsp = sum(cells[b][0] * n[b] for b in cells)
    ebr = sum(cells[b][1] * n[b] for b in cells)
    fifo = fifo_ebr_estimate(dut.fifo_depth, out_layout(cfg).size)
    ecp5 = get_target("ecp5")
    fit = next((d.name for d in ecp5.devices if d.dsp >= dsp), None)
    r = {"R": R, "shading": shading, "config": cfg.name, "units": s.units,
         "shade_units": s.shade_units, "ii": s.II, "latency": dut.latency,
         "mult18x18d": dsp, "mult18x18d_per_unit": {b: c[0] for b, c in cells.items()},
         "unit_ebr_per_unit": {b: c[1] for b, c in cells.items()}, "unit_ebr": ebr,
         "fifo_depth": dut.fifo_depth, "fifo_ebr": fifo, "ebr_estimate": ebr + fifo,
         "fits_by_dsp": fit}
    if args.synth:
        t0 = time.perf_counter()
        res = synth_block(cfg, "stream_processor", args.out, pnr=args.pnr and fit is not None,
                          synth_timeout=args.timeout, pnr_timeout=args.timeout,
                          log=lambda m: print(f"  [{cfg.name}] {m}", file=sys.stderr, flush=True))
        a = res.get("area", {})
        r.update({"synth_error": res.get("error"), "lut4_equiv": a.get("lut4_equiv"),
                  "ff": a.get("ff"), "ebr": a.get("ebr"), "dsp_synth": a.get("dsp"),
                  "fits_by_synthesis": res.get("fits_by_synthesis"),
                  "fmax_mhz": res.get("fmax_mhz"), "yosys": res.get("yosys"),
                  "seconds": round(time.perf_counter() - t0, 1)})
        if r["fmax_mhz"]:
            r["triangles_per_second"] = round(r["fmax_mhz"] * 1e6 / s.II)
    return r


def markdown(rows) -> str:
    cols = ["R", "shading", "units", "shade_units", "ii", "latency", "mult18x18d", "unit_ebr",
            "fifo_depth", "fifo_ebr", "ebr_estimate",
            "fits_by_dsp", "lut4_equiv", "ff", "ebr", "fits_by_synthesis", "fmax_mhz",
            "triangles_per_second"]
    cols = [c for c in cols if any(c in r for r in rows)]
    out = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        out.append("| " + " | ".join("—" if r.get(c) is None else
                                     (f"{r[c]:,}" if isinstance(r[c], int) else str(r[c]))
                                     for c in cols) + " |")
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", default="1,2,4,8,31", help="row-unit counts R (comma-separated)")
    ap.add_argument("--shading", default="cheap,full", help=f"of {', '.join(SHADING)}")
    ap.add_argument("--synth", action="store_true", help="synthesise each processor")
    ap.add_argument("--pnr", action="store_true", help="with --synth: place and route those "
                    "that fit the LFE5U-85F by DSPs")
    ap.add_argument("--timeout", type=float, default=9000, help="per tool run, seconds")
    ap.add_argument("--out", type=Path, default=Path("build/processor_table"))
    args = ap.parse_args(argv)
    try:
        Rs = [int(x) for x in args.rows.split(",")]
    except ValueError:
        ap.error(f"--rows {args.rows!r}: comma-separated integers expected")
    shadings = args.shading.split(",")
    bad = [x for x in shadings if x not in SHADING]
    if bad:
        ap.error(f"--shading: unknown option(s) {bad}; choose from {list(SHADING)}")
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    for sh in shadings:
        for R in Rs:
            f = args.out / f"R{R}_{sh}{'_synth' if args.synth else ''}{'_pnr' if args.pnr else ''}.json"
            if f.exists():
                r = json.loads(f.read_text())
            else:
                print(f"R = {R}, shading {sh} ...", file=sys.stderr, flush=True)
                r = row(R, sh, args)
                f.write_text(json.dumps(r, indent=1))
            rows.append(r)
    (args.out / "table.json").write_text(json.dumps(rows, indent=1))
    keys = sorted({k for r in rows for k in r if not isinstance(r[k], dict)})
    with open(args.out / "table.csv", "w", newline="") as fh:
        wr = csv.DictWriter(fh, fieldnames=keys, extrasaction="ignore")
        wr.writeheader()
        wr.writerows(rows)
    print(markdown(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
