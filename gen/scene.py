"""``chebyshade scene``: size the processor for a scene and render the proof.

``chebyshade scene [MESH ...] -o DIR`` -- MESH is a mesh file (OBJ, PLY, STL, OFF through
trimesh), a built-in example (``--list``), or ``builtin`` (every built-in; the default).
For each mesh it

1. loads, validates and repairs the mesh (warnings say what was repaired; bad meshes are
   errors that name the vertex, triangle or edge), computes vertex normals, the normal
   spread per triangle and the screen-space size of each triangle for the camera;
2. picks ``theta_max`` (the smallest of a ladder whose splitting adds at most
   ``--split-budget`` triangles), splits the triangles wider than it, and picks ``w`` (the
   smallest of ``--w-choices`` whose lattice spacing on screen is at most ``--max-texel``
   pixels for 95 % of the triangles);
3. searches the cheapest degrees and widths meeting the accuracy target (max diffuse and
   specular error in output LSBs against the float reference, on the scene's triangles;
   ``--lights worst``, the default: under the worst light direction found per lattice point
   for the scene's material ``--I-l``/``--ka``/``--kd``/``--ks`` (``model.worst_light``),
   so the target holds wherever the light is; ``--lights scene``: under the scene light
   and ``--probe-lights`` seeded moving lights only), and shows that the next-cheaper step
   along every knob fails under the same criterion (``model.sizing.search``).  Cost metric:
   multipliers, then total multiplier operand bits (``model.cost.cost_summary``, processor);
4. compares with the generic configuration (``--preset``/``--config``, default ``default``,
   at the scene's specular exponent and output width): multipliers saved, error of each;
5. renders the scene with the bit-true textures and the float reference
   (``render_bittrue.png``, ``render_float.png``, ``render_diff.png`` amplified), PSNR
   and max LSB error;
6. writes ``config.json``, ``verilog/`` (``gen.verilog.emit``: Verilog + sidecar),
   ``scene_report.md`` and ``scene_report.json``.

Exit code 0 when every step succeeded and the render is within the target, 1 when the
Verilog (or ``--synth``) step failed or the render missed the target, 2 on bad input.
"""
from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from ..model.camera import auto_camera, screen_sizes
from ..model.mesh import BUILTINS, SceneError, load_mesh, prepare
from ..model.sizing import (Evaluator, Target, choose_theta, choose_w, cost_of, probe_lights,
                            scene_light, search)
from ..model.split import split_triangles, spread_deg
from .args import (add_config_args, check_outputs, config_from_args, nonneg_int, positive_float,
                   positive_int)

DEFAULT_SIZE = 384


