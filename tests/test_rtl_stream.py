"""The folded streaming processor equals the fully parallel model, bit for bit, at every R.

Each case drives :class:`rtl.stream.StreamProcessor` in Amaranth's simulator with >= 20
triangles (random ones plus every named extreme of ``model.triangles``, some under the
extreme lights) with random input bubbles and random output backpressure, and checks every
output beat against the fast model's texture row (:func:`model.api.run_raw`, the same
``model.blocks.processor`` the parallel RTL is checked against): raw integers of the normals,
diffuse, specular, the valid mask, the row index, first/last and the triangle's flag; beats in
order, none lost or duplicated (the count and the per-beat row index).  A run without bubbles
or backpressure measures II (clocks between input handshakes) and the latency (handshake to
the first beat's valid) and compares them with the schedule's.  A schedule with two row units'
destinations swapped is built (unchecked) and the same comparison must fail.
"""
import math

import numpy as np
import pytest

from chebyshade.model import preset
from chebyshade.model import schedule as ms
from chebyshade.model.api import quantise_inputs
from chebyshade.model.lattice import lattice_map
from chebyshade.model.triangles import extreme_lights, extreme_triangles, random_lights, random_triangles
from chebyshade.rtl.stream import StreamProcessor, expected_beats, simulate, unpack_beat

FIELDS = ("normals", "diffuse", "specular", "valid", "row", "first", "last", "flag")


def _inputs(cfg, n_random, seed):
    """Raw inputs: every named extreme (random lights), the first three extremes again under
    each extreme light, then ``n_random`` random triangles."""
    ex = extreme_triangles(cfg.theta_max_deg)
    tris = np.concatenate(list(ex.values()))
    parts = [quantise_inputs(tris, cfg, random_lights(tris, seed=seed))]
    few = tris[:3]
    for light in extreme_lights(few).values():
        parts.append(quantise_inputs(few, cfg, light))
    if n_random:
        rt = random_triangles(n_random, cfg.theta_max_deg, seed=seed)
        parts.append(quantise_inputs(rt, cfg, random_lights(rt, seed=seed + 1)))
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def _mismatches(cfg, run, want):
    """Beat-by-beat differences (first few) between the simulation and the model."""
    bad = []
    if len(run.beats) != len(want):
        bad.append(f"{len(run.beats)} beats out, {len(want)} expected")
    for k, (word, e) in enumerate(zip(run.beats, want)):
        g = unpack_beat(cfg, word)
        for f in FIELDS:
            if not np.array_equal(np.asarray(g[f]), np.asarray(e[f])):
                bad.append(f"beat {k} (triangle {k // cfg.S}, row {k % cfg.S}): {f} "
                           f"rtl {np.asarray(g[f]).tolist()} != model {np.asarray(e[f]).tolist()}")
        if len(bad) > 4:
            break
    return bad


def _check(cfg, n_random=8, seed=0, p_valid=0.7, p_ready=0.6, subset=None):
    """Simulate; the first 3 triangles at full rate (II and latency measured), the rest with
    bubbles and backpressure; every beat checked."""
    dut = StreamProcessor(cfg=cfg)
    q = _inputs(cfg, n_random, seed)
    if subset is not None:
        q = {k: v[subset] for k, v in q.items()}
    n = len(q["na"])
    S, II = cfg.S, dut.ii
    calm = 3 * II + dut.latency + S
    run = simulate(dut, q, p_valid=p_valid, p_ready=p_ready, seed=seed, calm=calm)
    assert len(run.accepted) == n
    bad = _mismatches(cfg, run, expected_beats(cfg, q))
    assert not bad, bad
    # full rate: II and latency as the schedule states, beat j at the schedule's clock
    assert np.diff(run.accepted[:3]).tolist() == [II] * 2
    assert [run.first_valid[t * S] - run.accepted[t] for t in range(3)] == [dut.latency] * 3
    assert [run.emitted[j] - run.accepted[0] for j in range(S)] == [p + ms.OUTPUT_DELAY for p in dut.schedule.push]
    assert run.emitted[3 * S - 1] < calm
    # with bubbles and backpressure, triangles are never taken faster than II
    assert min(np.diff(run.accepted)) >= II
    return n


