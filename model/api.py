"""The Python API: batches of triangles in, lighting textures out (what the CLI calls).

>>> import numpy as np
>>> from chebyshade import model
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

Large batches: :func:`run_raw` and :func:`shade_triangles` work in chunks of ``chunk``
triangles written into outputs allocated once (peak memory = the outputs + one chunk's
working set); the fast engine runs chunks of at most :data:`PROGRAM_CHUNK` triangles as
compiled programs (:mod:`model.tape`, cached per configuration and power-of-two size, their
buffers allocated once) and chunks under :data:`COMPILE_MIN` on ``IntBackend`` directly;
:func:`shade_stream` yields one :class:`Result` per chunk for any number of triangles (an
array or an iterable of arrays) in memory bounded by the chunk size.

Bad input raises :class:`InputError` naming the field, the triangle and the value: wrong
shapes or types, ragged lists, strings, complex numbers (refused, never truncated),
non-finite or non-unit vectors, coefficients outside [0, 1].
"""
from __future__ import annotations

import functools
import math
import threading
from dataclasses import dataclass, field
from typing import Iterator

import numpy as np

from .blocks import lattice_map, processor
from .config import Config
from .fixed import IntBackend, quantise_real
from .tape import NotCompilable, TapeBackend, compile as compile_tape

__all__ = ["Light", "InputError", "Result", "RawResult", "quantise_inputs", "validate_triangles",
           "run_raw", "shade_triangles", "shade_stream", "ENGINES", "edge_angles",
           "DEFAULT_CHUNK"]

ENGINES = ("fast", "fxpmath")
UNIT_TOL = 1e-3
#: Triangles per chunk of the fast engine (measured by bench/bench_model.py --chunks; a
#: compiled program's buffers take ~20 KB a triangle at w = 9).
DEFAULT_CHUNK = 512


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


VECTOR_FIELDS = ("L", "H")
SCALAR_FIELDS = ("I_l", "k_a", "k_d", "k_s")


def _real_array(x, what: str) -> np.ndarray:
    """``x`` as a float64 array, or :class:`InputError` naming ``what``: strings, dicts,
    ``None``, booleans, ragged nesting, non-numeric objects and complex numbers are refused
    (complex values are never truncated to their real part)."""
    if isinstance(x, (str, bytes)):
        raise InputError(f"{what} must be numbers, not the string {x!r}")
    if x is None or isinstance(x, (dict, set)):
        raise InputError(f"{what} must be numbers, not {type(x).__name__} {x!r:.80}")
    try:
        a = np.asarray(x)
    except (ValueError, TypeError) as e:
        raise InputError(f"{what} is ragged or not numeric (rows of different lengths?): {e}") from None
    kind = a.dtype.kind
    if kind == "O":
        for e in a.flat:
            if isinstance(e, (str, bytes, complex, np.complexfloating, dict, set)) or e is None or \
                    isinstance(e, (bool, np.bool_)):
                raise InputError(f"{what} holds a non-real element {e!r}; give real numbers")
        try:
            a = a.astype(np.float64)
        except (ValueError, TypeError) as e:
            raise InputError(f"{what} holds non-numeric elements: {e}") from None
        return a
    if kind == "c":
        raise InputError(f"{what} is complex ({a.dtype}); give real numbers (the imaginary part "
                         "is not dropped)")
    if kind in "US":
        raise InputError(f"{what} holds strings (first {a.flat[0]!r}); give numbers")
    if kind not in "iuf":
        raise InputError(f"{what} must be real numbers, not {a.dtype} values")
    return a.astype(np.float64, copy=False)


def _check_cfg(cfg):
    if not isinstance(cfg, Config):
        raise InputError(f"cfg must be a model.Config (e.g. model.preset('default')), not "
                         f"{type(cfg).__name__} {cfg!r:.60}")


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


