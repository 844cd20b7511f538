"""Bad input gets a clear error naming the triangle, vertex or field."""
import math

import numpy as np
import pytest

from chebyshade.model import InputError, Light, preset, shade_triangles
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
