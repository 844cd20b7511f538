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
- ``DIR/<top>.core``: a FuseSoC CAPI2 core (``gen.fusesoc``).

Packing rule (every packed port): the port is a flat vector of ``count`` elements of
``element.width`` bits; element ``k`` (row-major over ``dims``, i.e. the packing order
``[j][i][xyz]`` means ``k = (j*S + i)*3 + xyz``) sits at bits ``[k*W, (k+1)*W)``; signed
elements are two's complement.

The sidecar's port list is taken from the elaborated component's signature and checked
against the port declarations of the emitted Verilog and against the per-block layout table
(:data:`LAYOUTS`): a block whose ports drift from the table is an error, not a silent sidecar.
"""
from __future__ import annotations

import hashlib
import importlib
import json
import os
import re
import sys
import time
from dataclasses import dataclass
from pathlib import Path

__all__ = ["RTL_CLASSES", "layouts", "WAIVERS", "top_name", "rtl_class", "elaborate",
           "to_verilog", "verilog_ports", "sidecar", "waiver_text", "emit", "generate",
           "source_hash", "config_hash", "lint", "add_parser", "run"]

#: CLI block name -> class of ``rtl.blocks`` (all constructed as ``Cls(cfg=cfg)``)
RTL_CLASSES = {
    "processor": "Processor", "basic_block": "BasicBlock", "dichotomy": "Dichotomy",
    "cos_phi": "CosPhi", "recip": "Recip", "n2": "N2", "cheb": "Cheb", "nk": "Nk",
    "matrix_block": "MatrixBlock", "normal_block": "NormalBlock", "shade": "Shade",
    # the lerp-and-normalise baseline (cfg.arch = "lerp")
    "lerp_row": "LerpRow", "normalise": "Normalise", "lerp_block": "LerpBlock",
}

#: the module the blocks are taken from (a test or a development script may point it at a
#: stand-in with the same port contract)
RTL_MODULE = "chebyshade.rtl.blocks"

#: blocks of other RTL modules: block -> module (the class name is in RTL_CLASSES)
RTL_MODULES = {"stream_processor": "chebyshade.rtl.stream"}
RTL_CLASSES["stream_processor"] = "StreamProcessor"


@dataclass(frozen=True)
class Layout:
    """Element layout of one packed port: the format name in ``cfg.derived.formats`` and the
    dims (outermost first), e.g. ``(("j", S), ("i", S), ("xyz", 3))``."""

    fmt: str
    dims: tuple
    doc: str


def _layouts(cfg) -> dict:
    S, w = cfg.S, cfg.w
    xyz = (("xyz", 3),)
    vec = lambda doc: Layout("normal", xyz, doc)  # noqa: E731
    light = lambda doc: Layout("light", (), doc)  # noqa: E731
    return {
        "processor": {
            "i_na": vec("vertex normal A (lattice point i=0, j=0)"),
            "i_nb": vec(f"vertex normal B (i={S - 1}, j=0)"),
            "i_nc": vec(f"vertex normal C (i=0, j={S - 1})"),
            "i_l": vec("unit vector towards the light L"),
            "i_h": vec("unit half-way vector H"),
            "i_il": light("light intensity I_l in [0, 1]"),
            "i_ka": light("ambient coefficient k_a in [0, 1]"),
            "i_kd": light("diffuse coefficient k_d in [0, 1]"),
            "i_ks": light("specular coefficient k_s in [0, 1]"),
            "o_normals": Layout("normal", (("j", S), ("i", S), ("xyz", 3)),
                                "interpolated normals; i along A->B, j along A->C; points "
                                "outside the triangle (lattice.valid false) are 0"),
            "o_diffuse": Layout("out", (("j", S), ("i", S)),
                                "I_l (k_a + k_d max(0, N.L)), saturated; 0 outside the triangle"),
            "o_specular": Layout("out", (("j", S), ("i", S)),
                                 f"I_l k_s max(0, N.H)^{cfg.spec_exp}, saturated; 0 outside"),
        },
        "basic_block": {
            "i_a": vec("end normal A = N_1"),
            "i_b": vec(f"end normal B = N_{w}"),
            "o_normals": Layout("normal", (("t", w), ("xyz", 3)),
                                f"the row N_1 .. N_{w} (t = 0 is A, t = {w - 1} is B)"),
        },
        "dichotomy": {
            "i_a": vec("edge end normal A"),
            "i_b": vec("edge end normal B"),
            "o_m": vec("unit midpoint (A + B) / |A + B| (polynomial scale, no square root)"),
        },
    }


def layouts(cfg) -> dict:
    """Per-block packed-port layouts for ``cfg`` (blocks with a published port contract)."""
    return _layouts(cfg)


#: control ports every block has
CONTROL = {
    "i_valid": "input beat valid (a new item may be presented every clock; no backpressure)",
    "o_valid": "i_valid delayed by `latency` clocks (cleared by reset)",
    "o_flag": "out-of-range: some edge spans more than theta_max (outputs still defined)",
}

#: what one input beat of a block is
ITEMS = {"processor": "triangle", "basic_block": "row", "dichotomy": "edge"}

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
    "DECLFILENAME": "the streaming processor (block stream_processor) is emitted as a "
                    "hierarchy in one file: one module per unit, named <top>.<path> by Amaranth; "
                    "only <top> matches the file name",
    "CASEINCOMPLETE": "the streaming processor's muxes switch on the slot phase (0 .. II-1, II "
                      "not a power of two) and assign a signal in some phases only: Yosys writes "
                      "the signal's default (or its hold) before the `casez` and leaves out the "
                      "empty default branch, which is the Amaranth semantics",
    "PROCASSINIT": "pipeline registers are declared with their reset value as initial value "
                   "(`reg x = 0;`, Amaranth's power-on state) and assigned in an always block",
}


def top_name(block: str) -> str:
    return f"chebyshade_{block}"


def rtl_class(block: str):
    """The ``rtl.blocks`` class of CLI block ``block`` (clear error if unknown/absent)."""
    from ..model import ConfigError
    if block not in RTL_CLASSES:
        raise ConfigError(f"unknown block {block!r}; known blocks: {sorted(RTL_CLASSES)}")
    modname = RTL_MODULES.get(block, RTL_MODULE)
    try:
        mod = importlib.import_module(modname)
    except ModuleNotFoundError as e:
        raise ConfigError(f"the RTL ({modname}) is not available: {e}") from None
    cls = getattr(mod, RTL_CLASSES[block], None)
    if cls is None:
        raise ConfigError(f"{modname} has no class {RTL_CLASSES[block]} for block {block!r}")
    return cls


def elaborate(cfg, block: str):
    """The RTL component of ``block`` for ``cfg`` (``nk``: the unit of the last interior
    point, k = w - 1, the widest coefficients)."""
    cls = rtl_class(block)
    if block == "nk":
        return cls(cfg=cfg, k=cfg.w - 1)
    return cls(cfg=cfg)


def to_verilog(comp, top: str) -> str:
    """Verilog text of ``comp`` with module name ``top`` (no source-location attributes,
    so the output does not depend on where the package is installed)."""
    from amaranth.back import verilog
    return verilog.convert(comp, name=top, emit_src=False)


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


def _check_elements(cfg, top, layouts, elements):
    """The RTL's own description of its ports (``comp.elements``) must agree with the table."""
    for name, lay in layouts.items():
        e = elements.get(name)
        if e is None:
            continue
        want = (cfg.derived.formats[lay.fmt], tuple(s for _, s in lay.dims))
        if (e.fmt, tuple(e.shape)) != want:
            raise ValueError(f"{top}.{name}: the RTL says {e.fmt} x {tuple(e.shape)}, the layout "
                             f"table {want[0]} x {want[1]}")