def add_parser(sub) -> None:
    p = sub.add_parser("scene", help="size the processor for a mesh and render the proof",
                       description=__doc__.split("\n\n")[0])
    add_config_args(p)
    p.add_argument("mesh", nargs="*", default=["builtin"], metavar="MESH",
                   help="mesh file, built-in example name, or 'builtin' for all (default)")
    p.add_argument("-o", "--out", required=False, metavar="DIR", help="output directory")
    p.add_argument("--list", action="store_true", help="list the built-in examples and exit")
    g = p.add_argument_group("target and shading")
    g.add_argument("--target-diffuse", type=float, default=1.0, metavar="LSB",
                   help="max diffuse error in output LSBs (default 1)")
    g.add_argument("--target-specular", type=float, default=2.0, metavar="LSB",
                   help="max specular error in output LSBs (default 2)")
    g.add_argument("--spec-exp", type=positive_int, default=16,
                   help="specular exponent n (default 16)")
    g.add_argument("--out-bits", type=positive_int, default=8, help="output width (default 8)")
    g.add_argument("--light", type=float, nargs=3, metavar=("X", "Y", "Z"), default=None,
                   help="direction towards the light, world space (default: upper left of "
                        "the viewer)")
    g.add_argument("--I-l", dest="I_l", type=float, default=1.0, help="light intensity (1)")
    g.add_argument("--ka", type=float, default=0.1, help="ambient coefficient (0.1)")
    g.add_argument("--kd", type=float, default=0.7, help="diffuse coefficient (0.7)")
    g.add_argument("--ks", type=float, default=0.3, help="specular coefficient (0.3)")
    g.add_argument("--lights", choices=["worst", "scene"], default="worst",
                   help="lights the target must hold under: 'worst' (default) -- the worst "
                        "light direction found per lattice point, for the scene's material; "
                        "'scene' -- the scene light and --probe-lights seeded lights")
    g.add_argument("--probe-lights", type=nonneg_int, default=2, metavar="K",
                   help="with --lights scene: extra seeded lights the target must also hold "
                        "under (default 2; 0: the scene light only)")
    g = p.add_argument_group("camera and scene")
    g.add_argument("--size", type=positive_int, nargs="+", default=[DEFAULT_SIZE], metavar="PX",
                   help=f"image width [height] in pixels (default {DEFAULT_SIZE})")
    g.add_argument("--view", type=float, nargs=3, metavar=("X", "Y", "Z"),
                   default=(0.3, 0.35, 1.0), help="direction from the object to the camera")
    g.add_argument("--up", type=float, nargs=3, metavar=("X", "Y", "Z"), default=(0, 1, 0))
    g.add_argument("--fov", type=float, default=35.0, help="vertical field of view (deg)")
    g.add_argument("--split-budget", type=float, default=0.10, metavar="FRAC",
                   help="max extra triangles from splitting, as a fraction (default 0.10)")
    g.add_argument("--max-texel", type=positive_float, default=2.0, metavar="PX",
                   help="max lattice spacing on screen for the w choice (default 2 px)")
    g.add_argument("--w-choices", type=int, nargs="+", default=[5, 9], metavar="W")
    g.add_argument("--theta-max", type=float, default=None, metavar="DEG",
                   help="force theta_max instead of choosing it")
    g.add_argument("--w", type=int, default=None, help="force w instead of choosing it")
    g.add_argument("--normals", choices=["auto", "file", "compute"], default="auto",
                   help="vertex normals: the file's where present (auto), only the file's, "
                        "or always computed from the faces")
    g.add_argument("--allow-nonmanifold", action="store_true",
                   help="shade meshes with edges shared by more than two triangles")
    g = p.add_argument_group("outputs")
    g.add_argument("--no-verilog", action="store_true", help="skip the Verilog step")
    g.add_argument("--error-triangles", type=nonneg_int, default=2000, metavar="N",
                   help="triangles for the sidecar's generic expected-error figure (0: skip)")
    g.add_argument("--synth", action="store_true",
                   help="also synthesise chosen and generic processors (gen.synth; slow)")
    g.add_argument("--synth-timeout", type=positive_float, default=1800, metavar="S",
                   help="time limit of each synthesis (default 1800 s)")
    g.add_argument("--diff-gain", type=float, default=64.0,
                   help="difference image gain (default 64: 4 LSB is white)")


def _log(msg):
    print(f"chebyshade scene: {msg}", file=sys.stderr, flush=True)


def _r(x, n=3):
    return None if x is None else round(float(x), n)


def run(args) -> int:
    if args.list:
        for k, (_, doc) in BUILTINS.items():
            print(f"{k:12s} {doc}")
        return 0
    if not args.out:
        print("chebyshade scene: error: -o/--out DIR is required", file=sys.stderr)
        return 2
    check_outputs(args, dirs=("out",))
    specs = []
    for m in args.mesh:
        specs.extend(list(BUILTINS) if m == "builtin" else [m])
    baseline = config_from_args(args)
    out = Path(args.out)
    multi = len(specs) > 1
    reports, rc = [], 0
    for spec in specs:
        d = out / _safe(spec) if multi else out
        rep, code = scene_one(spec, d, args, baseline)
        reports.append(rep)
        rc = max(rc, code)
    if multi:
        (out / "summary.json").write_text(json.dumps([_brief(r) for r in reports], indent=1) + "\n")
        (out / "summary.md").write_text(summary_markdown(reports))
        print(f"wrote {out / 'summary.md'}")
    return rc


def _safe(spec: str) -> str:
    base = os.path.splitext(os.path.basename(spec))[0]
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in base)


