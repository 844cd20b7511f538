"""model.tape's bound analysis, int32 path and rewrites: the exact bounds of every value hold
at run time on words over the whole range of every input (checked step by step), the int32
path is used where the formats fit and falls back to int64 where they do not, the program
refuses words outside their formats, and the shift/product rewrites give IntBackend's
integers."""
import threading

import numpy as np
import pytest

from chebyshade.model import api, preset, tape
from chebyshade.model.blocks import processor
from chebyshade.model.fixed import Fmt, IntBackend
from chebyshade.model.tape import TapeBackend, compile as compile_tape

from configs import NARROW, PAPER_NARROW, WIDE

D = preset("default")
CONFIGS = {"default": D, "narrow": NARROW, "wide": WIDE, "paper_narrow": PAPER_NARROW,
           "paper": preset("paper"), "fpga": preset("fpga"),
           "narrow_wrap_floor": NARROW.replace(overflow="wrap", rounding="floor"),
           "w3_orthogonal": D.replace(w=3, form="orthogonal"),
           "w5_paper_floor": D.replace(w=5, form="paper", rounding="floor"),
           "w17": D.replace(w=17),
           "lerp_narrow_wrap": NARROW.replace(name="lerp_narrow", arch="lerp", newton=2, overflow="wrap"),
           "default_table": D.replace(spec_table=6)}


def _program(cfg, c, **kw):
    be = TapeBackend(cfg.rounding, cfg.overflow)
    fm = cfg.derived.formats
    args = [be.input(k, (c, 3) if k in api.VECTOR_INPUTS else (c,),
                     fm["normal"] if k in api.VECTOR_INPUTS else fm["light"]) for k in api.INPUT_ORDER]
    return compile_tape(be, processor(be, cfg, *args, compact=True), **kw)


def _full_range(cfg, n, seed):
    """Raw words over the whole range of each input's format, the first rows at the
    format's minimum, maximum and zero."""
    rng = np.random.default_rng(seed)
    fm = cfg.derived.formats
    raw = {}
    for k in api.INPUT_ORDER:
        f = fm["normal"] if k in api.VECTOR_INPUTS else fm["light"]
        v = rng.integers(f.min_raw, f.max_raw + 1, (n, 3) if k in api.VECTOR_INPUTS else (n,))
        v[:3], v[3:6], v[6:8] = f.min_raw, f.max_raw, 0
        raw[k] = v
    return raw


@pytest.mark.parametrize("name", list(CONFIGS))
def test_bounds_hold_at_run_time_and_checked_program_equals_fxpmath(name):
    """Every step's result lies inside its computed bounds (the ground of every removed clip
    and every int32 choice) on full-range words, all in int64; and the outputs equal the
    fxpmath engine's full datapath."""
    cfg = CONFIGS[name]
    raw = _full_range(cfg, 24, seed=len(name))
    prog = _program(cfg, 24, narrow=False, check_bounds=True)
    got = [np.array(o) for o in prog.run(raw)]
    ref = api.run_raw(raw, cfg, "fxpmath", chunk=24)
    valid = api.lattice_map(cfg.w)[3]
    assert np.array_equal(ref.normals[:, valid], got[0])
    assert np.array_equal(ref.diffuse[:, valid], got[1])
    assert np.array_equal(ref.specular[:, valid], got[2])
    assert np.array_equal(ref.flag, got[3] != 0)


def test_bound_check_fails_on_words_outside_the_formats():
    """The run-time check can fail: words past the input format break the bounds."""
    cfg = NARROW
    raw = _full_range(cfg, 8, seed=1)
    raw["na"] = raw["na"] * 64
    prog = _program(cfg, 8, narrow=False, check_bounds=True)
    with pytest.raises(AssertionError, match="outside its bounds"):
        prog.run(raw, checked=True)


def test_program_refuses_words_outside_their_format():
    cfg = D
    raw = _full_range(cfg, 8, seed=2)
    raw["kd"][5] = cfg.derived.formats["light"].max_raw + 1
    prog = api._program(cfg, 8, threading.get_ident())
    with pytest.raises(ValueError, match=r"program input 'kd': words in \[.*\] outside its format"):
        prog.run(raw)


def _chain(be, a, b):
    """Sums, shifts, a product and roundings (half-up, saturating and wrapping)."""
    s = be.add(be.shl(a, 2), b)
    d = be.sub(s, be.max0(a))
    p = be.mul(d, b)
    q = be.quant(p, Fmt(True, 3, 5), "q")
    be.overflow = "wrap"
    r = be.quant(be.add(q, s), Fmt(True, 2, 4), "r")
    be.overflow = "saturate"
    return [s, d, q, r]


@pytest.mark.parametrize("fa,fb,int32", [
    (Fmt(True, 3, 6), Fmt(False, 2, 5), True),        # every value fits 32 bits
    (Fmt(True, 3, 22), Fmt(False, 2, 20), False)])    # products of 47 bits: int64 throughout
