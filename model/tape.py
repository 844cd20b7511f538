"""The fast engine compiled: the block functions traced once per configuration and chunk
size into a flat tape of numpy calls on buffers allocated once, then replayed per chunk.

:class:`TapeBackend` runs the same block functions of :mod:`model.blocks` as
:class:`model.fixed.IntBackend`, with the same format rules (its ``_grown`` plans and
``_quant_plan``), but records each integer operation instead of doing it.  :func:`compile`
turns the record into a :class:`Program`:

- exact rewrites (:class:`_Rewriter`: chained shifts, alignment shifts factored out of sums
  and folded into the rounding shift, constants folded, ``max(0, .)`` into the preceding
  clip; in the Chebyshev recurrence ``(a << k) - a * m`` -> ``a * (2^k - m)`` and
  ``(X - (b << s) + h) >> s`` -> ``((X + h) >> s) - b``: 8 operations a step instead of 11)
  and dead-value removal;
- exact bounds of every value (:func:`_ranges`: interval arithmetic on Python integers
  from the input formats), which remove the clips, ``max(0, .)`` and wrapping masks that
  change nothing, and choose int32 storage and loops where a whole computation fits 32 bits
  (:func:`_narrow_set`; never where it would convert between int32 and int64);
- every result gets a preallocated buffer (int64, or int32), reused (best fit) once the value is dead,
  so a chunk's working set is a few buffers; an operation writes in place into an operand
  that dies at it (the rounding chain ``+ half``, ``>> shift``, ``clip`` works on one
  buffer), and a value whose only use is a ``stack`` is written straight into its slot;
- buffers hold the batch (triangles) innermost and vector components outermost
  (:func:`_order`), and every ufunc is called on memory-order views (:func:`_pv`), so
  each loop runs over contiguous triangles (numpy is several times slower on the
  3-component inner loops of the batch-first layout);
- views (components, reshapes, unit axes) are taken once, at compile time, and a step is a
  ``functools.partial`` with every array bound;
- a chain of elementwise operations on one value of few possible values (at most
  ``TABLE_MAX``; e.g. the specular power's repeated squarings of a clipped 17-bit dot
  product) is one lookup in a table of the chain's results (:func:`_tables`).

The integers are those of :class:`IntBackend` (the same int64 operations per element, up to
exact integer identities; every value is an exact integer below 2^62, so no rewrite can
overflow where the original did not; an int32 step runs only where its exact result is
bounded inside 32 bits, and :meth:`Program.run` checks that the inputs lie in their formats,
the premise of every bound); tests/test_tape.py checks every bound at run time on
full-range words; tests/test_api_fast.py compares both with the fxpmath
engine, also on words over the whole range of every input, and tests/test_fixed.py random
operation chains.  Configurations with an exact intermediate wider than ``MAX_WORD`` bits
(Python-integer arithmetic) are not compiled: :func:`compile` raises :class:`NotCompilable`
and the caller uses :class:`IntBackend`.  Not traced: a program records no signals.

Latency: compiling takes ~30 ms (default preset); ``model.api`` caches programs per
configuration and power-of-two chunk size.
"""
from __future__ import annotations

from functools import partial as _Call

import numpy as np

from .fixed import MAX_WORD, Fmt, FormatError, IntBackend, _clip, _quant_plan

__all__ = ["TapeBackend", "Program", "NotCompilable", "compile"]

class NotCompilable(Exception):
    """The configuration needs Python integers somewhere (a word over ``MAX_WORD`` bits)."""


class _Node:
    """One array of the tape: produced by ``op`` (``input``, ``const``, ``view``, ``ufunc``,
    ``stack``, ``take``, ``select``, ``generic``) from ``args`` (nodes or Python ints)."""

    __slots__ = ("id", "op", "args", "shape", "kw", "uses", "last", "buf", "arr", "redirect", "full",
                 "lo", "hi", "alias")

    def __init__(self, nid, op, args, shape, kw=None):
        self.id = nid
        self.op = op
        self.args = args
        self.shape = tuple(shape)
        self.kw = kw
        self.uses = []
        self.last = -1
        self.buf = None          # owning buffer (index into Program buffers) or None
        self.arr = None          # the array at run time (a buffer, a view of one, a constant)
        self.redirect = None     # (stack node, component index): written into its slot
        self.full = False        # ``arr`` is the whole of buffer ``buf`` (may be written in place)
        self.lo = self.hi = None  # exact bounds of every value (see :func:`_ranges`)
        self.alias = None        # the node it equals (an operation that changes nothing)


class _T:
    """A value of the tracer: a node (or a Python int for constants) and its format."""

    __slots__ = ("node", "fmt", "scalar")

    def __init__(self, node, fmt: Fmt, scalar=None):
        self.node = node
        self.fmt = fmt
        self.scalar = scalar

    @property
    def shape(self):
        return () if self.node is None else self.node.shape

    @property
    def raw(self):                                     # IntBackend code reading raw words
        raise TypeError("a traced value has no raw integers until the program runs")


