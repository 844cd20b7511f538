"""Fixed-point formats and the exact-then-quantise arithmetic shared by every engine.

One rule everywhere (DESIGN §4): a format is ``(signed, int_bits, frac_bits)``, ``int_bits``
includes the sign bit and may be zero or negative for small signals (a signal whose magnitude
is below 2^-k carries k leading zeros that are simply not stored); the value is
``raw / 2**frac_bits``.  Every arithmetic result is exact (its format grows by the rules in
:class:`Fmt`), and precision is lost only in :meth:`Backend.quant`, which rounds
(``floor`` = arithmetic shift right, ``half_up`` = add half an ulp then floor) and handles
overflow (``saturate`` = clip to the format's range, ``wrap`` = two's complement modulo).

This module holds the format algebra and :class:`IntBackend`, the fast engine on numpy
``int64`` arrays.  ``model.fxp`` holds the fxpmath engine and ``rtl`` the Amaranth one; all
three run the same block functions of ``model.blocks`` and must agree bit for bit.
"""
from __future__ import annotations

import contextlib
import math
from dataclasses import dataclass

import numpy as np

__all__ = ["Fmt", "FormatError", "quantise_raw", "IntBackend", "MAX_WORD", "HARD_MAX_WORD", "fmt_for", "as_raw",
           "quantise_real"]

#: Widest word the integer engine keeps in numpy int64 (one bit of headroom for the half-ulp
#: addition of ``half_up`` rounding); wider exact intermediates are computed on Python
#: integers (numpy object arrays): exact, slower.
MAX_WORD = 62
#: Widest intermediate any engine accepts (a sanity limit on configurations).
HARD_MAX_WORD = 160


class FormatError(ValueError):
    """A configuration whose derived formats cannot be built or exceed an engine's words."""


@dataclass(frozen=True)
class Fmt:
    """A fixed-point format: ``raw / 2**frac_bits`` in ``width = int_bits + frac_bits`` bits."""

    signed: bool
    int_bits: int
    frac_bits: int

    def __post_init__(self):
        if self.width < 1:
            raise FormatError(f"format {self} has width {self.width} < 1")

    @property
    def width(self) -> int:
        return self.int_bits + self.frac_bits

    @property
    def min_raw(self) -> int:
        return -(1 << (self.width - 1)) if self.signed else 0

    @property
    def max_raw(self) -> int:
        return (1 << (self.width - 1)) - 1 if self.signed else (1 << self.width) - 1

    @property
    def ulp(self) -> float:
        return 2.0 ** -self.frac_bits

    @property
    def max_value(self) -> float:
        return self.max_raw * self.ulp

    @property
    def min_value(self) -> float:
        return self.min_raw * self.ulp

    def __str__(self) -> str:
        return f"{'s' if self.signed else 'u'}({self.int_bits},{self.frac_bits})"

    def to_json(self) -> dict:
        return {"signed": self.signed, "int_bits": self.int_bits, "frac_bits": self.frac_bits,
                "width": self.width}

    # --- exact growth rules (the only place they are written) -------------------------
    def _as_signed_int(self) -> int:
        return self.int_bits if self.signed else self.int_bits + 1

    def mul(self, other: "Fmt") -> "Fmt":
        """Exact product format. signed x signed needs ia+ib (the -2^a * -2^b corner)."""
        return Fmt(self.signed or other.signed, self.int_bits + other.int_bits,
                   self.frac_bits + other.frac_bits)

    def add(self, other: "Fmt") -> "Fmt":
        frac = max(self.frac_bits, other.frac_bits)
        if not self.signed and not other.signed:
            return Fmt(False, max(self.int_bits, other.int_bits) + 1, frac)
        return Fmt(True, max(self._as_signed_int(), other._as_signed_int()) + 1, frac)

    def sub(self, other: "Fmt") -> "Fmt":
        frac = max(self.frac_bits, other.frac_bits)
        return Fmt(True, max(self._as_signed_int(), other._as_signed_int()) + 1, frac)

    def neg(self) -> "Fmt":
        return Fmt(True, self._as_signed_int() + 1, self.frac_bits)

    def shl(self, k: int) -> "Fmt":
        """Multiply by 2**k, k >= 0 (raw shifted left; free in hardware)."""
        return Fmt(self.signed, self.int_bits + k, self.frac_bits)

    def sum_of(self, n: int) -> "Fmt":
        """Exact format of a sum of ``n`` values of this format."""
        grow = max(0, math.ceil(math.log2(n))) if n > 1 else 0
        return Fmt(True if self.signed else False, self.int_bits + grow, self.frac_bits)

    def max0(self) -> "Fmt":
        """Format of max(0, v): the sign bit is dropped."""
        return Fmt(False, self.int_bits - 1, self.frac_bits) if self.signed else self

    def represent(self, value: float, rounding: str = "half_up") -> int:
        """Raw integer of a real constant, rounded and saturated into this format."""
        return int(quantise_real(value, self, rounding))


