"""Seeded test triangles: random vertex-normal triples within ``theta_max`` and the named
extremes of DESIGN §7.5.  Shapes: (N, 3, 3) = [triangle][vertex A, B, C][xyz], unit rows."""
from __future__ import annotations

import math

import numpy as np

from .api import Light, edge_angles

__all__ = ["random_unit", "rotate_towards", "random_triangles", "extreme_triangles",
           "random_lights", "extreme_lights"]


def random_unit(rng: np.random.Generator, n: int) -> np.ndarray:
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def rotate_towards(a: np.ndarray, direction: np.ndarray, ang) -> np.ndarray:
    """Unit vectors at angle ``ang`` from unit ``a``, in the plane of ``a`` and ``direction``."""
    d = direction - a * np.sum(direction * a, axis=-1, keepdims=True)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    ang = np.asarray(ang, dtype=np.float64)[..., None]
    return a * np.cos(ang) + d * np.sin(ang)


def random_triangles(n: int, theta_max_deg: float, seed: int = 0, spread: str = "uniform") -> np.ndarray:
    """``n`` random triangles whose three edges all span at most ``theta_max_deg``.

    A is uniform on the sphere; B and C lie at angles drawn uniformly in [0, theta_max]
    (``spread='uniform'``) or with density rising towards theta_max (``'wide'``) in random
    directions; triples with a wider edge BC are redrawn.
    """
    rng = np.random.default_rng(seed)
    tm = math.radians(theta_max_deg)
    out = np.empty((0, 3, 3))
    while len(out) < n:
        m = 2 * (n - len(out)) + 16
        a = random_unit(rng, m)
        u1, u2 = rng.uniform(size=m), rng.uniform(size=m)
        if spread == "wide":
            u1, u2 = np.sqrt(u1), np.sqrt(u2)
        b = rotate_towards(a, random_unit(rng, m), u1 * tm)
        c = rotate_towards(a, random_unit(rng, m), u2 * tm)
        tri = np.stack([a, b, c], axis=1)
        ok = (edge_angles(tri) <= tm * (1 - 1e-12)).all(axis=-1)
        out = np.concatenate([out, tri[ok]])
    return out[:n]


def extreme_triangles(theta_max_deg: float) -> dict:
    """Named corner cases (each (1, 3, 3)) for a given theta_max.  ``over_theta_max`` has an
    edge 0.5 deg wider than theta_max: valid only with ``strict=False`` (raises the flag)."""
    tm = math.radians(theta_max_deg)
    ex, ey, ez = np.eye(3)
    r = lambda a, d, t: rotate_towards(a[None], d[None], t)[0]  # noqa: E731
    cases = {
        "theta0_all_equal": (ez, ez, ez),
        "theta0_axis_x": (ex, ex, ex),
        "theta0_negative": (-ey, -ey, -ey),
        "tiny_spread": (ez, r(ez, ex, 1e-5), r(ez, ey, 1e-5)),
        "edge_at_theta_max": (ez, r(ez, ex, tm), ez),
        "equilateral_theta_max": _equilateral(tm),
        "components_pm1": (ex, r(ex, ey, tm), r(ex, ey, tm * 0.5)),
        "components_neg1": (-ex, -ex, r(-ex, -ez, tm)),
        "axis_aligned_mixed": (-ez, r(-ez, ex, tm * 0.5), r(-ez, -ey, tm * 0.5)),
        "degenerate_line": (ez, r(ez, ex, tm * 0.5), r(ez, ex, tm)),
        "over_theta_max": (ez, r(ez, ex, tm + math.radians(0.5)), ez),
    }
    if theta_max_deg == 90.0:
        cases["octant"] = (ex, ey, ez)
        cases["octant_negative"] = (-ex, -ey, -ez)
    return {k: np.array([v], dtype=np.float64) for k, v in cases.items()}


def _equilateral(side: float):
    """Spherical equilateral triangle with the given side, around +z."""
    # vertices at polar angle rho, azimuths 0, 120, 240: cos(side) = cos^2 rho + sin^2 rho cos 120
    cs = math.cos(side)
    sin2 = (1 - cs) / 1.5
    rho = math.asin(math.sqrt(min(1.0, sin2)))
    vs = []
    for k in range(3):
        az = 2 * math.pi * k / 3
        vs.append(np.array([math.sin(rho) * math.cos(az), math.sin(rho) * math.sin(az), math.cos(rho)]))
    return tuple(vs)


def random_lights(tris: np.ndarray, seed: int = 0) -> Light:
    """Per-triangle light: L within 60 deg of the triangle's mean normal (mostly lit), a
    viewer within 60 deg too, H their half-vector; I_l, k_a, k_d, k_s random in [0, 1]."""
    rng = np.random.default_rng(seed + 7919)
    n = len(tris)
    mean = tris.sum(axis=1)
    ln = np.linalg.norm(mean, axis=-1, keepdims=True)
    mean = np.where(ln > 1e-9, mean / np.where(ln > 1e-9, ln, 1), np.array([0, 0, 1.0]))
    L = rotate_towards(mean, random_unit(rng, n), rng.uniform(0, math.radians(60), n))
    V = rotate_towards(mean, random_unit(rng, n), rng.uniform(0, math.radians(60), n))
    H = L + V
    H /= np.linalg.norm(H, axis=-1, keepdims=True)
    I_l = rng.uniform(0.5, 1.0, n)
    k_a = rng.uniform(0.0, 0.3, n)
    k_d = rng.uniform(0.3, 1.0, n)
    k_s = rng.uniform(0.0, 1.0, n)
    return Light(L=L, H=H, I_l=I_l, k_a=k_a, k_d=k_d, k_s=k_s)


def extreme_lights(tris: np.ndarray) -> dict:
    """Lights for the corner cases: head-on full intensity (saturates diffuse and specular),
    light behind the surface (diffuse = I_l k_a, specular 0), all coefficients 0."""
    mean = tris.sum(axis=1)
    mean /= np.linalg.norm(mean, axis=-1, keepdims=True)
    return {
        "head_on_saturating": Light(L=mean, H=mean, I_l=1.0, k_a=1.0, k_d=1.0, k_s=1.0),
        "behind": Light(L=-mean, H=-mean, I_l=1.0, k_a=0.25, k_d=1.0, k_s=1.0),
        "dark": Light(L=mean, H=mean, I_l=0.0, k_a=0.0, k_d=0.0, k_s=0.0),
    }