def scene_one(spec: str, outdir: Path, args, baseline) -> tuple:
    """Size, check, render and report one mesh; returns ``(report dict, exit code)``."""
    from ..model import render as rd
    outdir.mkdir(parents=True, exist_ok=True)
    t_all = time.perf_counter()
    _log(f"{spec}: loading")
    mesh = load_mesh(spec)
    prep = prepare(mesh, normals=args.normals, allow_nonmanifold=args.allow_nonmanifold)
    for w_ in prep.warnings:
        _log(f"warning: {prep.name}: {w_}")
    W = args.size[0]
    H = args.size[1] if len(args.size) > 1 else args.size[0]
    cam = auto_camera(prep.vertices, args.view, args.up, args.fov, W, H)
    spread = spread_deg(prep.tri_nrm)
    theta = choose_theta(prep.tri_nrm, args.split_budget, forced=args.theta_max)
    th = theta["chosen"]["theta_max_deg"]
    if theta.get("over_budget"):
        _log(f"warning: {prep.name}: even theta_max = {th} deg splits "
             f"{theta['chosen']['extra']:.1%} more triangles than the budget "
             f"{args.split_budget:.0%}; splitting anyway (theta_max cannot exceed 90 deg)")
    pos, nrm, parent, depth = split_triangles(prep.tri_pos, prep.tri_nrm, th)
    n_split = int(np.count_nonzero(spread > th * (1 + 1e-12)))
    _log(f"{prep.name}: {len(prep.faces)} triangles, spread max {spread.max():.2f} deg; "
         f"theta_max {th} deg: split {n_split} -> {len(pos)} triangles")
    wch = choose_w(cam, pos, args.max_texel, tuple(args.w_choices), forced=args.w)
    if wch["in_view"] == 0:
        raise SceneError(f"mesh {prep.name!r}: no triangle is in view of the camera "
                         f"(view {list(args.view)}, fov {args.fov} deg)")
    w = wch["chosen"]["w"]
    if wch.get("magnified"):
        _log(f"warning: {prep.name}: even w = {w} spaces the lattice "
             f"{wch['chosen']['texel_px']:.2f} px > {args.max_texel} px on screen (95th "
             f"percentile): the lighting texture is magnified (bilinear)")
    light = scene_light(cam, pos, args.light, args.I_l, args.ka, args.kd, args.ks)
    mode = getattr(args, "lights", "worst")
    probes = args.probe_lights if mode == "scene" else 0
    lights = [light] + probe_lights(nrm, light, probes)
    target = Target(args.target_diffuse, args.target_specular)
    ev = Evaluator(nrm, lights, args.spec_exp, args.out_bits, target, mode=mode,
                   material=(args.I_l, args.ka, args.kd, args.ks))
    _log(f"{prep.name}: searching (w = {w}, theta_max = {th} deg, {len(pos)} triangles x "
         + (f"{len(lights)} lights)" if mode == "scene" else
            "the worst light direction of every lattice point)"))
    res = search(ev, w, th, args.spec_exp, args.out_bits, log=_log,
                 name=f"scene_{_safe(prep.name)}")
    cfg = res.cfg
    # scene-level knobs: the next-cheaper theta_max and w and why they are not taken
    scene_checks = _scene_checks(cfg, theta, wch, res.cost, args)
    # the generic configuration on the same triangles and lights
    base = baseline.replace(spec_exp=args.spec_exp, out_bits=args.out_bits)
    if np.any(spread_deg(nrm) > base.theta_max_deg * (1 + 1e-12)):
        base_m = {"error": f"the scene's triangles exceed the baseline's theta_max "
                           f"{base.theta_max_deg} deg"}
    else:
        base_m = ev(base, early_exit=False)
    base_cost = cost_of(base)
    # render
    _log(f"{prep.name}: rendering {W}x{H}")
    centre = 0.5 * (prep.vertices.min(axis=0) + prep.vertices.max(axis=0))
    radius = float(np.linalg.norm(prep.vertices - centre, axis=1).max())
    img = rd.render_scene(cam, pos, nrm, cfg, light, centre, radius)
    files = {}
    for key, fname in (("bit", "render_bittrue.png"), ("ref", "render_float.png")):
        rd.write_png(outdir / fname, img[key])
        files[key] = fname
    rd.write_png(outdir / "render_diff.png",
                 rd.diff_image(img["bit"], img["ref"], img["mask"], args.diff_gain, cfg.out_bits))
    files["diff"] = "render_diff.png"
    rm = img["metrics"]
    render_ok = rm["diffuse"]["max_lsb"] <= target.diffuse_lsb + 1e-9 and \
        rm["specular"]["max_lsb"] <= target.specular_lsb + 1e-9
    tm = img["timing"]
    (outdir / "config.json").write_text(cfg.to_json(indent=1) + "\n")
    rep = {
        "mesh": {"name": prep.name, "source": mesh.source, "normals": prep.normals_source,
                 "warnings": prep.warnings, "notes": prep.notes, **prep.stats},
        "spread_deg": {"p50": _r(np.percentile(spread, 50)), "p95": _r(np.percentile(spread, 95)),
                       "max": _r(spread.max())},
        "camera": cam.to_json(),
        "screen": _screen_stats(cam, prep.tri_pos, pos),
        "theta": theta, "split": {"theta_max_deg": th, "split_input_triangles": n_split,
                                  "triangles": int(len(pos)),
                                  "max_depth": int(depth.max()) if len(depth) else 0},
        "w": wch,
        "target": {"diffuse_lsb": target.diffuse_lsb, "specular_lsb": target.specular_lsb,
                   "out_bits": args.out_bits, "spec_exp": args.spec_exp},
        "lights": {"scene": {"L": np.asarray(light.L)[0].tolist(), "I_l": args.I_l,
                             "k_a": args.ka, "k_d": args.kd, "k_s": args.ks,
                             "H": "per triangle, (L + V)/|L + V| with V towards the eye"},
                   "probe_lights": probes, "criterion": ev.describe()},
        "cost_metric": "(multipliers, operand bits) lexicographic, model.cost.cost_summary(cfg, "
                       "'processor'); operand bits = sum of (width_a + width_b)",
        "chosen": {"config": cfg.to_dict(), "metrics": res.metrics, "cost": _cost_brief(res.cost)},
        "checks": res.checks, "scene_checks": scene_checks,
        "baseline": {"config": base.to_dict(), "metrics": base_m, "cost": _cost_brief(base_cost)},
        "savings": _savings(res.cost, base_cost),
        "search": {"evaluations": res.evaluations, "seconds": _r(res.seconds, 2),
                   "path": res.path},
        "render": {"metrics": rm, "within_target": render_ok, "files": files,
                   "diff_gain": args.diff_gain, "timing": tm,
                   "triangles_per_s": _tps(tm)},
        "files": {"config": "config.json", "report_md": "scene_report.md",
                  "report_json": "scene_report.json"},
    }
    rc = 0 if render_ok else 1
    if not render_ok:
        _log(f"error: {prep.name}: the render misses the target (diffuse "
             f"{rm['diffuse']['max_lsb']:.3f}, specular {rm['specular']['max_lsb']:.3f} LSB)")
    # Verilog through the generator
    if args.no_verilog:
        rep["verilog"] = {"skipped": True}
    else:
        rep["verilog"] = _verilog(cfg, outdir / "verilog", args.error_triangles)
        if "error" in rep["verilog"]:
            rc = 1
    if args.synth:
        rep["synth"] = {"chosen": _synth(cfg, outdir, args.synth_timeout),
                        "baseline": _synth(base, outdir, args.synth_timeout)}
        if any("error" in v for v in rep["synth"].values()):
            rc = 1
    rep["seconds"] = _r(time.perf_counter() - t_all, 2)
    (outdir / "scene_report.json").write_text(json.dumps(rep, indent=1, default=_json) + "\n")
    (outdir / "scene_report.md").write_text(report_markdown(rep))
    for line in summary_lines(rep):
        print(line)
    print(f"  wrote {outdir}/{{config.json, scene_report.md, scene_report.json, "
          f"render_bittrue.png, render_float.png, render_diff.png}}"
          + ("" if args.no_verilog or "error" in rep["verilog"] else ", verilog/"))
    return rep, rc


