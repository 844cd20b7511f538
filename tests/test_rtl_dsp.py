"""The DSP multiplier primitive (rtl/dsp.py) and the wide products of the DSP-speed level.

Expected values are exact Python integer products; the latency is the primitive's stated
3 cycles (operands in cycle t, product visible in cycle t + 3)."""
import shutil
import subprocess

import numpy as np
import pytest
from amaranth.back import verilog
from amaranth.hdl import ClockDomain, Elaboratable, Module, Signal, signed, unsigned
from amaranth.sim import Simulator

from chebyshade.rtl import dsp
from chebyshade.rtl.dsp import LATENCY, dsp_mul, dsp_style, fits

# operand shapes: every width 2..18 signed x signed, unsigned x unsigned, and the mixed mode
# (unsigned operands at most 17 bits when the other is signed)
SHAPES = ([(signed(w), signed(w)) for w in range(2, 19)] +
          [(unsigned(w), unsigned(w)) for w in range(2, 19)] +
          [(signed(18), unsigned(17)), (unsigned(17), signed(18)), (signed(18), signed(2)),
           (unsigned(18), unsigned(1)), (signed(5), unsigned(12)), (signed(18), signed(11))])


def _lohi(s):
    return (-(1 << (s.width - 1)), (1 << (s.width - 1)) - 1) if s.signed else (0, (1 << s.width) - 1)


class Probe(Elaboratable):
    """Every (A, B) shape of ``shapes`` as one multiplier; operands packed into ``i``,
    products into ``o`` (each at its exact product width)."""

    def __init__(self, shapes, style):
        self.shapes, self.style = shapes, style
        self.wa = [a.width for a, _ in shapes]
        self.wb = [b.width for _, b in shapes]
        self.wp = [a.width + b.width for a, b in shapes]
        self.i = Signal(sum(self.wa) + sum(self.wb))
        self.o = Signal(sum(self.wp))

    def elaborate(self, platform):
        m = Module()
        pos, out = 0, 0
        for k, (sa, sb) in enumerate(self.shapes):
            a = self.i[pos:pos + sa.width]
            pos += sa.width
            b = self.i[pos:pos + sb.width]
            pos += sb.width
            a = a.as_signed() if sa.signed else a.as_unsigned()
            b = b.as_signed() if sb.signed else b.as_unsigned()
            p = dsp_mul(m, a, b, style=self.style, name=f"m{k}")
            m.d.comb += self.o[out:out + len(p)].eq(p)
            out += len(p)
        return m

    def pack(self, a_vals, b_vals) -> int:
        v, pos = 0, 0
        for (sa, sb), x, y in zip(self.shapes, a_vals, b_vals):
            v |= (int(x) & ((1 << sa.width) - 1)) << pos
            pos += sa.width
            v |= (int(y) & ((1 << sb.width) - 1)) << pos
            pos += sb.width
        return v

    def unpack(self, word: int) -> list:
        out, pos = [], 0
        for (sa, sb), w in zip(self.shapes, self.wp):
            e = (word >> pos) & ((1 << w) - 1)
            if (sa.signed or sb.signed) and e >> (w - 1):
                e -= 1 << w
            out.append(e)
            pos += w
        return out


def _stimulus(shapes, n, seed):
    """Per cycle, one (a, b) per shape: the corner pairs first (min, max, 0, -1, 1 and
    -2^17 / 2^17 - 1 where the width allows), then uniform random operands."""
    rng = np.random.default_rng(seed)
    a_cols, b_cols = [], []
    for sa, sb in shapes:
        la, ha = _lohi(sa)
        lb, hb = _lohi(sb)
        ca = [la, ha, la, ha, 0, min(1, ha), max(-1, la), la + 1]
        cb = [lb, hb, hb, lb, hb, lb, hb, max(-1, lb)]
        if sa.width == 18 and sa.signed:
            ca += [-(1 << 17), (1 << 17) - 1]
            cb += [lb, hb]
        a = np.concatenate([ca, rng.integers(la, ha, n - len(ca), endpoint=True)])
        b = np.concatenate([cb, rng.integers(lb, hb, n - len(cb), endpoint=True)])
        a_cols.append(a)
        b_cols.append(b)
    return np.array(a_cols, dtype=object).T, np.array(b_cols, dtype=object).T


