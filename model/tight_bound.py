"""A tight, proven error bound of the bit-true model (issue 12, item 2).

``tight_bound(cfg)`` bounds, for every triangle whose edges span at most ``theta_max`` and
for every light, the error of the fixed-point model against the exact maths
(``model.reference``; for ``arch = "lerp"`` against its own exact maths, linear
interpolation then exact normalisation): the lattice normals' angle (degrees), length
error ``| |N| - 1 |``, component error (ulp of ``normal``), and the diffuse and specular
outputs (LSB of ``out``).  It is a proof, not a sample: nothing in it is measured.

Method: first-order error forms with affine coefficients, plus a rigorous bound of
everything of higher order, over sub-intervals of the one parameter the block's maths
depends on.

1. **The datapath itself.** :class:`ErrorBackend` is a backend of the arithmetic of
   :class:`model.fixed.Backend`: the block functions of :mod:`model.blocks`
   (``basic_block``, ``dichotomy``, ``normalise``) run on it *unchanged*.  Every value is
   ``exact + error``: the exact value is an affine form :class:`Af` in the sub-interval's
   parameter ``t`` in [-1, 1] (``theta = theta_mid + rad t``; rigorous remainder) of what
   the exact maths gives (for vectors: coefficients over the block's ends ``A``, ``B``,
   whose span holds every vector of the block), and the error is a linear form
   ``sum_i c_i e_i`` in error symbols ``|e_i| <= 1`` with affine coefficients ``c_i``, plus
   a remainder bound for every product of two errors.  At every quantisation site the
   remainder becomes a fresh symbol, so that a recurrence carries it with its sign.
2. **Error sources.**  Every ``be.quant`` site that drops bits adds a fresh symbol: half an
   ulp (``half_up``) or, for ``floor``, ``-ulp/2`` (a bias shared by every site, so biases
   of opposite-signed coefficients cancel) plus a symbol of half an ulp.  Vector sites add
   a *box* symbol (each component independently in [-1, 1], in world coordinates); scalar
   sites a scalar symbol.  The polynomial outputs (``c``/``s``, ``r``, ``g``, ``y0``) also
   replace the exact value of the polynomial by the exact function (so the exact track
   stays the exact maths) and add the fit error: ``p(v) - f(v)`` evaluated as an affine form
   of ``t`` (``v`` the exact input, the quantised coefficients).  Inputs are rounded
   half-up (a box of half an ulp, :meth:`model.config.Config.input_rule`).  A site whose
   value with its error may leave its format is refused (``OverflowError`` naming it) with
   ``overflow = wrap``; with ``saturate`` (and the exact value inside) it becomes a fresh
   symbol of the error plus the rounding (clipping never moves a value further away).
   The Chebyshev coefficients ``U_j``, ``T_j`` (paper and orthogonal forms) are the one
   exception to "a symbol per rounding": their recurrence's roundings depend on its input
   code (``s`` or ``c``) alone, so each site carries one symbol of the largest accumulated
   rounding over the codes the input can take in the sub-interval, enumerated bit-true
   (:meth:`ErrorBackend._chain_rounding`; NARROW: T_7 reaches 19 of the 26 half-ulps at
   55-62 deg that independent symbols would align).
3. **Levels of the S x S block** (DESIGN §3).  Dichotomy from two rounded vertices
   (box inputs) -> the midpoint error; columns from (vertex or midpoint) pairs; rows from
   column outputs.  An inner block's end error enters as a radial part (a scalar symbol
   times the end) plus a tangential *ball* (any vector orthogonal to the end with that
   norm), and again as one *sphere* (any vector of the end's 2-norm bound, which is below
   the sum of the radial and tangential bounds); both are sound, each metric takes the
   smaller per sub-interval (NARROW at 1,024 sub-intervals: angle 0.982 -> 0.827 deg,
   length 0.0195 -> 0.0124).  The projections of a ball or a box symbol on the ends
   (through ``x = A.B``) are grouped with its direct term into one operator per symbol
   whose norm is computed in the block's own frame, so the correlation of a wrong end and
   a wrong angle is kept.  Each level is
   evaluated over the widest pair it can see, proven by :func:`level_spans` (dichotomy
   ``theta_max``; columns the midsegment bound, 60 deg at 90 deg; rows a branch and bound
   over the triangle's side lengths, 61.1 deg at 90 deg).
4. **Metrics.** Per output, the radial (along the exact normal) and tangential parts of the
   error: angle ``<= atan(E_tan / (1 - E_rad))``, length ``<= E_rad + E2^2 / 2``,
   component ``<= Einf``.  Shading: ``N.L``, ``N.H`` for every unit ``L``, ``H`` (the angle
   ``psi`` between ``H`` and ``N`` in 4096 cells, the error of ``N.H`` at most
   ``cos(psi) E_rad + sin(psi) E_tan`` plus the rounding of ``L``, ``H``), the
   square-and-multiply chain step by step with its roundings, the light parameters
   rounded half-up, the output rounding; outputs saturate on both sides (1-Lipschitz) and
   no error exceeds the top code.

Limits: the analysis is first order plus a crude second-order remainder, so it is tight
where the errors are small (every configuration a user would build: within 3x of the
worst found for default, paper, wide, w = 5 and lerp) and loose where they are large
(``paper`` at F = 10: 11 deg against 2.7 deg measured).  Each level takes the worst case
of the level below for both row ends independently, and sums of many roundings of
similar size are bounded as if aligned (NARROW, F = 10 C = 12: 2.7x on the angle, 0.707
against 0.265 deg found, the largest ratio of the configurations tested).

The lerp baseline (``arch = "lerp"``) is a different datapath: its bound runs the same
:func:`model.blocks.normalise` on this backend over sub-intervals of ``q = |p|^2`` in
``[(1 + 2 cos theta_max) / 3, 1]`` (every lattice point is a convex combination of the
vertices), against lerp-then-exact-normalisation.

Floating point: every operation of an affine form pads its remainder for its float
rounding (relative 2^-50), the interval end points of the span search are rounded outwards
(``nextafter``), so the bound holds in real arithmetic.  Configurations with the shading
options (``shade_frac``,
``shade_products = triangle``, ``spec_table``) take the shading terms of
:func:`model.bounds.shade_bound` (sound, looser) from the tight normal bound.
"""
from __future__ import annotations

import math
import re
import time
from functools import lru_cache

import numpy as np

from .blocks import basic_block, dichotomy, normalise
from .config import Config
from .fixed import Backend, Fmt

__all__ = ["tight_bound", "ErrorBackend", "Af", "block_bound", "level_spans", "worst_measured",
           "bound_vs_measured", "row_span_bound",
           "NSUB"]

#: sub-intervals of theta (cheb) or q (lerp)
NSUB = 1024


# --------------------------------------------------------------------------------------
# affine forms in the sub-interval parameter (numpy arrays, one entry per sub-interval)
# --------------------------------------------------------------------------------------
def _dn(x):
    return np.nextafter(x, -np.inf)


def _up(x):
    return np.nextafter(x, np.inf)


_EPSR = 2.0 ** -50                 # relative pad of every float operation of an affine form


