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
    ("normal_frac", True, "normal_frac")])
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
