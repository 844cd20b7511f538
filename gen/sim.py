"""``chebyshade sim``: the Amaranth RTL in Amaranth's simulator against the fast model.

``chebyshade sim [--preset P | --config F.json] [--block NAME] [-n N] [--seed S]
[--vcd FILE] [--json FILE]`` builds the processor (or ``--block NAME``, a block of
``rtl.blocks``; ``--k`` selects the point of ``nk``), feeds it ``N`` seeded random triangles
(``model.triangles``: vertex normals within ``theta_max`` and random lights; a block gets the
part of each triangle it works on) back to back, one per clock, and checks every output word
of every item and the ``o_valid`` timing against the fast model.  It prints PASS or FAIL with
the first mismatch (item, lattice point, signal, raw values and the model's value), the
latency and the simulation speed, and exits 1 on any mismatch.

``--json FILE`` keys: ``config``, ``block``, ``items``, ``seed``, ``latency``, ``pass``,
``mismatching_elements``, ``first_mismatch`` (``item``, ``port``, ``index``, ``rtl``,
``model``, and for lattice ports ``i``, ``j``, ``component``), ``build_seconds`` (elaboration
and simulator compilation), ``sim_seconds``, ``items_per_second``, ``cycles_per_second``.
"""
from __future__ import annotations

import sys
import time

import numpy as np

from .args import (STDOUT, UsageError, add_config_args, check_outputs, config_from_args,
                   json_stdout, nonneg_int, positive_int, write_json)

__all__ = ["add_parser", "run", "simulate_block", "describe_mismatch"]


def add_parser(sub):
    p = sub.add_parser("sim", help="simulate the Amaranth RTL and check it against the model",
                       description=__doc__)
    add_config_args(p)
    p.add_argument("--block", default="processor",
                   help="block of rtl.blocks.BLOCKS to simulate (default: processor)")
    p.add_argument("--k", type=nonneg_int, default=None,
                   help="point index of --block nk (default: w-1)")
    p.add_argument("-n", "--triangles", dest="n", type=positive_int, default=100,
                   help="number of seeded random triangles/items (default 100)")
    p.add_argument("--seed", type=nonneg_int, default=1)
    p.add_argument("--vcd", metavar="FILE", help="write a VCD waveform of the run")
    p.add_argument("--json", metavar="FILE", help="write the results as JSON ('-': standard "
                   "output, the summary then to standard error)")
    p.add_argument("--engine", choices=("amaranth", "verilator"), default="amaranth",
                   help="amaranth: the RTL in Amaranth's simulator (default); verilator: the "
                        "emitted Verilog in Verilator (gen.verilator; processor, basic_block, "
                        "dichotomy)")


def _lattice(dut, port: str, index: tuple) -> dict:
    """Where an element of an output sits, by the port's named axes (lattice point ``j``,
    ``i``, row point ``t``, ``component`` x/y/z)."""
    out = {}
    for (axis, _), k in zip(dut.ports[port].axes, index):
        if axis == "xyz":
            out["component"] = "xyz"[k]
        else:
            out[axis] = int(k)
    return out


def describe_mismatch(dut, mm) -> tuple[str, dict]:
    """Human line and JSON record of a :class:`rtl.sim.Mismatch`."""
    rec = {"item": mm.item, "port": mm.port, "index": list(mm.index), "rtl": mm.rtl,
           "model": mm.model}
    if mm.port == "o_valid":
        return (f"o_valid wrong in cycle {mm.item}: rtl {mm.rtl}, expected {mm.model} "
                f"({mm.count} cycle(s) wrong; latency {dut.latency})"), rec
    fmt = dut.elements[mm.port].fmt
    where = _lattice(dut, mm.port, mm.index)
    rec.update(where)
    rec.update(rtl_value=mm.rtl * fmt.ulp, model_value=mm.model * fmt.ulp)
    at = ", ".join(f"{k}={v}" for k, v in where.items()) or f"index {list(mm.index)}"
    return (f"item {mm.item}, {mm.port} at {at}: rtl raw {mm.rtl} ({mm.rtl * fmt.ulp:.8g}) "
            f"!= model raw {mm.model} ({mm.model * fmt.ulp:.8g}) in {fmt}; "
            f"{mm.count} element(s) differ"), rec