class Af:
    """Affine forms in the sub-interval's parameter ``t`` in [-1, 1] (one per
    sub-interval): ``c0 + c1 t + [-r, r]``.  The exact values and the error coefficients
    are kept in this form, so that a dependent computation (a recurrence, a cancellation)
    does not widen them as interval arithmetic would; every operation pads ``r`` for its
    float rounding."""

    __slots__ = ("c0", "c1", "r")

    def __init__(self, c0, c1=0.0, r=0.0):
        self.c0 = np.asarray(c0, dtype=np.float64)
        self.c1 = np.asarray(c1, dtype=np.float64)
        self.r = np.asarray(r, dtype=np.float64)

    @staticmethod
    def c(v):
        return Af(v)

    def _pad(self):
        self.r = _up(self.r + _EPSR * (np.abs(self.c0) + np.abs(self.c1)))
        return self

    def __add__(self, o):
        o = _af(o)
        return Af(self.c0 + o.c0, self.c1 + o.c1, self.r + o.r)._pad()

    __radd__ = __add__

    def __sub__(self, o):
        o = _af(o)
        return Af(self.c0 - o.c0, self.c1 - o.c1, self.r + o.r)._pad()

    def __rsub__(self, o):
        return _af(o) - self

    def __neg__(self):
        return Af(-self.c0, -self.c1, self.r)

    def __mul__(self, o):
        if not isinstance(o, Af):
            f = np.asarray(o, dtype=np.float64)
            return Af(self.c0 * f, self.c1 * f, self.r * np.abs(f))._pad()
        q = self.c1 * o.c1                      # t^2 in [0, 1]: q/2 + (q/2)[-1, 1]
        r = (np.abs(q) / 2 + self.r * (np.abs(o.c0) + np.abs(o.c1) + o.r)
             + o.r * (np.abs(self.c0) + np.abs(self.c1)))
        return Af(self.c0 * o.c0 + q / 2, self.c0 * o.c1 + self.c1 * o.c0, r)._pad()

    __rmul__ = __mul__

    def sq(self):
        return self * self

    def mag(self):
        return _up(np.abs(self.c0) + np.abs(self.c1) + self.r)

    def mig(self):
        return np.maximum(0.0, _dn(np.abs(self.c0) - np.abs(self.c1) - self.r))

    @property
    def lo(self):
        return _dn(self.c0 - np.abs(self.c1) - self.r)

    @property
    def hi(self):
        return _up(self.c0 + np.abs(self.c1) + self.r)

    def apply(self, f0, f1, f2max):
        """``f(self)`` by Taylor: ``f(c0) + f'(c0)(c1 t + rho) + f''(xi) d^2 / 2``,
        ``|d| <= |c1| + r``, ``f2max`` a bound of ``|f''|`` on the enclosure."""
        v0, d1 = f0(self.c0), f1(self.c0)
        d = np.abs(self.c1) + self.r
        r = np.abs(d1) * self.r + 0.5 * f2max * d * d + 1e-15 * np.abs(v0)
        return Af(v0, d1 * self.c1, r)._pad()

    def recip(self):
        m = self.mig()
        if np.any(m <= 0):
            raise ZeroDivisionError("reciprocal of an affine form that may be 0")
        return self.apply(lambda x: 1.0 / x, lambda x: -1.0 / (x * x), 2.0 / m ** 3)

    def cos(self):
        return self.apply(np.cos, lambda x: -np.sin(x), 1.0)

    def sin(self):
        return self.apply(np.sin, np.cos, 1.0)

    def sqrt(self):
        m = self.mig()
        return self.apply(np.sqrt, lambda x: 0.5 / np.sqrt(x), 0.25 * m ** -1.5)

    def rsqrt(self):
        m = self.mig()
        return self.apply(lambda x: x ** -0.5, lambda x: -0.5 * x ** -1.5, 0.75 * m ** -2.5)


def _af(o):
    return o if isinstance(o, Af) else Af(o)


_S3 = math.sqrt(3) * (1 + 1e-15)       # sqrt 3, rounded up: |e|_2 <= sqrt3 for a unit box


def _sqrt_up(x):
    return _up(np.sqrt(np.maximum(x, 0.0)))


def _norm2_up(*mags):
    return _sqrt_up(_up(sum(m * m for m in mags)))


# --------------------------------------------------------------------------------------
# error forms
# --------------------------------------------------------------------------------------
class S:
    """Scalar: exact value ``val`` (Af), error ``sum lin[k] * e_k + [-rem, rem]``."""

    __slots__ = ("val", "lin", "rem", "fmt")

    def __init__(self, val, lin, rem, fmt):
        self.val, self.lin, self.rem, self.fmt = val, lin, rem, fmt

    def errmag(self):
        m = self.rem
        for c in self.lin.values():
            m = _up(m + c.mag())
        return m


class V:
    """Vector: exact value ``sum_i val[i] basis_i``; error ``sum_k slin[k] . basis * e_k``
    (scalar symbols) ``+ sum_b box[b] * e_b`` (box symbols, world frame) ``+ sum_v ball[v] *
    eps_v`` (input-error vectors) ``+ 2-norm remainder rem``."""

    __slots__ = ("val", "slin", "box", "ball", "rem", "fmt")

    def __init__(self, val, slin, box, ball, rem, fmt):
        self.val, self.slin, self.box, self.ball = val, slin, box, ball
        self.rem, self.fmt = rem, fmt


def _addd(d1, d2, f1=None, f2=None):
    """``f1(d1) + f2(d2)`` for dicts of Af (f: a scaling function)."""
    out = {}
    for d, f in ((d1, f1), (d2, f2)):
        for k, v in d.items():
            v = f(v) if f else v
            out[k] = out[k] + v if k in out else v
    return out


def _addl(d1, d2, f1=None, f2=None):
    """Same for dicts of coefficient lists (over the basis)."""
    out = {}
    for d, f in ((d1, f1), (d2, f2)):
        for k, v in d.items():
            v = [f(x) for x in v] if f else v
            out[k] = [a + b for a, b in zip(out[k], v)] if k in out else v
    return out


class _Flag:
    """Placeholder of the out-of-range flag (not part of the error analysis)."""


