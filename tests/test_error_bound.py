"""Rung 3: the bit-true model against the float reference, within the derived bound
(model.bounds), and the default preset's accuracy target."""
import pytest

from chebyshade.model import preset
from chebyshade.model.bounds import error_bound
from chebyshade.model.errors import measure

from configs import NARROW, WIDE

CASES = {
    "paper": preset("paper"), "default": preset("default"), "narrow": NARROW, "wide": WIDE,
    "w5_recurrence_c": preset("default").replace(w=5, form="recurrence", var="c"),
    "paper_form_floor": preset("default").replace(form="paper", rounding="floor"),
    "theta30_w17": preset("default").replace(w=17, theta_max_deg=30.0, deg_cos=2, deg_recip=2),
}
LERP = {
    "lerp_newton1": preset("default").replace(name="lerp", arch="lerp"),
    "lerp_newton0_deg5": preset("default").replace(name="lerp", arch="lerp", newton=0, deg_rsqrt=5),
    "lerp_narrow_newton2": NARROW.replace(name="lerp", arch="lerp", newton=2),
}
METRICS = [("normals", "max_angle_deg"), ("normals", "max_len_err"), ("normals", "max_ulp"),
           ("diffuse", "max_lsb"), ("specular", "max_lsb")]


@pytest.mark.parametrize("name", sorted(CASES))
def test_measured_error_within_derived_bound(name):
    cfg = CASES[name]
    r = measure(cfg, n_triangles=600, seed=11)
    b = r["bound"]
    for grp, m in METRICS:
        assert r[grp][m] <= b[grp][m], (grp, m, r[grp][m], b[grp][m])
    assert r["flags"] == 0                     # nothing in range raises the flag


@pytest.mark.parametrize("name", sorted(LERP))
def test_lerp_baseline_within_bound_against_its_own_exact_maths(name):
    cfg = LERP[name]
    r = measure(cfg, n_triangles=400, seed=5)
    for grp, m in METRICS:
        assert r["own"][grp][m] <= r["bound"][grp][m], (grp, m)
    # against the equal-angle reference it differs by the method itself (degrees at 90 deg)
    assert r["normals"]["max_angle_deg"] > 1.0


def test_lerp_weights_are_exact_and_convex():
    from chebyshade.model.blocks import lerp_weights, lattice_map
    for w in (3, 5, 9, 17):
        a, b, c, k = lerp_weights(w)
        valid = lattice_map(w)[3]
        assert ((a + b + c)[valid] == 1 << k).all() and (a >= 0).all() and (b >= 0).all()


def test_bound_reacts_to_the_fit():
    # the printed reciprocal (4 % error) must dominate the paper preset's bound
    b = error_bound(preset("paper"))
    top = max(b["basic_block"]["sites"].items(), key=lambda kv: kv[1]["term"])[0]
    assert top == "r"
    assert error_bound(preset("default"))["normals"]["max_angle_deg"] < b["normals"]["max_angle_deg"] / 10


def test_default_preset_meets_0p05_degrees_at_16_bit_normals():
    cfg = preset("default")
    assert cfg.normal_frac == 16
    r = measure(cfg, n_triangles=3000, seed=3, with_bound=False)
    assert r["normals"]["max_angle_deg"] < 0.05
    assert r["diffuse"]["max_lsb"] <= 1.0


def test_paper_preset_is_far_worse_than_the_refit():
    p = measure(preset("paper"), n_triangles=300, seed=2, with_bound=False)
    refit = measure(preset("paper").replace(fit="minimax"), n_triangles=300, seed=2, with_bound=False)
    assert refit["normals"]["max_angle_deg"] < p["normals"]["max_angle_deg"] / 3


# --- configurations whose derived bound is vacuous (issue 12, item 5) -----------------------
VACUOUS = preset("default").replace(name="vacuous", normal_frac=6, coef_frac=8, guard=0)
EDGE = preset("default").replace(name="edge", normal_frac=7, coef_frac=8, guard=0)


def test_vacuous_bound_warns_and_is_real():
    import warnings
    from chebyshade.model.bounds import VacuousBoundWarning, check_bound, vacuous_message
    with pytest.warns(VacuousBoundWarning, match=r"'vacuous'.*vacuous.*normal_frac \(F=6\)"):
        r = check_bound(VACUOUS)
    assert not r["bounded"] and r["max_angle_deg"] >= 90.0 and r["message"]
    assert vacuous_message(VACUOUS) == r["message"]
    # the bound is right to say nothing: the measured error is tens of degrees
    assert measure(VACUOUS, n_triangles=100, seed=2, with_bound=False)["normals"]["max_angle_deg"] > 10
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for cfg in (preset("default"), EDGE):           # EDGE: one bit more, bounded (< 90 deg)
            r = check_bound(cfg)
            assert r["bounded"] and r["max_angle_deg"] < 90.0 and r["message"] is None
            assert vacuous_message(cfg) is None


def _row(name, bits, bound, **err):
    r = {"cfg_name": name, "cfg_arch": "cheb", "cfg_form": "recurrence", "cfg_w": 9,
         "cfg_theta_max_deg": 90.0, "cfg_normal_frac": 16, "proc_mult_bits": bits,
         "max_angle_deg": 0.01, "diffuse_max_lsb": 0.5, "specular_max_lsb": 1.0}
    if bound is not None:
        r["bound_max_angle_deg"] = bound
    r.update(err)
    return r


def test_sweep_selection_needs_measured_and_bounded():
    from chebyshade.model.sweep import cheapest, choose_default
    rows = [_row("vacuous_cheapest", 10, 90.0), _row("nan_bound", 11, float("nan")),
            _row("no_bound", 12, None), _row("bounded", 20, 0.5),
            _row("bounded_fails", 5, 0.5, max_angle_deg=1.0)]
    ch = choose_default(rows)
    assert ch["chosen"]["cfg_name"] == "bounded" and ch["without_specular"]["cfg_name"] == "bounded"
    assert cheapest(rows, max_angle_deg=0.05)["recurrence"]["cfg_name"] == "bounded"
    # nothing bounded meets it: no choice rather than a vacuous one
    assert choose_default(rows[:3])["chosen"] is None and cheapest(rows[:3], 0.05) == {}


class _AlwaysMeets:
    """An evaluator whose measurements always meet the target (so only the bound decides)."""
    from chebyshade.model.sizing import Target
    target = Target()
    evaluations = 0
    seconds = 0.0

    def __call__(self, cfg, early_exit=True):
        return {"diffuse_lsb": 0.0, "specular_lsb": 0.0, "meets_target": True,
                "triangles_checked": 1, "triangles": 1, "lights": 1}


def test_scene_search_never_accepts_a_vacuous_bound():
    from chebyshade.model.bounds import is_bounded
    from chebyshade.model.sizing import search
    start = EDGE.replace(normal_frac=9)
    res = search(_AlwaysMeets(), 9, 90.0, 16, 8, start=start, knobs=("normal_frac",))
    # stepped down while bounded; F = 6 (VACUOUS) is measured "within target" but refused
    assert res.cfg.normal_frac == EDGE.normal_frac and is_bounded(res.cfg)
    (chk,) = res.checks
    assert chk["step"] == 6 and chk["fails"] and "vacuous" in chk["result"]