def _json(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o).__name__)


def _tps(tm: dict) -> dict:
    n = tm["triangles"]
    raster = tm["raster_s"] + tm["shade_s"] / 2       # one of the two shaded images
    return {"model": _r(n / tm["model_s"], 0) if tm["model_s"] else None,
            "raster_and_texture": _r(n / raster, 0) if raster else None,
            "end_to_end": _r(n / (tm["model_s"] + raster), 0)}


def _screen_stats(cam, tri_in, tri_split) -> dict:
    out = {}
    for k, t in (("input", tri_in), ("split", tri_split)):
        s = screen_sizes(cam, t)
        e = s["max_edge_px"][s["in_view"]]
        a = s["area_px"][s["in_view"]]
        out[k] = {"in_view": int(s["in_view"].sum()),
                  "max_edge_px": {"p50": _r(np.percentile(e, 50)), "p95": _r(np.percentile(e, 95)),
                                  "max": _r(e.max())} if len(e) else None,
                  "area_px": {"p50": _r(np.percentile(a, 50)), "max": _r(a.max())} if len(a) else None}
    return out


def _cost_brief(c: dict) -> dict:
    return {k: c[k] for k in ("multipliers", "variable_multipliers", "constant_multipliers",
                              "operand_bits", "bit_product", "mult18_estimate", "max_width")}