class ErrorBackend(Backend):
    """The arithmetic of :class:`model.fixed.Backend` on error forms (module docstring).

    ``coords``: the orthonormal-frame coordinates (2D, Af pairs) of the basis vectors of the
    block; ``balls``: ``{symbol: (E2, Einf)}`` of the input-error vectors; ``param``: the
    sub-intervals' parameter (theta or q, an Af), for the exact values of the polynomial
    outputs (:meth:`fit`)."""

    FIT_SITES = {"c": "cos_phi", "s": "cos_phi", "r": "recip", "g": "dich", "y0": "rsqrt"}

    def __init__(self, cfg: Config, coords, balls, n):
        super().__init__(cfg.rounding, cfg.overflow, trace=False)
        self.cfg = cfg
        self.coords = coords
        self.balls = dict(balls)
        self.n = n
        self.sites = {}
        self.exact_chain = cfg.form != "recurrence"     # _chain_rounding (U_j, T_j sites)
        self._k = 0
        self.zero = np.zeros(n)

    # --- helpers -----------------------------------------------------------------------
    def _sym(self, name):
        self._k += 1
        return (name, self._k)

    def vnorm(self, coefs):
        """Upper bound of ``|sum coefs[i] basis_i|`` (2-norm)."""
        x, y = self.vcoord(coefs)
        return _norm2_up(x.mag(), y.mag())

    def vcoord(self, coefs):
        x = Af(0.0)
        y = Af(0.0)
        for c, (bx, by) in zip(coefs, self.coords):
            x = x + c * bx
            y = y + c * by
        return x, y

    def verrmag(self, v: V):
        """2-norm bound of a vector's error."""
        m = v.rem
        for cs in v.slin.values():
            m = _up(m + self.vnorm(cs))
        for c in v.box.values():
            m = _up(m + math.sqrt(3) * (1 + 1e-15) * c.mag())
        for k, c in v.ball.items():
            m = _up(m + c.mag() * self.balls[k][0])
        return m

    # --- values ------------------------------------------------------------------------
    def const(self, raw, fmt):
        return S(Af(raw * fmt.ulp), {}, self.zero, fmt)

    def raw_of(self, v):
        return v

    def reg(self, v, level):
        return v

    def output(self, a, name):
        return a

    def stack(self, vals, axis):
        return list(vals)

    def less(self, a, raw_threshold):
        return _Flag()

    # --- arithmetic --------------------------------------------------------------------
    def mul(self, a: S, b: S):
        lin = _addd(a.lin, b.lin, lambda c: c * b.val, lambda c: c * a.val)
        rem = _up(a.val.mag() * b.rem + b.val.mag() * a.rem + a.errmag() * b.errmag())
        return S(a.val * b.val, lin, rem, a.fmt.mul(b.fmt))

    def scale(self, vec: V, s: S):
        val = [c * s.val for c in vec.val]
        slin = _addl(vec.slin, {}, lambda c: c * s.val)
        for k, c in s.lin.items():
            add = [c * x for x in vec.val]
            slin[k] = [a + b for a, b in zip(slin[k], add)] if k in slin else add
        # the scalar's remainder times the exact vector: a fresh scalar symbol along it
        # (keeps its direction, e.g. radial for a normalisation's y)
        if np.any(s.rem > 0):
            slin[self._sym("srem")] = [x * s.rem for x in vec.val]
        box = {k: c * s.val for k, c in vec.box.items()}
        ball = {k: c * s.val for k, c in vec.ball.items()}
        rem = _up(s.val.mag() * vec.rem + self.verrmag(vec) * s.errmag())
        return V(val, slin, box, ball, rem, vec.fmt.mul(s.fmt))

    def _lin(self, a, b, sign, fmt):
        f = (lambda c: -c) if sign < 0 else None
        if isinstance(a, S):
            return S(a.val + b.val if sign > 0 else a.val - b.val, _addd(a.lin, b.lin, None, f),
                     _up(a.rem + b.rem), fmt)
        return V([x + y if sign > 0 else x - y for x, y in zip(a.val, b.val)],
                 _addl(a.slin, b.slin, None, f), _addd(a.box, b.box, None, f),
                 _addd(a.ball, b.ball, None, f), _up(a.rem + b.rem), fmt)

    def add(self, a, b):
        return self._lin(a, b, 1, a.fmt.add(b.fmt))

    def sub(self, a, b):
        return self._lin(a, b, -1, a.fmt.sub(b.fmt))

    def shl(self, a, k):
        f = float(1 << k)
        if isinstance(a, S):
            return S(a.val * f, {s: c * f for s, c in a.lin.items()}, a.rem * f, a.fmt.shl(k))
        return V([c * f for c in a.val], {s: [c * f for c in cs] for s, cs in a.slin.items()},
                 {s: c * f for s, c in a.box.items()}, {s: c * f for s, c in a.ball.items()},
                 a.rem * f, a.fmt.shl(k))

    def value_as(self, v, fmt):
        f = fmt.ulp / v.fmt.ulp
        return S(v.val * f, {s: c * f for s, c in v.lin.items()}, v.rem * f, fmt)

    def _gram(self, i, j):
        (ax, ay), (bx, by) = self.coords[i], self.coords[j]
        return ax * bx + ay * by

    def _vdot(self, coefs, other_coefs):
        t = Af(0.0)
        for i, ci in enumerate(coefs):
            for j, cj in enumerate(other_coefs):
                t = t + ci * cj * self._gram(i, j)
        return t

    def dot(self, a: V, b: V):
        val = self._vdot(a.val, b.val)
        lin = {}
        for u, w in ((a, b), (b, a)):             # u.val . (error of w)
            for k, cs in w.slin.items():
                t = self._vdot(u.val, cs)
                lin[k] = lin[k] + t if k in lin else t
            for k, c in w.box.items():            # c u . e = c sum_i u_i (basis_i . e), e a box
                for i, ui in enumerate(u.val):    # |basis_i . e| <= |basis_i|_1 <= sqrt 3
                    key = ("proj", k, i)
                    t = c * ui * _S3
                    lin[key] = lin[key] + t if key in lin else t
            for k, c in w.ball.items():           # c u . eps = c sum_i u_i (basis_i . eps)
                for i, ui in enumerate(u.val):
                    if isinstance(k, tuple) and k[0] == "eps" and k[1] == i:
                        continue                  # the tangential error is orthogonal to its end
                    key = ("proj", k, i)
                    t = c * ui * self.balls[k][0]
                    lin[key] = lin[key] + t if key in lin else t
        rem = _up(self.vnorm(a.val) * b.rem + self.vnorm(b.val) * a.rem
                  + self.verrmag(a) * self.verrmag(b))
        return S(val, lin, rem, a.fmt.mul(b.fmt).sum_of(3))

    # --- the lossy operation -----------------------------------------------------------
    def quant(self, a, fmt: Fmt, name, level=3):
        exact = a.fmt.frac_bits <= fmt.frac_bits
        if isinstance(a, S) and name in self.FIT_SITES:
            val, fit = self.fit(name, a)
            a = S(val, dict(a.lin), a.rem, a.fmt)
            a.lin[self._sym("fit_" + name)] = Af(fit)
        if not self._range(a, fmt, name):
            return self._saturated(a, fmt, name, exact)
        a = self._symbolic_rem(a)
        if not exact:
            half = fmt.ulp / 2
            if isinstance(a, S):
                lin = dict(a.lin)
                lin[self._sym("q_" + name)] = Af(half)
                if self.rounding == "floor":
                    lin["bias"] = lin["bias"] - half if "bias" in lin else Af(-half)
                a = S(a.val, lin, a.rem, fmt)
            else:
                box = dict(a.box)
                box[self._sym("q_" + name)] = Af(half)
                if self.rounding == "floor":
                    box["bias"] = box["bias"] - half if "bias" in box else Af(-half)
                a = V(a.val, a.slin, box, a.ball, a.rem, fmt)
        else:
            a = S(a.val, a.lin, a.rem, fmt) if isinstance(a, S) else \
                V(a.val, a.slin, a.box, a.ball, a.rem, fmt)
        if isinstance(a, S) and _CHEB_SITE.match(name) and self.exact_chain:
            a = self._chain_rounding(a, name)
        self.sites[name] = a
        return a

    def _chain_rounding(self, a: S, name: str) -> S:
        """``U_j`` / ``T_j`` (:func:`model.blocks.cheb`): their own roundings depend on the
        chain's input code alone (``s`` or ``c``), so instead of one independent symbol per
        rounding of the recurrence (which the proof must align), one symbol per site of
        the largest accumulated rounding ``R_j = hw_j(code) - rec_j(code)`` over the codes
        the input can take in the sub-interval (its exact value and error): ``hw_j`` the
        bit-true recurrence (:class:`model.fixed.IntBackend`), ``rec_j`` the same
        recurrence in exact arithmetic from the same code.  What is left of the error form
        -- the input's error through the recurrence, the second-order remainders -- is the
        analysis of ``rec_j`` of the hardware input, so the two add up to a bound of
        ``hw_j``."""
        letter, j = name[0], int(name[1:])
        own = re.compile(rf"^(rho_{letter}|q_{letter}[0-9]+)$")
        mine = [k for k in a.lin if isinstance(k, tuple) and isinstance(k[0], str)
                and own.match(k[0])]
        if not mine:
            return a
        var = "c" if self.cfg.var == "c" else "s"
        src = self.sites[var]
        fmt = src.fmt
        m = src.errmag()
        lo = np.floor((src.val.lo - m) / fmt.ulp).astype(np.int64) - 1
        hi = np.ceil((src.val.hi + m) / fmt.ulp).astype(np.int64) + 1
        lo, hi = np.maximum(lo, fmt.min_raw), np.minimum(hi, fmt.max_raw)
        if int(hi.max()) - int(lo.min()) > CHAIN_CODES:
            return a                                # too many codes: the symbols as they are
        R = _chain_residues(self.cfg, int(lo.min()), int(hi.max()))[name]
        base = int(lo.min())
        rho = _window_max(np.abs(R), lo - base, hi - base) * (1 + 1e-9) + 1e-13
        lin = {k: c for k, c in a.lin.items() if k not in mine}
        lin[self._sym(f"rho_{letter}")] = Af(rho)
        return S(a.val, lin, a.rem, a.fmt)

    def _symbolic_rem(self, a):
        """The remainder as a fresh symbol (scalar) or a fresh unit-ball vector with the
        remainder as its coefficient: later linear steps then carry it with its sign (a
        remainder bound itself would add up in absolute value through a recurrence,
        ``r_k = 2 r_(k-1) + r_(k-2)``, growing like ``(1 + sqrt 2)^k``)."""
        if not np.any(a.rem > 0):
            return a
        if isinstance(a, S):
            lin = dict(a.lin)
            lin[self._sym("rem")] = Af(a.rem)
            return S(a.val, lin, np.zeros(self.n), a.fmt)
        key = self._sym("vrem")
        self.balls[key] = (1.0, 1.0)
        ball = dict(a.ball)
        ball[key] = Af(a.rem)
        return V(a.val, a.slin, a.box, ball, np.zeros(self.n), a.fmt)

    def _range(self, a, fmt, name):
        """True if the value with its error stays inside ``fmt`` (no saturation, no wrap).
        Else, with ``overflow = saturate`` and the exact value inside ``fmt``, False (the
        caller bounds the saturated result); otherwise a clear error naming the site."""
        if isinstance(a, S):
            m = a.errmag()
            lo, hi = np.min(a.val.lo - m), np.max(a.val.hi + m)
            xlo, xhi = np.min(a.val.lo), np.max(a.val.hi)
        else:
            n = self.vnorm(a.val)
            m = np.max(n + self.verrmag(a))
            lo, hi, xlo, xhi = -m, m, -np.max(n), np.max(n)
        tiny = 1e-250                                  # outward rounding of an exact 0
        if lo >= fmt.min_value - tiny and hi <= fmt.max_value + tiny:
            return True
        if (self.overflow == "saturate" and xlo >= fmt.min_value - tiny
                and xhi <= fmt.max_value + tiny):
            return False
        raise OverflowError(f"tight_bound: signal {name!r} may leave its format {fmt} "
                            f"(range [{lo:.6g}, {hi:.6g}] with its error, overflow="
                            f"{self.overflow!r}); the bound does not cover this site")

    def _saturated(self, a, fmt, name, exact):
        """A site that may saturate: the exact value lies inside ``fmt``, so clipping the
        rounded value moves it no further from it, ``|sat(round(v)) - v_exact| <= |e| +
        rho``: a fresh symbol of that size (a fresh unit-ball vector for vectors)."""
        rho = 0.0 if exact else (fmt.ulp if self.rounding == "floor" else fmt.ulp / 2)
        if isinstance(a, S):
            out = S(a.val, {self._sym("sat_" + name): Af(_up(a.errmag() + rho))},
                    np.zeros(self.n), fmt)
        else:
            key = self._sym("sat_" + name)
            self.balls[key] = (1.0, 1.0)
            out = V(a.val, {}, {}, {key: Af(_up(self.verrmag(a) + math.sqrt(3) * rho))},
                    np.zeros(self.n), fmt)
        self.sites[name] = out
        return out

    # --- polynomial fits -----------------------------------------------------------------
    def fit(self, name, a: S):
        """Exact function value (an affine form in the sub-interval's parameter, from
        ``self.param``: theta, or q for the lerp baseline) and the fit-error bound at a
        polynomial output site: ``p(v) - f(v)`` evaluated as an affine form of the same
        parameter (``v`` the exact input, the polynomial's quantised coefficients), so its
        magnitude is ``|p - f|`` at the sub-interval's centre, plus the first-order change
        across it, plus a rigorous second-order remainder."""
        func = self.FIT_SITES[name]
        cfg = self.cfg
        p = cfg.derived.polys[func]
        v = self.sites[p.var].val                       # exact input, affine in the parameter
        fval = _exact_fn(func, cfg, p.var, self.param)
        acc = Af(0.0)
        for r, f in zip(reversed(p.coef_raw), reversed(p.coef_fmt)):
            acc = acc * v + r * f.ulp
        return fval, (acc - fval).mag()


