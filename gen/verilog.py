"""``chebyshade verilog``: Verilog of a block, its JSON sidecar, Verilator waivers and a
FuseSoC core.

``chebyshade verilog [--preset P | --config F.json] [--block NAME] -o DIR`` writes

- ``DIR/<top>.v``: the netlist (``amaranth.back.verilog.convert`` of ``rtl.blocks``);
  ``<top>`` is ``chebyshade_<block>``, e.g. ``chebyshade_processor``;
- ``DIR/<top>.json``: the sidecar (DESIGN §6), everything needed to instantiate and drive
  the core without reading Python: ``top``, the full ``config``, the ``derived`` formats,
  ``latency``, ``clock``/``reset``, ``throughput``, ``ports`` (name, dir, width and, for
  packed data, element format, count, dims and packing order) and the valid lattice points;
- ``DIR/<top>.vlt``: the Verilator waivers of the generated netlist (see :data:`WAIVERS`);
- ``DIR/<top>.core``: a FuseSoC CAPI2 core (``gen.fusesoc``);
- ``DIR/<top>_cells.v`` (only with ``dsp = ecp5``): a simulation model of the vendor cells the
  netlist instantiates (Lattice MULT18X18D, :func:`rtl.dsp.ecp5_sim_model`; in a streaming
  processor also the output FIFO's DP16KD, :func:`rtl.ebr.ecp5_sim_model`), for Verilator
  and other simulators; synthesis uses the vendor's own cells and must not read it.  The
  sidecar's ``cells`` entry names the DSP cell and its count, every cell in ``instances``,
  and this file.

Packing rule (every packed port): the port is a flat vector of ``count`` elements of
``element.width`` bits; element ``k`` (row-major over ``dims``, i.e. the packing order
``[j][i][xyz]`` means ``k = (j*S + i)*3 + xyz``) sits at bits ``[k*W, (k+1)*W)``; signed
elements are two's complement.

The sidecar's port list is the component's own port declarations (:attr:`rtl.blocks._Block.ports`:
format, axes, role, doc — checked against the datapath when the component is built), checked
once more against the port declarations of the emitted Verilog: nothing here restates them.
"""
from __future__ import annotations

import hashlib
import json
import os
import re
import sys
import time
from pathlib import Path

from ..model import ConfigError
from ..rtl.blocks import BLOCKS, CONTROL

__all__ = ["WAIVERS", "top_name", "block_class", "elaborate", "to_verilog", "verilog_ports",
           "sidecar", "waiver_text", "emit", "generate", "source_hash", "config_hash", "lint",
           "top_port_warnings",
           "add_parser", "run"]

#: Verilator -Wall waivers of the generated netlist (only for the netlist file, through a
#: ``.vlt`` configuration file; the harnesses are linted without them).  Each is a property
#: of Yosys' ``write_verilog`` output of a correct design, not of the design:
WAIVERS = {
    "WIDTHEXPAND": "write_verilog emits `assign $n = $signed(a) + $signed(b)` with operands "
                   "narrower than the result and relies on Verilog's context-determined sign "
                   "extension, which is exactly the Amaranth semantics (every such line is "
                   "generated; none is hand-written)",
    "UNUSEDSIGNAL": "(a) exact full-width intermediates (products, sums) of which the quantiser "
                    "keeps a slice, so the dropped low/high bits are unused by construction; "
                    "(b) named copies of internal signals (K_0, D_1, N3_2, ...) that Yosys keeps "
                    "for waveform debugging.  gen.verilog.lint checks separately that no port "
                    "of the top is unused",
    "PROCASSINIT": "pipeline registers are declared with their reset value as initial value "
                   "(`reg x = 0;`, Amaranth's power-on state) and assigned in an always block",
}


#: further waivers of the streaming cores' netlists only (blocks with STREAM set)
STREAM_WAIVERS = {
    "DECLFILENAME": "a streaming core is emitted as a hierarchy in one file: one module per "
                    "unit, named <top>.<path> by Amaranth; only <top> matches the file name",
    "CASEINCOMPLETE": "its muxes switch on the slot phase (0 .. II-1, II not a power of two) "
                      "and assign a signal in some phases only: Yosys writes the signal's "
                      "default (or its hold) before the `casez` and leaves out the empty "
                      "default branch, which is the Amaranth semantics",
}