def _triangle_array(normals, what: str = "triangles") -> np.ndarray:
    n = _real_array(normals, what)
    if n.ndim != 3 or n.shape[1:] != (3, 3):
        raise InputError(f"{what} must have shape (N, 3, 3) = (triangle, vertex A/B/C, xyz), "
                         f"not {n.shape}")
    return n


def validate_triangles(normals, cfg: Config, strict: bool = True, unit_tol: float = UNIT_TOL,
                       first: int = 0):
    """Check a (N, 3, 3) batch of vertex normals; raise :class:`InputError` naming the first
    bad triangle.  Non-finite and non-unit normals are always errors; with ``strict`` an edge
    wider than ``theta_max`` is one too (without it, the processor's flag reports it).
    ``first``: index of the batch's first triangle in messages (a chunk of a stream)."""
    _check_cfg(cfg)
    n = _triangle_array(normals)
    bad = ~np.isfinite(n).all(axis=-1)
    if bad.any():
        t, v = np.argwhere(bad)[0]
        raise InputError(f"triangle {t + first}: vertex {'ABC'[v]} normal {n[t, v].tolist()} "
                         "is not finite")
    ln = np.linalg.norm(n, axis=-1)
    bad = np.abs(ln - 1) > unit_tol
    if bad.any():
        t, v = np.argwhere(bad)[0]
        raise InputError(f"triangle {t + first}: vertex {'ABC'[v]} normal has length "
                         f"{ln[t, v]:.6g}, not 1 (tolerance {unit_tol:g}); normalise the vertex normals")
    if strict and len(n):
        ang = edge_angles(n)
        over = ang > math.radians(cfg.theta_max_deg) + 1e-9
        if over.any():
            t, e = np.argwhere(over)[0]
            raise InputError(f"triangle {t + first}: edge {['AB', 'AC', 'BC'][e]} spans "
                             f"{math.degrees(ang[t, e]):.4f} deg > theta_max = {cfg.theta_max_deg}"
                             f" deg; split the triangle or raise theta_max")


class _LightFields:
    """The checked fields of a :class:`Light`: per field a float64 array and whether it is
    one value per triangle (first axis = triangle) or one value for all."""

    def __init__(self, light):
        if light is None:
            light = Light()
        if not isinstance(light, Light):
            hint = "; use model.Light(**d)" if isinstance(light, dict) else ""
            raise InputError(f"light must be a model.Light, not {type(light).__name__} "
                             f"{light!r:.80}{hint}")
        self.fields = {}
        for name in VECTOR_FIELDS + SCALAR_FIELDS:
            vec = name in VECTOR_FIELDS
            what = f"light.{name}"
            v = _real_array(getattr(light, name), what)
            if vec and v.shape in ((3,), (1, 3)):
                per, v = False, v.reshape(3)
            elif not vec and v.shape in ((), (1,)):
                per, v = False, v.reshape(())
            elif vec and v.ndim == 2 and v.shape[1] == 3:
                per = True
            elif not vec and v.ndim == 1:
                per = True
            else:
                want = "(3,) or (N, 3)" if vec else "() or (N,)"
                raise InputError(f"{what} must have shape {want} (one value, or one per "
                                 f"triangle), not {v.shape}")
            self._check_values(name, v, per)
            self.fields[name] = (v, per)

    @staticmethod
    def _check_values(name, v, per):
        what = f"light.{name}"

        def at(idx):
            return f"{what}[{idx}] (triangle {idx})" if per else what

        vec = name in VECTOR_FIELDS
        fin = np.isfinite(v).all(axis=-1) if vec else np.isfinite(v)
        if not np.all(fin):
            t = int(np.argwhere(~np.atleast_1d(fin))[0][0])
            val = v[t] if per else v
            raise InputError(f"{at(t)} is not finite: {np.asarray(val).tolist()}")
        if vec:
            ln = np.linalg.norm(v, axis=-1)
            bad = np.atleast_1d(np.abs(ln - 1) > UNIT_TOL)
            if bad.any():
                t = int(np.argmax(bad))
                val, lt = (v[t], ln[t]) if per else (v, float(ln))
                raise InputError(f"{at(t)} must be a unit vector (tolerance {UNIT_TOL:g}): "
                                 f"{np.asarray(val).tolist()} has length {lt:.6g}")
        else:
            bad = np.atleast_1d((v < 0) | (v > 1))
            if bad.any():
                t = int(np.argmax(bad))
                val = v[t] if per else v
                raise InputError(f"{at(t)} must be in [0, 1], got {float(val)!r}")

    def rows(self) -> int | None:
        """The common number of per-triangle rows (None if every field is one value)."""
        ns = {name: len(v) for name, (v, per) in self.fields.items() if per}
        if len(set(ns.values())) > 1:
            raise InputError(f"per-triangle light fields disagree in length: {ns}")
        return next(iter(ns.values()), None)

    def check_count(self, n: int):
        """Every per-triangle field has exactly ``n`` rows."""
        for name, (v, per) in self.fields.items():
            if per and len(v) != n:
                raise InputError(f"light.{name} has {len(v)} per-triangle values for {n} "
                                 f"triangles (give one value, or exactly one per triangle)")

    def slice(self, start: int, n: int) -> dict:
        """Arrays for triangles ``start .. start + n``: (n, 3) and (n,)."""
        out = {}
        for name, (v, per) in self.fields.items():
            shape = (n, 3) if name in VECTOR_FIELDS else (n,)
            if per:
                if len(v) < start + n:
                    raise InputError(f"light.{name} has {len(v)} per-triangle values; triangle "
                                     f"{max(start, len(v))} has none")
                v = v[start:start + n]
            out[name] = np.broadcast_to(v, shape)
        return out


