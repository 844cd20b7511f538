"""Polynomial approximations of the three scalar functions (the "Chebyshev polynomial units").

Error analysis (what each fit has to deliver, DESIGN §2):

* ``cos_phi`` gives ``c = cos(theta/(w-1))`` from ``x = cos(theta)``.  An error ``dc`` turns
  the row by ``(k-1) dc / sin(phi)`` at point k, so the relative error of ``s = 1 - c`` is what
  counts: in the ``s`` variable we fit ``s(u) = u * q(u)`` with ``u = 1 - x``, so ``s(0) = 0``
  exactly (theta = 0 gives an exact row) and the relative error of ``s`` is that of ``q``.
* ``recip`` gives ``r = 1/U_{w-2}(c)``; its relative error is the relative error of ``D`` and
  turns every interior normal by at most that many radians.
* ``dich`` gives ``g = 1/sqrt(2(1+x))``, the scale of the edge midpoint ``(A+B) g``; its
  relative error is the midpoint's length error.
* ``rsqrt`` (the lerp-and-normalise baseline) gives ``y0 ~ 1/sqrt(q)`` of the squared length
  ``q = 1 - v`` of an interpolated normal, ``v in [0, 2(1 - cos theta_max)/3]`` (the
  centroid of an equilateral triangle is the shortest); a Newton step squares its relative
  error (``e -> 1.5 e^2 + 0.5 e^3``).

Fits minimise the maximum *relative* error on the domain implied by ``theta_max``:
Chebyshev interpolation (``chebyshev``) or a Lawson iteratively-reweighted refinement of it
towards the minimax polynomial (``minimax``).  ``printed`` uses the coefficients printed in the
paper, (11) and (14) (only for w = 9, the ``c`` variable, degree 2).

Coefficients are returned in the power basis of the evaluation variable, lowest degree first.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

__all__ = ["FUNCTIONS", "PRINTED", "Domain", "domain", "target", "fit", "poly_error",
           "cheb_u"]

FUNCTIONS = ("cos_phi", "recip", "dich", "rsqrt")

#: Coefficients printed in the paper (lowest degree first): (14) c(x) and (11) 1/U_7(c).
PRINTED = {
    "cos_phi": (0.981, 0.023, -0.0042),
    "recip": (64.98, -127.27, 62.42),
}
#: Relative errors the paper claims for them.
CLAIMED_REL_ERR = {"cos_phi": 0.005e-2, "recip": 0.17e-2}


def cheb_u(n: int, c):
    """U_n(c) in float64 by the three-term recurrence (stable on [-1, 1])."""
    c = np.asarray(c, dtype=np.float64)
    u_prev, u = np.ones_like(c), 2 * c
    if n == 0:
        return u_prev
    for _ in range(n - 1):
        u_prev, u = u, 2 * c * u - u_prev
    return u


@dataclass(frozen=True)
class Domain:
    func: str
    var: str          # evaluation variable: 'x', 'u' (= 1-x), 'c' or 's' (= 1-c)
    lo: float
    hi: float
    zero_const: bool  # polynomial has no constant term (s = u q(u))


def domain(func: str, w: int, var: str, theta_max_deg: float) -> Domain:
    """The evaluation variable and its interval for ``func`` under ``theta_max``."""
    tm = math.radians(theta_max_deg)
    phi_m = tm / (w - 1)
    if func == "cos_phi":
        return Domain(func, "x", math.cos(tm), 1.0, False) if var == "c" else \
            Domain(func, "u", 0.0, 1.0 - math.cos(tm), True)
    if func == "recip":
        return Domain(func, "c", math.cos(phi_m), 1.0, False) if var == "c" else \
            Domain(func, "s", 0.0, 1.0 - math.cos(phi_m), False)
    if func == "dich":
        return Domain(func, "x", math.cos(tm), 1.0, False) if var == "c" else \
            Domain(func, "u", 0.0, 1.0 - math.cos(tm), False)
    if func == "rsqrt":
        # shortest interpolated normal: the centroid of an equilateral triangle of side
        # theta_max, |(A+B+C)/3|^2 = (1 + 2 cos theta_max)/3
        return Domain(func, "v", 0.0, 2.0 * (1.0 - math.cos(tm)) / 3.0, False)
    raise ValueError(f"unknown function {func!r}; expected one of {FUNCTIONS}")


def target(func: str, w: int, v, var_kind: str):
    """Exact value of ``func`` at evaluation-variable values ``v`` (float64)."""
    v = np.asarray(v, dtype=np.float64)
    if func == "cos_phi":
        x = v if var_kind == "x" else 1.0 - v
        c = np.cos(np.arccos(np.clip(x, -1, 1)) / (w - 1))
        if var_kind == "x":
            return c
        # 1 - cos(a) = 2 sin^2(a/2): no cancellation near 0
        return 2.0 * np.sin(np.arccos(np.clip(x, -1, 1)) / (w - 1) / 2) ** 2
    if func == "recip":
        c = v if var_kind == "c" else 1.0 - v
        return 1.0 / cheb_u(w - 2, c)
    if func == "dich":
        x = v if var_kind == "x" else 1.0 - v
        return 1.0 / np.sqrt(2.0 * (1.0 + x))
    if func == "rsqrt":
        return 1.0 / np.sqrt(1.0 - v)
    raise ValueError(f"unknown function {func!r}")


def _grid(dom: Domain, n: int = 4001) -> np.ndarray:
    k = np.arange(n)
    t = np.cos(np.pi * (k + 0.5) / n)[::-1]           # Chebyshev points, dense at the ends
    g = np.concatenate([[dom.lo], 0.5 * (dom.lo + dom.hi) + 0.5 * (dom.hi - dom.lo) * t, [dom.hi]])
    return g


def poly_error(coeffs, dom: Domain, w: int):
    """(max_abs_err, max_rel_err) of the power-basis polynomial ``coeffs`` on ``dom``."""
    v = _grid(dom)
    f = target(dom.func, w, v, dom.var)
    p = np.polynomial.polynomial.polyval(v, np.asarray(coeffs, dtype=np.float64))
    err = np.abs(p - f)
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = np.where(f != 0, err / np.abs(f), np.where(err == 0, 0.0, np.inf))
    return float(err.max()), float(rel.max())


@lru_cache(maxsize=512)
def fit(func: str, w: int, var: str, theta_max_deg: float, degree: int, method: str):
    """Power-basis coefficients (lowest first, a tuple) of the fitted polynomial."""
    if method == "printed":
        return tuple(PRINTED[func])
    dom = domain(func, w, var, theta_max_deg)
    lo, hi = dom.lo, dom.hi
    mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    ndeg = degree - 1 if dom.zero_const else degree       # degree of q in s = u q(u)
    if ndeg < 0:
        raise ValueError(f"degree {degree} too small for {func}")
    if method == "chebyshev":
        # interpolation at the ndeg + 1 Chebyshev nodes of the domain
        nodes = np.cos(np.pi * (np.arange(ndeg + 1) + 0.5) / (ndeg + 1))
        vv = mid + half * nodes
        gv = target(func, w, vv, dom.var) / (vv if dom.zero_const else 1.0)
        best = np.polynomial.chebyshev.chebfit(nodes, gv, ndeg)
    else:
        # minimax in relative error: weighted least squares, reweighted by Lawson's rule
        v = _grid(dom)
        if dom.zero_const:
            v = v[v > 0]
        g = target(func, w, v, dom.var)
        if dom.zero_const:
            g = g / v                                      # q(u) = s(u)/u, smooth
        t = (v - mid) / half if half > 0 else np.zeros_like(v)
        scale = 1.0 / np.abs(g)
        vand = np.polynomial.chebyshev.chebvander(t, ndeg)
        wts = np.ones_like(g) / len(g)
        best, best_err = None, np.inf
        for _ in range(200):
            sw = np.sqrt(wts) * scale
            ch, *_ = np.linalg.lstsq(vand * sw[:, None], g * sw, rcond=None)
            err = np.abs(vand @ ch - g) * scale
            if err.max() < best_err:
                best, best_err = ch, err.max()
            wts = wts * err
            if wts.sum() == 0:
                break
            wts /= wts.sum()
    # Chebyshev series in t -> power series in v
    pt = np.polynomial.chebyshev.cheb2poly(best)            # in t
    # t = (v - mid)/half : substitute
    pv = np.zeros(ndeg + 1)
    lin = np.array([-mid / half, 1.0 / half]) if half > 0 else np.array([0.0, 0.0])
    term = np.array([1.0])
    for k, a in enumerate(pt):
        pv[: len(term)] += a * term
        term = np.polynomial.polynomial.polymul(term, lin)
    if dom.zero_const:
        pv = np.concatenate([[0.0], pv])
    return tuple(float(a) for a in pv)
