"""Error of the bit-true model against the float reference (DESIGN §8), and the error
bound derived from the formats and the fit errors (``model.bounds``).

Metrics, over the valid lattice points of every triangle:

- ``normals.max_angle_deg`` / ``rms_angle_deg``: angle between model and exact normal;
- ``normals.max_len_err``: max | |N| - 1 | of the model normals;
- ``normals.max_ulp``: max component error in ulp of ``normal``;
- ``diffuse.max_lsb`` / ``specular.max_lsb``: max |raw - exact * 2^O| in output LSBs
  (the exact value is real-valued, so rounding alone contributes up to 0.5 LSB with
  ``half_up`` and 1 LSB with ``floor``).
"""
from __future__ import annotations

import time

import numpy as np

from . import reference as ref
from .api import Light, quantise_inputs, run_raw, validate_triangles
from .blocks import lattice_map
from .config import Config
from .triangles import extreme_lights, extreme_triangles, random_lights, random_triangles

__all__ = ["compare", "measure", "test_set"]


def exact_normals(cfg: Config, tris: np.ndarray, own: bool = False) -> np.ndarray:
    """The float reference lattice: equal-angle (slerp) normals, or with ``own`` for the
    lerp baseline its own exact counterpart (lerp-and-normalise in float64)."""
    if own and cfg.arch == "lerp":
        return ref.lerp_normalise_block(tris[:, 0], tris[:, 1], tris[:, 2], cfg.w)
    return ref.normal_block(tris[:, 0], tris[:, 1], tris[:, 2], cfg.w)


def compare(cfg: Config, tris: np.ndarray, light: Light, raw, own: bool = False) -> dict:
    """Metrics of raw model outputs ``raw`` (a RawResult) for triangles ``tris`` against
    the equal-angle reference (or, with ``own``, the architecture's own exact maths)."""
    fm = cfg.derived.formats
    valid = lattice_map(cfg.w)[3]
    exact = exact_normals(cfg, tris, own)
    # outputs saturate at the largest code (1 - 2^-O): so does the reference
    dif_ref, spe_ref = ref.shade_light(exact, light, cfg.spec_exp, cfg.out_bits)
    model_n = raw.normals * fm["normal"].ulp
    mv, ev = model_n[:, valid], exact[:, valid]
    ang = np.degrees(ref.angle(mv, ev))
    lens = np.linalg.norm(mv, axis=-1)
    comp_ulp = np.abs(raw.normals[:, valid] - ev * 2.0 ** fm["normal"].frac_bits)
    scale_o = 2.0 ** fm["out"].frac_bits
    dl = np.abs(raw.diffuse[:, valid] - dif_ref[:, valid] * scale_o)
    sl = np.abs(raw.specular[:, valid] - spe_ref[:, valid] * scale_o)
    worst = np.unravel_index(int(np.argmax(ang)), ang.shape) if ang.size else (0, 0)
    return {
        "normals": {"max_angle_deg": float(ang.max()), "rms_angle_deg": float(np.sqrt(np.mean(ang ** 2))),
                    "max_len_err": float(np.max(np.abs(lens - 1))), "max_ulp": float(comp_ulp.max()),
                    "worst_triangle": int(worst[0])},
        "diffuse": {"max_lsb": float(dl.max()), "rms_lsb": float(np.sqrt(np.mean(dl ** 2)))},
        "specular": {"max_lsb": float(sl.max()), "rms_lsb": float(np.sqrt(np.mean(sl ** 2)))},
        "flags": int(np.count_nonzero(raw.flag)),
    }


def test_set(cfg: Config, n_triangles: int, seed: int = 1):
    """The fixed seeded evaluation set: random triangles within theta_max (half uniform,
    half biased towards wide spreads) with random lights, plus every in-range extreme
    under each extreme light.  Returns ``(tris, light)`` with per-triangle light arrays."""
    h = n_triangles // 2
    tris = [random_triangles(h, cfg.theta_max_deg, seed), 
            random_triangles(n_triangles - h, cfg.theta_max_deg, seed + 1, spread="wide")]
    lights = [random_lights(tris[0], seed), random_lights(tris[1], seed + 1)]
    for name, t in extreme_triangles(cfg.theta_max_deg).items():
        if name == "over_theta_max":
            continue
        for lt in extreme_lights(t).values():
            tris.append(t)
            lights.append(lt)
    allt = np.concatenate(tris)

    def cat(field, shape):
        return np.concatenate([np.broadcast_to(np.asarray(getattr(l, field), dtype=np.float64),
                                               (len(t),) + shape) for l, t in zip(lights, tris)])
    light = Light(L=cat("L", (3,)), H=cat("H", (3,)), I_l=cat("I_l", ()), k_a=cat("k_a", ()),
                  k_d=cat("k_d", ()), k_s=cat("k_s", ()))
    return allt, light


def poly_report(cfg: Config) -> dict:
    d = cfg.derived
    out = {}
    for func, p in d.polys.items():
        e = {"degree": p.degree, "var": p.var, "max_abs_err": p.max_abs_err,
             "max_rel_err": p.max_rel_err, "fit_max_abs_err": p.fit_max_abs_err,
             "fit_max_rel_err": p.fit_max_rel_err, "coeffs": list(p.coeffs)}
        if func in d.printed:
            e.update(d.printed[func])
        out[func] = e
    return out


def measure(cfg: Config, n_triangles: int = 2000, seed: int = 1, engine: str = "fast",
            with_bound: bool = True) -> dict:
    """Run the model on the seeded test set and report the DESIGN §8 metrics (a JSON-able
    dict; see the module docstring), the polynomial errors and the derived bound."""
    tris, light = test_set(cfg, n_triangles, seed)
    validate_triangles(tris, cfg, strict=True)
    raw_in = quantise_inputs(tris, cfg, light)
    t0 = time.perf_counter()
    raw = run_raw(raw_in, cfg, engine)
    dt = time.perf_counter() - t0
    res = {"config": cfg.to_dict(), "triangles": int(len(tris)), "seed": seed, "engine": engine}
    res.update(compare(cfg, tris, light, raw))
    # arithmetic error alone, against the architecture's own exact maths (for the paper's
    # processor that is the equal-angle reference itself)
    res["own"] = compare(cfg, tris, light, raw, own=True) if cfg.arch == "lerp" else \
        {k: res[k] for k in ("normals", "diffuse", "specular")}
    res["poly"] = poly_report(cfg)
    res["model_seconds"] = dt
    if with_bound:
        from .bounds import error_bound
        res["bound"] = error_bound(cfg)
    return res