def _expected(shapes, a, b):
    return [[int(x) * int(y) for x, y in zip(ra, rb)] for ra, rb in zip(a, b)]


def _simulate(probe, words, extra):
    """Amaranth simulation: operands set in cycle c, outputs read after its clock edge."""
    top = Module()
    top.domains.sync = ClockDomain("sync")
    top.submodules.dut = probe
    got = []

    async def tb(ctx):
        for c in range(len(words) + extra):
            ctx.set(probe.i, words[c] if c < len(words) else 0)
            await ctx.tick()
            got.append(ctx.get(probe.o))
    sim = Simulator(top)
    sim.add_clock(1e-6)
    sim.add_testbench(tb)
    sim.run()
    return got


def test_fits_rule():
    assert fits(signed(18), signed(18)) and fits(unsigned(18), unsigned(18))
    assert fits(unsigned(17), signed(18)) and not fits(unsigned(18), signed(18))
    assert not fits(signed(19), signed(2)) and not fits(unsigned(19), unsigned(3))
    with pytest.raises(ValueError, match="do not fit"):
        dsp_mul(Module(), Signal(signed(19)), Signal(signed(4)))
    with pytest.raises(ValueError, match="dsp style must be one of"):
        with dsp_style("xilinx"):
            pass


def test_behavioural_exact_at_latency_3():
    probe = Probe(SHAPES, "behavioural")
    n = 160
    a, b = _stimulus(SHAPES, n, seed=3)
    words = [probe.pack(ra, rb) for ra, rb in zip(a, b)]
    got = [probe.unpack(w) for w in _simulate(probe, words, LATENCY)]
    want = _expected(SHAPES, a, b)
    # read after the edge ending cycle c: the product of cycle c - (LATENCY - 1)
    for c in range(n):
        assert got[c + LATENCY - 1] == want[c], f"cycle {c}"
    # and not earlier: until then the output register holds its initial 0
    assert all(x == 0 for c in range(LATENCY - 1) for x in got[c])
    assert all(x != 0 for x in want[1])                 # (max x max: visibly not 0)


def test_style_context():
    assert dsp.current_style() == "behavioural"
    with dsp_style("ecp5"):
        assert dsp.current_style() == "ecp5"
    assert dsp.current_style() == "behavioural"


def test_ecp5_instance_ports():
    """The ECP5 Instance: every register stage on CLK0, signedness by the mode."""
    m = Module()
    dsp_mul(m, Signal(signed(18)), Signal(unsigned(17)), style="ecp5", name="x")
    dsp_mul(m, Signal(unsigned(18)), Signal(unsigned(9)), style="ecp5", name="y")
    text = verilog.convert(m, ports=[], emit_src=False)
    assert text.count("MULT18X18D") == 2
    for reg in ("INPUTA", "INPUTB", "PIPELINE", "OUTPUT"):
        assert text.count(f'.REG_{reg}_CLK("CLK0")') == 2
    assert ".SIGNEDA(1'h1)" in text and ".SIGNEDA(1'h0)" in text


_TB = """
module tb;
  reg clk = 0;
  reg [{iw}:0] stim [0:{n}];
  reg [{iw}:0] i = 0;
  wire [{ow}:0] o;
  integer c;
  probe dut(.clk(clk), .rst(1'b0), .i(i), .o(o));
  initial begin
    $readmemh("stim.hex", stim);
    for (c = 0; c < {total}; c = c + 1) begin
      i = (c < {count}) ? stim[c] : 0;
      #1 clk = 1;
      #1 clk = 0;
      $display("%h", o);
    end
    $finish;
  end
endmodule
"""


#: a short run's model and Verilator runtime compiled unoptimised (make's OPT_* variables):
#: the probe's build takes ~25 s instead of ~38 s here, and 120 cycles run in milliseconds
O0 = [x for v in ("OPT_FAST", "OPT_SLOW", "OPT_GLOBAL") for x in ("-MAKEFLAGS", f"{v}=-O0")]