def _generic_layouts(cfg, elements) -> dict:
    """Layouts of a block without a published contract, from the RTL's ``elements``: the
    format is named after the first derived format equal to it, dims ``d0, d1, ...`` (a
    trailing dim of 3 is ``xyz``)."""
    names = {}
    for k, f in cfg.derived.formats.items():
        names.setdefault(f, k)
    out = {}
    for port, e in elements.items():
        if port in CONTROL:
            continue
        shape = tuple(e.shape)
        dims = tuple(("xyz" if (i == len(shape) - 1 and s == 3) else f"d{i}", s)
                     for i, s in enumerate(shape))
        fmt = names.get(e.fmt)
        if fmt is None:
            fmt = f"_{port}"
            cfg.derived.formats.setdefault(fmt, e.fmt)   # pragma: no cover (all are named)
        out[port] = Layout(fmt, dims, f"{e.fmt} x {shape or 'scalar'}")
    return out


def _port_entry(name, direction, width, layout, cfg):
    e = {"name": name, "dir": direction, "width": width}
    if layout is None:
        return e
    f = cfg.derived.formats[layout.fmt]
    count = 1
    for _, n in layout.dims:
        count *= n
    if count * f.width != width:
        raise ValueError(f"port {name}: the layout says {count} x {f.width} = {count * f.width} "
                         f"bits ({layout.fmt} {f}), the netlist has {width}")
    e.update({
        "element": {"format": layout.fmt, "signed": f.signed, "int_bits": f.int_bits,
                    "frac_bits": f.frac_bits, "width": f.width},
        "count": count,
        "dims": [{"name": n, "size": s} for n, s in layout.dims],
        "order": "".join(f"[{n}]" for n, _ in layout.dims),
        "packing": f"element k (row-major over dims) at bits [k*{f.width}, (k+1)*{f.width})",
        "doc": layout.doc,
    })
    return e


