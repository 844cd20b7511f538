"""The Amaranth engine: :class:`AmaranthBackend` runs the block functions of
:mod:`model.blocks` on Amaranth values and so builds the RTL of the very datapath the fast
model computes (DESIGN §4: identical raw integers).

A value is ``raw`` (a numpy object array of Amaranth values, shaped like the numpy engine's
arrays without the batch axis), ``fmt`` (its :class:`model.fixed.Fmt`) and ``lat`` (its
pipeline latency in cycles, the same for every element).  Every element has exactly the
Amaranth shape of its format (``signed(width)`` or ``unsigned(width)``), so no intermediate
wraps: the exact operations grow by the :class:`~model.fixed.Fmt` rules, which bound every
raw value, and only :meth:`AmaranthBackend.quant` loses precision, by
:func:`model.fixed.quantise_raw`'s rule (``floor`` = arithmetic shift right, ``half_up`` =
add ``2**(shift-1)`` then shift, negative shift = exact shift left; ``saturate`` = clip to
the format's range, ``wrap`` = keep the low ``width`` bits).

Pipelining: ``quant(..., level)`` and ``reg(..., level)`` insert a register when
``cfg.pipeline >= level`` (1 = block outputs, 2 = basic-block stage boundary, 3 = every
multiply-and-quantise, 4 = only at the DSP-speed level below).  Every operation first brings
its operands to the same latency by delaying the earlier ones through shared delay
registers, so every pipeline is balanced.  Constants (and the constant zeros of
:meth:`AmaranthBackend.where`) have no latency: they are never delayed.

DSP speed (``cfg.pipeline == 4``, :data:`DSP_LEVEL`; the same raw integers as every other
level): every product goes through :func:`rtl.dsp.dsp_mul` (input, pipeline and output
register in the DSP, one fabric register: 4 cycles) in the backend's ``dsp`` style (``behavioural``, ``infer`` or ``ecp5``);
an operand wider than the multiplier (e.g. the default's s(2,17) = 19 bits) is split: up to
2 excess low bits become LUT-side corrections (``y`` masked by the bit, added as a term),
more become partial products.  Sums are *pending* (:class:`_Sum`: shifted, signed terms
with their own latencies and one constant) until a consumer needs the value; then an adder
tree is built with one registered two-input adder per stage, always adding the two
earliest-ready operands first (terms that are ready early are summed while the multipliers
run; constants join the earliest term), and where one operand is finer the low bits pass by
the adder.  ``quant`` adds its half-ulp as one more constant of the pending sum, shifts by
wiring and, when the source range can leave the target format, saturates in a stage of its
own from overflow bits (the bits above the target width against the sign bit) rather than a
compare.  The stated latency (``AVal.lat``, the component's ``latency``) is exact because
every element of a value is delayed to the latest one.

Quantised values become named signals ``<scope>__<name>_<index>`` (index = the element's
position in the array), so the emitted Verilog can be read against the model's trace.
"""
from __future__ import annotations

import contextlib
import contextvars

import numpy as np
from amaranth.hdl import Cat, Const, Module, Mux, Signal, Value, signed, unsigned
from amaranth.lib.memory import Memory

from ..model.fixed import Backend, Fmt, FormatError, quantise_raw
from . import dsp as _dsp
from .ebr import fifo_ram, instances

__all__ = ["AmaranthBackend", "AVal", "shape_of", "DSP_LEVEL", "carry_split"]

#: ``cfg.pipeline`` of the DSP-speed pipeline (see the module docstring)
DSP_LEVEL = 4
#: the longest delay one block-RAM stage of a delay line gives (``Config.delay_ebr``): a
#: 512-entry RAM read ``lb - 2`` entries behind its write, then its read latch and output
#: register
EBR_MAX_DELAY = 513

_CARRY_BITS = contextvars.ContextVar("chebyshade_carry_bits", default=None)


@contextlib.contextmanager
def carry_split(bits: int | None):
    """Within the block, backends built without an explicit ``carry_bits`` split every
    DSP-level adder wider than ``bits + 1`` into the fewest stages of at most ``bits + 1``
    result bits each, carry included (None: never)."""
    token = _CARRY_BITS.set(bits)
    try:
        yield
    finally:
        _CARRY_BITS.reset(token)

_FLAG = Fmt(False, 1, 0)


def shape_of(fmt: Fmt):
    """The Amaranth shape of a format's raw word."""
    return signed(fmt.width) if fmt.signed else unsigned(fmt.width)


def _fit(e: Value, fmt: Fmt) -> Value:
    """``e`` as exactly ``shape_of(fmt)``: extended by its own signedness if narrower, its low
    ``fmt.width`` bits reinterpreted in ``fmt``'s signedness if wider.  Exact when the value
    is in ``fmt``'s range (which the growth rules guarantee for exact results); otherwise it
    is the two's-complement wrap."""
    shape = e.shape()
    w = fmt.width
    if shape.width == w and shape.signed == fmt.signed:
        return e
    n = shape.width
    if n < w:
        pad = e[n - 1].replicate(w - n) if (shape.signed and n > 0) else Const(0, w - n)
        e = Cat(e, pad)
    else:
        e = e[:w]
    return e.as_signed() if fmt.signed else e.as_unsigned()


def _is_const(e) -> bool:
    return isinstance(e, Const)


def _const(raw: int, fmt: Fmt) -> Const:
    return Const(int(raw), shape_of(fmt))


def _map(fn, *arrays) -> np.ndarray:
    """Apply ``fn`` element by element to broadcast object arrays."""
    arrays = np.broadcast_arrays(*arrays)
    shape = arrays[0].shape
    out = np.empty(shape, dtype=object)
    flat = out.reshape(-1)
    src = [a.reshape(-1) if a.flags.c_contiguous else np.ascontiguousarray(a).reshape(-1)
           for a in arrays]
    for i in range(flat.size):
        flat[i] = fn(*(s[i] for s in src))
    return out


class AVal:
    """A value of the Amaranth engine: ``raw`` (object array of Amaranth values), its format
    and its latency in cycles.

    At the DSP-speed level a value may be *pending*: an exact sum of terms (products,
    shifted operands, a constant) not yet added.  Reading ``raw`` or ``lat`` builds its
    adder tree (:meth:`AmaranthBackend._force`), so outside the backend every value is
    concrete."""

    __slots__ = ("_raw", "fmt", "_lat", "_be")

    def __init__(self, raw: np.ndarray, fmt: Fmt, lat: int):
        self._raw = raw
        self.fmt = fmt
        self._lat = lat
        self._be = None

    @classmethod
    def pending(cls, be, sums: np.ndarray, fmt: Fmt) -> "AVal":
        v = cls(sums, fmt, max([0] + [t[1] for s in sums.reshape(-1) for t in s.terms]))
        v._be = be
        return v

    @property
    def is_pending(self) -> bool:
        return self._be is not None

    @property
    def raw(self) -> np.ndarray:
        if self._be is not None:
            self._be._force(self)
        return self._raw

    @property
    def lat(self) -> int:
        if self._be is not None:
            self._be._force(self)
        return self._lat

    @property
    def shape(self):
        return self._raw.shape

    def __repr__(self):
        return f"AVal({self.fmt}, shape={self.shape}, lat={self.lat})"


