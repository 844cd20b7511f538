"""Amaranth components of the processor's blocks (DESIGN §3), one per function of
:mod:`model.blocks`, each built by running that very function on
:class:`rtl.fixed.AmaranthBackend`: the RTL is structurally the model.

Every component takes the configuration and nothing else (``Nk`` also its point index ``k``;
:meth:`_Block.default` builds any block with its default arguments), and has

- ``i_valid`` / ``o_valid``: ``o_valid`` is ``i_valid`` delayed by :attr:`latency` cycles; a new
  input is accepted every clock (the pipelines never stall);
- data ports of packed raw fixed-point words, each described once by a :class:`Port`
  (:attr:`_Block.ports`): its element format (a name in ``cfg.derived.formats``), its named
  axes (``("j", "i", "xyz")``: element ``k`` in C order over the axes sits at bits
  ``[k*W, (k+1)*W)``; signed elements are two's complement), a machine-readable ``role``, a
  one-line doc and how stimulus for it is made.  Each declaration is checked against the
  datapath when the component is built (format and shape of every output), so the sidecar,
  the simulators and the synthesis lists, which all read :attr:`ports`, cannot drift from
  the hardware;
- :attr:`latency`: cycles from ``i_valid`` to ``o_valid`` (0 when ``cfg.pipeline == 0``);
  all outputs of one input appear in the same cycle;
- :attr:`ITEM`: what one input beat is (``triangle``, ``row``, ``edge``, ...);
- :meth:`model`: the fast model of the same block (the same :mod:`model.blocks` function on
  numpy integers) on batches of raw port values, for checking the hardware against.

Outputs are defined for every input word (normals need not be unit: results saturate or
wrap as the configuration says); ``o_flag`` marks input pairs (edges, corners, row ends)
wider than ``theta_max``.

:data:`rtl.blocks.BLOCKS` (CLI name -> class, these and the streaming processor of
:mod:`rtl.stream`) is the only block registry.
"""
from __future__ import annotations

from ..model import blocks as mb
from ..model.config import Config, ConfigError
from ..model.schedule import has_shade_inputs

from .component import BIT, CONTROL, P, Port, _Block

__all__ = ["Port", "P", "BIT", "CONTROL", "CosPhi", "Recip", "Cheb", "N2", "Nk", "BasicBlock", "Dichotomy",
           "MatrixBlock", "NormalBlock", "Shade", "Processor", "Normalise", "LerpRow",
           "LerpBlock", "ShadeInputs"]

_FLAG = P("o_flag", "bit", (), "flag", "out-of-range: an edge (input pair) spans more than "
          "theta_max (outputs still defined)")


def _vec(name, role, doc, source):
    return P(name, "normal", ("xyz",), role, doc, source)


def _light(cfg):
    """The light inputs of the shading unit and the processor."""
    return [_vec("i_l", "light_l", "unit vector towards the light L", "l"),
            _vec("i_h", "light_h", "unit half-way vector H", "h"),
            P("i_il", "light", (), "i_l", "light intensity I_l in [0, 1]", "il"),
            P("i_ka", "light", (), "k_a", "ambient coefficient k_a in [0, 1]", "ka"),
            P("i_kd", "light", (), "k_d", "diffuse coefficient k_d in [0, 1]", "kd"),
            P("i_ks", "light", (), "k_s", "specular coefficient k_s in [0, 1]", "ks")]


def _row_ends(cfg):
    return [_vec("i_a", "normal_a", "end normal A = N_1", "na"),
            _vec("i_b", "normal_b", f"end normal B = N_{cfg.w}", "nb")]


def _triangle(cfg):
    S = cfg.S
    return [_vec("i_na", "normal_a", "vertex normal A (lattice point i=0, j=0)", "na"),
            _vec("i_nb", "normal_b", f"vertex normal B (i={S - 1}, j=0)", "nb"),
            _vec("i_nc", "normal_c", f"vertex normal C (i=0, j={S - 1})", "nc")]


