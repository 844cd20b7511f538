"""Amaranth components of the processor's blocks (DESIGN §3), one per function of
:mod:`model.blocks`, each built by running that very function on
:class:`rtl.fixed.AmaranthBackend`: the RTL is structurally the model.

Every component takes the configuration and nothing else (``Nk`` also its point index ``k``),
and has

- ``i_valid`` / ``o_valid``: ``o_valid`` is ``i_valid`` delayed by :attr:`latency` cycles; a new
  input is accepted every clock (the pipelines never stall);
- data ports of packed raw fixed-point words: element ``k`` of a port at bits
  ``[k*W, (k+1)*W)``, elements in C order of the shape given in :attr:`elements` (vectors
  ``[x, y, z]``, normals of a row ``[t][xyz]``, of a block ``[j][i][xyz]``); signed elements
  are two's complement.  Widths and formats come from ``cfg.derived.formats``;
- :attr:`latency`: cycles from ``i_valid`` to ``o_valid`` (0 when ``cfg.pipeline == 0``);
  all outputs of one input appear in the same cycle;
- :meth:`model`: the fast model of the same block (the same :mod:`model.blocks` function on
  numpy integers) on batches of raw port values, for checking the hardware against.

Outputs are defined for every input word (normals need not be unit: results saturate or
wrap as the configuration says); ``o_flag`` marks rows wider than ``theta_max``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from amaranth.hdl import Module
from amaranth.lib import wiring
from amaranth.lib.wiring import In, Out

from ..model import blocks as mb
from ..model.config import Config
from ..model.fixed import Fmt, IntBackend

from .fixed import AmaranthBackend, AVal

__all__ = ["Elements", "CosPhi", "Recip", "Cheb", "N2", "Nk", "BasicBlock", "Dichotomy",
           "MatrixBlock", "NormalBlock", "Shade", "Processor", "Normalise", "LerpRow",
           "LerpBlock", "BLOCKS"]


@dataclass(frozen=True)
class Elements:
    """What a data port carries: ``shape`` elements of format ``fmt``, packed in C order,
    element ``k`` at bits ``[k*fmt.width, (k+1)*fmt.width)``."""

    fmt: Fmt
    shape: tuple

    @property
    def count(self) -> int:
        return int(np.prod(self.shape)) if self.shape else 1

    @property
    def width(self) -> int:
        return self.count * self.fmt.width


class _Block(wiring.Component):
    """Common machinery: ports from the formats, one build, latency, software model."""

    #: the processor architectures (``cfg.arch``) the block belongs to
    ARCHS = ("cheb",)

    def __init__(self, *, cfg: Config):
        if not isinstance(cfg, Config):
            self._MustUse__silence = True     # a failed construction is not an unused design
            raise TypeError(f"cfg must be a model.Config, not {cfg!r}")
        arch = getattr(cfg, "arch", "cheb")
        if arch not in self.ARCHS:
            self._MustUse__silence = True
            raise ValueError(f"{type(self).__name__} is a block of arch {' or '.join(self.ARCHS)}"
                             f"; configuration {cfg.name!r} has arch {arch!r}")
        self._cfg = cfg
        ins = {name: Elements(fmt, tuple(shape)) for name, fmt, shape in self._inputs()}
        outs = self._dry_run(ins)
        if not outs:
            self._MustUse__silence = True
            raise ValueError(f"{type(self).__name__}: configuration {cfg.name!r} (form "
                             f"{cfg.form!r}) computes nothing in this block")
        self._elements = {**ins, **outs}
        sig = {"i_valid": In(1)}
        sig.update({n: In(e.width) for n, e in ins.items()})
        sig["o_valid"] = Out(1)
        sig.update({n: Out(e.width) for n, e in outs.items()})
        super().__init__(sig)
        self._module, self._latency = self._build()
        # built eagerly for `latency`; an unused component is reported by its own warning
        self._module._MustUse__silence = True

    # --- to be provided by each block ---------------------------------------------------
    def _inputs(self):
        """``[(port, Fmt, shape)]`` of the data inputs."""
        raise NotImplementedError

    def _datapath(self, be, **inputs) -> dict:
        """Run the model function on backend ``be``; ``{output port: value}``."""
        raise NotImplementedError

    # --- public ---------------------------------------------------------------------------
    @property
    def cfg(self) -> Config:
        return self._cfg

    @property
    def latency(self) -> int:
        """Clock cycles from an input (``i_valid``) to its outputs (``o_valid``)."""
        return self._latency

    @property
    def elements(self) -> dict:
        """``{port: Elements}`` for every data port (not ``i_valid``/``o_valid``)."""
        return dict(self._elements)

    @property
    def inputs(self) -> tuple:
        return tuple(n for n in self._elements if n.startswith("i_"))

    @property
    def outputs(self) -> tuple:
        return tuple(n for n in self._elements if n.startswith("o_"))

    def model(self, inputs: dict) -> dict:
        """The fast model of this block: ``inputs`` maps every input port to a raw int64
        array of shape ``(N, *shape)``; returns the same for every output port."""
        be = IntBackend(self._cfg.rounding, self._cfg.overflow)
        n = None
        vals = {}
        for name in self.inputs:
            e = self._elements[name]
            raw = np.asarray(inputs[name], dtype=np.int64)
            if raw.shape[1:] != e.shape:
                raise ValueError(f"input {name} must have shape (N, {e.shape}), not {raw.shape}")
            n = raw.shape[0]
            vals[name] = be.value(raw, e.fmt)
        res = self._datapath(be, **vals)
        return {k: np.broadcast_to(be.raw_of(v), (n,) + self._elements[k].shape).copy()
                for k, v in res.items()}

    def elaborate(self, platform):
        m, self._module = self._module, None
        if m is None:
            m, _ = self._build()
        return m

    # --- internals --------------------------------------------------------------------------
    def _dry_run(self, ins: dict) -> dict:
        be = IntBackend(self._cfg.rounding, self._cfg.overflow)
        vals = {n: be.value(np.zeros((2,) + e.shape, dtype=np.int64), e.fmt) for n, e in ins.items()}
        res = self._datapath(be, **vals)
        outs = {}
        for name, v in res.items():
            shape = np.shape(be.raw_of(v))
            if not shape or shape[0] != 2:
                raise AssertionError(f"{type(self).__name__}.{name}: model output of shape "
                                     f"{shape} has no batch axis")
            outs[name] = Elements(v.fmt, tuple(shape[1:]))
        return outs

    def _build(self):
        m = Module()
        be = AmaranthBackend(self._cfg, m)
        vals = {n: be.input(getattr(self, n), self._elements[n].fmt, self._elements[n].shape)
                for n in self.inputs}
        res = self._datapath(be, **vals)
        lat = max(v.lat for v in res.values())
        for name, v in res.items():
            e = self._elements[name]
            v = be.delay(v, lat)
            if v.raw.shape != e.shape:        # e.g. a constant output: broadcast it
                v = AVal(np.broadcast_to(v.raw, e.shape), v.fmt, v.lat)
            m.d.comb += getattr(self, name).eq(be.pack(v))
        m.d.comb += self.o_valid.eq(be.delay_valid(self.i_valid, lat))
        return m, lat

    def _cs_port(self):
        """The Chebyshev variable's port: ``i_c`` (var ``c``) or ``i_s`` (var ``s``)."""
        v = self._cfg.var
        return f"i_{v}", self._cfg.derived.formats[v]


