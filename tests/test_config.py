"""Configuration: validation names the field, JSON round trip, presets, derived formats."""
import json

import pytest

from chebyshade.model import Config, ConfigError, preset, PRESETS
from chebyshade.model.fixed import Fmt


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_presets_round_trip_json(name):
    cfg = preset(name)
    again = Config.from_json(cfg.to_json())
    assert again == cfg and again.derived.to_json() == cfg.derived.to_json()
    json.dumps(cfg.derived.to_json())                    # serialisable


@pytest.mark.parametrize("field,value,needle", [
    ("w", 7, "w must be one of"), ("form", "spiral", "form must be one of"),
    ("var", "t", "var must be one of"), ("normal_frac", 3, "normal_frac must be an integer in [6, 28]"),
    ("coef_frac", 40, "coef_frac"), ("guard", -1, "guard"), ("out_bits", 0, "out_bits"),
    ("theta_max_deg", 120.0, "theta_max_deg must be a number in [0.5, 90.0]"),
    ("theta_max_deg", float("nan"), "theta_max_deg"), ("deg_recip", 0, "deg_recip"),
    ("rounding", "trunc", "rounding must be one of"), ("overflow", "clamp", "overflow"),
    ("spec_exp", 0, "spec_exp"), ("pipeline", 9, "pipeline"), ("normal_frac", 16.5, "normal_frac"),
    ("normal_frac", True, "normal_frac"), ("dsp", "dsp48", "dsp must be one of"),
    ("dsp", "ecp5", "needs pipeline=4")])
def test_bad_field_is_named(field, value, needle):
    with pytest.raises(ConfigError, match=needle.replace("[", r"\[").replace("]", r"\]")):
        preset("default").replace(**{field: value})


def test_printed_fit_only_where_the_paper_has_it():
    with pytest.raises(ConfigError, match="w=9"):
        preset("paper").replace(w=5)
    with pytest.raises(ConfigError, match="var='c'"):
        preset("paper").replace(var="s")


def test_unknown_preset_and_fields():
    with pytest.raises(ConfigError, match="unknown preset 'fast'.*default.*paper"):
        preset("fast")
    with pytest.raises(ConfigError, match="unknown configuration field"):
        Config.from_dict({"w": 9, "bits": 3})
    with pytest.raises(ConfigError, match="not valid JSON"):
        Config.from_json("{w: 9")


def test_widest_and_narrowest_supported_build_run():
    import numpy as np
    from chebyshade.model.api import quantise_inputs, run_raw
    from chebyshade.model.triangles import random_triangles
    tri = random_triangles(3, 90.0, seed=4)
    for cfg in (preset("default").replace(normal_frac=28, coef_frac=32, guard=8, out_bits=16),
                preset("paper").replace(normal_frac=28, coef_frac=32, guard=8),
                preset("default").replace(normal_frac=6, coef_frac=6, guard=0, out_bits=1)):
        out = run_raw(quantise_inputs(tri, cfg), cfg)
        fn = cfg.derived.formats["normal"]
        assert out.normals.min() >= fn.min_raw and out.normals.max() <= fn.max_raw
        assert np.isfinite(out.normals.astype(float)).all()


def test_derived_formats_follow_the_rules():
    cfg = preset("default")
    f = cfg.derived.formats
    assert f["normal"] == Fmt(True, 2, 16)                     # +1.0 representable
    assert f["normal"].max_value >= 1.0
    # s = 1 - cos(phi) <= 0.0192 at w = 9, 90 deg: 5 leading zeros not stored
    assert f["s"] == Fmt(True, -4, cfg.coef_frac + 5)
    assert f["s"].max_value >= 1 - 0.98078528
    assert f["D"].max_value >= 0.19509                         # sin(11.25 deg)
    assert f["out"] == Fmt(False, 0, 8)
    for j in range(1, cfg.w - 1):
        assert f[f"U{j}"].max_value >= j + 1


# --- the input quantisation rule, stated (issue 12, item 6) --------------------------------
def _half_up_saturate(v: float, frac: int, lo: int, hi: int) -> int:
    """The stated rule in exact rational arithmetic: floor(v 2^frac + 1/2), clipped."""
    import math
    from fractions import Fraction
    return min(hi, max(lo, math.floor(Fraction(v) * 2 ** frac + Fraction(1, 2))))