class AmaranthBackend(Backend):
    """Block arithmetic that emits Amaranth logic into module ``m``.

    ``cfg`` gives rounding, overflow and the pipeline depth.  After the block function has
    run, the result values carry their latency (``AVal.lat``); :meth:`delay` brings a value
    to a later latency and :meth:`delay_valid` builds the matching ``valid`` pipeline.
    """

    def __init__(self, cfg, m: Module, dsp: str | None = None, carry_bits: int | None = None,
                 enable=None):
        super().__init__(cfg.rounding, cfg.overflow)
        self.cfg = cfg
        self.m = m
        self.pipeline = cfg.pipeline
        #: multiplier style at the DSP-speed level (``rtl.dsp.STYLES``); default: the
        #: ``rtl.dsp.dsp_style`` in force (``behavioural`` unless set)
        self.dsp = _dsp.check_style(dsp or _dsp.current_style())
        self.dsp_level = cfg.pipeline >= DSP_LEVEL
        #: clock enable of the instantiated multipliers (``ecp5`` style: ``CE0``); default:
        #: the ``rtl.dsp.dsp_enable`` in force (None: tied high)
        self.enable = enable if enable is not None else _dsp.current_enable()
        #: at the DSP-speed level, an adder wider than ``carry_bits + 1`` bits takes the
        #: fewest stages of at most ``carry_bits + 1`` result bits (each the next bits and the
        #: carry before, registered with the operands' parts above; :meth:`_add_node`); None:
        #: one stage
        self.carry_bits = carry_bits if carry_bits is not None else \
            (_CARRY_BITS.get() or cfg.carry_bits or None)
        if self.carry_bits is not None and (not isinstance(self.carry_bits, int) or self.carry_bits < 1):
            raise ValueError(f"carry_bits must be a positive integer or None, not {self.carry_bits!r}")
        self.dsp_count = 0
        self._delays: dict[tuple[int, int], Value] = {}     # (id(origin), cycles) -> tap
        self._origin: dict[int, tuple] = {}                 # id(tap) -> (origin, cycles)
        self._chains: dict[int, tuple] = {}                 # id(origin) -> (origin, name, taps)
        self._keep: list = []          # keeps delayed expressions alive (memo keyed by id)
        self._finished = False
        self._mem_names: dict[str, int] = {}
        #: after :meth:`finish`: flip-flop bits, LUT-RAM stages and block-RAM groups of the
        #: delay lines
        self.delay_stats = {"ff_bits": 0, "ram_stages": 0, "ram_bits": 0, "ebr_groups": 0,
                            "ebr_bits": 0, "ebr_instances": 0}
        self._names: dict[str, int] = {}

    # --- naming -----------------------------------------------------------------------
    def _name(self, name: str, index) -> str:
        base = "__".join(self._scope + [name])
        if index:
            base += "_" + "_".join(str(i) for i in index)
        n = self._names.get(base, 0)
        self._names[base] = n + 1
        return base if n == 0 else f"{base}_{n}"

    # --- construction -----------------------------------------------------------------
    def value(self, raw, fmt: Fmt, lat: int = 0) -> AVal:
        raw = np.asarray(raw, dtype=object) if isinstance(raw, np.ndarray) else _obj0(raw)
        return AVal(raw, fmt, lat)

    def const(self, raw: int, fmt: Fmt) -> AVal:
        return AVal(_obj0(_const(raw, fmt)), fmt, 0)

    def raw_of(self, v: AVal) -> np.ndarray:
        return v.raw

    def input(self, port: Value, fmt: Fmt, shape=()) -> AVal:
        """Unpack a port of packed ``fmt`` words (element k at bits [k*W, (k+1)*W), C order)."""
        w = fmt.width
        n = int(np.prod(shape)) if shape else 1
        if len(port) != n * w:
            raise ValueError(f"port {port.name} has width {len(port)}, expected {n} x {w}")
        raw = np.empty(n, dtype=object)
        for k in range(n):
            e = port[k * w:(k + 1) * w]
            raw[k] = e.as_signed() if fmt.signed else e.as_unsigned()
        return AVal(raw.reshape(shape), fmt, 0)

    def pack(self, v: AVal) -> Value:
        """The elements of ``v`` packed into one word (element k at bits [k*W, (k+1)*W))."""
        return Cat(*(e.as_unsigned() for e in v.raw.reshape(-1)))

    # --- latency ----------------------------------------------------------------------
    def _delay_elem(self, e: Value, d: int) -> Value:
        """``e`` delayed by ``d`` cycles: a *tap* of the one delay line of ``e``'s origin
        (delaying a delayed value extends its origin's line, so no register is ever
        duplicated).  The taps are driven by :meth:`finish`, once every tap is known."""
        if d == 0 or _is_const(e):
            return e
        origin = self._origin.get(id(e))
        if origin is not None:
            e, d = origin[0], origin[1] + d
        key = (id(e), d)
        tap = self._delays.get(key)
        if tap is None:
            if self._finished:
                raise RuntimeError(f"delay of {e!r} by {d} requested after finish()")
            chain = self._chains.get(id(e))
            if chain is None:
                base = e.name if isinstance(e, Signal) else "__".join(self._scope + ["t"])
                chain = self._chains[id(e)] = (e, base, {})
                self._keep.append(e)
            tap = Signal(e.shape(), name=f"{chain[1]}_d{d}", reset_less=True)
            chain[2][d] = tap
            self._delays[key] = tap
            self._origin[id(tap)] = (e, d)
        return tap

    def finish(self):
        """Build every delay line (call once, after the block function and the output
        delays).  Each line runs from its origin through its taps; a stretch of ``L`` clocks
        between two taps is ``L`` flip-flops, or, with ``cfg.delay_ram = k`` and ``L - 1 >= k``,
        ``ceil((L - 1) / 17)`` LUT-RAM stages of 2..17 clocks each (a 16-deep memory written
        every clock at a free-running address and read asynchronously ``q`` = 1..16 clocks
        later, a second free-running address ``q`` behind, then a flip-flop) and the tap's own
        flip-flop; the line goes on from the register before the tap's.  Both address
        counters are reset-less like the flip-flop lines, so the taps hold exactly what the
        flip-flop line's would in every clock, from configuration on and across resets (the
        memory starts as zeros, as the flip-flops do).  With ``cfg.delay_ebr = kb`` (checked
        first) a stretch whose block-RAM part (``L - 1``; ``L - 2`` after a first flip-flop
        where it starts at the origin) is ``kb`` .. :data:`EBR_MAX_DELAY` clocks goes through
        one block-RAM stage (:meth:`_ebr_group`, one per length) and the tap's own flip-flop."""
        if self._finished:
            return
        self._finished = True
        k = self.cfg.delay_ram
        kb = self.cfg.delay_ebr
        st = self.delay_stats
        ebr = {}                          # block-RAM length -> [(input, output register)]
        for e, base, taps in self._chains.values():
            prev, at = e, 0
            for d in sorted(taps):
                L = d - at
                lb = L - 1 - (at == 0)    # the block-RAM part: after a first flip-flop
                if kb and kb <= lb <= EBR_MAX_DELAY:
                    if at == 0:
                        prev, at = self._first_ff(e, base, prev), 1
                    out = Signal(e.shape(), name=f"{base}_d{d - 1}")
                    ebr.setdefault(lb, []).append((prev, out))
                    st["ebr_bits"] += len(out) * lb
                    self.m.d.sync += taps[d].eq(out)
                    st["ff_bits"] += len(taps[d])
                    prev, at = out, d - 1
                    continue
                if k and at == 0 and L - 1 >= k:
                    prev, at, L = self._first_ff(e, base, prev), 1, L - 1
                if k and L - 1 >= k:
                    # LUT-RAM stages to d - 1, then the tap's own flip-flop: the line goes on
                    # from the register beside the RAM (d - 1), so the tap drives its
                    # consumers only and the placer can put it beside them (a tap driving
                    # both its consumer and the next RAM stage was the basic block's critical
                    # path: 2.04 ns of routing from a RAM stage's register to an adder)
                    L -= 1
                    n = -(-L // 17)
                    lens = [L // n + (1 if i < L % n else 0) for i in range(n)]
                    pos = at
                    for i, ln in enumerate(lens):
                        pos += ln
                        out = Signal(e.shape(), name=f"{base}_d{pos}", reset_less=True)
                        self._ram_stage(prev, out, ln - 1, f"{base}_r{pos}")
                        st["ram_stages"] += 1
                        st["ram_bits"] += len(out) * (ln - 1)
                        st["ff_bits"] += len(out)
                        prev = out
                    self.m.d.sync += taps[d].eq(prev)
                    st["ff_bits"] += len(taps[d])
                    at = d - 1
                    continue
                else:
                    for step in range(at + 1, d + 1):
                        nxt = taps[d] if step == d else \
                            Signal(e.shape(), name=f"{base}_d{step}", reset_less=True)
                        self.m.d.sync += nxt.eq(prev)
                        st["ff_bits"] += len(nxt)
                        prev = nxt
                prev, at = taps[d], d
        for lb, lines in sorted(ebr.items()):
            self._ebr_group(lb, lines)

    def _first_ff(self, e, base: str, src):
        """A delay line's first flip-flop (``<base>_d1``) before a memory stage: the origin
        ``e`` may be logic, which the memory's write port would then end."""
        first = Signal(e.shape(), name=f"{base}_d1", reset_less=True)
        self.m.d.sync += first.eq(src)
        self.delay_stats["ff_bits"] += len(first)
        return first

    def _ebr_group(self, lb: int, lines: list):
        """The ``(input, output)`` pairs of ``lines``, each output its input ``lb`` clocks
        later (``3 <= lb <=`` :data:`EBR_MAX_DELAY`), through one 512-entry block RAM of
        their concatenated words (:func:`rtl.ebr.fifo_ram`; ``ceil(bits / 36)`` DP16KD in the
        ``ecp5`` style): written every clock at a free-running 9-bit address ``wa``, its
        read latch loaded every clock from ``ra = wa - (lb - 2)`` (an entry written
        ``lb - 2`` clocks before, never the one being written), its output register next:
        ``lb`` clocks in all.  The RAM, the latch and the register start as zeros like the
        flip-flops; under a clock enable (:func:`rtl.dsp.dsp_enable` in the ``ecp5`` style,
        an ``EnableInserter`` otherwise) writes, reads and counters hold together.  The
        group's counters start at ``2 lb`` and ``lb + 2`` (``wa``, ``ra``) so that no two
        groups' counters are the same logic for synthesis to merge."""
        p = lb - 2
        name = "__".join(self._scope + [f"ebr{lb}"])
        wa = Signal(9, name=f"{name}_wa", init=(2 * lb) % 512, reset_less=True)
        ra = Signal(9, name=f"{name}_ra", init=(2 * lb - p) % 512, reset_less=True)
        self.m.d.sync += [wa.eq(wa + 1), ra.eq(ra + 1)]
        en = Const(1, 1) if self.dsp != "ecp5" or self.enable is None else self.enable
        word = Cat(*(Value.cast(i).as_unsigned() for i, _ in lines))
        q = fifo_ram(self.m, width=len(word), depth=512, w_en=en, w_addr=wa, w_data=word,
                     r_en1=en, r_addr=ra, r_en2=en, style=self.dsp, name=name)
        pos = 0
        for _, o in lines:
            self.m.d.comb += o.eq(q[pos:pos + len(o)])
            pos += len(o)
        st = self.delay_stats
        st["ebr_groups"] += 1
        st["ebr_instances"] += instances(len(word), 512, self.dsp)

    def _ram_stage(self, src: Value, out: Signal, q: int, name: str):
        """``out`` = ``src`` delayed by ``q + 1`` clocks (``1 <= q <= 16``) through a 16-deep
        memory (write port at address ``wa``, asynchronous read at ``ra = wa - q``) and the
        flip-flop ``out``."""
        mem = Memory(shape=unsigned(len(out)), depth=16, init=[], attrs={"ram_style": "distributed"})
        # a submodule of self.m: used exactly when self.m is (whose own use is checked)
        mem._MustUse__silence = True
        n = self._mem_names.get(name, 0)
        self._mem_names[name] = n + 1
        if n:
            name = f"{name}_{n}"
        self.m.submodules[name] = mem
        wp = mem.write_port()
        rp = mem.read_port(domain="comb")
        wa = Signal(4, name=f"{name}_wa", reset_less=True)
        self.m.d.sync += wa.eq(wa + 1)
        if q == 16:
            ra = wa                    # read the entry before this clock's write replaces it
        else:
            ra = Signal(4, name=f"{name}_ra", init=(-q) % 16, reset_less=True)
            self.m.d.sync += ra.eq(ra + 1)
        self.m.d.comb += [wp.addr.eq(wa), wp.data.eq(Value.cast(src).as_unsigned()),
                          wp.en.eq(1), rp.addr.eq(ra)]
        self.m.d.sync += out.eq(rp.data)

    def delay(self, v: AVal, lat: int) -> AVal:
        """``v`` delayed to latency ``lat`` (>= ``v.lat``) through shared registers."""
        d = lat - v.lat
        if d < 0:
            raise ValueError(f"cannot advance a value from latency {v.lat} to {lat}")
        if d == 0:
            return v
        return AVal(_map(lambda e: self._delay_elem(e, d), v.raw), v.fmt, lat)

    def _aligned(self, *vals: AVal):
        lat = max(v.lat for v in vals)
        return [self.delay(v, lat) for v in vals], lat

    def delay_valid(self, valid: Value, lat: int) -> Value:
        """A ``valid`` bit delayed by ``lat`` cycles (registers that reset to 0)."""
        cur = valid
        for step in range(1, lat + 1):
            nxt = Signal(name=f"valid_d{step}")
            self.m.d.sync += nxt.eq(cur)
            cur = nxt
        return cur

    def reg(self, v: AVal, level: int) -> AVal:
        if v is None or self.pipeline < level:
            return v
        return self.delay(v, v.lat + 1)

    def copies(self, v: AVal, name: str) -> tuple:
        """At the DSP-speed level, two copies of ``v`` one clock later, each through registers
        of its own (not a tap of ``v``'s shared delay line): one per consumer where two
        consumers sit apart, e.g. multipliers at distant DSP sites (the placer scatters a
        shade unit's multipliers over the DSP row; one register feeding two of them was
        9.46 ns, routed).  yosys's ``opt_merge`` merges flip-flops with equal inputs and equal
        initial values, bit by bit, so the first copy's registers start at all ones and the
        second's at all zeros: every bit pair differs (the reason there are two, not more).
        The initial values are seen only in the clocks before the first valid item reaches
        the registers.  Below the DSP-speed level: ``(v, v)``."""
        if v is None or not self.dsp_level:
            return v, v

        def one(ones: bool):
            def elem(e):
                if _is_const(e):
                    return e
                sh = e.shape()
                init = (-1 if sh.signed else (1 << sh.width) - 1) if ones else 0
                r = Signal(sh, name=self._name(name, ()), init=init, reset_less=True)
                self.m.d.sync += r.eq(e)
                return r
            return AVal(_map(elem, v.raw), v.fmt, v.lat + 1)
        return one(True), one(False)

    # --- exact arithmetic -------------------------------------------------------------
    def _binary(self, a: AVal, b: AVal, fmt: Fmt, fn, fold) -> AVal:
        (a, b), lat = self._aligned(a, b)

        def elem(x, y):
            if _is_const(x) and _is_const(y):
                return _const(fold(x.value, y.value), fmt)
            return fn(x, y)
        return AVal(_map(elem, a.raw, b.raw), fmt, lat)

    def mul(self, a: AVal, b: AVal) -> AVal:
        if self.dsp_level:
            return self._dsp_mul(a, b)
        f = a.fmt.mul(b.fmt)

        def fn(x, y):
            if (_is_const(x) and x.value == 0) or (_is_const(y) and y.value == 0):
                return _const(0, f)
            return _fit(x * y, f)
        return self._binary(a, b, f, fn, lambda x, y: x * y)

    def scale(self, vec: AVal, s: AVal) -> AVal:
        """Vector (..., 3) times scalar (...)."""
        return self.mul(vec, AVal(s.raw[..., None], s.fmt, s.lat))

    def _aligner(self, fa: Fmt, fb: Fmt, f: Fmt):
        sa, sb = f.frac_bits - fa.frac_bits, f.frac_bits - fb.frac_bits
        return (lambda x: x.shift_left(sa) if sa else x), (lambda y: y.shift_left(sb) if sb else y), sa, sb

    def add(self, a: AVal, b: AVal) -> AVal:
        if self.dsp_level:
            return self._dsp_addsub(a, b, False)
        f = a.fmt.add(b.fmt)
        la, lb, sa, sb = self._aligner(a.fmt, b.fmt, f)

        def fn(x, y):
            if _is_const(y) and y.value == 0:
                return _fit(la(x), f)
            if _is_const(x) and x.value == 0:
                return _fit(lb(y), f)
            return _fit(la(x) + lb(y), f)
        return self._binary(a, b, f, fn, lambda x, y: (x << sa) + (y << sb))

    def sub(self, a: AVal, b: AVal) -> AVal:
        if self.dsp_level:
            return self._dsp_addsub(a, b, True)
        f = a.fmt.sub(b.fmt)
        la, lb, sa, sb = self._aligner(a.fmt, b.fmt, f)

        def fn(x, y):
            if _is_const(y) and y.value == 0:
                return _fit(la(x), f)
            return _fit(la(x) - lb(y), f)
        return self._binary(a, b, f, fn, lambda x, y: (x << sa) - (y << sb))

    def shl(self, a: AVal, k: int) -> AVal:
        if self.dsp_level:
            return self._dsp_shl(a, k)
        f = a.fmt.shl(k)

        def fn(x):
            if _is_const(x):
                return _const(x.value << k, f)
            return _fit(x.shift_left(k), f)
        return AVal(_map(fn, a.raw), f, a.lat)

    def dot(self, a: AVal, b: AVal) -> AVal:
        if self.dsp_level:
            return self._dsp_dot(a, b)
        p = self.mul(a, b)
        f = p.fmt.sum_of(3)

        def fn(x, y, z):
            terms = [t for t in (x, y, z) if not (_is_const(t) and t.value == 0)]
            if all(_is_const(t) for t in terms):
                return _const(sum(t.value for t in terms), f)
            if len(terms) == 1:
                return _fit(terms[0], f)
            acc = terms[0]
            for t in terms[1:]:
                acc = acc + t
            return _fit(acc, f)
        r = p.raw
        return AVal(_map(fn, r[..., 0], r[..., 1], r[..., 2]), f, p.lat)

    # --- quantisation: the only lossy operation ---------------------------------------
    def _quant_expr(self, e: Value, src: Fmt, dst: Fmt) -> Value:
        shift = src.frac_bits - dst.frac_bits
        lo, hi = src.min_raw, src.max_raw
        if shift > 0:
            if self.rounding == "half_up":
                half = 1 << (shift - 1)
                e = e + half
                lo, hi = lo + half, hi + half
            e = e.shift_right(shift)
            lo, hi = lo >> shift, hi >> shift
        elif shift < 0:
            e = e.shift_left(-shift)
            lo, hi = lo << -shift, hi << -shift
        if self.overflow == "saturate":
            over, under = hi > dst.max_raw, lo < dst.min_raw
            if over and under:
                e = Mux(e > dst.max_raw, dst.max_raw, Mux(e < dst.min_raw, dst.min_raw, e))
            elif over:
                e = Mux(e > dst.max_raw, dst.max_raw, e)
            elif under:
                e = Mux(e < dst.min_raw, dst.min_raw, e)
        # saturate: now in range, so the low bits are the value; wrap: the low bits (two's
        # complement) by definition
        return _fit(e, dst)

    def _quant_const(self, raw: int, src: Fmt, dst: Fmt) -> int:
        r = np.array(int(raw), dtype=object) if abs(int(raw)) >> 62 else np.int64(raw)
        return int(quantise_raw(r, src, dst, self.rounding, self.overflow))

    def quant(self, a: AVal, fmt: Fmt, name: str, level: int = 3) -> AVal:
        if self.dsp_level:
            return self._dsp_quant(a, fmt, name)
        register = self.pipeline >= level
        out = np.empty(a.raw.shape, dtype=object)
        src = a.raw
        for idx in np.ndindex(src.shape):
            e = src[idx]
            if _is_const(e):
                out[idx] = _const(self._quant_const(e.value, a.fmt, fmt), fmt)
                continue
            s = Signal(shape_of(fmt), name=self._name(name, idx), reset_less=True)
            q = self._quant_expr(e, a.fmt, fmt)
            if register:
                self.m.d.sync += s.eq(q)
            else:
                self.m.d.comb += s.eq(q)
            out[idx] = s
        return AVal(out, fmt, a.lat + (1 if register else 0))

    # --- the DSP-speed level (cfg.pipeline == DSP_LEVEL) --------------------------------
    def _pending_elems(self, v: AVal) -> np.ndarray:
        """The elements of ``v`` as :class:`_Sum` objects (a concrete value: one term)."""
        if v.is_pending:
            return v._raw
        lat = v._lat
        return _map(lambda e: _Sum((), e.value) if _is_const(e) else _Sum(((e, lat, 0, False),)),
                    v._raw)

    def _dsp_addsub(self, a: AVal, b: AVal, neg: bool) -> AVal:
        f = a.fmt.sub(b.fmt) if neg else a.fmt.add(b.fmt)
        sa, sb = f.frac_bits - a.fmt.frac_bits, f.frac_bits - b.fmt.frac_bits

        def fn(x, y):
            y = y.shifted(sb)
            return x.shifted(sa).plus(y.negated() if neg else y)
        return AVal.pending(self, _map(fn, self._pending_elems(a), self._pending_elems(b)), f)

    def _dsp_shl(self, a: AVal, k: int) -> AVal:
        return AVal.pending(self, _map(lambda x: x.shifted(k), self._pending_elems(a)),
                            a.fmt.shl(k))

    def _dsp_dot(self, a: AVal, b: AVal) -> AVal:
        p = self._dsp_mul(a, b)
        r = p._raw
        return AVal.pending(self, _map(lambda x, y, z: x.plus(y).plus(z),
                                       r[..., 0], r[..., 1], r[..., 2]), p.fmt.sum_of(3))

    def _dsp_mul(self, a: AVal, b: AVal) -> AVal:
        f = a.fmt.mul(b.fmt)
        (a, b), lat = self._aligned(a, b)

        def fn(x, y):
            if _is_const(x) and _is_const(y):
                return _Sum((), x.value * y.value)
            if (_is_const(x) and x.value == 0) or (_is_const(y) and y.value == 0):
                return _Sum((), 0)
            return _Sum(self._products(_tight(x), _tight(y), lat))
        return AVal.pending(self, _map(fn, a.raw, b.raw), f)

    def _products(self, x: Value, y: Value, lat: int) -> list:
        """Terms ``(value, latency, shift, negate)`` summing to ``x * y`` (operands at
        ``lat``): one DSP product when the operands fit one multiplier; otherwise the
        operand with the larger excess over the multiplier's width is split, its low 1-2
        excess bits as LUT-side corrections (``y`` where the bit is set, registered: at
        ``lat + 1``), or,
        for a larger excess, into a 17/18-bit unsigned low chunk and a high part, each
        multiplied further (partial products)."""
        if _is_const(y) and not _is_const(x):
            x, y = y, x
        if _is_const(x):                      # +-2^k: a shift, no multiplier
            v = x.value
            if v != 0 and abs(v) & (abs(v) - 1) == 0:
                return [(y, lat, abs(v).bit_length() - 1, v < 0)]
        sx, sy = x.shape(), y.shape()
        if _dsp.fits(sx, sy):
            p = _dsp.dsp_mul(self.m, x, y, style=self.dsp, name=self._name("mul", ()),
                             enable=self.enable)
            self.dsp_count += 1
            return [(p, lat + _dsp.LATENCY, 0, False)]

        def excess(u, other):
            su, so = u.shape(), other.shape()
            cap = 18 if (su.signed or not so.signed) else 17
            return su.width - cap
        ex, ey = excess(x, y), excess(y, x)
        if ey > ex:
            x, y, ex = y, x, ey
        sx = x.shape()
        if ex <= 2:
            split = ex
        else:
            split = 18 if not (sx.signed or y.shape().signed) else 17
        hi = _slice_hi(x, split)
        terms = [(e, l, s + split, n) for e, l, s, n in self._products(hi, y, lat)]
        if ex <= 2:
            for i in range(split):
                if _is_const(x):
                    if (x.value >> i) & 1:
                        terms.append((y, lat, i, False))
                else:
                    # registered: an AND in front of the adder's carry chain is a LUT and a
                    # route between them (a basic block's worst path, 5.64 ns, at 177.5 MHz);
                    # _masked, not Mux(x[i], y, 0) (71 of the ninth processor's 192 late
                    # endpoints were that mux's reset)
                    r = Signal(y.shape(), name=self._name("corr", ()), reset_less=True)
                    self.m.d.sync += r.eq(_fit_shape(_masked(y, x[i]), y.shape()))
                    terms.append((r, lat + 1, i, False))
        else:
            lo = Const(x.value & ((1 << split) - 1), split) if _is_const(x) else x[:split].as_unsigned()
            terms += self._products(_tight(lo), y, lat)
        return terms

    def _add_node(self, x: list, y: list, name: str, idx) -> list:  # noqa: C901
        """One registered adder: nodes ``[lat, value, shift, negate, lo, hi]`` (``lo``/``hi``
        the range of ``value``); the result node is one cycle after the later operand."""
        lat = max(x[0], y[0]) + 1
        x, y = list(x), list(y)
        for n in (x, y):                          # both operands at the later latency
            if n[0] >= 0:
                n[1] = self._delay_elem(n[1], lat - 1 - n[0])
        if x[3] and not y[3]:
            x, y = y, x                           # x is added, y added or subtracted
        sub = x[3] != y[3]
        neg = x[3] and y[3]
        m = min(x[2], y[2])
        fine, coarse = (x, y) if x[2] <= y[2] else (y, x)
        d = coarse[2] - fine[2]
        xl, xh = x[4] << (x[2] - m), x[5] << (x[2] - m)
        yl, yh = y[4] << (y[2] - m), y[5] << (y[2] - m)
        lo, hi = (xl - yh, xh - yl) if sub else (xl + yl, xh + yh)
        fe, ce = fine[1], coarse[1]
        if d and len(fe) > d and (not sub or fine is x):
            # the finer operand's low d bits pass through; the adder spans the overlap only
            low, p, q = fe[:d], fe.shift_right(d), ce
        else:
            low = None
            p = x[1].shift_left(x[2] - m) if x[2] > m else x[1]
            q = y[1].shift_left(y[2] - m) if y[2] > m else y[1]
        rs = _shape_for(lo, hi)
        base = self._name(f"{name}_add", idx)
        k = self.carry_bits
        if k and rs.width - (d if low is not None else 0) > k + 1 and max(len(p), len(q)) > k:
            # a wide adder in n = ceil((W - 1) / k) stages (W: the result's width above any
            # pass-through bits), the first n - 1 of c = ceil((W - 1) / n) <= k bits each:
            # each adds the next c bits of both operands and the carry of the stage before,
            # registering its c-bit sum, its carry and the operands' parts above (an operand
            # narrower than c + 1 bits is first extended by its sign, so its part above is
            # its sign); the last adds what is left (at most c + 1 bits) with the carry.  So
            # no stage's result, carry included, is wider than k + 1 bits: the chain an
            # unsplit adder may have.  Every stage is written in a form yosys maps to one
            # carry chain with nothing in front of it (``a + b``, ``a - b``, ``a + b + carry``;
            # ``a + ~b + carry`` puts an inverter LUT on every bit of ``b``): a subtraction's
            # first stage is ``(2^c + p_low) - q_low``, whose bit c is the carry (1: no
            # borrow), and the parts of ``q`` above are registered inverted, so the stages
            # after add ``p + ~q + carry`` = ``p - q - 1 + carry`` with the inversion before
            # a register, not before a chain
            width_left = rs.width - (d if low is not None else 0)
            stages = -(-(width_left - 1) // k)
            c = -(-(width_left - 1) // stages)
            if sub and not q.shape().signed:
                q = Cat(q, Const(0, 1)).as_signed()          # so that ~q is -q - 1
            done, carry = [], None
            while width_left > c + 1 and max(len(p), len(q)) > c:
                p, q = _dsp.extend(p, c + 1), _dsp.extend(q, c + 1)
                i = len(done)
                sfx = "" if i == 0 else str(i + 1)
                cs = Signal(c + 1, name=f"{base}_lo{sfx}", reset_less=True)
                ph = Signal(p.shift_right(c).shape(), name=f"{base}_ph{sfx}", reset_less=True)
                qh = Signal(q.shift_right(c).shape(), name=f"{base}_qh{sfx}", reset_less=True)
                if carry is None:
                    chunk = (Cat(p[:c], Const(1, 1)) - q[:c]) if sub else (p[:c] + q[:c])
                    q_up = ~q.shift_right(c) if sub else q.shift_right(c)
                else:                                        # q: inverted already if sub
                    chunk, q_up = p[:c] + q[:c] + carry, q.shift_right(c)
                self.m.d.sync += [cs.eq(chunk), ph.eq(p.shift_right(c)), qh.eq(q_up)]
                done.append(cs[:c])
                carry, p, q, width_left = cs[c], ph, qh, width_left - c
            n = len(done)
            top = p + q + carry                              # p - q - 1 + carry if sub
            parts = ([self._delay_elem(low, n)] if low is not None else []) + \
                [self._delay_elem(e, n - 1 - i) for i, e in enumerate(done)] + [top]
            lat += n
        else:
            top = (p - q) if sub else (p + q)
            parts = ([low] if low is not None else []) + [top]
        expr = Cat(*parts)
        expr = expr.as_signed() if top.shape().signed else expr.as_unsigned()
        r = Signal(rs, name=base, reset_less=True)
        self.m.d.sync += r.eq(expr)
        return [lat, r, m, neg, lo, hi]

    def _materialise(self, s: "_Sum", name: str, idx):
        """Build the adder tree of a pending sum: the two earliest operands are added first
        (one adder per stage; constants join the earliest term).  Returns ``(value, lat)``,
        or ``(int, None)`` for a constant."""
        nodes = [[l, e, sh, n, *_range(e)] for e, l, sh, n in s.terms]
        if not nodes:
            return s.const, None
        if s.const:
            c = s.const
            tz = (c & -c).bit_length() - 1
            cv = c >> tz
            nodes.append([-1, Const(cv, _shape_for(cv, cv)), tz, False, cv, cv])
        while len(nodes) > 1:
            nodes.sort(key=lambda n: (n[0], n[5] - n[4]))
            x, y = nodes.pop(0), nodes.pop(0)
            nodes.append(self._add_node(x, y, name, idx))
        lat, e, sh, neg, lo, hi = nodes[0]
        if neg:
            r = Signal(_shape_for(-hi, -lo), name=self._name(f"{name}_neg", idx), reset_less=True)
            self.m.d.sync += r.eq(-e)
            e, lat = r, lat + 1
        return (e.shift_left(sh) if sh else e), lat

    def _force(self, v: AVal) -> None:
        """Make a pending value concrete (its adder trees built, elements aligned)."""
        sums = v._raw
        out = np.empty(sums.shape, dtype=object)
        lats = np.zeros(sums.shape, dtype=np.int64)
        for idx in np.ndindex(sums.shape):
            e, lat = self._materialise(sums[idx], "sum", idx)
            if lat is None:
                out[idx] = _const(e, v.fmt)
            else:
                out[idx] = _fit(e, v.fmt)
                lats[idx] = lat
        top = int(lats.max()) if lats.size else 0
        for idx in np.ndindex(sums.shape):
            out[idx] = self._delay_elem(out[idx], top - int(lats[idx]))
        v._raw, v._lat, v._be = out, top, None

    def _dsp_quant(self, a: AVal, fmt: Fmt, name: str) -> AVal:
        """Quantisation at the DSP-speed level: the rounding half-ulp joins the pending sum
        as a constant (its adder tree registered stage by stage), the shift is wiring, and
        saturation, when the source range can leave ``fmt``, is a stage of its own driven by
        overflow bits (the bits above ``fmt``'s width against the sign), not a compare."""
        src = a.fmt
        shift = src.frac_bits - fmt.frac_bits
        sums = self._pending_elems(a)
        half = (1 << (shift - 1)) if (shift > 0 and self.rounding == "half_up") else 0
        lo, hi = src.min_raw + half, src.max_raw + half
        wide = _shape_for(lo, hi)
        if shift > 0:
            lo, hi = lo >> shift, hi >> shift
        elif shift < 0:
            lo, hi = lo << -shift, hi << -shift
        sat = self.overflow == "saturate"
        over, under = sat and hi > fmt.max_raw, sat and lo < fmt.min_raw
        out = np.empty(sums.shape, dtype=object)
        lats = np.zeros(sums.shape, dtype=np.int64)
        for idx in np.ndindex(sums.shape):
            s = sums[idx]
            if not s.terms:
                out[idx] = _const(self._quant_const(s.const, src, fmt), fmt)
                continue
            e, lat = self._materialise(_Sum(s.terms, s.const + half), name, idx)
            e = _fit_shape(e, wide)
            if shift > 0:
                e = e.shift_right(shift)
            elif shift < 0:
                e = e.shift_left(-shift)
            r = Signal(shape_of(fmt), name=self._name(name, idx), reset_less=True)
            if over or under:
                self.m.d.sync += r.eq(_saturate_bits(e, fmt, over, under))
                lat += 1
            else:
                self.m.d.comb += r.eq(_fit(e, fmt))
            out[idx] = r
            lats[idx] = lat
        top = int(lats.max()) if lats.size else 0
        for idx in np.ndindex(sums.shape):
            out[idx] = self._delay_elem(out[idx], top - int(lats[idx]))
        return AVal(out, fmt, top)

    # --- comparisons, flags and data movement -----------------------------------------
    def max0(self, a: AVal) -> AVal:
        """``max(0, a)`` per element: the value's bits below the sign, cleared where it is
        negative (an AND with the inverted sign bit replicated).  At the DSP-speed level the
        result is registered (latency ``a.lat + 1``): as logic between the rounding register
        and the multiplier it feeds it was the processor's critical path (a LUT into a
        MULT18X18D's B input, 7.75 ns routed); :func:`_masked`, not ``Mux(sign, 0, x)``."""
        f = a.fmt.max0()
        if not a.fmt.signed:
            return a
        w = a.fmt.width - 1
        reg = self.dsp_level and any(not _is_const(x) for x in a.raw.flat)

        def fn(x):
            if _is_const(x):
                return _const(max(0, x.value), f)
            v = _fit(_masked(x[:w], ~x[-1]), f)
            if not reg:
                return v
            r = Signal(shape_of(f), name=self._name("max0", ()), reset_less=True)
            self.m.d.sync += r.eq(v)
            return r
        return AVal(_map(fn, a.raw), f, a.lat + int(reg))

    def less(self, a: AVal, raw_threshold: int) -> AVal:
        """``a < raw_threshold`` per element (a flag).  At the DSP-speed level the compare is
        two registered stages of its own (:meth:`_less_staged`, latency ``a.lat + 2``): a flag
        is delayed to its block's output latency anyway, so no block gets longer, and no
        path runs from the compare into the flag's delay line."""
        def fn(x):
            if _is_const(x):
                return _const(int(x.value < raw_threshold), _FLAG)
            return _fit(x < raw_threshold, _FLAG)
        raw = _map(fn, a.raw)
        if not self.dsp_level:
            return AVal(raw, _FLAG, a.lat)
        out = np.empty(raw.shape, dtype=object)
        for idx in np.ndindex(raw.shape):
            e, x = raw[idx], a.raw[idx]
            if _is_const(e):
                out[idx] = e
                continue
            out[idx] = self._less_staged(Value.cast(x), raw_threshold, self._name("lt", idx))
        return AVal(out, _FLAG, a.lat + 2)

    def _less_staged(self, x: Value, t: int, name: str) -> Value:
        """``x < t`` two clocks later, in two registered stages: the halves of ``x`` compared
        with the threshold's (the high half signed when ``x`` is: ``hi < t_hi``, ``hi ==
        t_hi``; the low half unsigned: ``lo < t_lo``), then ``hi_lt | hi_eq & lo_lt``.  A
        compare of all of an 18-bit value against a constant was 3 LUT levels and the
        routing around them (8.8 ns in the seventh stream design)."""
        n = len(x)
        lo_n = n // 2
        lo_max = 1 << lo_n
        # a threshold outside x's range (the answer is constant, but Amaranth's compare of a
        # signal with such a constant is right anyway) or a 1-bit x: the whole compare in the
        # first stage, then the second register
        sh = x.shape()
        lo_lim, hi_lim = (-(1 << (n - 1)), (1 << (n - 1)) - 1) if sh.signed else (0, (1 << n) - 1)
        r = Signal(name=name, reset_less=True)
        if t <= lo_lim or t > hi_lim or lo_n == 0:
            s1 = Signal(name=f"{name}_s1", reset_less=True)
            self.m.d.sync += [s1.eq(x < t), r.eq(s1)]
            return r
        t_hi, t_lo = t >> lo_n, t & (lo_max - 1)       # floor division: t = t_hi * 2^lo_n + t_lo
        hi = x[lo_n:].as_signed() if sh.signed else x[lo_n:]
        lo = x[:lo_n]
        hl = Signal(name=f"{name}_hl", reset_less=True)
        he = Signal(name=f"{name}_he", reset_less=True)
        ll = Signal(name=f"{name}_ll", reset_less=True)
        self.m.d.sync += [hl.eq(hi < t_hi), he.eq(hi == t_hi), ll.eq(lo < t_lo),
                          r.eq(hl | (he & ll))]
        return r

    def any(self, flags: AVal, axis) -> AVal:
        r = np.moveaxis(flags.raw, axis, -1)

        def fn(*xs):
            live = [x for x in xs if not _is_const(x)]
            if any(_is_const(x) and x.value != 0 for x in xs):
                return _const(1, _FLAG)
            if not live:
                return _const(0, _FLAG)
            return Cat(*live).any()
        return AVal(_map(fn, *(r[..., k] for k in range(r.shape[-1]))), _FLAG, flags.lat)

    def or_(self, a: AVal, b: AVal) -> AVal:
        return self._binary(a, b, _FLAG, lambda x, y: x.bool() | y.bool(),
                            lambda x, y: int(x != 0 or y != 0))

    def where(self, mask: np.ndarray, a: AVal) -> AVal:
        """``a`` where the static boolean mask is true, else the constant 0."""
        zero = _const(0, a.fmt)
        mask, raw = np.broadcast_arrays(np.asarray(mask, dtype=bool), a.raw)
        return AVal(_map(lambda k, x: x if k else zero, mask, raw), a.fmt, a.lat)

    def select(self, mask: np.ndarray, a: AVal, b: AVal) -> AVal:
        """``a`` where the static boolean mask is true, else ``b`` (a wiring choice)."""
        if a.fmt != b.fmt:
            raise FormatError(f"select of different formats {a.fmt}, {b.fmt}")
        (a, b), lat = self._aligned(a, b)
        mask, ra, rb = np.broadcast_arrays(np.asarray(mask, dtype=bool), a.raw, b.raw)
        return AVal(_map(lambda k, x, y: x if k else y, mask, ra, rb), a.fmt, lat)

    def const_array(self, raws, fmt: Fmt) -> AVal:
        """An array of constants (no latency)."""
        raws = np.asarray(raws, dtype=np.int64)
        return AVal(_map(lambda r: _const(r, fmt), raws.astype(object)), fmt, 0)

    def value_as(self, v: AVal, fmt: Fmt) -> AVal:
        """The same raw bits in another format of equal width and signedness (a rescaling
        by a power of two: no logic)."""
        if fmt.width != v.fmt.width or fmt.signed != v.fmt.signed:
            raise FormatError(f"cannot reinterpret {v.fmt} as {fmt}")
        return AVal(v.raw, fmt, v.lat)

    def stack(self, vals, axis: int) -> AVal:
        fmts = {v.fmt for v in vals}
        if len(fmts) != 1:
            raise FormatError(f"stacking values of different formats {sorted(map(str, fmts))}")
        vals, lat = self._aligned(*vals)
        shape = np.broadcast_shapes(*(v.raw.shape for v in vals))
        raw = np.stack([np.broadcast_to(v.raw, shape) for v in vals], axis=axis)
        return AVal(raw, vals[0].fmt, lat)

    def take(self, v: AVal, index, axis: int) -> AVal:
        return AVal(np.take(v.raw, index, axis=axis), v.fmt, v.lat)

    def merge_axes(self, v: AVal, start: int, count: int) -> AVal:
        sh = v.raw.shape
        a = start % len(sh)
        new = sh[:a] + (int(np.prod(sh[a:a + count])),) + sh[a + count:]
        return AVal(v.raw.reshape(new), v.fmt, v.lat)

    def split_axis(self, v: AVal, axis: int, dims) -> AVal:
        sh = v.raw.shape
        a = axis % len(sh)
        return AVal(v.raw.reshape(sh[:a] + tuple(dims) + sh[a + 1:]), v.fmt, v.lat)

    def expand(self, v: AVal, k: int, vector: bool = False) -> AVal:
        r = v.raw
        for _ in range(k):
            r = np.expand_dims(r, -2 if vector else -1)
        return AVal(r, v.fmt, v.lat)

    def output(self, a: AVal, name: str) -> AVal:
        return a

    def check_width(self, fmt: Fmt, what: str) -> Fmt:
        return fmt          # Amaranth values have no word limit

    def lookup(self, idx: AVal, table, name: str, level: int = 1) -> AVal:
        """Table read (a ROM, ``amaranth.lib.memory.Memory`` initialised with ``table.raw`` in
        format ``table.fmt``), one read port per element of ``idx`` (unsigned ``table.k`` bits).

        With ``cfg.pipeline >= level`` (default 1) the read port is synchronous: the block RAM's
        own output register, latency ``idx.lat + 1``, which yosys maps to ECP5 EBR (DP16KD); two
        elements share one memory (its two read ports).  Otherwise it is asynchronous (a LUT
        ROM, no latency).  At the DSP-speed level the read data pass two more registers,
        latency ``idx.lat + 3`` (:func:`rtl.ebr.rom`): in the ``ecp5`` style the DP16KD's own
        output register (instantiated, ``REGMODE = OUTREG``), else a flip-flop after the
        read port; then a fabric flip-flop.  An ECP5 DP16KD without its output register
        takes 5.6 ns from the clock to its data, which then has to reach the multiplier the
        value feeds, possibly across the device (the seventh stream design: 8.1 ns into the
        fabric register); with it, the output register straight into a multiplier was still
        7.41 ns (the ninth, routed: block RAM rows and DSP rows lie apart), hence the fabric
        flip-flop between them.  A constant index reads the constant entry."""
        from amaranth.lib.memory import Memory
        sync = self.pipeline >= level
        out_reg = int(sync and self.dsp_level)
        shape = idx.raw.shape
        flat = idx.raw.reshape(-1)
        out = np.empty(flat.shape, dtype=object)
        live = [j for j in range(flat.size) if not _is_const(flat[j])]
        for j in range(flat.size):
            if _is_const(flat[j]):
                out[j] = _const(table.raw[flat[j].value], table.fmt)
        per = 2 if sync else 1
        if out_reg:
            # the DSP-speed level: the block RAM's read latch and its output register
            # (rtl.ebr.rom: instantiated DP16KD with REGMODE = OUTREG in the ecp5 style,
            # else a synchronous read port and a fabric register), then a fabric flip-flop:
            # latency 3
            from .ebr import rom
            if table.fmt.signed:
                raise ValueError(f"{name}: a table of signed entries ({table.fmt}) is not "
                                 f"supported at the DSP-speed level")
            for g in range(0, len(live), per):
                group = live[g:g + per]
                nm = self._name(f"{name}_rom", np.unravel_index(group[0], shape))
                reads = rom(self.m, list(table.raw), table.fmt.width, [flat[j] for j in group],
                            style=self.dsp, enable=self.enable, name=nm)
                for j, r in zip(group, reads):
                    s = Signal(shape_of(table.fmt), name=self._name(name, np.unravel_index(j, shape)),
                               reset_less=True)
                    self.m.d.sync += s.eq(r)            # the fabric flip-flop
                    out[j] = s
            lat = 3 if live else 0
            return AVal(out.reshape(shape), table.fmt, idx.lat + lat)
        for g in range(0, len(live), per):
            group = live[g:g + per]
            mem = Memory(shape=shape_of(table.fmt), depth=table.entries, init=list(table.raw))
            # elaborated with its module; a module built only to read a latency (the probe
            # units of rtl.stream) is silenced as a whole, and its ROMs with it
            mem._MustUse__silence = True
            self.m.submodules[self._name(f"{name}_rom", np.unravel_index(group[0], shape))] = mem
            for j in group:
                rp = mem.read_port(domain="sync" if sync else "comb")
                s = Signal(shape_of(table.fmt), name=self._name(name, np.unravel_index(j, shape)))
                self.m.d.comb += [rp.addr.eq(flat[j]), s.eq(rp.data)]
                if out_reg:
                    q = Signal(shape_of(table.fmt), name=f"{s.name}_q", reset_less=True)
                    self.m.d.sync += q.eq(s)
                    s = q
                out[j] = s
        lat = (1 + out_reg) if (sync and live) else 0
        return AVal(out.reshape(shape), table.fmt, idx.lat + lat)


class _Sum:
    """A pending exact sum at the DSP-speed level: ``const + sum(+-value * 2**shift)`` over
    ``terms`` = ``(value, latency, shift, negate)``, in raw units of its value's format."""

    __slots__ = ("terms", "const")

    def __init__(self, terms=(), const=0):
        self.terms = tuple(terms)
        self.const = int(const)

    def shifted(self, k: int) -> "_Sum":
        if not k:
            return self
        return _Sum([(e, l, s + k, n) for e, l, s, n in self.terms], self.const << k)

    def negated(self) -> "_Sum":
        return _Sum([(e, l, s, not n) for e, l, s, n in self.terms], -self.const)

    def plus(self, other: "_Sum") -> "_Sum":
        return _Sum(self.terms + other.terms, self.const + other.const)


def _bits(v: int) -> int:
    return (-v - 1).bit_length() if v < 0 else v.bit_length()


def _shape_for(lo: int, hi: int):
    """The narrowest Amaranth shape holding every integer of ``[lo, hi]``."""
    if lo < 0:
        return signed(max(_bits(lo), _bits(hi)) + 1)
    return unsigned(max(1, hi.bit_length()))


def _range(e: Value):
    if _is_const(e):
        return e.value, e.value
    sh = e.shape()
    if sh.signed:
        return -(1 << (sh.width - 1)), (1 << (sh.width - 1)) - 1
    return 0, (1 << sh.width) - 1


def _masked(v: Value, keep: Value) -> Value:
    """``v`` (as unsigned bits) where the one bit ``keep`` is 1, else 0: an AND with ``keep``
    replicated, one LUT in front of each bit.  Not ``Mux(keep, v, 0)``: feeding a register,
    yosys makes that mux a synchronous reset, one LUT driving the LSR of all the register's
    slices (``tests/test_synth.py::test_product_corrections_synthesise_without_a_logic_reset``)."""
    return v.as_unsigned() & keep.replicate(len(v))


def _fit_shape(e: Value, shape) -> Value:
    """``e`` as exactly ``shape`` (as :func:`_fit`)."""
    return _fit(e, Fmt(shape.signed, shape.width, 0))


def _tight(e: Value) -> Value:
    """A constant in its narrowest shape (so it fits a multiplier port when it can)."""
    if _is_const(e):
        return Const(e.value, _shape_for(e.value, e.value))
    return e


def _slice_hi(x: Value, k: int) -> Value:
    """``x >> k`` (arithmetic for signed ``x``) as a value of width ``len(x) - k``."""
    if _is_const(x):
        return _tight(Const(x.value >> k, _shape_for(x.value >> k, x.value >> k)))
    h = x[k:]
    return h.as_signed() if x.shape().signed else h.as_unsigned()


def _saturate_bits(e: Value, dst: Fmt, over: bool, under: bool) -> Value:
    """``e`` clipped to ``dst``'s range from its overflow bits: for a signed ``dst`` of width
    W, the bits from W-1 up must all equal the sign; for an unsigned one, the bits from W up
    must be 0 (and the sign clear).  Exact for any width of ``e`` holding its value."""
    sh = e.shape()
    n, w = sh.width, dst.width
    ov = un = None
    if dst.signed:
        if sh.signed and n > w:
            top = e[w - 1:]
            ov, un = ~e[-1] & top.any(), e[-1] & ~top.all()
        elif not sh.signed and n >= w:
            ov = e[w - 1:].any()
    else:
        if sh.signed:
            un = e[-1]
            if n - 1 > w:
                ov = ~e[-1] & e[w:n - 1].any()
        elif n > w:
            ov = e[w:].any()
    r = _fit(e, dst)
    if under and un is not None:
        r = _fit(Mux(un, dst.min_raw, r), dst)
    if over and ov is not None:
        r = _fit(Mux(ov, dst.max_raw, r), dst)
    return r


def _obj0(x) -> np.ndarray:
    """A 0-d object array holding ``x`` (never unpacked as a sequence)."""
    a = np.empty((), dtype=object)
    a[()] = x
    return a