def _block_normals():
    return P("o_normals", "normal", ("j", "i", "xyz"), "normals",
             "interpolated normals; i along A->B, j along A->C; points outside the triangle "
             "(lattice.valid false) are 0")


class CosPhi(_Block):
    """(13)/(14): ``c = cos(theta/(w-1))`` from ``cos(theta)``.

    var ``c``: ``i_x`` (format ``x``) -> ``o_c`` (``c``); var ``s``: ``i_u = 1 - x``
    (format ``u``) -> ``o_s = 1 - c`` (``s``).
    """

    UNIT = True

    def _inputs(self):
        return [P("i_x", "x", (), "cos_theta", "cos(theta) = A.B", "trace:x")] \
            if self.cfg.var == "c" else \
            [P("i_u", "u", (), "one_minus_cos_theta", "1 - cos(theta)", "trace:u")]

    def _outputs(self, produced):
        cs = self._cs()
        return [P(f"o_{self.cfg.var}", cs.format, (), cs.role, cs.doc)]

    def _datapath(self, be, i_x=None, i_u=None):
        return {f"o_{self.cfg.var}": mb.cos_phi(be, self.cfg, i_x, i_u)}


class Recip(_Block):
    """(11): ``o_r ~ 1/U_{w-2}(c)`` (format ``r``) from ``i_c`` or ``i_s``."""

    UNIT = True

    def _inputs(self):
        return [self._cs()]

    def _outputs(self, produced):
        return [P("o_r", "r", (), "recip", "r ~ 1/U_{w-2}(c)")]

    def _datapath(self, be, **ins):
        return {"o_r": mb.recip(be, self.cfg, ins[self._cs().name])}


class Cheb(_Block):
    """Chebyshev polynomial unit: from ``i_c`` or ``i_s``, ``o_u<j> = U_j(c)`` (format
    ``U<j>``) and ``o_t<j> = T_j(c)`` (``T<j>``) for the ``j`` the configuration's form uses
    (none for ``recurrence``)."""

    UNIT = True

    def _inputs(self):
        return [self._cs()]

    def _outputs(self, produced):
        out = []
        for kind in ("u", "t"):
            js = sorted(int(n[3:]) for n in produced if n.startswith(f"o_{kind}"))
            out += [P(f"o_{kind}{j}", f"{kind.upper()}{j}", (), f"cheb_{kind}",
                      f"{kind.upper()}_{j}(c)") for j in js]
        return out

    def _datapath(self, be, **ins):
        U, T = mb.cheb(be, self.cfg, ins[self._cs().name])
        out = {f"o_u{j}": v for j, v in sorted(U.items()) if v is not None}
        out.update({f"o_t{j}": v for j, v in sorted(T.items()) if v is not None})
        return out