def _boundary_values(f, vmin, vmax, below_ties=False):
    """Values on and around the rounding ties and the saturation limits of format ``f``;
    ``below_ties``: only the float64 neighbours just below each tie."""
    import numpy as np
    u = f.ulp
    vals = []
    for k in (0, 1, 2, 5, (1 << f.frac_bits) - 1, 1 << f.frac_bits):
        for s in (1.0, -1.0):
            t = s * (k + 0.5) * u                                      # exact ties
            if below_ties:
                vals.append(np.nextafter(t, -np.inf))
                continue
            vals += [t, np.nextafter(t, np.inf), s * k * u, s * (k + 0.49) * u]
    if below_ties:
        return [v for v in vals if vmin <= v <= vmax]
    vals += [f.max_value, f.max_value + u / 2, f.max_value + u, 2 * f.max_value + 3,
             f.min_value, f.min_value - u / 2, f.min_value - u, 2 * f.min_value - 3, 1.0, -1.0]
    return [v for v in vals if vmin <= v <= vmax]


@pytest.mark.parametrize("cfg", [preset("default"), preset("paper"),
                                 preset("default").replace(normal_frac=6, coef_frac=6, guard=0,
                                                           out_bits=1, rounding="floor"),
                                 preset("default").replace(normal_frac=28, coef_frac=32, guard=8,
                                                           out_bits=16, overflow="wrap")],
                         ids=["default", "paper", "narrowest_floor", "widest_wrap"])
def test_input_rule_is_what_quantise_inputs_does(cfg):
    import numpy as np
    from chebyshade.model.api import Light, quantise_inputs
    rule = cfg.input_rule()
    assert set(rule["inputs"]) == {"normal", "light"} and "saturate" in rule["text"]
    for name, r in rule["inputs"].items():
        f = cfg.derived.formats[name]
        assert r["rounding"] == "half_up" and r["overflow"] == "saturate"    # whatever cfg says
        assert (r["fmt"]["frac_bits"], r["min_raw"], r["max_raw"]) == (f.frac_bits, f.min_raw, f.max_raw)
    nr = rule["inputs"]["normal"]
    vals = _boundary_values(cfg.derived.formats["normal"], -np.inf, np.inf)
    tri = np.zeros((len(vals), 3, 3))
    tri[:, 0, 0], tri[:, 1, 1], tri[:, 2, 2] = vals, vals[::-1], vals
    q = quantise_inputs(tri, cfg)
    fr = nr["fmt"]["frac_bits"]
    want = [_half_up_saturate(v, fr, nr["min_raw"], nr["max_raw"]) for v in vals]
    assert [int(x) for x in q["na"][:, 0]] == want and [int(x) for x in q["nc"][:, 2]] == want
    assert [int(x) for x in q["nb"][:, 1]] == want[::-1]
    # light parameters: the API admits [0, 1]; ties and both ends
    lr = rule["inputs"]["light"]
    lv = _boundary_values(cfg.derived.formats["light"], 0.0, 1.0)
    ql = quantise_inputs(np.zeros((len(lv), 3, 3)) + [0, 0, 1.0], cfg,
                         Light(L=(0, 0, 1), H=(0, 0, 1), I_l=np.array(lv), k_a=np.array(lv),
                               k_d=np.array(lv[::-1]), k_s=np.array(lv)))
    wl = [_half_up_saturate(v, lr["fmt"]["frac_bits"], lr["min_raw"], lr["max_raw"]) for v in lv]
    assert [int(x) for x in ql["il"]] == wl and [int(x) for x in ql["ks"]] == wl
    assert [int(x) for x in ql["kd"]] == wl[::-1]
    # outputs: the stated top code
    o = rule["outputs"]
    assert o["top_code"] == (1 << cfg.out_bits) - 1 and o["overflow"] == "saturate"


@pytest.mark.parametrize("cfg", [preset("default"), preset("paper"),
                                 preset("default").replace(out_bits=12, rounding="floor")],
                         ids=["default", "paper", "o12_floor"])
