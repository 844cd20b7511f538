"""Run a component of :mod:`rtl.blocks` in Amaranth's simulator and compare it with its model.

:func:`simulate` feeds a batch of raw input words to a component back to back (one per
clock, ``i_valid`` high), collects each output ``latency`` cycles later and checks that
``o_valid`` is high exactly in those cycles.  :func:`expected` is the fast model's answer
(:func:`model.api.run_raw` for the processor, the block's own :meth:`model` otherwise),
:func:`compare` checks the two bit for bit and describes the first mismatch, and
:func:`stimulus` makes seeded inputs for any block from random triangles
(:mod:`model.triangles`), optionally mixed with uniformly random raw words.
"""
from __future__ import annotations

import contextlib
import sys
import time
from dataclasses import dataclass

import numpy as np
from amaranth.hdl import Cat, ClockDomain, Module
from amaranth.sim import Simulator

__all__ = ["SimRun", "Mismatch", "simulate", "compare", "expected", "stimulus", "random_raw",
           "pack", "unpack"]

_PERIOD = 1e-6


def pack(raw: np.ndarray, width: int) -> list:
    """Pack raw words ``(N, *shape)`` into one Python int per item (element k at bits
    ``[k*width, (k+1)*width)``, C order, two's complement)."""
    flat = np.asarray(raw).reshape(len(raw), -1)      # int64 or Python ints (wide words)
    mask = (1 << width) - 1
    out = []
    for row in flat.tolist():
        v = 0
        for k, e in enumerate(row):
            v |= (e & mask) << (k * width)
        out.append(v)
    return out


def unpack(words, shape, width: int, signed: bool) -> np.ndarray:
    """Inverse of :func:`pack`: ``(N, *shape)`` raw words (int64; Python ints beyond 62
    bits)."""
    count = int(np.prod(shape)) if shape else 1
    mask = (1 << width) - 1
    half = 1 << (width - 1)
    out = np.empty((len(words), count), dtype=np.int64 if width <= 62 else object)
    for n, v in enumerate(words):
        for k in range(count):
            e = (v >> (k * width)) & mask
            if signed and e >= half:
                e -= 1 << width
            out[n, k] = e
    return out.reshape((len(words),) + tuple(shape))


@dataclass
class SimRun:
    """Result of :func:`simulate`: ``outputs`` as raw arrays ``(N, *shape)`` per output port,
    ``valid_errors`` = cycles where ``o_valid`` was wrong as ``(cycle, got, expected)``,
    ``cycles`` simulated and ``seconds`` of wall time in the simulator."""

    outputs: dict
    valid_errors: list
    cycles: int
    seconds: float
    latency: int

    @property
    def items_per_second(self) -> float:
        return len(next(iter(self.outputs.values()))) / self.seconds if self.seconds else 0.0