def fmt_for(bound: float, frac_significant: int, signed: bool = True) -> Fmt:
    """Smallest format holding ``|v| <= bound`` with ``frac_significant`` bits below the
    leading one when the bound is below 1 (i.e. constant *relative* precision for small
    signals) and that many fraction bits otherwise.

    Rule: ``int_bits = ceil(log2(bound * (1 + 2^-6))) + 1`` for signed (the 1/64 margin keeps
    a value sitting at a power of two, like 1.0, strictly inside), ``frac_bits =
    frac_significant + max(0, 1 - int_bits)``.
    """
    if not (bound > 0 and math.isfinite(bound)):
        raise FormatError(f"cannot size a format for bound {bound!r}")
    top = math.ceil(math.log2(bound * (1 + 2 ** -6)))
    int_bits = top + 1 if signed else top
    lz = max(0, (1 if signed else 0) - int_bits)
    return Fmt(signed, int_bits, frac_significant + lz)


def quantise_real(values, fmt: Fmt, rounding: str = "half_up") -> np.ndarray:
    """Raw integers of real values (float64) rounded into ``fmt`` (``half_up``: add half an
    ulp, then floor; ``floor``) and saturated to its range; the one float-to-fixed
    conversion (inputs of the processor, polynomial coefficients).  Scaling by a power of
    two is exact in float64, and so are ``floor`` and the fraction ``scaled - floor(scaled)``,
    so the rounding is exact too (``floor(scaled + 0.5)`` would not be: the sum rounds up for
    the float just below a tie, 0.5 - 2^-54 + 0.5 = 1.0 in float64)."""
    scaled = np.asarray(values, dtype=np.float64) * (2.0 ** fmt.frac_bits)
    raw = np.floor(scaled)
    if rounding == "half_up":
        raw = raw + (scaled - raw >= 0.5)
    raw = np.clip(raw, float(fmt.min_raw), float(fmt.max_raw))
    if fmt.width > MAX_WORD:
        return np.vectorize(lambda v: min(fmt.max_raw, max(fmt.min_raw, int(v))), otypes=[object])(raw)
    return raw.astype(np.int64)


#: The ``clip`` ufunc itself: ``np.clip`` wraps it in Python-level argument handling that
#: costs more than the clipping of a small array (measured 3x on (512, 26, 3) int64).
try:
    from numpy._core.umath import clip as _clip
except ImportError:                                   # other numpy layouts: the public wrapper
    _clip = np.clip


def _shifted_range(src: Fmt, shift: int, rounding: str):
    """Range ``(lo, hi)`` of raw values of ``src`` after the rounding shift of
    :func:`quantise_raw` (before overflow handling); exact Python integers."""
    lo, hi = src.min_raw, src.max_raw
    if shift > 0:
        h = (1 << (shift - 1)) if rounding == "half_up" else 0
        return (lo + h) >> shift, (hi + h) >> shift
    return lo << -shift, hi << -shift


