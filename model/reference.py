"""Float64 reference: the exact maths the bit-true model approximates (DESIGN §7, rung 2).

Equal-angle rows are slerp (1) with exact angles; edge midpoints are exact normalised
midpoints; the 17x17 block uses the layout of DESIGN §3 (``model.lattice.lattice_map``);
shading uses exact unit normals.  Also: the closed forms (4)-(9)/(10) in float with exact
``cos(theta/(w-1))`` and ``1/U_{w-2}``, the recurrence (3), the orthogonal form, and
linear-interpolate-then-normalise Phong normals (the usual alternative) for comparison.

Shapes: vectors have a trailing axis of 3; rows add an axis of ``w`` before it.
"""
from __future__ import annotations

import numpy as np

from .lattice import barycentric, lattice_map
from .fit import cheb_u

__all__ = ["angle", "slerp_row", "recurrence_row", "closed_form_row", "midpoint",
           "normal_block", "shade", "shade_light", "lerp_normalise_block", "barycentric"]


def angle(a, b):
    """Angle (radians) between vectors, accurate near 0 (atan2 of |a x b| and a.b)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    return np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.sum(a * b, axis=-1))


def slerp_row(a, b, w: int):
    """(1): ``w`` equal-angle unit normals from unit ``a`` to unit ``b``: (..., w, 3)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    th = angle(a, b)[..., None, None]
    tau = (np.arange(w) / (w - 1))[:, None]
    sin_th = np.sin(th)
    small = sin_th < 1e-12
    safe = np.where(small, 1.0, sin_th)
    wa = np.where(small, 1 - tau, np.sin((1 - tau) * th) / safe)
    wb = np.where(small, tau, np.sin(tau * th) / safe)
    row = wa * a[..., None, :] + wb * b[..., None, :]
    return row / np.linalg.norm(row, axis=-1, keepdims=True)


def _c_of(a, b, w):
    x = np.clip(np.sum(np.asarray(a) * np.asarray(b), axis=-1), -1, 1)
    return x, np.cos(np.arccos(x) / (w - 1))


def recurrence_row(a, b, w: int):
    """(3): ``N_t = 2c N_{t-1} - N_{t-2}`` from exact ``N_1 = a`` and ``N_2`` (slerp)."""
    x, c = _c_of(a, b, w)
    n2 = slerp_row(a, b, w)[..., 1, :]
    rows = [np.asarray(a, dtype=np.float64), n2]
    for _ in range(3, w + 1):
        rows.append(2 * c[..., None] * rows[-1] - rows[-2])
    return np.stack(rows, axis=-2)


