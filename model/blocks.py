"""The processor's blocks (DESIGN §3), written once against the arithmetic of
:class:`model.fixed.Backend`.

The same functions run on numpy integers (the fast model, ``model.fixed.IntBackend``), on
fxpmath objects (the readable reference, ``model.fxp.FxpBackend``) and on Amaranth values
(the RTL, ``rtl``): one datapath, three engines, identical raw integers.

Conventions: values are batched; vectors carry a trailing axis of 3 components (x, y, z).
Every ``be.quant`` rounds and handles overflow as the configuration says, into a format of
``cfg.derived.formats``.  ``be.reg(v, level)`` marks a pipeline boundary (a register in the
RTL when ``cfg.pipeline >= level``; the identity in the software engines).

Error analysis (per basic block, first order; ``model.bounds`` writes it out in full):
``x`` loses 2^-C, ``c``/``s`` the fit error plus one ulp, ``r`` its relative fit error, and
each ``N_k`` one rounding of the normal format plus the propagated errors of ``U_j``,
``T_j`` and ``D`` scaled by |A| <= 1 and |D| <= sin(phi).
"""
from __future__ import annotations

import functools
import math

import numpy as np

from .fixed import Fmt
from .lattice import barycentric, lattice_map

__all__ = ["cos_theta", "poly", "cos_phi", "recip", "cheb", "n2", "nk", "basic_block",
           "dichotomy", "matrix_block", "normal_block", "shade", "processor", "lattice_map",
           "recurrence",
           "normalise", "lerp_row", "lerp_block", "lerp_weights"]


def _f(cfg, name):
    return cfg.derived.formats[name]


def cos_theta(be, cfg, a, b, flag=True):
    """``x = A.B`` quantised to ``x``, the out-of-range flag ``x_raw < Derived.x_min_raw``
    and, in the ``s`` variable, the exact ``u = 1 - x``.

    The threshold (:func:`model.config.flag_threshold`) is derived for ``A``, ``B`` that are
    unit vectors rounded once into ``normal`` (processor inputs): such a pair never flags up
    to ``theta_max`` and always flags from ``theta_max + Derived.flag_eps_deg`` on.  Internal
    normals (midpoints, column outputs) are not unit, so their pairs must not be compared:
    ``flag`` selects the pairs that are (``True``: all, ``False``: none (returns ``None``), or
    an index array along the last batch axis of ``x``)."""
    x = be.quant(be.dot(a, b), _f(cfg, "x"), "x")
    if flag is True:
        flag = be.less(x, cfg.derived.x_min_raw)
    elif flag is False or flag is None:
        flag = None
    else:
        flag = be.less(be.take(x, np.asarray(flag), axis=-1), cfg.derived.x_min_raw)
    u = None
    if cfg.var == "s":
        one = be.const(1 << _f(cfg, "x").frac_bits, _f(cfg, "x"))
        u = be.quant(be.sub(one, x), _f(cfg, "u"), "u", level=4)
    return x, u, flag


def poly(be, cfg, func, v, name):
    """Horner evaluation of the fitted polynomial ``func`` in variable ``v``: every step
    ``acc_k = quant(acc_{k+1} * v + a_k)`` into its planned format (``Poly.acc_fmt``)."""
    p = cfg.derived.polys[func]
    d = p.degree
    acc = be.const(p.coef_raw[d], p.coef_fmt[d])
    for k in range(d - 1, -1, -1):
        t = be.mul(acc, v)
        if p.coeffs[k] != 0:
            t = be.add(t, be.const(p.coef_raw[k], p.coef_fmt[k]))
        acc = be.quant(t, p.acc_fmt[k], name if k == 0 else f"{name}_acc{k}")
    return acc


def cos_phi(be, cfg, x, u):
    """(13)/(14): ``c = cos(theta/(w-1))`` from ``x`` (var ``c``), or ``s = 1 - c`` from
    ``u = 1 - x`` (var ``s``)."""
    return poly(be, cfg, "cos_phi", x if cfg.var == "c" else u, "c" if cfg.var == "c" else "s")


def recip(be, cfg, cs):
    """(11): ``r ~ 1/U_{w-2}(c)``, polynomial in ``c`` or ``s``."""
    return poly(be, cfg, "recip", cs, "r")


