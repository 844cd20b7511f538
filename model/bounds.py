"""Error bound of the bit-true model, derived from the formats and the fit errors.

Method (first-order error propagation, as FloPoCo plans its operators):

1. Every ``be.quant`` site ``q`` of a block adds a rounding error ``|e_q| <= rho_q`` with
   ``rho_q = ulp_q`` (``floor``) or ``ulp_q / 2`` (``half_up``), and 0 where the
   quantisation is exact (no fraction bits dropped).  The polynomial outputs (``c``/``s``,
   ``r``, ``g``) also carry their fit error (``Poly.max_abs_err``, quantised coefficients).
2. The sensitivity ``S_q = max |d N_k / d e_q|`` of every output component to every site is
   computed per sample by finite differences of the *same block functions* run in exact
   (float) arithmetic (:class:`FloatBackend`, no rounding) over a grid of end-normal pairs
   spanning theta in [0, theta_max] in 8 orientations; the fit error is taken per sample at
   the sample's own polynomial input.  Sites are scalars or component-separable vectors, so
   a site-wide perturbation gives the per-element sensitivity.
3. Endpoint errors propagate through the block's Jacobian: ``P = max_k sum_i |dN_k/dA_i| +
   |dN_k/dB_i|`` (6 finite differences).  Local error of a block:
   ``L = max_samples sum_q S_q (rho_q + fit_q)``.
4. Levels of the 17x17 block: inputs rounded half-up (``E0 = ulp/2``), dichotomy
   ``E1 = P_m E0 + L_m``, columns ``E2 = P max(E0, E1) + L``, rows ``E3 = P E2 + L``;
   ``E = max(E1, E2, E3)`` bounds every component of every lattice normal.
5. Vector error ``<= sqrt(3) E``, so angle ``<= asin(sqrt(3) E)`` and length error
   ``<= sqrt(3) E``; shading adds the rounding of N.L, N.H, the powers and the output, the
   quantisation of L, H and the light parameters, and ``n h^(n-1)`` amplification.
6. A factor ``SAFETY = 1.25`` covers second-order terms and the sampled maxima of step 2.
"""
from __future__ import annotations

import math
import warnings
from functools import lru_cache

import numpy as np

from .blocks import basic_block, dichotomy, lerp_row
from .config import Config
from .fixed import Backend, Fmt
from .triangles import random_unit, rotate_towards

__all__ = ["FloatBackend", "error_bound", "site_terms", "SAFETY", "VACUOUS_DEG",
           "VacuousBoundWarning", "is_bounded", "check_bound", "vacuous_message", "shade_bound"]

SAFETY = 1.25
_EPS = 1e-7


class _F:
    __slots__ = ("raw", "fmt")

    def __init__(self, raw, fmt):
        self.raw = raw
        self.fmt = fmt


class FloatBackend(Backend):
    """The block functions in exact (float64) arithmetic: ``quant`` does not round; it
    adds ``perturb[site]`` instead and records each site's rounding bound in ``rho``."""

    def __init__(self, rounding, overflow, perturb=None):
        super().__init__(rounding, overflow, trace=True)
        self.perturb = perturb or {}
        self.rho = {}

    def value(self, raw, fmt):
        return _F(np.asarray(raw, dtype=np.float64), fmt)

    def real(self, v, fmt):
        return _F(np.asarray(v, dtype=np.float64), fmt)

    def const(self, raw, fmt):
        return _F(np.float64(raw * fmt.ulp), fmt)

    def raw_of(self, v):
        return np.asarray(v.raw, dtype=np.float64)

    def mul(self, a, b):
        return _F(a.raw * b.raw, a.fmt.mul(b.fmt))

    def scale(self, vec, s):
        return _F(vec.raw * np.asarray(s.raw)[..., None], vec.fmt.mul(s.fmt))

    def add(self, a, b):
        return _F(a.raw + b.raw, a.fmt.add(b.fmt))

    def sub(self, a, b):
        return _F(a.raw - b.raw, a.fmt.sub(b.fmt))

    def shl(self, a, k):
        return _F(a.raw * (1 << k), a.fmt.shl(k))

    def dot(self, a, b):
        p = self.mul(a, b)
        return _F(p.raw.sum(axis=-1), p.fmt.sum_of(3))

    def value_as(self, v, fmt):
        # values are real here: reinterpreting the raw bits rescales the real value
        return _F(v.raw * (fmt.ulp / v.fmt.ulp), fmt)

    def const_array(self, raws, fmt):
        return _F(np.asarray(raws, dtype=np.float64) * fmt.ulp, fmt)

    def less(self, a, raw_threshold):
        return _F((a.raw < raw_threshold * a.fmt.ulp).astype(np.float64), Fmt(False, 1, 0))

    def quant(self, a, fmt: Fmt, name, level=3):
        key = "/".join(self._scope + [name])
        exact = a.fmt.frac_bits <= fmt.frac_bits
        self.rho[key] = 0.0 if exact else (fmt.ulp if self.rounding == "floor" else fmt.ulp / 2)
        v = _F(a.raw + self.perturb.get(key, 0.0), fmt)
        self._record(name, v)
        return v

    def lookup(self, idx, table, name):
        """Table read in exact arithmetic: the function the table stands for
        (``table.fn`` of the index's real value), plus ``perturb[site]``; the site's error
        bound ``rho`` is the table's own ``max_err`` (bin width and entry rounding; the
        index's rounding is also recorded at its quantisation site, so it is counted twice,
        conservatively)."""
        key = "/".join(self._scope + [name])
        self.rho[key] = float(table.max_err)
        v = _F(table.fn(idx.raw) + self.perturb.get(key, 0.0), table.fmt)
        self._record(name, v)
        return v


