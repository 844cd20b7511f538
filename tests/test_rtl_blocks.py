"""Rung 5: every Amaranth block is bit-identical to the fast model in Amaranth's simulator.

Per configuration of :data:`TABLE` (both presets at pipeline 0 and 3, every form, w = 5 and 9,
narrow and wide widths, both roundings, both overflows, pipeline 0..3; the w = 9 entries are
the two presets because a w = 9 processor costs ~5 s of simulator compilation and ~0.3 s per
combinational triangle; the other knobs are covered at w = 5): >= 2,000 random scanlines for the
basic block, >= 200 matrix blocks, >= 20 triangles for the processor, a few hundred items for
every unit, each fed back to back (one per clock, ``o_valid`` checked every cycle against
``latency``), plus the named extremes of DESIGN §7.5 and uniformly random raw words.  The
basic block's seeded scanlines (and test_w9_rows' items) are split by parity (:data:`HALVES`):
the even half with every extreme in the default tier, the odd half with the extremes again in
the slow tier.
"""
import functools
import inspect
import math

import numpy as np
import pytest
from amaranth.hdl import Shape

from chebyshade.model import blocks as mb
from chebyshade.model import preset
from chebyshade.model.api import quantise_inputs, run_raw
from chebyshade.model.fixed import IntBackend, quantise_raw
from chebyshade.model.triangles import extreme_lights, extreme_triangles, random_lights, rotate_towards

from configs import NARROW, WIDE
from chebyshade.rtl.blocks import (BasicBlock, Cheb, CosPhi, Dichotomy, LerpBlock, LerpRow, MatrixBlock,
                        N2, Nk, Normalise, NormalBlock, Processor, Recip, Shade)
from chebyshade.rtl.sim import compare, expected, random_raw, simulate, stimulus

_D = preset("default")
TABLE = {
    "paper-p0": preset("paper"),
    "paper-p3": preset("paper").replace(pipeline=3),
    "default-p0": _D,
    "default-p3": _D.replace(pipeline=3),
    "rec5-wide-floor-p2": _D.replace(name="rec5w", w=5, form="recurrence", normal_frac=22,
                                     coef_frac=26, rounding="floor", pipeline=2),
    "orth5-wide-p3": WIDE.replace(w=5, pipeline=3),
    "orth5-narrow-floor-wrap-p0": NARROW.replace(w=5, rounding="floor", overflow="wrap"),
    "paper5-narrow-p3": _D.replace(name="paper5", w=5, form="paper", var="c", normal_frac=10,
                                   coef_frac=12, spec_exp=5, out_bits=10, pipeline=3),
    "rec5-narrow-t45-p3": _D.replace(name="rec5", w=5, form="recurrence", var="c",
                                     normal_frac=10, coef_frac=12, theta_max_deg=45.0,
                                     spec_exp=1, pipeline=3),
    "paper5-wide-s-floor-p1": _D.replace(name="paper5s", w=5, form="paper", normal_frac=22,
                                         coef_frac=24, rounding="floor", pipeline=1),
    "default5-degs-p2": _D.replace(name="degs5", w=5, deg_cos=2, deg_recip=4, deg_dich=3,
                                   pipeline=2),
}
IDS = list(TABLE)
#: the w = 9 presets are the slowest to simulate (a processor 0.3-1 min, a matrix block
#: 0.2-0.5 min): their processor, matrix and normal blocks run in the slow tier, every w = 5
#: entry in the default tier (the w = 9 basic blocks and units in both)
HEAVY = {"paper-p0", "default-p0", "paper-p3", "default-p3"}
#: of the w = 5 entries, the default tier simulates either the processor (PROCESSOR_FIRST:
#: between them every form, rounding, the wrap overflow and pipeline 0, 2, 3) or the matrix
#: and normal blocks (the others: pipeline 1, 2, 3, other degrees, theta_max 45); the rest of
#: each pair in the slow tier (a w = 5 processor is 12-25 s of the simulator, a matrix block
#: 10-15 s)
PROCESSOR_FIRST = {"rec5-wide-floor-p2", "orth5-narrow-floor-wrap-p0", "paper5-narrow-p3"}