_CHEB_SITE = re.compile(r"^[TU][0-9]+$")
#: the most input codes :meth:`ErrorBackend._chain_rounding` enumerates (NARROW: 2,518 codes of
#: s, paper: 20,148 of c; WIDE's 10 M keep their independent rounding symbols)
CHAIN_CODES = 1 << 18


@lru_cache(maxsize=64)
def _chain_residues(cfg: Config, lo: int, hi: int) -> dict:
    """Per ``U_j`` / ``T_j`` site, ``R_j = hw_j - rec_j`` (float64 arrays) over the raw codes
    ``lo .. hi`` of the chain's input (``s`` or ``c``): ``hw_j`` by
    :func:`model.blocks.cheb` on the integer engine, ``rec_j`` the recurrence in exact
    arithmetic from the same code (float64: its rounding, ~1e-15, is far below the pad of
    :meth:`ErrorBackend._chain_rounding`)."""
    from .blocks import cheb
    from .fixed import IntBackend
    var = "c" if cfg.var == "c" else "s"
    fmt = cfg.derived.formats[var]
    be = IntBackend(cfg.rounding, cfg.overflow)
    codes = np.arange(lo, hi + 1, dtype=np.int64)
    U, T = cheb(be, cfg, be.value(codes, fmt))
    v = codes.astype(np.float64) * fmt.ulp
    out = {}
    for letter, vals in (("U", U), ("T", T)):
        if var == "c":
            r = {0: np.ones_like(v), 1: 2 * v if letter == "U" else v}
        else:
            r = {0: np.ones_like(v), 1: 2 - 2 * v if letter == "U" else 1 - v}
        for j in sorted(k for k in vals if k):
            while j not in r:
                i = max(r)
                r[i + 1] = (2 * v * r[i] if var == "c" else 2 * r[i] - 2 * v * r[i]) - r[i - 1]
            hw = be.raw_of(vals[j]).astype(np.float64) * vals[j].fmt.ulp
            out[f"{letter}{j}"] = hw - r[j]
    return out


def _window_max(a, lo, hi):
    """``max(a[lo_i : hi_i + 1])`` per window (sparse table; windows clipped to ``a``)."""
    n = len(a)
    lo = np.clip(lo, 0, n - 1)
    hi = np.clip(hi, lo, n - 1)
    table = [a]
    k = 1
    while 2 * k <= n:
        prev = table[-1]
        table.append(np.maximum(prev[:-k], prev[k:]))
        k *= 2
    ln = hi - lo + 1
    lev = np.floor(np.log2(ln)).astype(np.int64)
    out = np.empty(len(lo))
    for L in np.unique(lev):
        sel = lev == L
        t = table[L]
        w = 1 << L
        out[sel] = np.maximum(t[lo[sel]], t[hi[sel] - w + 1])
    return out


def _exact_fn(func, cfg, var, param: Af) -> Af:
    """The exact value of a polynomial's target as an affine form of theta (or q)."""
    w = cfg.w
    if func == "rsqrt":
        return param.rsqrt()
    if func == "dich":
        return ((param * 0.5).cos() * 2.0).recip()            # 1/sqrt(2(1+cos t))
    phi = param * (1.0 / (w - 1))
    if func == "cos_phi":
        if var == "x":
            return phi.cos()
        return (phi * 0.5).sin().sq() * 2.0                   # 1 - cos(phi)
    if func == "recip":
        return _cheb_u(w - 2, phi.cos()).recip()
    raise ValueError(func)


def _cheb_u(n, c: Af) -> Af:
    """``U_n(c)`` by its three-term recurrence, on affine forms."""
    u0, u1 = 1.0, c * 2.0
    for _ in range(n - 1):
        u0, u1 = u1, c * u1 * 2.0 - u0
    return u1


# --------------------------------------------------------------------------------------
# per-output norms
# --------------------------------------------------------------------------------------
def _op2(m00, m01, m10, m11):
    """Upper bound of the 2-norm of a 2x2 interval matrix."""
    F = _up(m00.mag() ** 2 + m01.mag() ** 2 + m10.mag() ** 2 + m11.mag() ** 2)
    det = m00 * m11 - m01 * m10
    d2 = det.mig() ** 2
    return _sqrt_up(_up(0.5 * (F + _sqrt_up(np.maximum(F * F - 4 * d2, 0.0)))) * (1 + 1e-12))


def output_norms(be: ErrorBackend, v: V, exact=None):
    """``(E2, Einf, Erad, Etan)`` arrays (per sub-interval) of a vector's error: 2-norm,
    max-norm, along the exact normal, across it.  ``exact``: the exact unit normal's
    coordinates (default: the value track)."""
    nx, ny = exact if exact is not None else be.vcoord(v.val)
    tx, ty = -ny, nx
    E2 = Ei = Er = Et = v.rem
    groups = {}
    for k, cs in v.slin.items():
        if isinstance(k, tuple) and k[0] == "proj":
            groups.setdefault(k[1], {})[k[2]] = cs
            continue
        x, y = be.vcoord(cs)
        m = _norm2_up(x.mag(), y.mag())
        E2, Ei = _up(E2 + m), _up(Ei + m)
        Er = _up(Er + (x * nx + y * ny).mag())
        Et = _up(Et + (x * tx + y * ty).mag())
    # box symbols without projections: each component in [-c, c]
    cb = sum((c.mag() for k, c in v.box.items() if k not in groups), be.zero)
    E2, Ei, Er, Et = _up(E2 + _S3 * cb), _up(Ei + cb), _up(Er + _S3 * cb), _up(Et + _S3 * cb)
    # a symbol with projections (through x = A.B): one operator M = c I + sum_i w_i b_i^T
    # on its vector: a ball (|eps| <= E2, |eps|_inf <= Einf) or a unit box (|e| <= sqrt 3)
    # (in a fixed order: the rounded-up sums then do not depend on the hash seed)
    for k in dict.fromkeys([*v.ball, *v.box, *groups]):
        if k not in groups and k not in v.ball:
            continue
        if k in v.box or (k not in v.ball and k not in be.balls):
            c, e2, ei = v.box.get(k, Af(0.0)), _S3, 1.0
        else:
            c = v.ball.get(k, Af(0.0))
            e2, ei = be.balls[k]
        # the projection coefficient lists already carry e2
        m = [[c, Af(0.0)], [Af(0.0), c]]
        wsum = be.zero
        for i, cs in groups.get(k, {}).items():
            wx, wy = be.vcoord(cs)
            wsum = _up(wsum + be.vnorm(cs))
            wx, wy = wx * (1.0 / e2), wy * (1.0 / e2)
            bx, by = be.coords[i]
            m[0][0], m[0][1] = m[0][0] + wx * bx, m[0][1] + wx * by
            m[1][0], m[1][1] = m[1][0] + wy * bx, m[1][1] + wy * by
        E2 = _up(E2 + np.maximum(c.mag(), _op2(m[0][0], m[0][1], m[1][0], m[1][1])) * e2)
        Ei = _up(Ei + c.mag() * ei + wsum)
        rx, ry = m[0][0] * nx + m[1][0] * ny, m[0][1] * nx + m[1][1] * ny     # M^T n
        Er = _up(Er + _norm2_up(rx.mag(), ry.mag()) * e2)
        qx, qy = m[0][0] * tx + m[1][0] * ty, m[0][1] * tx + m[1][1] * ty     # M^T t
        Et = _up(Et + np.maximum(_norm2_up(qx.mag(), qy.mag()), c.mag()) * e2)
    return E2, np.minimum(Ei, E2), Er, Et