def cheb(be, cfg, cs):
    """Chebyshev polynomial unit: ``U_j(c)`` for j = 1..w-3 and ``T_j(c)`` for j = 1..w-2
    (the coefficients of (4)-(9)), by the three-term recurrence, each term quantised.

    var ``c``: ``U_{j+1} = 2c U_j - U_{j-1}``; var ``s``: ``U_{j+1} = 2U_j - U_{j-1} - 2s U_j``
    (same for T with ``T_0 = 1``, ``T_1 = c``).  ``U_0 = T_0 = 1`` are constants.
    Returns dicts ``{j: U_j}`` and ``{j: T_j}`` (index 0 is ``None``: the constant 1).
    """
    w = cfg.w
    U, T = {0: None}, {0: None}
    # N_k (3 <= k <= w-1) needs U_{k-2}, U_{k-3} (paper), T_{k-1}, U_{k-2} (orthogonal)
    need_u = w - 3 if cfg.form != "recurrence" else 0
    need_t = w - 2 if (cfg.form == "orthogonal" and w > 3) else 0

    def step(prev, prev2, prev2_is_one, fmt, name):
        if cfg.var == "c":
            t = be.shl(be.mul(cs, prev), 1)
        else:
            t = be.sub(be.shl(prev, 1), be.shl(be.mul(cs, prev), 1))
        if prev2_is_one:
            one = be.const(1 << fmt.frac_bits, fmt)
            t = be.sub(t, one)
        else:
            t = be.sub(t, prev2)
        return be.quant(t, fmt, name)

    fU1 = _f(cfg, "U1")
    fT1 = _f(cfg, "T1")
    if need_u >= 1:
        if cfg.var == "c":
            U[1] = be.quant(be.shl(cs, 1), fU1, "U1")
        else:
            two = be.const(2 << fU1.frac_bits, fU1)
            U[1] = be.quant(be.sub(two, be.shl(cs, 1)), fU1, "U1")
    for j in range(1, need_u):
        U[j + 1] = step(U[j], U[j - 1], j == 1, _f(cfg, f"U{j + 1}"), f"U{j + 1}")
    if need_t >= 1:
        if cfg.var == "c":
            T[1] = be.quant(cs, fT1, "T1")
        else:
            one = be.const(1 << fT1.frac_bits, fT1)
            T[1] = be.quant(be.sub(one, cs), fT1, "T1")
    for j in range(1, need_t):
        T[j + 1] = step(T[j], T[j - 1], j == 1, _f(cfg, f"T{j + 1}"), f"T{j + 1}")
    return U, T


def n2(be, cfg, a, b, x, cs, r):
    """(10)/(12): ``K = B - A x``, ``D = K r`` and ``N_2 = A c + D``.

    Returns ``(n2_internal, N2_out, D)``: ``n2`` in the guarded ``n2`` format (feeds the
    paper and recurrence forms), ``N_2`` rounded once from the exact sum to ``normal``.
    """
    k = be.quant(be.sub(b, be.scale(a, x)), _f(cfg, "K"), "K")
    d = be.quant(be.scale(k, r), _f(cfg, "D"), "D")
    if cfg.var == "c":
        e2 = be.add(be.scale(a, cs), d)
    else:
        e2 = be.add(be.sub(a, be.scale(a, cs)), d)
    n2_int = be.quant(e2, _f(cfg, "n2"), "n2", level=3) if cfg.form != "orthogonal" else None
    n2_out = be.quant(e2, _f(cfg, "normal"), "N2")
    return n2_int, n2_out, d


def nk(be, cfg, k, U, T, a, n2_int, d):
    """N4-style multiply-add unit for point ``k`` (3 <= k <= w-1) in the paper or
    orthogonal form: ``U_{k-2} N_2 - U_{k-3} N_1`` or ``T_{k-1} A + U_{k-2} D``, rounded once
    into ``normal``."""
    fn = _f(cfg, "normal")
    if cfg.form == "paper":
        hi = be.scale(n2_int, U[k - 2])
        lo = a if k == 3 else be.scale(a, U[k - 3])
        return be.quant(be.sub(hi, lo), fn, f"N{k}")
    if cfg.form == "orthogonal":
        return be.quant(be.add(be.scale(a, T[k - 1]), be.scale(d, U[k - 2])), fn, f"N{k}")
    raise ValueError(f"nk has no {cfg.form!r} form")


