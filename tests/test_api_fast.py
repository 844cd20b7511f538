"""The fast path of the API (compact lattice, preallocated chunked outputs, streaming) gives
the integers of the fxpmath engine's full S x S datapath, the independent reference, at every
chunk size and for narrow, wide and baseline configurations, both compiled (``model.tape``
programs, padded tails) and operation by operation (``IntBackend``), also on raw words over
the whole range of every input format (every saturation and wrap path); and its memory stays
bounded."""
import threading
import tracemalloc
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from chebyshade.model import Light, preset, shade_triangles
from chebyshade.model import api
from chebyshade.model.api import INPUT_ORDER, VECTOR_INPUTS, quantise_inputs, run_raw, shade_stream
from chebyshade.model.lattice import lattice_map
from chebyshade.model.triangles import extreme_lights, extreme_triangles, random_lights, random_triangles

from configs import NARROW, PAPER_NARROW, WIDE

FIELDS = ("normals", "diffuse", "specular", "flag")
D = preset("default")
CASES = {
    "narrow": NARROW, "wide": WIDE, "paper_narrow": PAPER_NARROW,
    "narrow_wrap_floor": NARROW.replace(overflow="wrap", rounding="floor"),
    "w3_orthogonal": D.replace(w=3, form="orthogonal"),
    "w5_paper_floor": D.replace(w=5, form="paper", rounding="floor"),
    "lerp_narrow_wrap": NARROW.replace(name="lerp_narrow", arch="lerp", newton=2, overflow="wrap"),
}


def _inputs(cfg, n, seed):
    """``n`` random triangles, then every extreme triangle, each under one of the extreme
    lights in turn (saturating, behind, dark)."""
    tris = random_triangles(n, cfg.theta_max_deg, seed=seed, spread="wide")
    ins = [quantise_inputs(tris, cfg, random_lights(tris, seed))]
    for i, t in enumerate(extreme_triangles(cfg.theta_max_deg).values()):
        lights = list(extreme_lights(t).values())
        ins.append(quantise_inputs(t, cfg, lights[i % len(lights)]))
    return {k: np.concatenate([i[k] for i in ins]) for k in ins[0]}


def _same(a, b):
    for f in FIELDS:
        x, y = getattr(a, f), getattr(b, f)
        assert x.shape == y.shape and x.dtype == y.dtype and np.array_equal(x, y), f


@pytest.fixture(params=["compiled", "eager"])
def mode(request, monkeypatch):
    """Every chunk compiled into a program (``COMPILE_MIN = 1``), or none."""
    monkeypatch.setattr(api, "COMPILE_MIN", 1 if request.param == "compiled" else 1 << 62)
    return request.param


@pytest.mark.parametrize("name", list(CASES))
def test_compact_chunked_path_equals_fxpmath(name, mode):
    cfg = CASES[name]
    raw = _inputs(cfg, 12, seed=11)
    ref = run_raw(raw, cfg, "fxpmath", chunk=len(raw["na"]))
    for chunk in (1, 7, 10_000):                 # chunk boundaries inside and beyond the batch
        _same(run_raw(raw, cfg, "fast", chunk=chunk), ref)
    if mode == "compiled":                       # programs of 1, 8 (one padded row) and 32
        sizes = (1, 8, api._program_size(len(raw["na"])))
        assert all(api._program(cfg, c, threading.get_ident()) is not None for c in sizes)


def _full_range(cfg, n, seed):
    """Raw words drawn over the whole range of each input's format (vectors far from unit,
    every sign), the first rows at the format's minimum, maximum and zero."""
    rng = np.random.default_rng(seed)
    fm = cfg.derived.formats
    raw = {}
    for k in INPUT_ORDER:
        f = fm["normal"] if k in VECTOR_INPUTS else fm["light"]
        v = rng.integers(f.min_raw, f.max_raw + 1, (n, 3) if k in VECTOR_INPUTS else (n,))
        v[:3], v[3:6], v[6:8] = f.min_raw, f.max_raw, 0
        raw[k] = v
    return raw