class TapeBackend(IntBackend):
    """Records the integer operations of :class:`IntBackend` (same formats, same plans)."""

    def __init__(self, rounding: str, overflow: str):
        super().__init__(rounding, overflow, trace=False)
        self.nodes: list[_Node] = []

    # --- recording ------------------------------------------------------------------------
    def _node(self, op, args, shape, kw=None) -> _Node:
        n = _Node(len(self.nodes), op, tuple(args), shape, kw)
        self.nodes.append(n)
        return n

    def input(self, name: str, shape, fmt: Fmt) -> _T:
        if fmt.width > MAX_WORD:
            raise NotCompilable(f"input {name} in {fmt} is wider than {MAX_WORD} bits")
        return _T(self._node("input", (), shape, {"name": name, "range": (fmt.min_raw, fmt.max_raw)}),
                  fmt)

    def _ufunc(self, fn, args, fmt: Fmt, kw=None) -> _T:
        if fmt.width > MAX_WORD:
            raise NotCompilable(f"{fmt} is wider than {MAX_WORD} bits")
        shapes = [a.shape for a in args if isinstance(a, _Node)]
        return _T(self._node("ufunc", (fn,) + tuple(args), np.broadcast_shapes(*shapes), kw), fmt)

    @staticmethod
    def _arg(v: _T):
        return v.node if v.node is not None else v.scalar

    def _view(self, v: _T, fn, fmt=None) -> _T:
        """A view of ``v`` (``fn(array)`` must return a view); shape from a probe array."""
        probe = np.lib.stride_tricks.as_strided(np.zeros(1, dtype=np.int64), v.shape,
                                                (0,) * len(v.shape))
        shape = fn(probe).shape
        return _T(self._node("view", (v.node,), shape, {"fn": fn}), fmt or v.fmt)

    # --- values ---------------------------------------------------------------------------
    def value(self, raw, fmt: Fmt):
        v = IntBackend.value(self, raw, fmt)               # a constant array: checked
        if fmt.width > MAX_WORD:
            raise NotCompilable(f"constant array in {fmt}")
        return _T(self._node("const", (), np.shape(v.raw), {"value": np.array(v.raw)}), fmt)

    def const(self, raw: int, fmt: Fmt):
        if fmt.width > MAX_WORD:
            raise NotCompilable(f"constant in {fmt}")
        return _T(None, fmt, int(raw))

    def raw_of(self, v):
        raise TypeError("a traced value has no raw integers until the program runs")

    def _record(self, name, value):
        pass

    # --- data movement --------------------------------------------------------------------
    def stack(self, vals, axis: int):
        fmts = {v.fmt for v in vals}
        if len(fmts) != 1:
            raise FormatError(f"stacking values of different formats {sorted(map(str, fmts))}")
        if any(v.node is None for v in vals):
            raise NotCompilable("stack of a scalar constant")
        shape = np.broadcast_shapes(*(v.shape for v in vals))
        nd = len(shape) + 1
        ax = axis % nd
        out = shape[:ax] + (len(vals),) + shape[ax:]
        return _T(self._node("stack", [v.node for v in vals], out, {"axis": ax}), vals[0].fmt)

    def take(self, v, index, axis: int):
        nd = len(v.shape)
        ax = axis % nd
        if isinstance(index, (int, np.integer)):
            key = (slice(None),) * ax + (int(index),)
            return self._view(v, lambda r, key=key: r[key])
        idx = np.array(index, dtype=np.int64)
        idx = np.where(idx < 0, idx + v.shape[ax], idx)
        if idx.size and (idx.min() < 0 or idx.max() >= v.shape[ax]):
            raise IndexError(f"take index out of range for axis of length {v.shape[ax]}")
        shape = v.shape[:ax] + idx.shape + v.shape[ax + 1:]
        return _T(self._node("take", (v.node,), shape, {"index": idx, "axis": ax}), v.fmt)

    def merge_axes(self, v, start: int, count: int):
        sh = v.shape
        a = start % len(sh)
        new = sh[:a] + (int(np.prod(sh[a:a + count])),) + sh[a + count:]
        return self._reshape(v, new)

    def split_axis(self, v, axis: int, dims):
        sh = v.shape
        a = axis % len(sh)
        return self._reshape(v, sh[:a] + tuple(dims) + sh[a + 1:])

    def _reshape(self, v, new):
        return _T(self._node("reshape", (v.node,), new), v.fmt)

    def expand(self, v, k: int, vector: bool = False):
        if v.node is None:
            return v
        ax = -2 if vector else -1

        def fn(r, k=k, ax=ax):
            for _ in range(k):
                r = np.expand_dims(r, ax)
            return r
        return self._view(v, fn)

    def value_as(self, v, fmt: Fmt):
        if fmt.width != v.fmt.width or fmt.signed != v.fmt.signed:
            raise FormatError(f"cannot reinterpret {v.fmt} as {fmt}")
        return _T(v.node, fmt, v.scalar)

    def select(self, mask, a, b):
        if a.fmt != b.fmt:
            raise FormatError(f"select of different formats {a.fmt}, {b.fmt}")
        m = np.array(mask, dtype=bool)                  # a copy: the caller may reuse its mask
        shape = np.broadcast_shapes(m.shape, a.shape, b.shape)
        return _T(self._node("select", (self._arg(a), self._arg(b)), shape, {"mask": m}), a.fmt)

    def where(self, mask, a):
        m = np.array(mask, dtype=bool).astype(np.int64)    # a * 1 = a, a * 0 = 0: np.where(mask, a, 0)
        cm = _T(self._node("const", (), m.shape, {"value": m}), Fmt(False, 1, 0))
        return self._ufunc(np.multiply, (a.node, cm.node), a.fmt)

    def max0(self, a):
        return self._ufunc(np.maximum, (self._arg(a), 0), a.fmt.max0())

    def less(self, a, raw_threshold: int):
        return self._ufunc(np.less, (self._arg(a), int(raw_threshold)), Fmt(False, 1, 0))

    def _generic(self, fn, args, shape, fmt):
        return _T(self._node("generic", args, shape, {"fn": fn}), fmt)

    def any(self, flags, axis):
        shape = np.any(np.zeros(flags.shape, dtype=bool), axis=axis).shape
        return self._generic(lambda x, axis=axis: np.any(x != 0, axis=axis), (flags.node,), shape,
                             Fmt(False, 1, 0))

    def or_(self, a, b):
        shape = np.broadcast_shapes(a.shape, b.shape)
        return self._generic(lambda x, y: (x != 0) | (y != 0), (a.node, b.node), shape, Fmt(False, 1, 0))

    # --- exact arithmetic -----------------------------------------------------------------
    def _shifted(self, v: _T, s: int):
        if not s:
            return self._arg(v)
        if v.node is None:
            return v.scalar << s
        return self._ufunc(np.left_shift, (v.node, s), v.fmt).node

    def _addsub(self, op, ufunc, a, b, what):
        f, wide, sa, sb = self._grown(op, a.fmt, b.fmt, what)
        if wide:
            raise NotCompilable(f"{what} in {f}")
        x, y = self._shifted(a, sa), self._shifted(b, sb)
        if not isinstance(x, _Node) and not isinstance(y, _Node):
            return _T(None, f, int(ufunc(x, y)))
        return self._ufunc(ufunc, (x, y), f)

    def mul(self, a, b):
        f, wide, _, _ = self._grown("mul", a.fmt, b.fmt, "product")
        if wide:
            raise NotCompilable(f"product in {f}")
        if a.node is None and b.node is None:
            return _T(None, f, a.scalar * b.scalar)
        return self._ufunc(np.multiply, (self._arg(a), self._arg(b)), f)

    def scale(self, vec, s):
        f, wide, _, _ = self._grown("mul", vec.fmt, s.fmt, "product")
        if wide:
            raise NotCompilable(f"product in {f}")
        sv = self._arg(s) if s.node is None else self._view(s, lambda r: r[..., None]).node
        return self._ufunc(np.multiply, (vec.node, sv), f)

    def shl(self, a, k: int):
        f, wide, _, _ = self._grown("shl", a.fmt, k, "shift")
        if wide:
            raise NotCompilable(f"shift in {f}")
        if a.node is None:
            return _T(None, f, a.scalar << k)
        return self._ufunc(np.left_shift, (a.node, k), f)

    def dot(self, a, b):
        f, wide, _, _ = self._grown("dot", a.fmt, b.fmt, "dot product")
        if wide:
            raise NotCompilable(f"dot product in {f}")
        comp = [(self._view(a, lambda r, i=i: r[..., i]).node, self._view(b, lambda r, i=i: r[..., i]).node)
                for i in range(3)]
        acc = self._ufunc(np.multiply, comp[0], f).node
        for x, y in comp[1:]:
            acc = self._ufunc(np.add, (acc, self._ufunc(np.multiply, (x, y), f).node), f).node
        return _T(acc, f)

    def quant(self, a, fmt: Fmt, name: str, level: int = 3):
        plan = _quant_plan(a.fmt, fmt, self.rounding, self.overflow)
        if plan is None:
            raise NotCompilable(f"quantisation {a.fmt} -> {fmt}")
        if a.node is None:
            raise NotCompilable("quantisation of a constant")
        shift, half, lo, hi, wrap = plan
        r = a.node
        if shift > 0:
            if half:
                r = self._ufunc(np.add, (r, half), fmt).node
            r = self._ufunc(np.right_shift, (r, shift), fmt).node
        elif shift < 0:
            r = self._ufunc(np.left_shift, (r, -shift), fmt).node
        if lo is not None:
            if not wrap:
                r = self._ufunc(_clip, (r, lo, hi), fmt).node
            elif lo:                                   # signed: ((r + H) mod 2^w) - H
                r = self._ufunc(np.add, (r, lo), fmt).node
                r = self._ufunc(np.bitwise_and, (r, hi), fmt).node
                r = self._ufunc(np.subtract, (r, lo), fmt).node
            else:
                r = self._ufunc(np.bitwise_and, (r, hi), fmt).node
        return _T(r, fmt)                              # r is a.node where nothing changes

    def lookup(self, idx, table, name: str):
        if idx.fmt.signed or idx.fmt.width != table.k:
            raise FormatError(f"table index {name} must be unsigned {table.k} bits, not {idx.fmt}")
        rom = np.array(table.raw, dtype=np.int64)
        return _T(self._node("take", (idx.node,), idx.shape, {"rom": rom}), table.fmt)


