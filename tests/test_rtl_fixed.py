"""The Amaranth engine's arithmetic against the integer engine, exhaustively on narrow
formats: every exact operation, ``quant`` for every rounding x overflow and both shift
directions, flags, masks and latency alignment."""
import itertools

import numpy as np
import pytest

from chebyshade.model import preset
from chebyshade.model.fixed import Fmt
from chebyshade.rtl.blocks import _Block
from amaranth.hdl import Module, Signal, signed

from chebyshade.rtl.fixed import AmaranthBackend
from chebyshade.rtl.sim import compare, simulate


class Op(_Block):
    """A test block: inputs ``ins`` = [(port, Fmt, shape)], datapath ``fn(be, **inputs)``."""

    def __init__(self, *, cfg, ins, fn):
        self._ins, self._fn = ins, fn
        super().__init__(cfg=cfg)

    def _inputs(self):
        return self._ins

    def _datapath(self, be, **v):
        return self._fn(be, **v)


def _all_raw(*fmts):
    """Every combination of raw values of the given scalar formats: arrays (N,)."""
    ranges = [range(f.min_raw, f.max_raw + 1) for f in fmts]
    combos = np.array(list(itertools.product(*ranges)), dtype=np.int64)
    return [combos[:, k] for k in range(len(fmts))]


def _check(dut, ins):
    run = simulate(dut, ins)
    mm = compare(run, dut.model(ins))
    assert mm is None, mm.describe()
    return run


SRC = [Fmt(True, 3, 3), Fmt(False, 2, 3)]
DST = [Fmt(True, 2, 1), Fmt(True, 1, 2), Fmt(False, 1, 1), Fmt(False, 2, 4), Fmt(True, 4, 5),
       Fmt(True, -1, 4), Fmt(True, 4, -1), Fmt(False, 0, 2), Fmt(True, 3, 3), Fmt(False, 1, 0)]


@pytest.mark.parametrize("rounding", ["floor", "half_up"])
@pytest.mark.parametrize("overflow", ["saturate", "wrap"])
@pytest.mark.parametrize("pipeline", [0, 3, 4])
@pytest.mark.parametrize("src", SRC, ids=str)
def test_quant_exhaustive(rounding, overflow, pipeline, src):
    """quant == model.fixed.quantise_raw for every raw value, into wider, narrower, finer,
    coarser, signed and unsigned formats (shift right with rounding, shift left, clip/wrap).
    At the DSP-speed level (4) the half-ulp addition and the saturation are one stage
    each (so 2 cycles when DST needs both), the saturation from overflow bits."""
    cfg = preset("default").replace(rounding=rounding, overflow=overflow, pipeline=pipeline)

    def fn(be, i_a):
        return {f"o_q{k}": be.quant(i_a, f, f"q{k}") for k, f in enumerate(DST)}
    dut = Op(cfg=cfg, ins=[("i_a", src, ())], fn=fn)
    if pipeline == 4:
        assert dut.latency == (rounding == "half_up") + (overflow == "saturate")
    else:
        assert dut.latency == (1 if pipeline >= 3 else 0)
    (a,) = _all_raw(src)
    _check(dut, {"i_a": a})


FMT_PAIRS = [(Fmt(True, 2, 2), Fmt(True, 1, 3)), (Fmt(True, 2, 1), Fmt(False, 2, 2)),
             (Fmt(False, 1, 3), Fmt(True, 3, 0)), (Fmt(False, 2, 1), Fmt(False, 1, 2))]


@pytest.mark.parametrize("pipeline", [3, 4])
@pytest.mark.parametrize("fa,fb", FMT_PAIRS, ids=lambda f: str(f))
def test_exact_ops_exhaustive(fa, fb, pipeline):
    """mul, add, sub, shl, max0, less, or_ and a quantised chain are exact for every pair of
    raw values, with mixed signedness and fraction alignment (level 4: DSP multipliers,
    pending sums built into registered adder trees)."""
    cfg = preset("paper").replace(pipeline=pipeline)

    def fn(be, i_a, i_b):
        p = be.mul(i_a, i_b)
        return {"o_mul": p, "o_add": be.add(i_a, i_b), "o_sub": be.sub(i_a, i_b),
                "o_bsa": be.sub(i_b, i_a), "o_shl": be.shl(i_a, 2), "o_max0": be.max0(i_a),
                "o_less": be.less(i_a, 1), "o_or": be.or_(be.less(i_a, 0), be.less(i_b, 2)),
                "o_chain": be.quant(be.add(p, be.const(3, Fmt(True, 2, 1))), Fmt(True, 2, 2), "c"),
                # exact results (whose Amaranth shape had to be fitted) feeding more exact ops
                "o_chain2": be.mul(be.sub(i_b, i_a), be.sub(i_a, i_b)),
                "o_chain3": be.sub(be.shl(be.add(i_a, i_b), 1), be.max0(be.sub(i_b, i_a)))}
    dut = Op(cfg=cfg, ins=[("i_a", fa, ()), ("i_b", fb, ())], fn=fn)
    a, b = _all_raw(fa, fb)
    _check(dut, {"i_a": a, "i_b": b})


