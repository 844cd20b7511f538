"""Benchmark (not a test): ``chebyshade sim --engine verilator`` end to end — seeded stimulus,
the fast model's expected outputs, packing by the sidecar, the binary stream through a pipe,
the Verilated netlist and the bit-exact check — in items per second (medians of repeated
runs; the one-off netlist generation and Verilator build are excluded and reported
separately), with the peak memory of this process and its children together.

    .venv/bin/python bench/bench_verilator.py [--preset default] [--block processor]
        [-n 20000 1000000] [--repeats 3] [--jobs J] [--opt -O1] [--compare-opt -O2]

For each ``n``: ``end_to_end`` (items / wall time from the first vector to the verdict),
``simulation`` (the harness's own clock, reading excluded), ``vectors`` (seconds the stream
waited for the model), ``cpu_us_per_item`` (user + system CPU time of this process and of
every child, the harness and the model workers, per item: the throughput cannot exceed
``CPUs / cpu_us_per_item``) and ``peak_rss_mb`` (the largest sum of the resident sets of
this process and all its descendants, sampled every 50 ms from /proc; ``ru_maxrss`` of self
and of the largest child are given too).  ``--replay`` adds a run that streams one precomputed
chunk over and over (the harness and pipe ceiling without the model).  ``--compare-opt``
builds the netlist again with that flag and reports its build time and simulation speed.
Runs larger than ``--once-above`` items (default 100000) are done once.
"""
import argparse
import json
import os
import resource
import statistics
import sys
import threading
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from chebyshade.gen import verilator as gvl  # noqa: E402
from chebyshade.gen.verilog import generate, top_name  # noqa: E402
from chebyshade.model import Config, preset  # noqa: E402


def _tree_rss_kb(root: int) -> int:
    """Sum of VmRSS over ``root`` and its descendants (Linux /proc)."""
    children, rss = {}, {}
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            with open(f"/proc/{pid}/stat") as f:
                ppid = int(f.read().rsplit(")", 1)[1].split()[1])
            with open(f"/proc/{pid}/status") as f:
                kb = next((int(ln.split()[1]) for ln in f if ln.startswith("VmRSS:")), 0)
        except (OSError, ValueError, IndexError):
            continue
        children.setdefault(ppid, []).append(int(pid))
        rss[int(pid)] = kb
    total, todo = 0, [root]
    while todo:
        p = todo.pop()
        total += rss.get(p, 0)
        todo += children.get(p, [])
    return total


class PeakRSS:
    """Samples the process tree's resident set while active."""

    def __init__(self, period=0.05):
        self.period, self.peak_kb, self._stop = period, 0, threading.Event()

    def __enter__(self):
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()
        return self

    def _run(self):
        while not self._stop.is_set():
            self.peak_kb = max(self.peak_kb, _tree_rss_kb(os.getpid()))
            self._stop.wait(self.period)

    def __exit__(self, *exc):
        self._stop.set()
        self._t.join()
        self.peak_kb = max(self.peak_kb, _tree_rss_kb(os.getpid()))


def _cpu_seconds() -> float:
    """User + system CPU time of this process and its waited-for children so far."""
    a, b = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return a.ru_utime + a.ru_stime + b.ru_utime + b.ru_stime


def _one(cfg, block, n, seed, build_dir, jobs, opt):
    c0 = _cpu_seconds()
    with PeakRSS() as mem:
        r = gvl.run_verilator(cfg, block, n, seed, build_dir, vdir=None, jobs=jobs, opt=opt)
    if not r["ok"]:
        raise SystemExit(f"bench: the run FAILED: {r['mismatch_reports'][:3]}")
    r["cpu_seconds"] = _cpu_seconds() - c0
    return r, mem.peak_kb / 1024