def _pairs(theta_max_deg: float, n_theta: int = 41, n_orient: int = 8):
    rng = np.random.default_rng(12345)
    th = np.linspace(0.0, math.radians(theta_max_deg), n_theta)
    a = random_unit(rng, n_orient)
    a = np.repeat(a, n_theta, axis=0)
    d = np.repeat(random_unit(rng, n_orient), n_theta, axis=0)
    b = rotate_towards(a, d, np.tile(th, n_orient))
    return a, b


def _run(cfg, fn, a, b, perturb=None):
    be = FloatBackend(cfg.rounding, cfg.overflow, perturb)
    fmt = cfg.derived.formats["normal"]
    out, _ = fn(be, cfg, be.real(a, fmt), be.real(b, fmt))
    return be, be.raw_of(out)


#: polynomial output site -> (function, its input site)
_FIT_SITE = {"c": ("cos_phi", "x"), "s": ("cos_phi", "u"), "r": ("recip", None),
             "g": ("dich", None), "y0": ("rsqrt", None)}


def _fit_err(cfg, be0, key):
    """Per-sample |poly(v) - f(v)| of the polynomial output site ``key`` (0 if none)."""
    if key not in _FIT_SITE:
        return 0.0
    from .fit import target
    func, _ = _FIT_SITE[key]
    p = cfg.derived.polys[func]
    v = be0.trace[p.var]
    exact = target(func, cfg.w, v, p.var)
    err = np.abs(be0.trace[key] - exact)
    return err.reshape(len(err), -1).max(axis=1)          # per sample (row points separable)


def site_terms(cfg: Config, fn, a, b) -> dict:
    """Per-sample first-order error terms ``S_q (rho_q + fit_q)`` of every quantisation site
    of block ``fn`` for end-normal pairs ``(a, b)``: ``{site: (term array, detail)}``."""
    be0, out0 = _run(cfg, fn, a, b)
    red = tuple(range(1, out0.ndim))
    terms = {}
    for key, rho in be0.rho.items():
        fit_err = _fit_err(cfg, be0, key)
        if key == "y0" and cfg.newton > 0:
            fit_err = 0.0          # Newton: no first-order effect; added after the steps
        if rho == 0.0 and np.max(fit_err) == 0.0:
            continue
        _, out = _run(cfg, fn, a, b, {key: _EPS})
        s = np.max(np.abs(out - out0), axis=red) / _EPS          # per sample
        terms[key] = (s * (rho + fit_err), {"sensitivity": float(s.max()), "rounding": rho,
                                             "fit_err": float(np.max(fit_err))})
    return terms


def _block_terms(cfg: Config, fn):
    """(P, L, detail) of one block: endpoint amplification, local error bound, per-site.

    ``L = max over samples of sum_q S_q(sample) (rho_q + fit_q(sample))``."""
    a, b = _pairs(cfg.theta_max_deg)
    _, out0 = _run(cfg, fn, a, b)
    detail = {}
    local = np.zeros(len(a))
    for key, (term, d) in site_terms(cfg, fn, a, b).items():
        detail[key] = dict(d, term=float(term.max()))
        local += term
    jac = np.zeros(out0.shape)
    for which in (0, 1):
        for i in range(3):
            aa, bb = a.copy(), b.copy()
            (aa if which == 0 else bb)[:, i] += _EPS
            _, out = _run(cfg, fn, aa, bb)
            jac += np.abs(out - out0) / _EPS
    P = float(jac.max())
    return P, float(local.max()), detail


