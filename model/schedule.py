"""The static schedule of the streaming processor (DESIGN §3 "Buildable processor"): which
unit evaluates what in which clock, for R basic-block units time-shared over one triangle's
work and modulo-scheduled across triangles.

One triangle is (with ``n = w - 1``, ``S = 2w - 1``, layout of :func:`model.lattice.lattice_map`):

- 3 dichotomy evaluations (midpoints of AB, AC, BC) on ``DICH_UNITS = 1`` unit;
- 5 column basic-block evaluations, then ``3w - 1`` row evaluations, ``3w + 4`` in all (31 at
  w = 9), on at most ``R`` basic-block units (``Schedule.units``: those the greedy fills; at
  w = 9, R = 31 fills 26, since all 26 rows become ready in the same clock);
- the ``S`` texture rows shaded in chunks of ``P`` points on one bank of ``P`` shade units,
  and emitted as one output beat per texture row ``j = 0 .. S-1``, in order.

Time (clocks of the pipeline's enable, relative to the triangle's start ``tau = 0``, the clock
in which its input is accepted; triangle ``k`` starts at ``k * II``):

- the triangle's inputs are registered in clock 0 and readable from clock 1;
- a unit issued in clock ``t`` (its operands presented in clock ``t``) has its result in clock
  ``t + L`` (``L`` = the unit's latency, 0 = combinational), where a result register captures
  it; the result is readable from clock ``t + L + 1``.  Each result register is written once
  per II; a value read ``d`` clocks after its capture sits in copy ``(d - 1) // II`` of a chain
  of copies shifted once per II (:meth:`Schedule.copies`), so lifetimes may exceed II;
- the per-triangle shading inputs (``lat["shade_in"]`` present: the configuration rounds L, H
  into the shading format or forms the ``I_l k`` products once per triangle) are one
  evaluation of their own unit, issued in clock :attr:`Schedule.shade_in` = 1 (the inputs
  readable); its results are captured in ``1 + L_i`` and readable from ``2 + L_i``;
- the triangle's out-of-range flag is the OR of every evaluation's flag, formed from clock
  ``flag_time`` on (when the last is readable) through :func:`flag_stages` register levels of
  an OR tree (at most :data:`FLAG_FANIN` inputs per registered OR, :data:`FLAG_LAST` in the
  last) and readable from
  :attr:`Schedule.flag_ready` = ``flag_time + flag_stages + 1``;
- shade chunk ``q`` (texture row ``j``, points ``[k P, (k+1) P)``) issues in clock
  ``shade_start + q``, once every row evaluation it reads (and the per-triangle shading
  inputs, if any) is readable, ``lat["nbuf"]`` clocks later where the row results reach the
  shade bank through normal buffers with a registered write and a synchronous read (2 at
  the DSP-speed level, :func:`rtl.stream.nbuf_stages`); its results are
  captured in ``shade_start + q + L_s``; texture row ``j`` is formed in clock ``push[j]`` =
  one clock after its last chunk's capture, and every beat carries the whole triangle's flag,
  so ``push[0] >= flag_ready``;
- the beat goes into the output buffer (a FIFO in block RAM, in lanes: an input register,
  the block-RAM write, then its read in two registered stages), which presents it
  :data:`OUTPUT_DELAY` = 4
  clocks after ``push[j]``: ``latency = push[0] + OUTPUT_DELAY`` clocks from the input handshake to the first beat's ``valid`` (output never
  stalled).  Nothing in the pipeline ever waits: a triangle is accepted only when the output
  FIFO has room for its ``S`` beats beyond those of every triangle in flight (credits, see
  :func:`fifo_depth`).

Resources per residue ``tau mod II`` (the modulo reservation table): a unit runs at most one
evaluation per residue; the shade bank one chunk; the output buffer one write.  The
initiation interval is ``II = max(S, ceil((3w + 4) / units), 3, Q)`` (one beat per texture row,
enough unit slots, the shade chunks ``Q``); ``P`` is the smallest bank for which the ``Q``
chunks fit in ``S``-or-more clocks (:func:`shade_units`).  The schedule is built greedily
(:func:`build`: evaluations in dependency and output order, each at its earliest clock with a
free unit residue) and checked independently of the construction (:func:`check`).
"""
from __future__ import annotations