def quantise_raw(raw: np.ndarray, src: Fmt, dst: Fmt, rounding: str, overflow: str, *,
                 trusted: bool = False) -> np.ndarray:
    """Quantise raw integers of format ``src`` into ``dst`` (numpy int64, vectorised).

    ``floor``: arithmetic shift right by ``src.frac - dst.frac``; ``half_up``: add
    ``2**(shift-1)`` first.  A negative shift is an exact left shift.  ``saturate`` clips to
    ``[dst.min_raw, dst.max_raw]``; ``wrap`` keeps the low ``dst.width`` bits (two's
    complement for signed formats).

    ``trusted``: the caller guarantees that every value lies in ``src``'s range (true of every
    exact result of :class:`IntBackend`, whose formats are sized by the :class:`Fmt` growth
    rules, and of its checked inputs); the overflow step is then skipped where ``src``'s
    shifted range already fits ``dst`` (it would change nothing).  The result never aliases
    ``raw`` unless no step changes a value (then it is ``raw`` itself, as int64).
    """
    shift = src.frac_bits - dst.frac_bits
    r = np.asarray(raw)
    wide = src.width > MAX_WORD or dst.width - min(shift, 0) > MAX_WORD or r.dtype == object
    if wide:
        return _quantise_wide(r, src, dst, rounding, overflow, shift)
    if r.dtype != np.int64:
        r = r.astype(np.int64)
    plan = _quant_plan(src, dst, rounding, overflow, trusted)
    if r.ndim == 0:                              # 0-d: through a one-element array
        return _quant_int64(r.reshape(1), plan).reshape(())
    return _quant_int64(r, plan)


def _quant_plan(src: Fmt, dst: Fmt, rounding: str, overflow: str, trusted: bool = True):
    """The steps of :func:`quantise_raw` for one format pair on int64 arrays, precomputed:
    ``(shift, half, lo, hi, wrap)`` (``lo``/``hi`` None: no overflow step, only when
    ``trusted`` and ``src``'s shifted range fits ``dst``), or None where Python integers are
    needed."""
    shift = src.frac_bits - dst.frac_bits
    if src.width > MAX_WORD or dst.width - min(shift, 0) > MAX_WORD:
        return None
    half = (1 << (shift - 1)) if shift > 0 and rounding == "half_up" else 0
    lo, hi = _shifted_range(src, shift, rounding)
    if trusted and dst.min_raw <= lo and hi <= dst.max_raw:
        return shift, half, None, None, False
    if overflow == "saturate":
        return shift, half, dst.min_raw, dst.max_raw, False
    return shift, half, (1 << (dst.width - 1)) if dst.signed else 0, (1 << dst.width) - 1, True


def _quant_int64(r: np.ndarray, plan) -> np.ndarray:
    """:func:`quantise_raw` by a :func:`_quant_plan` on an int64 array: the same integers,
    in place on the one buffer it allocates (or ``r`` itself where nothing changes)."""
    shift, half, lo, hi, wrap = plan
    own = False
    if shift > 0:
        if half:
            r = r + half
            np.right_shift(r, shift, out=r)
        else:
            r = r >> shift
        own = True
    elif shift < 0:
        r = r << -shift
        own = True
    if lo is None:
        return r
    if not wrap:
        return _clip(r, lo, hi, out=r) if own else _clip(r, lo, hi)
    if not own:
        r = r.copy()
    if lo:                                        # signed: ((r + H) mod 2^w) - H
        r += lo
        r &= hi
        r -= lo
    else:
        r &= hi
    return r


def _quantise_wide(r, src: Fmt, dst: Fmt, rounding: str, overflow: str, shift: int):
    """:func:`quantise_raw` on Python integers (object arrays): words over ``MAX_WORD``."""
    r = r.astype(object)
    if shift > 0:
        if rounding == "half_up":
            r = r + (1 << (shift - 1))
        r = r >> shift
    elif shift < 0:
        r = r << -shift
    if overflow == "saturate":
        r = np.minimum(np.maximum(r, dst.min_raw), dst.max_raw)
    else:
        r = r & ((1 << dst.width) - 1)
        if dst.signed:
            r = np.where(r >= (1 << (dst.width - 1)), r - (1 << dst.width), r)
    return as_raw(r, dst)