#: further waiver of a netlist with instantiated vendor cells (``dsp = ecp5``)
CELL_WAIVERS = {
    "PINMISSING": "each MULT18X18D instance connects the ports of the configuration it uses "
                  "(A, B, C, SIGNEDA/B, SOURCEA/B, CLK0, CE0, RST0, P) and leaves the shift "
                  "chain (SRIA/SRIB, SROA/SROB), the unused clocks, enables and resets and the "
                  "ROA/ROB/ROC/SIGNEDP outputs unconnected, as yosys's own DSP mapping does",
}


def _waivers(top: str, cells: bool = False) -> dict:
    w = dict(WAIVERS)
    if top in {top_name(b) for b, c in BLOCKS.items() if c.STREAM}:
        w.update(STREAM_WAIVERS)
    if cells:
        w.update(CELL_WAIVERS)
    return w


def top_name(block: str) -> str:
    return f"chebyshade_{block}"


def block_class(block: str):
    """The :data:`rtl.blocks.BLOCKS` class of CLI block ``block`` (clear error if unknown)."""
    known = BLOCKS
    if block not in known:
        raise ConfigError(f"unknown block {block!r}; known blocks: {sorted(known)}")
    return known[block]


def _dsp_style(cfg) -> str:
    """The :mod:`rtl.dsp` style that ``cfg.dsp`` asks of the netlist."""
    return "ecp5" if cfg.dsp == "ecp5" else "behavioural"


def elaborate(cfg, block: str):
    """The RTL component of ``block`` for ``cfg``, with the block's default arguments
    (``nk``: the unit of the last interior point, k = w - 1, the widest coefficients).
    Built under ``cfg.dsp``'s multiplier style (:func:`rtl.dsp.dsp_style`); convert it with
    :func:`to_verilog` and ``cfg`` so that elaboration sees the same style."""
    from ..rtl.dsp import dsp_style
    with dsp_style(_dsp_style(cfg)):
        return block_class(block).default(cfg)


def to_verilog(comp, top: str, cfg=None) -> str:
    """Verilog text of ``comp`` with module name ``top`` (no source-location attributes,
    so the output does not depend on where the package is installed); elaborated under the
    multiplier style of ``cfg.dsp`` (``cfg`` None: the component's own ``cfg`` if any)."""
    from amaranth.back import verilog
    from ..rtl.dsp import dsp_style
    cfg = cfg if cfg is not None else getattr(comp, "cfg", None)
    with dsp_style(_dsp_style(cfg) if cfg is not None else "behavioural"):
        return verilog.convert(comp, name=top, emit_src=False)


#: the sidecar's ``cells`` entry per ``cfg.dsp`` (vendor cells the netlist instantiates)
_CELL_INFO = {
    "ecp5": {"family": "Lattice ECP5", "cell": "MULT18X18D",
             "doc": "every multiplier an instantiated MULT18X18D (18x18, REG_INPUTA/INPUTB/"
                    "PIPELINE/OUTPUT on CLK0, CE0 = the core's clock enable, RST0 low, GSR "
                    "disabled): synthesise with the vendor library (yosys synth_ecp5, "
                    "Lattice Diamond/Radiant); simulate with the model in `sim_model`"},
}


def cells_file(top: str) -> str:
    """File name of the vendor-cell simulation model written beside ``<top>.v``."""
    return f"{top}_cells.v"


#: further vendor cells a netlist of that ``cfg.dsp`` may instantiate, with their docs
_MORE_CELLS = {
    "ecp5": {"DP16KD": "block RAMs with their output registers (REGMODE_A = REGMODE_B = "
                       "OUTREG, GSR disabled; rtl/ebr.py): a streaming processor's output FIFO "
                       "(512 x 36 pseudo-dual-port, OCEA = OCEB), the specular tables at the "
                       "DSP-speed level (two-port ROMs, INITVAL_00-3F) and, with delay_ebr, "
                       "the delay lines' block-RAM stages (512 x 36 pseudo-dual-port written "
                       "every clock, read a fixed number of entries behind)"},
}