# --------------------------------------------------------------------------------------
# one block over theta sub-intervals
# --------------------------------------------------------------------------------------
def _theta_frame(theta_max_deg, n):
    """theta over ``n`` equal sub-intervals of ``[0, theta_max]`` as affine forms, and
    ``cos``, ``sin`` of it."""
    t = np.linspace(0.0, math.radians(theta_max_deg), n + 1)
    th = Af(0.5 * (t[:-1] + t[1:]), 0.5 * (t[1:] - t[:-1]))._pad()
    return th, th.cos(), th.sin()


def _end(be, kind, which, fmt_n, bounds, n):
    """End normal ``which`` (0 = A, 1 = B) of a block with an input error of ``kind``:
    ``box`` (a processor input rounded half-up: half an ulp per component) or ``ball`` (an
    inner normal's error, ``bounds = (E_rad, E_tan, E_inf, E2)``: a radial part ``e_r X``,
    ``|e_r| <= E_rad``, a scalar symbol, plus a tangential vector ``eps``, ``eps . X = 0``,
    ``|eps| <= E_tan``, with ``X`` the exact end) or ``sphere`` (the same error as one
    vector ``delta``, ``|delta| <= E2``, in any direction: where ``E2 < E_rad + E_tan`` it
    is the smaller set, but it forgets the split into radial and tangential parts)."""
    val = [Af(1.0), Af(0.0)] if which == 0 else [Af(0.0), Af(1.0)]
    z = np.zeros(n)
    if kind == "box":
        half = fmt_n.ulp / 2
        return V(val, {}, {("in", which): Af(half)}, {}, z, fmt_n)
    er, et, ei, e2 = bounds
    if kind == "sphere":
        key = ("sph", which)
        be.balls[key] = (e2, min(e2, ei))
        return V(val, {}, {}, {key: Af(1.0)}, z, fmt_n)
    assert kind == "ball", kind
    key = ("eps", which)
    be.balls[key] = (et, min(et, ei + er))
    rad = [Af(er), Af(0.0)] if which == 0 else [Af(0.0), Af(er)]
    return V(val, {("rad", which): rad}, {}, {key: Af(1.0)}, z, fmt_n)


def block_bound(cfg: Config, fn, ends=("box", "box"), bounds=(None, None), n=NSUB,
                span_deg=None):
    """Error bounds of one block (``basic_block`` or ``dichotomy``) over theta in
    ``[0, theta_max]``: a list, per output (N_1..N_w, or the midpoint), of ``(E2, Einf, Erad,
    Etan)`` arrays over the sub-intervals.  ``span_deg``: the widest pair (default
    ``theta_max``)."""
    th, x, st = _theta_frame(cfg.theta_max_deg if span_deg is None else span_deg, n)
    coords = [(Af(1.0), Af(0.0)), (x, st)]
    be = ErrorBackend(cfg, coords, {}, n)
    be.param = th
    fn_ = cfg.derived.formats["normal"]
    a = _end(be, ends[0], 0, fn_, bounds[0], n)
    b = _end(be, ends[1], 1, fn_, bounds[1], n)
    if fn is dichotomy:
        m, _ = dichotomy(be, cfg, a, b)
        outs = [m]
        half = th * 0.5
        exacts = [(half.cos(), half.sin())]
    else:
        outs, _ = basic_block(be, cfg, a, b, flag=False)
        exacts = []
        for k in range(cfg.w):
            tk = th * (k / (cfg.w - 1))
            exacts.append((tk.cos(), tk.sin()))
    res = [output_norms(be, o, e) for o, e in zip(outs, exacts)]
    return res


# --------------------------------------------------------------------------------------
# shading
# --------------------------------------------------------------------------------------
def _shade_terms(cfg: Config, E2, Erad, Etan, ncell=4096):
    """Diffuse and specular bounds (LSB) for lattice normals whose error has these bounds,
    over every unit L, H and every light parameter in [0, 1] (module docstring)."""
    fm = cfg.derived.formats
    rho = (lambda f: f.ulp if cfg.rounding == "floor" else f.ulp / 2)
    un, uo = fm["normal"].ulp, fm["out"].ulp
    ul = fm["light"].ulp / 2
    q = math.sqrt(3) * un / 2                    # |N.e_L| <= |N|_1 u/2, e_L the rounding of L
    rd = rho(fm["dot"])
    kk = 2 * ul + ul * ul                         # |I^ k^ - I k|
    dd = E2 * (1 + q) + q + rd
    diffuse = kk + kk * (1 + dd) + dd + rho(fm["out"])
    # specular: h = cos(psi) in cells of psi
    n = cfg.spec_exp
    ps = np.linspace(0.0, math.pi / 2, ncell + 1)
    h_hi = np.minimum(1.0, _up(np.cos(ps[:-1])) * (1 + 1e-15))
    s_hi = _up(np.sin(ps[1:])) * (1 + 1e-15)
    dh = _up(h_hi * Erad + s_hi * Etan + E2 * q + q + rd)
    bits = bin(n)[3:]
    acc_hi, err, e = h_hi, dh, 1
    for bit in bits:
        err = _up(err * (2 * acc_hi + err) + rd)
        e *= 2
        acc_hi = h_hi ** e
        if bit == "1":
            err = _up(err * (h_hi + dh) + acc_hi * dh + rd)
            e += 1
            acc_hi = h_hi ** e
    spec = _up(kk * (acc_hi + err) + err + rho(fm["out"]))
    # both the output and the exact value lie in [0, 1 - 2^-O]: no error exceeds that
    top = 1 - uo
    return min(diffuse, top) / uo, min(float(np.max(spec)), top) / uo


# --------------------------------------------------------------------------------------
# the bound
# --------------------------------------------------------------------------------------
def _mx(t):
    return tuple(float(np.max(v)) for v in t)


# --- the widest pair of each level ----------------------------------------------------
def _cos_iv(lo, hi):
    """cos of ``[lo, hi]`` within [0, pi] (decreasing), outward rounded; intervals are
    ``(lo, hi)`` pairs of arrays here."""
    return _dn(np.cos(hi)) - 1e-16, _up(np.cos(lo)) + 1e-16


def _mul(a, b):
    p = [a[0] * b[0], a[0] * b[1], a[1] * b[0], a[1] * b[1]]
    return _dn(np.minimum.reduce(p)), _up(np.maximum.reduce(p))


def _add(a, b):
    return _dn(a[0] + b[0]), _up(a[1] + b[1])


def _div_pos(a, b):
    """``a / b`` for ``b > 0``."""
    return _mul(a, (_dn(1 / b[1]), _up(1 / b[0])))


def _acos_iv(a):
    lo, hi = np.clip(a[0], -1, 1), np.clip(a[1], -1, 1)
    return _dn(np.arccos(hi)) - 1e-15, _up(np.arccos(lo)) + 1e-15


def _w_iv(tau, al):
    """``sin(tau al) / sin(al)`` (a slerp weight; increasing in ``al`` on [0, pi/2], ``tau``
    at 0); the caller makes sure ``al <= pi/2``."""
    def f(x):
        with np.errstate(invalid="ignore", divide="ignore"):
            v = np.sin(tau * x) / np.sin(x)
        return np.where(x < 1e-8, tau, v)
    return _dn(f(np.maximum(al[0], 0))) - 1e-15, _up(f(al[1])) + 1e-15


#: the three matrix blocks' (left column, right column), columns as (top, bottom)
_MB_COLUMNS = ((("A", "MAC"), ("MAB", "MBC")), (("MAB", "MBC"), ("B", "MBC")),
               (("MAC", "C"), ("MBC", "C")))