def recurrence(be, cfg, a, n2_int, cs):
    """(3): ``N_k = 2c N_{k-1} - N_{k-2}`` in the guarded ``nr`` format, serial; ``{k: N_k}``
    for ``3 <= k <= w-1`` rounded to ``normal``."""
    fn, fr = _f(cfg, "normal"), _f(cfg, "nr")
    prev2, prev = a, n2_int
    outs = {}
    for k in range(3, cfg.w):
        if cfg.var == "c":
            t = be.shl(be.scale(prev, cs), 1)
        else:
            t = be.sub(be.shl(prev, 1), be.shl(be.scale(prev, cs), 1))
        cur = be.quant(be.sub(t, prev2), fr, f"nr{k}")
        outs[k] = be.quant(cur, fn, f"N{k}")
        prev2, prev = prev, cur
    return outs


def basic_block(be, cfg, a, b, flag=True):
    """BB: the ``w`` normals of an equal-angle row from its end normals.

    Stage 1: ``x``, ``c``/``s``, ``r``, ``N_2`` (and ``D``, the ``U``/``T`` coefficients);
    stage 2: ``N_3 .. N_{w-1}`` in parallel (serially for ``recurrence``).
    ``N_1 = A`` and ``N_w = B`` pass through.
    Returns ``(normals, flag)``: normals stacked on axis -2, shape ``(..., w, 3)``; ``flag``
    as :func:`cos_theta` selects it (``None`` with ``flag=False``).
    """
    x, u, flag = cos_theta(be, cfg, a, b, flag)
    cs = cos_phi(be, cfg, x, u)
    r = recip(be, cfg, cs)
    U, T = cheb(be, cfg, cs)
    n2_int, n2_out, d = n2(be, cfg, a, b, x, cs, r)
    # stage boundary
    a1 = be.reg(a, 2)
    cs1 = be.reg(cs, 2)
    d1 = be.reg(d, 2)
    n2i1 = be.reg(n2_int, 2) if n2_int is not None else None
    U1 = {j: (be.reg(v, 2) if v is not None else None) for j, v in U.items()}
    T1 = {j: (be.reg(v, 2) if v is not None else None) for j, v in T.items()}
    outs = {1: a, 2: n2_out, cfg.w: b}
    if cfg.form == "recurrence":
        outs.update(recurrence(be, cfg, a1, n2i1, cs1))
    else:
        for k in range(3, cfg.w):
            outs[k] = nk(be, cfg, k, U1, T1, a1, n2i1, d1)
    normals = be.stack([be.reg(outs[k], 1) for k in range(1, cfg.w + 1)], axis=-2)
    return be.output(normals, "normals"), (be.reg(flag, 1) if flag is not None else None)


def dichotomy(be, cfg, a, b):
    """Unit midpoint of an edge without a square root: ``(A + B) g(x)`` with
    ``g ~ 1/sqrt(2(1 + x))`` a polynomial in ``x`` (var ``c``) or ``u = 1 - x``."""
    x, u, flag = cos_theta(be, cfg, a, b)
    g = poly(be, cfg, "dich", x if cfg.var == "c" else u, "g")
    m = be.quant(be.scale(be.add(a, b), g), _f(cfg, "normal"), "M")
    return be.reg(m, 1), be.reg(flag, 1)


def matrix_block(be, cfg, tl, tr, bl, br):
    """MB: ``w x w`` normals from four corners: two column BBs (TL->BL, TR->BR), then ``w``
    row BBs between them. Returns ``(normals (..., w, w, 3) indexed [j][i], flag)``.

    ``flag``: one of the MB's four edges (TL-BL, TR-BR, TL-TR, BL-BR: the pairs of inputs)
    is wider than ``theta_max``; the inner rows start from column outputs, which are not unit
    vectors, and are not compared (see :func:`cos_theta`)."""
    cols, fc = basic_block(be, cfg, be.stack([tl, tr], axis=-2), be.stack([bl, br], axis=-2))
    # cols: (..., 2, w, 3) -> row j goes from cols[0, j] to cols[1, j]
    with be.scope("rows"):
        rows, fr = basic_block(be, cfg, be.take(cols, 0, axis=-3), be.take(cols, 1, axis=-3),
                               flag=np.array([0, cfg.w - 1]))
    return rows, be.or_(be.any(fc, axis=-1), be.any(fr, axis=-1))