def _count_cells(text: str, cell: str) -> int:
    return len(re.findall(rf"^\s*{cell}\s", text, re.M))


def cell_entry(cfg, top: str, text: str):
    """The sidecar's ``cells`` entry (or None for a netlist of generic cells only): family,
    cell (the DSP) and its instance count in ``text``, ``instances`` (every vendor cell of the
    netlist with its count, e.g. the streaming processor's DP16KD too, and what it is), the
    simulation model's file name (one file modelling all of them)."""
    info = _CELL_INFO.get(cfg.dsp)
    if info is None:
        return None
    count = _count_cells(text, info["cell"])
    from ..model.target import target
    tgt = target(cfg.dsp)
    fit = next((d.name for d in tgt.devices if d.dsp >= count), None)
    inst = {info["cell"]: {"count": count, "doc": "every multiplier"}}
    for cell, doc in _MORE_CELLS.get(cfg.dsp, {}).items():
        if _count_cells(text, cell):
            inst[cell] = {"count": _count_cells(text, cell), "doc": doc}
    return {**info, "count": count, "instances": inst, "sim_model": cells_file(top),
            "smallest_device_by_dsp": fit,
            "smallest_device_doc": f"the smallest {tgt.family} device with at least {count} "
                                   f"{info['cell']} (DSP count only; `chebyshade synth` places "
                                   f"and routes and reports LUT, FF, EBR and Fmax)"}


_DECL = re.compile(r"^\s*(input|output|inout)\s+(?:wire\s+|reg\s+)?(signed\s+)?"
                   r"(?:\[(\d+):(\d+)\]\s*)?\\?([A-Za-z_$][\w$]*)\s*;", re.M)


def verilog_ports(text: str, top: str) -> list:
    """Ports of module ``top`` as declared in the Verilog text: [(name, dir, width)] in the
    order of the module header."""
    m = re.search(rf"^module\s+\\?{re.escape(top)}\s*\(([^)]*)\)\s*;(.*?)^endmodule", text,
                  re.M | re.S)
    if not m:
        raise ValueError(f"module {top} not found in the Verilog")
    order = [p.strip().lstrip("\\") for p in m.group(1).split(",") if p.strip()]
    decl = {}
    for d in _DECL.finditer(m.group(2)):
        hi, lo = d.group(3), d.group(4)
        width = int(hi) - int(lo) + 1 if hi is not None else 1
        decl[d.group(5)] = ({"input": "in", "output": "out", "inout": "inout"}[d.group(1)], width)
    missing = [p for p in order if p not in decl]
    if missing:
        raise ValueError(f"module {top}: no declaration for port(s) {missing}")
    return [(p, *decl[p]) for p in order]


def config_hash(cfg) -> str:
    return hashlib.sha256(json.dumps(cfg.to_dict(), sort_keys=True).encode()).hexdigest()[:16]


def source_hash() -> str:
    """Hash of everything the netlist depends on: the model, the RTL, this generator and
    the Amaranth version."""
    import amaranth
    root = Path(__file__).resolve().parent.parent
    h = hashlib.sha256(amaranth.__version__.encode())
    for sub in ("model", "rtl"):
        for p in sorted((root / sub).glob("*.py")):
            h.update(p.name.encode())
            h.update(p.read_bytes())
    h.update(Path(__file__).read_bytes())
    return h.hexdigest()[:16]


def _port_entry(name, direction, width, port):
    e = {"name": name, "dir": direction, "width": width, "role": port.role}
    if port.format == "bit" and not port.axes:       # a one-bit flag: a plain wire
        e["doc"] = port.doc
        return e
    f = port.fmt
    if port.count * f.width != width:
        raise ValueError(f"port {name}: {port.count} x {f.width} = {port.count * f.width} bits "
                         f"({port.format} {f}), the netlist has {width}")
    e.update({
        "element": {"format": port.format, "signed": f.signed, "int_bits": f.int_bits,
                    "frac_bits": f.frac_bits, "width": f.width},
        "count": port.count,
        "dims": [{"name": n, "size": s} for n, s in port.axes],
        "order": "".join(f"[{n}]" for n, _ in port.axes),
        "packing": f"element k (row-major over dims) at bits [k*{f.width}, (k+1)*{f.width})",
        "doc": port.doc,
    })
    return e