@lru_cache(maxsize=256)
def error_bound(cfg: Config) -> dict:
    """Derived worst-case bounds of the metrics reported by :func:`model.errors.measure`
    (angle in degrees, length error, component ulp, diffuse/specular in output LSB)."""
    fm = cfg.derived.formats
    un = fm["normal"].ulp
    E0 = un / 2
    if cfg.arch == "lerp":
        # one level: every lattice point is a convex combination of the vertices, then the
        # normalisation; the row unit has the same normalise stage and convex weights.
        # Against the architecture's own exact maths (lerp-and-normalise in float).
        P_bb, L_bb, d_bb = _block_terms(cfg, lerp_row)
        e = cfg.derived.polys["rsqrt"].max_rel_err
        for _ in range(cfg.newton):
            e = 1.5 * e * e + 0.5 * e ** 3                # y(1+e) -> y(1 - 1.5e^2 - 0.5e^3)
        if cfg.newton:
            L_bb += e * fm["p"].max_value * 1.0           # |p| <= 1 (+ rounding) times |e|
            d_bb["rsqrt_after_newton"] = {"rel_err": e}
        P_m, L_m, d_m = 0.0, 0.0, {}
        E1 = E3 = 0.0
        E2 = P_bb * E0 + L_bb
    else:
        P_bb, L_bb, d_bb = _block_terms(cfg, basic_block)
        P_m, L_m, d_m = _block_terms(cfg, dichotomy)
        E1 = P_m * E0 + L_m
        E2 = P_bb * max(E0, E1) + L_bb
        E3 = P_bb * E2 + L_bb
    E = SAFETY * max(E1, E2, E3)
    vec = math.sqrt(3) * E
    ang = math.degrees(math.asin(min(1.0, vec)))
    rho = (lambda f: f.ulp if cfg.rounding == "floor" else f.ulp / 2)
    uo = fm["out"].ulp
    ul = fm["light"].ulp / 2                                     # light params rounded half-up
    q_lh = math.sqrt(3) * un / 2                                 # |L - L_q|, |H - H_q|
    dd = vec * (1 + q_lh) + q_lh + rho(fm["dot"])               # |N.L - N_ref.L_ref|
    diffuse = 2 * ul + ul + ul + dd + rho(fm["out"])           # dI (k_a+k_d d), I dk_a, I dk_d d, k_d dd
    n = cfg.spec_exp
    steps = 2 * (n.bit_length() - 1)
    h_top = 1 + vec + q_lh
    amp = n * h_top ** (n - 1)
    dp = amp * (vec + q_lh + rho(fm["dot"])) + steps * amp * rho(fm["dot"])
    specular = 2 * ul + dp + rho(fm["out"])
    if (cfg.shade_frac, cfg.shade_products, cfg.spec_table) != (0, "point", 0):
        sb = shade_bound(cfg, vec)            # the shading options (same terms otherwise)
        diffuse, specular = sb["diffuse_lsb"] * uo, sb["specular_lsb"] * uo
    return {
        "method": "first-order propagation, sensitivities by exact-arithmetic finite differences"
                  f" (model.bounds), safety x{SAFETY}",
        "vacuous": not vec < 1.0,
        "component_err": E, "levels": {"inputs": E0, "dichotomy": E1, "columns": E2, "rows": E3},
        "basic_block": {"P": P_bb, "local": L_bb, "sites": d_bb},
        "dichotomy": {"P": P_m, "local": L_m, "sites": d_m},
        "normals": {"max_angle_deg": ang, "max_len_err": vec, "max_ulp": E / un},
        "diffuse": {"max_lsb": diffuse / uo},
        "specular": {"max_lsb": specular / uo},
    }


# --- configurations whose bound says nothing -------------------------------------------------
#: a normal-angle bound at or above this is vacuous: it allows orthogonal normals, and
#: configurations with such a bound do produce reversed ones (175-178 deg off measured at
#: w = 17, F = 6); vector error ``sqrt(3) E >= 1`` is the same condition.
VACUOUS_DEG = 90.0


class VacuousBoundWarning(UserWarning):
    """A configuration whose derived error bound is vacuous (normal angle >= 90 deg): its
    outputs carry no accuracy guarantee at all."""


def is_bounded(cfg: Config) -> bool:
    """True if the derived bound of ``cfg`` is not vacuous (vector error < 1, i.e. normal
    angle bound < :data:`VACUOUS_DEG`); sweeps and scene searches accept only such
    configurations as meeting a target."""
    return not error_bound(cfg)["vacuous"]


