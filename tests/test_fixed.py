"""Fixed-point semantics (DESIGN §4) against exact Python integer arithmetic."""
import itertools
from fractions import Fraction

import numpy as np
import pytest

from chebyshade.model.fixed import Fmt, FormatError, fmt_for, quantise_raw


def exact_quant(raw, src, dst, rounding, overflow):
    """Independent definition: the real value, rounded by Fraction arithmetic."""
    v = Fraction(raw) / Fraction(2) ** src.frac_bits * Fraction(2) ** dst.frac_bits
    r = (v.numerator // v.denominator) if rounding == "floor" else \
        ((v + Fraction(1, 2)).numerator // (v + Fraction(1, 2)).denominator)
    if overflow == "saturate":
        return max(dst.min_raw, min(dst.max_raw, r))
    m = r % (1 << dst.width)
    return m - (1 << dst.width) if dst.signed and m >= 1 << (dst.width - 1) else m


@pytest.mark.parametrize("rounding", ["floor", "half_up"])
@pytest.mark.parametrize("overflow", ["saturate", "wrap"])
@pytest.mark.parametrize("src,dst", [
    (Fmt(True, 3, 5), Fmt(True, 2, 2)), (Fmt(True, 3, 5), Fmt(False, 1, 3)),
    (Fmt(False, 4, 4), Fmt(True, 2, 1)), (Fmt(True, 2, 3), Fmt(True, 2, 6)),
    (Fmt(True, -2, 9), Fmt(True, -3, 8)), (Fmt(True, 4, 0), Fmt(True, 2, -1))])
def test_quantise_exhaustive(src, dst, rounding, overflow):
    raws = np.arange(src.min_raw, src.max_raw + 1)
    got = quantise_raw(raws, src, dst, rounding, overflow)
    want = [exact_quant(int(r), src, dst, rounding, overflow) for r in raws]
    assert got.tolist() == want


def test_floor_is_shift_not_truncation():
    # the fxpmath trap: 'trunc' rounds toward zero; floor of -0.25 at 0 fraction bits is -1
    assert quantise_raw(np.array([-1]), Fmt(True, 2, 2), Fmt(True, 2, 0), "floor", "saturate")[0] == -1
    # half_up of -0.5 is 0 (not half-to-even, not away from zero)
    assert quantise_raw(np.array([-2, 2, 6]), Fmt(True, 3, 2), Fmt(True, 3, 0), "half_up", "wrap").tolist() == [0, 1, 2]


@pytest.mark.parametrize("fa,fb", list(itertools.product(
    [Fmt(True, 2, 2), Fmt(False, 2, 1), Fmt(True, -1, 4), Fmt(False, 0, 3)], repeat=2)))
def test_growth_rules_hold_every_exact_result(fa, fb):
    ra = np.arange(fa.min_raw, fa.max_raw + 1)
    rb = np.arange(fb.min_raw, fb.max_raw + 1)
    A, B = np.meshgrid(ra, rb)
    pm = fa.mul(fb)
    prod = A * B
    assert prod.min() >= pm.min_raw and prod.max() <= pm.max_raw
    for op, f in (("add", fa.add(fb)), ("sub", fa.sub(fb))):
        fr = f.frac_bits
        x = A * 2 ** (fr - fa.frac_bits)
        y = B * 2 ** (fr - fb.frac_bits)
        r = x + y if op == "add" else x - y
        assert r.min() >= f.min_raw and r.max() <= f.max_raw, (op, f)


def test_fmt_for_holds_bound_with_precision():
    for bound in [1.0, 0.195, 0.0192, 5.3, 8.0, 1e-3]:
        f = fmt_for(bound, 16)
        assert f.max_value >= bound
        assert f.max_value < 4 * bound + 1e-12           # not wasteful
        # 16 significant bits below the leading one
        assert f.ulp <= bound * 2.0 ** -15
    assert fmt_for(1.0, 16) == Fmt(True, 2, 16)
    with pytest.raises(FormatError):
        fmt_for(0.0, 8)


def test_represent_saturates_and_rounds():
    f = Fmt(True, 2, 4)
    assert f.represent(1.0) == 16 and f.represent(5.0) == f.max_raw and f.represent(-9) == f.min_raw
    assert f.represent(0.03125) == 1 and f.represent(0.03125, "floor") == 0


@pytest.mark.parametrize("rounding", ["floor", "half_up"])
@pytest.mark.parametrize("overflow", ["saturate", "wrap"])
def test_quantise_wide_words_exactly(rounding, overflow):
    # words over 62 bits are computed on Python integers: still exact
    rng = np.random.default_rng(1)
    src, dst = Fmt(True, 12, 70), Fmt(True, 3, 30)
    raws = [int(v) for v in rng.integers(-2**62, 2**62, 200)]
    raws = [r * (1 << 19) + int(rng.integers(0, 1 << 19)) for r in raws] + [-(2**69) - 7, 2**80 - 1]
    got = quantise_raw(np.array(raws, dtype=object), src, dst, rounding, overflow)
    assert got.dtype == np.int64
    assert got.tolist() == [exact_quant(r, src, dst, rounding, overflow) for r in raws]


def test_wide_configuration_runs_in_the_fast_engine_only():
    from chebyshade.model import preset
    from chebyshade.model.api import quantise_inputs, run_raw
    from chebyshade.model.triangles import random_triangles
    cfg = preset("default").replace(normal_frac=24, coef_frac=28, guard=4)
    raw = quantise_inputs(random_triangles(20, 90.0, seed=1), cfg)
    out = run_raw(raw, cfg, "fast")
    assert out.normals.dtype == np.int64
    with pytest.raises(FormatError, match="fxpmath engine cannot hold"):
        run_raw(raw, cfg, "fxpmath")


@pytest.mark.parametrize("rounding", ["floor", "half_up"])
@pytest.mark.parametrize("overflow", ["saturate", "wrap"])
@pytest.mark.parametrize("src,dst", [
    (Fmt(True, 3, 5), Fmt(True, 4, 5)), (Fmt(True, 3, 5), Fmt(True, 4, 3)),
    (Fmt(False, 2, 4), Fmt(True, 4, 2)), (Fmt(True, 2, 2), Fmt(True, 2, 4)),
    (Fmt(True, 3, 5), Fmt(True, 2, 2)), (Fmt(True, 2, 3), Fmt(True, 2, 2))])
def test_trusted_quantise_skips_only_steps_that_change_nothing(src, dst, rounding, overflow):
    """``trusted=True`` (the fast engine's path: values inside their format) gives the exact
    result for every in-range raw value, where the overflow step is skipped (the source
    range fits) and where it is not; and neither path writes into its input."""
    raws = np.arange(src.min_raw, src.max_raw + 1)
    keep = raws.copy()
    want = [exact_quant(int(r), src, dst, rounding, overflow) for r in raws]
    for trusted in (False, True):
        assert quantise_raw(raws, src, dst, rounding, overflow, trusted=trusted).tolist() == want
        assert np.array_equal(raws, keep)
    one = quantise_raw(np.int64(raws[-1]), src, dst, rounding, overflow, trusted=True)
    assert one.shape == () and int(one) == want[-1]


def test_int_backend_checks_its_inputs_and_shares_no_buffer_it_writes():
    from chebyshade.model.fixed import IntBackend
    be = IntBackend("half_up", "saturate")
    f = Fmt(True, 2, 4)
    with pytest.raises(FormatError, match=r"raw values in \[-3, 32\] do not fit format s\(2,4\)"):
        be.value(np.array([-3, 32]), f)
    a = np.array([[5, -7, 31], [-32, 0, 1]])
    keep = a.copy()
    x = be.value(a, f)
    y = be.add(be.shl(x, 1), x)                     # an own buffer written in place
    d = be.dot(x, x)
    q = be.quant(be.mul(x, x), Fmt(True, 3, 2), "q")
    assert np.array_equal(a, keep)
    assert be.raw_of(y).tolist() == (3 * keep).tolist()
    assert be.raw_of(d).tolist() == (keep * keep).sum(axis=-1).tolist()
    # exact: (a/16)^2 = a^2/256 at 2 fraction bits, half-up = floor(a^2/64 + 1/2), in s(3,2)
    assert be.raw_of(q).tolist() == [[min(15, (v * v + 32) // 64) for v in row] for row in keep.tolist()]


def _random_datapath(be, a, b, seed, steps=14):
    """A random chain of the engine's operations on ``a`` (n, 5) and ``b`` (n, 1), its
    choices drawn from ``seed`` and the formats only (so every engine builds the same one):
    shifts, sums and differences (aligned and constant operands), products, rounding into
    narrower, wider and shifted formats, max(0, .), reinterpretation.  Returns every value."""
    rng = np.random.default_rng(seed)
    vals = [a, b]
    for _ in range(steps):
        u, v = vals[rng.integers(len(vals))], vals[rng.integers(len(vals))]
        op = rng.choice(["shl", "add", "sub", "mul", "quant", "quant", "max0", "const"])
        fu = u.fmt
        if op == "shl" and fu.width < 50:
            r = be.shl(u, int(rng.integers(1, 6)))
        elif op in ("add", "sub") and \
                max(fu.width, v.fmt.width) + abs(fu.frac_bits - v.fmt.frac_bits) < 58:
            r = (be.add if op == "add" else be.sub)(u, v)
        elif op == "mul" and fu.width + v.fmt.width < 60:
            r = be.mul(u, v)
        elif op == "const" and fu.width < 56:
            c = Fmt(True, 2, int(rng.integers(0, 12)))
            k = be.const(int(rng.integers(c.min_raw, c.max_raw + 1)), c)
            r = be.add(u, k) if rng.integers(2) else be.sub(k, u)
        elif op == "max0":
            r = be.max0(u)
        else:
            ib = int(rng.integers(-2, 5))
            dst = Fmt(bool(rng.integers(2)) or ib < 1, ib, int(rng.integers(max(1 - ib, 0), 18)))
            mode = be.overflow
            be.overflow = rng.choice(["saturate", "wrap"])
            r = be.quant(u, dst, "q")
            be.overflow = mode
        vals.append(r)
    return vals


@pytest.mark.parametrize("rounding", ["floor", "half_up"])
@pytest.mark.parametrize("seed", range(40))
def test_compiled_tape_equals_int_backend_on_random_datapaths(seed, rounding):
    """model.tape (buffers reused in place, batch-innermost layout, the exact rewrites of
    shifts, constants and clips) gives IntBackend's integers (checked above against exact
    arithmetic) on random operation chains, at every format's extremes and random words."""
    from chebyshade.model.fixed import IntBackend
    from chebyshade.model.tape import TapeBackend, compile as compile_tape
    fa, fb = Fmt(True, 3, 14), Fmt(False, 2, 9)
    rng = np.random.default_rng(100 + seed)
    n = 9
    ra = rng.integers(fa.min_raw, fa.max_raw + 1, (n, 5))
    rb = rng.integers(fb.min_raw, fb.max_raw + 1, (n, 1))
    ra[0], ra[1], rb[0], rb[1] = fa.min_raw, fa.max_raw, fb.max_raw, fb.min_raw
    eager = IntBackend(rounding, "saturate")
    ref = _random_datapath(eager, eager.value(ra, fa), eager.value(rb, fb), seed)
    tb = TapeBackend(rounding, "saturate")
    vals = _random_datapath(tb, tb.input("a", (n, 5), fa), tb.input("b", (n, 1), fb), seed)
    # only the last values are outputs: the others may be rewritten, fused or dropped
    keep = [(i, v) for i, v in enumerate(vals) if v.node is not None][-3:]
    prog = compile_tape(tb, [v for _, v in keep])
    got = prog.run({"a": ra, "b": rb})
    for (i, v), g in zip(keep, got):
        assert v.fmt == ref[i].fmt
        assert np.array_equal(g, np.broadcast_to(ref[i].raw, g.shape)), (i, v.fmt)
