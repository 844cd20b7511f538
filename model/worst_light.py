"""Worst case over every light (issue 12, item 1): per lattice point, the light direction,
half-way vector and material that maximise the shading error of the bit-true model
against the float reference, diffuse and specular separately.

The metric is the one of :mod:`model.errors`: ``|raw - exact * 2^O|`` in output LSBs, the
exact value being :func:`model.reference.shade` of the exact (equal-angle) lattice normal
``N`` under the *unquantised* light, saturated at the top code ``1 - 2^-O``; ``raw`` the
bit-true shade unit (:func:`model.blocks.shade`, the function the processor runs) fed the
hardware normal ``N_hw`` (from :func:`model.api.run_raw`) and the light quantised by the
processor's own input rule (round half-up, saturate: ``model.fixed.quantise_real``, the
rule of :func:`model.api.quantise_inputs`).  So the figure includes the hardware's rounding
of ``L`` and ``H``, of ``N.L`` / ``N.H``, of the power and of the output.

The error depends on the light only through ``N.L`` and ``N.H`` (``N`` exact) and
``N_hw.L``, ``N_hw.H``; with ``delta = N_hw - N``:

- **diffuse** ``k_d |max(0, N_hw.L) - max(0, N.L)|``: on the lune where both dots are
  >= 0 it is ``k_d |delta.L|`` (outside it the error is smaller: the clipped side is 0 and
  the other dot lies between 0 and ``|delta.L|``), a linear function on a spherical lune,
  whose maximum is at one of (analytic candidates) ``+-delta/|delta|``, ``+-delta``
  projected onto the great circles ``N.L = 0`` and ``N_hw.L = 0``, or the lune's corners
  ``+-N x N_hw`` -- 8 candidates, the infeasible ones simply scoring lower;
- **specular** ``k_s |max(0, N_hw.H)^n - max(0, N.H)^n|``: with ``H = cos(a) N + sin(a) u``,
  ``u`` a unit vector perpendicular to ``N``, ``N_hw.H = cos(a)(1 + delta.N) + sin(a)
  delta.u`` is extreme for ``u = +-delta_perp/|delta_perp|``; what is left is 1-D in the
  angle ``a`` between ``H`` and ``N``: a float scan over [0, alpha_max] (:func:`alpha_max`),
  a finer float scan around the best angle, then bit-true evaluation at that angle, its
  neighbours and a uniform bit-true scan (the power chain's rounding is not in the float
  model);
- **dot tables** (the refinement that catches the hardware's rounding): the shade unit's
  output depends on the light only through the rounded dot ``q = N_hw.L`` (``N_hw.H``), so
  :func:`dot_table` tabulates it for every ``q`` once per configuration and material; per
  point, for every ``q`` near the best dot so far (and, for the diffuse term, the ``q``
  where the table's rounding residue peaks), the extreme exact ``N.L`` on the circle
  ``N_hw.L = q`` is analytic (:func:`_circle`), the predicted worst ``q`` are built as
  lights and evaluated bit-true;
- **material** (``material=None``): the error scales with ``I_l k_d`` (``I_l k_s``):
  ``I_l = 1`` and ``k = min(1, top / max(hw, exact))`` (the largest that does not saturate),
  rounded down to the ``light`` format so that hardware and reference see the same value;
  ``k_a = 0``; then a scan of ``k_a`` (``k_d``, ``k_s``) in steps of the ``light`` ulp puts
  the output rounding on the worst side.  With a fixed ``material`` (a scene's) only the
  directions are searched.

Every stage is followed by random perturbations of the best direction (seeded, log-uniform
angles from one ulp of ``normal`` to 1 deg), evaluated bit-true; the maximum is kept.  The
result is a maximum over *evaluated* lights -- a lower bound on the true worst case, which
``tests/test_worst_light.py`` checks against dense independent samples (600 lights a point:
it is at least as bad for the default and paper presets; at F = 11 with a fixed k_s it can
fall short by up to one dot ulp through the power, I_l k_s n 2^(O-F) LSB) -- not a proof;
the proven bound is ``model.bounds``.

``H`` is taken as any unit vector, as the processor's inputs allow: every unit ``H`` is the
half-way vector of ``L = V = H`` (light and viewer along ``H``), which is the light the
specular report gives; the diffuse report gives ``H = V = L``.

Cost per lattice point, free material: ~76 diffuse and ~128 specular bit-true shade
evaluations and ~4,000 float ones (the scans and dot-table predictions); fixed material
~36 + ~76.  At w = 9 (225 points) that is ~45,000 bit-true shade evaluations a triangle,
vectorised over chunks of 8 triangles: ``chebyshade error`` prints the measured time per
triangle (``worst_light.ms_per_triangle`` in its JSON).  The dot tables cost one shade
evaluation per value of ``normal`` (2^(F+1)), once per configuration and material.

**Pruning** (``worst_light(..., prune=True)``, what ``chebyshade scene`` uses): for the
maximum over many triangles only the points whose error *can* reach it matter.
:func:`point_bounds` proves per point an upper bound of the error under any light (from
``|N_hw - N|`` and its radial and tangential parts, the roundings of L, H, the dots, the
power chain and the output); points are searched in order of that bound, worst first, and
the search ends once every remaining bound is at most the largest error found.  The
maximum is the full search's (up to its randomness: the points it decides are searched in
full).  Measured (2 shared cores, loaded): default preset, icosphere-2's 320 triangles, scene
material: 114 -> 6.9 ms a triangle (256 + 3,584 of 72,000 points searched); teapot (6,482
split triangles, w = 5, the configuration its scene search chooses): one evaluation 20 min
(extrapolated at 190 ms a triangle) -> 8.5 s, and 3.4 s (0.5 ms a triangle) with
``prune_below`` at the scene target, as ``chebyshade scene`` runs it (the specular bound of
every point first with ``COARSE_CELLS`` cells: 8.8 s of the 16 s with ``BOUND_CELLS`` for all).
"""
from __future__ import annotations

import math
import time

import numpy as np

from .api import Light, quantise_inputs, run_raw
from .blocks import shade as bt_shade
from .config import Config
from .fixed import IntBackend, quantise_real
from .lattice import lattice_map