def simulate_block(cfg, block: str = "processor", n: int = 100, seed: int = 1, k=None,
                   vcd=None, progress=None) -> dict:
    """Build, simulate and check ``block``; returns the JSON record (see module doc)."""
    from ..rtl.blocks import BLOCKS
    from ..rtl.sim import compare, expected, simulate, stimulus
    cls = BLOCKS[block]
    t0 = time.perf_counter()
    try:
        dut = cls(cfg=cfg, k=k) if (k is not None and block == "nk") else cls.default(cfg)
    except ValueError as e:             # e.g. nk's k out of range, a block of another arch
        from ..model import ConfigError
        raise ConfigError(str(e)) from None
    t_elab = time.perf_counter() - t0
    if cls.STREAM:
        return _simulate_stream(cfg, dut, block, n, seed, t_elab)
    ins = stimulus(dut, n, seed=seed)
    want = expected(dut, ins)
    t1 = time.perf_counter()
    res = simulate(dut, ins, vcd=vcd, progress=progress)
    t_total = time.perf_counter() - t1
    mm = compare(res, want)
    rec = {"config": cfg.to_dict(), "block": block, "items": n, "seed": seed,
           "latency": dut.latency, "pass": mm is None,
           "mismatching_elements": 0 if mm is None else mm.count, "first_mismatch": None,
           "build_seconds": t_elab + (t_total - res.seconds), "sim_seconds": res.seconds,
           "items_per_second": res.items_per_second,
           "cycles_per_second": res.cycles / res.seconds if res.seconds else 0.0}
    if block == "nk":
        rec["k"] = dut.k
    if mm is not None:
        line, mrec = describe_mismatch(dut, mm)
        rec["first_mismatch"] = mrec
        rec["first_mismatch_text"] = line
    return rec


#: the streaming processor's bench: the source offers a triangle with this probability per
#: clock, the sink is ready with this one (seeded), after 3 triangles at full rate
STREAM_P_VALID, STREAM_P_READY = 0.8, 0.7


def _simulate_stream(cfg, dut, block, n, seed, t_elab) -> dict:
    """The streaming processor in Amaranth's simulator on ``n`` seeded random triangles with
    input bubbles and output backpressure (:func:`rtl.stream.simulate`): every beat against
    the fast model (:func:`rtl.stream.expected_beats`), and II / latency measured on the
    first triangles (offered at full rate) against the component's."""
    from ..model.api import quantise_inputs
    from ..model.triangles import random_lights, random_triangles
    from ..rtl.stream import expected_beats, simulate, unpack_beat
    tris = random_triangles(n, cfg.theta_max_deg, seed=seed)
    q = quantise_inputs(tris, cfg, random_lights(tris, seed=seed))
    calm = 3 * dut.ii + dut.latency + cfg.S + 2
    run = simulate(dut, q, p_valid=STREAM_P_VALID, p_ready=STREAM_P_READY, seed=seed, calm=calm)
    want = expected_beats(cfg, q)
    first, count = None, 0
    for k, e in enumerate(want):
        if k >= len(run.beats):
            count += 1
            first = first or {"item": k // cfg.S, "row": k % cfg.S, "field": "beat",
                              "text": f"beat {k} missing"}
            continue
        g = unpack_beat(cfg, run.beats[k])
        for f, v in e.items():
            if not np.array_equal(np.asarray(g[f]), np.asarray(v)):
                count += 1
                first = first or {"item": k // cfg.S, "row": k % cfg.S, "field": f,
                                  "text": f"triangle {k // cfg.S}, row {k % cfg.S}: {f} rtl "
                                          f"{np.asarray(g[f]).tolist()} != model "
                                          f"{np.asarray(v).tolist()}"}
    full = [t for t in range(n - 1) if run.accepted[t + 1] < calm]
    ii = sorted({run.accepted[t + 1] - run.accepted[t] for t in full})
    lat = sorted({run.first_valid[t * cfg.S] - run.accepted[t] for t in range(min(n, 3))
                  if run.first_valid[t * cfg.S] < calm})
    ok = first is None and len(run.beats) == len(want) and ii in ([], [dut.ii]) and \
        lat in ([], [dut.latency])
    rec = {"config": cfg.to_dict(), "block": block, "items": n, "seed": seed,
           "latency": dut.latency, "ii": dut.ii, "measured_ii": ii, "measured_latency": lat,
           "p_valid": STREAM_P_VALID, "p_ready": STREAM_P_READY, "pass": ok,
           "mismatching_elements": count, "first_mismatch": first,
           "build_seconds": t_elab, "sim_seconds": run.seconds,
           "items_per_second": run.triangles_per_second(),
           "cycles_per_second": run.cycles / run.seconds if run.seconds else 0.0}
    if first is not None:
        rec["first_mismatch_text"] = first["text"]
    elif not ok:
        rec["first_mismatch_text"] = (f"II {ii} / latency {lat} measured, the component "
                                      f"states {dut.ii} / {dut.latency}")
    return rec


