"""The proven error bound of model.tight_bound (issue 12, item 2): its building blocks
enclose what they claim (against dense float sampling), the bound holds against the
bit-true model on independent random triangles (soundness), and it is tight: bound / worst
measured <= 3 (slow tier; a configuration that misses it states its achieved ratio)."""
import math

import numpy as np
import pytest

from chebyshade.model import preset
from chebyshade.model.bounds import error_bound
from chebyshade.model.errors import measure
from chebyshade.model.fit import target
from chebyshade.model import tight_bound as tb

from configs import NARROW, WIDE

SIX = {                      # the six of issue 12, and two more within 3x
    "default": preset("default"), "paper": preset("paper"), "narrow": NARROW, "wide": WIDE,
    "w5": preset("default").replace(name="w5", w=5),
    "lerp": preset("default").replace(name="lerp", arch="lerp"),
    "floor": preset("default").replace(name="floor", rounding="floor"),
    "w17t30": preset("default").replace(name="w17", w=17, theta_max_deg=30.0),
}
KEYS = ("angle_deg", "length", "normal_ulp", "diffuse_lsb", "specular_lsb")
#: measure()'s metric of each bound key
MEASURED = {"angle_deg": ("normals", "max_angle_deg"), "length": ("normals", "max_len_err"),
            "normal_ulp": ("normals", "max_ulp"), "diffuse_lsb": ("diffuse", "max_lsb"),
            "specular_lsb": ("specular", "max_lsb")}


# --- building blocks -------------------------------------------------------------------
def test_affine_forms_enclose_their_functions():
    rng = np.random.default_rng(4)
    n = 200
    c0 = rng.uniform(0.2, 1.4, n)
    c1 = rng.uniform(-0.05, 0.05, n)
    a = tb.Af(c0, c1, np.full(n, 1e-6))
    b = tb.Af(rng.uniform(-1, 1, n), rng.uniform(-0.1, 0.1, n))
    forms = {"mul": (a * b, lambda x, y: x * y), "sub": (a - b * 2.0, lambda x, y: x - 2 * y),
             "cos": (a.cos(), lambda x, y: np.cos(x)), "sin": (a.sin(), lambda x, y: np.sin(x)),
             "recip": (a.recip(), lambda x, y: 1 / x), "sqrt": (a.sqrt(), lambda x, y: np.sqrt(x)),
             "rsqrt": (a.rsqrt(), lambda x, y: x ** -0.5), "sq": (b.sq(), lambda x, y: y * y)}
    for t in np.linspace(-1, 1, 41):
        for e in (-1e-6, 0.0, 1e-6):
            x = c0 + c1 * t + e
            y = b.c0 + b.c1 * t
            for name, (f, fn) in forms.items():
                v = fn(x, y)
                assert np.all(f.lo <= v) and np.all(v <= f.hi), name