def stream_sidecar(cfg, block: str, comp, text: str, expected_error: dict | None = None) -> dict:
    """The sidecar of a streaming core (``stream_processor``): the ports as the Verilog
    declares them, checked against the component's own protocol description
    (``comp.protocol()``: payload fields with offsets and formats, beats, order, first/last,
    II, latency, beat offsets, the stall rule), which is recorded under ``protocol``."""
    import amaranth
    from ..model.blocks import lattice_map
    top = top_name(block)
    vports = verilog_ports(text, top)
    vmap = {n: (d, w) for n, d, w in vports}
    proto = comp.protocol()
    want = {"clk": ("in", 1), "rst": ("in", 1)}
    for side, d in (("input", "in"), ("output", "out")):
        st = proto[side]
        back = "out" if d == "in" else "in"
        want.update({st["payload"]: (d, st["width"]), st["valid"]: (d, 1), st["ready"]: (back, 1)})
        end = max(f["offset"] + f["width"] for f in st["fields"])
        if end != st["width"]:
            raise ValueError(f"{top}: {side} fields end at bit {end}, payload has {st['width']}")
    if vmap != want:
        raise ValueError(f"{top}: Verilog ports {vmap} != protocol ports {want}")
    docs = {proto["input"]["payload"]: "input payload (one triangle); fields in protocol.input",
            proto["input"]["valid"]: "input beat valid", proto["input"]["ready"]: "input taken",
            proto["output"]["payload"]: "output payload (one texture row); fields in "
                                        "protocol.output",
            proto["output"]["valid"]: "output beat valid", proto["output"]["ready"]: "output taken",
            "clk": "clock", "rst": "reset"}
    ports = [{"name": n, "dir": d, "width": w, "doc": docs[n]} for n, d, w in vports]
    valid = lattice_map(cfg.w)[3]
    return {
        "format": "chebyshade-sidecar/1", "top": top, "block": block, "file": f"{top}.v",
        "config_hash": config_hash(cfg), "config": cfg.to_dict(),
        "derived": cfg.derived.to_json(),
        "latency": proto["latency"],
        "clock": {"port": "clk", "edge": "posedge"},
        "reset": {"port": "rst", "active": "high", "synchronous": True,
                  "doc": "clears the pipeline's valid bits, slot phase and output FIFO; hold "
                         ">= 1 clock"},
        "throughput": {"items_per_clock": 1 / proto["initiation_interval"], "item": "triangle",
                       "initiation_interval": proto["initiation_interval"],
                       "doc": f"one triangle every {proto['initiation_interval']} clocks, "
                              f"{proto['output']['beats_per_triangle']} output beats each"},
        "ports": ports,
        "protocol": proto,
        "packing": proto["packing"],
        "lattice": {"S": cfg.S, "w": cfg.w, "index": "[j][i]",
                    "valid": [[int(v) for v in row] for row in valid]},
        "generator": {"tool": "chebyshade", "amaranth": amaranth.__version__,
                      "source_hash": source_hash()},
        **({"expected_error": expected_error} if expected_error is not None else {}),
    }