__all__ = ["worst_light", "point_bounds", "prunable", "bittrue_shade", "exact_shade",
           "diffuse_candidates", "specular_frame", "dot_table", "alpha_max", "hardware_normals",
           "light_of", "WORST_LIGHT_NOTE"]

#: a sentence for reports: what the worst-light figure is
WORST_LIGHT_NOTE = ("max over lattice points of the error under the worst light found per point "
                    "(analytic candidates for N.L / a 1-D scan of the angle between H and N, then "
                    "bit-true evaluation with the hardware's rounding of L and H, dot-table and "
                    "random refinement); H any unit vector (L = V = H)")

ALPHA_COARSE = 48          # float scan of the angle between H and N over [0, alpha_max]
ALPHA_FINE = 16            # finer float scan around the best coarse angle
BT_ALPHA = 8               # bit-true angles per sign around the best float angle
BT_UNIFORM = 16            # bit-true angles per sign spread uniformly over [0, alpha_max]
TABLE_PEAKS = 4            # residue peaks of the diffuse table either side of the dot so far
TABLE_WINDOW = 64          # dot values (ulp of normal) either side of the best dot so far
TABLE_OFFSETS = (0.0, -0.45, 0.45, -0.9, 0.9)  # aims off the dot grid point (ulp)
TABLE_TOP = 12             # predicted-worst dot values evaluated bit-true per point
PERTURB_MAX = math.radians(1.0)    # widest random perturbation of a candidate direction
REFINE = 8                 # random direction perturbations per point, bit-true
ALIGN = 16                 # fractions of an LSB for the rounding-alignment scan


def alpha_max(cfg: Config) -> float:
    """The widest angle between ``H`` and ``N`` the specular scan covers (radians): where
    ``cos^n`` falls to ``2^-(O+2)`` (a quarter LSB; beyond it both the exact term and its
    error are below a quarter LSB x n |delta|), at most 90 deg."""
    return min(math.pi / 2, math.acos(2.0 ** (-(cfg.out_bits + 2) / cfg.spec_exp)))


def _unit(v, fallback, tol=1e-300):
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    ok = n > tol
    return np.where(ok, v / np.where(ok, n, 1.0), fallback)


def _dot(a, b):
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def _ipow(x, n: int):
    """``x ** n`` for an integer ``n >= 1`` by squaring (numpy's float power is slow)."""
    acc = None
    sq = x
    while n:
        if n & 1:
            acc = sq if acc is None else acc * sq
        n >>= 1
        if n:
            sq = sq * sq
    return acc


def bittrue_shade(cfg: Config, n_raw, L, H, I_l, k_a, k_d, k_s):
    """Raw ``(diffuse, specular)`` of the bit-true shade unit (:func:`model.blocks.shade`,
    fast engine) for raw normals ``n_raw`` (..., 3) in format ``normal`` and float lights
    broadcast against them: ``L``, ``H`` (..., 3) and ``I_l``, ``k_*`` (...), quantised by
    the processor's input rule (``model.fixed.quantise_real``: round half-up, saturate)
    into ``normal`` and ``light``.  The integers equal :func:`model.api.run_raw`'s at the
    same point for the same quantised inputs."""
    fm = cfg.derived.formats
    fn, fl = fm["normal"], fm["light"]
    n_raw = np.asarray(n_raw, dtype=np.int64)
    shape = np.broadcast_shapes(n_raw.shape, np.shape(L), np.shape(H))
    sshape = shape[:-1]
    be = IntBackend(cfg.rounding, cfg.overflow)
    vec = lambda v: be.value(np.ascontiguousarray(np.broadcast_to(  # noqa: E731
        quantise_real(np.asarray(v, dtype=np.float64), fn), shape)), fn)
    sca = lambda v: be.value(np.ascontiguousarray(np.broadcast_to(  # noqa: E731
        quantise_real(np.asarray(v, dtype=np.float64), fl), sshape)), fl)
    nv = be.value(np.ascontiguousarray(np.broadcast_to(n_raw, shape)), fn)
    d, s = bt_shade(be, cfg, nv, vec(L), vec(H), sca(I_l), sca(k_a), sca(k_d), sca(k_s))
    return be.raw_of(d), be.raw_of(s)


def exact_shade(cfg: Config, N, L, H, I_l, k_a, k_d, k_s):
    """Float ``(diffuse, specular)`` of :func:`model.reference.shade` for exact normals
    ``N`` (..., 3) under float lights broadcast against them, saturated at the top output
    code ``1 - 2^-O`` as :func:`model.reference.shade_light` does."""
    top = 1.0 - 2.0 ** -cfg.out_bits
    d = np.maximum(0.0, _dot(N, L))
    p = _ipow(np.maximum(0.0, _dot(N, H)), cfg.spec_exp)
    dif = np.minimum(np.clip(I_l * (k_a + k_d * d), 0, 1), top)
    spe = np.minimum(np.clip(I_l * k_s * p, 0, 1), top)
    return dif, spe


def diffuse_candidates(N, Nh):
    """The 8 analytic maximisers of ``|delta.L|`` on the lune ``N.L >= 0, N_hw.L >= 0``
    (module docstring), shape (..., 8, 3); degenerate ones fall back to ``N``."""
    delta = Nh - N
    out = []
    for c in (delta, -delta):
        out.append(_unit(c, N))
        for m in (N, _unit(Nh, N)):
            out.append(_unit(c - _dot(c, m)[..., None] * m, N))
    x = _unit(np.cross(N, Nh), N)
    out += [x, -x]
    return np.stack(out, axis=-2)


def specular_frame(N, Nh):
    """``(u, dpar, dperp)``: the unit direction ``u`` perpendicular to ``N`` along which
    ``delta = N_hw - N`` leans, and ``delta``'s components along ``N`` and ``u``."""
    delta = Nh - N
    dpar = _dot(delta, N)
    perp = delta - dpar[..., None] * N
    # any perpendicular when delta is parallel to N
    alt = np.cross(N, np.where(np.abs(N[..., :1]) < 0.9, [1.0, 0, 0], [0, 1.0, 0]))
    u = _unit(perp, _unit(alt, N), tol=1e-12)
    u = _unit(u - _dot(u, N)[..., None] * N, u)
    return u, dpar, _dot(delta, u)