@pytest.mark.parametrize("name", ["default", "paper"])
def test_fit_error_bound_covers_a_dense_sample(name):
    """The per-sub-interval fit bound of every polynomial site (at the bound's own
    sub-intervals) is at least |p - f| on 64 points of each sub-interval (float
    evaluation, independent of the bound's method)."""
    cfg = SIX[name]
    n = tb.NSUB
    th, x, st = tb._theta_frame(cfg.theta_max_deg, n)
    for func, p in cfg.derived.polys.items():
        be = tb.ErrorBackend(cfg, [(tb.Af(1.0), tb.Af(0.0)), (x, st)], {}, n)
        be.param = th
        theta = th.c0[:, None] + th.c1[:, None] * np.linspace(-1, 1, 64)[None, :]
        phi = theta / (cfg.w - 1)
        v = {"x": np.cos(theta), "u": 1 - np.cos(theta), "c": np.cos(phi),
             "s": 1 - np.cos(phi)}[p.var]
        ph = th * (1.0 / (cfg.w - 1))
        vaf = {"x": th.cos(), "u": 1.0 - th.cos(), "c": ph.cos(),
               "s": (ph * 0.5).sin().sq() * 2.0}[p.var]
        be.sites[p.var] = tb.S(vaf, {}, np.zeros(n), None)
        site = {"cos_phi": "c" if cfg.var == "c" else "s", "recip": "r", "dich": "g"}[func]
        fval, e = be.fit(site, None)
        coeffs = [r * f.ulp for r, f in zip(p.coef_raw, p.coef_fmt)]
        err = np.abs(np.polynomial.polynomial.polyval(v, np.asarray(coeffs))
                     - target(func, cfg.w, v, p.var)).max(axis=1)
        assert np.all(err <= e), (func, float((err / e).max()))
        # and it is tight: within 2 % of the polynomial's largest error of the sample
        assert np.all(e <= err + 0.02 * err.max() + 1e-12), (func, float((e - err).max()))
        f_exact = target(func, cfg.w, v, p.var)
        assert np.all(fval.lo[:, None] <= f_exact + 1e-15)
        assert np.all(f_exact - 1e-15 <= fval.hi[:, None])


def _spans_of(tris, w):
    """Column and row spans (degrees) of real triangles, from the float reference."""
    from chebyshade.model import reference as ref
    from chebyshade.model.lattice import lattice_map
    col_pairs, row_pairs, _, _ = lattice_map(w)
    na, nb, nc = tris[:, 0], tris[:, 1], tris[:, 2]
    pts = {"A": na, "B": nb, "C": nc, "M_AB": ref.midpoint(na, nb),
           "M_AC": ref.midpoint(na, nc), "M_BC": ref.midpoint(nb, nc)}
    top = np.stack([pts[t] for t, _ in col_pairs], axis=-2)
    bot = np.stack([pts[b] for _, b in col_pairs], axis=-2)
    cols = ref.slerp_row(top, bot, w).reshape(len(tris), 5 * w, 3)
    left = cols[:, [lc * w + j for lc, _, j in row_pairs]]
    right = cols[:, [rc * w + j for _, rc, j in row_pairs]]
    return np.degrees(ref.angle(top, bot)).max(), np.degrees(ref.angle(left, right)).max()


@pytest.mark.parametrize("tm, w", [(90.0, 9), (90.0, 5), (45.0, 9)])
def test_level_spans_hold_for_real_triangles(tm, w):
    """The proven widest column and row pairs are at least the widest of 20,000 random
    (wide-spread) triangles and of the equilateral one, and not far above them."""
    from chebyshade.model.triangles import extreme_triangles, random_triangles
    sp = tb.level_spans(tm, w)
    tris = np.concatenate([random_triangles(20000, tm, 3, spread="wide"),
                           extreme_triangles(tm)["equilateral_theta_max"]])
    col, row = _spans_of(tris, w)
    assert col <= sp["columns"] <= col + 1e-6            # the equilateral triangle attains it
    assert row <= sp["rows"] <= row + 0.02 * tm
    assert sp["rows"] < tm and sp["dichotomy"] == tm
    if tm == 90.0:                                       # the octant: midsegment 60 deg
        assert sp["columns"] == pytest.approx(60.0)


# --- soundness ---------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["default", "narrow", "w5", "lerp"])
def test_bound_holds_on_random_triangles(name):
    """Soundness: every metric of the model on independent random triangles with random
    lights (and the named extremes) is within the proven bound."""
    cfg = SIX[name]
    b = tb.tight_bound(cfg, 256)
    assert set(KEYS) <= set(b) and b["subintervals"] == 256 and b["seconds"] > 0
    assert "proof" in b["method"]
    r = measure(cfg, n_triangles=300, seed=1234, with_bound=False)
    got = r["own"]
    for k in KEYS:
        grp, m = MEASURED[k]
        assert got[grp][m] <= b[k], (k, got[grp][m], b[k])


