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

import json
import os
import sys
import time

from .args import add_config_args, config_from_args

__all__ = ["add_parser", "run", "simulate_block", "describe_mismatch"]


def add_parser(sub):
    p = sub.add_parser("sim", help="simulate the Amaranth RTL and check it against the model",
                       description=__doc__)
    add_config_args(p)
    p.add_argument("--block", default="processor",
                   help="block of rtl.blocks.BLOCKS to simulate (default: processor)")
    p.add_argument("--k", type=int, default=None,
                   help="point index of --block nk (default: w-1)")
    p.add_argument("-n", "--triangles", dest="n", type=int, default=100,
                   help="number of seeded random triangles/items (default 100)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--vcd", metavar="FILE", help="write a VCD waveform of the run")
    p.add_argument("--json", metavar="FILE", help="write the results as JSON")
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


def run(args) -> int:
    cfg = config_from_args(args)
    if getattr(args, "engine", "amaranth") == "verilator":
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
    rec = simulate_block(cfg, args.block, args.n, args.seed, k=args.k, vcd=args.vcd,
                         progress=progress)
    if tty:
        print(file=sys.stderr)
    verdict = "PASS" if rec["pass"] else "FAIL"
    print(f"{verdict}: {args.n} {item}s, every output bit-exact with the model"
          if rec["pass"] else f"{verdict}: {rec['first_mismatch_text']}")
    print(f"latency {rec['latency']} cycles, one {item} per clock; build {rec['build_seconds']:.2f} s, "
          f"simulation {rec['sim_seconds']:.2f} s = {rec['items_per_second']:.1f} {item}s/s "
          f"({rec['cycles_per_second']:.1f} cycles/s)")
    if args.vcd:
        print(f"wrote {args.vcd}")
    if args.json:
        d = os.path.dirname(args.json)
        if d:
            os.makedirs(d, exist_ok=True)
        with open(args.json, "w") as f:
            json.dump(rec, f, indent=2)
        print(f"wrote {args.json}")
    return 0 if rec["pass"] else 1