class Program:
    """A compiled tape: ``run(inputs)`` fills the input buffers, replays the steps and
    returns the output arrays (buffers of the program: valid until the next ``run``)."""

    def __init__(self, inputs: dict, steps: list, outputs: tuple, nbytes: int, ranges=None,
                 loops=None):
        self.inputs = inputs
        self.steps = steps
        self.outputs = outputs
        self.nbytes = nbytes
        self.ranges = ranges or {}      # per input: its format's raw range (lo, hi)
        self.loops = loops or {}        # elements per run computed in int32 / int64 loops

    def run(self, inputs: dict, checked: bool = False):
        """Outputs for ``inputs`` (raw integer arrays of at most the program's batch size
        ``c`` rows; with fewer, the rows past them compute on the last run's words and are to
        be ignored: the outputs' first rows are the results).  Every word must lie in its
        input's format (the bounds every int32 choice rests on): checked here (ValueError
        naming the input) unless ``checked`` says the caller did (``model.api`` does)."""
        for k, buf in self.inputs.items():
            v = inputs[k]
            if not checked and len(v):
                lo, hi = self.ranges[k]
                if int(np.min(v)) < lo or int(np.max(v)) > hi:
                    raise ValueError(f"program input {k!r}: words in [{int(np.min(v))}, "
                                     f"{int(np.max(v))}] outside its format's range [{lo}, {hi}]")
            np.copyto(buf[:len(v)], v)
        for s in self.steps:
            s()
        return self.outputs


# --- exact rewrites of the tape (int64 identities; every value of the tape is an exact integer
# below 2^62, so none of them can overflow where the original did not) -----------------------
def _is(n, fn):
    return isinstance(n, _Node) and n.op == "ufunc" and n.args[0] is fn