def _dominant(b: dict) -> str:
    sites = dict(b["basic_block"]["sites"])
    sites.update({f"dich/{k}": v for k, v in b["dichotomy"]["sites"].items()})
    sites = {k: v for k, v in sites.items() if "term" in v}
    return max(sites, key=lambda k: sites[k]["term"]) if sites else "?"


def vacuous_message(cfg: Config) -> str | None:
    """One line for the CLI (and the warning) if ``cfg``'s derived bound is vacuous, else
    ``None``: the bound, the largest error site and what to raise."""
    b = error_bound(cfg)
    if not b["vacuous"]:
        return None
    return (f"configuration {cfg.name!r}: the derived error bound is vacuous (normal angle "
            f"bound {b['normals']['max_angle_deg']:.1f} deg >= {VACUOUS_DEG:g} deg, length "
            f"error bound {b['normals']['max_len_err']:.3g}; largest site "
            f"{_dominant(b)!r}): normals may be off by anything, reversed ones included; "
            f"raise normal_frac (F={cfg.normal_frac}), coef_frac (C={cfg.coef_frac}) or guard "
            f"(G={cfg.guard}), or lower w (={cfg.w})")


def check_bound(cfg: Config, warn: bool = True) -> dict:
    """The API check of a configuration's bound: ``{"bounded", "max_angle_deg",
    "max_len_err", "message"}``; with ``warn`` a vacuous bound issues
    :class:`VacuousBoundWarning` (``warnings.warn``, so the usual filters apply)."""
    b = error_bound(cfg)
    msg = vacuous_message(cfg)
    if msg is not None and warn:
        warnings.warn(msg, VacuousBoundWarning, stacklevel=2)
    return {"bounded": msg is None, "max_angle_deg": b["normals"]["max_angle_deg"],
            "max_len_err": b["normals"]["max_len_err"], "message": msg}


def shade_bound(cfg: Config, vec: float) -> dict:
    """Worst-case diffuse and specular error (in output LSB) of the shading datapath
    (:func:`model.blocks.shade_unit` with its options) for lattice normals within ``vec`` of
    the exact unit normal (vector norm), against the exact float terms.

    With ``rho(f)`` the rounding bound of format ``f`` (ulp or ulp/2), ``ul = light.ulp/2``
    (the light parameters are rounded half-up), ``q = sqrt(3) normal.ulp / 2`` (L, H rounded)
    and, when ``shade_frac`` narrows the datapath, ``e_s = sqrt(3) rho(shade)`` (N, L, H
    rounded again):

    - dot error ``dd = (vec + e_s)(1 + q + e_s) + q + e_s + rho(dot)``;
    - diffuse ``<= 2 ul + ul + ul + dd + 2 rho(lightk) + rho(out)`` (``I_l``, ``k_a``,
      ``k_d``, the dot, the per-triangle products when ``shade_products = triangle``, the
      output rounding; saturation is 1-Lipschitz);
    - power, square-and-multiply: ``amp = n h_top^(n-1)``, ``h_top = 1 + vec + q + e_s``,
      ``dp = amp dd + 2 floor(log2 n) amp rho(dot)``; table: ``dp = max_err + n dd`` (the
      entry is within ``max_err`` of ``min(h, 1)^n`` for every h in its bin, and ``h^n`` is
      n-Lipschitz on [0, 1]);
    - specular ``<= 2 ul + dp + rho(lightk) + rho(out)``.
    """
    fm = cfg.derived.formats
    rho = (lambda f: f.ulp if cfg.rounding == "floor" else f.ulp / 2)
    un, uo = fm["normal"].ulp, fm["out"].ulp
    ul = fm["light"].ulp / 2
    q = math.sqrt(3) * un / 2
    e_s = math.sqrt(3) * rho(fm["shade"]) if cfg.shade_frac != 0 else 0.0
    fdot = fm["shade"] if cfg.shade_frac != 0 else fm["dot"]
    dd = (vec + e_s) * (1 + q + e_s) + q + e_s + rho(fdot)
    rk = rho(fm["lightk"]) if cfg.shade_products == "triangle" else 0.0
    diffuse = 2 * ul + ul + ul + dd + 2 * rk + rho(fm["out"])
    n = cfg.spec_exp
    tab = cfg.derived.spec_table
    if tab is None:
        h_top = 1 + vec + q + e_s
        amp = n * h_top ** (n - 1)
        dp = amp * dd + 2 * (n.bit_length() - 1) * amp * rho(fdot)
    else:
        dp = tab.max_err + n * dd
    specular = 2 * ul + dp + rk + rho(fm["out"])
    return {"diffuse_lsb": diffuse / uo, "specular_lsb": specular / uo, "dot_err": dd,
            "power_err": dp}
