"""Benchmark (not a test): lattice normals per second of the fast numpy-integer engine and
the fxpmath engine on the same triangles, one core, measured side by side in one run
(interleaved repeats, medians) with their ratio; the memory per triangle; and the peak
memory of the streaming call for many triangles.

    .venv/bin/python bench/bench_model.py [--preset default] [--triangles 1000] [--repeats 3]
        [--chunk 512] [--chunks 128,256,512,1024] [--stream 1000000] [--json FILE]

Engines: ``fast`` (the compiled tape of ``model.tape``, the default path of ``run_raw``),
``eager`` (the same fast engine run operation by operation on ``model.fixed.IntBackend``,
the path before the tape: ``api.COMPILE_MIN`` raised so no chunk is compiled) and
``fxpmath``; the three run interleaved on the same inputs and must give the same bits.

Counts: only the VALID lattice normals (those inside the triangle: 225 of 289 at w = 9), so
the figure cannot grow by computing less.  Each repeat times both engines back to back on
the same raw inputs, and their outputs are checked equal bit for bit.  Times are wall
(``perf_counter``) and CPU (``process_time``): on a shared, loaded machine the CPU time is
the steadier figure (and the best repeat's CPU time the least disturbed); the ratio of the
engines is quoted for both.

Memory: ``tracemalloc`` (numpy reports its buffers to it) peak of one ``run_raw`` call per
triangle, with and without the outputs (11.6 KB a triangle at w = 9, int64); the streaming
call (``model.api.shade_stream``, triangles from a generator, results dropped after use)
runs first in the process, so ``ru_maxrss`` after it is its own peak resident size.
"""
import argparse
import json
import os
import resource
import statistics
import sys
import threading
import time
import tracemalloc

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(var, "1")
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import contextlib  # noqa: E402

import numpy as np  # noqa: E402

from chebyshade.model import Config, Light, preset  # noqa: E402
from chebyshade.model import api  # noqa: E402
from chebyshade.model.api import DEFAULT_CHUNK, quantise_inputs, run_raw, shade_stream  # noqa: E402
from chebyshade.model.lattice import lattice_map  # noqa: E402
from chebyshade.model.triangles import random_lights, random_triangles  # noqa: E402

FIELDS = ("normals", "diffuse", "specular", "flag")


@contextlib.contextmanager
def _eager():
    """The fast engine without compiled programs (every chunk on ``IntBackend``)."""
    old = api.COMPILE_MIN
    api.COMPILE_MIN = 1 << 62
    try:
        yield
    finally:
        api.COMPILE_MIN = old


def _run(raw, cfg, eng, chunk):
    if eng == "eager":
        with _eager():
            return run_raw(raw, cfg, "fast", chunk=chunk)
    return run_raw(raw, cfg, eng, chunk=chunk)


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0       # Linux: KiB


def _timed(fn):
    w0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - w0, time.process_time() - c0


def bench_stream(cfg, n: int, chunk: int, valid: int) -> dict:
    """``shade_stream`` over a generator of ``n`` triangles (a pool of 4096 repeated), each
    chunk's result dropped after a checksum: time and peak memory."""
    pool = random_triangles(4096, cfg.theta_max_deg, seed=7)

    def gen():
        left = n
        while left:
            m = min(left, len(pool))
            yield pool[:m]
            left -= m

    rss0 = _rss_mb()
    tracemalloc.start()
    check = 0
    count = 0

    def run():
        nonlocal check, count
        for res in shade_stream(gen(), cfg, Light(), chunk=chunk):
            check ^= int(res.diffuse_raw.sum()) & 0xFFFFFFFF
            count += len(res.flag)

    _, wall, cpu = _timed(run)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert count == n
    return {"triangles": n, "chunk": chunk, "wall_seconds": wall, "cpu_seconds": cpu,
            "valid_normals_per_second_wall": n * valid / wall,
            "valid_normals_per_second_cpu": n * valid / cpu,
            "tracemalloc_peak_mb": peak / 2 ** 20, "ru_maxrss_before_mb": rss0,
            "ru_maxrss_after_mb": _rss_mb()}