def test_tighter_than_the_first_order_bound():
    cfg = SIX["default"]
    t = tb.tight_bound(cfg, 256)
    o = error_bound(cfg)
    assert t["angle_deg"] < o["normals"]["max_angle_deg"] / 2
    assert t["specular_lsb"] < o["specular"]["max_lsb"] / 2


def test_shading_options_take_the_shade_bound_terms():
    cfg = SIX["default"].replace(name="tab", spec_table=10)
    b = tb.tight_bound(cfg, 128)
    assert "shade_bound" in b["method"]
    r = measure(cfg, n_triangles=100, seed=9, with_bound=False)
    assert r["specular"]["max_lsb"] <= b["specular_lsb"]
    assert r["diffuse"]["max_lsb"] <= b["diffuse_lsb"]


def test_a_site_that_may_overflow():
    """wrap: refused with the site's name; saturate: the clipped value is no further from
    the exact one than the unclipped (a fresh symbol of the error plus the rounding)."""
    from chebyshade.model.fixed import Fmt
    cfg = SIX["default"]
    v = tb.S(tb.Af(1.7), {"e": tb.Af(0.2)}, np.zeros(1), Fmt(True, 3, 4))
    frame = [(tb.Af(1.0), tb.Af(0.0))]
    be = tb.ErrorBackend(cfg.replace(name="wrap", overflow="wrap"), frame, {}, 1)
    with pytest.raises(OverflowError, match="'probe'"):
        be.quant(v, Fmt(True, 2, 2), "probe")
    be = tb.ErrorBackend(cfg, [(tb.Af(1.0), tb.Af(0.0))], {}, 1)
    q = be.quant(v, Fmt(True, 2, 2), "probe")
    assert q.errmag() == pytest.approx(0.2 + 0.125)
    with pytest.raises(OverflowError):                 # the exact value itself is outside
        be.quant(tb.S(tb.Af(2.5), {}, np.zeros(1), Fmt(True, 3, 4)), Fmt(True, 2, 2), "big")
    # a narrow theta_max at few bits: u = 1 - x may saturate below 0; still sound
    c = cfg.replace(name="t10", theta_max_deg=10.0, normal_frac=10, coef_frac=12)
    b = tb.tight_bound(c, 128)
    r = measure(c, n_triangles=200, seed=4, with_bound=False)
    assert r["normals"]["max_angle_deg"] <= b["angle_deg"]
    assert r["specular"]["max_lsb"] <= b["specular_lsb"]


# --- tightness (slow: the targeted search) --------------------------------------------------
#: (configuration, metric) -> the achieved ratio (+5 %) where 3 is missed, so that the test
#: still fails if it grows: none now.  NARROW (F = 10, C = 12, G = 2, orthogonal) was the
#: last: angle 0.982 deg against 0.204 found (4.8x); an inner end's error taken as one
#: vector of its 2-norm bound as well (0.827 deg), the U_j / T_j roundings per input code
#: (0.707 deg) and 300 more search rounds of the angle alone (FOCUS: 0.265 deg found) make
#: it 2.7x.
MISSES: dict = {}
#: more rounds of the angle alone where the worst angle needs them (a stronger sample)
FOCUS = {"narrow": 300}


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(SIX))
def test_bound_is_sound_and_within_3x_of_the_worst_found(name):
    """Per metric, the worst error a targeted search finds (about 9,000 triangles) is
    within the bound, and the bound is at most 3x it (MISSES: the achieved ratio)."""
    r = tb.bound_vs_measured(SIX[name], rounds=8, seed=7, focus_rounds=FOCUS.get(name, 0))
    assert r["sample"]["triangles"] > 5000 and "proof" in r["bound_method"]
    for k in KEYS:
        b, m = r[k]["bound"], r[k]["sample_max"]
        assert m <= b, (k, m, b)                                    # sound
        assert r[k]["ratio"] <= MISSES.get((name, k), 3.0), (name, k, b, m, r[k]["ratio"])


