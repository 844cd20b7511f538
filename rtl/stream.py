"""The streaming, folded shading processor (DESIGN §3 "Buildable processor").

:class:`StreamProcessor` computes exactly what :func:`model.blocks.processor` computes (the
same :mod:`rtl.blocks` units, so the same raw integers for every ``row_units``), with
``units = min(cfg.row_units, 3w + 4)`` basic-block units time-shared over the ``3w + 4``
basic-block evaluations of a triangle, one dichotomy unit, a bank of ``P`` shade units and,
when the configuration forms shading inputs once per triangle (``shade_frac != 0``: L, H
rounded into ``shade``; ``shade_products = triangle``: the ``I_l k`` products), one
:class:`rtl.units.ShadeInputs` unit, by the static modulo schedule of :mod:`model.schedule`.

Multipliers at the DSP-speed level (``cfg.pipeline == 4``) are built in the processor's
``dsp`` style; in the ``ecp5`` style (instantiated MULT18X18D) each instance's ``CE0`` is tied
high: nothing stalls (below).

Ports (``amaranth.lib.stream`` valid/ready streams; payloads are ``amaranth.lib.data``
layouts, so the packing rule is the port type: fields at increasing offsets in the order
listed, array element ``k`` at ``[k*W, (k+1)*W)``, signed elements two's complement):

- ``i_tri`` (in): one triangle per beat, :meth:`StreamProcessor.in_layout`: ``na``, ``nb``,
  ``nc``, ``l``, ``h`` (3 x ``normal``, ``[x, y, z]``), ``il``, ``ka``, ``kd``, ``ks``
  (``light``): the raw inputs of :func:`model.api.quantise_inputs`.
- ``o_row`` (out): one beat per texture row ``j = 0 .. S-1`` of each triangle, in order,
  :meth:`StreamProcessor.out_layout`: ``normals`` (S x 3 ``normal``, ``[i][xyz]``),
  ``diffuse``, ``specular`` (S x ``out``, ``[i]``), ``valid`` (S bits, bit ``i`` = lattice point
  ``(i, j)`` inside the triangle; outside points are 0 in every field), ``row`` (= j), ``first``
  (j = 0), ``last`` (j = S-1), ``flag`` (the whole triangle's out-of-range flag, on every beat).

Protocol: ``i_tri.ready`` is high for one clock every ``II`` clocks (the start of a triangle
slot) when the output FIFO has room for the slot's ``S`` beats beyond those of every triangle
in flight (credits: ``S`` reserved when a triangle is taken, one returned by every output
handshake, seen by the input's ``ready`` ``model.schedule.CREDIT_DELAY + 1`` clocks later;
the FIFO, in block RAM, holds :attr:`StreamProcessor.fifo_depth` beats), whatever
``i_tri.valid``; a triangle is taken when both are high.  A slot whose input is not valid (or
that has no room) is a bubble: it produces no beats.  **Nothing stalls**: the pipeline, its
multipliers included, advances in every clock (no clock enable reaches it), and backpressure
on ``o_row`` only withholds credits, so nothing is lost, duplicated or reordered.  With the
output never stalled and the input always valid a triangle is taken every :attr:`ii` clocks
and its first beat is valid :attr:`latency` clocks after it was taken; its ``S`` beats follow
at the schedule's clocks (``schedule.push`` + ``model.schedule.OUTPUT_DELAY``; consecutive for
``P`` = S).
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from amaranth.hdl import (Cat, ClockDomain, Const, Module, Mux, ResetSignal, Signal, Value, signed,
                          unsigned)
from amaranth.lib import data, stream, wiring
from amaranth.lib.memory import Memory
from amaranth.lib.wiring import In, Out

from ..model import schedule as ms
from ..model.config import Config
from ..model.lattice import lattice_map

from . import dsp as _dsp
from .ebr import WORD, fifo_ram, words as ram_words
from .units import BasicBlock, Dichotomy, Shade, ShadeInputs

__all__ = ["StreamProcessor", "BeatFIFO", "LANE", "LUTRAM_DEPTH", "nbuf_stages", "output_stages", "in_layout",
           "out_layout", "SLICE", "StreamRun",
           "simulate", "pack_inputs", "unpack_beat", "expected_beats"]

#: bits per mux slice and per clock-enable group (:func:`StreamProcessor._elaborate_core`): each
#: has its own copy of the slot counter (in the main job's synthesis no select or enable net
#: has as many as the reset's 908 sinks)
SLICE = 16

#: values per first-stage multiplexer of a unit input at the DSP-speed level
#: (:func:`StreamProcessor._elaborate_core` ``pselect``): an 8:1 mux is one slice's LUT4s with
#: its PFUMX and L6MUX21, the most one register-to-register stage holds
GROUP = 8


def input_stages(cfg: Config) -> int:
    """Registers between a unit input's sources and the unit at ``cfg.pipeline`` (counted in
    the schedule's unit latencies): 2 at the DSP-speed level (a registered 8:1 first-stage
    multiplexer, then a registered multiplexer over the groups, :data:`GROUP`), else 0 (the
    multiplexer is combinational)."""
    return 2 if cfg.pipeline >= 4 else 0


def nbuf_stages(cfg: Config) -> int:
    """Clocks the normal buffers add between a row evaluation's readable result and the shade
    chunk that reads it (the schedule's ``lat["nbuf"]``, absent when 0): 3 at the DSP-speed
    level, where each buffer's write (enable, address, data) is registered (1) and each read
    takes 2 from its registered address: the LUT RAM's output register, then the multiplexer
    over the buffer's memories of :data:`LUTRAM_DEPTH` entries into a second register; so no
    path runs from a basic block's output through a multiplexer into a LUT RAM, from an
    address register through a decoder into a LUT RAM's write enable, or from a LUT RAM
    through a multiplexer into a register; else 0 (write and asynchronous reads in the
    clocks the schedule names)."""
    return 3 if cfg.pipeline >= 4 else 0


def output_stages(cfg: Config) -> int:
    """Registers between a shade unit's results and the captures of the texture row's points
    (counted in the schedule's shade latency, like :func:`input_stages`): 1 at the DSP-speed
    level (the shade bank's results cross the device to the captures of every point it
    serves; the register splits that route), else 0."""
    return 1 if cfg.pipeline >= 4 else 0


def _register_chain(sync, v, n: int, name: str):
    """``v`` through ``n`` reset-less registers ``<name>0`` .. ``<name>{n-1}`` added to the
    domain ``sync`` (e.g. ``module.d.sync``); the last register, or ``v`` itself for ``n = 0``."""
    v = Value.cast(v)
    for k in range(n):
        q = Signal(len(v), name=f"{name}{k}", reset_less=True)
        sync += q.eq(v)
        v = q
    return v


def _shape(fmt):
    return signed(fmt.width) if fmt.signed else unsigned(fmt.width)


def in_layout(cfg: Config) -> data.StructLayout:
    """Input beat: the triangle and its light, raw words in ``normal`` / ``light``."""
    f = cfg.derived.formats
    vec = data.ArrayLayout(_shape(f["normal"]), 3)
    lt = _shape(f["light"])
    return data.StructLayout({"na": vec, "nb": vec, "nc": vec, "l": vec, "h": vec,
                              "il": lt, "ka": lt, "kd": lt, "ks": lt})


def out_layout(cfg: Config) -> data.StructLayout:
    """Output beat: one texture row (see the module docstring)."""
    f = cfg.derived.formats
    S = cfg.S
    return data.StructLayout({
        "normals": data.ArrayLayout(data.ArrayLayout(_shape(f["normal"]), 3), S),
        "diffuse": data.ArrayLayout(_shape(f["out"]), S),
        "specular": data.ArrayLayout(_shape(f["out"]), S),
        "valid": unsigned(S), "row": unsigned(max(1, (S - 1).bit_length())),
        "first": unsigned(1), "last": unsigned(1), "flag": unsigned(1)})


def _count_mod(c, n: int):
    """The next value of a counter ``c`` modulo ``n``: ``c + 1``, and 0 after ``n - 1``, as
    ``(c + 1) & ~wrap`` rather than ``Mux(wrap, 0, c + 1)``: yosys (0.23 ``synth_ecp5``) turns
    the multiplexer to a constant into a synchronous reset whose net is the wrap compare, one
    per counter bit (0.71: one per counter), so every bit was a flip-flop with a control set
    of its own (2,785 of the main job's 46,078 flip-flops alone in their slice half, and
    HeAP placement iterations 5-12 x slower); the mask keeps the flip-flops plain."""
    wrap = c == n - 1
    return (c + 1)[:len(c)] & ~wrap.replicate(len(c))


def _distinct(table: list):
    """``(distinct, index)``: the table's distinct values (by identity, in order of first
    appearance) and, per entry, the place of its value among them."""
    distinct, where = [], {}
    for v in table:
        if id(v) not in where:
            where[id(v)] = len(distinct)
            distinct.append(v)
    return distinct, [where[id(v)] for v in table]


def _mux_tree(values: list, sel):
    """``values[sel]`` (``len(values) == 2 ** len(sel)``) as a binary tree of 2:1 muxes on the
    bits of ``sel``, highest bit first; equal subtrees (the same objects, by identity) are
    built once, and a subtree of one value is that value."""
    memo = {}

    def build(lo, size, bit):
        key = tuple(id(v) for v in values[lo:lo + size])
        if len(set(key)) == 1:
            return values[lo]
        if key not in memo:
            half = size // 2
            memo[key] = Mux(sel[bit], build(lo + half, half, bit - 1), build(lo, half, bit - 1))
        return memo[key]
    return build(0, len(values), len(sel) - 1)

#: bits per lane of the output FIFO (:class:`BeatFIFO`): four 36-bit words of an ECP5 DP16KD
#: in its 512 x 36 mode, so a lane is four block RAMs with its own registers and pointers
LANE = 144

#: entries of one ECP5 LUT RAM (DPR16X4): the normal buffers' memories at the DSP-speed level
#: are built from memories this deep (:meth:`StreamProcessor._normal_buffers`)
LUTRAM_DEPTH = 16


class _FIFOLane(wiring.Component):
    """One lane of :class:`BeatFIFO`: ``width`` bits of every entry in a memory of its own
    (:func:`rtl.ebr.fifo_ram`), with its own input register, pointers, skid register and the
    flags of its two read stages and its skid register (see :class:`BeatFIFO`)."""

    def __init__(self, *, width: int, depth: int, style: str = "behavioural"):
        self.width, self.depth, self.style = width, depth, style
        super().__init__({"w_en": In(1), "w_data": In(width), "r_data": Out(width),
                          "r_rdy": Out(1), "r_en": In(1)})

    def elaborate(self, platform):
        m = Module()
        D = self.depth
        # the lane's own copy of the reset, a clock late: it clears the lane's registers and
        # masks r_rdy while it is high (the domain's reset net then reaches one flip-flop per
        # lane, not the ~28 control registers of each of the lanes spread over the EBR rows)
        rst = Signal(name="rst_q", reset_less=True)
        m.d.sync += rst.eq(ResetSignal())
        we = Signal(name="we_q", reset_less=True)       # the input register's enable
        wd = Signal(self.width, name="wd_q", reset_less=True)
        wa = Signal(range(D), name="w_addr", reset_less=True)
        ra = Signal(range(D), name="r_addr", reset_less=True)
        avail = Signal(range(D + 1), name="avail", reset_less=True)  # in memory, not read out
        nonempty = Signal(name="nonempty", reset_less=True)          # avail != 0, a register
        pre = Signal(name="pre", reset_less=True)                    # the read latch holds one
        rdy = Signal(name="rdy", reset_less=True)          # the output register holds one
        # the skid register holds one: a flag per block-RAM word (rtl.ebr.words), all equal,
        # each selecting its own word's multiplexers (a lane's RAMs may sit rows apart: one
        # flag for the lane was 78 tiles from some of its 144 multiplexers, routed).  Each
        # copy's next value reads the copy itself, so no two have equal inputs (yosys keeps
        # them)
        words = ram_words(self.width)
        sks = [Signal(name=f"skid{j}", reset_less=True) for j in range(len(words))]
        sk = sks[0]
        skd = Signal(self.width, name="skid_q", reset_less=True)
        load, take, fetch = Signal(name="load"), Signal(name="take"), Signal(name="fetch")

        def inc(a):
            return Mux(a == D - 1, 0, a + 1) if D & (D - 1) else (a + 1)[:len(a)]
        m.d.sync += [we.eq(self.w_en), wd.eq(self.w_data)]
        # take: the output register is free or the skid register is (its entry moves on:
        # to the consumer or, if it does not take it, into the skid register; it loads the
        # latch's entry); load: the latch is free or its entry moves on (it loads entry ra);
        # fetch: and the memory has one.  None of them sees the consumer's r_en: it reaches
        # the skid flag alone
        m.d.comb += [take.eq(~rdy | ~sk), load.eq(~pre | take), fetch.eq(load & nonempty)]
        ram = fifo_ram(m, width=self.width, depth=D, w_en=we, w_addr=wa, w_data=wd,
                       r_en1=load, r_addr=ra, r_en2=take, style=self.style, name="mem")
        # the skid register: it loads the output register's entry while it is empty and
        # keeps it (sk) when that entry moved on in a clock the consumer did not take it
        for skj, (lo, hi) in zip(sks, words):
            with m.If(~skj):
                m.d.sync += skd[lo:hi].eq(ram[lo:hi])
            m.d.sync += skj.eq(~self.r_en & (skj | rdy))
            m.d.comb += self.r_data[lo:hi].eq(Mux(skj, skd[lo:hi], ram[lo:hi]))
        # the four outcomes of (write, fetch) formed from the registers alone; the handshake
        # only chooses among them (no carry chain after it)
        m.d.sync += [avail.eq(Mux(fetch, Mux(we, avail, avail - 1), Mux(we, avail + 1, avail))),
                     nonempty.eq(we | Mux(fetch, avail != 1, nonempty))]
        with m.If(we):
            m.d.sync += wa.eq(inc(wa))
        with m.If(fetch):
            m.d.sync += ra.eq(inc(ra))
        with m.If(load):
            m.d.sync += pre.eq(nonempty)
        with m.If(take):
            m.d.sync += rdy.eq(pre)
        with m.If(rst):                                 # last: it overrides the above
            m.d.sync += [we.eq(0), wa.eq(0), ra.eq(0), avail.eq(0), nonempty.eq(0), pre.eq(0),
                         rdy.eq(0)] + [skj.eq(0) for skj in sks]
        m.d.comb += self.r_rdy.eq((rdy | sk) & ~rst)
        return m


class BeatFIFO(wiring.Component):
    """The output FIFO: ``depth`` entries of ``width`` bits in block RAM, in lanes of at most
    ``lane`` bits (:data:`LANE`), each lane a :class:`_FIFOLane`: its own memory, an input
    register (``w_en``, ``w_data``), write and read pointers, a fill count and the presented
    entry's flag.  All lanes see the same ``w_en`` / ``r_en`` and so hold the same entries;
    ``r_rdy`` is lane 0's.  Every lane's memory enables and addresses come from registers of
    its own, placed beside its four block RAMs: with one set of registers for the main job's
    34 DP16KD the routed design's critical path was the write-enable register's net to a block
    RAM across the device (11.9 ns of routing, 136 sinks).  Each lane's memory
    (:func:`rtl.ebr.fifo_ram`) is read in two stages, the RAM's read latch and its output
    register (``style`` ``ecp5``: instantiated DP16KD with ``REGMODE = OUTREG``; else a
    synchronous read port and a register), each enabled on its own: the block RAM's
    clock-to-data (5.6 ns) no longer ends at the consumer's register (the seventh design's 688
    endpoints at 9.1 ns).  The read is *not* transparent and needs no collision bypass (no
    read meets a write of its own entry, below), so synthesis maps the behavioural form to
    the RAM's own read enable.  Amaranth's ``SyncFIFOBuffered`` (and a memory without
    ``no_rw_check``) get a register and a multiplexer per bit for the read-write collision:
    2,469 FF + 1,270 LUT4 beside the 34 DP16KD for the main job's 256 x 1,217 bits (yosys 0.23
    ``synth_ecp5``).

    Ports (``SyncFIFO`` names): ``w_en``, ``w_data`` in; ``r_data``, ``r_rdy`` (an entry is
    presented), ``r_en`` (the consumer takes it when ``r_rdy`` is high) out/in.  An entry
    written in clock ``t`` (``w_en`` high; registered, then written into the memory in
    ``t + 1``) is presented from clock ``t + 4`` on (:data:`LATENCY`: read into the latch in
    ``t + 2``, moved to the output register in ``t + 3``) when the FIFO was empty; entries
    leave in write order.  After the output register each lane has a skid register: the
    presented entry (``r_data``) is the skid register's while it holds one, else the output
    register's.  The output register loads the latch's entry whenever it is free or the skid
    register is (its entry then moves on: to the consumer if ``r_en`` is high, else into the
    skid register); the latch loads entry ``ra`` whenever it is free or its entry moves on, so
    at full rate an entry leaves every clock, straight from the output register.  ``r_en``
    reaches only the skid flags (one LUT and one flip-flop per block-RAM word of a lane, each
    flag selecting its own word's multiplexers; all of a lane's flags are equal): no block-RAM
    enable, pointer or count waits for the consumer, so ``r_en`` may come from the consumer's
    logic across the device (the fourteenth design's 21 of 22 endpoints over 6.45 ns were
    ``ready`` into every lane's enables).  Only entries written in an earlier clock are read,
    so a read never meets a write of its own entry.  Holds ``depth`` entries in the memory
    plus one in the latch, one in the output register and one in the skid register (and one
    in the input register); writing into a full memory overwrites the oldest entry (the
    processor's credits never do).  A reset clears the pointers, the counts, the stage flags
    and the input register's enable through each lane's registered copy of it, one clock
    later: in the clock after a reset clock ``r_rdy`` is low and a write is dropped (the
    processor writes nothing then: its own registers were cleared in the reset clock), from
    the clock after that the FIFO is empty."""

    LATENCY = 4

    def __init__(self, *, width: int, depth: int, lane: int = LANE, style: str = "behavioural"):
        if depth < 1:
            raise ValueError(f"BeatFIFO depth must be >= 1, not {depth}")
        if lane < 1:
            raise ValueError(f"BeatFIFO lane must be >= 1 bit, not {lane}")
        self.width, self.depth, self.lane = width, depth, lane
        self.style = _dsp.check_style(style)
        super().__init__({"w_en": In(1), "w_data": In(width), "r_data": Out(width),
                          "r_rdy": Out(1), "r_en": In(1)})

    @property
    def lanes(self) -> list:
        """``[(lo, hi), ...]``: the bits of each lane."""
        return [(lo, min(self.width, lo + self.lane)) for lo in range(0, self.width, self.lane)]

    def elaborate(self, platform):
        m = Module()
        out = []
        for k, (lo, hi) in enumerate(self.lanes):
            ln = _FIFOLane(width=hi - lo, depth=self.depth, style=self.style)
            m.submodules[f"lane{k}"] = ln
            m.d.comb += [ln.w_en.eq(self.w_en), ln.w_data.eq(self.w_data[lo:hi]),
                         ln.r_en.eq(self.r_en)]
            out.append(ln.r_data)
            if k == 0:
                m.d.comb += self.r_rdy.eq(ln.r_rdy)
        m.d.comb += self.r_data.eq(Cat(*out))
        return m


class StreamProcessor(wiring.Component):
    """The folded processor with stream ports; ``cfg.row_units`` basic-block units.

    Every shading option of the configuration is supported: with ``shade_frac != 0`` or
    ``shade_products = triangle`` one :class:`rtl.units.ShadeInputs` unit forms the
    per-triangle shading inputs (L, H rounded into ``shade``; the ``I_l k`` products) once per
    triangle, issued at the schedule's ``shade_in`` clock; its stored results drive the shade
    units' ``i_l``/``i_h``/``i_ila``/``i_ild``/``i_ils`` ports.

    ``dsp``: the multiplier style of the units at the DSP-speed level (``rtl.dsp.STYLES``;
    default the :func:`rtl.dsp.dsp_style` in force when the processor is constructed; the
    units are built at elaboration under it).  Nothing stalls: with ``ecp5`` every
    MULT18X18D's clock enable ``CE0`` is tied high.

    ``schedule`` (for tests only): a :class:`model.schedule.Schedule` to build instead of
    :func:`model.schedule.from_config`'s; it is checked (:func:`model.schedule.check`) unless
    ``unchecked=True``, which builds even a wrong schedule (to show that the simulation
    catches it).  ``fifo_depth``: the output FIFO's entries (default
    :func:`model.schedule.fifo_depth`, full rate; any depth >= ``S`` is safe, a smaller one
    only slower).  ``credits=False`` (for tests only) drops the credit check, so a FIFO that
    fills loses beats (to show that the simulation catches it).
    """

    #: the block descriptor's class attributes (see rtl.component._Block)
    ARCHS = ("cheb",)
    ITEM = "triangle"
    UNIT = False
    SUB_UNITS = ()
    #: valid/ready stream ports (not one item per clock): simulated by :func:`simulate`
    STREAM = True

    @classmethod
    def applies(cls, cfg: Config) -> bool:
        """Whether the block exists for ``cfg`` (the descriptor's rule: its arch)."""
        return cfg.arch in cls.ARCHS

    @classmethod
    def default(cls, cfg: Config):
        """The block with its default arguments (what ``chebyshade verilog --block
        stream_processor`` builds): the schedule of ``cfg.row_units``."""
        return cls(cfg=cfg)

    def __init__(self, *, cfg: Config, schedule=None, unchecked: bool = False,
                 dsp: str | None = None, fifo_depth: int | None = None, credits: bool = True):
        if not isinstance(cfg, Config):
            self._MustUse__silence = True
            raise TypeError(f"cfg must be a model.Config, not {cfg!r}")
        if cfg.arch != "cheb":
            self._MustUse__silence = True
            raise ValueError(f"StreamProcessor needs arch 'cheb'; configuration {cfg.name!r} has "
                             f"arch {cfg.arch!r}")
        try:
            self._dsp = _dsp.check_style(dsp or _dsp.current_style())
        except ValueError:
            self._MustUse__silence = True
            raise
        self._cfg = cfg
        bb, di, sh = BasicBlock(cfg=cfg), Dichotomy(cfg=cfg), Shade(cfg=cfg)
        units = [bb, di, sh]
        # the schedule's latencies count each unit's input registers (input_stages)
        ins = input_stages(cfg)
        self._lat = {"dich": di.latency + ins, "bb": bb.latency + ins,
                     "shade": sh.latency + ins + output_stages(cfg)}
        if ms.has_shade_inputs(cfg):
            si = ShadeInputs(cfg=cfg)
            units.append(si)
            self._lat["shade_in"] = si.latency + ins
        if nbuf_stages(cfg):
            self._lat["nbuf"] = nbuf_stages(cfg)
        for u in units:
            u._MustUse__silence = True       # built to read latencies; the units come later
        if schedule is None:
            schedule = ms.from_config(cfg, self._lat)
        else:
            if schedule.w != cfg.w or schedule.lat != self._lat:
                self._MustUse__silence = True
                raise ValueError(f"schedule for w={schedule.w}, latencies {schedule.lat} does not "
                                 f"fit configuration w={cfg.w}, unit latencies {self._lat}")
            if not unchecked:
                ms.check(schedule)
        self._sched = schedule
        depth = ms.fifo_depth(schedule) if fifo_depth is None else fifo_depth
        if not isinstance(depth, int) or depth < cfg.S:
            self._MustUse__silence = True
            raise ValueError(f"fifo_depth must be an integer >= S = {cfg.S} (one triangle's "
                             f"beats), not {fifo_depth!r}")
        self._fifo_depth = depth
        self._credits = bool(credits)
        super().__init__({"i_tri": In(stream.Signature(in_layout(cfg))),
                          "o_row": Out(stream.Signature(out_layout(cfg)))})

    @property
    def cfg(self) -> Config:
        return self._cfg

    @property
    def schedule(self) -> ms.Schedule:
        return self._sched

    @property
    def ii(self) -> int:
        """Initiation interval: clocks per triangle."""
        return self._sched.II

    @property
    def latency(self) -> int:
        """Clocks from a triangle's input handshake to its first beat's ``o_row.valid`` (output
        never stalled)."""
        return self._sched.latency

    @property
    def fifo_depth(self) -> int:
        """Entries of the output FIFO (block RAM), the credits a triangle is accepted against
        (default :func:`model.schedule.fifo_depth`: enough for full rate)."""
        return self._fifo_depth

    @property
    def unit_latency(self) -> dict:
        """``{"dich", "bb", "shade"[, "shade_in"]: clocks}``: the units' latencies as the
        schedule counts them, from the clock a unit input's sources are sampled (the unit's own
        latency plus its :func:`input_stages` input registers)."""
        return dict(self._lat)

    @property
    def dsp(self) -> str:
        """The multiplier style the units are built in (``rtl.dsp.STYLES``)."""
        return self._dsp

    def protocol(self) -> dict:
        """The stream protocol as plain data (for the JSON sidecar): Verilog port names, the
        fields of each payload with their bit offsets and element formats, beat order,
        first/last, II, latency, the clock offset of every beat, and the stall rule."""
        cfg, s = self._cfg, self._sched
        S = cfg.S
        f = cfg.derived.formats
        _, _, _, valid = lattice_map(cfg.w)

        def fmt(name):
            x = f[name]
            return {"format": name, "signed": x.signed, "int_bits": x.int_bits,
                    "frac_bits": x.frac_bits, "width": x.width}

        def fields(layout, table):
            out = []
            for name, fld in layout:
                fmt_name, dims, doc = table[name]
                width = data.Layout.cast(fld.shape).size if isinstance(fld.shape, data.Layout) \
                    else fld.shape.width
                e = {"name": name, "offset": fld.offset, "width": width, "doc": doc}
                if fmt_name is not None:
                    count = int(np.prod([n for _, n in dims])) if dims else 1
                    e.update({"element": fmt(fmt_name), "count": count,
                              "dims": [{"name": d, "size": n} for d, n in dims],
                              "order": "".join(f"[{d}]" for d, _ in dims)})
                    if count * e["element"]["width"] != width:
                        raise AssertionError(f"field {name}: {count} elements != {width} bits")
                else:
                    e["element"] = {"signed": False, "width": width}
                out.append(e)
            return out

        xyz = (("xyz", 3),)
        tin = {"na": ("normal", xyz, "vertex normal A (lattice point i=0, j=0)"),
               "nb": ("normal", xyz, f"vertex normal B (i={S - 1}, j=0)"),
               "nc": ("normal", xyz, f"vertex normal C (i=0, j={S - 1})"),
               "l": ("normal", xyz, "unit vector towards the light L"),
               "h": ("normal", xyz, "unit half-way vector H"),
               "il": ("light", (), "light intensity I_l in [0, 1]"),
               "ka": ("light", (), "ambient coefficient k_a"),
               "kd": ("light", (), "diffuse coefficient k_d"),
               "ks": ("light", (), "specular coefficient k_s")}
        tout = {"normals": ("normal", (("i", S), ("xyz", 3)),
                            "normals of texture row j, i along A->B (0 outside the triangle)"),
                "diffuse": ("out", (("i", S),), "I_l (k_a + k_d max(0, N.L)), saturated"),
                "specular": ("out", (("i", S),), f"I_l k_s max(0, N.H)^{cfg.spec_exp}, saturated"),
                "valid": (None, (), "bit i = 1: lattice point (i, j) is inside the triangle"),
                "row": (None, (), "texture row index j"),
                "first": (None, (), "1 on the beat of row 0 (first beat of a triangle)"),
                "last": (None, (), f"1 on the beat of row {S - 1} (last beat of a triangle)"),
                "flag": (None, (), "the triangle's out-of-range flag (some edge or row wider "
                                   "than theta_max), the same on all its beats")}
        return {
            "kind": "valid/ready streams (amaranth.lib.stream)",
            "handshake": "a beat moves on a rising clock edge where its stream's valid and "
                         "ready are both 1; a source holds valid and payload until then",
            "input": {"stream": "i_tri", "payload": "i_tri__payload", "valid": "i_tri__valid",
                      "ready": "i_tri__ready", "beat": "one triangle",
                      "width": in_layout(cfg).size, "fields": fields(in_layout(cfg), tin),
                      "ready_rule": f"i_tri__ready is 1 in the first clock of a triangle "
                                    f"slot (one clock in every {s.II}) when the output FIFO "
                                    f"has room for {S} more beats beyond those of every "
                                    f"triangle in flight, independent of i_tri__valid; at "
                                    f"full rate (o_row__ready always 1) in every slot; a slot "
                                    f"without a taken input is a bubble (no beats)"},
            "output": {"stream": "o_row", "payload": "o_row__payload", "valid": "o_row__valid",
                       "ready": "o_row__ready", "beat": "one texture row",
                       "beats_per_triangle": S, "width": out_layout(cfg).size,
                       "fields": fields(out_layout(cfg), tout),
                       "order": f"per triangle, in input order: rows j = 0 .. {S - 1}; first "
                                f"on j = 0, last on j = {S - 1}",
                       "valid_mask": [sum(1 << i for i in range(S) if valid[j, i])
                                      for j in range(S)]},
            "initiation_interval": s.II,
            "latency": s.latency,
            "latency_doc": "clocks from a triangle's input handshake to its first beat's "
                           "o_row__valid, when the output is never stalled",
            "beat_offsets": [p + ms.OUTPUT_DELAY for p in s.push],
            "beat_offsets_doc": "clock of beat j relative to the input handshake at full rate",
            "fifo_depth": self._fifo_depth,
            "backpressure": f"the pipeline never stalls; the output has a "
                            f"{self._fifo_depth}-entry FIFO and a triangle is taken only when "
                            f"it has room for all the beats of the triangles in flight and its "
                            f"own ({S} credits reserved on the input handshake, one returned "
                            f"to the count the input's ready reads {ms.CREDIT_DELAY + 1} clocks "
                            f"after each output handshake): o_row__ready held low delays the input, "
                            f"nothing is lost, duplicated or reordered; o_row__valid and "
                            f"o_row__payload come from registers (no combinational path from "
                            f"o_row__ready), and o_row__ready reaches one flip-flop per FIFO "
                            f"block-RAM word ({WORD} bits) and the credit counter's handshake "
                            f"register",
            "packing": "payload fields at [offset, offset + width); array element k "
                       "(row-major over dims) at [offset + k*W, offset + (k+1)*W); signed "
                       "elements two's complement; value = raw / 2**frac_bits",
            "units": {"row_units": s.row_units, "basic_block_units": s.units,
                      "dichotomy_units": ms.DICH_UNITS, "shade_units": s.shade_units,
                      "shade_input_units": int(s.shade_in is not None),
                      "unit_latency": dict(self._lat)},
            "schedule": s.to_json(),
        }

    # --- hardware -------------------------------------------------------------------------
    def elaborate(self, platform):
        m = Module()
        core = Module()
        m.submodules.core = core
        fifo = BeatFIFO(width=out_layout(self._cfg).size, depth=self._fifo_depth, style=self._dsp)
        m.submodules.fifo = fifo
        # the units are built here, in the processor's multiplier style; nothing stalls, so
        # every instantiated multiplier's clock enable is tied high
        with _dsp.dsp_style(self._dsp):
            self._elaborate_core(m, core, fifo)
        return m

    def _elaborate_core(self, m, core, fifo):
        cfg, s = self._cfg, self._sched
        II, S, w = s.II, cfg.S, cfg.w
        Ld, Lb, Ls = self._lat["dich"], self._lat["bb"], self._lat["shade"]
        dich_src, col_src, row_src = ms.evaluations(w)
        pts = ms.row_points(w)
        fn = cfg.derived.formats["normal"]
        W = fn.width
        VW = 3 * W

        # the slot clock and every copy of it count from configuration, reset or not (no
        # reset net reaches them: they agree in every clock because they all start at their
        # initial values and count alike); a reset clears what is in flight (the valid bits,
        # the credits, the FIFO), and the next slot start takes a triangle
        phase = Signal(range(II), name="phase", reset_less=True)
        # slot start (phase == 0) as a register: one flip-flop instead of a compare
        at0 = Signal(init=1, name="slot_start", reset_less=True)
        core.d.sync += [phase.eq(_count_mod(phase, II)), at0.eq(phase == II - 1)]

        def at(t):
            return at0 if t % II == 0 else phase == (t % II)

        phase_bits = max(1, (II - 1).bit_length())
        #: every free-running copy of the slot clock (see :func:`counter`), for reports/tests
        self.slot_counters = counters = []

        def counter(mod, name):
            """A free-running copy of the slot clock ``tau mod II`` of its own (0 after reset,
            like ``phase``), in module ``mod``.  Every group of at most :data:`SLICE` mux or
            enable bits counts with its own copy: one shared counter drove 4,600-6,800
            select inputs per bit at R = 1 and the routes of that fan-out set the clock.
            The copies count themselves (each one's next value is a function of its own
            bits), so synthesis cannot merge them as it merges registers with equal inputs."""
            c = Signal(range(II), name=f"ph_{name}", reset_less=True)
            mod.d.sync += c.eq(_count_mod(c, II))
            counters.append(c)
            return c

        def phase_mux(table, ph):
            """The value ``table[ph]`` (``len(table) == II``) as a binary tree of 2:1 muxes
            on the bits of the slot counter ``ph``, highest bit first, equal subtrees (the
            same objects) built once: fewer cells than the ``Switch``'s parallel-case mux (a
            25-way 54-bit mux, yosys synth_ecp5: 2,330 LUT4 + 871 PFUMX + 541 L6MUX21
            against 3,723 + 1,758 + 1,076, i.e. -37 % LUT4 and about -50 % of the wide-mux
            cells)."""
            full = list(table) + [table[0]] * ((1 << phase_bits) - len(table))
            return _mux_tree(full, ph[:phase_bits])

        def extend(v, n):
            """``v`` as ``n`` bits, extended by its own signedness (what ``target.eq(Mux(...))``
            does to each operand of the original one-piece mux)."""
            v = Value.cast(v)
            if len(v) >= n:
                return v[:n]
            pad = v[-1].replicate(n - len(v)) if v.shape().signed and len(v) else \
                Const(0, n - len(v))
            return Cat(v, pad)

        def select(table, name, mod, width=None):
            """``table[tau mod II]`` (``len(table) == II``) as ``width`` bits (default: the
            widest value), in slices of at most :data:`SLICE` bits, each a mux over the
            table's *distinct* values (by identity) steered by a registered index of its own
            (the next clock's index, computed from the slice's own :func:`counter`): ``D -
            1`` 2:1 muxes per bit for ``D`` distinct values, and each select bit drives one
            slice only.  A table of more than ``II / 2`` distinct values is a
            :func:`phase_mux` on the slice's counter (no index to gain)."""
            distinct, full_idx = _distinct(table)
            if width is None:
                width = max(len(Value.cast(v)) for v in distinct)
            if len(distinct) == 1:
                return extend(distinct[0], width)
            nb = (len(distinct) - 1).bit_length()
            consts = [Const(k, nb) for k in range(len(distinct))]
            ext = [extend(v, width) for v in distinct]
            pieces = []
            for k, lo in enumerate(range(0, width, SLICE)):
                hi = min(width, lo + SLICE)
                ph = counter(mod, f"{name}_{k}")
                vals = [e[lo:hi] for e in ext]
                if 2 * len(distinct) > len(table):
                    pieces.append(phase_mux([vals[i] for i in full_idx], ph))
                    continue
                idx = Signal(nb, name=f"sel_{name}_{k}", init=full_idx[0], reset_less=True)
                mod.d.sync += idx.eq(phase_mux([consts[full_idx[(r + 1) % II]]
                                                for r in range(II)], ph))
                padded = vals + [vals[-1]] * ((1 << nb) - len(vals))
                pieces.append(_mux_tree(padded, idx))
            return Cat(*pieces)

        ins = input_stages(cfg)

        def pselect(table, name, mod, width):
            """``table[tau mod II]`` as sampled in clock ``tau``, presented by a register in
            clock ``tau + 2``: a unit input at the DSP-speed level (:func:`input_stages`).  In
            slices of at most :data:`SLICE` bits, each with a :func:`counter` of its own: stage
            1 a mux of at most :data:`GROUP` of the table's distinct values, steered by a
            registered index (the value's place in its group), into a register per group;
            stage 2 a mux over those registers, steered by a registered group index, into the
            output register.  Every path is a register, at most one 8:1 mux and a register."""
            distinct, full_idx = _distinct(table)
            ext = [extend(v, width) for v in distinct]
            D = len(distinct)
            ng = -(-D // GROUP)
            lb, gb = (min(D, GROUP) - 1).bit_length(), (ng - 1).bit_length()
            pieces = []
            for k, lo in enumerate(range(0, width, SLICE)):
                hi = min(width, lo + SLICE)
                groups = []
                if D == 1:
                    r = Signal(hi - lo, name=f"{name}_{k}_g0", reset_less=True)
                    mod.d.sync += r.eq(ext[0][lo:hi])
                    groups.append(r)
                else:
                    ph = counter(mod, f"{name}_{k}")
                    # in clock tau: the place in its group of the value of clock tau
                    li = Signal(max(1, lb), name=f"sel_{name}_{k}", init=full_idx[0] % GROUP,
                                reset_less=True)
                    mod.d.sync += li.eq(phase_mux([Const(full_idx[(r + 1) % II] % GROUP, max(1, lb))
                                                   for r in range(II)], ph))
                    for g in range(ng):
                        vals = [e[lo:hi] for e in ext[g * GROUP:(g + 1) * GROUP]]
                        vals += [vals[-1]] * ((1 << lb) - len(vals))
                        r = Signal(hi - lo, name=f"{name}_{k}_g{g}", reset_less=True)
                        mod.d.sync += r.eq(_mux_tree(vals, li[:lb]) if lb else vals[0])
                        groups.append(r)
                q = Signal(hi - lo, name=f"{name}_{k}_q", reset_less=True)
                if len(groups) == 1:
                    mod.d.sync += q.eq(groups[0])
                else:
                    # in clock tau: the group of the value of clock tau - 1
                    gi = Signal(gb, name=f"grp_{name}_{k}", init=full_idx[II - 1] // GROUP,
                                reset_less=True)
                    mod.d.sync += gi.eq(phase_mux([Const(full_idx[r] // GROUP, gb)
                                                   for r in range(II)], ph))
                    mod.d.sync += q.eq(_mux_tree(groups + [groups[-1]] * ((1 << gb) - ng), gi))
                pieces.append(q)
            return Cat(*pieces)

        def strobe(t, mod, name):
            """A register that is 1 in the clocks ``tau = t (mod II)`` only, counted from a
            :func:`counter` of its own (a local clock enable)."""
            ph = counter(mod, name)
            st = Signal(name=f"at_{name}", init=int(t % II == 0), reset_less=True)
            # the compare one clock earlier, into a register of its own beside the counter
            # (what st would be in the next clock), then st: a flip-flop to flip-flop route
            # to the clock enables it drives.  (The fourteenth design placed a counter 50
            # rows from its strobe and its 60 loads: counter -> compare -> strobe, 6.74 ns.)
            pre = Signal(name=f"pre_{name}", init=int((t - 1) % II == 0), reset_less=True)
            k = (t - 2) % II
            # (== 0 as a NOR: Amaranth writes it as a logical not, which Verilator's lint
            # flags on a multi-bit operand)
            mod.d.sync += [pre.eq(~ph.any() if k == 0 else ph == k), st.eq(pre)]
            return st

        def capture(target, table, name, mod):
            """``target`` takes ``table[tau mod II]`` in the clocks whose entry is not ``None``
            and holds otherwise, in slices of at most :data:`SLICE` bits, each with a
            :func:`counter` of its own, a registered enable and a registered index among the
            table's distinct values (both formed the clock before, as in :func:`select`):
            every path is a register, at most a mux over the distinct values, a register."""
            target = Value.cast(target)
            vals = [v for v in table if v is not None]
            distinct, _ = _distinct(vals)
            pos = {id(v): k for k, v in enumerate(distinct)}
            nb = max(1, (len(distinct) - 1).bit_length())
            nxt = [table[(r + 1) % II] for r in range(II)]
            for k, lo in enumerate(range(0, len(target), SLICE)):
                hi = min(len(target), lo + SLICE)
                ph = counter(mod, f"{name}_{k}")
                en = Signal(name=f"en_{name}_{k}", init=int(table[0] is not None),
                            reset_less=True)
                mod.d.sync += en.eq(phase_mux([Const(int(v is not None), 1) for v in nxt], ph))
                pieces = [extend(v, len(target))[lo:hi] for v in distinct]
                if len(distinct) == 1:
                    data = pieces[0]
                else:
                    idx = Signal(nb, name=f"src_{name}_{k}", reset_less=True,
                                 init=pos[id(table[0])] if table[0] is not None else 0)
                    mod.d.sync += idx.eq(phase_mux([Const(pos[id(v)] if v is not None else 0, nb)
                                                    for v in nxt], ph))
                    data = _mux_tree(pieces + [pieces[-1]] * ((1 << nb) - len(pieces)), idx)
                with mod.If(en):
                    mod.d.sync += target[lo:hi].eq(data)

        def store(value, written, reads, name, reset_less=True):
            """Capture ``value`` in clock ``written`` (mod II) into a chain of copies; return
            ``{read clock: the copy that holds it then}``.  Each piece of the chain of at
            most about :data:`SLICE` x 4 flip-flops has a clock enable (:func:`strobe`) of
            its own."""
            value = Value.cast(value)
            k = max(max(0, (r - written - 1) // II) for r in reads) + 1 if reads else 1
            regs = [Signal(len(value), name=f"{name}_c{i}", reset_less=reset_less)
                    for i in range(k)]
            step = max(1, (4 * SLICE) // k)
            for q, lo in enumerate(range(0, len(value), step)):
                hi = min(len(value), lo + step)
                with core.If(strobe(written, core, f"{name}_{q}")):
                    core.d.sync += regs[0][lo:hi].eq(value[lo:hi])
                    for i in range(1, k):
                        core.d.sync += regs[i][lo:hi].eq(regs[i - 1][lo:hi])
            return {r: regs[max(0, (r - written - 1) // II)] for r in reads}

        def mux(target, cases, name):
            """``target`` = the value of the case whose clock residue is now (the first case's
            value in the other residues; with one case, that value always; of two cases of
            one residue the first after ``cases[0]``), through :func:`input_stages` registers
            (:func:`pselect`: ``target`` holds in clock ``tau + 2`` the value of clock ``tau``)
            or combinationally.  Each mux is its own module: the simulator then re-evaluates
            only the muxes whose inputs changed."""
            mm = Module()
            core.submodules[f"mux_{name}"] = mm
            if len(cases) == 1 and not ins:
                mm.d.comb += target.eq(cases[0][1])
                return
            table = [cases[0][1]] * II
            seen = set()
            for t, v in cases[1:]:
                if t % II not in seen:
                    seen.add(t % II)
                    table[t % II] = v
            n = len(Value.cast(target))
            mm.d.comb += Value.cast(target).eq(pselect(table, name, mm, n) if ins else
                                               select(table, name, mm, n))

        # --- input: taken at clock 0 of a slot when the output FIFO has room (credits) ----
        lay = in_layout(cfg)
        D = self._fifo_depth
        used = Signal(range(D + 1), name="credits_used")
        room = Signal(init=1, name="room")
        accept = Signal(name="accept")
        # the output handshake, registered on its way to the counter (its credit is back
        # model.schedule.CREDIT_DELAY clocks later; the input handshake is not registered: the
        # next slot start, which may be the next clock, sees its reservation)
        pop = Signal(name="pop")
        assert ms.CREDIT_DELAY == 1 and BeatFIFO.LATENCY == ms.OUTPUT_DELAY
        m.d.comb += accept.eq(self.i_tri.valid & self.i_tri.ready)
        m.d.sync += pop.eq(self.o_row.valid & self.o_row.ready)

        def at_most(bound):
            return used <= bound if bound >= 0 else Const(0, 1)
        # used' = used + S [accept] - 1 [pop]; room' = used' + S <= D.  The four outcomes are
        # formed from ``used`` alone and the handshakes only choose among them (no carry
        # chain after a handshake)
        m.d.sync += [
            used.eq(Mux(accept, Mux(pop, used + (S - 1), used + S), Mux(pop, used - 1, used))),
            room.eq(Mux(accept, Mux(pop, at_most(D - 2 * S + 1), at_most(D - 2 * S)),
                        Mux(pop, at_most(D - S + 1), at_most(D - S))))]
        if self._credits:
            m.d.comb += self.i_tri.ready.eq(at0 & room)
        else:                   # (tests only) the broken rule: a FIFO overflow loses beats
            m.d.comb += self.i_tri.ready.eq(at0)
        in_val = Signal(name="in_valid")
        m.d.comb += in_val.eq(accept)
        in_bits = self.i_tri.payload.as_value()

        # who reads the input when
        writer = {}                             # kind, dest -> op (the op that writes it)
        for o in s.ops:
            writer[(o.kind, o.dest)] = o
        L = {"dich": Ld, "col": Lb, "row": Lb}

        def written(kind, idx):
            o = writer[(kind, idx)]
            return o.issue + L[kind]

        in_reads = [o.issue for o in s.cols if set(col_src[o.index]) & {"A", "B", "C"}] + \
            [c.issue for c in s.chunks] + ([s.shade_in] if s.shade_in is not None else [])
        tri = store(in_bits, 0, sorted(set(in_reads)), "tri")
        valid_rd = store(in_val, 0, sorted(set(s.push)), "tri_valid", reset_less=False)
        # the dichotomy unit's vertex normals in a store of their own (the other readers of
        # the triangle are spread over the device; this copy can sit by the unit)
        vin = self.i_tri.payload
        tri_dich = store(Cat(vin.na.as_value(), vin.nb.as_value(), vin.nc.as_value()), 0,
                         sorted(set(o.issue for o in s.dich)), "tri_dich")

        def tri_field(t, name):
            v = data.View(lay, tri[t])[name]
            return v.as_value() if isinstance(v, data.View) else v

        def dich_field(t, name):
            k = ("na", "nb", "nc").index(name)
            return tri_dich[t][k * VW:(k + 1) * VW]

        # --- flags of every evaluation, formed into the triangle's flag at flag_time ----------
        flag_bits = []

        # --- dichotomy unit -------------------------------------------------------------
        dunits = []
        for u in range(ms.DICH_UNITS):
            d = Dichotomy(cfg=cfg)
            core.submodules[f"dich{u}"] = d
            core.d.comb += d.i_valid.eq(1)
            dunits.append(d)
        for u, d in enumerate(dunits):
            ops = [o for o in s.dich if o.unit == u]
            mux(d.i_a, [(o.issue, dich_field(o.issue, {"A": "na", "B": "nb", "C": "nc"}[dich_src[o.index][1]]))
                        for o in ops], f"dich{u}_a")
            mux(d.i_b, [(o.issue, dich_field(o.issue, {"A": "na", "B": "nb", "C": "nc"}[dich_src[o.index][2]]))
                        for o in ops], f"dich{u}_b")

        # readers of each midpoint
        col_reads = {}                          # point name -> read clocks
        for o in s.cols:
            for p in col_src[o.index]:
                col_reads.setdefault(p, []).append(o.issue)
        mids = {}
        for idx, (name, _, _) in enumerate(dich_src):
            o = writer[("dich", idx)]
            wt = o.issue + Ld
            unit = dunits[o.unit]
            mids[name] = store(unit.o_m, wt, sorted(set(col_reads.get(name, []))), f"mid_{name}")
            flag_bits.append(store(unit.o_flag, wt, [s.flag_time], f"flag_dich{idx}")[s.flag_time])

        def point(name, t):
            if name in ("A", "B", "C"):
                return tri_field(t, {"A": "na", "B": "nb", "C": "nc"}[name])
            return mids[name][t]

        # --- basic-block units: columns then rows --------------------------------------------
        bunits = []
        for u in range(s.units):
            b = BasicBlock(cfg=cfg)
            core.submodules[f"bb{u}"] = b
            core.d.comb += b.i_valid.eq(1)
            bunits.append(b)
        row_reads = {}                          # column index -> read clocks
        for o in s.rows:
            lc, rc, _ = row_src[o.index]
            row_reads.setdefault(lc, []).append(o.issue)
            row_reads.setdefault(rc, []).append(o.issue)
        cols = {}
        for c in range(len(col_src)):
            o = writer[("col", c)]
            wt = o.issue + Lb
            cols[c] = store(bunits[o.unit].o_normals, wt, sorted(set(row_reads.get(c, []))),
                            f"col{c}")
            flag_bits.append(store(bunits[o.unit].o_flag, wt, [s.flag_time], f"flag_col{c}")[s.flag_time])
        rows_done = {}                          # row eval -> (unit, clock of its capture)
        for r in range(len(row_src)):
            o = writer[("row", r)]
            wt = o.issue + Lb
            rows_done[r] = (o.unit, wt)
            flag_bits.append(store(bunits[o.unit].o_flag, wt, [s.flag_time], f"flag_row{r}")[s.flag_time])
        # normal(c, p): chunk c's point c.lo + p, as (read in clock c.issue, in c.issue + L_s)
        normal = self._normal_buffers(core, bunits, rows_done, select, counter, W)

        for u, b in enumerate(bunits):
            ops = sorted([o for o in s.cols + s.rows if o.unit == u], key=lambda o: o.issue % II)
            a_cases, b_cases = [], []
            for o in ops:
                if o.kind == "col":
                    top, bot = col_src[o.index]
                    a_cases.append((o.issue, point(top, o.issue)))
                    b_cases.append((o.issue, point(bot, o.issue)))
                else:
                    lc, rc, jj = row_src[o.index]
                    a_cases.append((o.issue, cols[lc][o.issue][jj * VW:(jj + 1) * VW]))
                    b_cases.append((o.issue, cols[rc][o.issue][jj * VW:(jj + 1) * VW]))
            mux(b.i_a, a_cases, f"bb{u}_a")
            mux(b.i_b, b_cases, f"bb{u}_b")

        # the triangle's flag: an OR tree of model.schedule.flag_stages register levels (at
        # most FLAG_FANIN inputs per registered OR, FLAG_LAST in the last; read from clock
        # flag_time on), the last OR captured in flag_time + stages: readable from
        # schedule.flag_ready
        tri_flag_now = Signal(name="tri_flag_now")
        fm = Module()
        core.submodules.flag_or = fm
        level, stages = list(flag_bits), ms.flag_stages(len(flag_bits))
        for lv in range(stages):
            nxt = []
            for g in range(0, len(level), ms.FLAG_FANIN):
                r = Signal(name=f"flag_or{lv}_{g // ms.FLAG_FANIN}", reset_less=True)
                fm.d.sync += r.eq(Cat(*level[g:g + ms.FLAG_FANIN]).any())
                nxt.append(r)
            level = nxt
        fm.d.comb += tri_flag_now.eq(Cat(*level).any())
        assert s.flag_time + stages + 1 == s.flag_ready
        flag_rd = store(tri_flag_now, s.flag_time + stages, sorted(set(s.push)), "tri_flag")

        # --- shade bank ---------------------------------------------------------------------
        shades = []
        for p in range(s.shade_units):
            sh = Shade(cfg=cfg)
            core.submodules[f"shade{p}"] = sh
            core.d.comb += sh.i_valid.eq(1)
            shades.append(sh)
        light_port = {"i_l": "l", "i_h": "h", "i_il": "il", "i_ka": "ka", "i_kd": "kd", "i_ks": "ks"}
        # the per-triangle shading inputs: one unit, issued in clock shade_in from the stored
        # triangle; its results (o_x drives the shade units' i_x) stored for every chunk
        shade_in = {}
        if s.shade_in is not None:
            si = ShadeInputs(cfg=cfg)
            core.submodules.shade_in = si
            core.d.comb += si.i_valid.eq(1)
            t = s.shade_in
            for port in si.inputs:
                mux(getattr(si, port), [(t, tri_field(t, light_port[port]))], f"shade_in_{port}")
            reads = sorted(set(c.issue for c in s.chunks))
            for o in si.outputs:
                shade_in["i_" + o[2:]] = store(getattr(si, o), t + self._lat["shade_in"], reads,
                                               f"shade_in_{o[2:]}")
        for p, sh in enumerate(shades):
            for port in sh.inputs:
                cases = []
                for c in s.chunks:
                    if port in shade_in:
                        cases.append((c.issue, shade_in[port][c.issue]))
                    elif port == "i_n":
                        if c.lo + p >= c.hi:
                            continue
                        cases.append((c.issue, normal(c, p)[0]))
                    elif port in light_port:
                        cases.append((c.issue, tri_field(c.issue, light_port[port])))
                    else:
                        raise KeyError(f"StreamProcessor does not know how to drive Shade port "
                                       f"{port!r}")
                if cases:
                    mux(getattr(sh, port), cases, f"shade{p}_{port}")
        fo = cfg.derived.formats["out"].width
        # the shade results as the captures see them: through output_stages(cfg) registers
        shade_out = [(_register_chain(core.d.sync, sh.o_diffuse, output_stages(cfg), f"shade{p}_d_q"),
                      _register_chain(core.d.sync, sh.o_specular, output_stages(cfg), f"shade{p}_s_q"))
                     for p, sh in enumerate(shades)]
        dif = [Signal(fo, name=f"dif{i}", reset_less=True) for i in range(S)]
        spc = [Signal(fo, name=f"spc{i}", reset_less=True) for i in range(S)]
        # the beat's normals: read from the normal buffers with the shade results' capture
        nrm = [Signal(VW, name=f"nrm{i}", reset_less=True) for i in range(S)]
        # each point's capture (its 2 x out + 3 x normal bits) in slices, each with a slot
        # counter, a registered enable and a registered source index of its own
        by_point = {}
        for c in s.chunks:
            for i in range(c.lo, c.hi):
                by_point.setdefault(i, {}).setdefault((c.issue + Ls) % II, c)
        for i, cases in sorted(by_point.items()):
            cm = Module()
            core.submodules[f"capture{i}"] = cm
            table, srcs = [None] * II, {}
            for res, c in cases.items():
                p, nr = i - c.lo, normal(c, i - c.lo)[1]
                if (p, id(nr)) not in srcs:          # one value per distinct source
                    srcs[(p, id(nr))] = Cat(shade_out[p][0], shade_out[p][1], nr)
                table[res] = srcs[(p, id(nr))]
            capture(Cat(dif[i], spc[i], nrm[i]), table, f"capture{i}", cm)

        # --- beats -----------------------------------------------------------------------------
        _, _, _, valid = lattice_map(w)
        olay = out_layout(cfg)
        beat = Signal(olay, name="beat")
        push_now = Signal(name="push_now")
        bm = Module()
        core.submodules.beat = bm
        # every field a phase_mux over the clock residues: the beat of row j at residue
        # push[j] % II, 0 in the clocks without a beat (and at the points i >= cnt of a row)
        zero = Const(0, 1)
        tabs = {"push": [zero] * II, "flag": [zero] * II, "valid": [zero] * II,
                "row": [zero] * II, "first": [zero] * II, "last": [zero] * II}
        tabs.update({(k, i): [zero] * II for k in ("n", "d", "s") for i in range(S)})
        for j in range(S):
            t = s.push[j]
            cnt = pts[j][0]
            r0 = t % II
            tabs["push"][r0] = valid_rd[t]
            for i in range(cnt):
                tabs[("n", i)][r0] = nrm[i]
                tabs[("d", i)][r0] = dif[i]
                tabs[("s", i)][r0] = spc[i]
            tabs["valid"][r0] = Const(sum(1 << i for i in range(S) if valid[j, i]), S)
            tabs["row"][r0] = Const(j, len(beat.row))
            tabs["first"][r0] = Const(int(j == 0), 1)
            tabs["last"][r0] = Const(int(j == S - 1), 1)
            tabs["flag"][r0] = flag_rd[t]
        for key, tgt in (("push", push_now), ("flag", beat.flag), ("valid", beat.valid),
                         ("row", beat.row), ("first", beat.first), ("last", beat.last)):
            bm.d.comb += tgt.eq(select(tabs[key], f"beat_{key}", bm, len(tgt)))
        for i in range(S):
            for key, tgt in ((("n", i), beat.normals[i].as_value()), (("d", i), beat.diffuse[i]),
                             (("s", i), beat.specular[i])):
                bm.d.comb += Value.cast(tgt).eq(select(tabs[key], f"beat_{key[0]}{i}", bm,
                                                       len(Value.cast(tgt))))
        # the beat into the FIFO, which registers it in each lane (model.schedule.OUTPUT_DELAY =
        # BeatFIFO.LATENCY)
        m.d.comb += [fifo.w_data.eq(beat.as_value()), fifo.w_en.eq(push_now),
                     self.o_row.payload.eq(fifo.r_data), self.o_row.valid.eq(fifo.r_rdy),
                     fifo.r_en.eq(self.o_row.ready)]

    def _normal_buffers(self, core, bunits, rows_done, select, counter, W):
        """The row evaluations' lattice normals on their way to the shade bank and the beats:
        small memories per (shade unit ``p``, basic-block unit ``u``) holding the normal of
        every chunk point that unit ``p`` shades and unit ``u`` computed (a second, third ...
        memory ``k`` of the pair where one evaluation writes two such points: small ``w``),
        instead of registers per row evaluation and an ``II``-way multiplexer per shade input
        and beat point (which cost ~63,000 LUT4 of the 78,000 of the R = 1 processor).

        Entry ``e`` of a buffer is written in the clock its row evaluation's result is
        captured (``issue + L_b``; at most one write per clock residue and memory, by the
        choice of ``k``) and read combinationally (asynchronous read port, so LUT RAM
        on ECP5; each read port's address is a register, formed in the clock before) in the
        chunk's issue clock (the shade unit's ``i_n``) and in the clock its
        shade results are captured (``issue + L_s``: the beat's normal, registered with the
        diffuse and specular values).  A value read up to ``K * II`` clocks after its write
        sits in bank ``(slot count - write clock // II) mod K`` of ``K`` (a power of two) banks
        (the slot count advances once per ``II``; each buffer counts a copy of its own), the
        memory equivalent of :func:`store`'s
        chain of copies.  A buffer of one entry and one bank is a register.  Staged
        (:func:`nbuf_stages`, the schedule's ``lat["nbuf"]`` = 3): the write's enable, address
        and data are registered, so the entry lands one clock later (``issue + L_b + 1``), and
        both reads are synchronous and registered again (the address presented two clocks
        before the read's clock; the data from the LUT RAM's output register, then the
        multiplexer over the buffer's memories of :data:`LUTRAM_DEPTH` entries into a second
        register; a one-entry buffer's register read through two registers of its own), so
        the chunk issues no earlier than 3 clocks after the row is readable.  Returns ``normal(chunk, p)``: the two reads of the chunk's point
        ``lo + p``."""
        s, cfg = self._sched, self._cfg
        II, Ls = s.II, self._lat["shade"]
        # the beat's normal is read for the clock the shade results leave the unit and goes
        # through the same output_stages registers as they do (the buffer's lifetime, and so
        # its banks, do not grow with them)
        outs = output_stages(cfg)
        Ls -= outs
        pts = ms.row_points(cfg.w)
        VW = 3 * W
        ents = {}                               # (p, u, k) -> {(write clock, t): [chunks]}
        home = {}                               # (chunk, p) -> (p, u, k)
        for c in s.chunks:
            for i in range(c.lo, c.hi):
                r, t = pts[c.j][1][i]
                u, wt = rows_done[r]
                k = 0               # the first buffer of (p, u) holding the source or free then
                while True:
                    key = (i - c.lo, u, k)
                    es = ents.setdefault(key, {})      # one entry per distinct source
                    if (wt, t) in es or all(w0 % II != wt % II for w0, _ in es):
                        break
                    k += 1
                es.setdefault((wt, t), []).append(c)
                home[(c, i - c.lo)] = key
        # staged (nbuf_stages): the write of clock wt lands in wt + 1, and a read of clock x
        # is a synchronous read sampled in x - 2; an entry must outlive its last read
        # (the schedule's lat["nbuf"] is nbuf_stages(cfg): the constructor checks a given
        # schedule's latencies against the configuration's)
        staged = bool(nbuf_stages(cfg))
        dw, dr = (1, 2) if staged else (0, 0)
        assert dw + dr == nbuf_stages(cfg) == s.lat.get("nbuf", 0)
        K = max(1, max(-(-((c.issue + Ls - dr) - (wt + dw)) // II) for es in ents.values()
                       for (wt, _), cs in es.items() for c in cs))
        kb = (K - 1).bit_length()

        def slot_count(name):
            """The slot count (free-running, like the slot clock: +1 in the clock where the
            slot clock is at ``II - 1``) and, for the registered read addresses, the count of
            the next clock (+1 at ``II - 2``), counted by each buffer from a slot-clock copy of
            its own (:func:`counter`), so every copy counts itself and none is merged: one
            shared count reached the far buffers' write-enable decodes through 8.5 ns of
            routing, the ninth design's routed critical path (95.8 MHz)."""
            ph = counter(core, f"{name}_bank")
            count = Signal(kb, name=f"{name}_count", reset_less=True)
            count_n = Signal(kb, name=f"{name}_count_next", reset_less=True)
            with core.If(ph == (II - 1) % II):
                core.d.sync += count.eq(count + 1)
            with core.If(ph == (II - 2) % II):
                core.d.sync += count_n.eq(count_n + 1)
            return count, count_n

        def delayed(v, name):
            return _register_chain(core.d.sync, v, outs, name)

        slices = {}
        one, zero = Const(1, 1), Const(0, 1)
        reads = {}
        #: after elaboration: one dict per buffer (shade unit, row unit, k, entries, banks,
        #: depth, width, memories: how many it is built of, 0 for a register) — what the
        #: netlist holds, for tests and reports
        self.normal_buffers = []
        for (p, u, k), es in ents.items():
            eb = (len(es) - 1).bit_length()
            nm = f"nbuf{p}_{u}_{k}"
            addrs, banks = {}, {}
            counts = slot_count(nm) if kb else None

            def addr(e, clock, nxt=False):
                """Entry ``e`` in the bank that clock ``clock`` (of its triangle) sees (``nxt``:
                formed one clock earlier, from the next clock's slot count)."""
                key = (e, clock // II % (1 << kb), nxt)
                if key not in addrs:
                    a = Const(e, eb) if eb else Const(0, 0)
                    if kb and key[1:] not in banks:
                        banks[key[1:]] = (counts[1 if nxt else 0] - key[1])[:kb]
                    addrs[key] = Cat(a, banks[key[1:]]) if kb else a
                return addrs[key]

            wen, wdata, waddr, r1, r2 = [zero] * II, [None] * II, [None] * II, [None] * II, [None] * II
            for e, ((wt, t), cs) in enumerate(es.items()):
                if (u, t) not in slices:
                    slices[(u, t)] = bunits[u].o_normals[t * VW:(t + 1) * VW]
                wen[wt % II], wdata[wt % II], waddr[wt % II] = one, slices[(u, t)], addr(e, wt)
                for c in cs:
                    # each read address formed the clock before it is presented, into a
                    # register (staged: presented dr = 2 clocks before the read's, to the
                    # synchronous port and its second register)
                    r1[(c.issue - 1 - dr) % II] = addr(e, c.issue - dr, True)
                    r2[(c.issue + Ls - 1 - dr) % II] = addr(e, c.issue + Ls - dr, True)
            for tab in (wdata, waddr, r1, r2):
                first = next(v for v in tab if v is not None)
                tab[:] = [first if v is None else v for v in tab]
            ab = eb + kb                        # address bits
            # staged: memories of at most LUTRAM_DEPTH entries, 2 ** lb each (below)
            lb = min(ab, (LUTRAM_DEPTH - 1).bit_length()) if staged else ab
            self.normal_buffers.append({"shade_unit": p, "row_unit": u, "k": k, "entries": len(es),
                                        "banks": 1 << kb, "depth": 1 << ab, "width": VW,
                                        "memories": 1 << (ab - lb) if ab else 0})
            we, wd = select(wen, f"{nm}_we", core, 1), select(wdata, f"{nm}_wd", core, VW)
            wa = select(waddr, f"{nm}_wa", core, ab) if ab else None
            if not staged:
                if ab == 0:
                    reg = Signal(VW, name=nm, reset_less=True)
                    with core.If(we):
                        core.d.sync += reg.eq(wd)
                    reads[(p, u, k)] = (reg, delayed(reg, f"{nm}_rb_d"))
                    continue
                mem = Memory(shape=unsigned(VW), depth=1 << ab, init=[],
                             attrs={"ram_style": "distributed"})
                core.submodules[nm] = mem
                wp = mem.write_port()
                rp1, rp2 = mem.read_port(domain="comb"), mem.read_port(domain="comb")
                ra = Signal(ab, name=f"{nm}_ra_q", reset_less=True)
                rb = Signal(ab, name=f"{nm}_rb_q", reset_less=True)
                core.d.sync += [ra.eq(select(r1, f"{nm}_ra", core, ab)),
                                rb.eq(select(r2, f"{nm}_rb", core, ab))]
                core.d.comb += [wp.en.eq(we), wp.data.eq(wd), wp.addr.eq(wa),
                                rp1.addr.eq(ra), rp2.addr.eq(rb)]
                reads[(p, u, k)] = (rp1.data, delayed(rp2.data, f"{nm}_rb_d"))
                continue
            # staged: the write registered (it lands one clock later); the reads synchronous,
            # then a register (dr = 2 clocks from the registered read address to the data)
            wd_q = Signal(VW, name=f"{nm}_wd_q", reset_less=True)
            core.d.sync += wd_q.eq(wd)
            if ab == 0:
                we_q = Signal(name=f"{nm}_we_q", reset_less=True)
                reg = Signal(VW, name=nm, reset_less=True)
                core.d.sync += we_q.eq(we)
                with core.If(we_q):
                    core.d.sync += reg.eq(wd_q)
                q = _register_chain(core.d.sync, reg, dr, f"{nm}_rd_q")
                reads[(p, u, k)] = (q, delayed(q, f"{nm}_rb_d"))
                continue
            # LUT RAM (pinned: a synthesis of the sixth design put the buffers in DP16KD, 5.8
            # ns from the clock to the data, then the bank multiplexer: 9.0 ns), built by hand
            # from memories of at most LUTRAM_DEPTH entries (one ECP5 DPR16X4 deep): each has
            # its write enable decoded before the write register and copies of its own of the
            # write and read addresses, and its read data registered beside it (the LUT RAM's
            # output register); the multiplexer over them comes after that register, into the
            # read's second register.  (yosys's own split of a 64-deep memory put the address
            # decode between the write-address register and the RAMs' write enables, 10.35 ns,
            # and the read multiplexer between the RAMs and the read register, 9.8-10.0 ns.)
            nsub = 1 << (ab - lb)
            ra_n, rb_n = select(r1, f"{nm}_ra", core, ab), select(r2, f"{nm}_rb", core, ab)
            subs1, subs2 = [], []
            for j in range(nsub):
                sn = f"{nm}_s{j}" if nsub > 1 else nm
                we_j = Signal(name=f"{sn}_we_q", reset_less=True)
                wa_j = Signal(lb, name=f"{sn}_wa_q", reset_less=True)
                ra_j = Signal(lb, name=f"{sn}_ra_q", reset_less=True)
                rb_j = Signal(lb, name=f"{sn}_rb_q", reset_less=True)
                # (== 0 as a reduction: Amaranth writes it as a logical not of the slice,
                # which Verilator's lint calls a width truncation)
                hit = (we & (wa[lb:] == j if j else ~wa[lb:].any())) if nsub > 1 else we
                core.d.sync += [we_j.eq(hit), wa_j.eq(wa[:lb]), ra_j.eq(ra_n[:lb]),
                                rb_j.eq(rb_n[:lb])]
                mem = Memory(shape=unsigned(VW), depth=1 << lb, init=[],
                             attrs={"ram_style": "distributed"})
                core.submodules[sn] = mem
                wp = mem.write_port()
                rp1, rp2 = mem.read_port(domain="sync"), mem.read_port(domain="sync")
                core.d.comb += [wp.en.eq(we_j), wp.data.eq(wd_q), wp.addr.eq(wa_j),
                                rp1.addr.eq(ra_j), rp2.addr.eq(rb_j)]
                subs1.append(rp1.data)
                subs2.append(rp2.data)
            outs2 = []
            for nmr, sel_n, subs in (("ra", ra_n, subs1), ("rb", rb_n, subs2)):
                if nsub > 1:
                    # the sub-memory index, two clocks (address register, read register).
                    # (It steers all VW bits' multiplexers: 539 sinks in the main job.  Copies
                    # of it per slice of bits were tried and are no use as such: yosys's
                    # opt_merge makes registers with the same input one again.)
                    hi = _register_chain(core.d.sync, sel_n[lb:], 2, f"{nm}_{nmr}_hi")
                    v = _mux_tree(subs, hi)
                else:
                    v = subs[0]
                q = Signal(VW, name=f"{nm}_{nmr}_rd_q", reset_less=True)
                core.d.sync += q.eq(v)
                outs2.append(q)
            reads[(p, u, k)] = (outs2[0], delayed(outs2[1], f"{nm}_rb_d"))
        return lambda c, p: reads[home[(c, p)]]

#: the streaming blocks (CLI name -> class); ``gen.verilog`` emits them next to
#: :data:`rtl.blocks.BLOCKS` (which holds the one-item-per-clock ``_Block`` components)


# --- simulation harness (Amaranth simulator) -------------------------------------------------
def _fields(layout, prefix=""):
    """Flat ``[(name, offset, width, signed)]`` of a layout's leaves (arrays indexed ``name[k]``)."""
    out = []
    if isinstance(layout, data.StructLayout):
        for name, fld in layout:
            for n, o, wd, sg in _fields(fld.shape, f"{prefix}{name}" if not prefix else f"{prefix}.{name}"):
                out.append((n, fld.offset + o, wd, sg))
        return out
    if isinstance(layout, data.ArrayLayout):
        el = layout.elem_shape
        size = data.Layout.cast(el).size if isinstance(el, data.Layout) else el.width
        for k in range(layout.length):
            for n, o, wd, sg in _fields(el, f"{prefix}[{k}]"):
                out.append((n, k * size + o, wd, sg))
        return out
    sh = layout if not isinstance(layout, int) else unsigned(layout)
    return [(prefix, 0, sh.width, sh.signed)]


def pack_inputs(cfg: Config, inputs: dict) -> list:
    """Raw inputs (``model.api.quantise_inputs`` keys, arrays (N, 3) / (N,)) -> one int per
    triangle in :func:`in_layout`."""
    lay = in_layout(cfg)
    n = len(inputs["na"])
    words = [0] * n
    for name, fld in lay:
        arr = np.asarray(inputs[name], dtype=np.int64).reshape(n, -1)
        wd = fld.shape.elem_shape.width if isinstance(fld.shape, data.ArrayLayout) else fld.shape.width
        mask = (1 << wd) - 1
        for t in range(n):
            for k, e in enumerate(arr[t].tolist()):
                words[t] |= (e & mask) << (fld.offset + k * wd)
    return words


def unpack_beat(cfg: Config, word: int) -> dict:
    """One output beat (int) -> ``{"normals": (S, 3), "diffuse": (S,), "specular": (S,),
    "valid", "row", "first", "last", "flag"}`` raw integers."""
    S = cfg.S
    out = {"normals": np.zeros((S, 3), dtype=np.int64), "diffuse": np.zeros(S, dtype=np.int64),
           "specular": np.zeros(S, dtype=np.int64)}
    for name, off, wd, sg in _fields(out_layout(cfg)):
        v = (word >> off) & ((1 << wd) - 1)
        if sg and v >> (wd - 1):
            v -= 1 << wd
        base, _, rest = name.partition("[")
        if not rest:
            out[base] = v
        else:
            idx = tuple(int(x) for x in rest.rstrip("]").split("]["))
            out[base][idx] = v
    return out


def expected_beats(cfg: Config, inputs: dict) -> list:
    """The fast model's beats (:func:`model.api.run_raw`), in stream order: per triangle, per
    texture row ``j``, the dict :func:`unpack_beat` returns."""
    from ..model.api import run_raw
    res = run_raw(inputs, cfg)
    _, _, _, valid = lattice_map(cfg.w)
    S = cfg.S
    beats = []
    for t in range(len(inputs["na"])):
        for j in range(S):
            beats.append({"normals": res.normals[t, j], "diffuse": res.diffuse[t, j],
                          "specular": res.specular[t, j],
                          "valid": sum(1 << i for i in range(S) if valid[j, i]), "row": j,
                          "first": int(j == 0), "last": int(j == S - 1),
                          "flag": int(res.flag[t])})
    return beats


@dataclass
class StreamRun:
    """Result of :func:`simulate`: the output ``beats`` (ints, in order), the clock of each
    input handshake (``accepted``) and of each output handshake (``emitted``), the clock of
    each beat's first ``valid`` (``first_valid``), cycles and wall seconds."""

    beats: list
    accepted: list
    emitted: list
    first_valid: list
    cycles: int
    seconds: float

    def triangles_per_second(self) -> float:
        return len(self.accepted) / self.seconds if self.seconds else 0.0


def simulate(dut: StreamProcessor, inputs: dict, *, p_valid: float = 1.0, p_ready: float = 1.0,
             seed: int = 0, calm: int = 0, max_cycles: int | None = None) -> StreamRun:
    """Drive ``dut`` in Amaranth's simulator with the triangles ``inputs`` (raw, as
    :func:`model.api.quantise_inputs`): the source offers the next triangle in a clock with
    probability ``p_valid`` and then holds it until taken; the sink is ready in a clock with
    probability ``p_ready``; both seeded.  In the first ``calm`` clocks the source is always
    valid and the sink always ready (to measure II and latency in the same run).  Runs until
    every beat is out (or ``max_cycles``)."""
    from amaranth.sim import Simulator
    words = pack_inputs(dut.cfg, inputs)
    n = len(words)
    total = n * dut.cfg.S
    if max_cycles is None:
        max_cycles = calm + (n + 2) * dut.ii * 4 / max(1e-3, min(p_valid, p_ready)) + 4 * dut.latency + 100
    rng = np.random.default_rng(seed)
    beats, accepted, emitted, first_valid = [], [], [], []
    i_bits = dut.i_tri.payload.as_value()
    o_bits = dut.o_row.payload.as_value()
    state = {"cycles": 0}

    async def bench(ctx):
        nxt, presenting, seen = 0, False, False
        c = 0
        while len(beats) < total and c < max_cycles:
            pv, pr = (1.0, 1.0) if c < calm else (p_valid, p_ready)
            if not presenting and nxt < n and rng.random() < pv:
                presenting = True
                ctx.set(i_bits, words[nxt])
            ctx.set(dut.i_tri.valid, int(presenting))
            rdy = int(rng.random() < pr)
            ctx.set(dut.o_row.ready, rdy)
            if presenting and ctx.get(dut.i_tri.ready):
                accepted.append(c)
                presenting = False
                nxt += 1
            if ctx.get(dut.o_row.valid):
                if not seen:
                    first_valid.append(c)
                    seen = True
                if rdy:
                    beats.append(ctx.get(o_bits))
                    emitted.append(c)
                    seen = False
            await ctx.tick()
            c += 1
        state["cycles"] = c

    top = Module()
    top.domains.sync = ClockDomain("sync")
    top.submodules.dut = dut
    sim = Simulator(top)
    sim.add_clock(1e-6)
    sim.add_testbench(bench)
    t0 = time.perf_counter()
    sim.run()
    return StreamRun(beats, accepted, emitted, first_valid, state["cycles"],
                     time.perf_counter() - t0)