def memory_per_triangle(cfg, raw: dict, chunk: int) -> dict:
    """Peak of one ``run_raw`` call (its programs compiled and cached before: their buffers
    are a fixed cost, reported as ``program_buffer_mb``, not a per-triangle one)."""
    n = len(raw["na"])
    run_raw(raw, cfg, "fast", chunk=chunk)
    progs = {api._program_size(min(chunk, api.PROGRAM_CHUNK, n - i))
             for i in range(0, n, min(chunk, api.PROGRAM_CHUNK))}
    pbytes = sum(api._program(cfg, p, threading.get_ident()).nbytes for p in progs
                 if p >= api.COMPILE_MIN and api._program(cfg, p, threading.get_ident()) is not None)
    tracemalloc.start()
    out = run_raw(raw, cfg, "fast", chunk=chunk)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    res_bytes = sum(getattr(out, f).nbytes for f in FIELDS)
    return {"triangles": n, "chunk": chunk, "peak_bytes_per_triangle": peak / n,
            "output_bytes_per_triangle": res_bytes / n,
            "working_set_bytes_per_chunk_triangle": (peak - res_bytes) / min(n, chunk),
            "program_buffer_mb": pbytes / 2 ** 20}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="default")
    ap.add_argument("--config")
    ap.add_argument("--triangles", type=int, default=1000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--chunk", type=int, default=DEFAULT_CHUNK, help="fast engine chunk (triangles)")
    ap.add_argument("--chunks", default="", help="also time the fast engine at these chunk sizes")
    ap.add_argument("--stream", type=int, default=0, help="triangles for the streaming call (0: skip)")
    ap.add_argument("--no-fxpmath", action="store_true",
                    help="time only the fast engine (compiled and eager)")
    ap.add_argument("--json")
    a = ap.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})   # one core
    cfg = Config.load(a.config) if a.config else preset(a.preset)
    valid = int(lattice_map(cfg.w)[3].sum())
    res = {"config": cfg.name, "w": cfg.w, "valid_points_per_triangle": valid,
           "lattice_points_per_triangle": cfg.S * cfg.S}
    if a.stream:
        print(f"streaming {a.stream:,} triangles ...", file=sys.stderr)
        res["stream"] = st = bench_stream(cfg, a.stream, a.chunk, valid)
        print(f"stream   {st['triangles']:,} triangles: {st['wall_seconds']:.1f} s wall, "
              f"{st['cpu_seconds']:.1f} s CPU, {st['valid_normals_per_second_cpu']:,.0f} valid "
              f"normals/s (CPU), tracemalloc peak {st['tracemalloc_peak_mb']:.1f} MB, "
              f"ru_maxrss {st['ru_maxrss_before_mb']:.0f} -> {st['ru_maxrss_after_mb']:.0f} MB")
    tris = random_triangles(a.triangles, cfg.theta_max_deg, seed=42)
    raw = quantise_inputs(tris, cfg, random_lights(tris, 42))
    normals = a.triangles * valid
    engines = ("fast", "eager") + (("fxpmath",) if not a.no_fxpmath else ())
    for eng in engines[:2]:
        _run(raw, cfg, eng, a.chunk)                           # warm-up (imports, programs)
    wall = {e: [] for e in engines}
    cpu = {e: [] for e in engines}
    for r in range(a.repeats):
        outs = {}
        for eng in engines:                       # interleaved: same machine load for all
            chunk = max(a.triangles, 1) if eng == "fxpmath" else a.chunk
            outs[eng], tw, tc = _timed(lambda: _run(raw, cfg, eng, chunk))
            wall[eng].append(tw)
            cpu[eng].append(tc)
            print(f"repeat {r + 1}/{a.repeats} {eng:8s} {tw:.3f} s wall {tc:.3f} s CPU", file=sys.stderr)
        for eng in engines[1:]:
            for f in FIELDS:
                if not np.array_equal(getattr(outs["fast"], f), getattr(outs[eng], f)):
                    raise SystemExit(f"engines fast and {eng} disagree on {f}")
    mw = {k: statistics.median(v) for k, v in wall.items()}
    mc = {k: statistics.median(v) for k, v in cpu.items()}
    bc = {k: min(v) for k, v in cpu.items()}      # best repeat: the least disturbed by other load
    res.update({"triangles": a.triangles, "repeats": a.repeats, "chunk": a.chunk,
                "valid_lattice_normals": normals,
                "median_wall_seconds": mw, "median_cpu_seconds": mc, "best_cpu_seconds": bc,
                "valid_normals_per_second_best_cpu": {k: normals / v for k, v in bc.items()},
                "valid_normals_per_second_wall": {k: normals / v for k, v in mw.items()},
                "valid_normals_per_second_cpu": {k: normals / v for k, v in mc.items()},
                "ratio_fast_over_eager_wall": mw["eager"] / mw["fast"],
                "ratio_fast_over_eager_cpu": mc["eager"] / mc["fast"]})
    if "fxpmath" in engines:
        res.update({"ratio_fast_over_fxpmath_wall": mw["fxpmath"] / mw["fast"],
                    "ratio_fast_over_fxpmath_cpu": mc["fxpmath"] / mc["fast"]})
    if a.chunks:
        sweep = {}
        for c in (int(x) for x in a.chunks.split(",")):
            ts = [_timed(lambda: run_raw(raw, cfg, "fast", chunk=c))[2] for _ in range(a.repeats + 1)][1:]
            sweep[c] = normals / statistics.median(ts)
        res["chunk_sweep_valid_normals_per_second_cpu"] = sweep
    res["memory"] = memory_per_triangle(cfg, raw, a.chunk)
    print(f"{cfg.name}: {a.triangles} triangles x {valid} valid lattice points (of {cfg.S}x{cfg.S}), "
          f"one core, median of {a.repeats}, fast chunk {a.chunk}")
    for k in engines:
        print(f"  {k:8s} {mw[k]:8.3f} s wall {res['valid_normals_per_second_wall'][k]:>13,.0f} "
              f"valid normals/s | {mc[k]:8.3f} s CPU {res['valid_normals_per_second_cpu'][k]:>13,.0f} /s"
              f" | best {bc[k]:8.3f} s CPU {normals / bc[k]:>13,.0f} /s")
    print(f"  fast/eager   {res['ratio_fast_over_eager_wall']:.2f}x wall, "
          f"{res['ratio_fast_over_eager_cpu']:.2f}x CPU")
    if "fxpmath" in engines:
        print(f"  fast/fxpmath {res['ratio_fast_over_fxpmath_wall']:.1f}x wall, "
              f"{res['ratio_fast_over_fxpmath_cpu']:.1f}x CPU")
    for c, v in res.get("chunk_sweep_valid_normals_per_second_cpu", {}).items():
        print(f"  chunk {c:5d}: {v:,.0f} valid normals/s (CPU)")
    m = res["memory"]
    print(f"  memory   {m['peak_bytes_per_triangle'] / 1024:.1f} KB/triangle peak incl. "
          f"{m['output_bytes_per_triangle'] / 1024:.1f} KB outputs; working set "
          f"{m['working_set_bytes_per_chunk_triangle'] / 1024:.1f} KB per triangle of a chunk; "
          f"compiled program buffers {m['program_buffer_mb']:.1f} MB (allocated once)")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(res, f, indent=2)


if __name__ == "__main__":
    main()