def _have_verilator() -> bool:
    from chebyshade.gen.tools import verilator_root
    return verilator_root() is not None or shutil.which("verilator") is not None


@pytest.mark.skipif(not _have_verilator(), reason="verilator is not installed")
def test_ecp5_instance_in_verilator_equals_behavioural(tmp_path):
    """The MULT18X18D Instance netlist, simulated by Verilator with the primitive's model
    (rtl.dsp.ecp5_sim_model), gives the exact products at the same latency as the
    behavioural model in Amaranth's simulator, cycle for cycle."""
    from chebyshade.gen.tools import make_fixes, run_tool
    n = 120
    inst = Probe(SHAPES, "ecp5")
    beh = Probe(SHAPES, "behavioural")
    a, b = _stimulus(SHAPES, n, seed=8)
    words = [inst.pack(ra, rb) for ra, rb in zip(a, b)]
    text = verilog.convert(inst, name="probe", ports=[inst.i, inst.o], emit_src=False)
    assert text.count("MULT18X18D") == len(SHAPES)
    (tmp_path / "probe.v").write_text(text)
    (tmp_path / "mult18x18d.v").write_text(dsp.ecp5_sim_model())
    iw, ow = len(inst.i), len(inst.o)
    (tmp_path / "stim.hex").write_text("".join(f"{w:x}\n" for w in words))
    (tmp_path / "tb.v").write_text(_TB.format(iw=iw - 1, ow=ow - 1, n=n - 1, count=n,
                                              total=n + LATENCY))
    p = run_tool(["--binary", "-CFLAGS", "-std=c++20", "-Wno-fatal", "-Wno-lint", "-Wno-style",
                  "--top-module", "tb",
                  "-o", "tb", *make_fixes(), *O0, "tb.v", "probe.v", "mult18x18d.v"], cwd=tmp_path)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    r = subprocess.run([str(tmp_path / "obj_dir" / "tb")], cwd=tmp_path, capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    lines = [ln for ln in r.stdout.splitlines() if ln and all(ch in "0123456789abcdefx" for ch in ln)]
    assert len(lines) == n + LATENCY
    got_v = [int(ln, 16) for ln in lines]
    got_a = _simulate(beh, words, LATENCY)
    assert got_v == got_a                               # bit for bit, cycle for cycle
    want = _expected(SHAPES, a, b)
    for c in range(n):
        assert inst.unpack(got_v[c + LATENCY - 1]) == want[c], f"cycle {c}"


# --- wide products at the DSP-speed level (split into partial products / LUT corrections) --
from chebyshade.model import preset                       # noqa: E402
from chebyshade.model.fixed import Fmt                     # noqa: E402
from chebyshade.rtl.blocks import _Block                   # noqa: E402
from chebyshade.rtl.fixed import AmaranthBackend           # noqa: E402
from chebyshade.rtl.sim import simulate                    # noqa: E402


class _Mul(_Block):
    def __init__(self, *, cfg, fa, fb, const=None):
        self._fa, self._fb, self._c = fa, fb, const
        super().__init__(cfg=cfg)

    def _inputs(self):
        return [("i_a", self._fa, ()), ("i_b", self._fb, ())]

    def _datapath(self, be, i_a, i_b):
        out = {"o_p": be.mul(i_a, i_b)}
        if self._c is not None:
            out["o_pc"] = be.mul(be.const(self._c, self._fa), i_b)
        return out


#: (A, B) formats: 19 x 17 (the default's s(2,17) operand), 19 x 19, 20 x 18 (two LUT
#: correction bits), 26 x 17 unsigned, 36 x 36 and 40 x 12 (partial products)
WIDE = [(Fmt(True, 2, 17), Fmt(True, -4, 21)), (Fmt(True, 2, 17), Fmt(True, 2, 17)),
        (Fmt(True, 4, 16), Fmt(True, 2, 16)), (Fmt(False, 2, 24), Fmt(False, 1, 16)),
        (Fmt(True, 18, 18), Fmt(True, 18, 18)), (Fmt(False, 20, 20), Fmt(True, 2, 10))]


@pytest.mark.parametrize("fa,fb", WIDE, ids=lambda f: str(f))
def test_wide_products_exact(fa, fb):
    """Products wider than one multiplier equal the exact integer product, also for the
    extreme operands and for a wide constant operand; the latency is one multiplier's plus
    one adder stage per level of the partial-product sum (at most 3 here)."""
    cfg = preset("default").replace(pipeline=4)
    c = fa.max_raw - 12345 if fa.width > 19 else fa.min_raw + 3
    dut = _Mul(cfg=cfg, fa=fa, fb=fb, const=c)
    assert LATENCY + 1 <= dut.latency <= LATENCY + 3
    rng = np.random.default_rng(fa.width * 100 + fb.width)
    n = 200
    a = np.array([fa.min_raw, fa.max_raw, fa.min_raw, fa.max_raw, 0, -1 if fa.signed else 1] +
                 [int(x) for x in rng.integers(fa.min_raw, fa.max_raw, n, endpoint=True)], dtype=object)
    b = np.array([fb.min_raw, fb.max_raw, fb.max_raw, fb.min_raw, fb.max_raw, fb.min_raw] +
                 [int(x) for x in rng.integers(fb.min_raw, fb.max_raw, n, endpoint=True)], dtype=object)
    ins = {"i_a": a.astype(np.int64), "i_b": b.astype(np.int64)}
    run = simulate(dut, ins)
    assert not run.valid_errors
    assert [int(x) for x in run.outputs["o_p"]] == [int(x) * int(y) for x, y in zip(a, b)]
    assert [int(x) for x in run.outputs["o_pc"]] == [c * int(y) for y in b]


def test_dsp_count_19_bit_operand():
    """A 19 x 17 product takes one multiplier and a LUT-side correction, not two
    multipliers; an 18 x 18 one exactly one; 36 x 36 four partial products."""
    from amaranth.hdl import Fragment
    cfg = preset("default").replace(pipeline=4)
    for (fa, fb), n in (((Fmt(True, 2, 17), Fmt(True, -4, 21)), 1),
                        ((Fmt(True, 2, 16), Fmt(True, 2, 16)), 1),
                        ((Fmt(True, 18, 18), Fmt(True, 18, 18)), 4)):
        m = Module()
        be = AmaranthBackend(cfg, m)
        a = be.input(Signal(fa.width), fa)
        b = be.input(Signal(fb.width), fb)
        be.mul(a, b).raw
        assert be.dsp_count == n, (fa, fb)
        Fragment.get(m, None)


_TB_BLOCK = """
module tb;
  reg clk = 0;
  reg [{iw}:0] stim [0:{n}];
  reg [{iw}:0] i = 0;
  integer c;
  {decl}
  {top} dut(.clk(clk), .rst(1'b0), {conn});
  initial begin
    $readmemh("stim.hex", stim);
    for (c = 0; c < {total}; c = c + 1) begin
      i = (c < {count}) ? stim[c] : 0;
      #1 clk = 1;
      #1 clk = 0;
      $display("%h", {{{outs}}});
    end
    $finish;
  end
endmodule
"""


@pytest.mark.slow
@pytest.mark.skipif(not _have_verilator(), reason="verilator is not installed")
def test_ecp5_basic_block_in_verilator(tmp_path):
    """The default basic block at the DSP-speed level with MULT18X18D instances, in
    Verilator (with rtl.dsp.ecp5_sim_model): the fast model's raw integers, at the latency
    the component states, o_valid exactly then."""
    from chebyshade.gen.tools import make_fixes, run_tool
    from chebyshade.rtl.blocks import BasicBlock
    from chebyshade.rtl.sim import pack, stimulus, unpack
    from test_rtl_blocks import _rows_inputs
    cfg = preset("default").replace(pipeline=4)
    with dsp_style("ecp5"):
        dut = BasicBlock(cfg=cfg)
        text = verilog.convert(dut, name="bb", emit_src=False)
    lat = dut.latency
    ins, _ = _rows_inputs(dut, 1000, seed=31)
    want = dut.model(ins)
    n = len(ins["i_a"])
    el = dut.elements
    # stimulus word: i_valid, i_a, i_b (LSB first)
    wa = el["i_a"].width
    cols = [pack(ins[k], el[k].fmt.width) for k in ("i_a", "i_b")]
    words = [1 | (a << 1) | (b << (1 + wa)) for a, b in zip(*cols)]
    iw = 1 + 2 * wa
    ow_n, ow_f = el["o_normals"].width, el["o_flag"].width
    decl = f"wire o_valid; wire [{ow_n - 1}:0] o_normals; wire o_flag;"
    conn = (f".i_valid(i[0]), .i_a(i[{wa}:1]), .i_b(i[{2 * wa}:{wa + 1}]), "
            ".o_valid(o_valid), .o_normals(o_normals), .o_flag(o_flag)")
    (tmp_path / "bb.v").write_text(text)
    (tmp_path / "mult18x18d.v").write_text(dsp.ecp5_sim_model())
    (tmp_path / "stim.hex").write_text("".join(f"{w:x}\n" for w in words))
    (tmp_path / "tb.v").write_text(_TB_BLOCK.format(
        iw=iw - 1, n=n - 1, count=n, total=n + lat, decl=decl, top="bb", conn=conn,
        outs="o_flag, o_normals, o_valid"))
    p = run_tool(["--binary", "-CFLAGS", "-std=c++20", "-Wno-fatal", "-Wno-lint", "-Wno-style",
                  "--top-module", "tb",
                  "-O1", "-o", "tb", *make_fixes(), "tb.v", "bb.v", "mult18x18d.v"],
                 cwd=tmp_path, timeout=1800)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    r = subprocess.run([str(tmp_path / "obj_dir" / "tb")], cwd=tmp_path, capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    # the $display lines (Verilator's closing report has spaced-out words such as "a")
    lines = [int(ln, 16) for ln in r.stdout.splitlines()
             if ln and all(ch in "0123456789abcdef" for ch in ln)]
    assert len(lines) == n + lat
    # line k: outputs after the clock edge ending cycle k, i.e. in cycle k + 1
    valid = [v & 1 for v in lines]
    assert valid == [int(lat <= k + 1 < n + lat) for k in range(n + lat)]
    got_n = unpack([(v >> 1) & ((1 << ow_n) - 1) for v in lines[lat - 1:lat - 1 + n]],
                   el["o_normals"].shape, el["o_normals"].fmt.width, True)
    got_f = np.array([v >> (1 + ow_n) for v in lines[lat - 1:lat - 1 + n]])
    assert (got_n == want["o_normals"]).all()
    assert (got_f == want["o_flag"]).all()


@pytest.mark.parametrize("bits", [4, 12])
def test_carry_split_adders_exact(bits):
    """With carry_split, wide DSP-level adders take stages of at most ``bits`` bits and a
    carry (at 4 bits a W-bit sum takes ceil((W - 1) / 4) stages): the same exact products/sums and
    quantised results, later."""
    from chebyshade.rtl.fixed import carry_split
    cfg = preset("default").replace(pipeline=4)
    fa, fb = Fmt(True, 2, 17), Fmt(True, -4, 21)

    def fn(be, i_a, i_b):
        p = be.mul(i_a, i_b)
        t = be.sub(be.shl(i_a, 1), be.shl(p, 1))
        return {"o_p": be.add(p, i_a), "o_t": t, "o_q": be.quant(be.sub(t, i_a), fa, "q")}

    class _Op(_Block):
        def _inputs(self):
            return [("i_a", fa, ()), ("i_b", fb, ())]

        def _datapath(self, be, **v):
            return fn(be, **v)
    plain = _Op(cfg=cfg)
    with carry_split(bits):
        dut = _Op(cfg=cfg)
    assert dut.latency > plain.latency
    plain._MustUse__silence = True
    rng = np.random.default_rng(bits)
    n = 300
    a = np.concatenate([[fa.min_raw, fa.max_raw, fa.min_raw, fa.max_raw, -1, 0],
                        rng.integers(fa.min_raw, fa.max_raw, n, endpoint=True)])
    b = np.concatenate([[fb.min_raw, fb.max_raw, fb.max_raw, fb.min_raw, fb.min_raw, 1],
                        rng.integers(fb.min_raw, fb.max_raw, n, endpoint=True)])
    ins = {"i_a": a, "i_b": b}
    run = simulate(dut, ins)
    assert not run.valid_errors
    ai, bi = [int(x) for x in a], [int(x) for x in b]
    # p has 17 + 21 fraction bits, a 17: a is aligned by 21
    assert [int(x) for x in run.outputs["o_p"]] == [x * y + (x << 21) for x, y in zip(ai, bi)]
    assert [int(x) for x in run.outputs["o_t"]] == [(x << (1 + 21)) - ((x * y) << 1) for x, y in zip(ai, bi)]
    assert (run.outputs["o_q"] == dut.model(ins)["o_q"]).all()


@pytest.mark.parametrize("k", [3, 12, 16])
@pytest.mark.parametrize("sub", [False, True], ids=["add", "sub"])
@pytest.mark.parametrize("sgn", [True, False], ids=["signed", "unsigned"])
def test_carry_split_stage_count_and_bits(k, sub, sgn):
    """One adder of two (W - 1)-bit operands, signed or unsigned (a W-bit result: an unsigned
    difference is signed) at carry_bits = k: unsplit when
    W <= k + 1, else in the fewest stages whose results, carry included, are at most k + 1
    bits wide: n stages with (n - 1) * k + (k + 1) >= W, i.e. n = ceil((W - 1) / k), so the
    latency grows by n - 1 over the unsplit adder's; every sum exact against Python's
    integers, at the operands' extremes (every carry and borrow rippling through every
    stage) and on random values."""
    from chebyshade.rtl.fixed import carry_split
    cfg = preset("default").replace(pipeline=4)
    rng = np.random.default_rng(k + 100 * sub + 1000 * sgn)
    for w in (k + 1, k + 2, 2 * k + 1, 2 * k + 2, 40):
        f = Fmt(sgn, w - 1, 0)

        class _Op(_Block):
            def _inputs(self):
                return [("i_a", f, ()), ("i_b", f, ())]

            def _datapath(self, be, i_a, i_b):
                return {"o_s": be.sub(i_a, i_b) if sub else be.add(i_a, i_b)}
        plain = _Op(cfg=cfg)
        with carry_split(k):
            dut = _Op(cfg=cfg)
        plain._MustUse__silence = True
        stages = 1 if w <= k + 1 else -(-(w - 1) // k)
        assert dut.latency - plain.latency == stages - 1, (w, k)
        lo, hi = f.min_raw, f.max_raw
        ends = [lo, hi, lo, hi, lo + 1, 0, hi - 1, hi]
        a = np.concatenate([ends, rng.integers(lo, hi, 200, endpoint=True)])
        b = np.concatenate([[lo, hi, hi, lo, lo + 1, hi, 1, 1], rng.integers(lo, hi, 200, endpoint=True)])
        run = simulate(dut, {"i_a": a, "i_b": b})
        assert not run.valid_errors
        want = [(x - y) if sub else (x + y) for x, y in zip(a.tolist(), b.tolist())]
        assert [int(v) for v in run.outputs["o_s"]] == want, (w, k)


def _basic_block_is_the_model(dut, cfg, seed):
    """300 random scanlines (and the named extremes) through ``dut`` in Amaranth's simulator:
    every output the integer engine's :func:`model.blocks.basic_block` raw integers."""
    from chebyshade.model import blocks as mb
    from chebyshade.model.fixed import IntBackend
    from chebyshade.rtl.sim import simulate as sim_block
    from test_rtl_blocks import _rows_inputs
    ins, _ = _rows_inputs(dut, 300, seed=seed)
    be = IntBackend(cfg.rounding, cfg.overflow)
    fn = cfg.derived.formats["normal"]
    nrm, flag = mb.basic_block(be, cfg, be.value(ins["i_a"], fn), be.value(ins["i_b"], fn))
    run = sim_block(dut, ins)
    assert not run.valid_errors
    assert (run.outputs["o_normals"] == be.raw_of(nrm)).all()
    assert (run.outputs["o_flag"] == be.raw_of(flag)).all()


def test_carry_bits_field_splits_the_basic_block_bit_exact():
    """``Config.carry_bits`` (the field behind ``carry_split``): the basic block at the DSP
    level with every adder wider than k + 1 bits in stages of at most k bits and a carry is
    the model's raw integers,
    with a longer latency than without; the field needs pipeline 4."""
    from chebyshade.model import ConfigError
    from chebyshade.rtl.blocks import BasicBlock
    base = preset("default").replace(name="c12", w=3, pipeline=4)
    cfg = base.replace(carry_bits=12)
    dut, ref = BasicBlock(cfg=cfg), BasicBlock(cfg=base)
    ref._MustUse__silence = True
    assert dut.latency > ref.latency
    _basic_block_is_the_model(dut, cfg, seed=41)
    with pytest.raises(ConfigError, match="carry_bits=12 .* needs pipeline=4"):
        base.replace(pipeline=3, carry_bits=12)


@pytest.mark.parametrize("k", [2, 4])
def test_delay_ram_field_keeps_the_basic_block_bit_exact(k):
    """``Config.delay_ram`` (delay lines in LUT RAM): the basic block at the DSP level is
    the model's raw integers at the same latency as with flip-flop delay lines, and most of
    its delay-line bits are in RAM stages."""
    from chebyshade.rtl import fixed as rf
    from chebyshade.rtl.blocks import BasicBlock
    base = preset("default").replace(name="r3", w=3, pipeline=4, carry_bits=12)
    cfg = base.replace(delay_ram=k)
    seen = []
    init = rf.AmaranthBackend.__init__

    def spy(self, *a, **kw):
        init(self, *a, **kw)
        seen.append(self)
    rf.AmaranthBackend.__init__ = spy
    try:
        dut, ref = BasicBlock(cfg=cfg), BasicBlock(cfg=base)
    finally:
        rf.AmaranthBackend.__init__ = init
    ref._MustUse__silence = True
    assert dut.latency == ref.latency
    st, st0 = seen[0].delay_stats, seen[1].delay_stats
    assert st["ram_bits"] > 0.7 * st0["ff_bits"] and st["ff_bits"] < 0.3 * st0["ff_bits"]
    _basic_block_is_the_model(dut, cfg, seed=43)


# --- instantiated multipliers: clock enables (rtl.dsp.dsp_enable) and the streaming core ----
#: a small streaming core at the DSP-speed level with every cheaper shading option: DSPs in
#: the dichotomy, basic-block, per-triangle and shade units (w = 3: S = 5)
_STALL_CFG = preset("default").replace(name="stall3", w=3, row_units=1, pipeline=4, shade_frac=-1,
                                       shade_products="triangle", spec_table=10)


def _mult_instances(frag, out=None):
    """Every MULT18X18D ``Instance`` in an elaborated fragment tree."""
    from amaranth.hdl import Instance
    out = [] if out is None else out
    if isinstance(frag, Instance):
        if frag.type == "MULT18X18D":
            out.append(frag)
        return out
    for sub, _name, *_ in frag.subfragments:
        _mult_instances(sub, out)
    return out


def test_dsp_enable_reaches_ce0():
    """dsp_mul's enable, and rtl.dsp.dsp_enable captured when a block is constructed (not
    when it is elaborated), drive CE0; without one CE0 is tied high; a wide enable is
    refused."""
    from amaranth.hdl import Const, Fragment
    from chebyshade.rtl.units import BasicBlock
    m = Module()
    en = Signal(name="en_x")
    dsp_mul(m, Signal(signed(8)), Signal(signed(8)), style="ecp5", name="a", enable=en)
    dsp_mul(m, Signal(signed(8)), Signal(signed(8)), style="ecp5", name="b")
    inst = _mult_instances(Fragment.get(m, None))
    ce = [i.ports["CE0"][0] for i in inst]
    assert len(inst) == 2 and ce[0] is en and isinstance(ce[1], Const) and ce[1].value == 1
    with pytest.raises(ValueError, match="one bit"):
        dsp_mul(Module(), Signal(signed(8)), Signal(signed(8)), style="ecp5", enable=Signal(2))
    with pytest.raises(ValueError, match="one-bit"):
        with dsp.dsp_enable(Signal(3)):
            pass
    cfg = preset("default").replace(pipeline=4)
    en2 = Signal(name="en_bb")
    with dsp_style("ecp5"), dsp.dsp_enable(en2):
        bb = BasicBlock(cfg=cfg)
    assert dsp.current_enable() is None
    bb._module = None                         # force a rebuild at elaboration, out of dsp_enable
    with dsp_style("ecp5"):
        inst = _mult_instances(Fragment.get(bb, None))
    assert inst and all(i.ports["CE0"][0] is en2 for i in inst)


def test_stream_core_styles():
    """The streaming core builds MULT18X18D instances in the ecp5 style only (their CE0 tied
    high: nothing stalls, tests/test_rtl_stream.py), in the style in force at construction;
    an unknown style is refused."""
    from amaranth.hdl import Fragment
    from chebyshade.rtl.stream import StreamProcessor
    assert _mult_instances(Fragment.get(StreamProcessor(cfg=_STALL_CFG, dsp="ecp5"), None))
    beh = StreamProcessor(cfg=_STALL_CFG)
    assert beh.dsp == "behavioural" and not _mult_instances(Fragment.get(beh, None))
    with dsp_style("ecp5"):
        sp = StreamProcessor(cfg=_STALL_CFG)
    sp._MustUse__silence = True
    assert sp.dsp == "ecp5"                                  # the style at construction
    with pytest.raises(ValueError, match="dsp style"):
        StreamProcessor(cfg=_STALL_CFG, dsp="xilinx")


def _ecp5_stream_run(tmp_path, n: int = 300):
    """The streaming core with ``dsp = ecp5`` through the project's own flow
    (``gen.verilog.emit``: the netlist, its sidecar naming the MULT18X18D model, the waivers)
    driven in Verilator by the sidecar-only testbench (tests/stream_tb.py) with random input
    bubbles and random o_row ready.  Returns the testbench's exit code and output."""
    import re
    import sys
    from chebyshade.gen import tools
    from chebyshade.gen import verilog as gv
    from test_stream_external import TB, _verilator, _vectors
    cfg = _STALL_CFG.replace(dsp="ecp5")
    d = tmp_path / "ecp5"
    sc = gv.emit(cfg, "stream_processor", d, error_triangles=0)
    v = d / f"{sc['top']}.v"
    text = v.read_text()
    n_ce = len(re.findall(r"\.CE0\(", text))
    assert n_ce == sc["cells"]["count"] > 0
    vec = _vectors(cfg, n, 13, d / "v.json")
    cmd = [sys.executable, str(TB), "--sidecar", str(d / f"{sc['top']}.json"),
           "--verilog", str(v), "--waivers", str(d / f"{sc['top']}.vlt"),
           "--vectors", str(vec), "--work", str(d / "work"), "--verilator", _verilator(),
           "--seed", "7", "--p-valid", "0.7", "--p-ready", "0.5"]
    p = subprocess.run(["nice", *cmd], capture_output=True, text=True, env=tools.tool_env(),
                       timeout=3600)
    return p.returncode, p.stdout + p.stderr


@pytest.mark.slow
@pytest.mark.soak          # CI runs the w = 9 twin: tests/test_stream_external.py fpga preset
@pytest.mark.skipif(not _have_verilator(), reason="verilator is not installed")
def test_ecp5_stream_core_in_verilator(tmp_path):
    """The free-running core with instantiated DSPs: 300 triangles through the ecp5-style
    core in Verilator, random bubbles and o_row ready (p = 0.5), every beat the fast model's,
    II and latency as the sidecar states."""
    rc, out = _ecp5_stream_run(tmp_path)
    assert rc == 0 and out.startswith("PASS 300 triangles"), out[-3000:]
