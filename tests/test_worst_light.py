"""``model.worst_light``: the worst light per lattice point is at least as bad as dense
independent light samples, its analytic diffuse maximiser agrees with brute force, the
reported light reproduces through the public API, and issue 12's reproduction."""
import math

import numpy as np
import pytest

from chebyshade import model
from chebyshade.model import reference as ref
from chebyshade.model.api import Light, quantise_inputs, run_raw
from chebyshade.model.errors import compare
from chebyshade.model.lattice import lattice_map
from chebyshade.model.triangles import random_triangles
from chebyshade.model.worst_light import (bittrue_shade, diffuse_candidates, exact_shade,
                                          hardware_normals, light_of, worst_light)

SCENE_MATERIAL = (1.0, 0.1, 0.7, 0.3)


def fibonacci_sphere(n):
    k = np.arange(n) + 0.5
    z = 1 - 2 * k / n
    r = np.sqrt(1 - z * z)
    phi = math.pi * (1 + 5 ** 0.5) * k
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=-1)


def test_analytic_diffuse_maximiser_agrees_with_brute_force():
    """max over unit L of |max(0, N_hw.L) - max(0, N.L)|: the 8 analytic candidates reach
    the maximum of a dense sphere sample, and nothing exceeds |N_hw - N|."""
    rng = np.random.default_rng(7)
    S = fibonacci_sphere(400_000)                                    # ~0.3 deg apart
    f = lambda N, Nh, L: np.abs(np.maximum(0, L @ Nh) - np.maximum(0, L @ N))  # noqa: E731
    for case in range(12):
        N = rng.standard_normal(3)
        N /= np.linalg.norm(N)
        d = rng.standard_normal(3) * 10.0 ** -rng.uniform(1, 4)
        if case % 3 == 0:                       # mostly a length error
            d = N * d[0] + d * 1e-3
        Nh = N + d
        cand = diffuse_candidates(N, Nh)
        best = max(f(N, Nh, c) for c in cand)
        brute = f(N, Nh, S).max()
        assert best >= brute - 1e-15
        # the sample's resolution: within 1 - cos(0.5 deg) of the maximum
        assert brute >= best * (1 - 1e-4) - 1e-15
        assert best <= np.linalg.norm(d) + 1e-15