#: wide (the narrow configuration's form, s variable and rounding, 10.3 M input codes: ~25 s)
#: in the slow tier; narrow (s, half_up: 2,519 codes) and paper (c, floor: 20,150) in the
#: default tier
@pytest.mark.parametrize("name", ["narrow", "paper", pytest.param("wide", marks=pytest.mark.slow)])
def test_chain_residues_are_the_recurrences_own_roundings(name):
    """``U_j`` / ``T_j`` sites take the accumulated rounding of the recurrence per input
    code (``_chain_residues``): against the closed forms of the exact recurrence from the
    same code (``T_j = cos(j phi)``, ``U_j = sin((j + 1) phi) / sin(phi)``, ``cos(phi) = c``
    or ``1 - s``) and the bit-true ``U_j``, ``T_j`` of the integer engine through the
    public block function; and the sliding maximum against brute force."""
    from chebyshade.model import blocks
    from chebyshade.model.fixed import IntBackend
    cfg = SIX[name]
    var = "c" if cfg.var == "c" else "s"
    fmt = cfg.derived.formats[var]
    top = 1 - math.cos(math.radians(cfg.theta_max_deg) / (cfg.w - 1))
    if var == "c":
        lo, hi = int((1 - top) / fmt.ulp), int(1 / fmt.ulp)
    else:
        lo, hi = 1, int(top / fmt.ulp) + 1
    R = tb._chain_residues(cfg, lo, hi)
    codes = np.arange(lo, hi + 1)
    c = codes * fmt.ulp if var == "c" else 1 - codes * fmt.ulp
    phi = np.arccos(c)
    be = IntBackend(cfg.rounding, cfg.overflow)
    U, T = blocks.cheb(be, cfg, be.value(codes.astype(np.int64), fmt))
    assert R and set(R) == {f"U{j}" for j in U if j} | {f"T{j}" for j in T if j}
    for key, r in R.items():
        j = int(key[1:])
        v = U[j] if key[0] == "U" else T[j]
        hw = be.raw_of(v) * v.fmt.ulp
        with np.errstate(invalid="ignore", divide="ignore"):    # U_j(1) = j + 1
            exact = np.where(phi > 1e-7, np.sin((j + 1) * phi) / np.sin(phi), j + 1.0) \
                if key[0] == "U" else np.cos(j * phi)
        assert np.allclose(r, hw - exact, rtol=0, atol=1e-9), key
        assert np.abs(r).max() < j * (j + 2) * v.fmt.ulp      # a few roundings, not a slip
    rng = np.random.default_rng(3)
    a = rng.uniform(0, 1, 500)
    l = rng.integers(0, 500, 200)
    h = np.minimum(499, l + rng.integers(0, 80, 200))
    want = np.array([a[i:k + 1].max() for i, k in zip(l, h)])
    assert np.array_equal(tb._window_max(a, l, h), want)


def test_bound_does_not_depend_on_the_hash_seed():
    """The proven bound is the same float in processes with different ``PYTHONHASHSEED``
    (its rounded-up sums run in a fixed order; iterating a set of symbol keys once made the
    last digit vary from run to run, and with it the sidecar)."""
    import json
    import os
    import subprocess
    import sys
    code = ("import json; from chebyshade.model import preset; "
            "from chebyshade.model.tight_bound import tight_bound; "
            "r = tight_bound(preset('fpga'), 64); "
            "print(json.dumps({k: r[k] for k in ('angle_deg', 'length', 'diffuse_lsb', "
            "'specular_lsb')}))")
    outs = []
    for seed in ("1", "2", "3"):
        env = {**os.environ, "PYTHONHASHSEED": seed}
        p = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                           text=True, timeout=600)
        assert p.returncode == 0, p.stderr[-2000:]
        outs.append(json.loads(p.stdout))
    assert outs[0] == outs[1] == outs[2]