def _spans_ub(a, b, c, w):
    """Upper bounds (radians) of every row span of the three matrix blocks, for boxes of
    side lengths ``(lo, hi)`` (``a = BC``, ``b = AC``, ``c = AB``): every dot product of the
    corners is an explicit function of the sides (``A.M_BC = (cos b + cos c) / (2 cos(a/2))``,
    ``M_AB.M_BC = (1 + cos a + cos b + cos c) / (4 cos(a/2) cos(c/2))``, ...), and a row's
    end points are slerps of them, ``P.Q = sum w w' (X.X')`` with non-negative weights."""
    ca, cb, cc = _cos_iv(*a), _cos_iv(*b), _cos_iv(*c)
    ha, hb, hc = (_cos_iv(v[0] / 2, v[1] / 2) for v in (a, b, c))
    num = _add(_add(_add(ca, cb), cc), (1.0, 1.0))
    one = (1.0, 1.0)
    d = {"A.MAB": hc, "A.MAC": hb, "B.MAB": hc, "B.MBC": ha, "C.MAC": hb, "C.MBC": ha,
         "A.MBC": _div_pos(_add(cb, cc), _mul((2.0, 2.0), ha)),
         "B.MAC": _div_pos(_add(ca, cc), _mul((2.0, 2.0), hb)),
         "C.MAB": _div_pos(_add(ca, cb), _mul((2.0, 2.0), hc)),
         "MAB.MAC": _div_pos(num, _mul((4.0, 4.0), _mul(hb, hc))),
         "MAB.MBC": _div_pos(num, _mul((4.0, 4.0), _mul(ha, hc))),
         "MAC.MBC": _div_pos(num, _mul((4.0, 4.0), _mul(ha, hb))),
         "A.A": one, "B.B": one, "C.C": one, "MBC.MBC": one}

    def dot(x, y):
        return d[f"{x}.{y}"] if f"{x}.{y}" in d else d[f"{y}.{x}"]

    out = []
    for (x, y), (xp, yp) in _MB_COLUMNS:
        al, alp = _acos_iv(dot(x, y)), _acos_iv(dot(xp, yp))
        coarse = (al[1] > 0.49 * math.pi) | (alp[1] > 0.49 * math.pi)   # no bound: split
        for j in range(w):
            t = j / (w - 1)
            wa, wb = _w_iv(1 - t, al), _w_iv(t, al)
            wa2, wb2 = _w_iv(1 - t, alp), _w_iv(t, alp)
            s = _add(_add(_mul(_mul(wa, wa2), dot(x, xp)), _mul(_mul(wa, wb2), dot(x, yp))),
                     _add(_mul(_mul(wb, wa2), dot(y, xp)), _mul(_mul(wb, wb2), dot(y, yp))))
            out.append(np.where(coarse, math.pi, _acos_iv(s)[1]))
    return np.max(out, axis=0)


@lru_cache(maxsize=64)
def row_span_bound(tm_deg: float, w: int = 9, tol: float = 0.01, max_evals: int = 60000):
    """A proven upper bound (degrees) of the span of every row basic block of the S x S
    block, over every spherical triangle whose sides are at most ``tm_deg``: branch and
    bound over boxes of the three side lengths (:func:`_spans_ub`, interval arithmetic),
    boxes that hold no triangle (one side longer than the other two) dropped, boxes split
    while their bound exceeds the largest span found at a box centre by ``tol tm_deg``
    (within ``max_evals`` box evaluations; beyond, the remaining boxes' own bound).
    Returns ``(bound, largest found, boxes evaluated, boxes left)``; 61.1 deg at 90 deg
    (60.37 found, near the octant triangle)."""
    tm = math.radians(tm_deg)
    tol_rad = tol * tm
    n0 = 12
    e = np.linspace(0, tm, n0 + 1)
    A, B, C = np.meshgrid(np.arange(n0), np.arange(n0), np.arange(n0), indexing="ij")
    lo = np.stack([e[A.ravel()], e[B.ravel()], e[C.ravel()]], 1)
    hi = np.stack([e[A.ravel() + 1], e[B.ravel() + 1], e[C.ravel() + 1]], 1)
    best_lb, done_ub, evals = 0.0, 0.0, 0
    while True:
        # prune boxes that cannot hold a triangle (a side longer than the other two together)
        ok = ((lo[:, 0] <= hi[:, 1] + hi[:, 2]) & (lo[:, 1] <= hi[:, 0] + hi[:, 2])
              & (lo[:, 2] <= hi[:, 0] + hi[:, 1]))
        lo, hi = lo[ok], hi[ok]
        ub = _spans_ub((lo[:, 0], hi[:, 0]), (lo[:, 1], hi[:, 1]), (lo[:, 2], hi[:, 2]), w)
        m = 0.5 * (lo + hi)
        # centre values (a lower estimate of the max, where the centre is a triangle)
        cv = _spans_ub((m[:, 0], m[:, 0]), (m[:, 1], m[:, 1]), (m[:, 2], m[:, 2]), w)
        val = ((m[:, 0] <= m[:, 1] + m[:, 2]) & (m[:, 1] <= m[:, 0] + m[:, 2])
               & (m[:, 2] <= m[:, 0] + m[:, 1]))
        if val.any():
            best_lb = max(best_lb, float(cv[val].max()) - 1e-9)
        evals += len(lo)
        keep = ub > best_lb + tol_rad
        done_ub = max(done_ub, float(ub[~keep].max()) if (~keep).any() else 0.0)
        lo, hi = lo[keep], hi[keep]
        if not len(lo) or evals + 8 * len(lo) > max_evals:
            break                                   # converged, or out of budget (sound)
        # split along every axis
        md = 0.5 * (lo + hi)
        nl, nh = [], []
        for bits in range(8):
            sel = [(bits >> k) & 1 for k in range(3)]
            nl.append(np.where(sel, md, lo))
            nh.append(np.where(sel, hi, md))
        lo, hi = np.concatenate(nl), np.concatenate(nh)
    bound = max(done_ub, best_lb + tol_rad)
    if len(lo):                                     # not converged: the remaining boxes' bound
        bound = max(bound, float(ub.max()))
    return math.degrees(bound), math.degrees(best_lb), evals, len(lo)


def level_spans(theta_max_deg: float, w: int = 9) -> dict:
    """The widest pair (degrees) of every level of the S x S block of a triangle whose edges
    span at most ``theta_max`` (exact normals):

    - dichotomy: an edge, ``theta_max``;
    - columns: a half edge (``theta_max / 2``) or a midsegment ``M_AB M_BC`` (or
      ``M_AC M_BC``), ``cos = (1 + AB + AC + BC) / (2 sqrt((1 + AB)(1 + AC)))`` with every
      dot product at least ``c = cos(theta_max)``: for a fixed product ``(1 + AB)(1 + AC) =
      P`` the sum is least at ``AB = AC`` and the bound ``1 - (1 - c) / (2 sqrt(P))`` grows
      with ``P``, so ``cos >= (1 + 3c) / (2 + 2c)`` (60 deg at theta_max = 90 deg);
    - rows: :func:`row_span_bound` (a branch and bound over the side lengths; 61.1 deg at
      theta_max = 90 deg), never more than the triangle's diameter ``theta_max``.
    """
    c = math.cos(math.radians(theta_max_deg))
    mid = math.degrees(math.acos(min(1.0, (1 + 3 * c) / (2 + 2 * c)))) * (1 + 1e-12)
    rows = min(theta_max_deg, row_span_bound(float(theta_max_deg), w)[0])
    return {"dichotomy": theta_max_deg, "columns": max(theta_max_deg / 2, mid), "rows": rows}


def _block_bound_min(cfg: Config, ends, bounds, n, span_deg):
    """:func:`block_bound` of a basic block with every ``ball`` end taken both ways (``ball``
    and ``sphere``, :func:`_end`): each is a sound model of the same end error, so each
    metric of each output is bounded by the smaller of the two, per sub-interval."""
    alts = [ends, tuple("sphere" if e == "ball" else e for e in ends)]
    best = None
    for a in alts:
        r = block_bound(cfg, basic_block, a, bounds, n, span_deg)
        best = r if best is None else [tuple(np.minimum(p, q) for p, q in zip(x, y))
                                       for x, y in zip(best, r)]
    return best


def _cheb_levels(cfg: Config, n):
    fn = cfg.derived.formats["normal"]
    u = fn.ulp
    s3 = math.sqrt(3) * u / 2
    vin = (s3, u / 2, s3, s3)                       # (E2, Einf, Erad, Etan) of a rounded input
    mid = _mx(block_bound(cfg, dichotomy, ("box", "box"), n=n)[0])
    e_mid = (mid[2], mid[3], mid[1], mid[0])
    # columns: (vertex, midpoint), (midpoint, midpoint), (midpoint, vertex)
    cols = None
    spans = level_spans(cfg.theta_max_deg, cfg.w)
    for ends in (("box", "ball"), ("ball", "ball"), ("ball", "box")):
        r = [_mx(o) for o in _block_bound_min(cfg, ends, (e_mid, e_mid), n, spans["columns"])]
        cols = r if cols is None else [tuple(max(p, q) for p, q in zip(a, b))
                                       for a, b in zip(cols, r)]
    # row inputs: any column output (its ends are vertices or midpoints)
    allc = cols + [vin, mid]
    e_col = (max(c[2] for c in allc), max(c[3] for c in allc), max(c[1] for c in allc),
             max(c[0] for c in allc))
    rows = [_mx(r) for r in _block_bound_min(cfg, ("ball", "ball"), (e_col, e_col), n,
                                             spans["rows"])]
    # lattice normals: vertices, midpoints, column outputs, row outputs
    every = [vin, mid] + cols + rows[1:-1]
    return {"inputs": vin, "dichotomy": mid, "columns": cols, "rows": rows}, every


