"""Error vs theta of a row unit: exact at theta = 0 in the s variable, the flag just over
theta_max, and the losing signal named."""
from chebyshade.model import preset
from chebyshade.model.stability import theta_scan


def test_theta_scan_extremes():
    cfg = preset("default")
    tm = cfg.theta_max_deg
    rows = theta_scan(cfg, [0.0, tm / 2, tm, tm + 0.5, tm + 5])
    assert [r["flag_rate"] for r in rows] == [0.0, 0.0, 0.0, 1.0, 1.0]
    # s variable: s(0) = 0 exactly, the row collapses to its ends up to one rounding
    assert rows[0]["max_angle_deg"] < 1e-3
    for r in rows:
        assert r["dominant_site"] in {"x", "u", "s", "c", "r", "K", "D", "n2", "N2"} | \
            {f"N{k}" for k in range(3, cfg.w)} | {f"nr{k}" for k in range(3, cfg.w)} | \
            {f"U{j}" for j in range(1, cfg.w)} | {f"T{j}" for j in range(1, cfg.w)} | \
            {f"s_acc{k}" for k in range(1, 6)} | {f"r_acc{k}" for k in range(1, 6)}


def test_c_variable_loses_bits_near_zero():
    # near theta = 0 the c variable's fit/rounding error (site c) dominates the error budget;
    # in the s variable only the rounding of N_2 is left (``N2``, or the guarded ``n2`` that the
    # paper and recurrence forms carry on)
    c = theta_scan(preset("default").replace(var="c"), [0.05])[0]
    s = theta_scan(preset("default"), [0.05])[0]
    assert c["dominant_site"] == "c" and s["dominant_site"] in ("N2", "n2")
    assert c["dominant_term"] > 10 * s["dominant_term"]


def test_baseline_scan_against_its_own_maths():
    r = theta_scan(preset("default").replace(arch="lerp"), [60.0])[0]
    assert r["own_max_angle_deg"] < 0.01 < 1.0 < r["max_angle_deg"]