_D = preset("default")
_P = preset("paper")
#: cheap cases for the default tier: w = 3 (S = 5, 13 evaluations); 12 of the 22 extreme cases
FAST = {
    "default3-R1-p1": _D.replace(name="d3", w=3, row_units=1, pipeline=1),
    "default3-R2-p2": _D.replace(name="d3", w=3, row_units=2, pipeline=2),
    "paper3-R4-p3": _D.replace(name="p3", w=3, form="paper", var="c", row_units=4, pipeline=3),
}
#: the cheaper shading options (a per-triangle ShadeInputs unit feeds the shade units), each
#: at pipeline 1 and at the DSP-speed level 4
SHADING = {"frac": {"shade_frac": -1}, "tri": {"shade_products": "triangle"},
           "cheap": {"shade_frac": -1, "shade_products": "triangle", "spec_table": 10}}
for _k, _kw in SHADING.items():
    for _pl, _R in ((1, 2), (4, 1)):
        FAST[f"{_k}3-R{_R}-p{_pl}"] = _D.replace(name=f"{_k}3", w=3, row_units=_R, pipeline=_pl,
                                                 **_kw)

#: delay lines in LUT RAM (``delay_ram``) in the streaming core at the DSP-speed level
FAST["cheap3-R1-p4-ram"] = FAST["cheap3-R1-p4"].replace(delay_ram=3)
#: and in block RAM (``delay_ebr``, the behavioural RAM) from 3 clocks, LUT RAM below
FAST["cheap3-R1-p4-ebr"] = FAST["cheap3-R1-p4"].replace(delay_ebr=3, delay_ram=2)


#: the single shading options at the DSP-speed level run in the slow tier (6 s each); the
#: default tier keeps each at pipeline 1 and their combination (cheap) at both levels, with
#: and without delay lines in LUT RAM or block RAM
FAST_SLOW = {"frac3-R1-p4", "tri3-R1-p4"}


@pytest.mark.parametrize("name", [n if n not in FAST_SLOW else pytest.param(n, marks=pytest.mark.slow)
                                  for n in FAST])
def test_stream_equals_parallel_model(name):
    assert _check(FAST[name], n_random=2, subset=slice(10, None)) >= 12


SLOW = {f"{p}-R{R}-p{pl}": base.replace(row_units=R, pipeline=pl)
        for p, base in (("default", _D), ("paper", _P)) for R in (1, 2, 4, 31)
        for pl in ((1,) if p == "default" else (3,))}
SLOW["default-R4-p3"] = _D.replace(row_units=4, pipeline=3)
SLOW["paper-R2-p0"] = _P.replace(row_units=2, pipeline=0)
SLOW["default3-R31-p0"] = _D.replace(name="d3", w=3, row_units=31, pipeline=0)
SLOW["default5-R1-p1"] = _D.replace(name="d5", w=5, row_units=1, pipeline=1)
SLOW["paper5-R4-p3"] = _D.replace(name="p5", w=5, form="paper", var="c", row_units=4, pipeline=3)
for _k, _kw in SHADING.items():
    SLOW[f"{_k}-R2-p1"] = _D.replace(row_units=2, pipeline=1, **_kw)


#: in the slow tier (CI): both presets at every R of the issue; the rest in the soak tier
SLOW_CI = {f"{p}-R{R}-p{pl}" for p, pl in (("default", 1), ("paper", 3)) for R in (1, 2, 4, 31)} | \
    {"cheap-R2-p1"}


@pytest.mark.slow
@pytest.mark.parametrize("name", [n if n in SLOW_CI else pytest.param(n, marks=pytest.mark.soak)
                                  for n in SLOW])
def test_stream_equals_parallel_model_w9(name):
    assert _check(SLOW[name], n_random=8, seed=5) >= 20


