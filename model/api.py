"""The Python API: batches of triangles in, lighting textures out (what the CLI calls).

>>> import numpy as np, model
>>> cfg = model.preset("default")
>>> tri = np.array([[[0, 0, 1], [0.6, 0, 0.8], [0, 0.6, 0.8]]])      # (N, 3 vertices, xyz)
>>> res = model.shade_triangles(tri, cfg, model.Light(L=(0, 0, 1)))
>>> res.normals.shape, res.diffuse.shape                              # (N, S, S, 3), (N, S, S)
((1, 17, 17, 3), (1, 17, 17))

Formats: inputs are float64 and quantised to the configuration's formats with
round-half-up and saturation (vertex normals, ``L`` and ``H`` to ``normal``; ``I_l``, ``k_a``,
``k_d``, ``k_s`` to ``light``).  Outputs come as raw integers (``*_raw``: normals in
``normal``, diffuse and specular in ``out``) and as real values; lattice points outside the
triangle (``~res.valid``) are 0.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .blocks import lattice_map, processor
from .config import Config
from .fixed import IntBackend, quantise_real

__all__ = ["Light", "InputError", "Result", "RawResult", "quantise_inputs", "validate_triangles",
           "run_raw", "shade_triangles", "ENGINES", "edge_angles"]

ENGINES = ("fast", "fxpmath")
UNIT_TOL = 1e-3


class InputError(ValueError):
    """Bad input data; the message names the triangle, vertex or field."""


@dataclass(frozen=True)
class Light:
    """Light and material: unit vectors ``L`` (towards the light) and ``H`` (half-way),
    intensity ``I_l`` and coefficients ``k_a``, ``k_d``, ``k_s``, all in [0, 1].  Each may be
    a single value or one per triangle (arrays of shape (N, 3) / (N,))."""

    L: object = (0.0, 0.0, 1.0)
    H: object = (0.0, 0.0, 1.0)
    I_l: object = 1.0
    k_a: object = 0.1
    k_d: object = 0.7
    k_s: object = 0.3


def edge_angles(normals: np.ndarray) -> np.ndarray:
    """Angles (radians) of edges AB, AC, BC per triangle: shape (N, 3)."""
    n = np.asarray(normals, dtype=np.float64)
    n = n / np.linalg.norm(n, axis=-1, keepdims=True)
    pairs = ((0, 1), (0, 2), (1, 2))
    out = []
    for i, j in pairs:
        a, b = n[:, i], n[:, j]
        out.append(np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.sum(a * b, axis=-1)))
    return np.stack(out, axis=-1)


def validate_triangles(normals, cfg: Config, strict: bool = True, unit_tol: float = UNIT_TOL):
    """Check a (N, 3, 3) batch of vertex normals; raise :class:`InputError` naming the first
    bad triangle.  Non-finite and non-unit normals are always errors; with ``strict`` an edge
    wider than ``theta_max`` is one too (without it, the processor's flag reports it)."""
    n = np.asarray(normals, dtype=np.float64)
    if n.ndim != 3 or n.shape[1:] != (3, 3):
        raise InputError(f"triangles must have shape (N, 3, 3) = (triangle, vertex A/B/C, xyz), "
                         f"not {n.shape}")
    bad = ~np.isfinite(n).all(axis=-1)
    if bad.any():
        t, v = np.argwhere(bad)[0]
        raise InputError(f"triangle {t}: vertex {'ABC'[v]} normal {n[t, v].tolist()} is not finite")
    ln = np.linalg.norm(n, axis=-1)
    bad = np.abs(ln - 1) > unit_tol
    if bad.any():
        t, v = np.argwhere(bad)[0]
        raise InputError(f"triangle {t}: vertex {'ABC'[v]} normal has length {ln[t, v]:.6g}, "
                         f"not 1 (tolerance {unit_tol:g}); normalise the vertex normals")
    if strict and len(n):
        ang = edge_angles(n)
        over = ang > math.radians(cfg.theta_max_deg) + 1e-9
        if over.any():
            t, e = np.argwhere(over)[0]
            raise InputError(f"triangle {t}: edge {['AB', 'AC', 'BC'][e]} spans "
                             f"{math.degrees(ang[t, e]):.4f} deg > theta_max = {cfg.theta_max_deg}"
                             f" deg; split the triangle or raise theta_max")


def _light_arrays(light: Light, n: int):
    out = {}
    for name in ("L", "H"):
        v = np.broadcast_to(np.asarray(getattr(light, name), dtype=np.float64), (n, 3))
        if not np.isfinite(v).all():
            raise InputError(f"light.{name} is not finite")
        ln = np.linalg.norm(v, axis=-1)
        if n and np.max(np.abs(ln - 1)) > UNIT_TOL:
            raise InputError(f"light.{name} must be a unit vector (length {ln.max():.6g})")
        out[name] = v
    for name in ("I_l", "k_a", "k_d", "k_s"):
        v = np.broadcast_to(np.asarray(getattr(light, name), dtype=np.float64), (n,))
        if not np.isfinite(v).all() or (n and (v.min() < 0 or v.max() > 1)):
            raise InputError(f"light.{name} must be in [0, 1], got {np.asarray(getattr(light, name)).tolist()}")
        out[name] = v
    return out


def quantise_inputs(normals, cfg: Config, light: Light | None = None) -> dict:
    """Raw integer inputs of the processor (the ports of the RTL): ``na``, ``nb``, ``nc``,
    ``l``, ``h`` of shape (N, 3) in ``normal``; ``il``, ``ka``, ``kd``, ``ks`` (N,) in
    ``light``."""
    n = np.asarray(normals, dtype=np.float64)
    fn = cfg.derived.formats["normal"]
    fl = cfg.derived.formats["light"]
    la = _light_arrays(light or Light(), n.shape[0])
    return {"na": quantise_real(n[:, 0], fn), "nb": quantise_real(n[:, 1], fn),
            "nc": quantise_real(n[:, 2], fn), "l": quantise_real(la["L"], fn),
            "h": quantise_real(la["H"], fn), "il": quantise_real(la["I_l"], fl),
            "ka": quantise_real(la["k_a"], fl), "kd": quantise_real(la["k_d"], fl),
            "ks": quantise_real(la["k_s"], fl)}


INPUT_ORDER = ("na", "nb", "nc", "l", "h", "il", "ka", "kd", "ks")


@dataclass
class RawResult:
    """Raw processor outputs: ``normals`` (N, S, S, 3), ``diffuse``/``specular`` (N, S, S),
    ``flag`` (N,), and with ``trace`` every named internal signal."""

    normals: np.ndarray
    diffuse: np.ndarray
    specular: np.ndarray
    flag: np.ndarray
    trace: dict | None = None


def _backend(cfg: Config, engine: str, trace: bool):
    if engine == "fast":
        return IntBackend(cfg.rounding, cfg.overflow, trace=trace)
    if engine == "fxpmath":
        from .fxp import FxpBackend
        return FxpBackend(cfg.rounding, cfg.overflow, trace=trace)
    raise InputError(f"unknown engine {engine!r}; expected one of {list(ENGINES)}")


def run_raw(inputs: dict, cfg: Config, engine: str = "fast", trace: bool = False,
            chunk: int = 2048) -> RawResult:
    """Run the processor on raw integer inputs (see :func:`quantise_inputs`).

    ``engine``: ``fast`` (numpy int64) or ``fxpmath``; both give identical integers.
    Work is split into chunks of ``chunk`` triangles to bound memory (not with ``trace``).
    """
    n = len(inputs["na"])
    if trace or n <= chunk:
        be = _backend(cfg, engine, trace)
        fm = cfg.derived.formats
        args = [be.value(np.asarray(inputs[k], dtype=np.int64),
                         fm["normal"] if k in ("na", "nb", "nc", "l", "h") else fm["light"])
                for k in INPUT_ORDER]
        nrm, dif, spc, flag = processor(be, cfg, *args)
        return RawResult(be.raw_of(nrm), be.raw_of(dif), be.raw_of(spc),
                         be.raw_of(flag).astype(bool), be.trace)
    parts = [run_raw({k: v[i:i + chunk] for k, v in inputs.items()}, cfg, engine, False, chunk)
             for i in range(0, n, chunk)]
    return RawResult(*(np.concatenate([getattr(p, f) for p in parts])
                       for f in ("normals", "diffuse", "specular", "flag")))


@dataclass
class Result:
    """Outputs of :func:`shade_triangles` for N triangles (S = 2w - 1).

    ``normals_raw`` (N, S, S, 3) int64 in format ``normal``, indexed [triangle][j][i][xyz]
    (i along A->B, j along A->C); ``diffuse_raw``/``specular_raw`` (N, S, S) in ``out``;
    ``flag`` (N,) the out-of-range flag; ``valid`` (S, S) the lattice points inside the
    triangle.  ``normals``, ``diffuse``, ``specular`` are the same as real values.
    """

    cfg: Config
    inputs_raw: dict
    normals_raw: np.ndarray
    diffuse_raw: np.ndarray
    specular_raw: np.ndarray
    flag: np.ndarray
    valid: np.ndarray = field(repr=False, default=None)

    @property
    def normals(self) -> np.ndarray:
        return self.normals_raw * self.cfg.derived.formats["normal"].ulp

    @property
    def diffuse(self) -> np.ndarray:
        return self.diffuse_raw * self.cfg.derived.formats["out"].ulp

    @property
    def specular(self) -> np.ndarray:
        return self.specular_raw * self.cfg.derived.formats["out"].ulp


def shade_triangles(normals, cfg: Config, light: Light | None = None, engine: str = "fast",
                    strict: bool = True) -> Result:
    """Lighting textures of a batch of triangles.

    ``normals``: float array (N, 3, 3) of unit vertex normals [triangle][A, B, C][xyz].
    ``strict``: reject triangles with an edge wider than ``theta_max`` (else compute them and
    report ``flag``).  Raises :class:`InputError` naming the first bad triangle or field.
    """
    validate_triangles(normals, cfg, strict=strict)
    raw = quantise_inputs(normals, cfg, light)
    out = run_raw(raw, cfg, engine)
    return Result(cfg, raw, out.normals, out.diffuse, out.specular, out.flag,
                  lattice_map(cfg.w)[3])
