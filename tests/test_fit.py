"""Polynomial fits, and the paper's claims for (11) and (14) reproduced side by side."""
import numpy as np
import pytest

from chebyshade.model import preset
from chebyshade.model.fit import CLAIMED_REL_ERR, PRINTED, domain, fit, poly_error, target


def test_printed_coefficients_real_error_vs_claim():
    # (14) on A.B in [0, 1]: measured 0.0219 %, the paper claims 0.005 %
    a, r = poly_error(PRINTED["cos_phi"], domain("cos_phi", 9, "c", 90.0), 9)
    assert 2.1e-4 < r < 2.3e-4 and r > CLAIMED_REL_ERR["cos_phi"]
    # (11) on c in [cos(11.25 deg), 1]: measured 4.0 % (at c = 1: 0.13 vs 1/8), claim 0.17 %
    a, r = poly_error(PRINTED["recip"], domain("recip", 9, "c", 90.0), 9)
    assert abs(r - 0.04) < 1e-4 and r > CLAIMED_REL_ERR["recip"]
    # exactly: p(1) = 62.42 - 127.27 + 64.98 = 0.13 against U_7(1) = 8
    assert np.polynomial.polynomial.polyval(1.0, PRINTED["recip"]) == pytest.approx(0.13)


def test_degree2_refit_meets_the_claims_the_printed_ones_miss():
    for func in ("cos_phi", "recip"):
        dom = domain(func, 9, "c", 90.0)
        _, r_ref = poly_error(fit(func, 9, "c", 90.0, 2, "minimax"), dom, 9)
        _, r_pr = poly_error(PRINTED[func], dom, 9)
        assert r_ref < r_pr
    _, r = poly_error(fit("recip", 9, "c", 90.0, 2, "minimax"), domain("recip", 9, "c", 90.0), 9)
    assert r < CLAIMED_REL_ERR["recip"]            # 0.134 % < 0.17 %


@pytest.mark.parametrize("func", ["cos_phi", "recip", "dich"])
@pytest.mark.parametrize("var", ["c", "s"])
@pytest.mark.parametrize("w", [3, 5, 9, 17])
def test_error_falls_with_degree_and_minimax_beats_interpolation(func, var, w):
    dom = domain(func, w, var, 90.0)
    errs = []
    for deg in (1, 2, 3, 4):
        cheb = poly_error(fit(func, w, var, 90.0, deg, "chebyshev"), dom, w)[1]
        mm = poly_error(fit(func, w, var, 90.0, deg, "minimax"), dom, w)[1]
        assert mm <= cheb * 1.001
        errs.append(mm)
    assert all(e2 < e1 for e1, e2 in zip(errs, errs[1:]))


def test_s_variable_fit_is_exact_at_theta_zero():
    co = fit("cos_phi", 9, "s", 90.0, 3, "minimax")
    assert co[0] == 0.0
    # relative error of s stays bounded as u -> 0 (the c variable's does not)
    u = np.array([1e-9, 1e-6, 1e-3])
    s = np.polynomial.polynomial.polyval(u, co)
    assert np.max(np.abs(s / target("cos_phi", 9, u, "u") - 1)) < 1e-3


def test_narrow_theta_max_needs_fewer_terms():
    wide = poly_error(fit("recip", 9, "s", 90.0, 2, "minimax"), domain("recip", 9, "s", 90.0), 9)[1]
    narrow = poly_error(fit("recip", 9, "s", 20.0, 2, "minimax"), domain("recip", 9, "s", 20.0), 9)[1]
    assert narrow < wide / 10


def test_preset_reports_printed_and_refit():
    p = preset("paper").derived.printed
    assert set(p) == {"cos_phi", "recip"}
    assert p["recip"]["printed_max_rel_err"] > p["recip"]["refit_deg2_max_rel_err"]
    assert preset("default").derived.printed == {}