@pytest.mark.parametrize("f", [Fmt(True, 2, 3), Fmt(False, 2, 3), Fmt(True, 1, 0), Fmt(True, 1, 1)],
                         ids=str)
def test_less_every_threshold_exhaustive(f):
    """``less`` at the DSP-speed level (two registered stages: halves compared, then joined)
    against every raw value for every threshold from below the format's range to above it
    (the halves' carry between them, the sign of the high half, the clamped cases)."""
    cfg = preset("paper").replace(pipeline=4)
    ts = range(f.min_raw - 2, f.max_raw + 3)

    def fn(be, i_a):
        return {f"o_lt{k}": be.less(i_a, t) for k, t in enumerate(ts)}
    dut = Op(cfg=cfg, ins=[("i_a", f, ())], fn=fn)
    assert dut.latency == 2
    (a,) = _all_raw(f)
    _check(dut, {"i_a": a})


@pytest.mark.parametrize("pipeline", [3, 4])
def test_dot_scale_any_where_stack(pipeline):
    """Vector operations on random vectors (dot, scale, stack, take, where, any, max0)."""
    cfg = preset("default").replace(pipeline=pipeline)
    fv, fs = Fmt(True, 2, 5), Fmt(False, 1, 4)
    mask = np.array([[True, False, True], [False, True, True]])

    def fn(be, i_u, i_v, i_s):
        d = be.dot(i_u, i_v)
        st = be.stack([i_u, be.quant(be.scale(i_v, i_s), fv, "sv")], axis=-2)   # (2, 3)
        flags = be.less(be.take(st, 1, axis=-2), 0)                               # (3,)
        return {"o_dot": d, "o_max0": be.max0(be.quant(d, Fmt(True, 3, 4), "d")),
                "o_stack": be.where(mask, st), "o_any": be.any(flags, axis=-1)}
    dut = Op(cfg=cfg, ins=[("i_u", fv, (3,)), ("i_v", fv, (3,)), ("i_s", fs, ())], fn=fn)
    assert dut.elements["o_stack"].shape == (2, 3)
    rng = np.random.default_rng(5)
    n = 400
    ins = {"i_u": rng.integers(fv.min_raw, fv.max_raw, (n, 3), endpoint=True),
           "i_v": rng.integers(fv.min_raw, fv.max_raw, (n, 3), endpoint=True),
           "i_s": rng.integers(fs.min_raw, fs.max_raw, (n,), endpoint=True)}
    ins["i_u"][:3] = fv.min_raw          # extremes: every component at the bottom/top
    ins["i_v"][:3] = fv.min_raw
    ins["i_u"][3:6] = fv.max_raw
    _check(dut, ins)


@pytest.mark.parametrize("pipeline", [0, 1, 2, 3, 4])
def test_latency_alignment(pipeline):
    """Operands of different latency are delayed to the later one: back-to-back items never
    mix.  Registers appear exactly at the levels <= cfg.pipeline; at level 4 the multiply
    takes the DSP primitive's cycles (rtl.dsp.LATENCY: input, pipeline and output register
    in the DSP, one fabric register = 4), the half-up rounding add 1, the saturation 1 and
    the final add 1 (2 + 4 + 1 + 1 + 1 = 9)."""
    from chebyshade.rtl.dsp import LATENCY
    assert LATENCY == 4
    cfg = preset("default").replace(pipeline=pipeline)
    f = Fmt(True, 3, 2)

    def fn(be, i_a, i_b):
        a2 = be.reg(be.reg(i_a, 1), 2)                     # latency 0, 1 or 2
        q = be.quant(be.mul(a2, i_b), Fmt(True, 4, 2), "q", level=3)
        s = be.add(q, i_b)                                 # i_b must be delayed to match
        return {"o_s": s, "o_b": i_b, "o_flag": be.less(i_a, 0)}
    dut = Op(cfg=cfg, ins=[("i_a", f, ()), ("i_b", f, ())], fn=fn)
    assert dut.latency == {0: 0, 1: 1, 2: 2, 3: 3, 4: 9}[pipeline]
    rng = np.random.default_rng(pipeline)
    ins = {k: rng.integers(f.min_raw, f.max_raw, 300, endpoint=True) for k in ("i_a", "i_b")}
    _check(dut, ins)