def stream_sidecar(cfg, block: str, comp, text: str, expected_error: dict | None = None) -> dict:
    """The sidecar of a streaming core (:class:`rtl.stream.StreamProcessor`): the ports as the Verilog
    declares them, checked against the component's own protocol description
    (``comp.protocol()``: payload fields with offsets and formats, beats, order, first/last,
    II, latency, beat offsets, the stall rule), which is recorded under ``protocol``."""
    import amaranth
    from ..model.lattice import lattice_map
    top = top_name(block)
    vports = verilog_ports(text, top)
    vmap = {n: (d, w) for n, d, w in vports}
    proto = comp.protocol()
    want = {"clk": ("in", 1), "rst": ("in", 1)}
    roles = {"clk": ("clock", "clock"), "rst": ("reset", "reset")}
    for side, d in (("input", "in"), ("output", "out")):
        st = proto[side]
        back = "out" if d == "in" else "in"
        want.update({st["payload"]: (d, st["width"]), st["valid"]: (d, 1), st["ready"]: (back, 1)})
        roles.update({st["payload"]: (f"{side}_payload", f"{side} payload ({st['beat']}); "
                                                         f"fields in protocol.{side}"),
                      st["valid"]: (f"{side}_valid", f"{side} beat valid"),
                      st["ready"]: (f"{side}_ready", f"{side} beat accepted")})
        end = max(f["offset"] + f["width"] for f in st["fields"])
        if end != st["width"]:
            raise ValueError(f"{top}: {side} fields end at bit {end}, payload has {st['width']}")
    if vmap != want:
        raise ValueError(f"{top}: Verilog ports {vmap} != protocol ports {want}")
    ports = [{"name": n, "dir": d, "width": w, "role": roles[n][0], "doc": roles[n][1]}
             for n, d, w in vports]
    valid = lattice_map(cfg.w)[3]
    sc = {
        "format": "chebyshade-sidecar/1", "top": top, "block": block, "file": f"{top}.v",
        "config_hash": config_hash(cfg), "config": cfg.to_dict(),
        "derived": cfg.derived.to_json(),
        "latency": proto["latency"],
        "clock": {"port": "clk", "edge": "posedge"},
        "reset": {"port": "rst", "active": "high", "synchronous": True,
                  "doc": "clears the pipeline's valid bits, slot phase and output FIFO; hold "
                         ">= 1 clock"},
        "throughput": {"items_per_clock": 1 / proto["initiation_interval"], "item": comp.ITEM,
                       "initiation_interval": proto["initiation_interval"],
                       "doc": f"one {comp.ITEM} every {proto['initiation_interval']} clocks, "
                              f"{proto['output']['beats_per_triangle']} output beats each"},
        "ports": ports,
        "protocol": proto,
        "packing": proto["packing"],
        "lattice": {"S": cfg.S, "w": cfg.w, "index": "[j][i]",
                    "valid": [[int(v) for v in row] for row in valid]},
        "generator": {"tool": "chebyshade", "amaranth": amaranth.__version__,
                      "source_hash": source_hash()},
    }
    if expected_error is not None:
        sc["expected_error"] = expected_error
    return sc