def simulate(dut, inputs: dict, *, vcd: str | None = None, progress=None) -> SimRun:
    """Simulate ``dut`` on ``inputs`` (``{input port: raw array (N, *shape)}``), one item per
    clock, and return its outputs.  With ``vcd``, write a VCD trace to that file;
    ``progress(done, total)`` is called now and then with the number of items out."""
    el = dut.elements
    n = None
    for name in dut.inputs:
        if name not in inputs:
            raise KeyError(f"missing input {name!r} for {type(dut).__name__}")
        raw = np.asarray(inputs[name])
        if raw.shape[1:] != el[name].shape:
            raise ValueError(f"input {name} must have shape (N, {el[name].shape}), not {raw.shape}")
        if n is not None and len(raw) != n:
            raise ValueError(f"inputs have different lengths ({n} and {len(raw)} for {name})")
        n = len(raw)
    lat = dut.latency
    # all inputs and i_valid are set with one assignment (one settle of the design per clock)
    ports = [getattr(dut, name) for name in dut.inputs]
    offsets, pos = [], 1
    for p in ports:
        offsets.append(pos)
        pos += len(p)
    words = [pack(inputs[name], el[name].fmt.width) for name in dut.inputs]
    stim = []
    for i in range(n):
        v = 1
        for off, col in zip(offsets, words):
            v |= col[i] << off
        stim.append(v)
    last_idle = stim[-1] & ~1 if stim else 0
    lhs = Cat(dut.i_valid, *ports)
    outs = [getattr(dut, name) for name in dut.outputs]
    got = {name: [] for name in dut.outputs}
    valid_errors = []
    step = max(1, n // 20)

    async def testbench(ctx):
        for c in range(n + lat + 1):
            ctx.set(lhs, stim[c] if c < n else last_idle)
            expect = lat <= c < n + lat
            v = ctx.get(dut.o_valid)
            if v != expect:
                valid_errors.append((c, v, int(expect)))
            if expect:
                for name, port in zip(dut.outputs, outs):
                    got[name].append(ctx.get(port))
                done = c - lat + 1
                if progress is not None and (done % step == 0 or done == n):
                    progress(done, n)
            await ctx.tick()

    top = Module()                    # the bench owns the clock domain, as a platform would
    top.domains.sync = ClockDomain("sync")
    top.submodules.dut = dut
    with _wide_ints():
        sim = Simulator(top)
        sim.add_clock(_PERIOD)
        sim.add_testbench(testbench)
        t0 = time.perf_counter()
        with (sim.write_vcd(vcd) if vcd else contextlib.nullcontext()):
            sim.run()
        seconds = time.perf_counter() - t0
    outputs = {name: unpack(got[name], el[name].shape, el[name].fmt.width, el[name].fmt.signed)
               for name in dut.outputs}
    return SimRun(outputs, valid_errors, n + lat + 1, seconds, lat)


@contextlib.contextmanager
def _wide_ints():
    """pysim writes the masks of wide ports (a w = 9 processor's ``o_normals`` has 15,606
    bits) as decimal literals, beyond Python's default 4,300-digit conversion limit: lift the
    limit while simulating, then restore it."""
    get = getattr(sys, "get_int_max_str_digits", None)
    if get is None:
        yield
        return
    old = get()
    sys.set_int_max_str_digits(0)
    try:
        yield
    finally:
        sys.set_int_max_str_digits(old)


@dataclass
class Mismatch:
    """First difference between RTL and model: item (triangle/row) index, output port,
    element index within the port's shape, and both raw values."""

    item: int
    port: str
    index: tuple
    rtl: int
    model: int
    count: int = 0          # total number of differing elements

    def describe(self, fmt=None) -> str:
        real = ""
        if fmt is not None:
            real = f" (rtl {self.rtl * fmt.ulp:.8g}, model {self.model * fmt.ulp:.8g})"
        return (f"item {self.item}: {self.port}{list(self.index)} rtl raw {self.rtl} != model "
                f"raw {self.model}{real}; {self.count} element(s) differ")


def compare(run: SimRun, expected: dict) -> Mismatch | None:
    """The first mismatch between a simulation's outputs and the model's (``None`` if they
    are identical).  Ports are checked in the order of ``expected``; a wrong ``o_valid`` is
    reported as a mismatch of port ``o_valid``."""
    if run.valid_errors:
        c, g, e = run.valid_errors[0]
        return Mismatch(c, "o_valid", (), g, e, len(run.valid_errors))
    total = 0
    first = None
    for port, want in expected.items():
        have = run.outputs[port]
        want = np.asarray(want)
        if have.shape != want.shape:
            raise ValueError(f"{port}: RTL gave shape {have.shape}, model {want.shape}")
        bad = np.argwhere(have != want)
        total += len(bad)
        if len(bad) and first is None:
            idx = tuple(int(i) for i in bad[0])
            first = Mismatch(idx[0], port, idx[1:], int(have[idx]), int(want[idx]))
    if first is not None:
        first.count = total
    return first


def expected(dut, inputs: dict) -> dict:
    """The fast model's outputs for ``inputs``, keyed by output port: for the processor
    through the public batch API (:func:`model.api.run_raw`), for other blocks through the
    block's :meth:`model` (the same :mod:`model.blocks` function on numpy integers)."""
    from .blocks import Processor
    if isinstance(dut, Processor):
        from ..model.api import run_raw
        res = run_raw({k[2:]: np.asarray(v) for k, v in inputs.items()}, dut.cfg)
        return {"o_normals": res.normals, "o_diffuse": res.diffuse,
                "o_specular": res.specular, "o_flag": res.flag.astype(np.int64)}
    return dut.model(inputs)


def random_raw(dut, n: int, rng: np.random.Generator) -> dict:
    """``n`` items of uniformly random raw words over each input's full format range (non-unit
    normals, out-of-range light words: exercises saturation/wrap and the flag)."""
    out = {}
    for name in dut.inputs:
        e = dut.elements[name]
        out[name] = rng.integers(e.fmt.min_raw, e.fmt.max_raw, size=(n,) + e.shape,
                                 endpoint=True, dtype=np.int64)
    return out


def stimulus(dut, n: int, seed: int = 0, raw_fraction: float = 0.0) -> dict:
    """Seeded inputs for ``n`` items of ``dut``, each input made as its :class:`rtl.blocks.Port`
    declares (``source``), from ``n`` random triangles within ``theta_max`` and random lights
    (``model.triangles``, quantised by :func:`model.api.quantise_inputs`):

    - ``na``, ``nb``, ``nc``, ``l``, ``h``, ``il``, ``ka``, ``kd``, ``ks``: that quantised input
      (so the basic block and the dichotomy get the triangle's edge AB, the shading unit
      vertex A and the light);
    - ``trace:<signal>``: the signal the model computes for the basic block of edge AB
      (``a``, ``b``: its ends), for the polynomial, Chebyshev, ``n2`` and ``nk`` units;
    - ``mid_bc``: the normalised midpoint of B and C (the matrix block's fourth corner);
    - ``lerp_p``: one interpolated, unnormalised point of the baseline's row AB (item ``k``
      takes point ``k mod w``).

    A fraction ``raw_fraction`` of the items (at the end) are replaced by :func:`random_raw`
    words."""
    from ..model.api import quantise_inputs
    from ..model.fixed import IntBackend
    from ..model import blocks as mb
    from ..model.triangles import random_lights, random_triangles
    cfg = dut.cfg
    tris = random_triangles(n, cfg.theta_max_deg, seed=seed)
    light = random_lights(tris, seed=seed)
    q = quantise_inputs(tris, cfg, light)
    fn = cfg.derived.formats["normal"]
    cache = {}

    def bb_trace():
        if "trace" not in cache:
            be = IntBackend(cfg.rounding, cfg.overflow, trace=True)
            mb.basic_block(be, cfg, be.value(q["na"], fn), be.value(q["nb"], fn))
            cache["trace"] = dict(be.trace, a=q["na"], b=q["nb"])
        return cache["trace"]

    def make(src):
        if src in q:
            return q[src]
        if src.startswith("trace:"):
            return bb_trace()[src[6:]]
        if src.startswith("shade:"):            # per-triangle shading inputs (shade_inputs)
            if "shade" not in cache:
                be = IntBackend(cfg.rounding, cfg.overflow)
                v = lambda k, f: be.value(q[k], cfg.derived.formats[f])  # noqa: E731
                l, h, k = mb.shade_inputs(be, cfg, v("l", "normal"), v("h", "normal"),
                                          *(v(x, "light") for x in ("il", "ka", "kd", "ks")))
                cache["shade"] = {"l": l.raw, "h": h.raw,
                                  **{f"il{c}": x.raw for c, x in zip("ads", k) if len(k) == 3}}
            return cache["shade"][src[6:]]
        if src == "mid_bc":
            mid = tris[:, 1] + tris[:, 2]
            mid /= np.linalg.norm(mid, axis=-1, keepdims=True)
            return quantise_inputs(np.stack([mid, mid, mid], axis=1), cfg)["na"]
        if src == "lerp_p":
            be = IntBackend(cfg.rounding, cfg.overflow, trace=True)
            mb.lerp_row(be, cfg, be.value(q["na"], fn), be.value(q["nb"], fn))
            pts = be.trace["p"]                                  # (n, w, 3): every row point
            return pts[np.arange(n), np.arange(n) % pts.shape[1]]
        raise ValueError(f"{type(dut).__name__}: unknown stimulus source {src!r}")

    ins = {}
    for name in dut.inputs:
        src = dut.ports[name].source
        if src is None:
            raise ValueError(f"{type(dut).__name__}.{name} declares no stimulus source")
        ins[name] = np.array(make(src), dtype=np.int64)
    m = int(round(n * raw_fraction))
    if m:
        rnd = random_raw(dut, m, np.random.default_rng(seed + 104729))
        for p in ins:
            ins[p][n - m:] = rnd[p]
    return ins