def _savings(c: dict, b: dict) -> dict:
    out = {}
    for k in ("multipliers", "operand_bits", "bit_product", "mult18_estimate"):
        out[k] = {"chosen": c[k], "baseline": b[k], "saved": b[k] - c[k],
                  "saved_fraction": _r((b[k] - c[k]) / b[k], 4) if b[k] else None}
    return out


def _scene_checks(cfg, theta, wch, cost, args) -> list:
    rows = []
    nxt = theta.get("next")
    if theta.get("forced"):
        rows.append({"knob": "theta_max_deg", "value": cfg.theta_max_deg,
                     "result": "forced on the command line (--theta-max)"})
    elif nxt is None:
        rows.append({"knob": "theta_max_deg", "value": cfg.theta_max_deg,
                     "result": "no smaller value on the ladder" if not theta.get("over_budget")
                     else "the widest value already exceeds the split budget"})
    else:
        c2, err = _try_cost(cfg, theta_max_deg=nxt["theta_max_deg"])
        rows.append({"knob": "theta_max_deg", "value": cfg.theta_max_deg,
                     "step": nxt["theta_max_deg"], "cost": c2, "error": err,
                     "cheaper": (tuple(c2["key"]) < tuple(cost["key"])) if c2 else None,
                     "extra_triangles": nxt["extra"],
                     "at_least": bool(nxt.get("triangles_at_least")),
                     "fails": True,
                     "result": f"fails the split budget: {'>= ' if nxt.get('triangles_at_least') else ''}"
                               f"{nxt['extra']:.1%} extra triangles > {args.split_budget:.0%}"
                               + ("" if c2 is None or tuple(c2["key"]) < tuple(cost["key"])
                                  else " (and at equal other knobs it is not cheaper)")})
    if wch.get("forced"):
        rows.append({"knob": "w", "value": cfg.w, "result": "forced on the command line (--w)"})
    elif wch.get("prev") is None:
        rows.append({"knob": "w", "value": cfg.w,
                     "result": f"no smaller w among the choices {sorted(args.w_choices)}"})
    else:
        pv = wch["prev"]
        c2, err = _try_cost(cfg, w=pv["w"])
        rows.append({"knob": "w", "value": cfg.w, "step": pv["w"], "cost": c2, "error": err,
                     "cheaper": (tuple(c2["key"]) < tuple(cost["key"])) if c2 else None,
                     "texel_px": pv["texel_px"], "fails": True,
                     "result": f"fails the texel limit: lattice spacing {pv['texel_px']:.2f} px "
                               f"> {args.max_texel} px (95th percentile)"})
    return rows


def _try_cost(cfg, **kw):
    from ..model import ConfigError
    try:
        c = cost_of(cfg.replace(**kw))
        return {"multipliers": c["multipliers"], "operand_bits": c["operand_bits"],
                "key": c["key"]}, None
    except ConfigError as e:
        return None, str(e)


def _verilog(cfg, vdir: Path, error_triangles: int) -> dict:
    """``gen.verilog.emit`` of the processor; a failure (the generator missing or broken)
    is reported, not raised."""
    t0 = time.perf_counter()
    try:
        from .verilog import emit
    except Exception as e:                                     # noqa: BLE001
        msg = f"the Verilog generator (gen.verilog.emit) cannot be imported: {type(e).__name__}: {e}"
        _log(f"error: {msg}")
        return {"error": msg}
    _log(f"writing Verilog of {cfg.name} (gen.verilog.emit) ...")
    try:
        scd = emit(cfg, "processor", vdir, error_triangles=error_triangles,
                   log=lambda s: _log(f"  verilog: {s}"))
    except Exception as e:                                     # noqa: BLE001
        msg = f"gen.verilog.emit failed: {type(e).__name__}: {e}"
        _log(f"error: {msg}")
        return {"error": msg}
    paths = {k: os.path.relpath(v, vdir.parent) for k, v in scd.get("paths", {}).items()}
    return {"top": scd.get("top"), "latency": scd.get("latency"), "paths": paths,
            "seconds": _r(time.perf_counter() - t0, 1)}