#: the processor built, synthesised and placed on an LFE5U-85F (the ``fpga`` preset): one row
#: unit, the DSP-speed pipeline, every cheaper shading option (a power table of 2^12 entries);
#: Amaranth's simulator runs its generic (behavioural) multipliers
TARGET = preset("fpga")


@pytest.mark.slow
def test_target_processor_w9():
    """The ``fpga`` preset's processor at w = 9 in Amaranth's simulator (behavioural multipliers):
    8 triangles (named extremes and random ones), the first 3 at full rate (II, latency, beat
    clocks as the schedule states), the rest with input bubbles and output backpressure;
    every beat the fast model's."""
    assert _check(TARGET, n_random=2, seed=9, subset=[0, 3, 7, 12, 17, 21, -2, -1]) == 8


def _swapped(cfg):
    """The schedule of ``cfg`` with two row evaluations issued in the same clock on different
    units exchanging their result registers."""
    dut = StreamProcessor(cfg=cfg)
    dut._MustUse__silence = True
    s = dut.schedule
    by = {}
    for o in s.rows:
        by.setdefault(o.issue, []).append(o)
    a, b = next(v for v in by.values() if len(v) >= 2)[:2]
    assert a.unit != b.unit
    return ms.corrupt_swap_rows(s, a.index, b.index), (a, b)


def test_corrupted_schedule_is_caught():
    cfg = _D.replace(name="d3", w=3, row_units=2, pipeline=1)
    bad, (a, b) = _swapped(cfg)
    with pytest.raises(ms.ScheduleError, match="routed to result register"):
        StreamProcessor(cfg=cfg, schedule=bad)
    dut = StreamProcessor(cfg=cfg, schedule=bad, unchecked=True)
    q = _inputs(cfg, 2, seed=3)
    q = {k: v[-4:] for k, v in q.items()}            # random triangles: distinct rows
    run = simulate(dut, q, p_valid=0.8, p_ready=0.8, seed=1)
    bad_beats = _mismatches(cfg, run, expected_beats(cfg, q))
    assert bad_beats and all("normals" in x or "diffuse" in x or "specular" in x
                             for x in bad_beats), bad_beats


def test_ports_and_errors():
    cfg = _D.replace(name="d3", w=3, row_units=3, pipeline=1)
    dut = StreamProcessor(cfg=cfg)
    dut._MustUse__silence = True
    F = cfg.derived.formats
    # input: 5 vectors of 3 normals + 4 light words; output: S normals, 2 x S out, mask, ...
    assert len(dut.i_tri.payload.as_value()) == 15 * F["normal"].width + 4 * F["light"].width
    S = cfg.S
    assert len(dut.o_row.payload.as_value()) == \
        S * 3 * F["normal"].width + 2 * S * F["out"].width + S + math.ceil(math.log2(S)) + 3
    with pytest.raises(TypeError, match="cfg must be a model.Config"):
        StreamProcessor(cfg="default")
    with pytest.raises(ValueError, match="arch 'cheb'"):
        StreamProcessor(cfg=_D.replace(arch="lerp", fit="minimax"))
    other = ms.build(9, 3, dut.unit_latency)
    with pytest.raises(ValueError, match="does not fit"):
        StreamProcessor(cfg=cfg, schedule=other)


def test_stream_with_a_specular_table():
    """The power table (a ROM in each shade unit, one clock more at pipeline >= 1) streams
    bit-exactly, through the CLI's simulation path (gen.sim)."""
    from chebyshade.gen.sim import simulate_block
    cfg = _D.replace(name="t3", w=3, row_units=2, pipeline=1, spec_table=10)
    rec = simulate_block(cfg, "stream_processor", n=6, seed=4)
    assert rec["pass"], rec.get("first_mismatch_text")
    assert rec["measured_ii"] == [rec["ii"]] and rec["measured_latency"] == [rec["latency"]]


