"""The fxpmath engine: the readable bit-true reference the fast integer engine is checked
against.

Every value is an ``fxpmath.Fxp`` built from one template (:meth:`FxpBackend.template`) with
every option set explicitly (DESIGN §4 lists the traps): rounding ``floor`` or
``nearest_posinf`` (= half-up; fxpmath's ``trunc`` rounds toward zero and ``around`` is
half-to-even, neither is used), overflow ``saturate`` or ``wrap``.  Exact products and sums
are fxpmath's own full-precision ``*``, ``+`` and ``-``; quantisation is ``Fxp.equal`` into a
template of the destination format.  Only data movement (stacking, indexing, broadcasting)
touches raw integers directly.
"""
from __future__ import annotations

import numpy as np
from fxpmath import Fxp

from .fixed import MAX_WORD, Backend, Fmt, FormatError, as_raw

__all__ = ["FxpBackend"]

_ROUNDING = {"floor": "floor", "half_up": "nearest_posinf"}


class _FV:
    """An Fxp value and the project format it must have (checked after every operation)."""

    __slots__ = ("fx", "fmt")

    def __init__(self, fx: Fxp, fmt: Fmt):
        self.fx = fx
        self.fmt = fmt


class FxpBackend(Backend):
    """Block arithmetic on ``fxpmath.Fxp`` objects.

    Words are limited to ``MAX_WORD`` (62) bits: fxpmath 0.4.10 computes wider products in
    overflowing int64 and rounds words over 64 bits through floats (measured: ``floor`` of
    ``-(2^69 + 7) / 2^36`` gives ``-2^33`` instead of ``-2^33 - 1``), so it cannot serve as the
    reference there.  The fast engine handles wider words exactly on Python integers.
    """

    def check_width(self, fmt: Fmt, what: str):
        if fmt.width > MAX_WORD:
            raise FormatError(f"the fxpmath engine cannot hold the exact {what} of {fmt.width} "
                              f"bits (> {MAX_WORD}: fxpmath rounds wider words through floats); "
                              "use the fast engine for this configuration")
        return fmt

    def template(self, fmt: Fmt, overflow: str | None = None) -> Fxp:
        return Fxp(None, signed=fmt.signed, n_word=fmt.width, n_frac=fmt.frac_bits,
                   rounding=_ROUNDING[self.rounding], overflow=overflow or self.overflow,
                   shifting="expand", op_sizing="optimal", op_method="raw")

    def value(self, raw, fmt: Fmt) -> _FV:
        raw = as_raw(raw, fmt)
        fx = self.template(fmt, overflow="wrap")
        fx.set_val(raw, raw=True)
        fx.val = np.asarray(fx.val).reshape(raw.shape)
        return _FV(fx, fmt)

    def const(self, raw: int, fmt: Fmt) -> _FV:
        return self.value(np.int64(raw), fmt)

    def raw_of(self, v: _FV) -> np.ndarray:
        return as_raw(v.fx.val, v.fmt)

    def _exact(self, fx: Fxp, fmt: Fmt, what: str) -> _FV:
        """Adopt fxpmath's exact result as format ``fmt`` (same scale, value in range)."""
        self.check_width(fmt, what)
        raw = np.asarray(fx.val)
        if fx.n_frac != fmt.frac_bits:
            raise FormatError(f"fxpmath {what} has {fx.n_frac} fraction bits, expected {fmt}")
        if np.size(raw) and (np.min(raw) < fmt.min_raw or np.max(raw) > fmt.max_raw):
            raise FormatError(f"exact {what} does not fit its format {fmt}")
        return self.value(raw, fmt)

    def _bcast(self, a: _FV, shape) -> _FV:
        r = self.raw_of(a)
        if r.shape == tuple(shape):
            return a
        return self.value(np.broadcast_to(r, shape), a.fmt)

    def _pair(self, a: _FV, b: _FV, out: Fmt):
        shape = np.broadcast_shapes(self.raw_of(a).shape, self.raw_of(b).shape)
        self.check_width(out, "result")
        return self._bcast(a, shape).fx, self._bcast(b, shape).fx

    def mul(self, a: _FV, b: _FV) -> _FV:
        f = a.fmt.mul(b.fmt)
        x, y = self._pair(a, b, f)
        return self._exact(x * y, f, "product")

    def scale(self, vec: _FV, s: _FV) -> _FV:
        sb = self.value(self.raw_of(s)[..., None], s.fmt)
        return self.mul(vec, sb)

    def add(self, a: _FV, b: _FV) -> _FV:
        f = a.fmt.add(b.fmt)
        x, y = self._pair(a, b, f)
        return self._exact(x + y, f, "sum")

    def sub(self, a: _FV, b: _FV) -> _FV:
        f = a.fmt.sub(b.fmt)
        x, y = self._pair(a, b, f)
        return self._exact(x - y, f, "difference")

    def shl(self, a: _FV, k: int) -> _FV:
        return self.mul(a, self.value(np.int64(1 << k), Fmt(False, k + 1, 0)))

    def dot(self, a: _FV, b: _FV) -> _FV:
        p = self.mul(a, b)
        comp = [self.take(p, i, axis=-1) for i in range(3)]
        return self.add(self.add(comp[0], comp[1]), comp[2])

    def quant(self, a: _FV, fmt: Fmt, name: str, level: int = 3) -> _FV:
        """``Fxp.equal`` into a template of ``fmt``: fxpmath's own rounding and its own
        ``saturate``/``wrap`` (deliberately not an explicit clip, so that the fast engine's
        saturation is checked against an independent implementation)."""
        q = self.template(fmt)
        q.equal(a.fx)
        q.val = np.asarray(q.val).reshape(np.shape(a.fx.val))
        v = _FV(q, fmt)
        self._record(name, v)
        return v

    def lookup(self, idx: _FV, table, name: str) -> _FV:
        """Table read: the real entries ``table.values`` quantised by fxpmath itself
        (``nearest_posinf`` = half-up, ``saturate``; the fast engine rounds them with
        :meth:`model.fixed.Fmt.represent`, so the table contents are checked too), indexed by
        the raw index."""
        fmt = table.fmt
        rom = Fxp(None, signed=fmt.signed, n_word=fmt.width, n_frac=fmt.frac_bits,
                  rounding="nearest_posinf", overflow="saturate", shifting="expand",
                  op_sizing="optimal", op_method="raw")
        rom.set_val(np.asarray(table.values, dtype=np.float64))
        i = self.raw_of(idx)
        if idx.fmt.signed or idx.fmt.width != table.k or (i.size and (i.min() < 0 or i.max() >= table.entries)):
            raise FormatError(f"table index {name} must be unsigned {table.k} bits, not {idx.fmt}")
        v = self.value(np.asarray(rom.val, dtype=np.int64)[i], fmt)
        self._record(name, v)
        return v