def test_delays_are_shared():
    """Delaying one value to several latencies makes taps of one delay line per element."""
    from amaranth.hdl import Fragment
    cfg = preset("default").replace(pipeline=3)
    m = Module()
    be = AmaranthBackend(cfg, m)
    f = Fmt(True, 2, 3)
    v = be.input(Signal(15), f, (3,))
    d3 = be.delay(v, 3)
    d5 = be.delay(v, 5)
    assert len(be._delays) == 6                       # 3 elements x taps {3, 5}
    assert d3.lat == 3 and d5.lat == 5
    d5b = be.delay(d3, 5)                             # delaying a delayed value: same line
    assert len(be._delays) == 6 and all(x is y for x, y in zip(d5b.raw, d5.raw))
    assert be.reg(d5, 1).raw[0].name.endswith("_d6") and len(be._delays) == 9
    c = be.delay(be.const(3, f), 4)                   # constants are never registered
    assert len(be._delays) == 9 and c.lat == 4
    be.finish()
    assert be.delay_stats == {"ff_bits": 3 * 6 * 5, "ram_stages": 0, "ram_bits": 0,
                              "ebr_groups": 0, "ebr_bits": 0, "ebr_instances": 0}
    with pytest.raises(RuntimeError, match="after finish"):
        be.delay(v, 7)
    Fragment.get(m, None)                             # elaborated: no UnusedElaboratable


#: taps of one delay line: stretches of 1, 2, 3, 16, 17, 18 and 40 clocks between them
_TAPS = (1, 3, 6, 22, 39, 57, 97)


@pytest.mark.parametrize("k", [0, 2, 3, 17, 18])
@pytest.mark.parametrize("gated", [False, True], ids=["free", "enable"])
def test_delay_lines_in_lut_ram_are_the_flip_flop_lines(k, gated):
    """``delay_ram = k``: every tap of a delay line holds, in every clock from the first
    (the memories start as zeros, like the flip-flops), the input ``d`` (enabled) clocks
    earlier -- checked against the input sequence itself; under an ``EnableInserter`` with
    a random enable too (memory writes and address counters hold with the flip-flops).
    Stretches of at least ``k + 1`` clocks are RAM stages of at most 17 clocks each and the
    tap's own flip-flop (the first stretch after one flip-flop from the origin)."""
    from amaranth.hdl import EnableInserter, Fragment
    from amaranth.sim import Simulator
    cfg = preset("default").replace(pipeline=3, delay_ram=k)
    f = Fmt(True, 4, 5)
    m = Module()
    be = AmaranthBackend(cfg, m)
    x = Signal(signed(f.width), name="x")
    v = be.input(x, f, ())
    taps = {d: be.delay(v, d).raw[()] for d in _TAPS}
    be.finish()
    # counted by hand: a stretch of L clocks from the line's last position (the tap before,
    # or the register before that tap's where that tap ended RAM stages) with L - 1 >= k is
    # RAM stages over L - 1 clocks, in stages of at most 17 (18 -> 2, 40 -> 3), each holding
    # its length - 1 clocks in RAM, then the tap's flip-flop, and the line goes on from one
    # clock before the tap; 9 bits.  k = 2: stretches 1, 2 (flip-flops), 3, 17, 18, 19, 41
    # -> RAM over 2, 16, 17, 18 (9 + 9), 40 (14 + 13 + 13): 8 stages, 85 clocks in RAM
    stages, ram_clocks = {0: (0, 0), 2: (8, 85), 3: (7, 83), 17: (4, 53), 18: (3, 36)}[k]
    assert be.delay_stats["ram_stages"] == stages
    assert be.delay_stats["ram_bits"] == f.width * ram_clocks
    en = Signal(init=1, name="en")
    top = EnableInserter(en)(m) if gated else m
    rng = np.random.default_rng(k + 100 * gated)
    xs = rng.integers(f.min_raw, f.max_raw, 400, endpoint=True).tolist()
    ens = (rng.random(400) < 0.6).astype(int).tolist() if gated else [1] * 400
    got = {d: [] for d in _TAPS}

    async def bench(ctx):
        for xv, e in zip(xs, ens):
            ctx.set(x, xv)
            ctx.set(en, e)
            for d in _TAPS:
                got[d].append(ctx.get(taps[d]))
            await ctx.tick()
    sim = Simulator(Fragment.get(top, None))
    sim.add_clock(1e-6)
    sim.add_testbench(bench)
    sim.run()
    # the values taken in enabled clocks, in order; tap d in clock c = the d-th last of them
    for d in _TAPS:
        hist, want = [], []
        for xv, e in zip(xs, ens):
            want.append(hist[-d] if len(hist) >= d else 0)
            if e:
                hist.append(xv)
        assert got[d] == want, (d, next(i for i, (g, w) in enumerate(zip(got[d], want)) if g != w))