#: ``lattice_map`` once per ``w`` (its arrays are only read here): it is Python loops that
#: cost a fast-engine chunk more than some of its arithmetic.
_layout = functools.lru_cache(maxsize=None)(lattice_map)


def normal_block(be, cfg, na, nb, nc, compact=False):
    """BVN: the ``S x S`` normals of a triangle from its vertex normals (three MBs sharing
    a column and a row, DESIGN §3). Returns ``(normals (..., S, S, 3) [j][i], flag)``;
    points outside the triangle are 0.  ``compact``: only the ``P`` points inside the
    triangle, ``(..., P, 3)`` in the row-major order of ``valid`` (the same integers).

    ``flag``: an edge of the triangle (AB, AC, BC, compared in the dichotomy units) is wider
    than ``theta_max``.  The column and row BBs start from midpoints and column outputs,
    which are not unit vectors (their length error lowers ``A.B`` by far more than the
    threshold's margin), and their pairs are never wider than the widest edge in exact
    arithmetic, so they are not compared (:func:`cos_theta`)."""
    w = cfg.w
    S = 2 * w - 1
    col_pairs, row_pairs, gather, valid = _layout(w)
    with be.scope("dich"):
        mids, fd = dichotomy(be, cfg, be.stack([na, na, nb], axis=-2), be.stack([nb, nc, nc], axis=-2))
    pts = {"A": na, "B": nb, "C": nc, "M_AB": be.take(mids, 0, axis=-2),
           "M_AC": be.take(mids, 1, axis=-2), "M_BC": be.take(mids, 2, axis=-2)}
    with be.scope("cols"):
        cols, _ = basic_block(be, cfg, be.stack([pts[t] for t, _ in col_pairs], axis=-2),
                              be.stack([pts[b] for _, b in col_pairs], axis=-2), flag=False)
    # cols: (..., 5, w, 3) -> flat (..., 5w, 3)
    flat = be.merge_axes(cols, -3, 2)
    left = be.take(flat, np.array([lc * w + j for lc, _, j in row_pairs]), axis=-2)
    right = be.take(flat, np.array([rc * w + j for _, rc, j in row_pairs]), axis=-2)
    with be.scope("rows"):
        rows, _ = basic_block(be, cfg, left, right, flag=False)
    if compact:
        lat = be.take(be.merge_axes(rows, -3, 2), gather.reshape(-1)[valid.reshape(-1)], axis=-2)
    else:
        lat = be.take(be.merge_axes(rows, -3, 2), gather.reshape(-1), axis=-2)
        lat = be.split_axis(lat, -2, (S, S))
        lat = be.where(valid[..., None], lat)
    return lat, be.any(fd, axis=-1)


def normalise(be, cfg, p):
    """Baseline normalisation of ``p`` (format ``p``): ``q = |p|^2``, ``v = 1 - q``,
    ``y0 = rsqrt(v)`` polynomial, ``newton`` steps ``y <- y (3 - q y^2) / 2``, ``N = p y``."""
    fq, fy = _f(cfg, "q"), _f(cfg, "y")
    q = be.quant(be.dot(p, p), fq, "q")
    one = be.const(1 << fq.frac_bits, fq)
    v = be.quant(be.sub(one, q), _f(cfg, "v"), "v", level=4)
    y = poly(be, cfg, "rsqrt", v, "y0")
    for i in range(cfg.newton):
        yy = be.quant(be.mul(y, y), _f(cfg, "yy"), f"yy{i}")
        qyy = be.quant(be.mul(q, yy), _f(cfg, "qyy"), f"qyy{i}")
        three = be.const(3 << _f(cfg, "qyy").frac_bits, _f(cfg, "qyy"))
        t = be.mul(y, be.sub(three, qyy))                  # y (3 - q y^2), halved below
        y = be.quant(t, Fmt(fy.signed, fy.int_bits + 1, fy.frac_bits - 1), f"y{i + 1}")
        y = be.value_as(y, fy)                             # reinterpret: exact division by 2
    return be.quant(be.scale(p, y), _f(cfg, "normal"), "N")