def _round_sat(raw, shift, fmt, rounding):
    """Exact integer rounding of ``raw`` by ``shift`` fraction bits (``half_up``: add half an
    ulp then floor) and saturation into ``fmt``: the rule the configuration states."""
    v = [(int(x) + ((1 << (shift - 1)) if rounding == "half_up" else 0)) >> shift for x in raw]
    return np.array([min(max(x, fmt.min_raw), fmt.max_raw) for x in v], dtype=object)


@pytest.mark.parametrize("base", ["default", "paper"])
@pytest.mark.parametrize("pl", [1, 4])
def test_shade_inputs_unit_exact(base, pl):
    """The ShadeInputs unit in Amaranth's simulator: L, H rounded into ``shade`` and the
    ``I_l k`` products rounded and saturated into ``lightk``, against exact integer maths,
    for random words and every input at its format's minimum and maximum (the maxima
    overflow both targets: 2^17 - 1 in s(2,16) rounds to 2^15 in s(2,14), ~2 x ~2 > lightk),
    at the unit's stated latency; a configuration without the options is refused by name."""
    from chebyshade.model.config import ConfigError
    from chebyshade.rtl.sim import simulate as sim_block, stimulus
    from chebyshade.rtl.units import ShadeInputs
    cfg = (_D if base == "default" else _P).replace(pipeline=pl, shade_frac=-1,
                                                    shade_products="triangle")
    f = cfg.derived.formats
    dut = ShadeInputs(cfg=cfg)
    ins = stimulus(dut, 60, seed=2)
    for name in dut.inputs:
        fm = dut.ports[name].fmt
        corner = np.full((4,) + dut.ports[name].shape, fm.max_raw)
        corner[1] = fm.min_raw
        corner[2] = 0
        ins[name] = np.concatenate([corner, ins[name]])
    run = sim_block(dut, ins)
    assert not run.valid_errors and run.latency == dut.latency
    shift_v = f["normal"].frac_bits - f["shade"].frac_bits
    shift_k = 2 * f["light"].frac_bits - f["lightk"].frac_bits
    assert shift_v > 0 and shift_k > 0
    for o, i in (("o_l", "i_l"), ("o_h", "i_h")):
        want = _round_sat(ins[i].reshape(-1), shift_v, f["shade"], cfg.rounding).reshape(-1, 3)
        assert (np.asarray(run.outputs[o], dtype=object) == want).all(), o
    il = ins["i_il"]
    for o, k in (("o_ila", "i_ka"), ("o_ild", "i_kd"), ("o_ils", "i_ks")):
        prod = [int(a) * int(b) for a, b in zip(il, ins[k])]
        want = _round_sat(prod, shift_k, f["lightk"], cfg.rounding)
        assert (np.asarray(run.outputs[o], dtype=object) == want).all(), o
        assert want[0] == f["lightk"].max_raw               # the saturating corner
    assert run.outputs["o_l"][0][0] == f["shade"].max_raw
    with pytest.raises(ConfigError, match="shade_frac = 0 and shade_products = 'point'"):
        ShadeInputs(cfg=_D)
    frac = ShadeInputs(cfg=_D.replace(shade_frac=-1))
    frac._MustUse__silence = True
    assert frac.outputs == ("o_l", "o_h") and frac.inputs == ("i_l", "i_h")