def as_raw(r, fmt: Fmt) -> np.ndarray:
    """Raw integers in the engine's array kind for ``fmt``: int64 up to ``MAX_WORD`` bits,
    Python integers (object arrays) beyond.  No copy when ``r`` already is of that kind."""
    r = np.asarray(r)
    if fmt.width > MAX_WORD:
        return r if r.dtype == object else r.astype(object)     # elements become Python ints
    return r if r.dtype == np.int64 else r.astype(np.int64)


class _Val:
    """A value of the integer engine: ``raw`` (int64 array) and its format."""

    __slots__ = ("raw", "fmt")

    def __init__(self, raw, fmt: Fmt):
        self.raw = raw
        self.fmt = fmt

    @property
    def shape(self):
        return np.shape(self.raw)

    def real(self) -> np.ndarray:
        return np.asarray(self.raw, dtype=np.float64) * self.fmt.ulp


class Backend:
    """The arithmetic the block functions are written against.

    Values are batched arrays; vectors carry a trailing axis of 3 components.  Every exact
    operation grows its format by the :class:`Fmt` rules; :meth:`quant` is the only lossy
    operation.  ``name`` arguments name signals (for traces and RTL signal names), ``level``
    tells the RTL engine which quantisation points may take a pipeline register
    (1 = block outputs, 2 = stage boundaries, 3 = every multiplier).
    """

    def __init__(self, rounding: str, overflow: str, trace: bool = False):
        self.rounding = rounding
        self.overflow = overflow
        self.trace = {} if trace else None
        self._scope: list[str] = []

    @contextlib.contextmanager
    def scope(self, name: str):
        self._scope.append(name)
        try:
            yield
        finally:
            self._scope.pop()

    def _record(self, name: str, value):
        if self.trace is not None:
            key = "/".join(self._scope + [name])
            if key in self.trace:
                raise KeyError(f"signal {key} traced twice")
            self.trace[key] = self.raw_of(value)

    # --- data movement (no arithmetic): shared by the software engines -----------------
    def reg(self, v, level: int):
        """Pipeline boundary: the identity in software engines."""
        return v

    def copies(self, v, name: str):
        """Two register copies of ``v``, one for each of two consumers (the RTL engine's, at
        the DSP-speed level: a clock of latency, no arithmetic): ``(v, v)`` in software
        engines."""
        return v, v

    def stack(self, vals, axis: int):
        fmts = {v.fmt for v in vals}
        if len(fmts) != 1:
            raise FormatError(f"stacking values of different formats {sorted(map(str, fmts))}")
        raws = [self.raw_of(v) for v in vals]
        shape = np.broadcast_shapes(*(np.shape(r) for r in raws))
        return self.value(np.stack([np.broadcast_to(r, shape) for r in raws], axis=axis), vals[0].fmt)

    def take(self, v, index, axis: int):
        return self.value(np.take(self.raw_of(v), index, axis=axis), v.fmt)

    def merge_axes(self, v, start: int, count: int):
        """Merge ``count`` consecutive axes starting at (negative) axis ``start``."""
        r = self.raw_of(v)
        sh = r.shape
        a = start % len(sh)
        new = sh[:a] + (int(np.prod(sh[a:a + count])),) + sh[a + count:]
        return self.value(r.reshape(new), v.fmt)

    def split_axis(self, v, axis: int, dims):
        r = self.raw_of(v)
        sh = r.shape
        a = axis % len(sh)
        return self.value(r.reshape(sh[:a] + tuple(dims) + sh[a + 1:]), v.fmt)

    def expand(self, v, k: int, vector: bool = False):
        """Insert ``k`` unit axes before the component axis (vectors) or at the end."""
        r = self.raw_of(v)
        for _ in range(k):
            r = np.expand_dims(r, -2 if vector else -1)
        return self.value(r, v.fmt)

    def const_array(self, raws, fmt: Fmt):
        """An array of constants (e.g. the baseline's lattice weights)."""
        return self.value(np.asarray(raws, dtype=np.int64), fmt)

    def value_as(self, v, fmt: Fmt):
        """Reinterpret the same raw bits in another format of equal width (an exact scaling
        by a power of two, a free wire in hardware)."""
        if fmt.width != v.fmt.width or fmt.signed != v.fmt.signed:
            raise FormatError(f"cannot reinterpret {v.fmt} as {fmt}")
        return self.value(self.raw_of(v), fmt)

    def select(self, mask: np.ndarray, a, b):
        """``a`` where the static mask is true, else ``b`` (same format)."""
        if a.fmt != b.fmt:
            raise FormatError(f"select of different formats {a.fmt}, {b.fmt}")
        ra, rb = self.raw_of(a), self.raw_of(b)
        return self.value(np.where(mask, ra, rb), a.fmt)

    def where(self, mask: np.ndarray, a):
        """``a`` where the (static, boolean) mask is true, else 0."""
        return self.value(np.where(mask, self.raw_of(a), 0), a.fmt)

    def max0(self, a):
        return self.value(np.maximum(self.raw_of(a), 0), a.fmt.max0())

    def less(self, a, raw_threshold: int):
        return self.value((self.raw_of(a) < raw_threshold).astype(np.int64), Fmt(False, 1, 0))

    def any(self, flags, axis):
        return self.value(np.any(self.raw_of(flags) != 0, axis=axis).astype(np.int64), Fmt(False, 1, 0))

    def or_(self, a, b):
        return self.value(((self.raw_of(a) != 0) | (self.raw_of(b) != 0)).astype(np.int64),
                          Fmt(False, 1, 0))

    def output(self, a, name: str):
        self._record(name, a)
        return a

    def check_width(self, fmt: Fmt, what: str):
        if fmt.width > HARD_MAX_WORD:
            raise FormatError(f"exact intermediate {what} needs {fmt.width} bits > {HARD_MAX_WORD}; "
                              "reduce normal_frac, coef_frac or guard")
        return fmt


