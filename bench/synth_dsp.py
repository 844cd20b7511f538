"""Synthesise, place and route one block on an LFE5U-85F with its multipliers in a chosen
DSP style (rtl/dsp.py): LUT4, CCU2C, MULT18X18D, FF, Fmax, latency and the critical path.

    nice .venv/bin/python bench/synth_dsp.py --preset default --block basic_block \\
        --pipeline 4 --dsp ecp5 [--freq 250] [--seed 1] [--out build/synth_dsp]

The method is the project's ``chebyshade synth`` flow (gen/synth.py), restated here so that
the DSP style can be chosen: the block's Verilog (amaranth.back.verilog of rtl.blocks,
built under ``rtl.dsp.dsp_style``), a wrapper registering every input and output on ``clk``
(so every path starts and ends at a flip-flop), ``synth_ecp5 -noflatten`` (the block's own
cells counted apart from the wrapper's registers), ``flatten``, then ``nextpnr-ecp5 --85k
--out-of-context`` at a fixed seed with ``--timing-allow-fail``; Fmax is nextpnr's achieved
frequency of ``clk``.  Results go to ``OUT/<tag>/result.json`` and stdout.  A benchmark: its
numbers are quoted, never asserted in tests.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

from amaranth.back import verilog

from chebyshade.gen.synth import WRAPPER as TOP, _cells, wrapper_verilog
from chebyshade.gen.tools import nextpnr_exe, yosys_exe
from chebyshade.gen.verilog import verilog_ports
from chebyshade.model.config import Config, preset
from chebyshade.rtl.blocks import BLOCKS
from chebyshade.rtl.dsp import dsp_style

def wrapper(block_top: str, text: str) -> str:
    """gen.synth's registered wrapper around the block, from its Verilog ports."""
    ports = verilog_ports(text, block_top)
    names = {n for n, _, _ in ports}
    sc = {"top": block_top, "ports": [{"name": n, "dir": d, "width": w} for n, d, w in ports],
          "clock": {"port": "clk"} if "clk" in names else None,
          "reset": {"port": "rst"} if "rst" in names else None}
    return wrapper_verilog(sc)


def _critical(rep: dict) -> dict:
    """The clk->clk critical path of nextpnr's report: endpoints and the delay split."""
    for cp in rep.get("critical_paths", []):
        if cp.get("from") == "posedge clk" and cp.get("to") == "posedge clk":
            path = cp["path"]
            kinds = {}
            for seg in path:
                kinds[seg["type"]] = round(kinds.get(seg["type"], 0.0) + seg["delay"], 3)
            return {"from": path[0]["from"]["cell"], "to": path[-1]["to"]["cell"],
                    "delay_ns": round(sum(s["delay"] for s in path), 3), "by_type_ns": kinds,
                    "segments": [(s["type"], s["from"]["cell"], s["to"]["cell"], round(s["delay"], 3))
                                 for s in path]}
    return {}


def run(cfg: Config, block: str, dsp: str, out: Path, freq: float, seed: int) -> dict:
    tag = f"{cfg.name}-{block}-p{cfg.pipeline}-{dsp}"
    d = (out / tag).resolve()
    d.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    with dsp_style(dsp):
        comp = BLOCKS[block](cfg=cfg) if block != "nk" else BLOCKS[block](cfg=cfg, k=cfg.w - 1)
        lat = comp.latency
        text = verilog.convert(comp, name=block, emit_src=False)
    (d / "block.v").write_text(text)
    (d / "wrapper.v").write_text(wrapper(block, text))
    res = {"block": block, "config": cfg.name, "pipeline": cfg.pipeline, "dsp": dsp,
           "latency": lat, "device": "LFE5U-85F", "dir": str(d),
           "generate_seconds": round(time.perf_counter() - t0, 1)}
    script = (f"read_verilog block.v; read_verilog wrapper.v; synth_ecp5 -noflatten -top {TOP}; "
              f"tee -q -o stat.json stat -json; flatten; opt_clean; write_json synth.json")
    t0 = time.perf_counter()
    p = subprocess.run([yosys_exe(), "-q", "-l", "yosys.log", "-p", script], cwd=d,
                       capture_output=True, text=True)
    res["synth_seconds"] = round(time.perf_counter() - t0, 1)
    if p.returncode:
        res["error"] = "yosys: " + (p.stdout + p.stderr)[-1500:]
        return res
    cells = _cells(json.loads((d / "stat.json").read_text()), block)
    res["area"] = {"LUT4": cells.get("LUT4", 0), "CCU2C": cells.get("CCU2C", 0),
                   "MULT18X18D": cells.get("MULT18X18D", 0), "FF": cells.get("TRELLIS_FF", 0),
                   "cells": dict(sorted(cells.items()))}
    t0 = time.perf_counter()
    cmd = [nextpnr_exe(), "--85k", "--out-of-context", "--json", "synth.json", "--report",
           "report.json", "--freq", str(freq), "--timing-allow-fail", "--seed", str(seed),
           "--threads", "1", "-q", "-l", "nextpnr.log.txt"]
    p = subprocess.run(cmd, cwd=d, capture_output=True, text=True)
    res["pnr_seconds"] = round(time.perf_counter() - t0, 1)
    if p.returncode or not (d / "report.json").exists():
        res["error"] = "nextpnr: " + (p.stdout + p.stderr)[-1500:]
        return res
    rep = json.loads((d / "report.json").read_text())
    res["fmax_mhz"] = round(float(rep["fmax"]["clk"]["achieved"]), 2)
    res["freq_target_mhz"] = freq
    res["critical_path"] = _critical(rep)
    res["utilisation"] = {k: v["used"] for k, v in rep.get("utilization", {}).items() if v["used"]}
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--preset", default="default")
    ap.add_argument("--block", default="basic_block", choices=sorted(BLOCKS))
    ap.add_argument("--pipeline", type=int, default=4)
    ap.add_argument("--dsp", default="ecp5", choices=["behavioural", "infer", "ecp5"])
    ap.add_argument("--freq", type=float, default=250.0)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--out", default="build/synth_dsp")
    a = ap.parse_args(argv)
    cfg = preset(a.preset).replace(pipeline=a.pipeline)
    res = run(cfg, a.block, a.dsp, Path(a.out), a.freq, a.seed)
    (Path(res["dir"]) / "result.json").write_text(json.dumps(res, indent=1))
    short = {k: v for k, v in res.items() if k not in ("critical_path", "utilisation")}
    print(json.dumps(short, indent=1))
    cp = res.get("critical_path")
    if cp:
        print(f"critical path {cp['from']} -> {cp['to']}: {cp['delay_ns']} ns {cp['by_type_ns']}")
        for s in cp["segments"]:
            print("   ", s)
    return 0 if "error" not in res else 1


if __name__ == "__main__":
    sys.exit(main())