class _Rewriter:
    """Peephole rewrites with use counts; new nodes are emitted just before their consumer.

    - ``(x << a) << b`` -> ``x << (a + b)``;
    - ``max(clip(x, lo, hi), 0)`` -> ``clip(x, max(lo, 0), hi)``;
    - ``(x + k1) + k2`` -> ``x + (k1 + k2)`` (constants, or a smaller broadcast operand);
    - ``(p << a) +- (q << b)`` -> ``((p << (a - m)) +- (q << (b - m))) << m``, m = min(a, b);
    - ``(z << b) + h`` -> ``(z + (h >> b)) << b`` where 2^b divides h;
    - ``(z << b) >> s`` -> ``z >> (s - b)`` (s >= b) or ``z << (b - s)``.
    Each applies only where the inner value has no other use."""

    def __init__(self, nodes, outs):
        self.count = {}
        for n in nodes:
            for a in n.args:
                if isinstance(a, _Node):
                    self.count[a] = self.count.get(a, 0) + 1
        for o in outs:
            self.count[o] = self.count.get(o, 0) + 1_000_000
        self.out = []

    def single(self, x):
        return isinstance(x, _Node) and x.op == "ufunc" and self.count.get(x, 0) == 1

    def new(self, fn, *ops, shape=None, visit=True):
        """A new node (emitted now, or with ``visit=False`` by the caller's ``visit`` once
        the node it replaces is rewritten: then its operands' use counts are final)."""
        if shape is None:
            shape = np.broadcast_shapes(*(o.shape for o in ops if isinstance(o, _Node)))
        n = _Node(-1, "ufunc", (fn,) + ops, shape)
        for o in ops:
            if isinstance(o, _Node):
                self.count[o] = self.count.get(o, 0) + 1
        if visit:
            self.visit(n)
        return n

    def shl(self, x, k):
        return x if k == 0 else self.new(np.left_shift, x, k)

    def set(self, n, fn, *ops):
        """Make ``n`` compute ``fn(*ops)`` (uses of its old operands dropped, and of theirs
        where they are left unused, so ``single`` stays exact)."""
        for o in ops:
            if isinstance(o, _Node):
                self.count[o] = self.count.get(o, 0) + 1
        old = n.args[1:]
        n.args = (fn,) + ops
        for o in old:
            self.drop(o)

    def drop(self, o):
        if isinstance(o, _Node):
            self.count[o] -= 1
            if self.count[o] == 0:
                for a in o.args:
                    self.drop(a)

    def visit(self, n):
        while n.op == "ufunc" and self.step(n):
            pass
        self.out.append(n)

    def step(self, n) -> bool:
        fn, ops = n.args[0], n.args[1:]
        if fn is np.left_shift:
            x, b = ops
            if _is(x, np.left_shift) and self.single(x):
                self.set(n, np.left_shift, x.args[1], x.args[2] + b)
                return True
        elif fn is np.maximum:
            x, z = ops
            if z == 0 and _is(x, _clip) and self.single(x):
                self.set(n, _clip, x.args[1], max(x.args[2], 0), x.args[3])
                return True
        elif fn is np.subtract and all(isinstance(o, _Node) for o in ops):
            x, y = ops
            if _is(x, np.left_shift) and _is(y, np.multiply) and self.single(x) and \
                    self.single(y) and isinstance(x.args[2], int) and x.args[2] < 48:
                a, k = x.args[1], x.args[2]
                p, q = y.args[1], y.args[2]
                m = q if p is a else (p if q is a else None)
                if m is not None and (not isinstance(m, _Node) or
                                      np.prod(m.shape) < np.prod(n.shape)):
                    # (a << k) - a * m = a * ((1 << k) - m): (1 << k) - m on m's smaller shape
                    mk = (1 << k) - m if not isinstance(m, _Node) else \
                        self.new(np.subtract, 1 << k, m, shape=m.shape)
                    self.set(n, np.multiply, a, mk)
                    return True
        elif fn is np.right_shift:
            x, s = ops
            if _is(x, np.add) and self.single(x) and isinstance(x.args[2], int) and \
                    _is(x.args[1], np.subtract) and self.single(x.args[1]):
                z = x.args[1]
                w = z.args[2]
                if _is(w, np.left_shift) and self.single(w) and w.args[2] == s and \
                        isinstance(z.args[1], _Node) and z.args[1].shape == n.shape:
                    # (X - (b << s) + h) >> s = ((X + h) >> s) - b: b << s is a multiple of 2^s
                    hi = self.new(np.right_shift, self.new(np.add, z.args[1], x.args[2]), s)
                    self.set(n, np.subtract, hi, w.args[1])
                    return True
            if _is(x, np.subtract) and self.single(x) and isinstance(x.args[1], _Node) and \
                    x.args[1].shape == n.shape:
                w = x.args[2]
                if _is(w, np.left_shift) and self.single(w) and w.args[2] == s:
                    # (X - (b << s)) >> s = (X >> s) - b (floor rounding: no half)
                    self.set(n, np.subtract, self.new(np.right_shift, x.args[1], s), w.args[1])
                    return True
            if _is(x, np.left_shift) and self.single(x):
                z, b = x.args[1], x.args[2]
                if s > b:
                    self.set(n, np.right_shift, z, s - b)
                elif s < b:
                    self.set(n, np.left_shift, z, b - s)
                else:
                    self.set(n, np.left_shift, z, 0)       # the same integers
                return True
        if fn is np.add and len(ops) == 2 and isinstance(ops[1], int) and isinstance(ops[0], _Node):
            x, k = ops
            if self.single(x) and x.args[0] in (np.add, np.subtract):
                y, z = x.args[1], x.args[2]
                sub = x.args[0] is np.subtract
                if isinstance(z, int):
                    self.set(n, np.add, y, (k - z) if sub else (k + z))
                    return True
                if isinstance(y, int):
                    self.set(n, x.args[0], y + k, z)
                    return True
                if not sub and z.shape != n.shape and np.prod(z.shape) < np.prod(n.shape):
                    self.set(n, np.add, y, self.new(np.add, z, k))
                    return True
                if y.shape != n.shape and np.prod(y.shape) < np.prod(n.shape):
                    self.set(n, x.args[0], self.new(np.add, y, k), z)
                    return True
            if _is(x, np.left_shift) and self.single(x):
                z, b = x.args[1], x.args[2]
                if k % (1 << b) == 0:
                    self.set(n, np.left_shift, self.new(np.add, z, k >> b), b)
                    return True
        if fn in (np.add, np.subtract) and len(ops) == 2 and all(isinstance(o, _Node) for o in ops):
            x, y = ops
            if _is(x, np.left_shift) and _is(y, np.left_shift) and self.single(x) and self.single(y):
                a, b = x.args[2], y.args[2]
                m = min(a, b)
                if m > 0:
                    inner = self.new(fn, self.shl(x.args[1], a - m), self.shl(y.args[1], b - m),
                                     visit=False)
                    self.set(n, np.left_shift, inner, m)
                    self.visit(inner)
                    return True
        return False


