"""Error vs theta of a row unit: exact at theta = 0 in the s variable, the flag just over
theta_max, and the losing signal named (checked against the closed form of the row)."""
import math

import numpy as np
import pytest
from numpy.polynomial import Polynomial

from chebyshade.model import preset
from chebyshade.model.stability import _pairs_at, theta_scan


def test_theta_scan_extremes():
    cfg = preset("default")
    tm = cfg.theta_max_deg
    rows = theta_scan(cfg, [0.0, tm / 2, tm, tm + 0.5, tm + 5])
    assert [r["flag_rate"] for r in rows] == [0.0, 0.0, 0.0, 1.0, 1.0]
    # s variable: s(0) = 0 exactly, the row collapses to its ends up to one rounding
    assert rows[0]["max_angle_deg"] < 1e-3
    # at 0 only roundings are left (n2 the most amplified); from tm/2 on the fit error of s
    assert [r["dominant_site"] for r in rows] == ["n2", "s", "s", "s", "s"]


def _cheb(n):
    """T_0..T_n and U_0..U_n as polynomials in c (DESIGN §2's three-term recurrence)."""
    c = Polynomial([0, 1])
    t, u = [Polynomial([1]), c], [Polynomial([1]), 2 * c]
    for _ in range(n - 1):
        t.append(2 * c * t[-1] - t[-2])
        u.append(2 * c * u[-1] - u[-2])
    return t, u


def _closed_form_terms(cfg, theta_deg):
    """First-order terms ``S_q (rho_q + fit_q)`` of the sites ``c``/``s``, ``r`` and ``n2``
    from the closed form of the row, not from the block functions: in exact arithmetic the
    recurrence (and the paper form) gives ``N_k = U_{k-2}(c) N_2 - U_{k-3}(c) A`` with
    ``N_2 = c A + r K``, ``K = B - A x``, i.e. ``N_k = T_{k-1}(c) A + U_{k-2}(c) r K``,
    ``2 <= k <= w-1``, where ``c`` (or ``s = 1 - c``) and ``r`` are the fitted polynomials
    (quantised coefficients, evaluated exactly) and ``r`` is evaluated at the perturbed
    ``c``/``s``.  So an error in ``c``/``s`` moves ``N_k`` by ``d/dc`` of that, one in ``r``
    by ``U_{k-2}(c) K``, one in ``n2`` by ``U_{k-2}(c)`` (largest at ``k = w-1``); each
    site's ``rho`` is half its ulp (``half_up``), and ``c``/``s`` and ``r`` add their fit
    error against ``cos(theta/(w-1))`` / ``1/U_{w-2}(c)``.  The other sites lose less:
    ``nr_k`` has ``n2``'s format and the smaller ``U_{w-1-k}``, the outputs' roundings an
    amplification of 1; were one larger, the scan would name it and the test fail."""
    w, fm = cfg.w, cfg.derived.formats
    a, b = _pairs_at(math.radians(theta_deg))             # the scan's own pairs
    x = np.sum(a * b, axis=-1)
    kv = b - a * x[:, None]
    rho = {"half_up": lambda f: f.ulp / 2, "floor": lambda f: f.ulp}[cfg.rounding]
    T, U = _cheb(w)
    poly = {f: Polynomial([r * q.ulp for r, q in zip(p.coef_raw, p.coef_fmt)])
            for f, p in cfg.derived.polys.items()}
    phi = np.arccos(np.clip(x, -1, 1)) / (w - 1)
    if cfg.var == "s":
        v = poly["cos_phi"](1 - x)
        fit_v = np.abs(v - 2 * np.sin(phi / 2) ** 2)
        c, dc = 1 - v, -1.0
    else:
        v = poly["cos_phi"](x)
        fit_v = np.abs(v - np.cos(phi))
        c, dc = v, 1.0
    r, dr = poly["recip"](v), poly["recip"].deriv()(v)
    fit_r = np.abs(r - 1 / U[w - 2](c))
    ks = range(2, w)
    s_v = np.max([np.abs(dc * T[k - 1].deriv()(c)[:, None] * a +
                         (dc * U[k - 2].deriv()(c) * r + U[k - 2](c) * dr)[:, None] * kv)
                  for k in ks], axis=(0, 2))
    s_r = np.max([np.abs(U[k - 2](c)[:, None] * kv) for k in ks], axis=(0, 2))
    s_n2 = np.max([U[k - 2](c) for k in ks], axis=0)
    return {cfg.var: float(np.max(s_v * (rho(fm[cfg.var]) + fit_v))),
            "r": float(np.max(s_r * (rho(fm["r"]) + fit_r))),
            "n2": float(np.max(s_n2 * rho(fm["n2"])))}


@pytest.mark.parametrize("change", [{}, {"form": "paper"}, {"var": "c"}],
                         ids=["default", "paper", "var_c"])
def test_dominant_site_from_the_closed_form(change):
    """The site the scan names, and its term, are those the closed form of the row gives:
    in the s variable ``n2`` (rounding only: s(0) = 0 and K = 0) up to about 10 deg, then
    the fit error of ``s`` amplified about (w-2)^2 times, except near 60 deg where it is
    close to a zero of its error curve and ``r``'s fit error wins; in the c variable its
    fit error at every angle."""
    cfg = preset("default").replace(**change)
    tm = cfg.theta_max_deg
    thetas = [0.0, 0.05, 10.0, 30.0, tm / 2, 60.0, 75.0, tm, tm + 0.5, tm + 5]
    got = theta_scan(cfg, thetas)
    want = []
    for th, row in zip(thetas, got):
        e = _closed_form_terms(cfg, th)
        site = max(e, key=e.get)
        assert row["dominant_site"] == site, (th, row, e)
        assert row["dominant_term"] == pytest.approx(e[site], rel=1e-4), (th, row, e)
        want.append(site)
    if cfg.var == "s":
        assert want == ["n2"] * 3 + ["s"] * 2 + ["r"] + ["s"] * 4
        # at theta = 0: n2's rounding amplified w - 2 times (U_{w-3}(1))
        assert got[0]["dominant_term"] == pytest.approx((cfg.w - 2) * cfg.derived.formats["n2"].ulp / 2,
                                                        rel=1e-6)
    else:
        assert want == ["c"] * len(thetas)


def test_c_variable_loses_bits_near_zero():
    # near theta = 0 the c variable's fit/rounding error (site c) dominates the error budget;
    # in the s variable only roundings are left, the guarded ``n2`` that the recurrence form
    # (the default) carries on the most amplified
    c = theta_scan(preset("default").replace(var="c"), [0.05])[0]
    s = theta_scan(preset("default"), [0.05])[0]
    assert c["dominant_site"] == "c" and s["dominant_site"] == "n2"
    assert c["dominant_term"] > 10 * s["dominant_term"]


def test_baseline_scan_against_its_own_maths():
    r = theta_scan(preset("default").replace(arch="lerp"), [60.0])[0]
    assert r["own_max_angle_deg"] < 0.01 < 1.0 < r["max_angle_deg"]