FULL_RANGE = {**CASES, "default": D, "paper": preset("paper"), "fpga": preset("fpga"),
              "default_wrap": D.replace(overflow="wrap"), "default_table": D.replace(spec_table=6),
              "default_shade_triangle": D.replace(shade_frac=12, shade_products="triangle")}


@pytest.mark.parametrize("name", list(FULL_RANGE))
def test_compiled_programs_on_full_range_words_equal_fxpmath(name, monkeypatch):
    """The compiled tape (in-place chains, stack slots, the exact rewrites of shifts, clips
    and constants) on words that saturate or wrap at every stage; chunks of 6 run in
    programs of 8 with padded rows."""
    monkeypatch.setattr(api, "COMPILE_MIN", 1)
    cfg = FULL_RANGE[name]
    raw = _full_range(cfg, 20, seed=len(name))
    ref = run_raw(raw, cfg, "fxpmath", chunk=20)
    got = run_raw(raw, cfg, "fast", chunk=6)
    _same(got, ref)
    assert all(api._program(cfg, c, threading.get_ident()) is not None for c in (8, 2))
    top = cfg.derived.formats["out"].max_raw
    assert (got.diffuse == top).any() and (got.specular == top).any()     # saturation reached


def test_compact_path_equals_full_path_on_wide_words():
    """Words over 62 bits (Python integers; no fxpmath reference exists there): the compact
    scatter equals the fast engine's own full S x S datapath (the traced path)."""
    cfg = D.replace(normal_frac=24, coef_frac=28, guard=4)
    raw = _inputs(cfg, 6, seed=3)
    _same(run_raw(raw, cfg, "fast", chunk=4), run_raw(raw, cfg, "fast", trace=True))
    # Python integers: not compiled, IntBackend runs it
    assert api._program(cfg, 4, threading.get_ident()) is None


def test_points_outside_the_triangle_stay_zero():
    cfg = NARROW
    raw = _inputs(cfg, 30, seed=5)
    out = run_raw(raw, cfg, "fast", chunk=8)
    valid = lattice_map(cfg.w)[3]
    assert (out.normals[:, ~valid] == 0).all() and (out.diffuse[:, ~valid] == 0).all()
    assert (out.specular[:, ~valid] == 0).all()
    assert (out.normals[:, valid] != 0).any(axis=-1).all()        # every inside point written


def test_stream_equals_fxpmath_batch_for_arrays_and_generators():
    cfg = NARROW
    tris = random_triangles(13, cfg.theta_max_deg, seed=9)
    light = random_lights(tris, 9)
    ref = shade_triangles(tris, cfg, light, engine="fxpmath")
    pieces = [tris[:3], tris[3], tris[4:9], tris[9:9], tris[9:]]      # (n, 3, 3), (3, 3), empty
    for src in (tris, iter(pieces), (p for p in pieces)):
        got = list(shade_stream(src, cfg, light, chunk=5))
        assert [r.start for r in got] == [0, 5, 10] and [len(r.flag) for r in got] == [5, 5, 3]
        for f in ("normals_raw", "diffuse_raw", "specular_raw", "flag"):
            assert np.array_equal(np.concatenate([getattr(r, f) for r in got]), getattr(ref, f)), f
        assert all(np.array_equal(r.inputs_raw["l"], ref.inputs_raw["l"][r.start:r.start + len(r.flag)])
                   for r in got)


def test_stream_errors_name_the_triangle_in_the_whole_stream():
    cfg = D
    tris = random_triangles(20, 60.0, seed=4)
    tris[13, 2] *= 1.5
    it = shade_stream(tris, cfg, chunk=5)
    assert [r.start for r in (next(it), next(it))] == [0, 5]          # earlier chunks delivered
    with pytest.raises(Exception, match="triangle 13: vertex C normal has length 1.5"):
        next(it)
    with pytest.raises(Exception, match=r"light.k_d has 4 per-triangle values; triangle 4 has none"):
        list(shade_stream(iter([tris[:3], tris[3:6]]), cfg, Light(k_d=np.full(4, 0.5)), chunk=2))
    with pytest.raises(Exception, match="per-triangle light fields have 9 values for a stream of 6"):
        list(shade_stream(iter([tris[:3], tris[3:6]]), cfg, Light(k_d=np.full(9, 0.5)), chunk=4))