def _optimise(nodes, outs):
    """The rewritten tape without the operations that change nothing (:func:`_ranges`) and
    without dead nodes, renumbered; and the outputs (the nodes they now are)."""
    rw = _Rewriter(nodes, outs)
    for n in nodes:
        rw.visit(n)
    outs = _ranges(rw.out, outs)
    _tables(rw.out, outs)
    live = set(outs)
    keep = []
    for n in reversed(rw.out):
        if n in live:
            keep.append(n)
            live.update(a for a in n.args if isinstance(a, _Node))
    keep.reverse()
    for i, n in enumerate(keep):
        n.id = i
        n.uses = []
        n.last = -1
    return keep, outs


#: Largest table of :func:`_tables` (entries; int64: 1 MB).
TABLE_MAX = 1 << 17
#: Fewest operations a table replaces (a lookup costs about two elementwise operations).
TABLE_MIN_OPS = 3
#: the elementwise operations a table may replace
_TABLE_FNS = (np.add, np.subtract, np.multiply, np.left_shift, np.right_shift, _clip,
              np.maximum, np.minimum, np.bitwise_and)


def _tables(nodes, outs):
    """Chains of elementwise operations of one value and constants (``y = f_k(... f_1(x))``,
    every ``f_i`` a ufunc of the previous value and Python ints, each intermediate used only
    by the next) on a value ``x`` of few possible values (exact bounds ``0 <= x <= hi <
    TABLE_MAX``) become one table lookup ``y = F[x]``: ``F`` is the chain evaluated with the
    same int64 operations on every ``x`` in ``[lo, hi]`` (entries below ``lo`` are never read
    and repeat ``F[lo]``), so the integers are the same.  The last node of the chain is
    turned into the lookup in place (its consumers and the outputs keep it); the rest of the
    chain becomes dead.  The specular power's repeated squarings (4 x 4 operations per
    lattice point at the default preset) are such a chain."""
    fns = _TABLE_FNS
    users: dict = {}
    for n in nodes:
        for a in set(a for a in n.args if isinstance(a, _Node)):
            users.setdefault(a, []).append(n)
    outset = set(outs)
    done = set()

    def step_of(prev, n):
        """``n`` as a unary operation of ``prev`` (every other operand an int), or None."""
        if n.op != "ufunc" or n.args[0] not in fns or n.kw or n.shape != prev.shape or \
                n.alias is not None:
            return None
        ops = n.args[1:]
        if any(isinstance(o, _Node) and o is not prev for o in ops) or \
                not any(o is prev for o in ops):
            return None
        return n

    for x in nodes:
        if x.lo is None or x.lo < 0 or x.hi >= TABLE_MAX or x.op == "const" or x in done:
            continue
        for first in users.get(x, []):
            chain = []
            cur, prev = first, x
            while step_of(prev, cur) is not None and cur not in done:
                chain.append(cur)
                nxt = users.get(cur, [])
                if cur in outset or len(nxt) != 1:
                    break
                prev, cur = cur, nxt[0]
            if len(chain) < TABLE_MIN_OPS:
                continue
            v = np.arange(x.lo, x.hi + 1, dtype=np.int64)
            for n in chain:
                v = n.args[0](*(v if o is not None and isinstance(o, _Node) else np.int64(o)
                                for o in n.args[1:]))
            table = np.concatenate([np.full(x.lo, v[0], dtype=np.int64), v.astype(np.int64)])
            end = chain[-1]
            assert int(table.min()) >= end.lo and int(table.max()) <= end.hi
            end.op, end.args, end.kw = "take", (x,), {"rom": table}
            end.lo, end.hi = int(v.min()), int(v.max())
            done.update(chain)


# --- exact bounds of every value ---------------------------------------------------------
_I64 = (-(1 << 63), (1 << 63) - 1)
_I32 = (-(1 << 31), (1 << 31) - 1)


def _fits32(lo, hi) -> bool:
    return _I32[0] <= lo and hi <= _I32[1]


def _bounds(a):
    """``(lo, hi)`` of an operand: a node's bounds, or a Python int."""
    return (a.lo, a.hi) if isinstance(a, _Node) else (int(a), int(a))


def _resolved(a):
    while isinstance(a, _Node) and a.alias is not None:
        a = a.alias
    return a


