"""The fast engine compiled: the block functions traced once per configuration and chunk
size into a flat tape of numpy calls on buffers allocated once, then replayed per chunk.

:class:`TapeBackend` runs the same block functions of :mod:`model.blocks` as
:class:`model.fixed.IntBackend`, with the same format rules (its ``_grown`` plans and
``_quant_plan``), but records each integer operation instead of doing it.  :func:`compile`
turns the record into a :class:`Program`:

- exact rewrites (:class:`_Rewriter`: chained shifts, alignment shifts factored out of sums
  and folded into the rounding shift, constants folded, ``max(0, .)`` into the preceding
  clip) and dead-value removal;
- every result gets a preallocated int64 buffer, reused (best fit) once the value is dead,
  so a chunk's working set is a few buffers; an operation writes in place into an operand
  that dies at it (the rounding chain ``+ half``, ``>> shift``, ``clip`` works on one
  buffer), and a value whose only use is a ``stack`` is written straight into its slot;
- buffers hold the batch (triangles) innermost and vector components outermost
  (:func:`_batch_last`), and every ufunc is called on memory-order views (:func:`_pv`), so
  each loop runs over contiguous triangles (numpy is several times slower on the
  3-component inner loops of the batch-first layout);
- views (components, reshapes, unit axes) are taken once, at compile time, and a step is a
  ``functools.partial`` with every array bound.

The integers are those of :class:`IntBackend` (the same int64 operations per element, up to
exact integer identities; every value is an exact integer below 2^62, so no rewrite can
overflow where the original did not); tests/test_api_fast.py compares both with the fxpmath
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

    __slots__ = ("id", "op", "args", "shape", "kw", "uses", "last", "buf", "arr", "redirect", "full")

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
        return _T(self._node("input", (), shape, {"name": name}), fmt)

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

    def __init__(self, inputs: dict, steps: list, outputs: tuple, nbytes: int):
        self.inputs = inputs
        self.steps = steps
        self.outputs = outputs
        self.nbytes = nbytes

    def run(self, inputs: dict):
        """Outputs for ``inputs`` (raw int64 arrays of at most the program's batch size ``c``
        rows; with fewer, the rows past them compute on the last run's words and are to be
        ignored: the outputs' first rows are the results)."""
        for k, buf in self.inputs.items():
            v = inputs[k]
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

    def new(self, fn, *ops, shape=None):
        if shape is None:
            shape = np.broadcast_shapes(*(o.shape for o in ops if isinstance(o, _Node)))
        n = _Node(-1, "ufunc", (fn,) + ops, shape)
        for o in ops:
            if isinstance(o, _Node):
                self.count[o] = self.count.get(o, 0) + 1
        self.visit(n)
        return n

    def shl(self, x, k):
        return x if k == 0 else self.new(np.left_shift, x, k)

    def set(self, n, fn, *ops):
        """Make ``n`` compute ``fn(*ops)`` (uses of its old operands dropped)."""
        for o in n.args[1:]:
            if isinstance(o, _Node):
                self.count[o] -= 1
        for o in ops:
            if isinstance(o, _Node):
                self.count[o] = self.count.get(o, 0) + 1
        n.args = (fn,) + ops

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
        elif fn is np.right_shift:
            x, s = ops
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
                    inner = self.new(fn, self.shl(x.args[1], a - m), self.shl(y.args[1], b - m))
                    self.set(n, np.left_shift, inner, m)
                    return True
        return False


def _optimise(nodes, outs):
    """The rewritten tape without dead nodes, renumbered."""
    rw = _Rewriter(nodes, outs)
    for n in nodes:
        rw.visit(n)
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
    return keep



def _batch_last(flat, shape):
    """A view of shape ``shape`` on the buffer ``flat`` stored with the first and the last
    axes swapped: the batch (triangles) innermost and the vector components outermost, so a
    component ``v[..., k]`` and every scalar signal are contiguous blocks and every
    elementwise loop runs over the batch (a batch-first layout has inner loops of 3
    components and stride-0 operands, several times slower in numpy)."""
    if len(shape) < 2:
        return flat.reshape(shape)
    phys = (shape[-1],) + tuple(shape[1:-1]) + (shape[0],)
    return flat.reshape(phys).swapaxes(0, -1)


def _phys(a):
    """The array in memory order (the inverse view of :func:`_batch_last`)."""
    return a if a.ndim < 2 else a.swapaxes(0, -1)


def _pv(a, nd):
    """``a`` broadcast-ready for an ``nd``-axis result (leading unit axes), in the memory
    order of :func:`_batch_last` buffers: a ufunc on these views iterates over the batch
    innermost (numpy's own choice of loop order for mixed broadcast strides can pick the
    strided axis: 2.5x slower)."""
    if a.ndim < nd:
        a = a.reshape((1,) * (nd - a.ndim) + a.shape)
    return a if nd < 2 else a.swapaxes(0, -1)


def _phys_axis(ax, nd):
    return ax if nd < 2 else (nd - 1 if ax == 0 else (0 if ax == nd - 1 else ax))


def _take_copy(out, src, index, axis):
    np.copyto(out, np.take(src, index, axis=axis))


def _generic_step(out, fn, srcs):
    np.copyto(out, fn(*srcs))


def compile(be: TapeBackend, outputs) -> Program:
    """Buffers, in-place reuse and steps for the tape of ``be`` with ``outputs`` (values)."""
    outs = [o.node for o in outputs]
    nodes = _optimise(be.nodes, outs)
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
    bufs: list = []
    alive: list = []                                    # per buffer: alive nodes using it
    steps: list = []
    inputs: dict = {}

    def alloc(n):
        """A free buffer for ``n`` (the smallest that holds it, or a new one): best fit keeps
        the working set small, so a chunk's buffers stay in cache."""
        size = max(1, int(np.prod(n.shape)))
        best = None
        for b in free:
            if bufs[b].size >= size and (best is None or bufs[b].size < bufs[best].size):
                best = b
        if best is not None and bufs[best].size <= 4 * size:
            free.remove(best)
        else:
            bufs.append(np.empty(size, dtype=np.int64))
            alive.append(0)
            best = len(bufs) - 1
        n.buf = best
        alive[best] += 1
        n.full = True
        n.arr = _batch_last(bufs[best][:int(np.prod(n.shape))], n.shape)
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
            alloc(s)
        # the stack buffer stays alive while the component is (it is its slot)
        own(n, s.buf)
        key = (slice(None),) * s.kw["axis"] + (k,)
        return s.arr[key]

    def out_for(n, operands):
        if n.redirect is not None:
            return stack_slot(n)
        for a in operands:
            if isinstance(a, _Node) and a.last == n.id and a.buf is not None and alive[a.buf] == 1 \
                    and a.full and a.shape == n.shape and a.redirect is None:
                alive[a.buf] -= 1                       # handed over to n
                b = a.buf
                a.buf = None
                own(n, b)
                n.full = True
                return a.arr
        return alloc(n)

    def arg(a):
        return a.arr if isinstance(a, _Node) else a

    for n in nodes:
        op = n.op
        if op == "input":
            n.arr = _batch_last(np.zeros(int(np.prod(n.shape)), dtype=np.int64), n.shape)
            inputs[n.kw["name"]] = n.arr
        elif op == "const":
            n.arr = n.kw["value"]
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
                out = out_for(n, ())
                steps.append(_Call(np.copyto, out.reshape(base.shape), base.arr))
                n.arr = out
        elif op == "ufunc":
            fn = n.args[0]
            operands = n.args[1:]
            # Python-int operands as 0-d int64 arrays: the same int64 arithmetic, and half the
            # per-call cost of converting a Python scalar
            # and every array in memory order (:func:`_pv`): elementwise, so the same integers
            nd = len(n.shape)
            vals = tuple(_pv(a.arr, nd) if isinstance(a, _Node) else np.array(a, dtype=np.int64)
                         for a in operands)
            out = out_for(n, operands)
            steps.append(_Call(fn, *vals, out=(_pv(out, nd),)))
            n.arr = out
        elif op == "stack":
            if n.arr is None:
                alloc(n)
            ax = n.kw["axis"]
            for k, c in enumerate(n.args):
                if c.redirect is not None and c.redirect[0] is n:
                    continue                            # already written in place
                key = (slice(None),) * ax + (k,)
                dst = n.arr[key]
                steps.append(_Call(np.copyto, _pv(dst, dst.ndim), _pv(c.arr, dst.ndim)))
        elif op == "take":
            out = out_for(n, ())
            src = n.args[0].arr
            if "rom" in n.kw:                           # elementwise: in the buffers' memory order
                steps.append(_Call(n.kw["rom"].take, _phys(src), out=_phys(out), mode="clip"))
            elif n.kw["index"].ndim == 1 and src.ndim == len(n.shape):   # in memory order
                steps.append(_Call(_phys(src).take, n.kw["index"], axis=_phys_axis(n.kw["axis"], src.ndim),
                                   out=_phys(out), mode="clip"))
            else:
                steps.append(_Call(_take_copy, out, src, n.kw["index"], n.kw["axis"]))
            n.arr = out
        elif op == "select":
            out = out_for(n, ())
            a, b = (arg(x) for x in n.args)
            steps.append(_Call(np.copyto, out, b))
            steps.append(_Call(np.copyto, out, a, where=np.broadcast_to(n.kw["mask"], n.shape)))
            n.arr = out
        elif op == "generic":
            out = out_for(n, ())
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
    return Program(inputs, steps, tuple(o.arr for o in outs), sum(b.nbytes for b in bufs))