def _kmax(cfg, v_hw, v_ex):
    """The largest coefficient in [0, 1] on the ``light`` grid that saturates neither
    ``k v_hw`` nor ``k v_ex`` below the top code (rounded down to the grid)."""
    top = 1.0 - 2.0 ** -cfg.out_bits
    fl = cfg.derived.formats["light"]
    big = np.maximum(np.maximum(v_hw, v_ex), 1e-300)
    k = np.minimum(1.0, top / big)
    return np.floor(k * 2.0 ** fl.frac_bits) / 2.0 ** fl.frac_bits


def _grid_down(cfg, k):
    fl = cfg.derived.formats["light"]
    return np.clip(np.floor(np.asarray(k) * 2.0 ** fl.frac_bits) / 2.0 ** fl.frac_bits, 0, 1)


def _perturb(rng, V, scale_rad, k, max_rad=PERTURB_MAX):
    """``k`` random unit vectors near each of ``V`` (..., 3): rotations by log-uniform
    random angles in [``scale_rad``, ``max(max_rad, scale_rad)``] about random perpendicular
    axes; (..., k, 3)."""
    r = rng.standard_normal(V.shape[:-1] + (k, 3))
    Vb = V[..., None, :]
    r -= _dot(r, Vb)[..., None] * Vb
    r = _unit(r, Vb)
    hi = max(max_rad, scale_rad)
    ang = (scale_rad * (hi / scale_rad) ** rng.uniform(0, 1, V.shape[:-1] + (k,)))[..., None]
    return np.cos(ang) * Vb + np.sin(ang) * r


class _Best:
    """Running per-point maximum of the error and the light that gives it."""

    def __init__(self, shape):
        self.err = np.full(shape, -1.0)
        self.L = np.zeros(shape + (3,))
        self.H = np.zeros(shape + (3,))
        self.k = np.zeros(shape + (3,))          # k_a, k_d, k_s (I_l = 1)

    def update(self, err, L, H, k):
        """``err`` (..., M) over M candidates with lights (..., M, 3) and k (..., M, 3)."""
        L = L / np.linalg.norm(L, axis=-1, keepdims=True)
        H = H / np.linalg.norm(H, axis=-1, keepdims=True)
        j = np.argmax(err, axis=-1)
        e = np.take_along_axis(err, j[..., None], -1)[..., 0]
        take = e > self.err
        pick = lambda a: np.take_along_axis(a, j[..., None, None], -2)[..., 0, :]  # noqa: E731
        self.err = np.where(take, e, self.err)
        self.L = np.where(take[..., None], pick(np.broadcast_to(L, err.shape + (3,))), self.L)
        self.H = np.where(take[..., None], pick(np.broadcast_to(H, err.shape + (3,))), self.H)
        self.k = np.where(take[..., None], pick(np.broadcast_to(k, err.shape + (3,))), self.k)


def _errors(cfg, nraw, N, L, H, k, I_l=1.0):
    """Bit-true minus exact, |.| in LSB, diffuse and specular, for candidates (..., M)."""
    scale = 2.0 ** cfg.out_bits
    nr = nraw[..., None, :]
    Ne = N[..., None, :]
    L = L / np.linalg.norm(L, axis=-1, keepdims=True)       # unit lights only
    H = H / np.linalg.norm(H, axis=-1, keepdims=True)
    ka, kd, ks = k[..., 0], k[..., 1], k[..., 2]
    rd, rs = bittrue_shade(cfg, nr, L, H, I_l, ka, kd, ks)
    ed, es = exact_shade(cfg, Ne, L, H, I_l, ka, kd, ks)
    return np.abs(rd - ed * scale), np.abs(rs - es * scale)


def _align_ks(cfg, base_k, which, m):
    """``m`` = 2 ALIGN material variants of ``base_k`` (..., 3) shifting the result by
    fractions of an LSB, ``step = max(ulp of light, 2^-O / J)``: diffuse -- ``k_a = j step``
    and ``k_d - j step``; specular -- ``k_s - j step`` for j < 2J.  On the ``light`` grid
    (with ``light`` = u(1, 12) and O = 8 the k_a steps visit every residue of the grid
    modulo one LSB)."""
    step = max(cfg.derived.formats["light"].ulp, 2.0 ** -cfg.out_bits / ALIGN)
    j = np.arange(ALIGN)
    k = np.repeat(base_k[..., None, :], m, axis=-2).copy()
    if which == "diffuse":
        k[..., :ALIGN, 0] = _grid_down(cfg, j * step)
        k[..., ALIGN:, 1] = _grid_down(cfg, base_k[..., None, 1] - j * step)
    else:
        k[..., :, 2] = _grid_down(cfg, base_k[..., None, 2] - np.arange(m) * step)
    return k


def _points(cfg: Config, raw_normals, exact):
    """Valid lattice points: raw hardware normals (T, P, 3), exact (T, P, 3), indices (P, 2)
    as (i, j)."""
    valid = lattice_map(cfg.w)[3]
    jj, ii = np.nonzero(valid)
    return raw_normals[:, valid], exact[:, valid], np.stack([ii, jj], axis=-1)