def _obj(x):
    """``x`` as an object array (Python integers), for words over ``MAX_WORD`` bits."""
    x = np.asarray(x)
    return x if x.dtype == object else x.astype(object)


class IntBackend(Backend):
    """The fast engine: numpy int64 raw values (bit-identical to the fxpmath engine); exact
    intermediates wider than ``MAX_WORD`` bits are computed on Python integers.

    Memory discipline: an array is never modified once a value holds it (values may share
    arrays: views, pass-through signals, the caller's inputs), so data movement returns
    views where numpy can (``take`` of one index, reshapes, ``expand``) and arithmetic works
    in place only on buffers it allocated itself within the same operation (the alignment
    shift of ``add``/``sub``, the products of ``dot``, the rounding shift and the clip of
    ``quant``).  Inputs (:meth:`value`) are checked to lie in their format, so every raw
    value of this engine lies in its format's range and :meth:`quant` skips the overflow
    step where the source format's range already fits the destination (it would change
    nothing; ``quantise_raw(trusted=True)``).
    """

    def __init__(self, rounding: str, overflow: str, trace: bool = False):
        super().__init__(rounding, overflow, trace)
        self._fmts: dict = {}
        self._plans: dict = {}

    # --- values -------------------------------------------------------------------------
    def value(self, raw, fmt: Fmt) -> _Val:
        """A value from raw integers (inputs, constant arrays); they must lie in ``fmt``."""
        r = as_raw(raw, fmt)
        if r.size:
            lo, hi = r.min(), r.max()
            if lo < fmt.min_raw or hi > fmt.max_raw:
                raise FormatError(f"raw values in [{lo}, {hi}] do not fit format {fmt} "
                                  f"(raw range [{fmt.min_raw}, {fmt.max_raw}])")
        return _Val(r, fmt)

    def const(self, raw: int, fmt: Fmt) -> _Val:
        return _Val(np.int64(raw) if fmt.width <= MAX_WORD else raw, fmt)

    def raw_of(self, v: _Val) -> np.ndarray:
        return as_raw(v.raw, v.fmt)

    # --- data movement: views where numpy can, never a copy of a copy -------------------
    def stack(self, vals, axis: int):
        fmts = {v.fmt for v in vals}
        if len(fmts) != 1:
            raise FormatError(f"stacking values of different formats {sorted(map(str, fmts))}")
        raws = [np.asarray(v.raw) for v in vals]
        shape = raws[0].shape
        if any(r.shape != shape for r in raws):
            shape = np.broadcast_shapes(*(r.shape for r in raws))
            raws = [np.broadcast_to(r, shape) for r in raws]
        return _Val(np.stack(raws, axis=axis), vals[0].fmt)

    def take(self, v, index, axis: int):
        r = np.asarray(v.raw)
        if isinstance(index, (int, np.integer)):          # one index: a view
            return _Val(r[(slice(None),) * (axis % r.ndim) + (index,)], v.fmt)
        return _Val(np.take(r, index, axis=axis), v.fmt)

    def merge_axes(self, v, start: int, count: int):
        r = np.asarray(v.raw)
        sh = r.shape
        a = start % len(sh)
        new = sh[:a] + (int(np.prod(sh[a:a + count])),) + sh[a + count:]
        return _Val(r.reshape(new), v.fmt)

    def split_axis(self, v, axis: int, dims):
        r = np.asarray(v.raw)
        sh = r.shape
        a = axis % len(sh)
        return _Val(r.reshape(sh[:a] + tuple(dims) + sh[a + 1:]), v.fmt)

    def expand(self, v, k: int, vector: bool = False):
        r = np.asarray(v.raw)
        for _ in range(k):
            r = np.expand_dims(r, -2 if vector else -1)
        return _Val(r, v.fmt)

    def value_as(self, v, fmt: Fmt):
        if fmt.width != v.fmt.width or fmt.signed != v.fmt.signed:
            raise FormatError(f"cannot reinterpret {v.fmt} as {fmt}")
        return _Val(v.raw, fmt)

    def select(self, mask: np.ndarray, a, b):
        if a.fmt != b.fmt:
            raise FormatError(f"select of different formats {a.fmt}, {b.fmt}")
        return _Val(np.where(mask, a.raw, b.raw), a.fmt)

    def where(self, mask: np.ndarray, a):
        return _Val(np.where(mask, a.raw, 0), a.fmt)

    def max0(self, a):
        r = np.asarray(a.raw)
        if r.dtype == object:
            return _Val(np.maximum(r, 0), a.fmt.max0())
        return _Val(_clip(r, 0, np.iinfo(np.int64).max), a.fmt.max0())

    def less(self, a, raw_threshold: int):
        return _Val((np.asarray(a.raw) < raw_threshold).astype(np.int64), Fmt(False, 1, 0))

    def any(self, flags, axis):
        return _Val(np.any(np.asarray(flags.raw) != 0, axis=axis).astype(np.int64), Fmt(False, 1, 0))

    def or_(self, a, b):
        return _Val(((np.asarray(a.raw) != 0) | (np.asarray(b.raw) != 0)).astype(np.int64),
                    Fmt(False, 1, 0))

    # --- exact arithmetic ---------------------------------------------------------------
    def _grown(self, op: str, fa: Fmt, fb, what: str):
        """``(f, wide, sa, sb)``: exact result format of ``op``, whether it needs Python
        integers, and the left shifts aligning each operand to it (``add``/``sub``).  Cached:
        the block functions repeat few format pairs, and this is the per-operation cost
        that does not shrink with the chunk."""
        key = (op, fa, fb)
        plan = self._fmts.get(key)
        if plan is None:
            if op == "dot":
                f = fa.mul(fb).sum_of(3)
            elif op == "shl":
                f = fa.shl(fb)
            else:
                f = getattr(fa, op)(fb)
            self.check_width(f, what)
            sa = f.frac_bits - fa.frac_bits
            sb = f.frac_bits - fb.frac_bits if isinstance(fb, Fmt) else 0
            plan = self._fmts[key] = (f, f.width > MAX_WORD, sa, sb)
        return plan

    @staticmethod
    def _into(op, x, own_x, y, own_y):
        """``op(x, y)``, written into a buffer this operation owns when shapes allow."""
        if own_x and type(x) is np.ndarray and (np.ndim(y) == 0 or x.shape == y.shape):
            return op(x, y, out=x)
        if own_y and type(y) is np.ndarray and (np.ndim(x) == 0 or x.shape == y.shape):
            return op(x, y, out=y)
        return op(x, y)

    def _addsub(self, op, ufunc, a: _Val, b: _Val, what: str) -> _Val:
        f, wide, sa, sb = self._grown(op, a.fmt, b.fmt, what)
        x, y = (_obj(a.raw), _obj(b.raw)) if wide else (a.raw, b.raw)
        if sa:
            x = x << sa
        if sb:
            y = y << sb
        return _Val(self._into(ufunc, x, bool(sa), y, bool(sb)), f)

    def mul(self, a: _Val, b: _Val) -> _Val:
        f, wide, _, _ = self._grown("mul", a.fmt, b.fmt, "product")
        if wide:
            return _Val(_obj(a.raw) * _obj(b.raw), f)
        return _Val(a.raw * b.raw, f)

    def scale(self, vec: _Val, s: _Val) -> _Val:
        """Vector (..., 3) times scalar (...)."""
        f, wide, _, _ = self._grown("mul", vec.fmt, s.fmt, "product")
        sr = np.asarray(s.raw)[..., None]
        if wide:
            return _Val(_obj(vec.raw) * _obj(sr), f)
        return _Val(vec.raw * sr, f)

    def add(self, a: _Val, b: _Val) -> _Val:
        return self._addsub("add", np.add, a, b, "sum")

    def sub(self, a: _Val, b: _Val) -> _Val:
        return self._addsub("sub", np.subtract, a, b, "difference")

    def shl(self, a: _Val, k: int) -> _Val:
        f, wide, _, _ = self._grown("shl", a.fmt, k, "shift")
        return _Val((_obj(a.raw) if wide else a.raw) << k, f)

    def dot(self, a: _Val, b: _Val) -> _Val:
        """Exact ``a.b`` over the component axis: three products and two sums written out
        (a reduction over a length-3 axis is several times slower in numpy)."""
        f, wide, _, _ = self._grown("dot", a.fmt, b.fmt, "dot product")
        ra, rb = (_obj(a.raw), _obj(b.raw)) if wide else (a.raw, b.raw)
        acc = ra[..., 0] * rb[..., 0]
        tmp = ra[..., 1] * rb[..., 1]
        acc = self._into(np.add, acc, True, tmp, True)
        if tmp is not acc and type(tmp) is np.ndarray and tmp.shape == acc.shape:
            tmp = np.multiply(ra[..., 2], rb[..., 2], out=tmp)
        else:
            tmp = ra[..., 2] * rb[..., 2]
        return _Val(self._into(np.add, acc, True, tmp, True), f)

    def quant(self, a: _Val, fmt: Fmt, name: str, level: int = 3) -> _Val:
        key = (a.fmt, fmt)
        plan = self._plans.get(key)
        if plan is None:
            plan = self._plans[key] = _quant_plan(a.fmt, fmt, self.rounding, self.overflow)
        r = a.raw
        if plan is None or type(r) is not np.ndarray or r.dtype != np.int64:
            r = quantise_raw(r, a.fmt, fmt, self.rounding, self.overflow, trusted=True)
        else:
            r = _quant_int64(r, plan)
        v = _Val(r, fmt)
        self._record(name, v)
        return v

    def lookup(self, idx: _Val, table, name: str) -> _Val:
        """Table read (a ROM): ``table.raw[i]`` in format ``table.fmt`` at every raw index
        ``i`` of ``idx`` (unsigned, ``table.k`` bits, so always in range); exact."""
        if idx.fmt.signed or idx.fmt.width != table.k:
            raise FormatError(f"table index {name} must be unsigned {table.k} bits, not {idx.fmt}")
        rom = np.asarray(table.raw, dtype=np.int64)
        v = _Val(rom[np.asarray(idx.raw, dtype=np.int64)], table.fmt)
        self._record(name, v)
        return v
