"""A rough timing pass over a placed ECP5 design: where the long paths are, by module.

    .venv/bin/python bench/placed_paths.py BUILD/synth/<block>/placed.json [--period 6.45]
        [--per-tile 0.05] [--show 3]

Reads nextpnr-ecp5's placed netlist (``placed.json``, written by ``chebyshade synth`` before
routing) and computes arrival times register to register with a simple delay model: a net
costs 0.3 ns plus ``--per-tile`` ns per tile of Manhattan distance between driver and sink
(placed locations from ``NEXTPNR_BEL``); a TRELLIS_COMB costs 0.45 ns input to output (0.25
from a wide-mux input, 0.05 carry in to carry out); flip-flops, MULT18X18D, DP16KD and LUT-RAM
write ports start and end paths; constant nets are no paths.  Prints the endpoints later
than ``--period`` grouped by (start module, end module) with each group's worst arrival,
then the ``--show`` worst paths net by net.  It is a guide to *which* structures are long,
not a timing report: the delays are not nextpnr's (whose placement estimate and routed
report are the numbers to quote); on the main job's placement it ranked the flat flag OR
first, as nextpnr's worst slack suggested.
"""
from __future__ import annotations

import argparse
import collections
import json
import re
import sys

SEQ = {"TRELLIS_FF", "MULT18X18D", "DP16KD", "TRELLIS_RAMW", "ALU54B"}


def analyse(path, per_tile=0.05):
    d = json.load(open(path))
    top = [m for m in d["modules"] if d["modules"][m].get("attributes", {}).get("top")][0]
    cells = d["modules"][top]["cells"]
    names = {}
    for n, nd in d["modules"][top]["netnames"].items():
        for b in nd["bits"]:
            if isinstance(b, int) and (b not in names or len(n) < len(names[b])):
                names[b] = n
    loc = {}
    for cn, c in cells.items():
        m = re.match(r"X(\d+)/Y(\d+)/", c["attributes"].get("NEXTPNR_BEL", ""))
        loc[cn] = (int(m.group(1)), int(m.group(2))) if m else (0, 0)
    drv, sinks = {}, collections.Counter()
    for cn, c in cells.items():
        for p, bits in c["connections"].items():
            for b in bits:
                if isinstance(b, int):
                    if c["port_directions"][p] == "output":
                        drv[b] = cn
                    else:
                        sinks[b] += 1

    def const(b):
        return "PACKER_" in names.get(b, "")

    def net(b, cn):
        if b not in drv:
            return 0.0
        (x0, y0), (x1, y1) = loc[drv[b]], loc[cn]
        return 0.3 + per_tile * (abs(x0 - x1) + abs(y0 - y1))
    fanin = collections.defaultdict(list)
    for cn, c in cells.items():
        if c["type"] != "TRELLIS_COMB":
            continue
        dirs = c["port_directions"]
        ins = [p for p, v in dirs.items() if v == "input" and p != "WCK" and p != "WRE"
               and not p.startswith(("WAD", "WD"))]
        for o in (p for p, v in dirs.items() if v == "output"):
            ob = (c["connections"].get(o) or [None])[0]
            for i in ins:
                ib = (c["connections"].get(i) or [None])[0]
                if isinstance(ib, int) and isinstance(ob, int) and not const(ib):
                    dl = 0.05 if (i, o) == ("FCI", "FCO") else 0.25 if i in ("F1", "FXA", "FXB") else 0.45
                    fanin[ob].append((ib, dl, cn, i == "FCI"))
    sys.setrecursionlimit(max(10000, 4 * len(cells)))
    arr, pred = {}, {}

    def arrival(b):
        if b in arr:
            return arr[b]
        arr[b] = 0.0
        best, bp = 0.0, None
        for ib, dl, cn, internal in fanin.get(b, ()):
            a = arrival(ib) + dl + (0.0 if internal else net(ib, cn))
            if a > best:
                best, bp = a, ib
        arr[b], pred[b] = best, bp
        return best
    ends = []
    for cn, c in cells.items():
        if c["type"] not in SEQ:
            continue
        for p, bits in c["connections"].items():
            if c["port_directions"][p] != "input" or p.startswith("CLK"):
                continue
            for b in bits:
                if isinstance(b, int) and not const(b):
                    ends.append((arrival(b) + net(b, cn) + 0.2, cn, p, b))
    ends.sort(reverse=True)
    return {"ends": ends, "pred": pred, "arr": arr, "names": names, "cells": cells,
            "loc": loc, "drv": drv, "sinks": sinks}


def _module(n):
    m = re.match(r"dut\.core\.([a-z_]+\d*)", n or "") or re.match(r"dut\.([a-z_]+)", n or "")
    return m.group(1) if m else (n or "?")[:24]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("placed")
    ap.add_argument("--period", type=float, default=6.45, help="ns (default 6.45: 155 MHz)")
    ap.add_argument("--per-tile", type=float, default=0.05)
    ap.add_argument("--show", type=int, default=3)
    a = ap.parse_args(argv)
    r = analyse(a.placed, a.per_tile)
    ends, pred, names = r["ends"], r["pred"], r["names"]

    def start(b):
        while pred.get(b) is not None:
            b = pred[b]
        return b
    groups, worst = collections.Counter(), {}
    for t, cn, p, b in ends:
        if t < a.period:
            break
        key = (_module(names.get(start(b))), _module(cn))
        groups[key] += 1
        worst.setdefault(key, t)
    print(f"{sum(groups.values())} of {len(ends)} endpoints later than {a.period} ns "
          f"(net 0.3 ns + {a.per_tile} ns/tile)")
    for key, n in groups.most_common(30):
        print(f"{n:7d}  worst {worst[key]:6.2f} ns  {key[0]} -> {key[1]}")
    for t, cn, p, b in ends[:a.show]:
        print(f"\n{t:.2f} ns -> {r['cells'][cn]['type']}.{p} {cn}")
        chain, x = [], b
        while x is not None:
            chain.append(x)
            x = pred.get(x)
        for x in reversed(chain):
            c = r["drv"].get(x)
            print(f"   {r['arr'].get(x, 0.0):6.2f}  {names.get(x)}  at {r['loc'][c] if c else '-'}  "
                  f"fan-out {r['sinks'][x]}")


if __name__ == "__main__":
    main()