def _specular_candidates(cfg: Config, N, Nh, ik=None):
    """Bit-true candidates of the worst ``H`` per point (..., 2 BT_ALPHA, 3): for each sign
    of the lean ``u``, a coarse then a fine float scan of the angle between ``H`` and ``N``
    for the largest ``k |hw - exact|`` (``k`` = ``ik`` = ``I_l k_s`` if fixed, else the
    largest that does not saturate), and ``BT_ALPHA`` angles around the best."""
    n = cfg.spec_exp
    u, dpar, dperp = specular_frame(N, Nh)
    top = 1.0 - 2.0 ** -cfg.out_bits
    sgn = np.array([1.0, -1.0])

    def fscore(a):                              # a (T, P, 2, M) radians -> float error
        c, s = np.cos(a), np.sin(a)
        hw = _ipow(np.maximum(0, c * (1 + dpar[..., None, None])
                              + s * (sgn[:, None] * dperp[..., None, None])), n)
        ex = _ipow(c, n)
        if ik is not None:
            return np.abs(np.minimum(ik * hw, top) - np.minimum(ik * ex, top))
        kk = np.minimum(1.0, top / np.maximum(np.maximum(hw, ex), 1e-300))
        return kk * np.abs(hw - ex)

    a0 = np.linspace(0, alpha_max(cfg), ALPHA_COARSE)
    step = a0[1] - a0[0]
    best = a0[np.argmax(fscore(a0), axis=-1)][..., None]             # (T, P, 2, 1)
    fine = np.clip(best + np.linspace(-step, step, ALPHA_FINE), 0, alpha_max(cfg))
    best = np.take_along_axis(fine, np.argmax(fscore(fine), axis=-1)[..., None], -1)
    fstep = 2 * step / (ALPHA_FINE - 1)
    ab = np.clip(best + (np.arange(BT_ALPHA) - BT_ALPHA // 2) * fstep / 2, 0, math.pi / 2)
    # and a uniform bit-true scan: the rounding of the power chain is not in the float model
    uni = np.broadcast_to(np.linspace(0, alpha_max(cfg), BT_UNIFORM + 2)[1:-1], ab.shape[:-1] + (BT_UNIFORM,))
    ab = np.concatenate([ab, uni], axis=-1)
    m = BT_ALPHA + BT_UNIFORM
    ab = ab.reshape(N.shape[:-1] + (2 * m,))                        # (T, P, 2 m)
    sg = np.repeat(sgn, m)
    return np.cos(ab)[..., None] * N[..., None, :] + \
        (np.sin(ab) * sg)[..., None] * u[..., None, :]


def dot_table(cfg: Config, I_l: float, k: tuple) -> tuple:
    """The shade unit as a function of the dot alone: raw ``(diffuse, specular)`` (Q,) for
    ``N.L = N.H = q 2^-F``, q = 0 .. max raw of ``normal`` (``N = (q, 0, 0)``, ``L = H =
    (1, 0, 0)`` raw; the same integers as any ``N``, ``L`` whose exact dot is ``q 2^-F``:
    the dot is a sum of exact products rounded once).  ``k = (k_a, k_d, k_s)``."""
    key = (cfg.to_json(sort_keys=True), float(I_l), tuple(float(x) for x in k))
    got = _TABLES.get(key)
    if got is None:
        fn = cfg.derived.formats["normal"]
        q = np.arange(0, fn.max_raw + 1, dtype=np.int64)
        n = np.zeros((len(q), 3), dtype=np.int64)
        n[:, 0] = q
        e = np.array([1.0, 0.0, 0.0])
        got = bittrue_shade(cfg, n, e, e, I_l, *k)
        if len(_TABLES) > 64:
            _TABLES.clear()
        _TABLES[key] = got
    return got


_TABLES: dict = {}
_PEAKS: dict = {}


def _residue_peaks(cfg: Config, I_l: float, k: tuple) -> np.ndarray:
    """Sorted dot values q where the diffuse table's residue ``tab[q] - 2^O I_l (k_a + k_d
    q 2^-F)`` is the largest or the smallest within one period of the output rounding
    (``2^(F-O) / (I_l k_d)`` dot values) around q: where the rounding lands on its worst
    side."""
    key = (cfg.to_json(sort_keys=True), float(I_l), tuple(float(x) for x in k))
    got = _PEAKS.get(key)
    if got is None:
        fn = cfg.derived.formats["normal"]
        td, _ = dot_table(cfg, I_l, k)
        q = np.arange(len(td))
        r = td - 2.0 ** cfg.out_bits * np.clip(I_l * (k[0] + k[1] * q * fn.ulp), 0, 1)
        per = int(max(2, min(len(td) // 2, 2 ** (fn.frac_bits - cfg.out_bits) / max(I_l * k[1], 1e-3))))
        half = per // 2
        pad = np.pad(r, half, mode="edge")
        win = np.lib.stride_tricks.sliding_window_view(pad, 2 * half + 1)
        hi = r >= win.max(axis=-1)
        lo = r <= win.min(axis=-1)
        got = np.flatnonzero(hi | lo)
        if len(_PEAKS) > 64:
            _PEAKS.clear()
        _PEAKS[key] = got
    return got


def _circle_frame(N, Nh):
    """``(|N_hw|, n, c, pl, e)`` for :func:`_circle`: ``n = N_hw/|N_hw|``, ``c = N.n``, the
    part of ``N`` perpendicular to ``n`` as ``pl e`` (``e`` unit)."""
    ln = np.linalg.norm(Nh, axis=-1)
    nh = Nh / ln[..., None]
    c = _dot(N, nh)
    perp = N - c[..., None] * nh
    pl = np.linalg.norm(perp, axis=-1)
    e = _unit(perp, _unit(np.cross(nh, np.where(np.abs(nh[..., :1]) < 0.9, [1.0, 0, 0],
                                                 [0, 1.0, 0])), nh), tol=1e-9)
    e = _unit(e - _dot(e, nh)[..., None] * nh, e)        # perpendicular to n to rounding
    return ln, nh, c, pl, e


def _circle(frame, y, side):
    """On the circle ``N_hw.L = y`` (unit ``L``, ``y`` (..., Q)): the largest (``side`` =
    +1) or smallest (-1) exact ``N.L``, ``x = (y/|N_hw|) c + side sqrt(1 - (y/|N_hw|)^2) pl``."""
    ln, nh, c, pl, e = frame
    yy = np.clip(y / ln[..., None], -1, 1)
    return yy * c[..., None] + side * np.sqrt(1 - yy * yy) * pl[..., None]


def _circle_point(frame, y, side):
    """The unit ``L`` (..., 3) on the circle ``N_hw.L = y`` where ``N.L`` is extreme."""
    ln, nh, c, pl, e = frame
    yy = np.clip(y / ln, -1, 1)
    return yy[..., None] * nh + (side * np.sqrt(1 - yy * yy))[..., None] * e


def _table_stage(cfg: Config, nraw, N, best: "_Best", which: str, I_l, k3, top=TABLE_TOP):
    """Dot-table refinement: per point, around the dot of the best light so far, every
    hardware dot value ``q`` within ``window`` ulp; for each, the extreme exact ``N.L`` on
    the circle ``N_hw.L = q 2^-F`` (:func:`_circle`) against the table's output
    (:func:`dot_table`); the ``top`` predicted worst are built and evaluated bit-true
    (with the quantisation of ``L``/``H`` the dot may move by an ulp: the bit-true value
    is what is kept)."""
    fn = cfg.derived.formats["normal"]
    Nh = nraw * fn.ulp
    k3 = np.asarray(k3, dtype=np.float64)
    td, ts = dot_table(cfg, I_l, tuple(k3))
    tab = td if which == "diffuse" else ts
    V = best.L if which == "diffuse" else best.H
    q0 = np.rint(_dot(Nh, V) / fn.ulp).astype(np.int64)
    q = np.clip(q0[..., None] + np.arange(-TABLE_WINDOW, TABLE_WINDOW + 1), 0, len(tab) - 1)
    offsets = TABLE_OFFSETS
    if which == "diffuse":
        # the output rounding repeats every ~2^(F-O) / (I_l k_d) dot values, farther than
        # the window: add the dot values nearest q0 where the residue of the table (output
        # minus its ideal value) peaks, either sign (:func:`_residue_peaks`)
        peaks = _residue_peaks(cfg, I_l, tuple(k3))
        if len(peaks):
            at = np.searchsorted(peaks, q0)
            near = np.clip(at[..., None] + np.arange(-TABLE_PEAKS, TABLE_PEAKS), 0, len(peaks) - 1)
            q = np.concatenate([q, peaks[near]], axis=-1)                # (T, P, Q)
    scale = 2.0 ** cfg.out_bits
    topc = 1.0 - 2.0 ** -cfg.out_bits
    hw = tab[q]
    reach = q * fn.ulp <= np.linalg.norm(Nh, axis=-1)[..., None]  # |N_hw.L| <= |N_hw|

    def ex(x):
        x = np.maximum(0.0, x)
        if which == "diffuse":
            return np.minimum(np.clip(I_l * (k3[0] + k3[1] * x), 0, 1), topc)
        return np.minimum(np.clip(I_l * k3[2] * _ipow(x, cfg.spec_exp), 0, 1), topc)

    # the quantisation of L moves the dot by up to |N_hw|_1 / 2 ulp: aim a little off the
    # grid point too, so that the pair (dot q, exact N.L) can reach past the circle
    frame = _circle_frame(N, Nh)
    preds = []
    for off in offsets:
        for side in (1.0, -1.0):
            x = _circle(frame, (q + off) * fn.ulp, side)
            preds.append(np.where(reach, np.abs(hw - ex(x) * scale), -1.0))
    pred = np.concatenate(preds, axis=-1)                            # (T, P, 2 O Q)
    idx = np.argpartition(-pred, top - 1, axis=-1)[..., :top]
    nq = q.shape[-1]
    qs = np.take_along_axis(q, idx % nq, -1)
    combo = idx // nq
    off = np.asarray(offsets)[combo // 2]
    side = np.where(combo % 2 == 0, 1.0, -1.0)
    fr = tuple(v[..., None] if v.ndim == N.ndim - 1 else v[..., None, :] for v in frame)
    cand = _circle_point(fr, (qs + off) * fn.ulp, side)               # (T, P, top, 3)
    kk = np.broadcast_to(k3, cand.shape)
    e = _errors(cfg, nraw, N, cand, cand, kk, I_l)
    best.update(e[0] if which == "diffuse" else e[1], cand, cand, kk)


def _free_ks(cfg: Config) -> tuple:
    """Coefficients of the dot-table stages when the material is free: 1 (the largest
    error) and the largest value on the ``light`` grid below ``1 - 2^-O`` (where 1
    saturates the output, e.g. a normal longer than 1 under a head-on light)."""
    ulp = cfg.derived.formats["light"].ulp
    return (1.0, math.floor((1.0 - 2.0 ** -cfg.out_bits) / ulp - 1) * ulp)


def _evaluate(cfg, nraw, N, best, which, V, k):
    """Bit-true errors of the candidate lights ``V`` (L = H = V) with the k's ``k``; keep the
    worst per point in ``best`` for ``which`` (``diffuse`` or ``specular``)."""
    ed, es = _errors(cfg, nraw, N, V, V, k)
    best.update(ed if which == "diffuse" else es, V, V, k)


def _search_chunk(cfg: Config, nraw, N, rng, material=None):
    """Per point (T, P) worst diffuse and specular errors and their lights (``_Best``).
    ``material``: None (I_l = 1 and the k's chosen per point) or a fixed
    ``(I_l, k_a, k_d, k_s)`` (directions only)."""
    return (_search_kind(cfg, nraw, N, rng, material, "diffuse"),
            _search_kind(cfg, nraw, N, rng, material, "specular"))


def _search_kind(cfg: Config, nraw, N, rng, material, which):
    """The search of :func:`_search_chunk` for one term (``diffuse`` or ``specular``)."""
    if material is not None:
        return _search_fixed(cfg, nraw, N, rng, material, which)
    fn = cfg.derived.formats["normal"]
    Nh = nraw * fn.ulp
    n = cfg.spec_exp
    if which == "diffuse":
        # analytic candidates, then perturbations, then rounding alignment
        bd = _Best(N.shape[:-1])
        Lc = diffuse_candidates(N, Nh)                                  # (T, P, 8, 3)
        dh = np.maximum(0, _dot(Nh[..., None, :], Lc))
        de = np.maximum(0, _dot(N[..., None, :], Lc))
        kd = _kmax(cfg, dh, de)
        k = np.stack([np.zeros_like(kd), kd, np.zeros_like(kd)], axis=-1)
        _evaluate(cfg, nraw, N, bd, "diffuse", Lc, k)
        Lp = _perturb(rng, bd.L, fn.ulp, REFINE)
        kp = np.broadcast_to(bd.k[..., None, :], Lp.shape).copy()
        kp[..., 1] = _kmax(cfg, np.maximum(0, _dot(Nh[..., None, :], Lp)),
                           np.maximum(0, _dot(N[..., None, :], Lp)))
        _evaluate(cfg, nraw, N, bd, "diffuse", Lp, kp)
        ka = _align_ks(cfg, bd.k, "diffuse", 2 * ALIGN)
        Lb = np.broadcast_to(bd.L[..., None, :], ka.shape)
        _evaluate(cfg, nraw, N, bd, "diffuse", Lb, ka)
        _table_stage(cfg, nraw, N, bd, "diffuse", 1.0, (0.0, 1.0, 0.0))
        Lp = _perturb(rng, bd.L, fn.ulp, 2 * REFINE)                    # at the aligned k's
        kp = np.broadcast_to(bd.k[..., None, :], Lp.shape)
        _evaluate(cfg, nraw, N, bd, "diffuse", Lp, kp)
        return bd
    # specular: 1-D in the angle a between H and N, per sign of the lean
    bs = _Best(N.shape[:-1])
    Hc = _specular_candidates(cfg, N, Nh)

    def spec_k(Hs):
        hw = _ipow(np.maximum(0, _dot(Nh[..., None, :], Hs)), n)
        ex = _ipow(np.maximum(0, _dot(N[..., None, :], Hs)), n)
        ks = _kmax(cfg, hw, ex)
        return np.stack([np.zeros_like(ks), np.zeros_like(ks), ks], axis=-1)

    kc = spec_k(Hc)
    _evaluate(cfg, nraw, N, bs, "specular", Hc, kc)
    Hp = _perturb(rng, bs.H, fn.ulp, REFINE)
    kp = spec_k(Hp)
    _evaluate(cfg, nraw, N, bs, "specular", Hp, kp)
    ka = _align_ks(cfg, bs.k, "specular", 2 * ALIGN)
    Hb = np.broadcast_to(bs.H[..., None, :], ka.shape)
    _evaluate(cfg, nraw, N, bs, "specular", Hb, ka)
    for kv in _free_ks(cfg):
        _table_stage(cfg, nraw, N, bs, "specular", 1.0, (0.0, 0.0, kv))
    Hp = _perturb(rng, bs.H, fn.ulp, 2 * REFINE)
    kp = np.broadcast_to(bs.k[..., None, :], Hp.shape)
    _evaluate(cfg, nraw, N, bs, "specular", Hp, kp)
    return bs


def _search_fixed(cfg: Config, nraw, N, rng, material, which):
    """:func:`_search_kind` for a fixed material: the same direction candidates, then the
    dot-table refinement (:func:`_table_stage`: directions are all that can move the
    output rounding) and small perturbations."""
    fn = cfg.derived.formats["normal"]
    Nh = nraw * fn.ulp
    I_l = float(material[0])
    k3 = np.asarray(material[1:], dtype=np.float64)

    def err(L, H, which):
        kk = np.broadcast_to(k3, L.shape)
        e = _errors(cfg, nraw, N, L, H, kk, I_l)
        return e[0] if which == "diffuse" else e[1], kk

    def stages(which, cand):
        """Candidates, the table stage, then a perturbation around the best: one kind."""
        best = _Best(N.shape[:-1])
        e, kk = err(cand, cand, which)
        best.update(e, cand, cand, kk)
        _table_stage(cfg, nraw, N, best, which, I_l, k3)
        V = _perturb(rng, best.L if which == "diffuse" else best.H, fn.ulp, 2 * REFINE,
                     16 * fn.ulp)
        e, kk = err(V, V, which)
        best.update(e, V, V, kk)
        return best

    if which == "diffuse":
        return stages("diffuse", diffuse_candidates(N, Nh))
    return stages("specular", _specular_candidates(cfg, N, Nh, I_l * k3[2]))


def prunable(cfg: Config) -> bool:
    """Whether :func:`point_bounds` covers ``cfg`` (not the shading options)."""
    return (cfg.shade_frac, cfg.shade_products, cfg.spec_table) == (0, "point", 0)


#: angle cells (between H and the exact normal, over [0, pi/2]) of :func:`point_bounds`;
#: the pruned search bounds every point with ``COARSE_CELLS`` first, then with
#: ``BOUND_CELLS`` only the points that the coarse bound does not already rule out
BOUND_CELLS = 96
COARSE_CELLS = 12


def point_bounds(cfg: Config, nraw, N, material=None, cells: int = BOUND_CELLS):
    """Upper bounds (LSB) of the diffuse and the specular error that *any* light can give
    at each lattice point, from its hardware normal ``nraw`` (raw, ``normal``) and exact
    unit normal ``N`` (..., 3) -- a proof per point, used to skip points whose error cannot
    exceed the largest found (:func:`worst_light` with ``prune``).  ``material`` fixed
    ``(I_l, k_a, k_d, k_s)`` or None (any in [0, 1]).  Returns ``None`` for the shading
    options (``shade_frac``, ``shade_products = triangle``, ``spec_table``), which it does
    not cover.

    With ``delta = N_hw - N`` (radial part ``d_r``, tangential ``d_t``), the light rounded
    half-up into ``normal`` (``|N_hw.(L_q - L)| <= |N_hw|_1 u / 2 = e_L``) and the dot
    rounded (``rho``: half an ulp of ``dot``, an ulp for ``floor``), ``|d_hw - d| <= |delta| +
    e_L + rho = e`` for either dot (``max(0, .)`` is 1-Lipschitz), so

    - diffuse ``<= |I^ k_a^ - I k_a| + |I^ k_d^ - I k_d| (1 + e) + I k_d e + rho_out`` (the
      products of the rounded ``I_l``, ``k`` are exact; the output's clamp to [0, top] is
      1-Lipschitz, as the reference's);
    - specular: per cell ``[psi0, psi1]`` of the angle between ``H`` and ``N`` (and one cell
      for ``psi > 90 deg``, where ``N.H <= 0``), ``h = cos psi <= cos psi0 = h1`` and
      ``|delta.H| <= |d_r| cos psi0 + |d_t| sin psi1``; the square-and-multiply chain, every
      product rounded (``rho``) and clamped into the dot format that holds the exact
      power: ``err' = err (2 h1^k + err) + rho`` (square), ``err (h1 + e) + h1^k e + rho``
      (times ``h``); then ``|I^ k_s^ - I k_s| (h1^n + err) + I k_s err + rho_out``.

    Free material: ``I k <= 1`` and ``|I^ k^ - I k| <= 2 l + l^2`` (``l`` half an ulp of
    ``light``).  ``cells``: the number of cells over [0, 90 deg]; the bound of a cell holds
    for its sub-cells, so fewer cells give a larger (still sound) bound, sooner."""
    if not prunable(cfg):
        return None
    fm = cfg.derived.formats
    fn, fl = fm["normal"], fm["light"]
    rho = (lambda f: f.ulp if cfg.rounding == "floor" else f.ulp / 2)  # noqa: E731
    rd, ro = rho(fm["dot"]), rho(fm["out"])
    if material is None:
        ul = fl.ulp / 2
        dk = 2 * ul + ul * ul
        da = dd = ds = dk
        ikd = iks = 1.0
    else:
        I, ka, kd, ks = (float(v) for v in material)
        q = lambda v: float(quantise_real(np.float64(v), fl)) * fl.ulp  # noqa: E731
        Iq = q(I)
        da, dd, ds = (abs(Iq * q(k) - I * k) for k in (ka, kd, ks))
        ikd, iks = I * kd, I * ks
    Nh = np.asarray(nraw, dtype=np.float64) * fn.ulp
    delta = Nh - N
    dn = np.linalg.norm(delta, axis=-1)
    dr = np.abs(_dot(delta, N))
    dt = np.sqrt(np.maximum(dn * dn - dr * dr, 0.0))
    eL = np.abs(Nh).sum(axis=-1) * fn.ulp / 2
    pad = 1 + 1e-12
    e = (dn + eL + rd) * pad
    ud = (da + dd * (1 + e) + ikd * e + ro) * pad
    # specular cells, on a trailing axis
    ps = np.linspace(0.0, math.pi / 2, cells + 1)
    c0 = np.minimum(1.0, np.cos(ps[:-1]) * pad)
    h1 = np.append(c0, 0.0)                    # beyond 90 deg the exact N.H is clipped to 0
    hr = np.append(c0, 1.0)                    # and |cos psi| <= 1 there
    s1 = np.append(np.minimum(1.0, np.sin(ps[1:]) * pad), 1.0)
    eh = ((dr[..., None] * hr + dt[..., None] * s1) + (eL + rd)[..., None]) * pad
    err, k = eh, 1
    for bit in bin(cfg.spec_exp)[3:]:
        err = (err * (2 * h1 ** k * pad + err) + rd) * pad
        k *= 2
        if bit == "1":
            err = (err * (h1 + eh) + h1 ** k * pad * eh + rd) * pad
            k += 1
    us = ((ds * (h1 ** k * pad + err) + iks * err + ro) * pad).max(axis=-1)
    top = 1.0 - fm["out"].ulp
    scale = 2.0 ** cfg.out_bits
    return np.minimum(ud, top) * scale * pad, np.minimum(us, top) * scale * pad


def hardware_normals(cfg: Config, tris, engine: str = "fast") -> np.ndarray:
    """Raw lattice normals (T, S, S, 3) of the bit-true model (they do not depend on the
    light: the processor runs under the default :class:`Light`)."""
    return run_raw(quantise_inputs(tris, cfg, Light()), cfg, engine).normals


def worst_light(cfg: Config, tris, raw_normals=None, exact=None, seed: int = 0,
                chunk: int = 8, progress=None, stop_above=None, material=None,
                prune: bool = False, prune_below=None) -> dict:
    """Worst light per triangle and lattice point (module docstring) for triangles ``tris``
    (T, 3, 3) [triangle][A, B, C][xyz], unit vertex normals.

    ``raw_normals``: the hardware lattice normals (T, S, S, 3) if already computed
    (:func:`hardware_normals` otherwise); ``exact``: the exact lattice (T, S, S, 3), default
    :func:`model.reference.normal_block` (the equal-angle reference, as ``model.errors``).
    ``material``: None -- ``I_l`` and the ``k``'s are free in [0, 1] (the worst over every
    light and material) -- or a fixed ``(I_l, k_a, k_d, k_s)`` (the worst over every light
    direction for that material, e.g. a scene's).
    ``progress(done, total)`` is called after every chunk; ``stop_above = (d, s)`` stops
    after the first chunk whose diffuse or specular maximum exceeds it (``stopped`` set).

    ``prune``: search only the points that can matter for the maximum -- points are taken
    in order of their proven per-point bound (:func:`point_bounds`), worst first, in
    batches of ``chunk`` x 32 points, and the search stops once every remaining point's
    bound is at most the largest error found (it cannot exceed it).  The maxima (and the
    reported triangle, point and light) are then those of the full search up to its
    randomness; ``per_triangle`` holds the maxima of the searched points only (NaN where
    none of a triangle's points was searched), ``points`` what was searched.  Falls back
    to the full search where :func:`point_bounds` does not apply.  ``prune_below = (d, s)``
    (with ``prune``): skip, too, every point whose bound is at most that (a target: such a
    point provably meets it); the maximum is then that of the points searched, and
    ``points[...]["largest_bound_not_searched"]`` bounds every other point.

    Returns a dict: ``diffuse`` / ``specular`` each with ``worst_light_max_lsb``, the worst
    ``triangle`` (index and vertex normals ``A``, ``B``, ``C``), lattice point ``point``
    ``(i, j)`` and ``light`` (``L``, ``H``, ``V``, ``I_l``, ``k_a``, ``k_d``, ``k_s``), and
    ``per_triangle`` (T,) maxima; ``triangles`` checked, ``seconds``, ``ms_per_triangle``.
    """
    from . import reference as ref
    tris = np.asarray(tris, dtype=np.float64)
    T = len(tris)
    t0 = time.perf_counter()
    if raw_normals is None:
        raw_normals = hardware_normals(cfg, tris)
    if exact is None:
        exact = ref.normal_block(tris[:, 0], tris[:, 1], tris[:, 2], cfg.w)
    rng = np.random.default_rng(seed)
    per = {"diffuse": np.full(T, np.nan), "specular": np.full(T, np.nan)}
    worst = {"diffuse": None, "specular": None}
    done = 0
    stopped = False
    bounds = None
    if prune and T:
        nraw_all, N_all, ij = _points(cfg, raw_normals, exact)
        bounds = point_bounds(cfg, nraw_all, N_all, material, COARSE_CELLS)
    if bounds is not None:
        done, stopped, points = _pruned(cfg, tris, nraw_all, N_all, ij, bounds, rng, material,
                                        32 * chunk, stop_above, per, worst, prune_below)
        if progress:
            progress(done, T)
    for a in range(0, T if bounds is None else 0, chunk):
        b = min(T, a + chunk)
        nraw, N, ij = _points(cfg, raw_normals[a:b], exact[a:b])
        bd, bs = _search_chunk(cfg, nraw, N, rng, material)
        for key, best in (("diffuse", bd), ("specular", bs)):
            per[key][a:b] = best.err.max(axis=-1)
            t, p = np.unravel_index(int(np.argmax(best.err)), best.err.shape)
            _record(worst, key, best, t, p, a + t, tris, ij[p], material)
        done = b
        if progress:
            progress(done, T)
        if stop_above is not None and (np.nanmax(per["diffuse"][:b]) > stop_above[0] or
                                       np.nanmax(per["specular"][:b]) > stop_above[1]):
            stopped = b < T
            break
    dt = time.perf_counter() - t0
    out = {"triangles": int(done), "seconds": dt,
           "material": "any (I_l, k's in [0, 1])" if material is None else
           dict(zip(("I_l", "k_a", "k_d", "k_s"), map(float, material))),
           "ms_per_triangle": 1e3 * dt / max(done, 1), "seed": seed, "note": WORST_LIGHT_NOTE,
           "h_rule": "H any unit vector; the light reported is L = V = H (specular) and "
                     "H = V = L (diffuse)"}
    if stopped:
        out["stopped"] = True
    if bounds is not None:
        out["points"] = points
    for key in ("diffuse", "specular"):
        w = worst[key] or {"worst_light_max_lsb": 0.0}
        w["per_triangle"] = per[key][:done]
        out[key] = w
    return out


def _record(worst, key, best, t, p, tri, tris, ij, material):
    """Keep ``best``'s entry (t, p) -- triangle ``tri``, lattice point ``ij`` -- as the worst
    of ``key`` if it is."""
    e = float(best.err[t, p])
    if worst[key] is None or e > worst[key]["worst_light_max_lsb"]:
        L, H, k = best.L[t, p], best.H[t, p], best.k[t, p]
        worst[key] = {
            "worst_light_max_lsb": e,
            "triangle": {"index": int(tri), "A": tris[tri, 0].tolist(),
                         "B": tris[tri, 1].tolist(), "C": tris[tri, 2].tolist()},
            "point": [int(ij[0]), int(ij[1])],
            "light": {"L": L.tolist(), "H": H.tolist(), "V": (2 * _dot(L, H) * H - L).tolist(),
                      "I_l": 1.0 if material is None else float(material[0]),
                      "k_a": float(k[0]), "k_d": float(k[1]), "k_s": float(k[2])},
        }


def _pruned(cfg, tris, nraw, N, ij, bounds, rng, material, batch, stop_above, per, worst,
            below=None):
    """The pruned search of :func:`worst_light` (``prune``): per term, points in order of
    their bound, worst first, in batches, until the next bound is at most the largest error
    found (or ``stop_above`` is exceeded).  Fills ``per`` and ``worst``; returns ``(done,
    stopped, points)``: triangles covered, whether it stopped early, and per term the
    points searched, the points in all and the largest bound of the points not searched."""
    T, P = N.shape[:2]
    ud, us = bounds
    points = {"total": int(T * P)}
    stopped = False
    seen = np.zeros(T, dtype=bool)
    nr2, N2 = nraw.reshape(-1, 3), N.reshape(-1, 3)
    for key, U in (("specular", us), ("diffuse", ud)):
        flat = U.reshape(-1).copy()
        done_pt = np.zeros(len(flat), dtype=bool)
        refined = key == "diffuse"              # the specular bounds are coarse at first
        cur = -1.0
        floor = -1.0 if below is None else float(below[0 if key == "diffuse" else 1])
        n_searched = 0
        limit = None if stop_above is None else stop_above[0 if key == "diffuse" else 1]
        while not stopped:
            open_ = np.flatnonzero(~done_pt & (flat > max(cur, floor)))
            if not len(open_):
                break
            if not refined and n_searched:
                # the fine bounds, only where the coarse ones leave the point open
                fine = point_bounds(cfg, nr2[open_], N2[open_], material, BOUND_CELLS)[1]
                flat[open_] = np.minimum(flat[open_], fine)
                refined = True
                continue
            sel = open_[np.argsort(-flat[open_], kind="stable")[:batch]]
            done_pt[sel] = True
            n_searched += len(sel)
            t, p = np.divmod(sel, P)
            best = _search_kind(cfg, nraw[t, p][None], N[t, p][None], rng, material, key)
            err = best.err[0]
            np.fmax.at(per[key], t, err)
            seen[t] = True
            j = int(np.argmax(err))
            _record(worst, key, best, 0, j, t[j], tris, ij[p[j]], material)
            cur = max(cur, float(err[j]))
            if limit is not None and cur > limit:
                stopped = True
        rest = flat[~done_pt]
        points[key] = {"searched": int(n_searched),
                       "largest_bound_not_searched": float(rest.max()) if len(rest) else 0.0}
        if stopped:
            break
    done = int(seen.sum()) if stopped else T
    return done, stopped, points


def light_of(entry: dict) -> Light:
    """The :class:`Light` of a ``worst_light`` report entry (to re-run it through the API)."""
    lt = entry["light"]
    return Light(L=tuple(lt["L"]), H=tuple(lt["H"]), I_l=lt["I_l"], k_a=lt["k_a"],
                 k_d=lt["k_d"], k_s=lt["k_s"])