def lerp_weights(w: int):
    """Dyadic barycentric weights (wa, wb, wc) of the lattice points (S, S) [j][i] as raw
    integers with ``2 log2(w-1) + 1`` fraction bits (exact: DESIGN §3's mapping has
    denominators ``2 (w-1)^2``), and that number of bits."""
    s, t = barycentric(w)
    k = 2 * int(round(math.log2(w - 1))) + 1
    ok = ~np.isnan(s)
    sb = np.round(np.nan_to_num(s) * (1 << k)).astype(np.int64)
    tb = np.round(np.nan_to_num(t) * (1 << k)).astype(np.int64)
    assert np.allclose(sb[ok], s[ok] * (1 << k)) and np.allclose(tb[ok], t[ok] * (1 << k))
    ab = np.where(ok, (1 << k) - sb - tb, 0)
    return ab, sb, tb, k


def lerp_row(be, cfg, a, b):
    """Baseline row unit: ``N_t = normalise(((w-1-t) A + t B) / (w-1))`` for the ``w`` points
    (the ends pass through); the division by ``w - 1 = 2^m`` is exact (a shift).
    Returns ``(normals (..., w, 3), flag)``."""
    w = cfg.w
    m = int(round(math.log2(w - 1)))
    x, _, flag = cos_theta(be, cfg, a, b)
    fw = Fmt(False, m + 1, m)
    wa = be.const_array(np.array([w - 1 - t for t in range(w)])[:, None], fw)
    wb = be.const_array(np.array([t for t in range(w)])[:, None], fw)
    a2, b2 = be.expand(a, 1, vector=True), be.expand(b, 1, vector=True)
    p = be.quant(be.add(be.mul(wa, a2), be.mul(wb, b2)), _f(cfg, "p"), "p")
    n = normalise(be, cfg, p)
    inner = be.take(n, np.arange(1, w - 1), axis=-2)
    rows = [a] + [be.take(inner, i, axis=-2) for i in range(w - 2)] + [b]
    normals = be.stack([be.reg(r, 1) for r in rows], axis=-2)
    return be.output(normals, "normals"), be.reg(flag, 1)


def lerp_block(be, cfg, na, nb, nc):
    """Baseline ``S x S`` normals: barycentric interpolation of the vertex normals with the
    exact dyadic weights of :func:`lerp_weights`, normalised (:func:`normalise`); the
    vertices pass through.  Returns ``(normals (..., S, S, 3), flag)``."""
    S = cfg.S
    ab, sb, tb, k = lerp_weights(cfg.w)
    _, _, _, valid = lattice_map(cfg.w)
    inside = np.flatnonzero(valid.reshape(-1))
    fw = Fmt(False, k + 1, k)
    wv = [be.const_array(x.reshape(-1)[inside][:, None], fw) for x in (ab, sb, tb)]
    vs = [be.expand(v, 1, vector=True) for v in (na, nb, nc)]
    p = be.add(be.add(be.mul(wv[0], vs[0]), be.mul(wv[1], vs[1])), be.mul(wv[2], vs[2]))
    p = be.quant(p, _f(cfg, "p"), "p")
    n = normalise(be, cfg, p)
    back = np.zeros(S * S, dtype=np.int64)
    back[inside] = np.arange(len(inside))
    lat = be.split_axis(be.take(n, back, axis=-2), -2, (S, S))
    lat = be.where(valid[..., None], lat)
    # the vertices themselves pass through unchanged
    corner = np.zeros((S, S, 1), dtype=bool)
    for (j, i), v in (((0, 0), na), ((0, S - 1), nb), ((S - 1, 0), nc)):
        corner[:] = False
        corner[j, i] = True
        lat = be.select(corner, be.expand(be.expand(v, 1, vector=True), 1, vector=True), lat)
    x, _, flag = cos_theta(be, cfg, be.stack([na, na, nb], axis=-2), be.stack([nb, nc, nc], axis=-2))
    return lat, be.reg(be.any(flag, axis=-1), 1)


def _sat_quant(be, a, fmt, name, level=3):
    """``be.quant`` that saturates whatever ``cfg.overflow`` says: the shading outputs, the
    specular powers and the table index are clipped, never wrapped (a wrapped intensity is
    meaningless: 1.0 would become 0)."""
    mode = be.overflow
    be.overflow = "saturate"
    try:
        return be.quant(a, fmt, name, level)
    finally:
        be.overflow = mode