def _synth(cfg, outdir: Path, timeout: float) -> dict:
    """Yosys area of the processor (``gen.synth.synth_block``, no place and route); a
    failure or time-out is reported, not raised."""
    _log(f"synthesising {cfg.name} (gen.synth, time limit {timeout:.0f} s) ...")
    try:
        from .synth import synth_block
        r = synth_block(cfg, "processor", build_dir=str(outdir / "build"), pnr=False,
                        synth_timeout=timeout, log=lambda s: _log(f"  synth: {s}"))
    except Exception as e:                                     # noqa: BLE001
        return {"error": f"gen.synth failed: {type(e).__name__}: {e}"}
    if "error" in r:
        return {"error": r["error"]}
    return {"area": r.get("area"), "synth_seconds": r.get("synth_seconds")}


# --- reports -----------------------------------------------------------------------------------
def _knobs(c: dict) -> str:
    return (f"w={c['w']} theta_max={c['theta_max_deg']:g} deg_cos={c['deg_cos']} "
            f"deg_recip={c['deg_recip']} deg_dich={c['deg_dich']} F={c['normal_frac']} "
            f"C={c['coef_frac']} G={c['guard']}")


def _err(m: dict) -> str:
    if not m or "error" in m:
        return (m or {}).get("error", "-")
    ge = ">= " if m.get("early_exit") else ""
    out = f"diffuse {ge}{m['diffuse_lsb']:.3f}, specular {ge}{m['specular_lsb']:.3f} LSB"
    wf = m.get("worst_found_lsb")      # the worst-light figure of a pruned search (model.sizing)
    if wf and not ge and (wf["diffuse"] < m["diffuse_lsb"] or wf["specular"] < m["specular_lsb"]):
        pts = m.get("points", {})
        got = [f"{wf[k]:.3f}" if pts.get(k, {}).get("searched") else "-"
               for k in ("diffuse", "specular")]
        out += (f" (worst light found {got[0]} / {got[1]}; the points not searched: "
                f"their proven bound)")
    return out


def _check_rows(rep: dict) -> list:
    rows = []
    for c in rep["checks"] + rep["scene_checks"]:
        step = f"{c['value']} -> {c['step']}" if "step" in c else f"{c['value']}"
        cost = c.get("cost")
        cs = f"{cost['multipliers']} / {cost['operand_bits']}" if cost else "-"
        rows.append((c["knob"], step, cs, _err(c.get("metrics")) if "metrics" in c else "-",
                     c["result"]))
    return rows


def _lights_text(rep: dict) -> str:
    crit = rep["lights"].get("criterion", {"mode": "scene"})
    if crit["mode"] == "worst":
        m = crit["material"]
        return (f"under the worst light direction found for every lattice point (material I_l = "
                f"{m['I_l']:g}, k_a = {m['k_a']:g}, k_d = {m['k_d']:g}, k_s = {m['k_s']:g}; "
                f"`--lights worst`, model.worst_light)")
    return (f"under the scene light and {rep['lights']['probe_lights']} seeded probe lights "
            f"(`--lights scene`)")


def summary_lines(rep: dict) -> list:
    ch, b, s = rep["chosen"], rep["baseline"], rep["savings"]
    r = rep["render"]["metrics"]
    lines = [
        f"{rep['mesh']['name']}: {rep['mesh']['triangles']} triangles (spread max "
        f"{rep['spread_deg']['max']} deg), theta_max {rep['split']['theta_max_deg']:g} deg: "
        f"split {rep['split']['split_input_triangles']} -> {rep['split']['triangles']} triangles",
        f"  lights   {_lights_text(rep)}",
        f"  chosen   {_knobs(ch['config'])}",
        f"           {ch['cost']['multipliers']} multipliers, {ch['cost']['operand_bits']} "
        f"operand bits; {_err(ch['metrics'])}",
        f"  baseline {b['config']['name']}: {b['cost']['multipliers']} multipliers, "
        f"{b['cost']['operand_bits']} operand bits; {_err(b['metrics'])}",
        f"  saved    {s['multipliers']['saved']} multipliers "
        f"({s['multipliers']['saved_fraction']:.1%}), {s['operand_bits']['saved']} operand bits "
        f"({s['operand_bits']['saved_fraction']:.1%}), MULT18 estimate "
        f"{s['mult18_estimate']['chosen']} vs {s['mult18_estimate']['baseline']}",
        "  next-cheaper steps (knob, step, multipliers / operand bits, error, result; cost = "
        "(multipliers, operand bits) lexicographic):",
    ]
    for row in _check_rows(rep):
        lines.append("    " + " | ".join(row))
    lines.append(f"  render {rep['camera']['width']}x{rep['camera']['height']}: colour PSNR "
                 f"{r['colour']['psnr_db']:.2f} dB, max {r['colour']['max_lsb']:.3f} LSB; "
                 f"diffuse max {r['diffuse']['max_lsb']:.3f}, specular max "
                 f"{r['specular']['max_lsb']:.3f} LSB -> "
                 f"{'within' if rep['render']['within_target'] else 'OUTSIDE'} the target; "
                 f"{rep['render']['triangles_per_s']['raster_and_texture']:.0f} triangles/s "
                 f"(raster + texture), {rep['render']['triangles_per_s']['model']:.0f}/s (model)")
    v = rep.get("verilog", {})
    if "error" in v:
        lines.append(f"  verilog  ERROR: {v['error']}")
    elif not v.get("skipped"):
        lines.append(f"  verilog  {v.get('paths', {}).get('verilog')} (+ sidecar "
                     f"{v.get('paths', {}).get('sidecar')})")
    return lines