def _f(cfg, name) -> Fmt:
    return cfg.derived.formats[name]


class CosPhi(_Block):
    """(13)/(14): ``c = cos(theta/(w-1))`` from ``cos(theta)``.

    var ``c``: ``i_x`` (format ``x``) -> ``o_c`` (``c``); var ``s``: ``i_u = 1 - x``
    (format ``u``) -> ``o_s = 1 - c`` (``s``).
    """

    def _inputs(self):
        return [("i_x", _f(self.cfg, "x"), ())] if self.cfg.var == "c" else \
            [("i_u", _f(self.cfg, "u"), ())]

    def _datapath(self, be, i_x=None, i_u=None):
        return {f"o_{self.cfg.var}": mb.cos_phi(be, self.cfg, i_x, i_u)}


class Recip(_Block):
    """(11): ``o_r ~ 1/U_{w-2}(c)`` (format ``r``) from ``i_c`` or ``i_s``."""

    def _inputs(self):
        return [self._cs_port() + ((),)]

    def _datapath(self, be, **ins):
        return {"o_r": mb.recip(be, self.cfg, ins[self._cs_port()[0]])}


class Cheb(_Block):
    """Chebyshev polynomial unit: from ``i_c`` or ``i_s``, ``o_u<j> = U_j(c)`` (format
    ``U<j>``) and ``o_t<j> = T_j(c)`` (``T<j>``) for the ``j`` the configuration's form uses
    (none for ``recurrence``)."""

    def _inputs(self):
        return [self._cs_port() + ((),)]

    def _datapath(self, be, **ins):
        U, T = mb.cheb(be, self.cfg, ins[self._cs_port()[0]])
        out = {f"o_u{j}": v for j, v in sorted(U.items()) if v is not None}
        out.update({f"o_t{j}": v for j, v in sorted(T.items()) if v is not None})
        return out