def _ufunc_bounds(n):
    """Bounds of a ufunc node from its operands' (interval arithmetic, exact on Python
    integers), and the operand it equals where it changes no value of that range (or None)."""
    fn, ops = n.args[0], n.args[1:]
    b = [_bounds(o) for o in ops]
    x = ops[0] if isinstance(ops[0], _Node) and ops[0].shape == n.shape else None
    (lo, hi) = b[0]
    if fn in (np.add, np.subtract) and len(ops) == 2:
        (l2, h2) = b[1]
        r = (lo + l2, hi + h2) if fn is np.add else (lo - h2, hi - l2)
        if not isinstance(ops[1], _Node) and ops[1] == 0:
            return r, x
        y = ops[0]
        if fn is np.subtract and not isinstance(ops[1], _Node) and _is(y, np.add) and \
                not isinstance(y.args[2], _Node) and y.args[2] == ops[1] and \
                isinstance(y.args[1], _Node) and y.args[1].shape == n.shape:
            return r, y.args[1]                       # (z + k) - k = z
        return r, None
    if fn is np.multiply and len(ops) == 2:
        c = [p * q for p in b[0] for q in b[1]]
        one = not isinstance(ops[1], _Node) and ops[1] == 1
        return (min(c), max(c)), (x if one else None)
    if fn in (np.left_shift, np.right_shift) and not isinstance(ops[1], _Node):
        k = int(ops[1])
        r = (lo << k, hi << k) if fn is np.left_shift else (lo >> k, hi >> k)
        return r, (x if k == 0 else None)
    if fn is _clip and len(ops) == 3 and not any(isinstance(o, _Node) for o in ops[1:]):
        a, z = int(ops[1]), int(ops[2])
        r = (min(max(lo, a), z), min(max(hi, a), z))
        return r, (x if a <= lo and hi <= z else None)
    if fn in (np.maximum, np.minimum) and len(ops) == 2:
        (l2, h2) = b[1]
        f = max if fn is np.maximum else min
        r = (f(lo, l2), f(hi, h2))
        same = (lo >= h2) if fn is np.maximum else (hi <= l2)
        return r, (x if same else None)
    if fn is np.bitwise_and and len(ops) == 2 and not isinstance(ops[1], _Node) and ops[1] >= 0:
        m = int(ops[1])
        same = (m & (m + 1)) == 0 and 0 <= lo and hi <= m   # a mask 2^k - 1 over [0, m]
        return (0, m if lo < 0 else min(hi, m)), (x if same else None)
    if fn is np.less:
        return (0, 1), None
    return _I64, None                                  # unknown: int64, nothing removed


def _ranges(nodes, outs):
    """Exact bounds ``lo <= v <= hi`` of every value of the tape (Python integers, from the
    inputs' format ranges and the constants by interval arithmetic), and the operations that
    change no value inside those bounds marked as aliases of their operand: a clip, ``max(.,
    0)`` or wrapping mask its operand never exceeds, ``(z + k) - k``, shifts by 0.  Every
    operand is replaced by the node it is; returns the outputs so replaced.  (The bounds hold
    for inputs inside their formats: :meth:`Program.run` checks them.)"""
    for n in nodes:
        n.args = tuple(_resolved(a) for a in n.args)
        op = n.op
        if op == "input":
            n.lo, n.hi = n.kw["range"]
        elif op == "const":
            v = n.kw["value"]
            n.lo, n.hi = (int(v.min()), int(v.max())) if v.size else (0, 0)
        elif op in ("view", "reshape"):
            n.lo, n.hi = n.args[0].lo, n.args[0].hi
        elif op == "take":
            if "rom" in n.kw:
                n.lo, n.hi = int(n.kw["rom"].min()), int(n.kw["rom"].max())
            else:
                n.lo, n.hi = n.args[0].lo, n.args[0].hi
        elif op in ("stack", "select"):
            bs = [_bounds(a) for a in n.args]
            n.lo, n.hi = min(b[0] for b in bs), max(b[1] for b in bs)
        elif op == "generic":
            n.lo, n.hi = 0, 1                          # any / or_: flags
        elif op == "ufunc":
            (n.lo, n.hi), n.alias = _ufunc_bounds(n)
            if n.hi - n.lo >= 1 << 63:
                n.lo, n.hi = _I64                      # unknown operation
            elif max(-n.lo, n.hi) >= 1 << 62:          # a rewrite must not reach int64's edge
                raise NotCompilable(f"a value bounded by [{n.lo}, {n.hi}] (over 62 bits)")
        else:
            n.lo, n.hi = _I64
    return [_resolved(o) for o in outs]


def _order(shape) -> tuple:
    """The physical order (outermost first) of the logical axes of a value of ``shape``
    (batch first): the first and the last axes swapped, so the batch (triangles) is
    innermost and the vector components outermost: a component ``v[..., k]`` and every
    scalar signal are contiguous blocks and every elementwise loop runs over the batch (a
    batch-first layout has inner loops of 3 components and stride-0 operands, several times
    slower in numpy; a points-innermost layout for the shading stage was measured 25 %
    slower: the column results must then be transposed into it).  Only speed depends on
    the order: every step works on logical views."""
    nd = len(shape)
    if nd < 2:
        return tuple(range(nd))
    return (nd - 1,) + tuple(range(1, nd - 1)) + (0,)


def _laid_out(flat, shape):
    """A view of logical shape ``shape`` on the buffer ``flat`` stored in :func:`_order`."""
    order = _order(shape)
    return flat.reshape(tuple(shape[i] for i in order)).transpose(np.argsort(order))


def _phys(a, shape=None):
    """The array ``a`` (of logical shape ``shape``) in memory order."""
    return a.transpose(_order(a.shape if shape is None else shape))


def _pv(a, shape):
    """``a`` broadcast-ready for a result of logical ``shape`` (leading unit axes), in that
    result's memory order: a ufunc on these views iterates as its result is stored (numpy's
    own choice of loop order for mixed broadcast strides can pick the strided axis: 2.5x
    slower)."""
    nd = len(shape)
    if a.ndim < nd:
        a = a.reshape((1,) * (nd - a.ndim) + a.shape)
    return a.transpose(_order(shape))


def _runs(index) -> list:
    """``(src, dst, length)`` runs of consecutive source positions of a 1-D take index."""
    out, p = [], 0
    while p < len(index):
        q = p
        while q + 1 < len(index) and index[q + 1] == index[q] + 1:
            q += 1
        out.append((int(index[p]), p, q - p + 1))
        p = q + 1
    return out


def _take_runs(out, src, runs, ax):
    for a, p, k in runs:
        d = (slice(None),) * ax + (slice(p, p + k),)
        s = (slice(None),) * ax + (slice(a, a + k),)
        np.copyto(out[d], src[s])


