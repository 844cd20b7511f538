"""The output FIFO's block-RAM primitive (rtl/ebr.py): the instantiated ECP5 DP16KD with its
output register, simulated by Verilator with the model of rtl.ebr.ecp5_sim_model, against the
behavioural form in Amaranth's simulator, cycle for cycle; the stimulus is a legal FIFO run
(never more entries than it holds, as the processor's credits guarantee) recorded from the
behavioural FIFO itself, and its values are checked against a Python queue."""
import subprocess

import numpy as np
import pytest
from amaranth.back import verilog
from amaranth.hdl import Cat, ClockDomain, Elaboratable, Module, Signal
from amaranth.sim import Simulator

from chebyshade.model import preset
from chebyshade.model.fixed import Fmt
from chebyshade.rtl import ebr
from chebyshade.rtl.stream import BeatFIFO
from test_rtl_dsp import O0, _TB, _have_verilator, _simulate

WIDTH, LANE, DEPTH = 80, 40, 16          # two lanes of two DP16KD each (36 + 4 bits)


class Probe(Elaboratable):
    """A BeatFIFO with its ports packed: ``i = {r_en, w_en, w_data}``, ``o = {r_rdy, r_data}``."""

    def __init__(self, style):
        self.fifo = BeatFIFO(width=WIDTH, depth=DEPTH, lane=LANE, style=style)
        self.i = Signal(WIDTH + 2)
        self.o = Signal(WIDTH + 1)

    def elaborate(self, platform):
        m = Module()
        m.submodules.fifo = f = self.fifo
        m.d.comb += [f.w_data.eq(self.i[:WIDTH]), f.w_en.eq(self.i[WIDTH]),
                     f.r_en.eq(self.i[WIDTH + 1]), self.o.eq(Cat(f.r_data, f.r_rdy))]
        return m


def _verilog(probe) -> str:
    return verilog.convert(probe, name="probe", ports=[probe.i, probe.o], emit_src=False)