def _light_arrays(light: Light, n: int):
    lf = _LightFields(light)
    lf.check_count(n)
    return lf.slice(0, n)


def _quantise(n: np.ndarray, cfg: Config, la: dict) -> dict:
    fn = cfg.derived.formats["normal"]
    fl = cfg.derived.formats["light"]
    return {"na": quantise_real(n[:, 0], fn), "nb": quantise_real(n[:, 1], fn),
            "nc": quantise_real(n[:, 2], fn), "l": quantise_real(la["L"], fn),
            "h": quantise_real(la["H"], fn), "il": quantise_real(la["I_l"], fl),
            "ka": quantise_real(la["k_a"], fl), "kd": quantise_real(la["k_d"], fl),
            "ks": quantise_real(la["k_s"], fl)}


def quantise_inputs(normals, cfg: Config, light: Light | None = None) -> dict:
    """Raw integer inputs of the processor (the ports of the RTL): ``na``, ``nb``, ``nc``,
    ``l``, ``h`` of shape (N, 3) in ``normal``; ``il``, ``ka``, ``kd``, ``ks`` (N,) in
    ``light``.  Checks types and shapes (not unit length: see :func:`validate_triangles`)."""
    _check_cfg(cfg)
    n = _triangle_array(normals)
    return _quantise(n, cfg, _light_arrays(light, n.shape[0]))


INPUT_ORDER = ("na", "nb", "nc", "l", "h", "il", "ka", "kd", "ks")
VECTOR_INPUTS = ("na", "nb", "nc", "l", "h")