def sidecar(cfg, block: str, comp, text: str, expected_error: dict | None = None) -> dict:
    """The JSON sidecar of ``block`` (DESIGN §6) from the component and its Verilog."""
    import amaranth
    if BLOCKS[block].STREAM:
        return stream_sidecar(cfg, block, comp, text, expected_error)
    from amaranth.hdl import Shape
    from ..model.lattice import lattice_map
    top = top_name(block)
    vports = verilog_ports(text, top)
    vmap = {n: (d, w) for n, d, w in vports}
    declared = comp.ports
    sig = comp.signature.members
    ports = []
    for name, member in sig.items():
        if name not in vmap:
            raise ValueError(f"signature port {name} is missing from the Verilog of {top}")
        direction = "in" if member.flow.name == "In" else "out"
        width = Shape.cast(member.shape).width
        if vmap[name] != (direction, width):
            raise ValueError(f"port {name}: signature {direction}[{width}], Verilog "
                             f"{vmap[name][0]}[{vmap[name][1]}]")
        if name in CONTROL:
            if width != 1:
                raise ValueError(f"control port {name} has width {width}, not 1")
            role, doc = CONTROL[name]
            ports.append({"name": name, "dir": direction, "width": 1, "role": role, "doc": doc})
        elif name in declared:
            ports.append(_port_entry(name, direction, width, declared[name]))
        else:
            raise ValueError(f"{top}: port {name} has no declaration in rtl.blocks")
    extra = [n for n, _, _ in vports if n not in sig]
    clock = reset = None
    for n in extra:
        if n == "clk":
            clock = {"port": "clk", "edge": "posedge"}
        elif n == "rst":
            reset = {"port": "rst", "active": "high", "synchronous": True,
                     "doc": "clears the valid pipeline; hold >= 1 clock"}
        else:
            raise ValueError(f"{top}: unexpected Verilog port {n}")
    for n, d, w in vports:
        if n in ("clk", "rst") and (d, w) != ("in", 1):
            raise ValueError(f"{top}: port {n} is {d}[{w}]")
    order = {n: i for i, (n, _, _) in enumerate(vports)}
    ports += [{"name": n, "dir": "in", "width": 1, "role": "clock" if n == "clk" else "reset",
               "doc": "clock" if n == "clk" else "reset"} for n in ("clk", "rst") if n in order]
    latency = int(comp.latency)
    if latency > 0 and clock is None:
        raise ValueError(f"{top}: latency {latency} but no clock port")
    item = comp.ITEM
    sc = {
        "format": "chebyshade-sidecar/1",
        "top": top,
        "block": block,
        "file": f"{top}.v",
        "config_hash": config_hash(cfg),
        "config": cfg.to_dict(),
        "derived": cfg.derived.to_json(),
        "latency": latency,
        "clock": clock,
        "reset": reset,
        "throughput": {"items_per_clock": 1, "item": item,
                       "doc": f"one {item} per clock, back to back; o_valid follows i_valid "
                              f"after `latency` clocks" + ("" if latency else
                                                           " (combinational: no clock)")},
        "ports": ports,
        "packing": "element k of a packed port (row-major over its dims, as in its `order`) "
                   "occupies bits [k*W, (k+1)*W); signed elements are two's complement; value "
                   "= raw / 2**frac_bits",
        "generator": {"tool": "chebyshade", "amaranth": amaranth.__version__,
                      "source_hash": source_hash()},
    }
    if block == "processor":
        valid = lattice_map(cfg.w)[3]
        S = cfg.S
        sc["lattice"] = {
            "S": S, "w": cfg.w, "index": "[j][i]",
            "doc": "valid[j][i] is 1 for lattice points inside the triangle; outputs at the "
                   "other points (the quadrant i, j > w-1) are 0",
            "valid_count": int(valid.sum()),
            "valid": [[int(v) for v in row] for row in valid],
        }
    if block == "basic_block":
        sc["row"] = {"w": cfg.w, "doc": "o_normals[t] is N_{t+1}; N_1 = A and N_w = B pass "
                                        "through"}
    if expected_error is not None:
        sc["expected_error"] = expected_error
    return sc


def waiver_text(top: str, cells: bool = False) -> str:
    """The Verilator configuration file with the documented waivers for ``<top>.v``."""
    lines = ["`verilator_config",
             f"// Lint waivers (-Wall) for the generated netlist {top}.v only (Amaranth ->",
             "// Yosys write_verilog).  Each is a property of the generated code, not of the",
             "// design; see gen/verilog.py WAIVERS.  Usage: pass this file before "
             f"{top}.v on the command line."]
    for rule, why in _waivers(top, cells).items():
        lines.append(f"// {rule}: {why}")
        lines.append(f'lint_off -rule {rule} -file "*{top}.v"')
    return "\n".join(lines) + "\n"