def test_outputs_saturate_at_the_stated_top_code(cfg):
    # head-on light, I_l (k_a + k_d) = 1 and k_s = 1: both exact results are 1.0 (or just
    # over with the normal's length error) and must come out at the top code, not wrap to 0.
    # (overflow="wrap" is covered once outputs saturate whatever the internal mode.)
    import numpy as np
    from chebyshade.model.api import Light, shade_triangles
    top = cfg.input_rule()["outputs"]["top_code"]
    tri = np.array([[[0, 0, 1.0], [0, 0.05, 1.0], [0.05, 0, 1.0]]])
    tri /= np.linalg.norm(tri, axis=-1, keepdims=True)
    r = shade_triangles(tri, cfg, Light(L=(0, 0, 1), H=(0, 0, 1), I_l=1, k_a=0.5, k_d=0.5, k_s=1))
    assert r.diffuse_raw[0, 0, 0] == top and r.specular_raw[0, 0, 0] == top
    assert r.diffuse_raw[r.valid[None]].max() <= top and r.specular_raw[r.valid[None]].max() <= top


def test_input_rule_just_below_a_tie():
    """The float just below a tie (k + 0.5 - ulp) rounds down, as the stated rule says
    (``floor(v 2^F + 0.5)`` in float64 rounded it up)."""
    import numpy as np
    from chebyshade.model.api import quantise_inputs
    cfg = preset("default")
    nr = cfg.input_rule()["inputs"]["normal"]
    vals = _boundary_values(cfg.derived.formats["normal"], -np.inf, np.inf, below_ties=True)
    tri = np.zeros((len(vals), 3, 3))
    tri[:, 0, 0] = vals
    got = [int(x) for x in quantise_inputs(tri, cfg)["na"][:, 0]]
    assert got == [_half_up_saturate(v, nr["fmt"]["frac_bits"], nr["min_raw"], nr["max_raw"])
                   for v in vals]


@pytest.mark.parametrize("field,value,needle", [
    ("w", 9.0, "configuration field 'w' must be an integer, not 9.0 (a JSON number)"),
    ("normal_frac", "16", "configuration field 'normal_frac' must be an integer, not '16' (a JSON string)"),
    ("guard", True, "configuration field 'guard' must be an integer, not True (a JSON boolean)"),
    ("theta_max_deg", "90", "configuration field 'theta_max_deg' must be a number, not '90'"),
    ("theta_max_deg", None, "must be a number, not None (a JSON null)"),
    ("form", ["paper"], "configuration field 'form' must be a string, not ['paper'] (a JSON array)"),
    ("name", 3, "configuration field 'name' must be a string, not 3 (a JSON integer)")])
def test_from_dict_checks_json_types_naming_the_field(field, value, needle):
    d = dict(preset("default").to_dict(), **{field: value})
    with pytest.raises(ConfigError, match=needle.replace("[", r"\[").replace("]", r"\]")
                       .replace("(", r"\(").replace(")", r"\)")):
        Config.from_dict(d)
    with pytest.raises(ConfigError, match=f"'{field}'"):
        Config.from_json(json.dumps(d))


def test_from_dict_accepts_json_numbers_of_the_right_kind():
    import numpy as np
    cfg = Config.from_dict({"theta_max_deg": 45, "w": np.int64(5), "normal_frac": 12, "coef_frac": 16})
    assert cfg.theta_max_deg == 45.0 and isinstance(cfg.theta_max_deg, float)
    assert cfg.w == 5 and type(cfg.w) is int


def test_fpga_preset_is_the_default_arithmetic_built_for_an_ecp5():
    """``fpga`` = ``default``'s normals (every field of the datapath the same) with the
    streaming, DSP-speed, cheap-shading build fields; ``dsp = ecp5`` is accepted at pipeline 4."""
    d, f = preset("default").to_dict(), preset("fpga").to_dict()
    build = {"name": "fpga", "pipeline": 4, "dsp": "ecp5", "row_units": 1, "shade_frac": -1,
             "shade_products": "triangle", "spec_table": 12, "carry_bits": 13, "delay_ram": 4}
    assert {k: v for k, v in f.items() if d[k] != v} == build
    assert preset("default").replace(pipeline=4, dsp="ecp5").dsp == "ecp5"
