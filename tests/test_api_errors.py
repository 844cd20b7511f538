"""Bad input gets a clear error naming the triangle, vertex or field."""
import json
import math
import re

import numpy as np
import pytest

from chebyshade.model import Config, InputError, Light, preset, shade_triangles
from chebyshade.model.api import quantise_inputs, run_raw, shade_stream
from chebyshade.model.triangles import extreme_triangles, random_triangles


@pytest.fixture
def tris():
    return random_triangles(5, 60.0, seed=3)


def test_non_finite_normal_names_triangle_and_vertex(tris):
    tris[3, 1, 2] = np.nan
    with pytest.raises(InputError, match="triangle 3: vertex B .* not finite"):
        shade_triangles(tris, preset("default"))


def test_non_unit_normal(tris):
    tris[2, 2] *= 1.01
    with pytest.raises(InputError, match="triangle 2: vertex C normal has length 1.01"):
        shade_triangles(tris, preset("default"))


def test_spread_over_theta_max_names_edge(tris):
    cfg = preset("default").replace(theta_max_deg=30.0)
    with pytest.raises(InputError, match=r"triangle 0: edge \w\w spans .* > theta_max = 30.0"):
        shade_triangles(tris, cfg)


def test_over_theta_max_non_strict_raises_flag_and_defines_outputs():
    cfg = preset("default")
    t = extreme_triangles(cfg.theta_max_deg)
    res = shade_triangles(t["over_theta_max"], cfg, strict=False)
    assert res.flag.tolist() == [True]
    assert np.isfinite(res.normals).all()
    ok = shade_triangles(t["edge_at_theta_max"], cfg)
    assert ok.flag.tolist() == [False]
    # a little over: flag raised by the hardware comparison alone
    from chebyshade.model.triangles import rotate_towards
    ez, ex = np.array([[0, 0, 1.0]]), np.array([[1.0, 0, 0]])
    b = rotate_towards(ez, ex, math.radians(90.01))
    res = shade_triangles(np.stack([ez, b, ez], axis=1), cfg, strict=False)
    assert res.flag.tolist() == [True]


def test_bad_shapes_and_light(tris):
    with pytest.raises(InputError, match=r"shape \(N, 3, 3\)"):
        shade_triangles(tris[:, :2], preset("default"))
    with pytest.raises(InputError, match="light.L must be a unit vector"):
        shade_triangles(tris, preset("default"), Light(L=(0, 0, 2)))
    with pytest.raises(InputError, match=r"light.k_d must be in \[0, 1\]"):
        shade_triangles(tris, preset("default"), Light(k_d=1.5))
    with pytest.raises(InputError, match="unknown engine"):
        shade_triangles(tris, preset("default"), engine="gpu")


def test_api_result_layout(tris):
    res = shade_triangles(tris, preset("default"), Light(L=(0, 0, 1)))
    assert res.normals_raw.shape == (5, 17, 17, 3) and res.diffuse_raw.shape == (5, 17, 17)
    assert res.valid.sum() == 81 + 72 + 72
    assert (res.normals_raw[:, ~res.valid] == 0).all() and (res.diffuse_raw[:, ~res.valid] == 0).all()
    # corners are the vertex normals (pass-through of the quantised inputs)
    assert (res.normals_raw[:, 0, 0] == res.inputs_raw["na"]).all()
    assert (res.normals_raw[:, 0, 16] == res.inputs_raw["nb"]).all()
    assert (res.normals_raw[:, 16, 0] == res.inputs_raw["nc"]).all()
    assert np.array_equal(res.normals, res.normals_raw / 2.0 ** 16)         # exact scaling


# --- item 7: every bad light, array and configuration form names its field -----------------
@pytest.mark.parametrize("light,match", [
    (Light(L=(0, 1)), r"light.L must have shape \(3,\) or \(N, 3\) .*not \(2,\)"),
    (Light(L="up"), r"light.L must be numbers, not the string 'up'"),
    (Light(L={"x": 0, "y": 0, "z": 1}), r"light.L must be numbers, not dict"),
    (Light(H=None), r"light.H must be numbers, not NoneType"),
    (Light(L=[[0, 0, 1], [0, 1]]), r"light.L is ragged"),
    (Light(L=(0, 0, 1 + 0j)), r"light.L is complex"),
    (Light(k_s=0.3 + 0.1j), r"light.k_s is complex"),
    (Light(k_d="0.5"), r"light.k_d must be numbers, not the string '0.5'"),
    (Light(k_a=[0.1, "x", 0.1, 0.1, 0.1]), r"light.k_a holds strings"),
    (Light(I_l=[[1.0]] * 5), r"light.I_l must have shape \(\) or \(N,\)"),
    (Light(I_l=True), r"light.I_l must be real numbers, not bool"),
    (Light(L=np.zeros((4, 3)) + [0, 0, 1]), r"light.L has 4 per-triangle values for 5 triangles"),
    (Light(k_d=np.full(6, 0.5)), r"light.k_d has 6 per-triangle values for 5 triangles"),
    ({"L": (0, 0, 1)}, r"light must be a model.Light, not dict .*use model.Light\(\*\*d\)"),
    ("sun", r"light must be a model.Light, not str"),
])
def test_bad_light_forms_raise_input_error(tris, light, match):
    with pytest.raises(InputError, match=match):
        shade_triangles(tris, preset("default"), light)