class N2(_Block):
    """(10)/(12): from ``i_a``, ``i_b`` (3 x ``normal``), ``i_x`` (``x``), ``i_c``/``i_s`` and
    ``i_r`` (``r``): ``o_n2`` = N_2 rounded to ``normal``, ``o_d`` = D (3 x ``D``) and, except
    for the orthogonal form, ``o_n2i`` = N_2 in the guarded ``n2`` format."""

    def _inputs(self):
        fn = _f(self.cfg, "normal")
        return [("i_a", fn, (3,)), ("i_b", fn, (3,)), ("i_x", _f(self.cfg, "x"), ()),
                self._cs_port() + ((),), ("i_r", _f(self.cfg, "r"), ())]

    def _datapath(self, be, i_a, i_b, i_x, i_r, **ins):
        n2i, n2o, d = mb.n2(be, self.cfg, i_a, i_b, i_x, ins[self._cs_port()[0]], i_r)
        out = {"o_n2": n2o, "o_d": d}
        if n2i is not None:
            out["o_n2i"] = n2i
        return out


class Nk(_Block):
    """N4-style multiply-add unit for point ``k`` (3 <= k <= w-1); output ``o_n`` (3 x
    ``normal``).  Inputs by form:

    - ``paper``: ``i_a`` (N_1), ``i_n2i`` (N_2, 3 x ``n2``), ``i_uh`` = U_{k-2} and, for
      k >= 4, ``i_ul`` = U_{k-3};  ``o_n = U_{k-2} N_2 - U_{k-3} N_1``;
    - ``orthogonal``: ``i_a``, ``i_d`` (D, 3 x ``D``), ``i_t`` = T_{k-1}, ``i_u`` = U_{k-2};
      ``o_n = T_{k-1} A + U_{k-2} D``;
    - ``recurrence``: ``i_a``, ``i_n2i``, ``i_c``/``i_s``; the serial chain (3) up to ``k``
      (the recurrence has no independent per-point unit).
    """

    def __init__(self, *, cfg: Config, k: int):
        if not isinstance(cfg, Config):
            self._MustUse__silence = True
            raise TypeError(f"cfg must be a model.Config, not {cfg!r}")
        if not isinstance(k, int) or isinstance(k, bool) or not 3 <= k <= cfg.w - 1:
            self._MustUse__silence = True
            raise ValueError(f"Nk point index k must be an integer in [3, {cfg.w - 1}] for "
                             f"w = {cfg.w}, not {k!r}")
        self._k = k
        super().__init__(cfg=cfg)

    @property
    def k(self) -> int:
        return self._k

    def _inputs(self):
        cfg, k = self.cfg, self._k
        fn = _f(cfg, "normal")
        if cfg.form == "paper":
            ins = [("i_a", fn, (3,)), ("i_n2i", _f(cfg, "n2"), (3,)),
                   ("i_uh", _f(cfg, f"U{k - 2}"), ())]
            if k >= 4:
                ins.append(("i_ul", _f(cfg, f"U{k - 3}"), ()))
            return ins
        if cfg.form == "orthogonal":
            return [("i_a", fn, (3,)), ("i_d", _f(cfg, "D"), (3,)),
                    ("i_t", _f(cfg, f"T{k - 1}"), ()), ("i_u", _f(cfg, f"U{k - 2}"), ())]
        return [("i_a", fn, (3,)), ("i_n2i", _f(cfg, "n2"), (3,)), self._cs_port() + ((),)]

    def _datapath(self, be, i_a, i_n2i=None, i_d=None, i_uh=None, i_ul=None, i_t=None,
                  i_u=None, **ins):
        cfg, k = self.cfg, self._k
        if cfg.form == "paper":
            U = {k - 2: i_uh, k - 3: i_ul}
            return {"o_n": mb.nk(be, cfg, k, U, {}, i_a, i_n2i, None)}
        if cfg.form == "orthogonal":
            return {"o_n": mb.nk(be, cfg, k, {k - 2: i_u}, {k - 1: i_t}, i_a, None, i_d)}
        outs = mb._recurrence(be, cfg, i_a, i_n2i, ins[self._cs_port()[0]])
        return {"o_n": outs[k]}