class N2(_Block):
    """(10)/(12): from ``i_a``, ``i_b`` (3 x ``normal``), ``i_x`` (``x``), ``i_c``/``i_s`` and
    ``i_r`` (``r``): ``o_n2`` = N_2 rounded to ``normal``, ``o_d`` = D (3 x ``D``) and, except
    for the orthogonal form, ``o_n2i`` = N_2 in the guarded ``n2`` format."""

    UNIT = True

    def _inputs(self):
        return [_vec("i_a", "normal_a", "end normal A = N_1", "trace:a"),
                _vec("i_b", "normal_b", "end normal B = N_w", "trace:b"),
                P("i_x", "x", (), "cos_theta", "cos(theta) = A.B", "trace:x"),
                self._cs(), P("i_r", "r", (), "recip", "r ~ 1/U_{w-2}(c)", "trace:r")]

    def _outputs(self, produced):
        out = [_vec("o_n2", "normal_2", "N_2 = A c + D", None),
               P("o_d", "D", ("xyz",), "d", "D = (B - A cos theta) / U_{w-2}(c)")]
        if "o_n2i" in produced:
            out.append(P("o_n2i", "n2", ("xyz",), "normal_2_guarded", "N_2 in the guarded format"))
        return out

    def _datapath(self, be, i_a, i_b, i_x, i_r, **ins):
        n2i, n2o, d = mb.n2(be, self.cfg, i_a, i_b, i_x, ins[self._cs().name], i_r)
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

    :meth:`default` builds the unit of the last interior point, ``k = w - 1`` (the widest
    coefficients).
    """

    UNIT = True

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

    @classmethod
    def default(cls, cfg: Config):
        return cls(cfg=cfg, k=cfg.w - 1)

    @property
    def k(self) -> int:
        return self._k

    def _inputs(self):
        cfg, k = self.cfg, self._k
        a = _vec("i_a", "normal_a", "N_1 = A", "trace:a")
        n2i = P("i_n2i", "n2", ("xyz",), "normal_2_guarded", "N_2 in the guarded format",
                "trace:n2")

        def u(name, j):
            return P(name, f"U{j}", (), "cheb_u", f"U_{j}(c)", f"trace:U{j}")
        if cfg.form == "paper":
            return [a, n2i, u("i_uh", k - 2)] + ([u("i_ul", k - 3)] if k >= 4 else [])
        if cfg.form == "orthogonal":
            return [a, P("i_d", "D", ("xyz",), "d", "D = (B - A cos theta) / U_{w-2}(c)",
                         "trace:D"),
                    P("i_t", f"T{k - 1}", (), "cheb_t", f"T_{k - 1}(c)", f"trace:T{k - 1}"),
                    u("i_u", k - 2)]
        return [a, n2i, self._cs()]

    def _outputs(self, produced):
        return [_vec("o_n", "normal_k", f"N_{self._k}", None)]

    def _datapath(self, be, i_a, i_n2i=None, i_d=None, i_uh=None, i_ul=None, i_t=None,
                  i_u=None, **ins):
        cfg, k = self.cfg, self._k
        if cfg.form == "paper":
            U = {k - 2: i_uh, k - 3: i_ul}
            return {"o_n": mb.nk(be, cfg, k, U, {}, i_a, i_n2i, None)}
        if cfg.form == "orthogonal":
            return {"o_n": mb.nk(be, cfg, k, {k - 2: i_u}, {k - 1: i_t}, i_a, None, i_d)}
        return {"o_n": mb.recurrence(be, cfg, i_a, i_n2i, ins[self._cs().name])[k]}


class BasicBlock(_Block):
    """BB: the ``w`` normals of an equal-angle row from its end normals.

    ``i_a``, ``i_b`` (3 x ``normal``) -> ``o_normals`` (w x 3 ``normal``, packed ``[t][xyz]``,
    ``N_1 = A`` ... ``N_w = B``), ``o_flag`` = ``A.B < cos(theta_max)``.
    """

    ITEM = "row"
    UNIT = True
    SUB_UNITS = ("cos_phi", "recip", "cheb", "n2", "nk")

    def _inputs(self):
        return _row_ends(self.cfg)

    def _outputs(self, produced):
        w = self.cfg.w
        return [P("o_normals", "normal", ("t", "xyz"), "normals",
                  f"the row N_1 .. N_{w} (t = 0 is A, t = {w - 1} is B)"), _FLAG]

    def _datapath(self, be, i_a, i_b):
        normals, flag = mb.basic_block(be, self.cfg, i_a, i_b)
        return {"o_normals": normals, "o_flag": flag}


class Dichotomy(_Block):
    """Unit midpoint ``o_m`` (3 x ``normal``) of ``i_a``, ``i_b`` by the polynomial
    ``(A + B) g(A.B)``; ``o_flag`` = ``A.B < cos(theta_max)``."""

    ITEM = "edge"
    UNIT = True

    def _inputs(self):
        return [_vec("i_a", "normal_a", "edge end normal A", "na"),
                _vec("i_b", "normal_b", "edge end normal B", "nb")]

    def _outputs(self, produced):
        return [_vec("o_m", "midpoint", "unit midpoint (A + B) / |A + B| (polynomial scale, no "
                     "square root)", None), _FLAG]

    def _datapath(self, be, i_a, i_b):
        m, flag = mb.dichotomy(be, self.cfg, i_a, i_b)
        return {"o_m": m, "o_flag": flag}


class MatrixBlock(_Block):
    """MB: ``w x w`` normals from the corners ``i_tl``, ``i_tr``, ``i_bl``, ``i_br``
    (3 x ``normal`` each) -> ``o_normals`` (packed ``[j][i][xyz]``, here ``j``, ``i`` in
    ``[0, w)``), ``o_flag`` (a pair of its corners wider than ``theta_max``: both columns and
    rows 0 and w-1)."""

    ITEM = "block"

    def _inputs(self):
        return [_vec("i_tl", "corner_tl", "top-left corner (A of the triangle)", "na"),
                _vec("i_tr", "corner_tr", "top-right corner", "nb"),
                _vec("i_bl", "corner_bl", "bottom-left corner", "nc"),
                _vec("i_br", "corner_br", "bottom-right corner", "mid_bc")]

    def _outputs(self, produced):
        return [P("o_normals", "normal", ("t", "t", "xyz"), "normals",
                  "the w x w normals, [row j][point i][xyz]"), _FLAG]

    def _datapath(self, be, i_tl, i_tr, i_bl, i_br):
        normals, flag = mb.matrix_block(be, self.cfg, i_tl, i_tr, i_bl, i_br)
        return {"o_normals": normals, "o_flag": flag}


class NormalBlock(_Block):
    """BVN: the ``S x S`` normals of a triangle from ``i_na``, ``i_nb``, ``i_nc``
    -> ``o_normals`` (S x S x 3 ``normal``, ``[j][i][xyz]``, 0 outside the triangle) and
    ``o_flag`` (an edge of the triangle out of range)."""

    ITEM = "triangle"

    def _inputs(self):
        return _triangle(self.cfg)

    def _outputs(self, produced):
        return [_block_normals(), _FLAG]

    def _datapath(self, be, i_na, i_nb, i_nc):
        normals, flag = mb.normal_block(be, self.cfg, i_na, i_nb, i_nc)
        return {"o_normals": normals, "o_flag": flag}


class Normalise(_Block):
    """Baseline (``arch = lerp``) normalisation: ``i_p`` (3 x ``p``) -> ``o_n`` (3 x
    ``normal``) = ``p y`` with ``y ~ 1/|p|`` by the ``rsqrt`` polynomial and ``newton`` steps."""

    ARCHS = ("lerp",)
    ITEM = "point"
    UNIT = True

    def _inputs(self):
        return [P("i_p", "p", ("xyz",), "unnormalised", "interpolated, unnormalised normal",
                  "lerp_p")]

    def _outputs(self, produced):
        return [_vec("o_n", "normal", "p / |p| (rsqrt polynomial and Newton steps)", None)]

    def _datapath(self, be, i_p):
        return {"o_n": mb.normalise(be, self.cfg, i_p)}


class LerpRow(_Block):
    """Baseline row unit (``arch = lerp``): ``i_a``, ``i_b`` -> ``o_normals`` (w x 3, ``[t][xyz]``)
    = normalised linear interpolation, ``o_flag`` as the basic block's."""

    ARCHS = ("lerp",)
    ITEM = "row"
    SUB_UNITS = ("normalise",)

    def _inputs(self):
        return _row_ends(self.cfg)

    def _outputs(self, produced):
        return [P("o_normals", "normal", ("t", "xyz"), "normals",
                  "the row, normalised linear interpolation of A and B"), _FLAG]

    def _datapath(self, be, i_a, i_b):
        normals, flag = mb.lerp_row(be, self.cfg, i_a, i_b)
        return {"o_normals": normals, "o_flag": flag}