def _lerp_levels(cfg: Config, n):
    fm = cfg.derived.formats
    fn = fm["normal"]
    u = fn.ulp
    tm = math.radians(cfg.theta_max_deg)
    q_min = (1 + 2 * math.cos(tm)) / 3
    qs = np.linspace(q_min * (1 - 1e-12), 1.0, n + 1)
    q = Af(0.5 * (qs[:-1] + qs[1:]), 0.5 * (qs[1:] - qs[:-1]))._pad()
    sq = q.sqrt()
    coords = [(Af(1.0), Af(0.0))]
    be = ErrorBackend(cfg, coords, {}, n)
    be.param = q
    w = cfg.w
    k = 2 * int(round(math.log2(w - 1))) + 1       # weight fraction bits (blocks.lerp_weights)
    half = u / 2
    # exact convex combination of the rounded vertices: p + sum w_i e_i, |.|_inf <= u/2
    p = V([sq], {}, {("in",): Af(half)}, {}, np.zeros(n), Fmt(True, 2, fn.frac_bits + k))
    p = be.quant(p, fm["p"], "p")
    N = normalise(be, cfg, p)
    res = output_norms(be, N, (Af(1.0), Af(0.0)))
    vin = (math.sqrt(3) * half, half, math.sqrt(3) * half, math.sqrt(3) * half)
    return {"inputs": vin, "lerp": _mx(res)}, [vin, _mx(res)]


@lru_cache(maxsize=256)
def tight_bound(cfg: Config, n: int = NSUB) -> dict:
    """The proven bound of ``cfg`` (module docstring): ``{"angle_deg", "length",
    "normal_ulp", "diffuse_lsb", "specular_lsb", "method", "subintervals", "seconds",
    "levels", "vacuous"}``.  Raises ``OverflowError`` (naming the signal) where a signal
    with its error could leave its format, which this analysis does not cover."""
    t0 = time.perf_counter()
    levels, every = (_lerp_levels if cfg.arch == "lerp" else _cheb_levels)(cfg, n)
    E2 = max(e[0] for e in every)
    Ei = max(e[1] for e in every)
    Er = max(e[2] for e in every)
    Et = max(e[3] for e in every)
    un = cfg.derived.formats["normal"].ulp
    vac = not (E2 < 1 and Er < 1)
    ang = 90.0 if vac else math.degrees(math.atan(Et / (1 - Er)))
    length = Er + E2 * E2 / 2
    if (cfg.shade_frac, cfg.shade_products, cfg.spec_table) == (0, "point", 0):
        dif, spe = _shade_terms(cfg, E2, Er, Et)
        shading = "tight_bound shading terms"
    else:
        from .bounds import shade_bound
        sb = shade_bound(cfg, E2)
        top = 2.0 ** cfg.out_bits - 1
        dif, spe = min(sb["diffuse_lsb"], top), min(sb["specular_lsb"], top)
        shading = "model.bounds.shade_bound (shading options)"
    ref = "lerp then exact normalisation" if cfg.arch == "lerp" else "exact equal-angle maths"
    var = "q = |p|^2" if cfg.arch == "lerp" else "theta"
    return {"angle_deg": float(min(ang, 90.0) if not vac else 90.0), "length": float(length),
            "normal_ulp": float(Ei / un), "diffuse_lsb": float(dif), "specular_lsb": float(spe),
            "method": f"proof: first-order error forms with interval coefficients over {n} "
                      f"sub-intervals of {var}, every quantisation site's exact rounding error, "
                      f"polynomial fit errors bounded per sub-interval, second-order remainder "
                      f"bounded; against the {ref}; shading: {shading} (model.tight_bound)",
            "subintervals": n, "seconds": time.perf_counter() - t0, "vacuous": vac,
            "errors": {"E2": E2, "Einf": Ei, "Erad": Er, "Etan": Et},
            "levels": levels}


# --------------------------------------------------------------------------------------
# the worst measured error (a targeted, seeded search; a sample, not a bound)
# --------------------------------------------------------------------------------------
def _rotations(rng, n):
    q, r = np.linalg.qr(rng.normal(size=(n, 3, 3)))
    q = q * np.sign(np.diagonal(r, axis1=1, axis2=2))[:, None, :]
    det = np.linalg.det(q)
    q[:, :, 0] *= det[:, None]
    return q


def _normal_metrics(cfg: Config, tris):
    """Per triangle and lattice point: model normals (real), exact normals, valid mask."""
    from .api import Light, quantise_inputs, run_raw
    from .errors import exact_normals
    from .lattice import lattice_map
    raw = run_raw(quantise_inputs(tris, cfg, Light()), cfg)
    fm = cfg.derived.formats
    valid = lattice_map(cfg.w)[3]
    mn = raw.normals[:, valid] * fm["normal"].ulp
    ex = exact_normals(cfg, tris, own=True)[:, valid]
    return mn, ex, raw.normals[:, valid]


def _tri_scores(cfg, tris):
    from . import reference as ref
    mn, ex, rawn = _normal_metrics(cfg, tris)
    ang = np.degrees(ref.angle(mn, ex))
    ln = np.linalg.norm(mn, axis=-1) - 1
    ulp = np.abs(rawn - ex * 2.0 ** cfg.derived.formats["normal"].frac_bits).max(axis=-1)
    return {"angle_deg": ang, "length": np.abs(ln), "normal_ulp": ulp, "len_pos": ln,
            "len_neg": -ln}, ex