def _power(be, cfg, h, n):
    """``h**n`` by square-and-multiply, MSB first; every product quantised to ``h``'s format
    (``cfg.rounding``), saturating: ``h`` may exceed 1 by the normal's length error and
    ``h^n`` may then exceed the format's range (< 2), e.g. ``n = 256`` with ``|N| - 1 = 3e-3``."""
    fh = h.fmt
    bits = bin(n)[3:]
    acc = h
    for i, bit in enumerate(bits):
        acc = _sat_quant(be, be.mul(acc, acc), fh, f"pw{i}s")
        if bit == "1":
            acc = _sat_quant(be, be.mul(acc, h), fh, f"pw{i}m")
    return acc


def spec_power(be, cfg, dh):
    """``max(0, N.H)^n`` from ``dh = max(0, N.H)``: square-and-multiply (:func:`_power`), or
    with ``cfg.spec_table = k`` one read of the table ``Derived.spec_table`` (a ROM of
    ``2^k`` entries in format ``ptab``; :class:`model.config.SpecTable` gives the index rule)
    at the index ``quant((dh - lo) 2^r)`` in format ``pidx`` (saturating: below ``lo`` -> entry 0,
    above the last bin -> the top entry)."""
    tab = cfg.derived.spec_table
    if tab is None:
        return _power(be, cfg, dh, cfg.spec_exp)
    # - lo as a signed constant: added, not subtracted (fxpmath 0.4's unsigned - unsigned
    # wraps below 0)
    minus_lo = be.const(-tab.lo_raw, Fmt(True, 1, tab.k + tab.r))
    idx = _sat_quant(be, be.shl(be.add(dh, minus_lo), tab.r), tab.index_fmt, "pidx")
    return be.lookup(idx, tab, "ptab")


def light_products(be, cfg, il, ka, kd, ks):
    """``(I_l k_a, I_l k_d, I_l k_s)``: exact products (``shade_products = point``, formed in
    the shade unit), or with ``shade_products = triangle`` each rounded (``cfg.rounding``)
    into ``lightk`` = u(1, O + 4), an error below 2^-(O+4) (1/16 LSB) each."""
    prods = (be.mul(il, ka), be.mul(il, kd), be.mul(il, ks))
    if cfg.shade_products == "point":
        return prods
    fk = _f(cfg, "lightk")
    return tuple(_sat_quant(be, p, fk, name) for p, name in zip(prods, ("ILka", "ILkd", "ILks")))


def shade_inputs(be, cfg, l, h, il, ka, kd, ks):
    """Per-triangle part of the shading: ``L``, ``H`` rounded into the shading format
    ``shade`` (when ``shade_frac`` narrows it) and, for ``shade_products = triangle``, the
    products of :func:`light_products`.  Returns ``(l, h, k)`` with ``k = (I_l, k_a, k_d,
    k_s)`` (``point``: the unit forms the products) or ``(I_l k_a, I_l k_d, I_l k_s)``."""
    if cfg.shade_frac != 0:
        fs = _f(cfg, "shade")
        l, h = be.quant(l, fs, "Ls"), be.quant(h, fs, "Hs")
    if cfg.shade_products == "triangle":
        return l, h, light_products(be, cfg, il, ka, kd, ks)
    return l, h, (il, ka, kd, ks)