def _expected_error(cfg, n_triangles: int):
    """``model.errors.measure`` summary (None if that module is absent)."""
    try:
        from ..model.errors import measure
    except ImportError:
        return None
    from ..model.tight_bound import tight_bound
    r = measure(cfg, n_triangles, with_bound=False)
    keep = {k: r[k] for k in ("normals", "diffuse", "specular") if k in r}
    keep["triangles"] = r.get("triangles", n_triangles)
    keep["seed"] = r.get("seed")
    keep["doc"] = ("normals/diffuse/specular: sample maxima, model.errors.measure against the "
                   "float reference over the seeded set (a measurement, not a bound); bound: "
                   "proven for every triangle within theta_max and every light")
    b = tight_bound(cfg)
    keep["bound"] = {k: b[k] for k in ("angle_deg", "length", "normal_ulp", "diffuse_lsb",
                                       "specular_lsb", "method") if k in b}
    return keep


def emit(cfg, block: str, outdir, error_triangles: int = 2000, log=None) -> dict:
    """Write ``<top>.v``, ``.json``, ``.vlt`` and ``.core`` into ``outdir``; returns the
    sidecar (with ``paths``, not written to the JSON)."""
    from . import fusesoc
    log = log or (lambda s: None)
    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    top = top_name(block)
    t0 = time.perf_counter()
    log(f"elaborating {block_class(block).__name__} ...")
    comp = elaborate(cfg, block)
    log("converting to Verilog ...")
    text = to_verilog(comp, top, cfg)
    t1 = time.perf_counter()
    err = _expected_error(cfg, error_triangles) if (block in ("processor", "stream_processor")
                                                   and error_triangles) else None
    sc = sidecar(cfg, block, comp, text, err)
    sc["generator"]["convert_seconds"] = round(t1 - t0, 2)
    cells = cell_entry(cfg, top, text)
    paths = {"verilog": out / f"{top}.v", "sidecar": out / f"{top}.json",
             "waivers": out / f"{top}.vlt", "core": out / f"{top}.core"}
    files = {}
    if cells is not None:
        from ..rtl import dsp, ebr
        sc["cells"] = cells
        paths["cells"] = out / cells["sim_model"]
        # the model's own lint properties (one module named after the cell, not the file;
        # registers with a power-on value and a reset) are waived inside it
        models = {"MULT18X18D": dsp.ecp5_sim_model, "DP16KD": ebr.ecp5_sim_model}
        files[paths["cells"]] = ("/* verilator lint_off DECLFILENAME */\n"
                                 "/* verilator lint_off PROCASSINIT */\n" +
                                 "".join(models[c]() for c in cells["instances"]))
    else:
        (out / cells_file(top)).unlink(missing_ok=True)     # a stale model of an earlier run
    # all files under temporary names first, then renamed: a failure leaves the old set
    from .args import replace_files
    files.update({paths["verilog"]: text, paths["waivers"]: waiver_text(top, cells is not None),
                  paths["core"]: fusesoc.core_text(sc),
                  paths["sidecar"]: json.dumps(sc, indent=1) + "\n"})
    replace_files(files)
    sc = dict(sc)
    sc["paths"] = {k: str(v) for k, v in paths.items()}
    return sc


def generate(cfg, block: str, build_dir="build", log=None) -> Path:
    """Cached :func:`emit`: ``build_dir/verilog/<top>-<config hash>-<source hash>/``.
    Returns the directory (its sidecar is ``<top>.json``)."""
    top = top_name(block)
    d = Path(build_dir) / "verilog" / f"{top}-{config_hash(cfg)}-{source_hash()}"
    if (d / f"{top}.json").exists() and (d / f"{top}.v").exists():
        return d
    tmp = d.with_name(d.name + f".tmp{os.getpid()}")
    emit(cfg, block, tmp, error_triangles=0, log=log)
    try:
        tmp.rename(d)
    except OSError:                       # another process won the race
        import shutil
        shutil.rmtree(tmp, ignore_errors=True)
    return d