class LerpBlock(NormalBlock):
    """Baseline ``S x S`` block (``arch = lerp``): the ports of :class:`NormalBlock`, the
    normals by barycentric interpolation and normalisation (:func:`model.blocks.lerp_block`),
    ``o_flag`` an edge out of range."""

    ARCHS = ("lerp",)

    def _datapath(self, be, i_na, i_nb, i_nc):
        normals, flag = mb.lerp_block(be, self.cfg, i_na, i_nb, i_nc)
        return {"o_normals": normals, "o_flag": flag}


class Shade(_Block):
    """Phong/Blinn terms of one normal (:func:`model.blocks.shade_unit`): ``i_n``
    (3 x ``normal``), ``i_l``, ``i_h`` (3 x ``normal``, or ``shade`` when ``shade_frac``
    narrows the shading datapath: rounded once per triangle) and the light: ``i_il``,
    ``i_ka``, ``i_kd``, ``i_ks`` (``light``; ``shade_products = point``) or the products
    ``i_ila``, ``i_ild``, ``i_ils`` (``lightk``, formed once per triangle; ``triangle``)
    -> ``o_diffuse``, ``o_specular`` (``out``, saturated)."""

    ARCHS = ("cheb", "lerp")
    ITEM = "point"
    UNIT = True

    def _inputs(self):
        cfg = self.cfg
        ins = [_vec("i_n", "normal", "the normal N (need not be unit)", "na")]
        light = _light(cfg)
        if cfg.shade_frac != 0:
            ins += [P("i_l", "shade", ("xyz",), "light_l", "L rounded into the shading format",
                      "shade:l"),
                    P("i_h", "shade", ("xyz",), "light_h", "H rounded into the shading format",
                      "shade:h")]
        else:
            ins += light[:2]
        if cfg.shade_products == "point":
            return ins + light[2:]
        return ins + [P(f"i_il{k}", "lightk", (), f"il_k{k}", f"I_l k_{k} (once per triangle)",
                        f"shade:il{k}") for k in "ads"]

    def _outputs(self, produced):
        n = self.cfg.spec_exp
        how = f"table of {1 << self.cfg.spec_table} entries" if self.cfg.spec_table else \
            "square-and-multiply"
        return [P("o_diffuse", "out", (), "diffuse", "I_l (k_a + k_d max(0, N.L)), saturated"),
                P("o_specular", "out", (), "specular", f"I_l k_s max(0, N.H)^{n} ({how}), saturated")]

    def _datapath(self, be, i_n, i_l, i_h, **k):
        names = ("i_il", "i_ka", "i_kd", "i_ks") if self.cfg.shade_products == "point" else \
            ("i_ila", "i_ild", "i_ils")
        d, s = mb.shade_unit(be, self.cfg, i_n, i_l, i_h, *(k[n] for n in names))
        return {"o_diffuse": d, "o_specular": s}


