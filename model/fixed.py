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
    two is exact in float64, so the rounding is exact too."""
    scaled = np.asarray(values, dtype=np.float64) * (2.0 ** fmt.frac_bits)
    raw = np.floor(scaled + 0.5) if rounding == "half_up" else np.floor(scaled)
    raw = np.clip(raw, float(fmt.min_raw), float(fmt.max_raw))
    if fmt.width > MAX_WORD:
        return np.vectorize(lambda v: min(fmt.max_raw, max(fmt.min_raw, int(v))), otypes=[object])(raw)
    return raw.astype(np.int64)


def quantise_raw(raw: np.ndarray, src: Fmt, dst: Fmt, rounding: str, overflow: str) -> np.ndarray:
    """Quantise raw integers of format ``src`` into ``dst`` (numpy int64, vectorised).

    ``floor``: arithmetic shift right by ``src.frac - dst.frac``; ``half_up``: add
    ``2**(shift-1)`` first.  A negative shift is an exact left shift.  ``saturate`` clips to
    ``[dst.min_raw, dst.max_raw]``; ``wrap`` keeps the low ``dst.width`` bits (two's
    complement for signed formats).
    """
    shift = src.frac_bits - dst.frac_bits
    wide = src.width > MAX_WORD or dst.width - min(shift, 0) > MAX_WORD or \
        np.asarray(raw).dtype == object
    r = np.asarray(raw).astype(object if wide else np.int64)
    k = (lambda v: v) if wide else np.int64            # constants in the array's kind
    if shift > 0:
        if rounding == "half_up":
            r = r + k(1 << (shift - 1))
        r = r >> k(shift)
    elif shift < 0:
        r = r << k(-shift)
    if overflow == "saturate":
        r = np.minimum(np.maximum(r, k(dst.min_raw)), k(dst.max_raw))
    else:
        r = r & k((1 << dst.width) - 1)
        if dst.signed:
            r = np.where(r >= k(1 << (dst.width - 1)), r - k(1 << dst.width), r)
    return as_raw(r, dst)


def as_raw(r, fmt: Fmt) -> np.ndarray:
    """Raw integers in the engine's array kind for ``fmt``: int64 up to ``MAX_WORD`` bits,
    Python integers (object arrays) beyond."""
    if fmt.width > MAX_WORD:
        return np.asarray(r).astype(object)          # elements become Python ints
    return np.asarray(r).astype(np.int64)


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


class IntBackend(Backend):
    """The fast engine: numpy int64 raw values (bit-identical to the fxpmath engine); exact
    intermediates wider than ``MAX_WORD`` bits are computed on Python integers."""

    def value(self, raw, fmt: Fmt) -> _Val:
        return _Val(as_raw(raw, fmt), fmt)

    def const(self, raw: int, fmt: Fmt) -> _Val:
        return _Val(np.int64(raw) if fmt.width <= MAX_WORD else raw, fmt)

    def raw_of(self, v: _Val) -> np.ndarray:
        return as_raw(v.raw, v.fmt)

    @staticmethod
    def _kind(x, f: Fmt):
        """Operand in the array kind the result format ``f`` needs."""
        return np.asarray(x).astype(object) if f.width > MAX_WORD else x

    def _align(self, a: _Val, f: Fmt):
        s = f.frac_bits - a.fmt.frac_bits
        r = self._kind(a.raw, f)
        return r << (s if f.width > MAX_WORD else np.int64(s)) if s else r

    def mul(self, a: _Val, b: _Val) -> _Val:
        f = self.check_width(a.fmt.mul(b.fmt), "product")
        return _Val(self._kind(a.raw, f) * self._kind(b.raw, f), f)

    def scale(self, vec: _Val, s: _Val) -> _Val:
        """Vector (..., 3) times scalar (...)."""
        f = self.check_width(vec.fmt.mul(s.fmt), "product")
        return _Val(self._kind(vec.raw, f) * self._kind(np.asarray(s.raw)[..., None], f), f)

    def add(self, a: _Val, b: _Val) -> _Val:
        f = self.check_width(a.fmt.add(b.fmt), "sum")
        return _Val(self._align(a, f) + self._align(b, f), f)

    def sub(self, a: _Val, b: _Val) -> _Val:
        f = self.check_width(a.fmt.sub(b.fmt), "difference")
        return _Val(self._align(a, f) - self._align(b, f), f)

    def shl(self, a: _Val, k: int) -> _Val:
        f = self.check_width(a.fmt.shl(k), "shift")
        return _Val(self._kind(a.raw, f) << (k if f.width > MAX_WORD else np.int64(k)), f)

    def dot(self, a: _Val, b: _Val) -> _Val:
        f = self.check_width(a.fmt.mul(b.fmt).sum_of(3), "dot product")
        p = self._kind(a.raw, f) * self._kind(b.raw, f)
        return _Val(p.sum(axis=-1), f)

    def quant(self, a: _Val, fmt: Fmt, name: str, level: int = 3) -> _Val:
        v = _Val(quantise_raw(a.raw, a.fmt, fmt, self.rounding, self.overflow), fmt)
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