def shade_unit(be, cfg, n, l, h, *k):
    """One shade unit (per lattice point): ``d = max(0, N.L)``, ``p = max(0, N.H)^n``
    (:func:`spec_power`), ``diffuse = I_l k_a + I_l k_d d``, ``specular = I_l k_s p``, each
    rounded (``cfg.rounding``) and *saturated* into ``out`` whatever ``cfg.overflow`` (so
    1.0 gives the top code ``1 - 2^-O``).

    Formats: ``n`` in ``normal``; ``l``, ``h`` in ``shade`` (``shade_frac != 0``; ``n`` is
    rounded into it here) or ``normal``; ``N.L``, ``N.H`` are rounded into ``shade`` or
    ``dot`` = s(2, Fs).  Range: for unit ``L``, ``H`` and ``|N| <= 1 + e`` the dots lie in
    (-2, 2), so with ``overflow = wrap`` they never wrap for inputs within the error bound;
    the powers, the index and the outputs saturate.  ``k``: ``(I_l, k_a, k_d, k_s)`` in
    ``light`` (``shade_products = point``, products formed here, exact) or ``(I_l k_a,
    I_l k_d, I_l k_s)`` in ``lightk`` (``triangle``).
    """
    if cfg.shade_products == "point":
        ila, ild, ils = light_products(be, cfg, *k)
    else:
        ila, ild, ils = k
    if cfg.shade_frac != 0:
        fdot = _f(cfg, "shade")
        n = be.quant(n, fdot, "Ns")
    else:
        fdot = _f(cfg, "dot")
    # a register copy of N for each dot product (the RTL engine at the DSP-speed level: one
    # clock; N itself elsewhere), so each multiplier's operand can sit at its own DSP
    nl, nh = be.copies(n, "Ncp")
    dl = be.max0(be.quant(be.dot(nl, l), fdot, "NL"))
    dh = be.max0(be.quant(be.dot(nh, h), fdot, "NH"))
    p = spec_power(be, cfg, dh)
    fo = _f(cfg, "out")
    diffuse = _sat_quant(be, be.add(ila, be.mul(ild, dl)), fo, "diffuse")
    specular = _sat_quant(be, be.mul(ils, p), fo, "specular")
    return be.reg(diffuse, 1), be.reg(specular, 1)


def shade(be, cfg, n, l, h, il, ka, kd, ks):
    """Phong/Blinn terms per lattice point (:func:`shade_inputs` then :func:`shade_unit`):
    ``diffuse = I_l (k_a + k_d max(0, N.L))``, ``specular = I_l k_s max(0, N.H)^n``, each
    saturated into the unsigned output format ``out`` (so 1.0 saturates to 1 - 2^-O).

    Shapes: ``n`` (..., 3); ``l``, ``h`` (..., 3) and the scalars (...) broadcast against it
    (the processor passes them with a unit point axis, so every per-triangle operation --
    the ``I_l k`` products, the rounding of ``L`` and ``H`` -- happens once per triangle).
    """
    l, h, k = shade_inputs(be, cfg, l, h, il, ka, kd, ks)
    return shade_unit(be, cfg, n, l, h, *k)


def processor(be, cfg, na, nb, nc, l, h, il, ka, kd, ks, compact=False):
    """The shading processor (Fig. 3): triangle + light -> ``S x S`` normals, diffuse and
    specular textures and the out-of-range flag.

    Inputs: vertex normals and ``L``, ``H`` (..., 3) in ``normal``; ``I_l``, ``k_a``, ``k_d``,
    ``k_s`` (...) in ``light``.  Outputs ``(normals (..., S, S, 3), diffuse (..., S, S),
    specular (..., S, S), flag (...))``, points outside the triangle 0.
    ``compact``: the same integers for the ``P`` points inside the triangle only
    (``(..., P, 3)``, ``(..., P)``, row-major order of ``lattice_map(w)[3]``), not traced; the
    fast engine's path, which scatters them into preallocated outputs.
    """
    if cfg.arch == "lerp":
        lat, flag = lerp_block(be, cfg, na, nb, nc)
    else:
        lat, flag = normal_block(be, cfg, na, nb, nc, compact=compact)
    _, _, _, valid = _layout(cfg.w)
    S = cfg.S
    # shade only the lattice points inside the triangle, then put them back in place
    inside = np.flatnonzero(valid.reshape(-1))
    back = np.zeros(S * S, dtype=np.int64)
    back[inside] = np.arange(len(inside))
    if compact and cfg.arch != "lerp":
        pts = lat
    else:
        pts = be.take(be.merge_axes(lat, -3, 2), inside, axis=-2)      # (..., P, 3)
    lv, hv = be.expand(l, 1, vector=True), be.expand(h, 1, vector=True)
    il, ka, kd, ks = (be.expand(v, 1) for v in (il, ka, kd, ks))
    with be.scope("shade"):
        diffuse, specular = shade(be, cfg, pts, lv, hv, il, ka, kd, ks)
    if compact:
        return pts, diffuse, specular, flag
    diffuse = be.where(valid, be.split_axis(be.take(diffuse, back, axis=-1), -1, (S, S)))
    specular = be.where(valid, be.split_axis(be.take(specular, back, axis=-1), -1, (S, S)))
    return be.output(lat, "normals"), be.output(diffuse, "diffuse"), \
        be.output(specular, "specular"), be.output(flag, "flag")