def _coalesced(arrays):
    """The operands and the output (last) of an elementwise step as views of fewer axes:
    adjacent axes merged wherever every array steps through both as through one (broadcast
    operands as stride-0 views of the output's shape; 0-d operands unchanged).  The same
    elements in the same order, so the same integers; numpy's per-call cost grows with the
    axes it iterates (a broadcast 3-axis step costs ~4 us, a 1-axis one ~0.7 us)."""
    shape = arrays[-1].shape
    full = [None if a.ndim == 0 else np.broadcast_to(a, shape) for a in arrays[:-1]] + [arrays[-1]]
    live = [a for a in full if a is not None]
    dims = [[shape[i], [a.strides[i] for a in live]] for i in range(len(shape)) if shape[i] != 1]
    merged = []
    for d in dims:
        if merged and all(so == si * d[0] for so, si in zip(merged[-1][1], d[1])):
            merged[-1] = [merged[-1][0] * d[0], d[1]]
        else:
            merged.append(d)
    if len(merged) >= len(shape) or not merged:
        return arrays
    new_shape = tuple(m[0] for m in merged)
    out, k = [], 0
    for a, f in zip(arrays, full):
        if f is None:
            out.append(a)
            continue
        st = tuple(m[1][k] for m in merged)
        k += 1
        out.append(np.lib.stride_tricks.as_strided(f, new_shape, st, writeable=f is arrays[-1]))
    return out


def _take_copy(out, src, index, axis):
    np.copyto(out, np.take(src, index, axis=axis))


def _generic_step(out, fn, srcs):
    np.copyto(out, fn(*srcs))


def _narrow_set(nodes) -> set:
    """The nodes stored as int32: those whose bounds fit 32 bits, where no step would convert
    between int32 and int64 (numpy's casting loops cost more than the narrower words save):
    an operation's result is int32 only if its operands are int32, its scalars fit and its
    result fits (then its int32 loop is exact); a view, a reshape, a stack and its components,
    an index take and its source are int32 together or not at all."""
    c = {n for n in nodes if _fits32(n.lo, n.hi)}
    ties = []
    for n in nodes:
        if n.op in ("view", "reshape") or (n.op == "take" and "rom" not in n.kw) or n.op == "stack":
            ties.append([n] + [a for a in n.args if isinstance(a, _Node)])
        elif n.op == "take":                           # a ROM: its index is used as intp
            ties.append([n.args[0], None])
    changed = True
    while changed:
        changed = False
        for n in nodes:
            if n.op == "ufunc" and n in c:
                ops = n.args[1:]
                if not all(a in c if isinstance(a, _Node) else _fits32(int(a), int(a)) for a in ops):
                    c.discard(n)
                    changed = True
            if n.op == "ufunc" and n not in c:         # an int64 loop: int64 operands
                for a in n.args[1:]:
                    if isinstance(a, _Node) and a in c:
                        c.discard(a)
                        changed = True
        for group in ties:
            if any(g is None or g not in c for g in group) and any(g in c for g in group if g is not None):
                c.difference_update(group)
                changed = True
    return c


def _check_bounds(a, lo, hi, nid):
    if a.size and (int(a.min()) < lo or int(a.max()) > hi):
        raise AssertionError(f"node {nid}: values [{int(a.min())}, {int(a.max())}] outside its "
                             f"bounds [{lo}, {hi}]")