def _ids(fast):
    return [n if n not in HEAVY and n in fast else pytest.param(n, marks=pytest.mark.slow)
            for n in IDS]


IDS_PROCESSOR = _ids(PROCESSOR_FIRST)
IDS_MATRIX = _ids(set(IDS) - PROCESSOR_FIRST)
#: the units of every entry in the default tier but default-p0's (slow tier): the w = 9
#: combinational units stay in it through paper-p0, the default preset's arithmetic through
#: default-p3 (the same units, registered)
IDS_UNITS = [n if n != "default-p0" else pytest.param(n, marks=pytest.mark.slow) for n in IDS]




def _built_only(*duts):
    """Components built only to inspect ports/latency: not an Amaranth 'unused' mistake."""
    for d in duts:
        d._MustUse__silence = True
    return duts[0] if len(duts) == 1 else duts


def _check(dut, ins, want=None):
    run = simulate(dut, ins)
    want = expected(dut, ins) if want is None else want
    mm = compare(run, want)
    assert mm is None, mm.describe(dut.elements.get(mm.port, None) and dut.elements[mm.port].fmt)
    return want


def _q(cfg, vecs):
    """Quantise unit vectors (N, 3) to raw ``normal`` words (the model's input rounding)."""
    v = np.asarray(vecs, dtype=np.float64)
    return quantise_inputs(np.stack([v, v, v], axis=1), cfg)["na"]


def extreme_rows(cfg):
    """Named scanline extremes: (A, B) raw words, each (1, 3)."""
    tm = math.radians(cfg.theta_max_deg)
    ex, ey, ez = np.eye(3)
    r = lambda a, d, t: rotate_towards(a[None], d[None], t)[0]  # noqa: E731
    rows = {
        "theta0": (ez, ez), "theta0_neg_axis": (-ex, -ex),
        "theta_max": (ex, r(ex, ey, tm)), "theta_max_neg": (-ez, r(-ez, -ey, tm)),
        "over_theta_max": (ex, r(ex, ey, tm + math.radians(0.5))),
        "antiparallel": (ez, -ez), "tiny": (ez, r(ez, ex, 1e-5)),
        "components_pm1": (-ey, r(-ey, ex, tm * 0.5)),
    }
    out = {k: (_q(cfg, [a]), _q(cfg, [b])) for k, (a, b) in rows.items()}
    fn = cfg.derived.formats["normal"]
    full = lambda v: np.full((1, 3), v, dtype=np.int64)  # noqa: E731
    for name, x in (("flag_boundary_in", cfg.derived.x_min_raw),
                    ("flag_boundary_out", cfg.derived.x_min_raw - 1)):
        out[name] = rows_with_dot(cfg, x)
    out.update({"raw_max": (full(fn.max_raw), full(fn.max_raw)),
                "raw_min": (full(fn.min_raw), full(fn.min_raw)),
                "raw_max_min": (full(fn.max_raw), full(fn.min_raw)),
                "raw_zero": (full(0), full(0))})
    return out