class ShadeInputs(_Block):
    """The per-triangle part of the shading (:func:`model.blocks.shade_inputs`), formed once
    per triangle and fed to every :class:`Shade` unit of the triangle:

    - ``shade_frac != 0``: ``i_l``, ``i_h`` (3 x ``normal``) -> ``o_l``, ``o_h`` (3 x
      ``shade``): L and H rounded (``cfg.rounding``) into the shading format;
    - ``shade_products = triangle``: ``i_il``, ``i_ka``, ``i_kd``, ``i_ks`` (``light``) ->
      ``o_ila``, ``o_ild``, ``o_ils`` (``lightk``): ``I_l k_a``, ``I_l k_d``, ``I_l k_s``
      rounded and saturated into ``lightk``.

    The outputs are named after the :class:`Shade` ports they drive (``o_x`` -> ``i_x``).
    A configuration with neither option (``shade_frac = 0``, ``shade_products = point``) has
    no per-triangle shading: building the block then raises ``ValueError``.
    """

    ARCHS = ("cheb", "lerp")
    ITEM = "triangle"
    UNIT = True

    @classmethod
    def applies(cls, cfg: Config) -> bool:
        return super().applies(cfg) and has_shade_inputs(cfg)

    def __init__(self, *, cfg: Config):
        if isinstance(cfg, Config) and not has_shade_inputs(cfg):
            self._MustUse__silence = True
            raise ConfigError(f"ShadeInputs: configuration {cfg.name!r} has shade_frac = 0 and "
                              f"shade_products = 'point': no per-triangle shading inputs to form "
                              f"(the block exists for shade_frac < 0 or shade_products = "
                              f"'triangle')")
        super().__init__(cfg=cfg)

    def _inputs(self):
        cfg = self.cfg
        light = _light(cfg)
        return (light[:2] if cfg.shade_frac != 0 else []) + \
            (light[2:] if cfg.shade_products == "triangle" else [])

    def _outputs(self, produced):
        cfg = self.cfg
        out = []
        if cfg.shade_frac != 0:
            out += [P("o_l", "shade", ("xyz",), "light_l", "L rounded into the shading format"),
                    P("o_h", "shade", ("xyz",), "light_h", "H rounded into the shading format")]
        if cfg.shade_products == "triangle":
            out += [P(f"o_il{k}", "lightk", (), f"il_k{k}", f"I_l k_{k} rounded into lightk")
                    for k in "ads"]
        return out

    def _datapath(self, be, i_l=None, i_h=None, i_il=None, i_ka=None, i_kd=None, i_ks=None):
        cfg = self.cfg
        l, h, k = mb.shade_inputs(be, cfg, i_l, i_h, i_il, i_ka, i_kd, i_ks)
        out = {}
        if cfg.shade_frac != 0:
            out.update({"o_l": l, "o_h": h})
        if cfg.shade_products == "triangle":
            out.update({"o_ila": k[0], "o_ild": k[1], "o_ils": k[2]})
        return out