def _md_table(head, rows) -> str:
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    out += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(out)


def report_markdown(rep: dict) -> str:
    m, ch, b = rep["mesh"], rep["chosen"], rep["baseline"]
    r = rep["render"]
    t = rep["target"]
    lines = [f"# Scene-sized processor: {m['name']}", "",
             f"Mesh `{m['source']}`: {m['triangles']} triangles, {m['vertices']} vertices "
             f"(input {m['input_triangles']} / {m['input_vertices']}); vertex normals: "
             f"{m['normals']}.", ""]
    if m["warnings"] or m["notes"]:
        lines += ["Repairs and notes:", ""] + [f"- warning: {w}" for w in m["warnings"]] + \
            [f"- {n}" for n in m["notes"]] + [""]
    sp = rep["spread_deg"]
    sc_ = rep["screen"]["split"]["max_edge_px"] or {}
    lines += [
        f"Normal spread per triangle: median {sp['p50']} deg, 95th percentile {sp['p95']} deg, "
        f"max {sp['max']} deg. Camera {rep['camera']['width']}x{rep['camera']['height']}, "
        f"fov {rep['camera']['fov_deg']} deg: longest projected edge median "
        f"{sc_.get('p50')} px, 95th percentile {sc_.get('p95')} px (after splitting).", "",
        f"**Target**: max error against the float reference <= {t['diffuse_lsb']} LSB diffuse, "
        f"<= {t['specular_lsb']} LSB specular ({t['out_bits']}-bit outputs, n = {t['spec_exp']}), "
        f"on all {rep['split']['triangles']} scene triangles " + _lights_text(rep) + ".", "",
        f"**Cost metric**: {rep['cost_metric']}.", "",
        "## theta_max and splitting", "",
        _md_table(["theta_max (deg)", "input triangles split", "triangles after", "extra",
                   "within budget"],
                  [(x["theta_max_deg"], x.get("split_input_triangles", "-"),
                    (">= " if x.get("triangles_at_least") else "") + str(x["triangles"]),
                    f"{x['extra']:.1%}", x.get("within_budget", "-"))
                   for x in rep["theta"]["ladder"]]), "",
        f"Chosen theta_max = {rep['split']['theta_max_deg']:g} deg: "
        f"{rep['split']['split_input_triangles']} triangles split (up to "
        f"{rep['split']['max_depth']} levels of 1-to-4 subdivision), "
        f"{rep['split']['triangles']} triangles shaded.", "",
        "## w (block size)", "",
        _md_table(["w", "S", "lattice spacing (px, 95th pct)", "within limit"],
                  [(x["w"], x["S"], f"{x['texel_px']:.2f}", x.get("ok", "-"))
                   for x in rep["w"]["rows"]]), "",
        "## Chosen configuration", "",
        f"`{_knobs(ch['config'])}` (form {ch['config']['form']}, var {ch['config']['var']}, "
        f"fit {ch['config']['fit']}, rounding {ch['config']['rounding']}); "
        f"error {_err(ch['metrics'])}. Searched: w, theta_max (scene constraints) and the "
        f"degrees and widths below (coordinate descent, steps of 1); held as in the `default` "
        f"preset: form, var, fit, rounding, overflow, pipeline; given: spec_exp, out_bits.", "",
        "### Next-cheaper step along each knob", "",
        _md_table(["knob", "step", "multipliers / operand bits", "error", "result"],
                  _check_rows(rep)), "",
        "(`>=`: the evaluation stopped at the first chunk of triangles that missed the target, "
        "so the full maximum is at least that.)", "",
        "## Against the generic configuration", "",
        _md_table(["", "chosen", f"baseline `{b['config']['name']}`", "saved"],
                  [(k, v["chosen"], v["baseline"],
                    f"{v['saved']} ({v['saved_fraction']:.1%})" if v["saved_fraction"] is not None else v["saved"])
                   for k, v in rep["savings"].items()]
                  + [("error on this scene", _err(ch["metrics"]), _err(b["metrics"]), "")]), "",
        "## Rendered proof", "",
        _md_table(["image", "max error (LSB)", "rms (LSB)", "max PNG codes", "PSNR (dB)"],
                  [(k, f"{v['max_lsb']:.3f}", f"{v['rms_lsb']:.3f}", v["max_png_codes"],
                    f"{v['psnr_db']:.2f}") for k, v in r["metrics"].items() if isinstance(v, dict)]), "",
        f"Bit-true vs float render, covered pixels ({r['metrics']['colour']['pixels']}): "
        f"{'within' if r['within_target'] else 'OUTSIDE'} the target. Files: "
        f"`{r['files']['bit']}`, `{r['files']['ref']}`, `{r['files']['diff']}` "
        f"(|difference| x {r['diff_gain']:g} / 255 per LSB).", "",
        f"Speed: {r['timing']['triangles']} triangles; model {r['timing']['model_s']:.3f} s, "
        f"float reference {r['timing']['reference_s']:.3f} s, raster {r['timing']['raster_s']:.3f} s,"
        f" texturing both images {r['timing']['shade_s']:.3f} s -> "
        f"{r['triangles_per_s']['raster_and_texture']:.0f} triangles/s raster + texture, "
        f"{r['triangles_per_s']['end_to_end']:.0f} triangles/s with the bit-true model.", "",
        f"Search: {rep['search']['evaluations']} evaluations, {rep['search']['seconds']} s.", ""]
    v = rep.get("verilog", {})
    lines += ["## Verilog", ""]
    if v.get("skipped"):
        lines += ["Skipped (--no-verilog).", ""]
    elif "error" in v:
        lines += [f"**Error**: {v['error']}", ""]
    else:
        lines += [f"`{v['paths'].get('verilog')}` and its sidecar `{v['paths'].get('sidecar')}` "
                  f"(top `{v['top']}`, latency {v['latency']}).", ""]
    if "synth" in rep:
        lines += ["## Synthesis (yosys synth_ecp5)", "", "```", json.dumps(rep["synth"], indent=1),
                  "```", ""]
    return "\n".join(lines)


