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
shade      s(2, Fs)  (only if ``shade_frac`` != 0)      N, L, H and N.L, N.H of the shading
                                                        datapath, Fs = ``Derived.shade_frac``
lightk     u(1, O + 4)  (``shade_products=triangle``)   I_l k_a, I_l k_d, I_l k_s, rounded once
                                                        per triangle (< 1/32 LSB each)
pidx       u(0, k)   (``spec_table`` = k > 0)           table index (N.H - lo) 2^r, clipped
ptab       u(1, O + 1)   (``spec_table`` = k > 0)       table entry ~ (N.H)^n, 1.0 exact
=========  ===========================================  ======================================

Shading options (all off by default, i.e. today's datapath): ``shade_frac`` narrows the dot
products (rule for ``-1``: ``Fs = min(F, O + 2 + ceil(log2 n))``: the dot rounding, amplified
by at most ``2n`` through the power, stays near a quarter LSB); ``shade_products=triangle``
forms ``I_l k`` once per triangle, rounded into ``lightk``; ``spec_table = k`` replaces the
square-and-multiply power by a ``2^k``-entry table (block RAM) indexed by the quantised N.H
(see :class:`SpecTable`).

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
           "flag_threshold", "FLAG_UNIT_TOL",
           "VARS", "FITS", "ARCHS", "ROUNDINGS", "OVERFLOWS", "W_CHOICES", "MAX_PIPELINE"]
__all__ += ["SpecTable", "SHADE_PRODUCTS", "SPEC_TABLE_BITS", "DSP_CELLS"]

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
#: where I_l k_a, I_l k_d, I_l k_s are formed: in every shade unit (exact) or once per triangle
SHADE_PRODUCTS = ("point", "triangle")
#: index bits of the specular power table (0 = square-and-multiply)
SPEC_TABLE_BITS = (4, 14)
#: how the netlist builds a multiplier at pipeline = 4 (``rtl.dsp``): ``generic`` (registered
#: ``*``: what Amaranth's simulator runs, and what a target whose synthesis packs DSP registers,
#: Nexus, wants) or ``ecp5`` (an instantiated Lattice MULT18X18D with its input, pipeline and
#: output registers: yosys's synth_ecp5 packs none).  The arithmetic is the same.
DSP_CELLS = ("generic", "ecp5")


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


#: JSON value kinds of the field types :meth:`Config.from_dict` checks (other types: unchecked)
_JSON_KINDS = {"int": ("an integer", lambda v: isinstance(v, (int, np.integer))
                       and not isinstance(v, (bool, np.bool_))),
               "float": ("a number", lambda v: isinstance(v, (int, float, np.integer, np.floating))
                         and not isinstance(v, (bool, np.bool_))),
               "str": ("a string", lambda v: isinstance(v, str)),
               "bool": ("true or false", lambda v: isinstance(v, (bool, np.bool_)))}


