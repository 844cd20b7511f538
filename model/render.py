"""Software renderer for the rendered proof: per triangle the ``S x S`` lighting texture
(diffuse, specular) of the processor, mapped onto the triangle by the barycentric layout of
DESIGN §3 and modulated by a colour texture: ``colour = T * diffuse + specular``.

- :func:`bit_true_textures`: the bit-true model (``model.api.shade_triangles``);
- :func:`reference_textures`: the float reference (``model.reference``: equal-angle block,
  exact shading), saturated at the top output code like ``model.errors.compare``;
- :func:`rasterise`: a vectorised numpy rasteriser with a z-buffer; it returns, per covered
  pixel, the triangle and its perspective-correct barycentric weights, once, so that both
  texture sets are shaded on exactly the same fragments;
- :func:`lattice_coords`: the inverse of ``model.reference.barycentric`` -- the fractional
  lattice position (i, j) of a barycentric point (s, t), inside the one matrix block
  (MB1, MB2 or MB3) that covers it; :func:`sample` interpolates the texture bilinearly in
  that block's lattice cell (every corner of such a cell is a valid lattice point);
- :func:`shade_fragments`, :func:`compose`, :func:`image_metrics`, :func:`write_png`.

Error arithmetic: bilinear weights are non-negative and sum to one, so the diffuse
(specular) image error of a pixel is at most the largest lattice error of its triangle;
the colour error is at most ``T * diffuse error + specular error`` before the clip to 1.
Images are real values in [0, 1]; LSB means ``2^-out_bits`` of the processor's output
format; PNGs hold ``min(255, round(256 v))`` at 8 bits, so one LSB is one PNG code.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from . import reference as ref
from .api import Light, shade_triangles
from .camera import project
from .config import Config

__all__ = ["bit_true_textures", "reference_textures", "Fragments", "rasterise",
           "lattice_coords", "sample", "colour_texture", "shade_fragments", "compose",
           "image_metrics", "to_png_codes", "write_png", "diff_image", "render_scene"]


def reference_textures(tris, w: int, light: Light, spec_exp: int, out_bits: int):
    """Float reference textures ``(diffuse, specular)`` (N, S, S) of triangles ``tris``
    (N, 3, 3), saturated at the top output code ``1 - 2^-out_bits``; 0 outside."""
    tris = np.asarray(tris, dtype=np.float64)
    exact = ref.normal_block(tris[:, 0], tris[:, 1], tris[:, 2], w)
    return ref.shade_light(exact, light, spec_exp, out_bits)


def bit_true_textures(tris, cfg: Config, light: Light, strict: bool = True):
    """Bit-true textures ``(diffuse, specular)`` (N, S, S) as real values, and the result
    object of :func:`model.api.shade_triangles` (raw integers, flags)."""
    res = shade_triangles(tris, cfg, light, strict=strict)
    return res.diffuse, res.specular, res


# --- rasteriser -------------------------------------------------------------------------------
@dataclass
class Fragments:
    """Visible fragments: flat pixel index ``pix`` (row-major, y down), triangle ``tri``,
    perspective-correct barycentric weights ``bary`` (M, 3) of vertices A, B, C, and view
    depth ``depth``; the image size."""

    pix: np.ndarray
    tri: np.ndarray
    bary: np.ndarray
    depth: np.ndarray
    width: int
    height: int
    culled: int = 0


def _resolve(pix, depth, *rest):
    """Nearest fragment per pixel: one sort on ``pix + depth / (max depth)`` (depth < 1 in
    that key, so it orders within a pixel and never across pixels)."""
    if len(pix) == 0:
        return (pix, depth) + rest
    dmax = float(depth.max()) * (1 + 1e-9) + 1e-300
    key = pix + depth / dmax
    order = np.argsort(key, kind="stable")
    ps = pix[order]
    first = np.ones(len(ps), dtype=bool)
    first[1:] = ps[1:] != ps[:-1]
    sel = order[first]
    return (pix[sel], depth[sel]) + tuple(r[sel] for r in rest)


def rasterise(cam, tri_pos, max_pairs: int = 1 << 21) -> Fragments:
    """Scan-convert triangles (N, 3, 3) world positions for camera ``cam``.

    Vectorised scanline conversion: the screen-space barycentric weights of each triangle
    are affine, ``l_k = A_k x + B_k y + C_k``; for every (triangle, pixel row) pair of the
    bounding boxes the span of pixel centres where all three are >= 0 is solved for at
    once, the spans are expanded into fragments (in batches of at most ``max_pairs``), and
    a sort-based z-buffer keeps the nearest fragment per pixel.  Spans are widened by
    1e-7 px so that a pixel centre on a shared edge is never lost to rounding (the depth
    test picks one of the two triangles).  Barycentrics are perspective-correct.
    Triangles with a vertex behind the camera are culled (counted in ``culled``); both
    faces are drawn.
    """
    Wd, Ht = cam.width, cam.height
    tri_pos = np.asarray(tri_pos, dtype=np.float64)
    xy, z = project(cam, tri_pos)                                  # (N, 3, 2), (N, 3)
    near = (z > 1e-9).all(axis=1)
    X, Y = xy[..., 0], xy[..., 1]
    area = (X[:, 1] - X[:, 0]) * (Y[:, 2] - Y[:, 0]) - (X[:, 2] - X[:, 0]) * (Y[:, 1] - Y[:, 0])
    ylo = np.maximum(np.floor(Y.min(axis=1) - 0.5).astype(np.int64) + 1, 0)
    yhi = np.minimum(np.floor(Y.max(axis=1) - 0.5).astype(np.int64), Ht - 1)
    xmin, xmax = X.min(axis=1), X.max(axis=1)
    live = near & (yhi >= ylo) & (np.abs(area) > 1e-12) & (xmax >= 0.5) & (xmin <= Wd - 0.5)
    idx = np.flatnonzero(live)
    # affine barycentrics: l_k = A_k x + B_k y + C_k, vertex k opposite edge (k+1, k+2)
    a = area[idx][:, None]
    i1, i2 = [1, 2, 0], [2, 0, 1]
    Xi, Yi = X[idx], Y[idx]
    A = (Yi[:, i1] - Yi[:, i2]) / a
    B = (Xi[:, i2] - Xi[:, i1]) / a
    C = (Xi[:, i1] * Yi[:, i2] - Xi[:, i2] * Yi[:, i1]) / a
    iz = 1.0 / z[idx]
    rows = (yhi - ylo + 1)[idx]
    acc = [[] for _ in range(4)]
    # (triangle, row) pairs, then spans
    rt = np.repeat(np.arange(len(idx)), rows)
    ry = ylo[idx][rt] + (np.arange(len(rt)) - np.repeat(np.cumsum(rows) - rows, rows))
    cy = ry + 0.5
    Ar = A[rt]
    Kr = B[rt] * cy[:, None] + C[rt]                              # l_k = A_k x + K_k
    eps = 1e-7
    with np.errstate(divide="ignore", invalid="ignore"):
        bound = -Kr / Ar
    lo_x = np.where(Ar > 0, bound, -np.inf).max(axis=1) - eps
    hi_x = np.where(Ar < 0, bound, np.inf).min(axis=1) + eps
    flat_bad = ((Ar == 0) & (Kr < 0)).any(axis=1)
    x0 = np.maximum(np.ceil(lo_x - 0.5), 0)
    x1 = np.minimum(np.floor(hi_x - 0.5), Wd - 1)
    ok = ~flat_bad & (x1 >= x0)
    rt, ry, x0, x1 = rt[ok], ry[ok], x0[ok].astype(np.int64), x1[ok].astype(np.int64)
    span = x1 - x0 + 1
    cum = np.cumsum(span)
    start = 0
    while start < len(rt):
        base = cum[start - 1] if start else 0
        end = max(start + 1, int(np.searchsorted(cum, base + max_pairs, side="right")))
        n = span[start:end]
        ft = np.repeat(rt[start:end], n)
        fx = np.repeat(x0[start:end], n) + (np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n))
        fy = np.repeat(ry[start:end], n)
        cx, cyf = fx + 0.5, fy + 0.5
        lam = np.clip(A[ft] * cx[:, None] + B[ft] * cyf[:, None] + C[ft], 0.0, None)
        q = lam * iz[ft]                                          # perspective correction
        qs = q.sum(axis=1)
        bary = q / qs[:, None]
        depth = 1.0 / qs
        pix = fy * Wd + fx
        pix, depth, ft, bary = _resolve(pix, depth, ft, bary)
        for lst, v in zip(acc, (pix, depth, ft, bary)):
            lst.append(v)
        start = end
    if acc[0]:
        pix, depth, tt, bary = (np.concatenate(v) for v in acc)
        if len(acc[0]) > 1:
            pix, depth, tt, bary = _resolve(pix, depth, tt, bary)
        tt = idx[tt]
    else:
        pix = tt = np.zeros(0, dtype=np.int64)
        depth = np.zeros(0)
        bary = np.zeros((0, 3))
    return Fragments(pix, tt, bary, depth, Wd, Ht, int((~near).sum()))


# --- texture mapping --------------------------------------------------------------------------
def lattice_coords(w: int, s, t):
    """Fractional lattice coordinates ``(i, j)`` of barycentric weights ``s`` (of B) and
    ``t`` (of C), and the index range ``(i_lo, j_lo)`` of the matrix block holding them
    (its lattice spans ``[i_lo, i_lo + n] x [j_lo, j_lo + n]``, ``n = w - 1``).

    Inverse of DESIGN §3: MB1 (``t < 1/2, s <= 1/2``): ``i = 2n s``, ``j = 2n t``; MB2
    (``t < 1/2, s > 1/2``): ``i = n + n (s - 1/2) / (1/2 - t)``; MB3 (``t >= 1/2``):
    ``i = n s / (1 - t)``; ``j = 2n t`` throughout.
    """
    n = w - 1
    s = np.clip(np.asarray(s, dtype=np.float64), 0.0, 1.0)
    t = np.clip(np.asarray(t, dtype=np.float64), 0.0, 1.0)
    j = 2 * n * t
    mb3 = t >= 0.5
    mb2 = ~mb3 & (s > 0.5)
    i = 2 * n * s
    den2 = np.maximum(0.5 - t, 1e-12)
    i = np.where(mb2, n + n * (s - 0.5) / den2, i)
    den3 = np.maximum(1.0 - t, 1e-12)
    i = np.where(mb3, n * s / den3, i)
    i_lo = np.where(mb2, n, 0)
    j_lo = np.where(mb3, n, 0)
    i = np.clip(i, i_lo, i_lo + n)
    j = np.clip(j, j_lo, j_lo + n)
    return i, j, i_lo, j_lo


def sample(tex, tri, i, j, i_lo, j_lo, n: int):
    """Bilinear sample of textures ``tex`` (N, S, S) [triangle][j][i] at fractional (i, j)
    of triangle ``tri``, within the cell of the block starting at (i_lo, j_lo)."""
    i0 = np.minimum(np.floor(i).astype(np.int64), i_lo + n - 1)
    j0 = np.minimum(np.floor(j).astype(np.int64), j_lo + n - 1)
    fi, fj = i - i0, j - j0
    S = tex.shape[-1]
    flat = tex.reshape(len(tex), S * S)
    g = lambda jj, ii: flat[tri, jj * S + ii]  # noqa: E731
    return ((1 - fj) * ((1 - fi) * g(j0, i0) + fi * g(j0, i0 + 1)) +
            fj * ((1 - fi) * g(j0 + 1, i0) + fi * g(j0 + 1, i0 + 1)))


def colour_texture(points, centre, radius, cells: int = 8):
    """Procedural RGB colour texture: a solid 3D checkerboard of ``cells`` cells across the
    bounding sphere (no UVs needed), two colours in [0, 1]."""
    p = (np.asarray(points) - np.asarray(centre)) / (2 * radius / cells)
    chk = (np.floor(p).astype(np.int64).sum(axis=-1) & 1).astype(bool)
    a = np.array([0.92, 0.62, 0.30])
    b = np.array([0.95, 0.92, 0.85])
    return np.where(chk[:, None], a, b)


def shade_fragments(fr: Fragments, w: int, diffuse, specular):
    """Per fragment: the diffuse and specular textures sampled at its lattice position."""
    n = w - 1
    s, t = fr.bary[:, 1], fr.bary[:, 2]
    i, j, ilo, jlo = lattice_coords(w, s, t)
    return (sample(diffuse, fr.tri, i, j, ilo, jlo, n),
            sample(specular, fr.tri, i, j, ilo, jlo, n))


def compose(fr: Fragments, dif, spe, tex_rgb, background=(0.08, 0.08, 0.1)):
    """Images (H, W, 3) colour ``clip(T d + s, 0, 1)`` and (H, W) diffuse, specular, and
    the coverage mask (H, W)."""
    Wd, Ht = fr.width, fr.height
    col = np.empty((Ht * Wd, 3))
    col[:] = background
    col[fr.pix] = np.clip(tex_rgb * dif[:, None] + spe[:, None], 0.0, 1.0)
    d = np.zeros(Ht * Wd)
    s = np.zeros(Ht * Wd)
    d[fr.pix], s[fr.pix] = dif, spe
    mask = np.zeros(Ht * Wd, dtype=bool)
    mask[fr.pix] = True
    return col.reshape(Ht, Wd, 3), d.reshape(Ht, Wd), s.reshape(Ht, Wd), mask.reshape(Ht, Wd)


def to_png_codes(img, bits: int = 8):
    """8-bit codes ``min(255, floor(v * 2^bits + 1/2))`` of an image in [0, 1]."""
    top = (1 << bits) - 1
    return np.clip(np.floor(np.asarray(img) * (1 << bits) + 0.5), 0, top).astype(np.uint8)


def image_metrics(a, b, mask, out_bits: int = 8) -> dict:
    """Max and RMS |a - b| in LSBs (2^-out_bits) over covered pixels, before PNG rounding,
    and the PSNR (dB) of the 8-bit PNG codes over covered pixels (inf if equal)."""
    lsb = 2.0 ** out_bits
    m = mask if np.ndim(a) == 2 else np.broadcast_to(mask[..., None], np.shape(a))
    da = np.abs(np.asarray(a) - np.asarray(b))[m] * lsb
    ca = to_png_codes(a).astype(np.int64)[m]
    cb = to_png_codes(b).astype(np.int64)[m]
    mse = float(np.mean((ca - cb) ** 2)) if ca.size else 0.0
    return {"max_lsb": float(da.max()) if da.size else 0.0,
            "rms_lsb": float(np.sqrt(np.mean(da ** 2))) if da.size else 0.0,
            "max_png_codes": int(np.abs(ca - cb).max()) if ca.size else 0,
            "psnr_db": float("inf") if mse == 0 else float(10 * math.log10(255.0 ** 2 / mse)),
            "pixels": int(mask.sum())}


def diff_image(a, b, mask, gain: float = 32.0, out_bits: int = 8):
    """Amplified difference: ``|a - b|`` in LSBs times ``gain`` / 255 as grey, covered
    pixels only (black elsewhere); with gain 32, 8 LSB is white."""
    d = np.abs(np.asarray(a) - np.asarray(b)) * 2.0 ** out_bits
    if d.ndim == 3:
        d = d.max(axis=-1)
    g = np.clip(d * gain / 255.0, 0, 1)
    g = np.where(mask, g, 0.0)
    return np.repeat(g[..., None], 3, axis=-1)


def write_png(path, img):
    """Write an image in [0, 1] ((H, W) grey or (H, W, 3) RGB) as an 8-bit PNG."""
    from PIL import Image
    codes = to_png_codes(img)
    Image.fromarray(codes, mode="L" if codes.ndim == 2 else "RGB").save(path)


def render_scene(cam, tri_pos, tri_nrm, cfg: Config, light: Light, centre, radius,
                 background=(0.08, 0.08, 0.1)) -> dict:
    """Render with the bit-true model and the float reference on the same fragments.

    Returns the images (``bit``, ``ref``: colour; ``*_diffuse``, ``*_specular``), the mask,
    the metrics (colour, diffuse, specular) and the timings: ``model_s`` (bit-true
    textures), ``reference_s`` (float textures), ``raster_s`` (scan conversion),
    ``shade_s`` (texture mapping and composition of both images)."""
    t0 = time.perf_counter()
    dif_b, spe_b, res = bit_true_textures(tri_nrm, cfg, light, strict=True)
    t1 = time.perf_counter()
    dif_r, spe_r = reference_textures(tri_nrm, cfg.w, light, cfg.spec_exp, cfg.out_bits)
    t2 = time.perf_counter()
    fr = rasterise(cam, tri_pos)
    t3 = time.perf_counter()
    pts = np.einsum("mk,mkx->mx", fr.bary, np.asarray(tri_pos)[fr.tri])
    rgb = colour_texture(pts, centre, radius)
    db, sb = shade_fragments(fr, cfg.w, dif_b, spe_b)
    dr, sr = shade_fragments(fr, cfg.w, dif_r, spe_r)
    cb, idb, isb, mask = compose(fr, db, sb, rgb, background)
    cr, idr, isr, _ = compose(fr, dr, sr, rgb, background)
    t4 = time.perf_counter()
    O = cfg.out_bits
    return {
        "bit": cb, "ref": cr, "bit_diffuse": idb, "ref_diffuse": idr, "bit_specular": isb,
        "ref_specular": isr, "mask": mask, "fragments": fr,
        "metrics": {"colour": image_metrics(cb, cr, mask, O),
                    "diffuse": image_metrics(idb, idr, mask, O),
                    "specular": image_metrics(isb, isr, mask, O),
                    "flags": int(np.count_nonzero(res.flag))},
        "timing": {"triangles": int(len(tri_pos)), "model_s": t1 - t0, "reference_s": t2 - t1,
                   "raster_s": t3 - t2, "shade_s": t4 - t3,
                   "fragments": int(len(fr.pix)), "culled": fr.culled},
    }