def top_port_warnings(vtext: str, top: str, lint_text: str) -> list:
    """The lines of Verilator output ``lint_text`` that report a port of module ``top`` (in
    netlist ``vtext``) unused or undriven: an UNUSED/UNDRIVEN warning naming one of the top's
    ports at a line inside the top module.  A submodule's own port of the same name (the
    ``rst`` of a unit whose registers take no reset) is not a port of the top."""
    ports = {n for n, _, _ in verilog_ports(vtext, top)}
    lines = vtext.splitlines()
    first = next((i + 1 for i, ln in enumerate(lines)
                  if re.match(rf"\s*module\s+\\?{re.escape(top)}\s*\(", ln)), None)
    last = next((i + 1 for i in range(first or 0, len(lines))
                 if lines[i].strip() == "endmodule"), len(lines)) if first else len(lines)

    def in_top(ln):
        m = re.search(rf"{re.escape(top)}\.v:(\d+):", ln)
        return first is None or m is None or first <= int(m.group(1)) <= last
    return [ln for ln in lint_text.splitlines() if re.match(r"%Warning-(UNUSED|UNDRIVEN)", ln)
            and any(f"'{n}'" in ln for n in ports) and in_top(ln)]


def lint(vdir, top: str, waivers: bool = True) -> tuple:
    """``verilator --lint-only -Wall`` of ``vdir/<top>.v`` with the ``.vlt`` waivers: must
    print nothing.  Also lints without the waivers and fails if any warning names a port of
    the top as unused or undriven (an unused input bit is a design problem that no waiver
    may hide) or uses
    a rule outside :data:`WAIVERS`.  Returns ``(ok, report)``; ``report`` holds the
    unwaived warning counts per rule."""
    from .tools import run_tool
    vdir = Path(vdir)
    base = ["--lint-only", "-Wall", "--quiet", "--top-module", top]
    cells = vdir / cells_file(top)
    v = [str(vdir / f"{top}.v")] + ([str(cells)] if cells.exists() else [])
    p = run_tool(base + ([str(vdir / f"{top}.vlt")] if waivers else []) + v)
    out = (p.stdout + p.stderr).strip()
    ok = p.returncode == 0 and "%Warning" not in out and "%Error" not in out
    if not waivers:
        return ok, out
    raw = run_tool(base + v)
    text = raw.stdout + raw.stderr
    counts = {}
    for rule in re.findall(r"^%Warning-(\w+):", text, re.M):
        counts[rule] = counts.get(rule, 0) + 1
    bad = top_port_warnings((vdir / f"{top}.v").read_text(), top, text)
    bad += [f"rule {r} is not a documented waiver" for r in counts
            if r not in _waivers(top, cells.exists())]
    report = "\n".join([out] if out else []) + ("\n" if out else "") + \
        "unwaived -Wall warnings by rule: " + json.dumps(counts)
    if bad:
        ok = False
        report += "\n" + "\n".join(bad[:20])
    return ok, report


# --- CLI -----------------------------------------------------------------------------------
def add_parser(sub) -> None:
    from .args import add_config_args, nonneg_int
    p = sub.add_parser("verilog", help="write the Verilog, JSON sidecar and FuseSoC core",
                       description=__doc__.split("\n\n")[0])
    add_config_args(p)
    p.add_argument("--block", default="processor", choices=sorted(BLOCKS),
                   help="block to emit (default: processor)")
    p.add_argument("-o", "--out", required=True, metavar="DIR", help="output directory")
    p.add_argument("--lint", action="store_true", help="also run verilator --lint-only -Wall")
    p.add_argument("--error-triangles", type=nonneg_int, default=2000, metavar="N",
                   help="triangles for the expected-error figure (0: skip; default 2000)")


