"""Error of the bit-true model against the float reference (DESIGN §8), and the error
bound derived from the formats and the fit errors (``model.bounds``).

Metrics, over the valid lattice points of every triangle:

- ``normals.max_angle_deg`` / ``rms_angle_deg``: angle between model and exact normal;
- ``normals.max_len_err``: max | |N| - 1 | of the model normals;
- ``normals.max_ulp``: max component error in ulp of ``normal``;
- ``diffuse.max_lsb`` / ``specular.max_lsb``: max |raw - exact * 2^O| in output LSBs
  (the exact value is real-valued, so rounding alone contributes up to 0.5 LSB with
  ``half_up`` and 1 LSB with ``floor``);
- ``diffuse.worst_light_max_lsb`` / ``specular.worst_light_max_lsb`` (with
  ``worst_light_triangles`` > 0): the same error under the worst light found per lattice
  point -- every direction, ``I_l`` and ``k``'s in [0, 1] (:func:`model.worst_light.worst_light`)
  -- on a subset of the test set; ``diffuse.worst_light`` / ``specular.worst_light`` name
  the worst triangle (A, B, C), lattice point (i, j) and light (L, H, V, I_l, k's).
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


def worst_light_subset(tris: np.ndarray, n_extremes: int, k: int) -> np.ndarray:
    """Indices of the test set ``tris`` checked under the worst light, ``k`` in all (fewer if
    the set is smaller): every distinct extreme triangle first (the last ``n_extremes`` rows
    repeat each extreme once per extreme light, and the light does not matter here), then
    evenly spaced random ones."""
    if k <= 0:
        return np.zeros(0, dtype=np.int64)
    n_rand = len(tris) - n_extremes
    ext = tris[n_rand:].reshape(n_extremes, -1)
    _, first = np.unique(ext, axis=0, return_index=True)
    ext_idx = n_rand + np.sort(first)[:k]
    m = k - len(ext_idx)
    rnd = np.unique(np.linspace(0, n_rand - 1, min(m, n_rand)).astype(np.int64)) \
        if m > 0 and n_rand > 0 else np.zeros(0, dtype=np.int64)
    return np.concatenate([ext_idx, rnd])


def worst_light_metrics(cfg: Config, tris: np.ndarray, raw_normals: np.ndarray,
                        progress=None) -> dict:
    """:func:`model.worst_light.worst_light` over ``tris`` (free material) as the
    ``worst_light`` part of :func:`measure`'s result: per ``diffuse``/``specular`` the
    maximum and the worst triangle, point and light; plus the cost."""
    from .worst_light import worst_light
    # the extremes repeat one triangle under several lights: the normals are the same
    _, first = np.unique(tris.reshape(len(tris), -1), axis=0, return_index=True)
    first = np.sort(first)
    r = worst_light(cfg, tris[first], raw_normals=raw_normals[first], progress=progress)
    out = {"triangles": r["triangles"], "seconds": r["seconds"],
           "ms_per_triangle": r["ms_per_triangle"], "note": r["note"], "h_rule": r["h_rule"],
           "material": r["material"]}
    for key in ("diffuse", "specular"):
        e = dict(r[key])
        e.pop("per_triangle", None)
        if "triangle" in e:                       # index into ``tris``
            e["triangle"] = dict(e["triangle"], index=int(first[e["triangle"]["index"]]))
        out[key] = e
    return out


def measure(cfg: Config, n_triangles: int = 2000, seed: int = 1, engine: str = "fast",
            with_bound: bool = True, worst_light_triangles: int = 0, progress=None) -> dict:
    """Run the model on the seeded test set and report the DESIGN §8 metrics (a JSON-able
    dict; see the module docstring), the polynomial errors and the derived bound.
    ``worst_light_triangles``: how many triangles of the set (:func:`worst_light_subset`)
    to check under the worst light as well (0: none); ``progress(done, total)`` reports
    that check."""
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
    if worst_light_triangles > 0:
        n_ext = len(tris) - n_triangles
        idx = worst_light_subset(tris, n_ext, worst_light_triangles)
        wl = worst_light_metrics(cfg, tris[idx], raw.normals[idx], progress)
        for key in ("diffuse", "specular"):
            e = wl.pop(key)
            res[key]["worst_light_max_lsb"] = e.pop("worst_light_max_lsb")
            if "triangle" in e:                   # index into the whole test set
                e["triangle"]["index"] = int(idx[e["triangle"]["index"]])
            res[key]["worst_light"] = e
        res["worst_light"] = wl
    res["poly"] = poly_report(cfg)
    res["model_seconds"] = dt
    if with_bound:
        from .bounds import error_bound
        res["bound"] = error_bound(cfg)
    return res