@pytest.mark.parametrize("kw", list(SHADING.values()), ids=list(SHADING))
def test_shade_inputs_unit_is_in_the_core_and_the_schedule(kw):
    """With a per-triangle shading option the core has one ShadeInputs unit (and the default
    shading none), its latency is the schedule's ``shade_in`` stage, and no shade chunk
    issues before its results are readable."""
    from amaranth.back import rtlil
    from chebyshade.rtl.stream import input_stages
    from chebyshade.rtl.units import ShadeInputs
    for pl in (1, 4):
        cfg = _D.replace(name="t3", w=3, row_units=1, pipeline=pl, **kw)
        dut = StreamProcessor(cfg=cfg)
        si = ShadeInputs(cfg=cfg)
        dut._MustUse__silence = si._MustUse__silence = True
        s = dut.schedule
        # the schedule counts the unit's input registers (2 at the DSP-speed level)
        ins = input_stages(cfg)
        assert ins == (2 if pl == 4 else 0)
        assert dut.unit_latency["shade_in"] == si.latency + ins == s.lat["shade_in"]
        assert s.shade_in == 1 and min(c.issue for c in s.chunks) >= 2 + si.latency + ins
        assert dut.protocol()["units"]["shade_input_units"] == 1
        if pl == 1 and kw is SHADING["cheap"]:
            text = rtlil.convert(dut, name="sp", emit_src=False)
            assert text.count("module \\sp.core.shade_in\n") == 1
            assert "module \\sp.core.shade0\n" in text
    plain = StreamProcessor(cfg=_D.replace(name="t3", w=3, row_units=1, pipeline=1))
    assert "shade_in" not in plain.unit_latency and plain.schedule.shade_in is None
    assert plain.protocol()["units"]["shade_input_units"] == 0
    if kw is SHADING["cheap"]:
        assert "core.shade_in" not in rtlil.convert(plain, name="sp", emit_src=False)


@pytest.mark.slow
def test_normal_buffers_hold_every_lattice_point_once():
    """At w = 9, R = 1 the row evaluations' normals sit in one 32-entry LUT-RAM per shade
    unit (no register chain per row evaluation): together they hold each lattice point inside
    the triangle (``model.lattice``'s valid mask: 225) once."""
    from amaranth.hdl import Fragment
    cfg = _D.replace(row_units=1, pipeline=1)
    dut = StreamProcessor(cfg=cfg)
    Fragment.get(dut, None)
    bufs = dut.normal_buffers
    assert sum(b["entries"] for b in bufs) == int(lattice_map(cfg.w)[3].sum()) == 225
    assert sorted(b["shade_unit"] for b in bufs) == list(range(9))
    assert {(b["row_unit"], b["k"], b["banks"], b["depth"], b["memories"])
            for b in bufs} == {(0, 0, 1, 32, 1)}
    assert all(b["width"] == 3 * cfg.derived.formats["normal"].width for b in bufs)