def dense_sample(cfg, tris, m, seed, material=None, per_point=False):
    """Max bit-true error over ``m`` independent random lights per lattice point: L uniform
    on the sphere; H within 40 deg of the exact normal (where N.H^n is not negligible);
    with ``material`` None, k_a in [0, 0.3], k_d, k_s in [0, 1] on the light grid.
    ``per_point``: the maxima per triangle and point, (T, P) arrays."""
    rng = np.random.default_rng(seed)
    raw = hardware_normals(cfg, tris)
    ex = ref.normal_block(tris[:, 0], tris[:, 1], tris[:, 2], cfg.w)
    v = lattice_map(cfg.w)[3]
    nr, N = raw[:, v], ex[:, v]
    Nm = N[:, :, None, :]
    scale = 2.0 ** cfg.out_bits
    bd = bs = 0.0
    pd = np.zeros(N.shape[:2])
    ps = np.zeros(N.shape[:2])
    for _ in range(m // 100):
        sh = N.shape[:2] + (100,)
        L = rng.standard_normal(sh + (3,))
        L /= np.linalg.norm(L, axis=-1, keepdims=True)
        r = rng.standard_normal(sh + (3,))
        r -= np.sum(r * Nm, -1, keepdims=True) * Nm
        r /= np.linalg.norm(r, axis=-1, keepdims=True)
        a = rng.uniform(0, math.radians(40), sh + (1,))
        H = np.cos(a) * Nm + np.sin(a) * r
        if material is None:
            k = np.floor(rng.uniform(0, 1, sh + (3,)) * 4096) / 4096
            mat = (1.0, 0.3 * k[..., 0], k[..., 1], k[..., 2])
        else:
            mat = material
        rd, rs = bittrue_shade(cfg, nr[:, :, None, :], L, H, *mat)
        ed, es = exact_shade(cfg, Nm, L, H, *mat)
        bd = max(bd, float(np.abs(rd - ed * scale).max()))
        bs = max(bs, float(np.abs(rs - es * scale).max()))
        pd = np.maximum(pd, np.abs(rd - ed * scale).max(axis=-1))
        ps = np.maximum(ps, np.abs(rs - es * scale).max(axis=-1))
    return (pd, ps) if per_point else (bd, bs)


CONFIGS = {
    "default": lambda: model.preset("default"),
    "narrow": lambda: model.preset("default").replace(name="narrow", normal_frac=11, coef_frac=13),
    "paper": lambda: model.preset("paper"),
}


@pytest.mark.parametrize("name", list(CONFIGS))
@pytest.mark.parametrize("material", [None, SCENE_MATERIAL], ids=["any-material", "scene-material"])
def test_worst_light_is_at_least_as_bad_as_a_dense_sample(name, material):
    cfg = CONFIGS[name]()
    tris = random_triangles(4, cfg.theta_max_deg, 9, spread="wide")
    w = worst_light(cfg, tris, material=material, seed=0)
    d, s = dense_sample(cfg, tris, 600, seed=12345, material=material)
    if name == "narrow" and material is not None:
        # known gap (F = 11, fixed k_s = 0.3): the dense sample can land its quantised H one
        # dot ulp further than the search realises; allow exactly that: one ulp of N.H
        # through the power, I_l k_s n 2^(O - F) LSB (k_d 2^(O - F) for the diffuse term)
        F, O = cfg.normal_frac, cfg.out_bits
        tol_s = material[0] * material[3] * cfg.spec_exp * 2.0 ** (O - F)
        tol_d = material[0] * material[2] * 2.0 ** (O - F)
    else:
        tol_s = tol_d = 0.0
    assert w["specular"]["worst_light_max_lsb"] >= s - tol_s
    assert w["diffuse"]["worst_light_max_lsb"] >= d - tol_d


@pytest.mark.parametrize("material", [None, SCENE_MATERIAL], ids=["any-material", "scene-material"])
def test_the_reported_worst_light_reproduces_through_the_api(material):
    """The triangle, point and light of the report, run through model.shade_triangles and
    compared with model.reference, give the reported error at that point."""
    cfg = model.preset("default")
    tris = random_triangles(3, cfg.theta_max_deg, 4, spread="wide")
    w = worst_light(cfg, tris, material=material)
    S = cfg.S
    for key in ("diffuse", "specular"):
        e = w[key]
        t = np.asarray([[e["triangle"]["A"], e["triangle"]["B"], e["triangle"]["C"]]])
        assert np.array_equal(t[0], tris[e["triangle"]["index"]])
        lt = light_of(e)
        if material is not None:
            assert (lt.I_l, lt.k_a, lt.k_d, lt.k_s) == material
        for v in (lt.L, lt.H):
            assert abs(np.linalg.norm(v) - 1) < 1e-12
        res = model.shade_triangles(t, cfg, lt)
        exact = ref.normal_block(t[:, 0], t[:, 1], t[:, 2], cfg.w)
        dref, sref = ref.shade_light(exact, lt, cfg.spec_exp, cfg.out_bits)
        i, j = e["point"]
        assert 0 <= i < S and 0 <= j < S and lattice_map(cfg.w)[3][j, i]
        raw = res.diffuse_raw if key == "diffuse" else res.specular_raw
        want = (dref if key == "diffuse" else sref)[0, j, i] * 2 ** cfg.out_bits
        assert abs(raw[0, j, i] - want) == pytest.approx(e["worst_light_max_lsb"], abs=1e-9)
        assert w[key]["per_triangle"].max() == pytest.approx(e["worst_light_max_lsb"])


def issue12_case():
    cfg = model.preset("default").replace(
        name="issue12", w=5, theta_max_deg=90.0, form="recurrence", var="s", fit="minimax",
        deg_cos=2, deg_recip=3, deg_dich=3, normal_frac=12, coef_frac=14, guard=0, out_bits=8,
        rounding="half_up", overflow="saturate", spec_exp=16)
    tri = np.array([[[0.6536639343232576, -0.07185143770418641, -0.7533663331108454],
                     [-0.7017019389550025, 0.2852916625501091, -0.6528576078642147],
                     [-0.44767701779607744, -0.6590685172650093, -0.6043293615962348]]])
    light = Light(L=(-0.26451796354467644, -0.36398621279705345, -0.8930533488296405),
                  H=(-0.3496138986665508, -0.2329817691720905, -0.9074632869117172),
                  I_l=1, k_a=0.1, k_d=0.7, k_s=0.3)
    return cfg, tri, light


def test_issue_12_reproduction_is_found_and_exceeded():
    cfg, tri, light = issue12_case()
    sampled = compare(cfg, tri, light, run_raw(quantise_inputs(tri, cfg, light), cfg))
    assert sampled["specular"]["max_lsb"] > 2.3          # the issue's 2.37 LSB
    scene = worst_light(cfg, tri, material=SCENE_MATERIAL)
    anym = worst_light(cfg, tri)
    assert scene["specular"]["worst_light_max_lsb"] >= sampled["specular"]["max_lsb"]
    assert scene["diffuse"]["worst_light_max_lsb"] >= sampled["diffuse"]["max_lsb"]
    # a free k_s (up to 1) scales the error up
    assert anym["specular"]["worst_light_max_lsb"] >= scene["specular"]["worst_light_max_lsb"]


def test_progress_and_early_stop():
    cfg = model.preset("default").replace(name="n", normal_frac=10, coef_frac=12)
    tris = random_triangles(20, cfg.theta_max_deg, 3, spread="wide")
    seen = []
    r = worst_light(cfg, tris, chunk=4, progress=lambda d, t: seen.append((d, t)),
                    stop_above=(0.0, 0.0))
    assert seen == [(4, 20)] and r["stopped"] and r["triangles"] == 4
    assert len(r["diffuse"]["per_triangle"]) == 4


# --- the per-point bound and the pruned search -------------------------------------------------
BOUND_CONFIGS = dict(CONFIGS, floor=lambda: model.preset("default").replace(
    name="floor", rounding="floor"), w5=lambda: model.preset("default").replace(name="w5", w=5),
    n64=lambda: model.preset("default").replace(name="n64", spec_exp=64, out_bits=10))


@pytest.mark.parametrize("name", list(BOUND_CONFIGS))
@pytest.mark.parametrize("material", [None, SCENE_MATERIAL], ids=["any-material", "scene-material"])
def test_point_bounds_hold_at_every_point(name, material):
    """The proven per-point bound of ``point_bounds`` is at least, at every lattice point,
    the worst the search finds there and the worst of 600 independent random lights (an
    independent sampler: uniform L, H within 40 deg of N, random k's); and it is not loose
    for the scene material (within 1.5x of the search's worst at most points)."""
    from chebyshade.model.worst_light import _points, _search_chunk, point_bounds
    cfg = BOUND_CONFIGS[name]()
    tris = random_triangles(3, cfg.theta_max_deg, 21, spread="wide")
    raw = hardware_normals(cfg, tris)
    ex = ref.normal_block(tris[:, 0], tris[:, 1], tris[:, 2], cfg.w)
    nr, N, _ = _points(cfg, raw, ex)
    for cells in (12, 96):
        ud, us = point_bounds(cfg, nr, N, material, cells)
        bd, bs = _search_chunk(cfg, nr, N, np.random.default_rng(1), material)
        assert np.all(ud >= bd.err) and np.all(us >= bs.err)
        pd, ps = dense_sample(cfg, tris, 600, seed=77, material=material, per_point=True)
        assert np.all(ud >= pd) and np.all(us >= ps)
    if material is not None:
        assert np.median(ud / bd.err) < 1.5 and np.median(us / np.maximum(bs.err, 0.25)) < 1.5


@pytest.mark.parametrize("material", [None, SCENE_MATERIAL], ids=["any-material", "scene-material"])
def test_the_pruned_search_searches_few_points_and_finds_the_worst(material):
    """``prune=True``: the points not searched have bounds at most the maximum found (so
    none can exceed it), the maximum is at least a dense independent sample's, the light
    reported reproduces through the API, and for the scene material under a quarter of the
    points are searched."""
    cfg = model.preset("default")
    tris = random_triangles(24, cfg.theta_max_deg, 5, spread="wide")
    w = worst_light(cfg, tris, material=material, prune=True)
    d, s = dense_sample(cfg, tris[:6], 300, seed=4321, material=material)
    pts = w["points"]
    for key, dense in (("diffuse", d), ("specular", s)):
        m = w[key]["worst_light_max_lsb"]
        assert m >= dense
        assert pts[key]["largest_bound_not_searched"] <= m
        e = w[key]
        t = np.asarray([[e["triangle"]["A"], e["triangle"]["B"], e["triangle"]["C"]]])
        lt = light_of(e)
        c = compare(cfg, t, lt, run_raw(quantise_inputs(t, cfg, lt), cfg))
        assert c[key]["max_lsb"] >= m - 1e-9
        assert np.nanmax(w[key]["per_triangle"]) == pytest.approx(m)
    assert w["triangles"] == 24 and pts["total"] == 24 * len(lattice_map(cfg.w)[3].nonzero()[0])
    if material is not None:
        assert pts["specular"]["searched"] + pts["diffuse"]["searched"] < 0.25 * 2 * pts["total"]
    # and it stops at the first batch over a target
    r = worst_light(cfg, tris, material=material, prune=True, stop_above=(0.0, 0.0))
    assert r["stopped"] and r["points"]["specular"]["searched"] <= 256
    # below a target (prune_below): the points skipped are proven within it, the decision
    # (over the target or not) is the full search's
    for tgt in ((1.0, 2.0), (0.5, 0.5)):
        r = worst_light(cfg, tris, material=material, prune=True, prune_below=tgt)
        for key, t in zip(("diffuse", "specular"), tgt):
            m = r[key]["worst_light_max_lsb"]
            assert r["points"][key]["largest_bound_not_searched"] <= max(t, m)
            assert (m > t) == (w[key]["worst_light_max_lsb"] > t)