def _summary(sc: dict) -> list:
    cfg = sc["config"]
    fm = sc["derived"]["formats"]
    ins = [p for p in sc["ports"] if p["dir"] == "in"]
    outs = [p for p in sc["ports"] if p["dir"] == "out"]
    fs = lambda k: f"{'s' if fm[k]['signed'] else 'u'}({fm[k]['int_bits']},{fm[k]['frac_bits']})"  # noqa: E731
    lines = [
        f"{sc['top']}: config {cfg['name']!r} ({sc['config_hash']}), w={cfg['w']}, "
        f"form={cfg['form']}, var={cfg['var']}, pipeline={cfg['pipeline']}",
        f"  widths: normal {fs('normal')} = {fm['normal']['width']} b, light {fs('light')}, "
        f"out {fs('out')}",
        (f"  latency {sc['latency']} clock(s), 1 {sc['throughput']['item']} every "
         f"{sc['protocol']['initiation_interval']} clocks (II, R = "
         f"{sc['protocol']['units']['row_units']}), " if "protocol" in sc else
         f"  latency {sc['latency']} clock(s), 1 {sc['throughput']['item']}/clock, ") +
        (f"clock {sc['clock']['port']} (posedge), reset {sc['reset']['port']} (sync, high)"
         if sc["clock"] else "combinational (no clock, no reset)"),
        f"  ports: {len(sc['ports'])} ({len(ins)} in, {sum(p['width'] for p in ins)} bits; "
        f"{len(outs)} out, {sum(p['width'] for p in outs)} bits)",
    ]
    if sc.get("cells"):
        c = sc["cells"]
        more = "".join(f", {v['count']} x {k}" for k, v in c.get("instances", {}).items()
                       if k != c["cell"])
        lines.append(f"  cells: {c['count']} x {c['cell']}{more} ({c['family']}, instantiated "
                     f"with their registers; by DSP count the smallest device is "
                     f"{c['smallest_device_by_dsp'] or 'none of the family'}); simulation model "
                     f"{c['sim_model']}")
    if "protocol" in sc:
        shading = [f"shading datapath {sc['derived']['formats'].get('shade', fm['normal'])['frac_bits']} "
                   f"fraction bits", "I_l k per " + ("triangle" if cfg["shade_products"] == "triangle"
                                                    else "point"),
                   f"specular power from a 2^{cfg['spec_table']} table" if cfg["spec_table"]
                   else "specular power by square-and-multiply"]
        u = sc["protocol"]["units"]
        lines.append(f"  units: {u['basic_block_units']} basic block(s), {u['dichotomy_units']} "
                     f"dichotomy, {u['shade_units']} shade; " + ", ".join(shading))
        if "fifo_depth" in sc["protocol"]:
            lines.append(f"  free-running pipeline; output FIFO {sc['protocol']['fifo_depth']} "
                         f"beats in block RAM, input taken against its credits")
    e = sc.get("expected_error")
    if e:
        lines.append(f"  expected max error ({e['triangles']} triangles): normals "
                     f"{e['normals']['max_angle_deg']:.4g} deg, diffuse "
                     f"{e['diffuse']['max_lsb']:.3g} LSB, specular {e['specular']['max_lsb']:.3g} LSB")
        b = e.get("bound")
        if b and "angle_deg" in b:
            lines.append(f"  proven bound (every triangle within theta_max, every light): normals "
                         f"{b['angle_deg']:.4g} deg, diffuse {b['diffuse_lsb']:.3g} LSB, specular "
                         f"{b['specular_lsb']:.3g} LSB")
    return lines


def run(args) -> int:
    from .args import check_outputs, config_from_args
    check_outputs(args, dirs=("out",))
    cfg = config_from_args(args)
    log = lambda s: print(f"chebyshade verilog: {s}", file=sys.stderr, flush=True)  # noqa: E731
    sc = emit(cfg, args.block, args.out, error_triangles=args.error_triangles, log=log)
    for line in _summary(sc):
        print(line)
    for k in ("verilog", "sidecar", "waivers", "core", "cells"):
        if k in sc["paths"]:
            print(f"  wrote {sc['paths'][k]}" + ("  (simulation model of the vendor cells; "
                                                 "not for synthesis)" if k == "cells" else ""))
    if args.lint:
        ok, out = lint(args.out, sc["top"])
        print(f"  lint (verilator --lint-only -Wall, "
              f"{len(_waivers(sc['top'], bool(sc.get('cells'))))} documented waivers): "
              f"{'clean' if ok else 'FAILED'}")
        if not ok:
            print(out, file=sys.stderr)
            return 1
    return 0