def sidecar(cfg, block: str, comp, text: str, expected_error: dict | None = None) -> dict:
    """The JSON sidecar of ``block`` (DESIGN §6) from the component and its Verilog."""
    import amaranth
    if block in RTL_MODULES:
        return stream_sidecar(cfg, block, comp, text, expected_error)
    from amaranth.hdl import Shape
    from ..model.blocks import lattice_map
    top = top_name(block)
    vports = verilog_ports(text, top)
    vmap = {n: (d, w) for n, d, w in vports}
    layouts = _layouts(cfg).get(block)
    elements = getattr(comp, "elements", None)
    if layouts is not None and elements is not None:
        _check_elements(cfg, top, layouts, elements)
    if layouts is None and elements is not None:
        layouts = _generic_layouts(cfg, elements)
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
        lay = None
        if layouts is not None:
            if name in CONTROL:
                if width != 1:
                    raise ValueError(f"control port {name} has width {width}, not 1")
            elif name not in layouts:
                raise ValueError(f"{top}: port {name} is not in the layout table of gen.verilog")
            else:
                lay = layouts[name]
        e = _port_entry(name, direction, width, lay, cfg)
        if name in CONTROL:
            e["doc"] = CONTROL[name]
        ports.append(e)
    if layouts is not None:
        absent = sorted(set(layouts) - set(sig))
        if absent:
            raise ValueError(f"{top}: the layout table lists port(s) {absent} that the RTL lacks")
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
    ports += [{"name": n, "dir": "in", "width": 1, "doc": "clock" if n == "clk" else "reset"}
              for n in ("clk", "rst") if n in order]
    latency = int(comp.latency)
    if latency > 0 and clock is None:
        raise ValueError(f"{top}: latency {latency} but no clock port")
    item = ITEMS.get(block, "input beat")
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


def waiver_text(top: str) -> str:
    """The Verilator configuration file with the documented waivers for ``<top>.v``."""
    lines = ["`verilator_config",
             f"// Lint waivers (-Wall) for the generated netlist {top}.v only (Amaranth ->",
             "// Yosys write_verilog).  Each is a property of the generated code, not of the",
             "// design; see gen/verilog.py WAIVERS.  Usage: pass this file before "
             f"{top}.v on the command line."]
    for rule, why in WAIVERS.items():
        lines.append(f"// {rule}: {why}")
        lines.append(f'lint_off -rule {rule} -file "*{top}.v"')
    return "\n".join(lines) + "\n"