def _check_raw_inputs(inputs, cfg: Config) -> dict:
    """The raw input dict as int64 arrays, checked: every key, integer values, shapes (N, 3)
    / (N,) with one N, each value inside its format (``normal`` or ``light``)."""
    if not hasattr(inputs, "keys"):
        raise InputError(f"raw inputs must be a dict of the keys {list(INPUT_ORDER)} "
                         f"(see quantise_inputs), not {type(inputs).__name__}")
    missing = [k for k in INPUT_ORDER if k not in inputs]
    extra = sorted(set(inputs) - set(INPUT_ORDER))
    if missing or extra:
        raise InputError(f"raw inputs need exactly the keys {list(INPUT_ORDER)}; "
                         + (f"missing {missing}" if missing else "") + ("; " if missing and extra else "")
                         + (f"unknown {extra}" if extra else ""))
    fm = cfg.derived.formats
    out = {}
    n = None
    for k in INPUT_ORDER:
        v = inputs[k]
        if isinstance(v, (str, bytes, dict)) or v is None:
            raise InputError(f"raw input {k!r} must be an integer array, not {type(v).__name__}")
        try:
            a = np.asarray(v)
        except (ValueError, TypeError) as e:
            raise InputError(f"raw input {k!r} is ragged or not numeric: {e}") from None
        if a.dtype.kind not in "iu":
            raise InputError(f"raw input {k!r} must hold integers (raw words, see quantise_inputs), "
                             f"not {a.dtype}")
        want = (3,) if k in VECTOR_INPUTS else ()
        if a.ndim != 1 + len(want) or a.shape[1:] != want:
            raise InputError(f"raw input {k!r} must have shape {('N',) + want}, not {a.shape}")
        if n is None:
            n = a.shape[0]
        elif a.shape[0] != n:
            raise InputError(f"raw input {k!r} has {a.shape[0]} triangles, 'na' has {n}")
        f = fm["normal"] if k in VECTOR_INPUTS else fm["light"]
        if a.size:
            bad = (a < f.min_raw) | (a > f.max_raw)
            if bad.any():
                idx = tuple(np.argwhere(bad)[0])
                raise InputError(f"raw input {k!r} of triangle {idx[0]} is {int(a[idx])}, outside "
                                 f"format {f} (raw [{f.min_raw}, {f.max_raw}])")
        out[k] = a if a.dtype == np.int64 else a.astype(np.int64)
    return out


@dataclass
class RawResult:
    """Raw processor outputs: ``normals`` (N, S, S, 3), ``diffuse``/``specular`` (N, S, S),
    ``flag`` (N,), and with ``trace`` every named internal signal.

    Memory layout: the fast engine's arrays are strided views with the triangles innermost
    (``normals`` a view of a C-order (3, S, S, N) array; see :func:`_empty_batch_inner`),
    the fxpmath engine's and the traced ones C order.  Indexing, arithmetic, comparisons,
    ``np.save`` and ``tobytes()`` see the same integers either way; code that needs C order
    (a raw buffer, ``.view`` of another dtype) takes ``np.ascontiguousarray``."""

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


def _check_chunk(chunk):
    if isinstance(chunk, bool) or not isinstance(chunk, (int, np.integer)) or chunk < 1:
        raise InputError(f"chunk must be a positive integer (triangles per chunk), not {chunk!r}")
    return int(chunk)


def _process(be, cfg: Config, inputs: dict, compact: bool):
    fm = cfg.derived.formats
    args = [be.value(inputs[k], fm["normal"] if k in VECTOR_INPUTS else fm["light"])
            for k in INPUT_ORDER]
    return processor(be, cfg, *args, compact=compact)


def _empty(cfg: Config, n: int, batch_inner: bool = False):
    """Zero outputs for ``n`` triangles in C order (the fxpmath engine), or with
    ``batch_inner`` (the fast engine) in its triangles-innermost layout
    (:func:`_empty_batch_inner`)."""
    if batch_inner:
        return _empty_batch_inner(cfg, n)
    S = cfg.S
    return RawResult(np.zeros((n, S, S, 3), dtype=np.int64), np.zeros((n, S, S), dtype=np.int64),
                     np.zeros((n, S, S), dtype=np.int64), np.zeros(n, dtype=bool))