def _peak(fn) -> int:
    tracemalloc.start()
    try:
        fn()
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_stream_memory_does_not_grow_with_the_stream():
    cfg = D
    pool = random_triangles(250, 90.0, seed=1)

    def run(n):
        def gen():
            for _ in range(n // len(pool)):
                yield pool
        for r in shade_stream(gen(), cfg, chunk=125):
            assert len(r.flag) == 125
    small, large = _peak(lambda: run(500)), _peak(lambda: run(3000))
    assert large < 1.25 * small, (small, large)


def test_run_raw_allocates_outputs_once():
    """Peak memory = the outputs + one chunk's working set (the old chunk-and-concatenate
    needed the outputs twice)."""
    cfg = D
    raw = _inputs(cfg, 1200, seed=2)
    nbytes = {}
    # the compiled program (cached, its buffers allocated once) is not part of the peak:
    # compiled before, so the test does not depend on which tests ran first in the process
    run_raw({k: v[:100] for k, v in raw.items()}, cfg, "fast", chunk=100)

    def run():
        out = run_raw(raw, cfg, "fast", chunk=100)
        nbytes["out"] = sum(getattr(out, f).nbytes for f in FIELDS)
    peak = _peak(run)
    assert nbytes["out"] <= peak < 1.35 * nbytes["out"], (peak, nbytes["out"])


def test_threads_running_the_same_configuration_get_their_own_programs():
    """A compiled program's buffers serve one run at a time: concurrent threads (a Dask
    worker's thread pool) each get theirs, and every result equals the sequential one."""
    cfg = NARROW
    batches = [_full_range(cfg, 70, seed=s) for s in range(6)]
    want = [run_raw(b, cfg, "fast", chunk=64) for b in batches]
    with ThreadPoolExecutor(3) as pool:
        for _ in range(3):
            for got, ref in zip(pool.map(lambda b: run_raw(b, cfg, "fast", chunk=64), batches), want):
                _same(got, ref)


def test_batch_inner_outputs_are_the_c_order_integers(mode, tmp_path):
    """The fast engine's outputs are strided views with the triangles innermost (no
    transposing copy into C order): the same integers at every index as the fxpmath
    engine's C-order arrays, and the same bytes through ``tobytes``, ``np.save`` and
    ``np.ascontiguousarray`` (what callers that need a buffer use)."""
    cfg = NARROW
    raw = _inputs(cfg, 70, seed=8)
    n = len(raw["na"])
    got = run_raw(raw, cfg, "fast", chunk=40)
    ref = run_raw(raw, cfg, "fxpmath", chunk=n)
    assert ref.normals.flags.c_contiguous
    assert got.normals.transpose(3, 1, 2, 0).flags.c_contiguous             # (3, S, S, N) in memory
    assert got.diffuse.transpose(1, 2, 0).flags.c_contiguous and got.diffuse.strides[0] == 8
    for f in ("normals", "diffuse", "specular"):
        a, b = getattr(got, f), getattr(ref, f)
        assert a.tobytes() == b.tobytes(), f
        assert np.ascontiguousarray(a).tobytes() == b.tobytes(), f
        np.save(tmp_path / f"{f}.npy", a)
        back = np.load(tmp_path / f"{f}.npy")
        assert back.shape == b.shape and np.array_equal(back, b), f
        t = n // 2                                                          # one triangle's texture
        assert np.array_equal(a[t], b[t]) and np.array_equal(a[t].reshape(-1), b[t].reshape(-1)), f