def _expected_error(cfg, n_triangles: int):
    """``model.errors.measure`` summary (None if that module is absent)."""
    try:
        from ..model.errors import measure
    except ImportError:
        return None
    r = measure(cfg, n_triangles, with_bound=False)
    keep = {k: r[k] for k in ("normals", "diffuse", "specular") if k in r}
    keep["triangles"] = r.get("triangles", n_triangles)
    keep["seed"] = r.get("seed")
    keep["doc"] = "model.errors.measure against the float reference (max over the seeded set)"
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
    log(f"elaborating {RTL_CLASSES.get(block, block)} ...")
    comp = elaborate(cfg, block)
    log("converting to Verilog ...")
    text = to_verilog(comp, top)
    t1 = time.perf_counter()
    err = _expected_error(cfg, error_triangles) if (block in ("processor", "stream_processor")
                                                   and error_triangles) else None
    sc = sidecar(cfg, block, comp, text, err)
    sc["generator"]["convert_seconds"] = round(t1 - t0, 2)
    paths = {"verilog": out / f"{top}.v", "sidecar": out / f"{top}.json",
             "waivers": out / f"{top}.vlt", "core": out / f"{top}.core"}
    paths["verilog"].write_text(text)
    paths["waivers"].write_text(waiver_text(top))
    paths["core"].write_text(fusesoc.core_text(sc))
    paths["sidecar"].write_text(json.dumps(sc, indent=1) + "\n")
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
    v = str(vdir / f"{top}.v")
    p = run_tool(base + ([str(vdir / f"{top}.vlt")] if waivers else []) + [v])
    out = (p.stdout + p.stderr).strip()
    ok = p.returncode == 0 and "%Warning" not in out and "%Error" not in out
    if not waivers:
        return ok, out
    raw = run_tool(base + [v])
    text = raw.stdout + raw.stderr
    counts = {}
    for rule in re.findall(r"^%Warning-(\w+):", text, re.M):
        counts[rule] = counts.get(rule, 0) + 1
    ports = {n for n, _, _ in verilog_ports((vdir / f"{top}.v").read_text(), top)}
    bad = [ln for ln in text.splitlines() if re.match(r"%Warning-(UNUSED|UNDRIVEN)", ln) and
           any(f"'{n}'" in ln for n in ports)]
    bad += [f"rule {r} is not a documented waiver" for r in counts if r not in WAIVERS]
    report = "\n".join([out] if out else []) + ("\n" if out else "") + \
        "unwaived -Wall warnings by rule: " + json.dumps(counts)
    if bad:
        ok = False
        report += "\n" + "\n".join(bad[:20])
    return ok, report


# --- CLI -----------------------------------------------------------------------------------
def add_parser(sub) -> None:
    from .args import add_config_args
    p = sub.add_parser("verilog", help="write the Verilog, JSON sidecar and FuseSoC core",
                       description=__doc__.split("\n\n")[0])
    add_config_args(p)
    p.add_argument("--block", default="processor", choices=sorted(RTL_CLASSES),
                   help="block to emit (default: processor)")
    p.add_argument("-o", "--out", required=True, metavar="DIR", help="output directory")
    p.add_argument("--lint", action="store_true", help="also run verilator --lint-only -Wall")
    p.add_argument("--error-triangles", type=int, default=2000, metavar="N",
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
         f"{sc['protocol']['initiation_interval']} clocks (II), " if "protocol" in sc else
         f"  latency {sc['latency']} clock(s), 1 {sc['throughput']['item']}/clock, ") +
        (f"clock {sc['clock']['port']} (posedge), reset {sc['reset']['port']} (sync, high)"
         if sc["clock"] else "combinational (no clock, no reset)"),
        f"  ports: {len(sc['ports'])} ({len(ins)} in, {sum(p['width'] for p in ins)} bits; "
        f"{len(outs)} out, {sum(p['width'] for p in outs)} bits)",
    ]
    e = sc.get("expected_error")
    if e:
        lines.append(f"  expected max error ({e['triangles']} triangles): normals "
                     f"{e['normals']['max_angle_deg']:.4g} deg, diffuse "
                     f"{e['diffuse']['max_lsb']:.3g} LSB, specular {e['specular']['max_lsb']:.3g} LSB")
    return lines


def run(args) -> int:
    from .args import config_from_args
    cfg = config_from_args(args)
    log = lambda s: print(f"chebyshade verilog: {s}", file=sys.stderr, flush=True)  # noqa: E731
    sc = emit(cfg, args.block, args.out, error_triangles=args.error_triangles, log=log)
    for line in _summary(sc):
        print(line)
    for k in ("verilog", "sidecar", "waivers", "core"):
        print(f"  wrote {sc['paths'][k]}")
    if args.lint:
        ok, out = lint(args.out, sc["top"])
        print(f"  lint (verilator --lint-only -Wall, {len(WAIVERS)} documented waivers): "
              f"{'clean' if ok else 'FAILED'}")
        if not ok:
            print(out, file=sys.stderr)
            return 1
    return 0