def _empty_batch_inner(cfg: Config, n: int) -> RawResult:
    """Outputs of the documented shapes, (N, S, S, 3) and (N, S, S), stored with the
    triangles innermost: ``normals`` is a view of a C-order (3, S, S, N) array, ``diffuse``
    and ``specular`` of (S, S, N) ones, as the compiled programs hold their values
    (:mod:`model.tape`), so copying a chunk's results in is a few block copies of
    contiguous rows rather than a transposing copy (which cost more than the program).
    The same integers at the same indices as a C-order array.  The points outside the
    triangle (whole rows of this layout) are zeroed here and the points inside are left
    uninitialised for :func:`_run_into` to write (``np.zeros`` would write all of it once
    more: glibc reuses freed memory, so its calloc clears every byte)."""
    S = cfg.S
    out = RawResult(np.empty((3, S, S, n), dtype=np.int64).transpose(3, 1, 2, 0),
                    np.empty((S, S, n), dtype=np.int64).transpose(2, 0, 1),
                    np.empty((S, S, n), dtype=np.int64).transpose(2, 0, 1),
                    np.zeros(n, dtype=bool))
    pn, pd, ps = _batch_inner_rows(out, S)
    for a, b in _outside_runs(cfg.w):
        pn[:, a:b] = 0
        pd[a:b] = 0
        ps[a:b] = 0
    return out


def _batch_inner_rows(out: RawResult, S: int):
    """The memory of batch-inner outputs as (3, S * S, N) and (S * S, N) views: a row per
    lattice point (flat j, i), the triangles along it."""
    tn, td, ts = (out.normals.transpose(3, 1, 2, 0), out.diffuse.transpose(1, 2, 0),
                  out.specular.transpose(1, 2, 0))
    assert tn.flags.c_contiguous and td.flags.c_contiguous and ts.flags.c_contiguous
    return tn.reshape(3, S * S, -1), td.reshape(S * S, -1), ts.reshape(S * S, -1)


@functools.lru_cache(maxsize=None)
def _valid_runs(w: int) -> tuple:
    """Runs ``(a, b, p)`` of consecutive valid lattice points: flat points ``a .. b`` of the
    ``S x S`` block are compact points ``p .. p + b - a`` (8 runs at w = 9)."""
    inside = np.flatnonzero(lattice_map(w)[3].reshape(-1))
    runs, p = [], 0
    while p < len(inside):
        q = p
        while q + 1 < len(inside) and inside[q + 1] == inside[q] + 1:
            q += 1
        runs.append((int(inside[p]), int(inside[q]) + 1, p))
        p = q + 1
    return tuple(runs)


@functools.lru_cache(maxsize=None)
def _outside_runs(w: int) -> tuple:
    """Runs ``(a, b)`` of consecutive flat points outside the triangle (written as zeros)."""
    S = 2 * w - 1
    out, q = [], 0
    for a, b, _ in _valid_runs(w) + ((S * S, S * S, 0),):
        if a > q:
            out.append((q, a))
        q = b
    return tuple(out)


#: Largest chunk of a compiled program (triangles): larger chunks run as several (the
#: integers do not depend on the chunking); bench/bench_model.py --chunks measured 256-512
#: fastest (buffers ~20 KB a triangle; smaller chunks pay numpy's per-call cost).
PROGRAM_CHUNK = 512
#: Chunks below this many triangles run on :class:`IntBackend` directly: compiling a
#: program (~30 ms) costs more than it saves there.
COMPILE_MIN = 32


def _program_size(c: int) -> int:
    """Programs exist for powers of two up to :data:`PROGRAM_CHUNK` (a chunk of ``c`` runs
    in the next one up, padded), so a few programs serve every batch size."""
    return min(PROGRAM_CHUNK, 1 << max(0, (c - 1).bit_length()))