def test_per_triangle_light_message_names_triangle_and_value(tris):
    L = np.tile([0.0, 0.0, 1.0], (5, 1))
    L[3] = [0, 0, 2.0]
    with pytest.raises(InputError) as e:
        shade_triangles(tris, preset("default"), Light(L=L))
    msg = str(e.value)
    assert re.search(r"light.L\[3\] \(triangle 3\) must be a unit vector .*\[0.0, 0.0, 2.0\] has "
                     r"length 2\b", msg), msg
    assert msg.count("[") <= 3                                  # one vector, not the whole array
    kd = np.full(5, 0.5)
    kd[2] = 1.5
    with pytest.raises(InputError, match=r"light.k_d\[2\] \(triangle 2\) must be in \[0, 1\], got 1.5$"):
        shade_triangles(tris, preset("default"), Light(k_d=kd))
    H = np.tile([0.0, 0.0, 1.0], (5, 1))
    H[1, 0] = np.inf
    with pytest.raises(InputError, match=r"light.H\[1\] \(triangle 1\) is not finite: \[inf, 0.0, 1.0\]"):
        shade_triangles(tris, preset("default"), Light(H=H))


@pytest.mark.parametrize("bad,match", [
    ([[[0, 0, 1], [0, 0, 1], [0, 0, 1]], [[0, 0, 1], [0, 0, 1]]], "triangles is ragged"),
    ([[["a", "b", "c"]] * 3], "triangles holds strings"),
    ("triangles.obj", "triangles must be numbers, not the string"),
    (None, "triangles must be numbers, not NoneType"),
    ([[[0, 0, 1], [0, 0, 1], [0, 0, 1 + 0j]]], "triangles is complex"),
    ([[[0, 0, 1], [0, 0, 1], [0, 0, None]]], "triangles holds a non-real element None"),
])
def test_bad_triangle_arrays(bad, match):
    with pytest.raises(InputError, match=match):
        shade_triangles(bad, preset("default"))


def test_complex_normals_are_refused_not_truncated(tris):
    # a zero imaginary part too: the API never drops part of a number silently
    for f in (shade_triangles, lambda t, c: quantise_inputs(t, c)):
        with pytest.raises(InputError, match="complex"):
            f(tris.astype(complex), preset("default"))


@pytest.mark.parametrize("engine", ["fast", "fxpmath"])
def test_empty_batch_works_on_every_engine(engine):
    cfg = preset("default")
    res = shade_triangles(np.zeros((0, 3, 3)), cfg, engine=engine)
    assert res.normals_raw.shape == (0, 17, 17, 3) and res.diffuse_raw.shape == (0, 17, 17)
    assert res.flag.shape == (0,) and res.flag.dtype == bool
    raw = quantise_inputs(np.zeros((0, 3, 3)), cfg, Light(L=np.zeros((0, 3))))
    tr = run_raw(raw, cfg, engine, trace=True)
    assert tr.trace and all(len(v) == 0 for v in tr.trace.values())


def test_empty_batch_traces_the_same_signals_on_both_engines():
    cfg = preset("paper")
    raw = quantise_inputs(np.zeros((0, 3, 3)), cfg)
    a, b = run_raw(raw, cfg, "fast", trace=True), run_raw(raw, cfg, "fxpmath", trace=True)
    assert a.trace.keys() == b.trace.keys()


def test_numpy_scalars_in_config_serialise():
    cfg = Config(w=np.int64(9), normal_frac=np.int32(14), theta_max_deg=np.float32(60.0))
    text = cfg.to_json()
    back = Config.from_json(text)
    assert back == cfg and json.loads(text)["w"] == 9 and type(back.w) is int
    assert Config(w=np.int64(9)).to_json() == Config(w=9).to_json()


def test_bad_raw_inputs_name_the_key_and_triangle():
    cfg = preset("default")
    raw = quantise_inputs(random_triangles(4, 60.0, seed=1), cfg)
    fn = cfg.derived.formats["normal"]
    with pytest.raises(InputError, match=r"missing \['ks'\]"):
        run_raw({k: v for k, v in raw.items() if k != "ks"}, cfg)
    with pytest.raises(InputError, match=r"unknown \['valid'\]"):
        run_raw(dict(raw, valid=np.ones(4)), cfg)
    with pytest.raises(InputError, match=r"raw input 'l' must hold integers"):
        run_raw(dict(raw, l=raw["l"] * 1.0), cfg)
    with pytest.raises(InputError, match=r"raw input 'kd' has 3 triangles, 'na' has 4"):
        run_raw(dict(raw, kd=raw["kd"][:3]), cfg)
    with pytest.raises(InputError, match=r"raw input 'h' must have shape \('N', 3\)"):
        run_raw(dict(raw, h=raw["h"][:, :2]), cfg)
    nb = raw["nb"].copy()
    nb[2, 1] = fn.max_raw + 1
    with pytest.raises(InputError, match=rf"raw input 'nb' of triangle 2 is {fn.max_raw + 1}, outside "
                                         r"format s\(2,16\)"):
        run_raw(dict(raw, nb=nb), cfg)


def test_bad_call_arguments():
    cfg = preset("default")
    t = random_triangles(3, 60.0, seed=2)
    with pytest.raises(InputError, match="cfg must be a model.Config"):
        shade_triangles(t, "default")
    with pytest.raises(InputError, match="chunk must be a positive integer"):
        shade_triangles(t, cfg, chunk=0)
    with pytest.raises(InputError, match="triangles must be an array .* not int"):
        shade_stream(42, cfg)
    with pytest.raises(InputError, match="unknown engine"):
        shade_stream(t, cfg, engine="gpu")                   # at the call, before any work
    with pytest.raises(InputError, match=r"triangles item 1 \(from triangle 3\) has shape \(3, 2\)"):
        list(shade_stream(iter([t, np.zeros((3, 2))]), cfg))
