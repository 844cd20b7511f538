"""Numerical stability of a row unit as a function of the angle theta between its ends.

For each theta (from 0 to beyond theta_max) the basic block (or the baseline's row unit)
runs in the fast engine on end-normal pairs at exactly that angle in 64 orientations; the
error of its points against the exact equal-angle row (slerp; for the baseline its own
exact lerp-and-normalise row too), the out-of-range flag rate, and the quantisation site
with the largest first-order error term at that angle (``model.bounds.site_terms``): the
signal that loses the bits.
"""
from __future__ import annotations

import math

import numpy as np

from . import reference as ref
from .blocks import basic_block, lerp_row
from .bounds import site_terms
from .config import Config
from .fixed import IntBackend, quantise_real
from .triangles import random_unit, rotate_towards

__all__ = ["theta_scan"]


def _pairs_at(theta: float, n: int = 64, seed: int = 9):
    rng = np.random.default_rng(seed)
    a = random_unit(rng, n)
    b = rotate_towards(a, random_unit(rng, n), np.full(n, theta))
    return a, b


def theta_scan(cfg: Config, thetas_deg) -> list:
    """Rows ``{theta_deg, max_angle_deg, own_max_angle_deg, flag_rate, dominant_site,
    dominant_term}`` for each angle."""
    fn = lerp_row if cfg.arch == "lerp" else basic_block
    fm = cfg.derived.formats["normal"]
    out = []
    for th in thetas_deg:
        a, b = _pairs_at(math.radians(th))
        be = IntBackend(cfg.rounding, cfg.overflow)
        na, nb = be.value(quantise_real(a, fm), fm), be.value(quantise_real(b, fm), fm)
        rows, flag = fn(be, cfg, na, nb)
        got = be.raw_of(rows) * fm.ulp
        exact = ref.slerp_row(a, b, cfg.w)
        ang = np.degrees(ref.angle(got, exact))
        if cfg.arch == "lerp":
            t = (np.arange(cfg.w) / (cfg.w - 1))[:, None]
            lin = (1 - t) * a[:, None] + t * b[:, None]
            own = lin / np.linalg.norm(lin, axis=-1, keepdims=True)
            own_ang = np.degrees(ref.angle(got, own))
        else:
            own_ang = ang
        terms = site_terms(cfg, fn, a, b)
        dom = max(terms.items(), key=lambda kv: float(kv[1][0].max())) if terms else (None, (np.zeros(1), {}))
        out.append({"theta_deg": float(th), "max_angle_deg": float(ang.max()),
                    "own_max_angle_deg": float(own_ang.max()),
                    "flag_rate": float(np.mean(be.raw_of(flag) != 0)),
                    "dominant_site": dom[0], "dominant_term": float(dom[1][0].max())})
    return out