def _check_json_types(cls, d: dict) -> dict:
    """Each value of ``d`` has its field's declared kind (``{"w": 9.0}``: w must be an
    integer), else a :class:`ConfigError` naming the field, the value and its JSON type.
    Returns ``d`` with numpy scalars made Python ``int``/``float``."""
    d = {k: (int(v) if isinstance(v, np.integer) else float(v) if isinstance(v, np.floating)
             else v) for k, v in d.items()}
    for f in dataclasses.fields(cls):
        if f.name not in d:
            continue
        t = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", "")
        kind = _JSON_KINDS.get(t)
        v = d[f.name]
        if kind and not kind[1](v):
            jt = {bool: "boolean", int: "integer", float: "number", str: "string", list: "array",
                  dict: "object", type(None): "null"}.get(type(v), type(v).__name__)
            raise ConfigError(f"configuration field {f.name!r} must be {kind[0]}, not {v!r} "
                              f"(a JSON {jt})")
    return d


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
    - ``row_units``: R, 1..31, the basic-block units of the streaming processor
      (``rtl.stream.StreamProcessor``), time-shared over the ``3w + 4`` basic-block evaluations
      of a triangle (31 at w = 9) by the static schedule of :mod:`model.schedule`; 31 = one
      unit per evaluation (the fully parallel reading).  The arithmetic does not depend on it.
    - ``shade_frac``: fraction bits Fs of the shading datapath (N, L, H, N.L, N.H):
      0 = ``normal_frac`` (full width, the default), -1 = the rule
      ``min(F, O + 2 + ceil(log2 spec_exp))``, or 4..``normal_frac``.
    - ``shade_products``: ``point`` (I_l k formed exactly in every shade unit, the default) or
      ``triangle`` (once per triangle, rounded into format ``lightk``; the shade unit takes
      the three products).
    - ``spec_table``: 0 (specular power by square-and-multiply, the default) or k in 4..14:
      ``max(0, N.H)^n`` from a ``2^k``-entry table indexed by the quantised N.H.
    - ``carry_bits``: 0, or k: at ``pipeline = 4`` every adder wider than k + 1 bits (W bits)
      takes the fewest registered stages whose results, carry included, are at most k + 1
      bits: ceil((W - 1) / k) stages, each the next bits and the carry of the stage before
      (:func:`rtl.fixed.carry_split`); latency grows, bits do not change.
    - ``delay_ram``: 0 (every pipeline delay line in flip-flops, the default), or k in 2..64:
      every stretch of a delay line between two taps that is at least k clocks long goes
      through 16-deep LUT RAM (write, then an asynchronous read 1..16 clocks later, then a
      flip-flop; longer stretches in several such stages; :meth:`rtl.fixed.AmaranthBackend.finish`):
      ECP5 ``DPR16X4`` hold 64 bit-clocks in about 3 slices where flip-flops take 32.  Neither
      the bits nor the latency change.
    - ``delay_ebr``: 0 (off, the default), or k in 3..513: every stretch of a delay line whose
      block-RAM part (the stretch less the tap's own flip-flop, and less a first flip-flop
      where it starts at the line's origin) is k..513 clocks goes through block RAM instead
      (checked before ``delay_ram``): the stretches of one length in one block, a 512-entry
      RAM of their words side by side (ECP5: ``ceil(bits / 36)`` DP16KD in the 512 x 36
      form with the output register, :func:`rtl.ebr.fifo_ram`) written every clock and read
      ``length - 2`` entries behind.  Neither the bits nor the latency change.
    - ``dsp``: the multipliers of the netlist at ``pipeline = 4`` (:data:`DSP_CELLS`):
      ``generic`` or ``ecp5`` (instantiated MULT18X18D; the Verilog then needs the cell's
      model to simulate, which ``chebyshade verilog`` writes beside it).  Amaranth's
      simulator always runs the generic twin; the bits and the latency are the same.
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
    row_units: int = 31
    shade_frac: int = 0
    shade_products: str = "point"
    spec_table: int = 0
    dsp: str = "generic"
    carry_bits: int = 0
    delay_ram: int = 0
    delay_ebr: int = 0

    FIELDS = {
        "w": W_CHOICES, "theta_max_deg": (0.5, 90.0), "form": FORMS, "var": VARS, "fit": FITS,
        "deg_cos": (1, 6), "deg_recip": (1, 6), "deg_dich": (1, 6),
        "normal_frac": (6, 28), "coef_frac": (6, 32), "guard": (0, 8), "out_bits": (1, 16),
        "rounding": ROUNDINGS, "overflow": OVERFLOWS, "spec_exp": (1, 256),
        "pipeline": (0, MAX_PIPELINE), "arch": ARCHS, "deg_rsqrt": (1, 6), "newton": (0, 2),
        "shade_frac": (-1, 28), "shade_products": SHADE_PRODUCTS, "spec_table": (0, SPEC_TABLE_BITS[1]),
        "dsp": DSP_CELLS, "carry_bits": (0, 48), "delay_ram": (0, 64),
        "delay_ebr": (0, 513),
    }
    FIELDS["row_units"] = (1, 31)

    def __post_init__(self):
        for f in dataclasses.fields(self):
            if f.name == "name":
                if not isinstance(self.name, str) or not self.name:
                    raise ConfigError(f"name must be a non-empty string, not {self.name!r}")
                continue
            v = getattr(self, f.name)
            if isinstance(v, (np.integer, np.floating)):       # numpy scalars -> JSON-able
                v = v.item()
                object.__setattr__(self, f.name, v)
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
        self._check_shading()
        if self.dsp != "generic" and self.pipeline != MAX_PIPELINE:
            raise ConfigError(f"dsp={self.dsp!r} (instantiated DSP cells) needs pipeline="
                              f"{MAX_PIPELINE} (the DSP-speed level), not pipeline={self.pipeline}")
        if self.carry_bits and self.pipeline != MAX_PIPELINE:
            raise ConfigError(f"carry_bits={self.carry_bits} (adders split into stages of at most k + 1 bits) "
                              f"needs pipeline={MAX_PIPELINE}, not pipeline={self.pipeline}")
        if self.delay_ram == 1:
            raise ConfigError("delay_ram must be 0 (flip-flops) or an integer in [2, 64] (the "
                              "shortest delay stretch put in LUT RAM: a RAM write, a read and "
                              "a flip-flop take 2 clocks at least), not 1")
        if self.delay_ebr in (1, 2):
            raise ConfigError(f"delay_ebr must be 0 (off) or an integer in [3, 513] (the shortest "
                              f"block-RAM stretch: a write, the read latch and the output "
                              f"register take 3 clocks), not {self.delay_ebr}")
        # width validation: build the derived formats and dry-run the exact widths
        self.derived.check_words()

    def _check_shading(self):
        """The shading options' ranges that depend on other fields (messages name them)."""
        F, O = self.normal_frac, self.out_bits
        if self.shade_frac != 0 and self.shade_frac != -1 and not (4 <= self.shade_frac <= F):
            raise ConfigError(f"shade_frac must be 0 (= normal_frac), -1 (the rule min(F, O + 2 + "
                              f"ceil(log2 spec_exp))) or an integer in [4, normal_frac={F}], not "
                              f"{self.shade_frac!r}")
        if self.spec_table != 0:
            lo, hi = SPEC_TABLE_BITS
            if not (lo <= self.spec_table <= hi):
                raise ConfigError(f"spec_table must be 0 (square-and-multiply) or an integer in "
                                  f"[{lo}, {hi}] (index bits), not {self.spec_table!r}")
            fs = _shade_frac(self)
            r = _spec_range(self.spec_exp, O)
            if self.spec_table + r > fs:
                raise ConfigError(f"spec_table={self.spec_table}: the index needs {self.spec_table + r}"
                                  f" fraction bits of N.H (k + r, r = {r} for spec_exp={self.spec_exp},"
                                  f" out_bits={O}) but the shading datapath has {fs} (shade_frac); "
                                  f"use spec_table <= {fs - r}")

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
        return cls(**_check_json_types(cls, d))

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

    def input_rule(self) -> dict:
        """How real values become the processor's input words, and how its output words
        saturate (for the sidecar; :func:`model.api.quantise_inputs` implements the inputs).

        Inputs, per format: ``raw = clip(floor(v * 2^frac + 1/2), min_raw, max_raw)``, i.e.
        round half-up (ties towards +inf: -0.5 ulp -> 0, +0.5 ulp -> 1) then saturate to the
        format's range, whatever the configuration's internal ``rounding``/``overflow``.
        Outputs: ``diffuse`` and ``specular`` saturate at the top code ``2^O - 1`` (value
        ``1 - 2^-O``) and at 0.  Returns ``{"inputs": {fmt: rule}, "outputs": rule,
        "internal": {...}, "text": str}``."""
        fm = self.derived.formats

        def rule(name, ports, accepts):
            f = fm[name]
            return {"ports": ports, "format": name, "fmt": f.to_json(), "rounding": "half_up",
                    "overflow": "saturate", "min_raw": f.min_raw, "max_raw": f.max_raw,
                    "formula": f"raw = clip(floor(v * 2^{f.frac_bits} + 1/2), {f.min_raw}, "
                               f"{f.max_raw}); value = raw * 2^-{f.frac_bits}",
                    "accepts": accepts}

        out = fm["out"]
        outputs = {"ports": ["o_diffuse", "o_specular"], "format": "out", "fmt": out.to_json(),
                   "overflow": "saturate", "top_code": out.max_raw, "top_value": out.max_value,
                   "formula": f"raw = clip(result, 0, {out.max_raw}) after the configured "
                              f"rounding ({self.rounding}) of the exact result; 1.0 gives the "
                              f"top code {out.max_raw}"}
        inputs = {
            "normal": rule("normal", ["i_na", "i_nb", "i_nc", "i_l", "i_h"],
                           "unit vectors (vertex normals, L, H), components in [-1, 1]"),
            "light": rule("light", ["i_il", "i_ka", "i_kd", "i_ks"],
                          "I_l, k_a, k_d, k_s in [0, 1]")}
        fn, fl = fm["normal"], fm["light"]
        text = (f"Inputs are rounded half-up (add half an ulp, then floor; ties go up) and "
                f"saturated: normals, L and H into {fn} (raw = clip(floor(v 2^{fn.frac_bits} "
                f"+ 1/2), {fn.min_raw}, {fn.max_raw})), I_l, k_a, k_d, k_s into {fl} (raw = "
                f"clip(floor(v 2^{fl.frac_bits} + 1/2), {fl.min_raw}, {fl.max_raw})).  Diffuse "
                f"and specular saturate at the top code {out.max_raw} (= 1 - 2^-{out.frac_bits}) "
                f"and at 0.  Internal signals use rounding={self.rounding!r}, "
                f"overflow={self.overflow!r}.")
        return {"inputs": inputs, "outputs": outputs,
                "internal": {"rounding": self.rounding, "overflow": self.overflow},
                "text": text}


#: length tolerance of the float inputs that the flag's guarantee covers: vertex normals
#: normalised in float64 (|len - 1| ~ 1e-16) are well inside it
FLAG_UNIT_TOL = 1e-9


def flag_threshold(normal_frac: int, coef_frac: int, theta_max_deg: float,
                   rounding: str = "half_up") -> dict:
    """The out-of-range flag's threshold and its guarantee (one width rule, used by
    :class:`Derived`).

    Hardware: ``x_raw = quant(A_q . B_q)`` into ``x = s(2, C)`` (``floor`` or ``half_up``
    as configured), flag ``= x_raw < x_min_raw``, for ``A_q``, ``B_q`` the inputs rounded
    half-up into ``normal = s(2, F)`` (per component ``|e| <= u/2``, ``u = 2^-F``).

    Error of the exact product for float inputs ``a``, ``b`` of length within
    ``delta = FLAG_UNIT_TOL`` of 1 against ``cos(theta)`` of their directions:
    ``|A_q.B_q - cos(theta)| <= Delta = sqrt(3)(1 + delta) u + 3u^2/4 + 2 delta + delta^2``
    (``|a.e_b| <= |a|_1 u/2 <= sqrt(3)|a| u/2``, ``|e_a.e_b| <= 3u^2/4``).

    - No false alarm: ``x_min_raw = floor((cos(theta_max) - Delta) 2^C)`` (less 1e-6 raw
      for the float evaluation).  For ``theta <= theta_max`` the product is at least
      ``cos(theta_max) - Delta`` and both roundings are monotone, so ``x_raw >= x_min_raw``.
    - Guaranteed flag: ``x_raw <= floor(V 2^C + h)`` with ``V = cos(theta) + Delta`` and
      ``h = 1/2`` (half_up) or 0 (floor), which is below ``x_min_raw`` once
      ``cos(theta) < X_on = (x_min_raw - h) 2^-C - Delta``: ``on_deg = acos(X_on)`` (180
      if ``X_on <= -1``), ``eps_deg = on_deg - theta_max``.

    Limit (tested): the two sides differ by at most ``d = 2 Delta + (1 + h) 2^-C`` (plus the
    1e-6 raw), so by the mean value theorem ``eps <= min(d / sin(theta_max),
    acos(1 - d))`` radians.  At F = C = 16: 0.0044 deg at theta_max = 90 deg, 0.05 deg at
    5 deg; the length error of the rounded inputs (``sqrt(3) u`` in ``A.B``) dominates, and
    divided by ``sin(theta_max)`` it makes small ``theta_max`` at few bits coarse (F = 10:
    2.2 deg at 5 deg).  Returns ``{"x_min_raw", "on_deg", "eps_deg", "delta", "h"}``.
    """
    u = 2.0 ** -normal_frac
    dl = FLAG_UNIT_TOL
    delta = math.sqrt(3) * (1 + dl) * u + 0.75 * u * u + 2 * dl + dl * dl
    scale = 2.0 ** coef_frac
    cmax = math.cos(math.radians(theta_max_deg))
    x_min_raw = math.floor((cmax - delta) * scale - 1e-6)
    h = 0.5 if rounding == "half_up" else 0.0
    x_on = (x_min_raw - h) / scale - delta
    on = 180.0 if x_on <= -1 else math.degrees(math.acos(x_on))
    # nudge up by far less than any angle a test can resolve: cos(on) < X_on strictly
    on = min(180.0, on + 1e-9)
    return {"x_min_raw": x_min_raw, "on_deg": on, "eps_deg": on - theta_max_deg,
            "delta": delta, "h": h}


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
        self._shading_formats(f)
        self.formats = f
        #: cos(theta) threshold: the out-of-range flag is ``x_raw < x_min_raw``, compared
        #: only on pairs of processor inputs (:func:`flag_threshold`, ``blocks.cos_theta``).
        #: ``flag_eps_deg`` (epsilon): the flag is 0 for every pair up to theta_max and 1
        #: for every pair from ``flag_on_deg = theta_max + epsilon`` on.
        ft = flag_threshold(F, C, cfg.theta_max_deg, cfg.rounding)
        self.x_min_raw = ft["x_min_raw"]
        self.flag_eps_deg = ft["eps_deg"]
        self.flag_on_deg = ft["on_deg"]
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

    # --- shading options (Config.shade_frac, shade_products, spec_table) -----------------
    def _shading_formats(self, f: dict):
        """Formats of the shading options (none when every option is off)."""
        cfg, O = self.cfg, self.cfg.out_bits
        #: fraction bits of the shading datapath (N, L, H and the dot products)
        self.shade_frac = _shade_frac(cfg)
        if cfg.shade_frac != 0:
            f["shade"] = Fmt(True, 2, self.shade_frac)
        if cfg.shade_products == "triangle":
            f["lightk"] = Fmt(False, 1, O + 4)
        self.spec_table = None
        if cfg.spec_table:
            self.spec_table = SpecTable.build(cfg.spec_exp, cfg.spec_table, O, cfg.rounding)
            f["pidx"] = self.spec_table.index_fmt
            f["ptab"] = self.spec_table.fmt

    def to_json(self) -> dict:
        return {"formats": {k: v.to_json() for k, v in self.formats.items()},
                "x_min_raw": self.x_min_raw,
                "flag_eps_deg": self.flag_eps_deg, "flag_on_deg": self.flag_on_deg,
                "polys": {k: p.to_json() for k, p in self.polys.items()}}


def _shade_frac(cfg) -> int:
    """Fraction bits Fs of the shading datapath: ``normal_frac`` (shade_frac = 0), the rule
    ``min(F, O + 2 + ceil(log2 n))`` (shade_frac = -1), else ``shade_frac``."""
    if cfg.shade_frac == 0:
        return cfg.normal_frac
    if cfg.shade_frac == -1:
        return min(cfg.normal_frac, cfg.out_bits + 2 + math.ceil(math.log2(cfg.spec_exp)))
    return cfg.shade_frac


def _spec_range(n: int, out_bits: int) -> int:
    """r of the specular table's range ``[1 - 2^-r, 1]``: the largest r >= 0 with
    ``(1 - 2^-r)^n <= 2^-(O+2)`` (below the range the power is under a quarter LSB; r = 0,
    the whole of [0, 1], when no such r exists, e.g. n = 1)."""
    r = 0
    while (1 - 2.0 ** -(r + 1)) ** n <= 2.0 ** -(out_bits + 2):
        r += 1
    return r


@dataclass(frozen=True)
class SpecTable:
    """The specular power table (``Config.spec_table = k``): ``2^k`` entries for ``h = N.H``
    on the grid ``g_i = lo + i step``, ``step = 2^-(k+r)``, ``lo = 1 - (2^k - 1) step``, so
    the top entry sits at exactly h = 1 and entry 0 just above ``1 - 2^-r``
    (:func:`_spec_range`: below that the power is under a quarter LSB).

    Index: ``i = quant((max(0, N.H) - lo) 2^r)`` into ``index_fmt = u(0, k)`` with the
    configuration's rounding and *saturation* (below ``lo`` -> 0, above 1 -> 2^k - 1), so
    entry ``i`` stands for ``h`` in ``[g_i - step/2, g_i + step/2)`` (``half_up``) or
    ``[g_i, g_i + step)`` (``floor``); entry 0 also covers every h below and the top entry
    everything above.  Each entry is the minimax constant of ``h^n`` over its bin (clipped
    to [0, 1]), ``(lo^n + hi^n) / 2``, rounded half-up into ``fmt = u(1, O + 1)``, except the
    top entry: exactly 1.0, so that a head-on highlight reaches the top output code (its
    error, ``1 - (1 - step/2)^n``, is no larger than a full bin's ``n step / 2``).
    ``max_err`` bounds ``|entry - h^n|`` over every bin (for h in [0, 1]).  One read per
    lookup: a ROM of ``2^k x (O + 2)`` bits (block RAM; k = 10, O = 8: 10,240 bits, one
    18-kbit ECP5 EBR as 1024 x 18)."""

    n: int
    k: int
    r: int
    rounding: str
    values: tuple          # real entry values (before rounding into fmt)
    fmt: Fmt
    index_fmt: Fmt
    max_err: float

    @property
    def step(self) -> float:
        return 2.0 ** -(self.k + self.r)

    @property
    def lo(self) -> float:
        """``h`` of entry 0 (the index's offset)."""
        return 1.0 - ((1 << self.k) - 1) * self.step

    @property
    def lo_raw(self) -> int:
        """``lo`` as a raw integer with ``k + r`` fraction bits."""
        return (1 << (self.k + self.r)) - (1 << self.k) + 1

    @property
    def entries(self) -> int:
        return 1 << self.k

    @property
    def bits(self) -> int:
        return self.entries * self.fmt.width

    @property
    def raw(self) -> tuple:
        return tuple(self.fmt.represent(v) for v in self.values)

    def fn(self, idx_value):
        """The exact function the table stands for, of the index's real value
        ``(h - lo) 2^r``."""
        h = self.lo + np.asarray(idx_value) * 2.0 ** -self.r
        return np.maximum(0.0, np.minimum(1.0, h)) ** self.n

    @classmethod
    def build(cls, n: int, k: int, out_bits: int, rounding: str = "half_up") -> "SpecTable":
        r = _spec_range(n, out_bits)
        step = 2.0 ** -(k + r)
        lo0 = 1.0 - ((1 << k) - 1) * step
        g = lo0 + np.arange(1 << k, dtype=np.float64) * step
        off = 0.5 if rounding == "half_up" else 0.0
        lo = np.clip(g - off * step, 0.0, 1.0)
        hi = np.clip(g + (1 - off) * step, 0.0, 1.0)
        lo[0] = 0.0
        hi[-1] = 1.0
        vals = (lo ** n + hi ** n) / 2
        vals[-1] = 1.0
        fmt = Fmt(False, 1, out_bits + 1)
        raw = np.array([fmt.represent(v) for v in vals], dtype=np.float64) * fmt.ulp
        err = float(np.max(np.maximum(np.abs(raw - lo ** n), np.abs(raw - hi ** n))))
        return cls(n, k, r, rounding, tuple(float(v) for v in vals), fmt, Fmt(False, 0, k), err)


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
# The default's normals built to place and route on one LFE5U-85F (156 MULT18X18D): the
# streaming processor with one basic-block unit (R = 1, II = 31 clocks per triangle), DSP
# speed with instantiated MULT18X18D, and the cheap shading of README "Shading options"
# (shading datapath by the rule, I_l k once per triangle, specular power from a 2^12 table):
# 8 DSPs per shade unit instead of 17; adders split into stages of at most 14 result bits
# and delay-line stretches of 5 clocks or more in LUT RAM (delay_ram = 4).  Delay lines in
# block RAM (delay_ebr = 4: the main job's 61 DP16KD become 143 of the device's 208) made
# the basic block alone 206.9-219.3 MHz at nextpnr seeds 1-5, but the whole processor so
# built did not finish routing in 51 min, while with LUT RAM it routed at 127.6 MHz (the
# twelfth design; the sixteenth, the main job now, 161.2 MHz; README), so the preset keeps
# delay_ebr = 0.
# `--set row_units=31` is the fully parallel streaming processor; the `default` preset is
# the one-triangle-per-clock reading.
PRESETS["fpga"] = dict(PRESETS["default"], name="fpga", pipeline=4, dsp="ecp5", row_units=1,
                       shade_frac=-1, shade_products="triangle", spec_table=12, carry_bits=13,
                       delay_ram=4)


def preset(name: str) -> Config:
    """The named preset configuration (``paper``, ``default`` or ``fpga``)."""
    if name not in PRESETS:
        raise ConfigError(f"unknown preset {name!r}; known presets: {sorted(PRESETS)}")
    return Config(**PRESETS[name])
