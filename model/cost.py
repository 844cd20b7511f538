"""Hardware cost of a configuration, counted from the datapath itself.

The block functions of ``model.blocks`` run once on a counting engine
(:class:`CostBackend`, one sample): every exact product is a multiplier, recorded with its
two operand widths and whether one operand is a constant (a polynomial coefficient: a
constant multiplier, cheaper, often shift-and-add).  Shifts by constants are free wires.

``dsp_estimate`` counts DSPs with the target's rule (:meth:`.target.Target.dsp_cost`, the
``mul2dsp`` cascade Yosys runs: on ECP5 an 18x36 product is 2 MULT18X18D, a 19x19 one 1 plus
LUTs), the same rule synthesis (``chebyshade synth``) uses; synthesis gives the real figure
(Yosys narrows some operands first).
"""
from __future__ import annotations

import math
from collections import Counter

import numpy as np

from .blocks import basic_block, dichotomy, lerp_row, processor
from .config import Config
from .fixed import IntBackend, _Val
from .target import target as get_target

__all__ = ["CostBackend", "multipliers", "cost_summary"]


class _Const(_Val):
    __slots__ = ()


class CostBackend(IntBackend):
    """Integer engine that counts multipliers (operand widths, constant or not)."""

    def __init__(self, cfg: Config):
        super().__init__(cfg.rounding, cfg.overflow)
        self.mults = Counter()

    def const(self, raw, fmt):
        return _Const(np.int64(raw), fmt)

    def const_array(self, raws, fmt):
        return _Const(np.asarray(raws, dtype=np.int64), fmt)

    def _count(self, a, b, n):
        wa, wb = a.fmt.width, b.fmt.width
        key = (min(wa, wb), max(wa, wb), isinstance(a, _Const) or isinstance(b, _Const))
        self.mults[key] += int(n)

    def mul(self, a, b):
        r = super().mul(a, b)
        self._count(a, b, np.size(r.raw))
        return r

    def scale(self, vec, s):
        r = super().scale(vec, s)
        self._count(vec, s, np.size(r.raw))
        return r

    def dot(self, a, b):
        p = IntBackend.mul(self, a, b)
        self._count(a, b, np.size(p.raw))
        f = self.check_width(p.fmt.sum_of(3), "dot product")
        return type(p)(p.raw.sum(axis=-1), f)

    #: bits of the tables (ROMs) read by :meth:`lookup`: one ROM per element read, so a
    #: processor with P shade units holds P copies (``table_reads`` counts them)
    table_bits = 0
    table_reads = 0

    def lookup(self, idx, table, name):
        """A table read: no multiplier; counts the ROM bits (``table.bits`` per element)."""
        n = int(np.size(idx.raw))
        self.table_bits += n * table.bits
        self.table_reads += n
        return IntBackend.lookup(self, idx, table, name)


def multipliers(cfg: Config, block: str = "processor") -> Counter:
    """Counter ``{(narrow_width, wide_width, is_constant): count}`` of one block."""
    be = CostBackend(cfg)
    fm = cfg.derived.formats
    vec = be.value(np.zeros((1, 3), dtype=np.int64), fm["normal"])
    sc = be.value(np.zeros((1,), dtype=np.int64), fm["light"])
    if block == "processor":
        processor(be, cfg, vec, vec, vec, vec, vec, sc, sc, sc, sc)
    elif block == "basic_block":
        basic_block(be, cfg, vec, vec)
    elif block == "dichotomy":
        dichotomy(be, cfg, vec, vec)
    elif block == "lerp_row":
        lerp_row(be, cfg, vec, vec)
    else:
        raise ValueError(f"no cost model for block {block!r}; use processor, basic_block, dichotomy or lerp_row")
    return be.mults