@json_stdout
def run(args) -> int:
    check_outputs(args, files=("json", "vcd"), dirs=("build_dir",))
    cfg = config_from_args(args)
    if getattr(args, "engine", "amaranth") == "verilator":
        if args.json == STDOUT:
            raise UsageError("--json -: not supported with --engine verilator yet; give a file")
        from .verilator import run_cli
        return run_cli(cfg, args)
    from ..model import ConfigError
    from ..rtl.blocks import BLOCKS
    if args.n < 1:
        raise ConfigError(f"-n must be a positive number of triangles, not {args.n}")
    if args.block not in BLOCKS:
        raise ConfigError(f"unknown block {args.block!r}; known blocks: {sorted(BLOCKS)}")
    item = BLOCKS[args.block].ITEM
    print(f"chebyshade sim: {args.block} of config {cfg.name!r} (w={cfg.w}, form={cfg.form}, "
          f"var={cfg.var}, F={cfg.normal_frac}, C={cfg.coef_frac}, pipeline={cfg.pipeline}), "
          f"{args.n} {item}s, seed {args.seed}", file=sys.stderr)
    tty = sys.stderr.isatty()

    def progress(done, total):
        if tty:
            print(f"\r  simulated {done}/{total} {item}s", end="", file=sys.stderr, flush=True)
    if args.vcd:
        from pathlib import Path
        Path(args.vcd).parent.mkdir(parents=True, exist_ok=True)
    rec = simulate_block(cfg, args.block, args.n, args.seed, k=args.k, vcd=args.vcd,
                         progress=progress)
    if tty:
        print(file=sys.stderr)
    verdict = "PASS" if rec["pass"] else "FAIL"
    print(f"{verdict}: {args.n} {item}s, every output bit-exact with the model"
          if rec["pass"] else f"{verdict}: {rec['first_mismatch_text']}")
    rate = (f"II {rec['ii']} clocks per {item} (with input bubbles p={rec['p_valid']} and "
            f"output backpressure p={rec['p_ready']})" if "ii" in rec else f"one {item} per clock")
    print(f"latency {rec['latency']} cycles, {rate}; build {rec['build_seconds']:.2f} s, "
          f"simulation {rec['sim_seconds']:.2f} s = {rec['items_per_second']:.1f} {item}s/s "
          f"({rec['cycles_per_second']:.1f} cycles/s)")
    if args.vcd:
        print(f"wrote {args.vcd}")
    if args.json:
        print(write_json(rec, args.json) or "wrote the JSON to standard output")
    return 0 if rec["pass"] else 1