class BasicBlock(_Block):
    """BB: the ``w`` normals of an equal-angle row from its end normals.

    ``i_a``, ``i_b`` (3 x ``normal``) -> ``o_normals`` (w x 3 ``normal``, packed ``[t][xyz]``,
    ``N_1 = A`` ... ``N_w = B``), ``o_flag`` = ``A.B < cos(theta_max)``.
    """

    def _inputs(self):
        fn = _f(self.cfg, "normal")
        return [("i_a", fn, (3,)), ("i_b", fn, (3,))]

    def _datapath(self, be, i_a, i_b):
        normals, flag = mb.basic_block(be, self.cfg, i_a, i_b)
        return {"o_normals": normals, "o_flag": flag}


class Dichotomy(_Block):
    """Unit midpoint ``o_m`` (3 x ``normal``) of ``i_a``, ``i_b`` by the polynomial
    ``(A + B) g(A.B)``; ``o_flag`` = ``A.B < cos(theta_max)``."""

    def _inputs(self):
        fn = _f(self.cfg, "normal")
        return [("i_a", fn, (3,)), ("i_b", fn, (3,))]

    def _datapath(self, be, i_a, i_b):
        m, flag = mb.dichotomy(be, self.cfg, i_a, i_b)
        return {"o_m": m, "o_flag": flag}


class MatrixBlock(_Block):
    """MB: ``w x w`` normals from the corners ``i_tl``, ``i_tr``, ``i_bl``, ``i_br``
    (3 x ``normal`` each) -> ``o_normals`` (packed ``[j][i][xyz]``), ``o_flag`` (any of the
    ``w + 2`` rows out of range)."""

    def _inputs(self):
        fn = _f(self.cfg, "normal")
        return [(n, fn, (3,)) for n in ("i_tl", "i_tr", "i_bl", "i_br")]

    def _datapath(self, be, i_tl, i_tr, i_bl, i_br):
        normals, flag = mb.matrix_block(be, self.cfg, i_tl, i_tr, i_bl, i_br)
        return {"o_normals": normals, "o_flag": flag}


class NormalBlock(_Block):
    """BVN: the ``S x S`` normals of a triangle from ``i_na``, ``i_nb``, ``i_nc``
    -> ``o_normals`` (S x S x 3 ``normal``, ``[j][i][xyz]``, 0 outside the triangle) and
    ``o_flag`` (any row or edge out of range)."""

    def _inputs(self):
        fn = _f(self.cfg, "normal")
        return [(n, fn, (3,)) for n in ("i_na", "i_nb", "i_nc")]

    def _datapath(self, be, i_na, i_nb, i_nc):
        normals, flag = mb.normal_block(be, self.cfg, i_na, i_nb, i_nc)
        return {"o_normals": normals, "o_flag": flag}


class Normalise(_Block):
    """Baseline (``arch = lerp``) normalisation: ``i_p`` (3 x ``p``) -> ``o_n`` (3 x
    ``normal``) = ``p y`` with ``y ~ 1/|p|`` by the ``rsqrt`` polynomial and ``newton`` steps."""

    ARCHS = ("lerp",)

    def _inputs(self):
        return [("i_p", _f(self.cfg, "p"), (3,))]

    def _datapath(self, be, i_p):
        return {"o_n": mb.normalise(be, self.cfg, i_p)}


