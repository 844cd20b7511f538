"""The one configuration object: master knobs, validation, JSON, presets, derived formats.

Every width in the model, the RTL and the generated Verilog comes from :meth:`Config.derived`
(a :class:`Derived`), computed once by the rules below and never re-derived elsewhere.

Width rules (F = ``normal_frac``, C = ``coef_frac``, G = ``guard``, O = ``out_bits``;
``fmt_for(bound, P)`` = smallest signed format holding the bound with P fraction bits, plus
one more fraction bit per leading zero for bounds below 1, see :func:`model.fixed.fmt_for`):

=========  ===========================================  ======================================
signal     format                                       why
=========  ===========================================  ======================================
normal     s(2, F)                                      components in [-1, 1]; +1.0 exact
x          s(2, C)                                      cos(theta) = A.B
u          fmt_for(1 - cos(theta_max), C)  (var ``s``)  1 - x, exact
c          s(2, C)                          (var ``c``) cos(phi)
s          fmt_for(1 - cos(phi_max), C)     (var ``s``) 1 - cos(phi), ~5 extra bits at w = 9
r          fmt_for(1/U_{w-2}(cos phi_max), C)           reciprocal of (10)/(11)
g          fmt_for(1/sqrt(2(1 + cos theta_max)), C)     dichotomy scale
U_j        fmt_for(j + 1, C)                            U_j(c) <= j + 1 on the domain
T_j        s(2, C)                                      |T_j(c)| <= 1
K          fmt_for(sin(min(theta_max, 90deg)), F + G)   B - A cos(theta), per component
D          fmt_for(sin(phi_max), F + G)                 K r, |D| = sin(phi)
n2, nr     s(2, F + G)                                  N_2 and recurrence state
dot        s(2, F)                                      N.L, N.H before max(0, .)
light      u(1, O + 4)                                  I_l, k_a, k_d, k_s in [0, 1]; 4 guard
                                                        bits so that they cost < 1/8 LSB
out        u(0, O)                                      diffuse, specular (saturate at 1-ulp)
=========  ===========================================  ======================================

Polynomial (Horner) formats: coefficient ``a_k`` and accumulator ``acc_k`` (the partial sum
multiplied by ``v^k`` on its way to the output) get ``frac = out.frac + 2 - k * lz(v)`` where
``lz(v)`` is the number of leading zeros of the variable's bound: quantising them costs at most
a quarter ulp of the output each.  Their int bits come from the bound of the partial Horner
sum over the domain.
"""
from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from .fit import CLAIMED_REL_ERR, domain, fit, poly_error, cheb_u
from .fixed import Fmt, FormatError, HARD_MAX_WORD, fmt_for

__all__ = ["Config", "ConfigError", "Derived", "Poly", "preset", "PRESETS", "FORMS",
           "VARS", "FITS", "ARCHS", "ROUNDINGS", "OVERFLOWS", "W_CHOICES", "MAX_PIPELINE"]

FORMS = ("paper", "orthogonal", "recurrence")
ARCHS = ("cheb", "lerp")
VARS = ("c", "s")
FITS = ("printed", "chebyshev", "minimax")
ROUNDINGS = ("floor", "half_up")
OVERFLOWS = ("saturate", "wrap")
W_CHOICES = (3, 5, 9, 17)
#: pipeline = 0: combinational; 1: registers at block outputs; 2: also between the two
#: basic-block stages (cos/c/N_2 | N_3..N_{w-1}); 3: after every multiply-and-quantise;
#: 4: DSP speed (every multiplier a DSP with input, pipeline and output registers, every add
#: and every saturation a stage of its own; rtl.fixed).  No level changes the arithmetic.
MAX_PIPELINE = 4


class ConfigError(ValueError):
    """Invalid configuration; the message names the field and the allowed range."""


