"""Sizing a configuration for a scene: the scene's lights, the accuracy and cost metrics, the
choice of ``theta_max`` and ``w``, and the search for the cheapest configuration with the
proof that every next-cheaper step fails (the last step of scene sizing, :mod:`model.scene`).

:func:`search` finds the minimal configuration (see its docstring for the cost metric and
the order of the knobs) and the proof that every next-cheaper step fails; ``theta_max``
and ``w`` come first from the scene (:func:`choose_theta`, :func:`choose_w`).

Accuracy metric (:class:`Evaluator`): max |model - float reference| of diffuse and specular
in output LSBs over the valid lattice points of every scene triangle, the float reference
being ``model.reference``'s equal-angle block and exact shading, saturated at the top output
code as in ``model.errors.compare`` (the tests check that the two agree).  Lights
(``Evaluator(mode=...)``): ``worst`` (the default of ``chebyshade scene``) -- per lattice
point the worst light direction found for the scene's material
(:func:`model.worst_light.worst_light`), so the target holds for every light position --
searched only where it can matter: points whose proven per-point bound
(:func:`model.worst_light.point_bounds`) is within the target or below the worst found are
skipped, and the figure is the larger of the worst found and the bound of the skipped points
(the pass/fail decision is the full search's; each of the built-in scenes and the shared
meshes is sized in 8-45 s); ``scene`` -- the scene light and ``probe_lights`` extra seeded
lights only.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from .api import InputError, Light, quantise_inputs, run_raw
from .camera import Camera, screen_sizes
from .config import Config, ConfigError, preset
from .mesh import SceneError
from .split import split_count, spread_deg

__all__ = ["scene_light", "probe_lights", "Target", "Evaluator", "MODES", "WORST_CHUNK",
           "cost_of", "cheaper", "THETA_LADDER", "KNOBS", "choose_theta", "choose_w",
           "SearchResult", "search"]


# --- lights -----------------------------------------------------------------------------------
def scene_light(cam: Camera, tri_pos, L=None, I_l=1.0, k_a=0.1, k_d=0.7, k_s=0.3) -> Light:
    """The scene's light per triangle: directional ``L`` (world space; default upper left of
    the viewer) and ``H = (L + V)/|L + V|`` with ``V`` towards the eye from the centroid."""
    eye, r, u, f = cam.basis()
    if L is None:
        L = -0.45 * r + 0.6 * u - 0.65 * f
    L = np.asarray(L, dtype=np.float64)
    if not np.isfinite(L).all() or np.linalg.norm(L) == 0:
        raise InputError(f"light direction must be a non-zero finite vector, not {L.tolist()}")
    L = L / np.linalg.norm(L)
    V = eye - np.asarray(tri_pos).mean(axis=1)
    V /= np.linalg.norm(V, axis=-1, keepdims=True)
    H = L + V
    hn = np.linalg.norm(H, axis=-1, keepdims=True)
    H = np.where(hn > 1e-9, H / np.where(hn > 1e-9, hn, 1), V)
    n = len(tri_pos)
    return Light(L=np.broadcast_to(L, (n, 3)).copy(), H=H, I_l=I_l, k_a=k_a, k_d=k_d, k_s=k_s)


def probe_lights(tri_nrm, base: Light, k: int, seed: int = 1) -> list:
    """``k`` extra seeded lights per triangle (the scene's material): ``L`` and the viewer
    within 80 deg of the triangle's mean normal, ``H`` their half vector -- lights that
    move over the surface, so that the size does not hinge on one light position."""
    from .triangles import random_unit, rotate_towards
    rng = np.random.default_rng(seed)
    n = len(tri_nrm)
    mean = tri_nrm.sum(axis=1)
    mean /= np.linalg.norm(mean, axis=-1, keepdims=True)
    out = []
    for _ in range(k):
        L = rotate_towards(mean, random_unit(rng, n), rng.uniform(0, math.radians(80), n))
        V = rotate_towards(mean, random_unit(rng, n), rng.uniform(0, math.radians(80), n))
        H = L + V
        H /= np.linalg.norm(H, axis=-1, keepdims=True)
        out.append(Light(L=L, H=H, I_l=base.I_l, k_a=base.k_a, k_d=base.k_d, k_s=base.k_s))
    return out


# --- accuracy ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class Target:
    """Accuracy target in output LSBs (max |model - float reference|)."""

    diffuse_lsb: float = 1.0
    specular_lsb: float = 2.0

    def met(self, m: dict) -> bool:
        return m["diffuse_lsb"] <= self.diffuse_lsb and m["specular_lsb"] <= self.specular_lsb


class Evaluator:
    """Max diffuse/specular error of configurations on fixed scene triangles and lights.

    The float reference depends only on ``w`` (and the light, exponent and output width,
    fixed per scene), so it is computed once per ``w`` and reused.  Triangles are taken
    widest spread first in chunks, and an evaluation stops at the first chunk that misses
    the target (``early_exit``): a failing configuration is rejected cheaply, a passing one
    is checked on every triangle.
    """

    def __init__(self, tris, lights: list, spec_exp: int, out_bits: int, target: Target,
                 chunk: int = 1024, mode: str = "scene", material=None, progress=None):
        if mode not in MODES:
            raise ValueError(f"Evaluator mode must be one of {list(MODES)}, not {mode!r}")
        order = np.argsort(-spread_deg(tris), kind="stable")
        self.tris = np.asarray(tris)[order]
        self.lights = [_take_light(l, order, len(tris)) for l in lights]
        self.spec_exp, self.out_bits, self.target, self.chunk = spec_exp, out_bits, target, chunk
        self.mode = mode
        if mode == "worst":
            if material is None:
                l0 = lights[0]
                material = tuple(float(np.asarray(getattr(l0, k)).reshape(-1)[0])
                                 for k in ("I_l", "k_a", "k_d", "k_s"))
            # the worst-light search is ~100x the cost of one light: smaller chunks, so
            # that a failing configuration stops early
            self.chunk = min(chunk, WORST_CHUNK)
        self.material = material
        self.progress = progress
        self._exact = {}
        self._ref = {}
        self.cache = {}
        self.evaluations = 0
        self.seconds = 0.0

    def _chunks(self):
        n = len(self.tris)
        return [(i, min(n, i + self.chunk)) for i in range(0, n, self.chunk)]

    def reference(self, w: int, li: int, c: int):
        key = (w, li, c)
        if key not in self._ref:
            from .render import reference_textures
            a, b = self._chunks()[c]
            lt = _take_light(self.lights[li], np.arange(a, b), len(self.tris))
            d, s = reference_textures(self.tris[a:b], w, lt, self.spec_exp, self.out_bits)
            self._ref[key] = (d, s)
        return self._ref[key]

    def describe(self) -> dict:
        """What the evaluator measures under (for reports)."""
        if self.mode == "worst":
            from .worst_light import WORST_LIGHT_NOTE
            return {"mode": "worst", "material": dict(zip(("I_l", "k_a", "k_d", "k_s"),
                                                          self.material)),
                    "what": "the worst light direction found per lattice point for the scene's "
                            "material (model.worst_light): " + WORST_LIGHT_NOTE + "; without "
                            "the shading options, points "
                            "whose proven bound (model.worst_light.point_bounds) is within the "
                            "target or the worst found are not searched, the figure is then the "
                            "larger of the worst found and their bound"}
        return {"mode": "scene", "lights": len(self.lights),
                "what": "the scene light and the seeded probe lights only"}

    def exact(self, w: int, c: int):
        key = (w, c)
        if key not in self._exact:
            from . import reference as ref
            a, b = self._chunks()[c]
            t = self.tris[a:b]
            self._exact[key] = ref.normal_block(t[:, 0], t[:, 1], t[:, 2], w)
        return self._exact[key]

    def _worst(self, cfg: Config, early_exit: bool) -> dict:
        """The worst-light criterion.  Where :func:`model.worst_light.point_bounds` covers
        the configuration, one pruned search over every triangle (``worst_light(...,
        prune=True)``: points in order of their proven per-point bound, so that only those
        that can hold the maximum are searched; a failing configuration stops at the first
        batch over the target); else chunk by chunk, the widest triangles first."""
        from .worst_light import prunable, worst_light
        dmax = smax = 0.0
        done = 0
        worst = {}
        light0 = self.lights[0]
        chunks = self._chunks()
        stop = (self.target.diffuse_lsb, self.target.specular_lsb) if early_exit else None

        def raw_of(a, b):
            lt = _take_light(light0, np.arange(a, b), len(self.tris))
            return run_raw(quantise_inputs(self.tris[a:b], cfg, lt), cfg).normals

        pruned = prunable(cfg)
        if pruned:
            raw = np.concatenate([raw_of(a, b) for a, b in chunks])
            ex = np.concatenate([self.exact(cfg.w, c) for c in range(len(chunks))])
            tgt = (self.target.diffuse_lsb, self.target.specular_lsb)
            runs = [(0, lambda: worst_light(cfg, self.tris, raw_normals=raw, exact=ex,
                                            material=self.material, seed=0, prune=True,
                                            stop_above=stop, prune_below=tgt))]
        else:
            runs = [(a, lambda a=a, b=b, c=c: worst_light(
                cfg, self.tris[a:b], raw_normals=raw_of(a, b), exact=self.exact(cfg.w, c),
                material=self.material, seed=c)) for c, (a, b) in enumerate(chunks)]
        found = {"diffuse": 0.0, "specular": 0.0}
        for a, run in runs:
            r = run()
            best = {"diffuse": dmax, "specular": smax}
            for key in ("diffuse", "specular"):
                v = r[key]["worst_light_max_lsb"]
                found[key] = max(found[key], v)
                if pruned and key in r["points"]:
                    # the points not searched are bounded (below the target): the figure is
                    # the larger of the worst found and that bound
                    v = max(v, r["points"][key]["largest_bound_not_searched"])
                if key not in worst or v > best[key]:
                    e = {k: r[key][k] for k in ("worst_light_max_lsb", "point", "light")
                         if k in r[key]}
                    if "triangle" in r[key]:          # index among the evaluator's triangles
                        e["triangle"] = dict(r[key]["triangle"],
                                             index=int(a + r[key]["triangle"]["index"]))
                    worst[key] = e
                    best[key] = max(best[key], v)
            dmax, smax = best["diffuse"], best["specular"]
            done = a + r["triangles"]
            if self.progress:
                self.progress(done, len(self.tris))
            if early_exit and not self.target.met({"diffuse_lsb": dmax, "specular_lsb": smax}):
                break
        m = {"diffuse_lsb": dmax, "specular_lsb": smax, "triangles_checked": int(done),
             "triangles": int(len(self.tris)), "lights": "worst", "worst_light": worst}
        if pruned:
            m["points"] = r["points"]
            m["worst_found_lsb"] = found
            m["figure"] = ("per term the larger of the worst light found on the points searched "
                           "and the proven bound (model.worst_light.point_bounds) of the points "
                           "not searched, whose bound is at most the target")
        return m

    def __call__(self, cfg: Config, early_exit: bool = True) -> dict:
        key = (cfg.to_json(sort_keys=True), early_exit)
        if key in self.cache:
            return self.cache[key]
        full = (cfg.to_json(sort_keys=True), False)
        if full in self.cache:
            return self.cache[full]
        t0 = time.perf_counter()
        if self.mode == "worst":
            m = self._worst(cfg, early_exit)
            done = m["triangles_checked"]
            return self._finish(key, m, done, t0)
        from .lattice import lattice_map
        valid = lattice_map(cfg.w)[3]
        scale = 2.0 ** self.out_bits
        dmax = smax = 0.0
        done = 0
        for c, (a, b) in enumerate(self._chunks()):
            for li, light in enumerate(self.lights):
                lt = _take_light(light, np.arange(a, b), len(self.tris))
                raw = run_raw(quantise_inputs(self.tris[a:b], cfg, lt), cfg)
                rd, rs = self.reference(cfg.w, li, c)
                dmax = max(dmax, float(np.abs(raw.diffuse[:, valid] - rd[:, valid] * scale).max()))
                smax = max(smax, float(np.abs(raw.specular[:, valid] - rs[:, valid] * scale).max()))
            done = b
            if early_exit and not self.target.met({"diffuse_lsb": dmax, "specular_lsb": smax}):
                break
        m = {"diffuse_lsb": dmax, "specular_lsb": smax, "triangles_checked": int(done),
             "triangles": int(len(self.tris)), "lights": len(self.lights)}
        return self._finish(key, m, done, t0)

    def _finish(self, key, m: dict, done: int, t0: float) -> dict:
        m["meets_target"] = self.target.met(m) and done == len(self.tris)
        if done < len(self.tris):
            m["early_exit"] = True
        self.cache[key] = m
        self.evaluations += 1
        self.seconds += time.perf_counter() - t0
        return m


#: lighting criteria of :class:`Evaluator`
MODES = ("worst", "scene")
#: triangles per chunk of the worst-light evaluation (the early-exit granularity)
WORST_CHUNK = 128


def _take_light(light: Light, idx, n: int) -> Light:
    def t(v, shape):
        return np.broadcast_to(np.asarray(v, dtype=np.float64), (n,) + shape)[idx]
    return Light(L=t(light.L, (3,)), H=t(light.H, (3,)), I_l=t(light.I_l, ()),
                 k_a=t(light.k_a, ()), k_d=t(light.k_d, ()), k_s=t(light.k_s, ()))


# --- cost -------------------------------------------------------------------------------------
def cost_of(cfg: Config) -> dict:
    """The cost metric: ``model.cost.cost_summary(cfg, 'processor')`` plus ``operand_bits``
    = sum over multipliers of (width_a + width_b).  Configurations are ordered by the pair
    ``(multipliers, operand_bits)``, lexicographically (:func:`cheaper`)."""
    from .cost import cost_summary
    c = cost_summary(cfg, "processor")
    c = dict(c)
    c["operand_bits"] = int(sum(d["count"] * (d["widths"][0] + d["widths"][1])
                                for d in c["by_width"]))
    c["bit_product"] = int(sum(d["count"] * d["widths"][0] * d["widths"][1]
                               for d in c["by_width"]))
    c["key"] = [c["multipliers"], c["operand_bits"]]
    return c


def cheaper(a: dict, b: dict) -> bool:
    """Is cost ``a`` strictly cheaper than cost ``b`` (lexicographic multipliers, bits)?"""
    return tuple(a["key"]) < tuple(b["key"])


# --- the search -------------------------------------------------------------------------------
#: theta_max candidates (degrees), widest first
THETA_LADDER = (90.0, 60.0, 45.0, 30.0, 20.0, 15.0, 10.0, 7.5, 5.0, 3.0, 2.0, 1.0)
#: integer knobs searched by coordinate descent, in this order, each stepped down by 1
KNOBS = ("deg_cos", "deg_recip", "deg_dich", "normal_frac", "coef_frac", "guard")


def choose_theta(tri_nrm, split_budget: float, ladder=THETA_LADDER, forced=None) -> dict:
    """The smallest ladder value whose splitting adds at most ``split_budget`` x the
    triangles (a narrower theta_max narrows every polynomial's domain, so it can only keep
    or lower the cost at equal accuracy; the budget bounds the extra triangles, i.e. the
    throughput lost).  Returns the choice, the counts for every ladder value and the
    next-smaller value with why it was not taken."""
    n = len(tri_nrm)
    sp = spread_deg(tri_nrm)
    maxsp = float(sp.max())
    limit = int(math.floor(n * (1 + split_budget))) + 1
    if forced is not None:
        cnt = split_count(tri_nrm, forced)
        ch = {"theta_max_deg": float(forced), "triangles": cnt, "extra": (cnt - n) / n,
              "split_input_triangles": int((sp > forced * (1 + 1e-12)).sum())}
        return {"chosen": ch, "ladder": [ch], "next": None, "forced": True,
                "max_spread_deg": maxsp, "budget": split_budget}
    rows = []
    for th in ladder:                    # widest first; the count only grows as theta falls
        cnt = split_count(tri_nrm, th, limit=limit)
        r = {"theta_max_deg": th, "triangles": cnt, "extra": (cnt - n) / n,
             "split_input_triangles": int((sp > th * (1 + 1e-12)).sum()),
             "within_budget": cnt <= n * (1 + split_budget) + 1e-9}
        if r["extra"] > split_budget and cnt >= limit:
            r["triangles_at_least"] = True
        rows.append(r)
        if not r["within_budget"]:
            break
    ok = [r for r in rows if r["within_budget"]]
    if ok:
        ch, nxt = ok[-1], (rows[len(ok)] if len(rows) > len(ok) else None)
    else:                                 # even the widest theta_max exceeds the budget
        ch, nxt = dict(rows[0]), None
        ch["triangles"] = split_count(tri_nrm, ch["theta_max_deg"])
        ch["extra"] = (ch["triangles"] - n) / n
        ch.pop("triangles_at_least", None)
    return {"chosen": ch, "ladder": rows, "next": nxt, "forced": False, "max_spread_deg": maxsp,
            "budget": split_budget, "over_budget": not ok}


def choose_w(cam: Camera, tri_pos, max_texel_px: float, choices=(5, 9), forced=None,
             percentile: float = 95.0) -> dict:
    """The smallest ``w`` whose lattice spacing on screen -- the longest projected edge over
    the ``2(w-1)`` lattice steps along it -- is at most ``max_texel_px`` pixels for
    ``percentile`` % of the triangles in view (coarser, the lighting texture is magnified
    and highlights blur; the model's accuracy is checked at the lattice points either way).
    Falls back to the largest choice, with ``magnified`` set, when none qualifies."""
    sz = screen_sizes(cam, tri_pos)
    e = sz["max_edge_px"][sz["in_view"]]
    pe = float(np.percentile(e, percentile)) if len(e) else 0.0
    rows = [{"w": w, "S": 2 * w - 1, "texel_px": pe / (2 * (w - 1)),
             "ok": pe / (2 * (w - 1)) <= max_texel_px} for w in sorted(choices)]
    if forced is not None:
        r = next((r for r in rows if r["w"] == forced),
                 {"w": forced, "S": 2 * forced - 1, "texel_px": pe / (2 * (forced - 1))})
        return {"chosen": r, "rows": rows, "edge_px_percentile": pe, "forced": True,
                "in_view": int(len(e))}
    ok = [r for r in rows if r["ok"]]
    ch = ok[0] if ok else rows[-1]
    i = rows.index(ch)
    return {"chosen": ch, "rows": rows, "prev": rows[i - 1] if i > 0 else None,
            "edge_px_percentile": pe, "percentile": percentile, "max_texel_px": max_texel_px,
            "magnified": not ok, "forced": False, "in_view": int(len(e))}


@dataclass
class SearchResult:
    cfg: Config
    metrics: dict
    cost: dict
    checks: list
    path: list
    theta: dict
    w: dict
    evaluations: int
    seconds: float


def _try(base: Config, **kw):
    try:
        return base.replace(**kw), None
    except ConfigError as e:
        return None, str(e)


def _meets(m: dict, cfg: Config) -> bool:
    """Measured *and* bounded: the evaluator's verdict and a derived error bound that is not
    vacuous (:func:`model.bounds.is_bounded`; a vacuous bound allows reversed normals)."""
    if not m["meets_target"]:
        return False
    from .bounds import is_bounded
    return is_bounded(cfg)


def search(ev: Evaluator, w: int, theta_max_deg: float, spec_exp: int, out_bits: int,
           start: Config | None = None, knobs=KNOBS, log=None, name: str = "scene") -> SearchResult:
    """Coordinate descent for the cheapest configuration meeting ``ev.target``, at fixed
    ``w`` and ``theta_max`` (chosen from the scene: :func:`choose_w`, :func:`choose_theta`).

    Start: the ``default`` preset's form (recurrence), variable (``s``), fit (minimax),
    rounding and degrees/widths, with the scene's ``w``, ``theta_max``, ``spec_exp`` and
    ``out_bits``.  If that misses the target, the widths (F, C) and then the degrees are
    raised until it meets it.  Then, repeatedly, each knob of :data:`KNOBS` is stepped down
    by one while the target is still met; the loop ends when a full pass changes nothing,
    so every single next-cheaper step (knob - 1) of the result fails the target (or is
    outside the configuration's range), which ``checks`` records with the cost and error of
    each step.  Meeting the target means measured *and* bounded (:func:`_meets`): a
    configuration whose derived bound is vacuous never does.
    """
    log = log or (lambda s: None)
    t0 = time.perf_counter()
    base = preset("default").replace(name=name, w=w, theta_max_deg=float(theta_max_deg),
                                     spec_exp=spec_exp, out_bits=out_bits)
    cur = start or base
    path = []
    m = ev(cur)
    path.append({"step": "start", "config": _knobs(cur), "metrics": m})
    raises = 0
    while not _meets(m, cur):
        raises += 1
        if raises > 12:
            raise SceneError(f"no configuration of the search space meets the target "
                             f"(diffuse <= {ev.target.diffuse_lsb} LSB, specular <= "
                             f"{ev.target.specular_lsb} LSB) at w = {w}, theta_max = "
                             f"{theta_max_deg} deg; last tried {_knobs(cur)}: {m}")
        kw = {"normal_frac": min(28, cur.normal_frac + 2), "coef_frac": min(32, cur.coef_frac + 2)}
        if raises > 3:
            kw.update(deg_cos=min(6, cur.deg_cos + 1), deg_recip=min(6, cur.deg_recip + 1),
                      deg_dich=min(6, cur.deg_dich + 1), guard=min(8, cur.guard + 1))
        nxt, err = _try(cur, **kw)
        if nxt is None:
            raise SceneError(f"cannot widen the configuration to meet the target: {err}")
        cur = nxt
        m = ev(cur)
        path.append({"step": f"raise {kw}", "config": _knobs(cur), "metrics": m})
        log(f"  start misses the target; raised to {_knobs(cur)}: diffuse "
            f"{m['diffuse_lsb']:.3f}, specular {m['specular_lsb']:.3f} LSB")
    changed = True
    while changed:
        changed = False
        for k in knobs:
            while True:
                v = getattr(cur, k)
                cand, err = _try(cur, **{k: v - 1})
                if cand is None:
                    break
                mc = ev(cand)
                ok = _meets(mc, cand)
                path.append({"step": f"{k} {v} -> {v - 1}", "config": _knobs(cand),
                             "metrics": mc, "accepted": ok})
                log(f"  {k:11s} {v:2d} -> {v - 1:2d}: diffuse {mc['diffuse_lsb']:.3f}, "
                    f"specular {mc['specular_lsb']:.3f} LSB"
                    f"{' (early exit)' if mc.get('early_exit') else ''} -> "
                    f"{'accept' if ok else 'fails'}")
                if not ok:
                    break
                cur, m, changed = cand, mc, True
    m = ev(cur, early_exit=False)
    cost = cost_of(cur)
    checks = []
    for k in knobs:
        v = getattr(cur, k)
        cand, err = _try(cur, **{k: v - 1})
        row = {"knob": k, "value": v, "step": v - 1}
        if cand is None:
            row.update(result="outside the configuration's range", error=err)
        else:
            mc = ev(cand)         # an early exit already proves the failure (max >= target)
            cc = cost_of(cand)
            row.update(metrics=mc, cost={"multipliers": cc["multipliers"],
                                         "operand_bits": cc["operand_bits"]},
                       cheaper=cheaper(cc, cost), fails=not _meets(mc, cand))
            row["result"] = "fails the target" if row["fails"] else "MEETS the target"
            if row["fails"] and mc["meets_target"]:
                row["result"] = "measured within the target, but its derived bound is vacuous"
        checks.append(row)
    return SearchResult(cur, m, cost, checks, path, {}, {}, ev.evaluations,
                        time.perf_counter() - t0)


def _knobs(cfg: Config) -> dict:
    return {k: getattr(cfg, k) for k in ("w", "theta_max_deg") + KNOBS}
