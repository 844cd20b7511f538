"""Benchmark (not a test): lattice normals per second of the fast numpy-integer engine and
the fxpmath engine on the same triangles, one core, medians of repeated runs measured side
by side, and their ratio.

    .venv/bin/python bench/bench_model.py [--preset default] [--triangles 2000] [--repeats 5]
"""
import argparse
import json
import os
import statistics
import sys
import time

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(var, "1")
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import numpy as np  # noqa: E402

from chebyshade.model import preset, Config  # noqa: E402
from chebyshade.model.api import quantise_inputs, run_raw  # noqa: E402
from chebyshade.model.triangles import random_lights, random_triangles  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="default")
    ap.add_argument("--config")
    ap.add_argument("--triangles", type=int, default=2000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json")
    a = ap.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})   # one core
    cfg = Config.load(a.config) if a.config else preset(a.preset)
    tris = random_triangles(a.triangles, cfg.theta_max_deg, seed=42)
    raw = quantise_inputs(tris, cfg, random_lights(tris, 42))
    normals = a.triangles * int(cfg.S * cfg.S)
    times = {"fast": [], "fxpmath": []}
    ref = None
    for r in range(a.repeats):
        for eng in ("fast", "fxpmath"):           # interleaved: same machine load for both
            t0 = time.perf_counter()
            out = run_raw(raw, cfg, eng, chunk=2048)
            times[eng].append(time.perf_counter() - t0)
            if ref is None:
                ref = out
            elif not np.array_equal(ref.normals, out.normals):
                raise SystemExit("engines disagree")
            print(f"repeat {r + 1}/{a.repeats} {eng:8s} {times[eng][-1]:.3f} s", file=sys.stderr)
    med = {k: statistics.median(v) for k, v in times.items()}
    res = {"config": cfg.name, "triangles": a.triangles, "lattice_normals": normals,
           "median_seconds": med,
           "normals_per_second": {k: normals / v for k, v in med.items()},
           "ratio_fast_over_fxpmath": med["fxpmath"] / med["fast"]}
    print(f"{cfg.name}: {a.triangles} triangles x {cfg.S}x{cfg.S} lattice, one core, median of {a.repeats}")
    for k in ("fast", "fxpmath"):
        print(f"  {k:8s} {med[k]:.3f} s  {res['normals_per_second'][k]:,.0f} lattice normals/s")
    print(f"  ratio    {res['ratio_fast_over_fxpmath']:.1f}x")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(res, f, indent=2)


if __name__ == "__main__":
    main()