def test_dsp_speed_normal_buffers_are_lut_ram_deep_memories():
    """At the DSP-speed level (the ``fpga`` preset: 64-entry buffers, 2 banks) each buffer is
    built of 64 / LUTRAM_DEPTH memories of LUTRAM_DEPTH entries, LUT RAM, one write port
    each, and the netlist holds exactly those memories (the bits through them are
    the slow tier's ``test_target_processor_w9``)."""
    from amaranth.hdl import Fragment
    from amaranth.hdl._mem import MemoryInstance
    from chebyshade.rtl.stream import LUTRAM_DEPTH
    cfg = TARGET
    dut = StreamProcessor(cfg=cfg)
    frag = Fragment.get(dut, None)
    bufs = dut.normal_buffers
    assert {(b["depth"], b["banks"]) for b in bufs} == {(64, 2)}
    assert all(b["memories"] == 64 // LUTRAM_DEPTH for b in bufs)
    mems = {}

    def walk(f, path):
        for sub, name, _ in f.subfragments:
            nm = name if isinstance(name, str) else ".".join(name) if name else "?"
            if isinstance(sub, MemoryInstance):
                mems[path + nm] = sub
            else:
                walk(sub, path + nm + ".")
    walk(frag, "")
    nb = {k: v for k, v in mems.items() if ".nbuf" in "." + k}
    assert len(nb) == sum(b["memories"] for b in bufs)
    assert {v._data.depth for v in nb.values()} == {LUTRAM_DEPTH}
    assert {len(v._write_ports) for v in nb.values()} == {1}
    assert {v._attrs.get("ram_style") for v in nb.values()} == {"distributed"}


# --- no stall: credits against the output FIFO ---------------------------------------------
#: a deep pipeline for its II (DSP-speed units at w = 3): many triangles in flight, so the
#: credits, not the schedule, decide whether a slot can take a triangle
_DEEP = FAST["cheap3-R1-p4"]


def _full_rate(cfg, depth, n):
    """``n`` random triangles, input always valid and output always ready, through a core with
    a ``depth``-entry output FIFO; the run and the model's beats."""
    dut = StreamProcessor(cfg=cfg, fifo_depth=depth)
    q = _inputs(cfg, n, seed=11)
    q = {k: v[-n:] for k, v in q.items()}
    run = simulate(dut, q, calm=10 ** 9)
    return dut, run, expected_beats(cfg, q)


@pytest.mark.parametrize("full", [True, False], ids=["need", "need-1"])
def test_credits_needed_is_exact_at_full_rate(full):
    """With :func:`credits_needed` entries every slot takes a triangle (gaps of exactly II
    over more triangles than fit in flight); with one entry fewer some slot finds no room
    (a gap of 2 II) -- and every beat is still right.  (The two depths are two cases, so a
    parallel run can simulate them at once.)"""
    dut0 = StreamProcessor(cfg=_DEEP)
    dut0._MustUse__silence = True
    need = ms.credits_needed(dut0.schedule)
    S, II = _DEEP.S, dut0.ii
    in_flight = need // S
    depth = dut0.fifo_depth                       # a power of two, the first >= need
    assert in_flight >= 3 and depth & (depth - 1) == 0 and need <= depth < 2 * need
    n = 2 * in_flight + 2
    depth = need if full else need - 1
    dut, run, want = _full_rate(_DEEP, depth, n)
    assert not _mismatches(_DEEP, run, want)
    gaps = np.diff(run.accepted).tolist()
    if full:
        assert gaps == [II] * (n - 1), (depth, gaps)
    else:
        assert max(gaps) > II and min(gaps) == II, (depth, gaps)


@pytest.mark.slow          # ~1 min of the simulator (the credit rule: test_credits_needed_is_exact_at_full_rate)
def test_smallest_fifo_loses_nothing_under_backpressure():
    """An output FIFO of one triangle's beats (``S``: the credits let one triangle in flight)
    with the output ready in 15 % of the clocks: every beat arrives, in order, bit-exact;
    triangles are taken at most every II clocks, and slower than at full rate."""
    cfg = _DEEP
    dut = StreamProcessor(cfg=cfg, fifo_depth=cfg.S)
    q = _inputs(cfg, 6, seed=4)
    q = {k: v[-6:] for k, v in q.items()}
    run = simulate(dut, q, p_valid=0.9, p_ready=0.15, seed=2)
    assert not _mismatches(cfg, run, expected_beats(cfg, q))
    gaps = np.diff(run.accepted)
    assert min(gaps) >= dut.ii and np.median(gaps) > dut.ii
    with pytest.raises(ValueError, match="fifo_depth must be an integer >= S"):
        StreamProcessor(cfg=cfg, fifo_depth=cfg.S - 1)


@pytest.mark.slow          # ~15 s of the simulator (its positive twin is slow too)
def test_without_credits_a_full_fifo_loses_beats():
    """The same run with the credit check removed (``credits=False``): the FIFO overflows and
    beats are lost -- the checks above can fail."""
    cfg = _DEEP
    dut = StreamProcessor(cfg=cfg, fifo_depth=cfg.S, credits=False)
    q = _inputs(cfg, 6, seed=4)
    q = {k: v[-6:] for k, v in q.items()}
    # every triangle is in within 6 II clocks and its beats within the latency after it;
    # the run stops at 3x that, as every beat that will ever come has come
    run = simulate(dut, q, p_valid=0.9, p_ready=0.15, seed=2,
                   max_cycles=3 * (8 * dut.ii + dut.latency + cfg.S))
    bad = _mismatches(cfg, run, expected_beats(cfg, q))
    assert bad and len(run.beats) < len(q["na"]) * cfg.S, bad


def test_slot_counters_per_group_and_multipliers_run_free():
    """Every mux slice, clock-enable group and banked normal buffer has a slot counter of its
    own (no shared select with thousands of loads: in the main job's synthesis no net but the
    clock, the reset and the output FIFO's has more than 908 sinks; no shared bank count
    routed across the device), and the multipliers of the ecp5 style have CE0 tied high."""
    from amaranth.hdl import Const, Fragment
    from test_rtl_dsp import _mult_instances
    dut = StreamProcessor(cfg=_DEEP.replace(dsp="ecp5"), dsp="ecp5")
    frag = Fragment.get(dut, None)
    names = [c.name for c in dut.slot_counters]
    assert len(names) == len(set(names)) > 20
    # every banked normal buffer counts its banks from a slot-clock copy of its own
    banked = [b for b in dut.normal_buffers if b["banks"] > 1]
    assert banked and all(f"ph_nbuf{b['shade_unit']}_{b['row_unit']}_{b['k']}_bank" in names
                          for b in banked)
    inst = _mult_instances(frag)
    assert inst and all(isinstance(i.ports["CE0"][0], Const) and i.ports["CE0"][0].value == 1
                        for i in inst)


@pytest.mark.parametrize("depth,lane", [(1, 144), (5, 5), (8, 4)])
def test_beat_fifo_against_a_queue(depth, lane):
    """:class:`rtl.stream.BeatFIFO` against a Python queue: random writes (never beyond what
    it holds, ``depth`` + the presented entry, as the credits guarantee) and random reads;
    every entry leaves once, in order; an entry written into the empty FIFO in clock ``t``
    is presented in ``t + LATENCY`` (= 4: input register, write, read latch, output register)
    and not before; with reads always enabled and a write every clock, an entry leaves every
    clock (depth >= 3; 2 in 5 clocks at depth 1);
    filled to ``depth + 1`` with reads off,
    all of them come out.  In lanes (one memory and set of pointers per ``lane`` bits) every
    bit of every entry is the one written (the lanes move in step)."""
    from amaranth.sim import Simulator
    from chebyshade.rtl.stream import BeatFIFO
    dut = BeatFIFO(width=12, depth=depth, lane=lane)
    assert len(dut.lanes) == -(-12 // lane)       # lanes of 5 and 4 bits: 3 memories each
    rng = np.random.default_rng(depth)
    n = 600
    # phases: 0..199 random; drain; 240..339 full rate; drain; 380.. fill with reads off; drain
    plan = []
    for t in range(n):
        if t < 200:
            plan.append((rng.random() < 0.5, rng.random() < 0.4))
        elif 240 <= t < 340:
            plan.append((True, True))
        elif 380 <= t < 380 + depth + 11:
            plan.append((True, False))
        else:
            plan.append((False, True))
    log = {"out": [], "in": [], "rdy_at": []}

    async def bench(ctx):
        held = 0                       # written and not yet taken (the credits' count)
        val = 0
        for t, (w, r) in enumerate(plan):
            w = w and held < depth + 1
            ctx.set(dut.r_en, int(r))
            if w:
                val = (val + int(rng.integers(1, 50))) % 4096
                ctx.set(dut.w_data, val)
                log["in"].append((t, val))
            ctx.set(dut.w_en, int(w))
            rdy = ctx.get(dut.r_rdy)
            if rdy:
                log["rdy_at"].append(t)
            if rdy and r:
                log["out"].append((t, ctx.get(dut.r_data)))
            held += int(w) - int(bool(rdy and r))
            await ctx.tick()
    sim = Simulator(dut)
    sim.add_clock(1e-6)
    sim.add_testbench(bench)
    sim.run()
    vals_in = [v for _, v in log["in"]]
    vals_out = [v for _, v in log["out"]]
    assert vals_out == vals_in[:len(vals_out)] and len(vals_out) >= len(vals_in) - depth - 1
    assert len(vals_out) == len(vals_in)          # the drain empties it
    # a write into the empty FIFO (clocks 0 and 240, after a drain) is presented exactly
    # LATENCY clocks later
    for t0 in (0, 240):
        tw = min(t for t, _ in log["in"] if t >= t0)
        assert min(t for t in log["rdy_at"] if t >= t0) == tw + BeatFIFO.LATENCY
    # full rate: one entry out in every clock of 250..339 (reads on, a write every clock) once
    # the memory holds the entries in flight (registered, being written, being read)
    out_t = {t for t, _ in log["out"]}
    rate = sum(t in out_t for t in range(250, 340))
    # (depth 1: an entry written in clock t is taken in t + LATENCY = t + 4 at the earliest
    # and the writer sees its place free in t + 5, so each of the 2 places it may hold serves
    # one entry in 5 clocks: 2 writes in 5 clocks)
    assert BeatFIFO.LATENCY == 4
    assert rate == (90 if depth >= 3 else 90 * 2 // 5)
    # from empty, with reads off, it takes depth + 1 entries (the memory's and the presented)
    assert sum(1 for t, _ in log["in"] if t >= 380) == depth + 1


def test_reset_mid_run_clears_what_is_in_flight():
    """A reset in the middle of a run (triangles in flight, beats in the FIFO, output
    stalled) drops everything in flight: the slot counters run on (they take no reset), and
    after it the core takes new triangles at slot starts and emits exactly their beats,
    bit-exact, in order; before it, what came out is a prefix of the first triangles' beats."""
    from amaranth.hdl import ClockDomain, Module as M
    from amaranth.sim import Simulator
    from chebyshade.rtl.stream import pack_inputs
    cfg = _DEEP
    inp = _inputs(cfg, 4, seed=7)
    n = len(inp["na"])
    first = {k: v[:4] for k, v in inp.items()}
    second = {k: v[4:] for k, v in inp.items()}
    want1 = [tuple(np.asarray(b[f]).tolist() for f in FIELDS) for b in expected_beats(cfg, first)]
    want2 = [tuple(np.asarray(b[f]).tolist() for f in FIELDS) for b in expected_beats(cfg, second)]
    dut = StreamProcessor(cfg=cfg)
    top = M()
    top.domains.sync = cd = ClockDomain("sync")
    top.submodules.dut = dut
    w1, w2 = pack_inputs(cfg, first), pack_inputs(cfg, second)
    i_bits, o_bits = dut.i_tri.payload.as_value(), dut.o_row.payload.as_value()
    got = {1: [], 2: []}
    rst_at = dut.latency + 2 * dut.ii          # triangles in flight, beats in the FIFO

    async def bench(ctx):
        part, words, k = 1, w1, 0
        c = 0
        while c < 40 * dut.ii + 4 * dut.latency and len(got[2]) < len(want2):
            if c == rst_at:
                ctx.set(cd.rst, 1)
                part, words, k = 2, w2, 0
            elif c == rst_at + 3:
                ctx.set(cd.rst, 0)
            in_reset = rst_at <= c < rst_at + 3
            ctx.set(dut.i_tri.valid, int(k < len(words) and not in_reset))
            if k < len(words):
                ctx.set(i_bits, words[k])
            # the output stalls for a while before the reset (beats wait in the FIFO)
            rdy = int(not (rst_at - dut.ii <= c < rst_at + 3))
            ctx.set(dut.o_row.ready, rdy)
            if not in_reset and k < len(words) and ctx.get(dut.i_tri.ready):
                k += 1
            if not in_reset and rdy and ctx.get(dut.o_row.valid):
                b = unpack_beat(cfg, ctx.get(o_bits))
                got[part].append(tuple(np.asarray(b[f]).tolist() for f in FIELDS))
            await ctx.tick()
            c += 1
    sim = Simulator(top)
    sim.add_clock(1e-6)
    sim.add_testbench(bench)
    sim.run()
    assert 0 < len(got[1]) < len(want1) and got[1] == want1[:len(got[1])]
    assert got[2] == want2