class LerpRow(_Block):
    """Baseline row unit (``arch = lerp``): ``i_a``, ``i_b`` -> ``o_normals`` (w x 3, ``[t][xyz]``)
    = normalised linear interpolation, ``o_flag`` as the basic block's."""

    ARCHS = ("lerp",)

    def _inputs(self):
        fn = _f(self.cfg, "normal")
        return [("i_a", fn, (3,)), ("i_b", fn, (3,))]

    def _datapath(self, be, i_a, i_b):
        normals, flag = mb.lerp_row(be, self.cfg, i_a, i_b)
        return {"o_normals": normals, "o_flag": flag}


class LerpBlock(_Block):
    """Baseline ``S x S`` block (``arch = lerp``): ``i_na``, ``i_nb``, ``i_nc`` ->
    ``o_normals`` (``[j][i][xyz]``, 0 outside the triangle), ``o_flag`` (an edge out of
    range)."""

    ARCHS = ("lerp",)

    def _inputs(self):
        fn = _f(self.cfg, "normal")
        return [(n, fn, (3,)) for n in ("i_na", "i_nb", "i_nc")]

    def _datapath(self, be, i_na, i_nb, i_nc):
        normals, flag = mb.lerp_block(be, self.cfg, i_na, i_nb, i_nc)
        return {"o_normals": normals, "o_flag": flag}


class Shade(_Block):
    """Phong/Blinn terms of one normal: ``i_n``, ``i_l``, ``i_h`` (3 x ``normal``), ``i_il``,
    ``i_ka``, ``i_kd``, ``i_ks`` (``light``) -> ``o_diffuse``, ``o_specular`` (``out``)."""

    ARCHS = ("cheb", "lerp")

    def _inputs(self):
        fn, fl = _f(self.cfg, "normal"), _f(self.cfg, "light")
        return [("i_n", fn, (3,)), ("i_l", fn, (3,)), ("i_h", fn, (3,))] + \
            [(n, fl, ()) for n in ("i_il", "i_ka", "i_kd", "i_ks")]

    def _datapath(self, be, i_n, i_l, i_h, i_il, i_ka, i_kd, i_ks):
        d, s = mb.shade(be, self.cfg, i_n, i_l, i_h, i_il, i_ka, i_kd, i_ks)
        return {"o_diffuse": d, "o_specular": s}


class Processor(_Block):
    """The shading processor (Fig. 3): one triangle per clock.

    Inputs: ``i_na``, ``i_nb``, ``i_nc`` (vertex normals), ``i_l``, ``i_h`` (light and
    half-way vectors), each 3 x ``normal`` packed ``[x, y, z]``; ``i_il``, ``i_ka``, ``i_kd``,
    ``i_ks`` (``light``).  Outputs: ``o_normals`` (S x S x 3 ``normal``, ``[j][i][xyz]``),
    ``o_diffuse``, ``o_specular`` (S x S ``out``, ``[j][i]``), 0 outside the triangle, and
    ``o_flag`` (an edge or row wider than ``theta_max``).  ``o_valid`` follows ``i_valid``
    after :attr:`latency` cycles.  With ``cfg.arch == "lerp"`` the normals come from the
    baseline (:class:`LerpBlock`) instead of the three matrix blocks; the ports are the same.
    """

    ARCHS = ("cheb", "lerp")

    def _inputs(self):
        fn, fl = _f(self.cfg, "normal"), _f(self.cfg, "light")
        return [(n, fn, (3,)) for n in ("i_na", "i_nb", "i_nc", "i_l", "i_h")] + \
            [(n, fl, ()) for n in ("i_il", "i_ka", "i_kd", "i_ks")]

    def _datapath(self, be, i_na, i_nb, i_nc, i_l, i_h, i_il, i_ka, i_kd, i_ks):
        nrm, dif, spc, flag = mb.processor(be, self.cfg, i_na, i_nb, i_nc, i_l, i_h,
                                           i_il, i_ka, i_kd, i_ks)
        return {"o_normals": nrm, "o_diffuse": dif, "o_specular": spc, "o_flag": flag}


#: CLI/test names of the blocks (the model function names).
BLOCKS = {"cos_phi": CosPhi, "recip": Recip, "cheb": Cheb, "n2": N2, "nk": Nk,
          "basic_block": BasicBlock, "dichotomy": Dichotomy, "matrix_block": MatrixBlock,
          "normal_block": NormalBlock, "shade": Shade, "processor": Processor,
          "normalise": Normalise, "lerp_row": LerpRow, "lerp_block": LerpBlock}
