"""Benchmark (not a test): triangles per second of the scene renderer (model.render), one
core, medians of repeated runs, split into its stages:

- ``model``: bit-true lighting textures (``model.api.shade_triangles``, fast engine);
- ``reference``: float reference textures;
- ``raster``: scan conversion and z-buffer (``model.render.rasterise``);
- ``texture``: lattice mapping, bilinear sampling and composition of one image.

``raster + texture`` is the software renderer proper; ``end to end`` adds the bit-true
model.  Scenes: built-in icosphere-4 and torus, and the shared meshes where present
(``../shared/meshes``).

    .venv/bin/python bench/bench_render.py [--size 384] [--repeats 5] [--json FILE]
"""
import argparse
import json
import os
import statistics
import sys
import time

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(var, "1")
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

import numpy as np  # noqa: E402

from chebyshade.model import preset  # noqa: E402
from chebyshade.model import render as rd  # noqa: E402
from chebyshade.model import scene as sc  # noqa: E402

MESHES = os.path.join(ROOT, "..", "shared", "meshes")


def scenes():
    out = ["icosphere-4", "torus"]
    for n in ("teapot", "spot", "suzanne"):
        p = os.path.join(MESHES, f"{n}.obj")
        if os.path.exists(p):
            out.append(p)
        else:
            print(f"(skipping {p}: absent)", file=sys.stderr)
    return out


def bench(spec, size, repeats, w):
    p = sc.prepare(sc.load_mesh(spec), allow_nonmanifold=True)
    cam = sc.auto_camera(p.vertices, width=size, height=size)
    pos, nrm, _, _ = sc.split_triangles(p.tri_pos, p.tri_nrm, 60.0)
    cfg = preset("default").replace(name="bench", w=w, theta_max_deg=60.0)
    light = sc.scene_light(cam, pos)
    centre = 0.5 * (p.vertices.min(0) + p.vertices.max(0))
    t = {k: [] for k in ("model", "reference", "raster", "texture")}
    frags = 0
    for _ in range(repeats):
        t0 = time.perf_counter()
        d, s, _ = rd.bit_true_textures(nrm, cfg, light)
        t1 = time.perf_counter()
        rd.reference_textures(nrm, w, light, cfg.spec_exp, cfg.out_bits)
        t2 = time.perf_counter()
        fr = rd.rasterise(cam, pos)
        t3 = time.perf_counter()
        pts = np.einsum("mk,mkx->mx", fr.bary, pos[fr.tri])
        rgb = rd.colour_texture(pts, centre, 1.0)
        db, sb = rd.shade_fragments(fr, w, d, s)
        rd.compose(fr, db, sb, rgb)
        t4 = time.perf_counter()
        for k, v in zip(t, (t1 - t0, t2 - t1, t3 - t2, t4 - t3)):
            t[k].append(v)
        frags = len(fr.pix)
    med = {k: statistics.median(v) for k, v in t.items()}
    n = len(pos)
    return {"scene": os.path.basename(spec), "triangles": n, "w": w, "size": size,
            "fragments": frags, "seconds": med,
            "triangles_per_s": {k: n / v for k, v in med.items()} | {
                "raster_and_texture": n / (med["raster"] + med["texture"]),
                "end_to_end": n / (med["model"] + med["raster"] + med["texture"])},
            "fragments_per_s": frags / (med["raster"] + med["texture"])}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=384)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--w", type=int, nargs="+", default=[5, 9])
    ap.add_argument("--json")
    a = ap.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})   # one core
    rows = []
    print(f"{'scene':14s} {'w':>2s} {'tris':>6s} {'frags':>7s} | triangles/s: {'model':>8s} "
          f"{'raster':>8s} {'texture':>8s} {'rast+tex':>9s} {'end2end':>8s} | Mfrag/s")
    for spec in scenes():
        for w in a.w:
            r = bench(spec, a.size, a.repeats, w)
            rows.append(r)
            tp = r["triangles_per_s"]
            print(f"{r['scene']:14s} {w:2d} {r['triangles']:6d} {r['fragments']:7d} | "
                  f"{'':13s}{tp['model']:8.0f} {tp['raster']:8.0f} {tp['texture']:8.0f} "
                  f"{tp['raster_and_texture']:9.0f} {tp['end_to_end']:8.0f} | "
                  f"{r['fragments_per_s'] / 1e6:.2f}", flush=True)
    if a.json:
        with open(a.json, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