def _brief(rep: dict) -> dict:
    return {"mesh": rep["mesh"]["name"], "triangles": rep["split"]["triangles"],
            "chosen": {k: rep["chosen"]["config"][k] for k in
                       ("w", "theta_max_deg", "deg_cos", "deg_recip", "deg_dich", "normal_frac",
                        "coef_frac", "guard")},
            "lights": rep["lights"].get("criterion", {}).get("mode", "scene"),
            "chosen_metrics": rep["chosen"]["metrics"], "savings": rep["savings"],
            "baseline_metrics": rep["baseline"]["metrics"],
            "render": rep["render"]["metrics"], "within_target": rep["render"]["within_target"],
            "checks": [(c["knob"], c.get("step"), c["result"]) for c in
                       rep["checks"] + rep["scene_checks"]],
            "verilog": rep.get("verilog")}


def summary_markdown(reports: list) -> str:
    rows = []
    for rep in reports:
        ch, s, r = rep["chosen"], rep["savings"], rep["render"]["metrics"]
        rows.append((rep["mesh"]["name"], rep["split"]["triangles"], _knobs(ch["config"]),
                     f"{s['multipliers']['chosen']} vs {s['multipliers']['baseline']}",
                     _err(ch["metrics"]), _err(rep["baseline"]["metrics"]),
                     f"{r['colour']['psnr_db']:.2f}", f"{r['colour']['max_lsb']:.2f}",
                     "yes" if rep["render"]["within_target"] else "NO"))
    return "\n".join(["# Scene-sized processors", "",
                      _md_table(["mesh", "triangles", "chosen", "multipliers vs baseline",
                                 "error (chosen)", "error (baseline)", "render PSNR (dB)",
                                 "render max colour LSB", "render within target"], rows), ""])