def closed_form_row(a, b, w: int, form: str = "paper"):
    """(4)-(10) in float with exact c and 1/U_{w-2}(c) (needs theta > 0).

    ``paper``: ``N_k = U_{k-2} N_2 - U_{k-3} N_1`` with ``N_2`` from (10);
    ``orthogonal``: ``N_k = T_{k-1} A + U_{k-2} D``, ``D = (B - A x)/U_{w-2}``.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    x, c = _c_of(a, b, w)
    d = (b - a * x[..., None]) / cheb_u(w - 2, c)[..., None]
    n2 = a * c[..., None] + d
    rows = [a, n2]
    for k in range(3, w):
        if form == "paper":
            lo = cheb_u(k - 3, c) if k > 3 else np.ones_like(c)
            rows.append(cheb_u(k - 2, c)[..., None] * n2 - lo[..., None] * a)
        else:
            tk = np.cos((k - 1) * np.arccos(np.clip(c, -1, 1)))
            rows.append(tk[..., None] * a + cheb_u(k - 2, c)[..., None] * d)
    rows.append(b)
    return np.stack(rows, axis=-2)


def midpoint(a, b):
    """Exact unit midpoint ``(a + b)/|a + b|`` (the dichotomy)."""
    m = np.asarray(a, dtype=np.float64) + np.asarray(b, dtype=np.float64)
    return m / np.linalg.norm(m, axis=-1, keepdims=True)


def normal_block(na, nb, nc, w: int):
    """Exact ``S x S`` normals (..., S, S, 3) [j][i] with the layout of the processor;
    points outside the triangle are 0."""
    col_pairs, row_pairs, gather, valid = lattice_map(w)
    pts = {"A": na, "B": nb, "C": nc, "M_AB": midpoint(na, nb), "M_AC": midpoint(na, nc),
           "M_BC": midpoint(nb, nc)}
    top = np.stack([np.asarray(pts[t], dtype=np.float64) for t, _ in col_pairs], axis=-2)
    bot = np.stack([np.asarray(pts[b], dtype=np.float64) for _, b in col_pairs], axis=-2)
    cols = slerp_row(top, bot, w)                                   # (..., 5, w, 3)
    flat = cols.reshape(cols.shape[:-3] + (5 * w, 3))
    left = flat[..., [lc * w + j for lc, _, j in row_pairs], :]
    right = flat[..., [rc * w + j for _, rc, j in row_pairs], :]
    rows = slerp_row(left, right, w)                               # (..., R, w, 3)
    rflat = rows.reshape(rows.shape[:-3] + (rows.shape[-3] * w, 3))
    S = 2 * w - 1
    lat = rflat[..., gather.reshape(-1), :].reshape(rows.shape[:-3] + (S, S, 3))
    return np.where(valid[..., None], lat, 0.0)


def shade(normals, L, H, I_l, k_a, k_d, k_s, n: int):
    """Exact Phong/Blinn terms: ``diffuse = clip(I_l (k_a + k_d max(0, N.L)), 0, 1)``,
    ``specular = clip(I_l k_s max(0, N.H)^n, 0, 1)``. ``normals`` (..., S, S, 3), the light
    per triangle ((..., 3) and (...))."""
    Lb = np.asarray(L, dtype=np.float64)[..., None, None, :]
    Hb = np.asarray(H, dtype=np.float64)[..., None, None, :]
    ex = lambda v: np.asarray(v, dtype=np.float64)[..., None, None]  # noqa: E731
    d = np.maximum(0.0, np.sum(normals * Lb, axis=-1))
    p = np.maximum(0.0, np.sum(normals * Hb, axis=-1)) ** n
    diffuse = np.clip(ex(I_l) * (ex(k_a) + ex(k_d) * d), 0, 1)
    specular = np.clip(ex(I_l) * ex(k_s) * p, 0, 1)
    return diffuse, specular


def shade_light(normals, light, spec_exp: int, out_bits: int):
    """:func:`shade` of lattice normals (N, S, S, 3) under a ``model.Light`` (single or per
    triangle), saturated at the processor's top output code ``1 - 2^-out_bits`` as the
    processor saturates; 0 where the normals are 0 (outside the triangle)."""
    n = normals.shape[0]
    L = np.broadcast_to(np.asarray(light.L, dtype=np.float64), (n, 3))
    H = np.broadcast_to(np.asarray(light.H, dtype=np.float64), (n, 3))
    sc = [np.broadcast_to(np.asarray(getattr(light, k), dtype=np.float64), (n,))
          for k in ("I_l", "k_a", "k_d", "k_s")]
    d, s = shade(normals, L, H, *sc, spec_exp)
    top = 1.0 - 2.0 ** -out_bits
    inside = np.any(normals != 0, axis=-1)
    return np.where(inside, np.minimum(d, top), 0.0), np.where(inside, np.minimum(s, top), 0.0)


def lerp_normalise_block(na, nb, nc, w: int):
    """Phong's usual normals: barycentric linear interpolation of the vertex normals at the
    lattice points, then normalisation (..., S, S, 3); 0 outside the triangle."""
    s, t = barycentric(w)
    ok = ~np.isnan(s)
    s0, t0 = np.nan_to_num(s), np.nan_to_num(t)
    na, nb, nc = (np.asarray(v, dtype=np.float64)[..., None, None, :] for v in (na, nb, nc))
    v = (1 - s0 - t0)[..., None] * na + s0[..., None] * nb + t0[..., None] * nc
    ln = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.where(ok[..., None], v / np.where(ln == 0, 1, ln), 0.0)