def _replay(cfg, block, n, build_dir, opt):
    d = generate(cfg, block, build_dir)
    sc = json.loads((d / f"{top_name(block)}.json").read_text())
    exe, _ = gvl.build(d, sc, build_dir, opt=opt)
    rec = gvl.pack_chunk(sc, gvl.model_vectors(cfg, block, gvl.CHUNK, 0))
    k = max(1, n // gvl.CHUNK)
    t0 = time.perf_counter()
    r = gvl.run_harness(exe, [gvl.stream_header(sc)] + [rec] * k)
    dt = time.perf_counter() - t0
    assert r["ok"] and r["items"] == k * gvl.CHUNK, r
    return {"items": r["items"], "end_to_end_items_per_second": r["items"] / dt,
            "simulation_items_per_second": r["items"] / r["sim_seconds"]}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="default")
    ap.add_argument("--config")
    ap.add_argument("--block", default="processor", choices=sorted(gvl.MODEL_AXES))
    ap.add_argument("-n", type=int, nargs="+", default=[20000, 1000000])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--once-above", type=int, default=100000)
    ap.add_argument("--jobs", type=int, default=None, help="model worker processes "
                    "(default: gen.verilator.default_jobs())")
    ap.add_argument("--opt", default=gvl.OPT)
    ap.add_argument("--compare-opt", default=None, metavar="FLAG")
    ap.add_argument("--replay", action="store_true")
    ap.add_argument("--build-dir", default="build")
    ap.add_argument("--json")
    a = ap.parse_args()
    cfg = Config.load(a.config) if a.config else preset(a.preset)
    out = {"config": cfg.name, "block": a.block, "opt": a.opt, "cpus": os.cpu_count(),
           "load_average": os.getloadavg(), "runs": {}}
    t0 = time.perf_counter()
    generate(cfg, a.block, a.build_dir)
    out["generate_seconds"] = round(time.perf_counter() - t0, 2)
    r, _ = _one(cfg, a.block, 100, 0, a.build_dir, 1, a.opt)    # builds (or reuses) the harness
    out["build_seconds"] = r["build_seconds"]
    print(f"{a.block} of {cfg.name}: generate {out['generate_seconds']} s (0: cached), "
          f"build {r['build_seconds']} s (0: cached), opt {a.opt}", flush=True)
    for n in a.n:
        reps = 1 if n > a.once_above else a.repeats
        runs = [_one(cfg, a.block, n, seed, a.build_dir, a.jobs, a.opt) for seed in range(reps)]
        e2e = [x["end_to_end_items_per_second"] for x, _ in runs]
        sim = [x["items_per_second"] for x, _ in runs]
        rec = {"repeats": reps, "jobs": runs[0][0]["jobs"],
               "end_to_end_items_per_second": statistics.median(e2e),
               "end_to_end_all": e2e, "seconds": statistics.median(x["seconds"] for x, _ in runs),
               "simulation_items_per_second": statistics.median(sim),
               "vectors_wait_seconds": statistics.median(x["vectors_seconds"] for x, _ in runs),
               "cpu_us_per_item": statistics.median(1e6 * x["cpu_seconds"] / n for x, _ in runs),
               "peak_rss_mb": max(m for _, m in runs),
               "ru_maxrss_self_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
               "ru_maxrss_children_mb":
                   resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024}
        out["runs"][n] = rec
        print(f"n={n}: end to end {rec['end_to_end_items_per_second']:.0f} items/s (median of "
              f"{reps}; {rec['seconds']:.2f} s), simulation "
              f"{rec['simulation_items_per_second']:.0f} items/s, stream waited "
              f"{rec['vectors_wait_seconds']:.2f} s for the model ({rec['jobs']} worker(s)), "
              f"{rec['cpu_us_per_item']:.1f} CPU-us per item (all processes; "
              f"{os.cpu_count()} free CPUs would allow {os.cpu_count() * 1e6 / rec['cpu_us_per_item']:.0f}/s), "
              f"peak RSS {rec['peak_rss_mb']:.0f} MB (tree)", flush=True)
    if a.replay:
        out["replay"] = _replay(cfg, a.block, max(a.n), a.build_dir, a.opt)
        print(f"replay of one precomputed chunk: {out['replay']['end_to_end_items_per_second']:.0f} "
              f"items/s end to end (harness + pipe, no model)", flush=True)
    if a.compare_opt:
        r2, _ = _one(cfg, a.block, min(a.n), 0, a.build_dir, a.jobs, a.compare_opt)
        out["compare_opt"] = {"opt": a.compare_opt, "build_seconds": r2["build_seconds"],
                              "simulation_items_per_second": r2["items_per_second"]}
        print(f"{a.compare_opt}: build {r2['build_seconds']} s, simulation "
              f"{r2['items_per_second']:.0f} items/s", flush=True)
    if a.json:
        with open(a.json, "w") as f:
            json.dump(out, f, indent=2, default=float)
        print(f"wrote {a.json}")


if __name__ == "__main__":
    main()