def test_delay_ram_field():
    from chebyshade.model import ConfigError
    with pytest.raises(ConfigError, match="delay_ram must be 0"):
        preset("default").replace(delay_ram=1)
    with pytest.raises(ConfigError, match="delay_ram must be an integer in"):
        preset("default").replace(delay_ram=65)


# --- the DSP-speed level on the model's blocks --------------------------------------------
from chebyshade.rtl.blocks import BasicBlock, CosPhi, Dichotomy, N2, Recip, Shade  # noqa: E402
from chebyshade.rtl.sim import expected, stimulus                                   # noqa: E402

from test_rtl_blocks import _rows_inputs                                            # noqa: E402

DSP_CFGS = {"default-p4": preset("default").replace(pipeline=4),
            "paper-p4": preset("paper").replace(pipeline=4)}


@pytest.mark.parametrize("name", ["default-p4", pytest.param("paper-p4", marks=pytest.mark.slow)])
def test_dsp_level_basic_block(name):
    """The basic block at the DSP-speed level: bit-exact against the fast model on random
    scanlines, random raw words and the named extremes (saturation reached), with
    ``o_valid`` and every output at the latency the component states; the same raw
    integers as at level 3."""
    cfg = DSP_CFGS[name]
    dut = BasicBlock(cfg=cfg)
    ins, ex = _rows_inputs(dut, 300, seed=23)
    run = simulate(dut, ins)
    assert not run.valid_errors and run.latency == dut.latency
    want = expected(dut, ins)
    mm = compare(run, want)
    assert mm is None, mm.describe()
    p3 = BasicBlock(cfg=cfg.replace(pipeline=3))
    p3._MustUse__silence = True                        # built for its model and latency only
    ref = p3.model(ins)
    assert all((ref[k] == want[k]).all() for k in want)
    tail = want["o_normals"][-len(ex):]
    fn = cfg.derived.formats["normal"]
    assert (tail == fn.max_raw).any() and (tail == fn.min_raw).any()
    assert dut.latency > p3.latency


@pytest.mark.parametrize("name", list(DSP_CFGS))
@pytest.mark.parametrize("cls", [CosPhi, Recip, N2, Dichotomy, Shade], ids=lambda c: c.__name__)
def test_dsp_level_units(name, cls):
    """cos_phi, recip, n2, dichotomy and shade at the DSP-speed level, bit-exact at their
    stated latency on triangle-derived and uniformly random raw inputs."""
    cfg = DSP_CFGS[name]
    dut = cls(cfg=cfg)
    ins = stimulus(dut, 300, seed=5, raw_fraction=0.3)
    _check(dut, ins)


def test_dsp_style_argument():
    """The backend takes the multiplier style as an argument or from rtl.dsp.dsp_style; the
    ECP5 style instantiates one MULT18X18D per 18-bit product of the default basic block
    (the 19-bit s(2,17) operands with a LUT correction, not a second multiplier)."""
    from amaranth.hdl import Fragment, Instance
    from chebyshade.model import blocks as mb
    from chebyshade.model.cost import multipliers
    from chebyshade.rtl.dsp import dsp_style
    cfg = DSP_CFGS["default-p4"]
    bad = Module()
    bad._MustUse__silence = True
    with pytest.raises(ValueError, match="dsp style"):
        AmaranthBackend(cfg, bad, dsp="asic")
    mults = multipliers(cfg, "basic_block")
    assert max(wide for (_, wide, _) in mults) == 19      # the s(2,17) operands
    n = sum(mults.values())

    def instances(frag):
        own = sum(isinstance(f, Instance) and f.type == "MULT18X18D" for f, _, _ in frag.subfragments)
        return own + sum(instances(f) for f, _, _ in frag.subfragments)
    with dsp_style("ecp5"):
        dut = BasicBlock(cfg=cfg)
        assert instances(Fragment.get(dut, None)) == n
    dut = BasicBlock(cfg=cfg)                            # outside the context: behavioural
    assert instances(Fragment.get(dut, None)) == 0
    m = Module()
    be = AmaranthBackend(cfg, m, dsp="ecp5")
    f = cfg.derived.formats["normal"]
    a = be.input(Signal(3 * f.width), f, (3,))
    mb.basic_block(be, cfg, a, a)
    assert be.dsp_count == n and be.dsp == "ecp5"
    assert instances(Fragment.get(m, None)) == n