import math
from functools import lru_cache
from dataclasses import dataclass, field, replace

from .lattice import lattice_map

__all__ = ["DICH_UNITS", "DICH_EDGES", "Op", "Chunk", "Schedule", "ScheduleError",
           "evaluations", "bb_evaluations", "row_points", "shade_units", "initiation_interval",
           "build", "check", "from_config", "has_shade_inputs", "OUTPUT_DELAY", "CREDIT_DELAY", "FLAG_FANIN", "FLAG_LAST", "flag_stages", "credits_needed", "fifo_depth"]

#: inputs per OR of a register level of the triangle's flag tree (one LUT4); the last OR,
#: captured with the flag, takes up to :data:`FLAG_LAST` (two LUT4 levels); :func:`flag_stages`
FLAG_FANIN = 4
FLAG_LAST = 16


def flag_stages(n: int) -> int:
    """Register levels of the OR tree over ``n`` evaluation flags: each level ORs groups of
    :data:`FLAG_FANIN` into registers until at most :data:`FLAG_LAST` remain, whose OR is
    captured with the flag (34 flags at w = 9: 9 registers, 1 level).  (Each level can
    delay the first beat by a clock, and one clock more moved the main job's normal-buffer
    lifetimes past a bank boundary: 2 levels cost it 504 more DPR16X4 and 3,100 LUT4.)"""
    k = 0
    while n > FLAG_LAST:
        n = -(-n // FLAG_FANIN)
        k += 1
    return k


#: clocks from a beat's clock ``push[j]`` to its ``valid``: the output FIFO's input register,
#: block-RAM write, read into the RAM's latch and its output register
#: (``rtl.stream.BeatFIFO.LATENCY`` = 4)
OUTPUT_DELAY = 4

#: clocks from a beat's output handshake to the clock its credit is back in the count the
#: input's ``ready`` reads, beyond the count's own register: the handshake (``o_row.valid``
#: from the FIFO's lanes, ``o_row.ready`` from the port) is registered before it reaches the
#: credit counter (``rtl.stream``), so no path runs from the output port or the FIFO across
#: the device into the counter's carry chains
CREDIT_DELAY = 1

#: one dichotomy unit: 3 evaluations per triangle always fit in II >= S >= 5 slots
DICH_UNITS = 1
#: the dichotomy evaluations, in issue order: (name of the midpoint, end vertices)
DICH_EDGES = (("M_AB", "A", "B"), ("M_AC", "A", "C"), ("M_BC", "B", "C"))


class ScheduleError(ValueError):
    """A schedule that violates a dependency, a resource or the routing; names the op."""


@dataclass(frozen=True)
class Op:
    """One evaluation: ``kind`` ``dich`` / ``col`` / ``row``, ``index`` within its kind (dich: of
    :data:`DICH_EDGES`; col: of ``lattice_map``'s column pairs; row: of its row pairs), the
    ``unit`` that runs it, its ``issue`` clock and ``dest``, the result register (of the same
    kind) its result is written to (``dest == index`` in a correct schedule)."""

    kind: str
    index: int
    unit: int
    issue: int
    dest: int


@dataclass(frozen=True)
class Chunk:
    """Shade chunk: texture row ``j``, lattice points ``i`` in ``[lo, hi)``, issued at
    ``issue`` on the shade bank (unit ``p`` of the bank shades point ``lo + p``)."""

    j: int
    lo: int
    hi: int
    issue: int


@dataclass(frozen=True)
class Schedule:
    """A complete static schedule (see the module docstring for the time conventions).

    ``lat`` = ``{"dich": L_d, "bb": L_b, "shade": L_s}`` (unit latencies in clocks), with
    ``"shade_in": L_i`` when the configuration has a per-triangle shading stage, whose issue
    clock is then ``shade_in`` (``None`` without the stage), and ``"nbuf": L_n`` when the
    normal buffers between the row evaluations and the shade chunks take clocks of their own
    (a chunk reads a row's result no earlier than ``L_n`` clocks after it is readable; absent:
    0)."""

    w: int
    row_units: int                 # R as configured
    units: int                     # basic-block units used (and instantiated), <= min(R, 3w + 4)
    shade_units: int               # P
    II: int
    lat: dict
    dich: tuple                    # of Op
    cols: tuple
    rows: tuple
    chunks: tuple                  # of Chunk
    push: tuple                    # clock of the output-buffer write of texture row j
    flag_time: int
    latency: int = field(default=0)
    shade_in: int | None = field(default=None)

    @property
    def S(self) -> int:
        return 2 * self.w - 1

    @property
    def ops(self) -> tuple:
        return self.dich + self.cols + self.rows

    @property
    def flag_ready(self) -> int:
        """First clock at which the triangle's flag is readable (:func:`flag_stages`)."""
        return self.flag_time + flag_stages(len(self.ops)) + 1

    def ready(self, op: Op) -> int:
        """First clock at which ``op``'s result is readable."""
        return op.issue + self.lat["dich" if op.kind == "dich" else "bb"] + 1

    def copies(self, written: int, read: int) -> int:
        """Index of the register copy that holds, in clock ``read``, a value captured in
        clock ``written`` (``read > written``)."""
        if read <= written:
            raise ScheduleError(f"value captured in clock {written} read in clock {read}")
        return (read - written - 1) // self.II

    def to_json(self) -> dict:
        return {"row_units": self.row_units, "units": self.units, "dichotomy_units": DICH_UNITS,
                "shade_units": self.shade_units, "initiation_interval": self.II,
                "latency": self.latency, "unit_latency": dict(self.lat),
                "flag_time": self.flag_time, "push": list(self.push),
                "shade_in": self.shade_in,
                "ops": [{"kind": o.kind, "index": o.index, "unit": o.unit, "issue": o.issue,
                         "dest": o.dest} for o in self.ops],
                "chunks": [{"j": c.j, "lo": c.lo, "hi": c.hi, "issue": c.issue}
                           for c in self.chunks]}


def evaluations(w: int):
    """``(dich, cols, rows)``: the sources of every evaluation of one triangle by name.
    dich: ``(midpoint, a, b)``; cols: ``(top, bottom)`` point names; rows: ``(left column,
    right column, row within the column)``."""
    col_pairs, row_pairs, _, _ = lattice_map(w)
    return DICH_EDGES, tuple(col_pairs), tuple(row_pairs)


def bb_evaluations(w: int) -> int:
    """Basic-block evaluations of one triangle: 5 columns + ``3w - 1`` rows = ``3w + 4``."""
    _, cols, rows = evaluations(w)
    return len(cols) + len(rows)


@lru_cache(maxsize=None)
def row_points(w: int) -> tuple:
    """``(count, sources)`` per texture row ``j``: the number of lattice points inside the
    triangle (they are ``i = 0 .. count-1``) and, per point, ``(row evaluation, t)`` it is
    taken from."""
    _, _, gather, valid = lattice_map(w)
    S = 2 * w - 1
    out = []
    for j in range(S):
        cnt = int(valid[j].sum())
        if not valid[j, :cnt].all():
            raise AssertionError(f"row {j}: the valid points are not i = 0 .. {cnt - 1}")
        out.append((cnt, tuple((int(gather[j, i]) // w, int(gather[j, i]) % w)
                               for i in range(cnt))))
    return tuple(out)


@lru_cache(maxsize=None)
def _chunks(w: int, P: int) -> tuple:
    out = []
    for j, (cnt, _) in enumerate(row_points(w)):
        for lo in range(0, cnt, P):
            out.append((j, lo, min(cnt, lo + P)))
    return tuple(out)


def initiation_interval(w: int, units: int, P: int) -> int:
    """II for ``units`` basic-block units and a shade bank of ``P``: one beat per texture row
    (``S``), ``ceil((3w + 4) / units)`` unit slots, 3 dichotomy slots, ``Q(P)`` chunks."""
    return max(2 * w - 1, math.ceil(bb_evaluations(w) / units), len(DICH_EDGES) // DICH_UNITS,
               len(_chunks(w, P)))


def shade_units(w: int, units: int) -> int:
    """The smallest shade bank ``P`` whose chunks fit in the II the row units allow (so the
    shade stage never starves the output and never idles more than it must): at w = 9,
    ``P = 17`` (a texture row per clock) when II = 17 (R >= 2), ``P = 9`` when II = 31 (R = 1:
    26 chunks of <= 9 points)."""
    S = 2 * w - 1
    target = max(S, math.ceil(bb_evaluations(w) / units))
    for P in range(1, S + 1):
        if len(_chunks(w, P)) <= target:
            return P
    return S


def _free(table: dict, unit_count: int, II: int, t: int):
    r = t % II
    for u in range(unit_count):
        if (u, r) not in table:
            return u
    return None


def build(w: int, row_units: int, lat: dict) -> Schedule:
    """The greedy modulo schedule for row length ``w``, ``row_units`` basic-block units and
    unit latencies ``lat`` (``dich``, ``bb``, ``shade``, each >= 0; ``shade_in`` >= 0 if the
    configuration has a per-triangle shading stage, absent otherwise)."""
    if not isinstance(row_units, int) or row_units < 1:
        raise ScheduleError(f"row_units must be a positive integer, not {row_units!r}")
    unknown = set(lat) - {"dich", "bb", "shade", "shade_in", "nbuf"}
    if unknown:
        raise ScheduleError(f"unknown unit latencies {sorted(unknown)}")
    for k in ("dich", "bb", "shade") + tuple(k for k in ("shade_in", "nbuf") if k in lat):
        if not isinstance(lat.get(k), int) or lat[k] < 0:
            raise ScheduleError(f"unit latency {k!r} must be a non-negative integer, not "
                                f"{lat.get(k)!r}")
    dich_src, col_src, row_src = evaluations(w)
    n_bb = bb_evaluations(w)
    units = min(row_units, n_bb)
    P = shade_units(w, units)
    II = initiation_interval(w, units, P)
    Ld, Lb, Ls = lat["dich"], lat["bb"], lat["shade"]
    # dichotomies: one unit, consecutive clocks from 1 (inputs readable)
    dich = tuple(Op("dich", d, d % DICH_UNITS, 1 + d // DICH_UNITS, d) for d in range(len(dich_src)))
    ready = {"A": 1, "B": 1, "C": 1}
    for op in dich:
        ready[dich_src[op.index][0]] = op.issue + Ld + 1
    table = {}

    def place(kind, index, earliest):
        t = earliest
        while True:
            u = _free(table, units, II, t)
            if u is not None:
                table[(u, t % II)] = (kind, index)
                return Op(kind, index, u, t, index)
            t += 1

    cols = []
    order = sorted(range(len(col_src)), key=lambda c: (max(ready[p] for p in col_src[c]), c))
    col_ready = {}
    for c in order:
        op = place("col", c, max(ready[p] for p in col_src[c]))
        cols.append(op)
        col_ready[c] = op.issue + Lb + 1
    cols.sort(key=lambda o: o.index)
    # rows in the order the texture rows are emitted
    pts = row_points(w)
    row_order = []
    for _, src in pts:
        for r, _ in src:
            if r not in row_order:
                row_order.append(r)
    assert sorted(row_order) == list(range(len(row_src)))
    rows = []
    for r in row_order:
        lc, rc, _ = row_src[r]
        rows.append(place("row", r, max(col_ready[lc], col_ready[rc])))
    rows.sort(key=lambda o: o.index)
    # the greedy fills the lowest-numbered free unit: units beyond what the dependencies keep
    # busy stay empty and are not instantiated
    units = 1 + max(o.unit for o in cols + rows)
    row_ready = {o.index: o.issue + Lb + 1 for o in rows}
    flag_time = max([o.issue + Ld + 1 for o in dich] + [o.issue + Lb + 1 for o in cols + rows])
    chunks = _chunks(w, P)
    last = {}
    for q, (j, lo, hi) in enumerate(chunks):
        last[j] = q
    # the per-triangle shading inputs: one evaluation in clock 1 (the inputs readable); no
    # chunk before its results are
    shade_in = 1 if "shade_in" in lat else None
    start = 0 if shade_in is None else shade_in + lat["shade_in"] + 1
    nbuf = lat.get("nbuf", 0)
    for q, (j, lo, hi) in enumerate(chunks):
        need = max(row_ready[pts[j][1][i][0]] for i in range(lo, hi)) + nbuf
        start = max(start, need - q)
    # every beat carries the flag: push[0] = start + last[0] + Ls + 1 >= flag_ready
    fs = flag_stages(len(dich) + len(cols) + len(rows))
    start = max(start, flag_time + fs - last[0] - Ls)
    chunk_ops = tuple(Chunk(j, lo, hi, start + q) for q, (j, lo, hi) in enumerate(chunks))
    push = tuple(start + last[j] + Ls + 1 for j in range(2 * w - 1))
    s = Schedule(w, row_units, units, P, II, dict(lat), dich, tuple(cols), tuple(rows),
                 chunk_ops, push, flag_time, push[0] + OUTPUT_DELAY, shade_in)
    check(s)
    return s


def check(s: Schedule) -> None:
    """Verify a schedule from first principles; raise :class:`ScheduleError` naming the first
    violation.  Checked: every evaluation present exactly once and routed to its own result
    register; every operand readable (written and not yet overwritten: the copy chains
    cover any lifetime, so only "readable" is a constraint) at the stated unit latencies; no
    unit, shade-bank or output-buffer residue used twice; every lattice point inside the
    triangle shaded once; beats in row order within one II; the flag formed after every
    evaluation's flag is readable and before the first beat; II at least one beat per row;
    the per-triangle shading inputs, when the latencies have the stage, issued once its
    inputs are readable and readable before every shade chunk."""
    w, II = s.w, s.II
    dich_src, col_src, row_src = evaluations(w)
    S = 2 * w - 1
    if II < S:
        raise ScheduleError(f"II = {II} < S = {S}: one beat per texture row does not fit")
    for kind, ops, n in (("dich", s.dich, len(dich_src)), ("col", s.cols, len(col_src)),
                         ("row", s.rows, len(row_src))):
        idx = sorted(o.index for o in ops)
        if idx != list(range(n)):
            raise ScheduleError(f"{kind} evaluations scheduled {idx}, expected each of 0..{n - 1} "
                                f"once")
        for o in ops:
            if o.kind != kind:
                raise ScheduleError(f"{o} listed among the {kind} evaluations")
            if o.dest != o.index:
                raise ScheduleError(f"{kind} evaluation {o.index} (unit {o.unit}, clock "
                                    f"{o.issue}) is routed to result register {o.dest}")
    # resources
    seen = {}
    for o in s.dich:
        if not 0 <= o.unit < DICH_UNITS:
            raise ScheduleError(f"dich {o.index} on unit {o.unit}: only {DICH_UNITS} dichotomy unit(s)")
        key = ("dich", o.unit, o.issue % II)
        if key in seen:
            raise ScheduleError(f"dichotomy unit {o.unit} runs {seen[key]} and dich {o.index} in "
                                f"residue {o.issue % II}")
        seen[key] = f"dich {o.index}"
    for o in s.cols + s.rows:
        if not 0 <= o.unit < s.units:
            raise ScheduleError(f"{o.kind} {o.index} on unit {o.unit}: only {s.units} unit(s)")
        key = ("bb", o.unit, o.issue % II)
        if key in seen:
            raise ScheduleError(f"unit {o.unit} runs {seen[key]} and {o.kind} {o.index} in the "
                                f"same residue {o.issue % II} (mod II = {II})")
        seen[key] = f"{o.kind} {o.index}"
    # dependencies
    avail = {"A": 1, "B": 1, "C": 1}
    for o in s.dich:
        _, a, b = dich_src[o.index]
        if o.issue < max(avail[a], avail[b]):
            raise ScheduleError(f"dich {o.index} issued in clock {o.issue} before its inputs")
    for o in s.dich:
        avail[dich_src[o.index][0]] = s.ready(o)
    col_ready = {}
    for o in s.cols:
        top, bot = col_src[o.index]
        need = max(avail[top], avail[bot])
        if o.issue < need:
            raise ScheduleError(f"col {o.index} ({top}->{bot}) issued in clock {o.issue}, its "
                                f"inputs are readable from clock {need}")
        col_ready[o.index] = s.ready(o)
    row_ready = {}
    for o in s.rows:
        lc, rc, j = row_src[o.index]
        need = max(col_ready[lc], col_ready[rc])
        if o.issue < need:
            raise ScheduleError(f"row {o.index} (columns {lc}, {rc}, j = {j}) issued in clock "
                                f"{o.issue}, its columns are readable from clock {need}")
        row_ready[o.index] = s.ready(o)
    flag_need = max([s.ready(o) for o in s.ops])
    if s.flag_time < flag_need:
        raise ScheduleError(f"flag formed in clock {s.flag_time}, the last evaluation flag is "
                            f"readable from clock {flag_need}")
    # the per-triangle shading inputs
    if "shade_in" in s.lat:
        if not isinstance(s.shade_in, int) or s.shade_in < 1:
            raise ScheduleError(f"per-triangle shading inputs issued in clock {s.shade_in!r}; the "
                                f"triangle's inputs are readable from clock 1")
        si_ready = s.shade_in + s.lat["shade_in"] + 1
        for c in s.chunks:
            if c.issue < si_ready:
                raise ScheduleError(f"shade chunk {c} issued in clock {c.issue}, the per-triangle "
                                    f"shading inputs are readable from clock {si_ready}")
    elif s.shade_in is not None:
        raise ScheduleError(f"per-triangle shading inputs issued in clock {s.shade_in} but the "
                            f"unit latencies {s.lat} have no shade_in stage")
    # shading: every inside point exactly once, after its row is readable; one chunk per residue
    pts = row_points(w)
    covered = {}
    res = {}
    if not 1 <= s.shade_units <= S:
        raise ScheduleError(f"shade bank of {s.shade_units} units")
    for c in s.chunks:
        if not (0 <= c.j < S and 0 <= c.lo < c.hi <= pts[c.j][0] and c.hi - c.lo <= s.shade_units):
            raise ScheduleError(f"shade chunk {c} outside row {c.j}'s {pts[c.j][0]} points or "
                                f"wider than the bank ({s.shade_units})")
        if c.issue % II in res:
            raise ScheduleError(f"shade bank runs {res[c.issue % II]} and {c} in one residue")
        res[c.issue % II] = c
        for i in range(c.lo, c.hi):
            if (c.j, i) in covered:
                raise ScheduleError(f"lattice point (i={i}, j={c.j}) shaded twice")
            covered[(c.j, i)] = c
            r = pts[c.j][1][i][0]
            if c.issue < row_ready[r] + s.lat.get("nbuf", 0):
                raise ScheduleError(f"shade chunk {c} reads row {r} in clock {c.issue}, readable "
                                    f"from {row_ready[r]}" + (f" + {s.lat['nbuf']} (normal "
                                    f"buffer)" if s.lat.get("nbuf") else ""))
    for j, (cnt, _) in enumerate(pts):
        for i in range(cnt):
            if (j, i) not in covered:
                raise ScheduleError(f"lattice point (i={i}, j={j}) never shaded")
    # beats
    if len(s.push) != S:
        raise ScheduleError(f"{len(s.push)} beats, expected {S}")
    for j in range(S):
        done = max(c.issue + s.lat["shade"] + 1 for c in s.chunks if c.j == j)
        if s.push[j] < done:
            raise ScheduleError(f"beat {j} written in clock {s.push[j]} before its shading is "
                                f"readable (clock {done})")
        Ls = s.lat["shade"]
        for c in (c for c in s.chunks if c.j == j):
            for o in s.chunks:              # every write of an overlapping chunk, any triangle
                if o.hi <= c.lo or o.lo >= c.hi:
                    continue
                for m in (-1, 0, 1):
                    t = o.issue + Ls + m * II
                    if (o is not c or m) and c.issue + Ls < t < s.push[j]:
                        raise ScheduleError(f"beat {j} read in clock {s.push[j]} after {o} "
                                            f"(triangle {m:+d}) overwrote its shade results")
        if j and s.push[j] <= s.push[j - 1]:
            raise ScheduleError(f"beat {j} written in clock {s.push[j]}, not after beat {j - 1} "
                                f"({s.push[j - 1]})")
    if s.push[-1] - s.push[0] >= II:
        raise ScheduleError(f"beats span {s.push[-1] - s.push[0] + 1} clocks >= II = {II}: the "
                            f"next triangle's beats would interleave")
    if s.push[0] < s.flag_ready:
        raise ScheduleError(f"beat 0 written in clock {s.push[0]}, the flag is readable from "
                            f"{s.flag_ready}")
    if s.latency != s.push[0] + OUTPUT_DELAY:
        raise ScheduleError(f"latency {s.latency} != first beat write {s.push[0]} + "
                            f"{OUTPUT_DELAY}")


def credits_needed(s: Schedule) -> int:
    """Output-FIFO entries that let the processor take a triangle every ``II`` clocks when the
    output is never stalled.  A triangle taken in clock ``a`` reserves ``S`` credits; beat
    ``j`` leaves in clock ``a + push[j] + OUTPUT_DELAY`` at full rate and its credit is back in
    the count :data:`CREDIT_DELAY` clocks later.  A slot start ``c`` sees the credits of the
    triangles taken ``m = 1, 2, ...`` slots earlier whose beats' credits are not back before
    ``c`` (``push[j] + OUTPUT_DELAY + CREDIT_DELAY >= m II``) and needs room for ``S`` more:
    ``S + sum over m >= 1 of #{j : push[j] + OUTPUT_DELAY + CREDIT_DELAY >= m II}``.  Exact:
    with one entry fewer some slot at full rate finds no room."""
    return len(s.push) + sum((p + OUTPUT_DELAY + CREDIT_DELAY) // s.II for p in s.push)


def fifo_depth(s: Schedule) -> int:
    """The output FIFO's depth: :func:`credits_needed` rounded up to a power of two (the block
    RAM's depth is one anyway).  A smaller FIFO (at least ``S``) loses nothing either, only
    throughput: the input waits for credits."""
    return 1 << (credits_needed(s) - 1).bit_length()


def from_config(cfg, lat: dict) -> Schedule:
    """The schedule of configuration ``cfg`` (``cfg.row_units``, ``cfg.w``) at unit latencies
    ``lat`` (those of the RTL units at ``cfg.pipeline``); ``lat`` has ``shade_in`` exactly
    when the configuration has per-triangle shading inputs (``shade_frac != 0`` or
    ``shade_products = triangle``)."""
    needs = has_shade_inputs(cfg)
    if needs != ("shade_in" in lat):
        raise ScheduleError(f"configuration {cfg.name!r} (shade_frac = {cfg.shade_frac}, "
                            f"shade_products = {cfg.shade_products!r}) "
                            f"{'needs a' if needs else 'has no'} per-triangle shading stage "
                            f"(unit latency 'shade_in'); unit latencies {lat}")
    return build(cfg.w, cfg.row_units, lat)


def has_shade_inputs(cfg) -> bool:
    """Whether ``cfg`` forms shading inputs once per triangle
    (:func:`model.blocks.shade_inputs`: L, H rounded into ``shade``, the ``I_l k`` products)."""
    return cfg.shade_frac != 0 or cfg.shade_products == "triangle"


def corrupt_swap_rows(s: Schedule, a: int, b: int) -> Schedule:
    """A deliberately wrong variant for tests: row evaluations ``a`` and ``b`` swap their
    result registers (each unit's output routed to the other's row)."""
    rows = tuple(replace(o, dest=b) if o.index == a else replace(o, dest=a) if o.index == b
                 else o for o in s.rows)
    return replace(s, rows=rows)