def cost_summary(cfg: Config, block: str = "processor", target="ecp5") -> dict:
    """Multiplier count, constant-multiplier count, total operand bits and the DSP estimate
    on ``target`` (a name of :data:`.target.TARGETS` or a :class:`.target.Target`) of one
    block (JSON-able).  ``mult18_estimate`` is the ECP5 MULT18X18D estimate whatever the
    target (the name the sweep and scene columns read)."""
    tgt = get_target(target)
    ecp5 = get_target("ecp5")
    m = multipliers(cfg, block)
    var = sum(n for (a, b, c), n in m.items() if not c)
    const = sum(n for (a, b, c), n in m.items() if c)
    return {
        "block": block,
        "multipliers": var + const,
        "variable_multipliers": var,
        "constant_multipliers": const,
        "max_width": max((b for (a, b, c) in m), default=0),
        # area proxy: a w_a x w_b array multiplier has ~w_a w_b partial-product cells
        "mult_bits": sum(n * a * b for (a, b, c), n in m.items()),
        "target": tgt.name,
        "dsp_estimate": sum(n * tgt.dsp_cost(a, b) for (a, b, c), n in m.items()),
        "mult18_estimate": sum(n * ecp5.dsp_cost(a, b) for (a, b, c), n in m.items()),
        "by_width": sorted([{"widths": [a, b], "constant": c, "count": n} for (a, b, c), n in m.items()],
                           key=lambda d: (-d["count"], d["widths"])),
    }


#: ECP5 DP16KD (18-kbit EBR) aspect ratios (depth, width) of a true dual-port block
ECP5_EBR_SHAPES = ((16384, 1), (8192, 2), (4096, 4), (2048, 9), (1024, 18))


def ebr_estimate(depth: int, width: int, shapes=ECP5_EBR_SHAPES) -> int:
    """ECP5 EBRs of one ``depth x width`` ROM: the best DP16KD aspect ratio of ``shapes``
    (each EBR has two read ports, so two shade units can share one ROM)."""
    return min(math.ceil(depth / d) * math.ceil(width / w) for d, w in shapes)


#: ... and the extra aspect ratio of a simple dual-port block (one write port, one read port:
#: both 36-bit halves of the data path used), what yosys maps a FIFO's memory to
ECP5_EBR_SDP_SHAPES = ECP5_EBR_SHAPES + ((512, 36),)


def fifo_ebr_estimate(depth: int, width: int) -> int:
    """ECP5 EBRs of a FIFO memory of ``depth x width`` (one write, one read port), the best
    aspect ratio including the 512 x 36 simple dual-port mode.  (The streaming processor's
    output FIFO, ``rtl.stream.BeatFIFO`` of depth D, is one memory of D entries.)"""
    return ebr_estimate(depth, width, ECP5_EBR_SDP_SHAPES)


def shade_cost(cfg: Config) -> dict:
    """Cost of one shade unit (:func:`model.blocks.shade_unit` on one lattice point with its
    port formats: ``L``, ``H`` in the shading format, and the ``I_l k`` products formed inside
    (``shade_products = point``) or taken as inputs (``triangle``)), and the shading part of
    the processor: multipliers, MULT18X18D estimate, table (ROM) bits and EBRs."""
    from .blocks import shade_unit
    be = CostBackend(cfg)
    fm = cfg.derived.formats
    fs = fm["shade"] if cfg.shade_frac != 0 else fm["normal"]
    n = be.value(np.zeros((1, 3), dtype=np.int64), fm["normal"])
    lh = be.value(np.zeros((1, 3), dtype=np.int64), fs)
    kf = fm["light"] if cfg.shade_products == "point" else fm["lightk"]
    k = [be.value(np.zeros((1,), dtype=np.int64), kf)
         for _ in range(4 if cfg.shade_products == "point" else 3)]
    shade_unit(be, cfg, n, lh, lh, *k)
    m = be.mults
    tab = cfg.derived.spec_table
    pb = CostBackend(cfg)
    vec = pb.value(np.zeros((1, 3), dtype=np.int64), fm["normal"])
    sc = pb.value(np.zeros((1,), dtype=np.int64), fm["light"])
    processor(pb, cfg, vec, vec, vec, vec, vec, sc, sc, sc, sc)
    return {
        "multipliers": sum(m.values()),
        "mult_bits": sum(c * a * b for (a, b, _), c in m.items()),
        "mult18_estimate": sum(c * get_target("ecp5").dsp_cost(a, b) for (a, b, _), c in m.items()),
        "by_width": sorted([{"widths": [a, b], "count": c} for (a, b, _), c in m.items()],
                           key=lambda d: (-d["count"], d["widths"])),
        "table_bits": be.table_bits,
        "table_entries": tab.entries if tab else 0,
        "table_width": tab.fmt.width if tab else 0,
        "table_index_bits": tab.k if tab else 0,
        "table_ebr": ebr_estimate(tab.entries, tab.fmt.width) if tab else 0,
        "processor_table_bits": pb.table_bits,
        "processor_table_reads": pb.table_reads,
    }