def rows_with_dot(cfg, x_raw):
    """Raw (A, B) whose quantised dot product ``x`` is exactly ``x_raw`` (for the flag's
    boundary ``x = x_min_raw``): A = (2^k, 2^k, 2^k) with 2^k one ulp of ``x`` in A.B's
    exact format, B's components summing to ``x_raw``."""
    fn = cfg.derived.formats["normal"]
    shift = 2 * fn.frac_bits - cfg.derived.formats["x"].frac_bits
    assert 0 <= shift <= fn.frac_bits, "A = 2^shift must be a normal word"
    parts = [int(x_raw) // 3 + (1 if k < int(x_raw) % 3 else 0) for k in range(3)]
    assert sum(parts) == x_raw and all(fn.min_raw <= p <= fn.max_raw for p in parts)
    return np.full((1, 3), 1 << shift, dtype=np.int64), np.array([parts], dtype=np.int64)


def _rows_inputs(dut, n, seed, rows=slice(None)):
    """``n`` seeded rows (10 % raw words), of them ``rows``, then every named extreme."""
    ins = stimulus(dut, n, seed=seed, raw_fraction=0.1)
    ins = {k: v[rows] for k, v in ins.items()}
    ex = extreme_rows(dut.cfg)
    ins["i_a"] = np.concatenate([ins["i_a"]] + [a for a, _ in ex.values()])
    ins["i_b"] = np.concatenate([ins["i_b"]] + [b for _, b in ex.values()])
    return ins, list(ex)


#: the basic block's 2,000 seeded rows (the last 10 % uniformly random raw words) are split
#: by parity: the even rows in the default tier, the odd ones in the slow tier
#: (test_basic_block_odd_rows), each half with every named extreme -- the union is the same
#: 2,000 rows as one run; a w = 9 combinational basic block costs ~10 ms of the simulator a row
HALVES = {"even": slice(0, None, 2), "odd": slice(1, None, 2)}


def _basic_block(name, half):
    cfg = TABLE[name]
    dut = BasicBlock(cfg=cfg)
    assert (dut.latency == 0) == (cfg.pipeline == 0)
    ins, ex = _rows_inputs(dut, 2000, seed=11, rows=HALVES[half])
    # the oracle spelled out: the model function on numpy integers
    be = IntBackend(cfg.rounding, cfg.overflow)
    fn = cfg.derived.formats["normal"]
    nrm, flag = mb.basic_block(be, cfg, be.value(ins["i_a"], fn), be.value(ins["i_b"], fn))
    want = {"o_normals": be.raw_of(nrm), "o_flag": be.raw_of(flag)}
    _check(dut, ins, want)
    # the extremes are what they claim to be
    f = dict(zip(ex, want["o_flag"][-len(ex):]))
    assert f["over_theta_max"] == 1 and f["antiparallel"] == 1 and f["theta0"] == 0
    assert f["flag_boundary_in"] == 0 and f["flag_boundary_out"] == 1
    if cfg.theta_max_deg == 90.0:
        assert f["theta_max"] == 0            # exactly on the boundary: in range
    tail = want["o_normals"][-len(ex):]
    assert (tail == fn.max_raw).any() and (tail == fn.min_raw).any()     # saturation reached


@pytest.mark.parametrize("name", IDS)
def test_basic_block(name):
    """The even half of the 2,000 rows, both kinds (random triangles' rows and raw words),
    and every named extreme."""
    _basic_block(name, "even")


@pytest.mark.slow
@pytest.mark.parametrize("name", IDS)
def test_basic_block_odd_rows(name):
    """The odd half of test_basic_block's 2,000 rows and every named extreme again."""
    _basic_block(name, "odd")


@pytest.mark.parametrize("name", IDS_MATRIX)
def test_matrix_block(name):
    cfg = TABLE[name]
    dut = MatrixBlock(cfg=cfg)
    ins = stimulus(dut, 200, seed=12, raw_fraction=0.05)
    ex = np.concatenate([a for a, _ in extreme_rows(cfg).values()])
    rot = np.roll(ex, 1, axis=0)
    # extremes: all corners equal, and corner sets drawn from the row extremes
    extra = {"i_tl": np.concatenate([ex, ex]), "i_tr": np.concatenate([ex, rot]),
             "i_bl": np.concatenate([ex, np.roll(ex, 2, axis=0)]),
             "i_br": np.concatenate([ex, np.roll(ex, 3, axis=0)])}
    ins = {k: np.concatenate([ins[k], extra[k]]) for k in ins}
    _check(dut, ins)


def _processor_inputs(cfg, seed, lights=True):
    """The named extreme triangles (``model.triangles``) with a random light each and, with
    ``lights``, two of them under every extreme light.  Returns (inputs, names)."""
    dut_ins = []
    tris = extreme_triangles(cfg.theta_max_deg)
    names = []
    for name, t in tris.items():
        dut_ins.append(quantise_inputs(t, cfg, random_lights(t, seed)))
        names.append((name, "random"))
    for name in ("theta0_all_equal", "equilateral_theta_max")[:2 * lights]:
        for lname, lt in extreme_lights(tris[name]).items():
            dut_ins.append(quantise_inputs(tris[name], cfg, lt))
            names.append((name, lname))
    ex = {k: np.concatenate([d[k] for d in dut_ins]) for k in dut_ins[0]}
    return {f"i_{k}": v for k, v in ex.items()}, names


@pytest.mark.parametrize("name", IDS_PROCESSOR)
def test_processor(name):
    cfg = TABLE[name]
    dut = Processor(cfg=cfg)
    rnd = stimulus(dut, 20, seed=13)
    ex, names = _processor_inputs(cfg, seed=13)
    raw = random_raw(dut, 3, np.random.default_rng(14))
    ins = {k: np.concatenate([rnd[k], ex[k], raw[k]]) for k in rnd}
    want = _check(dut, ins)
    # independent oracle: the public batch API
    res = run_raw({k[2:]: v for k, v in ins.items()}, cfg)
    assert np.array_equal(res.normals, want["o_normals"]) and np.array_equal(res.flag, want["o_flag"])
    # the extremes exercise what they are named after
    valid = mb.lattice_map(cfg.w)[3]
    fo = cfg.derived.formats["out"]
    idx = {nm: 20 + i for i, nm in enumerate(names)}
    assert want["o_flag"][idx[("over_theta_max", "random")]] == 1
    assert want["o_flag"][idx[("theta0_all_equal", "random")]] == 0
    b = idx[("theta0_all_equal", "behind")]
    f = cfg.derived.formats
    ilka = int(quantise_raw(np.int64(ins["i_il"][b] * ins["i_ka"][b]),
                            f["light"].mul(f["light"]), fo, cfg.rounding, "saturate"))
    assert (want["o_diffuse"][b][valid] == ilka).all()
    assert (want["o_specular"][b][valid] == 0).all()
    s = idx[("theta0_all_equal", "head_on_saturating")]
    # outputs saturate whatever cfg.overflow (issue 12.4): I_l (k_a + k_d) = 2.0 -> top code
    assert (want["o_diffuse"][s][valid] == fo.max_raw).all()
    # specular reaches 1.0 where N = H exactly: the vertices (passed through unchanged)
    S = cfg.S
    top = fo.max_raw
    assert (want["o_specular"][s][[0, 0, S - 1], [0, S - 1, 0]] == top).all()
    assert (want["o_diffuse"][:, ~valid] == 0).all() and (want["o_normals"][:, ~valid] == 0).all()


@pytest.mark.parametrize("name", IDS_UNITS)
def test_units(name):
    """cos_phi, recip, cheb, n2, every nk, dichotomy, shade: realistic signals (the model's
    own values for random rows) and 20 % uniformly random raw words."""
    cfg = TABLE[name]
    duts = [CosPhi(cfg=cfg), Recip(cfg=cfg), N2(cfg=cfg), Dichotomy(cfg=cfg), Shade(cfg=cfg)] \
        + [Nk(cfg=cfg, k=k) for k in range(3, cfg.w)]
    if cfg.form == "recurrence":              # no Chebyshev coefficients: nothing to build
        with pytest.raises(ValueError, match="computes nothing"):
            Cheb(cfg=cfg)
    else:
        duts.append(Cheb(cfg=cfg))
    for dut in duts:
        ins = stimulus(dut, 300, seed=15, raw_fraction=0.2)
        _check(dut, ins)


@pytest.mark.parametrize("name", IDS_MATRIX)
def test_normal_block(name):
    cfg = TABLE[name]
    dut = NormalBlock(cfg=cfg)
    ins = stimulus(dut, 5, seed=16)           # + the extremes; the processor covers more
    ex = {k: v for k, v in _processor_inputs(cfg, 16, lights=False)[0].items() if k in dut.inputs}
    _check(dut, {k: np.concatenate([ins[k], ex[k]]) for k in ins})


_LATENCY_CLASSES = dict(BasicBlock=BasicBlock, Dichotomy=Dichotomy, Shade=Shade,
                        MatrixBlock=MatrixBlock, NormalBlock=NormalBlock, Processor=Processor)


@functools.lru_cache(maxsize=None)
def _latencies(pipeline):
    cfg = preset("default").replace(w=5, pipeline=pipeline)
    return {k: _built_only(c(cfg=cfg)).latency for k, c in _LATENCY_CLASSES.items()}


@pytest.mark.xdist_group("rtl_blocks_latencies")     # one process: _latencies(3) built once
@pytest.mark.parametrize("pipeline,lat", [
    (0, dict(BasicBlock=0, Dichotomy=0, Shade=0, MatrixBlock=0, NormalBlock=0, Processor=0)),
    (1, dict(BasicBlock=1, Dichotomy=1, Shade=1, MatrixBlock=2, NormalBlock=3, Processor=4)),
    (2, dict(BasicBlock=2, Dichotomy=1, Shade=1, MatrixBlock=4, NormalBlock=5, Processor=6)),
])
def test_latency_structure(pipeline, lat):
    """Latency follows the model's register levels: block outputs (1), the basic block's
    stage boundary (2); at level 3 every multiply-quantise adds a cycle."""
    got = _latencies(pipeline)
    assert got == lat
    deep = _latencies(3)
    assert all(deep[k] > got[k] for k in got)


def test_ports_contract():
    """Port names and widths the Verilog and sidecar work is built against."""
    for cfg in (preset("paper"), preset("default").replace(w=5, normal_frac=12, out_bits=6)):
        Wn = cfg.derived.formats["normal"].width
        Wl = cfg.derived.formats["light"].width
        Wo = cfg.derived.formats["out"].width
        S = cfg.S
        p = _built_only(Processor(cfg=cfg))
        want = {"i_valid": 1, "i_na": 3 * Wn, "i_nb": 3 * Wn, "i_nc": 3 * Wn, "i_l": 3 * Wn,
                "i_h": 3 * Wn, "i_il": Wl, "i_ka": Wl, "i_kd": Wl, "i_ks": Wl, "o_valid": 1,
                "o_normals": S * S * 3 * Wn, "o_diffuse": S * S * Wo, "o_specular": S * S * Wo,
                "o_flag": 1}
        got = {n: Shape.cast(m.shape).width for n, m in p.signature.members.items()}
        assert got == want and list(got) == list(want)
        assert {n: m.flow.name for n, m in p.signature.members.items()} == \
            {n: ("In" if n.startswith("i_") else "Out") for n in want}
        bb = _built_only(BasicBlock(cfg=cfg))
        assert {n: Shape.cast(m.shape).width for n, m in bb.signature.members.items()} == \
            {"i_valid": 1, "i_a": 3 * Wn, "i_b": 3 * Wn, "o_valid": 1,
             "o_normals": cfg.w * 3 * Wn, "o_flag": 1}
        d = _built_only(Dichotomy(cfg=cfg))
        assert {n: Shape.cast(m.shape).width for n, m in d.signature.members.items()} == \
            {"i_valid": 1, "i_a": 3 * Wn, "i_b": 3 * Wn, "o_valid": 1, "o_m": 3 * Wn, "o_flag": 1}


def test_constructor_errors():
    with pytest.raises(TypeError, match="cfg must be a model.Config"):
        BasicBlock(cfg={"w": 9})
    with pytest.raises(ValueError, match=r"k must be an integer in \[3, 8\]"):
        Nk(cfg=preset("default"), k=9)
    for cls in (Processor, BasicBlock, Nk):   # keyword-only configuration
        assert inspect.signature(cls).parameters["cfg"].kind is inspect.Parameter.KEYWORD_ONLY



#: w = 9 with the other forms and the wide formats, rows only (cheap at pipeline 3)
ROWS9 = {"rec9-wide-floor-p3": _D.replace(name="rec9", form="recurrence", normal_frac=22,
                                          coef_frac=26, rounding="floor", pipeline=3),
         "orth9-wide-p3": WIDE.replace(pipeline=3),
         # exact intermediates beyond 62 bits (the fast engine's Python-integer path)
         "orth9-22-26-p3": _D.replace(name="orth9w", normal_frac=22, coef_frac=26, pipeline=3)}


@pytest.mark.parametrize("name", [n if n == "orth9-22-26-p3" else pytest.param(n, marks=pytest.mark.slow)
                                  for n in ROWS9])
def test_w9_rows(name):
    """w = 9 basic and matrix blocks at wide formats (the > 62-bit one in the default tier,
    the other two in the slow tier), the even half of the seeded items (the odd half:
    test_w9_rows_odd_items, slow tier)."""
    _w9_rows(name, "even")


@pytest.mark.slow
@pytest.mark.parametrize("name", list(ROWS9))
def test_w9_rows_odd_items(name):
    """The odd half of test_w9_rows' seeded rows, matrix blocks and Nk items (the row
    extremes in both halves)."""
    _w9_rows(name, "odd")


def _w9_rows(name, half):
    cfg = ROWS9[name]
    h = HALVES[half]
    dut = BasicBlock(cfg=cfg)
    ins, _ = _rows_inputs(dut, 2000, seed=19, rows=h)
    _check(dut, ins)
    dut = MatrixBlock(cfg=cfg)
    _check(dut, {k: v[h] for k, v in stimulus(dut, 200, seed=20, raw_fraction=0.05).items()})
    for k in range(3, cfg.w):
        dut = Nk(cfg=cfg, k=k)
        _check(dut, {k_: v[h] for k_, v in stimulus(dut, 200, seed=21, raw_fraction=0.2).items()})


#: the linear-interpolation-and-normalise baseline (``arch = lerp``), same ports
LERP = {
    "lerp5-p0": _D.replace(name="lerp5", arch="lerp", w=5),
    "lerp5-floor-newton0-p2": _D.replace(name="lerp5n0", arch="lerp", w=5, rounding="floor",
                                         newton=0, deg_rsqrt=4, pipeline=2),
    "lerp9-newton2-p3": _D.replace(name="lerp9", arch="lerp", newton=2, pipeline=3),
}


@pytest.mark.parametrize("name", [n if n == "lerp5-p0" else pytest.param(n, marks=pytest.mark.slow)
                                  for n in LERP])
def test_lerp_baseline(name):
    """The baseline's blocks and its processor, random and extreme inputs (w = 5 at pipeline
    0 in the default tier; Newton 0 / floor / pipeline 2 and w = 9, 25 s each, in the slow
    tier)."""
    cfg = LERP[name]
    for cls, n in ((Normalise, 300), (LerpRow, 500), (LerpBlock, 10)):
        dut = cls(cfg=cfg)
        _check(dut, stimulus(dut, n, seed=17, raw_fraction=0.1))
    dut = Processor(cfg=cfg)
    rnd = stimulus(dut, 20, seed=18)
    ex, names = _processor_inputs(cfg, seed=18)
    ins = {k: np.concatenate([rnd[k], ex[k]]) for k in rnd}
    want = _check(dut, ins)
    assert want["o_flag"][20 + names.index(("over_theta_max", "random"))] == 1
    with pytest.raises(ValueError, match="arch cheb; configuration 'lerp.*' has arch 'lerp'"):
        BasicBlock(cfg=cfg)