@dataclass(frozen=True)
class Poly:
    """A fixed-point polynomial: ``coef[k]`` raw in ``coef_fmt[k]``, Horner accumulators."""

    func: str
    var: str                      # evaluation variable name: x, u, c or s
    coeffs: tuple                 # real coefficients (lowest degree first)
    coef_raw: tuple
    coef_fmt: tuple
    acc_fmt: tuple                # acc_fmt[k] for k = 0..degree-1; acc_fmt[0] = output
    max_abs_err: float            # of the quantised coefficients, float evaluation
    max_rel_err: float
    fit_max_abs_err: float        # of the real coefficients
    fit_max_rel_err: float

    @property
    def degree(self) -> int:
        return len(self.coeffs) - 1

    def to_json(self) -> dict:
        return {"func": self.func, "var": self.var, "degree": self.degree,
                "coeffs": list(self.coeffs), "coef_raw": list(self.coef_raw),
                "coef_fmt": [f.to_json() for f in self.coef_fmt],
                "acc_fmt": [f.to_json() for f in self.acc_fmt],
                "max_abs_err": self.max_abs_err, "max_rel_err": self.max_rel_err,
                "fit_max_abs_err": self.fit_max_abs_err, "fit_max_rel_err": self.fit_max_rel_err}


def _int_bits(bound: float) -> int:
    return fmt_for(bound, 0).int_bits


def _lz(bound: float) -> int:
    return max(0, math.floor(-math.log2(bound))) if bound > 0 else 0


@dataclass(frozen=True)
class Config:
    """Complete description of one processor build (DESIGN §5).

    Fields (all validated on construction; see ``FIELDS`` for ranges):

    - ``w``: row length, 3/5/9/17; block size ``S = 2w - 1``.
    - ``theta_max_deg``: largest angle between two normals of a row (degrees, (0, 90]).
    - ``form``: ``paper`` (4)-(9), ``orthogonal`` (T A + U D) or ``recurrence`` (3).
    - ``var``: evaluate in ``c`` (paper) or in ``s = 1 - c`` (well conditioned).
    - ``fit``: ``printed`` (paper's coefficients), ``chebyshev`` or ``minimax``.
    - ``deg_cos``, ``deg_recip``, ``deg_dich``: polynomial degrees (1..6).
    - ``normal_frac`` (F), ``coef_frac`` (C), ``guard`` (G), ``out_bits`` (O): master widths.
    - ``rounding``: ``floor`` or ``half_up``; ``overflow``: ``saturate`` or ``wrap``.
    - ``spec_exp``: specular exponent n (1..256), evaluated by square-and-multiply.
    - ``pipeline``: 0..4, see ``MAX_PIPELINE``.
    - ``arch``: ``cheb`` (the paper's processor) or ``lerp``, the baseline a user would
      otherwise build: barycentric linear interpolation of the vertex normals at every
      lattice point, then normalisation by ``y0 = rsqrt`` polynomial (degree ``deg_rsqrt``)
      and ``newton`` Newton steps ``y <- y (3 - q y^2) / 2``; ``form``/``var`` do not apply.
    """

    name: str = "custom"
    w: int = 9
    theta_max_deg: float = 90.0
    form: str = "orthogonal"
    var: str = "s"
    fit: str = "minimax"
    deg_cos: int = 3
    deg_recip: int = 3
    deg_dich: int = 4
    normal_frac: int = 16
    coef_frac: int = 20
    guard: int = 3
    out_bits: int = 8
    rounding: str = "half_up"
    overflow: str = "saturate"
    spec_exp: int = 16
    pipeline: int = 0
    arch: str = "cheb"
    deg_rsqrt: int = 2
    newton: int = 1

    FIELDS = {
        "w": W_CHOICES, "theta_max_deg": (0.5, 90.0), "form": FORMS, "var": VARS, "fit": FITS,
        "deg_cos": (1, 6), "deg_recip": (1, 6), "deg_dich": (1, 6),
        "normal_frac": (6, 28), "coef_frac": (6, 32), "guard": (0, 8), "out_bits": (1, 16),
        "rounding": ROUNDINGS, "overflow": OVERFLOWS, "spec_exp": (1, 256),
        "pipeline": (0, MAX_PIPELINE), "arch": ARCHS, "deg_rsqrt": (1, 6), "newton": (0, 2),
    }

    def __post_init__(self):
        for f in dataclasses.fields(self):
            if f.name == "name":
                if not isinstance(self.name, str) or not self.name:
                    raise ConfigError(f"name must be a non-empty string, not {self.name!r}")
                continue
            v = getattr(self, f.name)
            allowed = self.FIELDS[f.name]
            if isinstance(allowed[0], str) or f.name == "w":
                if v not in allowed:
                    raise ConfigError(f"{f.name} must be one of {list(allowed)}, not {v!r}")
                continue
            lo, hi = allowed
            if f.name == "theta_max_deg":
                ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                if ok:
                    object.__setattr__(self, f.name, float(v))
            else:
                ok = isinstance(v, (int, np.integer)) and not isinstance(v, bool)
                if ok:
                    object.__setattr__(self, f.name, int(v))
            if not ok or not (lo <= getattr(self, f.name) <= hi):
                kind = "a number" if f.name == "theta_max_deg" else "an integer"
                raise ConfigError(f"{f.name} must be {kind} in [{lo}, {hi}], not {v!r}")
        if self.fit == "printed" and self.arch == "lerp":
            raise ConfigError("fit='printed' has no meaning for arch='lerp' (the paper prints no "
                              "rsqrt coefficients); use chebyshev or minimax")
        if self.fit == "printed":
            bad = [(k, getattr(self, k), want) for k, want in
                   (("w", 9), ("var", "c"), ("deg_cos", 2), ("deg_recip", 2),
                    ("theta_max_deg", 90.0)) if getattr(self, k) != want]
            if bad:
                k, v, want = bad[0]
                raise ConfigError(f"fit='printed' uses the paper's coefficients of (11) and (14), "
                                  f"which exist only for {k}={want!r}, not {v!r}")
        # width validation: build the derived formats and dry-run the exact widths
        self.derived.check_words()

    # --- JSON ------------------------------------------------------------------------
    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def to_json(self, **kw) -> str:
        return json.dumps(self.to_dict(), **kw)

    @classmethod
    def from_dict(cls, d: dict) -> "Config":
        if not isinstance(d, dict):
            raise ConfigError(f"a configuration must be a JSON object, not {type(d).__name__}")
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ConfigError(f"unknown configuration field(s) {unknown}; known: {sorted(names)}")
        return cls(**d)

    @classmethod
    def from_json(cls, text: str) -> "Config":
        try:
            d = json.loads(text)
        except json.JSONDecodeError as e:
            raise ConfigError(f"configuration is not valid JSON: {e}") from None
        return cls.from_dict(d)

    @classmethod
    def load(cls, path) -> "Config":
        with open(path) as f:
            return cls.from_json(f.read())

    def replace(self, **kw) -> "Config":
        return dataclasses.replace(self, **kw)

    # --- derived ------------------------------------------------------------------------
    @property
    def S(self) -> int:
        return 2 * self.w - 1

    @cached_property
    def derived(self) -> "Derived":
        return Derived(self)