def _rodrigues(axis, ang):
    """Rotation matrices about unit ``axis`` (n, 3) by ``ang`` (n,)."""
    k = axis
    K = np.zeros(k.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -k[..., 2], k[..., 1], -k[..., 0]
    K = K - np.swapaxes(K, -1, -2)
    c, s_ = np.cos(ang)[..., None, None], np.sin(ang)[..., None, None]
    return np.eye(3) + s_ * K + (1 - c) * (K @ K)


def _to_diagonal(cfg, tris, metric, rng):
    """``tris`` rotated so that the exact normal of the lattice point where ``metric`` is
    worst becomes a diagonal (+-1, +-1, +-1)/sqrt(3) (where a component-wise rounding error
    has its largest projection on the normal), then spun about it at random."""
    sc, ex = _tri_scores(cfg, tris)
    pt = np.argmax(sc[metric], axis=-1)
    n = ex[np.arange(len(tris)), pt]
    d = rng.choice([-1.0, 1.0], size=n.shape) / math.sqrt(3)
    ax = np.cross(n, d)
    sn = np.linalg.norm(ax, axis=-1)
    ax = np.where(sn[:, None] > 1e-12, ax / np.where(sn > 1e-12, sn, 1)[:, None], [1.0, 0, 0])
    R = _rodrigues(ax, np.arctan2(sn, np.sum(n * d, axis=-1)))
    R = _rodrigues(d, rng.uniform(0, 2 * math.pi, len(n))) @ R
    return np.einsum("nij,nkj->nki", R, tris)


def _in_range(cfg, tris):
    from .api import edge_angles
    return (edge_angles(tris) <= math.radians(cfg.theta_max_deg) * (1 - 1e-12)).all(axis=-1)


def worst_measured(cfg: Config, n_random: int = 2000, rounds: int = 6, pop: int = 64,
                   seed: int = 0, focus_rounds: int = 0) -> dict:
    """The largest errors found by a seeded, targeted search (model vs exact maths, the
    architecture's own for ``lerp``): random triangles (uniform and wide spreads), rotated
    equilateral and isosceles triangles at ``theta_max``, then ``rounds`` of hill climbing
    (the ``pop`` worst triangles of each metric, rotated and jittered) and ``focus_rounds``
    more of the angle alone (NARROW: 0.204 deg after 8 rounds, 0.265 with 300 more of the
    angle, 0.266 with 1,000; 0.267 after 200 rounds of all metrics); then, at the worst
    lattice point of the worst triangles, the lights of :func:`_lit_search`.  Returns each
    metric's maximum and the numbers of triangles run (``triangles``, ``lit_triangles``)."""
    from .triangles import random_triangles, extreme_triangles
    rng = np.random.default_rng(seed)
    tm = cfg.theta_max_deg
    seeds = [random_triangles(n_random // 2, tm, seed + 1),
             random_triangles(n_random - n_random // 2, tm, seed + 2, spread="wide")]
    base = []
    eq = extreme_triangles(tm)["equilateral_theta_max"][0]
    base.append(eq)
    ez, ex_ = np.array([0, 0, 1.0]), np.array([1.0, 0, 0])
    from .triangles import rotate_towards
    for f in np.linspace(0.0, 1.0, 9):
        b = rotate_towards(ez[None], ex_[None], math.radians(tm) * (1 - 1e-9))[0]
        # C at theta_max from A, angle to B in [0, 60 deg]-ish so BC <= theta_max
        d = np.array([math.cos(f * math.pi / 3), math.sin(f * math.pi / 3), 0.0])
        c = rotate_towards(ez[None], d[None], math.radians(tm) * (1 - 1e-9))[0]
        base.append(np.stack([ez, b, c]))
    base = np.array(base)
    rot = _rotations(rng, 64 * len(base))
    seeds.append(np.einsum("nij,nkj->nki", rot, np.repeat(base, 64, axis=0)))
    tris = np.concatenate(seeds)
    tris = tris[_in_range(cfg, tris)]
    total = len(tris)
    best = {}
    worst_tris = {}

    def absorb(t, keys=None):
        sc, _ = _tri_scores(cfg, t)
        for k, v in sc.items():
            if keys is not None and k not in keys:
                continue
            per = v.max(axis=-1)
            order = np.argsort(-per)[:pop]
            cand = np.concatenate([worst_tris.get(k, np.empty((0, 3, 3))), t[order]])
            cper = np.concatenate([best.get(k + "_all", np.empty(0)), per[order]])
            keep = np.argsort(-cper)[:pop]
            worst_tris[k], best[k + "_all"] = cand[keep], cper[keep]

    absorb(tris)
    scale = math.radians(min(tm, 10.0)) * 0.05
    for r in range(rounds):
        kids = []
        for k in ("angle_deg", "len_pos", "len_neg", "normal_ulp"):
            par = worst_tris[k]
            m = len(par) * 4
            t = np.repeat(par, 4, axis=0)
            if r % 3 == 0:                               # a whole rotation: other roundings
                t = np.einsum("nij,nkj->nki", _rotations(rng, m), t)
            elif r % 3 == 1:                             # worst point onto a diagonal
                t = _to_diagonal(cfg, t, k, rng)
            t = t + rng.normal(size=t.shape) * scale / (1 + r)
            t /= np.linalg.norm(t, axis=-1, keepdims=True)
            kids.append(t[_in_range(cfg, t)])
        kids = np.concatenate(kids)
        total += len(kids)
        absorb(kids)
    # focus: the angle alone (its worst case needs many roundings aligned at once): a hill
    # climb of the worst angle triangles, every kid jittered at its own log-uniform scale
    # from a tenth of an ulp of normal to the first round's scale, every third round with its
    # worst point turned onto a diagonal first
    un = cfg.derived.formats["normal"].ulp
    for r in range(focus_rounds):
        t = np.repeat(worst_tris["angle_deg"], 4, axis=0)
        if r % 3 == 0:
            t = _to_diagonal(cfg, t, "angle_deg", rng)
        jit = np.exp(rng.uniform(math.log(un / 10), math.log(max(scale, un)), (len(t), 1, 1)))
        t = t + rng.normal(size=t.shape) * jit
        t /= np.linalg.norm(t, axis=-1, keepdims=True)
        t = t[_in_range(cfg, t)]
        total += len(t)
        absorb(t, ("angle_deg",))
    out = {k: float(best[k + "_all"][0]) for k in ("angle_deg", "normal_ulp")}
    out["length"] = float(max(best["len_pos_all"][0], best["len_neg_all"][0]))
    # shading: at the worst point of the worst triangles, the lights that expose its error
    lit = _lit_search(cfg, worst_tris, rng)
    out["diffuse_lsb"], out["specular_lsb"] = lit["diffuse_lsb"], lit["specular_lsb"]
    out["triangles"] = int(total)
    out["lit_triangles"] = lit["triangles"]
    out["seed"] = seed
    return out


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _lit_search(cfg: Config, worst_tris: dict, rng) -> dict:
    """Lights that expose the normal error ``d = N_model - N`` at the worst lattice point
    of the worst triangles: specular with ``H`` along ``N`` (the length error, ``n h^(n-1)``
    at h = 1) and at ``atan(1/sqrt(n-1))`` from it towards ``d`` (where ``n cos^(n-1) sin``
    peaks, the angle error), ``L = H``, ``I_l = 1``, ``k_s`` scanned below the saturation;
    diffuse with ``L`` at ``atan(|d_t| / d_r)`` from ``N`` (along ``d``) and head-on, ``k_a``
    scanned across output codes.  Returns the largest errors (LSB) and the triangles run."""
    from .api import Light, quantise_inputs, run_raw
    from .lattice import lattice_map
    from . import reference as ref
    valid = lattice_map(cfg.w)[3]
    so = 2.0 ** cfg.out_bits
    cand = np.concatenate([worst_tris["len_pos"][:12], worst_tris["len_neg"][:12],
                           worst_tris["angle_deg"][:12]])
    mn, ex, _ = _normal_metrics(cfg, cand)
    d = mn - ex
    rad = np.sum(d * ex, axis=-1)
    pt = np.argmax(np.linalg.norm(d, axis=-1) + np.abs(rad), axis=-1)
    i = np.arange(len(cand))
    N, dN, dr = ex[i, pt], d[i, pt], rad[i, pt]
    dt = dN - dr[:, None] * N
    tn = np.linalg.norm(dt, axis=-1)
    t = np.where(tn[:, None] > 0, dt / np.where(tn > 0, tn, 1)[:, None],
                 _unit(np.cross(N, [0.3, 0.5, 0.8])))
    n = cfg.spec_exp
    psi = math.atan(1 / math.sqrt(n - 1)) if n > 1 else math.pi / 4
    dirs = [N] + [_unit(N * math.cos(f * psi) + t * math.sin(f * psi))
                  for f in (0.5, 0.75, 1.0, 1.3)]
    dirs += [_unit(N * np.cos(a)[:, None] + t * np.sin(a)[:, None])
             for a in np.arctan2(tn, np.abs(dr) + 1e-300)[None, :] * np.array([[0.8], [1.0]])]
    un = cfg.derived.formats["normal"].ulp
    dirs += [_unit(N + rng.normal(size=N.shape) * un) for _ in range(2)]
    # k_s: coarse, and in steps of 1/16 LSB below 0.98 (the fraction of the output code);
    # k_a likewise in steps of 1/16 LSB with k_d = 0.8 (no saturation)
    fine = np.arange(32) / (16 * so)
    ks = np.concatenate([np.linspace(0.3, 1.0, 15), 0.98 - fine, 0.9 - fine])
    ka = np.resize(np.concatenate([0.1 + fine, 0.15 + fine]), len(ks))
    best = {"diffuse_lsb": 0.0, "specular_lsb": 0.0, "triangles": 0}
    for D in dirs:
        m = len(ks)
        T = np.repeat(cand, m, axis=0)
        Dd = np.repeat(D, m, axis=0)
        kk = np.tile(np.clip(ks, 0, 1), len(cand))
        light = Light(L=Dd, H=Dd, I_l=1.0, k_a=np.tile(ka, len(cand)), k_d=0.8, k_s=kk)
        raw = run_raw(quantise_inputs(T, cfg, light), cfg)
        exact = ref.lerp_normalise_block(T[:, 0], T[:, 1], T[:, 2], cfg.w) if cfg.arch == "lerp" \
            else ref.normal_block(T[:, 0], T[:, 1], T[:, 2], cfg.w)
        d_ref, s_ref = ref.shade_light(exact, light, cfg.spec_exp, cfg.out_bits)
        de = np.abs(raw.diffuse[:, valid] - d_ref[:, valid] * so).max()
        se = np.abs(raw.specular[:, valid] - s_ref[:, valid] * so).max()
        best["diffuse_lsb"] = max(best["diffuse_lsb"], float(de))
        best["specular_lsb"] = max(best["specular_lsb"], float(se))
        best["triangles"] += len(T)
    return best


def bound_vs_measured(cfg: Config, rounds: int = 8, seed: int = 7, n: int = NSUB,
                      focus_rounds: int = 0) -> dict:
    """The proven bound beside the worst measured error, per metric: ``{metric: {"bound",
    "sample_max", "ratio"}}`` plus ``"bound_method"``, ``"bound_seconds"`` and ``"sample"``
    (how the sample was drawn: :func:`worst_measured`, its triangles and seed), ready for a
    sidecar or ``error --json`` that keeps the two apart."""
    b = tight_bound(cfg, n)
    m = worst_measured(cfg, rounds=rounds, seed=seed, focus_rounds=focus_rounds)
    out = {k: {"bound": b[k], "sample_max": m[k], "ratio": b[k] / m[k] if m[k] > 0 else math.inf}
           for k in ("angle_deg", "length", "normal_ulp", "diffuse_lsb", "specular_lsb")}
    out["bound_method"] = b["method"]
    out["bound_seconds"] = b["seconds"]
    out["sample"] = {"method": "model.tight_bound.worst_measured: seeded targeted search "
                               "(random, equilateral and isosceles triangles at theta_max, "
                               f"{rounds} rounds of hill climbing, {focus_rounds} more of "
                               "the angle alone, lights along the error)",
                     "triangles": m["triangles"], "lit_triangles": m["lit_triangles"],
                     "seed": seed}
    return out
