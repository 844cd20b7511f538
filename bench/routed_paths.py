"""The late endpoints of a routed design, from nextpnr's own timing: which structures keep the
clock down.

    .venv/bin/python bench/routed_paths.py BUILD/synth/<dir>/report.json [--period 6.67]
        [--show 40] [--json FILE]

Reads the ``report.json`` that nextpnr writes with ``--detailed-timing-report`` (``make
synth`` passes it; ``chebyshade synth --pnr-args "--detailed-timing-report"``): for every
net, every sink's arrival (``delay``, ns from the clock edge, the net's own routing included;
the largest where nextpnr gives a range).  Keeps each endpoint's (cell, port) latest
arrival, counts the endpoints later than ``--period`` (default 6.67 ns = 150 MHz) and groups
them by the normalised names of the sink cell, the port (bit index dropped) and the net's
driver (every number replaced by ``N``, so the copies of one structure fall together).
Prints the groups, latest first: worst arrival, endpoint count, one example.  The grouping
leans on yosys's and Amaranth's naming (one structure = one name up to numbers); it is a
reading aid, the routed Fmax in the report is the number to quote.  ``--json`` writes the
counts and groups.
"""
from __future__ import annotations

import argparse
import collections
import json
import re
import sys


def _norm(s: str) -> str:
    return re.sub(r"\d+", "N", re.sub(r"\[\d+\]", "[]", s))


def analyse(rep: dict, period: float) -> dict:
    """``{"endpoints", "late", "period_ns", "groups": [{"worst_ns", "count", "cell", "port",
    "net", "driver"}, ...]}`` of a nextpnr report dict with ``detailed_net_timings``."""
    if "detailed_net_timings" not in rep:
        raise ValueError("the report has no detailed_net_timings: route with nextpnr's "
                         "--detailed-timing-report")
    eps = {}
    for net in rep["detailed_net_timings"]:
        for e in net["endpoints"]:
            d = e["delay"]
            d = max(d) if isinstance(d, list) else d
            k = (e["cell"], e["port"])
            if d > eps.get(k, (float("-inf"),))[0]:
                eps[k] = (d, net["net"], net["driver"])
    late = sorted(((v[0], k, v[1], v[2]) for k, v in eps.items() if v[0] > period), reverse=True)
    groups = collections.OrderedDict()
    for d, (cell, port), net, drv in late:
        key = (_norm(cell), port.rstrip("0123456789"), _norm(drv))
        g = groups.setdefault(key, {"worst_ns": round(d, 3), "count": 0, "cell": cell,
                                    "port": port, "net": net, "driver": drv})
        g["count"] += 1
    return {"endpoints": len(eps), "late": len(late), "period_ns": period,
            "groups": list(groups.values())}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("report", help="nextpnr report.json (with --detailed-timing-report)")
    ap.add_argument("--period", type=float, default=6.67, help="ns (default 6.67 = 150 MHz)")
    ap.add_argument("--show", type=int, default=40, help="groups to print (default 40)")
    ap.add_argument("--json", default=None, metavar="FILE", help="write the analysis as JSON")
    a = ap.parse_args(argv)
    try:
        with open(a.report) as f:
            rep = json.load(f)
        r = analyse(rep, a.period)
    except (OSError, ValueError) as e:
        print(f"routed_paths: {a.report}: {e}", file=sys.stderr)
        return 2
    fmax = rep.get("fmax", {})
    if fmax:
        print("; ".join(f"{k}: {v['achieved']:.1f} MHz" for k, v in fmax.items()))
    print(f"{r['late']:,} of {r['endpoints']:,} endpoints arrive later than {a.period} ns")
    for g in r["groups"][:a.show]:
        print(f"{g['worst_ns']:6.2f} ns x{g['count']:5d}  {g['cell']}.{g['port']}  <- net "
              f"{g['net']} (driver {g['driver']})")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(r, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
