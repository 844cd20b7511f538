"""The static schedule of the streaming processor (model/schedule.py).

Besides :func:`model.schedule.check` (the schedule's own first-principles check), every
schedule here is replayed by :func:`_replay`, an independent clock-by-clock simulation of
overlapping triangles in absolute time: every register write is tagged with (triangle,
value), every unit use with (triangle, op), and every read must find its own triangle's value
(so the copy chains, the residues and the latencies are checked without the residue algebra
the scheduler uses).  Expected II and shade-bank sizes are worked out by hand in the tests.
"""
import math

import pytest

from chebyshade.model import ConfigError, preset
from chebyshade.model import schedule as ms
from chebyshade.model.lattice import lattice_map

LATS = [{"dich": 0, "bb": 0, "shade": 0}, {"dich": 1, "bb": 1, "shade": 1},
        {"dich": 2, "bb": 4, "shade": 2}, {"dich": 7, "bb": 12, "shade": 7},
        {"dich": 12, "bb": 23, "shade": 9}]


def _replay(s, triangles=6):
    """Simulate ``triangles`` overlapping triangles clock by clock; raise AssertionError on a
    read that finds another triangle's (or another value's) data, or a unit used twice."""
    II = s.II
    dich_src, col_src, row_src = ms.evaluations(s.w)
    pts = ms.row_points(s.w)
    L = {"dich": s.lat["dich"], "col": s.lat["bb"], "row": s.lat["bb"]}
    events = {}            # absolute clock -> list of (order, action)

    def ev(t, order, fn):
        events.setdefault(t, []).append((order, fn))

    regs = {}              # value name -> {clock written: tag}; reads pick the latest write < t

    def write(name, tag, t):
        regs.setdefault(name, []).append((t, tag))

    # the triangle's flag: read at flag_time, through the OR tree's register levels, captured
    # in flag_ready - 1
    written = {"tri": 0, "tri_flag": s.flag_ready - 1}
    if s.shade_in is not None:
        written["shade_in"] = s.shade_in + s.lat["shade_in"]
    for o in s.ops:
        nm = dich_src[o.dest][0] if o.kind == "dich" else f"{o.kind}{o.dest}"
        written[nm] = o.issue + L[o.kind]
        written[f"flag_{o.kind}{o.dest}"] = o.issue + L[o.kind]
    # the normal buffers (lat["nbuf"]): the shade chunks and the beats read a row's result
    # through a copy of it that lands nbuf clocks after the row's own register
    nbuf = s.lat.get("nbuf", 0)
    row_src_name = (lambda r: f"nrow{r}") if nbuf else (lambda r: f"row{r}")
    for o in s.rows:
        if nbuf:
            written[f"nrow{o.dest}"] = o.issue + L["row"] + nbuf

    def read(name, t, want):
        """The register chain of ``name`` keeps its writes; the hardware reads, in clock
        ``t`` of a triangle, copy ``s.copies(written, t)`` (0 = latest write before ``t``).
        Single registers (``px``: the beat assembly) have one copy."""
        k = want if isinstance(want, int) else want[0]
        if k >= triangles:
            return                  # a triangle simulated only for its writes
        checked[0] += 1
        hist = sorted(((tw, tag) for tw, tag in regs.get(name, []) if tw < t), reverse=True)
        copy = 0
        if name in written:
            rel = t - k * II           # the RTL's rule (rtl.stream), also for a wrong schedule
            copy = max(0, (rel - written[name] - 1) // II)
        assert len(hist) > copy, f"{name} read in clock {t} before its write (want {want})"
        tag = hist[copy][1]
        assert tag == want, f"{name} read in clock {t} (copy {copy}) holds {tag}, want {want}"

    busy = {}
    checked = [0]

    def use(unit, t, tag):
        assert (unit, t) not in busy, f"{unit} in clock {t}: {busy[(unit, t)]} and {tag}"
        busy[(unit, t)] = tag

    # the hardware writes every register once per II, bubble or not: later triangles' writes
    # exist (and overwrite), so they are simulated too; only the first ``triangles`` are read
    extra = (s.latency + max(s.lat.values())) // II + 2

    for k in range(triangles + extra):
        base = k * II
        ev(base, 0, lambda k=k, t=base: write("tri", k, t))
        for o in s.dich:
            _, a, b = dich_src[o.index]
            t = base + o.issue
            ev(t, 1, lambda k=k, t=t: read("tri", t, k))
            ev(t, 1, lambda k=k, t=t, o=o: use(("dich", o.unit), t, (k, "dich", o.index)))
            ev(t + L["dich"], 2, lambda k=k, t=t + L["dich"], o=o:
               write(dich_src[o.dest][0], (k, dich_src[o.index][0]), t))
        for o in s.cols:
            t = base + o.issue
            for p in col_src[o.index]:
                name = "tri" if p in "ABC" else p
                want = k if p in "ABC" else (k, p)
                ev(t, 1, lambda t=t, name=name, want=want: read(name, t, want))
            ev(t, 1, lambda k=k, t=t, o=o: use(("bb", o.unit), t, (k, "col", o.index)))
            ev(t + L["col"], 2, lambda k=k, t=t + L["col"], o=o: write(f"col{o.dest}", (k, "col", o.index), t))
        for o in s.rows:
            t = base + o.issue
            lc, rc, _ = row_src[o.index]
            for c in (lc, rc):
                ev(t, 1, lambda k=k, t=t, c=c: read(f"col{c}", t, (k, "col", c)))
            ev(t, 1, lambda k=k, t=t, o=o: use(("bb", o.unit), t, (k, "row", o.index)))
            ev(t + L["row"], 2, lambda k=k, t=t + L["row"], o=o: write(f"row{o.dest}", (k, "row", o.index), t))
            if nbuf:
                tn = t + L["row"] + nbuf
                ev(tn, 2, lambda k=k, tn=tn, o=o: write(f"nrow{o.dest}", (k, "row", o.index), tn))
        for o in s.ops:
            t = base + o.issue + L[o.kind]
            ev(t, 2, lambda k=k, t=t, o=o: write(f"flag_{o.kind}{o.dest}", (k, o.kind, o.index), t))
            ev(base + s.flag_time, 1, lambda k=k, t=base + s.flag_time, o=o:
               read(f"flag_{o.kind}{o.index}", t, (k, o.kind, o.index)))
        ev(base + s.flag_ready - 1, 2, lambda k=k, t=base + s.flag_ready - 1: write("tri_flag", k, t))
        if s.shade_in is not None:            # the per-triangle shading inputs' unit
            t = base + s.shade_in
            ev(t, 1, lambda k=k, t=t: read("tri", t, k))
            ev(t, 1, lambda k=k, t=t: use("shade_in", t, k))
            tw = t + s.lat["shade_in"]
            ev(tw, 2, lambda k=k, tw=tw: write("shade_in", k, tw))
        for c in s.chunks:
            t = base + c.issue
            ev(t, 1, lambda k=k, t=t: read("tri", t, k))
            ev(t, 1, lambda k=k, t=t, c=c: use("shade", t, (k, c.j, c.lo)))
            if s.shade_in is not None:
                ev(t, 1, lambda k=k, t=t: read("shade_in", t, k))
            for i in range(c.lo, c.hi):
                r = pts[c.j][1][i][0]
                ev(t, 1, lambda k=k, t=t, r=r: read(row_src_name(r), t, (k, "row", r)))
                tw = t + s.lat["shade"]
                ev(tw, 2, lambda k=k, tw=tw, i=i, c=c: write(f"px{i}", (k, c.j), tw))
        for j in range(s.S):
            t = base + s.push[j]
            ev(t, 1, lambda k=k, t=t, j=j: use("push", t, (k, j)))
            ev(t, 1, lambda k=k, t=t: read("tri_flag", t, k))
            ev(t, 1, lambda k=k, t=t: read("tri", t, k))          # the valid bit
            for i in range(pts[j][0]):
                r = pts[j][1][i][0]
                ev(t, 1, lambda k=k, t=t, i=i, j=j: read(f"px{i}", t, (k, j)))
                ev(t, 1, lambda k=k, t=t, r=r: read(row_src_name(r), t, (k, "row", r)))
    for t in sorted(events):
        for _, fn in sorted(events[t], key=lambda e: e[0]):
            fn()
    # beats leave in order: triangle by triangle, row by row
    order = sorted((k * II + s.push[j], k, j) for k in range(triangles) for j in range(s.S))
    assert [(k, j) for _, k, j in order] == [(k, j) for k in range(triangles) for j in range(s.S)]
    assert checked[0] > triangles * (len(s.ops) + s.S)      # the reads did run


@pytest.mark.parametrize("w", [3, 5, 9, 17])
@pytest.mark.parametrize("lat", LATS, ids=lambda d: "-".join(map(str, d.values())))
def test_every_schedule_is_valid_and_replays(w, lat):
    n_bb = 5 + 3 * w - 1
    for R in sorted({1, 2, 3, 4, 5, 8, 13, 16, 31, n_bb} & set(range(1, 32))):
        s = ms.build(w, R, lat)
        ms.check(s)
        if R in (1, 2, 4, 31) and w < 17:
            _replay(s, triangles=3)
        units = min(R, n_bb)
        # counts from lattice_map, restated: 5 columns, 3w - 1 rows, 3 dichotomies
        _, row_pairs, _, valid = lattice_map(w)
        assert len(s.cols) == 5 and len(s.rows) == len(row_pairs) == 3 * w - 1 and len(s.dich) == 3
        assert s.II == max(2 * w - 1, math.ceil(n_bb / units))
        shaded = sorted((c.j, i) for c in s.chunks for i in range(c.lo, c.hi))
        assert shaded == sorted((j, i) for j in range(2 * w - 1) for i in range(2 * w - 1) if valid[j, i])
        assert s.units <= units and {o.unit for o in s.cols + s.rows} == set(range(s.units))
        if R <= math.ceil(n_bb / (2 * w - 1)) + 0 or R == 2:
            assert s.units == units             # every unit needed to fit II


@pytest.mark.slow
@pytest.mark.parametrize("lat", LATS, ids=lambda d: "-".join(map(str, d.values())))
def test_w17_schedules_replay(lat):
    for R in (1, 2, 4, 31):
        _replay(ms.build(17, R, lat), triangles=4)


def test_w9_initiation_interval_and_banks_by_hand():
    """w = 9: 31 evaluations; R = 1 -> II = 31 and 26 chunks of <= 9 points (9 texture rows of
    17 points need 2 each, 8 rows of 9 one each) on a bank of 9; R >= 2 -> ceil(31/2) = 16 <= 17
    = S, so II = 17 and a whole row (17 points) per clock."""
    lat = LATS[1]
    s1 = ms.build(9, 1, lat)
    assert (s1.II, s1.shade_units, len(s1.chunks)) == (31, 9, 26)
    for R in (2, 3, 4, 8, 16, 31):
        s = ms.build(9, R, lat)
        assert (s.II, s.shade_units, len(s.chunks)) == (17, 17, 17)
    # R = 31: the rows of all three matrix blocks wait for the columns through M_BC, the last
    # midpoint (columns 1, 2, 4), so all 26 become ready in one clock and need 26 units
    assert ms.build(9, 31, lat).units == 26
    assert ms.build(9, 31, LATS[4]).units == 26


def test_latency_is_first_beat_and_grows_with_unit_latency():
    for R in (1, 2, 4, 31):
        prev = -1
        for lat in LATS:
            s = ms.build(9, R, lat)
            assert s.latency == s.push[0] + ms.OUTPUT_DELAY
            # lower bound from the dependency chain alone: inputs (1) -> dich -> column -> row ->
            # shade -> beat, each unit's latency + 1 clock of result register
            chain = 1 + (lat["dich"] + 1) + 2 * (lat["bb"] + 1) + (lat["shade"] + 1) + 1
            assert s.latency >= chain
            assert s.latency >= prev
            prev = s.latency


def test_fully_parallel_needs_no_waiting():
    """R = 31 at w = 9: every evaluation has its own unit, so each issues as soon as its
    inputs are readable (midpoints on the one dichotomy unit in clocks 1, 2, 3)."""
    lat = LATS[3]
    s = ms.build(9, 31, lat)
    ready = {"A": 1, "B": 1, "C": 1}
    for o in s.dich:
        ready[ms.DICH_EDGES[o.index][0]] = o.issue + lat["dich"] + 1
    _, cols, rows = ms.evaluations(9)
    for o in s.cols:
        assert o.issue == max(ready[p] for p in cols[o.index])
    colr = {o.index: o.issue + lat["bb"] + 1 for o in s.cols}
    for o in s.rows:
        lc, rc, _ = rows[o.index]
        assert o.issue == max(colr[lc], colr[rc])


def _same_clock_rows(s):
    by = {}
    for o in s.rows:
        by.setdefault(o.issue, []).append(o)
    return next(v for v in by.values() if len(v) >= 2)


@pytest.mark.parametrize("corruption", ["swap_dest", "row_too_early", "unit_clash", "missing",
                                        "beat_before_flag", "beats_out_of_order"])
def test_corrupted_schedule_is_caught(corruption):
    from dataclasses import replace
    s = ms.build(9, 4, LATS[2])
    if corruption == "swap_dest":
        a, b = _same_clock_rows(s)[:2]
        bad = ms.corrupt_swap_rows(s, a.index, b.index)
        msg = "routed to result register"
    elif corruption == "row_too_early":
        o = s.rows[0]
        bad = replace(s, rows=(replace(o, issue=o.issue - 1),) + s.rows[1:])
        msg = "issued in clock|same residue"
    elif corruption == "unit_clash":
        o0, o1 = s.rows[0], s.rows[-1]
        bad = replace(s, rows=s.rows[:-1] + (replace(o1, unit=o0.unit, issue=o0.issue + s.II * 2),))
        msg = "same residue"
    elif corruption == "missing":
        bad = replace(s, rows=s.rows[:-1])
        msg = "row evaluations scheduled"
    elif corruption == "beat_before_flag":
        bad = replace(s, flag_time=s.push[0])
        msg = "flag"
    else:
        p = list(s.push)
        p[3], p[4] = p[4], p[3]
        bad = replace(s, push=tuple(p))
        msg = "beat"
    with pytest.raises(ms.ScheduleError, match=msg):
        ms.check(bad)
    if corruption in ("swap_dest", "row_too_early", "unit_clash"):
        with pytest.raises(AssertionError):
            _replay(bad, triangles=4)


def test_bad_arguments_are_named():
    with pytest.raises(ms.ScheduleError, match="row_units"):
        ms.build(9, 0, LATS[0])
    with pytest.raises(ms.ScheduleError, match="'bb'"):
        ms.build(9, 2, {"dich": 0, "bb": -1, "shade": 0})


def test_row_units_config_field():
    cfg = preset("default")
    assert cfg.row_units == 31                      # today's fully parallel reading
    c4 = cfg.replace(row_units=4)
    assert type(c4).from_json(c4.to_json()) == c4
    for bad in (0, 32, 2.5, True, "4"):
        with pytest.raises(ConfigError, match=r"row_units must be an integer in \[1, 31\]"):
            cfg.replace(row_units=bad)
    s = ms.from_config(c4, LATS[1])
    assert s.units == 4 and s.row_units == 4


#: unit latencies with a per-triangle shading stage (shade_frac != 0 or shade_products =
#: triangle): a short one, and one so long that it, not the rows, decides the shading's start
LATS_SI = [{"dich": 0, "bb": 0, "shade": 0, "shade_in": 0},
           {"dich": 2, "bb": 4, "shade": 2, "shade_in": 3},
           {"dich": 2, "bb": 4, "shade": 2, "shade_in": 90}]


@pytest.mark.parametrize("w", [3, 9])
@pytest.mark.parametrize("lat", LATS_SI, ids=lambda d: "-".join(map(str, d.values())))
def test_shade_input_stage_is_scheduled_and_replays(w, lat):
    """The per-triangle shading inputs issue in clock 1 (the triangle readable) on their own
    unit; no shade chunk issues before their results are readable (clock 2 + L_i); the
    replay reads each triangle's own values.  A long stage delays every chunk, and so the
    latency, by exactly what it is late: the first chunk then issues in clock 2 + L_i."""
    plain = {k: v for k, v in lat.items() if k != "shade_in"}
    for R in (1, 2, 4, 31):
        s, s0 = ms.build(w, R, lat), ms.build(w, R, plain)
        ms.check(s)
        _replay(s, triangles=3)
        assert s.shade_in == 1 and s0.shade_in is None
        ready = 2 + lat["shade_in"]
        assert min(c.issue for c in s.chunks) >= ready
        assert (s.II, s.units, s.shade_units) == (s0.II, s0.units, s0.shade_units)
        first0 = min(c.issue for c in s0.chunks)
        late = max(0, ready - first0)
        assert min(c.issue for c in s.chunks) == first0 + late
        assert s.latency == s0.latency + late
        assert s.to_json()["shade_in"] == 1
        if lat["shade_in"] == 90:
            assert late > 0


@pytest.mark.parametrize("corruption", ["chunk_before_shade_in", "stage_without_latency",
                                        "latency_without_stage", "stage_before_inputs"])
def test_shade_input_stage_corruptions_are_caught(corruption):
    from dataclasses import replace
    lat = LATS_SI[1]
    s = ms.build(9, 2, lat)
    if corruption == "chunk_before_shade_in":
        # the stage's results come later than the chunks that read them
        first = min(c.issue for c in s.chunks)
        bad = replace(s, lat={**lat, "shade_in": first - s.shade_in})
        msg = "per-triangle shading inputs are readable from clock"
    elif corruption == "stage_without_latency":
        bad = replace(ms.build(9, 2, LATS[2]), shade_in=1)
        msg = "no shade_in stage"
    elif corruption == "latency_without_stage":
        bad = replace(s, shade_in=None)
        msg = "issued in clock None"
    else:
        bad = replace(s, shade_in=0)
        msg = "readable from clock 1"
    with pytest.raises(ms.ScheduleError, match=msg):
        ms.check(bad)
    if corruption == "chunk_before_shade_in":
        with pytest.raises(AssertionError):
            _replay(bad, triangles=3)


@pytest.mark.parametrize("w", [3, 9])
@pytest.mark.parametrize("lat", [LATS[2], LATS_SI[1], {"dich": 50, "bb": 113, "shade": 25,
                                                        "shade_in": 9}],
                         ids=lambda d: "-".join(map(str, d.values())))
def test_normal_buffer_stages_delay_the_chunks_only(w, lat):
    """``lat["nbuf"]`` = 2 (the DSP-speed level's registered normal-buffer write and
    synchronous reads): every chunk reads its rows no earlier than 2 clocks after they are
    readable, the replay (rows read through a copy landing 2 clocks after the row register)
    finds each triangle's own values, and nothing but the chunks, the beats and the latency
    moves, by at most 2 clocks.  A schedule built without the stages fails the check."""
    from dataclasses import replace
    pts = ms.row_points(w)
    for R in (1, 2, 4, 31):
        s0, s = ms.build(w, R, lat), ms.build(w, R, {**lat, "nbuf": 2})
        ms.check(s)
        _replay(s, triangles=3)
        ready = {o.index: s.ready(o) for o in s.rows}
        for c in s.chunks:
            assert c.issue >= max(ready[pts[c.j][1][i][0]] for i in range(c.lo, c.hi)) + 2
        assert (s.II, s.units, s.shade_units, s.ops, s.flag_time) == \
            (s0.II, s0.units, s0.shade_units, s0.ops, s0.flag_time)
        late = s.latency - s0.latency
        assert 0 <= late <= 2
        assert [c.issue - late for c in s.chunks] == [c.issue for c in s0.chunks]
        assert s.to_json()["unit_latency"]["nbuf"] == 2
        # the schedule without the stages, read through them: a chunk reads a row too early
        # (when the rows, not the flag or the shading inputs, decided the chunks' start)
        if late:
            with pytest.raises(ms.ScheduleError, match=r"\+ 2 \(normal buffer\)"):
                ms.check(replace(s0, lat={**lat, "nbuf": 2}))
            with pytest.raises(AssertionError):
                _replay(replace(s0, lat={**lat, "nbuf": 2}), triangles=3)
    with pytest.raises(ms.ScheduleError, match="'nbuf' must be a non-negative integer"):
        ms.build(w, 1, {**lat, "nbuf": -1})


def test_from_config_needs_the_shade_input_stage_exactly_when_configured():
    cfg = preset("default").replace(row_units=2)
    for kw in ({"shade_frac": -1}, {"shade_products": "triangle"},
               {"shade_frac": -1, "shade_products": "triangle", "spec_table": 12}):
        c = cfg.replace(**kw)
        assert ms.has_shade_inputs(c)
        assert ms.from_config(c, LATS_SI[1]).shade_in == 1
        with pytest.raises(ms.ScheduleError, match="needs a per-triangle shading stage"):
            ms.from_config(c, LATS[2])
    assert not ms.has_shade_inputs(cfg.replace(spec_table=12))
    with pytest.raises(ms.ScheduleError, match="has no per-triangle shading stage"):
        ms.from_config(cfg, LATS_SI[1])
    with pytest.raises(ms.ScheduleError, match="unknown unit latencies"):
        ms.build(9, 2, {**LATS[2], "shade_inn": 1})
    with pytest.raises(ms.ScheduleError, match="'shade_in'"):
        ms.build(9, 2, {**LATS[2], "shade_in": -1})


def test_flag_tree_stages_and_the_first_beat_waits_for_the_flag():
    """The flag's OR tree (4 inputs per registered OR) has as many register levels as it
    takes to bring the evaluation flags down to 16 (the last OR's inputs): none for <= 16,
    one for 17..64 (34 at w = 9: 9 registers), two for 65..256; every schedule's first beat
    comes no earlier than the flag is readable."""
    assert [ms.flag_stages(n) for n in (1, 16, 17, 34, 64, 65, 256, 257)] == [0, 0, 1, 1, 1, 2, 2, 3]
    for w, R in ((9, 1), (9, 2), (3, 1), (5, 4)):
        s = ms.build(w, R, {"dich": 3, "bb": 9, "shade": 4})
        n = len(s.ops)
        assert s.flag_ready == s.flag_time + ms.flag_stages(n) + 1 <= s.push[0]
    assert len(ms.build(9, 1, {"dich": 3, "bb": 9, "shade": 4}).ops) == 34 == 3 + 3 * 9 + 4