@functools.lru_cache(maxsize=8)
def _program(cfg: Config, c: int, thread: int = 0):
    """The compact processor for chunks of ``c`` triangles compiled into a
    :class:`model.tape.Program` (buffers allocated once, reused per chunk), or None where it
    needs Python integers (then :class:`IntBackend` runs it).  One per ``thread`` (callers
    pass ``threading.get_ident()``): a program's buffers serve one run at a time.  At most 8
    are kept (~10 MB each at 512 triangles, w = 9), the least recently used dropped."""
    be = TapeBackend(cfg.rounding, cfg.overflow)
    fm = cfg.derived.formats
    args = [be.input(k, (c, 3) if k in VECTOR_INPUTS else (c,),
                     fm["normal"] if k in VECTOR_INPUTS else fm["light"]) for k in INPUT_ORDER]
    try:
        return compile_tape(be, processor(be, cfg, *args, compact=True))
    except NotCompilable:
        return None


def _run_into(out: RawResult, i0: int, be, cfg: Config, inputs: dict, engine: str):
    """Compute triangles ``i0 .. i0 + len(inputs['na'])`` into the preallocated ``out``.

    The fast engine computes only the lattice points inside the triangle
    (``processor(compact=True)``, as a compiled :func:`_program` from :data:`COMPILE_MIN`
    triangles on, else on ``be``) and copies them into place in ``out`` (from
    :func:`_empty_batch_inner`: the points outside the triangle are zeros); the fxpmath engine
    runs the full ``S x S`` datapath (C-order outputs), which the equivalence tests compare."""
    c = len(inputs["na"])
    sl = slice(i0, i0 + c)
    if engine == "fast":
        S = cfg.S
        prog = _program(cfg, _program_size(c), threading.get_ident()) if c >= COMPILE_MIN else None
        # the outputs' memory (``out`` from :func:`_empty_batch_inner`, triangles
        # innermost): points (flat j, i) x triangles, normals with the components outermost
        pn_out, pd_out, ps_out = _batch_inner_rows(out, S)
        pn_out, pd_out, ps_out = pn_out[:, :, sl], pd_out[:, sl], ps_out[:, sl]
        if prog is not None:
            rn, rd, rs, rf = prog.run(inputs, checked=True)
            # the program's buffers hold the triangles innermost too (model.tape): each run
            # of valid points is one copy of contiguous rows (the first c of each row)
            pn, pd, ps = rn.transpose(2, 1, 0), rd.T, rs.T              # (3, P, c'), (P, c')
            for a, b, p in _valid_runs(cfg.w):       # slices: ~15x faster than fancy indexing
                pn_out[:, a:b] = pn[:, p:p + b - a, :c]
                pd_out[a:b] = pd[p:p + b - a, :c]
                ps_out[a:b] = ps[p:p + b - a, :c]
            rf = rf[:c]
        else:
            nrm, dif, spc, flag = _process(be, cfg, inputs, compact=True)
            rn, rd, rs, rf = be.raw_of(nrm), be.raw_of(dif), be.raw_of(spc), be.raw_of(flag)
            for a, b, p in _valid_runs(cfg.w):
                pn_out[:, a:b] = rn[:, p:p + b - a].transpose(2, 1, 0)
                pd_out[a:b] = rd[:, p:p + b - a].T
                ps_out[a:b] = rs[:, p:p + b - a].T
        out.flag[sl] = rf != 0
    else:
        nrm, dif, spc, flag = _process(be, cfg, inputs, compact=False)
        out.normals[sl] = be.raw_of(nrm)
        out.diffuse[sl] = be.raw_of(dif)
        out.specular[sl] = be.raw_of(spc)
        out.flag[sl] = be.raw_of(flag) != 0


