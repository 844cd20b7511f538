"""The out-of-range flag: 0 for every triangle whose edges are all <= theta_max, 1 for every
triangle with an edge >= theta_max + epsilon (``Derived.flag_eps_deg``), over narrow and wide
configurations; epsilon below a limit derived here from the formats alone.

Triangles are classified by their float edge angles (:func:`model.api.edge_angles`, exact
maths), never by the hardware; the flag is the bit-true processor's (``run_raw``), which the
RTL and Verilog tests show equal to the RTL's."""
import itertools
import math

import numpy as np
import pytest

from chebyshade.model import preset
from chebyshade.model.api import edge_angles, quantise_inputs, run_raw
from chebyshade.model.blocks import matrix_block
from chebyshade.model.fixed import IntBackend
from chebyshade.model.triangles import random_triangles, random_unit, rotate_towards

#: per normal_frac F: (coef_frac C, guard G); F = 6 is the narrowest build, 24 a wide one
WIDTHS = {6: (6, 0), 10: (12, 1), 16: (16, 1), 24: (28, 2)}
THETAS = (5.0, 10.0, 30.0, 60.0, 90.0)


def _cfg(w, tm, F, **kw):
    C, G = WIDTHS[F]
    # the flag does not depend on the fit: Chebyshev interpolation builds in 0.1 s
    return preset("default").replace(name=f"w{w}_t{tm:g}_F{F}", w=w, theta_max_deg=tm,
                                     normal_frac=F, coef_frac=C, guard=G, fit="chebyshev", **kw)


FAST = {  # narrow and wide ends of every axis, the rounding modes, forms and the baseline
    "w17_t5_F10_minimax": preset("default").replace(w=17, theta_max_deg=5.0, normal_frac=10),
    "w17_t5_F6": _cfg(17, 5.0, 6), "w17_t90_F24": _cfg(17, 90.0, 24),
    "w9_t10_F10": _cfg(9, 10.0, 10), "w9_t5_F16_floor": _cfg(9, 5.0, 16, rounding="floor"),
    "w9_t90_F6_floor": _cfg(9, 90.0, 6, rounding="floor"), "w5_t5_F24": _cfg(5, 5.0, 24),
    "w5_t30_F6": _cfg(5, 30.0, 6), "w9_t60_F10_paper_c": _cfg(9, 60.0, 10, form="paper", var="c"),
    "w17_t10_F16_orth": _cfg(17, 10.0, 16, form="orthogonal"),
    "lerp_w9_t5_F10": _cfg(9, 5.0, 10, arch="lerp"),
    "widest": preset("default").replace(normal_frac=28, coef_frac=32, guard=8, out_bits=16),
    "narrowest_t0p5": _cfg(9, 0.5, 6),
}
GRID = [(w, tm, F) for w, tm, F in itertools.product((5, 9, 17), THETAS, WIDTHS)]


def eps_limit_deg(cfg) -> float:
    """Upper limit of epsilon from the formats alone.  The hardware's A.B of two rounded
    unit inputs is within Delta = sqrt(3) u + 3u^2/4 (+ 3e-9 for float inputs) of
    cos(theta), ``u = 2^-F``.  A threshold at most one 2^-C step below cos(theta_max) - Delta,
    and a flag that is sure once A.B + Delta, rounded (h = 1/2 ulp half-up, 0 floor), is below
    it, put the sure flag at most ``d = 2 Delta + (1 + h) 2^-C`` below cos(theta_max).  Mean
    value theorem for acos on [cos(theta_max) - d, cos(theta_max)]: eps <= d / sin(theta_max)
    and eps <= acos(1 - d) (the steepest interval of that length ends at 1)."""
    u = 2.0 ** -cfg.normal_frac
    delta = math.sqrt(3) * u + 0.75 * u * u + 3e-9
    h = 0.5 if cfg.rounding == "half_up" else 0.0
    d = 2 * delta + (1 + h + 1e-5) * 2.0 ** -cfg.coef_frac
    tm = math.radians(cfg.theta_max_deg)
    return math.degrees(min(d / math.sin(tm), math.acos(max(-1.0, 1 - d)))) + 1e-8


def _equilateral(rng, n, side):
    """n spherical equilateral triangles of side ``side`` (radians), randomly oriented."""
    rho = math.asin(math.sqrt((1 - math.cos(side)) / 1.5))      # cos s = 1 - 1.5 sin^2 rho
    az = np.array([0.0, 2 * math.pi / 3, 4 * math.pi / 3])
    base = np.stack([np.sin(rho) * np.cos(az), np.sin(rho) * np.sin(az),
                     np.full(3, np.cos(rho))], axis=-1)
    out = []
    for _ in range(n):
        q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        out.append(base @ q.T)
    return np.array(out)


def in_range_triangles(tm_deg, n, seed):
    """Random triangles within theta_max (uniform and crowding the limit) plus triangles with
    edges exactly theta_max (equilateral; two edges; one edge) and just under."""
    rng = np.random.default_rng(seed)
    tm = math.radians(tm_deg)
    parts = [random_triangles(n, tm_deg, seed=seed),
             random_triangles(n, tm_deg, seed=seed + 1, spread="wide")]
    for side in (tm, tm * (1 - 1e-9), tm * (1 - 1e-6), tm - math.radians(1e-3)):
        if side <= 0:
            continue
        parts.append(_equilateral(rng, 8, side))
        a = random_unit(rng, 8)
        b = rotate_towards(a, random_unit(rng, 8), np.full(8, side))
        parts.append(np.stack([a, b, a], axis=1))                      # one edge, C = A
        # isoceles: AB = AC = side, BC = side / 3 (apex A, B and C close together)
        c = rotate_towards(a, random_unit(rng, 8), np.full(8, side))
        bc = edge_angles(np.stack([a, b, c], axis=1))[:, 2]
        c = np.where((bc <= side)[:, None], c, b)
        parts.append(np.stack([a, b, c], axis=1))
    tri = np.concatenate(parts)
    # axis-aligned: A on an axis, B at theta_max in a coordinate plane (components 0 and +-1)
    e = np.eye(3)
    for i, j in ((0, 1), (2, 0), (1, 2)):
        for s in (1.0, -1.0):
            a = s * e[i]
            b = rotate_towards(a[None], e[j][None], tm)[0]
            tri = np.concatenate([tri, np.stack([a, b, b])[None], np.stack([a, a, b])[None]])
    return tri