def compile(be: TapeBackend, outputs, narrow: bool = True, check_bounds: bool = False) -> Program:
    """Buffers, in-place reuse and steps for the tape of ``be`` with ``outputs`` (values).

    ``narrow``: a value whose exact bounds (:func:`_ranges`) fit 32 bits is stored as int32,
    and an operation runs on int32 where its operands are int32 and its exact result fits
    (else on int64, its int32 operands widened: every step stays exact, so the integers are
    those of int64 throughout).  ``check_bounds`` (tests): every step's result is checked
    against its bounds at run time."""
    outs = [o.node for o in outputs]
    nodes, outs = _optimise(be.nodes, outs)
    for n in nodes:
        for a in n.args:
            if isinstance(a, _Node):
                a.uses.append(n)
                a.last = n.id
    for o in outs:
        o.last = len(nodes)                             # kept to the end
    # a producer used only by one stack is written into its slot
    for n in nodes:
        if n.op == "stack":
            for k, c in enumerate(n.args):
                if c.op == "ufunc" and len(c.uses) == 1 and n.args.count(c) == 1 and c.shape == \
                        tuple(np.delete(n.shape, n.kw["axis"])) and c not in outs:
                    c.redirect = (n, k)
    free: set = set()
    bufs: list = []                                     # byte buffers, viewed as int32 / int64
    alive: list = []                                    # per buffer: alive nodes using it
    steps: list = []
    inputs: dict = {}
    loops = {"int32": 0, "int64": 0}                    # elements per run, by loop type

    narrow32 = _narrow_set(nodes) if narrow else set()

    def store(n):
        """The storage type of ``n``'s values."""
        if n.redirect is not None:
            return store(n.redirect[0])
        return np.dtype(np.int32 if n in narrow32 else np.int64)

    def alloc(n, dt):
        """A free buffer for ``n`` (the smallest that holds it, or a new one): best fit keeps
        the working set small, so a chunk's buffers stay in cache."""
        count = int(np.prod(n.shape))
        size = max(1, count) * dt.itemsize
        best = None
        for b in free:
            if bufs[b].size >= size and (best is None or bufs[b].size < bufs[best].size):
                best = b
        if best is not None and bufs[best].size <= 4 * size:
            free.remove(best)
        else:
            bufs.append(np.empty(size, dtype=np.uint8))
            alive.append(0)
            best = len(bufs) - 1
        n.buf = best
        alive[best] += 1
        n.full = True
        n.arr = _laid_out(bufs[best][:count * dt.itemsize].view(dt), n.shape)
        return n.arr

    def own(n, b):
        n.buf = b
        alive[b] += 1

    def release(n):
        if n.buf is not None:
            alive[n.buf] -= 1
            if alive[n.buf] == 0:
                free.add(n.buf)

    def stack_slot(n):
        s, k = n.redirect
        if s.arr is None:
            alloc(s, store(s))
        # the stack buffer stays alive while the component is (it is its slot)
        own(n, s.buf)
        key = (slice(None),) * s.kw["axis"] + (k,)
        return s.arr[key]

    def out_for(n, operands, dt):
        if n.redirect is not None:
            return stack_slot(n)
        for a in operands:
            if isinstance(a, _Node) and a.last == n.id and a.buf is not None and alive[a.buf] == 1 \
                    and a.full and a.shape == n.shape and a.redirect is None and a.arr.dtype == dt:
                alive[a.buf] -= 1                       # handed over to n
                b = a.buf
                a.buf = None
                own(n, b)
                n.full = True
                return a.arr
        return alloc(n, dt)

    def arg(a):
        return a.arr if isinstance(a, _Node) else a

    for n in nodes:
        op = n.op
        if op == "input":
            n.arr = _laid_out(np.zeros(int(np.prod(n.shape)), dtype=store(n)), n.shape)
            inputs[n.kw["name"]] = n.arr
        elif op == "const":
            n.arr = n.kw["value"].astype(store(n))
        elif op == "view":
            base = n.args[0]
            n.arr = n.kw["fn"](base.arr)
            if base.buf is not None:
                own(n, base.buf)
        elif op == "reshape":
            base = n.args[0]
            r = base.arr.reshape(n.shape)
            if np.shares_memory(r, base.arr) or r.size == 0:
                n.arr = r
                if base.buf is not None:
                    own(n, base.buf)
            else:                                       # a copy: made at run time
                out = out_for(n, (), base.arr.dtype)
                steps.append(_Call(np.copyto, out.reshape(base.shape), base.arr))
                n.arr = out
        elif op == "ufunc":
            fn = n.args[0]
            operands = n.args[1:]
            # the loop: int32 where every array operand is int32 and every scalar and the
            # exact result fit (then no int32 step can wrap), else int64
            narrow_loop = all(a.arr.dtype == np.int32 if isinstance(a, _Node) else
                              _fits32(int(a), int(a)) for a in operands) and \
                (fn is np.less or _fits32(n.lo, n.hi))
            ldt = np.int32 if narrow_loop else np.int64
            # Python-int operands as 0-d arrays of the loop type: the same arithmetic, and
            # half the per-call cost of converting a Python scalar; every array in memory
            # order (:func:`_pv`): elementwise, so the same integers
            vals = tuple(_pv(a.arr, n.shape) if isinstance(a, _Node) else np.array(a, dtype=ldt)
                         for a in operands)
            out = out_for(n, operands, store(n))
            *vals, pout = _coalesced(list(vals) + [_pv(out, n.shape)])
            # an int64 loop on int32 operands only by request (numpy would pick int32)
            wide_req = not narrow_loop and fn is not np.less and not any(
                isinstance(a, _Node) and a.arr.dtype == np.int64 for a in operands)
            kw = {"dtype": np.int64} if wide_req else {}
            if fn in (np.maximum, np.minimum):          # no positional output
                kw["out"] = (pout,)
                steps.append(_Call(fn, *vals, **kw))
            else:
                steps.append(_Call(fn, *vals, pout, **kw))
            loops["int32" if narrow_loop else "int64"] += int(np.prod(n.shape))
            n.arr = out
            if check_bounds:
                steps.append(_Call(_check_bounds, out, n.lo, n.hi, n.id))
        elif op == "stack":
            if n.arr is None:
                alloc(n, store(n))
            ax = n.kw["axis"]
            for k, c in enumerate(n.args):
                if c.redirect is not None and c.redirect[0] is n:
                    continue                            # already written in place
                key = (slice(None),) * ax + (k,)
                dst = n.arr[key]
                steps.append(_Call(np.copyto, _pv(dst, dst.shape), _pv(c.arr, dst.shape)))
        elif op == "take":
            src = n.args[0].arr
            if "rom" in n.kw:                           # elementwise: in the buffers' memory order
                out = out_for(n, (), store(n))
                rom = n.kw["rom"].astype(out.dtype)
                steps.append(_Call(rom.take, _phys(src, n.shape), out=_phys(out), mode="clip"))
            else:
                out = out_for(n, (), src.dtype)
                idx, ax = n.kw["index"], n.kw["axis"]
                if idx.ndim == 1 and src.ndim == len(n.shape) and _order(src.shape) == _order(n.shape):
                    pax = _order(n.shape).index(ax)        # in memory order
                    runs = _runs(idx)
                    if len(runs) <= 16:                 # slices: faster than a gather
                        steps.append(_Call(_take_runs, _phys(out), _phys(src), runs, pax))
                    else:
                        steps.append(_Call(_phys(src).take, idx, axis=pax, out=_phys(out),
                                           mode="clip"))
                else:
                    steps.append(_Call(_take_copy, out, src, n.kw["index"], n.kw["axis"]))
            n.arr = out
        elif op == "select":
            out = out_for(n, (), store(n))
            a, b = (arg(x) for x in n.args)
            steps.append(_Call(np.copyto, out, b))
            steps.append(_Call(np.copyto, out, a, where=np.broadcast_to(n.kw["mask"], n.shape)))
            n.arr = out
        elif op == "generic":
            out = out_for(n, (), store(n))
            fn = n.kw["fn"]
            srcs = tuple(arg(a) for a in n.args)
            steps.append(_Call(_generic_step, out, fn, srcs))
            n.arr = out
        else:
            raise AssertionError(op)
        for a in set(x for x in n.args if isinstance(x, _Node)):
            if a.last == n.id:
                release(a)
        if n.last < n.id and n.buf is not None and n not in outs:    # never used
            release(n)
    ranges = {n.kw["name"]: n.kw["range"] for n in nodes if n.op == "input"}
    return Program(inputs, steps, tuple(o.arr for o in outs), sum(b.nbytes for b in bufs),
                   ranges, loops)