def _verilator_outputs(tmp_path, probe, words, total) -> list:
    """``probe``'s Verilog (the ecp5 style) with the DP16KD model in Verilator, driven by the
    packed input ``words`` one per clock (then zeros up to ``total`` clocks): its output word
    read after each clock edge, as tests/test_rtl_dsp.py's probe testbench does."""
    from chebyshade.gen.tools import make_fixes, run_tool
    (tmp_path / "probe.v").write_text(_verilog(probe))
    (tmp_path / "dp16kd.v").write_text(ebr.ecp5_sim_model())
    (tmp_path / "stim.hex").write_text("".join(f"{w:x}\n" for w in words))
    (tmp_path / "tb.v").write_text(_TB.format(iw=len(probe.i) - 1, ow=len(probe.o) - 1,
                                              n=len(words) - 1, count=len(words), total=total))
    p = run_tool(["--binary", "-CFLAGS", "-std=c++20", "-Wno-fatal", "-Wno-lint", "-Wno-style",
                  "--top-module", "tb", "-o", "tb", *make_fixes(), *O0, "tb.v", "probe.v",
                  "dp16kd.v"], cwd=tmp_path)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    r = subprocess.run([str(tmp_path / "obj_dir" / "tb")], cwd=tmp_path, capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    lines = [ln for ln in r.stdout.splitlines() if ln and all(ch in "0123456789abcdefx" for ch in ln)]
    return [int(ln, 16) for ln in lines]


def _legal_run(n: int, seed: int):
    """A random run of the behavioural FIFO (writes only while it holds fewer than DEPTH + 1
    entries, random reads, a full-rate stretch, 40 clocks of reads only): the input words per clock and the
    outputs read after each clock edge."""
    rng = np.random.default_rng(seed)
    probe = Probe("behavioural")
    top = Module()
    top.domains.sync = ClockDomain("sync")
    top.submodules.dut = probe
    words, got = [], []

    async def tb(ctx):
        held = 0
        for c in range(n):
            full = 150 <= c < 250
            w = (full or (c < n - 40 and rng.random() < 0.55)) and held < DEPTH + 1
            r = full or c >= n - 40 or rng.random() < 0.45
            data = int(rng.integers(0, 1 << 40)) << 40 | int(rng.integers(0, 1 << 40))
            word = (data if w else 0) | (int(w) << WIDTH) | (int(r) << (WIDTH + 1))
            ctx.set(probe.i, word)
            rdy = ctx.get(probe.fifo.r_rdy)
            held += int(w) - int(bool(rdy and r))
            words.append(word)
            await ctx.tick()
            got.append(ctx.get(probe.o))
    sim = Simulator(top)
    sim.add_clock(1e-6)
    sim.add_testbench(tb)
    sim.run()
    return words, got


def test_instances_and_fallback():
    """One DP16KD per 36 bits of a lane in the ecp5 style up to 512 entries; a deeper memory,
    or another style, is the behavioural form (no instance)."""
    assert ebr.instances(144, 512, "ecp5") == 4 and ebr.instances(40, 16, "ecp5") == 2
    assert ebr.instances(144, 1024, "ecp5") == 0 and ebr.instances(144, 256, "behavioural") == 0
    text = _verilog(Probe("ecp5"))
    assert len([ln for ln in text.splitlines() if ln.strip().startswith("DP16KD ")]) == 4
    assert text.count('.REGMODE_B("OUTREG")') == text.count('.REGMODE_A("OUTREG")') == 4
    assert "DP16KD" not in _verilog(Probe("behavioural"))


def test_behavioural_run_is_a_queue():
    """The recorded run itself: what leaves is what was written, in order, each once."""
    words, got = _legal_run(400, seed=3)
    ins = [w & ((1 << WIDTH) - 1) for w in words if w >> WIDTH & 1]
    outs = []
    for c in range(1, len(words)):
        # an entry presented after clock c - 1 and taken with r_en of clock c
        if got[c - 1] >> WIDTH & 1 and words[c] >> (WIDTH + 1) & 1:
            outs.append(got[c - 1] & ((1 << WIDTH) - 1))
    assert len(outs) > 150 and outs == ins[:len(outs)]
    assert len(outs) == len(ins)                      # the drain (reads on) empties it


@pytest.mark.skipif(not _have_verilator(), reason="verilator is not installed")
def test_dp16kd_fifo_in_verilator_equals_behavioural(tmp_path):
    """The ecp5-style FIFO (4 DP16KD, output registers on) in Verilator with the DP16KD model
    gives the behavioural FIFO's r_rdy and r_data in every clock of a legal random run."""
    n = 400
    words, want = _legal_run(n, seed=3)
    assert _verilator_outputs(tmp_path, Probe("ecp5"), words, n) == want


@pytest.mark.slow
@pytest.mark.skipif(not _have_verilator(), reason="verilator is not installed")
def test_dp16kd_model_refuses_other_configurations(tmp_path):
    """The model stops a simulation of a configuration it does not model (here ports of
    different widths, 36 and 18 bits) instead of giving wrong data."""
    from chebyshade.gen.tools import make_fixes, run_tool
    tb = ("module tb; reg clk = 0; wire [17:0] a, b;\n"
          "DP16KD #(.DATA_WIDTH_A(36), .DATA_WIDTH_B(18)) ram (.CLKA(clk), .CLKB(clk),\n"
          "  .CEA(1'b1), .CEB(1'b1), .OCEA(1'b1), .OCEB(1'b1), .WEA(1'b0), .WEB(1'b0),\n"
          "  .RSTA(1'b0), .RSTB(1'b0), .DOA0(a[0]), .DOB0(b[0]));\n"
          "initial begin #1 clk = 1; #1 $display(\"ran\"); $finish; end\nendmodule\n")
    (tmp_path / "tb.v").write_text(tb)
    (tmp_path / "dp16kd.v").write_text(ebr.ecp5_sim_model())
    p = run_tool(["--binary", "-CFLAGS", "-std=c++20", "-Wno-fatal", "-Wno-lint", "-Wno-style", "-Wno-PINMISSING",
                  "--top-module", "tb", "-o", "tb", *make_fixes(), *O0, "tb.v", "dp16kd.v"],
                 cwd=tmp_path)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    r = subprocess.run([str(tmp_path / "obj_dir" / "tb")], cwd=tmp_path, capture_output=True,
                       text=True, timeout=120)
    assert "DP16KD model: unsupported configuration" in r.stdout and "ran" not in r.stdout


# --- the table ROMs (rtl.ebr.rom) ------------------------------------------------------------
def _dp16kd_initvals(text: str) -> list:
    """``[(DATA_WIDTH_A, {INITVAL_xx: int})]`` of every DP16KD in a yosys netlist's Verilog."""
    import re
    out = []
    for params in re.findall(r"DP16KD\s+#\((.*?)\)\s*\S+\s*\(", text, re.S):
        w = int(re.search(r"\.DATA_WIDTH_A\((?:32'd)?(\d+)\)", params).group(1))
        iv = {f"INITVAL_{k}": int(v, 16)
              for k, v in re.findall(r"\.INITVAL_([0-9A-F]{2})\(320'h([0-9a-fA-F]+)\)", params)}
        out.append((w, iv))
    return out


#: the fpga preset's table mode (4096 x 4) in the default tier, the other modes in the slow one
@pytest.mark.parametrize("n", [n if n == 4 else pytest.param(n, marks=pytest.mark.slow)
                               for n in sorted(ebr.ROM_MODES)])
def test_rom_initial_contents_are_yosys_layout(tmp_path, n):
    """rtl.ebr.initvals lays a table out in a DP16KD's INITVAL parameters exactly as yosys's
    own ECP5 mapping of an inferred ROM does (the layout the vendor flow and the bitstream
    tools read), in every read mode: a random ROM of ROM_MODES[n] entries of n bits, mapped by
    yosys to one DP16KD in the n-bit mode."""
    from amaranth.hdl import unsigned
    from amaranth.lib.memory import Memory
    from chebyshade.gen import synth
    depth = ebr.ROM_MODES[n]
    rng = np.random.default_rng(n)
    vals = [int(v) for v in rng.integers(0, 1 << n, depth)]
    m = Module()
    mem = Memory(shape=unsigned(n), depth=depth, init=vals)
    m.submodules.mem = mem
    a = Signal(depth.bit_length() - 1)
    q = Signal(n)
    rp = mem.read_port()
    m.d.comb += [rp.addr.eq(a), q.eq(rp.data)]
    (tmp_path / "r.v").write_text(verilog.convert(m, name="r", ports=[a, q], emit_src=False))
    p = subprocess.run([synth.yosys_exe(), "-q", "-p", "read_verilog r.v; synth_ecp5 -top r; "
                        "write_verilog -noattr s.v"], cwd=tmp_path, capture_output=True,
                       text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-2000:]
    got = _dp16kd_initvals((tmp_path / "s.v").read_text())
    assert [w for w, _ in got] == [n]
    want = {k: v for k, v in ebr.initvals(vals, n).items() if v}
    assert {k: v for k, v in got[0][1].items() if v} == want


class RomProbe(Elaboratable):
    """Three tables through rtl.ebr.rom: 4096 x 10 bits on two ports (the fpga preset's
    specular table shape: three DP16KD in the 4-bit mode), 2048 x 9 and 700 x 13 on one port
    (9- and 18-bit modes); ``i`` = the four addresses, ``o`` = the four reads."""

    SPECS = ((4096, 10, 2), (2048, 9, 1), (700, 13, 1))

    def __init__(self, style):
        self.style = style
        rng = np.random.default_rng(21)
        self.tables = [[int(v) for v in rng.integers(0, 1 << w, d)] for d, w, _ in self.SPECS]
        self.abits = [(d - 1).bit_length() for d, _, _ in self.SPECS]
        self.i = Signal(sum(a * k for a, (_, _, k) in zip(self.abits, self.SPECS)))
        self.o = Signal(sum(w * k for _, w, k in self.SPECS))

    def elaborate(self, platform):
        m = Module()
        at, outs = 0, []
        for t, ((d, w, k), ab) in enumerate(zip(self.SPECS, self.abits)):
            addrs = []
            for _ in range(k):
                addrs.append(self.i[at:at + ab])
                at += ab
            outs += ebr.rom(m, self.tables[t], w, addrs, style=self.style, name=f"t{t}")
        m.d.comb += self.o.eq(Cat(*outs))
        return m


@pytest.mark.skipif(not _have_verilator(), reason="verilator is not installed")
def test_rom_dp16kd_in_verilator_equals_behavioural(tmp_path):
    """The instantiated table ROMs (DP16KD with their output registers, INITVAL as
    rtl.ebr.initvals writes them) in Verilator with the DP16KD model read the tables' own
    entries two clocks after the address, the behavioural form's values in Amaranth's
    simulator clock for clock, for random addresses and every table's first and last."""
    inst, beh = RomProbe("ecp5"), RomProbe("behavioural")
    text = _verilog(inst)
    assert len([ln for ln in text.splitlines() if ln.strip().startswith("DP16KD ")]) == 3 + 1 + 1
    n = 300
    rng = np.random.default_rng(4)
    cols = []
    for (d, _, k), ab in zip(RomProbe.SPECS, inst.abits):
        for _ in range(k):
            c = [int(v) for v in rng.integers(0, d, n)]
            c[:2] = [0, d - 1]
            cols.append((c, ab))
    words = []
    for c in range(n):
        w, at = 0, 0
        for col, ab in cols:
            w |= col[c] << at
            at += ab
        words.append(w)
    # the behavioural run (Amaranth), and the instantiated one (Verilator)
    got_a = _simulate(beh, words, 2)
    got_v = _verilator_outputs(tmp_path, inst, words, n + 2)
    assert got_v == got_a
    # the values are the tables' entries (independent of both simulations)
    for c in range(n):
        want, at, t_at = 0, 0, 0
        for t, (d, w, k) in enumerate(RomProbe.SPECS):
            for _ in range(k):
                want |= inst.tables[t][cols[t_at][0][c]] << at
                at += w
                t_at += 1
        assert got_v[c + 1] == want, f"clock {c}"


# --- delay lines in block RAM (Config.delay_ebr; rtl.fixed.AmaranthBackend.finish) ----------
# the taps of test_rtl_fixed's LUT-RAM test: stretches of 1, 2, 3, 16, 17, 18 and 40 clocks
from test_rtl_fixed import _TAPS  # noqa: E402
_X, _Y = Fmt(True, 10, 19), Fmt(False, 8, 12)     # 30 + 20 bits: two DP16KD per length


class DelayProbe(Elaboratable):
    """The delay lines of two inputs ``x`` (30-bit signed) and ``y`` (20-bit unsigned) to the
    taps :data:`_TAPS`, built by the backend with ``delay_ebr = kb`` and ``delay_ram = kr``
    in ``style``; ``i = {en, y, x}`` (``en``: the clock enable when ``gated``: an
    ``EnableInserter`` on the flip-flops and memories, the backend's ``enable`` for the
    instances), ``o`` = every tap of ``x`` then of ``y``, packed as unsigned words."""

    def __init__(self, style, kb, kr=0, gated=False, taps=_TAPS):
        from amaranth.hdl import EnableInserter
        from chebyshade.rtl.fixed import AmaranthBackend
        cfg = preset("default").replace(pipeline=3, delay_ebr=kb, delay_ram=kr)
        self.i = Signal(_X.width + _Y.width + 1)
        self.en = self.i[-1]
        m = Module()
        self.be = AmaranthBackend(cfg, m, dsp=style, enable=self.en if gated else None)
        x = self.be.input(self.i[:_X.width], _X, ())
        y = self.be.input(self.i[_X.width:-1], _Y, ())
        taps = [self.be.delay(v, d).raw[()] for v in (x, y) for d in taps]
        self.be.finish()
        self.o = Signal(sum(len(t) for t in taps))
        m.d.comb += self.o.eq(Cat(*(t.as_unsigned() for t in taps)))
        self.m = EnableInserter(self.en)(m) if gated else m

    def elaborate(self, platform):
        top = Module()
        top.submodules.lines = self.m
        return top


def _delay_run(n: int, seed: int, gated: bool, taps=_TAPS):
    """Random ``x``, ``y`` (every extreme first) and enables (60 % high when ``gated``):
    the packed input words, and the probe's output after each clock's edge computed from
    the inputs alone (tap d = the d-th last value taken in an enabled clock, 0 before)."""
    rng = np.random.default_rng(seed)
    xs = [_X.min_raw, _X.max_raw, 0, -1] + rng.integers(_X.min_raw, _X.max_raw, n - 4, endpoint=True).tolist()
    ys = [0, _Y.max_raw, _Y.max_raw, 1] + rng.integers(0, _Y.max_raw, n - 4, endpoint=True).tolist()
    ens = (rng.random(n) < 0.6).astype(int).tolist() if gated else [1] * n
    words, want, hx, hy = [], [], [], []
    for c in range(n):
        words.append((xs[c] & ((1 << _X.width) - 1)) | ys[c] << _X.width | ens[c] << (_X.width + _Y.width))
        if ens[c]:
            hx.append(xs[c])
            hy.append(ys[c])
        o, at = 0, 0
        for h, f in ((hx, _X), (hy, _Y)):
            for d in taps:
                o |= ((h[-d] if len(h) >= d else 0) & ((1 << f.width) - 1)) << at
                at += f.width
        want.append(o)
    return words, want


# (delay_ebr, delay_ram) -> block-RAM lengths, by hand: a stretch of L clocks from the line's
# last position (the tap before, or the register before that tap's where the stretch before
# went through block RAM) is block RAM over L - 1 clocks (L - 2 and a first flip-flop from
# the origin) when that is at least kb, then the tap's flip-flop: kb = 3: 16 - 1, 18 - 1,
# 19 - 1, 41 - 1; kb = 17: 16 and 17 too short (flip-flops), then 18 - 1, 41 - 1; kb = 4
# with LUT RAM from 2: the 3-clock stretch a LUT-RAM stage (one per line), then 17 - 1,
# 18 - 1, 19 - 1, 41 - 1
_EBR_LENGTHS = {(3, 0): ((15, 17, 18, 40), 0), (17, 0): ((17, 40), 0), (4, 2): ((16, 17, 18, 40), 2)}


@pytest.mark.parametrize("kb,kr", list(_EBR_LENGTHS))
@pytest.mark.parametrize("gated", [False, True], ids=["free", "enable"])
def test_delay_lines_in_block_ram_are_the_flip_flop_lines(kb, kr, gated):
    """``delay_ebr = kb``: in Amaranth's simulator (the behavioural RAM), every tap of both
    lines holds in every clock from the first the input ``d`` enabled clocks earlier (zeros
    before, as flip-flops start), with and without a random clock enable; the stretches in
    block RAM are the ones counted by hand, both lines' words of one length in one RAM."""
    lengths, ram_stages = _EBR_LENGTHS[(kb, kr)]
    probe = DelayProbe("behavioural", kb, kr, gated)
    st = probe.be.delay_stats
    assert st["ebr_groups"] == len(lengths) and st["ram_stages"] == ram_stages
    assert st["ebr_bits"] == (_X.width + _Y.width) * sum(lengths) and st["ebr_instances"] == 0
    words, want = _delay_run(400, seed=kb + 10 * kr + 100 * gated, gated=gated)
    got = _simulate(probe, words, 0)
    bad = next((c for c, (g, w) in enumerate(zip(got, want)) if g != w), None)
    assert bad is None, f"clock {bad}"


@pytest.mark.skipif(not _have_verilator(), reason="verilator is not installed")
@pytest.mark.parametrize("gated", [False, True], ids=["free", "enable"])
def test_delay_lines_in_dp16kd_in_verilator(tmp_path, gated):
    """The ecp5 style: each length's 50-bit word in two DP16KD (512 x 36, output register
    on; clock enables on CEA byte enables / CEB / OCE when ``gated``), simulated by
    Verilator with the DP16KD model: every tap in every clock is the input history's (the
    expectation computed from the inputs, not from either simulation)."""
    probe = DelayProbe("ecp5", 3, 0, gated)
    assert probe.be.delay_stats["ebr_instances"] == 2 * 4
    text = _verilog(DelayProbe("ecp5", 3, 0, gated))    # (a probe converts once)
    assert len([ln for ln in text.splitlines() if ln.strip().startswith("DP16KD ")]) == 8
    n = 700                                   # past 512 clocks: the RAM's addresses wrap
    words, want = _delay_run(n, seed=7 + gated, gated=gated)
    assert _verilator_outputs(tmp_path, probe, words, n) == want


@pytest.mark.skipif(not _have_verilator(), reason="verilator is not installed")
def test_shortest_block_ram_stretches_in_verilator(tmp_path):
    """The shortest block-RAM stages, read 1 and 2 entries behind their write (lengths 3 and
    4; taps 1, 5, 10, 14: block RAM over 3, 5 and 4 clocks), in Verilator with the DP16KD
    model and in Amaranth's simulator: every tap in every clock is the input history's."""
    taps = (1, 5, 10, 14)
    probe = DelayProbe("ecp5", 3, 0, False, taps)
    assert probe.be.delay_stats["ebr_groups"] == 3
    words, want = _delay_run(300, seed=11, gated=False, taps=taps)
    assert _simulate(DelayProbe("behavioural", 3, 0, False, taps), words, 0) == want
    assert _verilator_outputs(tmp_path, probe, words, 300) == want


def test_delay_ebr_field():
    from chebyshade.model import ConfigError
    with pytest.raises(ConfigError, match="delay_ebr must be 0"):
        preset("default").replace(delay_ebr=2)
    with pytest.raises(ConfigError, match="delay_ebr must be an integer in"):
        preset("default").replace(delay_ebr=514)
