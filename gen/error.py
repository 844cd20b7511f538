"""``chebyshade error``: error of the bit-true model against the float reference.

Runs the model on a fixed seeded set of random triangles (vertex normals within theta_max,
random lights) plus every named extreme, prints the DESIGN §8 metrics next to the derived
bound, and writes them as JSON with ``--json FILE`` (``--json -``: to standard output, the
summary then to standard error; keys: config, triangles,
normals.{max_angle_deg, rms_angle_deg, max_len_err, max_ulp}, diffuse.max_lsb,
specular.max_lsb, diffuse.worst_light_max_lsb, specular.worst_light_max_lsb and
{diffuse,specular}.worst_light.{triangle, point, light}, worst_light.{triangles,
ms_per_triangle}, poly.<func>.{max_abs_err, max_rel_err, ...}, bound.*).

The worst-light figures (``--worst-light-triangles N``, default 200; 0 skips them) are the
error under the worst light found per lattice point -- every direction, ``I_l`` and the
``k``'s in [0, 1], evaluated bit-true (``model.worst_light``) -- on N triangles of the set
(every extreme and evenly spaced random ones); progress goes to standard error.
"""
from __future__ import annotations

import sys

from .args import (add_config_args, check_outputs, config_from_args, json_stdout, nonneg_int,
                   write_json)


def add_parser(sub):
    p = sub.add_parser("error", help="measure the model's error against the float reference",
                       description=__doc__)
    add_config_args(p)
    p.add_argument("-n", "--triangles", type=nonneg_int, default=2000,
                   help="random triangles besides the extremes (default 2000)")
    p.add_argument("--seed", type=nonneg_int, default=1)
    p.add_argument("--engine", choices=["fast", "fxpmath"], default="fast")
    p.add_argument("--json", metavar="FILE", help="write the results as JSON ('-': standard "
                   "output)")
    p.add_argument("--no-bound", action="store_true", help="skip the derived error bound")
    p.add_argument("--worst-light-triangles", type=nonneg_int, default=200, metavar="N",
                   help="triangles checked under the worst light of every lattice point "
                        "(default 200; 0: skip; ~0.1 s of CPU a triangle at w = 9)")


def summary_lines(r: dict) -> list:
    n, d, s = r["normals"], r["diffuse"], r["specular"]
    b = r.get("bound")
    bb = (lambda g, m: f"   (bound {b[g][m]:.4g})") if b else (lambda g, m: "")
    lines = [
        f"triangles        {r['triangles']} (seed {r['seed']}, engine {r['engine']})",
        f"normal angle     max {n['max_angle_deg']:.5f} deg, rms {n['rms_angle_deg']:.5f} deg"
        + bb("normals", "max_angle_deg"),
        f"normal length    max |len-1| {n['max_len_err']:.3g}" + bb("normals", "max_len_err"),
        f"component error  max {n['max_ulp']:.2f} ulp" + bb("normals", "max_ulp"),
        f"diffuse          max {d['max_lsb']:.3f} LSB" + bb("diffuse", "max_lsb"),
        f"specular         max {s['max_lsb']:.3f} LSB" + bb("specular", "max_lsb"),
    ]
    if "worst_light_max_lsb" in d:
        wl = r["worst_light"]
        lines.append(f"worst light      diffuse {d['worst_light_max_lsb']:.3f} LSB, specular "
                     f"{s['worst_light_max_lsb']:.3f} LSB over {wl['triangles']} triangles "
                     f"({wl['ms_per_triangle']:.1f} ms a triangle)")
        for key, m in (("diffuse", d), ("specular", s)):
            w = m["worst_light"]
            if "triangle" in w:
                lt = w["light"]
                vec = "L" if key == "diffuse" else "H"
                lines.append(f"  worst {key:8s} triangle {w['triangle']['index']} point "
                             f"(i, j) = {tuple(w['point'])}, {vec} = "
                             f"({', '.join(f'{v:.6f}' for v in lt[vec])}), I_l = {lt['I_l']:g}, "
                             f"k_a = {lt['k_a']:g}, k_d = {lt['k_d']:g}, k_s = {lt['k_s']:g}")
    for func, p in r["poly"].items():
        line = (f"poly {func:8s} deg {p['degree']} in {p['var']}: max rel err {p['max_rel_err']:.3g}"
                f" (abs {p['max_abs_err']:.3g})")
        if "printed_max_rel_err" in p:
            line += (f"; printed coefficients {p['printed_max_rel_err']:.3g} vs claimed "
                     f"{p['claimed_max_rel_err']:.3g}, degree-2 refit {p['refit_deg2_max_rel_err']:.3g}")
        lines.append(line)
    return lines


@json_stdout
def run(args) -> int:
    from ..model.errors import measure
    check_outputs(args, files=("json",))
    cfg = config_from_args(args)
    print(f"chebyshade error: config {cfg.name!r} (w={cfg.w}, form={cfg.form}, var={cfg.var}, "
          f"F={cfg.normal_frac}, C={cfg.coef_frac}, G={cfg.guard})", file=sys.stderr)
    def progress(done, total):
        if done == total or done % 64 < 8:
            print(f"chebyshade error: worst light {done}/{total} triangles", file=sys.stderr,
                  flush=True)

    r = measure(cfg, n_triangles=args.triangles, seed=args.seed, engine=args.engine,
                with_bound=not args.no_bound, worst_light_triangles=args.worst_light_triangles,
                progress=progress)
    print("\n".join(summary_lines(r)))
    if args.json:
        print(write_json(r, args.json) or "wrote the JSON to standard output")
    return 0
