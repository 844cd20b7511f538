"""Rung 4: the fast numpy-integer engine is bit-identical to the fxpmath engine, on every
output and (on a subset, with traces) on every shared internal signal."""
import numpy as np
import pytest

from chebyshade.model import preset
from chebyshade.model.api import quantise_inputs, run_raw
from chebyshade.model.triangles import extreme_lights, extreme_triangles, random_lights, random_triangles

from configs import CONFIGS, NARROW, PAPER_NARROW


def _batch(cfg, n, seed):
    tris = random_triangles(n, cfg.theta_max_deg, seed=seed, spread="wide")
    light = random_lights(tris, seed)
    return quantise_inputs(tris, cfg, light)


def _extremes(cfg):
    ins = []
    for name, t in extreme_triangles(cfg.theta_max_deg).items():
        for lt in extreme_lights(t).values():
            ins.append(quantise_inputs(t, cfg, lt))
    return {k: np.concatenate([i[k] for i in ins]) for k in ins[0]}


def _same(a, b):
    for f in ("normals", "diffuse", "specular", "flag"):
        x, y = getattr(a, f), getattr(b, f)
        assert x.shape == y.shape and np.array_equal(x, y), f"{f} differs"


def _fast_equals_fxpmath_500(name, first):
    """Of the 500 seeded triangles, the even (``first``) or the odd ones."""
    cfg = CONFIGS[name]
    raw = _batch(cfg, 500, seed=100)
    raw = {k: v[0 if first else 1::2] for k, v in raw.items()}
    _same(run_raw(raw, cfg, "fast"), run_raw(raw, cfg, "fxpmath", chunk=250))


@pytest.mark.parametrize("name", ["paper", "default", "narrow", "wide"])
def test_fast_equals_fxpmath_500_triangles(name):
    """The even 250 of 500 seeded triangles (the odd 250: the _odd twin, slow tier; the slow
    tier also runs 10,000 triangles of another seed per configuration)."""
    _fast_equals_fxpmath_500(name, True)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["paper", "default", "narrow", "wide"])
def test_fast_equals_fxpmath_500_triangles_odd(name):
    _fast_equals_fxpmath_500(name, False)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["paper", "default", "narrow", "wide"])
def test_fast_equals_fxpmath_10000_triangles(name):
    cfg = CONFIGS[name]
    raw = _batch(cfg, 10000, seed=200)
    _same(run_raw(raw, cfg, "fast"), run_raw(raw, cfg, "fxpmath", chunk=10000))


@pytest.mark.parametrize("cfg", [preset("paper"), preset("default"), NARROW, PAPER_NARROW,
                                 NARROW.replace(overflow="wrap", rounding="floor"),
                                 preset("default").replace(form="recurrence", var="c"),
                                 preset("default").replace(form="paper", rounding="floor"),
                                 preset("default").replace(name="lerp", arch="lerp"),
                                 NARROW.replace(name="lerp_narrow", arch="lerp", newton=2,
                                                overflow="wrap")],
                         ids=lambda c: f"{c.name}-{c.form}-{c.var}-{c.rounding}-{c.overflow}")
def test_every_shared_signal_and_extremes(cfg):
    raw = _batch(cfg, 200, seed=7)
    ext = _extremes(cfg)
    raw = {k: np.concatenate([raw[k], ext[k]]) for k in raw}
    a = run_raw(raw, cfg, "fast", trace=True)
    b = run_raw(raw, cfg, "fxpmath", trace=True)
    _same(a, b)
    assert a.trace.keys() == b.trace.keys() and len(a.trace) > (50 if cfg.arch == "cheb" else 10)
    for k in a.trace:
        assert np.array_equal(a.trace[k], b.trace[k]), k


@pytest.mark.parametrize("w", [3, 5, 9, 17])
def test_lerp_baseline_engines_agree(w):
    cfg = preset("default").replace(name="lerp", arch="lerp", w=w)
    raw = _batch(cfg, 100, seed=w)
    _same(run_raw(raw, cfg, "fast"), run_raw(raw, cfg, "fxpmath"))


#: at w = 17 (fxpmath ~3 s a form) the default tier keeps the orthogonal form; paper and
#: recurrence at w = 17 in the slow tier (every form at w = 3 and 5 in the default tier)
@pytest.mark.parametrize("w,form", [
    pytest.param(w, form, id=f"{form}-{w}",
                 marks=[pytest.mark.slow] if w == 17 and form != "orthogonal" else [])
    for form in ("paper", "orthogonal", "recurrence") for w in (3, 5, 17)])
def test_row_lengths_and_forms(w, form):
    cfg = preset("default").replace(w=w, form=form)
    raw = _batch(cfg, 60, seed=w)
    ext = _extremes(cfg)
    raw = {k: np.concatenate([raw[k], ext[k]]) for k in raw}
    _same(run_raw(raw, cfg, "fast"), run_raw(raw, cfg, "fxpmath"))


def test_saturation_boundaries_agree():
    """Inputs at the edges of their formats (saturating every output) agree too."""
    cfg = NARROW
    fn = cfg.derived.formats["normal"]
    fl = cfg.derived.formats["light"]
    vals = np.array([fn.min_raw, fn.max_raw, 0, 1 << fn.frac_bits, -(1 << fn.frac_bits)])
    rng = np.random.default_rng(0)
    n = 300
    raw = {k: rng.choice(vals, size=(n, 3)) for k in ("na", "nb", "nc", "l", "h")}
    raw.update({k: rng.choice([0, fl.max_raw, 1 << fl.frac_bits], size=n) for k in ("il", "ka", "kd", "ks")})
    for ov in ("saturate", "wrap"):
        c = cfg.replace(overflow=ov)
        _same(run_raw(raw, c, "fast"), run_raw(raw, c, "fxpmath"))