def test_int32_path_where_the_formats_fit_and_int64_where_not(fa, fb, int32):
    rng = np.random.default_rng(5)
    n = 40
    ra = rng.integers(fa.min_raw, fa.max_raw + 1, (n, 5))
    rb = rng.integers(fb.min_raw, fb.max_raw + 1, (n, 1))
    ra[0], ra[1], rb[0], rb[1] = fa.min_raw, fa.max_raw, fb.max_raw, fb.min_raw
    eager = IntBackend("half_up", "saturate")
    ref = _chain(eager, eager.value(ra, fa), eager.value(rb, fb))
    tb = TapeBackend("half_up", "saturate")
    vals = _chain(tb, tb.input("a", (n, 5), fa), tb.input("b", (n, 1), fb))
    prog = compile_tape(tb, vals)
    got = prog.run({"a": ra, "b": rb})
    for v, g, r in zip(vals, got, ref):
        assert v.fmt == r.fmt
        assert np.array_equal(g, np.broadcast_to(eager.raw_of(r), g.shape))
    assert (prog.loops["int32"] > 0) == int32
    if int32:
        assert prog.loops["int64"] == 0 and all(g.dtype == np.int32 for g in got)
    tb = TapeBackend("half_up", "saturate")              # (a tape compiles once)
    vals = _chain(tb, tb.input("a", (n, 5), fa), tb.input("b", (n, 1), fb))
    wide = compile_tape(tb, vals, narrow=False)       # the same integers all in int64
    assert wide.loops["int32"] == 0
    for g, w in zip(got, wide.run({"a": ra, "b": rb})):
        assert np.array_equal(g, w)


@pytest.mark.parametrize("rounding", ["floor", "half_up"])
def test_recurrence_rewrites_give_int_backend_integers(rounding):
    """``(a << k) - a * m`` -> ``a * (2^k - m)`` and ``(X - (b << s) + h) >> s`` ->
    ``((X + h) >> s) - b`` (the Chebyshev step ``2 c N_k - N_(k-1)``), at the extremes."""
    fa, fm = Fmt(True, 3, 14), Fmt(False, 2, 9)
    rng = np.random.default_rng(7)
    n = 30
    ra = rng.integers(fa.min_raw, fa.max_raw + 1, (n, 5))
    rc = rng.integers(fa.min_raw, fa.max_raw + 1, (n, 5))
    rm = rng.integers(fm.min_raw, fm.max_raw + 1, (n, 1))
    ra[:2], rc[:2], rm[0], rm[1] = [[fa.min_raw] * 5, [fa.max_raw] * 5], fa.max_raw, fm.max_raw, 0

    def step(be, a, c, m):
        two_c_a = be.sub(be.shl(a, 1), be.mul(a, m))              # (2 - m) a
        return be.quant(be.sub(two_c_a, c), Fmt(True, 3, 14), "n")

    eager = IntBackend(rounding, "saturate")
    want = eager.raw_of(step(eager, eager.value(ra, fa), eager.value(rc, fa), eager.value(rm, fm)))
    tb = TapeBackend(rounding, "saturate")
    out = step(tb, tb.input("a", (n, 5), fa), tb.input("c", (n, 5), fa), tb.input("m", (n, 1), fm))
    prog = compile_tape(tb, [out])
    assert np.array_equal(prog.run({"a": ra, "c": rc, "m": rm})[0], want)
    # both rewrites applied: no shift of a full-size value is left
    assert not any(s.func is np.left_shift for s in prog.steps)


def _is_lookup(step) -> bool:
    return getattr(step.func, "__name__", "") == "take" and getattr(step.func, "__self__", None) is not None


@pytest.mark.parametrize("rounding,overflow", [("half_up", "saturate"), ("floor", "wrap")])
def test_chains_of_one_small_value_become_a_table_with_int_backend_integers(rounding, overflow, monkeypatch):
    """Repeated squaring of a 12-bit value (``mul``, rounding, saturation or wrap, twice over)
    is one table lookup in the program, and gives IntBackend's integers on every one of the
    4096 possible words; with tables disabled the program keeps the operations and agrees."""
    fx = Fmt(False, 1, 11)                            # [0, 2): squares saturate or wrap
    x = np.arange(fx.min_raw, fx.max_raw + 1).reshape(-1, 1)

    def chain(be, v):
        y = be.quant(be.mul(v, v), fx, "y")
        return [be.quant(be.mul(y, y), fx, "z")]

    eager = IntBackend(rounding, overflow)
    want = eager.raw_of(chain(eager, eager.value(x, fx))[0])
    tb = TapeBackend(rounding, overflow)
    prog = compile_tape(tb, chain(tb, tb.input("x", x.shape, fx)), check_bounds=True)
    assert sum(map(_is_lookup, prog.steps)) == 1 and len(prog.steps) == 1
    assert np.array_equal(prog.run({"x": x})[0], want)
    monkeypatch.setattr(tape, "TABLE_MIN_OPS", 1 << 30)
    tb = TapeBackend(rounding, overflow)
    ops = compile_tape(tb, chain(tb, tb.input("x", x.shape, fx)))
    assert not any(map(_is_lookup, ops.steps)) and len(ops.steps) >= 6
    assert np.array_equal(ops.run({"x": x})[0], want)


def test_default_preset_specular_power_is_a_table(monkeypatch):
    """At the default preset the specular power's squarings are one lookup (fewer element
    operations per run), and the outputs equal those without tables on full-range words."""
    raw = _full_range(D, 40, seed=3)
    with_tables = _program(D, 40)
    monkeypatch.setattr(tape, "TABLE_MIN_OPS", 1 << 30)
    without = _program(D, 40)
    assert sum(map(_is_lookup, with_tables.steps)) == sum(map(_is_lookup, without.steps)) + 1
    assert with_tables.loops["int64"] < 0.85 * without.loops["int64"]
    for a, b in zip(with_tables.run(raw), without.run(raw)):
        assert np.array_equal(a, b)