def run_raw(inputs: dict, cfg: Config, engine: str = "fast", trace: bool = False,
            chunk: int = DEFAULT_CHUNK) -> RawResult:
    """Run the processor on raw integer inputs (see :func:`quantise_inputs`).

    ``engine``: ``fast`` (numpy int64) or ``fxpmath``; both give identical integers.
    Work is split into chunks of ``chunk`` triangles written into outputs allocated once
    (not with ``trace``, which runs the whole batch at once and returns every named internal
    signal).  Raw inputs are checked (keys, integer type, shapes, each word inside its
    format: an out-of-range word has no meaning on a port of that width).  An empty batch
    gives empty outputs (and, with ``trace``, every signal with zero rows)."""
    _check_cfg(cfg)
    chunk = _check_chunk(chunk)
    ins = _check_raw_inputs(inputs, cfg)
    be = _backend(cfg, engine, trace)
    n = len(ins["na"])
    if n == 0:
        # fxpmath cannot hold empty arrays: run one all-zero triangle (defined for every
        # format) and keep zero rows of every output and signal
        one = run_raw({k: np.zeros((1,) + v.shape[1:], dtype=np.int64) for k, v in ins.items()},
                      cfg, engine, trace, chunk)
        return RawResult(one.normals[:0], one.diffuse[:0], one.specular[:0], one.flag[:0],
                         None if one.trace is None else {k: v[:0] for k, v in one.trace.items()})
    if trace:
        nrm, dif, spc, flag = _process(be, cfg, ins, compact=False)
        return RawResult(be.raw_of(nrm), be.raw_of(dif), be.raw_of(spc),
                         be.raw_of(flag).astype(bool), be.trace)
    out = _empty(cfg, n, batch_inner=engine == "fast")
    if engine == "fast":
        chunk = min(chunk, PROGRAM_CHUNK)
    for i in range(0, n, chunk):
        _run_into(out, i, be, cfg, {k: v[i:i + chunk] for k, v in ins.items()}, engine)
    return out


@dataclass
class Result:
    """Outputs of :func:`shade_triangles` for N triangles (S = 2w - 1).

    ``normals_raw`` (N, S, S, 3) int64 in format ``normal``, indexed [triangle][j][i][xyz]
    (i along A->B, j along A->C); ``diffuse_raw``/``specular_raw`` (N, S, S) in ``out``;
    ``flag`` (N,) the out-of-range flag; ``valid`` (S, S) the lattice points inside the
    triangle.  ``normals``, ``diffuse``, ``specular`` are the same as real values.
    ``start``: index of the first of these triangles in the whole input (a chunk of
    :func:`shade_stream`; 0 for :func:`shade_triangles`).
    """

    cfg: Config
    inputs_raw: dict
    normals_raw: np.ndarray
    diffuse_raw: np.ndarray
    specular_raw: np.ndarray
    flag: np.ndarray
    valid: np.ndarray = field(repr=False, default=None)
    start: int = 0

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
                    strict: bool = True, chunk: int = DEFAULT_CHUNK) -> Result:
    """Lighting textures of a batch of triangles.

    ``normals``: float array (N, 3, 3) of unit vertex normals [triangle][A, B, C][xyz].
    ``strict``: reject triangles with an edge wider than ``theta_max`` (else compute them and
    report ``flag``).  Raises :class:`InputError` naming the first bad triangle or field.
    Outputs take 11.6 KB a triangle at w = 9 (int64); for more triangles than fit in memory
    use :func:`shade_stream`.
    """
    _check_cfg(cfg)
    n = _triangle_array(normals)
    lf = _LightFields(light)
    lf.check_count(len(n))
    if engine not in ENGINES:
        _backend(cfg, engine, False)
    validate_triangles(n, cfg, strict=strict)
    raw = _quantise(n, cfg, lf.slice(0, len(n)))
    out = run_raw(raw, cfg, engine, chunk=chunk)
    return Result(cfg, raw, out.normals, out.diffuse, out.specular, out.flag,
                  lattice_map(cfg.w)[3])


