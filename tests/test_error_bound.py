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