class Derived:
    """Every internal format and constant of one configuration (read-only)."""

    def __init__(self, cfg: Config):
        self.cfg = cfg
        F, C, G, O = cfg.normal_frac, cfg.coef_frac, cfg.guard, cfg.out_bits
        w = cfg.w
        tm = math.radians(cfg.theta_max_deg)
        pm = tm / (w - 1)
        self.theta_max = tm
        self.phi_max = pm
        f = {}
        f["normal"] = Fmt(True, 2, F)
        f["x"] = Fmt(True, 2, C)
        if cfg.var == "s":
            f["u"] = fmt_for(1 - math.cos(tm), C)
            f["s"] = fmt_for(1 - math.cos(pm), C)
        else:
            f["c"] = Fmt(True, 2, C)
        f["r"] = fmt_for(float(1 / cheb_u(w - 2, math.cos(pm))), C)
        f["g"] = fmt_for(1 / math.sqrt(2 * (1 + math.cos(tm))), C)
        for j in range(1, w - 1):
            f[f"U{j}"] = fmt_for(j + 1, C)
            f[f"T{j}"] = Fmt(True, 2, C)
        f["K"] = fmt_for(math.sin(min(tm, math.pi / 2)), F + G)
        f["D"] = fmt_for(math.sin(pm), F + G)
        f["n2"] = Fmt(True, 2, F + G)
        f["nr"] = Fmt(True, 2, F + G)
        f["dot"] = Fmt(True, 2, F)
        # baseline (arch = lerp): P = sum of dyadic weights times vertex normals, q = |P|^2,
        # v = 1 - q, y ~ 1/sqrt(q) (polynomial, then Newton), N = P y
        f["p"] = Fmt(True, 2, F + G)
        f["q"] = Fmt(True, 2, C)
        q_min = (1 + 2 * math.cos(tm)) / 3        # centroid of an equilateral triangle
        f["v"] = fmt_for(1 - q_min, C)
        f["y"] = fmt_for(1 / math.sqrt(q_min), C)
        f["yy"] = fmt_for(1 / q_min, C)
        f["qyy"] = Fmt(True, 3, C)
        f["light"] = Fmt(False, 1, O + 4)
        f["out"] = Fmt(False, 0, O)
        self.formats = f
        #: cos(theta) threshold: the out-of-range flag is ``x_raw < x_min_raw``.  It sits
        #: below cos(theta_max) by the worst error of x from rounding the unit inputs
        #: (|dx| <= 2 sqrt(3) 2^-(F+1)) and x itself (2^-C), so a pair exactly theta_max
        #: apart never raises it; one 0.01 deg wider does once F >= 14.
        margin = 2 * math.sqrt(3) * 2.0 ** -(F + 1) + 2.0 ** -C
        self.x_min_raw = math.floor((math.cos(tm) - margin) * (1 << C))
        v_fmt = {"x": f["x"], "u": f.get("u"), "c": f.get("c"), "s": f.get("s"), "v": f["v"]}
        out_of = {"cos_phi": "s" if cfg.var == "s" else "c", "recip": "r", "dich": "g",
                  "rsqrt": "y"}
        degs = {"cos_phi": cfg.deg_cos, "recip": cfg.deg_recip, "dich": cfg.deg_dich,
                "rsqrt": cfg.deg_rsqrt}
        self.polys = {}
        funcs = ("cos_phi", "recip", "dich") if cfg.arch == "cheb" else ("rsqrt",)
        for func in funcs:
            method = cfg.fit if (cfg.fit != "printed" or func in ("cos_phi", "recip")) else "minimax"
            dom = domain(func, w, cfg.var, cfg.theta_max_deg)
            coeffs = fit(func, w, cfg.var, cfg.theta_max_deg, degs[func], method)
            self.polys[func] = self._plan(func, dom, coeffs, v_fmt[dom.var], f[out_of[func]])
        # the paper's claims, for the report
        self.printed = {}
        if cfg.w == 9 and cfg.var == "c" and cfg.theta_max_deg == 90.0:
            from .fit import PRINTED
            for func in ("cos_phi", "recip"):
                dom = domain(func, w, "c", 90.0)
                a, r = poly_error(PRINTED[func], dom, w)
                refit = fit(func, w, "c", 90.0, 2, "minimax")
                ra, rr = poly_error(refit, dom, w)
                self.printed[func] = {"printed_max_abs_err": a, "printed_max_rel_err": r,
                                      "claimed_max_rel_err": CLAIMED_REL_ERR[func],
                                      "refit_deg2_max_abs_err": ra, "refit_deg2_max_rel_err": rr,
                                      "refit_deg2_coeffs": list(refit)}

    def _plan(self, func, dom, coeffs, v_fmt: Fmt, out_fmt: Fmt) -> Poly:
        d = len(coeffs) - 1
        vmax = max(abs(dom.lo), abs(dom.hi))
        lzv = _lz(vmax) if vmax < 1 else 0
        grid = np.linspace(dom.lo, dom.hi, 2001)
        coef_fmt, coef_raw, acc_fmt = [], [], [None] * max(d, 1)
        for k, a in enumerate(coeffs):
            frac = out_fmt.frac_bits + 2 - k * lzv
            ib = _int_bits(abs(a)) if a != 0 else 1
            fm = Fmt(True, max(ib, 1 - frac), frac)
            coef_fmt.append(fm)
            coef_raw.append(fm.represent(a))
        acc_fmt[0] = out_fmt
        # partial Horner sums p_k(v) = a_d v^(d-k) + ... + a_k, k = 1..d-1
        for k in range(1, d):
            part = np.polynomial.polynomial.polyval(grid, np.asarray(coeffs[k:]))
            bound = float(np.max(np.abs(part))) * 1.05 + 2.0 ** -(out_fmt.frac_bits)
            frac = out_fmt.frac_bits + 2 - k * lzv
            acc_fmt[k] = Fmt(True, max(_int_bits(bound), 1 - frac), frac)
        qcoeffs = [r * fm.ulp for r, fm in zip(coef_raw, coef_fmt)]
        ma, mr = poly_error(qcoeffs, dom, self.cfg.w)
        fa, fr = poly_error(coeffs, dom, self.cfg.w)
        return Poly(func, dom.var, tuple(coeffs), tuple(coef_raw), tuple(coef_fmt),
                    tuple(acc_fmt), ma, mr, fa, fr)

    def check_words(self):
        """Dry-run the processor on one dummy triangle in the integer engine: any exact
        intermediate wider than the engine's words raises :class:`ConfigError`."""
        from .blocks import processor
        from .fixed import IntBackend
        be = IntBackend(self.cfg.rounding, self.cfg.overflow)
        F = self.formats["normal"]
        n = be.value(np.zeros((1, 3), dtype=np.int64), F)
        one = be.value(np.zeros((1,), dtype=np.int64), self.formats["light"])
        try:
            processor(be, self.cfg, n, n, n, n, n, one, one, one, one)
        except FormatError as e:
            raise ConfigError(f"configuration {self.cfg.name!r}: {e} "
                              f"(normal_frac={self.cfg.normal_frac}, coef_frac="
                              f"{self.cfg.coef_frac}, guard={self.cfg.guard}); exact intermediates "
                              f"are limited to {HARD_MAX_WORD} bits") from None

    def to_json(self) -> dict:
        return {"formats": {k: v.to_json() for k, v in self.formats.items()},
                "x_min_raw": self.x_min_raw,
                "polys": {k: p.to_json() for k, p in self.polys.items()}}