def _triangle_chunks(triangles, chunk: int):
    """``(start, array (n <= chunk, 3, 3))`` pieces of an array (N, 3, 3) or of an iterable
    of arrays (n, 3, 3) / single triangles (3, 3)."""
    if isinstance(triangles, np.ndarray):
        arr = _triangle_array(triangles)
        return ((i, arr[i:i + chunk]) for i in range(0, len(arr), chunk))
    if isinstance(triangles, (str, bytes, dict)) or triangles is None:
        raise InputError(f"triangles must be an array (N, 3, 3) or an iterable of arrays "
                         f"(n, 3, 3), not {type(triangles).__name__}")
    try:
        it = iter(triangles)
    except TypeError:
        raise InputError(f"triangles must be an array (N, 3, 3) or an iterable of arrays "
                         f"(n, 3, 3), not {type(triangles).__name__}") from None
    return _rechunk(it, chunk)


def _rechunk(it, chunk: int):
    buf, nbuf, start, total = [], 0, 0, 0
    for k, item in enumerate(it):
        a = _real_array(item, f"triangles item {k} (from triangle {total})")
        if a.shape == (3, 3):
            a = a[None]
        if a.ndim != 3 or a.shape[1:] != (3, 3):
            raise InputError(f"triangles item {k} (from triangle {total}) has shape {a.shape}; "
                             "expected (n, 3, 3) or one triangle (3, 3)")
        total += len(a)
        while len(a):
            m = min(chunk - nbuf, len(a))
            buf.append(a[:m])
            nbuf += m
            a = a[m:]
            if nbuf == chunk:
                yield start, np.concatenate(buf)
                start += nbuf
                buf, nbuf = [], 0
    if nbuf:
        yield start, np.concatenate(buf)


def shade_stream(triangles, cfg: Config, light: Light | None = None, engine: str = "fast",
                 strict: bool = True, chunk: int = DEFAULT_CHUNK) -> Iterator[Result]:
    """Lighting textures of any number of triangles, one :class:`Result` per chunk of (at
    most) ``chunk`` triangles, in order; ``Result.start`` is the chunk's first triangle.

    ``triangles``: an array (N, 3, 3) or an iterable (e.g. a generator) of arrays (n, 3, 3)
    or single triangles (3, 3), re-chunked.  ``light``: single values, or per-triangle
    arrays covering the whole stream (checked chunk by chunk, and their length at the end).
    Memory is bounded by the chunk: the working set of one chunk plus the arrays of the
    results the caller keeps (bench/bench_model.py measures the peak for 10^6 triangles).
    The integers are those of :func:`shade_triangles` on the whole batch.  Bad arguments
    (configuration, engine, chunk, light, an array of the wrong shape) raise
    :class:`InputError` at the call; bad triangles in a stream when their chunk is reached,
    named by their index in the whole stream.
    """
    _check_cfg(cfg)
    chunk = _check_chunk(chunk)
    _backend(cfg, engine, False)                       # an unknown engine fails here
    lf = _LightFields(light)
    lf.rows()                                          # per-triangle fields agree in length
    if isinstance(triangles, np.ndarray):
        lf.check_count(len(_triangle_array(triangles)))
    pieces = _triangle_chunks(triangles, chunk)        # a non-iterable fails here
    return _stream(pieces, cfg, lf, engine, strict, chunk)


def _stream(pieces, cfg: Config, lf: _LightFields, engine: str, strict: bool, chunk: int):
    valid = lattice_map(cfg.w)[3]
    total = 0
    for start, tri in pieces:
        validate_triangles(tri, cfg, strict=strict, first=start)
        raw = _quantise(tri, cfg, lf.slice(start, len(tri)))
        out = run_raw(raw, cfg, engine, chunk=chunk)
        total = start + len(tri)
        yield Result(cfg, raw, out.normals, out.diffuse, out.specular, out.flag, valid, start)
    rows = lf.rows()
    if rows is not None and rows != total:
        raise InputError(f"per-triangle light fields have {rows} values for a stream of "
                         f"{total} triangles")