class Processor(_Block):
    """The shading processor (Fig. 3): one triangle per clock.

    Inputs: ``i_na``, ``i_nb``, ``i_nc`` (vertex normals), ``i_l``, ``i_h`` (light and
    half-way vectors), each 3 x ``normal`` packed ``[x, y, z]``; ``i_il``, ``i_ka``, ``i_kd``,
    ``i_ks`` (``light``).  Outputs: ``o_normals`` (S x S x 3 ``normal``, ``[j][i][xyz]``),
    ``o_diffuse``, ``o_specular`` (S x S ``out``, ``[j][i]``), 0 outside the triangle, and
    ``o_flag`` (an edge of the triangle wider than ``theta_max``).  ``o_valid`` follows ``i_valid``
    after :attr:`latency` cycles.  With ``cfg.arch == "lerp"`` the normals come from the
    baseline (:class:`LerpBlock`) instead of the three matrix blocks; the ports are the same.
    """

    ARCHS = ("cheb", "lerp")
    ITEM = "triangle"

    def _inputs(self):
        return _triangle(self.cfg) + _light(self.cfg)

    def _outputs(self, produced):
        n = self.cfg.spec_exp
        return [_block_normals(),
                P("o_diffuse", "out", ("j", "i"), "diffuse",
                  "I_l (k_a + k_d max(0, N.L)), saturated; 0 outside the triangle"),
                P("o_specular", "out", ("j", "i"), "specular",
                  f"I_l k_s max(0, N.H)^{n}, saturated; 0 outside"), _FLAG]

    def _datapath(self, be, i_na, i_nb, i_nc, i_l, i_h, i_il, i_ka, i_kd, i_ks):
        nrm, dif, spc, flag = mb.processor(be, self.cfg, i_na, i_nb, i_nc, i_l, i_h,
                                           i_il, i_ka, i_kd, i_ks)
        return {"o_normals": nrm, "o_diffuse": dif, "o_specular": spc, "o_flag": flag}