PRESETS = {
    # The paper's choices: w = 9, theta_max = 90 deg, degree-2 printed coefficients of (11)
    # and (14), evaluated literally in c, the N_k of (4)-(9).  Widths are ours (the paper
    # gives none): 16-bit normal fractions as for the default.
    "paper": dict(name="paper", w=9, theta_max_deg=90.0, form="paper", var="c", fit="printed",
                  deg_cos=2, deg_recip=2, deg_dich=4, normal_frac=16, coef_frac=20, guard=3,
                  out_bits=8, rounding="floor", overflow="saturate", spec_exp=16, pipeline=0),
    # Chosen by the sweep (model.sweep.DEFAULT_RULE, README "The default preset"): the
    # cheapest processor (multiplier area) at 16-bit normals meeting max angle <= 0.05 deg,
    # diffuse <= 1 LSB and specular <= 2 LSB at 8-bit output.  Justifying row of
    #   chebyshade sweep -o build/sweep_f16 -n 600 --set normal_frac=16
    #     --set form=paper,orthogonal,recurrence --set var=s --set deg_cos=2,3,4
    #     --set deg_recip=2,3,4 --set deg_dich=2,3,4 --set coef_frac=16,18,20 --set guard=1,2,3
    # (810 configurations incl. the lerp baseline; 600 triangles + extremes each):
    #   recurrence s F=16 C=16 G=1 deg 3/3/4: max angle 0.0178 deg, diffuse 0.57 LSB,
    #   specular 1.32 LSB, 3,849 multipliers, area 1,259,850 bits^2 (the previous default,
    #   orthogonal C=20 G=3: 4,748 and 1,782,824); the cheapest parallel form, paper C=16 G=1
    #   3/3/4, has area 1,503,820.  Without the specular bound the rule picks deg_dich = 3
    #   (area 1,259,094, -0.06 %) at 2.16 LSB specular.
    "default": dict(name="default", w=9, theta_max_deg=90.0, form="recurrence", var="s",
                    fit="minimax", deg_cos=3, deg_recip=3, deg_dich=4, normal_frac=16,
                    coef_frac=16, guard=1, out_bits=8, rounding="half_up",
                    overflow="saturate", spec_exp=16, pipeline=0),
}


def preset(name: str) -> Config:
    """The named preset configuration (``paper`` or ``default``)."""
    if name not in PRESETS:
        raise ConfigError(f"unknown preset {name!r}; known presets: {sorted(PRESETS)}")
    return Config(**PRESETS[name])