def out_of_range_triangles(cfg, n, seed):
    """Triangles with at least one edge >= theta_max + epsilon: exactly at it, and spread
    from it up to 180 deg."""
    rng = np.random.default_rng(seed)
    on = math.radians(cfg.derived.flag_on_deg)
    tm = math.radians(cfg.theta_max_deg)
    a = random_unit(rng, n)
    th = np.concatenate([np.full(n // 2, on), rng.uniform(on, math.pi, n - n // 2)])
    b = rotate_towards(a, random_unit(rng, n), th)
    c = rotate_towards(a, random_unit(rng, n), rng.uniform(0, tm, n))
    tri = np.stack([a, b, c], axis=1)
    # the wide edge in each position: AB, AC (swap B, C) and BC (C -> A's place)
    return np.concatenate([tri, tri[:, [0, 2, 1]], tri[:, [2, 0, 1]]])


def _flags(cfg, tri):
    return run_raw(quantise_inputs(tri, cfg), cfg).flag


def check_config(cfg, n, seed):
    tm = cfg.theta_max_deg
    eps = cfg.derived.flag_eps_deg
    assert 0 < eps <= eps_limit_deg(cfg), (cfg.name, eps, eps_limit_deg(cfg))
    ok = in_range_triangles(tm, n, seed)
    ang = np.degrees(edge_angles(ok)).max(axis=1)
    assert ang.max() <= tm * (1 + 1e-12)                     # the sample is what it claims
    f = _flags(cfg, ok)
    assert not f.any(), (cfg.name, f"{int(f.sum())} false alarms of {len(f)}; edges "
                         f"{ang[f][:5].tolist()} deg <= theta_max {tm}")
    if cfg.derived.flag_on_deg < 180.0:
        bad = out_of_range_triangles(cfg, n, seed + 7)
        ang = np.degrees(edge_angles(bad)).max(axis=1)
        assert ang.min() >= tm + eps - 1e-9
        f = _flags(cfg, bad)
        assert f.all(), (cfg.name, f"missed edges {ang[~f][:5].tolist()} deg >= "
                         f"theta_max + eps = {tm + eps}")


@pytest.mark.parametrize("name", sorted(FAST))
def test_flag_no_false_alarm_and_sure_from_eps(name):
    check_config(FAST[name], 60, seed=3)


@pytest.mark.slow
@pytest.mark.parametrize("w,tm,F", GRID, ids=[f"w{w}_t{tm:g}_F{F}" for w, tm, F in GRID])
def test_flag_grid(w, tm, F):
    check_config(_cfg(w, tm, F), 165, seed=w * 1000 + int(tm) * 10 + F)     # 330 random


def test_issue_reproduction_flags_none_of_330():
    # model.preset("default").replace(w=17, theta_max_deg=5.0, normal_frac=10) flagged 20-85 of
    # 330 in-range triangles while the threshold also compared the inner (non-unit) rows
    cfg = preset("default").replace(w=17, theta_max_deg=5.0, normal_frac=10)
    for seed in (1, 2, 3):
        assert not _flags(cfg, random_triangles(330, 5.0, seed=seed)).any()


def test_eps_is_useful_at_common_widths():
    # the limit of eps_limit_deg, evaluated: sqrt(3) 2^-16 ... / sin(theta_max)
    assert preset("default").derived.flag_eps_deg < 0.005
    assert preset("paper").derived.flag_eps_deg < 0.005
    assert _cfg(9, 5.0, 16).derived.flag_eps_deg < 0.06
    assert _cfg(9, 90.0, 24).derived.flag_eps_deg < 1e-4
    assert preset("default").derived.to_json()["flag_eps_deg"] == preset("default").derived.flag_eps_deg


def test_matrix_block_flags_only_its_input_edges():
    """MB (stand-alone): its four corner pairs are compared; its inner rows (from non-unit
    column outputs) are not, so corners within theta_max never flag at a narrow width."""
    cfg = preset("default").replace(w=17, theta_max_deg=5.0, normal_frac=10)
    rng = np.random.default_rng(5)
    n = 400
    tm = math.radians(5.0)
    tl = random_unit(rng, n)
    # the other three corners within theta_max / 2 of TL: every pair within theta_max
    corners = [tl] + [rotate_towards(tl, random_unit(rng, n), rng.uniform(0, tm / 2, n))
                      for _ in range(3)]
    be = IntBackend(cfg.rounding, cfg.overflow)
    fn = cfg.derived.formats["normal"]
    q = [be.value(quantise_inputs(np.stack([c, c, c], axis=1), cfg)["na"], fn) for c in corners]
    _, flag = matrix_block(be, cfg, *q)
    assert not be.raw_of(flag).any()
    # a corner pair at theta_max + eps (TR <- BR's partner far away) flags every time
    far = rotate_towards(corners[3], random_unit(rng, n), np.full(n, math.radians(cfg.derived.flag_on_deg)))
    q[1] = be.value(quantise_inputs(np.stack([far, far, far], axis=1), cfg)["na"], fn)
    _, flag = matrix_block(be, cfg, *q)
    assert be.raw_of(flag).all()
